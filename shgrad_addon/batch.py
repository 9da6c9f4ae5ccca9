"""``python -m shgrad_addon bake SCENE.blend --out DIR``: batch bakes of a real .blend.

Loads the file with the ``bpy`` module (no Blender binary), and for each frame:
``scene.frame_set(f)``, collect the evaluated depsgraph, plan (once, and again
whenever the receivers change), bake -- between frames where only lights
changed, incrementally (only the changed light polygons are evaluated) --,
and writes into DIR:

  cache_fNNNN.npz     the lighting cache (format below)
  preview_fNNNN.exr   the preview from the scene camera: linear RGBA float
  preview_fNNNN.png   the same through the Standard view transform (--exposure), RGB over black
  with --cycles SPP:
  cycles_fNNNN.exr    Cycles, set up to match the preview (blender/cycles_reference.py):
                      unshadowed, or with --shadows shadowed like the preview
  diff_fNNNN.exr      |preview - Cycles| on the compared pixels, linear RGB
  diff_fNNNN.png      its luminance in false colour (white = 10 % of the reference's mean)
  report.json, report.md  rewritten after every frame ("complete": false until the end)

Every file is written to a hidden temporary name in DIR and renamed into
place, so an interrupted run leaves only complete files (plus, at worst, a
hidden ``.*.tmp*`` file) and a report that lists the frames that finished.

Exit codes (one line on stderr for every non-zero one):
  0  success
  2  bad command line (argparse's usage errors, bad --frames, out-of-range options)
  3  the input file: missing, not a file, not a .blend, or Blender cannot read it
  4  the scene: no camera, no previewable light, no receiver, or the scene cannot be
     baked (a bad polygon, a plan over its memory budget)
  5  the output directory cannot be created or written
  6  anything else failed (renderer, Cycles); the message says what
  130 interrupted (Ctrl-C): finished frames are complete, nothing else looks complete
  (1 with a Python traceback would be a bug in shgrad: please report it)

The lighting cache's format: core/cache_file.py (``write_cache``, ``load_cache``).

--shadows: shadowed diffuse transfer (core/shadow.py) from occlusion rays against
the receivers' own triangles, ending at the lights (core/light_surfaces.py: the
ceiling behind a panel never shadows it; emitters cast no shadow on other
lights), kept across frames: a frame where lights only change colour or strength
never traces, one where lights move re-traces the receivers whose rays can meet
their old or new surfaces, and one whose receivers changed re-traces only the
changed objects and the receivers whose rays reach them.

"""
from __future__ import annotations

import argparse
import dataclasses
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .batch_cycles import compare_with_cycles
from .batch_outputs import (EXIT_FAILED, EXIT_INPUT, EXIT_INTERRUPTED, EXIT_OK, EXIT_OUTPUT, EXIT_SCENE, EXIT_USAGE,
                            BatchError, Silenced, write_cache_file, write_image, write_reports)
from .core.cache_file import CACHE_FORMAT, CACHE_VERSION
from .core.plan import plan_summary
from .core.settings import OPTION as OPTIONS_BY_NAME, OPTIONS


# A .blend starts with "BLENDER"; compressed ones with the gzip or zstd magic.
BLEND_MAGICS = (b"BLENDER", b"\x1f\x8b", b"\x28\xb5\x2f\xfd")


# --------------------------------------------------------------------------- command line

def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "bake", help="bake a .blend: lighting cache, preview images and a report per frame",
        description="Batch bake of a .blend with the bpy module: per frame the lighting cache "
                    "(cache_fNNNN.npz), the preview from the scene camera (preview_fNNNN.exr/.png) and "
                    "report.json/report.md; with --cycles also a Cycles render set up like the preview and "
                    "the difference. Exit codes: 0 ok, 2 bad arguments, 3 bad input file, 4 scene cannot be "
                    "baked (no camera/light/receiver), 5 output not writable, 6 other failure, 130 interrupted.")
    p.add_argument("blend", metavar="SCENE.blend", help="the .blend file to bake (never modified)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created if missing)")
    p.add_argument("--frames", metavar="A-B", help="frame or inclusive range, e.g. 1-24 (default: the file's current frame)")
    p.add_argument("--cycles", type=int, default=None, metavar="SPP",
                   help="also render Cycles at SPP samples (direct light; unshadowed, or shadowed with --shadows) "
                        "and compare")
    p.add_argument("--by-light-kind", action="store_true",
                   help="with --cycles: also compare each kind of light alone (area, mesh, point, spot, sun, "
                        "world), one more bake and Cycles render per kind present")
    p.add_argument("--resolution-percentage", type=int, default=None, metavar="P",
                   help="scale the scene's output resolution (default: the scene's own percentage)")
    p.add_argument("--preview-samples", type=int, default=1, metavar="N",
                   help="preview antialiasing: N x N samples per pixel, box-filtered like Cycles (default 1)")
    # the bake options: the sidebar panel's, by the same names (core/settings.py); unset, each
    # takes the value the file's panel saved, else the panel's default
    for o in OPTIONS:
        default = "automatic" if o.fixed_default is not None else o.default
        text = f"{o.help} (the panel's {o.label}; default: the file's panel setting, else {default})"
        if o.kind is bool:
            p.add_argument(o.flag, action=argparse.BooleanOptionalAction, default=None, help=text)
        else:
            p.add_argument(o.flag, type=o.kind, default=None, metavar="N" if o.kind is int else "X", help=text)
    p.add_argument("--quiet", action="store_true", help="no progress lines (errors still go to stderr)")
    p.set_defaults(func=cmd_bake)
    return p


def cmd_bake(args) -> int:
    from .core.errors import NativeModuleMissing

    try:
        return run(args)
    except NativeModuleMissing as exc:
        print(f"shgrad bake: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except BatchError as exc:
        print(f"shgrad bake: error: {exc}", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:
        print("shgrad bake: interrupted; frames already reported are complete", file=sys.stderr)
        return EXIT_INTERRUPTED


def parse_frames(text: str | None):
    """'A-B' or 'A' (negative frames allowed: '-3--1') -> (A, B), or None for the current frame."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(-?\d+)\s*(?:-\s*(-?\d+)\s*)?", text)
    if not m:
        raise BatchError(EXIT_USAGE, f"bad --frames '{text}': expected A-B or A (integers)")
    a = int(m.group(1))
    b = int(m.group(2)) if m.group(2) is not None else a
    if b < a:
        raise BatchError(EXIT_USAGE, f"bad --frames '{text}': the range ends before it starts")
    return a, b


def _check_arguments(args) -> None:
    from .core.errors import InvalidInputError

    if args.cycles is not None and args.cycles < 1:
        raise BatchError(EXIT_USAGE, f"--cycles needs at least 1 sample, got {args.cycles}")
    if args.by_light_kind and not args.cycles:
        raise BatchError(EXIT_USAGE, "--by-light-kind compares with Cycles: it needs --cycles SPP")
    if args.resolution_percentage is not None and not 1 <= args.resolution_percentage <= 1000:
        raise BatchError(EXIT_USAGE, f"--resolution-percentage must be 1..1000, got {args.resolution_percentage}")
    if not 1 <= args.preview_samples <= 16:
        raise BatchError(EXIT_USAGE, f"--preview-samples must be 1..16, got {args.preview_samples}")
    for o in OPTIONS:
        if getattr(args, o.name) is None:
            continue   # unset: the file's panel setting, checked once the file is open
        try:
            o.check(getattr(args, o.name))
        except InvalidInputError as exc:
            raise BatchError(EXIT_USAGE, str(exc)) from None


def saved_panel_values(scene) -> dict:
    """The bake options the file's sidebar panel saved (Scene.shgrad), by name, whether or not the
    extension is registered in this process: unregistered, they are the scene's ID properties,
    which hold only the values that were ever set (an enum as its index)."""
    # Blender 5.0 keeps the properties of registered classes apart from an ID's custom properties
    system = getattr(scene, "bl_system_properties_get", None)
    holder = system() if system is not None else scene
    group = holder.get("shgrad") if holder is not None else None
    saved = {} if group is None or not hasattr(group, "to_dict") else group.to_dict()
    values = {o.name: saved[o.name] for o in OPTIONS if o.name in saved}
    if saved.get("order_mode", 0) in (0, "AUTO"):   # 'AUTO' is the enum's first item
        values["order"] = None
    else:                                            # fixed: at the panel's default unless it was changed
        values.setdefault("order", OPTIONS_BY_NAME["order"].fixed_default)
    return values


def bake_settings(args, scene):
    """The settings this run bakes with: the command line's options, else the file's panel
    settings, else the defaults (the panel's)."""
    from .core.errors import InvalidInputError
    from .core.settings import BakeSettings

    values = saved_panel_values(scene)
    values.update({o.name: getattr(args, o.name) for o in OPTIONS if getattr(args, o.name) is not None})
    try:
        return BakeSettings.from_values(values)
    except InvalidInputError as exc:
        raise BatchError(EXIT_INPUT, f"the file's shgrad panel settings: {exc}") from None


def check_blend_file(path: Path) -> None:
    if not path.exists():
        raise BatchError(EXIT_INPUT, f"no such file: {path}")
    if not path.is_file():
        raise BatchError(EXIT_INPUT, f"not a file: {path}")
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError as exc:
        raise BatchError(EXIT_INPUT, f"cannot read {path}: {exc.strerror or exc}") from exc
    if not any(head.startswith(m) for m in BLEND_MAGICS):
        raise BatchError(EXIT_INPUT, f"not a .blend file: {path}")


def prepare_output(out: Path) -> None:
    """Creates DIR and proves it writable (a probe file) before any work starts."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".shgrad-probe-", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise BatchError(EXIT_OUTPUT, f"cannot write to the output directory {out}: {exc.strerror or exc}") from exc


# --------------------------------------------------------------------------- the run

# what the progress lines say of each of pipeline.bake_scene's steps, from its result
_STAGE_DETAILS = {
    "refine receivers": lambda r: f"{r[1].added} sample points added",
    "plan": lambda p: (f"order {p.order}, {p.nodes} nodes, {len(p.kept)} lights kept"
                       + (f", {p.shadow_rays} shadow rays/vertex" if p.shadow_rays else "")),
    "trace shadows": lambda c: c.message,
}


@dataclass
class _Stages:
    quiet: bool
    prefix: str = ""
    seconds: dict = field(default_factory=dict)

    def __call__(self, name, fn, detail=None):
        t0 = time.perf_counter()
        result = fn()
        dt = time.perf_counter() - t0
        self.seconds[name] = self.seconds.get(name, 0.0) + dt
        if not self.quiet:
            extra = f"  {detail(result)}" if detail else ""
            print(f"  {self.prefix}{name:<22s} {1e3 * dt:9.1f} ms{extra}", flush=True)
        return result


def _say(args, text):
    if not args.quiet:
        print(text, flush=True)


def _import_bpy():
    # STACK.md: bpy writes into ~/.config/blender unless told otherwise before import
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="shgrad-blender-user-"))
    try:
        import bpy
    except ImportError as exc:
        raise BatchError(EXIT_FAILED, f"the bpy module is not available: {exc}") from exc
    return bpy


def _renderer():
    try:
        from .blender.camera import camera_from_scene
        from .render.headless import render_preview
    except ImportError as exc:
        raise BatchError(EXIT_FAILED, f"the headless preview renderer is not available: {exc}") from exc

    def render(*a, **kw):
        # a GL failure (no EGL, no moderngl) is the machine's, not the scene's: exit 6, not 4
        try:
            return render_preview(*a, **kw)
        except Exception as exc:
            raise BatchError(EXIT_FAILED, f"the preview render failed: {exc}") from exc

    return camera_from_scene, render


def run(args) -> int:
    t_start = time.perf_counter()
    frames = parse_frames(args.frames)
    _check_arguments(args)
    blend = Path(args.blend)
    out = Path(args.out)
    check_blend_file(blend)
    prepare_output(out)

    from .core.errors import ShgradError

    stages = _Stages(args.quiet)
    bpy = stages("import bpy", _import_bpy)
    try:
        with Silenced(args.quiet):
            stages("load", lambda: bpy.ops.wm.open_mainfile(filepath=str(blend.resolve()), load_ui=False,
                                                            use_scripts=False))
    except RuntimeError as exc:
        # Blender's message repeats the path twice ("Error: Loading ... failed: Failed to read
        # blend file '...': Missing DNA block"): keep the reason
        reason = (str(exc).strip().splitlines() or ["unknown error"])[-1].rsplit(": ", 1)[-1]
        raise BatchError(EXIT_INPUT, f"Blender cannot read {blend}: {reason}") from exc
    scene = bpy.context.scene
    if scene.camera is None:
        raise BatchError(EXIT_SCENE, f"scene '{scene.name}' has no camera")
    if args.resolution_percentage is not None:
        scene.render.resolution_percentage = args.resolution_percentage   # the file is never saved
    settings = bake_settings(args, scene)
    first, last = frames if frames is not None else (scene.frame_current, scene.frame_current)
    _say(args, f"shgrad bake: {blend} scene '{scene.name}', frames {first}-{last}, tolerance {settings.tolerance}"
               + (f", order {settings.order}" if settings.order else "")
               + (f", Cycles {args.cycles} spp" if args.cycles else "") + (", shadows" if settings.shadows else ""))
    try:
        report = _bake_frames(args, settings, bpy, scene, blend, out, first, last, stages, t_start)
    except ShgradError as exc:
        raise BatchError(EXIT_SCENE, f"the scene cannot be baked: {exc}") from exc
    _say(args, f"shgrad bake: {len(report['frames'])} frame(s) in {report['seconds_total']:.2f} s; "
               f"wrote {out / 'report.md'}")
    return EXIT_OK


def _bake_frames(args, settings, bpy, scene, blend, out, first, last, stages, t_start) -> dict:
    from .blender.collect import collect_scene
    from .core import native_version, pipeline
    from .core.glossy import draw_inputs as glossy_draw_inputs
    from .render.faces import culled_vertices, drawn_radiance, emitter_mesh
    from .core.shadow import describe_band_limit

    camera_from_scene, render_preview = _renderer()
    shadow_cache = None   # kept across re-plans: only changed receiver objects re-trace
    report = dict(tool="shgrad bake", native=native_version(), blend=str(blend.resolve()), scene=scene.name,
                  frames_requested=[first, last], arguments={k: v for k, v in vars(args).items() if k != "func"},
                  settings=dataclasses.asdict(settings),
                  exit_codes=dict(ok=0, usage=2, input=3, scene=4, output=5, failed=6, interrupted=130),
                  complete=False, plans=[], frames=[], seconds=stages.seconds, notes=[])
    if args.cycles:
        from .blender.cycles_reference import REFERENCE_NOTES
        report["notes"] += list(REFERENCE_NOTES)
    bake, receiver_key, plan_index = None, None, -1
    n_frames = last - first + 1
    for k, f in enumerate(range(first, last + 1)):
        _say(args, f"frame {f} ({k + 1}/{n_frames})")
        t_frame = time.perf_counter()
        fs = dict(frame=f)
        st = _Stages(args.quiet, seconds={})

        def both(name, fn, detail=None):
            r = st(name, fn, detail)
            stages.seconds[name] = stages.seconds.get(name, 0.0) + st.seconds[name]
            return r

        both("frame_set", lambda: scene.frame_set(f))
        if scene.camera is None:
            raise BatchError(EXIT_SCENE, f"scene '{scene.name}' has no camera at frame {f}")
        depsgraph = bpy.context.evaluated_depsgraph_get()
        col = both("collect", lambda: collect_scene(depsgraph, polygon_tolerance=settings.polygon_tolerance),
                   lambda c: c.summary())
        if col.lights.light_count == 0:
            skipped = "; ".join(f"{n}: {why}" for n, why in list(col.left_out)[:4])
            raise BatchError(EXIT_SCENE, f"no previewable light (emissive mesh, Area or Point light) in scene "
                                         f"'{scene.name}' "
                                         f"at frame {f}" + (f"; left out: {skipped}" if skipped else ""))
        if len(col.receivers) == 0:
            raise BatchError(EXIT_SCENE, f"no receiver in scene '{scene.name}' at frame {f}: no visible "
                                         f"non-emissive mesh to light")
        if bake is None or col.receiver_key != receiver_key:
            done = pipeline.bake_scene(col, settings, shadow_cache=shadow_cache,
                                       stage=lambda name, fn: both(name, fn, _STAGE_DETAILS.get(name)))
            col, plan, bake, casters, traced = done.collected, done.plan, done.bake, done.casters, done.traced
            if casters is not None:
                shadow_cache = done.shadow_cache
                fs["shadows"] = dict(rays=int(plan.shadow_rays), retraced=traced[0],
                                     message=traced[1], estimated_seconds=float(plan.shadow_seconds),
                                     hidden_by_emitters=int(bake.hidden_by_emitters),
                                     band_limit=bake.shadow_band_error,
                                     band_limit_note=describe_band_limit(bake.shadow_band_error))
            receiver_key, preview_mesh = col.receiver_key, col
            evaluated, replanned = int(len(plan.kept)), True
            plan_index += 1
            report["plans"].append(dict(first_frame=f, **plan_summary(plan)))
            if casters is not None:
                report["plans"][-1]["shadow_band_limit"] = describe_band_limit(bake.shadow_band_error)
            _say(args, f"  planned: {len(plan.kept)} light polygons evaluated on {plan.nodes} nodes")
        else:
            # the same receivers: the bake's preview mesh (refined for the lights it was planned with)
            col = dataclasses.replace(col, receivers=preview_mesh.receivers,
                                      receiver_triangles=preview_mesh.receiver_triangles,
                                      receiver_objects=preview_mesh.receiver_objects,
                                      refinement=preview_mesh.refinement)
            evaluated = both("update", lambda: bake.update(col.lights),
                             lambda n: f"{n} polygon(s) evaluated (only the changed lights)")
            replanned = False
        radiance = both("radiance", bake.radiance)
        plan = bake.plan
        # ---- the cache
        meta = dict(frame=f, scene=scene.name, source=str(blend.resolve()), receiver_key=col.receiver_key.hex(),
                    light_key=col.light_key.hex(), receiver_objects=[list(r) for r in col.receiver_objects],
                    shadows=settings.shadows,
                    shgrad_format=f"{CACHE_FORMAT} v{CACHE_VERSION}")
        # ---- what the preview draws, written into the cache and drawn from the same arrays:
        # glossy receivers (metals, Glossy BSDF, every Principled's dielectric layer) with the
        # per-vertex lobe toward the camera, what receivers emit themselves, the emitters the
        # camera sees
        glossy = both("glossy", lambda: glossy_draw_inputs(bake))
        emitters = emitter_mesh(col.lights, col.light_seen)
        culled = culled_vertices(col.receivers)
        cache_path = out / f"cache_f{f:04d}.npz"
        both("write cache", lambda: write_cache_file(cache_path, bake, radiance, triangles=col.receiver_triangles,
                                                 meta=meta, glossy=glossy, emitters=emitters, culled=culled))
        camera = camera_from_scene(scene, depsgraph)
        preview = both("preview render", lambda: np.asarray(render_preview(
            camera, col.receivers.positions, col.receiver_triangles, drawn_radiance(col.receivers, radiance),
            exposure=0.0, samples=args.preview_samples, glossy=glossy, emitters=emitters, culled=culled), np.float32),
            lambda im: f"{im.shape[1]} x {im.shape[0]}")
        files = dict(cache=cache_path.name, preview_exr=f"preview_f{f:04d}.exr", preview_png=f"preview_f{f:04d}.png")
        both("write preview", lambda: (write_image("write_exr", out / files["preview_exr"], preview),
                                       write_image("write_png", out / files["preview_png"], preview[..., :3],
                                                    exposure=settings.exposure)))
        lit = preview[..., 3] > 0.5
        fs.update(
            replanned=replanned, plan=plan_index, polygons_evaluated=int(evaluated),
            lights_found=int(col.lights.light_count), light_objects=list(col.light_objects),
            lights_previewed=int(bake.grid.lights.light_count),
            lights_by_type={k: int(n) for k, n in col.light_kinds.items()},
            lights_dropped_by_plan={k: int(len(v)) for k, v in plan.dropped.items() if len(v)},
            left_out=[dict(object=n, reason=why) for n, why in col.left_out], notes=list(col.notes),
            receivers=int(len(col.receivers)), triangles=int(len(col.receiver_triangles)),
            refinement=dict(collected_vertices=int(col.refinement.original_vertices), added=int(col.refinement.added),
                            error_rms=float(col.refinement.error_rms), error_max=float(col.refinement.error_max),
                            seconds=float(col.refinement.seconds), limited=col.refinement.limited,
                            added_per_object=[list(a) for a in col.refinement.added_per_object]),
            radiance=dict(min=float(radiance.min()), mean=float(radiance.mean()), max=float(radiance.max())),
            image=dict(width=int(preview.shape[1]), height=int(preview.shape[0]), covered_pixels=int(lit.sum())),
            error_estimate=dict(tolerance=float(plan.tolerance), sh_truncation_rms=float(plan.truncation_error),
                                trial_bake=[n for n in plan.notes if n.startswith("trial bake")]))
        # ---- Cycles
        if args.cycles:
            fs["cycles"] = compare_with_cycles(args, settings, scene, col, bake, camera, render_preview, preview, out, f, both)
            files.update(fs["cycles"].pop("files"))
        fs["files"] = files
        fs["seconds"] = dict(st.seconds, total=time.perf_counter() - t_frame)
        report["frames"].append(fs)
        report["seconds_total"] = time.perf_counter() - t_start
        write_reports(out, report)   # after every frame: an interrupted run still says what finished
        _say(args, f"  frame {f}: {evaluated} polygon(s) evaluated, {fs['seconds']['total']:.2f} s"
                   + (f", vs Cycles rel. RMSE {fs['cycles']['rel_rmse']:.3g}" if args.cycles else ""))
    report["complete"] = True
    report["seconds_total"] = time.perf_counter() - t_start
    write_reports(out, report)
    return report


