/*
 * sphere_impl.h - sphere lights for the kernel (included by kernel_impl.h,
 * written against the same vector vocabulary, SIMD across points).
 *
 * A sphere's incident radiance is zonal about w = (c - x)/d, d = |c - x|, so
 * by Funk-Hecke lobe a_j's ZH integral of band l is
 *     S_lj = L g_l P_l(a_j . w),   g_l = 2 pi int f(t) P_l(t) dt
 * for the zonal profile f(t) of t = w . omega, and
 *     grad S_lj = L [ -(dg_l/dd) P_l(a_j.w) w - g_l P_l'(a_j.w) (a_j - (a_j.w) w) / d ]
 * (grad d = -w, grad w = -(I - w w^T)/d). With s = r/d:
 *   hard (soft = 0): f = 1 on the cap sin(alpha) = s, mu = cos(alpha) = sqrt((1-s)(1+s)):
 *     g_l = 2 pi I_l(mu), I_l = int_mu^1 P_l = (P_{l-1}(mu) - P_{l+1}(mu))/(2l+1) (I_0 = 1 - mu),
 *     -(dg_l/dd) = 2 pi P_l(mu) s^2 / (d mu);
 *     d <= r (and r/d rounding to 1): inside, g_0 = 4 pi, g_l = 0 otherwise, no gradient;
 *   soft (soft = 1): f = 1/t on the cap tan(beta) = s, mu = cos(beta) = 1/sqrt(1 + s^2):
 *     g_l = 2 pi J_l(mu), J_l = int_mu^1 P_l(t)/t dt: J_0 = log1p(s^2)/2, J_1 = 1 - mu,
 *     J_{l+1} = ((2l+1) I_l - l J_{l-1})/(l+1)  (from (2l+1) t P_l = (l+1) P_{l+1} + l P_{l-1}),
 *     -(dg_l/dd) = 2 pi P_l(mu) s^2 mu^2 / d.
 * Precision: eps = 1 - mu is formed without cancellation (s^2/(1 + mu), resp.
 * s^2/(q (q + 1)), q = sqrt(1 + s^2)); for eps < SHG_SPHERE_SERIES_EPS the
 * cap integrals come from their exact polynomial in eps (the numpy reference's
 * series, shgrad_addon/core/sphere_light.py), so tiny spheres keep relative
 * accuracy; the J recurrence damps errors (factor l/(l+1)) and cancels at most
 * a factor ~2 (checked against mpmath from s = 1e-9 to 1e6).
 * Lanes that get nothing (d^2 <= 1e-300, i.e. at the centre) are moved to
 * benign values and weighted 0, as eval_piece does.
 *
 * Spot lights (sp->cone): the sphere times Cycles' spot attenuation at the
 * direction from the centre, a = smoothstep((z - cos_half) smooth), z = -q_z/|q|,
 * q = M (x - c) (kernel/light/spot.h evaluates it per point of the light's disk:
 * the difference is O(r/d)). With p = M (c - x) = -q, z = p_z/|p| and
 *     grad z = -M^T (e_z - ph ph_z)/|p|,  ph = p/|p|   (= -M^T (e_z/|q| - q q_z/|q|^3)),
 *     grad a = 6 u (1 - u) smooth grad z  for u = (z - cos_half) smooth in (0, 1), else 0,
 * and the lane's sums become a S (F, H, K scaled by a), gradient a grad S + S grad a
 * (the second term only in blocks where some lane is on the smooth edge). A hard
 * edge (SHG_CONE_HARD) is a = [z > cos_half], grad a = 0. Inside a hard sphere
 * (the `inside` lanes) a = 1, as Cycles (no attenuation when d <= r). Lanes with
 * |p|^2 <= 1e-300 (at the centre, or in a singular M's null space) get a = 0. A
 * block where no lane gets light (a = 0, not inside) returns before the cap work.
 */
#ifndef SHG_SPHERE_IMPL_H
#define SHG_SPHERE_IMPL_H

#include <math.h>

/* Below this 1 - cos the cap integrals use the series (sphere_light.py's _SERIES_EPS). */
#define SHG_SPHERE_SERIES_EPS 1e-2
/* Receivers with d^2 below this see no light from the sphere (unless inside a hard one). */
#define SHG_SPHERE_D2_MIN 1e-300
#define SHG_TWO_PI 6.28318530717958648
#define SHG_FOUR_PI 12.5663706143591730

/* I_l(1 - eps) for l = 0..lmax from the polynomial, into I (lanes where eps is small). */
static inline void sphere_series(vd eps, int lmax, const shg_sphere_consts *sc, vd *I) {
    for (int l = 0; l <= lmax; l++) {
        const double *a = sc->series[l];
        vd acc = v_set1(a[l]);
        for (int k = l - 1; k >= 0; k--) acc = v_fma(acc, eps, v_set1(a[k]));
        I[l] = v_mul(acc, eps);
    }
}

/* The lobe loop of eval_sphere: lobe a_j's band-l sums L F_l P_l(a_j.w) (and
 * gradients -L (beta a_j - alpha w), beta = K_l P_l', alpha = H_l P_l + beta a_j.w)
 * into accv / accg. edge (a spot's smooth edge): plus L Fu_l P_l grad a, Fu the
 * unattenuated F. with_grad and edge are constants at every call. */
SHG_INLINE void sphere_lobes(const vd *F, const vd *H, const vd *K, const vd *Fu, const vd ga[3], vd wx, vd wy,
                             vd wz, int N, const int with_grad, const int edge, const double rgb[3],
                             const recur_consts *kc, vd *accv, vd *accg) {
    const vd zero = v_set1(0.0), one = v_set1(1.0);
    const vd c0 = v_set1(rgb[0]), c1 = v_set1(rgb[1]), c2 = v_set1(rgb[2]);
    vd P[SHG_MAX_BANDS + 2], dP[SHG_MAX_BANDS + 1];
    for (int dl = 0; dl < 2 * N - 1; dl++) {
        const double ax = shg_lobes[dl][0], ay = shg_lobes[dl][1], az = shg_lobes[dl][2];
        const vd z = v_fma(v_set1(ax), wx, v_fma(v_set1(ay), wy, v_mul(v_set1(az), wz)));
        legendre_column(z, N > 1 ? N - 1 : 1, kc, P);
        if (with_grad) {
            /* P_l' = P_{l-2}' + (2l - 1) P_{l-1} */
            dP[0] = zero;
            if (N > 1) dP[1] = one;
            for (int l = 2; l < N; l++) dP[l] = v_fma(v_set1(kc->tnm1[l]), P[l - 1], dP[l - 2]);
        }
        /* Band l reads lobes 0..2l, so lobe dl feeds bands l >= ceil(dl/2). */
        for (int l = (dl + 1) / 2; l < N; l++) {
            const int slot = l * l + dl;
            vd *av = accv + 3 * slot;
            const vd val = v_mul(F[l], P[l]);
            av[0] = v_fma(c0, val, av[0]);
            av[1] = v_fma(c1, val, av[1]);
            av[2] = v_fma(c2, val, av[2]);
            if (with_grad) {
                const vd beta = v_mul(K[l], dP[l]);
                const vd alpha = v_fma(H[l], P[l], v_mul(beta, z));
                vd gx, gy, gz;
                if (edge) {
                    const vd vu = v_mul(Fu[l], P[l]);
                    gx = v_fnma(beta, v_set1(ax), v_fma(alpha, wx, v_mul(vu, ga[0])));
                    gy = v_fnma(beta, v_set1(ay), v_fma(alpha, wy, v_mul(vu, ga[1])));
                    gz = v_fnma(beta, v_set1(az), v_fma(alpha, wz, v_mul(vu, ga[2])));
                } else {
                    gx = v_fnma(beta, v_set1(ax), v_mul(alpha, wx));
                    gy = v_fnma(beta, v_set1(ay), v_mul(alpha, wy));
                    gz = v_fnma(beta, v_set1(az), v_mul(alpha, wz));
                }
                vd *ag = accg + 9 * slot;
                ag[0] = v_fma(c0, gx, ag[0]);
                ag[1] = v_fma(c0, gy, ag[1]);
                ag[2] = v_fma(c0, gz, ag[2]);
                ag[3] = v_fma(c1, gx, ag[3]);
                ag[4] = v_fma(c1, gy, ag[4]);
                ag[5] = v_fma(c1, gz, ag[5]);
                ag[6] = v_fma(c2, gx, ag[6]);
                ag[7] = v_fma(c2, gy, ag[7]);
                ag[8] = v_fma(c2, gz, ag[8]);
            }
        }
    }
}

/* A spot's attenuation a (*ca) and, with_grad, grad a (ga) at the block's lanes
 * (v = c - x); returns whether some lane's grad a is nonzero (the smooth edge). */
static int spot_cone(const shg_sphere *sp, vd vx, vd vy, vd vz, int with_grad, vd *ca, vd ga[3]) {
    const vd zero = v_set1(0.0), one = v_set1(1.0);
    const double *m = sp->m;
    const vd px = v_fma(v_set1(m[0]), vx, v_fma(v_set1(m[1]), vy, v_mul(v_set1(m[2]), vz)));
    const vd py = v_fma(v_set1(m[3]), vx, v_fma(v_set1(m[4]), vy, v_mul(v_set1(m[5]), vz)));
    const vd pz = v_fma(v_set1(m[6]), vx, v_fma(v_set1(m[7]), vy, v_mul(v_set1(m[8]), vz)));
    const vd p2 = v_fma(pz, pz, v_fma(px, px, v_mul(py, py)));
    const vmask pok = v_gt(p2, v_set1(SHG_SPHERE_D2_MIN));
    const vd inv_p = v_div(one, v_sqrt(v_sel(pok, p2, one)));
    const vd z = v_mul(pz, inv_p);
    ga[0] = ga[1] = ga[2] = zero;
    if (sp->cone == SHG_CONE_HARD) {
        *ca = v_sel(m_and(pok, v_gt(z, v_set1(sp->cos_half))), one, zero);
        return 0;
    }
    const vd smooth = v_set1(sp->smooth);
    const vd u = v_min(v_max(v_mul(v_sub(z, v_set1(sp->cos_half)), smooth), zero), one);
    *ca = v_sel(pok, v_mul(v_mul(u, u), v_fnma(v_set1(2.0), u, v_set1(3.0))), zero);
    const vmask on_edge = m_and(pok, m_and(v_gt(u, zero), v_lt(u, one)));
    if (!with_grad || !m_any(on_edge)) return 0;
    /* grad a = -6 u (1 - u) smooth M^T t, t = (e_z - ph ph_z)/|p|, from the unit ph (every
     * factor below is bounded: |t| <= 1/|p| < 1e150, |grad a| < 1e251, no inf, no NaN) */
    const vd fac = v_sel(on_edge, v_mul(v_mul(v_set1(-6.0), u), v_mul(v_sub(one, u), smooth)), zero);
    const vd hx = v_mul(px, inv_p), hy = v_mul(py, inv_p), nzi = v_mul(v_mul(z, inv_p), v_set1(-1.0));
    const vd tx = v_mul(hx, nzi), ty = v_mul(hy, nzi);
    const vd tz = v_mul(v_fma(hx, hx, v_mul(hy, hy)), inv_p);
    for (int j = 0; j < 3; j++)
        ga[j] = v_mul(fac, v_fma(v_set1(m[j]), tx, v_fma(v_set1(m[3 + j]), ty, v_mul(v_set1(m[6 + j]), tz))));
    return 1;
}

/* Adds sphere sp's radiance-weighted ZH integrals (and gradients) of the block's
 * lanes into accv / accg (the layout eval_piece uses), times its spot attenuation. */
static void eval_sphere(const shg_sphere *sp, const shg_sphere_consts *sc, vd X, vd Y, vd Z, int N, int with_grad,
                        const recur_consts *kc, vd *accv, vd *accg) {
    const vd zero = v_set1(0.0), one = v_set1(1.0);
    const vd vx = v_sub(v_set1(sp->centre[0]), X), vy = v_sub(v_set1(sp->centre[1]), Y),
             vz = v_sub(v_set1(sp->centre[2]), Z);
    const vd d2 = v_fma(vx, vx, v_fma(vy, vy, v_mul(vz, vz)));
    const vd d = v_sqrt(d2), r = v_set1(sp->radius);
    const vmask dok = v_gt(d2, v_set1(SHG_SPHERE_D2_MIN));
    const vd ds = v_sel(dok, d, one);
    const vd inv_d = v_div(one, ds);
    const vd s_raw = v_mul(r, inv_d);
    vmask out, inside = v_lt(zero, zero);
    if (sp->soft) {
        out = dok;
    } else {
        /* (r/d rounding to 1 is inside too: the cap would be a hemisphere) */
        inside = m_or(v_le(d, r), m_andnot(v_lt(s_raw, one), dok));
        out = m_andnot(inside, dok);
    }
    if (!m_any(m_or(out, inside))) return;
    /* a spot's attenuation: 1 inside a hard sphere; nothing to do where no lane is lit */
    vd ca = one, ga[3] = {zero, zero, zero};
    int edge = 0;
    if (sp->cone != SHG_CONE_NONE) {
        edge = spot_cone(sp, vx, vy, vz, with_grad, &ca, ga);
        if (!m_any(m_or(m_and(out, v_gt(ca, zero)), inside))) return;
        ca = v_sel(inside, one, ca);
        if (edge)
            for (int j = 0; j < 3; j++) ga[j] = v_sel(inside, zero, ga[j]);
    }
    /* direction: benign (0, 0, 1) where there is none */
    const vd wx = v_sel(dok, v_mul(vx, inv_d), zero), wy = v_sel(dok, v_mul(vy, inv_d), zero),
             wz = v_sel(dok, v_mul(vz, inv_d), one);
    const vd s = v_sel(out, s_raw, zero);

    vd F[SHG_MAX_BANDS], H[SHG_MAX_BANDS], K[SHG_MAX_BANDS];
    vd Pm[SHG_MAX_BANDS + 2], I[SHG_MAX_BANDS + 1];
    vd mu, eps;
    vd hfac; /* -(dg_l/dd) = 2 pi P_l(mu) hfac */
    if (!sp->soft) {
        mu = v_sqrt(v_mul(v_sub(one, s), v_add(one, s)));
        const vd s2 = v_mul(s, s);
        eps = v_div(s2, v_add(one, mu));
        /* mu >= ~1.5e-8 in `out` lanes (s < 1), 1 elsewhere */
        hfac = v_div(v_mul(s2, inv_d), mu);
    } else {
        /* both branches without overflow: s <= 1 directly, s > 1 through t = 1/s */
        const vmask lo = v_le(s, one);
        const vd sl = v_sel(lo, s, one), t = v_div(one, v_sel(lo, one, s));
        const vd sl2 = v_mul(sl, sl), t2 = v_mul(t, t);
        const vd q = v_sqrt(v_add(one, sl2)), qt = v_sqrt(v_add(one, t2));
        mu = v_sel(lo, v_div(one, q), v_div(t, qt));
        eps = v_sel(lo, v_div(sl2, v_mul(q, v_add(q, one))), v_sub(one, mu));
        const vd sin2 = v_sel(lo, v_div(sl2, v_add(one, sl2)), v_div(one, v_add(one, t2)));
        hfac = v_mul(sin2, inv_d);
        /* J_0 = log(1/mu): log1p per lane (libm, the same on every path) */
        _Alignas(64) double a[VW], b[VW], j0[VW];
        v_store(a, sl2);
        v_store(b, t);
        for (int k = 0; k < VW; k++) /* (t == 1 exactly in the lanes of the s <= 1 branch) */
            j0[k] = b[k] == 1.0 ? 0.5 * log1p(a[k]) : 0.5 * log1p(b[k] * b[k]) - log(b[k]);
        F[0] = v_load(j0); /* J_l are kept in F until scaled below */
    }
    /* P_0..P_N at mu (Bonnet), the cap integrals I_l */
    const int lmax_I = sp->soft ? N - 2 : N - 1; /* the I_l used */
    legendre_column(mu, N > 1 ? N : 2, kc, Pm);
    if (lmax_I >= 0) {
        I[0] = eps;
        for (int l = 1; l <= lmax_I; l++) I[l] = v_mul(v_sub(Pm[l - 1], Pm[l + 1]), v_set1(sc->inv_2lp1[l]));
        const vmask small = v_lt(eps, v_set1(SHG_SPHERE_SERIES_EPS));
        if (m_any(small)) {
            vd Is[SHG_MAX_BANDS + 1];
            sphere_series(eps, lmax_I, sc, Is);
            for (int l = 0; l <= lmax_I; l++) I[l] = v_sel(small, Is[l], I[l]);
        }
    }
    const vd two_pi = v_set1(SHG_TWO_PI);
    if (sp->soft) {
        if (N > 1) F[1] = eps;
        for (int l = 1; l + 1 < N; l++)
            F[l + 1] = v_fnma(v_set1(sc->j_b[l]), F[l - 1], v_mul(v_set1(sc->j_a[l]), I[l]));
        for (int l = 0; l < N; l++) F[l] = v_sel(out, v_mul(two_pi, F[l]), zero);
    } else {
        for (int l = 0; l < N; l++) F[l] = v_sel(out, v_mul(two_pi, I[l]), zero);
        F[0] = v_sel(inside, v_set1(SHG_FOUR_PI), F[0]);
    }
    vd Fu[SHG_MAX_BANDS];
    if (sp->cone != SHG_CONE_NONE)
        for (int l = 0; l < N; l++) {
            if (edge) Fu[l] = F[l];
            F[l] = v_mul(F[l], ca); /* a S; with_grad: H and K below follow F (a grad S) */
        }
    if (with_grad)
        for (int l = 0; l < N; l++) {
            H[l] = v_sel(out, v_mul(v_mul(v_mul(two_pi, Pm[l]), hfac), ca), zero);
            K[l] = v_mul(F[l], v_sel(out, inv_d, zero));
        }

    const double rgb[3] = {sp->rgb[0], sp->rgb[1], sp->rgb[2]};
    if (!with_grad)
        sphere_lobes(F, H, K, Fu, ga, wx, wy, wz, N, 0, 0, rgb, kc, accv, accg);
    else if (!edge)
        sphere_lobes(F, H, K, Fu, ga, wx, wy, wz, N, 1, 0, rgb, kc, accv, accg);
    else
        sphere_lobes(F, H, K, Fu, ga, wx, wy, wz, N, 1, 1, rgb, kc, accv, accg);
}

#endif
