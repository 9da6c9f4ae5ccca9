"""The preview against Cycles on coarse scenes, built as artists build them (issue 16).

Each scene of tests/blender/_coarse_scenes.py (a 4-vertex plane floor under four lights and its
100 x 100 subdivided twin, the Cornell box with one quad per wall, normals in and out, a
default-like scene with default Principled materials, a room of single quads) is built with bpy
in this process, saved as a .blend in a temporary directory, and baked by the batch command as
scripts run it, one subprocess per scene:

    python -m shgrad_addon bake SCENE.blend --out OUT/SCENE --cycles SPP --preview-samples 4 --quiet

Its report.json gives the figures of the table: receivers (collected vertices), the bake's
seconds (frame 1's stages from collect to radiance, receiver refinement included; the preview
render, Cycles and file writes apart), the
preview's relative RMSE against the Cycles render and the mean ratio (preview / Cycles
luminance) over the compared pixels (render/compare.py: receivers covered in both images, not
within a pixel of a directly seen light). The preview takes 4 x 4 samples per pixel, box-filtered
like Cycles' BOX filter (--preview-samples; at 1, pixel-centre sampling alone costs a few % along
high-contrast edges at these resolutions: _coarse_scenes.bake). Every time in the table is measured in this run. A
scene whose bake fails gets its exit code and the last line it printed; warnings a bake prints
on stderr (e.g. numpy RuntimeWarnings) are listed under the table.

The Cycles noise at the default samples (one render; rel. RMSE between seeds 0 and 1 / sqrt 2,
Cycles 5.0, measured when this was written at the full resolutions): floor_lights 128 spp
~0.6 %, cornell_box_in 128 spp ~0.5 %, room 256 spp ~0.7 %, default_like 128 spp ~0.4 %.

    .venv/bin/python bench/report_coarse.py --out out/report_coarse          # ~10-20 s on 2 cores
    .venv/bin/python bench/report_coarse.py --smoke --out /tmp/x              # ~4 s (CI: < 60 s)
    .venv/bin/python bench/report_coarse.py --scenes floor_lights,room --spp 512
    .venv/bin/python bench/report_coarse.py --shgrad-root /tmp/head           # bake another checkout

Writes OUT/report_coarse.md (the table), OUT/report_coarse.json (every figure, the commands,
stderr) and, per scene, OUT/SCENE/ (the batch command's report, preview, Cycles and diff images).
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

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "tests", ROOT / "tests" / "blender"):
    sys.path.insert(0, str(p))
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="shgrad-blender-user-"))

import bpy  # noqa: E402,F401  (the scene builders need it)

import _coarse_scenes as C  # noqa: E402

ORDER = ["floor_lights", "floor_lights_subdivided", "cornell_box_in", "cornell_box_out", "default_like", "room"]
SPP = {"floor_lights": 128, "floor_lights_subdivided": 128, "cornell_box_in": 128, "cornell_box_out": 128,
       "default_like": 128, "room": 256}
SMOKE = dict(scenes=["floor_lights", "cornell_box_in"], spp=16,
             resolution={"cornell_box_in": (32, 32), "cornell_box_out": (32, 32)}, default_resolution=(32, 24))


def log(text=""):
    print(text, flush=True)


def _warnings(stderr: str) -> list[str]:
    lines = [ln.rstrip() for ln in stderr.splitlines() if ln.strip()]
    keep = []
    for i, ln in enumerate(lines):
        if "Warning" in ln or "warning:" in ln:
            nxt = lines[i + 1].strip() if i + 1 < len(lines) and lines[i + 1].startswith(" ") else ""
            keep.append(ln.strip() + (f" | {nxt}" if nxt else ""))
    return keep


def run_scene(name, work: Path, out: Path, spp: int, resolution, shgrad_root: Path, preview_samples: int,
              shadows: bool = False) -> dict:
    blend = work / f"{name}.blend"
    t0 = time.perf_counter()
    info = C.build(name, resolution=resolution, path=blend)
    build_s = time.perf_counter() - t0
    res = C.bake(blend, out / name, spp, preview_samples=preview_samples, root=shgrad_root,
                 extra=("--shadows",) if shadows else ())
    row = dict(scene=name, description=info["description"], resolution=list(info["resolution"]), spp=int(spp),
               preview_samples=int(preview_samples),
               build_seconds=build_s, wall_seconds=res["wall"], rc=res["rc"], command=res["command"],
               warnings=_warnings(res["stderr"]), stderr=res["stderr"][-4000:])
    f = res["frame"]
    if res["rc"] != 0 or f is None:
        last = [ln for ln in res["stderr"].splitlines() if ln.strip()]
        row.update(ok=False, error=last[-1] if last else f"exit code {res['rc']}, nothing on stderr")
        return row
    c = f.get("cycles") or {}
    s = f["seconds"]
    row.update(ok=True, receivers=int(f["receivers"]), triangles=int(f["triangles"]), lights=int(f["lights_found"]),
               left_out=f["left_out"], order=int(res["report"]["plans"][0]["order"]),
               bake_seconds=C.bake_seconds(f), refine_seconds=s.get("refine receivers", 0.0),
               preview_seconds=s.get("preview render", math.nan),
               cycles_seconds=s.get("cycles render", math.nan), frame_seconds=s["total"],
               rel_rmse=c.get("rel_rmse", math.nan), mean_ratio=c.get("mean_ratio", math.nan),
               whole_rel_rmse=c.get("whole_picture", {}).get("rel_rmse", math.nan),
               psnr=c.get("psnr", math.nan), pixels=c.get("pixels", 0), pixels_total=c.get("pixels_total", 0),
               seconds=s, collected=int(f.get("refinement", {}).get("collected_vertices", f["receivers"])),
               # the preview's own error estimates, beside the measured error
               est_interpolation=float(f.get("refinement", {}).get("error_rms", math.nan)),
               est_truncation=float(res["report"]["plans"][0]["truncation_error"]))
    return row


def table(rows) -> list[str]:
    md = ["| scene | vertices collected / shaded | SH order | bake s | of which refine s | preview s | Cycles spp "
          "| Cycles s | rel. RMSE vs Cycles | mean ratio | whole picture (lights too) "
          "| estimated: interpolation, SH truncation (RMS) | pixels compared | wall s |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if not r["ok"]:
            md.append(f"| {r['scene']} | - | - | - | - | - | {r['spp']} | - | FAILED (exit {r['rc']}): {r['error']} "
                      f"| - | - | - | - | {r['wall_seconds']:.1f} |")
            continue
        md.append(f"| {r['scene']} | {r['collected']} / {r['receivers']} | {r['order']} | {r['bake_seconds']:.3f} "
                  f"| {r['refine_seconds']:.3f} | {r['preview_seconds']:.3f} "
                  f"| {r['spp']} | {r['cycles_seconds']:.2f} | {r['rel_rmse']:.4f} | {r['mean_ratio']:.4f} "
                  f"| {r['whole_rel_rmse']:.4f} | {r['est_interpolation']:.1e}, {r['est_truncation']:.1e} "
                  f"| {r['pixels']} / {r['pixels_total']} | {r['wall_seconds']:.1f} |")
    return md


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="out/report_coarse", help="output directory (default out/report_coarse)")
    ap.add_argument("--smoke", action="store_true",
                    help=f"{len(SMOKE['scenes'])} scenes at tiny resolution and {SMOKE['spp']} spp (< 60 s)")
    ap.add_argument("--spp", type=int, default=None, help="Cycles samples for every scene (default: per scene)")
    ap.add_argument("--scenes", default=None, help=f"comma-separated subset of {','.join(ORDER)}")
    ap.add_argument("--preview-samples", type=int, default=C.PREVIEW_SAMPLES,
                    help=f"the preview's N x N samples per pixel (default {C.PREVIEW_SAMPLES})")
    ap.add_argument("--shadows", action="store_true", help="bake with shadows (--shadows), as Cycles renders them")
    ap.add_argument("--shgrad-root", default=str(ROOT),
                    help="the checkout whose shgrad_addon bakes (default: this one); the scenes are always "
                         "built by this checkout's tests/blender/_coarse_scenes.py")
    args = ap.parse_args(argv)
    if args.scenes:
        names = [n.strip() for n in args.scenes.split(",") if n.strip()]
    else:
        names = SMOKE["scenes"] if args.smoke else ORDER
    unknown = [n for n in names if n not in C.SCENES]
    if unknown:
        ap.error(f"unknown scene(s) {', '.join(unknown)}; known: {', '.join(ORDER)}")
    if args.spp is not None and args.spp < 1:
        ap.error("--spp must be >= 1")
    if not 1 <= args.preview_samples <= 16:
        ap.error("--preview-samples must be 1..16")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    root = Path(args.shgrad_root).resolve()
    t_start = time.perf_counter()
    log(f"report_coarse: {len(names)} scene(s){' (smoke)' if args.smoke else ''}, shgrad from {root}")
    rows = []
    with tempfile.TemporaryDirectory(prefix="shgrad-coarse-") as work:
        for n in names:
            spp = args.spp or (SMOKE["spp"] if args.smoke else SPP[n])
            resolution = (SMOKE["resolution"].get(n, SMOKE["default_resolution"]) if args.smoke else None)
            r = run_scene(n, Path(work), out, spp, resolution, root, args.preview_samples, args.shadows)
            rows.append(r)
            log(f"  {n:26s} " + (f"{r['receivers']:6d} receivers, bake {r['bake_seconds']:.3f} s, "
                                 f"rel. RMSE {r['rel_rmse']:.4f}, mean ratio {r['mean_ratio']:.4f} "
                                 f"({r['wall_seconds']:.1f} s)" if r["ok"] else
                                 f"FAILED (exit {r['rc']}): {r['error']}"))
    total = time.perf_counter() - t_start
    md = ["# Coarse scenes: the preview against Cycles (issue 16)", "",
          f"Measured in this run on {platform.node()} ({os.cpu_count()} CPUs), {time.strftime('%Y-%m-%d %H:%M')}, "
          f"total {total:.1f} s; shgrad from `{root}`"
          + ("; smoke size" if args.smoke else "") + ".", "",
          f"Command per scene: `python -m shgrad_addon bake SCENE.blend --out DIR --cycles SPP "
          f"--preview-samples {args.preview_samples}{' --shadows' if args.shadows else ''} --quiet`. "
          "bake s = frame 1's stages from collect to radiance (refinement included), without the preview render, "
          "Cycles and file writes; wall s = the whole subprocess (bpy import, "
          "load, bake, preview, Cycles, images).", ""]
    md += table(rows)
    warn = [(r["scene"], w) for r in rows for w in r["warnings"]]
    if warn:
        md += ["", "Warnings the bakes printed:", ""] + [f"- {n}: `{w}`" for n, w in warn]
    md += ["", "Scenes:", ""] + [f"- {r['scene']} ({r['resolution'][0]} x {r['resolution'][1]} px): "
                                 f"{r['description']}" for r in rows]
    text = "\n".join(md) + "\n"
    log("")
    log(text)
    (out / "report_coarse.md").write_text(text, encoding="utf-8")
    summary = dict(total_seconds=total, smoke=args.smoke, shgrad_root=str(root), cpus=os.cpu_count(), rows=rows)
    (out / "report_coarse.json").write_text(json.dumps(summary, indent=1, allow_nan=True) + "\n", encoding="utf-8")
    log(f"wrote {out / 'report_coarse.md'} and {out / 'report_coarse.json'}")
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
