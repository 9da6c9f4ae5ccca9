"""shgrad.clear: remove the scene's preview."""
from __future__ import annotations

import bpy

from .. import overlay, state
from ._checks import check_has_preview, check_not_baking, check_scene, report_result

class SHGRAD_OT_clear(bpy.types.Operator):
    """Remove this scene's shgrad preview from the viewport"""
    bl_idname = "shgrad.clear"
    bl_label = "Clear shgrad Preview"
    bl_options = {'REGISTER'}

    @classmethod
    def poll(cls, context):
        return check_scene(cls, context) and check_not_baking(cls, context) and check_has_preview(cls, context)

    def execute(self, context):
        scene = context.scene
        state.clear(scene.name)
        overlay.sync()
        return report_result(self, scene, 'INFO', "shgrad preview cleared")
