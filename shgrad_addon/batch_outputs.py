"""What a batch bake writes and how it fails: exit codes, BatchError, atomic writes of every
file (a hidden temporary name renamed into place, so an interrupted run leaves only complete
files) and the report (report.json, report.md). shgrad_addon/batch.py says what each file holds.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

from .core.cache_file import atomic_write, write_cache

EXIT_OK, EXIT_USAGE, EXIT_INPUT, EXIT_SCENE, EXIT_OUTPUT, EXIT_FAILED, EXIT_INTERRUPTED = 0, 2, 3, 4, 5, 6, 130


class BatchError(Exception):
    """A failure with the exit code and the one line a script sees."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


def write_cache_file(path, *a, **kw) -> None:
    try:
        write_cache(path, *a, **kw)
    except OSError as exc:
        raise BatchError(EXIT_OUTPUT, f"cannot write {path}: {exc.strerror or exc}") from exc


def write_text(path: Path, text: str) -> None:
    try:
        atomic_write(Path(path), lambda t: t.write_text(text, encoding="utf-8"))
    except OSError as exc:
        raise BatchError(EXIT_OUTPUT, f"cannot write {path}: {exc.strerror or exc}") from exc


def write_image(kind, path: Path, pixels, **kw) -> None:
    from .render import image_io

    try:
        getattr(image_io, kind)(path, pixels, **kw)   # image_io writes atomically itself
    except OSError as exc:
        raise BatchError(EXIT_OUTPUT, f"cannot write {path}: {exc}") from exc



class Silenced:
    """With --quiet, Blender's own log lines (it prints from C to fd 1) go to /dev/null too."""

    def __init__(self, on: bool):
        self.on = on

    def __enter__(self):
        if self.on:
            sys.stdout.flush()
            self._saved = os.dup(1)
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.close(devnull)
        return self

    def __exit__(self, *exc):
        if self.on:
            sys.stdout.flush()
            os.dup2(self._saved, 1)
            os.close(self._saved)
        return False


def write_reports(out: Path, report: dict) -> None:
    write_text(out / "report.json", json.dumps(report, indent=1, default=_json_default, allow_nan=True) + "\n")
    write_text(out / "report.md", _markdown(report))


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, bytes):
        return o.hex()
    return str(o)


def _markdown(r: dict) -> str:
    md = [f"# shgrad bake report{'' if r['complete'] else ' (incomplete: the run stopped or is still going)'}", "",
          f"- file: `{r['blend']}`, scene '{r['scene']}', frames {r['frames_requested'][0]}-{r['frames_requested'][1]} "
          f"({len(r['frames'])} done), total {r.get('seconds_total', 0.0):.2f} s, native {r['native']}", ""]
    if r["frames"]:
        f0 = r["frames"][-1]
        md += ["## Lights", "",
               f"{f0['lights_found']} lights found ({f0['lights_by_type'].get('polygons', 0)} polygons from "
               f"{len(f0['light_objects'])} objects"
               + "".join(f", {n} {k}" for k, n in f0["lights_by_type"].items() if k != "polygons" and n) + "); "
               f"{f0['lights_previewed']} previewed"
               + "".join(f", {n} dropped by the plan ({why})" for why, n in f0["lights_dropped_by_plan"].items()) + ".",
               ""]
        if f0["left_out"]:
            md += ["Left out (not previewed):", ""] + [f"- {e['object']}: {e['reason']}" for e in f0["left_out"]] + [""]
        if f0["notes"]:
            md += ["Notes from collection:", ""] + [f"- {n}" for n in f0["notes"]] + [""]
    for p in r["plans"]:
        md += [f"## Plan (from frame {p['first_frame']})", "", "```", p["text"], "```", "",
               f"Error estimate: the plan aims at a relative RMS radiance error of {p['tolerance']:g}; "
               f"estimated SH truncation error (diffuse, RMS) {p['truncation_error']:.2e}.", ""]
        if p.get("shadow_band_limit"):
            md += [f"Shadows: {p['shadow_band_limit']}.", ""]
        md += [f"**Warning:** {w}" for w in p.get("warnings", [])] + ([""] if p.get("warnings") else [])
    md += ["## Frames", "",
           "| frame | re-planned | polygons evaluated | receivers | collect ms | plan+bake / update ms | "
           "radiance ms | preview ms | total s | vs Cycles rel. RMSE | PSNR dB | mean ratio |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for f in r["frames"]:
        s = f["seconds"]
        bake_ms = 1e3 * (s.get("plan", 0) + s.get("bake", 0) + s.get("update", 0))
        c = f.get("cycles")
        md.append(f"| {f['frame']} | {'yes' if f['replanned'] else 'no'} | {f['polygons_evaluated']} | {f['receivers']} "
                  f"| {1e3 * s.get('collect', 0):.1f} | {bake_ms:.1f} | {1e3 * s.get('radiance', 0):.1f} "
                  f"| {1e3 * s.get('preview render', 0):.1f} | {s['total']:.2f} "
                  + (f"| {c['rel_rmse']:.3g} | {c['psnr']:.1f} | {c['mean_ratio']:.4f} |" if c else "| - | - | - |"))
    md += ["", "## Time per stage (all frames)", "", "| stage | ms |", "|---|---|"]
    md += [f"| {k} | {1e3 * v:.1f} |" for k, v in r["seconds"].items()]
    if any(f.get("cycles") for f in r["frames"]):
        md += ["", "## Cycles comparison", ""] + [f"- {n}" for n in r["notes"]] + [
            "- compared pixels: receivers covered in both images, not within one pixel of a directly visible light",
            "- lights the preview leaves out (see above) still light the Cycles image",
            "- flip: " + str(next((f["cycles"].get("flip_note") for f in r["frames"] if f.get("cycles")), "")), ""]
        last = next(f for f in reversed(r["frames"]) if f.get("cycles"))
        if last["cycles"].get("by_material"):
            md += [f"By material kind (frame {last['frame']}; a pixel goes to the kind that covers most of it):", "",
                   "| material | pixels | rel. RMSE | mean ratio | share of the squared error |", "|---|---|---|---|---|"]
            md += [f"| {k} | {v['pixels']} | {v['rel_rmse']:.3g} | {v['mean_ratio']:.4f} | {v['error_share']:.2f} |"
                   for k, v in last["cycles"]["by_material"].items()] + [""]
        kinds = {k: v for k, v in last["cycles"].get("by_light_kind", {}).items() if "rel_rmse" in v}
        if kinds:
            md += [f"By light kind (frame {last['frame']}; each kind alone, in the preview and in Cycles):", "",
                   "| light kind | lights | rel. RMSE | mean ratio | share of the squared error |",
                   "|---|---|---|---|---|"]
            md += [f"| {k} | {v['lights']} | {v['rel_rmse']:.3g} | {v['mean_ratio']:.4f} | {v['error_share']:.2f} |"
                   for k, v in kinds.items()] + [""]
    return "\n".join(md) + "\n"
