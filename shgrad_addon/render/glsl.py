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

# The glossy variant (receivers with a GGX lobe, core/glossy.py): a second program with
# the diffuse-only interface plus these, and its own vertex stage. The diffuse-only
# program above is unchanged (same sources, same interface), so scenes without glossy
# materials draw exactly as before.
GLOSSY_VERTEX_INPUTS = (("normal", "vec3"),     # unit normal (world frame, like pos)
                        ("gloss_index", "int"))  # row in glossy_coeffs, -1: diffuse only
GLOSSY_UNIFORMS = (
    ("view_origin", "vec4"),       # (camera position, 1) or (direction toward an ortho camera, 0)
    ("glossy_order", "int"),       # SH bands of the lobe sum (0: no glossy shading)
)
GLOSSY_SAMPLERS = (("glossy_coeffs", "sampler2D"),   # RGBA32F per-vertex header + coefficients
                   ("glossy_table", "sampler2D"))    # R32F ZH table of the GGX lobe
GLOSSY_LIBRARY_FILES = ("sh_basis.glsl", "glossy_shade.glsl")

# The glossy coefficients interpolated on the GPU (shaders/glossy_interp.glsl, a compute
# pass run once per light edit before the glossy draw): its interface. The image it
# writes is the texture the glossy draw samples as glossy_coeffs.
GLOSSY_INTERP_UNIFORMS = (
    ("grid_spacing", "vec3"),      # cell size per axis (the derivative weights' scale)
    ("glossy_rows", "int"),        # glossy rows G
    ("glossy_order", "int"),       # SH bands N of the written coefficients
    ("glossy_blocks", "int"),      # node blocks the method reads: 1 trilinear, 4 hermite, 8 hermite_fd
)
GLOSSY_INTERP_SAMPLERS = (("glossy_points", "sampler2D"),       # per glossy row (t.xyz, cell)
                          ("glossy_cells", "sampler2D"),        # per cell corner slots, correction rows
                          ("glossy_nodes", "sampler2D"),        # node blocks, texel-quads
                          ("glossy_corrections", "sampler2D"),  # stiff cells' corrections
                          ("glossy_statics", "sampler2D"))      # per row: headers, visibility rows
GLOSSY_INTERP_INPUTS = ("points", "cells", "nodes", "corrections", "statics")   # the GlossyNodes array
                                                                              # each sampler reads, in order
GLOSSY_INTERP_IMAGE = ("glossy_coeffs_out", "rgba32f")
GLOSSY_INTERP_GROUP = 64           # invocations per work group (x)
GLOSSY_INTERP_GROUPS_X = 1024      # work groups along x; y counts the rest (x alone is capped at 65535)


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


def glossy_constants() -> str:
    """Compile-time sizes the glossy stage needs (from the committed ZH table and core/glossy.py)."""
    from ..core import glossy

    t = glossy.table()
    # the lobe offsets are written into the shader as an expression (no global const array:
    # not every backend Blender compiles for takes one)
    if [float(x) for x in t["lobe_signs"]] != [0.0, 1.0, -1.0]:
        raise RuntimeError(f"glossy table lobe_signs {t['lobe_signs']} do not match the shader's (0, 1, -1)")
    return (f"#define SHGRAD_MAX_GLOSSY_ORDER {glossy.MAX_GLOSSY_ORDER}\n"
            f"#define SHGRAD_MAX_GLOSSY_COEFFS {glossy.MAX_GLOSSY_ORDER ** 2}\n"
            f"#define SHGRAD_COEFF_TEXTURE_WIDTH {glossy.TEXTURE_WIDTH}\n"
            f"#define SHGRAD_HEADER_TEXELS {glossy.HEADER_TEXELS}\n"
            f"#define SHGRAD_MIN_ALBEDO {glossy.MIN_ALBEDO!r}\n"
            f"#define SHGRAD_GGX_ROWS {t['A'].shape[0]}\n"
            f"#define SHGRAD_GGX_COLUMNS {t['A'].shape[1]}\n"
            f"#define SHGRAD_GGX_LOBES {t['lobe_A'].shape[2]}\n"
            "#define SHGRAD_LOBE_SIGN(j) ((j) == 0 ? 0.0 : ((j) == 1 ? 1.0 : -1.0))\n")


def glossy_vertex_body() -> str:
    """The glossy vertex stage: sizes, SH basis and lobe library, then main(); declarations left
    to the caller (Blender: GPUShaderCreateInfo; plain GL: standalone_sources(glossy=True))."""
    return (glossy_constants() + "\n".join(source(n) for n in GLOSSY_LIBRARY_FILES) + "\n"
            + source("preview_vert_glossy.glsl"))


def glossy_interp_body() -> str:
    """The glossy interpolation pass: sizes, then main(); declarations left to the caller."""
    from ..core import glossy

    return (f"#define SHGRAD_COEFF_TEXTURE_WIDTH {glossy.TEXTURE_WIDTH}\n"
            f"#define SHGRAD_HEADER_TEXELS {glossy.HEADER_TEXELS}\n" + source("glossy_interp.glsl"))


def glossy_interp_groups(rows: int, order: int) -> tuple[int, int, int]:
    """Work groups (x, y, 1) that cover one invocation per texel of the records of `rows` glossy
    rows at `order` bands (surplus invocations return at once)."""
    from ..core import glossy

    texels = int(rows) * glossy.texels_per_vertex(int(order))
    groups = max(1, -(-texels // GLOSSY_INTERP_GROUP))
    x = min(groups, GLOSSY_INTERP_GROUPS_X)
    return x, -(-groups // x), 1


def glossy_interp_uniform_values(nodes) -> dict:
    """The pass's uniform values (GLOSSY_INTERP_UNIFORMS) for a core.glossy_nodes.GlossyNodes."""
    return dict(grid_spacing=tuple(float(x) for x in nodes.spacing), glossy_rows=int(nodes.rows),
                glossy_order=int(nodes.order), glossy_blocks=int(nodes.blocks))


def standalone_interp_source(version: int = 430) -> str:
    """The complete compute source of the glossy interpolation pass for a plain OpenGL context
    (4.3 or later: compute shaders and image stores)."""
    name, fmt = GLOSSY_INTERP_IMAGE
    return (f"#version {version}\n"
            f"layout(local_size_x = {GLOSSY_INTERP_GROUP}, local_size_y = 1, local_size_z = 1) in;\n"
            + "".join(f"uniform {t} {n};\n" for n, t in GLOSSY_INTERP_UNIFORMS + GLOSSY_INTERP_SAMPLERS)
            + f"layout({fmt}, binding = 0) writeonly uniform image2D {name};\n"
            + glossy_interp_body())


def standalone_sources(version: int = 330, *, glossy: bool = False) -> tuple[str, str]:
    """Complete (vertex, fragment) sources for a plain OpenGL context such as moderngl's."""
    head = f"#version {version}\n"
    uniforms = "".join(f"uniform {t} {n};\n" for n, t in UNIFORMS)
    if glossy:
        vert = (head + "".join(f"in {t} {n};\n" for n, t in VERTEX_INPUTS + GLOSSY_VERTEX_INPUTS)
                + "".join(f"out {t} {n};\n" for n, t in VARYINGS) + uniforms
                + "".join(f"uniform {t} {n};\n" for n, t in GLOSSY_UNIFORMS + GLOSSY_SAMPLERS)
                + glossy_vertex_body())
    else:
        vert = (head + "".join(f"in {t} {n};\n" for n, t in VERTEX_INPUTS)
                + "".join(f"out {t} {n};\n" for n, t in VARYINGS) + uniforms + vertex_body())
    frag = (head + "".join(f"in {t} {n};\n" for n, t in VARYINGS)
            + "".join(f"layout(location = {i}) out {t} {n};\n" for i, (n, t) in enumerate(FRAGMENT_OUTPUTS))
            + uniforms + fragment_body())
    return vert, frag
