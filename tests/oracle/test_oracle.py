"""The oracles checked against each other, against closed forms and against
MATH.md section 8. None of these tests needs the native module."""

import math
import time

import mpmath
import numpy as np
import pytest

from oracle import golden as G
from oracle.geometry import (biot_savart_grad_omega, fd_gradient, hemisphere_l0, place_polygon,
                             random_light, random_rotation, relerr, sh_rotation_matrix)
from oracle.quad import polygon_sh_mc, polygon_sh_quad, polygon_sh_quad_grad_fd
from oracle.ref64 import default_lobes, lobe_matrices, polygon_sh
from oracle.refmp import mp_lobe_dirs_float, polygon_sh_mp
from oracle.sh import sh_basis, sh_basis_lpmv, sh_basis_mp, sh_basis_recur

Y00 = 0.5 / math.sqrt(math.pi)

# float64 round-off of an O(1) result after a few hundred operations
# (lobe matrices with cond <= 6, boundary sums of E terms, N <= 16)
F64_AGREE = 1e-13
KINDS = ["tri", "quad", "convex", "lshape", "star"]


def _lights(seed, kinds=KINDS, per_kind=1):
    rng = np.random.default_rng(seed)
    return [(k,) + random_light(rng, k) for k in kinds for _ in range(per_kind)]


# ------------------------------------------------------------------ basis

def test_scipy_sph_harm_y_and_lpmv_routes_give_the_same_real_basis():
    rng = np.random.default_rng(0)
    d = np.vstack([rng.normal(size=(300, 3)), np.eye(3), -np.eye(3)])
    # both scipy routes are accurate to ~1e-15 per value up to l = 24
    assert np.max(np.abs(sh_basis(25, d) - sh_basis_lpmv(25, d))) < 1e-13


def test_own_recurrence_matches_scipy_in_float64():
    rng = np.random.default_rng(1)
    d = np.vstack([rng.normal(size=(300, 3)), np.eye(3), -np.eye(3), [[1e-9, 0, 1]]])
    # the recurrence used by the mpmath oracle, run in float64: values of
    # size <= ~2.5 at l <= 24 agree to a few ulps times l
    assert np.max(np.abs(sh_basis_recur(25, d) - sh_basis(25, d))) < 1e-13


def test_mpmath_basis_matches_scipy():
    rng = np.random.default_rng(2)
    for w in rng.normal(size=(5, 3)):
        with mpmath.workdps(30):
            v = np.array([float(c) for c in sh_basis_mp(16, w)])
        assert np.max(np.abs(v - sh_basis(16, w[None])[0])) < 1e-14   # float64 rounding of scipy's value


def test_basis_has_the_math_md_cartesian_forms_without_condon_shortley_phase():
    rng = np.random.default_rng(3)
    d = rng.normal(size=(100, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    x, y, z = d.T
    Y = sh_basis(3, d)
    ref = np.stack([np.full_like(x, 0.28209479177387814), 0.4886025119029199 * y,
                    0.4886025119029199 * z, 0.4886025119029199 * x,
                    1.0925484305920792 * x * y, 1.0925484305920792 * y * z,
                    0.31539156525252005 * (3 * z * z - 1), 1.0925484305920792 * x * z,
                    0.5462742152960396 * (x * x - y * y)], axis=1)
    assert np.max(np.abs(Y - ref)) < 1e-15 * 10


def test_basis_is_orthonormal():
    N = 16
    nz, nphi = N + 4, 2 * N + 4
    zn, zw = np.polynomial.legendre.leggauss(nz)
    ph = (np.arange(nphi) + 0.5) * (2 * math.pi / nphi)
    Z, PH = np.meshgrid(zn, ph, indexing="ij")
    S = np.sqrt(1 - Z * Z)
    pts = np.stack([S * np.cos(PH), S * np.sin(PH), Z], axis=-1).reshape(-1, 3)
    wts = np.repeat(zw, nphi) * (2 * math.pi / nphi)
    Y = sh_basis(N, pts)
    # exact product rule for degree <= 2N-2; 256x256 Gram entries summed over 720 nodes
    assert np.max(np.abs(Y.T @ (Y * wts[:, None]) - np.eye(N * N))) < 1e-13


def test_lobe_sets_are_well_conditioned():
    for N in (1, 2, 4, 9, 16, 20):
        conds = lobe_matrices(N, default_lobes(N))[1]
        assert max(conds) < 10          # measured <= 5.6 at N = 20
    _, conds = lobe_matrices(4, G.NESTED_LOBES_N4, nested=True)
    # MATH.md 8.3 prints 1, 2.56, 2.56, 2.56 (three digits)
    assert np.allclose(conds, G.NESTED_LOBES_N4_CONDS, atol=6e-3)
    Yf = sh_basis(16, mp_lobe_dirs_float(16))
    worst = max(np.linalg.cond(Yf[:2 * l + 1, l * l:(l + 1) ** 2]) for l in range(16))
    assert worst < 1e4                  # costs <= 4 of the mp oracle's 40 digits


# ------------------------------------------------------------------ golden values

@pytest.mark.parametrize("impl", ["f64", "f64-plane", "mp"])
@pytest.mark.parametrize("case", ["octant", "tri2"])
def test_math_md_golden_tables_at_n3(impl, case):
    x, V, table = {"octant": (G.OCTANT_POINT, G.OCTANT_VERTICES, G.OCTANT_TABLE),
                   "tri2": (G.TRI2_POINT, G.TRI2_VERTICES, G.TRI2_TABLE)}[case]
    if impl == "mp":
        L, D = polygon_sh_mp(x, V, 3, one_sided=False)
    else:
        L, D = polygon_sh(x, V, 3, one_sided=False, inv_r="plane" if impl == "f64-plane" else "edge")
    # the tables are printed to 8 decimals: half a unit of the last digit
    tol = G.PRINTED_ABS_TOL + 1e-15
    assert np.max(np.abs(L - table[0])) <= tol
    assert np.max(np.abs(D.T - table[1:])) <= tol


def test_octant_closed_forms():
    L, D = polygon_sh_mp(G.OCTANT_POINT, G.OCTANT_VERTICES, 3, one_sided=False)
    exact = np.array([Y00 * math.pi / 2] + [G.OCTANT_L1] * 3
                     + [G.OCTANT_L2_OFFDIAG, G.OCTANT_L2_OFFDIAG, 0.0, G.OCTANT_L2_OFFDIAG, 0.0])
    # exact closed forms vs the 40-digit oracle rounded to float64
    assert np.max(np.abs(L - exact)) < 1e-15
    assert np.max(np.abs(D[0] - Y00 * 2 * np.ones(3))) < 1e-15     # Biot-Savart: grad Omega = (2,2,2)
    assert abs(L[0] - G.OCTANT_L00) < G.PRINTED_ABS_TOL


def test_hemisphere_values_and_the_1e4_square():
    ex = hemisphere_l0(9)
    assert np.max(np.abs(ex[[l * l + l for l in range(9)]] - G.HEMISPHERE_L_M0)) < G.HEMISPHERE_PRINTED_ABS_TOL
    w = G.HEMISPHERE_HALF_WIDTH
    V = np.array([[-w, -w, 1], [w, -w, 1], [w, w, 1], [-w, w, 1]], dtype=float)
    for L in (polygon_sh(np.zeros(3), V, 9, one_sided=False, grad=False)[0],
              polygon_sh_mp(np.zeros(3), V, 9, one_sided=False, grad=False)[0]):
        m0 = [l * l + l for l in range(9)]
        mnz = [i for i in range(81) if i not in m0]
        assert np.max(np.abs(L[m0] - ex[m0])) < G.HEMISPHERE_SQUARE_M0_TOL
        assert np.max(np.abs(L[mnz])) < G.HEMISPHERE_SQUARE_MNZ_TOL


@pytest.mark.parametrize("kind,x,V", _lights(10, per_kind=2))
def test_band0_is_solid_angle_over_2_sqrt_pi_and_its_gradient_is_biot_savart(kind, x, V):
    L, D = polygon_sh(x, V, 2)
    Lm, Dm = polygon_sh_mp(x, V, 2)
    # quadrature of the solid-angle density h/r^3 dA, converged to ~1e-15 here
    omega = polygon_sh_quad(x, V, 1, n=40)[0] / Y00
    assert abs(L[0] - Y00 * omega) < 1e-14
    bs = Y00 * biot_savart_grad_omega(x, V)
    assert np.max(np.abs(D[0] - bs)) < 1e-14 * max(1.0, np.max(np.abs(bs)))
    assert np.max(np.abs(Dm[0] - bs)) < 1e-14 * max(1.0, np.max(np.abs(bs)))


# ------------------------------------------------------------------ oracles agree

@pytest.mark.parametrize("N", [1, 2, 3, 4, 6, 9, 16])
def test_float64_and_mpmath_oracles_agree_on_random_polygons(N):
    for kind, x, V in _lights(100 + N):
        L, D = polygon_sh(x, V, N)
        Lm, Dm = polygon_sh_mp(x, V, N)
        assert relerr(L, Lm) < F64_AGREE, kind
        assert relerr(D, Dm) < F64_AGREE, kind


@pytest.mark.parametrize("N", [1, 3, 6, 9, 16])
def test_quadrature_matches_the_boundary_algorithm(N):
    for kind, x, V in _lights(200 + N):
        Lq = polygon_sh_quad(x, V, N, n=40)
        Lm, _ = polygon_sh_mp(x, V, N, grad=False)
        # distance to the plane >= 0.35 x (distance to light): 40x40 Gauss
        # points per fan triangle converge to ~1e-15 (measured <= 1.3e-14 at N = 16)
        assert relerr(Lq, Lm) < 1e-13, kind


@pytest.mark.parametrize("N", [2, 5])
def test_analytic_gradient_matches_differentiated_quadrature(N):
    for kind, x, V in _lights(300 + N):
        Gq = polygon_sh_quad_grad_fd(x, V, N, step=1e-3, n=40)
        _, D = polygon_sh(x, V, N)
        # 4th-order differences at step 1e-3: truncation ~1e-12, rounding ~1e-13
        assert relerr(Gq, D) < 1e-10, kind


def test_analytic_gradient_matches_finite_differences_of_itself():
    for kind, x, V in _lights(400):
        fd = fd_gradient(lambda y: polygon_sh(y, V, 6, grad=False)[0], x, 1e-3)
        _, D = polygon_sh(x, V, 6)
        assert relerr(fd, D) < 1e-10, kind          # same budget as above


def test_result_does_not_depend_on_the_lobe_set():
    for kind, x, V in _lights(500):
        ref, refD = polygon_sh(x, V, 4)
        for W, nested in ((G.NESTED_LOBES_N4, True), (mp_lobe_dirs_float(4), True),
                          (np.random.default_rng(9).normal(size=(40, 3)), False)):
            L, D = polygon_sh(x, V, 4, lobes=W, nested=nested)
            assert relerr(L, ref) < F64_AGREE and relerr(D, refD) < F64_AGREE
        L, D = polygon_sh(x, V, 9, lobes=mp_lobe_dirs_float(9), nested=True)
        Lr, Dr = polygon_sh(x, V, 9)
        # the nested random set has cond ~1e2 at N = 9: errors ~1e-14
        assert relerr(L, Lr) < 1e-12 and relerr(D, Dr) < 1e-12


def test_plane_and_edge_forms_of_one_over_r_agree():
    for kind, x, V in _lights(600):
        _, De = polygon_sh(x, V, 9, inv_r="edge")
        _, Dp = polygon_sh(x, V, 9, inv_r="plane")
        assert relerr(De, Dp) < F64_AGREE
        _, Dme = polygon_sh_mp(x, V, 5, inv_r="edge")
        _, Dmp = polygon_sh_mp(x, V, 5, inv_r="plane")
        assert relerr(Dme, Dmp) < 1e-15       # the vertices are planar to ~1e-16


@pytest.mark.parametrize("N", [4, 16])
@pytest.mark.parametrize("eps", [0.0, 1e-12, 1e-7, 1e-4, 3e-3])
def test_rho2_guard_is_accurate_for_a_lobe_nearly_normal_to_an_edge_plane(N, eps):
    w = default_lobes(N)[3]
    u = np.cross(w, [0.3, 0.1, 0.9])
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    # edge p0 -> p1 lies (almost) in the plane through x = 0 normal to the lobe w
    V = np.array([2 * u + eps * w, 2 * v + 0.5 * u - eps * w, 1.2 * u + 1.5 * v + w])
    x = np.zeros(3)
    Lm, Dm = polygon_sh_mp(x, V, N, one_sided=False)
    for guard in ("series2", "arcquad"):
        L, D = polygon_sh(x, V, N, one_sided=False, guard=guard)
        assert relerr(L, Lm) < F64_AGREE
        # series switch error ~|P_l'''(0)| rho^3 <= 1e-12 at tau = 1e-8 (rho = 1e-4)
        assert relerr(D, Dm) < 1e-12, guard


# ------------------------------------------------------------------ stiff cases: mp self-consistency

@pytest.mark.parametrize("case", ["tiny", "near_plane_outside", "near_plane_outside_far", "sliver", "offset"])
def test_mpmath_oracle_is_converged_in_precision(case):
    R = random_rotation(np.random.default_rng(11))
    tri = np.array([[1, 0], [-0.5, 0.8], [-0.4, -0.9]], dtype=float)
    if case == "tiny":
        V, x = place_polygon(tri, [0.3, 0.2, 2.0], R, 2e-6), np.zeros(3)
    elif case == "near_plane_outside":
        V, x = np.array([[-1, -0.7, 0], [1.2, -0.5, 0], [0.9, 1.1, 0.0]]), np.array([2.0, 0.3, 1e-9])
    elif case == "near_plane_outside_far":
        V, x = np.array([[-1, -0.75, 0], [1.25, -0.5, 0], [0.875, 1.125, 0.0]]), np.array([6.0, -5.0, 1e-9])
    elif case == "sliver":
        V, x = np.array([[-1, 0, 2.0], [1, -5e-7, 2.0], [0.3, 1e-6, 2.0]]), np.array([0.1, 0.2, 0.0])
    else:
        V, x = place_polygon(tri, [1e5, 1e5, 1e5 + 2], R, 1.0), np.array([1e5, 1e5, 1e5])
    a = polygon_sh_mp(x, V, 9, one_sided=False, dps=40, as_mp=True)
    b = polygon_sh_mp(x, V, 9, one_sided=False, dps=60, as_mp=True)
    with mpmath.workdps(60):
        for va, vb in ((a[0], b[0]), (sum(a[1], []), sum(b[1], []))):
            num = mpmath.sqrt(sum((p - q) ** 2 for p, q in zip(va, vb)))
            den = mpmath.sqrt(sum(q ** 2 for q in vb))
            # 40 digits minus <= ~12 lost to cancellation (O(size^2) from O(1)
            # terms at size 1e-6) minus ~3 to the lobe matrices
            assert num / den < 1e-22, case


@pytest.mark.parametrize("h", [1e-6, 1e-9])
@pytest.mark.parametrize("xy", [(2.0, 0.3), (6.0, -5.0)])
def test_quadrature_confirms_the_mp_oracle_next_to_a_plane_outside_the_footprint(h, xy):
    """Here L = O(h) and the boundary sums cancel from O(1) to O(h), but the
    area integral h * int Y / r^3 dA has a smooth, positive integrand (r >= 1):
    an independent, well-conditioned check of the stiff reference."""
    V = np.array([[-1, -0.75, 0], [1.25, -0.5, 0], [0.875, 1.125, 0], [-0.75, 0.875, 0]])
    x = np.array([xy[0], xy[1], h])
    for N in (3, 16):
        Lm, _ = polygon_sh_mp(x, V, N, grad=False)
        # 30x30 Gauss points per fan triangle, integrand analytic on a disc of radius >= 1
        assert relerr(polygon_sh_quad(x, V, N, n=30), Lm) < 1e-13


def test_float64_oracle_degrades_on_tiny_lights_as_expected():
    """Documents float64's own limit (MATH.md 7.1): the recurrence's boundary
    terms are O(1) and cancel to O(delta), then the edge sum cancels to
    O(delta^2), so the relative error grows like eps / delta^2."""
    R = random_rotation(np.random.default_rng(12))
    tri = np.array([[1, 0], [-0.5, 0.8], [-0.4, -0.9]], dtype=float)
    for delta in (1e-2, 1e-3):
        V = place_polygon(tri, [0.3, 0.2, 2.0], R, 2 * delta)
        L, D = polygon_sh(np.zeros(3), V, 9, one_sided=False)
        Lm, Dm = polygon_sh_mp(np.zeros(3), V, 9, one_sided=False)
        bound = 1e-14 / delta ** 2 + 1e-13
        assert relerr(L, Lm) < bound and relerr(D, Dm) < bound


def test_mpmath_oracle_at_n16_is_fast_enough():
    x, V = random_light(np.random.default_rng(13), "tri")
    polygon_sh_mp(x, V, 16)                    # lobe matrices are cached per (N, dps)
    t = time.perf_counter()
    polygon_sh_mp(x, V, 16)
    assert time.perf_counter() - t < 2.0


# ------------------------------------------------------------------ sidedness and degenerate input

def test_one_sided_back_side_plane_and_vertex_give_exact_zeros():
    x, V = random_light(np.random.default_rng(14), "star")
    back = 2 * V.mean(axis=0) - x
    flat = np.array([[0, 0, 0.5], [1, 0, 0.5], [1, 1, 0.5], [0, 1, 0.5]])   # exactly planar
    for impl in (polygon_sh, polygon_sh_mp):
        assert np.any(impl(x, V, 4)[0] != 0)
        for L, D in (impl(back, V, 4), impl(x, V[::-1], 4)):
            assert np.all(L == 0) and np.all(D == 0)
        for p, W in ((V[2], V), (np.array([0.5, 0.5, 0.5]), flat), (np.array([3.0, 0.5, 0.5]), flat)):
            L, D = impl(p, W, 4, one_sided=False)
            assert np.all(L == 0) and np.all(D == 0)


def test_both_windings_give_the_same_two_sided_result():
    for kind, x, V in _lights(15):
        a = polygon_sh(x, V, 5, one_sided=False)
        b = polygon_sh(x, V[::-1], 5, one_sided=False)
        c = polygon_sh(x, np.roll(V, 2, axis=0), 5, one_sided=False)
        for u in (b, c):
            assert relerr(u[0], a[0]) < F64_AGREE and relerr(u[1], a[1]) < F64_AGREE


def test_duplicate_and_collinear_vertices_change_nothing():
    x, V = random_light(np.random.default_rng(16), "quad")
    ref = polygon_sh_mp(x, V, 6)
    Vd = np.insert(V, 2, V[1], axis=0)                       # duplicate
    Vc = np.insert(V, 1, 0.5 * (V[0] + V[1]), axis=0)        # midpoint: collinear
    for W in (Vd, Vc):
        for L, D in (polygon_sh(x, W, 6), polygon_sh_mp(x, W, 6)):
            assert relerr(L, ref[0]) < F64_AGREE and relerr(D, ref[1]) < F64_AGREE


# ------------------------------------------------------------------ properties (validate the helpers)

def test_oracle_translation_rotation_and_scaling_properties():
    rng = np.random.default_rng(17)
    x, V = random_light(rng, "lshape")
    N = 6
    L, D = polygon_sh(x, V, N)
    t = np.array([0.75, -1.5, 0.25])                          # exact in binary: no input rounding
    Lt, Dt = polygon_sh(x + t, V + t, N)
    assert relerr(Lt, L) < F64_AGREE and relerr(Dt, D) < F64_AGREE
    Q = random_rotation(rng)
    Lr, Dr = polygon_sh(Q @ x, V @ Q.T, N)
    Dq = sh_rotation_matrix(N, Q)
    assert relerr(Lr, Dq @ L) < 1e-12                          # D(Q) fitted by least squares
    assert relerr(Dr, Dq @ D @ Q.T) < 1e-12
    s = 2.0 ** -3
    Ls, Ds = polygon_sh(x, x + s * (V - x), N)
    assert relerr(Ls, L) < F64_AGREE and relerr(Ds, D / s) < F64_AGREE


# ------------------------------------------------------------------ Monte Carlo

def test_monte_carlo_agrees_within_its_standard_error():
    rng = np.random.default_rng(18)
    cases = [(G.TRI2_POINT, G.TRI2_VERTICES, 9, False)] + \
            [(x, V, 6, True) for _, x, V in _lights(19, kinds=["star", "lshape"])]
    zs = []
    for x, V, N, one_sided in cases:
        mean, se = polygon_sh_mc(x, V, N, 100_000, rng, one_sided=one_sided)
        assert np.all(se > 0)
        L, _ = polygon_sh(x, V, N, one_sided=one_sided, grad=False)
        zs.append((mean - L) / se)
    z = np.concatenate(zs)
    # 153 z-scores, ~N(0,1) each if the oracle is right: P(any |z| > 5) ~ 1e-4;
    # the mean of z^2 over 153 (correlated) values stays in [0.5, 2] with
    # overwhelming probability; the seed is fixed, so this is deterministic.
    assert np.max(np.abs(z)) < 5
    assert 0.5 < np.mean(z * z) < 2.0
