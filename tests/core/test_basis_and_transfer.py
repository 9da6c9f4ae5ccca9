"""The core's SH basis and diffuse transfer against independent references:
scipy's spherical harmonics, the closed-form clamped-cosine bands, and
Lambert's polygon irradiance formula (which uses no SH at all)."""
from __future__ import annotations

import numpy as np
import pytest
from oracle.sh import sh_basis as scipy_basis

from shgrad_addon.core import LightSet, sh_eval
from shgrad_addon.core.basis import sh_basis
from shgrad_addon.core.transfer import clamped_cosine_bands, diffuse_transfer, shade


def test_basis_matches_scipy_up_to_order_16():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:4] = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, -1, 0]]  # poles and the equator
    np.testing.assert_allclose(sh_basis(16, d), scipy_basis(16, d), atol=2e-14)


def test_clamped_cosine_bands_have_their_closed_forms():
    got = clamped_cosine_bands(7)
    want = [np.pi, 2 * np.pi / 3, np.pi / 4, 0.0, -np.pi / 24, 0.0, np.pi / 64]
    np.testing.assert_allclose(got, want, atol=1e-15)


def test_a_white_sky_gives_radiance_equal_to_albedo():
    # Uniform radiance 1 over the sphere: L_00 = 2 sqrt(pi), everything else 0.
    coeffs = np.zeros((3, 9, 3))
    coeffs[:, 0, :] = 2 * np.sqrt(np.pi)
    normals = np.array([[0, 0, 1.0], [1, 1, 0], [-0.3, 0.2, -0.9]])
    albedo = np.array([[0.8, 0.5, 0.2]] * 3)
    np.testing.assert_allclose(shade(coeffs, diffuse_transfer(normals, albedo, 3)), albedo, atol=1e-15)


def lambert_irradiance(x, n, V):
    """Irradiance at x (normal n) from a unit-radiance polygon fully above the
    horizon: E = 1/2 sum_e gamma_e (n . u_e), u_e the unit normal of the plane
    through x and edge e, oriented toward the polygon's interior direction."""
    w = (V - x) / np.linalg.norm(V - x, axis=1, keepdims=True)
    e = 0.0
    for i in range(len(w)):
        a, b = w[i], w[(i + 1) % len(w)]
        c = np.cross(a, b)
        e += np.arctan2(np.linalg.norm(c), a @ b) * (n @ c) / np.linalg.norm(c)
    return abs(0.5 * e)


def test_diffuse_shading_converges_to_lamberts_polygon_formula():
    """The SH route (analytic coefficients, clamped-cosine transfer) must
    converge to the exact irradiance as the order grows; clamped-cosine bands
    fall like l^-2.5, so the truncation error at N = 16 is ~1e-3."""
    quad = np.array([[-0.5, -0.5, 1.0], [-0.5, 0.5, 1.0], [0.5, 0.5, 1.0], [0.5, -0.5, 1.0]])  # faces down
    lights = LightSet.from_polygons(quad, [4], [[1.0, 2.0, 3.0]])
    pts = np.array([[0.0, 0.0, 0.0], [0.3, -0.2, 0.1], [1.0, 0.4, -0.5]])
    normals = np.array([[0.0, 0.0, 1.0], [0.2, 0.1, 1.0], [-0.4, 0.0, 1.0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    exact = np.array([lambert_irradiance(x, n, quad) for x, n in zip(pts, normals)])
    errs = []
    for order in (2, 4, 8, 16):
        rad = shade(sh_eval(pts, lights, order, gradients=False), diffuse_transfer(normals, 1.0, order))
        # albedo 1: radiance = E / pi per unit light radiance, times the light's RGB
        errs.append(np.abs(rad * np.pi / np.array([1.0, 2.0, 3.0]) - exact[:, None]).max() / exact.max())
    assert errs[-1] < 3e-3, errs
    assert errs[0] > errs[-1] * 10, errs


@pytest.mark.parametrize("order", [3, 6])
def test_a_one_sided_light_facing_away_lights_nothing(order):
    quad_up = np.array([[-0.5, -0.5, 1.0], [0.5, -0.5, 1.0], [0.5, 0.5, 1.0], [-0.5, 0.5, 1.0]])  # faces +z
    lights = LightSet.from_polygons(quad_up, [4], [[1.0, 1.0, 1.0]])
    c = sh_eval(np.zeros((1, 3)), lights, order, gradients=False)
    assert not c.any()
