"""A Cycles render of the scene set up to be compared with the shgrad preview.

The preview shows direct, unshadowed, diffuse light from polygonal lights and
nothing else, drawn by a rasteriser through the scene camera. For a Cycles
image to be comparable, every other path must be switched off (STACK.md,
"Cycles as ground truth"):

  - CPU, fixed seed, no animated seed, no adaptive sampling, no denoising:
    the pixels are bit-identical from run to run and across thread counts;
  - BOX pixel filter of width 1 (a rasteriser has no reconstruction filter);
  - all bounces 0, caustics off, no clamping: direct light only;
  - when the preview is unshadowed, no surface blocks a light: every geometry
    object gets ``visible_shadow = False``, and those that do not emit are also
    invisible to diffuse, glossy and transmission rays (the camera still sees
    them). Without the second part Cycles' multiple importance sampling still
    blocks light: its BSDF-sampled rays end on the floor, and a constant world
    came out up to 5 % dark on a cube's sides (measured on the light_kinds scene:
    the preview / Cycles ratio's median 1.016 before, 1.000 after);
  - the world only when the preview lights with it (light_objects.world_light: a
    world visible to diffuse rays with a surface); otherwise it is detached;
    the film is transparent, which also gives a coverage alpha;
  - Standard view transform, no look, exposure 0, gamma 1, no curves, film
    exposure 1, no compositor, no sequencer, no motion blur, no depth of
    field, no border crop. The EXR holds scene-linear values.

Every setting changed here is recorded and restored afterwards (also when
the render fails), and the .blend is never saved. The render goes to an EXR
in a temporary directory and is read back with OpenImageIO, rows top-down.

Not matched (say so when comparing): the preview evaluates the viewport
depsgraph while Cycles renders with render-time settings (modifier levels,
``hide_render``, Simplify); lights the preview leaves out (spot, sun,
narrow spread) still light the Cycles image.

This module only converts and calls: the comparison maths is in
``shgrad_addon.render.compare`` (bpy-free).
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import bpy
import numpy as np

from ..core.errors import ShgradError
from .collect import GEOMETRY_TYPES, emissive_objects
from .light_objects import world_light

__all__ = ["render_reference", "ReferenceRenderError", "REFERENCE_NOTES"]


REFERENCE_NOTES = (
    "Cycles reference: direct light only (all bounces 0, caustics off), BOX filter width 1, "
    "Standard view transform, fixed seed, no adaptive sampling or denoising",
    "the world is kept when the preview lights with it, else detached for the reference render",
)


class ReferenceRenderError(ShgradError):
    """Cycles did not produce a readable image."""


class _Overrides:
    """Sets attributes and puts every one back, in reverse order, on exit."""

    def __init__(self):
        self._saved = []

    def set(self, owner, attr: str, value) -> None:
        if owner is None or not hasattr(owner, attr):
            return  # a setting this Blender version does not have
        old = getattr(owner, attr)
        if old == value:
            return
        self._saved.append((owner, attr, old))
        setattr(owner, attr, value)

    def later(self, undo) -> None:
        """Calls undo() on exit, in its turn among the restored settings."""
        self._saved.append((None, undo, None))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        for owner, attr, old in reversed(self._saved):
            try:
                if owner is None:
                    attr()
                else:
                    setattr(owner, attr, old)
            except (AttributeError, TypeError, ReferenceError, RuntimeError):
                pass  # the ID went away (cannot happen in a batch run; never mask the real error)
        self._saved.clear()
        return False


# Light objects by the kind (core.light_shapes.LIGHT_KINDS) their light is previewed as
LIGHT_KIND_OF_TYPE = {"AREA": "area", "POINT": "point", "SPOT": "spot", "SUN": "sun"}


def render_reference(scene, samples: int, *, resolution_percentage: int | None = None, unshadowed: bool = True,
                     seed: int = 0, threads: int = 0, kinds=None, emitting=None) -> np.ndarray:
    """Renders `scene` from its camera with Cycles set up for comparison with the
    preview (see the module docstring). Returns linear RGBA float32 (H, W, 4),
    rows top-down, at the scene's output resolution (x `resolution_percentage`
    when given, else the scene's own percentage).

    kinds: the light kinds (core.light_shapes.LIGHT_KINDS) this render keeps, None: all; the
    others are left out (_keep_only: Light objects by type; `emitting`, the names of the emissive
    mesh objects (default: collect.emissive_objects), for "mesh"; the world), while what casts
    shadows still does: the renders of every kind add up to the whole.

    threads: 0 lets Cycles choose; the pixels do not depend on it."""
    if scene.camera is None:
        raise ReferenceRenderError(f"scene '{scene.name}' has no camera")
    if int(samples) < 1:
        raise ReferenceRenderError(f"samples must be >= 1, got {samples}")
    r, c, v = scene.render, scene.cycles, scene.view_settings
    with tempfile.TemporaryDirectory(prefix="shgrad-cycles-") as tmp, _Overrides() as o:
        path = Path(tmp) / "reference.exr"
        o.set(r, "engine", "CYCLES")
        o.set(c, "device", "CPU")
        o.set(c, "samples", int(samples))
        o.set(c, "seed", int(seed))
        o.set(c, "use_animated_seed", False)
        o.set(c, "use_adaptive_sampling", False)
        o.set(c, "use_denoising", False)
        o.set(c, "pixel_filter_type", "BOX")
        o.set(c, "filter_width", 1.0)
        for attr in ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
                     "volume_bounces", "transparent_max_bounces"):
            o.set(c, attr, 0)
        o.set(c, "caustics_reflective", False)
        o.set(c, "caustics_refractive", False)
        o.set(c, "sample_clamp_direct", 0.0)
        o.set(c, "sample_clamp_indirect", 0.0)
        o.set(c, "film_exposure", 1.0)
        o.set(r, "film_transparent", True)
        o.set(r, "use_compositing", False)
        o.set(r, "use_sequencer", False)
        o.set(r, "use_motion_blur", False)
        o.set(r, "use_border", False)
        if resolution_percentage is not None:
            o.set(r, "resolution_percentage", int(resolution_percentage))
        if threads:
            o.set(r, "threads_mode", "FIXED")
            o.set(r, "threads", int(threads))
        o.set(v, "view_transform", "Standard")
        o.set(v, "look", "None")
        o.set(v, "exposure", 0.0)
        o.set(v, "gamma", 1.0)
        o.set(v, "use_curve_mapping", False)
        if world_light(scene) is None:   # the preview has no light from this world
            o.set(scene, "world", None)
        cam = scene.camera.data
        if getattr(cam, "dof", None) is not None:
            o.set(cam.dof, "use_dof", False)
        if emitting is None:
            emitting = emissive_objects(scene)
        emitting = set(emitting)
        if unshadowed:
            for ob in scene.objects:
                if ob.type in GEOMETRY_TYPES:
                    o.set(ob, "visible_shadow", False)
                    if ob.name not in emitting:
                        for attr in ("visible_diffuse", "visible_glossy", "visible_transmission"):
                            o.set(ob, attr, False)
        if kinds is not None:
            _keep_only(o, scene, set(kinds), emitting)
        im = r.image_settings
        o.set(im, "file_format", "OPEN_EXR")
        o.set(im, "color_mode", "RGBA")
        o.set(im, "color_depth", "32")
        o.set(im, "exr_codec", "ZIP")
        o.set(r, "use_file_extension", False)
        o.set(r, "filepath", str(path))
        bpy.ops.render.render(write_still=True, scene=scene.name)
        if not path.exists():
            raise ReferenceRenderError("Cycles wrote no image (render cancelled or failed)")
        return _read_rgba(path)


def _keep_only(o: _Overrides, scene, kinds: set, emitting: set) -> None:
    """Leaves the light of every kind not in `kinds` out of the render (render_reference).

    Cycles' light sampling picks among the lights in the scene whether or not a surface may see
    them: a light only made invisible to diffuse rays still takes its share of the samples, and
    those come back black (measured: a constant world alone came out 1.6-4.9 % dark in a third
    of the pixels, 64 spp, with the other five lights invisible; exact when they were gone).
    So a light left out is taken out of the scene: Light objects are hidden from the render,
    the world detached; an emissive mesh stays (it is geometry: it stops shadow rays, the camera
    sees it, it may reflect) but is light-linked to an empty collection, which Cycles' light
    tree leaves out for every receiver."""
    nothing = None
    for ob in scene.objects:
        if ob.type == "LIGHT":
            off = LIGHT_KIND_OF_TYPE.get(ob.data.type) not in kinds
        else:
            off = ob.name in emitting and "mesh" not in kinds
        if not off:
            continue
        if ob.type == "LIGHT":
            o.set(ob, "hide_render", True)
        else:
            if nothing is None:
                # (an empty receiver collection means "no linking": it holds one object, in no scene)
                nothing = bpy.data.collections.new("shgrad-lights-nothing")
                nobody = bpy.data.objects.new("shgrad-lit-by-nothing", None)
                nothing.objects.link(nobody)
                o.later(lambda c=nothing, d=nobody: (bpy.data.objects.remove(d), bpy.data.collections.remove(c)))
            o.set(ob.light_linking, "receiver_collection", nothing)
    if "world" not in kinds:
        o.set(scene, "world", None)


def _read_rgba(path: os.PathLike) -> np.ndarray:
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(path))
    if buf.has_error:
        raise ReferenceRenderError(f"cannot read the Cycles render {path}: {buf.geterror()}")
    px = np.asarray(buf.get_pixels(oiio.FLOAT), dtype=np.float32)   # (H, W, C), rows top-down
    if px.ndim == 2:
        px = px[:, :, None]
    h, w, ch = px.shape
    out = np.zeros((h, w, 4), np.float32)
    out[..., :min(ch, 4)] = px[..., :4]
    if ch < 4:
        out[..., 3] = 1.0
    return out
