"""The viewport overlay: receivers drawn with their PRT radiance.

One POST_VIEW draw handler on SpaceView3D, present only while some preview is
shown. GPU objects are cached per scene and rebuilt only when the preview's
version numbers say the data changed: positions and triangles when the
receivers change (a new bake), the radiance buffer alone when a light edit
changed the radiance. Each frame is then one batch draw.

The shader is the shared one in shgrad_addon/render/shaders (render/glsl.py
gives the sources); this module only declares its interface to Blender.
Scenes with glossy receivers draw with the shader's glossy variant: normals and
per-vertex glossy indices (per bake), the coefficient texture and the lobe
table. On a hardware GPU the coefficient texture is written by the GPU itself:
core.glossy_nodes.draw_nodes gives the grid's nodes (a few MB per light edit) and a
compute pass (shaders/glossy_interp.glsl) interpolates them into the texture,
which otherwise (core.glossy.draw_inputs) the CPU fills and uploads whole at
every edit (227 MiB at 391 k glossy vertices). On a software renderer (Mesa's
llvmpipe: the GPU is the CPU) the pass costs 2.9 s per edit at that size against
~65 ms for the CPU's texture and its upload (bench/bench_glossy_gpu.py), so
there the CPU's texture is drawn. Both are computed here on the first draw
after the radiance changed (core maths; this module only calls it).
"""
from __future__ import annotations

import bpy
import gpu
import numpy as np

from ..core.glossy_nodes import GlossyNodes
from ..render import glsl
from ..render.faces import culled_first, culled_vertices, drawn_radiance, emitter_mesh
from . import state

# Blender's names for the GLSL types the shader interface uses.
_GPU_TYPES = {"vec3": 'VEC3', "vec4": 'VEC4', "mat4": 'MAT4', "float": 'FLOAT', "int": 'INT'}

# NDC depth offset toward the camera: enough to beat the solid-shaded copy of
# the same triangles at 24-bit depth, far too small to lift the preview over
# anything actually in front of it.
DEPTH_BIAS = 2e-5

# Where the glossy coefficients are interpolated: "auto" (the GPU unless it is a software
# renderer, see the module's note), "gpu" or "cpu".
GLOSSY_INTERPOLATION = "auto"

_shader = None
_glossy_shader = None
_interp_shader = None
_interp_unavailable = None   # why the GPU's interpolation pass cannot run here ("" when it can; None: not tried)
_handle = None
_cache: dict[str, "_GPUPreview"] = {}


def shader(glossy: bool = False):
    """The preview shader (or its glossy variant), compiled on first use (needs a GPU
    context, so never at import)."""
    global _shader, _glossy_shader
    if (_glossy_shader if glossy else _shader) is None:
        iface = gpu.types.GPUStageInterfaceInfo("shgrad_preview_glossy_iface" if glossy else "shgrad_preview_iface")
        for name, typ in glsl.VARYINGS:
            iface.smooth(_GPU_TYPES[typ], name)
        info = gpu.types.GPUShaderCreateInfo()
        for name, typ in glsl.UNIFORMS + (glsl.GLOSSY_UNIFORMS if glossy else ()):
            info.push_constant(_GPU_TYPES[typ], name)
        for slot, (name, typ) in enumerate(glsl.VERTEX_INPUTS + (glsl.GLOSSY_VERTEX_INPUTS if glossy else ())):
            info.vertex_in(slot, _GPU_TYPES[typ], name)
        if glossy:
            for slot, (name, _typ) in enumerate(glsl.GLOSSY_SAMPLERS):
                info.sampler(slot, 'FLOAT_2D', name)
        info.vertex_out(iface)
        for slot, (name, typ) in enumerate(glsl.FRAGMENT_OUTPUTS):
            info.fragment_out(slot, _GPU_TYPES[typ], name)
        info.vertex_source(glsl.glossy_vertex_body() if glossy else glsl.vertex_body())
        info.fragment_source(glsl.fragment_body())
        if glossy:
            _glossy_shader = gpu.shader.create_from_info(info)
        else:
            _shader = gpu.shader.create_from_info(info)
    return _glossy_shader if glossy else _shader


def interp_shader():
    """The compute pass that interpolates the glossy coefficients on the GPU, compiled on first use."""
    global _interp_shader
    if _interp_shader is None:
        info = gpu.types.GPUShaderCreateInfo()
        for name, typ in glsl.GLOSSY_INTERP_UNIFORMS:
            info.push_constant(_GPU_TYPES[typ], name)
        for slot, (name, _typ) in enumerate(glsl.GLOSSY_INTERP_SAMPLERS):
            info.sampler(slot, 'FLOAT_2D', name)
        info.image(0, 'RGBA32F', 'FLOAT_2D', glsl.GLOSSY_INTERP_IMAGE[0], qualifiers={'WRITE'})
        info.local_group_size(glsl.GLOSSY_INTERP_GROUP, 1, 1)
        info.compute_source(glsl.glossy_interp_body())
        _interp_shader = gpu.shader.create_from_info(info)
    return _interp_shader


def interpolates_on_gpu() -> bool:
    """Whether glossy coefficients are interpolated by the GPU here (GLOSSY_INTERPOLATION)."""
    if GLOSSY_INTERPOLATION not in ("auto", "gpu", "cpu"):
        raise ValueError(f"GLOSSY_INTERPOLATION must be 'auto', 'gpu' or 'cpu', got {GLOSSY_INTERPOLATION!r}")
    if GLOSSY_INTERPOLATION != "auto":
        return GLOSSY_INTERPOLATION == "gpu"
    if gpu.platform.device_type_get() == 'SOFTWARE':
        return False
    global _interp_unavailable
    if _interp_unavailable is None:
        try:
            interp_shader()
            _interp_unavailable = ""
        except Exception as exc:   # a backend or driver without the compute pass: the CPU's texture
            _interp_unavailable = str(exc) or type(exc).__name__
            print(f"shgrad: glossy coefficients interpolated on the CPU: the GPU's pass is unavailable "
                  f"({_interp_unavailable})")
    return not _interp_unavailable


def glossy_interpolation_label() -> str:
    """Where glossy coefficients are interpolated, in words for the panel (compiles nothing)."""
    if GLOSSY_INTERPOLATION in ("gpu", "cpu"):
        return f"on the {GLOSSY_INTERPOLATION.upper()} (GLOSSY_INTERPOLATION)"
    try:
        software = gpu.platform.device_type_get() == 'SOFTWARE'
    except Exception:   # no GPU context yet (background mode before any drawing)
        return "on the CPU until the viewport draws"
    if software:
        return "on the CPU (software renderer)"
    if _interp_unavailable:
        return "on the CPU (the GPU's pass is unavailable)"
    return "on the GPU"


def _vertex_buffer(name: str, data: np.ndarray):
    fmt = gpu.types.GPUVertFormat()
    fmt.attr_add(id=name, comp_type='F32', len=3, fetch_mode='FLOAT')
    vbo = gpu.types.GPUVertBuf(fmt, len(data))
    # float32 on the GPU: display precision; the radiance itself stays float64 in the core
    vbo.attr_fill(name, data if data.dtype == np.float32 and data.flags.c_contiguous
                  else np.ascontiguousarray(data, dtype=np.float32))
    return vbo


def _index_buffer(name: str, data: np.ndarray):
    fmt = gpu.types.GPUVertFormat()
    fmt.attr_add(id=name, comp_type='I32', len=1, fetch_mode='INT')
    vbo = gpu.types.GPUVertBuf(fmt, len(data))
    vbo.attr_fill(name, np.ascontiguousarray(data, dtype=np.int32))
    return vbo


def _float_texture(data: np.ndarray, fmt: str, comps: int):
    h, w = data.shape[0], data.shape[1]
    flat = np.ascontiguousarray(data, dtype=np.float32).reshape(-1)
    return gpu.types.GPUTexture((w, h), format=fmt, data=gpu.types.Buffer('FLOAT', h * w * comps, flat))


def radiance_for_upload(radiance: np.ndarray, buffer: np.ndarray | None) -> np.ndarray:
    """The radiance as a C-contiguous (M, 3) float32 array, written into `buffer`
    when it has that shape (a live edit then allocates nothing: a fresh 1.3 M-vertex
    float32 copy costs ~15 MB of page faults per edit), else into a new one."""
    radiance = np.asarray(radiance)
    shape = (radiance.shape[0], 3)
    if buffer is None or buffer.shape != shape or buffer.dtype != np.float32 or not buffer.flags.c_contiguous:
        buffer = np.empty(shape, dtype=np.float32)
    np.copyto(buffer, radiance.reshape(shape), casting="same_kind")
    return buffer


class _GPUPreview:
    """One scene's GPU objects: positions and indices (per bake), radiance (per edit)."""

    def __init__(self):
        self.geometry_version = -1
        self.radiance_version = -1
        self.positions = None
        self.indices = None
        self.culled = 0              # the first `culled` triangles are drawn with back-face culling
        self.triangle_count = 0
        self.batch = None
        self.uploads = 0   # radiance uploads, for tests and the panel
        self.radiance32 = None   # host-side float32 copy, reused by every upload of this preview
        self.glossy = None       # core.glossy.GlossyDraw of the radiance version drawn
        self.glossy_order = 0
        self.glossy_buffers = None   # (normals, indices) vertex buffers, per geometry
        self.glossy_textures = None  # (coefficients, table) textures, per radiance version
        self._glossy_table = None    # (table array, its texture): kept while the array stays
        self._per_bake = {}          # GlossyNodes' per-bake textures: name -> (what it is of, texture):
                                     # its array (kept by identity), or for "texture" its shape
        self.interpolations = 0      # GPU interpolation passes run, for tests

    def update(self, positions: np.ndarray, triangles: np.ndarray, radiance: np.ndarray,
               geometry_version: int, radiance_version: int, glossy=None, culled=None) -> None:
        if geometry_version != self.geometry_version:
            self.positions = _vertex_buffer("pos", positions)
            ordered, self.culled = culled_first(positions, triangles, culled)
            self.indices = gpu.types.GPUIndexBuf(type='TRIS', seq=ordered)
            self.triangle_count = len(ordered)
            self.geometry_version = geometry_version
            self.radiance_version = -1
            self.glossy_buffers = None
            self._per_bake = {}
        if radiance_version != self.radiance_version:
            # a new batch over the kept position and index buffers: only the radiance is uploaded
            self.batch = gpu.types.GPUBatch(type='TRIS', buf=self.positions, elem=self.indices)
            # A new vertex buffer each time (Blender frees a static buffer's host copy
            # after upload, so one already drawn is not refilled); the float32 staging
            # array it is filled from is the persistent one.
            self.radiance32 = radiance_for_upload(radiance, self.radiance32)
            self.batch.vertbuf_add(_vertex_buffer("radiance", self.radiance32))
            self.radiance_version = radiance_version
            self.uploads += 1
            self.glossy, self.glossy_textures, self.glossy_order = glossy, None, 0
            if glossy is not None:
                # the glossy variant reads normals and indices too (kept per geometry; a batch
                # holds its buffers, so the same ones join each new batch)
                if self.glossy_buffers is None:
                    self.glossy_buffers = (_vertex_buffer("normal", glossy.normals),
                                           _index_buffer("gloss_index", glossy.gloss_index))
                for vbo in self.glossy_buffers:
                    self.batch.vertbuf_add(vbo)
                # the lobe table is one cached array per order: uploaded again only when it changes
                table = (self._glossy_table[1] if self._glossy_table is not None
                         and self._glossy_table[0] is glossy.table else _float_texture(glossy.table, 'R32F', 1))
                self._glossy_table = (glossy.table, table)
                if isinstance(glossy, GlossyNodes):
                    coeffs = self._interpolate(glossy)
                else:
                    coeffs, self._per_bake = _float_texture(glossy.texture, 'RGBA32F', 4), {}
                self.glossy_textures = (coeffs, table)
                self.glossy_order = int(glossy.order)

    def _kept_texture(self, name: str, data: np.ndarray):
        """A per-bake texture of `data`, uploaded again only when data is another array."""
        kept = self._per_bake.get(name)
        if kept is None or kept[0] is not data:
            kept = self._per_bake[name] = (data, _float_texture(data, 'RGBA32F', 4))
        return kept[1]

    def _interpolate(self, nodes):
        """Uploads a GlossyNodes' per-edit arrays and runs the interpolation pass into the
        coefficient texture (made on the GPU, kept while its shape stays: the pass writes all of
        every record, the per-bake headers and visibility rows included)."""
        kept = self._per_bake.get("texture")
        if kept is None or kept[0] != tuple(nodes.texture_shape):
            h, w = nodes.texture_shape[:2]
            kept = self._per_bake["texture"] = (tuple(nodes.texture_shape),
                                                gpu.types.GPUTexture((w, h), format='RGBA32F'))
        coeffs = kept[1]
        sh = interp_shader()
        sh.bind()
        # the per-edit textures are held until the pass has run: dropping a GPUTexture frees it
        held = []
        for (name, _typ), key in zip(glsl.GLOSSY_INTERP_SAMPLERS, glsl.GLOSSY_INTERP_INPUTS):
            data = getattr(nodes, key)
            # (points and statics per bake; cells and corrections kept while no stiff correction changes)
            held.append(_float_texture(data, 'RGBA32F', 4) if key == "nodes" else self._kept_texture(key, data))
            sh.uniform_sampler(name, held[-1])
        for name, value in glsl.glossy_interp_uniform_values(nodes).items():
            (sh.uniform_float if isinstance(value, tuple) else sh.uniform_int)(name, value)
        sh.image(glsl.GLOSSY_INTERP_IMAGE[0], coeffs)
        # (dispatch is followed by Blender's own texture-fetch and image-access barrier, so the
        # draw that samples the texture next sees what the pass wrote)
        gpu.compute.dispatch(sh, *glsl.glossy_interp_groups(nodes.rows, nodes.order))
        self.interpolations += 1
        del held
        return coeffs


def _draw_sided(entry, sh) -> None:
    """Faces shaded on both sides with back-face culling (the camera's side shows), the rest
    without (render/faces.py). Blender without GPUBatch.draw_range draws all without culling."""
    if not entry.culled or not hasattr(entry.batch, "draw_range"):
        entry.batch.draw(sh)
        return
    gpu.state.face_culling_set('BACK')
    entry.batch.draw_range(sh, elem_start=0, elem_count=3 * entry.culled)
    gpu.state.face_culling_set('NONE')
    if entry.triangle_count > entry.culled:
        entry.batch.draw_range(sh, elem_start=3 * entry.culled, elem_count=3 * (entry.triangle_count - entry.culled))


def draw_preview(key: str, positions, triangles, radiance, view_projection, *, exposure: float = 0.0,
                 srgb_target: bool = True, geometry_version: int = 0, radiance_version: int = 0,
                 glossy=None, view_origin=(0.0, 0.0, 1.0, 0.0), culled=None) -> _GPUPreview:
    """Draws receivers into the bound framebuffer with depth testing; restores the GPU state it changed.

    view_projection: world -> clip (4x4, mathutils.Matrix or nested sequence).
    srgb_target: True for Blender's viewport overlay buffer (sRGB-encoded: the
    hardware applies the transfer function); False for a linear target.
    glossy: a core.glossy.GlossyDraw for this radiance version (None: diffuse only), shaded
    toward view_origin = (camera position, 1) or (direction toward an ortho camera, 0), world.
    culled: per vertex, whose faces are back-face culled besides the two-sided ones (render/faces.py
    culled_first: Receivers.culled), or True for every triangle (the emitters of emitter_mesh).
    """
    entry = _cache.get(key)
    if entry is None:
        entry = _cache[key] = _GPUPreview()
    entry.update(positions, triangles, radiance, geometry_version, radiance_version, glossy, culled)
    glossy_on = entry.glossy_textures is not None
    sh = shader(glossy_on)
    gpu.state.depth_test_set('LESS_EQUAL')
    gpu.state.depth_mask_set(True)   # so receivers of the preview also hide each other
    gpu.state.front_facing_set(False)    # counter-clockwise faces are the front
    gpu.state.blend_set('NONE')
    try:
        sh.bind()
        sh.uniform_float("view_projection", view_projection)
        sh.uniform_float("exposure", float(exposure))
        sh.uniform_float("depth_bias", DEPTH_BIAS)
        sh.uniform_int("srgb_target", int(bool(srgb_target)))
        sh.uniform_int("output_linear", 0)   # display values always: linear output is the headless path's
        if glossy_on:
            sh.uniform_float("view_origin", tuple(float(c) for c in view_origin))
            sh.uniform_int("glossy_order", entry.glossy_order)
            for (name, _typ), tex in zip(glsl.GLOSSY_SAMPLERS, entry.glossy_textures):
                sh.uniform_sampler(name, tex)
        _draw_sided(entry, sh)
    finally:
        gpu.state.depth_mask_set(False)
        gpu.state.depth_test_set('NONE')
        gpu.state.face_culling_set('NONE')
    return entry


def _draw_callback() -> None:
    """POST_VIEW handler: the current scene's preview, if there is one and it is current."""
    try:
        scene = bpy.context.scene
        if scene is None or not scene.shgrad.show_preview:
            return
        preview = state.get(scene.name)
        if preview is None or preview.stale:
            return  # a stale preview would show lighting for geometry that is no longer there
        c = preview.collected
        view = gpu.matrix.get_model_view_matrix()
        vp = gpu.matrix.get_projection_matrix() @ view
        draw_preview(scene.name, c.receivers.positions, c.receiver_triangles, _drawn(scene.name, preview), vp,
                     exposure=scene.shgrad.exposure, srgb_target=True,
                     geometry_version=preview.geometry_version, radiance_version=preview.radiance_version,
                     glossy=_glossy_for(scene.name, preview), view_origin=_view_origin(view),
                     culled=culled_vertices(c.receivers))
        # the emitters the camera sees, with their emission (they move with live light edits)
        e_pos, e_tri, e_rad = _emitters(scene.name, preview)
        if len(e_tri):
            draw_preview(f"{scene.name}/emitters", e_pos, e_tri, e_rad, vp, exposure=scene.shgrad.exposure,
                         srgb_target=True, geometry_version=preview.radiance_version,
                         radiance_version=preview.radiance_version, culled=True)
    except Exception as exc:  # never let a draw error spam every frame: switch the overlay off
        print(f"shgrad: overlay disabled after a drawing error: {exc}")
        disable()


_drawn_cache: dict = {}   # scene -> (radiance array, its version, radiance + emission)


def _drawn(key: str, preview):
    """The receivers' radiance plus what they emit (render/faces.py drawn_radiance), made once
    per radiance version: the overlay draws every frame but uploads only on a new version."""
    if getattr(preview.collected.receivers, "emission", None) is None:
        return preview.radiance
    kept = _drawn_cache.get(key)
    if kept is None or kept[0] is not preview.radiance or kept[1] != preview.radiance_version:
        kept = _drawn_cache[key] = (preview.radiance, preview.radiance_version,
                                    drawn_radiance(preview.collected.receivers, preview.radiance))
    return kept[2]


def _emitters(key: str, preview):
    """The emitter mesh (render/faces.py emitter_mesh) of the preview's lights, made once per
    radiance version (every light edit bumps it), not at every redraw."""
    kept = _emitter_cache.get(key)
    if kept is None or kept[0] != preview.radiance_version or kept[1] is not preview.bake.lights:
        kept = _emitter_cache[key] = (preview.radiance_version, preview.bake.lights,
                                      emitter_mesh(preview.bake.lights, preview.light_seen))
    return kept[2]


_emitter_cache: dict = {}   # scene -> (radiance version, its LightSet, emitter mesh)


def _glossy_for(key: str, preview):
    """The GlossyDraw of the preview's current radiance version (None without glossy receivers),
    made by the core only when the radiance changed since the last draw."""
    from ..core import glossy
    from ..core import glossy_nodes

    entry = _cache.get(key)
    bake = getattr(preview, "bake", None)
    if bake is None or bake.glossy is None or len(bake.glossy) == 0:
        return None
    if entry is not None and entry.radiance_version == preview.radiance_version \
            and entry.geometry_version == preview.geometry_version:
        return entry.glossy
    previous = entry.glossy if entry is not None and entry.geometry_version == preview.geometry_version else None
    make = glossy_nodes.draw_nodes if interpolates_on_gpu() else glossy.draw_inputs
    kind = glossy_nodes.GlossyNodes if make is glossy_nodes.draw_nodes else glossy.GlossyDraw
    return make(bake, previous=previous if isinstance(previous, kind) else None)


def _view_origin(view) -> tuple:
    """(eye position, 1) for a perspective viewport, (direction toward the viewer, 0) for an
    orthographic one, in world space, from the view matrix."""
    inv = view.inverted()
    rv3d = getattr(bpy.context, "region_data", None)
    if rv3d is not None and not rv3d.is_perspective:
        z = inv.col[2].xyz.normalized()
        return (z.x, z.y, z.z, 0.0)
    t = inv.translation
    return (t.x, t.y, t.z, 1.0)


def wanted() -> bool:
    """Whether any scene has a preview to show (a preview exists and its toggle is on)."""
    try:
        scenes = {s.name: s for s in bpy.data.scenes}
    except AttributeError:  # bpy.data is restricted while add-ons register
        return False
    return any(name in scenes and scenes[name].shgrad.show_preview for name in state.scene_names())


def enable() -> None:
    global _handle
    if _handle is None:
        _handle = bpy.types.SpaceView3D.draw_handler_add(_draw_callback, (), 'WINDOW', 'POST_VIEW')


def release(key: str | None = None) -> None:
    """Frees GPU objects of one scene (or all). Dropping the Python objects frees them in Blender."""
    if key is None:
        _cache.clear()
        _drawn_cache.clear()
        _emitter_cache.clear()
    else:
        _cache.pop(key, None)
        _cache.pop(f"{key}/emitters", None)
        _drawn_cache.pop(key, None)
        _emitter_cache.pop(key, None)


def disable() -> None:
    """Removes the draw handler and frees every GPU object, shader included."""
    global _handle, _shader, _glossy_shader, _interp_shader
    if _handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_handle, 'WINDOW')
        _handle = None
    release()
    _shader = _glossy_shader = _interp_shader = None


def is_enabled() -> bool:
    return _handle is not None


def sync() -> None:
    """Handler present iff some preview exists; GPU objects of scenes without a preview freed."""
    for key in list(_cache):
        if state.get(key) is None:
            release(key)
    if wanted():
        enable()
    else:
        disable()
    tag_redraw()


def tag_redraw() -> None:
    wm = getattr(bpy.context, "window_manager", None)
    if wm is None:
        return
    for window in wm.windows:
        for area in window.screen.areas:
            if area.type == 'VIEW_3D':
                area.tag_redraw()
