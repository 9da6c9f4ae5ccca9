"""plan_scene decisions on constructed scenes, and PreviewBake meeting the
tolerance against exact per-vertex evaluation, also next to lights and on
light planes, and following edits like a fresh bake."""
from __future__ import annotations

import numpy as np
import pytest

from shgrad_addon.core import LightSet, PlanRefused, Receivers, SHGrid, plan_scene, sh_eval
from shgrad_addon.core.bake import PreviewBake
from shgrad_addon.core.transfer import diffuse_transfer, diffuse_transfer_vectors, shade


def floor(n=40, size=1.5, bump=0.0):
    g = np.linspace(-size, size, n)
    xx, yy = np.meshgrid(g, g)
    pos = np.c_[xx.ravel(), yy.ravel(), bump * np.sin(2 * xx.ravel())]
    return Receivers.from_arrays(pos, np.tile([0, 0, 1.0], (len(pos), 1)), 0.8)


def tri(centre, size=0.3, facing_down=True):
    c = np.asarray(centre, float)
    t = np.array([[0, 0, 0], [size, 0, 0], [0, size, 0]]) + c  # counter-clockwise from above: faces up
    return t[[0, 2, 1]] if facing_down else t


def hanging_lights(rng, P):
    """P two-sided coloured triangles hanging 0.3-0.9 above the floor."""
    tris = rng.uniform([-1.2, -1.2, 0.3], [1.2, 1.2, 0.9], (P, 1, 3)) + rng.uniform(-0.25, 0.25, (P, 3, 3))
    return tris, LightSet.from_triangles(tris, rng.uniform(0.5, 2, (P, 3)), two_sided=True)


def rms_and_max(got, want):
    """Relative RMS and max error, computed here independently of the product."""
    return (np.sqrt(np.mean((got - want) ** 2)) / np.sqrt(np.mean(want ** 2)),
            np.abs(got - want).max() / np.abs(want).max())


def exact_radiance(lights, rec, order):
    return shade(sh_eval(rec.positions, lights, order, gradients=False), diffuse_transfer(rec.normals, rec.albedo, order))


def test_lights_that_cannot_matter_are_dropped_with_their_reason():
    rec = floor(10)
    tris = np.array([tri([0, 0, 2]), tri([0.5, 0, 2]), tri([-0.5, 0, 2], facing_down=False), tri([0, 0.5, 2])])
    lights = LightSet.from_triangles(tris, [[1, 1, 1], [0, 0, 0], [1, 1, 1], [1, 1, 1]], two_sided=False)
    plan = plan_scene(lights, rec, 0.02, hidden=[False, False, False, True])
    assert plan.kept.tolist() == [0]
    assert plan.dropped["zero radiance"].tolist() == [1]
    assert plan.dropped["facing away from every receiver"].tolist() == [2]
    assert plan.dropped["hidden"].tolist() == [3]
    text = str(plan)
    assert "1 evaluated" in text and "dropped (zero radiance)" in text and "dropped (hidden)" in text


def test_a_two_sided_light_facing_away_is_kept():
    lights = LightSet.from_triangles([tri([0, 0, 2], facing_down=False)], [[1, 1, 1]], two_sided=True)
    assert plan_scene(lights, floor(10), 0.02).kept.tolist() == [0]


def test_the_order_follows_the_tolerance_or_the_caller():
    rec = floor(20)
    lights = LightSet.from_triangles([tri([0, 0, 1.0], 0.5), tri([0.7, 0.2, 1.3], 0.5)], [[2, 1, 1], [1, 1, 2]])
    loose, tight = plan_scene(lights, rec, 0.1), plan_scene(lights, rec, 0.004)
    assert loose.order % 2 == 1 and tight.order % 2 == 1  # even bands >= 3 are zero for diffuse shading
    assert loose.order <= tight.order
    assert tight.truncation_error <= 0.5 * 0.004 or tight.order == 15
    assert plan_scene(lights, rec, 0.1, order=7).order == 7


def test_occupied_cells_and_nodes_match_the_grid_that_is_built():
    rec = floor(30, bump=0.3)
    lights = LightSet.from_triangles([tri([0, 0, 2.0], 0.6)], [[1, 1, 1]])
    plan = plan_scene(lights, rec, 0.01)
    grid = SHGrid.build(lights, plan.lo, plan.hi, plan.shape, plan.order, receivers=rec.positions)
    assert grid.nodes.shape[0] == plan.nodes
    assert plan.light_node_pairs == plan.nodes * len(plan.kept)


def test_a_plan_over_its_memory_budget_is_refused_before_any_work():
    rec = floor(30)
    lights = LightSet.from_triangles([tri([0, 0, 2.0])], [[1, 1, 1]])
    with pytest.raises(PlanRefused, match="over the budget of"):
        plan_scene(lights, rec, 0.01, max_memory=1000)


def test_far_horizontal_lights_make_no_stiff_cells():
    rec = floor(20)
    tris = np.array([tri([x, y, 3.0], 0.4) for x in (-1, 0, 1) for y in (-1, 0, 1)])
    assert len(plan_scene(LightSet.from_triangles(tris, np.ones((9, 3))), rec, 0.01).stiff_pairs) == 0


def test_a_light_plane_cutting_the_receivers_makes_its_cells_stiff():
    rec = floor(30, bump=0.4)
    # a vertical panel standing beside the bumpy floor: its plane x = 1.9 is outside;
    # tilted so that its plane slices through the receivers
    panel = np.array([[1.2, -0.3, 0.05], [1.2, 0.3, 0.05], [0.9, 0.3, 0.6], [0.9, -0.3, 0.6]])
    lights = LightSet.from_polygons(panel, [4], [[3, 3, 3]], two_sided=True)
    plan = plan_scene(lights, rec, 0.01, order=3)
    assert len(plan.stiff_pairs) > 0
    stiff_cells = np.unique(plan.stiff_pairs[:, 0])
    assert plan.stiff_receivers < len(rec)  # only the cells that need it
    assert stiff_cells.size < plan.occupied_cells


@pytest.mark.parametrize("tolerance", [0.02, 0.005])
def test_a_near_light_scene_meets_its_tolerance_everywhere(tolerance):
    """Lights among the receivers, some cutting them with their planes: the
    bake's RMS and max error against exact per-vertex evaluation (same
    order) stay within the tolerance, including at vertices next to lights."""
    rng = np.random.default_rng(1)
    rec = floor(50, bump=0.2)
    centres = rng.uniform([-1.4, -1.4, 0.15], [1.4, 1.4, 0.9], (25, 1, 3))
    lights = LightSet.from_triangles(centres + rng.uniform(-0.25, 0.25, (25, 3, 3)), rng.uniform(0.5, 2, (25, 3)),
                                     two_sided=True)
    plan = plan_scene(lights, rec, tolerance, order=3)
    bake = PreviewBake.build(plan, lights, rec)
    got, want = bake.radiance(), exact_radiance(lights, rec, 3)
    rms, worst = rms_and_max(got, want)
    assert rms <= tolerance and worst <= tolerance, (rms, worst)
    plain = bake.grid.radiance(rec.positions, diffuse_transfer_vectors(rec.normals, 3), rec.albedo, bake.method)
    assert np.abs(plain - want).max() / np.abs(want).max() > worst  # the stiff handling is what did it


def test_radiance_into_a_reused_buffer_overwrites_it_completely():
    """A viewport hands the same (M, 3) buffer to every light edit: whatever it
    held (here NaN) must not leak into the result, stiff vertices included."""
    rng = np.random.default_rng(3)
    rec = floor(30, bump=0.2)
    _, lights = hanging_lights(rng, 12)
    bake = PreviewBake.build(plan_scene(lights, rec, 0.01, order=3), lights, rec)
    assert len(bake.plan.stiff_pairs) > 0
    buf = np.full((len(rec), 3), np.nan)
    got = bake.radiance(out=buf)
    assert got is buf
    np.testing.assert_array_equal(got, bake.radiance())
    with pytest.raises(TypeError, match="out must be"):
        bake.radiance(out=np.zeros((len(rec), 3), np.float32))


def test_bake_updates_follow_edits_like_a_fresh_bake():
    rng = np.random.default_rng(3)
    rec = floor(30, bump=0.2)
    tris, lights = hanging_lights(rng, 12)
    plan = plan_scene(lights, rec, 0.01, order=3)
    bake = PreviewBake.build(plan, lights, rec)
    for step in range(6):
        tris = tris.copy()
        tris[step] += rng.normal(size=3) * [0.2, 0.2, 0.05]  # move one light
        moved = LightSet.from_triangles(tris, lights.radiance, two_sided=True)
        assert bake.update(moved) == 2
        lights = moved
    updated = bake.radiance()
    bake.rebuild()  # everything from scratch for the current lights, same plan geometry and field reference
    np.testing.assert_allclose(updated, bake.radiance(), rtol=0, atol=1e-9 * np.abs(updated).max())
    # and the result is as accurate as a first bake
    want = exact_radiance(lights, rec, 3)
    assert np.abs(updated - want).max() / np.abs(want).max() <= 0.01


def test_the_plan_verifies_its_grid_on_sample_receivers_unless_told_not_to():
    rng = np.random.default_rng(5)
    rec = floor(40, bump=0.2)
    _, lights = hanging_lights(rng, 10)
    verified = plan_scene(lights, rec, 0.01, order=3)
    assert any("trial bake on" in n for n in verified.notes)
    unverified = plan_scene(lights, rec, 0.01, order=3, verify_samples=0)
    assert not any("trial bake" in n for n in unverified.notes)
    assert unverified.stiff_tolerance == 0.01  # the modelled threshold, no slack
    # both plans keep their promise against exact evaluation
    want = exact_radiance(lights, rec, 3)
    for plan in (verified, unverified):
        got = PreviewBake.build(plan, lights, rec).radiance()
        assert rms_and_max(got, want)[0] <= 0.01


def test_polygon_geometry_of_the_plan_matches_a_per_polygon_computation():
    """lights.polygon_geometry is vectorised over polygons of mixed sizes: each
    centroid, bounding radius, Newell normal and area equals the direct
    computation on that polygon alone."""
    from shgrad_addon.core.lights import polygon_geometry

    rng = np.random.default_rng(8)
    polys = []
    for _ in range(60):
        n = int(rng.integers(3, 10))
        a = np.sort(rng.uniform(0, 2 * np.pi, n))
        flat = np.c_[np.cos(a), np.sin(a), np.zeros(n)] * rng.uniform(0.2, 3)
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        polys.append(flat @ q.T + rng.normal(size=3) * 5)
    lights = LightSet.from_polygons(np.concatenate(polys), [len(p) for p in polys], rng.uniform(0, 1, (60, 3)))
    _, centroid, radius, normal, area = polygon_geometry(lights)
    for i, v in enumerate(polys):
        c = v.mean(0)
        w = v - v[0]
        nv = 0.5 * np.cross(w[1:-1], w[2:]).sum(0)
        np.testing.assert_allclose(centroid[i], c, rtol=0, atol=1e-12)
        assert abs(radius[i] - np.linalg.norm(v - c, axis=1).max()) < 1e-12
        assert abs(area[i] - np.linalg.norm(nv)) < 1e-12
        np.testing.assert_allclose(normal[i], nv / np.linalg.norm(nv), rtol=0, atol=1e-12)


def test_an_edit_that_only_reorders_polygons_still_equals_a_fresh_bake():
    """Same sizes in another order: the in-place diff re-evaluates the moved
    slots (old out, new in), which must leave exactly the same lighting."""
    rng = np.random.default_rng(4)
    rec = floor(20, bump=0.1)
    tris, lights = hanging_lights(rng, 8)
    bake = PreviewBake.build(plan_scene(lights, rec, 0.01, order=3), lights, rec)
    before = bake.radiance()
    perm = rng.permutation(len(tris))
    shuffled = LightSet.from_triangles(tris[perm], lights.radiance[perm], two_sided=True)
    bake.update(shuffled)
    np.testing.assert_allclose(bake.radiance(), before, rtol=0, atol=1e-12 * np.abs(before).max())


def test_receivers_on_an_emitter_plan_without_warnings_and_shade_finite():
    """An emissive strip that is also a receiver (a Principled material with emission) puts
    its own vertices on the light: the plan's Lambert estimate must not divide 0/0 there
    (that gave NaN, N = 15 and an estimated error of 0.98), and the bake stays finite."""
    import warnings

    strip = np.array([[0, 0, 1], [1, 0, 1], [1, 0.1, 1], [0, 0.1, 1.0]])
    lights = LightSet.from_polygons(strip, [4], [[5, 5, 5]], two_sided=True)
    g = np.linspace(-2, 2, 20)
    xx, yy = np.meshgrid(g, g)
    # the strip's own sample points: its corners and points inside it (as refinement adds them)
    u, v = np.meshgrid(np.linspace(0, 1, 6), np.linspace(0, 0.1, 3))
    # (in its plane to rounding: a rotated mesh's float32 vertices leave them ~1e-8 off it)
    on = np.c_[u.ravel(), v.ravel(), 1 + 1e-9 * (-1.0) ** np.arange(u.size)]
    pos = np.concatenate([np.c_[xx.ravel(), yy.ravel(), np.zeros(400)], on])
    nrm = np.concatenate([np.tile([0, 0, 1.0], (400, 1)), np.tile([0, 0, -1.0], (len(on), 1))])
    rec = Receivers.from_arrays(pos, nrm, 0.8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plan = plan_scene(lights, rec, 0.01)
        radiance = PreviewBake.build(plan, lights, rec).radiance()
    assert plan.order <= 9 and plan.truncation_error < 0.01, (plan.order, plan.truncation_error)
    # a surface does not light itself: its points see their own light edge-on (the kernel alone,
    # evaluating on the polygon, gives them the half-space above it: 0.8 x 5 here)
    assert np.all(np.isfinite(radiance)) and np.abs(radiance[400:]).max() < 1e-9 * radiance.max()


def test_a_dim_emitter_that_reflects_does_not_light_itself_beside_a_bright_light():
    """A small, dim emissive strip whose own vertices are receivers, beside a bright panel: the
    near criterion (h / gap capped at 10 where a cell meets the light) makes its cells exact
    even at 1e-4 of the panel's radiance, so its vertices get only the panel's light, as
    Cycles gives them, not 0.8 x their own radiance (interpolated, the half-space in front of
    the strip would reach them)."""
    z = 0.473    # off the grid's node planes (a node in the strip's plane would see it edge-on)
    strip = np.array([[0, 0, z], [0.06, 0, z], [0.06, 0.02, z], [0, 0.02, z]])[::-1]   # faces down
    panel = np.array([[-1, -1, 2.0], [1, -1, 2.0], [1, 1, 2.0], [-1, 1, 2.0]])[::-1]
    lights = LightSet.from_polygons(np.concatenate([strip, panel]), [4, 4], [[2e-3, 2e-3, 2e-3], [20, 20, 20]])
    g = np.linspace(-2, 2, 30)
    xx, yy = np.meshgrid(g, g)
    u, v = np.meshgrid(np.linspace(0, 0.06, 7), np.linspace(0, 0.02, 3))
    on = np.c_[u.ravel(), v.ravel(), np.full(u.size, z)]
    # (one receiver up at z = 1 so that the grid's box reaches past the strip)
    pos = np.concatenate([np.c_[xx.ravel(), yy.ravel(), np.zeros(900)], on, [[1.9, 1.9, 1.0]]])
    nrm = np.concatenate([np.tile([0, 0, 1.0], (900, 1)), np.tile([0, 0, -1.0], (len(on) + 1, 1))])
    rec = Receivers.from_arrays(pos, nrm, 0.8)
    plan = plan_scene(lights, rec, 0.01)
    rad = PreviewBake.build(plan, lights, rec).radiance()
    # what they get is the panel's light alone at the plan's order (behind their normals: only
    # the SH truncation's ringing, ~-0.02); their own light would add up to 0.8 x 2e-3 (the 6 x 2 cm
    # strip is too small for the kink criterion)
    panel_only = np.einsum("ki,kic->kc", diffuse_transfer_vectors(nrm[900:900 + len(on)], plan.order),
                           sh_eval(on, lights.subset([1]), plan.order, gradients=False)) * 0.8
    np.testing.assert_allclose(rad[900:900 + len(on)], panel_only, rtol=0, atol=1e-4 * np.abs(rad).max())


def test_an_order_above_nine_is_explained_light_by_light():
    """A light standing through the floor (seen across the floor's horizon) needs many bands;
    the plan says which light, and why, instead of only the number."""
    g = np.linspace(-1.5, 1.5, 31)
    xx, yy = np.meshgrid(g, g)
    rec = Receivers.from_arrays(np.c_[xx.ravel(), yy.ravel(), np.zeros(xx.size)],
                                np.tile([0, 0, 1.0], (xx.size, 1)), 0.8)
    far = tri([0.8, 0.8, 2.5], size=0.3)
    through = np.array([[0.1, -0.4, -0.3], [0.1, 0.4, -0.3], [0.1, 0.4, 0.6], [0.1, -0.4, 0.6]])
    lights = LightSet.from_polygons(np.concatenate([far, through]), [3, 4], [[1, 1, 1], [4, 4, 4]],
                                    two_sided=[False, True])
    plan = plan_scene(lights, rec, 0.01, verify_samples=0)
    assert plan.order > 9, plan.order
    note = next(n for n in plan.notes if n.startswith(f"order {plan.order} > 9"))
    assert "light 1 (" in note and "light 0 (" not in note and "horizon" in note
