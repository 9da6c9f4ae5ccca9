"""A scene's render camera as a bpy-free ``shgrad_addon.render.camera.Camera``.

Copies values only: the framing maths lives in render/camera.py.
"""
from __future__ import annotations

import bpy
import numpy as np

from ..core.errors import InvalidInputError
from ..render.camera import Camera


def camera_from_scene(scene, depsgraph=None) -> Camera:
    """The scene's active camera as Blender would render it: the *evaluated* camera object
    (drivers, constraints, parenting, animation at the current frame) and scene.render's
    resolution, percentage and pixel aspect."""
    obj = scene.camera
    if obj is None:
        raise InvalidInputError(f"scene {scene.name!r} has no camera (set Scene > Camera)")
    if obj.type != 'CAMERA':
        raise InvalidInputError(f"scene {scene.name!r}: its camera object {obj.name!r} is a {obj.type}, "
                                "not a camera")
    if depsgraph is None:
        ctx_scene = getattr(bpy.context, "scene", None)
        if ctx_scene is not None and ctx_scene == scene:
            depsgraph = bpy.context.evaluated_depsgraph_get()
        else:
            depsgraph = scene.view_layers[0].depsgraph
    ev = obj.evaluated_get(depsgraph)
    cam, r = ev.data, scene.render
    return Camera(
        matrix_world=np.array(ev.matrix_world, dtype=np.float64),
        type=cam.type,
        lens=cam.lens,
        sensor_width=cam.sensor_width,
        sensor_height=cam.sensor_height,
        sensor_fit=cam.sensor_fit,
        ortho_scale=cam.ortho_scale,
        shift_x=cam.shift_x,
        shift_y=cam.shift_y,
        clip_start=cam.clip_start,
        clip_end=cam.clip_end,
        resolution_x=r.resolution_x,
        resolution_y=r.resolution_y,
        resolution_percentage=r.resolution_percentage,
        pixel_aspect_x=r.pixel_aspect_x,
        pixel_aspect_y=r.pixel_aspect_y,
    )
