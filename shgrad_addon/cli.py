"""Command-line entry points (no Blender binary needed).

    python -m shgrad_addon demo [--out DIR] [--tolerance T] [--order N] [--lights P] [--receivers M]

`demo` builds the embedded procedural scene (713 coloured triangle lights,
1.3 M receiver vertices by default), plans and bakes it (sparse SH grid with
analytic gradients, Hermite interpolation, exact stiff cells), shades every
vertex (diffuse, unshadowed), checks the result against exact per-vertex
evaluation on a random subset, times a light edit, and writes the floor as
an image, the preview from a fixed camera (headless moderngl render of the
floor and spheres: preview.exr linear, preview.png) and a report.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


# The demo's fixed camera: above the floor's -y corner, looking at the spheres under the rose window.
DEMO_CAMERA = dict(eye=(3.4, -4.6, 2.9), target=(-0.05, -0.1, 0.35), lens=32.0,
                   resolution_x=960, resolution_y=540, clip_start=0.1, clip_end=50.0)
DEMO_SAMPLES = 2   # 2 x 2 samples per pixel: the box filter's antialiasing on sphere silhouettes


def _demo_preview(scene, radiance, out: Path, stage) -> dict:
    """Renders the demo's receivers from DEMO_CAMERA into preview.exr (linear RGBA) and
    preview.png (Standard view transform); returns what the report says about it. A machine
    without a headless GL context loses only these two images, with one line saying why."""
    import numpy as np

    from .core.demo_scene import receiver_triangles
    from .render.camera import Camera
    from .render.image_io import write_exr, write_png

    try:
        import scipy.spatial  # noqa: F401  (sphere triangulation)
        spheres = True
    except ImportError:
        spheres = False
    tris = stage("triangulate receivers", lambda: receiver_triangles(scene, spheres=spheres))
    settings = dict(DEMO_CAMERA)
    camera = Camera.look_at(settings.pop("eye"), settings.pop("target"), **settings)
    try:
        from .render.headless import render_preview

        img = stage("render preview (camera)", lambda: render_preview(
            camera, scene.positions, tris, radiance, samples=DEMO_SAMPLES))
    except Exception as exc:  # no EGL / moderngl here: the rest of the demo stands
        print(f"  preview render skipped: {exc}")
        return dict(written=False, reason=str(exc))
    write_exr(out / "preview.exr", img)
    covered = img[..., 3] > 0
    # as floor.png: the 99th percentile of what the camera sees maps to 0.9 before the view transform
    level = np.percentile(img[..., :3][covered], 99) if covered.any() else 1.0
    exposure = float(np.log2(0.9 / max(level, 1e-12)))
    write_png(out / "preview.png", img[..., :3], exposure=exposure)   # premultiplied over black
    w, h = camera.pixel_size()
    return dict(written=True, width=w, height=h, samples=DEMO_SAMPLES, triangles=int(len(tris)),
                spheres=spheres, png_exposure=exposure, camera=DEMO_CAMERA)


def cmd_demo(args) -> int:
    import numpy as np

    from .core import default_isa, native_version, pipeline, sh_eval
    from .core.demo_scene import stained_glass
    from .core.settings import BakeSettings
    from .core.metrics import relative_errors
    from .core.transfer import diffuse_transfer, shade

    out = Path(args.out) if args.out else None
    if out:
        out.mkdir(parents=True, exist_ok=True)
    times = {}

    def stage(name, fn):
        t0 = time.perf_counter()
        result = fn()
        times[name] = time.perf_counter() - t0
        print(f"  {name:<28s} {1e3 * times[name]:9.1f} ms", flush=True)
        return result

    # the options as every entry point checks them (core/settings.py), before the scene is made
    settings = BakeSettings(tolerance=args.tolerance, order=args.order)
    print(f"shgrad demo: native {native_version()} [{default_isa()}], tolerance {args.tolerance}")
    scene = stage("scene", lambda: stained_glass(lights=args.lights, receivers=args.receivers))
    print(f"  {len(scene.lights)} triangle lights, {len(scene.receivers)} receiver vertices")
    # the pipeline every entry point bakes through (core/pipeline.py); the demo's receivers are
    # already a dense preview mesh of sample points, with nothing to refine and no shadows asked
    names = {"bake": "bake (grid + stiff cells)"}
    done = pipeline.bake_scene(scene, settings, refine=False, stage=lambda name, fn: stage(names.get(name, name), fn))
    plan, bake = done.plan, done.bake
    radiance = stage("radiance, all vertices", bake.radiance)
    # exact per-vertex reference on a random subset (the full set would take minutes)
    rng = np.random.default_rng(0)
    sub = np.sort(rng.choice(len(scene.receivers), size=min(args.check, len(scene.receivers)), replace=False))
    exact = stage(f"exact, {len(sub)} vertices", lambda: shade(
        sh_eval(scene.positions[sub], scene.lights.subset(plan.kept), plan.order, gradients=False),
        diffuse_transfer(scene.normals[sub], scene.albedo[sub], plan.order)))
    rms, worst = relative_errors(radiance[sub], exact)
    exact_all_s = times[f"exact, {len(sub)} vertices"] * len(scene.receivers) / len(sub)
    # one light moved: incremental update of the grid, the stiff cells and every vertex's radiance
    tris = scene.lights.vertices.reshape(-1, 3, 3).copy()
    tris[0] += [0.05, 0.0, 0.0]
    from .core import LightSet
    moved = LightSet.from_triangles(tris, scene.lights.radiance, scene.lights.two_sided)
    # a viewport keeps its radiance buffer from frame to frame, and reshades only the cells an
    # edit changed by more than the bake's edit tolerance (core/bake.py)
    edited, full = bake.radiance(out=radiance.copy()), radiance.copy()   # (buffers with their pages in place)
    stage("update: move one light", lambda: bake.update(moved))
    stage("radiance after the move", lambda: bake.radiance(out=edited, incremental=True))
    reshaded = bake.last_shade.touched / len(scene.receivers)
    stage("  the same, every vertex", lambda: bake.radiance(out=full))
    departure = float(np.abs(edited - full).max() / np.sqrt(np.mean(full ** 2)))
    update_ms = 1e3 * (times["update: move one light"] + times["radiance after the move"])
    full_edit_ms = 1e3 * (times["update: move one light"] + times["  the same, every vertex"])
    # a whole new lighting on the same geometry: every light re-evaluated (grid + stiff cells), every vertex shaded
    stage("all lights again (same geometry)", bake.rebuild)
    stage("radiance after that", lambda: bake.radiance(out=edited))
    relight_s = times["all lights again (same geometry)"] + times["radiance after that"]
    print(plan)
    print(f"  radiance error vs exact per-vertex (same order, {len(sub)} random vertices): "
          f"RMS {rms:.2e}, max {worst:.2e} (tolerance {args.tolerance})")
    print(f"  exact per-vertex for all vertices would take ~{exact_all_s:.1f} s (timed on the subset, scaled): "
          f"the first bake is {exact_all_s / (times['bake (grid + stiff cells)'] + times['radiance, all vertices']):.0f}x "
          f"faster, a new lighting of the same geometry {exact_all_s / relight_s:.0f}x "
          f"({1e3 * relight_s:.0f} ms); a light edit costs {update_ms:.0f} ms (reshading {100 * reshaded:.0f} % "
          f"of the vertices, every one within {departure:.1e} x RMS of a full shade, bound "
          f"{bake.incremental_tolerance:.1e}; {full_edit_ms:.0f} ms shading them all)")
    if out:
        from .render.image_io import write_exr, write_png

        n = scene.floor_resolution
        floor = radiance[: n * n].reshape(n, n, 3)[::-1]  # rows top-down: +y up in the image
        write_exr(out / "floor.exr", floor)
        # exposure so that the 99th percentile of the floor maps to 0.9 before the view transform
        exposure = float(np.log2(0.9 / max(np.percentile(floor, 99), 1e-12)))
        write_png(out / "floor.png", floor, exposure=exposure)
        preview = _demo_preview(scene, radiance, out, stage)
        report = dict(lights=len(scene.lights), receivers=len(scene.receivers), order=plan.order,
                      tolerance=args.tolerance, isa=default_isa(), native=native_version(),
                      seconds=times, rms_error=rms, max_error=worst, exact_all_estimate_s=exact_all_s,
                      light_edit_ms=update_ms, light_edit_full_shade_ms=full_edit_ms,
                      light_edit_reshaded=reshaded, light_edit_departure=departure,
                      relight_ms=1e3 * relight_s, grid_nodes=plan.nodes,
                      stiff_pairs=int(len(plan.stiff_pairs)),
                      preview=preview)
        _write_text(out / "report.json", json.dumps(report, indent=1))
        _write_text(out / "plan.txt", str(plan) + "\n")
        md = ["# shgrad demo report", "", "| stage | ms |", "|---|---|"]
        md += [f"| {k} | {1e3 * v:.1f} |" for k, v in times.items()]
        md += ["", f"RMS error {rms:.2e}, max {worst:.2e} against exact per-vertex evaluation on {len(sub)} "
               f"random vertices (same SH order); tolerance {args.tolerance}.", "", "```", str(plan), "```", ""]
        _write_text(out / "report.md", "\n".join(md))
        shots = ", preview.png, preview.exr" if preview.get("written") else ""
        print(f"  wrote {out / 'floor.png'}, floor.exr{shots}, report.md, report.json, plan.txt")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m shgrad_addon", description="shgrad batch tools")
    sub = ap.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="plan, bake and shade the embedded demo scene; report error and timings")
    demo.add_argument("--out", help="directory for floor.png/.exr, report.md/.json and plan.txt")
    demo.add_argument("--order", type=int, default=None, help="SH bands N (default: the plan chooses)")
    demo.add_argument("--lights", type=int, default=713, help="number of triangle lights (default 713)")
    demo.add_argument("--receivers", type=int, default=1_300_000, help="receiver vertices (default 1.3 M)")
    demo.add_argument("--tolerance", type=float, default=0.01, help="relative RMS radiance error (default 0.01)")
    demo.add_argument("--check", type=int, default=2000, help="vertices checked against exact evaluation")
    demo.set_defaults(func=cmd_demo)
    from .batch import add_parser as add_bake_parser  # bpy is imported only when `bake` runs
    add_bake_parser(sub)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from .core.errors import ShgradError

    try:
        return args.func(args)
    except ShgradError as exc:
        print(f"shgrad: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"shgrad: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
