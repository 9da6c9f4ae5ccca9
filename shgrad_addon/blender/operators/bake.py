"""shgrad.bake: plan and bake the PRT preview.

The bake is a modal operator when there is a window: invoke collects the scene
(main thread), starts the plan + bake on a worker thread, and a window timer
drives the progress bar until the worker ends; Esc cancels the native job.
Without a window (background mode, scripts calling EXEC_DEFAULT) execute runs
the same job inline. Either way errors become one self.report, a failed or
cancelled bake leaves the previous preview in place, and baking.finish_bake
applies the edits made while the job ran (to the new preview or the kept one).
"""
from __future__ import annotations

import bpy

from ...core import ShgradError
from .. import baking, overlay, state
from ._checks import check_not_baking, check_scene, report_result

class SHGRAD_OT_bake(bpy.types.Operator):
    """Plan and bake the PRT preview of this scene's polygonal lights (Esc cancels)"""
    bl_idname = "shgrad.bake"
    bl_label = "Bake shgrad Preview"
    bl_options = {'REGISTER'}

    @classmethod
    def poll(cls, context):
        return check_scene(cls, context) and check_not_baking(cls, context)

    def execute(self, context):
        scene = context.scene
        level, message = baking.bake_now(scene, context.evaluated_depsgraph_get())
        return report_result(self, scene, level, message)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        scene = context.scene
        try:
            collected, settings = baking.collect_for_bake(context, context.evaluated_depsgraph_get())
        except (ShgradError, ValueError) as exc:
            return report_result(self, scene, 'ERROR', state.describe_error(exc))
        self._scene_name = scene.name
        self._job = baking.start_job(scene, collected, settings, threaded=True)
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.progress_begin(0, 1000)
        self._status(context, "planning")
        wm.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def _status(self, context, text: str) -> None:
        if context.workspace is not None:
            context.workspace.status_text_set(f"shgrad: {text}  (Esc to cancel)")

    def _cleanup(self, context) -> None:
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)

    def modal(self, context, event):
        job = self._job
        if event.type == 'ESC' and event.value == 'PRESS' and not job.cancelled:
            job.cancel()
            self._status(context, "cancelling")
            return {'RUNNING_MODAL'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}   # the viewport stays usable while the worker bakes
        if not job.done():
            context.window_manager.progress_update(int(1000 * job.progress()))
            if not job.cancelled:
                self._status(context, f"{job.phase} {100 * job.progress():.0f}%")
            return {'RUNNING_MODAL'}
        self._cleanup(context)
        scene = bpy.data.scenes.get(self._scene_name)
        if scene is None:
            baking.running.pop(self._scene_name, None)
            return {'CANCELLED'}
        level, message = baking.finish_bake(scene, job)
        overlay.tag_redraw()
        return report_result(self, scene, level, message)

    def cancel(self, context):
        # Blender ends the operator (window closed, file loaded): stop the worker and wait for it
        self._job.cancel()
        self._job.join()
        baking.running.pop(self._scene_name, None)
        self._cleanup(context)
