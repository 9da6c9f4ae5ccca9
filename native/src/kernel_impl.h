/*
 * kernel_impl.h - the SH coefficient + gradient kernel, written once against
 * a tiny vector vocabulary (v_add, v_fma, v_sel, ...) and compiled once per
 * ISA: isa_<name>.c defines the vocabulary (vec_<name>.h) and includes this
 * file, which then defines the kernel object SHG_KERNEL_SYMBOL.
 *
 * SIMD runs across points: the VW lanes of a vector are VW different points
 * seen against the same light, so every loop (vertices, edges, lobes, bands)
 * has the same trip count in all lanes and only per-lane conditions (behind
 * the light, degenerate edges, the rho^2 guard) need masks.
 *
 * Maths: MATH.md 2.4 (boundary recurrence), 3.3-3.4 (gradient edge term).
 * Precision: double throughout. Three rewrites keep the relative error at
 * about eps/delta for a light of angular size delta, instead of the
 * eps/delta^2 of the textbook recurrence (MATH.md 7.1):
 *   - edge cross products and fan determinants are formed from differences
 *     of unit vectors (o_j - o_i is O(delta) and exact to O(eps));
 *   - 1 - cos(gamma) is s^2/(1+cos) rather than a difference near 1;
 *   - the recurrence's boundary term -z'(g)P(z(g)) + z'(0)P(a), a difference
 *     of two O(1) numbers that must cancel to O(gamma), is rewritten as
 *     -dz' P(z(g)) - b dP with dz' = z'(g) - z'(0) and dP_n = P_n(z(g)) - P_n(a)
 *     carried by their own (exact, Bonnet-like) recurrence. The same dP give
 *     the gradient's Q_l(z(g)) - Q_l(a) without cancellation.
 * Sphere lights (zonal about the direction to their centre, so one Legendre
 * column per lobe) are in sphere_impl.h, accumulated into the same sums.
 */
#include "kernel.h"
#include "platform.h"
#include "shgrad.h"

#include <stddef.h>
#include <string.h>

#ifndef SHG_KERNEL_SYMBOL
#error "include kernel_impl.h from an isa_*.c file"
#endif

/* Below this rho^2 = 1 - (w.m)^2 the edge term's division by rho^2 would
 * amplify rounding by eps/rho; there a second-order series in z is used
 * (error ~2.4 rho^3 at N = 9, MATH.md 3.4): both are <= ~1e-12 here. */
#define SHG_RHO2_GUARD 1e-8
/* Edges whose projected arc has sin(gamma) below this are treated as
 * zero-length (duplicate vertices); their contribution is O(gamma). */
#define SHG_EDGE_TINY 1e-200
/* "Thin" lanes (near the light plane, outside the footprint): see eval_piece. */
#define SHG_THIN_H 1e-7
#define SHG_THIN_OMEGA 2e-7
/* Below this height/distance the solid angle fan starts at the foot point. */
#define SHG_FOOT_FAN_H 1e-2

static inline vd v_neg(vd a) { return v_sub(v_set1(0.0), a); }

/* atan2 for vectors, to ~1 ulp over the whole plane. Reduction: to [0,1] by
 * swapping |x| and |y|, to [-tan(pi/8), tan(pi/8)] by the pi/4 shift, then
 * one argument halving, atan(t) = 2 atan(t / (1 + sqrt(1 + t^2))), leaves
 * |u| <= tan(pi/16) ~ 0.199 where 13 Taylor terms reach 1e-18. */
static inline vd v_atan2(vd y, vd x) {
    const vd one = v_set1(1.0);
    vd ax = v_abs(x), ay = v_abs(y);
    vmask swap = v_gt(ay, ax);
    vd num = v_min(ax, ay), den = v_max(ax, ay);
    vd t = v_div(num, v_max(den, v_set1(1e-300)));
    vmask big = v_gt(t, v_set1(0.41421356237309503));
    vd t1 = v_sel(big, v_div(v_sub(t, one), v_add(t, one)), t);
    vd off = v_sel(big, v_set1(0.78539816339744831), v_set1(0.0));
    vd u = v_div(t1, v_add(one, v_sqrt(v_fma(t1, t1, one))));
    vd u2 = v_mul(u, u);
    vd p = v_set1(1.0 / 25.0);
    p = v_fnma(p, u2, v_set1(1.0 / 23.0));
    p = v_fnma(p, u2, v_set1(1.0 / 21.0));
    p = v_fnma(p, u2, v_set1(1.0 / 19.0));
    p = v_fnma(p, u2, v_set1(1.0 / 17.0));
    p = v_fnma(p, u2, v_set1(1.0 / 15.0));
    p = v_fnma(p, u2, v_set1(1.0 / 13.0));
    p = v_fnma(p, u2, v_set1(1.0 / 11.0));
    p = v_fnma(p, u2, v_set1(1.0 / 9.0));
    p = v_fnma(p, u2, v_set1(1.0 / 7.0));
    p = v_fnma(p, u2, v_set1(1.0 / 5.0));
    p = v_fnma(p, u2, v_set1(1.0 / 3.0));
    p = v_fnma(p, u2, one);
    vd at = v_fma(v_add(u, u), p, off);
    at = v_sel(swap, v_sub(v_set1(1.57079632679489662), at), at);
    at = v_sel(v_lt(x, v_set1(0.0)), v_sub(v_set1(3.14159265358979324), at), at);
    return v_sel(v_lt(y, v_set1(0.0)), v_neg(at), at);
}

/* Per-edge geometry of one piece seen from the block's points. */
typedef struct edge_cache {
    vd ox[SHG_PIECE_MAX], oy[SHG_PIECE_MAX], oz[SHG_PIECE_MAX]; /* unit directions to vertices */
    vd ip[SHG_PIECE_MAX], r[SHG_PIECE_MAX];                     /* 1/r and r to each vertex */
    vd mx[SHG_PIECE_MAX], my[SHG_PIECE_MAX], mz[SHG_PIECE_MAX]; /* arc-plane normals */
    vd tx[SHG_PIECE_MAX], ty[SHG_PIECE_MAX], tz[SHG_PIECE_MAX]; /* arc tangents at start */
    vd gam[SHG_PIECE_MAX], sg[SHG_PIECE_MAX], cg[SHG_PIECE_MAX], omc[SHG_PIECE_MAX];
    vd q[SHG_PIECE_MAX]; /* (n_hat . t) / h: height rate along the arc, per unit height */
} edge_cache;

/* Per-degree constants of the recurrences, tabulated so that no division
 * (or int-to-double conversion) sits in an inner loop. */
typedef struct recur_consts {
    double nm1[SHG_MAX_BANDS + 2];     /* n - 1 */
    double tnm1[SHG_MAX_BANDS + 2];    /* 2n - 1 */
    double bon_a[SHG_MAX_BANDS + 2];   /* (2n - 1) / n */
    double bon_b[SHG_MAX_BANDS + 2];   /* (n - 1) / n */
    double b_from_ct[SHG_MAX_BANDS + 2]; /* (2n - 1) / n^2 */
    double dq[SHG_MAX_BANDS + 2];      /* n / (2n - 1) */
    double inv_np1[SHG_MAX_BANDS + 2]; /* 1 / (n + 1) */
    double s_a[SHG_MAX_BANDS + 2];     /* (2n - 1) / (n (n + 1)) */
    double s_b[SHG_MAX_BANDS + 2];     /* (n - 2)(n - 1) / (n (n + 1)) */
} recur_consts;

static recur_consts make_recur_consts(void) {
    recur_consts k;
    for (int n = 0; n < SHG_MAX_BANDS + 2; n++) {
        const double dn = n > 0 ? n : 1.0;
        k.nm1[n] = n - 1.0;
        k.tnm1[n] = 2.0 * n - 1.0;
        k.bon_a[n] = (2.0 * n - 1.0) / dn;
        k.bon_b[n] = (n - 1.0) / dn;
        k.b_from_ct[n] = (2.0 * n - 1.0) / (dn * dn);
        k.dq[n] = n / (2.0 * n - 1.0);
        k.inv_np1[n] = 1.0 / (n + 1.0);
        k.s_a[n] = (2.0 * n - 1.0) / (dn * (n + 1.0));
        k.s_b[n] = (n - 2.0) * (n - 1.0) / (dn * (n + 1.0));
    }
    return k;
}

/* P_0..P_nmax at z (Bonnet). */
static inline void legendre_column(vd z, int nmax, const recur_consts *k, vd *P) {
    P[0] = v_set1(1.0);
    P[1] = z;
    for (int n = 2; n <= nmax; n++)
        P[n] = v_fnma(v_set1(k->bon_b[n]), P[n - 2], v_mul(v_set1(k->bon_a[n]), v_mul(z, P[n - 1])));
}

/* Evaluates one piece for the block's lanes and adds its radiance-weighted
 * ZH integrals (and their gradients) into the block accumulators. */
static void eval_piece(const shg_piece *pc, vd X, vd Y, vd Z, int N, int with_grad,
                       const double *P0tab, const double *dP0tab, const recur_consts *kc,
                       edge_cache *ec, vd *accv, vd *accg) {
    const int E = pc->count;
    const double *V = pc->verts;
    const vd nx = v_set1(pc->normal[0]), ny = v_set1(pc->normal[1]), nz = v_set1(pc->normal[2]);
    const vd zero = v_set1(0.0), one = v_set1(1.0);

    /* Signed height above the plane, positive on the emitting side. */
    vd hs = v_fma(v_sub(X, v_set1(V[0])), nx,
                  v_fma(v_sub(Y, v_set1(V[1])), ny, v_mul(v_sub(Z, v_set1(V[2])), nz)));
    vmask valid = pc->two_sided ? v_ne(hs, zero) : v_gt(hs, zero);
    for (int i = 0; i < E; i++) {
        vd dx = v_sub(v_set1(V[3 * i]), X), dy = v_sub(v_set1(V[3 * i + 1]), Y),
           dz = v_sub(v_set1(V[3 * i + 2]), Z);
        vd r2 = v_fma(dx, dx, v_fma(dy, dy, v_mul(dz, dz)));
        valid = m_and(valid, v_gt(r2, v_set1(1e-300)));
    }
    if (!m_any(valid)) return;
    /* Lanes that get nothing from this light are moved to a benign point in
     * front of it, so that no NaN can arise; their weight below is 0. */
    {
        const vd off = v_set1(pc->safe_offset);
        X = v_sel(valid, X, v_fma(nx, off, v_set1(V[0])));
        Y = v_sel(valid, Y, v_fma(ny, off, v_set1(V[1])));
        Z = v_sel(valid, Z, v_fma(nz, off, v_set1(V[2])));
        hs = v_sel(valid, hs, off);
    }
    /* The boundary formulas need the order in which the arc normals point
     * into the projected polygon: the stored order iff x is on the side
     * opposite to the normal. The other order only flips the sign of every
     * integral (arc normals flip, arc integrals do not), so instead of
     * reversing lanes individually the result is multiplied by sigma. */
    const vd sigma = v_sel(valid, v_sel(v_lt(hs, zero), one, v_set1(-1.0)), zero);
    const vd h = v_abs(hs);

    for (int i = 0; i < E; i++) {
        vd dx = v_sub(v_set1(V[3 * i]), X), dy = v_sub(v_set1(V[3 * i + 1]), Y),
           dz = v_sub(v_set1(V[3 * i + 2]), Z);
        vd r2 = v_fma(dx, dx, v_fma(dy, dy, v_mul(dz, dz)));
        vd inv = v_div(one, v_sqrt(r2));
        ec->ox[i] = v_mul(dx, inv);
        ec->oy[i] = v_mul(dy, inv);
        ec->oz[i] = v_mul(dz, inv);
        ec->ip[i] = inv; /* n_hat.o / h = 1/r on a planar light */
        ec->r[i] = v_mul(r2, inv);
    }
    for (int e = 0; e < E; e++) {
        const int j = e + 1 == E ? 0 : e + 1;
        vd ux = v_sub(ec->ox[j], ec->ox[e]), uy = v_sub(ec->oy[j], ec->oy[e]),
           uz = v_sub(ec->oz[j], ec->oz[e]);
        /* o_e x o_j = o_e x (o_j - o_e): relative accuracy even for tiny arcs. */
        vd cx = v_fnma(ec->oz[e], uy, v_mul(ec->oy[e], uz));
        vd cy = v_fnma(ec->ox[e], uz, v_mul(ec->oz[e], ux));
        vd cz = v_fnma(ec->oy[e], ux, v_mul(ec->ox[e], uy));
        vd s = v_sqrt(v_fma(cx, cx, v_fma(cy, cy, v_mul(cz, cz))));
        vd c = v_fma(ec->ox[e], ec->ox[j], v_fma(ec->oy[e], ec->oy[j], v_mul(ec->oz[e], ec->oz[j])));
        vmask ok = v_gt(s, v_set1(SHG_EDGE_TINY));
        vd inv_s = v_div(one, v_sel(ok, s, one));
        vd mx = v_sel(ok, v_mul(cx, inv_s), zero), my = v_sel(ok, v_mul(cy, inv_s), zero),
           mz = v_sel(ok, v_mul(cz, inv_s), zero);
        vd tx = v_fnma(mz, ec->oy[e], v_mul(my, ec->oz[e]));
        vd ty = v_fnma(mx, ec->oz[e], v_mul(mz, ec->ox[e]));
        vd tz = v_fnma(my, ec->ox[e], v_mul(mx, ec->oy[e]));
        ec->mx[e] = mx; ec->my[e] = my; ec->mz[e] = mz;
        ec->tx[e] = tx; ec->ty[e] = ty; ec->tz[e] = tz;
        ec->gam[e] = v_atan2(s, c);
        ec->sg[e] = s;
        ec->cg[e] = c;
        ec->omc[e] = v_sel(v_gt(c, zero), v_div(v_mul(s, s), v_add(one, c)), v_sub(one, c));
    }
    /* Solid angle, Van Oosterom-Strackee fan from vertex 0, with the
     * determinant formed from differences to o_0 (relative accuracy). */
    vd omega = zero;
    for (int k = 1; k + 1 < E; k++) {
        vd ux = v_sub(ec->ox[k], ec->ox[0]), uy = v_sub(ec->oy[k], ec->oy[0]), uz = v_sub(ec->oz[k], ec->oz[0]);
        vd wx = v_sub(ec->ox[k + 1], ec->ox[0]), wy = v_sub(ec->oy[k + 1], ec->oy[0]),
           wz = v_sub(ec->oz[k + 1], ec->oz[0]);
        vd cx = v_fnma(uz, wy, v_mul(uy, wz)), cy = v_fnma(ux, wz, v_mul(uz, wx)),
           cz = v_fnma(uy, wx, v_mul(ux, wy));
        vd det = v_fma(ec->ox[0], cx, v_fma(ec->oy[0], cy, v_mul(ec->oz[0], cz)));
        vd d0k = v_fma(ec->ox[0], ec->ox[k], v_fma(ec->oy[0], ec->oy[k], v_mul(ec->oz[0], ec->oz[k])));
        vd d0k1 = v_fma(ec->ox[0], ec->ox[k + 1],
                        v_fma(ec->oy[0], ec->oy[k + 1], v_mul(ec->oz[0], ec->oz[k + 1])));
        vd den = v_add(v_add(one, d0k), v_add(ec->cg[k], d0k1));
        omega = v_fma(v_set1(2.0), v_atan2(det, den), omega);
    }

    vd rmin = ec->r[0];
    for (int i = 1; i < E; i++) rmin = v_min(rmin, ec->r[i]);
    /* Close to the plane, a point over a fan diagonal (from vertex 0) makes
     * both atan2 arguments of two fan triangles O(h): error eps*r/h. There
     * the fan is taken from the foot point instead (the direction n_hat,
     * which lies in the plane's own decomposition), whose terms stay O(1)
     * unless the point is on an edge line, which is singular anyway. */
    const vmask near_plane = m_and(valid, v_lt(h, v_mul(v_set1(SHG_FOOT_FAN_H), rmin)));
    if (m_any(near_plane)) {
        const vd fx = v_sel(v_gt(hs, zero), v_neg(nx), nx), fy = v_sel(v_gt(hs, zero), v_neg(ny), ny),
                 fz = v_sel(v_gt(hs, zero), v_neg(nz), nz);
        vd omega_foot = zero;
        for (int e = 0; e < E; e++) {
            const int j = e + 1 == E ? 0 : e + 1;
            const vd det = v_mul(ec->sg[e], v_fma(fx, ec->mx[e], v_fma(fy, ec->my[e], v_mul(fz, ec->mz[e]))));
            const vd den = v_add(v_add(one, ec->cg[e]), v_mul(h, v_add(ec->ip[e], ec->ip[j])));
            omega_foot = v_fma(v_set1(2.0), v_atan2(det, den), omega_foot);
        }
        omega = v_sel(near_plane, omega_foot, omega);
    }

    /* Points within ~1e-7 of the light's plane, outside its footprint, see
     * a sliver whose boundary sums cancel from O(gamma) to O(h): relative
     * error eps*r/h there. But L vanishes on the plane outside the footprint
     * and is smooth in h, so L = hs * (n . grad L) + O(h^2): the (accurate)
     * gradient gives L to a relative O(h/rho) <= ~1e-7 where the boundary
     * sums would lose everything. Such lanes are "thin"; the test bounds
     * h/rho both far from the light (h vs the nearest vertex) and near an
     * edge (the sliver's solid angle is ~2h/rho there). */
    const vmask thin = m_and(valid, m_and(v_le(h, v_mul(v_set1(SHG_THIN_H), rmin)),
                                          v_le(v_abs(omega), v_set1(SHG_THIN_OMEGA))));
    const int any_thin = m_any(thin);
    const int need_grad = with_grad || any_thin;
    if (need_grad) {
        for (int e = 0; e < E; e++) {
            const int j = e + 1 == E ? 0 : e + 1;
            const vd inv_s = v_div(one, v_sel(v_gt(ec->sg[e], v_set1(SHG_EDGE_TINY)), ec->sg[e], one));
            /* q = (n_hat.t)/h, the height rate along the arc per unit height.
             * With t = (o_j - c o_e)/s and n_hat.o = h/r it is
             * (1/r_j - c/r_e)/s, whose difference is rewritten so that no
             * O(1) terms cancel for short arcs and no 1/h appears near the
             * light plane: 1/r_j - c/r_e = (r_e - r_j)/(r_e r_j) + (1-c)/r_e,
             * r_e - r_j = (p_e - p_j).(d_e + d_j)/(r_e + r_j). */
            const vd ex = v_set1(V[3 * e] - V[3 * j]), ey = v_set1(V[3 * e + 1] - V[3 * j + 1]),
                     ez = v_set1(V[3 * e + 2] - V[3 * j + 2]);
            const vd sx = v_fma(ec->ox[e], ec->r[e], v_mul(ec->ox[j], ec->r[j]));
            const vd sy = v_fma(ec->oy[e], ec->r[e], v_mul(ec->oy[j], ec->r[j]));
            const vd sz = v_fma(ec->oz[e], ec->r[e], v_mul(ec->oz[j], ec->r[j]));
            const vd dr = v_div(v_fma(ex, sx, v_fma(ey, sy, v_mul(ez, sz))), v_add(ec->r[e], ec->r[j]));
            const vd diff = v_fma(v_mul(dr, ec->ip[e]), ec->ip[j], v_mul(ec->omc[e], ec->ip[e]));
            ec->q[e] = v_mul(diff, inv_s);
        }
    }

    const vd rgb[3] = {v_mul(sigma, v_set1(pc->rgb[0])), v_mul(sigma, v_set1(pc->rgb[1])),
                       v_mul(sigma, v_set1(pc->rgb[2]))};
    const int nsteps = need_grad ? N : N - 2;
    const int nP = N > 2 ? N : 2; /* Legendre values P_0..P_{nP} at arc ends */
    vd Pfirst[SHG_MAX_BANDS + 2], PbufA[SHG_MAX_BANDS + 2], PbufB[SHG_MAX_BANDS + 2];
    vd T[SHG_MAX_BANDS], G[SHG_MAX_BANDS][3], S[SHG_MAX_BANDS];

    for (int d = 0; d < 2 * N - 1; d++) {
        const vd wx = v_set1(shg_lobes[d][0]), wy = v_set1(shg_lobes[d][1]), wz = v_set1(shg_lobes[d][2]);
        for (int n = 0; n < N; n++) {
            T[n] = zero;
            G[n][0] = zero; G[n][1] = zero; G[n][2] = zero;
        }
        legendre_column(v_fma(wx, ec->ox[0], v_fma(wy, ec->oy[0], v_mul(wz, ec->oz[0]))), nP, kc, Pfirst);
        vd *Pcur = Pfirst;
        for (int e = 0; e < E; e++) {
            const int j = e + 1 == E ? 0 : e + 1;
            vd *Pnext = Pfirst;
            if (j != 0) {
                Pnext = Pcur == PbufA ? PbufB : PbufA;
                legendre_column(v_fma(wx, ec->ox[j], v_fma(wy, ec->oy[j], v_mul(wz, ec->oz[j]))), nP, kc, Pnext);
            }
            const vd a = Pcur[1], z1 = Pnext[1];
            const vd b = v_fma(wx, ec->tx[e], v_fma(wy, ec->ty[e], v_mul(wz, ec->tz[e])));
            const vd c = v_fma(wx, ec->mx[e], v_fma(wy, ec->my[e], v_mul(wz, ec->mz[e])));
            const vd s = ec->sg[e], omc = ec->omc[e], gam = ec->gam[e];
            const vd c2 = v_mul(c, c);
            const vd dz = v_fnma(a, omc, v_mul(b, s));        /* z(gamma) - z(0) */
            const vd ndzp = v_fma(a, s, v_mul(b, omc));        /* z'(0) - z'(gamma) */
            vd Bm2 = gam, Bm1 = v_fma(a, s, v_mul(b, omc));    /* B_0, B_1 */
            vd Dm2 = zero, Dm1 = gam;                          /* D_0, D_1 */
            vd dPm2 = zero, dPm1 = dz;                         /* dP_0, dP_1 */
            T[0] = v_fma(c, Bm2, T[0]);
            if (N > 2) T[1] = v_fma(c, Bm1, T[1]);

            vd uwp = zero, uwq = zero, g0 = zero, g1 = zero, g2 = zero;
            vmask guard = v_lt(zero, zero);
            int any_guard = 0;
            const vd mx = ec->mx[e], my = ec->my[e], mz = ec->mz[e];
            if (need_grad) {
                const vd pt = ec->ip[e], qt = ec->q[e];
                const vd r2 = v_fma(a, a, v_mul(b, b));
                vd inv_r2;
                guard = v_lt(r2, v_set1(SHG_RHO2_GUARD));
                any_guard = m_any(guard);
                inv_r2 = v_div(one, v_sel(guard, one, r2));
                /* Both carry 1/rho^2 so that each band's edge term is two products. */
                uwp = v_mul(v_fma(pt, a, v_mul(qt, b)), inv_r2);
                uwq = v_mul(v_fnma(qt, a, v_mul(pt, b)), inv_r2);
                if (any_guard) {
                    /* G_k = int z^k (n_hat.o)/h dphi, k = 0..2, for the series
                     * P_l(z) ~ P_l(0) + P_l'(0) z + P_l''(0) z^2 / 2. */
                    const vd half = v_set1(0.5), third = v_set1(1.0 / 3.0);
                    const vd s2 = v_mul(s, s), s3 = v_mul(s2, s);
                    const vd cgam = ec->cg[e];
                    const vd sc_ = v_mul(s, cgam);
                    const vd c3 = v_mul(cgam, v_mul(cgam, cgam));
                    const vd Icc = v_mul(half, v_add(gam, sc_)), Iss = v_mul(half, v_sub(gam, sc_));
                    const vd Ics = v_mul(half, s2);
                    const vd Iccc = v_fnma(s3, third, s), Iccs = v_mul(v_sub(one, c3), third);
                    const vd Icss = v_mul(s3, third), Isss = v_sub(omc, Iccs);
                    g0 = v_fma(pt, s, v_mul(qt, omc));
                    g1 = v_fma(v_mul(a, pt), Icc, v_fma(v_fma(a, qt, v_mul(b, pt)), Ics, v_mul(v_mul(b, qt), Iss)));
                    const vd a2 = v_mul(a, a), ab2 = v_mul(v_set1(2.0), v_mul(a, b)), b2 = v_mul(b, b);
                    g2 = v_fma(pt, v_fma(a2, Iccc, v_fma(ab2, Iccs, v_mul(b2, Icss))),
                               v_mul(qt, v_fma(a2, Iccs, v_fma(ab2, Icss, v_mul(b2, Isss)))));
                }
                vd El = v_fma(uwp, Bm1, v_mul(uwq, dz)); /* l = 0: C_0 = B_1, dQ_0 = dz */
                if (any_guard) El = v_sel(guard, v_fma(v_set1(P0tab[0]), g0, v_mul(v_set1(dP0tab[0]), g1)), El);
                G[0][0] = v_fma(mx, El, G[0][0]);
                G[0][1] = v_fma(my, El, G[0][1]);
                G[0][2] = v_fma(mz, El, G[0][2]);
            }
            /* Ct = n C_{n-1} and the gradient's edge term is carried as
             * n E_{n-1}: the 1/n is applied once per band after the edges. */
            for (int n = 2; n <= nsteps; n++) {
                const vd vn1 = v_set1(kc->nm1[n]), v2n1 = v_set1(kc->tnm1[n]);
                const vd k2 = v_set1(kc->bon_b[n]);
                const vd Ct = v_fma(vn1, Bm2, v_fnma(c2, Dm1, v_fnma(b, dPm1, v_mul(ndzp, Pnext[n - 1]))));
                const vd Bn = v_fnma(k2, Bm2, v_mul(v_set1(kc->b_from_ct[n]), Ct));
                const vd Dn = v_fma(v2n1, Bm1, Dm2);
                const vd dPn = v_fnma(k2, dPm2, v_mul(v_set1(kc->bon_a[n]), v_fma(z1, dPm1, v_mul(dz, Pcur[n - 1]))));
                if (n <= N - 2) T[n] = v_fma(c, Bn, T[n]);
                if (need_grad) {
                    const int l = n - 1;
                    vd El = v_fma(uwp, Ct, v_mul(uwq, v_mul(v_sub(dPn, dPm2), v_set1(kc->dq[n]))));
                    if (any_guard) {
                        const double p0 = P0tab[l], dp0 = dP0tab[l], ddp0 = -(double)l * (l + 1) * p0;
                        vd ser = v_fma(v_set1(p0), g0, v_fma(v_set1(dp0), g1, v_mul(v_set1(0.5 * ddp0), g2)));
                        El = v_sel(guard, v_mul(v_set1((double)n), ser), El);
                    }
                    G[l][0] = v_fma(mx, El, G[l][0]);
                    G[l][1] = v_fma(my, El, G[l][1]);
                    G[l][2] = v_fma(mz, El, G[l][2]);
                }
                Bm2 = Bm1; Bm1 = Bn;
                Dm2 = Dm1; Dm1 = Dn;
                dPm2 = dPm1; dPm1 = dPn;
            }
            Pcur = Pnext;
        }
        if (need_grad)
            for (int l = 1; l < N; l++) {
                const vd inv = v_set1(kc->inv_np1[l]);
                G[l][0] = v_mul(G[l][0], inv);
                G[l][1] = v_mul(G[l][1], inv);
                G[l][2] = v_mul(G[l][2], inv);
            }
        /* Surface integrals S_l(w_d) from the boundary sums (MATH.md 2.4). */
        S[0] = omega;
        if (N > 1) S[1] = v_mul(v_set1(0.5), T[0]);
        for (int n = 2; n < N; n++)
            S[n] = v_fma(v_set1(kc->s_a[n]), T[n - 1], v_mul(v_set1(kc->s_b[n]), S[n - 2]));
        if (any_thin)
            for (int l = 0; l < N; l++)
                S[l] = v_sel(thin, v_mul(hs, v_fma(nx, G[l][0], v_fma(ny, G[l][1], v_mul(nz, G[l][2])))), S[l]);
        /* Band l reads lobes 0..2l, so lobe d feeds bands l >= ceil(d/2). */
        for (int l = (d + 1) / 2; l < N; l++) {
            const int slot = l * l + d;
            vd *av = accv + 3 * slot;
            for (int ch = 0; ch < 3; ch++) av[ch] = v_fma(rgb[ch], S[l], av[ch]);
            if (with_grad) {
                vd *ag = accg + 9 * slot;
                for (int ch = 0; ch < 3; ch++) {
                    ag[3 * ch + 0] = v_fma(rgb[ch], G[l][0], ag[3 * ch + 0]);
                    ag[3 * ch + 1] = v_fma(rgb[ch], G[l][1], ag[3 * ch + 1]);
                    ag[3 * ch + 2] = v_fma(rgb[ch], G[l][2], ag[3 * ch + 2]);
                }
            }
        }
    }
}

#include "sphere_impl.h"

/* One lane group's coefficient `coef` of channel ch (values in out[lane]) to
 * the destination: block `b` (0 value, 1..3 gradient) of the node layout, or
 * the public coefficient / gradient arrays (b = 1 + xyz). */
SHG_INLINE void emit_lanes(const shg_eval_dest *dst, size_t first, int nlanes, int nc, int coef, int ch, int b,
                           const double *out) {
    if (dst->nodes) {
        double *base = dst->nodes + first * dst->node_stride + (size_t)b * dst->block_stride + (size_t)(ch * nc + coef);
        double *st = dst->stats;
        for (int k = 0; k < nlanes; k++) {
            double *q = base + (size_t)k * dst->node_stride;
            const double old = *q, v = dst->accumulate ? old + out[k] : out[k];
            *q = v;
            if (b == 0 && st) {
                const double ao = old < 0 ? -old : old, ad = out[k] < 0 ? -out[k] : out[k], an = v < 0 ? -v : v;
                if (ao > st[0]) st[0] = ao;
                if (ad > st[1]) st[1] = ad;
                if (an > st[2]) st[2] = an;
            }
        }
        return;
    }
    if (b == 0)
        for (int k = 0; k < nlanes; k++) dst->coeffs[((first + k) * nc + coef) * 3 + ch] = out[k];
    else
        for (int k = 0; k < nlanes; k++) dst->grads[(((first + k) * nc + coef) * 3 + ch) * 3 + (b - 1)] = out[k];
}

/* A colour factor's lane values to fac_nodes (stored, never added: it is this call's change). */
SHG_INLINE void emit_factor(const shg_eval_dest *dst, size_t first, int nlanes, int nc, int coef, int j, int b,
                            const double *out) {
    double *base = dst->fac_nodes + first * dst->fac_node_stride + (size_t)b * dst->block_stride + (size_t)(j * nc + coef);
    for (int k = 0; k < nlanes; k++) base[(size_t)k * dst->fac_node_stride] = out[k];
}

/* One row of band l's ZH -> SH matrix (a, its w entries) applied to the band's lights'
 * sums (v: [d][channel] values, g: [d][channel][axis] gradients), for nf channels and
 * (with_grad) the three gradient blocks: sums[b][j], each summed over d ascending from
 * zero with one fused multiply-add per term. nf and with_grad are constants at every
 * call, so the channel and block loops unroll around the d loop. */
SHG_INLINE void zh_row(const double *a, int w, const vd *v, const vd *g, const int nf, const int with_grad,
                       vd sums[4][3]) {
    for (int b = 0; b < 4; b++)
        for (int j = 0; j < 3; j++) sums[b][j] = v_set1(0.0);
    for (int d = 0; d < w; d++) {
        const vd ad = v_set1(a[d]);
        for (int j = 0; j < nf; j++) sums[0][j] = v_fma(ad, v[3 * d + j], sums[0][j]);
        if (with_grad)
            for (int j = 0; j < nf; j++)
                for (int x = 0; x < 3; x++) sums[1 + x][j] = v_fma(ad, g[9 * d + 3 * j + x], sums[1 + x][j]);
    }
}

/* A lane group's staged blocks (stage: per lane, 4 blocks of 3*N*N values in the node
 * block layout) to the node rows, VW values at a time: stored, or added (old + new,
 * the same rounding as one at a time), with block 0's stats (max |old|, |added|, |new|;
 * a NaN never raises them, as emit_lanes). */
static void flush_stage(const shg_eval_dest *dst, size_t first, int nlanes, int nc, int blocks,
                        const double *stage) {
    const size_t n = 3 * (size_t)nc;
    double *st = dst->stats;
    for (int k = 0; k < nlanes; k++)
        for (int b = 0; b < blocks; b++) {
            double *q = dst->nodes + (first + (size_t)k) * dst->node_stride + (size_t)b * dst->block_stride;
            const double *x = stage + ((size_t)k * 4 + (size_t)b) * n;
            const int stats = b == 0 && st;
            vd mo = v_set1(0.0), md = v_set1(0.0), mn = v_set1(0.0);
            size_t i = 0;
            for (; i + VW <= n; i += VW) {
                const vd old = v_loadu(q + i), add = v_loadu(x + i), v = dst->accumulate ? v_add(old, add) : add;
                v_storeu(q + i, v);
                if (stats) { /* (the running max second: a NaN lane leaves it) */
                    mo = v_max(v_abs(old), mo);
                    md = v_max(v_abs(add), md);
                    mn = v_max(v_abs(v), mn);
                }
            }
            double lo[VW], ld[VW], ln[VW];
            v_storeu(lo, mo);
            v_storeu(ld, md);
            v_storeu(ln, mn);
            for (; i < n; i++) {
                const double old = q[i], v = dst->accumulate ? old + x[i] : x[i];
                q[i] = v;
                if (stats) {
                    const double ao = old < 0 ? -old : old, ad = x[i] < 0 ? -x[i] : x[i], an = v < 0 ? -v : v;
                    if (ao > lo[0]) lo[0] = ao;
                    if (ad > ld[0]) ld[0] = ad;
                    if (an > ln[0]) ln[0] = an;
                }
            }
            if (stats)
                for (int j = 0; j < VW; j++) {
                    if (lo[j] > st[0]) st[0] = lo[j];
                    if (ld[j] > st[1]) st[1] = ld[j];
                    if (ln[j] > st[2]) st[2] = ln[j];
                }
        }
}

static void eval_block(const struct shg_lightset *lights, const double *points, size_t n_points,
                       size_t first, int N, const shg_eval_dest *dst, double *acc) {
    const int with_grad = dst->with_grad;
    const int nc = N * N;
    vd *accv = (vd *)acc;
    vd *accg = accv + 3 * nc;
    edge_cache ec;
    _Alignas(64) double lane[3][VW];
    _Alignas(64) double out[VW];
    double P0tab[SHG_MAX_BANDS + 1], dP0tab[SHG_MAX_BANDS + 1];
    int nlanes = 0;
    const recur_consts kc = make_recur_consts();

    /* P_l(0) and P_l'(0), from Bonnet's recurrence and P_l' = l P_{l-1} + z P_{l-1}'. */
    P0tab[0] = 1.0; dP0tab[0] = 0.0;
    P0tab[1] = 0.0; dP0tab[1] = 1.0;
    for (int l = 2; l <= SHG_MAX_BANDS; l++) {
        P0tab[l] = -(l - 1.0) / l * P0tab[l - 2];
        dP0tab[l] = l * P0tab[l - 1];
    }

    for (int k = 0; k < VW; k++) {
        size_t idx = first + (size_t)k < n_points ? first + (size_t)k : n_points - 1;
        if (first + (size_t)k < n_points) nlanes++;
        lane[0][k] = points[3 * idx];
        lane[1][k] = points[3 * idx + 1];
        lane[2][k] = points[3 * idx + 2];
    }
    const vd X = v_load(lane[0]), Y = v_load(lane[1]), Z = v_load(lane[2]);
    const size_t nacc = (size_t)(with_grad ? 12 : 3) * (size_t)nc;
    for (size_t i = 0; i < nacc; i++) accv[i] = v_set1(0.0);

    for (size_t p = 0; p < lights->n_pieces; p++)
        eval_piece(&lights->pieces[p], X, Y, Z, N, with_grad, P0tab, dP0tab, &kc, &ec, accv, accg);
    for (size_t k = 0; k < lights->n_spheres; k++)
        if (lights->spheres[k].radius > 0.0)
            eval_sphere(&lights->spheres[k], &lights->sphere_consts, X, Y, Z, N, with_grad, &kc, accv, accg);

    /* ZH -> SH once per point, not per light (MATH.md 2.5). sq: the sums of squares
     * of what is emitted in band l, per block and channel (dst->sq_norms), kept in
     * registers and stored once per band. */
    vd sq[4][3];
    const int nf = dst->n_fac ? dst->n_fac : 3; /* the lights' channels in acc */
    /* node outputs: staged per lane (flush_stage), the scattered writes go to scratch */
    double *stage = dst->nodes ? acc + (size_t)nc * 12u * (size_t)VW : NULL;
    for (int l = 0; l < N; l++) {
        for (int b = 0; b < 4; b++)
            for (int ch = 0; ch < 3; ch++) sq[b][ch] = v_set1(0.0);
        const int w = 2 * l + 1;
        const double *A = shg_zh2sh_data + shg_zh2sh_offsets[l];
        for (int row = 0; row < w; row++) {
            const int coef = l * l + row;
            /* every block's coefficient in the lights' channels (factors: only n_fac of them) */
            vd sums[4][3];
            switch ((nf == 1 ? 0 : nf == 2 ? 1 : 2) + (with_grad ? 3 : 0)) {
            case 0: zh_row(A + row * w, w, accv + 3 * l * l, accg + 9 * l * l, 1, 0, sums); break;
            case 1: zh_row(A + row * w, w, accv + 3 * l * l, accg + 9 * l * l, 2, 0, sums); break;
            case 2: zh_row(A + row * w, w, accv + 3 * l * l, accg + 9 * l * l, 3, 0, sums); break;
            case 3: zh_row(A + row * w, w, accv + 3 * l * l, accg + 9 * l * l, 1, 1, sums); break;
            case 4: zh_row(A + row * w, w, accv + 3 * l * l, accg + 9 * l * l, 2, 1, sums); break;
            default: zh_row(A + row * w, w, accv + 3 * l * l, accg + 9 * l * l, 3, 1, sums); break;
            }
            for (int b = 0; b < (with_grad ? 4 : 1); b++) {
                const vd *sum = sums[b];
                if (dst->n_fac)
                    for (int j = 0; j < nf; j++) {
                        v_store(out, sum[j]);
                        emit_factor(dst, first, nlanes, nc, coef, j, b, out);
                    }
                for (int ch = 0; ch < 3; ch++) {
                    vd v = sum[ch < nf ? ch : 0];
                    if (dst->n_fac) {
                        v = v_mul(v_set1(dst->mix[ch * nf]), sum[0]);
                        for (int j = 1; j < nf; j++) v = v_fma(v_set1(dst->mix[ch * nf + j]), sum[j], v);
                    }
                    v_store(out, v);
                    sq[b][ch] = v_fma(v, v, sq[b][ch]);
                    if (stage) {
                        double *at = stage + ((size_t)b * 3 + (size_t)ch) * (size_t)nc + (size_t)coef;
                        for (int k = 0; k < VW; k++) at[(size_t)k * 12u * (size_t)nc] = out[k];
                    } else
                        emit_lanes(dst, first, nlanes, nc, coef, ch, b, out);
                }
            }
        }
        if (dst->nodes && dst->sq_norms)
            for (int b = 0; b < (with_grad ? 4 : 1); b++)
                for (int ch = 0; ch < 3; ch++) {
                    v_store(out, sq[b][ch]);
                    for (int k = 0; k < nlanes; k++)
                        dst->sq_norms[(((first + (size_t)k) * 4 + (size_t)b) * 3 + (size_t)ch) * (size_t)N + (size_t)l] +=
                            out[k];
                }
    }
    if (stage) flush_stage(dst, first, nlanes, nc, with_grad ? 4 : 1, stage);
}
