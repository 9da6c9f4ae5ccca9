"""The preview against Cycles over time (issue 5, "Report: preview against Cycles over time").

The demo scene (core/demo_scene.stained_glass: 713 coloured triangle lights, a floor grid and
three spheres; receivers scaled down for Cycles' sake) is built as Blender objects
(bench/_bpy_demo_scene.py) and seen by the demo's camera (cli.DEMO_CAMERA, Camera.look_at) at a
modest resolution. Then, in one process:

  reference  Cycles, set up for comparison (blender/cycles_reference.render_reference: direct
             light only, unshadowed, BOX filter, no world, fixed seed) at a high sample count,
             twice with two seeds; the reference is their mean and its residual noise is
             rel.RMSE(A, B) / 2 (each render's noise is rel.RMSE(A, B) / sqrt 2).
  ladder     Cycles at 1, 2, 4, ... spp (another seed): wall time of each render_reference
             call (scene sync, BVH, sampling, EXR write and read back) and its error against
             the reference on the compared pixels (render/compare.comparison_mask: the
             preview's receivers, fully covered in the reference; the light mesh is invisible
             to camera rays, so no pixel sees an emitter).
  preview    collect_scene on the depsgraph -> plan_scene (default tolerance) -> PreviewBake
             -> radiance -> render_preview at the same camera: time per stage and the error
             against the same reference. "First bake" = collect + plan + bake + shade +
             render (renderer created, mesh uploaded); "per lighting" = grid evaluation
             (PreviewBake.rebuild: every node and stiff correction) + shade + render
             (radiance upload and draw), what a new lighting costs once the geometry is there.
             The GL context is created once before anything is timed.
  ratio      the Cycles time at the preview's error, interpolated log-log along the ladder
             (extrapolated as time ~ error^-2 past its last rung, said so), divided by each
             preview time.

Timing: the preview's per-lighting pass runs after every Cycles rung and the first bake is
repeated at the start, middle and end of the ladder (alternating, medians), because the
machine is shared.

    .venv/bin/python bench/report_cycles.py --out out/report_cycles       # ~12-15 min on 2 cores
    .venv/bin/python bench/report_cycles.py --smoke --out /tmp/x          # < 1 min (CI)
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="shgrad-blender-user-"))

from shgrad_addon.cli import DEMO_CAMERA  # noqa: E402
from shgrad_addon.core import native_version, plan_scene  # noqa: E402
from shgrad_addon.core.bake import PreviewBake  # noqa: E402
from shgrad_addon.core.demo_scene import stained_glass  # noqa: E402
from shgrad_addon.render.camera import Camera  # noqa: E402
from shgrad_addon.render.compare import compare_images, comparison_mask  # noqa: E402

SIZES = {
    # rungs below rung_repeats_below spp are rendered 3 times (median), the rest once
    "full": dict(lights=713, receivers=200_000, width=240, height=135, reference_spp=4096, ladder_max=1024,
                 preview_samples=4, rung_repeats_below=64),
    "smoke": dict(lights=40, receivers=3_000, width=64, height=36, reference_spp=256, ladder_max=16,
                  preview_samples=2, rung_repeats_below=4),
}
REFERENCE_SEEDS = (1001, 1002)
LADDER_SEED = 7


def log(text):
    print(text, flush=True)


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


class _Quiet:
    """Silences Blender's own stdout lines (Cycles prints per-tile progress) around a call."""

    def __enter__(self):
        sys.stdout.flush()
        self._saved = os.dup(1)
        self._null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(self._null, 1)
        return self

    def __exit__(self, *exc):
        sys.stdout.flush()
        os.dup2(self._saved, 1)
        os.close(self._saved)
        os.close(self._null)
        return False


# --------------------------------------------------------------------------- equal-error time

def time_at_error(spp, errors, times, target):
    """Cycles time at relative RMSE `target`, log-log between the ladder's rungs (first crossing).
    Returns (seconds, how): how is 'interpolated', 'extrapolated' (target below the last rung's
    error: time ~ error^-2 from the last rung, Monte Carlo's rate) or 'bound' (target above the
    1-spp error: Cycles' cheapest rung is already better, so the time is an upper bound)."""
    e = np.asarray(errors, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    if not (len(e) == len(t) == len(spp) and len(e) >= 1) or not np.all(e > 0) or not target > 0:
        raise ValueError("need positive errors, one time per rung")
    if target >= e[0]:
        return float(t[0]), "bound"
    for i in range(len(e) - 1):
        if e[i] >= target >= e[i + 1]:
            if e[i] == e[i + 1]:
                return float(t[i]), "interpolated"
            f = math.log(target / e[i]) / math.log(e[i + 1] / e[i])
            return float(math.exp(math.log(t[i]) + f * (math.log(t[i + 1]) - math.log(t[i])))), "interpolated"
    return float(t[-1] * (e[-1] / target) ** 2), "extrapolated"


def _check_time_at_error():
    """The three cases on a synthetic ladder (error ~ spp^-1/2, time ~ spp): run by --smoke."""
    spp = np.array([1, 2, 4, 8])
    err, t = 0.4 / np.sqrt(spp), 0.1 * spp
    s, how = time_at_error(spp, err, t, 0.4 / np.sqrt(3))
    assert how == "interpolated" and abs(s - 0.3) < 1e-9, (s, how)
    s, how = time_at_error(spp, err, t, 0.4 / np.sqrt(32))
    assert how == "extrapolated" and abs(s - 3.2) < 1e-9, (s, how)
    s, how = time_at_error(spp, err, t, 1.0)
    assert how == "bound" and s == 0.1, (s, how)


# --------------------------------------------------------------------------- the measurements

class Preview:
    """The preview pipeline on the bpy scene, timed per stage."""

    def __init__(self, bpy, camera, samples):
        self.bpy, self.camera, self.samples = bpy, camera, samples
        self.bake = self.renderer = self.plan = self.collected = None
        self.first = []          # per first bake: {stage: s}
        self.per_lighting = []   # per pass: {stage: s}
        self.edits = []          # per one-light edit: {stage: s}
        self.image = None

    def first_bake(self):
        from shgrad_addon.blender.collect import collect_scene
        from shgrad_addon.render.headless import PreviewRenderer

        if self.renderer is not None:
            self.renderer.release()
            self.renderer = None
        st = {}
        depsgraph = self.bpy.context.evaluated_depsgraph_get()
        col, st["collect"] = timed(lambda: collect_scene(depsgraph))
        plan, st["plan"] = timed(lambda: plan_scene(col.lights, col.receivers))
        bake, st["bake"] = timed(lambda: PreviewBake.build(plan, col.lights, col.receivers))
        rad, st["shade"] = timed(bake.radiance)

        def render():
            r = PreviewRenderer(col.receivers.positions, col.receiver_triangles, rad)
            return r, r.render(self.camera, samples=self.samples)

        (self.renderer, img), st["render"] = timed(render)
        st["total"] = sum(st.values())
        self.first.append(st)
        self.collected, self.plan, self.bake = col, plan, bake
        self._out = np.empty_like(rad)
        if self.image is None:
            self.image = img
        elif not np.array_equal(img, self.image):
            raise RuntimeError("a repeated first bake rendered a different image")
        return st

    def lighting_pass(self):
        st = {}
        _, st["grid"] = timed(self.bake.rebuild)
        rad, st["shade"] = timed(lambda: self.bake.radiance(out=self._out))

        def render():
            self.renderer.set_radiance(rad)
            return self.renderer.render(self.camera, samples=self.samples)

        img, st["render"] = timed(render)
        st["total"] = sum(st.values())
        if not np.array_equal(img, self.image):
            raise RuntimeError("the per-lighting pass rendered a different image from the first bake")
        # for the breakdown only (not in the total): the grid's nodes alone, without re-deriving
        # the stiff pairs and their exact corrections that rebuild() also does
        _, st["grid nodes only"] = timed(self.bake.grid.rebuild)
        self.per_lighting.append(st)
        return st


    def light_edit_pass(self):
        """One light moved, as a user drags it: incremental update + shade + render (then moved back)."""
        from shgrad_addon.core.lights import LightSet

        lights = self.collected.lights
        v = lights.vertices.copy()
        v[: int(lights.counts[0])] += [0.01, 0.0, 0.0]
        moved = LightSet.from_polygons(v, lights.counts, lights.radiance, lights.two_sided)
        self.bake.radiance(out=self._out, incremental=True)   # (untimed: a fresh bake's first shade is full)
        st = {}
        _, st["update"] = timed(lambda: self.bake.update(moved))
        # what the viewport does: only the cells the edit changed beyond the edit tolerance
        # are reshaded or get the change added (every vertex within it of a full shade)
        rad, st["shade"] = timed(lambda: self.bake.radiance(out=self._out, incremental=True))

        def render():
            self.renderer.set_radiance(rad)
            return self.renderer.render(self.camera, samples=self.samples)

        _, st["render"] = timed(render)
        st["total"] = sum(st.values())
        self.bake.update(lights)   # back (a later lighting pass rebuilds exactly)
        self.bake.radiance(out=self._out, incremental=True)   # (so that each timed edit is one edit)
        self.edits.append(st)
        return st


def median_stages(runs):
    return {k: float(np.median([r[k] for r in runs])) for k in runs[0]}


def run(cfg, out: Path):
    import bpy

    import _bpy_demo_scene as bds
    from shgrad_addon.blender.cycles_reference import REFERENCE_NOTES, render_reference
    from shgrad_addon.render import headless
    from shgrad_addon.render.image_io import write_exr, write_png

    meta = dict(native=native_version(), blender=bpy.app.version_string, cpu_count=os.cpu_count(),
                machine=platform.machine(), processor=platform.processor() or platform.machine(),
                load_average_start=list(os.getloadavg()), config=cfg, reference_seeds=list(REFERENCE_SEEDS),
                ladder_seed=LADDER_SEED, notes=list(REFERENCE_NOTES))
    settings = dict(DEMO_CAMERA)
    settings.update(resolution_x=cfg["width"], resolution_y=cfg["height"])
    camera = Camera.look_at(settings.pop("eye"), settings.pop("target"), **settings)
    demo = stained_glass(lights=cfg["lights"], receivers=cfg["receivers"])
    scene, t_build = timed(lambda: bds.build(bpy, demo, camera))
    log(f"scene: {len(demo.lights)} lights, {len(demo.receivers)} receiver vertices, "
        f"{cfg['width']} x {cfg['height']} px; built in bpy in {t_build:.1f} s")
    from shgrad_addon.blender.camera import camera_from_scene

    cam_err = float(np.abs(camera_from_scene(scene).view_projection() - camera.view_projection()).max())
    if cam_err > 1e-5:
        raise RuntimeError(f"the Blender camera does not frame the demo camera's image (matrix diff {cam_err:.1e})")

    def cycles(spp, seed):
        with _Quiet():
            return timed(lambda: render_reference(scene, spp, unshadowed=True, seed=seed))

    # the GL context once, untimed (a process's first GL call; the preview's stages start after it)
    headless.context()
    preview = Preview(bpy, camera, cfg["preview_samples"])
    st = preview.first_bake()
    log("preview first bake: " + ", ".join(f"{k} {v:.3f} s" for k, v in st.items()))
    plan, col = preview.plan, preview.collected
    log(str(plan))

    # ---- the reference: two seeds
    refs = []
    for seed in REFERENCE_SEEDS:
        img, t = cycles(cfg["reference_spp"], seed)
        refs.append((img, t))
        log(f"reference {cfg['reference_spp']} spp seed {seed}: {t:.1f} s")
    a, b = refs[0][0], refs[1][0]
    reference = 0.5 * (a + b)
    mask = comparison_mask(preview.image[..., 3], reference[..., 3])
    if not mask.any():
        raise RuntimeError("no pixel to compare: the preview and Cycles cover nothing in common")
    ab = compare_images(a, b, mask)["rel_rmse"]
    ref_noise = ab / 2.0
    log(f"reference noise: rel.RMSE between the seeds {ab:.2e} -> mean of both {ref_noise:.2e} "
        f"(each {ab / math.sqrt(2):.2e}); {int(mask.sum())} compared pixels")
    pv = compare_images(preview.image, reference, mask)
    pv["rel_rmse_minus_reference_noise"] = math.sqrt(max(pv["rel_rmse"] ** 2 - ref_noise ** 2, 0.0))
    log(f"preview vs reference: rel.RMSE {pv['rel_rmse']:.3e}, PSNR {pv['psnr']:.2f} dB, mean ratio "
        f"{pv['mean_ratio']:.4f}")

    # ---- the ladder, alternating with the preview
    ladder_spp = [1 << k for k in range(int(math.log2(cfg["ladder_max"])) + 1)]
    rungs = []
    for spp in ladder_spp:
        times, passes, img = [], [], None
        for _ in range(3 if spp < cfg["rung_repeats_below"] else 1):
            im, t = cycles(spp, LADDER_SEED)
            if img is not None and not np.array_equal(im, img):
                raise RuntimeError(f"Cycles at {spp} spp, seed {LADDER_SEED}, is not deterministic")
            img = im
            times.append(t)
            preview.light_edit_pass()
            passes.append(preview.lighting_pass()["total"])   # right after each render: same load
        bake_s = preview.first_bake()["total"]                 # and one first bake per rung
        c = compare_images(img, reference, mask)
        noise_free = math.sqrt(max(c["rel_rmse"] ** 2 - ref_noise ** 2, 0.0))
        t_med, p_med = float(np.median(times)), float(np.median(passes))
        rungs.append(dict(spp=spp, seconds=t_med, seconds_all=times, rel_rmse=c["rel_rmse"],
                          rel_rmse_minus_reference_noise=noise_free, psnr=c["psnr"], mean_ratio=c["mean_ratio"],
                          preview_per_lighting_s=p_med, preview_first_bake_s=bake_s,
                          ratio_per_lighting=t_med / p_med, ratio_first_bake=t_med / bake_s))
        log(f"  Cycles {spp:5d} spp: {t_med:7.2f} s  rel.RMSE {c['rel_rmse']:.3e}  PSNR {c['psnr']:6.2f} dB"
            f"  | preview beside it: per lighting {p_med:.3f} s, first bake {bake_s:.2f} s")

    first, per = median_stages(preview.first), median_stages(preview.per_lighting)
    edit = median_stages(preview.edits)
    spp_a = np.array([r["spp"] for r in rungs], dtype=np.float64)
    err_a = np.array([r["rel_rmse"] for r in rungs])
    t_a = np.array([r["seconds"] for r in rungs])
    target = pv["rel_rmse"]
    # spp at the preview's error: error against spp is deterministic (fixed seed), not load-dependent
    spp_eq, how = time_at_error(spp_a, err_a, spp_a, target)
    # primary: the side-by-side ratios (each rung's time over the preview's time measured beside it),
    # interpolated log-log at the preview's error like a time (a ratio ~ error^-2 past the last rung)
    paired = {k: time_at_error(spp_a, err_a, [r[f"ratio_{k}"] for r in rungs], target)[0]
              for k in ("per_lighting", "first_bake")}
    # secondary: Cycles' time from its rungs' wall times, over the preview's median times
    t_interp, _ = time_at_error(spp_a, err_a, t_a, target)
    # Cycles' cost model time = a + b spp (fit in relative terms: every rung weighs the same),
    # a = fixed cost per render (sync, BVH, EXR I/O); the sampling-only time b spp favours Cycles
    b_slope, a_icept = np.polyfit(spp_a, t_a, 1, w=1.0 / t_a)
    a_icept, b_slope = float(max(a_icept, 0.0)), float(max(b_slope, 1e-12))
    ratios = dict(
        how=how, target=100.0, cycles_spp_at_preview_error=spp_eq,
        paired=paired,
        cycles_seconds_at_preview_error=t_interp,
        median=dict(per_lighting=t_interp / per["total"], first_bake=t_interp / first["total"],
                    light_edit=t_interp / edit["total"]),
        cycles_fixed_cost_per_render_s=a_icept, cycles_seconds_per_spp=b_slope,
        sampling_only=dict(per_lighting=b_slope * spp_eq / per["total"], first_bake=b_slope * spp_eq / first["total"]))
    meta["load_average_end"] = list(os.getloadavg())
    result = dict(
        meta=meta,
        scene=dict(lights=len(col.lights), receiver_vertices=len(col.receivers),
                   receiver_triangles=int(len(col.receiver_triangles)), width=cfg["width"], height=cfg["height"],
                   camera=dict(DEMO_CAMERA, resolution_x=cfg["width"], resolution_y=cfg["height"]),
                   compared_pixels=int(mask.sum()), build_s=t_build),
        plan=dict(text=str(plan), order=int(plan.order), tolerance=float(plan.tolerance), nodes=int(plan.nodes),
                  sh_truncation_rms_estimate=float(plan.truncation_error), stiff_pairs=int(len(plan.stiff_pairs)),
                  lights_kept=int(len(plan.kept)),
                  lights_dropped={k: int(len(v)) for k, v in plan.dropped.items() if len(v)}),
        reference=dict(spp=cfg["reference_spp"], seeds=list(REFERENCE_SEEDS), seconds=[t for _, t in refs],
                       rel_rmse_between_seeds=ab, residual_noise_rel_rmse=ref_noise),
        preview=dict(samples=cfg["preview_samples"], error=pv, first_bake_s=first, per_lighting_s=per,
                     light_edit_s=edit, light_edit_runs=preview.edits,
                     first_bake_runs=preview.first, per_lighting_runs=preview.per_lighting),
        ladder=rungs, ratios=ratios)

    # ---- outputs (each written to a temporary name, then renamed)
    out.mkdir(parents=True, exist_ok=True)
    covered = reference[..., 3] > 0
    level = np.percentile(reference[..., :3][covered], 99) if covered.any() else 1.0
    exposure = float(np.log2(0.9 / max(level, 1e-12)))
    write_png(out / "preview.png", preview.image[..., :3], exposure=exposure)
    write_png(out / "reference.png", reference[..., :3], exposure=exposure)
    write_exr(out / "preview.exr", preview.image)
    write_exr(out / "reference.exr", reference)
    plot(result, out / "error_vs_time.png")
    _write(out / "report.json", json.dumps(result, indent=1, default=_json_default) + "\n")
    _write(out / "report.md", markdown(result))
    log(f"ratio at equal error ({how}, ~{spp_eq:.0f} spp), side by side: per lighting "
        f"{paired['per_lighting']:.0f}x, first bake {paired['first_bake']:.0f}x (target >= 100x); from medians: "
        f"{ratios['median']['per_lighting']:.0f}x, {ratios['median']['first_bake']:.0f}x; one light edit "
        f"(update + shade + render, median {edit['total']:.3f} s): {ratios['median']['light_edit']:.0f}x")
    log(f"wrote {out / 'report.md'}, report.json, error_vs_time.png, preview/reference .png/.exr")
    return result


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


# --------------------------------------------------------------------------- figure and text

def plot(r, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lad, pv, ra = r["ladder"], r["preview"], r["ratios"]
    t = [x["seconds"] for x in lad]
    e = [x["rel_rmse"] for x in lad]
    fig, ax = plt.subplots(figsize=(7.5, 5.2))
    ax.loglog(t, e, "o-", color="tab:blue", label="Cycles, 1 … %d spp (wall time per render)" % lad[-1]["spp"])
    for x in lad:
        ax.annotate(f"{x['spp']}", (x["seconds"], x["rel_rmse"]), textcoords="offset points", xytext=(4, 4),
                    fontsize=7, color="tab:blue")
    err = pv["error"]["rel_rmse"]
    ax.loglog([pv["first_bake_s"]["total"]], [err], "*", color="tab:red", markersize=14,
              label=f"preview, first bake (collect+plan+bake+shade+render) {pv['first_bake_s']['total']:.2f} s")
    ax.loglog([pv["per_lighting_s"]["total"]], [err], "D", color="tab:orange", markersize=9,
              label=f"preview, per lighting (grid+shade+render) {pv['per_lighting_s']['total']:.3f} s")
    ax.loglog([pv["light_edit_s"]["total"]], [err], "^", color="tab:green", markersize=9,
              label=f"preview, one light edit (update+shade+render) {pv['light_edit_s']['total']:.3f} s: "
                    f"{ra['median']['light_edit']:.0f}x")
    ax.axhline(err, color="gray", linestyle="--", linewidth=0.8)
    ax.axhline(r["reference"]["residual_noise_rel_rmse"], color="gray", linestyle=":", linewidth=0.8,
               label=f"reference's residual noise ({r['reference']['spp']} spp x 2 seeds)")
    ax.loglog([ra["cycles_seconds_at_preview_error"]], [err], "s", mfc="none", color="tab:blue", markersize=10,
              label=f"Cycles at the preview's error ({ra['how']}, ~{ra['cycles_spp_at_preview_error']:.0f} spp): "
                    f"{ra['cycles_seconds_at_preview_error']:.1f} s; side by side {ra['paired']['per_lighting']:.0f}x "
                    f"per lighting, {ra['paired']['first_bake']:.0f}x first bake")
    ax.set_xlabel(f"wall time (s), {r['meta']['cpu_count']} shared CPU cores")
    ax.set_ylabel("relative RMSE vs converged Cycles (compared pixels)")
    s = r["scene"]
    ax.set_title(f"demo scene: {s['lights']} lights, {s['receiver_vertices']} vertices, {s['width']}x{s['height']} px")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def save_figure(fig, path: Path, dpi: int) -> None:
    """Writes a matplotlib figure atomically (a temporary name, then a rename) and closes it."""
    import matplotlib.pyplot as plt

    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}.png")
    try:
        fig.savefig(tmp, dpi=dpi)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if tmp.exists():
            tmp.unlink()


def markdown(r) -> str:
    s, p, ref, pv, ra, m = r["scene"], r["plan"], r["reference"], r["preview"], r["ratios"], r["meta"]
    f, pl = pv["first_bake_s"], pv["per_lighting_s"]
    err = pv["error"]
    how = {"interpolated": "interpolated log-log between rungs",
           "extrapolated": "extrapolated past the last rung as time ~ error^-2",
           "bound": "an upper bound: Cycles at 1 spp is already below the preview's error"}[ra["how"]]
    out = [
        "# shgrad preview against Cycles over time", "",
        f"Demo scene (`stained_glass`): {s['lights']} triangle lights, {s['receiver_vertices']} receiver vertices "
        f"({s['receiver_triangles']} triangles; the demo's default is 1.3 M vertices, scaled down here for "
        f"Cycles), {s['width']} x {s['height']} px from the demo camera. Errors are relative RMSE (and PSNR) "
        f"against a converged Cycles render over {s['compared_pixels']} compared pixels (the preview's receivers, "
        f"fully covered in the reference). Blender {m['blender']}, native {m['native']}, "
        f"{m['cpu_count']} CPU cores **shared with other work** (load average {m['load_average_start'][0]:.1f} "
        f"at the start, {m['load_average_end'][0]:.1f} at the end); times vary ±40 % run to run.", "",
        "## At equal error", "",
        f"- Preview error: rel. RMSE **{err['rel_rmse']:.2e}** (PSNR {err['psnr']:.1f} dB, mean brightness ratio "
        f"{err['mean_ratio']:.4f}; {err['rel_rmse_minus_reference_noise']:.2e} with the reference's noise "
        f"taken off in quadrature); the plan's SH truncation estimate is {p['sh_truncation_rms_estimate']:.2e} "
        f"(order {p['order']}, tolerance {p['tolerance']:g}); the rest is interpolation, Gouraud shading "
        f"between vertices and the {pv['samples']} x {pv['samples']} pixel supersampling, reported as is.",
        f"- Cycles reaches it at **~{ra['cycles_spp_at_preview_error']:.0f} spp** ({how}; error against spp does "
        f"not depend on the machine's load), in {ra['cycles_seconds_at_preview_error']:.1f} s by its rungs' wall "
        f"times.",
        f"- **Side by side** (each rung's Cycles time over the preview's time measured right after it, interpolated "
        f"the same way): **{ra['paired']['per_lighting']:.0f}x** against the preview's **per-lighting** time "
        f"(grid evaluation + shade + render, what a new lighting costs; median {pl['total']:.3f} s) and "
        f"**{ra['paired']['first_bake']:.0f}x** against its **first bake** (collect + plan + bake + shade + "
        f"render; median {f['total']:.2f} s).",
        f"- From the medians ({ra['cycles_seconds_at_preview_error']:.1f} s over the median preview times): "
        f"{ra['median']['per_lighting']:.0f}x per lighting, {ra['median']['first_bake']:.0f}x first bake.",
        f"- **One light edit** (one of the {s['lights']} lights moved: incremental update + shade + render, what "
        f"a viewport drag costs; median {pv['light_edit_s']['total']:.3f} s): "
        f"**{ra['median']['light_edit']:.0f}x** (Cycles has no incremental path: any edit costs it a new render).",
        f"- Cycles-favourable variant (a fit time = a + b spp over the rungs gives a fixed cost "
        f"a = {ra['cycles_fixed_cost_per_render_s']:.2f} s per render for sync/BVH/EXR and "
        f"b = {1e3 * ra['cycles_seconds_per_spp']:.1f} ms per spp; only b x spp counted): "
        f"{ra['sampling_only']['per_lighting']:.0f}x per lighting, {ra['sampling_only']['first_bake']:.0f}x "
        f"first bake.",
        f"- Target (TARGETS.md): >= {ra['target']:.0f}x.", "",
        "## Cycles ladder", "",
        "| spp | wall s | rel. RMSE | minus ref. noise | PSNR dB | mean ratio | preview beside it: per lighting s "
        "/ first bake s | Cycles / preview |", "|---|---|---|---|---|---|---|---|"]
    for x in r["ladder"]:
        out.append(f"| {x['spp']} | {x['seconds']:.2f} | {x['rel_rmse']:.2e} | "
                   f"{x['rel_rmse_minus_reference_noise']:.2e} | {x['psnr']:.2f} | {x['mean_ratio']:.4f} | "
                   f"{x['preview_per_lighting_s']:.3f} / {x['preview_first_bake_s']:.2f} | "
                   f"{x['ratio_per_lighting']:.1f}x / {x['ratio_first_bake']:.2f}x |")
    out.append(f"| **preview** (median: first bake / per lighting) | {f['total']:.2f} / {pl['total']:.3f} | "
               f"{err['rel_rmse']:.2e} | {err['rel_rmse_minus_reference_noise']:.2e} | {err['psnr']:.2f} | "
               f"{err['mean_ratio']:.4f} | | |")
    out += ["", "## Preview stages (median seconds)", "",
            "| stage | first bake | per lighting |", "|---|---|---|"]
    for k, label in (("collect", "collect (depsgraph)"), ("plan", "plan"), ("bake", "bake (grid + stiff cells)"),
                     ("grid", "grid evaluation (rebuild: nodes + stiff pairs + exact corrections)"),
                     ("grid nodes only", "  of which the nodes alone (measured apart, not added)"),
                     ("shade", "shade every vertex"),
                     ("render", "render (first: renderer + upload)"), ("total", "**total**")):
        a = f"{f[k]:.3f}" if k in f else "–"
        b = f"{pl[k]:.3f}" if k in pl else "–"
        out.append(f"| {label} | {a} | {b} |")
    out += ["", f"First bake: median of {len(pv['first_bake_runs'])} runs (one before the ladder, one after each "
                f"rung); per lighting: median of {len(pv['per_lighting_runs'])} passes, one after every Cycles render "
                f"(alternating).", "",
            "## How it was measured", "",
            f"- Reference: Cycles at {ref['spp']} spp with seeds {ref['seeds'][0]} and {ref['seeds'][1]} "
            f"({ref['seconds'][0]:.1f} s and {ref['seconds'][1]:.1f} s), averaged. Their rel. RMSE against each "
            f"other is {ref['rel_rmse_between_seeds']:.2e}, so the mean's residual noise is "
            f"**{ref['residual_noise_rel_rmse']:.2e}** (each render's is that x sqrt 2). Every measured error "
            f"includes it (in quadrature); the table also gives the ladder's errors with it taken off.",
            f"- Ladder: seed {m['ladder_seed']} (not a reference seed); rungs below "
            f"{m['config']['rung_repeats_below']} spp timed 3 times (median), the rest once. Each time is the "
            f"whole `render_reference` call: scene sync, BVH build, sampling, EXR write and read back.",
            "- Equal error is judged on the measured errors of both (each includes the reference's noise in "
            "quadrature, independently of the ladder's seed and of the preview), so the reference's noise shifts "
            "both the same way and does not bias the time ratio; it only raises the absolute figures.",
            "- Cycles is set up by `blender/cycles_reference.render_reference`: " + "; ".join(m["notes"]) +
            "; unshadowed (visible_shadow off on every mesh), CPU.",
            "- The scene in Blender (`bench/_bpy_demo_scene.py`): one light mesh, a material per triangle (one-sided "
            "window lights: Mix(Backfacing) emission; two-sided LEDs: plain emission), invisible to camera rays; "
            "one receiver mesh with the demo's vertices, the floor grid and sphere hulls wound outward, the demo's "
            "normals as custom normals, Diffuse BSDF albedo 0.8 (floor) and (0.9, 0.85, 0.75) (spheres). "
            "`collect_scene` reads back the same lights and receivers.",
            "- The preview: `collect_scene` -> `plan_scene` (default tolerance) -> `PreviewBake.build` -> "
            f"`radiance` -> `PreviewRenderer.render` ({pv['samples']} x {pv['samples']} box-filter samples per "
            "pixel), on Mesa llvmpipe (CPU) through EGL; the GL context is created before timing.",
            "", "## Plan", "", "```", p["text"], "```", "",
            "![error against time](error_vs_time.png)", "",
            "Images: `preview.png`, `reference.png` (same exposure), `preview.exr`, `reference.exr`.", ""]
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out/report_cycles"))
    ap.add_argument("--smoke", action="store_true", help="tiny sizes (CI, < 1 min)")
    ap.add_argument("--receivers", type=int, help="receiver vertices (default 200000; smoke 3000)")
    ap.add_argument("--reference-spp", type=int, help="samples per reference render (two seeds)")
    ap.add_argument("--ladder-max", type=int, help="largest rung of the Cycles ladder (a power of two)")
    ap.add_argument("--width", type=int)
    ap.add_argument("--height", type=int)
    ap.add_argument("--preview-samples", type=int, help="N x N supersampling of the preview render")
    args = ap.parse_args(argv)
    cfg = dict(SIZES["smoke" if args.smoke else "full"])
    for k in ("receivers", "reference_spp", "ladder_max", "width", "height", "preview_samples"):
        if getattr(args, k) is not None:
            cfg[k] = getattr(args, k)
    if cfg["ladder_max"] < 1 or cfg["ladder_max"] & (cfg["ladder_max"] - 1):
        ap.error("--ladder-max must be a power of two")
    _check_time_at_error()
    t0 = time.perf_counter()
    r = run(cfg, args.out)
    log(f"done in {time.perf_counter() - t0:.0f} s")
    if args.smoke:
        assert r["ladder"][0]["rel_rmse"] > r["ladder"][-1]["rel_rmse"], "Cycles' error did not fall with spp"
        assert math.isfinite(r["preview"]["error"]["rel_rmse"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
