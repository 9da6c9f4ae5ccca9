"""bpy building blocks shared by the Blender test modules (tests/ is on sys.path)."""
from __future__ import annotations


def material_tree(name):
    """A new material with an empty node tree holding only its output:
    (material, node tree, output node)."""
    import bpy

    m = bpy.data.materials.new(name)
    if m.node_tree is None:      # Blender 4.2: materials start without nodes (5.0 deprecates use_nodes)
        m.use_nodes = True
    nt = m.node_tree
    nt.nodes.clear()
    return m, nt, nt.nodes.new("ShaderNodeOutputMaterial")
