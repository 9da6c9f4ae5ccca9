"""The features a preview shows, named the way tests/blender/test_parity_matrix.py's rows name
them; imported by the test and by the child interpreter that bakes in the viewport."""
from __future__ import annotations

import numpy as np

from shgrad_addon.core.light_shapes import sphere_kinds


def features(lights, shadowed: bool, glossy_rows: int, emitter_triangles: int, hidden_by_emitters: int) -> set:
    """lights: the LightSet the preview lights with; the rest as the path reports them."""
    out = set()
    if len(lights.counts):
        mesh = np.asarray(lights.occludes, bool)   # emissive mesh faces stop shadow rays; lamps do not
        if mesh.any():
            out.add("emissive meshes")
        if (~mesh).any():
            out.add("area lights")
    kinds = set(sphere_kinds(lights.spheres))
    out |= {"point lights" if k == "point" else k for k in kinds}
    if "spot" in kinds:
        out |= {"point lights", "cones"}     # a spot is a point light times its cone
    if lights.environment is not None:
        out.add("world")
    for name, on in (("shadows", shadowed), ("glossy", glossy_rows), ("emitters drawn", emitter_triangles),
                     ("hidden by emitters", hidden_by_emitters)):
        if on:
            out.add(name)
    return out
