"""Glossy (GGX) reflection as zonal harmonics about the mirror direction.

The approximation. Cycles' GGX BRDF times the cosine, for a view w_o at a
receiver with normal n, is a lobe K(w_i) around (not exactly symmetric about)
the mirror direction R = reflect(-w_o, n). It is replaced by its azimuthal
average about an axis a in the plane of incidence (the best zonal approximation
about a, in L2), with a at axis(r, mu) x theta_o from the normal toward R, the
axis fitted per (r, mu) to capture the most of the lobe's L2 norm (sharp lobes:
a = R; rough ones lean toward the normal, the "dominant direction"); the
per-band coefficients depend on roughness r and mu = n.w_o. With Schlick's
Fresnel F = F0 + (F90 - F0)(1 - w_o.h)^5 split into its two weights,

    L_o(w_o) ~= sum_l (F0 A_l(r, mu) + F90 B_l(r, mu)) w_l sum_m L_lm Y_lm(a)

with A_l, B_l tabulated by tools/gen_ggx_zh.py (GGX, alpha = r^2, height-
correlated Smith G2, numerical quadrature) in ggx_zh_table.npz over 21 roughness
rows x 17 mu columns x 16 bands (plus the axis) and read bilinearly (`lookup`, the shader does
the same arithmetic). w_l is an optional window (`window`). A_0 + B_0 is the
lobe's directional albedo exactly, so a uniform environment is reproduced
exactly. One zonal lobe cannot follow the lobe's asymmetry about R (18 % of the
peak at r = 0.7, mu = 0.45), so what is shaded is a sum of LOBES = 3 zonal lobes
on axes theta_j = axis x theta_o + s_j delta(r) in the plane of incidence (s = 0,
+1, -1), with per-band weights fitted in L2 to the kernel's SH coefficients
(`lookup_lobes`; the generator's docstring derives it):

    L_o(w_o) ~= sum_j sum_l (F0 WA_jl + F90 WB_jl) w_l sum_m L_lm Y_lm(a_j)

Band 0 sits on the centre lobe with the exact albedo. What remains is band
truncation (largest for sharp lobes: see `energy_beyond`) and the fit's
residual. Errors against the true BRDF integral: see the tests
(tests/core/test_glossy.py) and the report.

Materials (Receivers' optional fields, filled by the collector):
  - Glossy BSDF (bsdf = 2): F0 = F90 = colour, no diffuse part. No Fresnel, as Cycles.
  - Principled (bsdf = 1): metallic m mixes a metal (F0 = base colour; Cycles'
    F82-tint Fresnel F = Schlick(F0, 1) - b mu (1-mu)^6, b pinning F at mu = 1/7
    to Specular Tint x Schlick there. With the default white tint b = 0: Schlick,
    F90 = 1. Otherwise F90 = max(0, 1 - b/6), the Schlick curve of the same
    cosine-weighted hemispherical albedo: int mu (1-mu)^5 = 1/42 and
    int mu^2 (1-mu)^6 = 1/252. Exact in albedo unless clamped (a tint near 0 on a
    bright metal); the angular shape of the dip near 82 degrees is not kept)
    with a dielectric. Cycles gives the dielectric the exact Fresnel curve of the IOR whose
    normal reflectance is F0 = ((ior-1)/(ior+1))^2 * 2 * specular_level (Specular IOR Level
    scales F0 and the IOR follows). Schlick's curve through the same F0 falls short at
    middle angles (16 % at 45 degrees, 21 % at 60 for IOR 1.5; a glancing dielectric floor
    came out 8 % dark), so the Schlick curve kept is the one of the same cosine-weighted
    hemispherical albedo, as for the metal: F90_d = min(1, 50 F0) (a zero specular level
    reflects nothing, not even at grazing) and F0_d = (F_ss - F90_d / 21) * 21 / 20, F_ss
    the exact curve's albedo (`dielectric_fresnel_average`, `dielectric_schlick`); Specular
    Tint multiplies F0_d. Weights: F0 = m base + (1-m) F0_d, F90 = m +
    (1-m) F90_d; the diffuse part is (1-m) base, dimmed by 1 - E_d(mu) with E_d
    = F0_d A_0 + F90_d B_0 the dielectric layer's albedo (Cycles' energy-
    conserving layering).
  A Principled surface with metallic = 0 keeps its dielectric layer (the default
  material's ~4 % highlight and its diffuse dimming, as Cycles); only Specular IOR
  Level 0 makes it purely diffuse.
  Multiscatter GGX (Cycles' default distribution for both nodes) keeps the energy that
  single scattering loses, as Cycles computes it (bsdf_microfacet.h, after Kulla & Conty's
  "Revisiting Physically Based Shading at Imageworks"): the single-scatter lobe times
      1 + F_ms (1 - E(mu)) / E(mu),   F_ms = F_ss E_avg / (1 - F_ss (1 - E_avg)),
  E(mu) = A_0 + B_0 the F = 1 lobe's directional albedo, E_avg = 2 int E(mu) mu dmu
  (`energy_average`), F_ss = F0 + (F90 - F0) / 21 Schlick's hemispherical average Fresnel
  (`multiscatter_fresnel`). A white metal (F0 = F90 = 1) then reflects a uniform
  environment exactly at every roughness and view. F_ms is per vertex (a header texel);
  E is read at the view. A Principled mix of metal and dielectric takes one F_ms from its
  mixed F0 and F90 (Cycles compensates the two layers apart: the same for metallic 0 or 1).
  Not modelled: coat, sheen, anisotropy, multiscatter's few-per-mille brightening of the
  dielectric layer's albedo in the diffuse dimming.

Shadows (approximate). Shadowed glossy PRT proper needs an N^2 x N^2 transfer matrix
per vertex (1 M vertices x 64 x 64 floats: 16 GB), so the lobe is instead dimmed by the
vertex's diffuse visibility of the current lighting,

    s = lum(sum_i T_sh,i L_i) / lum(sum_i T_un,i L_i),  clamped to [0, 1],

T_sh the traced (shadowed) diffuse transfer, T_un the unshadowed one (lambda_l Y_i(n)
/ pi): the fraction of the lighting the vertex sees, as its cosine weighs it. Exact for
one small light; for several it is their visibility averaged by diffuse weight. The
texture carries D = T_sh - T_un per glossy vertex (zero when unshadowed, so s = 1:
nothing changes), written once per bake, so light edits cost nothing more. Measured on
a glossy floor with an occluding plate against Cycles with shadows: relative RMSE 0.38
-> 0.12 at roughness 0.7, 1.09 -> 0.39 at 0.4 (tests/blender/test_glossy_shadows.py).

Precision: the table is float64; shading happens in float32 on the GPU (display
precision); `shade` is its float64 numpy twin.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from .basis import sh_basis

TABLE_PATH = Path(__file__).resolve().parent / "ggx_zh_table.npz"
MAX_GLOSSY_ORDER = 8          # the shader's loop bound (64 coefficients)
TEXTURE_WIDTH = 8192          # texels per row of the coefficient texture
MAX_TEXTURE_ROWS = 16384      # GL_MAX_TEXTURE_SIZE of every GPU (and llvmpipe) shgrad targets
HEADER_TEXELS = 3             # (F0.rgb, roughness), (F90.rgb, F0_d), (F_ms.rgb, 0) per glossy vertex
LUMA = (0.2126, 0.7152, 0.0722)   # Rec. 709: how the specular occlusion weighs the channels
WINDOWS = ("none", "hanning", "lanczos")
DEFAULT_WINDOW = "none"       # see the report: windowing did not lower the error against Cycles
MIN_ALBEDO = 1e-4             # E below this (never in the table) is taken as this in the multiscatter gain



@lru_cache(maxsize=1)
def table() -> dict:
    """The committed ZH table: roughness (R,), mu (U,), A and B (R, U, 16), and its stated errors."""
    with np.load(TABLE_PATH) as z:
        return {k: np.array(z[k]) for k in z.files}


@lru_cache(maxsize=1)
def energy_average() -> np.ndarray:
    """E_avg (R,) per roughness row of the table: 2 int_0^1 E(mu) mu dmu of the F = 1 lobe's
    directional albedo E = A_0 + B_0 of the centre lobe, integrated exactly over the table's
    piecewise-linear interpolation in mu (what `lookup_lobes` and the shader read)."""
    t = table()
    E = t["lobe_A"][:, :, 0, 0] + t["lobe_B"][:, :, 0, 0]
    mu = np.asarray(t["mu"], np.float64)
    a, b, Ea, Eb = mu[:-1], mu[1:], E[:, :-1], E[:, 1:]
    return 2.0 * np.sum((b - a) / 6.0 * (Ea * (2 * a + b) + Eb * (a + 2 * b)), axis=1)


def multiscatter_fresnel(roughness, f0, f90) -> np.ndarray:
    """F_ms (K, 3) of Multiscatter GGX (module docstring) for roughness (K,) and the Schlick
    weights F0, F90 (K, 3); E_avg read linearly in roughness, as the table's rows are."""
    ea = energy_average()
    fr = np.clip(np.asarray(roughness, np.float64).reshape(-1), 0.0, 1.0) * (len(ea) - 1)
    i0 = np.minimum(np.floor(fr).astype(np.int64), len(ea) - 2)
    t = fr - i0
    e_avg = ((1 - t) * ea[i0] + t * ea[i0 + 1])[:, None]
    f0 = np.asarray(f0, np.float64).reshape(-1, 3)
    fss = f0 + (np.asarray(f90, np.float64).reshape(-1, 3) - f0) / 21.0
    return fss * e_avg / (1.0 - fss * (1.0 - e_avg))


def lookup(roughness, mu, order: int):
    """(A, B, axis): A and B (K, order) and the lobe axis fraction (K,), the table read
    bilinearly at (roughness, mu), clamped to [0, 1]. Exactly the shader's arithmetic
    (cell index from floor, clamped to the last cell)."""
    t = table()
    A, B = t["A"], t["B"]
    nr, nu = A.shape[0], A.shape[1]
    fr = np.clip(np.asarray(roughness, np.float64), 0.0, 1.0) * (nr - 1)
    fu = np.clip(np.asarray(mu, np.float64), 0.0, 1.0) * (nu - 1)
    i0 = np.minimum(np.floor(fr).astype(np.int64), nr - 2)
    j0 = np.minimum(np.floor(fu).astype(np.int64), nu - 2)
    tr, tu = (fr - i0)[:, None], (fu - j0)[:, None]

    def bil(T):
        T = T[:, :, :order]
        return ((1 - tr) * (1 - tu) * T[i0, j0] + tr * (1 - tu) * T[i0 + 1, j0]
                + (1 - tr) * tu * T[i0, j0 + 1] + tr * tu * T[i0 + 1, j0 + 1])
    return bil(A), bil(B), bil(t["axis"][:, :, None])[:, 0]


def lookup_lobes(roughness, mu, order: int):
    """(WA, WB, axis, delta): the three-lobe weights WA, WB (K, LOBES, order), the centre
    axis fraction (K,) and the lobe spacing delta (K,) in radians, read bilinearly at
    (roughness, mu) like `lookup` (and the shader)."""
    t = table()
    nr, nu = t["lobe_A"].shape[:2]
    fr = np.clip(np.asarray(roughness, np.float64), 0.0, 1.0) * (nr - 1)
    fu = np.clip(np.asarray(mu, np.float64), 0.0, 1.0) * (nu - 1)
    i0 = np.minimum(np.floor(fr).astype(np.int64), nr - 2)
    j0 = np.minimum(np.floor(fu).astype(np.int64), nu - 2)
    tr, tu = fr - i0, fu - j0

    def bil(T):
        sh = (-1,) + (1,) * (T.ndim - 2)
        a, b = tr.reshape(sh), tu.reshape(sh)
        return ((1 - a) * (1 - b) * T[i0, j0] + a * (1 - b) * T[i0 + 1, j0]
                + (1 - a) * b * T[i0, j0 + 1] + a * b * T[i0 + 1, j0 + 1])
    delta = np.broadcast_to(t["lobe_delta"][:, None], (nr, nu))
    return (bil(t["lobe_A"][:, :, :, :order]), bil(t["lobe_B"][:, :, :, :order]), bil(t["axis"]), bil(delta))


def lobe_signs() -> np.ndarray:
    """Each lobe's axis offset in units of delta (the table's; the shader's constants)."""
    return np.asarray(table()["lobe_signs"], np.float64)


def lobe_axes(normals, views, axis_fraction, offset=0.0) -> np.ndarray:
    """Unit lobe axes (K, 3): in the plane of incidence at axis_fraction * theta_o + offset
    (radians) from the normal toward the mirror direction (1, 0: the mirror direction itself;
    a negative angle leans toward the view)."""
    mu = np.clip(np.sum(normals * views, axis=1), -1.0, 1.0)
    R = 2 * mu[:, None] * normals - views
    t = R - mu[:, None] * normals
    tl = np.linalg.norm(t, axis=1)
    t = np.where(tl[:, None] > 1e-7, t / np.maximum(tl, 1e-30)[:, None], 0.0)
    ta = axis_fraction * np.arccos(mu) + offset
    return np.cos(ta)[:, None] * normals + np.sin(ta)[:, None] * t


def window(order: int, kind: str = DEFAULT_WINDOW) -> np.ndarray:
    """Per-band factors w_l, l < order: none (1), Hanning (1 + cos(pi l / order)) / 2, or
    Lanczos sigma factors sinc(l / order)."""
    if kind not in WINDOWS:
        raise ValueError(f"window must be one of {WINDOWS}, got {kind!r}")
    l = np.arange(order, dtype=np.float64)
    if kind == "hanning":
        return 0.5 * (1.0 + np.cos(np.pi * l / order))
    if kind == "lanczos":
        return np.sinc(l / order)
    return np.ones(order)


REFERENCE_MU = 0.5     # the view the plan sizes a lobe's bands for: 60 degrees from the normal


def energy_beyond(roughness: float, order: int, mu: float = REFERENCE_MU) -> float:
    """Fraction of the lobe's squared L2 norm in bands l >= order, seen at n.w_o = mu.

    A lobe seen obliquely is narrower across the plane of incidence and needs more bands
    than seen along the normal (at r = 0.7: 8.6 % beyond N = 4 at mu = 0.45 against
    0.4 % at mu = 1), and the three-lobe sum follows its shape, so what is left is this
    truncation. Two estimates, the larger returned: the tabulated per-band energies at mu
    (bands < 16, read linearly between roughness rows and mu columns; beyond 16 bands
    unseen), and the normal view's from 'norm2', the lobe's whole squared norm by
    quadrature (so bands beyond the table count for sharp lobes)."""
    t = table()
    r = float(np.clip(roughness, 0.0, 1.0))
    if r <= 0.0:
        return 1.0
    rows = t["roughness"]
    g = np.array([np.interp(r, rows, t["A"][:, -1, l] + t["B"][:, -1, l]) for l in range(t["A"].shape[2])])
    norm2 = float(np.exp(np.interp(r, rows[1:], np.log(t["norm2"][1:]))))
    kept = float(np.sum((2 * np.arange(order) + 1) / (4 * np.pi) * g[:order] ** 2))
    normal = float(np.clip(1.0 - kept / norm2, 0.0, 1.0))
    E = t["band_energy"][1:]                                    # (R - 1, U, bands): r = 0 is a delta
    frac = 1.0 - np.sum(E[:, :, :order], axis=2) / np.sum(E, axis=2)   # (R - 1, U)
    by_row = np.array([np.interp(float(np.clip(mu, 0.0, 1.0)), t["mu"], f) for f in frac])
    oblique = float(np.interp(r, rows[1:], by_row)) if r >= rows[1] else float(by_row[0])
    return float(np.clip(max(normal, oblique), 0.0, 1.0))


def order_for(roughness: float, tolerance: float, max_order: int = MAX_GLOSSY_ORDER) -> int:
    """Smallest N whose lobe energy beyond N, at the reference view (REFERENCE_MU), is within
    `tolerance` (max_order if none is)."""
    for n in range(1, max_order + 1):
        if energy_beyond(roughness, n) <= tolerance:
            return n
    return max_order


# ----------------------------------------------------------------------- shading (numpy twin)

def view_directions(positions, view_origin) -> np.ndarray:
    """Unit vectors toward the viewer: view_origin = (x, y, z, 1) a camera position,
    (dx, dy, dz, 0) a direction toward an orthographic camera."""
    vo = np.asarray(view_origin, dtype=np.float64)
    v = vo[:3] - np.asarray(positions, dtype=np.float64) * vo[3]
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def specular_occlusion(coeffs, normals, visibility) -> np.ndarray:
    """s (K,) in [0, 1] (module docstring): 1 + lum(sum D_i L_i) / lum(sum T_un,i L_i) with
    visibility D = T_sh - T_un (K, N*N); 1 where the unshadowed lighting is not positive."""
    coeffs = np.asarray(coeffs, dtype=np.float64)
    N = int(round(math.sqrt(coeffs.shape[1])))
    from .transfer import diffuse_transfer_vectors

    luma = np.asarray(LUMA)
    den = np.einsum("ki,kic->kc", diffuse_transfer_vectors(normals, N), coeffs) @ luma
    num = np.einsum("ki,kic->kc", np.asarray(visibility, np.float64)[:, :N * N], coeffs) @ luma
    ok = den > 1e-30
    return np.where(ok, np.clip((den + num) / np.where(ok, den, 1.0), 0.0, 1.0), 1.0)


def shade(coeffs, normals, positions, view_origin, roughness, f0, f90, f0d, diffuse, *,
          window_factors=None, visibility=None, fms=None) -> np.ndarray:
    """RGB radiance (K, 3) the glossy shader writes: diffuse (K, 3) dimmed by the dielectric
    layer plus the clamped glossy lobe, from lighting coefficients (K, N*N, 3); visibility
    (K, N*N): shadowed minus unshadowed diffuse transfer, for the specular occlusion; fms
    (K, 3): Multiscatter GGX's F_ms (multiscatter_fresnel; None or 0: single-scatter GGX)."""
    coeffs = np.asarray(coeffs, dtype=np.float64)
    N = int(round(math.sqrt(coeffs.shape[1])))
    n = np.asarray(normals, dtype=np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    v = view_directions(positions, view_origin)
    mu = np.sum(n * v, axis=1)
    WA, WB, S, delta = lookup_lobes(roughness, mu, N)
    w = np.ones(N) if window_factors is None else np.asarray(window_factors, np.float64)[:N]
    band = np.repeat(np.arange(N), 2 * np.arange(N) + 1)
    ga = np.zeros((len(n), N * N))                 # sum over the lobes of weight x basis at its axis
    gb = np.zeros((len(n), N * N))
    for j, sj in enumerate(lobe_signs()):
        Y = sh_basis(N, lobe_axes(n, v, S, sj * delta))
        ga += (WA[:, j] * w)[:, band] * Y
        gb += (WB[:, j] * w)[:, band] * Y
    spec = np.einsum("ki,kic->kc", ga, coeffs) * f0 + np.einsum("ki,kic->kc", gb, coeffs) * f90
    if visibility is not None:
        spec = spec * specular_occlusion(coeffs, n, visibility)[:, None]
    if fms is not None:   # the energy single scattering loses: E = the F = 1 albedo, band 0 of the centre lobe
        E = np.maximum(WA[:, 0, 0] + WB[:, 0, 0], MIN_ALBEDO)
        spec = spec * (1.0 + np.asarray(fms, np.float64) * ((1.0 - E) / E)[:, None])
    f0d = np.asarray(f0d, np.float64)
    dim = 1.0 - (f0d * WA[:, 0, 0] + np.minimum(1.0, 50.0 * f0d) * WB[:, 0, 0])   # band 0: the centre lobe
    out = np.asarray(diffuse, np.float64) * dim[:, None] + np.maximum(spec, 0.0)
    back = mu <= 0.0                                 # seen from behind: diffuse only
    out[back] = np.asarray(diffuse, np.float64)[back]
    return out


# ----------------------------------------------------------------------- GPU layout

def texels_per_vertex(order: int) -> int:
    """Header, the R, G, B coefficients and the visibility rows D, each in vec4 quads."""
    return HEADER_TEXELS + 4 * (-(-order * order // 4))


def texture_shape(count: int, order: int) -> tuple:
    """Shape (H, TEXTURE_WIDTH, 4) of the coefficient texture for `count` glossy vertices.
    Raises InvalidInputError when it would pass MAX_TEXTURE_ROWS rows (2 M glossy vertices
    at N = 8, 4.5 M at N = 5): one texture is what the shader reads."""
    rows = max(1, -(-count * texels_per_vertex(order) // TEXTURE_WIDTH))
    if rows > MAX_TEXTURE_ROWS:
        from .errors import InvalidInputError

        most = MAX_TEXTURE_ROWS * TEXTURE_WIDTH // texels_per_vertex(order)
        raise InvalidInputError(f"{count} glossy vertices at {order} bands need a {rows}-row coefficient texture "
                                f"(at most {MAX_TEXTURE_ROWS}): at most {most} glossy vertices at this order; "
                                f"lower the order or make some materials diffuse")
    return (rows, TEXTURE_WIDTH, 4)


def coefficient_layout(order: int) -> dict:
    """Where pack_texture puts the coefficients, in floats of the flattened texture: vertex g's
    coefficient i of channel c at offset + g * point_stride + c * chan_stride + i."""
    quads = -(-order * order // 4)
    return dict(offset=4 * HEADER_TEXELS, point_stride=4 * texels_per_vertex(order), chan_stride=4 * quads,
                n_coeffs=order * order)


def write_header(out, G, per, roughness, f0, f90, f0d, visibility=None, order: int = 0, fms=None):
    """The per-bake parts of each record of `per` texels: header texels first, the visibility
    rows (zero when None: unshadowed) last."""
    block = out.reshape(-1, 4)[:G * per].reshape(G, per, 4)
    block[:, 0, :3] = f0
    block[:, 0, 3] = roughness
    block[:, 1, :3] = f90
    block[:, 1, 3] = f0d
    block[:, 2, :3] = 0.0 if fms is None else fms
    block[:, 2, 3] = 0.0
    if order:
        quads = -(-order * order // 4)
        vis = np.zeros((G, 4 * quads), np.float32)
        if visibility is not None:
            vis[:, :order * order] = np.asarray(visibility)[:, :order * order]
        block[:, per - quads:, :] = vis.reshape(G, quads, 4)
    return out


def pack_texture(coeffs, roughness, f0, f90, f0d, out: np.ndarray | None = None, visibility=None,
                 fms=None) -> np.ndarray:
    """The coefficient texture (H, TEXTURE_WIDTH, 4) float32, one glossy vertex after another:
    texel 0 = (F0.rgb, roughness), texel 1 = (F90.rgb, F0_d), texel 2 = (F_ms.rgb, 0) (zero:
    single-scatter GGX), then the coefficients
    channel-major (R, G, B), each channel padded to a multiple of 4 (one vec4 holds
    coefficients 4j .. 4j+3), then the visibility rows D the same way (zero: unshadowed).
    Vertex g starts at texel g * texels_per_vertex(N)."""
    coeffs = np.asarray(coeffs)
    G, NN = coeffs.shape[0], coeffs.shape[1]
    N = int(round(math.sqrt(NN)))
    per = texels_per_vertex(N)
    quads = -(-NN // 4)
    shape = texture_shape(G, N)
    if out is None or out.shape != shape or out.dtype != np.float32:
        out = np.zeros(shape, np.float32)
    write_header(out, G, per, roughness, f0, f90, f0d, visibility, N, fms)
    block = out.reshape(-1, 4)[:G * per].reshape(G, per, 4)
    chan = np.zeros((G, 3, quads * 4), np.float32)
    chan[:, :, :NN] = np.transpose(coeffs, (0, 2, 1))
    block[:, HEADER_TEXELS:HEADER_TEXELS + 3 * quads, :] = chan.reshape(G, 3 * quads, 4)
    return out


@lru_cache(maxsize=32)
def table_texture(order: int, window_kind: str = DEFAULT_WINDOW) -> np.ndarray:
    """The lobe table for the shader, (R * U + 1, 2 * LOBES * order + 2) float32 (R32F): row
    i * U + j holds w_l WA_jl for lobe j = 0.. and l < order (lobe after lobe), then w_l WB_jl
    the same way (the window folded in), then the centre axis fraction and delta, at
    roughness row i, mu column j; the last row holds lambda_l / pi in its first order columns."""
    t = table()
    WA, WB = t["lobe_A"][:, :, :, :order], t["lobe_B"][:, :, :, :order]
    w = window(order, window_kind)
    R, U, J = WA.shape[:3]
    delta = np.broadcast_to(t["lobe_delta"][:, None, None], (R, U, 1))
    cols = np.concatenate([(WA * w).reshape(R, U, J * order), (WB * w).reshape(R, U, J * order),
                           t["axis"][:, :, None], delta], axis=2)
    # one more row: lambda_l / pi, l < order (the unshadowed diffuse transfer's band weights,
    # for the specular occlusion)
    from .transfer import clamped_cosine_bands

    extra = np.zeros((1, 2 * J * order + 2))
    extra[0, :order] = clamped_cosine_bands(order) / np.pi
    out = np.ascontiguousarray(np.r_[cols.reshape(R * U, 2 * J * order + 2), extra], np.float32)
    out.flags.writeable = False   # cached and shared (a light edit reuses it, and its upload)
    return out


# ----------------------------------------------------------------------- what the drawing paths upload

@dataclass
class GlossyDraw:
    """Everything the glossy shader variant needs besides positions and diffuse radiance.

    normals (M, 3) float32 and gloss_index (M,) int32 per drawn vertex (-1: diffuse only);
    texture: pack_texture's (H, TEXTURE_WIDTH, 4) float32; table: table_texture's float32
    (cached: the same object while order and window stay); order: bands the lobe sum uses
    (<= MAX_GLOSSY_ORDER). source: the glossy_token of the bake whose per-vertex arrays
    and texture headers these are (a light edit on it rewrites only the texture's
    coefficients; a token, not the bake, so that a GlossyDraw pickles). window: the band
    window folded into the table."""
    normals: np.ndarray
    gloss_index: np.ndarray
    texture: np.ndarray
    table: np.ndarray
    order: int
    source: object = None
    window: str = DEFAULT_WINDOW

    @property
    def texture_shape(self) -> tuple:
        """The drawn texture's shape (as GlossyNodes.texture_shape)."""
        return self.texture.shape

    @property
    def nbytes(self) -> int:
        return int(self.normals.nbytes + self.gloss_index.nbytes + self.texture.nbytes + self.table.nbytes)


def draw_order(bake, order: int | None) -> int:
    """The bands a drawing of the bake's glossy receivers uses: `order`, default the plan's glossy
    order, else min(plan order, MAX_GLOSSY_ORDER), never above either."""
    N = order or getattr(bake.plan, "glossy_order", 0) or min(bake.plan.order, MAX_GLOSSY_ORDER)
    return int(min(N, bake.plan.order, MAX_GLOSSY_ORDER))


def per_vertex_draw(bake, N: int, texture: np.ndarray, per: int | None = None):
    """The per-bake parts of a glossy drawing: normals and glossy indices per drawn vertex, and
    the headers and visibility rows written into `texture`, records of `per` texels (default
    texels_per_vertex(N): the drawn texture's)."""
    gi, m = bake.glossy.index, bake.glossy.material
    normals = np.ascontiguousarray(bake.receivers.normals, dtype=np.float32)
    index = np.full(len(bake.receivers), -1, dtype=np.int32)
    index[gi] = np.arange(len(gi), dtype=np.int32)
    write_header(texture, len(gi), per or texels_per_vertex(N), m["roughness"], m["f0"], m["f90"], m["f0d"],
                  bake.glossy_visibility_rows(N), N, m["fms"])
    return normals, index


def draw_inputs(bake, *, order: int | None = None, window_kind: str = DEFAULT_WINDOW,
                previous: GlossyDraw | None = None) -> GlossyDraw | None:
    """GlossyDraw for a PreviewBake (None when it has no glossy receiver): the bake's
    interpolated + stiff-corrected coefficients, truncated to `order` bands (default the
    plan's glossy order, else min(plan order, MAX_GLOSSY_ORDER)), written as float32 into
    the texture by the native interpolation (PreviewBake.glossy_coefficients_f32): the texture
    pack_texture(bake.glossy_coefficients()[:, :N*N], ...) gives, each coefficient row within
    the float32 accumulation's bound of it (bit for bit with edit_tolerance 0). `previous`: reuse
    its per-vertex arrays and texture buffer (of the same bake, its headers too: a light
    edit then rewrites only the coefficients)."""
    gi = bake.glossy.index
    if len(gi) == 0:
        return None
    N = draw_order(bake, order)
    shape = texture_shape(len(gi), N)
    if (previous is not None and previous.order == N and len(previous.gloss_index) == len(bake.receivers)
            and previous.texture.shape == shape and previous.texture.dtype == np.float32
            and previous.texture.flags.c_contiguous):
        tex, same_bake = previous.texture, previous.source is bake.glossy.token
    else:
        tex, same_bake = np.zeros(shape, np.float32), False   # padding and the unused tail stay zero
    if same_bake:
        normals, index = previous.normals, previous.gloss_index
    else:
        normals, index = per_vertex_draw(bake, N, tex)
    # the same bake's texture again (a light edit): only the rows of the cells it changed enough
    bake.glossy_coefficients_f32(tex.reshape(-1), **coefficient_layout(N), incremental=same_bake)
    return GlossyDraw(normals, index, tex, table_texture(N, window_kind), N, source=bake.glossy.token,
                      window=window_kind)


def unpack_draw(draw: GlossyDraw) -> dict:
    """A GlossyDraw's per-vertex inputs as the float32 values its texture holds (pack_texture's
    inverse): order, window, receivers (G,) (the glossy rows), coefficients (G, N*N, 3),
    roughness (G,), f0 (G, 3), f90 (G, 3), f0d (G,), fms (G, 3), visibility (G, N*N). draw_from_arrays of
    them packs the same texture, bit for bit."""
    N, index = int(draw.order), np.asarray(draw.gloss_index)
    glossy = np.flatnonzero(index >= 0)
    G, NN, per, quads = len(glossy), N * N, texels_per_vertex(N), -(-N * N // 4)
    receivers = np.empty(G, np.int64)
    receivers[index[glossy]] = glossy          # record g belongs to receiver receivers[g]
    block = np.asarray(draw.texture, np.float32).reshape(-1, 4)[:G * per].reshape(G, per, 4)
    chan = block[:, HEADER_TEXELS:HEADER_TEXELS + 3 * quads, :].reshape(G, 3, 4 * quads)[:, :, :NN]
    vis = block[:, per - quads:, :].reshape(G, 4 * quads)[:, :NN]
    return dict(order=np.array(N, np.int64), window=np.array(draw.window), receivers=receivers,
                coefficients=np.ascontiguousarray(chan.transpose(0, 2, 1)), roughness=block[:, 0, 3].copy(),
                f0=block[:, 0, :3].copy(), f90=block[:, 1, :3].copy(), f0d=block[:, 1, 3].copy(),
                fms=block[:, 2, :3].copy(), visibility=np.ascontiguousarray(vis))


def draw_from_arrays(normals, receivers, coefficients, roughness, f0, f90, f0d, fms, visibility,
                     window_kind: str = DEFAULT_WINDOW) -> GlossyDraw:
    """A GlossyDraw from stored per-vertex inputs (unpack_draw's; a lighting cache's): normals
    (M, 3) of every drawn vertex, receivers (G,) the vertex of each glossy record."""
    coefficients = np.asarray(coefficients, np.float32)
    N = int(round(math.sqrt(coefficients.shape[1])))
    normals = np.ascontiguousarray(normals, dtype=np.float32)
    index = np.full(len(normals), -1, dtype=np.int32)
    index[np.asarray(receivers, np.int64)] = np.arange(len(receivers), dtype=np.int32)
    tex = pack_texture(coefficients, np.asarray(roughness, np.float32), np.asarray(f0, np.float32),
                       np.asarray(f90, np.float32), np.asarray(f0d, np.float32),
                       visibility=np.asarray(visibility, np.float32), fms=np.asarray(fms, np.float32))
    return GlossyDraw(normals, index, tex, table_texture(N, window_kind), N, window=window_kind)
