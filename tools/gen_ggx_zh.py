"""Generates shgrad_addon/core/ggx_zh_table.npz: zonal-harmonic coefficients of
Cycles' GGX reflection lobe about the mirror direction, over roughness and view angle.

What is tabulated (see shgrad_addon/core/glossy.py for how it is used):

  the kernel   K(w_i) = f(w_i, w_o) max(0, n.w_i),   f = D(h) G2(w_i, w_o) F / (4 |n.w_i| |n.w_o|),
               D = GGX with alpha = roughness^2 (Blender's mapping), G2 = height-correlated Smith
               1 / (1 + Lambda(w_i) + Lambda(w_o)) (what Cycles 4+ uses), and Schlick's
               F = F0 + (F90 - F0) s, s = (1 - w_o.h)^5, split into its two weights:
  A_l(r, mu) = integral of K (1 - s) P_l(R.w_i) dw_i,
  B_l(r, mu) = integral of K  s      P_l(R.w_i) dw_i,
  with mu = n.w_o, l = 0 .. BANDS-1, and R the lobe's axis: in the plane of incidence at
  angle axis(r, mu) * theta_o from the normal (axis = 1 is the mirror direction
  reflect(-w_o, n)). axis is fitted per entry to capture the most of the kernel's L2
  norm (the "dominant direction": rough lobes lean toward the normal; sharp ones sit on
  the mirror direction), which lowers the error of the zonal approximation at oblique
  views several-fold against a lobe fixed on the mirror direction.

So with lighting L(w) = sum_lm L_lm Y_lm(w) and the kernel replaced by its
azimuthal average about R (its best zonal approximation in L2),
  L_o ~= sum_lm (F0 A_l + F90 B_l) L_lm Y_lm(R)          (addition theorem)
and A_0 + B_0 is the lobe's directional albedo (F = 1), exactly.

Three lobes (what the preview shades). One zonal lobe cannot follow GGX's
asymmetry at oblique views (stretched in the plane of incidence, leaning toward
the normal): 18 % of the peak at r = 0.7, mu = 0.45. So the kernel's band-l part
is also fitted, in L2, by a sum of LOBES = 3 zonal lobes on axes in the plane of
incidence at angles theta_j = axis * theta_o + s_j * delta (s = 0, +1, -1; delta
= DELTA_SCALE * max(alpha, DELTA_FLOOR), about the lobe's width):
  K_l(w) ~= sum_j W_jl sum_m Y_lm(a_j) Y_lm(w),
  L_o ~= sum_j sum_l (F0 WA_jl + F90 WB_jl) sum_m L_lm Y_lm(a_j)
with the weights from the kernel's own SH coefficients in the local frame
(n = z, w_o in the xz plane), k_lm = integral of K Y_lm, by least squares per
band with a small ridge (weights stay smooth across the table, so bilinear
lookup holds). Band 0 keeps the single lobe's exact albedo on the centre lobe.
This cuts the zonal residual (relative L2 over bands < 8) from 0.27 to ~0.03 at
r = 0.7, mu = 0.45.

Quadrature: over the half vector h, with GGX's own CDF as the polar variable
(xi = tan^2 t / (alpha^2 + tan^2 t), so D(h) cos(t_h) dw_h = dxi dphi / 2 pi)
and w_i = reflect(-w_o, h), dw_i = 4 (w_o.h) dw_h: the sharp lobe is spread
evenly over xi, so a fixed Gauss-Legendre rule in xi and the trapezoid rule in
phi resolve r = 0.05 as well as r = 1. The quadrature error is measured by
halving both rule sizes and is printed (and stored); the bilinear
interpolation error of the table (what the shader does between rows) is
measured at the cell midpoints against direct quadrature. r = 0 is the mirror
limit (A_l = 1 - (1-mu)^5, B_l = (1-mu)^5 for every l).

Run from the repository root: .venv/bin/python tools/gen_ggx_zh.py [--out PATH]
(deterministic, a few minutes on one core).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))      # core.basis: the project's own SH basis (the shader's convention)
from shgrad_addon.core.basis import sh_basis  # noqa: E402
OUT = ROOT / "shgrad_addon" / "core" / "ggx_zh_table.npz"

ROUGHNESS = np.linspace(0.0, 1.0, 21)     # Blender roughness rows (alpha = r^2)
MU = np.linspace(0.0, 1.0, 17)            # n.w_o columns
BANDS = 16                                 # l = 0..15 (N <= 16, core.sh.MAX_ORDER)
MU_FLOOR = 1e-3                            # mu = 0 is evaluated here (the limit is finite)
ALPHA_FLOOR = 1e-4                         # Cycles clamps alpha the same way
LOBES = 3                                  # zonal lobes per (r, mu) in the shaded sum
LOBE_SIGNS = (0.0, 1.0, -1.0)              # axis offsets, in units of delta
DELTA_SCALE, DELTA_FLOOR = 0.6, 0.05       # delta = DELTA_SCALE * max(alpha, DELTA_FLOOR) rad
RIDGE = 1e-4                               # relative ridge of the per-band least squares


def legendre_all(n_bands: int, t: np.ndarray) -> np.ndarray:
    out = np.empty((n_bands,) + t.shape)
    out[0] = 1.0
    if n_bands > 1:
        out[1] = t
    for n in range(2, n_bands):
        out[n] = ((2 * n - 1) * t * out[n - 1] - (n - 1) * out[n - 2]) / n
    return out


def smith_lambda(alpha2: float, cos_t: np.ndarray) -> np.ndarray:
    c2 = np.clip(cos_t * cos_t, 1e-300, 1.0)
    tan2 = (1.0 - c2) / c2
    return 0.5 * (np.sqrt(1.0 + alpha2 * tan2) - 1.0)


def lobe_moments(roughness: float, mu: float, n_xi: int = 192, n_phi: int = 384, bands: int = BANDS,
                 norm2: bool = False, axis: float = 1.0):
    """(A_l, B_l) for one (roughness, mu) by quadrature over the half vector, about the axis
    at angle axis * theta_o from the normal toward R (axis = 1: R itself); with norm2: the
    squared L2 norm of the F = 1 kernel instead, integral of K^2."""
    mu = max(float(mu), MU_FLOOR)
    if roughness == 0.0:
        s = (1.0 - mu) ** 5
        return np.full(bands, 1.0 - s), np.full(bands, s)
    wi, val, s, kernel = _half_vector_rule(roughness, mu, n_xi, n_phi)
    if norm2:
        return float(np.sum(val * kernel))
    t_axis = axis * np.arccos(mu)
    R = np.array([-np.sin(t_axis), 0.0, np.cos(t_axis)])
    P = legendre_all(bands, np.clip(wi @ R, -1.0, 1.0))
    return P @ (val * (1.0 - s)), P @ (val * s)


def _half_vector_rule(roughness: float, mu: float, n_xi: int, n_phi: int):
    """The quadrature over the half vector as samples: (w_i (S, 3), quadrature weight times K
    with F = 1 (S,), Schlick's s (S,), K itself (S,)) in the frame n = z,
    w_o = (sqrt(1 - mu^2), 0, mu)."""
    mu = max(float(mu), MU_FLOOR)
    alpha = max(roughness * roughness, ALPHA_FLOOR)
    a2 = alpha * alpha
    x, w = np.polynomial.legendre.leggauss(n_xi)
    phi = (np.arange(n_phi) + 0.5) * (2 * np.pi / n_phi)
    wphi = 2 * np.pi / n_phi
    so = np.sqrt(1.0 - mu * mu)
    wo = np.array([so, 0.0, mu])
    # The horizon n.w_i = 0 in half-vector angles: n.w_i = s_o cos(phi) sin(2t) + mu cos(2t),
    # zero at t* = (pi/2 + atan2(s_o cos phi, mu)) / 2. Integrating xi over [0, xi*(phi)]
    # keeps the integrand smooth (no discontinuity for the rules to straddle).
    t_star = 0.5 * (0.5 * np.pi + np.arctan2(so * np.cos(phi), mu))
    tan2 = np.tan(t_star) ** 2
    xi_star = tan2 / (a2 + tan2)
    xi = xi_star[None, :] * (0.5 * (x[:, None] + 1.0))
    wxi = xi_star[None, :] * (0.5 * w[:, None])
    cos_h = np.sqrt((1.0 - xi) / (1.0 - xi + a2 * xi))
    sin_h = np.sqrt(np.maximum(0.0, 1.0 - cos_h ** 2))
    h = np.stack([sin_h * np.cos(phi)[None, :], sin_h * np.sin(phi)[None, :], cos_h], -1)
    oh = h @ wo
    wi = 2.0 * oh[..., None] * h - wo
    mui = wi[..., 2]
    ok = (mui > 0) & (oh > 0)
    G = 1.0 / (1.0 + smith_lambda(a2, np.where(ok, mui, 1.0)) + smith_lambda(a2, np.full_like(mui, mu)))
    # K dw_i = D G / (4 mu) dw_i = D G / (4 mu) 4 (w_o.h) dw_h = G (w_o.h) / mu * [D cos_h dw_h] / cos_h
    # and D cos_h dw_h = dxi dphi / (2 pi)
    val = np.where(ok, G * oh / (mu * cos_h), 0.0) * (wxi * wphi / (2 * np.pi))
    D = a2 / (np.pi * (cos_h ** 2 * (a2 - 1.0) + 1.0) ** 2)
    kernel = np.where(ok, D * G / (4 * mu), 0.0)
    s = np.clip(1.0 - oh, 0.0, 1.0) ** 5
    return wi.reshape(-1, 3), val.ravel(), s.ravel(), kernel.ravel()


def local_sh(roughness: float, mu: float, n_xi: int = 192, n_phi: int = 384, bands: int = BANDS):
    """(kA, kB) (bands^2,): the kernel's real SH coefficients in the local frame (n = z,
    w_o in the xz plane toward +x, so R lies toward -x), F0 and F90 parts."""
    wi, val, s, _ = _half_vector_rule(roughness, mu, n_xi, n_phi)
    Y = sh_basis(bands, wi)
    return Y.T @ (val * (1.0 - s)), Y.T @ (val * s)


def lobe_delta(roughness) -> np.ndarray:
    return DELTA_SCALE * np.maximum(np.asarray(roughness, np.float64) ** 2, DELTA_FLOOR)


def lobe_axis_local(theta: float) -> np.ndarray:
    """The local-frame axis at angle theta from n toward R (theta < 0: toward the view)."""
    return np.array([-np.sin(theta), 0.0, np.cos(theta)])


def fit_lobes(kA, kB, theta0: float, delta: float, bands: int = BANDS):
    """(WA, WB) (LOBES, bands): per band, least-squares weights of the zonal lobes on axes
    theta0 + s_j delta that best reproduce the kernel's band (ridge RIDGE relative to the
    design's trace); band 0 all on the centre lobe (its albedo, exactly)."""
    Y = sh_basis(bands, np.array([lobe_axis_local(theta0 + sj * delta) for sj in LOBE_SIGNS]))  # (J, bands^2)
    WA, WB = np.zeros((LOBES, bands)), np.zeros((LOBES, bands))
    WA[0, 0] = kA[0] / Y[0, 0]
    WB[0, 0] = kB[0] / Y[0, 0]
    for l in range(1, bands):
        sl = slice(l * l, (l + 1) * (l + 1))
        M = Y[:, sl].T                                   # (2l+1, J)
        MtM = M.T @ M
        lam = RIDGE * np.trace(MtM) / LOBES
        inv = np.linalg.inv(MtM + lam * np.eye(LOBES))
        WA[:, l] = inv @ (M.T @ kA[sl])
        WB[:, l] = inv @ (M.T @ kB[sl])
    return WA, WB


def lobe_residual(kA, kB, WA, WB, theta0: float, delta: float, bands: int) -> float:
    """Relative L2 residual (F = 1) of the lobe sum against the kernel, bands < `bands`."""
    Y = sh_basis(bands, np.array([lobe_axis_local(theta0 + sj * delta) for sj in LOBE_SIGNS]))
    k = (kA + kB)[:bands * bands]
    band = np.repeat(np.arange(bands), 2 * np.arange(bands) + 1)
    model = np.einsum("jb,jb->b", (WA + WB)[:, band], Y)
    return float(np.linalg.norm(model - k) / max(np.linalg.norm(k), 1e-300))


def build_lobes(S, n_xi: int, n_phi: int):
    """(WA, WB) (R, U, LOBES, BANDS), the fits' residuals (R, U) over l < 9, and the kernel's
    energy per band (R, U, BANDS), sum over m of k_lm^2 (F = 1): how many bands a view needs."""
    WA = np.zeros((len(ROUGHNESS), len(MU), LOBES, BANDS))
    WB = np.zeros_like(WA)
    res = np.zeros((len(ROUGHNESS), len(MU)))
    energy = np.zeros((len(ROUGHNESS), len(MU), BANDS))
    for i, r in enumerate(ROUGHNESS):
        d = float(lobe_delta(r))
        for j, m in enumerate(MU):
            if r == 0.0:       # the mirror: a delta on R; the centre lobe (axis 1 = R) carries it all
                a, b = lobe_moments(0.0, float(m))
                WA[i, j, 0], WB[i, j, 0] = a, b
                energy[i, j] = np.inf      # a delta: its energy never ends
                continue
            t0 = float(S[i, j]) * float(np.arccos(max(m, MU_FLOOR)))
            kA, kB = local_sh(float(r), float(m), n_xi, n_phi)
            WA[i, j], WB[i, j] = fit_lobes(kA, kB, t0, d)
            res[i, j] = lobe_residual(kA, kB, WA[i, j], WB[i, j], t0, d, 9)
            k = kA + kB
            energy[i, j] = [np.sum(k[l * l:(l + 1) * (l + 1)] ** 2) for l in range(BANDS)]
    return WA, WB, res, energy


def captured(r: float, mu: float, axis: float, n_xi: int = 96, n_phi: int = 192) -> float:
    """Squared norm of the zonal approximation about `axis` (F = 1): sum (2l+1)/(4 pi) g_l^2.
    The L2 error of the approximation is ||K||^2 minus this, so the best axis maximises it."""
    a, b = lobe_moments(r, mu, n_xi, n_phi, axis=axis)
    g = a + b
    return float(np.sum((2 * np.arange(BANDS) + 1) / (4 * np.pi) * g * g))


def best_axis(r: float, mu: float) -> float:
    """The lobe axis, as a fraction of theta_o from the normal toward R, that captures the most
    of the kernel's L2 norm: a grid over [0, 1.25] then golden-section refinement."""
    if r == 0.0 or mu >= 1.0:
        return 1.0
    grid = np.linspace(0.0, 1.25, 11)
    vals = [captured(r, mu, s) for s in grid]
    k = int(np.argmax(vals))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    phi = 0.5 * (np.sqrt(5.0) - 1.0)
    c, d = hi - phi * (hi - lo), lo + phi * (hi - lo)
    fc, fd = captured(r, mu, c), captured(r, mu, d)
    for _ in range(14):
        if fc > fd:
            hi, d, fd = d, c, fc
            c = hi - phi * (hi - lo)
            fc = captured(r, mu, c)
        else:
            lo, c, fc = c, d, fd
            d = lo + phi * (hi - lo)
            fd = captured(r, mu, d)
    return float(0.5 * (lo + hi))


def build_table(n_xi: int, n_phi: int, S=None):
    A = np.zeros((len(ROUGHNESS), len(MU), BANDS))
    B = np.zeros_like(A)
    if S is None:
        S = np.array([[best_axis(float(r), float(m)) for m in MU] for r in ROUGHNESS])
    for i, r in enumerate(ROUGHNESS):
        for j, m in enumerate(MU):
            A[i, j], B[i, j] = lobe_moments(float(r), float(m), n_xi, n_phi, axis=float(S[i, j]))
    return A, B, S


def bilinear(table: np.ndarray, r: float, mu: float) -> np.ndarray:
    """The shader's lookup (also core.glossy.lookup), written out again here."""
    fr = np.clip(r, 0, 1) * (len(ROUGHNESS) - 1)
    fu = np.clip(mu, 0, 1) * (len(MU) - 1)
    i0, j0 = min(int(fr), len(ROUGHNESS) - 2), min(int(fu), len(MU) - 2)
    tr, tu = fr - i0, fu - j0
    return ((1 - tr) * (1 - tu) * table[i0, j0] + tr * (1 - tu) * table[i0 + 1, j0]
            + (1 - tr) * tu * table[i0, j0 + 1] + tr * tu * table[i0 + 1, j0 + 1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    A, B, S = build_table(192, 384)
    A2, B2, _ = build_table(96, 192, S)
    main_cols = MU >= 1 / 16
    quad_err = float(max(np.abs(A - A2)[:, main_cols].max(), np.abs(B - B2)[:, main_cols].max()))
    quad_err_grazing = float(max(np.abs(A - A2).max(), np.abs(B - B2).max()))
    # squared norm of the normal-view lobe (for the energy beyond N); r = 0 is a delta (infinite)
    norm2 = np.array([np.inf] + [lobe_moments(float(r), 1.0, norm2=True) for r in ROUGHNESS[1:]])
    # bilinear error at cell midpoints (where it is largest), relative to the lobe's albedo, over
    # the bands a preview uses (l <= 8); grazing views (mu < 1/16) reported on their own
    worst = {"main": 0.0, "grazing": 0.0}
    for i in range(len(ROUGHNESS) - 1):
        for j in range(len(MU) - 1):
            r, m = 0.5 * (ROUGHNESS[i] + ROUGHNESS[i + 1]), 0.5 * (MU[j] + MU[j + 1])
            s_mid = float(bilinear(S[:, :, None], r, m)[0])
            a, b = lobe_moments(r, m, 192, 384, axis=s_mid)
            alb = max(a[0] + b[0], 1e-12)
            e = max(np.abs(bilinear(A, r, m) - a)[:9].max(), np.abs(bilinear(B, r, m) - b)[:9].max()) / alb
            key = "grazing" if MU[j] < 1 / 16 else "main"
            worst[key] = max(worst[key], float(e))
    # the three-lobe sum (what the preview shades); its lookup error at the cell midpoints: the
    # relative L2 residual of the bilinearly read weights and axis against the kernel there
    WA, WB, lobe_res, band_energy = build_lobes(S, 192, 384)
    lobe_worst = {"main": 0.0, "grazing": 0.0}
    delta = lobe_delta(ROUGHNESS)
    for i in range(len(ROUGHNESS) - 1):
        for j in range(len(MU) - 1):
            r, m = 0.5 * (ROUGHNESS[i] + ROUGHNESS[i + 1]), 0.5 * (MU[j] + MU[j + 1])
            theta0 = float(bilinear(S[:, :, None], r, m)[0]) * float(np.arccos(m))
            d = float(np.interp(r, ROUGHNESS, delta))
            kA, kB = local_sh(r, m, 192, 384)
            e = lobe_residual(kA, kB, bilinear(WA, r, m), bilinear(WB, r, m), theta0, d, 9)
            key = "grazing" if MU[j] < 1 / 16 else "main"
            lobe_worst[key] = max(lobe_worst[key], e)
    np.savez(args.out, roughness=ROUGHNESS, mu=MU, A=A, B=B, axis=S, norm2=norm2, quadrature_error=quad_err,
             lobe_A=WA, lobe_B=WB, lobe_delta=delta, lobe_signs=np.array(LOBE_SIGNS), band_energy=band_energy,
             lobe_residual=lobe_res, lobe_midpoint_residual=lobe_worst["main"],
             lobe_midpoint_residual_grazing=lobe_worst["grazing"],
             quadrature_error_grazing=quad_err_grazing,
             bilinear_error=worst["main"], bilinear_error_grazing=worst["grazing"],
             generator="tools/gen_ggx_zh.py")
    print(f"wrote {args.out} ({len(ROUGHNESS)} roughness x {len(MU)} mu x {BANDS} bands) "
          f"in {time.perf_counter() - t0:.1f} s")
    print(f"quadrature error (halved rules): {quad_err:.1e} absolute (albedo <= 1) for mu >= 1/16, "
          f"{quad_err_grazing:.1e} at grazing views")
    print(f"bilinear lookup error at cell midpoints (l <= 8), relative to the albedo: {worst['main']:.2e} "
          f"for mu >= 1/16, {worst['grazing']:.2e} at grazing views")
    main_res = lobe_res[1:][:, main_cols]
    print(f"{LOBES}-lobe fit, relative L2 residual (l <= 8) at the nodes: median {np.median(main_res):.3f}, "
          f"worst {main_res.max():.3f} for mu >= 1/16 (worst {lobe_res.max():.3f} at grazing views); at cell "
          f"midpoints through the bilinear lookup: worst {lobe_worst['main']:.3f} "
          f"({lobe_worst['grazing']:.3f} at grazing views)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
