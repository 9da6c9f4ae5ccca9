"""Shared setup for the bake/UI, overlay and live tests (real bpy, headless).

- `register_addon()`: shgrad registered from the checkout (collect is the real
  shgrad_addon.blender.collect).
- `build_scene()`: a floor plane subdivided, emissive quads and an Area light.
"""
from __future__ import annotations

import warnings


def register_addon():
    import bpy
    import shgrad_addon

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


class _Layout:
    """Records what a panel draws; checks that every property and operator it names exists."""

    def __init__(self, lines):
        self.lines, self.enabled = lines, True

    def column(self, **kw):
        return self

    row = box = column

    def prop(self, data, name, **kw):
        assert name in data.bl_rna.properties, name
        self.lines.append(f"prop {name}")

    def operator(self, idname, **kw):
        import bpy

        group, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, group), name), idname
        self.lines.append(f"op {idname}")

    def label(self, text="", **kw):
        self.lines.append(text)


def draw_panel():
    """The lines the shgrad sidebar panel draws now (labels, and "prop NAME" / "op IDNAME")."""
    import bpy

    from shgrad_addon.blender.panel import SHGRAD_PT_preview
    lines = []
    SHGRAD_PT_preview.draw(type("P", (), {"layout": _Layout(lines)})(), bpy.context)
    return lines
