"""Stability suite: sh_eval on stiff geometry against the mpmath oracle.

TARGETS.md: "relative error <= 1e-6 on every case of the stability suite
(tiny lights down to 1e-6 rad, points 1e-9 from a light's plane,
near-hemisphere lights, slivers, scenes 1e5 units from the origin, orders up
to N = 16)". The reference is tests/oracle/refmp.py at 40 digits, which takes
the float64 inputs as exact numbers (converged to <= 1e-22 on these cases,
tests/oracle). Relative error = ||L - L_ref|| / ||L_ref|| over the
coefficient vector, and the same over the (N*N, 3) gradient array.

Every case carries its own bound (all at TARGETS.md's 1e-6 unless a case
says otherwise). What float64 can achieve, per family: "oracle" is the float64
oracle tests/oracle/ref64.py (the plain boundary algorithm run carefully),
"kernel" the worst case over scalar/avx2/avx512 measured on the first native
build (2026-12-12):
    tiny lights      oracle ~eps/delta^2 (2e-5 at 1e-6 rad: the boundary terms
                     are O(1) and cancel to O(delta^2)); kernel 2.3e-9 at
                     1e-6 rad, N = 16 (it has a small-light path). Achievable
                     ~1e-9.
    near the plane   inside the footprint ~1e-15 (both), except where x
                     projects onto a diagonal of the Van Oosterom-Strackee
                     fan (both atan2 arguments O(h)): ~eps/h, oracle 1.3e-9,
                     first kernel build 1.2e-7 at h = 1e-9; the kernel now
                     takes the fan from the foot point near the plane:
                     ~1e-15 down to h = 1e-13 (test_points_over_a_fan_diagonal). Outside the footprint
                     L = O(h) while the boundary sums are O(1): plain
                     recurrence ~eps*r/h (oracle 2.6e-6, first kernel build
                     1.4e-5 at h = 1e-9); the current kernel gets 1.9e-8
                     (values; gradients ~1e-14). The area integral
                     h * int Y/r^3 dA is well conditioned there (tests/oracle
                     confirms the reference with it to 1e-13), so ~1e-12 is
                     achievable.
    near an edge     ~eps/d: oracle and kernel 5e-8 at d = 1e-9.
    near a vertex    oracle 4e-7, kernel 1e-14 at d = 1e-9.
    hemisphere       ~1e-12.     slivers (aspect 1e6)  ~1e-9.
    offset 1e5       kernel ~3e-10 (outside near-plane point), ~1e-14 otherwise.
    rho^2 guard      ~1e-12 with the series guard (MATH.md 3.4); without a
                     guard the 1/rho^2 blows up (inf/NaN at rho = 0).
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

if str(Path(__file__).resolve().parents[1]) not in sys.path:       # tests/ for `oracle`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from oracle.geometry import (l_shape_2d, place_polygon, random_light, random_rotation,  # noqa: E402
                             regular_2d, relerr)
from oracle.product import eval_light, isa_params, load_core  # noqa: E402
from oracle.refmp import polygon_sh_mp  # noqa: E402

core = load_core()
ISAS = isa_params(core)

TARGET = 1e-6          # TARGETS.md, every stability case

_REF = {}


def reference(x, V, N, two_sided):
    key = (np.asarray(x, float).tobytes(), np.asarray(V, float).tobytes(), N, bool(two_sided))
    if key not in _REF:
        _REF[key] = polygon_sh_mp(x, V, N, one_sided=not two_sided, dps=40)
    return _REF[key]


class Case:
    def __init__(self, name, x, V, N, two_sided=False, bound=TARGET, gbound=None):
        self.name = name
        self.x = np.asarray(x, dtype=np.float64)
        self.V = np.asarray(V, dtype=np.float64)
        self.N = N
        self.two_sided = two_sided
        self.bound = bound
        self.gbound = bound if gbound is None else gbound

    def param(self):
        return pytest.param(self, id=self.name)


def check(case, isa):
    L, D = eval_light(core, case.x, case.V, case.N, two_sided=case.two_sided, isa=isa)
    L, D = L[0], D[0]
    Lr, Dr = reference(case.x, case.V, case.N, case.two_sided)
    assert np.all(np.isfinite(L)) and np.all(np.isfinite(D)), case.name
    if not np.any(Lr):
        assert np.all(L == 0) and np.all(D == 0), (case.name, "expected exact zeros")
        return
    eL, eD = relerr(L, Lr), relerr(D, Dr)
    assert eL <= case.bound and eD <= case.gbound, \
        f"{case.name}: rel err L {eL:.2e} (bound {case.bound:.0e}), grad {eD:.2e} (bound {case.gbound:.0e})"


# ----------------------------------------------------------------------
# tiny lights: angular radius delta (circumradius / distance), distance 2
# ----------------------------------------------------------------------

def _tiny_cases():
    out = []
    R = random_rotation(np.random.default_rng(101))
    shapes = {"tri": np.array([[1.0, 0.0], [-0.5, 0.8], [-0.4, -0.9]]),
              "quad": regular_2d(4, 1.0, 0.3) * np.array([1.0, 0.6])}
    d = np.array([0.3, 0.2, 1.9])
    d *= 2.0 / np.linalg.norm(d)
    for sname, P2 in shapes.items():
        for delta in (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6):
            V = place_polygon(P2, d, R, 2.0 * delta)
            if np.cross(V[1] - V[0], V[2] - V[0]) @ (0 - V[0]) < 0:
                V = V[::-1].copy()                       # lit from the origin
            for N in (3, 9, 16):
                out.append(Case(f"tiny-{sname}-{delta:.0e}rad-N{N}", np.zeros(3), V, N))
    return out


@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("case", [c.param() for c in _tiny_cases()])
def test_tiny_lights_down_to_1e_minus_6_rad(case, isa):
    check(case, isa)


# ----------------------------------------------------------------------
# points 1e-3 .. 1e-9 from the light's plane, inside and outside the footprint
# ----------------------------------------------------------------------

# exactly planar lights (dyadic coordinates on z = 0, and on x + 2y + 2z = 3)
FLAT_QUAD = np.array([[-1.0, -0.75, 0], [1.25, -0.5, 0], [0.875, 1.125, 0], [-0.75, 0.875, 0]])
FLAT_L = np.concatenate([l_shape_2d(2.0, 0.75), np.zeros((6, 1))], axis=1)
TILTED = np.array([[3.0, 0.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 1.0], [1.0, 0.0, 1.0]])
TILTED_N = np.array([1.0, 2.0, 2.0]) / 3.0


def _near_plane_cases():
    out = []
    assert np.all(TILTED @ (3 * TILTED_N) == 3.0)
    if np.cross(TILTED[1] - TILTED[0], TILTED[2] - TILTED[0]) @ TILTED_N < 0:
        tilted = TILTED[::-1].copy()
    else:
        tilted = TILTED
    spots = {
        "quad": (FLAT_QUAD, np.array([0, 0, 1.0]),
                 {"inside": [0.1, 0.2, 0], "inside-near-edge": [0.0, -0.6, 0],
                  # on the diagonals p0-p2 and p1-p3: where a triangle fan from a vertex
                  # puts a spherical triangle's numerator and denominator both at O(h)
                  "inside-diagonal02": [-0.0625, 0.1875, 0], "inside-diagonal13": [0.25, 0.1875, 0],
                  "outside": [2.0, 0.3, 0], "outside-far": [6.0, -5.0, 0]}),
        "lshape": (FLAT_L, np.array([0, 0, 1.0]),
                   {"inside-arm": [-0.6, 0.5, 0], "notch": [0.4, 0.4, 0]}),
        "tilted": (tilted, TILTED_N,
                   {"inside-diagonal": [1.0, 0.5, 0.5], "inside": [1.2, 0.5, 0.4],
                    "outside": [4.0, 0.5, -1.0]}),
    }
    for lname, (V, n, pts) in spots.items():
        for pname, p in pts.items():
            for h in (1e-3, 1e-6, 1e-9):
                for N in (3, 16):
                    x = np.asarray(p, float) + h * n
                    out.append(Case(f"plane-{lname}-{pname}-h{h:.0e}-N{N}", x, V, N))
                x = np.asarray(p, float) - h * n             # behind a one-sided light: exact 0
                out.append(Case(f"plane-{lname}-{pname}-behind-h{h:.0e}", x, V, 9))
                out.append(Case(f"plane-{lname}-{pname}-twosided-behind-h{h:.0e}", x, V, 9,
                                two_sided=True))
    return out


@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("case", [c.param() for c in _near_plane_cases()])
def test_points_very_near_a_light_plane(case, isa):
    check(case, isa)


def _fan_diagonal_cases():
    """Over the diagonal from vertex 0 (the fan's apex) of a quad and of a
    tilted quad, down to h = 1e-13: the fan must not lose digits there."""
    out = []
    for lname, V, n in (("quad", FLAT_QUAD, np.array([0, 0, 1.0])), ("tilted", TILTED, TILTED_N)):
        if np.cross(V[1] - V[0], V[2] - V[0]) @ n < 0:
            V = V[::-1].copy()
        foot = 0.625 * V[0] + 0.375 * V[2]
        for h in (1e-9, 1e-11, 1e-13):
            for N in (3, 16):
                # float64 loses nothing here any more: bound well below TARGET
                out.append(Case(f"diag-{lname}-h{h:.0e}-N{N}", foot + h * n, V, N, bound=1e-12, gbound=1e-10))
    return out


@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("case", [c.param() for c in _fan_diagonal_cases()])
def test_points_over_a_fan_diagonal_close_to_the_plane(case, isa):
    check(case, isa)


# ----------------------------------------------------------------------
# near an edge line and near a vertex
# ----------------------------------------------------------------------

EDGE_TRI = np.array([[-1.0, -0.75, 0.0], [1.25, -0.5, 0.0], [0.875, 1.125, 0.0]])


def _edge_vertex_cases():
    out = []
    V = EDGE_TRI
    up = np.array([0, 0, 1.0])
    t = (V[1] - V[0]) / np.linalg.norm(V[1] - V[0])
    inward = np.cross(up, t)
    mid = 0.5 * (V[0] + V[1])
    beyond = V[1] + 0.5 * (V[1] - V[0])               # on the edge's line, past its end
    dirs = {"above": up, "45in": (up + inward) / math.sqrt(2), "45out": (up - inward) / math.sqrt(2)}
    for dist in (1e-3, 1e-6, 1e-9):
        for dname, dv in dirs.items():
            for N in (3, 16):
                out.append(Case(f"edge-mid-{dname}-d{dist:.0e}-N{N}", mid + dist * dv, V, N))
        out.append(Case(f"edge-line-beyond-above-d{dist:.0e}-N9", beyond + dist * up, V, 9))
        out.append(Case(f"edge-line-beyond-in-plane-d{dist:.0e}-N9", beyond + dist * t, V, 9, two_sided=True))
        for vname, dv in {"above": up, "diag": np.array([0.3, 0.4, 0.866])}.items():
            dv = dv / np.linalg.norm(dv)
            for N in (3, 16):
                out.append(Case(f"vertex-{vname}-d{dist:.0e}-N{N}", V[2] + dist * dv, V, N))
    # exactly on a vertex, exactly on an edge (dyadic midpoint, in the plane): 0
    for N in (3, 16):
        for two in (False, True):
            out.append(Case(f"at-vertex-N{N}-{'two' if two else 'one'}sided", V[2], V, N, two_sided=two))
            out.append(Case(f"at-edge-midpoint-N{N}-{'two' if two else 'one'}sided", mid, V, N,
                            two_sided=two))
    return out


@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("case", [c.param() for c in _edge_vertex_cases()])
def test_points_near_an_edge_line_or_a_vertex(case, isa):
    check(case, isa)


# ----------------------------------------------------------------------
# near-hemisphere lights, slivers, duplicate/collinear vertices
# ----------------------------------------------------------------------

def _big_thin_degenerate_cases():
    out = []
    for half in (5e3, 1e4):                        # 1e4 and 2e4 wide, at distance 1
        V = np.array([[-half, -half, 1], [-half, half, 1], [half, half, 1], [half, -half, 1]])
        for pname, x in {"centre": [0, 0, 0], "off-centre": [3.0, -2.0, 0.25]}.items():
            for N in (3, 9, 16):
                out.append(Case(f"hemisphere-{2 * half:.0e}-{pname}-N{N}", x, V, N))
    R = random_rotation(np.random.default_rng(102))
    for aspect in (1e4, 1e6):
        tri = np.array([[-1.0, 0.0], [1.0, -0.5 / aspect], [0.3, 1.0 / aspect]])
        needle = np.array([[-1.0, -0.5 / aspect], [1.0, -0.5 / aspect], [1.0, 0.5 / aspect],
                           [-1.0, 0.5 / aspect]])
        for sname, P2 in {"tri": tri, "needle": needle}.items():
            for oname, Rm in {"faceon": np.eye(3), "tilted": R}.items():
                V = place_polygon(P2, [0.1, 0.2, 2.0], Rm)
                for N in (3, 9, 16):
                    out.append(Case(f"sliver-{sname}-{aspect:.0e}-{oname}-N{N}", [0, 0, 0], V, N,
                                    two_sided=True))
    _, Q = random_light(np.random.default_rng(103), "quad")
    x = np.zeros(3)
    variants = {
        "duplicate": np.insert(Q, 2, Q[1], axis=0),
        "duplicate-first-last": np.concatenate([Q, Q[:1]]),
        "two-duplicates": np.insert(np.insert(Q, 3, Q[2], axis=0), 1, Q[0], axis=0),
        "collinear-midpoint": np.insert(Q, 1, 0.5 * (Q[0] + Q[1]), axis=0),
        "collinear-three": np.insert(Q, 1, [Q[0] + f * (Q[1] - Q[0]) for f in (0.25, 0.5, 0.75)], axis=0),
    }
    for vname, W in variants.items():
        for N in (3, 9):
            out.append(Case(f"degenerate-{vname}-N{N}", x, W, N))
    return out


@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("case", [c.param() for c in _big_thin_degenerate_cases()])
def test_hemisphere_sliver_and_degenerate_vertex_lights(case, isa):
    check(case, isa)


def test_duplicate_and_collinear_vertices_do_not_change_the_light():
    _, Q = random_light(np.random.default_rng(103), "quad")
    ref = eval_light(core, np.zeros(3), Q, 9)
    for W in (np.insert(Q, 2, Q[1], axis=0), np.insert(Q, 1, 0.5 * (Q[0] + Q[1]), axis=0)):
        L, D = eval_light(core, np.zeros(3), W, 9)
        # the same spherical polygon; only rounding in the extra vertex differs
        assert relerr(L, ref[0]) <= 1e-12 and relerr(D, ref[1]) <= 1e-12


# ----------------------------------------------------------------------
# scenes 1e5 from the origin; N = 16 on ordinary lights
# ----------------------------------------------------------------------

def _offset_cases():
    out = []
    rng = np.random.default_rng(104)
    o = np.array([1e5, -1e5, 0.5e5])
    for kind in ("tri", "lshape", "star"):
        x0, V0 = random_light(rng, kind)
        for N in (3, 9, 16):
            # the reference is computed for the shifted float64 input itself
            out.append(Case(f"offset1e5-{kind}-N{N}", x0 + o, V0 + o, N))
            out.append(Case(f"origin-{kind}-N{N}", x0, V0, N, bound=1e-9))   # ordinary light: 1e-9
    Vz = FLAT_QUAD + np.array([1e5, 1e5, 1e5])          # exactly planar at z = 1e5
    for h in (1e-3, 1e-6):
        for pname, p in {"inside": [0.1, 0.2, 0], "outside": [2.0, 0.3, 0]}.items():
            x = np.array([1e5, 1e5, 1e5]) + np.array(p) + np.array([0, 0, h])
            out.append(Case(f"offset1e5-plane-{pname}-h{h:.0e}-N9", x, Vz, 9))
    return out


@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("case", [c.param() for c in _offset_cases()])
def test_scenes_far_from_the_origin_and_high_orders(case, isa):
    check(case, isa)


# ----------------------------------------------------------------------
# the rho^2 guard: a lobe (nearly) normal to an edge's great-circle plane
# ----------------------------------------------------------------------

def _guard_cases():
    W = np.asarray(core.lobe_directions(), dtype=np.float64)
    assert W.shape == (31, 3)
    out = []
    x = np.array([0.3, -0.2, 0.1])
    for d in (0, 1, 2, 5, 10, 17, 30):
        w = W[d] / np.linalg.norm(W[d])
        u = np.cross(w, [0.3, 0.1, 0.9])
        u /= np.linalg.norm(u)
        v = np.cross(w, u)
        for eps in (0.0, 1e-10, 1e-7, 1e-4, 1e-3):
            # edge p0 -> p1: its plane through x has normal w tilted by ~eps/2,
            # i.e. rho = |w projected on the arc plane| ~ eps
            V = np.array([x + 2 * u + eps * w, x + 2 * v + 0.5 * u - eps * w, x + 1.2 * u + 1.5 * v + w])
            bands = [N for N in (4, 16) if 2 * (N - 1) + 1 > d]   # bands that use lobe d
            for N in bands:
                out.append(Case(f"guard-lobe{d}-eps{eps:.0e}-N{N}", x, V, N, two_sided=True))
    return out


@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("case", [c.param() for c in _guard_cases()])
def test_lobes_nearly_normal_to_an_edge_plane(case, isa):
    check(case, isa)
