"""Every SIMD path computes the same numbers as the portable scalar path,
and the thread count never changes a single bit."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from shgrad_addon.core import LightSet, available_isas, default_isa, sh_eval

# The paths differ only in fused vs unfused multiply-adds (the scalar
# baseline has no FMA); over the ~1e4 operations of an N = 16 evaluation that
# rounding drift stays near 1e-14. 1e-12 is the TARGETS.md bound.
PATH_AGREEMENT = 1e-12

WIDE = [isa for isa in available_isas() if isa != "scalar"]


def relerr(a, b):
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300)


def mixed_lights(rng, n=40):
    """Triangles, quads, concave and many-sided polygons (more than one kernel
    piece), one- and two-sided, with coloured radiance."""
    verts, counts, sided = [], [], []
    for i in range(n):
        centre = rng.uniform(-3, 3, 3) + np.array([0, 0, 3.0])
        E = [3, 4, 6, 40][i % 4]
        ang = np.sort(rng.uniform(0, 2 * np.pi, E))
        rad = rng.uniform(0.3, 1.0, E) if i % 3 else np.where(np.arange(E) % 2, 0.4, 1.0)  # stars: concave
        local = np.stack([rad * np.cos(ang), rad * np.sin(ang), np.zeros(E)], 1)
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        verts.append(local @ q.T + centre)
        counts.append(E)
        sided.append(bool(i % 2))
    return LightSet.from_polygons(np.concatenate(verts), counts, rng.uniform(0, 2, (n, 3)), sided)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(7)
    return mixed_lights(rng), rng.uniform(-4, 4, (37, 3))  # 37: not a multiple of any lane width


def test_the_cpu_offers_a_default_path_among_the_available_ones():
    assert "scalar" in available_isas()
    assert default_isa() in available_isas()


@pytest.mark.parametrize("isa", WIDE)
@pytest.mark.parametrize("order", [1, 2, 3, 5, 9, 16])
def test_wide_paths_match_the_scalar_path(scene, isa, order):
    lights, pts = scene
    c0, g0 = sh_eval(pts, lights, order, isa="scalar")
    c1, g1 = sh_eval(pts, lights, order, isa=isa)
    assert relerr(c1, c0) <= PATH_AGREEMENT
    assert relerr(g1, g0) <= PATH_AGREEMENT
    # per point too, so that one bad lane cannot hide in the norm
    for m in range(len(pts)):
        assert relerr(c1[m], c0[m]) <= PATH_AGREEMENT


@pytest.mark.parametrize("isa", available_isas())
def test_coefficients_without_gradients_are_the_same_numbers(scene, isa):
    lights, pts = scene
    c_only = sh_eval(pts, lights, 6, gradients=False, isa=isa)
    c_both, _ = sh_eval(pts, lights, 6, isa=isa)
    assert np.array_equal(c_only, c_both)


@pytest.mark.parametrize("isa", available_isas())
def test_one_and_two_threads_give_identical_bits(scene, isa):
    lights, pts = scene
    many = np.repeat(pts, 5, axis=0)
    c1, g1 = sh_eval(many, lights, 9, isa=isa, threads=1)
    c2, g2 = sh_eval(many, lights, 9, isa=isa, threads=2)
    c7, g7 = sh_eval(many, lights, 9, isa=isa, threads=7)
    assert np.array_equal(c1, c2) and np.array_equal(g1, g2)
    assert np.array_equal(c1, c7) and np.array_equal(g1, g7)


def test_a_point_gives_the_same_bits_whatever_its_neighbours(scene):
    """Lane position inside a SIMD block must not matter."""
    lights, pts = scene
    c_all, g_all = sh_eval(pts, lights, 5)
    for m in (0, 5, 36):
        c_one, g_one = sh_eval(pts[m:m + 1], lights, 5)
        assert np.array_equal(c_one[0], c_all[m]) and np.array_equal(g_one[0], g_all[m])


@pytest.mark.parametrize("forced", ["scalar"] + WIDE)
def test_the_environment_variable_forces_a_path(forced):
    code = "import shgrad_native as n; print(n.default_isa(), n.forced_isa)"
    out = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, SHGRAD_ISA=forced),
                         capture_output=True, text=True, check=True).stdout.split()
    assert out == [forced, forced]


def test_an_unknown_forced_path_falls_back_to_the_automatic_choice():
    code = "import shgrad_native as n; print(n.default_isa())"
    auto = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    bogus = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, SHGRAD_ISA="sse9"),
                           capture_output=True, text=True, check=True).stdout
    assert auto == bogus


def test_asking_for_an_unknown_path_is_a_clear_error(scene):
    lights, pts = scene
    with pytest.raises(ValueError, match="isa 'sse9' is unknown"):
        sh_eval(pts, lights, 3, isa="sse9")


@pytest.mark.parametrize("isa", available_isas())
def test_coefficients_alone_match_in_the_special_regimes_too(isa):
    """Next to a light plane outside the footprint the kernel derives values
    from gradients even when none are asked for; over a fan diagonal it
    switches fans: neither may depend on whether gradients are returned."""
    quad = np.array([[-1.0, -0.75, 0], [1.25, -0.5, 0], [0.875, 1.125, 0], [-0.75, 0.875, 0]])
    lights = LightSet.from_polygons(quad, [4], [[1.0, 2.0, 3.0]], two_sided=True)
    foot = 0.625 * quad[0] + 0.375 * quad[2]
    pts = np.array([[6.0, -5.0, 1e-9], [6.0, -5.0, -1e-12], [2.0, 0.3, 1e-8], foot + [0, 0, 1e-11],
                    [0.1, 0.2, 1e-9], [0.1, 0.2, 0.7]])
    for order in (1, 2, 3, 9, 16):
        c_only = sh_eval(pts, lights, order, gradients=False, isa=isa)
        c_both, _ = sh_eval(pts, lights, order, isa=isa)
        assert np.array_equal(c_only, c_both), order
