"""Scene.shgrad: the user's settings for the preview (saved with the .blend).

The results (plan, timings, messages) are runtime state in state.py, never
properties: they must not be saved into a file or written from handlers.
"""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty

from ..core import MAX_ORDER


def _toggle_preview(self, context):
    from . import overlay
    overlay.sync()


def _redraw(self, context):
    from . import overlay
    overlay.tag_redraw()


class ShgradSceneSettings(bpy.types.PropertyGroup):
    order_mode: EnumProperty(
        name="Order",
        description="How many spherical-harmonic bands the bake uses",
        items=[('AUTO', "Auto", "Let the plan choose the fewest bands that meet the tolerance"),
               ('FIXED', "Fixed", "Use the number of bands given below")],
        default='AUTO')
    order: IntProperty(
        name="Bands", description="Number of SH bands N (N x N coefficients) when the order is fixed",
        default=3, min=1, max=MAX_ORDER)
    tolerance: FloatProperty(
        name="Tolerance", description="Target relative RMS error of the preview radiance",
        default=0.01, min=1e-4, max=0.5, step=0.1, precision=4)
    grid_detail: IntProperty(
        name="Grid Detail", description="Most grid nodes along any axis (finer grids cost memory and bake time)",
        default=64, min=4, max=256)
    show_preview: BoolProperty(
        name="Show Preview", description="Draw the baked PRT preview over the receivers in the 3D viewport",
        default=True, update=_toggle_preview)
    exposure: FloatProperty(
        name="Exposure", description="Exposure of the preview in stops (radiance is scaled by 2^exposure)",
        default=0.0, min=-16.0, max=16.0, soft_min=-8.0, soft_max=8.0, update=_redraw)
    live_update: BoolProperty(
        name="Live Update", description="Follow light edits (move, colour, strength, shape, add, delete) at once",
        default=True)
    shadows: BoolProperty(
        name="Shadows",
        description="Shadowed diffuse transfer: occlusion rays from every receiver vertex against the receivers' "
                    "triangles, ending at the lights as Cycles' shadow rays do (emitters cast no shadow on other "
                    "lights). Off by default: the first bake traces about 256 rays per vertex (measured ~12 k "
                    "vertices/s on two cores: about 80 s per million vertices) and holds 2 x N x N numbers more "
                    "per vertex; a light drag stays as fast and its shadows are settled when it stops, geometry "
                    "edits re-trace only what changed",
        default=False)
    auto_rebake: BoolProperty(
        name="Re-bake on Geometry Change",
        description="Plan and bake again when receiver geometry changes (else the preview is hidden as stale)",
        default=True)


classes = (ShgradSceneSettings,)


def register() -> None:
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Scene.shgrad = bpy.props.PointerProperty(type=ShgradSceneSettings)


def unregister() -> None:
    del bpy.types.Scene.shgrad
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
