#!/usr/bin/env python3
"""Generate native/src/lobes_data.h: a nested, well-conditioned set of zonal
lobe directions and the per-band ZH->SH matrices (MATH.md §2.3, §7.3).

Band l uses the first 2l+1 of the 2*ORDER-1 directions w_d. Its SH
coefficients are recovered from the ZH integrals S_l(w_d) by

    L_l = A_l S_l,   A_l = (2l+1)/(4 pi) * inv(M_l),   M_l[d][m] = Y_lm(w_d).

Errors in S_l are amplified by up to cond(M_l), and since the renderer may run
with any number of bands N <= ORDER, every prefix of the set has to be good.

Search (deterministic, fixed seed):
  1. Stages N = 4, 9, 16. A stage adds the directions bands < N need, seeding
     them greedily (each one maximizes sigma_min of its band's rows over random
     candidates, as in MATH §7.3), and then moves *all* directions with L-BFGS
     on a smooth stand-in for max_{l<N} cond(M_l) (a p-norm, p raised step by
     step). Earlier stages' maxima are kept by a penalty, with a little slack:
     letting N = 4 give up a few percent leaves later stages room.
     Several seeds per stage; the best one is kept.
  2. Random-perturbation descent of single directions on the exact condition
     numbers (MATH §7.3), accepting only moves that raise no stage maximum.

Usage, from the repository root:
    .venv/bin/python tools/gen_lobes.py [--out native/src/lobes_data.h]
"""

import argparse
import math
import os
import re
import sys
import time

# One BLAS thread: the run is meant for one core, and threaded reductions
# could change the last bits between machines.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

ORDER = 16                    # SH bands l = 0 .. ORDER-1
NLOBES = 2 * ORDER - 1
SEED = 20240611
STAGES = (4, 9, ORDER)        # prefixes (in bands) that are optimized in turn
STARTS = (8, 8, 12)           # seeds tried per stage
SLACK = 0.05                  # later stages may raise an earlier max by 5 %
DESCENT_ITERS = 2000          # trial batches; a count, not a time, so runs repeat
SQRT2 = math.sqrt(2.0)
FOUR_PI = 4.0 * math.pi


# --------------------------------------------------------------------------
# Real SH basis (MATH.md §1): orthonormal, no Condon-Shortley phase.
# --------------------------------------------------------------------------

def sh_index(l, m):
    return l * l + l + m


def _legendre_coeffs(nb):
    """Coefficients of the normalized recurrence for Q_lm (see real_sh)."""
    a = np.zeros((nb, nb))
    b = np.zeros((nb, nb))
    for l in range(1, nb):
        for m in range(l):
            a[l, m] = math.sqrt((4.0 * l * l - 1.0) / (l * l - m * m))
            if l >= 2:
                b[l, m] = math.sqrt(max((l - 1.0) ** 2 - m * m, 0.0)
                                    / (4.0 * (l - 1.0) ** 2 - 1.0))
    diag = np.empty(nb)
    diag[0] = 1.0 / math.sqrt(FOUR_PI)
    for m in range(1, nb):
        diag[m] = diag[m - 1] * math.sqrt((2 * m + 1) / (2.0 * m))
    return a, b, diag


_COEFFS = {}


def real_sh(nb, w, grad=False):
    """Y_lm, l < nb, at unit directions w (..., 3) -> (..., nb^2), index l^2+l+m.

    With grad=True also returns dY/dw (..., 3, nb^2): the derivative of the
    polynomial extension off the sphere; only its tangential part is meaningful.

    K_lm P_l^m(z) is written as Q_lm(z) sin^m(theta), and sin^m(theta) times
    (cos m phi, sin m phi) is Re/Im of (x + i y)^m. Everything is then a
    polynomial in (x, y, z): no factorials (no overflow at high l), no atan2,
    nothing special at the poles. Q_lm obeys
        Q_mm = Q_{m-1,m-1} sqrt((2m+1)/(2m)),   Q_00 = 1/sqrt(4 pi),
        Q_lm = a_lm (z Q_{l-1,m} - b_lm Q_{l-2,m}),
    evaluated for all m of a band at once.
    """
    if nb not in _COEFFS:
        _COEFFS[nb] = _legendre_coeffs(nb)
    a, b, diag = _COEFFS[nb]
    w = np.asarray(w, dtype=float)
    shape = w.shape[:-1]
    w = w.reshape(-1, 3)
    n = len(w)
    x, y, z = w[:, 0], w[:, 1], w[:, 2]
    zc = z[:, None]

    pw = np.ones((n, nb), dtype=complex)           # (x + i y)^m
    for m in range(1, nb):
        pw[:, m] = pw[:, m - 1] * (x + 1j * y)
    C, S = SQRT2 * pw.real, SQRT2 * pw.imag
    C[:, 0] = 1.0
    Y = np.zeros((n, nb * nb))
    if grad:
        # d/dx (x+iy)^m = m (x+iy)^(m-1), d/dy = i m (x+iy)^(m-1)
        dpw = np.zeros((n, nb), dtype=complex)
        dpw[:, 1:] = np.arange(1, nb) * pw[:, :-1]
        dC = (SQRT2 * dpw.real, -SQRT2 * dpw.imag)
        dS = (SQRT2 * dpw.imag, SQRT2 * dpw.real)
        dY = np.zeros((n, 3, nb * nb))
        dq1 = np.zeros((n, nb))
        dq2 = np.zeros((n, nb))

    q1 = np.zeros((n, nb))                         # Q_{l-1,m}, then Q_lm
    q2 = np.zeros((n, nb))                         # Q_{l-2,m}
    q1[:, 0] = diag[0]
    for l in range(nb):
        if l > 0:
            q = np.zeros((n, nb))
            q[:, l] = diag[l]
            q[:, :l] = a[l, :l] * (zc * q1[:, :l] - b[l, :l] * q2[:, :l])
            if grad:
                dq = np.zeros((n, nb))
                dq[:, :l] = a[l, :l] * (q1[:, :l] + zc * dq1[:, :l]
                                        - b[l, :l] * dq2[:, :l])
                dq2, dq1 = dq1, dq
            q2, q1 = q1, q
        k = sh_index(l, 0)
        pos, neg = slice(k, k + l + 1), slice(k - l, k)   # m >= 0, m < 0

        def put(dst, qq, c, s):
            dst[..., pos] = qq[:, :l + 1] * c[:, :l + 1]
            dst[..., neg] = (qq[:, 1:l + 1] * s[:, 1:l + 1])[:, ::-1]

        put(Y, q1, C, S)
        if grad:
            put(dY[:, 0], q1, dC[0], dS[0])
            put(dY[:, 1], q1, dC[1], dS[1])
            put(dY[:, 2], dq1, C, S)
    Y = Y.reshape(shape + (nb * nb,))
    if grad:
        return Y, dY.reshape(shape + (3, nb * nb))
    return Y


def legendre(nbands, t):
    """P_0(t) .. P_{nbands-1}(t), stacked on a new leading axis."""
    t = np.asarray(t, dtype=float)
    p = [np.ones_like(t), t]
    for n in range(2, nbands):
        p.append(((2 * n - 1) * t * p[n - 1] - (n - 1) * p[n - 2]) / n)
    return np.stack(p[:nbands])


def check_basis():
    """Closed forms (MATH §1), scipy cross-check, gradient, orthonormality."""
    from scipy.special import lpmv

    rng = np.random.default_rng(1)
    w = random_dirs(rng, 200)
    w[:2] = [[0, 0, 1], [0, 0, -1]]
    x, y, z = w.T
    Y, dY = real_sh(ORDER, w, grad=True)
    closed = {
        (0, 0): 0.28209479177387814 * np.ones_like(x),
        (1, -1): 0.4886025119029199 * y,
        (1, 0): 0.4886025119029199 * z,
        (1, 1): 0.4886025119029199 * x,
        (2, -2): 1.0925484305920792 * x * y,
        (2, -1): 1.0925484305920792 * y * z,
        (2, 0): 0.31539156525252005 * (3 * z * z - 1),
        (2, 1): 1.0925484305920792 * x * z,
        (2, 2): 0.5462742152960396 * (x * x - y * y),
    }
    for (l, m), v in closed.items():
        err = np.max(np.abs(Y[:, sh_index(l, m)] - v))
        assert err < 1e-14, ("closed form", l, m, err)

    # scipy's lpmv carries the Condon-Shortley phase (-1)^m; undo it.
    phi = np.arctan2(y, x)
    for l in range(ORDER):
        for m in range(-l, l + 1):
            am = abs(m)
            K = math.sqrt((2 * l + 1) / FOUR_PI
                          * math.factorial(l - am) / math.factorial(l + am))
            P = (-1) ** am * lpmv(am, l, z)
            if m == 0:
                ang = 1.0
            elif m > 0:
                ang = SQRT2 * np.cos(am * phi)
            else:
                ang = SQRT2 * np.sin(am * phi)
            err = np.max(np.abs(Y[:, sh_index(l, m)] - K * P * ang))
            assert err < 1e-11, ("scipy lpmv", l, m, err)

    # Analytic gradient vs central differences (error ~ h^2 * |Y'''|).
    h = 1e-5
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (real_sh(ORDER, w + e) - real_sh(ORDER, w - e)) / (2 * h)
        err = np.max(np.abs(fd - dY[:, k]))
        assert err < 1e-4, ("gradient", k, err)

    # Gauss-Legendre in z times uniform in phi integrates products of two
    # band < ORDER harmonics (degree <= 2*ORDER-2) exactly.
    nz, nphi = ORDER + 4, 2 * ORDER + 4
    zn, zw = np.polynomial.legendre.leggauss(nz)
    ph = (np.arange(nphi) + 0.5) * (2 * math.pi / nphi)
    Z, PH = np.meshgrid(zn, ph, indexing="ij")
    R = np.sqrt(1 - Z * Z)
    pts = np.stack([R * np.cos(PH), R * np.sin(PH), Z], axis=-1).reshape(-1, 3)
    wts = np.repeat(zw, nphi) * (2 * math.pi / nphi)
    Yq = real_sh(ORDER, pts)
    gram = Yq.T @ (Yq * wts[:, None])
    err = np.max(np.abs(gram - np.eye(ORDER * ORDER)))
    assert err < 1e-13, ("orthonormality", err)
    return err


# --------------------------------------------------------------------------
# Conditioning of the nested lobe matrices
# --------------------------------------------------------------------------

def random_dirs(rng, k):
    v = rng.normal(size=(k, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def band_block(Y, l):
    """M_l from a table Y (..., ndirs, nb^2): rows d < 2l+1, columns of band l."""
    return Y[..., :2 * l + 1, l * l:(l + 1) ** 2]


def band_conds(Y, bands):
    """2-norm cond(M_l) for the given bands; Y may carry leading batch axes."""
    out = []
    for l in bands:
        s = np.linalg.svd(band_block(Y, l), compute_uv=False)
        with np.errstate(divide="ignore"):
            out.append(s[..., 0] / s[..., -1])
    return np.stack(out, axis=-1)


def all_conds(W):
    nb = (len(W) + 1) // 2
    return band_conds(real_sh(nb, W), range(nb))


def conds_and_grads(W, nb):
    """cond(M_l), l < nb, and d cond / d w_d (tangential), shape (nb, 2nb-1, 3).

    For simple extreme singular values, d sigma = u^T dM v, so
    d cond = (u_1 v_1^T - cond u_n v_n^T) / sigma_n : dM, and row d of M_l
    depends on w_d only.
    """
    Y, dY = real_sh(nb, W, grad=True)
    c = np.empty(nb)
    g = np.zeros((nb,) + W.shape)
    for l in range(nb):
        n = 2 * l + 1
        U, s, Vt = np.linalg.svd(band_block(Y, l))
        c[l] = s[0] / s[-1]
        G = (np.outer(U[:, 0], Vt[0]) - c[l] * np.outer(U[:, -1], Vt[-1])) / s[-1]
        g[l, :n] = np.einsum("dkm,dm->dk", dY[:n, :, l * l:(l + 1) ** 2], G)
    g -= np.sum(g * W, axis=-1, keepdims=True) * W
    return c, g


def stage_objective(v, nb, bound, p, mu):
    """Smooth stand-in for max_l cond(M_l): the p-norm of the condition numbers,
    plus mu * sum relu(cond - bound)^2 to keep earlier stages' maxima.
    v holds unnormalized directions; they are normalized here."""
    V = v.reshape(-1, 3)
    r = np.linalg.norm(V, axis=1, keepdims=True)
    W = V / r
    c, g = conds_and_grads(W, nb)
    cmax = c.max()
    F = cmax * np.sum((c / cmax) ** p) ** (1.0 / p)
    dF = (c / F) ** (p - 1)
    over = np.maximum(c - bound, 0.0)
    F += mu * np.sum(over ** 2)
    dF += 2 * mu * over
    grad = np.einsum("l,ldk->dk", dF, g) / r    # chain rule through V / |V|
    return F, grad.ravel()


def refine(W, nb, bound, ps=(8, 32, 128, 512), mu=1e4, maxiter=600):
    """L-BFGS on stage_objective, sharpening the p-norm towards the maximum."""
    v = W.ravel().copy()
    for p in ps:
        res = minimize(stage_objective, v, args=(nb, bound, p, mu), jac=True,
                       method="L-BFGS-B", options={"maxiter": maxiter})
        v = res.x
    V = v.reshape(-1, 3)
    return V / np.linalg.norm(V, axis=1, keepdims=True)


def greedy_extend(rng, W, nb, ncand=2000):
    """Append directions until bands < nb are covered. Each new direction w_d
    (serving band l = ceil(d/2)) maximizes the smallest singular value of the
    rows chosen so far, restricted to band l, over random candidates. Rows of
    M_l all have norm sqrt((2l+1)/(4 pi)) (addition theorem), so a large
    sigma_min means a small condition number."""
    W = list(W)
    for d in range(len(W), 2 * nb - 1):
        l = (d + 1) // 2
        cols = slice(l * l, (l + 1) ** 2)
        cand = random_dirs(rng, ncand)
        Yc = real_sh(l + 1, cand)[:, cols]
        if W:
            Yold = real_sh(l + 1, np.array(W))[:, cols]
            rows = np.concatenate(
                [np.broadcast_to(Yold, (ncand,) + Yold.shape), Yc[:, None, :]], axis=1)
        else:
            rows = Yc[:, None, :]
        smin = np.linalg.svd(rows, compute_uv=False)[:, -1]
        W.append(cand[np.argmax(smin)])
    return np.array(W)


def stage_maxima(c):
    return np.array([np.max(c[:n]) for n in STAGES])


def staged_search(rng, log):
    W = np.zeros((0, 3))
    best_max = {}                    # stage N -> max cond reached for bands < N
    for nb, starts in zip(STAGES, STARTS):
        # Band l is bounded by the tightest earlier stage that contains it.
        bound = np.array([min([best_max[k] * (1 + SLACK) for k in best_max if k > l]
                              + [np.inf]) for l in range(nb)])
        best = None
        for s in range(starts):
            Wn = refine(greedy_extend(rng, W, nb), nb, bound)
            c = all_conds(Wn)
            key = (bool(np.any(c > bound * (1 + 1e-3))), float(c.max()))
            log(f"  stage N={nb:2d} seed {s}: max cond {key[1]:.4f}"
                + ("  (violates earlier stage)" if key[0] else ""))
            if best is None or key < best[0]:
                best = (key, Wn)
        W = best[1]
        best_max[nb] = best[0][1]
    return W


def descend(rng, W, iters, batch=32):
    """Random perturbation of single directions on the exact condition numbers.

    A batch of trial positions for one direction is scored at once and the
    best is kept if no stage maximum rises and either a stage maximum or the
    p-norm (which also sees bands below the maximum) falls. Only bands that
    use the moved direction are recomputed.
    """
    W = W.copy()
    Y = real_sh(ORDER, W)
    c = band_conds(Y, range(ORDER))
    step = 0.05
    fails = 0
    for _ in range(iters):
        d = int(rng.integers(NLOBES))
        trial = W[d] + rng.normal(scale=step, size=(batch, 3))
        trial /= np.linalg.norm(trial, axis=1, keepdims=True)
        Yt = np.broadcast_to(Y, (batch,) + Y.shape).copy()
        Yt[:, d] = real_sh(ORDER, trial)
        first = d // 2                           # bands l with 2l+1 > d
        ct = np.broadcast_to(c, (batch, ORDER)).copy()
        ct[:, first:] = band_conds(Yt, range(first, ORDER))
        sm_old, sm = stage_maxima(c), np.array([stage_maxima(x) for x in ct])
        soft = np.sum((ct / ct.max(axis=1, keepdims=True)) ** 16, axis=1) ** (1 / 16) \
            * ct.max(axis=1)
        soft_old = np.sum((c / c.max()) ** 16) ** (1 / 16) * c.max()
        ok = np.all(sm <= sm_old, axis=1) & (np.any(sm < sm_old, axis=1) | (soft < soft_old))
        if np.any(ok):
            k = int(np.argmin(np.where(ok, soft, np.inf)))
            W[d], Y[d], c = trial[k], Yt[k, d], ct[k]
            fails = 0
        else:
            fails += 1
            if fails > 30:                       # shrink, restart coarse when tiny
                step = step * 0.5 if step > 1e-4 else 0.05
                fails = 0
    return W


# --------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------

def canonical(W):
    """Directions as they will be read back from the header: unit length and
    exactly representable by their %.17g text (which round-trips doubles)."""
    W = W / np.linalg.norm(W, axis=1, keepdims=True)
    for _ in range(3):
        W = np.array([[float("%.17g" % v) for v in row] for row in W])
        W = W / np.linalg.norm(W, axis=1, keepdims=True)
    return W


def zh2sh_matrices(W):
    Y = real_sh(ORDER, W)
    return [(2 * l + 1) / FOUR_PI * np.linalg.inv(band_block(Y, l)) for l in range(ORDER)]


def fmt(v):
    return "%.17g" % v


def write_header(path, W, A, conds, cmd):
    offsets = [0]
    for l in range(ORDER):
        offsets.append(offsets[-1] + (2 * l + 1) ** 2)
    total = offsets[-1]
    out = []
    out.append("/* GENERATED FILE, do not edit. Regenerate from the repository root with:")
    out.append(" *     " + cmd)
    out.append(" *")
    out.append(" * Nested zonal lobe directions and ZH->SH matrices (MATH.md §2.3, §7.3).")
    out.append(" * Band l uses the first 2l+1 directions; M_l[d][m] = Y_lm(w_d) (real orthonormal")
    out.append(" * SH, no Condon-Shortley phase). 2-norm cond(M_l) per band:")
    for l0 in range(0, ORDER, 4):
        out.append(" *   " + "  ".join(f"l={l:2d}: {conds[l]:7.4f}" for l in range(l0, min(l0 + 4, ORDER))))
    out.append(" * Max over bands l < N: " + ", ".join(
        f"N={n}: {np.max(conds[:n]):.4f}" for n in (4, 9, ORDER)))
    out.append(" */")
    out.append("#ifndef SHG_LOBES_DATA_H")
    out.append("#define SHG_LOBES_DATA_H")
    out.append("")
    out.append("#define SHG_MAX_ORDER 16")
    out.append("#define SHG_MAX_LOBES 31   /* 2*SHG_MAX_ORDER-1 */")
    out.append("")
    out.append("/* unit vectors, %.17g (round-trips the doubles used to build shg_zh2sh) */")
    out.append("static const double shg_lobe_dirs[SHG_MAX_LOBES][3] = {")
    for w in W:
        out.append("    {" + ", ".join(fmt(v) for v in w) + "},")
    out.append("};")
    out.append("")
    out.append("/* ZH->SH matrices: for band l, A_l = (2l+1)/(4 pi) * inv(M_l), (2l+1)x(2l+1),")
    out.append(" * row index = m+l (output coefficient), column index = d (lobe). Stored band")
    out.append(" * after band, row-major; band l starts at offset shg_zh2sh_offset[l] =")
    out.append(" * sum_{k<l} (2k+1)^2. For ZH integrals S_l(w_d) = int P_l(w_d . omega) domega")
    out.append(" * the band-l SH coefficients are L_{l,m} = sum_d A_l[m+l][d] S_l(w_d). */")
    out.append("static const int shg_zh2sh_offset[SHG_MAX_ORDER + 1] = {  /* last entry = total length */")
    out.append("    " + ", ".join(str(o) for o in offsets) + "};")
    out.append("")
    out.append(f"static const double shg_zh2sh[{total}] = {{")
    for l in range(ORDER):
        for m, row in zip(range(-l, l + 1), A[l]):
            out.append(f"    /* l = {l}, m = {m} */")
            for k in range(0, len(row), 4):
                out.append("    " + " ".join(fmt(v) + "," for v in row[k:k + 4]))
    out.append("};")
    out.append("")
    out.append("/* cond(M_l) per band */")
    out.append("static const double shg_lobe_cond[SHG_MAX_ORDER] = {")
    for k in range(0, ORDER, 4):
        out.append("    " + " ".join(fmt(v) + "," for v in conds[k:k + 4]))
    out.append("};")
    out.append("")
    out.append("#endif /* SHG_LOBES_DATA_H */")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        f.write("\n".join(out) + "\n")


def read_header(path):
    """Parse the arrays back from the generated header."""
    text = open(path).read()

    def array(name):
        body = re.search(name + r"\[[^=]*=\s*\{(.*?)\};", text, re.S).group(1)
        body = re.sub(r"/\*.*?\*/", "", body, flags=re.S)
        return np.array([float(t) for t in re.findall(r"[-+0-9.eE]+", body)])

    W = array("shg_lobe_dirs").reshape(NLOBES, 3)
    offsets = array("shg_zh2sh_offset").astype(int)
    flat = array("shg_zh2sh")
    A = [flat[offsets[l]:offsets[l + 1]].reshape(2 * l + 1, 2 * l + 1) for l in range(ORDER)]
    return W, A, array("shg_lobe_cond"), offsets


def self_check(path):
    """Checks the written header, not the in-memory arrays."""
    W, A, conds, offsets = read_header(path)
    assert len(offsets) == ORDER + 1 and offsets[-1] == sum(
        (2 * l + 1) ** 2 for l in range(ORDER))
    assert np.max(np.abs(np.linalg.norm(W, axis=1) - 1)) < 4e-16
    assert np.allclose(conds, all_conds(W), rtol=1e-9)
    rng = np.random.default_rng(7)
    om = random_dirs(rng, 500)
    Yw, Yo = real_sh(ORDER, W), real_sh(ORDER, om)
    P = legendre(ORDER, W @ om.T)                 # (l, d, omega)
    err_add = err_zh = 0.0
    for l in range(ORDER):
        cols = slice(l * l, (l + 1) ** 2)
        # Addition theorem: P_l(w.om) = 4 pi/(2l+1) sum_m Y_lm(w) Y_lm(om).
        add = FOUR_PI / (2 * l + 1) * Yw[:, cols] @ Yo[:, cols].T
        err_add = max(err_add, np.max(np.abs(add - P[l])))
        # ZH->SH for a delta light at om: S_l(w_d) = P_l(w_d.om) must give Y_lm(om).
        rec = A[l] @ P[l, :2 * l + 1]
        err_zh = max(err_zh, np.max(np.abs(rec - Yo[:, cols].T)))
    assert err_add < 1e-12, ("addition theorem", err_add)
    assert err_zh < 1e-12, ("ZH->SH", err_zh)
    return err_add, err_zh


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=os.path.join(
        os.path.dirname(os.path.abspath(__file__)), "..", "native", "src", "lobes_data.h"))
    args = ap.parse_args()
    t0 = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t0:6.1f}s] {msg}", flush=True)

    log(f"basis checks ok (orthonormality error {check_basis():.1e})")
    rng = np.random.default_rng(SEED)
    W = staged_search(rng, log)
    log("after staged search: prefix max cond "
        + ", ".join(f"N={n}: {m:.4f}" for n, m in zip(STAGES, stage_maxima(all_conds(W)))))
    W = descend(rng, W, DESCENT_ITERS)
    W = canonical(W)
    conds = all_conds(W)
    log("after descent:       prefix max cond "
        + ", ".join(f"N={n}: {m:.4f}" for n, m in zip(STAGES, stage_maxima(conds))))
    write_header(args.out, W, zh2sh_matrices(W), conds, ".venv/bin/python tools/gen_lobes.py")
    err_add, err_zh = self_check(args.out)
    log(f"wrote {os.path.normpath(args.out)}; self-check: addition theorem {err_add:.1e}, "
        f"ZH->SH delta light {err_zh:.1e}")


if __name__ == "__main__":
    sys.exit(main())
