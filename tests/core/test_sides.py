"""Two-sided receivers (core/sides.py, render/faces.py): a surface is shaded from the side the
lights reach, whatever way its normals point, as Cycles does; closed objects lit from outside
stay one-sided; every face stays drawable from both sides under back-face culling."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from shgrad_addon.core import LightSet, Receivers, plan_scene
from shgrad_addon.core.bake import PreviewBake
from shgrad_addon.core.refine import refined_scene
from shgrad_addon.core.sides import lit_sides
from shgrad_addon.render.faces import culled_first

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from oracle.lambert import polygon_irradiance  # noqa: E402
from test_refine import Scene, box_room, plane_mesh, quad  # noqa: E402


def ccw_around_normals(rec, tri):
    P, N, T = rec.positions, rec.normals, np.asarray(tri, np.int64)
    fn = np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]])
    return bool(np.all((fn[:, None, :] * N[T]).sum(2) > 0))


def test_a_box_with_outward_normals_is_lit_inside_like_one_with_inward_normals():
    lights, rec, tri, objs = box_room(light_below_ceiling=0.05, cuts=6)
    outward = Receivers.from_arrays(rec.positions, -rec.normals, 0.8)
    s = lit_sides(lights, outward, tri[:, ::-1], objs)
    assert s.doubled == 0 and s.flipped == 5 * 49     # the ceiling, behind the light, keeps its normals
    assert ccw_around_normals(s.receivers, s.triangles)
    ceiling = next(o for o in s.objects if o[0] == "quad1")
    walls = np.ones(len(s.receivers), bool)
    walls[ceiling[1]:ceiling[1] + ceiling[2]] = False
    np.testing.assert_array_equal(s.receivers.normals[walls], rec.normals[walls])
    # shaded through the whole bake, the walls and floor get Lambert's inward irradiance
    plan = plan_scene(lights, s.receivers, 0.01)
    got = PreviewBake.build(plan, lights, s.receivers).radiance()[:, 0]
    P, N = s.receivers.positions[walls], s.receivers.normals[walls]
    want = 0.8 / np.pi * 10 * polygon_irradiance(P, N, lights.polygon(0))
    np.testing.assert_allclose(got[walls], want, rtol=0.02, atol=0.02 * want.max())
    assert np.count_nonzero(want > 0.1 * want.max()) > 100


def sphere(n=24, r=0.5, centre=(0, 0, 0.6)):
    """A closed UV sphere: welded poles and seam, CCW outward."""
    th = np.linspace(0, np.pi, n + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    ring = np.stack([np.sin(th)[:, None] * np.cos(ph), np.sin(th)[:, None] * np.sin(ph),
                     np.cos(th)[:, None] * np.ones_like(ph)], -1).reshape(-1, 3)
    v = np.concatenate([[[0, 0, 1]], ring, [[0, 0, -1]]])
    R, K = len(th), len(ph)
    idx = lambda i, j: 1 + i * K + (j % K)   # noqa: E731
    tris = [[0, idx(0, j), idx(0, j + 1)] for j in range(K)]
    for i in range(R - 1):
        for j in range(K):
            tris += [[idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)], [idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]]
    tris += [[len(v) - 1, idx(R - 1, j + 1), idx(R - 1, j)] for j in range(K)]
    return Receivers.from_arrays(np.asarray(centre) + r * v, v, 0.8), np.array(tris)


def test_a_closed_object_lit_from_outside_stays_one_sided_and_a_light_inside_flips_it():
    rec, tri = sphere()
    assert ccw_around_normals(rec, tri)
    above = LightSet.from_polygons(quad([0, 0, 2], [0.3, 0, 0], [0, 0.3, 0], [0, 0, -1]), [4], [[5, 5, 5]])
    s = lit_sides(above, rec, tri)
    assert s.flipped == 0 and s.doubled == 0 and np.array_equal(s.triangles, tri)
    inside = LightSet.from_polygons(quad([0, 0, 0.6], [0.05, 0, 0], [0, 0.05, 0], [0, 0, -1]), [4], [[5, 5, 5]])
    s = lit_sides(inside, rec, tri)
    assert s.flipped > 0 and ccw_around_normals(s.receivers, s.triangles)


def test_a_plane_lit_from_both_sides_is_shaded_on_both():
    down = quad([0, 0, 1], [0.2, 0, 0], [0, 0.2, 0], [0, 0, -1])
    up = quad([0.5, 0, -1], [0.2, 0, 0], [0, 0.2, 0], [0, 0, 1])
    lights = LightSet.from_polygons(np.concatenate([down, up]), [4, 4], [[1, 1, 1], [2, 2, 2]])
    rec, tri, objs = plane_mesh([quad([0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 1])], [[0, 0, 1.0]])
    s = lit_sides(lights, rec, tri, objs)
    assert s.doubled == 4 and len(s.triangles) == 4 and s.objects == [("quad0", 0, 8)]
    assert ccw_around_normals(s.receivers, s.triangles)
    np.testing.assert_array_equal(s.receivers.normals[4:], -rec.normals)
    # the renderers draw all four with back-face culling (each side has its own triangles)
    ordered, culled = culled_first(s.receivers.positions, s.triangles)
    assert culled == 4 and sorted(map(tuple, ordered.tolist())) == sorted(map(tuple, s.triangles.tolist()))
    # and a bake shades each side with its own light: below 2x the light of above, mirrored
    plan = plan_scene(lights, s.receivers, 0.01)
    rad = PreviewBake.build(plan, lights, s.receivers).radiance()[:, 0]
    P, N = s.receivers.positions, s.receivers.normals
    want = 0.8 / np.pi * polygon_irradiance(P[:4], N[:4], down)
    np.testing.assert_allclose(rad[:4], want, rtol=0.05)
    want_back = 0.8 / np.pi * 2 * polygon_irradiance(P[4:], N[4:], up)
    np.testing.assert_allclose(rad[4:], want_back, rtol=0.05)


def test_only_faces_with_both_sides_are_drawn_culled():
    rec, tri, _ = plane_mesh([quad([0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1])], [[0, 0, 1.0]], cuts=3)
    ordered, culled = culled_first(rec.positions, tri)
    assert ordered.dtype == np.uint32 and culled == 0 and np.array_equal(ordered, tri)
    # hard edges only (vertices at one place, the same winding): nothing culled
    split = np.concatenate([rec.positions, rec.positions])
    same = np.concatenate([tri[:9], tri[9:] + len(rec.positions)])
    assert culled_first(split, same)[1] == 0
    # a back over copies, reversed, for the first three faces: those six go first, culled
    back = tri[:3, ::-1] + len(rec.positions)
    ordered, culled = culled_first(split, np.concatenate([tri, back]))
    assert culled == 6 and set(map(tuple, ordered[:6].tolist())) == set(map(tuple, np.concatenate([tri[:3], back])
                                                                         .tolist()))
    assert culled_first(np.zeros((0, 3)), np.zeros((0, 3), int))[1] == 0


def test_refined_scene_puts_sides_before_refinement():
    """The refinement sees the flipped normals: the outward box is refined where the light
    reaches its walls from inside, like the inward one."""
    lights, rec, tri, objs = box_room()
    outward = Receivers.from_arrays(rec.positions, -rec.normals, 0.8)
    s_in, r_in = refined_scene(Scene(lights, rec, tri, objs), 0.01)
    s_out, r_out = refined_scene(Scene(lights, outward, tri[:, ::-1], objs), 0.01)
    assert r_in.added > 100 and abs(r_out.added - r_in.added) <= 0.02 * r_in.added
    assert "shaded from their back" in r_out.describe()
    # a second bake of the same receivers starts from this preview mesh and adds nothing
    again, r2 = refined_scene(Scene(lights, outward, tri[:, ::-1], objs), 0.01, previous=s_out)
    assert r2.added == r_out.added and np.array_equal(again.receivers.positions, s_out.receivers.positions)


def test_a_backface_culled_material_keeps_its_front_and_is_drawn_culled():
    """Backface Culling (a viewport setting) hides a face from behind: the plane lit from both
    sides keeps its front only, is not flipped when lit from behind only, and every one of its
    triangles goes to the culled range; the plane beside it, without the setting, is doubled."""
    down = quad([0, 0, 1], [0.2, 0, 0], [0, 0.2, 0], [0, 0, -1])
    up = quad([0.5, 0, -1], [0.2, 0, 0], [0, 0.2, 0], [0, 0, 1])
    lights = LightSet.from_polygons(np.concatenate([down, up]), [4, 4], [[1, 1, 1], [2, 2, 2]])
    rec, tri, objs = plane_mesh([quad([0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 1]),
                                 quad([3, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 1])], [[0, 0, 1.0], [0, 0, 1.0]])
    culled = np.zeros(len(rec), bool)
    culled[objs[0][1]:objs[0][1] + objs[0][2]] = True
    rec = Receivers.from_arrays(rec.positions, rec.normals, 0.8, culled=culled)
    s = lit_sides(lights, rec, tri, objs)
    assert s.doubled == 4 and s.flipped == 0            # the second plane's back copies only
    assert s.objects[0][2] == objs[0][2]                # the culled plane: its own vertices only
    np.testing.assert_array_equal(s.receivers.culled, np.r_[np.ones(4, bool), np.zeros(8, bool)])
    ordered, k = culled_first(s.receivers.positions, s.triangles, s.receivers.culled)
    assert k == len(s.triangles) == 6                   # 2 culled + the doubled plane's 4
    # lit from behind only, a culled plane stays as it is (dark from the front, hidden behind)
    below = LightSet.from_polygons(up, [4], [[2, 2, 2]])
    s = lit_sides(below, rec, tri, objs)
    first = slice(objs[0][1], objs[0][1] + objs[0][2])
    np.testing.assert_array_equal(s.receivers.normals[first], rec.normals[first])
    assert culled_first(s.receivers.positions, s.triangles, True)[1] == len(s.triangles)
    # wrong dtype: one clear error
    try:
        Receivers.from_arrays(rec.positions, rec.normals, 0.8, culled=np.zeros(len(rec)))
    except Exception as exc:
        assert "culled" in str(exc)
    else:
        raise AssertionError("a float culled array was accepted")


def test_refinement_keeps_the_culled_flag_on_new_vertices():
    lights = LightSet.from_polygons(quad([0, 0, 0.3], [0.1, 0, 0], [0, 0.1, 0], [0, 0, -1]), [4], [[5, 5, 5]])
    rec, tri, objs = plane_mesh([quad([0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 1])], [[0, 0, 1.0]])
    rec = Receivers.from_arrays(rec.positions, rec.normals, 0.8, culled=np.ones(len(rec), bool))
    from shgrad_addon.core.refine import refine_receivers
    r = refine_receivers(lights, rec, tri, 0.01, objects=objs)
    assert r.added > 0 and r.receivers.culled is not None and r.receivers.culled.all()


def test_the_side_shaded_from_behind_shows_what_the_back_emits():
    """A receiver emitting from its front only (a Backfacing mix): its back copy, lit from below,
    draws the back's emission (none) and the front keeps its own; flipped vertices likewise."""
    down = quad([0, 0, 1], [0.2, 0, 0], [0, 0.2, 0], [0, 0, -1])
    up = quad([0.5, 0, -1], [0.2, 0, 0], [0, 0.2, 0], [0, 0, 1])
    both = LightSet.from_polygons(np.concatenate([down, up]), [4, 4], [[1, 1, 1], [2, 2, 2]])
    rec, tri, objs = plane_mesh([quad([0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 1])], [[0, 0, 1.0]])
    rec = Receivers.from_arrays(rec.positions, rec.normals, 0.8, emission=[3.0, 2.0, 1.0], emission_back=0.0)
    s = lit_sides(both, rec, tri, objs)
    assert s.doubled == 4
    front = s.receivers.normals[:, 2] > 0
    np.testing.assert_array_equal(s.receivers.emission[front], np.tile([3.0, 2.0, 1.0], (4, 1)))
    np.testing.assert_array_equal(s.receivers.emission[~front], 0.0)
    s = lit_sides(LightSet.from_polygons(up, [4], [[2, 2, 2]]), rec, tri, objs)
    assert s.flipped == 4 and np.all(s.receivers.emission == 0.0)


def test_a_dense_closed_sphere_stays_one_sided_and_the_same_sphere_opened_is_lit_inside():
    """Over CLOSED_FIRST_TRIANGLES the closedness test runs first (a hash over edge uses rejects
    open meshes without a sort): the closed sphere lit from outside keeps its front; with its
    top cap cut away (a bowl), the light above reaches the inside through the opening."""
    from shgrad_addon.core.sides import CLOSED_FIRST_TRIANGLES

    rec, tri = sphere(n=110)
    assert len(tri) > CLOSED_FIRST_TRIANGLES
    above = LightSet.from_polygons(quad([0, 0, 2], [0.3, 0, 0], [0, 0.3, 0], [0, 0, -1]), [4], [[5, 5, 5]])
    s = lit_sides(above, rec, tri)
    assert s.flipped == 0 and s.doubled == 0
    P = rec.positions
    bowl = tri[P[tri].max(axis=1)[:, 2] < 0.6 + 0.3]      # the cap above z = 0.9 removed
    s = lit_sides(above, rec, bowl)
    assert s.doubled > 0 and ccw_around_normals(s.receivers, s.triangles)


def test_both_sides_of_a_refined_face_are_drawn_culled_however_each_was_split():
    """A plane lit closely from above and by a far, wide panel from below: refinement splits its
    front for the near light and leaves its back coarse, so no triangle of one side has a
    positional twin on the other; Receivers.doubled still sends every triangle of both sides to
    the culled range (drawn from the camera's side only)."""
    from shgrad_addon.render.faces import culled_vertices

    near = quad([0, 0, 0.3], [0.1, 0, 0], [0, 0.1, 0], [0, 0, -1])
    below = quad([0, 0, -20], [30, 0, 0], [0, 30, 0], [0, 0, 1])
    lights = LightSet.from_polygons(np.concatenate([near, below]), [4, 4], [[20, 20, 20], [0.2, 0.2, 0.2]])
    rec, tri, objs = plane_mesh([quad([0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 1])], [[0, 0, 1.0]])
    out, r = refined_scene(Scene(lights, rec, tri, objs), 0.01)
    assert r.added > 50 and "copied to shade both sides" in r.sides
    mesh = out.receivers
    assert mesh.doubled is not None and mesh.doubled.all()
    ordered, k = culled_first(mesh.positions, out.receiver_triangles, culled_vertices(mesh))
    assert k == len(out.receiver_triangles)
    # without the flag, position twins alone find only the unsplit back's few matches
    assert culled_first(mesh.positions, out.receiver_triangles)[1] < len(out.receiver_triangles) // 2
