"""The GGX zonal-harmonic table and glossy shading (core/glossy.py) against direct
numerical integration of the GGX BRDF, written here independently of
tools/gen_ggx_zh.py: this file integrates over the incident direction in the
normal's frame (polar Gauss-Legendre on [0, pi/2], trapezoid in azimuth), the
generator over the half vector with GGX's own CDF."""
from __future__ import annotations

import numpy as np
import pytest

from shgrad_addon.core import LightSet, plan_scene, sh_eval
from shgrad_addon.core import glossy
from shgrad_addon.core import glossy_materials  # noqa: E402
from shgrad_addon.core.basis import sh_basis
from shgrad_addon.core.bake import PreviewBake
from shgrad_addon.core.receivers import Receivers
from shgrad_addon.core.transfer import diffuse_transfer_vectors


def _lambda(a2, c):
    return 0.5 * (np.sqrt(1.0 + a2 * (1.0 - c * c) / (c * c)) - 1.0)


def ggx_kernel(wi, wo, alpha, fresnel_weight=None):
    """f(wi, wo) * max(0, n.wi) with n = z: GGX D, height-correlated Smith G2, F = 1."""
    a2 = alpha * alpha
    h = wi + wo
    h = h / np.linalg.norm(h, axis=-1, keepdims=True)
    D = a2 / (np.pi * (h[..., 2] ** 2 * (a2 - 1.0) + 1.0) ** 2)
    mui, muo = wi[..., 2], wo[2]
    G = 1.0 / (1.0 + _lambda(a2, np.maximum(mui, 1e-12)) + _lambda(a2, muo))
    k = np.where(mui > 0, D * G / (4.0 * muo), 0.0)
    if fresnel_weight == "schlick":
        k = k * (1.0 - np.sum(wi * h, axis=-1)) ** 5
    return k


def hemisphere_rule(n_theta=500, n_phi=1000):
    x, w = np.polynomial.legendre.leggauss(n_theta)
    t, wt = (x + 1.0) * np.pi / 4, w * np.pi / 4
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    T, P = np.meshgrid(t, phi, indexing="ij")
    wi = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1)
    dw = np.sin(T) * wt[:, None] * (2 * np.pi / n_phi)
    return wi, dw


def legendre(n, t):
    out = [np.ones_like(t), t]
    for k in range(2, n):
        out.append(((2 * k - 1) * t * out[-1] - (k - 1) * out[-2]) / k)
    return np.array(out[:n])


def direct_moments(r, mu, bands=9):
    """A_l, B_l about the table's own axis, by direct quadrature over w_i."""
    wi, dw = hemisphere_rule()
    wo = np.array([np.sqrt(1 - mu * mu), 0.0, mu])
    _, _, S = glossy.lookup([r], [mu], 1)
    ta = S[0] * np.arccos(mu)
    axis = np.array([-np.sin(ta), 0.0, np.cos(ta)])
    k = ggx_kernel(wi, wo, r * r)
    ks = ggx_kernel(wi, wo, r * r, "schlick")
    P = legendre(bands, wi @ axis)
    return (P * ((k - ks) * dw)).sum((1, 2)), (P * (ks * dw)).sum((1, 2))


# The table's own quadrature error is 8.8e-4 at its sharpest rows (stored, measured by
# halving the rules); for r >= 0.3 both integrations agree far better: 1e-5 leaves room
# for this file's coarser rule.
@pytest.mark.parametrize("r,mu", [(0.3, 1.0), (0.5, 0.5), (0.7, 0.25), (1.0, 0.75), (0.4, 0.125)])
def test_table_nodes_equal_direct_integration_of_ggx(r, mu):
    a, b = direct_moments(r, mu)
    A, B, _ = glossy.lookup([r], [mu], 9)
    np.testing.assert_allclose(A[0], a, atol=1e-5)
    np.testing.assert_allclose(B[0], b, atol=1e-5)


def test_directional_albedo_is_exact_at_nodes():
    """A_0 + B_0 is the lobe's albedo: a uniform white environment reflects exactly that."""
    wi, dw = hemisphere_rule()
    for r, mu in [(0.2, 1.0), (0.6, 0.5), (0.9, 0.3125)]:
        wo = np.array([np.sqrt(1 - mu * mu), 0.0, mu])
        albedo = float(np.sum(ggx_kernel(wi, wo, r * r) * dw))
        A, B, _ = glossy.lookup([r], [mu], 1)
        assert abs(A[0, 0] + B[0, 0] - albedo) < 2e-5


def test_bilinear_lookup_between_nodes_within_the_stated_error():
    """Cell midpoints (the worst place for bilinear interpolation) against direct integration,
    relative to the albedo, bands l <= 8, views with mu >= 1/16: within the generator's stated
    bilinear_error (stored with the table)."""
    stated = float(glossy.table()["bilinear_error"])
    assert stated < 0.02
    for r, mu in [(0.325, 0.53125), (0.675, 0.21875), (0.925, 0.90625)]:
        a, b = direct_moments(r, mu)
        A, B, _ = glossy.lookup([r], [mu], 9)
        alb = a[0] + b[0]
        assert np.abs(A[0] - a).max() / alb <= stated + 1e-4
        assert np.abs(B[0] - b).max() / alb <= stated + 1e-4


# ----------------------------------------------------------------------- against the true BRDF integral

QUAD = np.array([[-0.5, -0.5, 1.5], [0.5, -0.5, 1.5], [0.5, 0.5, 1.5], [-0.5, 0.5, 1.5]])
VIEWS = [((0, 0, 0), (0, 0, 1)), ((0.6, 0, 0), (-0.6, 0, 1)), ((1.0, 0.3, 0), (1, 0.3, 1.2)),
         ((0.3, 0, 0), (-1, 0, 0.5)), ((2, 0, 0), (2, 0, 1.5))]


def true_glossy(x, wo, r, nq=160):
    """Radiance from the unit-radiance square QUAD reflected by a GGX floor (n = z, F = 1)."""
    u, w = np.polynomial.legendre.leggauss(nq)
    u, w = 0.5 * (u + 1), 0.5 * w
    p0, e1, e2 = QUAD[0], QUAD[1] - QUAD[0], QUAD[3] - QUAD[0]
    P = p0 + u[:, None, None] * e1 + u[None, :, None] * e2
    d = P - x
    dist = np.linalg.norm(d, axis=-1)
    wi = d / dist[..., None]
    dA = w[:, None] * w[None, :] * np.linalg.norm(np.cross(e1, e2))
    return float(np.sum(ggx_kernel(wi, wo, r * r) * np.abs(wi[..., 2]) / dist ** 2 * dA))


def zh_glossy(x, wo, r, N):
    ls = LightSet.from_polygons(QUAD, [4], [[1.0, 1.0, 1.0]], two_sided=True)
    coeffs = sh_eval(x[None], ls, N, gradients=False)
    one = np.ones((1, 3))
    return float(glossy.shade(coeffs, [[0, 0, 1.0]], x[None], np.r_[x + wo, 1.0], [r], one, one, [0.0],
                              np.zeros((1, 3)))[0, 0])


def _errors(r, N):
    out, peak = [], 0.0
    for x, v in VIEWS:
        x, wo = np.array(x, float), np.array(v, float) / np.linalg.norm(v)
        t = true_glossy(x, wo, r)
        out.append(zh_glossy(x, wo, r, N) - t)
        peak = max(peak, t)
    return np.abs(out) / peak


# Measured (error / brightest view, 5 views of a 1 m square 1.5 m above the floor), with
# the table's three-lobe sum; each bound is the measured worst plus ~30 % (and at least
# 0.01). What a single zonal lobe left at N = 16 -- the lobe's asymmetry, worst for rough
# lobes seen obliquely (r = 0.7: 18 % with one lobe about the fitted axis, 29 % about the
# mirror direction) -- is now 0.4-0.8 %; r = 0.4 at N = 8 is band truncation (8 % of the
# lobe's energy lies beyond), which more lobes cannot change.
# Measured worst: (0.4, 16) 0.0077, (0.7, 8) 0.0053, (0.7, 16) 0.0036, (1.0, 8) 0.0073, (0.4, 8) 0.142.
ZH_BOUNDS = {(0.4, 16): 0.011, (0.7, 8): 0.01, (0.7, 16): 0.01, (1.0, 8): 0.01, (0.4, 8): 0.18}


@pytest.mark.parametrize("r,N", sorted(ZH_BOUNDS))
def test_zonal_lobe_matches_the_true_brdf_integral_of_an_area_light(r, N):
    err = _errors(r, N)
    assert err.max() <= ZH_BOUNDS[(r, N)], err


# ----------------------------------------------------------------------- windows, order choice

def test_windows_are_one_at_band_zero_and_decrease():
    for kind in glossy.WINDOWS:
        w = glossy.window(6, kind)
        assert w[0] == 1.0 and np.all(np.diff(w) <= 0) and np.all(w > 0)


def test_sharper_lobes_need_more_bands():
    assert glossy.energy_beyond(0.7, 8) < 0.01 < glossy.energy_beyond(0.4, 8)
    # (r = 1 needs a band more than r = 0.7: its horizon-clipped lobe is less smooth)
    orders = [glossy.order_for(r, 0.01, max_order=16) for r in (0.7, 0.5, 0.4)]
    assert orders == sorted(orders) and orders[-1] > orders[0]
    assert glossy.order_for(0.2, 0.01) == glossy.MAX_GLOSSY_ORDER   # beyond what the shader affords


def _floor(n=12, size=4.0, **material):
    t = np.linspace(-size / 2, size / 2, n + 1)
    X, Y = np.meshgrid(t, t)
    pos = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    return Receivers.from_arrays(pos, np.tile([0, 0, 1.0], (len(pos), 1)), 0.8, **material)


def _light(z=1.5, s=0.5, L=10.0):
    V = np.array([[-s, -s, z], [-s, s, z], [s, s, z], [s, -s, z]])   # facing down
    return LightSet.from_polygons(V, [4], [[L, L, L]])


def test_plan_raises_the_order_for_glossy_and_says_when_a_lobe_is_too_sharp():
    diffuse = plan_scene(_light(), _floor(), 0.02, verify_samples=0)
    rough = plan_scene(_light(), _floor(bsdf=2, roughness=0.8), 0.02, verify_samples=0)
    sharp = plan_scene(_light(), _floor(bsdf=2, roughness=0.2), 0.02, verify_samples=0)
    assert diffuse.glossy_receivers == 0 and diffuse.glossy_order == 0
    assert rough.glossy_receivers == len(_floor()) and rough.order >= diffuse.order
    assert sharp.order >= rough.order and sharp.glossy_order == glossy.MAX_GLOSSY_ORDER
    assert not any("too sharp" in n for n in rough.notes)
    assert any("too sharp" in n for n in sharp.notes)
    assert sharp.glossy_energy_beyond > 0.5


def test_principled_and_glossy_weights():
    rec = _floor(n=1, bsdf=[1, 1, 2, 0], roughness=0.5, metallic=[1.0, 0.25, 0.0, 0.0],
                 specular_level=[0.5, 0.5, 0.5, 0.5], ior=1.5, specular_colour=[0.9, 0.5, 0.1])
    f0, f90, f0d, albedo = glossy_materials.material_weights(rec)
    # the dielectric's Schlick F0 for IOR 1.5 (0.0464, not 0.04: the curve of the exact Fresnel's
    # albedo, test_the_dielectric_schlick_curve_keeps_cycles_exact_fresnel_albedo)
    D = float(glossy_materials.dielectric_schlick(1.5, 0.5)[0])
    np.testing.assert_allclose(f0[0], [0.9, 0.5, 0.1])          # metal: F0 = base colour
    np.testing.assert_allclose(f90[0], 1.0)
    np.testing.assert_allclose(albedo[0], 0.0)                  # no diffuse part
    # a quarter metal: F0 mixes the base colour with the dielectric's
    np.testing.assert_allclose(f0[1], 0.25 * np.array([0.9, 0.5, 0.1]) + 0.75 * D)
    np.testing.assert_allclose(f90[1], 1.0)
    np.testing.assert_allclose(f0d[1], D)
    np.testing.assert_allclose(albedo[1], 0.75 * 0.8)
    # no metal: the dielectric layer alone (Cycles' default material), diffuse undimmed here
    # (the shader dims it by the layer's albedo); Specular IOR Level 0 leaves it diffuse
    plain = _floor(n=1, bsdf=1, metallic=0.0)
    assert len(glossy_materials.glossy_indices(plain)) == len(plain)
    p_f0, p_f90, p_f0d, p_albedo = glossy_materials.material_weights(plain)
    np.testing.assert_allclose(p_f0, D)
    np.testing.assert_allclose(p_f90, 1.0)
    np.testing.assert_allclose(p_albedo, 0.8)
    assert len(glossy_materials.glossy_indices(_floor(n=1, bsdf=1, metallic=0.0, specular_level=0.0))) == 0
    # Specular Tint colours the dielectric F0 (not its grazing F90); the diffuse dims by its luminance
    tinted = _floor(n=1, bsdf=1, metallic=0.0, specular_tint=[1.0, 0.5, 0.0])
    t_f0, t_f90, t_f0d, _ = glossy_materials.material_weights(tinted)
    np.testing.assert_allclose(t_f0, np.tile([D, D / 2, 0.0], (4, 1)))
    np.testing.assert_allclose(t_f90, 1.0)
    np.testing.assert_allclose(t_f0d, D * (0.2126 + 0.5 * 0.7152))
    np.testing.assert_allclose(f0[2], [0.9, 0.5, 0.1])          # Glossy BSDF: colour, no Fresnel
    np.testing.assert_allclose(f90[2], [0.9, 0.5, 0.1])
    np.testing.assert_allclose(albedo[2], 0.0)
    assert np.all(f0[3] == 0) and albedo[3, 0] == 0.8           # diffuse receiver
    assert list(glossy_materials.glossy_indices(rec)) == [0, 1, 2]


def _f82_tint_fresnel(mu, f0, tint):
    """Cycles' metal Fresnel as written (Hoffman's F82-tint): Schlick less a term pinning the
    reflectance at cos = 1/7 to tint x Schlick there."""
    schlick = lambda m: f0 + (1 - f0) * (1 - m) ** 5   # noqa: E731
    mb = 1 / 7
    return schlick(mu) - mu * (1 - mu) ** 6 / (mb * (1 - mb) ** 6) * schlick(mb) * (1 - tint)


@pytest.mark.parametrize("f0, tint", [((0.9, 0.5, 0.1), (1.0, 1.0, 1.0)), ((1.0, 0.78, 0.34), (1.0, 0.9, 0.7)),
                                      ((0.56, 0.57, 0.58), (0.8, 0.85, 0.9))])
def test_a_metals_specular_tint_keeps_cycles_hemispherical_albedo(f0, tint):
    """A metal's Specular Tint (Cycles' F82-tint Fresnel) becomes the Schlick F90 whose
    cosine-weighted hemispherical average equals the F82 model's, by quadrature."""
    f0, tint = np.array(f0), np.array(tint)
    rec = _floor(n=1, bsdf=1, metallic=1.0, specular_colour=f0, specular_tint=tint)
    _, f90, _, _ = glossy_materials.material_weights(rec)
    mu, w = np.polynomial.legendre.leggauss(40)
    mu, w = 0.5 * (mu + 1), 0.5 * w
    want = (2 * w[:, None] * mu[:, None] * _f82_tint_fresnel(mu[:, None], f0, tint)).sum(0)
    got = (2 * w[:, None] * mu[:, None] * (f0 + (f90[0] - f0) * (1 - mu[:, None]) ** 5)).sum(0)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert np.all(f90[0] <= 1.0) and (np.all(f90[0] == 1.0) == np.all(tint == 1.0))


# ----------------------------------------------------------------------- the bake's coefficients

def test_glossy_coefficients_carry_the_stiff_corrections_and_follow_edits():
    # half metal: a diffuse part (albedo 0.4) and a lobe on the same receivers
    rec = _floor(n=16, bsdf=1, roughness=0.5, metallic=0.5)
    near = _light(z=0.15, s=0.3)                   # close to the floor: stiff cells under it
    plan = plan_scene(near, rec, 0.02, order=5)
    assert len(plan.stiff_pairs) > 0
    bake = PreviewBake.build(plan, near, rec)
    assert len(bake.glossy.index) == len(rec)
    exact = sh_eval(rec.positions[bake.glossy.index], near, 5, gradients=False)
    got = bake.glossy_coefficients()
    stiff = np.isin(bake.glossy.index, bake.corrections.rows())
    assert stiff.any()
    # one light, stiff at these vertices: it is evaluated exactly there
    np.testing.assert_allclose(got[stiff], exact[stiff], rtol=0, atol=1e-9 * np.abs(exact).max())

    def consistent(b):
        """The diffuse shading of the glossy rows' coefficients is the bake's own radiance."""
        rows = b.glossy.index
        t = diffuse_transfer_vectors(rec.normals[rows], 5)
        mine = np.einsum("ki,kic->kc", t, b.glossy_coefficients()) * b.diffuse_albedo[rows]
        np.testing.assert_allclose(mine, b.radiance()[rows], rtol=0, atol=1e-9 * np.abs(mine).max())
    consistent(bake)
    # light edits (move, then add a second light, then remove the first): still consistent
    moved = LightSet.from_polygons(near.vertices + [0.4, 0.1, 0.05], near.counts, near.radiance)
    bake.update(moved)
    consistent(bake)
    two = LightSet.from_polygons(np.vstack([moved.vertices, near.vertices - [0.6, 0, 0]]), [4, 4],
                                 np.vstack([moved.radiance, near.radiance]))
    bake.update(two)
    consistent(bake)
    bake.update(LightSet.from_polygons(near.vertices - [0.6, 0, 0], [4], near.radiance))
    consistent(bake)


def test_diffuse_only_bakes_are_unchanged_by_the_glossy_fields():
    base = _floor()
    plan = plan_scene(_light(), base, 0.02, verify_samples=0)
    a = PreviewBake.build(plan, _light(), base).radiance()
    # a Principled receiver with no metal is diffuse: same radiance, bit for bit
    b = PreviewBake.build(plan, _light(), _floor(bsdf=1, specular_level=0.5)).radiance()
    assert np.array_equal(a, b)
    assert len(PreviewBake.build(plan, _light(), base).glossy.index) == 0


def test_texture_layout_round_trips():
    rng = np.random.default_rng(1)
    G, N = 7, 5
    coeffs = rng.normal(size=(G, N * N, 3))
    fms = rng.random((G, 3))
    tex = glossy.pack_texture(coeffs, np.linspace(0, 1, G), rng.random((G, 3)), rng.random((G, 3)), rng.random(G),
                              fms=fms)
    per = glossy.texels_per_vertex(N)
    quads = -(-N * N // 4)
    flat = tex.reshape(-1, 4)
    h = glossy.HEADER_TEXELS
    assert h == 3
    for g in range(G):
        block = flat[g * per:(g + 1) * per]
        np.testing.assert_allclose(block[2, :3], fms[g], rtol=1e-6)
        for c in range(3):
            vals = block[h + c * quads:h + (c + 1) * quads].reshape(-1)[:N * N]
            np.testing.assert_allclose(vals, coeffs[g, :, c], rtol=1e-6)


# ----------------------------------------------------------------------- multiscatter GGX

def test_a_white_multiscatter_metal_reflects_a_uniform_world_exactly():
    """The white furnace: F0 = F90 = 1 under a uniform environment, Multiscatter GGX reflects
    exactly the environment at every roughness and view (single-scatter GGX loses up to
    ~40 % at roughness 1), as Cycles' energy preservation makes it."""
    r = np.repeat(np.linspace(0, 1, 11), 9)
    mu = np.tile(np.linspace(0.05, 1, 9), 11)
    K = len(r)
    n = np.tile([0, 0, 1.0], (K, 1))
    view = np.stack([np.sqrt(1 - mu ** 2), np.zeros(K), mu], 1)      # directions toward the camera
    ones = np.ones((K, 3))
    coeffs = np.zeros((K, 4, 3))
    coeffs[:, 0] = 0.7 * np.sqrt(4 * np.pi)                            # radiance 0.7 from everywhere
    fms = glossy.multiscatter_fresnel(r, ones, ones)
    np.testing.assert_allclose(fms, 1.0, rtol=1e-12)                   # F_ss = 1: every bounce reflects all
    # a camera at the origin and each point at -view from it: it sees each at its own angle
    single = glossy.shade(coeffs, n, -view, (0, 0, 0, 1.0), r, ones, ones, np.zeros(K), np.zeros((K, 3)))
    multi = glossy.shade(coeffs, n, -view, (0, 0, 0, 1.0), r, ones, ones, np.zeros(K), np.zeros((K, 3)), fms=fms)
    np.testing.assert_allclose(multi, 0.7, rtol=1e-12)
    assert single.min() < 0.7 * 0.75 and np.all(single <= 0.7 * (1 + 1e-9))


def test_the_multiscatter_terms_match_their_definitions_by_quadrature():
    """E_avg = 2 int E(mu) mu dmu of the F = 1 single-scatter lobe, by this file's own GGX
    quadrature (not the table), against energy_average at table rows; and F_ms's formula for a
    coloured metal against the same quadrature."""
    wi, dw = hemisphere_rule(400, 800)      # (converged to 1e-4 at roughness 0.2; 160 x 320 is not)
    t = glossy.table()
    x, w = np.polynomial.legendre.leggauss(24)
    mus, wmu = (x + 1) / 2, w / 2
    for row in (4, 10, 16, 20):
        r = float(t["roughness"][row])
        E = np.array([np.sum(ggx_kernel(wi, np.array([np.sqrt(1 - m * m), 0.0, m]), r * r) * dw) for m in mus])
        e_avg = 2 * np.sum(wmu * E * mus)
        assert abs(glossy.energy_average()[row] - e_avg) < 1.5e-3, (r, glossy.energy_average()[row], e_avg)
        f0 = np.array([[0.95, 0.64, 0.54]])        # copper-ish, Schlick to white at grazing
        fss = f0 + (1 - f0) / 21
        want = fss * e_avg / (1 - fss * (1 - e_avg))
        np.testing.assert_allclose(glossy.multiscatter_fresnel([r], f0, np.ones((1, 3))), want, atol=3e-3)


# ----------------------------------------------------------------------- the three-lobe sum

def _kernel_sh(r, mu, bands=8):
    """The F = 1 kernel's SH coefficients in the frame n = z, w_o in the xz plane (+x), by this
    file's own quadrature over w_i."""
    wi, dw = hemisphere_rule()
    wo = np.array([np.sqrt(1 - mu * mu), 0.0, mu])
    k = ggx_kernel(wi, wo, r * r) * dw
    return sh_basis(bands, wi.reshape(-1, 3)).T @ k.ravel()


def _lobe_sum_sh(r, mu, bands=8, lobes=True):
    """What the shader's lobe sum is, as SH coefficients in the same frame (F = 1)."""
    n, v = np.array([[0.0, 0.0, 1.0]]), np.array([[np.sqrt(1 - mu * mu), 0.0, mu]])
    band = np.repeat(np.arange(bands), 2 * np.arange(bands) + 1)
    if not lobes:
        A, B, S = glossy.lookup([r], [mu], bands)
        return ((A + B)[0][band] * sh_basis(bands, glossy.lobe_axes(n, v, S))[0])
    WA, WB, S, d = glossy.lookup_lobes([r], [mu], bands)
    out = np.zeros(bands * bands)
    for j, sj in enumerate(glossy.lobe_signs()):
        out += (WA + WB)[0, j][band] * sh_basis(bands, glossy.lobe_axes(n, v, S, sj * d))[0]
    return out


# (r, mu): at nodes and between them (the bilinear lookup); relative L2 residual of the lobe
# sum over bands l < 8 against this file's projection of GGX. Measured when written (single
# zonal lobe -> three lobes): (0.4, 0.4375) 0.175 -> 0.024, (0.425, 0.53125) 0.163 -> 0.018,
# (0.7, 0.21875) 0.326 -> 0.043, (0.7, 0.4375) 0.272 -> 0.032, (0.9, 0.3) 0.162 -> 0.055;
# bounds ~1.4x the three-lobe figures.
LOBE_CASES = {(0.7, 0.4375): 0.045, (0.7, 0.21875): 0.06, (0.4, 0.4375): 0.034, (0.425, 0.53125): 0.026,
              (0.9, 0.3): 0.077}


@pytest.mark.parametrize("r,mu", sorted(LOBE_CASES))
def test_three_lobes_follow_the_asymmetric_ggx_lobe(r, mu):
    k = _kernel_sh(r, mu)
    got = np.linalg.norm(_lobe_sum_sh(r, mu) - k) / np.linalg.norm(k)
    one = np.linalg.norm(_lobe_sum_sh(r, mu, lobes=False) - k) / np.linalg.norm(k)
    assert got <= LOBE_CASES[(r, mu)], (got, one)
    assert got < 0.5 * one or one < 0.01, (got, one)


def test_three_lobes_keep_the_exact_albedo_on_the_centre_lobe():
    for r, mu in [(0.2, 1.0), (0.6, 0.5), (0.9, 0.3125), (0.45, 0.2)]:
        A, B, _ = glossy.lookup([r], [mu], 1)
        WA, WB, _, _ = glossy.lookup_lobes([r], [mu], 1)
        assert abs(WA[0, 0, 0] - A[0, 0]) < 1e-12 and abs(WB[0, 0, 0] - B[0, 0]) < 1e-12
        assert np.all(WA[0, 1:, 0] == 0) and np.all(WB[0, 1:, 0] == 0)


@pytest.mark.parametrize("r,mu", [(0.7, 0.5), (0.4, 0.75), (0.9, 0.25)])
def test_energy_beyond_an_order_matches_this_files_own_projection(r, mu):
    """At a table node: the fraction of the F = 1 kernel's squared norm (this file's
    quadrature of K^2) outside the SH bands l < n (this file's projection), n = 3..8; and an
    oblique view needs more bands than the normal one. The table's oblique figures count
    bands < 16 only: at r = 0.4 that reads 4 % (relative) low, hence the 5 %."""
    wi, dw = hemisphere_rule()
    wo = np.array([np.sqrt(1 - mu * mu), 0.0, mu])
    K = ggx_kernel(wi, wo, r * r)
    norm2 = float(np.sum(K * K * dw))
    k = _kernel_sh(r, mu, bands=8)
    for n in range(3, 9):
        want = 1.0 - float(np.sum(k[:n * n] ** 2)) / norm2
        assert abs(glossy.energy_beyond(r, n, mu=mu) - want) < 2e-3 + 0.05 * want, (n, want)
        assert glossy.energy_beyond(r, n, mu=mu) >= glossy.energy_beyond(r, n, mu=1.0) - 1e-12


def test_the_plan_lowers_the_glossy_order_to_fit_the_coefficient_texture(monkeypatch):
    """With a (patched) texture of 8 rows, a 169-vertex glossy floor fits 12 texels a vertex:
    the plan picks the largest order whose records fit, and says why it is capped."""
    monkeypatch.setattr(glossy, "MAX_TEXTURE_ROWS", 1)
    monkeypatch.setattr(glossy, "TEXTURE_WIDTH", 169 * glossy.texels_per_vertex(3))
    plan = plan_scene(_light(), _floor(bsdf=2, roughness=0.2), 0.02, verify_samples=0)
    assert plan.glossy_order == 3
    glossy.texture_shape(169, plan.glossy_order)     # fits
    assert any("coefficient texture" in n for n in plan.notes)


def test_the_dielectric_schlick_curve_keeps_cycles_exact_fresnel_albedo():
    """Principled's dielectric: Cycles' exact Fresnel curve of the IOR whose normal reflectance is
    F0(ior) x 2 x Specular IOR Level, against scipy's quadrature of the Fresnel equations written
    here with the refraction angle; the Schlick curve kept has that cosine-weighted albedo (for
    the default IOR 1.5 its F0 then exceeds the exact one: Schlick's shape falls short at middle
    angles)."""
    from scipy.integrate import quad

    def fresnel(c, n):
        t = np.arcsin(np.sqrt(1 - c * c) / n)
        i = np.arccos(c)
        return 0.5 * (np.sin(i - t) ** 2 / np.sin(i + t) ** 2 + np.tan(i - t) ** 2 / np.tan(i + t) ** 2) if c < 1 \
            else ((n - 1) / (n + 1)) ** 2

    for ior, level in ((1.5, 0.5), (1.33, 0.5), (2.0, 0.5), (1.5, 0.25), (1.5, 1.0), (1.45, 0.8)):
        f0 = ((ior - 1) / (ior + 1)) ** 2 * 2 * level
        eta = (1 + np.sqrt(f0)) / (1 - np.sqrt(f0))
        albedo = 2 * quad(lambda c: fresnel(c, eta) * c, 0, 1, limit=200)[0]
        d, d90 = glossy_materials.dielectric_schlick(np.array([ior]), np.array([level]))
        assert d90[0] == 1.0
        assert abs(d[0] + (d90[0] - d[0]) / 21 - albedo) < 1e-9, (ior, level)
        if (ior, level) == (1.5, 0.5):
            assert 0.046 < d[0] < 0.047 and abs(f0 - 0.04) < 1e-15
    d, d90 = glossy_materials.dielectric_schlick(np.array([1.5]), np.array([0.0]))
    assert d[0] == 0 and d90[0] == 0                                   # Specular IOR Level 0: no reflection
