"""The preview's GLSL, in one place for both drawing paths.

The viewport overlay (``shgrad_addon.blender.overlay``, Blender's ``gpu``
module) and the headless renderer (moderngl) draw receivers with the same
shader. Blender declares inputs, outputs and uniforms itself through
``GPUShaderCreateInfo`` and wants only function and ``main`` bodies; a plain
OpenGL context wants complete sources. So the shader lives here as body
files under ``shaders/`` plus a table of its interface, and each path
declares that table in its own way (``standalone_sources`` for plain GL).

Never imports bpy: this module is plain file reading.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

SHADER_DIR = Path(__file__).resolve().parent / "shaders"

# The interface of the preview shader, in GLSL type names. Attribute and
# uniform names are part of the contract with both drawing paths.
VERTEX_INPUTS = (("pos", "vec3"), ("radiance", "vec3"))       # world position, linear RGB radiance
VARYINGS = (("v_radiance", "vec3"),)                            # interpolated smoothly
UNIFORMS = (
    ("view_projection", "mat4"),   # projection x view (world -> clip)
    ("exposure", "float"),         # stops: radiance is scaled by 2^exposure
    ("depth_bias", "float"),       # NDC offset toward the camera (see preview_vert.glsl)
    ("srgb_target", "int"),        # 1 when the colour attachment encodes sRGB in hardware
    ("output_linear", "int"),      # 1: write exposed scene-linear radiance, unclamped (headless EXR)
)
FRAGMENT_OUTPUTS = (("frag_colour", "vec4"),)

# Libraries in dependency order: each may call the ones before it.
LIBRARY_FILES = ("view_transform.glsl", "prt_shade.glsl")


@lru_cache(maxsize=None)
def source(name: str) -> str:
    """The text of one file under shaders/."""
    return (SHADER_DIR / name).read_text(encoding="utf-8")


def library() -> str:
    """The shared functions (view transform, PRT shading), ready to paste before a main()."""
    return "\n".join(source(n) for n in LIBRARY_FILES)


def vertex_body() -> str:
    """The vertex stage: library-free (it needs no shared function), declarations left to the caller."""
    return source("preview_vert.glsl")


def fragment_body() -> str:
    """The fragment stage: the shared library, then main(); declarations left to the caller."""
    return library() + "\n" + source("preview_frag.glsl")


def standalone_sources(version: int = 330) -> tuple[str, str]:
    """Complete (vertex, fragment) sources for a plain OpenGL context such as moderngl's."""
    head = f"#version {version}\n"
    uniforms = "".join(f"uniform {t} {n};\n" for n, t in UNIFORMS)
    vert = (head + "".join(f"in {t} {n};\n" for n, t in VERTEX_INPUTS)
            + "".join(f"out {t} {n};\n" for n, t in VARYINGS) + uniforms + vertex_body())
    frag = (head + "".join(f"in {t} {n};\n" for n, t in VARYINGS)
            + "".join(f"layout(location = {i}) out {t} {n};\n" for i, (n, t) in enumerate(FRAGMENT_OUTPUTS))
            + uniforms + fragment_body())
    return vert, frag
