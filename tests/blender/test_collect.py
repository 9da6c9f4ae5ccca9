"""collect: the evaluated Blender scene as LightSet + Receivers.

Two kinds of tests:
- conversions on constructed scenes (counts, vertices, radiance, sidedness,
  instancing, modifiers, normals, albedo, what is left out and why);
- Cycles pins: the same scene rendered by Cycles (direct light only, diffuse
  floor, orthographic top view) against the floor radiance that the *collected*
  LightSet gives through Lambert's exact polygon formula (tests/oracle/lambert.py,
  independent of the SH code). A wrong convention (power / pi / area, sidedness,
  colour, emission direction, mirrored transforms, a disk polygon without its
  area correction) moves the mean by more than the 0.1 % asserted. Measured
  (Cycles 5.0, 24 x 24, 256 spp, seeds 7 and 8): MC noise per pixel 0.04 %
  (squares) to 0.3 % (disks, mesh lights), i.e. at most 1.3e-4 on the mean over
  the ~570 lit pixels; the Cycles / collected ratio of means is 0.9998-0.99997
  in every case, so 1e-3 leaves > 5 sigma.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
from bpy_helpers import material_tree  # noqa: E402
oiio = pytest.importorskip("OpenImageIO")

from oracle.lambert import newell, polygon_irradiance  # noqa: E402
from shgrad_addon.blender.collect import collect_lights, collect_scene, disk_side_count  # noqa: E402
from shgrad_addon.blender.light_objects import ZERO_STRENGTH  # noqa: E402
from shgrad_addon.core.errors import InvalidInputError  # noqa: E402


# --------------------------------------------------------------------------- scene helpers

@pytest.fixture
def collect_fresh():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield bpy.context.scene
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _collect(**kw):
    return collect_scene(bpy.context.evaluated_depsgraph_get(), **kw)


def add_mesh(name, verts, faces, materials=(), location=(0, 0, 0), rotation=(0, 0, 0), scale=(1, 1, 1),
             collection=None, smooth=False):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(map(float, v)) for v in verts], [], [tuple(f) for f in faces])
    me.update()
    for m in materials:
        me.materials.append(m)
    if smooth:
        me.shade_smooth()
    ob = bpy.data.objects.new(name, me)
    ob.location, ob.rotation_euler, ob.scale = location, rotation, scale
    (collection or bpy.context.scene.collection).objects.link(ob)
    return ob


def quad(name, center=(0, 0, 0), half=0.5, up=True, **kw):
    cx, cy, cz = center
    v = [(cx - half, cy - half, cz), (cx + half, cy - half, cz), (cx + half, cy + half, cz), (cx - half, cy + half, cz)]
    return add_mesh(name, v, [(0, 1, 2, 3) if up else (3, 2, 1, 0)], **kw)




def emission(color=(1, 1, 1), strength=1.0, sides=None, name="Emit"):
    """sides None: plain Emission (two-sided); 'front'/'back': Mix(Backfacing) with black on the other side."""
    m, nt, out = material_tree(name)
    e = nt.nodes.new("ShaderNodeEmission")
    e.inputs["Color"].default_value = (*color, 1)
    e.inputs["Strength"].default_value = strength
    if sides is None:
        nt.links.new(e.outputs[0], out.inputs["Surface"])
    else:
        mix = nt.nodes.new("ShaderNodeMixShader")
        geo = nt.nodes.new("ShaderNodeNewGeometry")
        nt.links.new(geo.outputs["Backfacing"], mix.inputs[0])
        nt.links.new(e.outputs[0], mix.inputs[1 if sides == "front" else 2])
        nt.links.new(mix.outputs[0], out.inputs["Surface"])
    return m


def diffuse(color=(0.8, 0.8, 0.8), name="Diffuse"):
    m, nt, out = material_tree(name)
    d = nt.nodes.new("ShaderNodeBsdfDiffuse")
    d.inputs["Color"].default_value = (*color, 1)
    nt.links.new(d.outputs[0], out.inputs["Surface"])
    return m


def principled(base=(0.8, 0.8, 0.8), emit=(0, 0, 0), strength=0.0, name="Principled"):
    m, nt, out = material_tree(name)
    p = nt.nodes.new("ShaderNodeBsdfPrincipled")
    p.inputs["Base Color"].default_value = (*base, 1)
    p.inputs["Emission Color"].default_value = (*emit, 1)
    p.inputs["Emission Strength"].default_value = strength
    nt.links.new(p.outputs[0], out.inputs["Surface"])
    return m, p


def area_light(name="Area", shape="SQUARE", size=0.5, size_y=0.5, energy=100.0, color=(1, 1, 1),
               location=(0, 0, 1), rotation=(0, 0, 0), scale=(1, 1, 1), **props):
    L = bpy.data.lights.new(name, "AREA")
    L.shape, L.size, L.size_y, L.energy, L.color = shape, size, size_y, energy, color
    for k, v in props.items():
        setattr(L, k, v)
    ob = bpy.data.objects.new(name, L)
    ob.location, ob.rotation_euler, ob.scale = location, rotation, scale
    ob.visible_camera = False
    bpy.context.scene.collection.objects.link(ob)
    return ob


def other_light(name, kind):
    ob = bpy.data.objects.new(name, bpy.data.lights.new(name, kind))
    bpy.context.scene.collection.objects.link(ob)
    return ob


def reasons(cs):
    return dict(cs.left_out)


# --------------------------------------------------------------------------- conversions

def test_a_spot_is_a_sphere_with_cycles_cone_in_its_objects_frame(collect_fresh):
    """Size, blend and the object's matrix (scale included) make the cone row; blend 0 is a hard
    edge (smooth = inf); the radiance is a point light's."""
    spot = other_light("Spot", "SPOT")
    spot.location, spot.scale = (0.5, 0.0, 2.0), (2.0, 1.0, 1.0)
    spot.data.energy, spot.data.shadow_soft_size = 500.0, 0.2
    spot.data.spot_size, spot.data.spot_blend = math.radians(40.0), 0.25
    hard = other_light("Hard", "SPOT")
    hard.data.spot_blend = 0.0
    cs = _collect()
    sp = cs.lights.spheres
    assert len(sp) == 2 and sp.cones is not None
    M = np.array(spot.matrix_world, np.float64)[:3, :3]
    np.testing.assert_allclose(sp.cones[0, :9].reshape(3, 3) @ M, np.eye(3), atol=1e-6)
    cos_half = math.cos(0.5 * spot.data.spot_size)
    np.testing.assert_allclose(sp.cones[0, 9], cos_half, rtol=1e-12)
    np.testing.assert_allclose(sp.cones[0, 10], 1 / ((1 - cos_half) * spot.data.spot_blend), rtol=1e-12)
    assert np.isinf(sp.cones[1, 10])
    np.testing.assert_allclose(sp.radiance[0], 500.0 / (4 * math.pi ** 2 * 0.2 ** 2) * np.ones(3), rtol=1e-6)


def test_a_lights_constant_emission_node_multiplies_it_and_others_are_noted(collect_fresh):
    lamp = other_light("Lamp", "POINT")
    lamp.data.energy, lamp.data.shadow_soft_size = 100.0, 0.1
    plain = _collect().lights.spheres.radiance[0].copy()
    lamp.data.use_nodes = True
    em = lamp.data.node_tree.nodes["Emission"]
    em.inputs["Strength"].default_value = 3.0
    em.inputs["Color"].default_value = (1.0, 0.5, 0.2, 1.0)
    np.testing.assert_allclose(_collect().lights.spheres.radiance[0], plain * [3.0, 1.5, 0.6], rtol=1e-6)
    tex = lamp.data.node_tree.nodes.new("ShaderNodeTexNoise")
    lamp.data.node_tree.links.new(tex.outputs["Fac"], em.inputs["Strength"])
    cs = _collect()
    np.testing.assert_allclose(cs.lights.spheres.radiance[0], plain, rtol=1e-6)   # as if it had no nodes
    assert any("'Lamp': light shader nodes" in n and "not evaluated" in n for n in cs.notes)


def test_light_and_shadow_linking_are_reported_per_light(collect_fresh):
    lamp = other_light("Lamp", "POINT")
    coll = bpy.data.collections.new("Only these")
    lamp.light_linking.receiver_collection = coll
    lamp.light_linking.blocker_collection = coll
    notes = " | ".join(_collect().notes)
    assert "'Lamp': light linking to collection 'Only these' is not previewed" in notes
    assert "'Lamp': shadow linking to collection 'Only these' is not previewed" in notes


def test_a_sun_becomes_a_far_true_sphere_of_its_angle_and_irradiance(collect_fresh):
    """Strength (W/m^2 at normal incidence) / (pi sin^2(angle / 2)) x colour, from the direction
    its local +Z points to, SUN_DISTANCE away; irradiance at the origin by the cap's formula."""
    from shgrad_addon.core.light_shapes import SUN_DISTANCE

    sun = other_light("Sun", "SUN")
    sun.rotation_euler = (math.radians(30), 0.0, 0.0)
    sun.data.energy, sun.data.angle, sun.data.color = 2.5, math.radians(1.0), (1.0, 0.9, 0.8)
    cs = _collect()
    sp = cs.lights.spheres
    assert len(sp) == 1 and not sp.soft[0]
    axis = np.array(sun.matrix_world)[:3, 2]
    np.testing.assert_allclose(sp.centres[0], axis * SUN_DISTANCE, rtol=1e-6)   # (matrix_world is float32)
    sin_half = sp.radii[0] / np.linalg.norm(sp.centres[0])
    np.testing.assert_allclose(sin_half, math.sin(0.5 * sun.data.angle), rtol=1e-12)   # (angle as stored)
    np.testing.assert_allclose(sp.radiance[0] * math.pi * sin_half ** 2, 2.5 * np.array(sun.data.color, np.float64), rtol=1e-12)


def test_a_constant_world_is_a_sphere_round_everything_and_others_are_left_out(collect_fresh):
    world = bpy.data.worlds.new("W")
    if world.node_tree is None:          # Blender 4.x makes a world's tree on demand
        world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0.2, 0.3, 0.4, 1.0)
    bg.inputs["Strength"].default_value = 2.0
    bpy.context.scene.world = world
    cs = _collect()
    sp = cs.lights.spheres
    assert cs.world_previewed and len(sp) == 1 and not sp.soft[0] and sp.radii[0] >= 1e10
    np.testing.assert_allclose(sp.radiance[0], [0.4, 0.6, 0.8], rtol=1e-6)
    # a texture drives the colour: an environment of 16 bands, rendered (core/environment.py);
    # a gradient of +Z up: band 1's z coefficient (index 2) is positive, its x, y ones ~0
    coord = world.node_tree.nodes.new("ShaderNodeTexCoord")
    sep = world.node_tree.nodes.new("ShaderNodeSeparateXYZ")
    world.node_tree.links.new(coord.outputs["Generated"], sep.inputs[0])
    world.node_tree.links.new(sep.outputs["Z"], bg.inputs["Strength"])
    cs = _collect()
    env = cs.lights.environment
    assert cs.world_previewed and len(cs.lights.spheres) == 0 and env is not None and env.shape == (256, 3)
    assert env[2, 0] > 0 and abs(env[1, 0]) < 0.05 * env[2, 0] and abs(env[3, 0]) < 0.05 * env[2, 0]
    world.node_tree.links.remove(bg.inputs["Strength"].links[0])
    world.cycles_visibility.glossy = False          # (the preview cannot hide it from glossy only: said)
    assert any("hidden from glossy rays" in n for n in _collect().notes)
    world.cycles_visibility.diffuse = False
    cs = _collect()
    assert not cs.world_previewed and "diffuse" in reasons(cs)["World 'W'"]


def test_a_point_light_becomes_a_sphere_of_its_radius_power_and_falloff(collect_fresh):
    """Radius, Soft Falloff, colour x power / (4 pi^2 r^2) (core/light_shapes.py; the radiance
    is pinned against Cycles in test_coarse_vs_cycles), the object's position; radius 0 becomes
    a tiny sphere with a note; hidden from diffuse rays or zero power: left out."""
    a = other_light("A", "POINT")
    a.location = (1.0, 2.0, 3.0)
    a.data.energy, a.data.shadow_soft_size, a.data.color = 100.0, 0.25, (1.0, 0.5, 0.25)
    b = other_light("B", "POINT")
    b.data.shadow_soft_size = 0.0
    b.data.use_soft_falloff = False
    other_light("Off", "POINT").data.energy = 0.0
    other_light("Ghost", "POINT").visible_diffuse = False
    cs = _collect()
    sp = cs.lights.spheres
    assert len(sp) == 2 and len(cs.lights) == 0
    np.testing.assert_allclose(sp.centres[0], (1.0, 2.0, 3.0))
    assert sp.radii[0] == 0.25 and sp.soft.tolist() == [True, False]
    np.testing.assert_allclose(sp.radiance[0], 100.0 / (4 * math.pi ** 2 * 0.25 ** 2) * np.array([1.0, 0.5, 0.25]))
    assert 0 < sp.radii[1] <= 1e-6
    assert any("radius 0 previewed" in n for n in cs.notes)
    r = reasons(cs)
    assert r["Off"] == ZERO_STRENGTH and "diffuse" in r["Ghost"]


def test_empty_scene_gives_empty_sets_and_no_error(collect_fresh):
    cs = _collect()
    assert len(cs.lights) == 0 and len(cs.receivers) == 0
    assert cs.receiver_triangles.shape == (0, 3) and cs.light_owner.shape == (0,)
    assert cs.left_out == [] and cs.light_objects == [] and cs.receiver_objects == []
    lights, owner, objs, left, notes, _ = collect_lights(bpy.context.evaluated_depsgraph_get())
    assert len(lights) == 0 and objs == []


def test_emission_shader_quad_is_one_two_sided_world_space_light_and_not_a_receiver(collect_fresh):
    quad("Panel", half=0.5, materials=[emission((1, 0.5, 0.25), 3.0)], location=(1, 2, 3),
         rotation=(0.3, 0, 0.2))
    cs = _collect()
    assert len(cs.lights) == 1 and cs.light_objects == ["Panel"]
    np.testing.assert_allclose(cs.lights.radiance[0], [3, 1.5, 0.75])
    assert cs.lights.two_sided[0]
    ob = bpy.data.objects["Panel"]
    M = np.array(ob.matrix_world)
    local = np.array([v.co for v in ob.data.vertices])
    np.testing.assert_allclose(cs.lights.polygon(0), local @ M[:3, :3].T + M[:3, 3], atol=1e-6)
    assert len(cs.receivers) == 0 and cs.receiver_objects == []


def test_principled_emission_is_a_light_and_a_receiver(collect_fresh):
    mat, _ = principled(base=(0.2, 0.4, 0.6), emit=(1, 0.5, 0.2), strength=4.0)
    quad("Glow", materials=[mat])
    cs = _collect()
    np.testing.assert_allclose(cs.lights.radiance, [[4, 2, 0.8]])
    assert cs.lights.two_sided.all()
    assert [r[0] for r in cs.receiver_objects] == ["Glow"]
    np.testing.assert_allclose(cs.receivers.albedo, np.tile([0.2, 0.4, 0.6], (4, 1)), rtol=1e-6)
    # the receiver draws the face with its emission on top; the light polygon itself is not drawn
    np.testing.assert_allclose(cs.receivers.emission, np.tile([4, 2, 0.8], (4, 1)), rtol=1e-6)
    assert not cs.light_seen.any()


def test_which_lights_the_camera_sees_and_principled_specular_tint(collect_fresh):
    quad("Panel", materials=[emission((1, 1, 1), 2.0)])                         # visible to camera
    hidden = quad("Hidden", center=(3, 0, 0), materials=[emission((1, 1, 1), 2.0, name="E2")])
    hidden.visible_camera = False
    area = area_light("Shown", location=(0, 3, 1))
    area.visible_camera = True
    area_light("Default", location=(0, -3, 1))                                 # lights: off by default
    mat, p = principled(base=(0.5, 0.5, 0.5), name="Tinted")
    p.inputs["Specular Tint"].default_value = (1.0, 0.5, 0.25, 1.0)
    quad("Floor", center=(0, 0, -1), materials=[mat])
    bpy.context.view_layer.update()
    cs = _collect()
    seen = {cs.light_objects[o]: bool(s) for o, s in zip(cs.light_owner, cs.light_seen)}
    assert seen == {"Panel": True, "Hidden": False, "Shown": True, "Default": False}
    assert collect_lights(bpy.context.evaluated_depsgraph_get())[5].tolist() == cs.light_seen.tolist()
    np.testing.assert_allclose(cs.receivers.specular_tint, np.tile([1.0, 0.5, 0.25], (4, 1)), rtol=1e-6)


def test_each_lobes_distribution_says_whether_it_is_multiscatter(collect_fresh):
    """Principled and Glossy BSDF as Blender makes them are Multiscatter GGX (Cycles' default);
    'GGX' is single scatter; Beckmann is previewed as GGX and noted."""
    quad("Light", center=(0, 0, 2), materials=[emission((1, 1, 1), 2.0)])
    made, _ = principled(base=(0.5, 0.5, 0.5), name="AsMade")
    single, p = principled(base=(0.5, 0.5, 0.5), name="Single")
    p.distribution = 'GGX'
    m, nt, out = material_tree("Beckmann")
    g = nt.nodes.new("ShaderNodeBsdfGlossy")
    g.distribution = 'BECKMANN'
    nt.links.new(g.outputs[0], out.inputs["Surface"])
    m2, nt2, out2 = material_tree("GlossyAsMade")
    nt2.links.new(nt2.nodes.new("ShaderNodeBsdfGlossy").outputs[0], out2.inputs["Surface"])
    for i, mat in enumerate((made, single, m, m2)):
        quad(mat.name, center=(3.0 * i, 0, 0), materials=[mat])
    bpy.context.view_layer.update()
    cs = _collect()
    by_object = {}
    for name, first, count in cs.receiver_objects:
        by_object[name] = cs.receivers.multiscatter[first:first + count]
    assert by_object["AsMade"].all() and by_object["GlossyAsMade"].all()
    assert not by_object["Single"].any() and not by_object["Beckmann"].any()
    assert any("BECKMANN reflection is previewed as GGX" in n for n in cs.notes), cs.notes


def test_backfacing_mix_pattern_makes_one_sided_lights_on_the_right_side(collect_fresh):
    quad("Front", materials=[emission((1, 1, 1), 2.0, sides="front", name="F")], up=True)
    quad("Back", center=(3, 0, 0), materials=[emission((1, 1, 1), 2.0, sides="back", name="B")], up=True)
    cs = _collect()
    assert not cs.lights.two_sided.any()
    by = {cs.light_objects[o]: i for i, o in enumerate(cs.light_owner)}
    # front-only emits toward the face normal (+Z, CCW from above); back-only toward -Z
    assert newell(cs.lights.polygon(by["Front"]))[2] > 0
    assert newell(cs.lights.polygon(by["Back"]))[2] < 0


def test_different_emission_on_each_side_gives_two_one_sided_polygons(collect_fresh):
    m, nt, out = material_tree("TwoFaced")
    e1, e2 = nt.nodes.new("ShaderNodeEmission"), nt.nodes.new("ShaderNodeEmission")
    e1.inputs["Strength"].default_value, e2.inputs["Strength"].default_value = 1.0, 5.0
    mix, geo = nt.nodes.new("ShaderNodeMixShader"), nt.nodes.new("ShaderNodeNewGeometry")
    nt.links.new(geo.outputs["Backfacing"], mix.inputs[0])
    nt.links.new(e1.outputs[0], mix.inputs[1])
    nt.links.new(e2.outputs[0], mix.inputs[2])
    nt.links.new(mix.outputs[0], out.inputs["Surface"])
    quad("TwoFaced", materials=[m])
    cs = _collect()
    assert len(cs.lights) == 2 and not cs.lights.two_sided.any()
    up = [newell(cs.lights.polygon(i))[2] > 0 for i in range(2)]
    got = {bool(u): cs.lights.radiance[i, 0] for i, u in enumerate(up)}
    assert got == {True: 1.0, False: 5.0}


def test_emission_sampling_front_alone_does_not_make_a_face_one_sided(collect_fresh):
    m = emission((1, 1, 1), 1.0)
    m.cycles.emission_sampling = "FRONT"     # sampling hint only (pinned in test_cycles_emission_sampling...)
    quad("Hint", materials=[m])
    assert _collect().lights.two_sided.all()


def test_multi_material_faces_only_emissive_faces_become_lights(collect_fresh):
    verts = [(x, y, 0) for y in (0, 1) for x in (0, 1, 2, 3)]
    faces = [(0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6)]
    ob = add_mesh("Strip", verts, faces, materials=[diffuse((0.5, 0.5, 0.5)), emission((1, 1, 1), 7.0)])
    ob.data.polygons[1].material_index = 1
    cs = _collect()
    assert len(cs.lights) == 1
    np.testing.assert_allclose(cs.lights.polygon(0)[:, 0].min(), 1.0)
    np.testing.assert_allclose(cs.lights.radiance[0], [7, 7, 7])
    # receiver: faces 0 and 2 only (2 separate quads: 8 vertices, 4 triangles)
    assert len(cs.receivers) == 8 and cs.receiver_triangles.shape == (4, 3)


def test_out_of_range_material_index_uses_the_last_slot(collect_fresh):
    ob = quad("Clamp", materials=[diffuse(), emission((1, 1, 1), 2.0)])
    ob.data.polygons[0].material_index = 5
    assert len(_collect().lights) == 1


def test_non_planar_quad_is_triangulated_and_said_so(collect_fresh):
    add_mesh("Bent", [(0, 0, 0), (1, 0, 0), (1, 1, 0.3), (0, 1, 0)], [(0, 1, 2, 3)],
             materials=[emission((1, 1, 1), 1.0)])
    cs = _collect()
    assert len(cs.lights) == 2 and (cs.lights.counts == 3).all()
    assert any("non-planar" in n for n in cs.notes)


def test_zero_area_face_is_skipped_and_listed(collect_fresh):
    add_mesh("Sliver", [(0, 0, 0), (1, 0, 0), (2, 0, 0), (0, 0, 1), (1, 0, 1), (0, 1, 1)],
             [(0, 1, 2), (3, 4, 5)], materials=[emission((1, 1, 1), 1.0)])
    cs = _collect()
    assert len(cs.lights) == 1
    assert ("Sliver", "face 0 has zero area: skipped") in cs.left_out


def test_modifiers_are_applied(collect_fresh):
    ob = quad("Arrayed", materials=[emission((1, 1, 1), 1.0)])
    mod = ob.modifiers.new("arr", "ARRAY")
    mod.count = 3
    mod.relative_offset_displace = (2.0, 0, 0)
    floor = quad("Floor", half=1.0, materials=[diffuse()], location=(0, 0, -2))
    sub = floor.modifiers.new("sub", "SUBSURF")
    sub.levels = 2
    sub.subdivision_type = "SIMPLE"
    cs = _collect()
    assert len(cs.lights) == 3
    xs = sorted(cs.lights.polygon(i)[:, 0].mean() for i in range(3))
    np.testing.assert_allclose(xs, [0, 2, 4], atol=1e-6)
    assert len(cs.receivers) == 25 and cs.receiver_triangles.shape == (32, 3)


def test_collection_instances_are_collected_with_their_own_transforms(collect_fresh):
    src = bpy.data.collections.new("Src")        # not linked to the scene: only its instances show
    quad("Tile", materials=[emission((1, 1, 1), 1.0)], collection=src)
    for i, x in enumerate((5.0, -5.0)):
        e = bpy.data.objects.new(f"Inst{i}", None)
        e.instance_type, e.instance_collection = "COLLECTION", src
        e.location = (x, 0, 0)
        bpy.context.scene.collection.objects.link(e)
    cs = _collect()
    assert sorted(cs.light_objects) == ["Tile [instance 0]", "Tile [instance 1]"]
    centres = sorted(cs.lights.polygon(i)[:, 0].mean() for i in range(2))
    np.testing.assert_allclose(centres, [-5, 5], atol=1e-6)


def test_geometry_nodes_instances_are_collected(collect_fresh):
    src = quad("Seed", half=0.1, materials=[emission((1, 1, 1), 2.0)])
    src.hide_set(True)                     # only its instances should light
    host = add_mesh("Host", [(0, 0, 0), (1, 0, 0), (2, 0, 0)], [])
    ng = bpy.data.node_groups.new("Scatter", "GeometryNodeTree")
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gin, gout = ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")
    pts = ng.nodes.new("GeometryNodeMeshToPoints")
    inst = ng.nodes.new("GeometryNodeInstanceOnPoints")
    info = ng.nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = src
    ng.links.new(gin.outputs[0], pts.inputs["Mesh"])
    ng.links.new(pts.outputs[0], inst.inputs["Points"])
    ng.links.new(info.outputs["Geometry"], inst.inputs["Instance"])
    ng.links.new(inst.outputs[0], gout.inputs[0])
    host.modifiers.new("gn", "NODES").node_group = ng
    cs = _collect()
    assert len(cs.lights) == 3
    centres = sorted(cs.lights.polygon(i)[:, 0].mean() for i in range(3))
    np.testing.assert_allclose(centres, [0, 1, 2], atol=1e-6)
    assert ("Seed", "hidden") in cs.left_out


def test_negative_scale_keeps_one_sided_front_and_receiver_normals_right(collect_fresh):
    quad("Mirror", materials=[emission((1, 1, 1), 1.0, sides="front")], scale=(1, 1, -1))
    quad("MirrorFloor", materials=[diffuse()], scale=(-1, 1, 1), location=(0, 0, -1))
    cs = _collect()
    # the +Z face normal becomes -Z under z-mirroring; the one-sided light must face -Z
    assert newell(cs.lights.polygon(0))[2] < 0
    # an x-mirrored floor still faces +Z (inverse-transpose), triangles stay CCW about it
    np.testing.assert_allclose(cs.receivers.normals, np.tile([0, 0, 1.0], (4, 1)), atol=1e-7)
    P = cs.receivers.positions
    t = cs.receiver_triangles[0]
    assert np.cross(P[t[1]] - P[t[0]], P[t[2]] - P[t[0]])[2] > 0


@pytest.mark.parametrize("shape", ["SQUARE", "RECTANGLE", "DISK", "ELLIPSE"])
def test_area_light_shapes_power_colour_size_and_scale(collect_fresh, shape):
    area_light("L", shape=shape, size=0.6, size_y=0.3, energy=80.0, color=(1, 0.5, 0.25), location=(0, 0, 2),
               scale=(2, 1.5, 1))
    cs = _collect()
    assert len(cs.lights) == 1 and not cs.lights.two_sided[0]
    V = cs.lights.polygon(0)
    sy = 0.3 if shape in ("RECTANGLE", "ELLIPSE") else 0.6
    true_area = 2 * 0.6 * 1.5 * sy * (math.pi / 4 if shape in ("DISK", "ELLIPSE") else 1.0)
    n = newell(V)
    np.testing.assert_allclose(np.linalg.norm(n), true_area, rtol=1e-6)   # equal-area polygons
    assert n[2] < 0                                                        # emits toward local -Z
    np.testing.assert_allclose(cs.lights.radiance[0], 80 / (math.pi * true_area) * np.array([1, 0.5, 0.25]),
                               rtol=1e-6)
    if shape in ("DISK", "ELLIPSE"):
        assert len(V) == disk_side_count(1e-3)
        # every vertex of the equal-area polygon lies within tolerance x radius of the true ellipse
        a, b = 0.6 * 2 / 2, sy * 1.5 / 2
        r = np.sqrt((V[:, 0] / a) ** 2 + (V[:, 1] / b) ** 2)
        assert np.all(np.abs(r - 1) < 1e-3)
    else:
        assert len(V) == 4


def test_disk_side_count_follows_the_tolerance():
    assert disk_side_count(1e-3) == 60
    assert disk_side_count(1e-2) == 20
    assert disk_side_count(0.1) == 8
    for tol in (1e-2, 1e-3, 1e-4):
        n = disk_side_count(tol)
        assert math.pi ** 2 / (3 * n * n) <= tol and n % 4 == 0


def test_area_light_exposure_temperature_and_unnormalized_power(collect_fresh):
    area_light("Exp", size=1.0, energy=10.0, exposure=2.0, location=(0, 0, 1))
    area_light("Hot", size=1.0, energy=10.0, use_temperature=True, temperature=3000.0, location=(5, 0, 1))
    area_light("Raw", size=0.5, energy=10.0, normalize=False, location=(10, 0, 1))
    cs = _collect()
    by = {cs.light_objects[o]: cs.lights.radiance[i] for i, o in enumerate(cs.light_owner)}
    np.testing.assert_allclose(by["Exp"], [40 / math.pi] * 3)
    tc = np.array(bpy.data.lights["Hot"].temperature_color[:3])
    np.testing.assert_allclose(by["Hot"], 10 / math.pi * tc)
    np.testing.assert_allclose(by["Raw"], [10 / math.pi] * 3)


def test_mirrored_area_light_emits_along_transformed_minus_z(collect_fresh):
    area_light("Up", scale=(1, 1, -1))                  # local -Z maps to world +Z
    area_light("Down", scale=(-1, 1, 1), location=(3, 0, 1))
    cs = _collect()
    by = {cs.light_objects[o]: newell(cs.lights.polygon(i)) for i, o in enumerate(cs.light_owner)}
    assert by["Up"][2] > 0 and by["Down"][2] < 0


def test_non_polygonal_narrow_portal_zero_and_invisible_lights_are_left_out(collect_fresh):
    area_light("Narrow", spread=math.radians(60))
    area_light("Off", energy=0.0)
    area_light("Black", color=(0, 0, 0))
    area_light("Portal").data.cycles.is_portal = True
    area_light("Ghost").visible_diffuse = False
    area_light("Ok")
    cs = _collect()
    r = reasons(cs)
    assert "spread" in r["Narrow"] and r["Off"] == r["Black"] == ZERO_STRENGTH
    assert "portal" in r["Portal"] and "diffuse" in r["Ghost"]
    assert cs.light_objects == ["Ok"]


def test_hidden_disabled_excluded_and_zero_strength_objects_are_counted(collect_fresh):
    quad("Hidden", materials=[emission()]).hide_set(True)
    quad("Disabled", materials=[emission()]).hide_viewport = True
    area_light("HiddenLight").hide_set(True)
    col = bpy.data.collections.new("Excl")
    bpy.context.scene.collection.children.link(col)
    quad("Excluded", materials=[diffuse()], collection=col)
    bpy.context.view_layer.layer_collection.children["Excl"].exclude = True
    col2 = bpy.data.collections.new("HideCol")
    bpy.context.scene.collection.children.link(col2)
    quad("InHidden", materials=[diffuse()], collection=col2)
    bpy.context.view_layer.layer_collection.children["HideCol"].hide_viewport = True
    quad("Dark", materials=[emission(strength=0.0)])
    quad("Visible", materials=[emission()])
    cs = _collect()
    r = reasons(cs)
    assert r["Hidden"] == "hidden" and r["HiddenLight"] == "hidden"
    assert r["Disabled"] == "disabled in viewports"
    assert "excluded" in r["Excluded"] and r["InHidden"] == "in a hidden collection"
    assert r["Dark"] == ZERO_STRENGTH
    assert cs.light_objects == ["Visible"] and len(cs.left_out) == 6
    # the lights-only path lists what could light: not the hidden diffuse quads
    _, _, objs, left, _, _ = collect_lights(bpy.context.evaluated_depsgraph_get())
    assert objs == ["Visible"]
    assert sorted(n for n, _ in left) == ["Dark", "Disabled", "Hidden", "HiddenLight"]


def test_split_normals_smooth_keeps_vertices_hard_edges_split(collect_fresh):
    verts = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (1, 0, 1), (1, 1, 1)]
    faces = [(0, 1, 2, 3), (1, 4, 5, 2)]        # two quads folded 90 degrees along x = 1
    smooth = add_mesh("Smooth", verts, faces, materials=[diffuse()], smooth=True)
    cs = _collect()
    assert len(cs.receivers) == 6
    shared = np.isclose(cs.receivers.positions[:, 0], 1) & np.isclose(cs.receivers.positions[:, 2], 0)
    np.testing.assert_allclose(cs.receivers.normals[shared], np.tile([-1 / 2 ** .5, 0, 1 / 2 ** .5], (2, 1)),
                               atol=1e-6)
    smooth.data.shade_flat()
    cs = _collect()
    assert len(cs.receivers) == 8                # the fold vertices split
    assert set(map(tuple, np.round(cs.receivers.normals, 6))) == {(0, 0, 1), (-1, 0, 0)}
    assert cs.receiver_triangles.shape == (4, 3) and cs.receiver_triangles.max() == 7
    # a sharp edge on a smooth mesh splits too (Blender's corner normals)
    bpy.data.objects.remove(smooth)
    ob = add_mesh("Sharp", verts, faces, materials=[diffuse()], smooth=True)
    ob.data.edges.foreach_set("use_edge_sharp", [e.vertices[0] in (1, 2) and e.vertices[1] in (1, 2)
                                                 for e in ob.data.edges])
    ob.data.update()
    assert len(_collect().receivers) == 8


def test_receiver_normals_use_the_inverse_transpose(collect_fresh):
    # a 45-degree slope stretched 3x in x: the world normal is not the transformed normal
    add_mesh("Slope", [(0, 0, 0), (1, 0, 1), (1, 1, 1), (0, 1, 0)], [(0, 1, 2, 3)], materials=[diffuse()],
             scale=(3, 1, 1))
    cs = _collect()
    expected = np.array([-1 / 3, 0, 1])
    np.testing.assert_allclose(cs.receivers.normals[0], expected / np.linalg.norm(expected), atol=1e-6)


def test_receiver_albedo_defaults_and_base_colours(collect_fresh):
    quad("Bare", location=(0, 0, 0))
    quad("Diff", materials=[diffuse((0.1, 0.2, 0.3))], location=(3, 0, 0))
    quad("Prin", materials=[principled(base=(0.6, 0.5, 0.4))[0]], location=(6, 0, 0))
    cs = _collect()
    alb = {n: cs.receivers.albedo[f:f + c] for n, f, c in cs.receiver_objects}
    np.testing.assert_allclose(alb["Bare"], 0.8)
    np.testing.assert_allclose(alb["Diff"], np.tile([0.1, 0.2, 0.3], (4, 1)), rtol=1e-6)
    np.testing.assert_allclose(alb["Prin"], np.tile([0.6, 0.5, 0.4], (4, 1)), rtol=1e-6)
    assert any("default surface" in n for n in cs.notes)


def test_textured_base_colour_is_sampled_per_vertex_in_linear_rgb(collect_fresh):
    img = bpy.data.images.new("Checker", 2, 1)                 # byte, sRGB: left red-ish, right grey
    img.pixels.foreach_set(np.array([1.0, 0.5, 0.0, 1.0, 0.5, 0.5, 0.5, 1.0], dtype=np.float32))
    m, nt, out = material_tree("Tex")
    d = nt.nodes.new("ShaderNodeBsdfDiffuse")
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    nt.links.new(tex.outputs["Color"], d.inputs["Color"])
    nt.links.new(d.outputs[0], out.inputs["Surface"])
    ob = add_mesh("Tile", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], [(0, 1, 2, 3)], materials=[m])
    uv = ob.data.uv_layers.new(name="UVMap")
    uv.uv.foreach_set("vector", [0.2, 0.5, 0.8, 0.5, 0.8, 0.5, 0.2, 0.5])   # x < 0.5 samples the left texel
    cs = _collect()
    srgb = lambda c: ((c + 0.055) / 1.055) ** 2.4 if c > 0.04045 else c / 12.92   # noqa: E731
    stored = np.array(img.pixels[:]).reshape(1, 2, 4)[0, :, :3]   # bytes round the values we set
    left, right = [np.array([srgb(c) for c in px]) for px in stored]
    A = cs.receivers.albedo
    x = cs.receivers.positions[:, 0]
    np.testing.assert_allclose(A[x < 0.5], np.tile(left, (2, 1)), atol=1e-6)
    np.testing.assert_allclose(A[x > 0.5], np.tile(right, (2, 1)), atol=1e-6)
    assert any("textured" in n for n in cs.notes)


def test_textured_emission_uses_the_image_mean_and_says_so(collect_fresh):
    img = bpy.data.images.new("Glow", 2, 2, float_buffer=True)
    img.pixels.foreach_set(np.array([1, 0, 0, 1, 0, 1, 0, 1, 0, 0, 1, 1, 1, 1, 1, 1], dtype=np.float32))
    m, nt, out = material_tree("TexEmit")
    e = nt.nodes.new("ShaderNodeEmission")
    e.inputs["Strength"].default_value = 2.0
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    nt.links.new(tex.outputs["Color"], e.inputs["Color"])
    nt.links.new(e.outputs[0], out.inputs["Surface"])
    quad("Sign", materials=[m])
    cs = _collect()
    np.testing.assert_allclose(cs.lights.radiance[0], [1.0, 1.0, 1.0])   # mean (0.5, 0.5, 0.5) x 2
    assert any("'Sign'" in n and "average colour" in n for n in cs.notes)


def test_keys_separate_light_changes_from_receiver_changes(collect_fresh):
    quad("Floor", half=1.0, materials=[diffuse()])
    light = area_light("L")
    a = _collect()
    light.location.x += 0.1
    b = _collect()
    assert a.receiver_key == b.receiver_key and a.light_key != b.light_key
    bpy.data.objects["Floor"].location.z -= 0.1
    c = _collect()
    assert c.receiver_key != b.receiver_key and c.light_key == b.light_key
    light.data.color = (1, 0, 0)
    assert _collect().light_key != c.light_key


def test_collect_lights_matches_collect_scene(collect_fresh):
    quad("Floor", half=1.0, materials=[diffuse()])
    quad("Panel", materials=[emission((1, 0.5, 0.5), 2.0)], location=(0, 0, 2))
    area_light("A")
    other_light("P", "POINT")
    area_light("S", spread=math.radians(60))
    cs = _collect()
    lights, owner, objs, left, _, _ = collect_lights(bpy.context.evaluated_depsgraph_get())
    np.testing.assert_array_equal(lights.vertices, cs.lights.vertices)
    np.testing.assert_array_equal(lights.radiance, cs.lights.radiance)
    np.testing.assert_array_equal(lights.spheres.centres, cs.lights.spheres.centres)
    np.testing.assert_array_equal(lights.spheres.radiance, cs.lights.spheres.radiance)
    assert len(cs.lights.spheres) == 1
    np.testing.assert_array_equal(owner, cs.light_owner)
    assert objs == cs.light_objects and [w[0] for w in left] == ["S"] and "spread" in left[0][1]


def test_a_polygon_the_lightset_refuses_names_the_object_and_face(collect_fresh, monkeypatch):
    quad("Good", materials=[emission()])
    quad("Evil", materials=[emission()], location=(3, 0, 0))
    from shgrad_addon.blender import collect as mod
    real = mod.LightSet.from_polygons

    def refuse(verts, counts, rad, two, **kw):
        if len(counts) == 2:
            raise InvalidInputError("polygon 1 is not planar: vertex 2 lies 1 off its plane")
        return real(verts, counts, rad, two, **kw)
    monkeypatch.setattr(mod.LightSet, "from_polygons", staticmethod(refuse))
    with pytest.raises(InvalidInputError, match=r"object '(Good|Evil)' face 0: polygon 1 is not planar"):
        _collect()


def test_a_million_vertex_mesh_collects_in_about_a_second(collect_fresh):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=999, y_subdivisions=999, size=10)
    grid = bpy.context.object
    assert len(grid.data.vertices) == 1_000_000
    grid.data.materials.append(diffuse())
    area_light("L", location=(0, 0, 3))
    t = time.perf_counter()
    cs = _collect()
    elapsed = time.perf_counter() - t
    print(f"\ncollect of a 1 M-vertex flat grid (shaded flat, coplanar): {elapsed:.2f} s")
    assert len(cs.receivers) == 1_000_000 and cs.receiver_triangles.shape == (2 * 999 * 999, 3)
    assert elapsed < 6.0


# --------------------------------------------------------------------------- Cycles pins

RES = 24
SPP = 256


def _cycles_scene(floor_color=(0.7, 0.5, 0.3)):
    """A 2 x 2 m diffuse floor at z = 0 seen straight down by an orthographic camera
    (pixel (row, col) covers x = -1 + (col + [0,1]) 2/RES, y = 1 - (row + [0,1]) 2/RES)."""
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    c = sc.cycles
    c.device, c.samples, c.seed, c.use_animated_seed = "CPU", SPP, 7, False
    c.use_adaptive_sampling = c.use_denoising = False
    for a in ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces", "volume_bounces",
              "transparent_max_bounces"):
        setattr(c, a, 0)
    c.caustics_reflective = c.caustics_refractive = False
    c.pixel_filter_type, c.filter_width = "BOX", 1.0
    sc.view_settings.view_transform = "Standard"
    sc.render.resolution_x = sc.render.resolution_y = RES
    sc.render.resolution_percentage = 100
    sc.render.image_settings.file_format = "OPEN_EXR"
    sc.world = None
    cam = bpy.data.cameras.new("Cam")
    cam.type, cam.ortho_scale, cam.clip_end = "ORTHO", 2.0, 100.0
    co = bpy.data.objects.new("Cam", cam)
    co.location = (0, 0, 10)
    sc.collection.objects.link(co)
    sc.camera = co
    floor = quad("Floor", half=1.0, materials=[diffuse(floor_color, name="FloorMat")])
    floor.visible_shadow = False
    return sc


def _render(sc, tmp_path):
    path = str(tmp_path / "render.exr")
    sc.render.filepath = path
    bpy.ops.render.render(write_still=True)
    return oiio.ImageBuf(path).get_pixels(oiio.FLOAT)[..., :3].astype(np.float64)   # rows top-down


def _floor_from_collected(cs, sub=3):
    """Floor radiance per pixel (box-filtered with sub x sub points) from the collected lights
    and the collected floor albedo: albedo / pi * sum_lights L E_unit."""
    s = (np.arange(sub) + 0.5) / sub
    c = np.arange(RES)
    xs = -1 + (c[:, None] + s[None, :]).ravel() * 2 / RES
    ys = 1 - (c[:, None] + s[None, :]).ravel() * 2 / RES
    Y, X = np.meshgrid(ys, xs, indexing="ij")
    P = np.stack([X, Y, np.zeros_like(X)], -1).reshape(-1, 3)
    N = np.tile([0.0, 0.0, 1.0], (len(P), 1))
    E = np.zeros((len(P), 3))
    for i in range(len(cs.lights)):
        E += polygon_irradiance(P, N, cs.lights.polygon(i), one_sided=not cs.lights.two_sided[i])[:, None] \
            * cs.lights.radiance[i][None, :]
    E = E.reshape(RES, sub, RES, sub, 3).mean(axis=(1, 3))
    name, first, count = next(r for r in cs.receiver_objects if r[0] == "Floor")
    albedo = cs.receivers.albedo[first]
    return albedo / np.pi * E


def _assert_matches(render, predicted, mean_tol=1e-3, pixel_tol=0.02):
    lit = predicted[..., 1] > 0.05 * predicted[..., 1].max()
    assert lit.sum() > 100
    ratio = render[lit].mean(axis=0) / predicted[lit].mean(axis=0)
    per_pixel = np.abs(render[lit] / predicted[lit] - 1)
    assert np.all(np.abs(ratio - 1) < mean_tol), f"Cycles / collected mean ratio {ratio}"
    assert np.percentile(per_pixel, 95) < pixel_tol, f"95th percentile pixel error {np.percentile(per_pixel, 95)}"
    return ratio


AREA_CASES = {
    "square": dict(shape="SQUARE", size=0.5, energy=100.0, location=(0.1, -0.05, 1.0), rotation=(0.3, 0, 0)),
    "rectangle": dict(shape="RECTANGLE", size=0.6, size_y=0.3, energy=40.0, color=(1, 0.5, 0.2),
                      location=(0, 0.1, 0.8), scale=(1.5, 1, 1), rotation=(0, 0.2, 0.5)),
    "disk": dict(shape="DISK", size=0.8, energy=60.0, location=(0, 0, 0.7)),
    "ellipse": dict(shape="ELLIPSE", size=0.8, size_y=0.4, energy=60.0, color=(0.3, 0.6, 1.0),
                    location=(-0.1, 0, 0.6), rotation=(0, 0, 0.7)),
    # mirrored in Z and turned over: the transformed -Z points down again; a rule based on
    # the X and Y axes (cross product) would emit upward and leave the floor black
    "mirrored": dict(shape="SQUARE", size=0.5, energy=50.0, location=(0, 0, 1.0), scale=(1, 1, -1),
                     rotation=(math.pi, 0, 0)),
    "unnormalized": dict(shape="SQUARE", size=0.5, energy=10.0, location=(0, 0, 1.0), normalize=False,
                         exposure=1.0),
}


@pytest.mark.parametrize("case", list(AREA_CASES))
def test_cycles_area_light(collect_fresh, tmp_path, case):
    sc = _cycles_scene()
    area_light("Area", **AREA_CASES[case])
    cs = _collect()
    assert cs.light_objects == ["Area"]
    _assert_matches(_render(sc, tmp_path), _floor_from_collected(cs))


MESH_CASES = {
    # a quad at 1 m whose face normal points away from the floor: still lights it (two-sided)
    "emission_facing_away": (lambda: emission((1, 0.5, 0.25), 3.0), False),
    "emission_facing_floor": (lambda: emission((1, 0.5, 0.25), 3.0), True),
    "principled_emission": (lambda: principled(base=(0, 0, 0), emit=(0.2, 1.0, 0.5), strength=5.0)[0], False),
    "one_sided_facing_floor": (lambda: emission((1, 1, 1), 2.0, sides="front"), True),
    "back_only_facing_away": (lambda: emission((1, 1, 1), 2.0, sides="back"), False),
}


@pytest.mark.parametrize("case", list(MESH_CASES))
def test_cycles_emissive_mesh(collect_fresh, tmp_path, case):
    make, toward_floor = MESH_CASES[case]
    sc = _cycles_scene()
    ob = quad("Panel", center=(0.1, 0, 1.0), half=0.3, up=not toward_floor, materials=[make()])
    ob.visible_camera = False
    cs = _collect()
    assert cs.light_objects == ["Panel"]
    _assert_matches(_render(sc, tmp_path), _floor_from_collected(cs))


def test_cycles_one_sided_mesh_facing_away_gives_black(collect_fresh, tmp_path):
    sc = _cycles_scene()
    ob = quad("Panel", center=(0, 0, 1.0), half=0.3, up=True, materials=[emission((1, 1, 1), 2.0, sides="front")])
    ob.visible_camera = False
    cs = _collect()
    assert np.all(_floor_from_collected(cs) == 0)
    assert _render(sc, tmp_path).max() < 1e-6


def test_cycles_mirrored_one_sided_mesh(collect_fresh, tmp_path):
    # face normal +Z, object mirrored in Z: Cycles' front side faces the floor
    sc = _cycles_scene()
    ob = quad("Panel", center=(0, 0, -1.0), half=0.3, up=True, scale=(1, 1, -1),
              materials=[emission((1, 1, 1), 2.0, sides="front")])
    ob.visible_camera = False
    cs = _collect()
    assert newell(cs.lights.polygon(0))[2] < 0
    _assert_matches(_render(sc, tmp_path), _floor_from_collected(cs))


def test_cycles_emission_sampling_front_still_lights_behind(collect_fresh, tmp_path):
    # why collect ignores emission_sampling: with 'FRONT' the back side still lights the floor
    sc = _cycles_scene()
    m = emission((1, 1, 1), 2.0)
    m.cycles.emission_sampling = "FRONT"
    ob = quad("Panel", center=(0, 0, 1.0), half=0.3, up=True, materials=[m])
    ob.visible_camera = False
    sc.cycles.samples = 1024     # only BSDF rays find the back side: noisier
    cs = _collect()
    _assert_matches(_render(sc, tmp_path), _floor_from_collected(cs), mean_tol=0.02, pixel_tol=0.25)


def test_emitting_faces_occlude_as_geometry_and_area_lights_do_not(collect_fresh):
    """Cycles: an emissive mesh face stops other lights' shadow rays, unless its object's Ray
    Visibility > Shadow is off; a Light object stops none (LightSet.occludes)."""
    quad("Panel", (0, 0, 1), materials=[emission(strength=3.0)])
    hidden = quad("Unseen", (2, 0, 1), materials=[emission(strength=3.0)])
    hidden.visible_shadow = False
    area_light("Area", location=(0, 2, 1))
    cs = _collect()
    occ = {cs.light_objects[o]: bool(f) for o, f in zip(cs.light_owner, cs.lights.occludes)}
    assert occ == {"Panel": True, "Unseen": False, "Area": False}
    assert len(cs.lights.lamps()) == 2    # (the Area light and the face that hides nothing)
