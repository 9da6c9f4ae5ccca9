"""Shared setup for the bake/UI, overlay and live tests (real bpy, headless).

- `ensure_collect()`: the real shgrad_addon.blender.collect when it exists;
  until then a small stand-in following its contract (Area lights square and
  rectangle, Emission-shader meshes as two-sided polygons, every other mesh a
  receiver with albedo 0.8). The stand-in lives here only.
- `build_scene()`: a floor plane subdivided, emissive quads and an Area light.
"""
from __future__ import annotations

import hashlib
import importlib
import sys
import types
import warnings
from dataclasses import dataclass

import numpy as np


def _stand_in_collect() -> types.ModuleType:
    from shgrad_addon.core import InvalidInputError, LightSet, Receivers

    @dataclass
    class CollectedScene:
        lights: object
        light_owner: np.ndarray
        light_objects: list
        receivers: object
        receiver_triangles: np.ndarray
        receiver_objects: list
        left_out: list
        notes: list
        receiver_key: bytes
        light_key: bytes

    def _key(*arrays) -> bytes:
        h = hashlib.blake2b(digest_size=16)
        for a in arrays:
            h.update(np.ascontiguousarray(a).tobytes())
        return h.digest()

    def _emission(obj):
        for slot in obj.material_slots:
            m = slot.material
            if m and m.node_tree:
                for n in m.node_tree.nodes:
                    if n.type == 'EMISSION':
                        c, s = n.inputs["Color"].default_value, n.inputs["Strength"].default_value
                        return np.array(c[:3]) * s
        return None

    def collect_lights(depsgraph, *, polygon_tolerance=1e-3):
        verts, counts, rad, two, owner, names, left = [], [], [], [], [], [], []
        for inst in depsgraph.object_instances:
            ob = inst.object
            M = np.array(inst.matrix_world)
            if ob.type == 'LIGHT':
                L = ob.data
                if L.type != 'AREA' or L.shape not in ('SQUARE', 'RECTANGLE'):
                    left.append((ob.name, f"{L.type.lower()} light: not polygonal"))
                    continue
                a = L.size / 2
                b = (L.size_y if L.shape == 'RECTANGLE' else L.size) / 2
                local = np.array([[-a, -b, 0], [-a, b, 0], [a, b, 0], [a, -b, 0]])  # clockwise from +Z: emits to -Z
                radiance = L.energy / (np.pi * 4 * a * b) * np.array(L.color)
                two_sided = False
            elif ob.type == 'MESH' and _emission(ob) is not None:
                me = ob.data   # one quad per emissive object here: its loop order is its winding
                local = np.array([me.vertices[i].co for i in me.polygons[0].vertices])
                radiance, two_sided = _emission(ob), True
            else:
                continue
            w = local @ M[:3, :3].T + M[:3, 3]
            verts.append(w)
            counts.append(len(w))
            rad.append(radiance)
            two.append(two_sided)
            owner.append(len(names))
            names.append(ob.name)
        if not counts:
            return LightSet.empty(), np.zeros(0, np.int64), names, left, []
        for w, name in zip(verts, names):
            if not np.all(np.isfinite(w)):
                raise InvalidInputError(f"light {name!r}: a vertex is not finite")
        lights = LightSet.from_polygons(np.concatenate(verts), counts, np.array(rad), np.array(two))
        return lights, np.array(owner), names, left, []

    def collect_scene(depsgraph, *, polygon_tolerance=1e-3):
        lights, owner, names, left, notes = collect_lights(depsgraph)
        pos, nrm, tris, objs = [], [], [], []
        n0 = 0
        for inst in depsgraph.object_instances:
            ob = inst.object
            if ob.type != 'MESH' or _emission(ob) is not None or ob.name in names:
                continue
            me = ob.evaluated_get(depsgraph).data
            me.calc_loop_triangles()
            M = np.array(inst.matrix_world)
            p = np.array([v.co for v in me.vertices]).reshape(-1, 3)
            n = np.array([v.normal for v in me.vertices]).reshape(-1, 3)
            t = np.array([lt.vertices[:] for lt in me.loop_triangles], dtype=np.uint32).reshape(-1, 3)
            pos.append(p @ M[:3, :3].T + M[:3, 3])
            nrm.append(n @ np.linalg.inv(M[:3, :3]))
            tris.append(t + n0)
            objs.append((ob.name, n0, len(p)))
            n0 += len(p)
        P = np.concatenate(pos) if pos else np.zeros((0, 3))
        N = np.concatenate(nrm) if nrm else np.zeros((0, 3))
        rec = Receivers(P, N, np.full_like(P, 0.8)) if len(P) == 0 else Receivers.from_arrays(P, N, 0.8)
        T = np.concatenate(tris) if tris else np.zeros((0, 3), np.uint32)
        return CollectedScene(lights, owner, names, rec, T, objs, left, notes, _key(P, N, T),
                              _key(lights.vertices, lights.radiance, lights.two_sided))

    mod = types.ModuleType("shgrad_addon.blender.collect")
    mod.CollectedScene, mod.collect_lights, mod.collect_scene = CollectedScene, collect_lights, collect_scene
    mod.STAND_IN = True
    return mod


def ensure_collect():
    """The collect module the add-on will use (real, else the stand-in, installed in sys.modules)."""
    import shgrad_addon.blender as pkg

    try:
        return importlib.import_module("shgrad_addon.blender.collect")
    except ImportError:
        mod = _stand_in_collect()
        sys.modules[mod.__name__] = mod
        pkg.collect = mod
        return mod


def register_addon():
    import bpy
    import shgrad_addon

    ensure_collect()
    if not hasattr(bpy.types.Scene, "shgrad"):
        shgrad_addon.register()


def emission_material(name, colour, strength):
    import bpy

    m = bpy.data.materials.new(name)
    with warnings.catch_warnings():   # deprecated in 5.0, yet new materials still need it for a node tree
        warnings.simplefilter("ignore", DeprecationWarning)
        m.use_nodes = True
    nodes = m.node_tree.nodes
    nodes.clear()
    em = nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*colour, 1.0)
    em.inputs["Strength"].default_value = strength
    out = nodes.new("ShaderNodeOutputMaterial")
    m.node_tree.links.new(em.outputs[0], out.inputs[0])
    return m


def add_quad(name, centre, size, material, rotation=(0.0, 0.0, 0.0)):
    """A one-face plane facing +Z (before rotation), made through bpy.data so that
    linking it is one depsgraph update (an operator would first add a bare,
    non-emissive plane: a receiver)."""
    import bpy
    from mathutils import Euler

    h = size / 2
    me = bpy.data.meshes.new(name)
    me.from_pydata([(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)], [], [(0, 1, 2, 3)])
    me.materials.append(material)
    ob = bpy.data.objects.new(name, me)
    ob.location = centre
    ob.rotation_euler = Euler(rotation)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def build_scene(floor_cuts: int = 20, quads: int = 3, area_light: bool = True, floor_size: float = 4.0):
    """Empty factory scene, then: floor (z = 0, subdivided), emissive quads above it, an Area light."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    register_addon()
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=floor_cuts, y_subdivisions=floor_cuts, size=floor_size)
    bpy.context.object.name = "Floor"
    for i in range(quads):
        x = -1.2 + 1.2 * i
        add_quad(f"Glow{i}", (x, 0.3 * i - 0.3, 0.8 + 0.2 * i), 0.5,
                 emission_material(f"Em{i}", (1.0, 0.4 + 0.2 * i, 0.2), 3.0 + i))
    if area_light:
        bpy.ops.object.light_add(type='AREA', location=(0.4, 0.8, 1.5))
        light = bpy.context.object
        light.name = "Area"
        light.data.energy = 40.0
        light.data.size = 0.6
        light.data.color = (0.8, 0.9, 1.0)
    bpy.context.view_layer.update()
    return bpy.context.scene
