"""Coarse scenes, built the way artists build them (issue 16).

Every builder starts from an empty file (_cycles_scenes.reset()), builds its
scene with ordinary operators and materials -- bpy.ops.mesh.primitive_plane_add /
primitive_cube_add / primitive_uv_sphere_add, Principled BSDF materials, Area
lights from bpy.data.lights.new(type='AREA'), emissive meshes through an
Emission shader or Principled emission -- sets a scene camera that the
receivers fill most of, a small output resolution, and returns a small dict:

  name        the scene's name (a key of SCENES)
  camera      the camera object's name
  resolution  (width, height) in pixels
  description one line: what the scene is

The scene is then ready to render or to save as a .blend (nothing else is
left selected or in edit mode). The receivers are what the artist made: a
floor of 4 vertices, single-quad walls, Blender's primitives; the preview is
asked to match Cycles on them all the same.

Scenes (SCENES maps name -> builder):

  floor_lights             an 8 m plane floor (4 vertices) under two emissive quads
                           (Emission shader) and a rectangle and a disk Area light,
                           all facing down 1-2 m up; diffuse Principled (Specular IOR
                           Level 0, base colour 0.8)
  floor_lights_subdivided  the same, the floor subdivided 100 x 100 (10201 vertices):
                           the dense reference of floor_lights
  cornell_box_in           the Cornell box from Cornell's published data (mm -> m):
                           one quad per wall, the two blocks as cubes, the light a
                           one-sided emissive quad 1 mm under the ceiling; wall normals
                           point into the box; camera at the open front
  cornell_box_out          the same with every wall's normals pointing out of the box
                           (as imported or mirrored models have them)
  default_like             Blender's default-like scene: a 10 m plane, the default cube
                           on it, one 800 W Area light; default Principled materials
                           (Specular IOR Level 0.5, roughness 0.5): the dielectric
                           specular shows (reported, not asserted)
  point_lights             the 8 m plane floor and a cube under three point lights (Soft
                           Falloff radius 0.1 m, a true sphere of 0.3 m, radius 0)
  factory_default          Blender's factory startup scene (cube, point light, camera, grey world)
  sun_floor                the plane floor and the cube under a sun (default angle)
  spot_lights              the plane floor and the cube under two spots (default blend; hard, scaled)
  point_lights_nodes       point_lights with two lights' Emission nodes (colour, strength 2.5) on
  world_floor              the plane floor and the cube under a constant world and an Area light
  hdri_floor               the plane floor and the cube under an environment-textured world
  room                     an interior of single quads (floor, four walls, ceiling, normals
                           inward), a UV sphere and a cube on the floor, a rectangle Area
                           light under the ceiling, a disk Area light near a wall, two
                           emissive strips (Principled emission: lights *and* receivers)
                           on two walls; diffuse Principled

Cornell box coordinates: Cornell's data is in mm with y up, the light at
y = 548.8 and the open front at z = 0. Here Blender x = (278 - x_c) / 1000,
y = z_c / 1000, z = y_c / 1000 (a rotation: the red wall stays on the
camera's left). The walls are made axis-aligned (556 x 559.2 x 548.8 mm):
the published floor and left wall are a few mm off square and the left wall
is not planar, which would test non-planar quads, not coarse meshes. The
light, the blocks and the camera are Cornell's (the blocks as rotated cubes
of their measured footprints and heights).
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import bpy
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _cycles_scenes as S  # noqa: E402
from bpy_helpers import material_tree  # noqa: E402

reset = S.reset
area_light = S.area_light


# --------------------------------------------------------------------------- building blocks

def principled(name, color=(0.8, 0.8, 0.8), specular=0.0, roughness=0.5, emission=None, strength=0.0,
               metallic=0.0):
    """A Principled BSDF material as the material panel makes it (its defaults: roughness 0.5,
    IOR 1.5), with Specular IOR Level `specular` (0 = diffuse only; 0.5 is Blender's default)
    and, optionally, Emission Color `emission` x Emission Strength `strength`."""
    m = bpy.data.materials.new(name)
    if m.node_tree is None:          # Blender 4.2: a new material has no nodes until use_nodes
        m.use_nodes = True
    nt = m.node_tree
    p = next((n for n in nt.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"), None)
    if p is None:                    # a material without the default tree: build it
        m, nt, out = material_tree(name)
        p = nt.nodes.new("ShaderNodeBsdfPrincipled")
        nt.links.new(p.outputs[0], out.inputs["Surface"])
    p.inputs["Base Color"].default_value = (*color, 1)
    p.inputs["Specular IOR Level"].default_value = specular
    p.inputs["Roughness"].default_value = roughness
    p.inputs["Metallic"].default_value = metallic
    if emission is not None:
        p.inputs["Emission Color"].default_value = (*emission, 1)
        p.inputs["Emission Strength"].default_value = strength
    return m


def emission(color=(1, 1, 1), strength=1.0, front_only=False, name="Emit"):
    """An Emission shader material (two-sided in Cycles), or front side only (Mix by Backfacing,
    with the FRONT emission-sampling hint)."""
    m = S.emission(color, strength, front_only=front_only, name=name)
    if front_only:
        m.cycles.emission_sampling = "FRONT"
    return m


def _active(name, material):
    ob = bpy.context.active_object
    ob.name = ob.data.name = name
    if material is not None:
        ob.data.materials.append(material)
    return ob


def plane(name, material, size=2.0, location=(0, 0, 0), rotation=(0, 0, 0), scale=(1, 1, 1)):
    """bpy.ops.mesh.primitive_plane_add: one quad (4 vertices), normal = the object's local +Z."""
    bpy.ops.mesh.primitive_plane_add(size=size, location=location, rotation=rotation)
    ob = _active(name, material)
    ob.scale = scale
    return ob


def cube(name, material, size=2.0, location=(0, 0, 0), rotation=(0, 0, 0), scale=(1, 1, 1)):
    """bpy.ops.mesh.primitive_cube_add: 6 quads, 8 vertices, flat shaded."""
    bpy.ops.mesh.primitive_cube_add(size=size, location=location, rotation=rotation)
    ob = _active(name, material)
    ob.scale = scale
    return ob


def uv_sphere(name, material, radius=1.0, location=(0, 0, 0), smooth=True):
    """bpy.ops.mesh.primitive_uv_sphere_add with its defaults (32 segments, 16 rings)."""
    bpy.ops.mesh.primitive_uv_sphere_add(radius=radius, location=location)
    ob = _active(name, material)
    if smooth:
        bpy.ops.object.shade_smooth()
    return ob


def subdivide(ob, cuts):
    """Edit mode > Subdivide with `cuts` cuts on every edge (a quad becomes (cuts+1)^2 quads)."""
    bpy.ops.object.select_all(action="DESELECT")
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.mesh.subdivide(number_cuts=cuts)
    bpy.ops.object.mode_set(mode="OBJECT")
    return ob


def flip_normals(ob):
    """Edit mode > Mesh > Normals > Flip on the whole mesh (the faces' winding reversed)."""
    ob.data.flip_normals()
    ob.data.update()
    return ob


def camera(location, target, resolution, lens=35.0, up=(0, 0, 1), sensor=36.0, clip=(0.05, 100.0)):
    """A perspective scene camera at `location` looking at `target`, `resolution` = (w, h) px."""
    ob = S.camera(location, target, 8, lens=lens, clip=clip, up=up)
    ob.data.sensor_width = sensor
    r = bpy.context.scene.render
    r.resolution_x, r.resolution_y = resolution
    r.resolution_percentage = 100
    return ob


def _finish(name, cam, description):
    bpy.ops.object.select_all(action="DESELECT")
    sc = bpy.context.scene
    return dict(name=name, camera=cam.name, resolution=(sc.render.resolution_x, sc.render.resolution_y),
                description=description)


# --------------------------------------------------------------------------- the scenes

FLOOR_RES = (96, 72)


def floor_lights(subdivisions=0, resolution=FLOOR_RES, name="floor_lights"):
    """An 8 m plane floor under four downward lights 1-2 m up (see the module docstring)."""
    reset()
    fl = plane("Floor", principled("Floor", (0.8, 0.8, 0.8), specular=0.0), size=8.0)
    if subdivisions:
        subdivide(fl, subdivisions - 1)
    down = (math.pi, 0.0, 0.0)      # a plane turned over: its normal -Z
    plane("Panel A", emission((1.0, 0.9, 0.75), 6.0, name="Panel A"), size=1.0, location=(-1.8, 1.2, 1.2),
          rotation=down, scale=(0.7, 0.45, 1))
    plane("Panel B", emission((0.7, 0.85, 1.0), 4.0, name="Panel B"), size=0.5, location=(2.0, 1.8, 1.8),
          rotation=(math.pi, 0.0, 0.4))
    area_light("Rect", "RECTANGLE", 1.2, 250.0, (1.6, -1.4, 1.5), size_y=0.4, rotation=(0, 0, 0.3))   # faces -Z
    area_light("Disk", "DISK", 0.8, 120.0, (-1.7, -1.6, 1.0), color=(1.0, 0.8, 0.6))
    cam = camera((0.0, -4.2, 7.6), (0.0, 0.3, 0.0), resolution, lens=44.0)
    mesh_text = f"{subdivisions} x {subdivisions} quads" if subdivisions else "4 vertices"
    return _finish(name, cam, f"8 m plane floor ({mesh_text}), 2 emissive quads + rectangle and disk Area lights")


def floor_lights_subdivided(resolution=FLOOR_RES):
    return floor_lights(subdivisions=100, resolution=resolution, name="floor_lights_subdivided")


# Cornell's published data (mm, y up): https://www.graphics.cornell.edu/online/box/data.html
CORNELL_BOX = (556.0, 548.8, 559.2)        # x (width), y (height), z (depth) of the room
CORNELL_LIGHT = ((343.0, 227.0), (213.0, 332.0), 548.8)    # x/z corners, height
CORNELL_SHORT = [(130.0, 65.0), (82.0, 225.0), (240.0, 272.0), (290.0, 114.0)], 165.0
CORNELL_TALL = [(423.0, 247.0), (265.0, 296.0), (314.0, 456.0), (472.0, 406.0)], 330.0
CORNELL_CAMERA = dict(eye=(278.0, 273.0, -800.0), lens=35.0, sensor=25.0)
CORNELL_WHITE, CORNELL_RED, CORNELL_GREEN = (0.725, 0.71, 0.68), (0.63, 0.065, 0.05), (0.14, 0.45, 0.091)
CORNELL_RES = (64, 64)


def _cornell(x, z, y=0.0):
    """Cornell (x, y, z) in mm -> Blender world metres (z up, the front opening at y = 0)."""
    return ((278.0 - x) / 1000.0, z / 1000.0, y / 1000.0)


def _block(name, material, footprint, height):
    """A cube scaled and turned to a Cornell block's measured footprint (4 x/z corners) and height."""
    p = np.array([_cornell(x, z)[:2] for x, z in footprint])
    c = p.mean(axis=0)
    e1, e2 = p[1] - p[0], p[3] - p[0]
    angle = math.atan2(e2[1], e2[0])
    cube(name, material, size=1.0, location=(c[0], c[1], height / 2000.0), rotation=(0, 0, angle),
         scale=(np.linalg.norm(e2), np.linalg.norm(e1), height / 1000.0))


def cornell_box(normals_in=True, resolution=CORNELL_RES):
    reset()
    W, H, D = (v / 1000.0 for v in CORNELL_BOX)
    white = principled("White", CORNELL_WHITE)
    red = principled("Red", CORNELL_RED)
    green = principled("Green", CORNELL_GREEN)
    # primitive planes (normal local +Z) turned so that their normals point into the box
    h = math.pi / 2
    walls = [
        plane("Floor", white, 1.0, (0, D / 2, 0), (0, 0, 0), (W, D, 1)),                 # +Z
        plane("Ceiling", white, 1.0, (0, D / 2, H), (math.pi, 0, 0), (W, D, 1)),         # -Z
        plane("Back", white, 1.0, (0, D, H / 2), (h, 0, 0), (W, H, 1)),                  # -Y
        plane("Left", red, 1.0, (-W / 2, D / 2, H / 2), (0, h, 0), (H, D, 1)),           # +X (red, camera's left)
        plane("Right", green, 1.0, (W / 2, D / 2, H / 2), (0, -h, 0), (H, D, 1)),        # -X
    ]
    if not normals_in:
        for w in walls:
            flip_normals(w)
    _block("Short block", white, *CORNELL_SHORT)
    _block("Tall block", white, *CORNELL_TALL)
    (x0, z0), (x1, z1), y = CORNELL_LIGHT
    a, b = _cornell(x0, z0), _cornell(x1, z1)
    # one-sided emitter 1 mm under the ceiling, front side down (a plane turned over)
    plane("Light", emission((1.0, 0.85, 0.6), 40.0, front_only=True, name="Light"), 1.0,
          ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2, y / 1000.0 - 0.001), (math.pi, 0, 0),
          (abs(b[0] - a[0]), abs(b[1] - a[1]), 1))
    ex, ey, ez = CORNELL_CAMERA["eye"]
    eye = _cornell(ex, ez, ey)
    cam = camera(eye, (eye[0], eye[1] + 1.0, eye[2]), resolution, lens=CORNELL_CAMERA["lens"],
                 sensor=CORNELL_CAMERA["sensor"])
    name = "cornell_box_in" if normals_in else "cornell_box_out"
    return _finish(name, cam, "Cornell box, one quad per wall, wall normals "
                              + ("into the box" if normals_in else "out of the box (flipped)"))


def cornell_box_in(resolution=CORNELL_RES):
    return cornell_box(True, resolution)


def cornell_box_out(resolution=CORNELL_RES):
    return cornell_box(False, resolution)


def default_like(resolution=FLOOR_RES):
    """Blender's start-up scene, near enough: a 10 m plane, the 2 m default cube on it, one Area light
    and the default camera; default Principled materials (specular 0.5, roughness 0.5)."""
    reset()
    plane("Plane", principled("Material", specular=0.5), size=10.0)
    cube("Cube", principled("Material.001", specular=0.5), size=2.0, location=(0, 0, 1.0))
    area_light("Area", "SQUARE", 1.5, 800.0, (2.2, -1.6, 4.2), rotation=(math.radians(20), math.radians(25), 0))
    cam = camera((7.3589, -6.9258, 4.9583), (0.0, 0.0, 0.6), resolution, lens=50.0)   # the default camera's place
    return _finish("default_like", cam, "10 m plane + default cube + one 800 W Area light, default Principled")


def materials(resolution=FLOOR_RES):
    """Issue 20's mix, one of each kind: a diffuse floor (Specular IOR Level 0), a gold sphere
    (Metallic 1, roughness 0.5), a plastic sphere (Principled as the panel makes it) and one
    Area light; what a breakdown of the error by material kind needs."""
    reset()
    plane("Floor", principled("Floor", (0.6, 0.6, 0.6)), size=6.0)
    uv_sphere("Gold", principled("Gold", (1.0, 0.77, 0.34), roughness=0.5, metallic=1.0), radius=0.6,
              location=(-0.8, 0.0, 0.6))
    uv_sphere("Plastic", principled("Plastic", (0.2, 0.35, 0.8), specular=0.5), radius=0.6,
              location=(0.8, 0.2, 0.6))
    area_light("Key", "SQUARE", 1.5, 600.0, (1.5, -1.8, 3.2), rotation=(math.radians(30), math.radians(20), 0))
    cam = camera((0.0, -5.0, 2.4), (0.0, 0.0, 0.5), resolution, lens=40.0)
    return _finish("materials", cam, "diffuse floor, gold and plastic spheres, one Area light")


def metals(resolution=FLOOR_RES):
    """Issue 20's scene as its reporter made it: a brushed-metal floor (Principled, Metallic 1,
    roughness 0.35), a gold sphere (Metallic 1, roughness 0.5), a plastic sphere (Principled as
    the panel makes it), a rectangle Area light and an emissive panel, all with the materials'
    default Multiscatter GGX."""
    reset()
    plane("Floor", principled("Brushed metal", (0.7, 0.7, 0.72), roughness=0.35, metallic=1.0), size=6.0)
    uv_sphere("Gold", principled("Gold", (1.0, 0.77, 0.34), roughness=0.5, metallic=1.0), radius=0.6,
              location=(-0.8, 0.0, 0.6))
    uv_sphere("Plastic", principled("Plastic", (0.2, 0.35, 0.8), specular=0.5), radius=0.6,
              location=(0.8, 0.2, 0.6))
    area_light("Key", "RECTANGLE", 1.5, 500.0, (1.5, -1.8, 3.2), size_y=0.8,
               rotation=(math.radians(30), math.radians(20), 0))
    plane("Panel", emission((1.0, 0.95, 0.9), 8.0, name="Panel"), size=1.0, location=(-1.5, 1.5, 2.2),
          rotation=(math.radians(150), 0.0, 0.0), scale=(0.8, 0.5, 1))
    cam = camera((0.0, -5.0, 2.4), (0.0, 0.0, 0.5), resolution, lens=40.0)
    return _finish("metals", cam, "brushed-metal floor, gold and plastic spheres, an Area light and an "
                                  "emissive panel")


ROOM = (5.0, 4.0, 2.8)          # x, y, z extents (m); the floor's centre at the origin
ROOM_RES = (96, 72)


def room(resolution=ROOM_RES):
    reset()
    X, Y, Z = ROOM
    wall = principled("Wall", (0.75, 0.72, 0.68))
    h = math.pi / 2
    plane("Floor", principled("Floor", (0.55, 0.45, 0.35)), 1.0, (0, 0, 0), (0, 0, 0), (X, Y, 1))     # +Z
    plane("Ceiling", wall, 1.0, (0, 0, Z), (math.pi, 0, 0), (X, Y, 1))                              # -Z
    plane("Wall N", wall, 1.0, (0, Y / 2, Z / 2), (h, 0, 0), (X, Z, 1))                               # -Y
    plane("Wall S", wall, 1.0, (0, -Y / 2, Z / 2), (-h, 0, 0), (X, Z, 1))                             # +Y
    plane("Wall W", principled("Wall W", (0.35, 0.5, 0.7)), 1.0, (-X / 2, 0, Z / 2), (0, h, 0), (Z, Y, 1))   # +X
    plane("Wall E", wall, 1.0, (X / 2, 0, Z / 2), (0, -h, 0), (Z, Y, 1))                              # -X
    uv_sphere("Sphere", principled("Sphere", (0.8, 0.3, 0.2)), radius=0.45, location=(-0.7, 0.6, 0.45))
    cube("Box", principled("Box", (0.3, 0.6, 0.35)), size=0.7, location=(1.0, 0.9, 0.35), rotation=(0, 0, 0.5))
    # lights: a ceiling panel (faces -Z), a disk near the west wall turned toward the room,
    # two emissive strips 2 cm off the north and east walls facing into the room
    area_light("Ceiling panel", "RECTANGLE", 1.4, 400.0, (0.2, 0.1, Z - 0.02), size_y=0.6)
    area_light("Wall disk", "DISK", 0.5, 90.0, (-X / 2 + 0.4, -0.8, 1.7), rotation=(0, -1.1, 0),
               color=(1.0, 0.75, 0.5))
    strip = principled("Strip", (0.8, 0.8, 0.8), emission=(1.0, 0.95, 0.85), strength=8.0)
    plane("Strip N", strip, 1.0, (-0.6, Y / 2 - 0.02, 2.1), (h, 0, 0), (1.6, 0.08, 1))
    plane("Strip E", strip, 1.0, (X / 2 - 0.02, 0.4, 1.2), (0, -h, 0), (0.08, 1.4, 1))
    cam = camera((-0.4, -Y / 2 + 0.3, 1.5), (0.5, 0.8, 0.8), resolution, lens=16.0)
    return _finish("room", cam, "single-quad room, sphere + cube, ceiling + disk Area lights, 2 emissive strips")


def bulbs_room(resolution=ROOM_RES):
    """The single-quad room with its furniture lit by Blender point lights as a user places
    bulbs: a wall sconce 5 cm off the east wall (radius 0.05), a ceiling bulb 10 cm under the
    ceiling (the default radius 0.1) and a floor lamp's bulb 30 cm off the north wall, Soft
    Falloff on (the default)."""
    reset()
    X, Y, Z = ROOM
    wall = principled("Wall", (0.75, 0.72, 0.68))
    h = math.pi / 2
    plane("Floor", principled("Floor", (0.55, 0.45, 0.35)), 1.0, (0, 0, 0), (0, 0, 0), (X, Y, 1))
    plane("Ceiling", wall, 1.0, (0, 0, Z), (math.pi, 0, 0), (X, Y, 1))
    plane("Wall N", wall, 1.0, (0, Y / 2, Z / 2), (h, 0, 0), (X, Z, 1))
    plane("Wall S", wall, 1.0, (0, -Y / 2, Z / 2), (-h, 0, 0), (X, Z, 1))
    plane("Wall W", principled("Wall W", (0.35, 0.5, 0.7)), 1.0, (-X / 2, 0, Z / 2), (0, h, 0), (Z, Y, 1))
    plane("Wall E", wall, 1.0, (X / 2, 0, Z / 2), (0, -h, 0), (Z, Y, 1))
    uv_sphere("Sphere", principled("Sphere", (0.8, 0.3, 0.2)), radius=0.45, location=(-0.7, 0.6, 0.45))
    cube("Box", principled("Box", (0.3, 0.6, 0.35)), size=0.7, location=(1.0, 0.9, 0.35), rotation=(0, 0, 0.5))
    for name, location, power, radius in (("Sconce", (X / 2 - 0.05, -0.3, 1.8), 60.0, 0.05),
                                          ("Ceiling bulb", (0.0, 0.2, Z - 0.1), 150.0, 0.1),
                                          ("Floor lamp", (-1.2, Y / 2 - 0.3, 1.4), 80.0, 0.1)):
        bpy.ops.object.light_add(type='POINT', location=location)
        ob = bpy.context.active_object
        ob.name = ob.data.name = name
        ob.data.energy, ob.data.shadow_soft_size = power, radius
    cam = camera((-0.4, -Y / 2 + 0.3, 1.5), (0.5, 0.8, 0.8), resolution, lens=16.0)
    return _finish("bulbs_room", cam, "single-quad room, sphere + cube, three point-light bulbs near walls and "
                                      "ceiling")


def point_lights(resolution=FLOOR_RES):
    """An 8 m plane floor (4 vertices) and a cube under three point lights as
    bpy.ops.object.light_add makes them: one of Blender's default radius 0.1 m with Soft
    Falloff (the default), one of radius 0.3 m without it (a true sphere), one of radius 0
    (a delta light); default Principled materials."""
    reset()
    plane("Floor", principled("Floor", (0.8, 0.8, 0.8), specular=0.0), size=8.0)
    cube("Cube", principled("Cube", (0.6, 0.7, 0.8), specular=0.0), size=1.0, location=(1.2, 0.8, 0.5),
         rotation=(0, 0, 0.5))
    for name, location, power, radius, soft, colour in (
            ("Soft", (-1.5, 1.0, 1.4), 300.0, 0.1, True, (1.0, 0.9, 0.8)),
            ("Sphere", (1.6, -1.2, 0.9), 150.0, 0.3, False, (0.7, 0.85, 1.0)),
            ("Tiny", (-0.5, -1.5, 2.2), 400.0, 0.0, True, (1.0, 1.0, 1.0))):
        bpy.ops.object.light_add(type='POINT', location=location)
        ob = bpy.context.active_object
        ob.name = ob.data.name = name
        ob.data.energy, ob.data.shadow_soft_size, ob.data.color = power, radius, colour
        ob.data.use_soft_falloff = soft
    cam = camera((0.0, -4.2, 7.6), (0.0, 0.3, 0.0), resolution, lens=44.0)
    return _finish("point_lights", cam, "4-vertex floor + cube, 3 point lights (soft r 0.1, sphere r 0.3, r 0)")


def point_lights_nodes(resolution=FLOOR_RES):
    """point_lights with two of its lights' own shader nodes on: an Emission of colour (1, 0.5,
    0.25) and strength 2.5 into the Light Output (Cycles multiplies the light by both)."""
    info = point_lights(resolution)
    for name in ("Soft", "Sphere"):
        ld = bpy.data.objects[name].data
        ld.use_nodes = True
        em = ld.node_tree.nodes.get("Emission")
        em.inputs["Strength"].default_value = 2.5
        em.inputs["Color"].default_value = (1.0, 0.5, 0.25, 1.0)
    info["name"] = "point_lights_nodes"
    return info


def spot_lights(resolution=FLOOR_RES):
    """The plane floor and the cube under two spot lights as bpy.ops.object.light_add makes them:
    one 45 degrees wide with Blender's default blend (0.15) and radius, tilted; one 30 degrees
    wide with a hard edge (blend 0), its object scaled 1.5 x 1 (an elliptical cone)."""
    reset()
    plane("Floor", principled("Floor", (0.8, 0.8, 0.8), specular=0.0), size=8.0)
    cube("Cube", principled("Cube", (0.6, 0.7, 0.8), specular=0.0), size=1.0, location=(1.2, 0.8, 0.5),
         rotation=(0, 0, 0.5))
    for name, location, rotation, power, size, blend, scale in (
            ("Soft spot", (-1.2, 0.6, 2.2), (0.3, -0.2, 0.0), 600.0, 45.0, 0.15, (1, 1, 1)),
            ("Hard spot", (1.5, -1.2, 1.8), (-0.25, 0.3, 0.0), 400.0, 30.0, 0.0, (1.5, 1.0, 1.0))):
        bpy.ops.object.light_add(type='SPOT', location=location, rotation=rotation)
        ob = bpy.context.active_object
        ob.name = ob.data.name = name
        ob.data.energy, ob.data.spot_size, ob.data.spot_blend = power, math.radians(size), blend
        ob.scale = scale
    cam = camera((0.0, -4.2, 7.6), (0.0, 0.3, 0.0), resolution, lens=44.0)
    return _finish("spot_lights", cam, "4-vertex floor + cube under two spots (blend 0.15; hard, scaled)")


def sun_floor(resolution=FLOOR_RES):
    """The 8 m plane floor and the cube under a sun as bpy.ops.object.light_add makes it (its
    default angle), Strength 3, 50 degrees up from the horizon."""
    reset()
    plane("Floor", principled("Floor", (0.8, 0.8, 0.8), specular=0.0), size=8.0)
    cube("Cube", principled("Cube", (0.6, 0.7, 0.8), specular=0.0), size=1.0, location=(1.2, 0.8, 0.5),
         rotation=(0, 0, 0.5))
    bpy.ops.object.light_add(type='SUN', location=(0, 0, 5), rotation=(math.radians(40), 0, math.radians(30)))
    ob = bpy.context.active_object
    ob.name = ob.data.name = "Sun"
    ob.data.energy, ob.data.color = 3.0, (1.0, 0.95, 0.9)
    cam = camera((0.0, -4.2, 7.6), (0.0, 0.3, 0.0), resolution, lens=44.0)
    return _finish("sun_floor", cam, "4-vertex floor + cube under a sun (default angle, strength 3)")


def light_kinds(resolution=FLOOR_RES):
    """One light of every kind over the plane floor and the cube: a rectangle Area light, an
    emissive quad facing down, a point light, a spot light, a sun and a constant-colour world
    (what the light-kind breakdown of bake --cycles needs)."""
    reset()
    plane("Floor", principled("Floor", (0.8, 0.8, 0.8), specular=0.0), size=8.0)
    cube("Cube", principled("Cube", (0.6, 0.7, 0.8), specular=0.0), size=1.0, location=(1.2, 0.8, 0.5),
         rotation=(0, 0, 0.5))
    area_light("Rect", "RECTANGLE", 1.2, 250.0, (1.6, -1.4, 1.5), size_y=0.4, rotation=(0, 0, 0.3))
    plane("Panel", emission((1.0, 0.9, 0.75), 6.0, name="Panel"), size=1.0, location=(-1.8, 1.2, 1.2),
          rotation=(math.pi, 0.0, 0.0), scale=(0.7, 0.45, 1))
    for kind, name, location, rotation, power in (("POINT", "Bulb", (-1.5, -1.2, 1.4), (0, 0, 0), 200.0),
                                                  ("SPOT", "Spot", (1.0, 1.8, 2.4), (0.4, 0.2, 0.0), 500.0),
                                                  ("SUN", "Sun", (0, 0, 5), (math.radians(40), 0, 0.5), 1.5)):
        bpy.ops.object.light_add(type=kind, location=location, rotation=rotation)
        ob = bpy.context.active_object
        ob.name = ob.data.name = name
        ob.data.energy = power
    world = bpy.data.worlds.new("Grey")
    if world.node_tree is None:          # Blender 4.x makes a world's tree on demand
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.15, 0.17, 0.2, 1.0)
    bpy.context.scene.world = world
    cam = camera((0.0, -4.2, 7.6), (0.0, 0.3, 0.0), resolution, lens=44.0)
    return _finish("light_kinds", cam, "4-vertex floor + cube: an Area light, an emissive quad, a point, a spot, "
                                       "a sun and a world")


GLOSSY_RES = (48, 48)


def glossy_floor(kind="metal", roughness=0.4, resolution=GLOSSY_RES):
    """A 4 m plane floor (4 vertices) of Principled BSDF as the material panel makes it, either a
    metal (Metallic 1, base colour 0.8) or a dark dielectric (base colour 0.05, Specular IOR
    Level 0.5, IOR 1.5), at `roughness`, under a 1 x 0.5 m 60 W rectangle light, seen at a
    glancing angle so that the light's reflection is in view."""
    reset()
    if kind == "metal":
        mat = principled("Metal", (0.8, 0.8, 0.8), roughness=roughness, metallic=1.0)
    else:
        mat = principled("Plastic", (0.05, 0.05, 0.05), specular=0.5, roughness=roughness)
    plane("Floor", mat, size=4.0)
    area_light("Area", "RECTANGLE", 1.0, 60.0, (0, 0.6, 1.2), size_y=0.5, camera_visible=False)
    cam = camera((0, -3.2, 1.6), (0, 0.6, 0), resolution, lens=40.0)
    return _finish(f"glossy_floor_{kind}_{roughness}", cam,
                   f"4-vertex {kind} floor at roughness {roughness} under a rectangle light")


def world_floor(resolution=FLOOR_RES):
    """The 8 m plane floor and the cube under a constant-colour world (Background (0.3, 0.4,
    0.5), strength 1) and the rectangle Area light of floor_lights."""
    reset()
    plane("Floor", principled("Floor", (0.8, 0.8, 0.8), specular=0.0), size=8.0)
    cube("Cube", principled("Cube", (0.6, 0.7, 0.8), specular=0.0), size=1.0, location=(1.2, 0.8, 0.5),
         rotation=(0, 0, 0.5))
    area_light("Rect", "RECTANGLE", 1.2, 250.0, (1.6, -1.4, 1.5), size_y=0.4, rotation=(0, 0, 0.3))
    world = bpy.data.worlds.new("Sky blue")
    if world.node_tree is None:          # Blender 4.x makes a world's tree on demand
        world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0.3, 0.4, 0.5, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    bpy.context.scene.world = world
    cam = camera((0.0, -4.2, 7.6), (0.0, 0.3, 0.0), resolution, lens=44.0)
    return _finish("world_floor", cam, "4-vertex floor + cube, a constant-colour world and an Area light")


def hdri_floor(resolution=FLOOR_RES):
    """The plane floor and the cube under an Environment Texture world whose image is made here
    (64 x 32, float, packed): a blue sky brightening toward the zenith and a warm glow low in one
    direction, a dark ground."""
    reset()
    plane("Floor", principled("Floor", (0.8, 0.8, 0.8), specular=0.0), size=8.0)
    cube("Cube", principled("Cube", (0.6, 0.7, 0.8), specular=0.0), size=1.0, location=(1.2, 0.8, 0.5),
         rotation=(0, 0, 0.5))
    W, H = 64, 32
    img = bpy.data.images.new("sky.exr", W, H, float_buffer=True)
    v = (np.arange(H) + 0.5) / H                       # Blender image rows run bottom-up
    u = (np.arange(W) + 0.5) / W
    elev = np.pi * (v - 0.5)[:, None] * np.ones(W)[None]
    az = 2 * np.pi * u[None, :] * np.ones(H)[:, None]
    sky = np.clip(np.sin(elev), 0, 1)
    glow = np.exp(-((az - 1.0) ** 2) / 0.3 - ((elev - 0.3) ** 2) / 0.1)
    rgb = np.stack([0.3 + 0.4 * sky + 3.0 * glow, 0.4 + 0.5 * sky + 1.8 * glow, 0.6 + 0.8 * sky + 0.6 * glow], -1)
    rgb[elev < 0] = (0.08, 0.07, 0.06)
    px = np.concatenate([rgb, np.ones((H, W, 1))], -1).astype(np.float32)
    img.pixels.foreach_set(px.reshape(-1))
    img.pack()
    world = bpy.data.worlds.new("HDRI")
    if world.node_tree is None:          # Blender 4.x makes a world's tree on demand
        world.use_nodes = True
    nt = world.node_tree
    tex = nt.nodes.new("ShaderNodeTexEnvironment")
    tex.image = img
    nt.links.new(tex.outputs["Color"], nt.nodes["Background"].inputs["Color"])
    bpy.context.scene.world = world
    cam = camera((0.0, -4.2, 7.6), (0.0, 0.3, 0.0), resolution, lens=44.0)
    return _finish("hdri_floor", cam, "4-vertex floor + cube under an environment-textured world (made in the test)")


def factory_default(resolution=(80, 60)):
    """Blender's factory startup scene as it opens: the default cube (default Principled
    material), its 1000 W point light and its camera; nothing added but a smaller render size."""
    bpy.ops.wm.read_factory_settings(use_empty=False)
    sc = bpy.context.scene
    sc.render.resolution_x, sc.render.resolution_y = resolution
    sc.render.resolution_percentage = 100
    return _finish("factory_default", sc.camera, "Blender's factory default scene (cube, point light, camera)")


SCENES = {
    "point_lights": point_lights,
    "factory_default": factory_default,
    "sun_floor": sun_floor,
    "spot_lights": spot_lights,
    "point_lights_nodes": point_lights_nodes,
    "world_floor": world_floor,
    "hdri_floor": hdri_floor,
    "floor_lights": floor_lights,
    "floor_lights_subdivided": floor_lights_subdivided,
    "cornell_box_in": cornell_box_in,
    "cornell_box_out": cornell_box_out,
    "default_like": default_like,
    "room": room,
    "materials": materials,
    "light_kinds": light_kinds,
    "metals": metals,
    "bulbs_room": bulbs_room,
}


def build(name, resolution=None, path=None) -> dict:
    """Builds scene `name` (optionally at another resolution) and, with `path`, saves it as a .blend
    (a copy: the session keeps the scene). Returns the builder's dict, with "blend" when saved."""
    builder = SCENES[name]
    info = builder() if resolution is None else builder(resolution=tuple(resolution))
    if path is not None:
        bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
        info["blend"] = str(path)
    return info


# --------------------------------------------------------------------------- the batch command

ROOT = Path(__file__).resolve().parents[2]


PREVIEW_SAMPLES = 4     # the preview's N x N samples per pixel, box-filtered like Cycles' BOX filter


def bake(blend, out, spp=None, *, preview_samples=PREVIEW_SAMPLES, root=ROOT, python=None, timeout=600, extra=()):
    """Runs ``python -m shgrad_addon bake BLEND --out OUT [--cycles SPP] --preview-samples N --quiet``
    as scripts run it (a subprocess of this Python, the package imported from `root`). Returns a dict:
    rc, stdout, stderr, wall (seconds, the whole subprocess), report (report.json, or None when none
    was written), frame (report["frames"][0] or None), command.

    preview_samples: at the default 1 the preview takes one sample at each pixel's centre while
    Cycles averages the pixel (BOX filter), which at these resolutions alone costs a few % of rel.
    RMSE along high-contrast edges (measured: the Cornell box subdivided 64 x 64 per wall gives
    0.100 at 1 sample, 0.026 at 4 x 4); 4 x 4 makes the comparison one of shading."""
    root = Path(root)
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [python or sys.executable, "-m", "shgrad_addon", "bake", str(blend), "--out", str(out), "--quiet",
           "--preview-samples", str(int(preview_samples))]
    if spp:
        cmd += ["--cycles", str(int(spp))]
    cmd += list(map(str, extra))
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    report_path = Path(out) / "report.json"
    report = json.loads(report_path.read_text()) if p.returncode == 0 and report_path.exists() else None
    frame = report["frames"][0] if report and report.get("frames") else None
    return dict(rc=p.returncode, stdout=p.stdout, stderr=p.stderr, wall=wall, report=report, frame=frame,
                command=" ".join(cmd))


# the batch report's per-frame stages that are not the bake itself (everything else -- collect,
# refine receivers, plan, bake, radiance, update, whatever stage comes next -- is)
NOT_BAKE_STAGES = {"frame_set", "glossy", "write cache", "preview render", "write preview", "cycles render", "compare", "total"}


def bake_seconds(frame: dict) -> float:
    """Seconds of frame `frame` (report.json's frames[i]) spent baking: collect to radiance."""
    return float(sum(v for k, v in frame["seconds"].items() if k not in NOT_BAKE_STAGES))
