"""The headless preview renderer: receivers with their PRT radiance, seen by a scene camera.

Draws with moderngl on a standalone EGL context (Mesa llvmpipe works: no
display, no GPU needed) using the same GLSL as the viewport overlay
(``render/glsl.py``), into an RGBA32F colour attachment with a depth buffer.
The shader runs in its linear mode (``output_linear``): pixels are radiance
x 2^exposure, neither clamped nor view-transformed, ready for EXR; PNGs go
through ``image_io.write_png`` (the Standard view transform, in numpy).

Pixels, as Cycles has them with a BOX filter of width 1: pixel (i, j) covers
the square [i, i+1] x [j, j+1] of the view plane and its value is the
average over that square. The rasteriser point-samples: with ``samples`` =
N it evaluates the N x N sub-pixel centres (i + (k + 1/2)/N, ...) and
averages them, so N = 1 samples the pixel centre and larger N converges to
the box average (edges antialiased, coverage fractional).

Alpha is coverage: a sample on a receiver counts (radiance, 1), a sample off
every receiver counts ``background``; the pixel is their mean. With the
default transparent black background that is premultiplied colour and
alpha = covered fraction, as Cycles' transparent film gives.

GL context: one per process, created on first use and reused. moderngl and
Blender's ``gpu`` module share the thread's current GL context (STACK.md),
so every GL call here runs inside ``gl()``: ``with ctx:`` makes this context
current, and the EGL context current before (Blender's, or none) is put back
afterwards, as it is after creating the context. So this never draws into,
or unbinds, Blender's context.

Precision: positions are uploaded as float32 *relative to the centre of
their bounding box* (the offset is folded into the float64 view-projection
matrix), so a scene far from the origin keeps sub-millimetre vertices.
Never imports bpy.
"""
from __future__ import annotations

import ctypes
import threading
from contextlib import contextmanager

import numpy as np

from ..core.errors import InvalidInputError, ShgradError
from . import glsl
from .camera import Camera
from .faces import culled_first

# Tiles of at most this many rendered (super-sampled) pixels a side: bounds
# the attachment's memory (4096^2 RGBA32F = 256 MB) whatever the image size
# and sample count, and stays far below GL_MAX_TEXTURE_SIZE.
MAX_TILE = 4096

_lock = threading.RLock()
_ctx = None


class HeadlessGLError(ShgradError, RuntimeError):
    """No headless OpenGL context could be created (moderngl or EGL missing or failing)."""


# -- the process's context ---------------------------------------------------
_EGL_DRAW, _EGL_READ = 0x3059, 0x305A
_egl = False   # libEGL through ctypes once loaded; None where it cannot be loaded


def _egl_lib():
    global _egl
    if _egl is False:
        try:
            egl = ctypes.CDLL("libEGL.so.1")
        except OSError:
            egl = None
        else:
            for name in ("eglGetCurrentDisplay", "eglGetCurrentContext", "eglGetCurrentSurface"):
                getattr(egl, name).restype = ctypes.c_void_p
            egl.eglGetCurrentSurface.argtypes = [ctypes.c_int]
            egl.eglMakeCurrent.argtypes = [ctypes.c_void_p] * 4
            egl.eglMakeCurrent.restype = ctypes.c_uint
        _egl = egl
    return _egl


def _egl_save():
    """(display, draw, read, context) current on this thread; None without libEGL."""
    egl = _egl_lib()
    if egl is None:
        return None
    return (egl.eglGetCurrentDisplay(), egl.eglGetCurrentSurface(_EGL_DRAW),
            egl.eglGetCurrentSurface(_EGL_READ), egl.eglGetCurrentContext())


def _egl_restore(saved) -> None:
    """Makes `saved` current again: the caller's context (Blender's), or none at all."""
    egl = _egl_lib()
    if egl is None or saved is None:
        return
    dpy, draw, read, old = saved
    if old:
        egl.eglMakeCurrent(dpy, draw, read, old)
    else:
        now = egl.eglGetCurrentDisplay()
        if now:
            egl.eglMakeCurrent(now, None, None, None)


def context():
    """The process's moderngl context (standalone EGL, GL >= 3.3), created on first call.
    Use it only inside ``with gl():``."""
    global _ctx
    with _lock:
        if _ctx is None:
            try:
                import moderngl
            except ImportError as exc:
                raise HeadlessGLError(f"the headless renderer needs moderngl: {exc}") from exc
            saved = _egl_save()
            try:
                # creating a standalone context leaves it current: put the caller's back
                _ctx = moderngl.create_standalone_context(backend="egl", require=330)
            except Exception as exc:
                raise HeadlessGLError(f"cannot create a headless EGL OpenGL context: {exc}") from exc
            finally:
                _egl_restore(saved)
        return _ctx


@contextmanager
def gl():
    """Our context current for the block, the thread's previous EGL context current again after.

    ``with ctx:`` alone is not enough in a Blender process: glcontext's EGL
    backend releases the context on exit instead of restoring the one that
    was current, which leaves Blender's GPU module without its context
    (GPUOffScreen then fails). So the previous EGL state is saved and put
    back here. The lock keeps two threads from sharing the context at once."""
    ctx = context()
    with _lock:
        saved = _egl_save()
        try:
            with ctx:
                yield ctx
        finally:
            _egl_restore(saved)


# -- input checks --------------------------------------------------------------
def _check(positions, triangles, radiance=None):
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise InvalidInputError(f"positions must be (M, 3), got shape {pos.shape}")
    if not np.isfinite(pos).all():
        raise InvalidInputError("positions contain NaN or infinity")
    tri = np.asarray(triangles)
    if tri.ndim != 2 or tri.shape[1] != 3:
        raise InvalidInputError(f"triangles must be (T, 3), got shape {tri.shape}")
    if tri.size and not np.issubdtype(tri.dtype, np.integer):
        raise InvalidInputError(f"triangles must hold integer vertex indices, got {tri.dtype}")
    if tri.size and (tri.min() < 0 or tri.max() >= len(pos)):
        raise InvalidInputError(f"triangle indices must lie in [0, {len(pos)}), got [{tri.min()}, {tri.max()}]")
    if radiance is not None:
        _check_radiance(radiance, len(pos))
    return pos, np.ascontiguousarray(tri, dtype=np.uint32)


def _check_radiance(radiance, m):
    rad = np.asarray(radiance)
    if rad.shape != (m, 3):
        raise InvalidInputError(f"radiance must be ({m}, 3) like positions, got shape {rad.shape}")
    if not np.isfinite(rad).all():
        raise InvalidInputError("radiance contains NaN or infinity")
    return rad


def _tile_matrix(x0, x1, y0, y1, w, h) -> np.ndarray:
    """Clip-space remap that stretches the NDC window of output pixels [x0, x1) x [y0, y1)
    (y counted from the bottom, as GL does) onto the whole viewport."""
    sx, sy = w / (x1 - x0), h / (y1 - y0)
    cx, cy = (x0 + x1) / w - 1.0, (y0 + y1) / h - 1.0
    t = np.eye(4)
    t[0, 0], t[0, 3] = sx, -sx * cx
    t[1, 1], t[1, 3] = sy, -sy * cy
    return t


def _draw_sided(ctx, vao, culled: int, count: int) -> None:
    """Faces shaded on both sides with back-face culling (the camera's side shows), the rest
    without (render/faces.py)."""
    import moderngl

    if culled:
        ctx.enable(moderngl.CULL_FACE)
        vao.render(moderngl.TRIANGLES, vertices=3 * culled, first=0)
        ctx.disable(moderngl.CULL_FACE)
    if count > culled:
        vao.render(moderngl.TRIANGLES, vertices=3 * (count - culled), first=3 * culled)


# -- the renderer -----------------------------------------------------------------
class PreviewRenderer:
    """A receiver mesh on the headless GPU: positions and triangles uploaded once, radiance
    replaceable (a light edit or a new frame uploads only the radiance), drawn from any camera.
    culled: per vertex, whose faces are drawn back-face culled besides the two-sided ones
    (Receivers.culled: Backface Culling materials; render/faces.py culled_first)."""

    def __init__(self, positions, triangles, radiance=None, culled=None):
        pos, tri = _check(positions, triangles)
        self.vertex_count = len(pos)
        self.triangle_count = len(tri)
        # float32 on the GPU, relative to the bounding-box centre: the float64 offset goes into
        # the view-projection matrix instead, where it cancels against the camera's position
        self.origin = 0.5 * (pos.min(axis=0) + pos.max(axis=0)) if len(pos) else np.zeros(3)
        rel = np.ascontiguousarray(pos - self.origin, dtype=np.float32)
        self.ctx = context()
        self._fbo = self._fbo_size = None
        self._rad = self._vao = None
        self._have_radiance = False
        self._glossy = None          # dict of the glossy variant's GL objects (set_glossy)
        self._emitters = None        # (vao, buffers, triangles) of set_emitters, drawn culled
        with gl():
            vs, fs = glsl.standalone_sources(330)
            self.program = self.ctx.program(vertex_shader=vs, fragment_shader=fs)
            self._pos = self.ctx.buffer(rel) if len(rel) else None
            ordered, self._culled = culled_first(pos, tri, culled)
            self._ibo = self.ctx.buffer(ordered) if len(tri) else None
        if radiance is not None:
            self.set_radiance(radiance)

    def set_radiance(self, radiance) -> None:
        """Per-vertex linear RGB radiance (M, 3); uploaded as float32 (display precision)."""
        rad = np.ascontiguousarray(_check_radiance(radiance, self.vertex_count), dtype=np.float32)
        if self._pos is None or self._ibo is None:
            self._have_radiance = True
            return
        with gl():
            if self._rad is None:
                self._rad = self.ctx.buffer(rad)
                self._vao = self.ctx.vertex_array(
                    self.program, [(self._pos, "3f", "pos"), (self._rad, "3f", "radiance")],
                    index_buffer=self._ibo, index_element_size=4)
            else:
                self._rad.write(rad)
        self._have_radiance = True

    def set_emitters(self, positions, triangles, radiance) -> None:
        """The emitters the camera sees (render/faces.py emitter_mesh): drawn after the receivers
        with the diffuse program, their radiance as given, every triangle back-face culled."""
        pos, tri = _check(positions, triangles)
        rad = np.ascontiguousarray(_check_radiance(radiance, len(pos)), dtype=np.float32)
        self._release_emitters()
        if len(tri) == 0:
            return
        rel = np.ascontiguousarray(pos - self.origin, dtype=np.float32)   # the receivers' frame
        with gl():
            bufs = [self.ctx.buffer(rel), self.ctx.buffer(rad), self.ctx.buffer(tri)]
            vao = self.ctx.vertex_array(self.program, [(bufs[0], "3f", "pos"), (bufs[1], "3f", "radiance")],
                                        index_buffer=bufs[2], index_element_size=4)
        self._emitters = (vao, bufs, len(tri))

    def _release_emitters(self) -> None:
        if getattr(self, "_emitters", None) is not None:
            with gl():
                vao, bufs, _ = self._emitters
                for obj in (vao, *bufs):
                    obj.release()
        self._emitters = None

    def set_glossy(self, glossy) -> None:
        """Glossy receivers (a core.glossy.GlossyDraw or GlossyNodes, or None for diffuse only):
        drawn with the glossy variant of the shared shader, the lobe evaluated per vertex toward
        the camera. Normals and indices are uploaded once per mesh, and again only when they are
        other arrays than last time (a light edit keeps them). A GlossyDraw's texture is
        uploaded whole; with GlossyNodes the texture is made on the GPU and each call uploads
        the nodes and runs the interpolation pass (glossy_interp.glsl) into it (the headers and
        visibility rows go up once per bake), which needs OpenGL 4.3."""
        from ..core.glossy_nodes import GlossyNodes

        if glossy is None:
            self._release_glossy()
            return
        m = self.vertex_count
        if glossy.normals.shape != (m, 3) or glossy.gloss_index.shape != (m,):
            raise InvalidInputError(f"glossy normals/gloss_index must be ({m}, 3) / ({m},)")
        if self._pos is None or self._ibo is None:
            return
        if not self._have_radiance:
            raise InvalidInputError("set_radiance() before set_glossy()")
        on_gpu = isinstance(glossy, GlossyNodes)
        if on_gpu and self.ctx.version_code < 430:
            raise HeadlessGLError(f"interpolating glossy coefficients on the GPU needs OpenGL 4.3, this "
                                  f"context has {self.ctx.version_code}: use glossy.draw_inputs instead")
        g = self._glossy
        with gl():
            if g is None:
                vs, fs = glsl.standalone_sources(330, glossy=True)
                prog = self.ctx.program(vertex_shader=vs, fragment_shader=fs)
                nrm = self.ctx.buffer(np.ascontiguousarray(glossy.normals, dtype=np.float32))
                idx = self.ctx.buffer(np.ascontiguousarray(glossy.gloss_index, dtype=np.int32))
                vao = self.ctx.vertex_array(
                    prog, [(self._pos, "3f", "pos"), (self._rad, "3f", "radiance"), (nrm, "3f", "normal"),
                           (idx, "1i", "gloss_index")], index_buffer=self._ibo, index_element_size=4)
                g = self._glossy = dict(program=prog, normals=nrm, index=idx, vao=vao)
            else:
                if g.get("normals_src") is not glossy.normals:
                    g["normals"].write(np.ascontiguousarray(glossy.normals, dtype=np.float32))
                if g.get("index_src") is not glossy.gloss_index:
                    g["index"].write(np.ascontiguousarray(glossy.gloss_index, dtype=np.int32))
            g["normals_src"], g["index_src"] = glossy.normals, glossy.gloss_index
            if on_gpu:   # made here, filled by the pass
                self._texture("tex", None, 4, shape=glossy.texture_shape)
            else:        # a GlossyDraw's texture changes at every call
                self._texture("tex", glossy.texture, 4)
            self._texture("table", glossy.table, 1, always=False)
            g["order"] = int(glossy.order)
            if on_gpu:
                self._interpolate_on_gpu(glossy)

    def _texture(self, key: str, data: np.ndarray | None, comps: int, always: bool = True, shape=None):
        """The glossy texture `key` holding `data` (float32, (H, W, comps)): made when missing or
        of another size, else rewritten when `always` or when data is another array than last
        time. data None: uninitialised, of `shape` (a pass fills it), made only when missing or
        of another size."""
        g = self._glossy
        tex = g.get(key)
        h, w = (data.shape if data is not None else shape)[:2]
        if tex is None or tex.size != (w, h):
            if tex is not None:
                tex.release()
            import moderngl

            tex = g[key] = self.ctx.texture(
                (w, h), comps, data=None if data is None else np.ascontiguousarray(data, dtype=np.float32), dtype="f4")
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)   # texelFetch only
        elif data is not None and (always or g.get(key + "_src") is not data):
            tex.write(np.ascontiguousarray(data, dtype=np.float32))
        g[key + "_src"] = data
        return tex

    def _interpolate_on_gpu(self, nodes) -> None:
        """Uploads the per-edit arrays of a GlossyNodes and runs the interpolation pass into the
        coefficient texture."""
        g = self._glossy
        cs = g.get("interp")
        if cs is None:
            cs = g["interp"] = self.ctx.compute_shader(glsl.standalone_interp_source(430))
        for unit, ((name, _typ), key) in enumerate(zip(glsl.GLOSSY_INTERP_SAMPLERS, glsl.GLOSSY_INTERP_INPUTS)):
            # (points and statics per bake; cells and corrections rewritten only as other arrays:
            # a stiff correction changed)
            self._texture("interp_" + key, getattr(nodes, key), 4, always=key == "nodes").use(location=unit)
            cs[name].value = unit
        for name, value in glsl.glossy_interp_uniform_values(nodes).items():
            cs[name].value = value
        g["tex"].bind_to_image(0, read=False, write=True)
        cs.run(*glsl.glossy_interp_groups(nodes.rows, nodes.order))
        self.ctx.memory_barrier()

    def glossy_texture(self) -> np.ndarray | None:
        """The coefficient texture as the GPU holds it, (H, W, 4) float32 (None without glossy):
        what the draw reads, for tests of the interpolation pass."""
        g = self._glossy
        if g is None or g.get("tex") is None:
            return None
        with gl():
            w, h = g["tex"].size
            return np.frombuffer(g["tex"].read(), np.float32).reshape(h, w, 4).copy()

    def _release_glossy(self) -> None:
        g, self._glossy = self._glossy, None
        if g is None:
            return
        with gl():
            # every GL object it holds (the "_src" entries are the host arrays they came from)
            for key, obj in g.items():
                if not key.endswith("_src") and hasattr(obj, "release"):
                    obj.release()

    def _framebuffer(self, w, h):
        if self._fbo_size != (w, h):
            if self._fbo is not None:
                self._release_fbo()
            colour = self.ctx.texture((w, h), 4, dtype="f4")         # RGBA32F: linear, unclamped
            depth = self.ctx.depth_renderbuffer((w, h))
            self._fbo = self.ctx.framebuffer(color_attachments=[colour], depth_attachment=depth)
            self._fbo_size = (w, h)
        return self._fbo

    def _release_fbo(self):
        for a in (*self._fbo.color_attachments, self._fbo.depth_attachment):
            a.release()
        self._fbo.release()
        self._fbo = self._fbo_size = None

    def render(self, camera: Camera, *, exposure: float = 0.0, background=(0.0, 0.0, 0.0, 0.0),
               samples: int = 1) -> np.ndarray:
        """(H, W, 4) float32: linear RGB x 2^exposure and alpha (coverage), rows top-down."""
        if not self._have_radiance:
            raise InvalidInputError("set_radiance() before render()")
        if not isinstance(camera, Camera):
            raise InvalidInputError(f"camera must be a shgrad Camera, got {type(camera).__name__}")
        n = int(samples)
        if n < 1 or n != samples:
            raise InvalidInputError(f"samples must be a positive integer (N x N per pixel), got {samples!r}")
        bg = tuple(float(c) for c in background)
        if len(bg) != 4:
            raise InvalidInputError(f"background must be RGBA, got {background!r}")
        w, h = camera.pixel_size()
        image = np.empty((h, w, 4), np.float32)           # GL order (rows bottom-up) until the end
        if self._vao is None:                             # nothing to draw: background everywhere
            image[:] = bg
            return image
        shift = np.eye(4)
        shift[:3, 3] = self.origin
        vp = camera.view_projection() @ shift             # float64; float32 only on upload
        step = max(1, MAX_TILE // n)                      # output pixels per tile side
        tw, th = min(w, step), min(h, step)
        import moderngl

        with gl():
            fbo = self._framebuffer(tw * n, th * n)
            g = self._glossy
            p = self.program if g is None else g["program"]
            vao = self._vao if g is None else g["vao"]
            if g is not None:
                # the viewer in the uploaded (origin-relative) frame, float64 until the upload
                mw = camera.matrix_world
                if camera.type == "ORTHO":
                    back = mw[:3, 2] / np.linalg.norm(mw[:3, 2])     # the camera looks down its -Z
                    p["view_origin"].value = (*back.tolist(), 0.0)
                else:
                    p["view_origin"].value = (*(mw[:3, 3] - self.origin).tolist(), 1.0)
                p["glossy_order"].value = g["order"]
                g["tex"].use(location=0)
                g["table"].use(location=1)
                p["glossy_coeffs"].value = 0
                p["glossy_table"].value = 1
            p["exposure"].value = float(exposure)
            p["depth_bias"].value = 0.0                    # no solid-shaded copy to win against here
            p["srgb_target"].value = 0
            p["output_linear"].value = 1
            self.ctx.enable(moderngl.DEPTH_TEST)
            self.ctx.disable(moderngl.BLEND)
            self.ctx.front_face, self.ctx.cull_face = "ccw", "back"
            self.ctx.depth_func = "<"
            for y0 in range(0, h, th):
                y1 = min(h, y0 + th)
                for x0 in range(0, w, tw):
                    x1 = min(w, x0 + tw)
                    vw, vh = (x1 - x0) * n, (y1 - y0) * n
                    m = _tile_matrix(x0, x1, y0, y1, w, h) @ vp
                    # GLSL mat4 uniforms are column-major: numpy's transpose, row-major bytes
                    p["view_projection"].write(np.ascontiguousarray(m.T, dtype=np.float32).tobytes())
                    fbo.use()
                    fbo.viewport = (0, 0, vw, vh)
                    fbo.clear(*bg, depth=1.0, viewport=(0, 0, vw, vh))
                    _draw_sided(self.ctx, vao, self._culled, self.triangle_count)
                    if self._emitters is not None:
                        if g is not None:
                            self.program["view_projection"].write(
                                np.ascontiguousarray(m.T, dtype=np.float32).tobytes())
                            for name, value in (("exposure", float(exposure)), ("depth_bias", 0.0),
                                                ("srgb_target", 0), ("output_linear", 1)):
                                self.program[name].value = value
                        _draw_sided(self.ctx, self._emitters[0], self._emitters[2], self._emitters[2])
                    sub = np.empty((vh, vw, 4), np.float32)
                    fbo.read_into(sub, viewport=(0, 0, vw, vh), components=4, dtype="f4")
                    if n > 1:   # the box filter: mean of the N x N sub-pixel samples
                        sub = sub.reshape(y1 - y0, n, x1 - x0, n, 4).mean(axis=(1, 3), dtype=np.float64)
                    image[y0:y1, x0:x1] = sub
        return image[::-1].copy()

    def release(self) -> None:
        """Frees this mesh's GPU objects (the context itself stays for the next renderer)."""
        self._release_glossy()
        self._release_emitters()
        with gl():
            if self._fbo is not None:
                self._release_fbo()
            for obj in (self._vao, self._rad, self._pos, self._ibo, self.program):
                if obj is not None:
                    obj.release()
        self._vao = self._rad = self._pos = self._ibo = self.program = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def render_preview(camera: Camera, positions, triangles, radiance, *, exposure: float = 0.0,
                   background=(0.0, 0.0, 0.0, 0.0), samples: int = 1, glossy=None, emitters=None,
                   culled=None) -> np.ndarray:
    """Renders receivers (positions (M, 3) world, triangles (T, 3) vertex indices, radiance (M, 3)
    linear RGB per vertex) from ``camera``.

    Returns (H, W, 4) float32, rows top-down: RGB = radiance x 2^exposure interpolated
    linearly (perspective-correct) across each triangle, nearest surface wins (depth test),
    alpha = coverage; (H, W) = camera.pixel_size()[::-1]. samples = N averages N x N
    sub-pixel samples (box filter); 1 samples pixel centres. glossy: a core.glossy.GlossyDraw
    for receivers with a GGX lobe (evaluated per vertex toward the camera), else diffuse only.
    emitters: (positions, triangles, radiance) of the lights the camera sees (render/faces.py
    emitter_mesh), drawn with their radiance and back-face culling. culled: see PreviewRenderer."""
    with PreviewRenderer(positions, triangles, radiance, culled) as r:
        if glossy is not None:
            r.set_glossy(glossy)
        if emitters is not None:
            r.set_emitters(*emitters)
        return r.render(camera, exposure=exposure, background=background, samples=samples)
