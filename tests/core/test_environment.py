"""Environments (a world of any node tree as SH: core/environment.py, LightSet.environment)
against independent references: the projection of maps made from known functions, and the
bake's radiance against the transfer applied to the coefficients by numpy."""
from __future__ import annotations

import numpy as np
import pytest

from shgrad_addon.core import LightSet, Receivers, plan_scene, sh_eval
from shgrad_addon.core.bake import PreviewBake
from shgrad_addon.core.basis import sh_basis
from shgrad_addon.core.environment import map_directions, project_equirect
from shgrad_addon.core.errors import InvalidInputError
from shgrad_addon.core.transfer import diffuse_transfer_vectors


def sky(d):
    """A smooth made-up sky: brighter up, a warm glow toward +X, RGB."""
    up = np.clip(d[..., 2], -1, 1)
    glow = np.exp(3 * (d[..., 0] - 1))
    return np.stack([0.5 + 0.4 * up + 2.0 * glow, 0.6 + 0.4 * up + 1.0 * glow, 0.8 + 0.5 * up + 0.2 * glow], -1)


def test_the_projection_integrates_each_cell_and_recovers_band_limited_maps():
    # a band-limited map: a few SH terms, sampled at cell centres, projects back to themselves
    want = np.zeros((16, 3))
    want[0], want[2], want[3], want[7] = (1.0, 0.8, 0.6), (0.3, 0.2, 0.1), (-0.2, 0.1, 0.05), (0.1, -0.1, 0.2)
    d, omega = map_directions(128, 256)
    img = np.einsum("pi,ic->pc", sh_basis(4, d.reshape(-1, 3)), want).reshape(128, 256, 3)
    np.testing.assert_allclose(omega.sum(), 4 * np.pi, rtol=1e-12)
    got = project_equirect(img, 4, sub=1)
    np.testing.assert_allclose(got, want, atol=2e-3)
    # the layout: the top row looks up +Z, the middle column along +Y, three quarters across along +X
    d, _ = map_directions(8, 16)
    assert d[0, 8, 2] > 0.9 and d[4, 8, 1] > 0.9 and d[4, 12, 0] > 0.9
    with pytest.raises(InvalidInputError):
        project_equirect(np.full((4, 8, 3), np.nan))


def floor(n=21, half=1.5):
    g = np.linspace(-half, half, n)
    P = np.array([(x, y, 0.0) for y in g for x in g])
    return Receivers.from_arrays(P, np.tile([0, 0, 1.0], (len(P), 1)), 0.7)


def env_of(scale=1.0):
    d, _ = map_directions(64, 128)
    return project_equirect(scale * sky(d), 16)


def test_an_environment_bakes_to_its_transfer_everywhere_with_a_sphere_light():
    rec = floor()
    env = env_of()
    lights = LightSet.from_spheres([[0.2, 0.1, 0.6]], [0.1], [[300.0, 300.0, 300.0]]).with_environment(env)
    plan = plan_scene(lights, rec, 0.01)
    got = PreviewBake.build(plan, lights, rec).radiance()
    N = plan.order
    T = diffuse_transfer_vectors(rec.normals, N)
    sphere = sh_eval(rec.positions, LightSet.from_spheres([[0.2, 0.1, 0.6]], [0.1], [[300.0] * 3]), N, gradients=False)
    want = (np.einsum("ki,kic->kc", T, sphere) + T @ env[:N * N]) * 0.7
    np.testing.assert_allclose(got, want, rtol=0.01, atol=0.005 * np.abs(want).max())
    # far from the light, the environment alone: the same at every point, to rounding
    alone = LightSet.empty().with_environment(env)
    flat = PreviewBake.build(plan_scene(alone, rec, 0.01), alone, rec).radiance()
    np.testing.assert_allclose(flat, np.broadcast_to(flat[0], flat.shape), rtol=1e-12)
    n_alone = plan_scene(alone, rec, 0.01).order
    np.testing.assert_allclose(flat[0], (diffuse_transfer_vectors(rec.normals[:1], n_alone)
                                         @ env[:n_alone ** 2] * 0.7)[0], rtol=1e-12)
    assert int(np.sqrt(len(env))) == 16


def test_a_world_change_follows_like_a_fresh_bake():
    rec = floor(n=15)
    a = LightSet.from_spheres([[0.0, 0.0, 0.8]], [0.1], [[200.0] * 3]).with_environment(env_of(1.0))
    plan = plan_scene(a, rec, 0.01)
    bake = PreviewBake.build(plan, a, rec)
    out = bake.radiance()
    b = a.with_environment(env_of(0.3))
    assert bake.update(b) == 1
    bake.radiance(out=out, incremental=True)
    fresh = PreviewBake.build(plan, b, rec).radiance()
    np.testing.assert_allclose(out, fresh, rtol=0, atol=1e-9 * np.abs(fresh).max())
    assert bake.update(b.with_environment(None)) == 1
    np.testing.assert_allclose(bake.radiance(), PreviewBake.build(plan, b.with_environment(None), rec).radiance(),
                               rtol=0, atol=1e-9 * np.abs(fresh).max())


def test_a_world_alone_does_not_double_a_surface():
    """A world lights both sides but decides no side (core/sides.py _local): neither an
    environment nor a true sphere round everything doubles an open floor."""
    from shgrad_addon.core import Spheres
    from shgrad_addon.core.sides import lit_sides

    rec = floor(n=3, half=1.0)
    tri = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [3, 4, 7], [3, 7, 6], [4, 5, 8], [4, 8, 7]])
    s = lit_sides(LightSet.empty().with_environment(env_of()), rec, tri)
    assert s.doubled == 0 and s.flipped == 0
    world = LightSet.empty().with_spheres(Spheres.of([[0, 0, 0]], [1e11], [[0.3] * 3], False))
    s = lit_sides(world, rec, tri)
    assert s.doubled == 0 and s.flipped == 0
    with pytest.raises(InvalidInputError, match="environment"):
        LightSet.empty().with_environment(np.zeros((5, 3)))
