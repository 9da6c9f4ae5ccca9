"""Occluders behind near-field lights (core/shadow.occluders_behind_lights) and the
per-object shadow switch (ShadowInputs.from_receiver_mesh(casts_shadow=...)).

PRT visibility is traced to infinity, so geometry beyond a light (a ceiling above a
ceiling panel) shadows it in the preview although Cycles' shadow rays stop at the
light. The check measures the fraction of receiver-to-light sight lines that, prolonged
past the light, meet an occluder; here it is compared with the same fraction computed
by plane geometry (no tracer), and the switch that removes the culprit from the
occluders is shown to restore the unshadowed (exact, nothing else occludes) lighting.
"""
from __future__ import annotations

import numpy as np
import pytest

from oracle.meshes import sheet
from shgrad_addon.core import InvalidInputError, LightSet, Receivers, plan_scene
from shgrad_addon.core.bake import PreviewBake, ShadowInputs
from shgrad_addon.core.shadow import OcclusionScene, describe_blocked_behind, occluders_behind_lights

CEILING_Z = 2.0
LIGHT_Z = 1.9


def room(ceiling_x1=1.0):
    """Floor [-1, 1]^2 at z = 0 (normal up) and a ceiling at z = 2 (normal down) over
    x in [-1, ceiling_x1]; both are receivers and occluders."""
    fv, ft, fn = sheet(0.0, -1, 1, -1, 1, 16, True)
    cv, ct, cn = sheet(CEILING_Z, -1, ceiling_x1, -1, 1, 16, False)
    rec = Receivers.from_arrays(np.r_[fv, cv], np.r_[fn, cn], 0.8)
    tris = np.r_[ft, ct + len(fv)]
    objects = [("Floor", 0, len(fv)), ("Ceiling", len(fv), len(cv))]
    return rec, tris, objects


def panel(z=LIGHT_Z, half=0.2, facing_down=True, two_sided=False):
    sq = np.array([[-half, -half, z], [-half, half, z], [half, half, z], [half, -half, z]])  # CW from above
    if not facing_down:
        sq = sq[::-1]
    return LightSet.from_polygons(sq, [4], [[5.0, 5.0, 5.0]], two_sided=two_sided)


def check(rec, tris, lights, **kw):
    scene = OcclusionScene.from_triangles(rec.positions, tris)
    return occluders_behind_lights(scene, lights, rec.positions, rec.normals, **kw)


def test_a_ceiling_behind_a_ceiling_panel_is_found_and_named():
    rec, tris, objs = room()
    sh = ShadowInputs.from_receiver_mesh(rec, tris, objs)
    found = check(rec, tris, panel(), objects=sh.objects, triangles=sh.triangles, vertices=sh.vertices)
    assert len(found) == 1 and found[0].light == 0
    # every floor point's line through the panel ends on the ceiling (the room is 2 x 2,
    # the panel 0.1 under it): all but lines leaving past the ceiling's edge
    assert found[0].fraction > 0.95, found
    assert found[0].objects[0] == "Ceiling"
    text = describe_blocked_behind(found, lambda j: "Panel")
    assert "'Panel'" in text and "'Ceiling'" in text and "Ray Visibility > Shadow" in text


def test_the_fraction_matches_plane_geometry_for_a_half_ceiling():
    """Ceiling over x < 0 only: a line from a floor point through a panel point reaches
    z = 2 at a point that is blocked iff its x < 0 (and |y| <= 1). The expected fraction
    over the same kind of sample (random floor receivers facing the panel, random points
    of the panel) comes from 200 000 lines of plane geometry; the check draws ~64 lines, so
    its binomial standard error is <= 0.0625: 4 sigma = 0.25."""
    rec, tris, objs = room(ceiling_x1=0.0)
    found = check(rec, tris, panel(), sight_lines=64, threshold=0.0)
    assert len(found) == 1
    rng = np.random.default_rng(3)
    m = 200_000
    x = np.c_[rng.uniform(-1, 1, (m, 2)), np.zeros(m)]
    v = np.array([[-0.2, -0.2], [-0.2, 0.2], [0.2, 0.2], [0.2, -0.2]])
    y = np.c_[rng.random(m)[:, None] * v[rng.integers(0, 4, m)], np.full(m, LIGHT_Z)]  # centroid-vertex blends
    s = (CEILING_Z - x[:, 2]) / (y[:, 2] - x[:, 2])
    p = x + s[:, None] * (y - x)
    expected = np.mean((p[:, 0] <= 0.0) & (np.abs(p[:, 1]) <= 1.0))
    assert 0.3 < expected < 0.7          # a real test: neither all nor nothing
    assert abs(found[0].fraction - expected) < 0.25, (found[0].fraction, expected)


def test_no_warning_without_geometry_behind_the_light():
    fv, ft, fn = sheet(0.0, -1, 1, -1, 1, 16, True)
    rec = Receivers.from_arrays(fv, fn, 0.8)
    assert check(rec, ft, panel()) == []


def test_sidedness_decides_which_sight_lines_count():
    """A floor and, above a mid-height panel, a 1 x 1 plate facing down. A one-sided panel
    facing up is seen by the plate only: all its lines continue down to the floor. Facing
    down it is seen by the floor only: just the lines that go on to meet the plate count."""
    fv, ft, fn = sheet(0.0, -1, 1, -1, 1, 16, True)
    pv, pt, pn = sheet(2.0, -0.5, 0.5, -0.5, 0.5, 8, False)
    rec = Receivers.from_arrays(np.r_[fv, pv], np.r_[fn, pn], 0.8)
    tris = np.r_[ft, pt + len(fv)]
    up = check(rec, tris, panel(z=1.0, facing_down=False), threshold=0.0)
    down = check(rec, tris, panel(z=1.0, facing_down=True), threshold=0.0)
    assert len(up) == 1 and up[0].fraction > 0.95
    assert len(down) == 1 and 0.02 < down[0].fraction < 0.6


def test_an_object_that_casts_no_shadow_is_no_occluder_and_the_light_comes_back():
    rec, tris, objs = room()
    ls = panel()
    on = ShadowInputs.from_receiver_mesh(rec, tris, objs)
    off = ShadowInputs.from_receiver_mesh(rec, tris, objs, casts_shadow=[True, False])
    assert len(off.triangles) == len(tris) // 2
    assert off.objects["Ceiling"].triangles[0] == off.objects["Ceiling"].triangles[1]   # kept, empty
    plan = plan_scene(ls, rec, 0.02, shadows=True, occluder_triangles=len(off.triangles))
    plain = PreviewBake.build(plan, ls, rec).radiance()
    blocked = PreviewBake.build(plan, ls, rec, shadows=on)
    free = PreviewBake.build(plan, ls, rec, shadows=off)
    floor = slice(0, objs[0][2])
    lum = lambda a: a @ [0.2126, 0.7152, 0.0722]   # noqa: E731
    # the ceiling behind the panel blocks nearly all of it on the floor
    assert lum(blocked.radiance()[floor]).mean() < 0.1 * lum(plain[floor]).mean()
    assert len(blocked.shadow_blocked) == 1
    # with the ceiling out of the occluders nothing occludes the floor: the control-variate
    # estimator returns the exact unshadowed rows
    np.testing.assert_allclose(free.radiance()[floor], plain[floor], rtol=1e-9, atol=1e-12)
    assert free.shadow_blocked == []


def test_casts_shadow_must_match_the_objects():
    rec, tris, objs = room()
    with pytest.raises(InvalidInputError, match="casts_shadow has 1 entries for 2 receiver objects"):
        ShadowInputs.from_receiver_mesh(rec, tris, objs, casts_shadow=[True])
