"""Accuracy of shgrad_addon.core.sh_eval against independent oracles
(tests/oracle): MATH.md section 8 golden values and identities, random
convex and concave polygons against the float64 boundary oracle and against
area quadrature, Monte Carlo, finite-difference gradients and the geometric
properties of the SH lighting field.

Bounds come from TARGETS.md: relative error <= 1e-9 on ordinary lights,
gradients vs central differences <= 1e-6 relative. Relative error is
||L - L_ref|| / ||L_ref|| over the coefficient vector (and over the
(N*N, 3) gradient array)."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

if str(Path(__file__).resolve().parents[1]) not in sys.path:       # tests/ for `oracle`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from oracle import golden as G  # noqa: E402
from oracle.geometry import (hemisphere_l0, l_shape_2d, place_polygon, random_light,  # noqa: E402
                             random_rotation, relerr, sh_rotation_matrix, star_2d)
from oracle.product import eval_light, isa_params, load_core, one_light  # noqa: E402
from oracle.quad import polygon_sh_mc, polygon_sh_quad  # noqa: E402
from oracle.ref64 import polygon_sh  # noqa: E402
from oracle.refmp import polygon_sh_mp  # noqa: E402

core = load_core()
ISAS = isa_params(core)
Y00 = 0.5 / math.sqrt(math.pi)

# TARGETS.md "Kernel vs a float64 reference: relative error <= 1e-9 on ordinary lights".
# Our oracles agree with each other to <= 1e-13 on these lights (tests/oracle), so
# the whole budget belongs to the kernel.
ORDINARY_REL = 1e-9
# Golden tables are printed to 8 decimals in MATH.md: half a unit of the last digit.
PRINTED = G.PRINTED_ABS_TOL + 1e-15
ORDERS = [1, 2, 3, 4, 6, 9, 16]
KINDS = ["tri", "quad", "convex", "lshape", "star"]


def _cases(seed, kinds=KINDS, per_kind=3):
    rng = np.random.default_rng(seed)
    return [(k,) + random_light(rng, k) for k in kinds for _ in range(per_kind)]


# ======================================================================
# MATH.md section 8: golden values and identities
# ======================================================================

@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("case", ["octant", "tri2"])
def test_golden_n3_tables_of_math_md_are_reproduced(case, isa):
    x, V, table = {"octant": (G.OCTANT_POINT, G.OCTANT_VERTICES, G.OCTANT_TABLE),
                   "tri2": (G.TRI2_POINT, G.TRI2_VERTICES, G.TRI2_TABLE)}[case]
    L, D = eval_light(core, x, V, 3, two_sided=True, isa=isa)
    assert np.max(np.abs(L[0] - table[0])) <= PRINTED
    assert np.max(np.abs(D[0].T - table[1:])) <= PRINTED


@pytest.mark.parametrize("isa", ISAS)
def test_octant_closed_forms_hold_to_rounding(isa):
    # The octant seen from its corner: Omega = pi/2, int xy = 1/3, int (3z^2 - 1) = 0,
    # grad Omega = (2, 2, 2). Exact numbers; float64 evaluation of O(1) values,
    # so 1e-14 leaves ~50 ulps.
    exact = np.array([Y00 * math.pi / 2] + [G.OCTANT_L1] * 3
                     + [G.OCTANT_L2_OFFDIAG, G.OCTANT_L2_OFFDIAG, 0.0, G.OCTANT_L2_OFFDIAG, 0.0])
    # the octant winds counter-clockwise seen from outside (normal (1,1,1)), so
    # a one-sided light lights the origin only with the reversed winding
    L, D = eval_light(core, G.OCTANT_POINT, G.OCTANT_VERTICES[::-1], 3, isa=isa)
    assert np.max(np.abs(L[0] - exact)) < 1e-14
    assert np.max(np.abs(D[0, 0] - 2 * Y00 * np.ones(3))) < 1e-14
    Lb, Db = eval_light(core, G.OCTANT_POINT, G.OCTANT_VERTICES, 3, isa=isa)
    assert np.all(Lb == 0) and np.all(Db == 0)


@pytest.mark.parametrize("isa", ISAS)
def test_square_1e4_wide_at_distance_1_gives_the_hemisphere(isa):
    w = G.HEMISPHERE_HALF_WIDTH
    V = np.array([[-w, -w, 1], [-w, w, 1], [w, w, 1], [w, -w, 1]], dtype=float)   # lit from below
    L, D = eval_light(core, np.zeros(3), V, 9, isa=isa)
    ex = hemisphere_l0(9)
    m0 = [l * l + l for l in range(9)]
    mnz = [i for i in range(81) if i not in m0]
    # MATH.md 8.1: the square misses a sliver of the hemisphere worth <= 2e-4 (m = 0)
    # and its m != 0 values are <= 2.4e-5
    assert np.max(np.abs(L[0, m0] - ex[m0])) < G.HEMISPHERE_SQUARE_M0_TOL
    assert np.max(np.abs(L[0, mnz])) < G.HEMISPHERE_SQUARE_MNZ_TOL
    assert np.max(np.abs(ex[m0] - G.HEMISPHERE_L_M0)) < G.HEMISPHERE_PRINTED_ABS_TOL
    Lm, Dm = polygon_sh_mp(np.zeros(3), V, 9)
    assert relerr(L[0], Lm) < ORDINARY_REL
    assert relerr(D[0], Dm) < ORDINARY_REL


@pytest.mark.parametrize("isa", ISAS)
def test_band0_is_the_solid_angle_over_2_sqrt_pi(isa):
    for kind, x, V in _cases(1, per_kind=2):
        L, _ = eval_light(core, x, V, 2, isa=isa, gradients=False)
        # solid angle by area quadrature of h/r^3 (independent of the boundary
        # formulas; converged to ~1e-15 on these lights)
        omega = polygon_sh_quad(x, V, 1, n=40)[0] / Y00
        assert abs(L[0, 0] - omega / (2 * math.sqrt(math.pi))) <= ORDINARY_REL * abs(L[0, 0]), kind


# ======================================================================
# random convex and concave polygons vs the oracles
# ======================================================================

@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("N", ORDERS)
@pytest.mark.parametrize("kind", KINDS)
def test_random_polygons_match_the_float64_oracle(kind, N, isa):
    rng = np.random.default_rng(1000 + 17 * N + KINDS.index(kind))
    for _ in range(4):
        x, V = random_light(rng, kind)
        L, D = eval_light(core, x, V, N, isa=isa)
        Lr, Dr = polygon_sh(x, V, N)
        assert relerr(L[0], Lr) <= ORDINARY_REL, (kind, N, relerr(L[0], Lr))
        assert relerr(D[0], Dr) <= ORDINARY_REL, (kind, N, relerr(D[0], Dr))


@pytest.mark.parametrize("N", ORDERS)
@pytest.mark.parametrize("kind", KINDS)
def test_random_polygons_match_area_quadrature(kind, N):
    rng = np.random.default_rng(2000 + 17 * N + KINDS.index(kind))
    for _ in range(2):
        x, V = random_light(rng, kind)
        L, _ = eval_light(core, x, V, N, gradients=False)
        Lq = polygon_sh_quad(x, V, N, n=40)
        # quadrature converges to <= ~1e-14 here (tests/oracle), far below the bound
        assert relerr(L[0], Lq) <= ORDINARY_REL, (kind, N, relerr(L[0], Lq))


def test_many_points_in_one_call_match_the_oracle_point_by_point():
    rng = np.random.default_rng(3)
    _, V = random_light(rng, "star")
    c = V.mean(axis=0)
    n = np.cross(V[1] - V[0], V[2] - V[0])
    n /= np.linalg.norm(n)
    lateral = rng.normal(size=(40, 3)) * 0.8
    lateral -= np.outer(lateral @ n, n)
    side = np.where(rng.random(40) < 0.8, 1.0, -1.0)             # a fifth behind the light
    pts = c + lateral + (side * rng.uniform(0.7, 3.0, 40))[:, None] * n
    L, D = eval_light(core, pts, V, 6)
    for k, x in enumerate(pts):
        Lr, Dr = polygon_sh(x, V, 6)
        if not np.any(Lr):
            assert np.all(L[k] == 0) and np.all(D[k] == 0)
            continue
        assert relerr(L[k], Lr) <= ORDINARY_REL and relerr(D[k], Dr) <= ORDINARY_REL


def test_gradients_false_returns_the_same_coefficients_only():
    x, V = random_light(np.random.default_rng(4), "lshape")
    lights = one_light(core, V)
    c1, _ = core.sh_eval(x[None], lights, 9, gradients=True)
    c2 = core.sh_eval(x[None], lights, 9, gradients=False)
    assert isinstance(c2, np.ndarray) and c2.shape == (1, 81, 3) and c2.dtype == np.float64
    assert relerr(c2, c1) <= 1e-15          # same arithmetic, at most a different summation order


# ======================================================================
# Monte Carlo
# ======================================================================

def test_monte_carlo_estimates_agree_within_their_standard_errors():
    rng = np.random.default_rng(5)
    cases = [(G.TRI2_POINT, G.TRI2_VERTICES, 9, True)]
    cases += [(x, V, 6, False) for _, x, V in _cases(6, kinds=["quad", "star"], per_kind=1)]
    z = []
    for x, V, N, two in cases:
        L, _ = eval_light(core, x, V, N, two_sided=two, gradients=False)
        mean, se = polygon_sh_mc(x, V, N, 100_000, rng, one_sided=not two)
        assert np.all(se > 0)
        z.append((L[0] - mean) / se)
    z = np.concatenate(z)
    # 153 z-scores, each ~N(0,1) if the kernel is right (the MC error is the
    # only error at this level): P(max |z| > 5) ~ 1e-4 for 153 independent
    # normals; mean z^2 over 153 (correlated) values lies in [0.5, 2] with
    # overwhelming probability. Seeded: deterministic. A wrong sign or index
    # in one coefficient gives |z| ~ 1e2..1e4 here.
    assert np.max(np.abs(z)) < 5
    assert 0.5 < np.mean(z * z) < 2.0


# ======================================================================
# gradients
# ======================================================================

# Central difference (f(x+h) - f(x-h)) / 2h with h = 1e-5 (MATH.md 8.1):
# truncation ~ h^2 |L'''| / 6 ~ (h N / d)^2 / 6 relative for a light at distance
# d ~ 2 (<= 2e-9 at N = 16), rounding ~ eps |L| / h ~ 1e-11 relative. Both are
# far below TARGETS.md's 1e-6, so the bound tests the kernel, not the FD.
FD_STEP = 1e-5
FD_REL = 1e-6


@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("N", [1, 2, 4, 9, 16])
def test_gradients_match_central_differences_of_sh_eval(N, isa):
    for kind, x, V in _cases(7 + N, per_kind=1):
        lights = one_light(core, V)
        pts = [x]
        for k in range(3):
            for s in (1, -1):
                e = np.zeros(3)
                e[k] = s * FD_STEP
                pts.append(x + e)
        c, g = core.sh_eval(np.array(pts), lights, N, isa=isa)
        fd = np.stack([(c[1 + 2 * k] - c[2 + 2 * k]) / (2 * FD_STEP) for k in range(3)], axis=-1)
        assert relerr(fd, g[0]) <= FD_REL, (kind, N, relerr(fd, g[0]))


def test_gradient_layout_is_point_coefficient_rgb_xyz():
    x, V = random_light(np.random.default_rng(8), "tri")
    lights = core.LightSet.from_polygons(V, [3], [[1.0, 2.0, 4.0]])
    _, g = core.sh_eval(x[None], lights, 3)
    _, Dr = polygon_sh(x, V, 3)
    for ch, w in enumerate((1.0, 2.0, 4.0)):
        assert relerr(g[0, :, ch, :], w * Dr) <= ORDINARY_REL


# ======================================================================
# properties
# ======================================================================

# Property bounds: the two evaluations being compared are each within 1e-9 of
# the truth (above), but they run the same float64 arithmetic on inputs that
# differ only by representable transformations, so they agree to rounding:
# 1e-11 leaves ~100x margin over the measured oracle differences (<= 1e-13).
PROP_REL = 1e-11


@pytest.mark.parametrize("isa", ISAS)
def test_translating_point_and_light_together_changes_nothing(isa):
    for kind, x, V in _cases(9, per_kind=1):
        t = np.array([0.75, -1.5, 0.25])                 # dyadic: x + t, V + t are exact
        L, D = eval_light(core, x, V, 9, isa=isa)
        Lt, Dt = eval_light(core, x + t, V + t, 9, isa=isa)
        assert relerr(Lt, L) <= PROP_REL and relerr(Dt, D) <= PROP_REL, kind


@pytest.mark.parametrize("isa", ISAS)
def test_rotating_point_and_light_rotates_the_coefficients(isa):
    rng = np.random.default_rng(10)
    N = 6
    for kind, x, V in _cases(11, per_kind=1):
        Q = random_rotation(rng)
        Dq = sh_rotation_matrix(N, Q)                     # Y(Q w) = D(Q) Y(w), least squares
        L, D = eval_light(core, x, V, N, isa=isa)
        Lr, Dr = eval_light(core, Q @ x, V @ Q.T, N, isa=isa)
        # L' = D(Q) L and grad L' = D(Q) grad L Q^T; the rotated vertices are
        # rounded (1e-16 input change) and D(Q) is fitted to ~1e-14
        assert relerr(Lr[0], Dq @ L[0]) <= PROP_REL, kind
        assert relerr(Dr[0], Dq @ D[0] @ Q.T) <= PROP_REL, kind


@pytest.mark.parametrize("isa", ISAS)
def test_scaling_the_light_about_the_point_keeps_coefficients_and_divides_gradients(isa):
    for kind, x, V in _cases(12, per_kind=1):
        L, D = eval_light(core, x, V, 9, isa=isa)
        for s in (2.0 ** -4, 2.0 ** 5):
            Ls, Ds = eval_light(core, x, x + s * (V - x), 9, isa=isa)
            assert relerr(Ls, L) <= PROP_REL and relerr(Ds * s, D) <= PROP_REL, (kind, s)


@pytest.mark.parametrize("isa", ISAS)
def test_two_sided_lights_give_the_same_result_for_both_windings_and_any_start_vertex(isa):
    for kind, x, V in _cases(13, per_kind=1):
        ref = eval_light(core, x, V, 9, two_sided=True, isa=isa)
        for W in (V[::-1], np.roll(V, 1, axis=0), np.roll(V[::-1], 2, axis=0)):
            L, D = eval_light(core, x, W, 9, two_sided=True, isa=isa)
            assert relerr(L, ref[0]) <= PROP_REL and relerr(D, ref[1]) <= PROP_REL, kind
        # and the two-sided result on the lit side is the one-sided result
        L1, D1 = eval_light(core, x, V, 9, two_sided=False, isa=isa)
        assert relerr(L1, ref[0]) <= PROP_REL and relerr(D1, ref[1]) <= PROP_REL


@pytest.mark.parametrize("isa", ISAS)
def test_one_sided_light_gives_exact_zero_on_its_back_side(isa):
    for kind, x, V in _cases(14, per_kind=1):
        back = 2 * V.mean(axis=0) - x                     # mirror image through the light
        L, D = eval_light(core, [x, back], V, 9, isa=isa)
        assert np.any(L[0] != 0)
        assert np.all(L[1] == 0) and np.all(D[1] == 0), kind
        # the reversed winding lights the other side
        L, D = eval_light(core, [x, back], V[::-1], 9, isa=isa)
        assert np.all(L[0] == 0) and np.all(D[0] == 0) and np.any(L[1] != 0), kind
        # two-sided: the back side sees the mirror image of the front
        L2, _ = eval_light(core, back, V, 9, two_sided=True, isa=isa)
        Lr, _ = polygon_sh(back, V, 9, one_sided=False)
        assert relerr(L2[0], Lr) <= ORDINARY_REL


def test_points_in_the_plane_or_on_a_vertex_get_zero():
    V = np.array([[0, 0, 0.5], [1, 0, 0.5], [1, 1, 0.5], [0, 1, 0.5]], dtype=float)   # exactly planar
    for two in (False, True):
        L, D = eval_light(core, [[0.5, 0.5, 0.5], [3.0, 0.25, 0.5], [1.0, 1.0, 0.5]], V, 4, two_sided=two)
        assert np.all(L == 0) and np.all(D == 0) and np.all(np.isfinite(L))


@pytest.mark.parametrize("isa", ISAS)
def test_several_lights_add_up_linearly_with_their_rgb_radiance(isa):
    rng = np.random.default_rng(15)
    polys, rad, two = [], [], []
    for i, kind in enumerate(["tri", "lshape", "star", "quad"]):
        _, V = random_light(rng, kind)
        polys.append(V if i != 2 else V[::-1])            # one of them faces away
        rad.append(rng.uniform(-0.5, 3.0, 3))            # negative radiance is allowed (updates)
        two.append(i == 3)
    pts = rng.normal(size=(7, 3)) * 0.3
    N = 5
    lights = core.LightSet.from_polygons(np.concatenate(polys), [len(p) for p in polys],
                                         np.array(rad), two_sided=np.array(two))
    c, g = core.sh_eval(pts, lights, N, isa=isa)
    ref_c = np.zeros_like(c)
    ref_g = np.zeros_like(g)
    for V, w, t in zip(polys, rad, two):
        for k, x in enumerate(pts):
            Lr, Dr = polygon_sh(x, V, N, one_sided=not t)
            ref_c[k] += Lr[:, None] * w[None, :]
            ref_g[k] += Dr[:, None, :] * w[None, :, None]
    for k in range(len(pts)):
        assert relerr(c[k], ref_c[k]) <= ORDINARY_REL and relerr(g[k], ref_g[k]) <= ORDINARY_REL
    # and each channel is the sum of the single-light evaluations
    single = [core.sh_eval(pts, core.LightSet.from_polygons(V, [len(V)], [w], two_sided=t), N, isa=isa)
              for V, w, t in zip(polys, rad, two)]
    assert relerr(c, sum(s[0] for s in single)) <= 1e-13       # summation order only
    assert relerr(g, sum(s[1] for s in single)) <= 1e-13


def test_concave_polygons_match_their_decomposition_into_convex_parts():
    """An L-shape is the sum of two rectangles; a star is the sum of its
    triangles (a concave polygon's coefficients are additive over a
    tiling). Independent of the oracles' concave handling."""
    rng = np.random.default_rng(16)
    R = random_rotation(rng)
    c = np.array([0.2, -0.3, 2.0])
    L2 = l_shape_2d(1.0, 0.4)                             # [-h,-h] .. [h,h], arm width 0.4
    h = 0.5
    r1 = np.array([[-h, -h], [h, -h], [h, -h + 0.4], [-h, -h + 0.4]])
    r2 = np.array([[-h, -h + 0.4], [-h + 0.4, -h + 0.4], [-h + 0.4, h], [-h, h]])
    S2 = star_2d(5, 0.8, 0.35)
    tris = [np.array([[0.0, 0.0], S2[i], S2[(i + 1) % len(S2)]]) for i in range(len(S2))]
    x = c - 1.5 * R[:, 2]                                 # below: lit by the reversed winding
    for whole, parts in ((L2, [r1, r2]), (S2, tris)):
        Lw, Dw = eval_light(core, x, place_polygon(whole, c, R)[::-1], 6)
        Ls = np.zeros_like(Lw)
        Ds = np.zeros_like(Dw)
        for p in parts:
            a, b = eval_light(core, x, place_polygon(p, c, R)[::-1], 6)
            Ls += a
            Ds += b
        assert relerr(Lw, Ls) <= ORDINARY_REL and relerr(Dw, Ds) <= ORDINARY_REL
