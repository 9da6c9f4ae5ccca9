"""Stability suite, sphere and spot lights (point and spot lights): sh_eval on stiff cases
against an mpmath oracle at 50 digits, on every SIMD path, next to the polygon cases of
test_stability.py and under TARGETS.md's bound (relative error <= 1e-6 over the coefficient
vector; gradients against the float64 numpy reference, itself checked against mpmath in
tests/core/test_sphere_light.py).

Cases: caps from r/d = 0.5 down to 1e-9 (the 1 - cos cancellation), receivers 1e-3 and 1e-6
of the radius off a true sphere's surface (the cap's half-angle near 90 degrees), scenes 1e5
units from the origin, soft (Cycles' Soft Falloff: radiance L / cos over a tan-cap), and spots
whose receiver sits well inside or just outside the blend, at N = 3, 9, 16.
"""
import math
import sys
from pathlib import Path

import mpmath
import numpy as np
import pytest

if str(Path(__file__).resolve().parents[1]) not in sys.path:       # tests/ for `oracle`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from oracle.geometry import relerr  # noqa: E402
from oracle.product import isa_params, load_core  # noqa: E402
from oracle.sh import sh_basis_mp  # noqa: E402

from shgrad_addon.core import LightSet  # noqa: E402
from shgrad_addon.core.light_shapes import spot_cone  # noqa: E402
from shgrad_addon.core.sphere_light import sphere_sh_grad  # noqa: E402

core = load_core()
ISAS = isa_params(core)
TARGET = 1e-6


def mp_sphere(x, c, r, N, soft, cone=None):
    """L_lm / L at 50 digits: the zonal cap (uniform on sin a = r/d, or 1/t on tan b = r/d),
    integrated by mpmath quadrature in t, times Y_lm(w), times the spot attenuation."""
    with mpmath.workdps(50):
        v = [mpmath.mpf(float(c[j])) - mpmath.mpf(float(x[j])) for j in range(3)]
        d = mpmath.sqrt(sum(t * t for t in v))
        s = mpmath.mpf(float(r)) / d
        if soft:
            mu = 1 / mpmath.sqrt(1 + s * s)
            f = lambda t, l: mpmath.legendre(l, t) / t   # noqa: E731
        else:
            mu = mpmath.sqrt(1 - s * s)
            f = lambda t, l: mpmath.legendre(l, t)       # noqa: E731
        Y = sh_basis_mp(N, [t / d for t in v])
        a = mpmath.mpf(1)
        if cone is not None:
            M = [[mpmath.mpf(float(cone[3 * i + j])) for j in range(3)] for i in range(3)]
            q = [sum(M[i][j] * (-v[j]) for j in range(3)) for i in range(3)]
            z = -q[2] / mpmath.sqrt(sum(t * t for t in q))
            u = (z - mpmath.mpf(float(cone[9]))) * mpmath.mpf(float(cone[10]))
            a = 0 if u <= 0 else 1 if u >= 1 else u * u * (3 - 2 * u)
        out = []
        for l in range(N):
            g = 2 * mpmath.pi * mpmath.quad(lambda t: f(t, l), [mu, 1])
            out.extend(a * g * Y[l * l + l + m] for m in range(-l, l + 1))
        return np.array([float(t) for t in out])


class Case:
    def __init__(self, name, x, c, r, N, soft=False, cone=None):
        self.name, self.x, self.c, self.r, self.N, self.soft, self.cone = name, np.asarray(x, float), \
            np.asarray(c, float), float(r), N, soft, cone

    def param(self):
        return pytest.param(self, id=self.name)


def _cases():
    out = []
    w = np.array([0.3, -0.5, 0.81])
    w /= np.linalg.norm(w)
    for soft in (False, True):
        for ratio in (0.5, 1e-2, 1e-4, 1e-6, 1e-9):
            for N in (3, 9, 16):
                out.append(Case(f"{'soft' if soft else 'true'}-r{ratio:.0e}-N{N}", [0.1, 0.2, 0.3],
                                np.array([0.1, 0.2, 0.3]) + 2.0 * w, 2.0 * ratio, N, soft))
    for off in (1e-3, 1e-6):                                 # just outside a true sphere
        out.append(Case(f"true-surface+{off:.0e}-N9", [0, 0, 0], [0, 0, 1.0 + off], 1.0, 9))
    for N in (9, 16):                                        # far from the origin
        out.append(Case(f"offset-1e5-N{N}", [1e5, -2e5, 1e5], [1e5 + 0.6, -2e5 + 0.2, 1e5 + 1.1], 0.05, N, True))
    rot = np.array([[1, 0, 0], [0, math.cos(0.3), -math.sin(0.3)], [0, math.sin(0.3), math.cos(0.3)]])
    for name, x in (("inside", [0.1, -0.2, 0.0]), ("blend", [0.55, -0.2, 0.0]), ("outside", [1.2, 0.4, 0.0])):
        for blend in (0.15, 0.0):
            out.append(Case(f"spot-{name}-blend{blend}-N9", x, [0.1, -0.5, 1.0], 0.05, 9, True,
                            spot_cone(rot, math.radians(50), blend)))
    return out


@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("case", [c.param() for c in _cases()])
def test_sphere_and_spot_lights_on_stiff_cases(case, isa):
    cone = None if case.cone is None else case.cone[None]
    lights = LightSet.from_spheres(case.c[None], [case.r], [[1.0, 1.0, 1.0]], case.soft)
    if cone is not None:
        sp = lights.spheres
        from shgrad_addon.core import Spheres
        lights = LightSet.empty().with_spheres(Spheres.of(sp.centres, sp.radii, sp.radiance, sp.soft, cone))
    L, D = core.sh_eval(case.x[None], lights, case.N, gradients=True, isa=isa)
    L, D = L[0, :, 0], D[0, :, 0]
    assert np.all(np.isfinite(L)) and np.all(np.isfinite(D)), case.name
    want = mp_sphere(case.x, case.c, case.r, case.N, case.soft, case.cone)
    if not np.any(want):
        assert np.all(L == 0), case.name
        return
    assert relerr(L, want) <= TARGET, f"{case.name}: rel err {relerr(L, want):.2e}"
    _, g = sphere_sh_grad(case.x[None], case.c[None], [case.r], [[1.0, 1.0, 1.0]], case.N, soft=case.soft, cones=cone)
    assert relerr(D, g[0, :, 0]) <= TARGET, f"{case.name}: gradient rel err {relerr(D, g[0, :, 0]):.2e}"
