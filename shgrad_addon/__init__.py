"""shgrad: near-field polygonal area lighting preview with SH gradients and PRT.

This is the Python package Blender loads as the "shgrad" extension (and the one
``python -m shgrad_addon ...`` runs). Layout, and the walls between its rooms
(docs: DESIGN.md "Layout"):

- ``core/``     bpy-free: numpy plus the compiled ``shgrad_native``. Light sets,
                the bake plan, SH evaluation, grids and interpolation, transfer.
                Never imports bpy, gpu, mathutils, moderngl or OpenImageIO, so it
                is importable and testable without Blender.
- ``blender/``  everything that imports bpy: scene collection, properties,
                operators, panels, the viewport overlay, handlers. Converts scenes
                to arrays and back; does no maths itself.
- ``render/``   the headless moderngl (EGL) renderer and the GLSL shared with the
                overlay. Never imports bpy.
- ``__main__.py`` / ``cli.py``  batch entry points (``demo``, ``bake``).

The compiled module ``shgrad_native`` is built from ``native/`` at the repository
root and installed into the venv (``scripts/setup.sh``), or shipped as a wheel in
the extension zip.

This file only registers the add-on. It imports nothing heavy at import time:
``bpy`` is reached only through ``register()``/``unregister()``, so importing
``shgrad_addon`` or ``shgrad_addon.core`` works in a plain Python without Blender.
"""


def register() -> None:
    """Blender calls this when the extension is enabled."""
    from . import blender  # imports bpy; kept out of module import time on purpose

    blender.register()


def unregister() -> None:
    """Blender calls this when the extension is disabled."""
    from . import blender

    blender.unregister()
