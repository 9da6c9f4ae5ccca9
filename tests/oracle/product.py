"""Thin helpers for the tests that call the product API (shgrad_addon.core).

Kept here (not in conftest.py, which the lead owns) so that tests/core and
tests/stability share one way of calling sh_eval and of skipping cleanly when
the compiled module is not built yet. Only a missing *compiled module* skips;
any other import error is a real failure and propagates.
"""

import numpy as np
import pytest


def load_core():
    """shgrad_addon.core with a working native module, else skip the module."""
    import shgrad_addon.core as core          # a broken pure-Python package fails loudly
    try:
        core.available_isas()
    except core.NativeModuleMissing as exc:   # not built yet
        pytest.skip(f"native module not available: {exc}", allow_module_level=True)
    return core


def one_light(core, V, two_sided=False, radiance=(1.0, 1.0, 1.0)):
    V = np.asarray(V, dtype=np.float64)
    return core.LightSet.from_polygons(V, [len(V)], [list(radiance)], two_sided=two_sided)


def eval_light(core, x, V, N, two_sided=False, isa=None, gradients=True, threads=None):
    """Product result for one unit-radiance light at one or more points.

    Returns L (M, N*N) and dL (M, N*N, 3) from the red channel, after checking
    that the three (equal-radiance) channels agree exactly."""
    lights = one_light(core, V, two_sided)
    pts = np.atleast_2d(np.asarray(x, dtype=np.float64))
    out = core.sh_eval(pts, lights, N, gradients=gradients, threads=threads, isa=isa)
    coeffs, grads = out if gradients else (out, None)
    assert coeffs.shape == (len(pts), N * N, 3)
    assert np.array_equal(coeffs[..., 0], coeffs[..., 1]) and np.array_equal(coeffs[..., 0], coeffs[..., 2])
    if gradients:
        assert grads.shape == (len(pts), N * N, 3, 3)
        assert np.array_equal(grads[:, :, 0], grads[:, :, 1]) and np.array_equal(grads[:, :, 0], grads[:, :, 2])
        return coeffs[..., 0], grads[:, :, 0, :]
    return coeffs[..., 0], None


def isa_params(core):
    """pytest params for every ISA this CPU supports (ids 'scalar', 'avx2', ...)."""
    return [pytest.param(i, id=i) for i in core.available_isas()]
