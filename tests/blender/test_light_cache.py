"""LightCache (blender/light_cache.py): after any sequence of edits, the lights it
patches from depsgraph.updates are exactly what a full collect_lights gives,
and the live preview built on them equals a fresh bake.

The cache reads depsgraph.updates, which exist only inside depsgraph_update_post,
so these tests drive it from a handler of their own, as handlers.py does."""
from __future__ import annotations

import math
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _ui_helpers as H  # noqa: E402
from shgrad_addon.blender.collect import collect_lights  # noqa: E402
from shgrad_addon.blender.light_cache import LightCache, collect_lights_incremental  # noqa: E402


def _polygon_keys(ls):
    """One hashable key per polygon (exact bits): the set comparison is order-insensitive."""
    starts = np.concatenate([[0], np.cumsum(ls.counts)])
    return sorted((ls.vertices[starts[i]:starts[i + 1]].tobytes(), ls.radiance[i].tobytes(),
                   bool(ls.two_sided[i]), bool(ls.occludes[i])) for i in range(len(ls)))


def _assert_same_as_full(result, full):
    ls, owner, objects, left_out, notes, seen = result
    fls, fowner, fobjects, fleft, fnotes, fseen = full
    assert len(ls) == len(fls)
    assert _polygon_keys(ls) == _polygon_keys(fls)
    # the same object owns the same polygons
    # the same object owns the same polygons, drawn as emitters or not alike
    mine = sorted(zip(_polygon_keys_per(ls), [objects[i] for i in owner], seen.tolist()))
    theirs = sorted(zip(_polygon_keys_per(fls), [fobjects[i] for i in fowner], fseen.tolist()))
    assert mine == theirs
    assert sorted(objects) == sorted(fobjects)
    # the point lights (spheres), as a multiset of exact spheres
    sph = lambda sp: sorted(sp.key(j) for j in range(len(sp)))   # noqa: E731
    assert sph(ls.spheres) == sph(fls.spheres)
    assert sorted(left_out) == sorted(fleft)
    assert sorted(notes) == sorted(fnotes)


def _polygon_keys_per(ls):
    starts = np.concatenate([[0], np.cumsum(ls.counts)])
    return [(ls.vertices[starts[i]:starts[i + 1]].tobytes(), ls.radiance[i].tobytes(), bool(ls.two_sided[i]),
             bool(ls.occludes[i])) for i in range(len(ls))]


class _Follower:
    """A depsgraph handler that keeps a LightCache, like handlers.sync does."""

    def __init__(self):
        self.cache = LightCache()
        self.what = []
        self.result = None

    def __call__(self, scene, depsgraph=None, *args):
        if depsgraph is None:
            return
        what, result = collect_lights_incremental(depsgraph, self.cache)
        if what == "scene":          # receivers may have changed: the caller re-collects and rebuilds
            self.cache.rebuild(depsgraph)
            result = self.cache.result()
        self.what.append(what)
        if result is not None:
            self.result = result


@pytest.fixture
def follower():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    f = _Follower()
    bpy.app.handlers.depsgraph_update_post.append(f)
    yield f
    bpy.app.handlers.depsgraph_update_post.remove(f)
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _area(name, shape, loc, energy=30.0, size=0.4, size_y=0.2, colour=(1.0, 0.9, 0.8)):
    ld = bpy.data.lights.new(name, 'AREA')
    ld.shape, ld.energy, ld.size, ld.size_y, ld.color = shape, energy, size, size_y, colour
    ob = bpy.data.objects.new(name, ld)
    ob.location = loc
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _scene(rng):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=8, y_subdivisions=8, size=4.0)
    bpy.context.object.name = "Floor"
    mats = [H.emission_material(f"Em{i}", tuple(rng.uniform(0.2, 1.0, 3)), float(rng.uniform(1, 5)))
            for i in range(3)]
    for i, shape in enumerate(("SQUARE", "RECTANGLE", "DISK", "ELLIPSE")):
        _area(f"Area{i}", shape, (i - 1.5, 0.5, 1.5))
    for i in range(4):
        H.add_quad(f"Glow{i}", (i - 1.5, -0.5, 1.0), 0.3, mats[i % 3], rotation=(math.pi, 0, 0))
    for i, soft in enumerate((True, False)):     # point lights: sphere lights, patched like the others
        ld = bpy.data.lights.new(f"Point{i}", 'POINT')
        ld.energy, ld.shadow_soft_size, ld.use_soft_falloff = 60.0, 0.1 + 0.1 * i, soft
        ob = bpy.data.objects.new(f"Point{i}", ld)
        ob.location = (1.0 - 2.0 * i, 1.2, 1.3)
        bpy.context.scene.collection.objects.link(ob)
    # a multi-face emitter sharing a material with a quad
    me = bpy.data.meshes.new("Strip")
    me.from_pydata([(0, 0, 0), (0.2, 0, 0), (0.4, 0, 0), (0, 0.2, 0), (0.2, 0.2, 0), (0.4, 0.2, 0)], [],
                   [(0, 3, 4, 1), (1, 4, 5, 2)])
    me.materials.append(mats[0])
    ob = bpy.data.objects.new("Strip", me)
    ob.location = (0.0, 1.2, 1.2)
    bpy.context.scene.collection.objects.link(ob)
    bpy.context.view_layer.update()
    return mats


def _lights():
    return [o for o in bpy.data.objects if o.name != "Floor" and o.type in ("LIGHT", "MESH")]


def _random_edit(rng, mats, counter):
    """One random edit of a light (or a no-op); returns its label."""
    objs = _lights()
    kinds = ["move", "rotate", "scale", "area_power", "area_colour", "area_shape", "strength", "colour",
             "add_area", "add_quad", "delete", "hide", "hide_viewport", "rename", "swap_material",
             "mesh_vertex", "visible_diffuse", "visible_camera", "frame", "parent", "point_radius", "world",
             "sun"]
    kind = kinds[rng.integers(len(kinds))]
    if not objs and kind not in ("add_area", "add_quad", "frame"):
        kind = "add_area"
    ob = objs[rng.integers(len(objs))] if objs else None
    areas = [o for o in objs if o.type == "LIGHT" and o.data.type == "AREA"]
    points = [o for o in objs if o.type == "LIGHT" and o.data.type == "POINT"]
    meshes = [o for o in objs if o.type == "MESH"]
    if kind == "move":
        ob.location = tuple(np.array(ob.location) + rng.normal(0, 0.2, 3))
    elif kind == "rotate":
        ob.rotation_euler = tuple(rng.uniform(-0.4, 0.4, 3) + (math.pi, 0, 0))
    elif kind == "scale":
        ob.scale = tuple(rng.uniform(0.5, 1.5, 3))
    elif kind in ("area_power", "area_colour", "area_shape") and areas:
        ld = areas[rng.integers(len(areas))].data
        if kind == "area_power":
            ld.energy = float(rng.uniform(0, 80))    # 0 included: left out as zero strength
        elif kind == "area_colour":
            ld.color = tuple(rng.uniform(0, 1, 3))
        else:
            ld.shape = ("SQUARE", "RECTANGLE", "DISK", "ELLIPSE")[rng.integers(4)]
            ld.size, ld.size_y = float(rng.uniform(0.1, 0.6)), float(rng.uniform(0.1, 0.6))
    elif kind in ("strength", "colour"):
        m = mats[rng.integers(len(mats))]
        inp = m.node_tree.nodes["Emission"].inputs
        if kind == "strength":
            inp["Strength"].default_value = float(rng.uniform(0, 6))
        else:
            inp["Color"].default_value = (*rng.uniform(0, 1, 3), 1.0)
    elif kind == "add_area":
        _area(f"New{counter}", ("SQUARE", "DISK")[counter % 2], tuple(rng.uniform(-1.5, 1.5, 2)) + (1.4,))
    elif kind == "add_quad":
        H.add_quad(f"NewQ{counter}", tuple(rng.uniform(-1.5, 1.5, 2)) + (1.1,), 0.25,
                   mats[rng.integers(len(mats))], rotation=(math.pi, 0, 0))
    elif kind == "delete":
        bpy.data.objects.remove(ob)
    elif kind == "hide":
        hidden = [o for o in bpy.data.objects if o.hide_get()]
        if hidden and rng.random() < 0.6:
            hidden[0].hide_set(False)
        else:
            ob.hide_set(True)
    elif kind == "hide_viewport":
        off = [o for o in bpy.data.objects if o.hide_viewport]
        if off and rng.random() < 0.6:
            off[0].hide_viewport = False
        else:
            ob.hide_viewport = True
    elif kind == "rename":
        ob.name = f"Renamed{counter}"
    elif kind == "swap_material" and meshes:
        meshes[rng.integers(len(meshes))].data.materials[0] = mats[rng.integers(len(mats))]
    elif kind == "mesh_vertex" and meshes:
        me = meshes[rng.integers(len(meshes))].data
        me.vertices[0].co.z += float(rng.normal(0, 0.05))   # may make a face non-planar: triangulated
        me.update()
    elif kind == "visible_diffuse":
        ob.visible_diffuse = not ob.visible_diffuse
    elif kind == "world":               # a constant world is a sphere round everything
        sc = bpy.context.scene
        if sc.world is None or rng.random() < 0.3:
            w = bpy.data.worlds.new(f"World{counter}")
            if w.node_tree is None:      # Blender 4.x makes a world's tree on demand
                w.use_nodes = True
            sc.world = w if sc.world is None else None
        if sc.world is not None:
            sc.world.node_tree.nodes["Background"].inputs["Strength"].default_value = float(rng.uniform(0, 2))
    elif kind == "sun":
        suns = [o for o in objs if o.type == "LIGHT" and o.data.type == "SUN"]
        if suns:
            suns[0].rotation_euler = tuple(rng.uniform(-0.8, 0.8, 3))
            suns[0].data.energy = float(rng.uniform(0, 4))
        else:
            ob = bpy.data.objects.new(f"Sun{counter}", bpy.data.lights.new(f"Sun{counter}", 'SUN'))
            bpy.context.scene.collection.objects.link(ob)
    elif kind == "point_radius" and points:
        ld = points[rng.integers(len(points))].data
        ld.shadow_soft_size = float(rng.choice([0.0, 0.05, 0.3]))
        ld.use_soft_falloff = bool(rng.integers(2))
        ld.energy = float(rng.uniform(0, 100))
    elif kind == "visible_camera":      # whether the preview draws the emitter
        ob.visible_camera = not ob.visible_camera
    elif kind == "frame":
        bpy.context.scene.frame_current += 1
    elif kind == "parent" and len(objs) > 1:
        other = objs[rng.integers(len(objs))]
        if other is not ob and other.parent is not ob:
            ob.parent = other
            other.location.x += 0.1     # moving the parent moves the child
    return kind


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_edits_give_what_a_full_collect_gives(follower, seed):
    rng = np.random.default_rng(seed)
    mats = _scene(rng)
    follower.cache.rebuild(bpy.context.evaluated_depsgraph_get())
    for step in range(40):
        kind = _random_edit(rng, mats, step)
        follower.what.clear()
        bpy.context.view_layer.update()
        full = collect_lights(bpy.context.evaluated_depsgraph_get())
        try:
            _assert_same_as_full(follower.cache.result(), full)
        except AssertionError as exc:
            raise AssertionError(f"seed {seed} step {step} ({kind}, cache: {follower.what}): {exc}") from exc
    # the point of it: most edits were patches, not rebuilds
    assert follower.cache.full_rebuilds <= 8


def test_a_move_recollects_one_object_and_no_rebuild(follower):
    rng = np.random.default_rng(5)
    _scene(rng)
    follower.cache.rebuild(bpy.context.evaluated_depsgraph_get())
    rebuilds = follower.cache.full_rebuilds
    before = follower.cache.result()[0]
    follower.what.clear()
    bpy.data.objects["Area2"].location.x += 0.3
    bpy.context.view_layer.update()
    assert follower.what == ["patch"] and follower.cache.patched_objects == 1
    assert follower.cache.full_rebuilds == rebuilds
    after = follower.result[0]
    assert len(set(_polygon_keys(before)) ^ set(_polygon_keys(after))) == 2   # one polygon out, one in
    bpy.context.scene.frame_current = 3      # touches no light
    bpy.context.view_layer.update()
    assert follower.what[-1] == "none"


def test_receiver_edits_are_handed_to_the_scene_path(follower):
    rng = np.random.default_rng(6)
    _scene(rng)
    follower.cache.rebuild(bpy.context.evaluated_depsgraph_get())
    follower.what.clear()
    bpy.data.objects["Floor"].location.z = 0.2
    bpy.context.view_layer.update()
    assert follower.what == ["scene"]
    follower.what.clear()
    # an emitter that also reflects (Principled emission) is a receiver too
    m = bpy.data.materials.new("Both")
    with warnings.catch_warnings():   # deprecated in 5.0, still needed for a node tree in 4.2
        warnings.simplefilter("ignore", DeprecationWarning)
        m.use_nodes = True
    m.node_tree.nodes["Principled BSDF"].inputs["Emission Strength"].default_value = 2.0
    bpy.data.objects["Glow0"].data.materials[0] = m
    bpy.context.view_layer.update()
    assert "scene" in follower.what
    _assert_same_as_full(follower.cache.result(), collect_lights(bpy.context.evaluated_depsgraph_get()))


def test_instanced_lights_fall_back_to_full_walks(follower):
    rng = np.random.default_rng(7)
    _scene(rng)
    coll = bpy.data.collections.new("Lamps")
    bpy.context.scene.collection.children.link(coll)
    H.add_quad("Src", (0, 0, 1.3), 0.2, H.emission_material("EmS", (1, 1, 1), 2.0))
    src = bpy.data.objects["Src"]
    bpy.context.scene.collection.objects.unlink(src)
    coll.objects.link(src)
    bpy.context.view_layer.layer_collection.children["Lamps"].exclude = True
    for i in range(2):
        e = bpy.data.objects.new(f"Inst{i}", None)
        e.instance_type, e.instance_collection = 'COLLECTION', coll
        e.location = (0.5 * i, 0.3, 0)
        bpy.context.scene.collection.objects.link(e)
    bpy.context.view_layer.update()
    follower.cache.rebuild(bpy.context.evaluated_depsgraph_get())
    for edit in (lambda: setattr(bpy.data.objects["Inst1"].location, "x", 0.9),
                 lambda: setattr(src.location, "y", 0.4),
                 lambda: setattr(bpy.data.objects["Area0"].location, "x", 0.2)):
        edit()
        bpy.context.view_layer.update()
        _assert_same_as_full(follower.cache.result(), collect_lights(bpy.context.evaluated_depsgraph_get()))


def test_live_preview_after_random_edits_equals_a_fresh_bake():
    """Through the add-on's own handler: the incremental lights feed PreviewBake.update."""
    from shgrad_addon.blender import handlers, state
    scene = H.build_scene(quads=4)
    assert bpy.ops.shgrad.bake() == {'FINISHED'}
    p = state.get(scene.name)
    rng = np.random.default_rng(11)
    mats = [bpy.data.materials[f"Em{i}"] for i in range(4)]
    kinds = []
    for step in range(12):
        ob = [o for o in bpy.data.objects if o.name != "Floor"]
        kind = rng.integers(5)
        if kind == 0:
            ob[rng.integers(len(ob))].location.x += float(rng.normal(0, 0.15))
        elif kind == 1:
            mats[rng.integers(4)].node_tree.nodes["Emission"].inputs["Strength"].default_value = float(rng.uniform(1, 6))
        elif kind == 2:
            bpy.data.objects["Area"].data.color = tuple(rng.uniform(0.2, 1, 3))
        elif kind == 3:
            H.add_quad(f"Live{step}", (float(rng.uniform(-1, 1)), 0.2, 1.2), 0.3, mats[rng.integers(4)])
        else:
            quads = [o for o in ob if o.type == "MESH"]
            if len(quads) > 2:
                bpy.data.objects.remove(quads[rng.integers(len(quads))])
        bpy.context.view_layer.update()
        kinds.append(handlers.last_timing.get("cache"))
        assert state.get(scene.name) is p and not p.stale
        full = collect_lights(bpy.context.evaluated_depsgraph_get())
        assert _polygon_keys(p.bake.lights) == _polygon_keys(full[0])
    assert kinds.count("patch") >= 8          # the incremental path did the work
    live = p.radiance.copy()
    p.bake.rebuild()
    fresh = p.bake.radiance()
    assert np.abs(live - fresh).max() <= 1e-9 * np.abs(fresh).max()


def test_radiance_for_upload_reuses_its_buffer():
    from shgrad_addon.blender.overlay import radiance_for_upload
    r = np.random.default_rng(0).random((100, 3))
    buf = radiance_for_upload(r, None)
    assert buf.dtype == np.float32 and np.array_equal(buf, r.astype(np.float32))
    again = radiance_for_upload(r * 2, buf)
    assert again is buf and np.array_equal(buf, (r * 2).astype(np.float32))
    assert radiance_for_upload(r[:50], buf) is not buf     # another size: a new buffer
