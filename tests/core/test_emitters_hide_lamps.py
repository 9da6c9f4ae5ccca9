"""Emitting faces hide the lamps behind them (LightSet.occludes, the shadowed transfer's
through-emitter rows, core/bake.py "emitters in front of lamps").

In Cycles an emissive mesh face is geometry: it stops every other light's shadow rays,
and a Light object stops none. The oracle here is a plane-geometry quadrature of that
visibility (tests/core/test_visibility_ends_at_lights.py's), turned into the shading
the preview computes with exact lighting coefficients (sh_eval):

    radiance(x) = albedo * sum_i [ T_i(x) L_all,i(x) - C_i(x) L_lamps,i(x) ]

T: rays unoccluded up to the first light surface; C: the part of T whose rays end on the
emitter's front. A one-sided emitter met from behind occludes (it is geometry)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from oracle.meshes import sheet
from shgrad_addon.core import LightSet, Receivers, plan_scene
from shgrad_addon.core.bake import PreviewBake, ShadowInputs
from shgrad_addon.core.lights import Spheres
from shgrad_addon.core.light_surfaces import LightSurfaces
from shgrad_addon.core.sh import sh_eval
from shgrad_addon.core.shadow import LightEnds, OcclusionScene, shadowed_transfer_vectors

from oracle.plane_visibility import (FLOOR_POINTS, ORDER, RAYS, TOL, UP, ceiling_blocks, ceiling_mesh, hits_square,
                                     panel, quadrature_transfer)

EMITTER_Z = 1.0


def emitter(z=EMITTER_Z, half=0.3, facing_down=True, x=0.0, strength=1.5):
    p = panel(z, half=half, facing_down=facing_down, x=x)
    return LightSet.from_polygons(p.vertices, p.counts, [[strength] * 3], occludes=True)


def traced(scene, lights, points=FLOOR_POINTS, normals=UP, rays=RAYS):
    through = np.empty((len(points), ORDER * ORDER))
    T = shadowed_transfer_vectors(scene, points, normals, ORDER, rays,
                                  ends=LightEnds.of(LightSurfaces.of(lights)), through=through)
    return T, through


def test_rays_ending_on_an_emitter_front_are_told_apart_and_its_back_occludes():
    """Facing the floor, the emitter ends the floor's rays like any light, and those rays are
    its through rows; facing away, it is geometry seen from behind: those rays are occluded
    (a lamp there would let them through: the rows would be the ceiling's alone). The
    ceiling covers x < -0.5 only, so the emitter is seen against open sky too."""
    cv, ct = ceiling_mesh(x1=-0.5)
    blocks = lambda x, w: ceiling_blocks(x, w, x1=-0.5)   # noqa: E731
    scene = OcclusionScene.from_triangles(cv, ct)
    T, C = traced(scene, emitter())
    for x, t, c in zip(FLOOR_POINTS, T, C):
        np.testing.assert_allclose(t, quadrature_transfer(
            x, lambda x, w: hits_square(x, w, EMITTER_Z, 0.3) | ~blocks(x, w)), atol=TOL)
        np.testing.assert_allclose(c, quadrature_transfer(x, lambda x, w: hits_square(x, w, EMITTER_Z, 0.3)),
                                   atol=TOL)
    T, C = traced(scene, emitter(facing_down=False))
    assert np.array_equal(C, np.zeros_like(C))
    for x, t in zip(FLOOR_POINTS, T):
        np.testing.assert_allclose(t, quadrature_transfer(
            x, lambda x, w: ~hits_square(x, w, EMITTER_Z, 0.3) & ~blocks(x, w)), atol=TOL)
    # the same panel as a Light object's shape: its back ends nothing, occludes nothing
    lamp = panel(EMITTER_Z, facing_down=False)
    T_lamp, C_lamp = traced(scene, lamp)
    assert np.array_equal(C_lamp, np.zeros_like(C_lamp))
    assert np.array_equal(T_lamp, shadowed_transfer_vectors(scene, FLOOR_POINTS, UP, ORDER, RAYS))
    assert np.abs(T_lamp - T).max() > 20 * TOL    # (the two are told apart)


def _floor():
    v, t, n = sheet(0.0, -1.0, 1.0, -1.0, 1.0, 10, True)
    rec = Receivers.from_arrays(v, n, 0.8)
    return rec, t.astype(np.int64), [("Floor", 0, len(v))]


def _key_over_emitter(dx=0.15):
    """A 100 W-like square lamp 1.5 over the floor, a dim emitter facing down under it."""
    key = panel(1.5, half=0.25, x=dx)
    key = LightSet.from_polygons(key.vertices, key.counts, [[30.0] * 3])
    return LightSet.concatenate(key, emitter(EMITTER_Z, half=0.2))


def _bake(lights, rec, tris, objs, order=5, rays=None):
    plan = plan_scene(lights, rec, 0.01, shadows=True, occluder_triangles=len(tris), order=order)
    if rays is not None:
        plan = dataclasses.replace(plan, shadow_rays=rays)
    return PreviewBake.build(plan, lights, rec, shadows=ShadowInputs.from_receiver_mesh(rec, tris, objs))


def _oracle(lights, rec, order, points_idx, n=240):
    """The shading above at the floor receivers `points_idx`, from quadrature rows."""
    x_all = rec.positions[points_idx]
    L_all = sh_eval(x_all, lights, order, gradients=False)
    L_lamp = sh_eval(x_all, lights.lamps(), order, gradients=False)
    out = []
    for x, La, Ll in zip(x_all, L_all, L_lamp):
        on_emitter = lambda x, w: hits_square(x, w, EMITTER_Z, 0.2)   # noqa: E731
        # nothing occludes the floor but the floor: every upward ray is visible
        T = quadrature_transfer(x, lambda x, w: np.ones(len(w), bool), order, n)
        C = quadrature_transfer(x, on_emitter, order, n)
        out.append(0.8 * (T @ La - C @ Ll))
    return np.array(out)


def test_a_bake_hides_the_lamp_behind_an_emitter_as_cycles_does():
    """Against the quadrature, with 4096 rays a receiver: the grid's interpolation (measured
    0.0023 unshadowed here) plus the through rows' Monte Carlo error, which the lamp (20 x
    the emitter's radiance) amplifies: measured 0.018, 0.0081, 0.0043 at 256, 1024, 4096 rays."""
    rec, tris, objs = _floor()
    lights = _key_over_emitter()
    bake = _bake(lights, rec, tris, objs, rays=4096)
    assert bake.hidden_by_emitters > 0
    got = bake.radiance()
    idx = np.flatnonzero((np.abs(rec.positions[:, 0]) < 0.7) & (np.abs(rec.positions[:, 1]) < 0.7))[::3]
    want = _oracle(lights, rec, bake.plan.order, idx)
    err = np.sqrt(np.mean((got[idx] - want) ** 2)) / np.sqrt(np.mean(want ** 2))
    print(f"hidden lamp light: rel. RMSE {err:.4f} against the quadrature")
    assert err < 0.008, err
    # the emitter's shadow is really there: the emitter as a Light object's shape hides nothing
    as_lamp = LightSet.from_polygons(lights.vertices, lights.counts, lights.radiance)
    plain_bake = _bake(as_lamp, rec, tris, objs, rays=4096)
    plain = plain_bake.radiance()
    assert plain_bake.hidden_by_emitters == 0
    gap = np.sqrt(np.mean((plain[idx] - want) ** 2)) / np.sqrt(np.mean(want ** 2))
    print(f"... and {gap:.4f} with the emitter hiding nothing")
    assert gap > 5 * err, (gap, err)


@pytest.mark.parametrize("edit", ["move the lamp", "remove the lamp", "add a world", "add a bulb",
                                  "move the emitter", "recolour the lamp"])
def test_after_an_edit_the_hidden_light_equals_one_derived_anew(edit):
    """update() follows the lamps' change by linearity (and derives it anew when the
    emitter's rows change): the radiance equals, to rounding, the same bake rebuilt from
    scratch for the edited lights (rebuild: grid, stiff corrections and hidden light anew;
    that the settled visibility equals a fresh trace is
    test_visibility_ends_at_lights.py's random-edit test)."""
    rec, tris, objs = _floor()
    lights = _key_over_emitter()
    bake = _bake(lights, rec, tris, objs)
    before = bake.radiance()
    key, em = lights.subset([0]), lights.subset([1])
    if edit == "move the lamp":
        new = LightSet.concatenate(_key_over_emitter(dx=-0.2).subset([0]), em)
    elif edit == "remove the lamp":
        new = em
    elif edit == "add a world":
        env = np.zeros((4, 3))
        env[0] = 2.0 * math.sqrt(4 * math.pi)   # a constant radiance of 2
        new = lights.with_environment(env)
    elif edit == "add a bulb":
        new = lights.with_spheres(Spheres.of([[0.1, 0.0, 1.3]], [0.05], [[40.0] * 3]))
    elif edit == "move the emitter":
        new = LightSet.concatenate(key, emitter(EMITTER_Z + 0.1, half=0.2, x=0.1))
    else:
        new = LightSet.concatenate(key.scaled(0.5), em)
    bake.update(new)
    got = bake.radiance().copy()
    assert np.abs(got - before).max() > 1e-3 * np.abs(before).max()   # (the edit changed something)
    bake.rebuild()
    want = bake.radiance()
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-10 * np.abs(want).max())


def test_a_two_sided_emitter_ends_the_rays_a_two_sided_lamp_ends():
    """Its two windings meet a ray at the same distance, to an ulp: the front must win, so
    the rows are a two-sided lamp's bit for bit (none turned occluded by the other winding),
    seen from either side."""
    cv, ct = ceiling_mesh(x1=-0.5)
    scene = OcclusionScene.from_triangles(cv, ct)
    p = panel(EMITTER_Z, half=0.3, two_sided=True)
    lamp = LightSet.from_polygons(p.vertices, p.counts, p.radiance, two_sided=True)
    em = LightSet.from_polygons(p.vertices, p.counts, p.radiance, two_sided=True, occludes=True)
    for z, nz in ((0.0, 1.0), (2.0 * EMITTER_Z, -1.0)):   # from below and from above
        pts = FLOOR_POINTS + [0.0, 0.0, z]
        nrm = np.tile([0.0, 0.0, nz], (len(pts), 1))
        T_lamp, _ = traced(scene, lamp, pts, nrm, rays=4096)
        T_em, C_em = traced(scene, em, pts, nrm, rays=4096)
        assert np.array_equal(T_lamp, T_em)
        assert np.all(C_em[:, 0] > 0)
