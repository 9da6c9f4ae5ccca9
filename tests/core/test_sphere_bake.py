"""Sphere lights (Blender point lights) through the whole core pipeline: plan, grid, stiff
cells, bake, light edits, two-sided receivers and the preview mesh, each against the float64
numpy reference (core/sphere_light.py, itself checked against quadrature) or Lambert's law by
quadrature, never against the native path's own output."""
from __future__ import annotations

import numpy as np
import pytest

from shgrad_addon.core import LightSet, Receivers, Spheres, plan_scene
from shgrad_addon.core.bake import PreviewBake
from shgrad_addon.core.errors import InvalidInputError
from shgrad_addon.core.truncation import sphere_irradiance
from shgrad_addon.core.sphere_light import sphere_sh
from shgrad_addon.core.transfer import diffuse_transfer_vectors


def floor(n=61, half=2.0, z=0.0, normal=(0, 0, 1.0), albedo=0.8):
    g = np.linspace(-half, half, n)
    P = np.array([(x, y, z) for y in g for x in g])
    return Receivers.from_arrays(P, np.tile(normal, (len(P), 1)), albedo)


def exact_radiance(rec, spheres: Spheres, order):
    """Per-vertex radiance at `order` bands from the numpy reference, summed over spheres by kind."""
    out = np.zeros((len(rec), 3))
    for soft in (False, True):
        k = np.flatnonzero(spheres.soft == soft)
        if k.size:
            c = sphere_sh(rec.positions, spheres.centres[k], spheres.radii[k], spheres.radiance[k], order, soft=soft,
                          cones=None if spheres.cones is None else spheres.cones[k])
            out += np.einsum("ki,kic->kc", diffuse_transfer_vectors(rec.normals, order), c)
    return out * rec.albedo


def rel_rms(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))


SPHERES = Spheres.of([[-0.6, 0.3, 0.7], [0.9, -0.5, 0.35]], [0.1, 0.2], [[400.0, 300.0, 200.0], [80.0, 90.0, 100.0]],
                     [True, False])


@pytest.mark.parametrize("soft", [True, False])
def test_a_sphere_light_bakes_to_the_reference_and_to_lamberts_law(soft):
    rec = floor()
    sp = Spheres.of([[0.2, -0.1, 0.5]], [0.15], [[500.0, 400.0, 300.0]], soft)
    lights = LightSet.from_spheres(sp.centres, sp.radii, sp.radiance, sp.soft)
    plan = plan_scene(lights, rec, 0.01)
    got = PreviewBake.build(plan, lights, rec).radiance()
    want = exact_radiance(rec, sp, plan.order)
    assert rel_rms(got, want) < 0.01, (rel_rms(got, want), str(plan))
    # the truncation at the plan's order stays within the tolerance of Lambert's law (quadrature)
    lambert = sphere_irradiance(sp, rec.positions, rec.normals) * rec.albedo
    assert rel_rms(got, lambert) < 0.02
    assert np.all(np.isfinite(got))


def test_polygons_and_spheres_bake_together_and_stiff_cells_name_spheres():
    rec = floor()
    quad = np.array([[-1.5, -1.5, 1.0], [-1.0, -1.5, 1.0], [-1.0, -1.0, 1.0], [-1.5, -1.0, 1.0]])[::-1]
    lights = LightSet.from_polygons(quad, [4], [[5.0, 5.0, 5.0]], spheres=SPHERES)
    plan = plan_scene(lights, rec, 0.01)
    # the sphere 0.35 above the floor makes cells stiff; they name it as light P + 1
    assert np.any(plan.stiff_pairs[:, 1] >= len(lights)), str(plan)
    bake = PreviewBake.build(plan, lights, rec)
    got = bake.radiance()
    poly = LightSet.from_polygons(quad, [4], [[5.0, 5.0, 5.0]])
    from shgrad_addon.core import sh_eval
    want = exact_radiance(rec, SPHERES, plan.order) + np.einsum(
        "ki,kic->kc", diffuse_transfer_vectors(rec.normals, plan.order), sh_eval(rec.positions, poly, plan.order,
                                                                                 gradients=False)) * rec.albedo
    assert rel_rms(got, want) < 0.01


def test_moving_adding_and_deleting_spheres_equals_a_fresh_bake():
    rec = floor(n=41)
    lights = LightSet.from_spheres(SPHERES.centres, SPHERES.radii, SPHERES.radiance, SPHERES.soft)
    plan = plan_scene(lights, rec, 0.01)
    bake = PreviewBake.build(plan, lights, rec)
    out = bake.radiance()
    rng = np.random.default_rng(3)
    sp = SPHERES
    for step in range(12):
        c, r, L, s = sp.centres.copy(), sp.radii.copy(), sp.radiance.copy(), sp.soft.copy()
        what = step % 3
        if what == 0 and len(r):
            j = rng.integers(len(r))
            c[j] += rng.normal(0, 0.2, 3)
            c[j, 2] = max(c[j, 2], 0.3)
        elif what == 1:
            c, r = np.r_[c, [[*rng.uniform(-1.5, 1.5, 2), rng.uniform(0.4, 1.2)]]], np.r_[r, rng.uniform(0.05, 0.3)]
            L, s = np.r_[L, [rng.uniform(50, 300, 3)]], np.r_[s, bool(rng.integers(2))]
        elif len(r) > 1:
            keep = np.arange(len(r)) != rng.integers(len(r))
            c, r, L, s = c[keep], r[keep], L[keep], s[keep]
        sp = Spheres.of(c, r, L, s)
        moved = LightSet.empty().with_spheres(sp)
        assert bake.update(moved) > 0
        bake.radiance(out=out, incremental=True)
    # the same plan for the final lights, its stiff cells derived for them (the plan's own pairs
    # name the lights it was made for)
    fresh = PreviewBake.build(plan, moved, rec)
    fresh.rebuild()
    want = fresh.radiance()
    np.testing.assert_allclose(bake.grid.values, fresh.grid.values, rtol=0, atol=1e-9 * np.abs(want).max())
    assert rel_rms(out, want) < 2 * bake.incremental_tolerance + 1e-9
    np.testing.assert_allclose(bake.radiance(), want, rtol=0, atol=1e-9 * np.abs(want).max())


def test_a_plane_lit_from_below_by_a_sphere_is_shaded_on_its_back():
    from shgrad_addon.core.sides import lit_sides

    rec = floor(n=5, half=1.0)
    tri = np.array([[i * 5 + j, i * 5 + j + 1, (i + 1) * 5 + j + 1] for i in range(4) for j in range(4)]
                   + [[i * 5 + j, (i + 1) * 5 + j + 1, (i + 1) * 5 + j] for i in range(4) for j in range(4)])
    below = LightSet.from_spheres([[0.0, 0.0, -0.5]], [0.1], [[100.0, 100.0, 100.0]])
    s = lit_sides(below, rec, tri)
    assert s.flipped == len(rec) and np.all(s.receivers.normals[:, 2] == -1)


def test_a_four_vertex_floor_under_a_point_light_is_refined_to_the_tolerance():
    from shgrad_addon.core.refine import refine_receivers

    rec = Receivers.from_arrays([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0.0]], np.tile([0, 0, 1.0], (4, 1)), 0.8)
    tri = np.array([[0, 1, 2], [0, 2, 3]])
    lights = LightSet.from_spheres([[0.3, 0.2, 0.6]], [0.05], [[3000.0, 3000.0, 3000.0]])
    r = refine_receivers(lights, rec, tri, 0.01)
    assert r.added > 100
    # linear interpolation over the preview mesh against the exact radiance at random points
    P, T = r.receivers.positions, np.asarray(r.triangles, np.int64)
    rad = exact_radiance(r.receivers, lights.spheres, 7)[:, 0]
    rng = np.random.default_rng(0)
    area = 0.5 * np.linalg.norm(np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]]), axis=1)
    ti = rng.choice(len(T), 4000, p=area / area.sum())
    w = rng.dirichlet([1, 1, 1], 4000)
    pts = (P[T[ti]] * w[:, :, None]).sum(1)
    got = (rad[T[ti]] * w).sum(1)
    want = exact_radiance(Receivers.from_arrays(pts, np.tile([0, 0, 1.0], (4000, 1)), 0.8), lights.spheres, 7)[:, 0]
    assert rel_rms(got, want) < 0.02


@pytest.mark.parametrize("bad, words", [
    (dict(radii=[0.0]), "radius"), (dict(radii=[-1.0]), "radius"), (dict(radii=[np.nan]), "radius"),
    (dict(centres=[[np.nan, 0, 0]]), "centres"), (dict(radiance=[[np.inf, 0, 0]]), "radiance"),
    (dict(radiance=[[1.0, 2.0]]), "radiance"), (dict(soft=[0.5]), "soft")])
def test_bad_spheres_get_one_clear_error(bad, words):
    args = dict(centres=[[0, 0, 1.0]], radii=[0.1], radiance=[[1.0, 1.0, 1.0]], soft=[True])
    args.update(bad)
    with pytest.raises(InvalidInputError, match=words):
        Spheres.of(**args)


@pytest.mark.parametrize("blend", [0.0, 0.15])
def test_a_spot_light_bakes_to_the_reference_with_its_cone_edge_exact(blend):
    """A spot 1 m above the floor tilted 20 degrees, 50 degrees wide: the floor shows its cone
    (hard edge, or Blender's default blend); the plan makes the cells the edge crosses exact,
    and the bake matches the reference (sphere_sh with the cone) per vertex."""
    from shgrad_addon.core.light_shapes import spot_cone

    rot = np.array([[1, 0, 0], [0, np.cos(0.35), -np.sin(0.35)], [0, np.sin(0.35), np.cos(0.35)]])
    cone = spot_cone(rot, np.radians(50.0), blend)
    sp = Spheres.of([[0.1, -0.2, 1.0]], [0.05], [[4000.0, 3000.0, 2000.0]], True, [cone])
    rec = floor(n=81)
    lights = LightSet.empty().with_spheres(sp)
    plan = plan_scene(lights, rec, 0.01)
    assert len(plan.stiff_pairs) > 0, str(plan)
    got = PreviewBake.build(plan, lights, rec).radiance()
    want = exact_radiance(rec, sp, plan.order)
    lit = want[:, 0] > 0.05 * want[:, 0].max()
    assert 0.05 < lit.mean() < 0.6                      # the cone's pool, not the whole floor
    assert rel_rms(got, want) < 0.02, (rel_rms(got, want), str(plan))
