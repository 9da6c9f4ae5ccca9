"""Making Blender's `gpu` module usable in background mode, for test subprocesses.

STACK.md: right after `import bpy` the gpu module refuses to draw headless;
one tiny Workbench render initialises it (Mesa llvmpipe here). The render
runs in a scene of its own, removed afterwards, so the scene under test
keeps its settings. Imported by the child scripts of tests/blender/test_overlay.py
and tests/render/test_headless.py (tests/ is on their sys.path).
"""
import os
import tempfile


def make_gpu_usable() -> None:
    import bpy

    sc = bpy.data.scenes.new("shgrad-gpu-warmup")
    cam = bpy.data.objects.new("shgrad-warmup-camera", bpy.data.cameras.new("shgrad-warmup-camera"))
    sc.collection.objects.link(cam)
    sc.camera = cam
    sc.render.engine = 'BLENDER_WORKBENCH'
    sc.render.resolution_x = sc.render.resolution_y = 8
    sc.render.filepath = os.path.join(tempfile.mkdtemp(), "warmup.png")
    bpy.ops.render.render(write_still=True, scene=sc.name)
    bpy.data.scenes.remove(sc)
    bpy.data.objects.remove(cam)
