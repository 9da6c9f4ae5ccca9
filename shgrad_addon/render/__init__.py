"""The headless render room: draws receivers with per-vertex PRT radiance.

Uses moderngl with an EGL context (Mesa llvmpipe works, no display needed) and
writes EXR/PNG through OpenImageIO. Holds the GLSL shading code that the
viewport overlay in ``shgrad_addon.blender`` also uses, so both paths shade alike.
Never imports bpy.
"""
