"""Scene.shgrad: the user's settings for the preview (saved with the .blend).

The results (plan, timings, messages) are runtime state in state.py, never
properties: they must not be saved into a file or written from handlers.
"""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty

from ..core.settings import OPTION


def _toggle_preview(self, context):
    from . import overlay
    overlay.sync()


def _redraw(self, context):
    from . import overlay
    overlay.tag_redraw()


def _option_property(option, **extra):
    """The panel's property for a bake option of core/settings.py: its name, default, range and
    help are the batch command's too."""
    common = dict(name=option.label, description=option.help[:1].upper() + option.help[1:], **extra)
    if option.kind is bool:
        return BoolProperty(default=option.default, **common)
    if option.kind is int:
        default = option.fixed_default if option.fixed_default is not None else option.default
        return IntProperty(default=default, min=int(option.lo), max=int(option.hi), **common)
    soft = {} if option.soft_lo is None else dict(soft_min=option.soft_lo, soft_max=option.soft_hi)
    return FloatProperty(default=option.default, min=option.lo, max=option.hi, precision=option.precision,
                         step=0.1 if option.hi < 1 else 10, **soft, **common)


class ShgradSceneSettings(bpy.types.PropertyGroup):
    # the order's automatic value is its own switch here; on the command line it is "no --order"
    order_mode: EnumProperty(
        name="Order",
        description="How many spherical-harmonic bands the bake uses",
        items=[('AUTO', "Auto", "Let the plan choose the fewest bands that meet the tolerance"),
               ('FIXED', "Fixed", "Use the number of bands given below")],
        default='AUTO')
    order: _option_property(OPTION["order"])
    tolerance: _option_property(OPTION["tolerance"])
    grid_detail: _option_property(OPTION["grid_detail"])
    shadows: _option_property(OPTION["shadows"])
    polygon_tolerance: _option_property(OPTION["polygon_tolerance"])
    exposure: _option_property(OPTION["exposure"], update=_redraw)
    # the viewport's own: they follow an interactive session, which a batch run is not
    show_preview: BoolProperty(
        name="Show Preview", description="Draw the baked PRT preview over the receivers in the 3D viewport",
        default=True, update=_toggle_preview)
    live_update: BoolProperty(
        name="Live Update", description="Follow light edits (move, colour, strength, shape, add, delete) at once",
        default=True)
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
