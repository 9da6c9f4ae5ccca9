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

Lighting cache format ``shgrad-lighting-cache`` version 2
---------------------------------------------------------
A NumPy ``.npz`` archive (no pickled objects: read it with
``numpy.load(path, allow_pickle=False)`` or with ``load_cache``). Units are
Blender's (world space, radiance as Cycles renders it); floats are float64.

  format            str   "shgrad-lighting-cache"
  version           int   1 (a reader must refuse other versions; a new field
                          that old readers can ignore does not change it)
  meta_json         str   a JSON object: frame, scene, source file, sh_convention,
                          coefficient_layout, block_names, method, plan
                          (printable text + figures), light/receiver keys,
                          shgrad version, creation time
  sh_order          int   N, the number of SH bands (1..16); N*N coefficients
  grid_lo           (3,)  world position of node (0, 0, 0)
  grid_spacing      (3,)  node spacing per axis (> 0); node (i,j,k) is at lo + (i,j,k)*spacing
  grid_shape        (3,)  nodes per axis (int64, each >= 2)
  node_slot         (nx, ny, nz) int32: row of node (i,j,k) in node_blocks, -1 if not stored
                          (only corners of cells holding receivers are stored)
  node_index        (K, 3) int64: grid indices of the stored nodes (inverse of node_slot:
                          node_slot[node_index[k]] == k, and node_slot is -1 everywhere else)
  node_blocks       (K, 4, N*N, 3): per node the SH coefficients of incident radiance
                          [block, coefficient, rgb] for block 0 = value, 1..3 =
                          d/dx, d/dy, d/dz (analytic gradients). The tricubic
                          Hermite interpolation of DESIGN.md reads these; the FD
                          cross terms of "hermite_fd" are derived from them.
  lights_vertices   (V, 3), lights_counts (P,) int64, lights_radiance (P, 3), lights_two_sided (P,) bool:
                          the polygons the grid holds (the plan's kept lights;
                          one-sided polygons emit on their counter-clockwise side);
                          every count >= 3, the counts summing to V
  spheres_centres (S, 3), spheres_radii (S,) > 0, spheres_radiance (S, 3), spheres_soft (S,) bool:
                          the point lights the grid holds, as uniform spheres (soft:
                          Cycles' Soft Falloff, core/lights.py Spheres); spheres_cones (S, 11):
                          spot lights' cones (Spheres.cones: M row-major, cos_half, then
                          1 / smooth, 0 for a hard edge, so every float is finite;
                          cos_half <= -1: no cone); version 2
  environment (Q, 3):     SH coefficients (this convention) of a world that is not constant,
                          the same incident radiance at every point; Q = 0: none; version 2
  receiver_positions (M, 3), receiver_normals (M, 3), receiver_albedo (M, 3),
  receiver_triangles (T, 3) uint32: the preview mesh's triangles (every index < M): the
                          collected receivers on their lit sides and refined (core/refine.py)
  receiver_radiance (M, 3): the preview's outgoing radiance per receiver vertex
                          (diffuse; unshadowed, or shadowed with --shadows: meta_json
                          "shadows"), stiff-cell corrections included: the grid
                          alone, interpolated, lacks those corrections
  receiver_emission (M, 3): what each receiver vertex emits itself (a Principled
                          material with emission), drawn on top of its radiance
                          (version 2; a version-1 cache loads with zeros here)

A valid cache holds exactly these arrays (``CACHE_ARRAYS`` is this list as
``load_cache`` checks it), each of the dtype kind given (float, integer, bool or
str; a reader accepts any width or byte order) and shape, a letter standing for
the same size in every array; every float is finite.

--shadows: shadowed diffuse transfer (core/shadow.py) from occlusion rays against
the receivers' own triangles, ending at the lights (core/light_surfaces.py: the
ceiling behind a panel never shadows it; emitters cast no shadow on other
lights), kept across frames: a frame where lights only change colour or strength
never traces, one where lights move re-traces the receivers whose rays can meet
their old or new surfaces, and one whose receivers changed re-traces only the
changed objects and the receivers whose rays reach them.

SH convention (meta_json "sh_convention"): real orthonormal spherical harmonics
without the Condon-Shortley phase, coefficient index i = l*l + l + m, over the
whole sphere of incident directions (no horizon clipping).
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CACHE_FORMAT = "shgrad-lighting-cache"
CACHE_VERSION = 2
# versions this reader loads, with the arrays a version lacks (loaded as zeros of their shape)
CACHE_VERSIONS_READ = {1: ("receiver_emission", "spheres_centres", "spheres_radii", "spheres_radiance",
                           "spheres_soft", "spheres_cones", "environment"), 2: ()}
SH_CONVENTION = ("real orthonormal SH, no Condon-Shortley phase, index i = l*l + l + m, "
                 "incident radiance over the whole sphere (no horizon clipping)")
BLOCK_NAMES = ("value", "d/dx", "d/dy", "d/dz")

# The cache format above as load_cache checks it: name -> (dtype kinds, shape, rule). A letter in a
# shape takes its size from the first array that has it and every later one must agree ("N*N" is
# sh_order squared, nx, ny, nz are grid_shape's values); a rule (text, test) must hold for every
# value, and every float must be finite.
CACHE_ARRAYS = {
    "format": ("U", (), None),
    "version": ("iu", (), None),
    "meta_json": ("U", (), None),
    "sh_order": ("iu", (), ("in 1..16", lambda a, d: (a >= 1) & (a <= 16))),   # 16: core.sh.MAX_ORDER
    "grid_lo": ("f", (3,), None),
    "grid_spacing": ("f", (3,), ("> 0", lambda a, d: a > 0)),
    "grid_shape": ("iu", (3,), (">= 2", lambda a, d: a >= 2)),
    "node_index": ("iu", ("K", 3), (">= 0 and < grid_shape {grid_shape} on its axis",
                                    lambda a, d: (a >= 0) & (a < d["grid_shape"]))),
    "node_slot": ("iu", ("nx", "ny", "nz"), (">= -1 and < K={K}", lambda a, d: (a >= -1) & (a < d["K"]))),
    "node_blocks": ("f", ("K", len(BLOCK_NAMES), "N*N", 3), None),
    "lights_vertices": ("f", ("V", 3), None),
    "lights_counts": ("iu", ("P",), (">= 3", lambda a, d: a >= 3)),
    "lights_radiance": ("f", ("P", 3), None),
    "lights_two_sided": ("b", ("P",), None),
    "spheres_centres": ("f", ("S", 3), None),
    "spheres_radii": ("f", ("S",), ("> 0", lambda a, d: a > 0)),
    "spheres_radiance": ("f", ("S", 3), None),
    "spheres_soft": ("b", ("S",), None),
    "spheres_cones": ("f", ("S", 11), None),
    "environment": ("f", ("Q", 3), ("Q = 0 or a square <= 256", lambda a, d: np.full(a.shape, a.shape[0] in
                                                                                  {k * k for k in range(17)}))),
    "receiver_positions": ("f", ("M", 3), None),
    "receiver_normals": ("f", ("M", 3), None),
    "receiver_albedo": ("f", ("M", 3), None),
    "receiver_triangles": ("iu", ("T", 3), (">= 0 and < M={M}", lambda a, d: (a >= 0) & (a < d["M"]))),
    "receiver_radiance": ("f", ("M", 3), None),
    "receiver_emission": ("f", ("M", 3), None),
}

EXIT_OK, EXIT_USAGE, EXIT_INPUT, EXIT_SCENE, EXIT_OUTPUT, EXIT_FAILED, EXIT_INTERRUPTED = 0, 2, 3, 4, 5, 6, 130

# A .blend starts with "BLENDER"; compressed ones with the gzip or zstd magic.
BLEND_MAGICS = (b"BLENDER", b"\x1f\x8b", b"\x28\xb5\x2f\xfd")
DIFF_SCALE = 0.1   # the false-colour diff saturates at this fraction of the reference's mean luminance


class BatchError(Exception):
    """A failure with the exit code and the one line a script sees."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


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
    p.add_argument("--order", type=int, default=None, help="SH bands N (default: the plan chooses from the tolerance)")
    p.add_argument("--tolerance", type=float, default=0.01, help="relative RMS radiance error the plan aims at (default 0.01)")
    p.add_argument("--cycles", type=int, default=None, metavar="SPP",
                   help="also render Cycles at SPP samples (direct light; unshadowed, or shadowed with --shadows) "
                        "and compare")
    p.add_argument("--shadows", action="store_true",
                   help="shadowed diffuse transfer from occlusion rays, which end at the lights as Cycles' "
                        "shadow rays do (the plan picks the ray count from the tolerance; emitters cast no "
                        "shadow on other lights)")
    p.add_argument("--resolution-percentage", type=int, default=None, metavar="P",
                   help="scale the scene's output resolution (default: the scene's own percentage)")
    p.add_argument("--exposure", type=float, default=None,
                   help="exposure in stops for the PNG (default: the scene's view exposure); EXRs stay linear")
    p.add_argument("--preview-samples", type=int, default=1, metavar="N",
                   help="preview antialiasing: N x N samples per pixel, box-filtered like Cycles (default 1)")
    p.add_argument("--polygon-tolerance", type=float, default=1e-3,
                   help="disk/ellipse area lights: boundary error as a fraction of the radius (default 1e-3)")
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
    from .core import MAX_ORDER

    if args.order is not None and not 1 <= args.order <= MAX_ORDER:
        raise BatchError(EXIT_USAGE, f"--order must be 1..{MAX_ORDER}, got {args.order}")
    if not 0 < args.tolerance < 1:
        raise BatchError(EXIT_USAGE, f"--tolerance must be in (0, 1), got {args.tolerance}")
    if args.cycles is not None and args.cycles < 1:
        raise BatchError(EXIT_USAGE, f"--cycles needs at least 1 sample, got {args.cycles}")
    if args.resolution_percentage is not None and not 1 <= args.resolution_percentage <= 1000:
        raise BatchError(EXIT_USAGE, f"--resolution-percentage must be 1..1000, got {args.resolution_percentage}")
    if args.exposure is not None and not math.isfinite(args.exposure):
        raise BatchError(EXIT_USAGE, f"--exposure must be finite, got {args.exposure}")
    if not 1 <= args.preview_samples <= 16:
        raise BatchError(EXIT_USAGE, f"--preview-samples must be 1..16, got {args.preview_samples}")
    if not 0 < args.polygon_tolerance < 1:
        raise BatchError(EXIT_USAGE, f"--polygon-tolerance must be in (0, 1), got {args.polygon_tolerance}")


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


# --------------------------------------------------------------------------- atomic writes

def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


def _atomic(path: Path, write) -> None:
    """write(tmp_path) then rename onto path; the temporary goes away on any failure."""
    tmp = _tmp_name(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise


def write_text(path: Path, text: str) -> None:
    try:
        _atomic(Path(path), lambda t: t.write_text(text, encoding="utf-8"))
    except OSError as exc:
        raise BatchError(EXIT_OUTPUT, f"cannot write {path}: {exc.strerror or exc}") from exc


def _write_image(kind, path: Path, pixels, **kw) -> None:
    from .render import image_io

    try:
        getattr(image_io, kind)(path, pixels, **kw)   # image_io writes atomically itself
    except OSError as exc:
        raise BatchError(EXIT_OUTPUT, f"cannot write {path}: {exc}") from exc


# --------------------------------------------------------------------------- the lighting cache

@dataclass
class LightingCache:
    """A loaded lighting cache (see the module docstring for every field)."""
    version: int
    meta: dict
    order: int
    lo: np.ndarray
    spacing: np.ndarray
    shape: tuple
    node_slot: np.ndarray
    node_index: np.ndarray
    node_blocks: np.ndarray          # (K, 4, N*N, 3)
    lights: object                   # core.LightSet
    receiver_positions: np.ndarray
    receiver_normals: np.ndarray
    receiver_albedo: np.ndarray
    receiver_triangles: np.ndarray
    receiver_radiance: np.ndarray
    receiver_emission: np.ndarray    # (M, 3); zeros for a version-1 cache

    @property
    def frame(self):
        return self.meta.get("frame")

    def grid(self):
        """The cached grid as a core SHGrid (interpolate it at any point inside the box)."""
        from .core.grid import BLOCKS, SHGrid, block_stride

        K, nb, nc, _ = self.node_blocks.shape
        blocks = np.zeros((K, BLOCKS, block_stride(self.order)))
        # the grid's native layout: per block [rgb][coefficient], channel-major, zero-padded
        blocks[:, :nb, :3 * nc] = self.node_blocks.transpose(0, 1, 3, 2).reshape(K, nb, 3 * nc)
        return SHGrid(self.lo.copy(), self.spacing.copy(), tuple(self.shape), self.order, self.node_slot.copy(),
                      self.node_index.copy(), blocks, self.lights, _cross_stale=True)


class CacheFormatError(Exception):
    """Not a shgrad lighting cache, or one of a version this reader does not know."""


def _cones_to_cache(cones: np.ndarray) -> np.ndarray:
    """Spheres.cones with its last column as 1 / smooth (0: a hard edge), every value finite."""
    out = np.array(cones, dtype=np.float64, copy=True)
    out[:, 10] = 1.0 / out[:, 10]
    return out


def _cones_from_cache(stored: np.ndarray) -> np.ndarray:
    out = np.array(stored, dtype=np.float64, copy=True)
    with np.errstate(divide="ignore"):
        out[:, 10] = np.where(out[:, 10] > 0, 1.0 / out[:, 10], np.inf)
    return out


def write_cache(path, bake, radiance, *, triangles=None, meta: dict | None = None) -> None:
    """Writes a PreviewBake's lighting cache (format above) atomically. bpy-free."""
    grid = bake.grid
    nc = grid.order ** 2
    K = grid.node_index.shape[0]
    blocks = np.stack([grid.block(b) for b in range(len(BLOCK_NAMES))], axis=1)   # (K, 4, N*N, 3)
    info = dict(meta or {})
    info.update(sh_convention=SH_CONVENTION, coefficient_layout="[node, block, coefficient, rgb]",
                block_names=list(BLOCK_NAMES), method=bake.method, precision="float64",
                plan=plan_summary(bake.plan), created=datetime.datetime.now(datetime.timezone.utc).isoformat())
    lights = grid.lights
    rec = bake.receivers
    tris = np.zeros((0, 3), np.uint32) if triangles is None else np.ascontiguousarray(triangles, np.uint32)
    arrays = dict(
        format=np.array(CACHE_FORMAT), version=np.array(CACHE_VERSION, np.int64), meta_json=np.array(json.dumps(info)),
        sh_order=np.array(grid.order, np.int64), grid_lo=np.asarray(grid.lo, np.float64),
        grid_spacing=np.asarray(grid.spacing, np.float64), grid_shape=np.asarray(grid.shape, np.int64),
        node_slot=np.asarray(grid.node_slot, np.int32), node_index=np.asarray(grid.node_index, np.int64),
        node_blocks=np.ascontiguousarray(blocks.reshape(K, len(BLOCK_NAMES), nc, 3)),
        lights_vertices=lights.vertices, lights_counts=np.asarray(lights.counts, np.int64),
        lights_radiance=lights.radiance, lights_two_sided=np.asarray(lights.two_sided, bool),
        spheres_centres=lights.spheres.centres, spheres_radii=lights.spheres.radii,
        spheres_radiance=lights.spheres.radiance, spheres_soft=np.asarray(lights.spheres.soft, bool),
        spheres_cones=_cones_to_cache(lights.spheres.cone_rows()),
        environment=np.zeros((0, 3)) if lights.environment is None else lights.environment,
        receiver_positions=rec.positions, receiver_normals=rec.normals, receiver_albedo=rec.albedo,
        receiver_triangles=tris, receiver_radiance=np.asarray(radiance, np.float64),
        receiver_emission=np.zeros_like(rec.positions) if rec.emission is None else rec.emission)

    def save(tmp):
        with open(tmp, "wb") as f:   # a file object: np.savez would otherwise append ".npz" to the name
            np.savez(f, **arrays)

    try:
        _atomic(Path(path), save)
    except OSError as exc:
        raise BatchError(EXIT_OUTPUT, f"cannot write {path}: {exc.strerror or exc}") from exc


def _cache_array_problem(name, a, dims) -> str | None:
    """What is wrong with array `name` of a cache by its CACHE_ARRAYS entry (None: nothing);
    binds in `dims` the letters its shape brings."""
    kinds, shape, rule = CACHE_ARRAYS[name]
    want = ", ".join(f"{s}={dims[s]}" if s in dims else str(s) for s in shape) + ("," if len(shape) == 1 else "")
    if a.dtype.kind not in kinds:
        return f"expected dtype {dict(f='float', iu='integer', b='bool', U='str')[kinds]}, found {a.dtype}"
    if a.ndim != len(shape) or any(n != (dims.setdefault(s, n) if isinstance(s, str) else s)
                                   for s, n in zip(shape, a.shape)):
        return f"expected shape ({want}), found {a.shape}"
    finite = [("finite", lambda a, d: np.isfinite(a))] if a.dtype.kind == "f" else []
    for text, test in finite + ([rule] if rule else []):
        bad = np.flatnonzero(~np.broadcast_to(test(a, dims), a.shape))
        if bad.size:
            at = f" at {[int(i) for i in np.unravel_index(bad[0], a.shape)]}" if a.ndim else ""
            return f"expected every value {text.format(**dims)}, found {a.reshape(-1)[bad[0]].item()!r}{at}"
    return None


def load_cache(path) -> LightingCache:
    """Reads a lighting cache; raises CacheFormatError, with one line that says what is wrong, for
    anything that is not a valid version-1 shgrad cache (CACHE_ARRAYS; never unpickles)."""
    from .core.lights import LightSet, Spheres

    def bad(what):   # one line, whatever the exception texts quoted in `what` hold
        return CacheFormatError(f"{path}: {' '.join(what.split())}")

    try:
        z = np.load(path, allow_pickle=False)
    except Exception as exc:   # missing, a directory, empty, truncated, not a zip: OSError, EOFError, BadZipFile...
        raise bad(f"not a readable .npz archive ({exc.strerror if getattr(exc, 'strerror', None) else exc})") from exc
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise bad("not a shgrad lighting cache (a single .npy array, not an .npz archive)")

    def read(name):
        try:
            with z.zip.open(name + ".npy") as f:
                a = np.lib.format.read_array(f, allow_pickle=False)
                rest = f.read(1)   # reading to the end checks the member's CRC
        except Exception as exc:   # corrupt member: BadZipFile, ValueError, EOFError, NotImplementedError...
            raise bad(f"array '{name}' cannot be read ({exc})") from exc
        if rest:
            raise bad(f"array '{name}': the archive member holds more bytes than its array")
        return a

    with z:
        if "format" not in z.files:
            raise bad("not a shgrad lighting cache (no array 'format')")
        fmt = read("format")
        why = _cache_array_problem("format", fmt, {})
        if why or str(fmt) != CACHE_FORMAT:
            raise bad(f"not a shgrad lighting cache (array 'format': "
                      f"{why or f'expected {CACHE_FORMAT!r}, found {str(fmt)[:80]!r}'})")
        if "version" not in z.files:
            raise bad("missing array 'version'")
        version = read("version")
        why = _cache_array_problem("version", version, {})
        if why:
            raise bad(f"array 'version': {why}")
        version = int(version)
        if version not in CACHE_VERSIONS_READ:
            raise bad(f"lighting cache version {version}; this reader knows versions "
                      f"{', '.join(map(str, CACHE_VERSIONS_READ))}")
        expected = [n for n in CACHE_ARRAYS if n not in CACHE_VERSIONS_READ[version]]
        missing = [n for n in expected if n not in z.files]
        extra = sorted(set(z.files) - set(expected))
        if missing or extra:
            raise bad("; ".join(f"{what} array{'s' * (len(names) > 1)} {', '.join(map(repr, names))}"
                                for what, names in (("missing", missing), ("unexpected", extra)) if names))
        d, dims = {}, {}
        for name in expected:
            a = d[name] = read(name)
            why = _cache_array_problem(name, a, dims)
            if why:
                raise bad(f"array '{name}': {why}")
            if name == "sh_order":
                dims["N*N"] = int(a) ** 2
            elif name == "grid_shape":
                dims.update(zip(("nx", "ny", "nz"), a.tolist()), grid_shape=tuple(a.tolist()))
    if int(d["lights_counts"].sum()) != dims["V"]:
        raise bad(f"array 'lights_counts': expected counts summing to V={dims['V']} (the rows of lights_vertices), "
                  f"found {int(d['lights_counts'].sum())}")
    rows, stored = d["node_slot"][tuple(d["node_index"].T)], int((d["node_slot"] >= 0).sum())
    wrong = np.flatnonzero(rows != np.arange(dims["K"]))
    if wrong.size:
        k = int(wrong[0])
        raise bad(f"arrays 'node_slot' and 'node_index': expected node_slot[node_index[k]] == k, found "
                  f"node_slot[{d['node_index'][k].tolist()}] = {int(rows[k])} for k = {k}")
    if stored != dims["K"]:
        raise bad(f"arrays 'node_slot' and 'node_index': expected K={dims['K']} nodes with a row in node_slot "
                  f"(-1 at every other node), found {stored}")
    try:
        meta = json.loads(str(d["meta_json"]))
    except (ValueError, RecursionError) as exc:
        raise bad(f"array 'meta_json': expected JSON text, found invalid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise bad(f"array 'meta_json': expected a JSON object, found a JSON {type(meta).__name__}")
    try:
        lights = LightSet.from_polygons(d["lights_vertices"], d["lights_counts"], d["lights_radiance"],
                                        d["lights_two_sided"]) if len(d["lights_counts"]) else LightSet.empty()
        if len(d.get("spheres_radii", ())):
            lights = lights.with_spheres(Spheres.of(d["spheres_centres"], d["spheres_radii"], d["spheres_radiance"],
                                                    d["spheres_soft"], _cones_from_cache(d["spheres_cones"])))
        if len(d.get("environment", ())):
            lights = lights.with_environment(d["environment"])
    except (ValueError, TypeError) as exc:   # core's InvalidInputError / InvalidTypeError: a degenerate polygon
        raise bad(f"arrays 'lights_*': expected valid light polygons, found: {exc}") from exc
    return LightingCache(
        version=version, meta=meta, order=int(d["sh_order"]), lo=d["grid_lo"],
        spacing=d["grid_spacing"], shape=tuple(int(s) for s in d["grid_shape"]), node_slot=d["node_slot"],
        node_index=d["node_index"], node_blocks=d["node_blocks"], lights=lights,
        receiver_positions=d["receiver_positions"], receiver_normals=d["receiver_normals"],
        receiver_albedo=d["receiver_albedo"], receiver_triangles=d["receiver_triangles"],
        receiver_radiance=d["receiver_radiance"],
        receiver_emission=d.get("receiver_emission", np.zeros_like(d["receiver_positions"])))


def plan_summary(plan) -> dict:
    """The plan's figures as JSON-ready values, with its printable text."""
    return dict(
        text=str(plan), order=int(plan.order), order_reason=plan.order_reason, tolerance=float(plan.tolerance),
        grid_lo=[float(x) for x in plan.lo], grid_hi=[float(x) for x in plan.hi],
        grid_shape=[int(s) for s in plan.shape], spacing=[float(x) for x in plan.spacing],
        occupied_cells=int(plan.occupied_cells), nodes=int(plan.nodes), lights_kept=int(len(plan.kept)),
        dropped={k: [int(i) for i in v] for k, v in plan.dropped.items() if len(v)},
        stiff_pairs=int(len(plan.stiff_pairs)), stiff_receivers=int(plan.stiff_receivers),
        light_node_pairs=int(plan.light_node_pairs), memory_bytes=int(plan.memory_bytes),
        truncation_error=float(plan.truncation_error), notes=list(plan.notes))


# --------------------------------------------------------------------------- the run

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


class _Silenced:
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
        with _Silenced(args.quiet):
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
    exposure = float(scene.view_settings.exposure) if args.exposure is None else float(args.exposure)
    first, last = frames if frames is not None else (scene.frame_current, scene.frame_current)
    _say(args, f"shgrad bake: {blend} scene '{scene.name}', frames {first}-{last}, tolerance {args.tolerance}"
               + (f", order {args.order}" if args.order else "") + (f", Cycles {args.cycles} spp" if args.cycles else "")
               + (", shadows" if getattr(args, "shadows", False) else ""))
    try:
        report = _bake_frames(args, bpy, scene, blend, out, first, last, exposure, stages, t_start)
    except ShgradError as exc:
        raise BatchError(EXIT_SCENE, f"the scene cannot be baked: {exc}") from exc
    _say(args, f"shgrad bake: {len(report['frames'])} frame(s) in {report['seconds_total']:.2f} s; "
               f"wrote {out / 'report.md'}")
    return EXIT_OK


def _bake_frames(args, bpy, scene, blend, out, first, last, exposure, stages, t_start) -> dict:
    from .blender.collect import collect_scene
    from .core import native_version, plan_scene
    from .core.bake import PreviewBake, ShadowInputs
    from .core.glossy import draw_inputs as glossy_draw_inputs
    from .core.refine import refined_scene
    from .render.faces import culled_vertices, drawn_radiance, emitter_mesh
    from .core.shadow import describe_band_limit

    camera_from_scene, render_preview = _renderer()
    shadows_on = bool(getattr(args, "shadows", False))
    shadow_cache = None   # kept across re-plans: only changed receiver objects re-trace
    report = dict(tool="shgrad bake", native=native_version(), blend=str(blend.resolve()), scene=scene.name,
                  frames_requested=[first, last], arguments={k: v for k, v in vars(args).items() if k != "func"},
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
        col = both("collect", lambda: collect_scene(depsgraph, polygon_tolerance=args.polygon_tolerance),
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
            col, refinement = both("refine receivers", lambda: refined_scene(col, args.tolerance, shadows=shadows_on),
                                   lambda r: f"{r[1].added} sample points added")
            occluders = (ShadowInputs.from_receiver_mesh(col.receivers, col.receiver_triangles, col.receiver_objects,
                                                         casts_shadow=col.receiver_casts_shadow)
                         if shadows_on else None)
            plan = both("plan", lambda: plan_scene(col.lights, col.receivers, args.tolerance, order=args.order,
                                                   shadows=shadows_on,
                                                   occluder_triangles=len(occluders.triangles) if shadows_on else 0),
                        lambda p: f"order {p.order}, {p.nodes} nodes, {len(p.kept)} lights kept"
                                  + (f", {p.shadow_rays} shadow rays/vertex" if p.shadow_rays else ""))
            plan.notes.insert(0, refinement.describe())
            if shadows_on:
                bake = both("bake", lambda: PreviewBake.build(plan, col.lights, col.receivers, shadows=occluders,
                                                              shadow_cache=shadow_cache),
                            lambda b: f"shadows: {b.shadow_cache.message}")
                shadow_cache = bake.shadow_cache
                fs["shadows"] = dict(rays=int(plan.shadow_rays), retraced=int(shadow_cache.retraced),
                                     message=shadow_cache.message, estimated_seconds=float(plan.shadow_seconds),
                                     hidden_by_emitters=int(bake.hidden_by_emitters),
                                     band_limit=bake.shadow_band_error,
                                     band_limit_note=describe_band_limit(bake.shadow_band_error))
            else:
                bake = both("bake", lambda: PreviewBake.build(plan, col.lights, col.receivers))
            receiver_key, preview_mesh = col.receiver_key, col
            evaluated, replanned = int(len(plan.kept)), True
            plan_index += 1
            report["plans"].append(dict(first_frame=f, **plan_summary(plan)))
            if shadows_on:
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
                    shadows=shadows_on,
                    shgrad_format=f"{CACHE_FORMAT} v{CACHE_VERSION}")
        cache_path = out / f"cache_f{f:04d}.npz"
        both("write cache", lambda: write_cache(cache_path, bake, radiance, triangles=col.receiver_triangles,
                                                meta=meta))
        # ---- the preview
        camera = camera_from_scene(scene, depsgraph)
        # as the viewport draws it: glossy receivers (metals, Glossy BSDF, every Principled's
        # dielectric layer) with the per-vertex lobe toward this camera, what receivers emit
        # themselves, and the emitters the camera sees
        preview = both("preview render", lambda: np.asarray(render_preview(
            camera, col.receivers.positions, col.receiver_triangles, drawn_radiance(col.receivers, radiance),
            exposure=0.0, samples=args.preview_samples, glossy=glossy_draw_inputs(bake),
            emitters=emitter_mesh(col.lights, col.light_seen), culled=culled_vertices(col.receivers)), np.float32),
            lambda im: f"{im.shape[1]} x {im.shape[0]}")
        files = dict(cache=cache_path.name, preview_exr=f"preview_f{f:04d}.exr", preview_png=f"preview_f{f:04d}.png")
        both("write preview", lambda: (_write_image("write_exr", out / files["preview_exr"], preview),
                                       _write_image("write_png", out / files["preview_png"], preview[..., :3],
                                                    exposure=exposure)))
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
            fs["cycles"] = _compare_with_cycles(args, scene, col, camera, render_preview, preview, out, f, both)
            files.update(fs["cycles"].pop("files"))
        fs["files"] = files
        fs["seconds"] = dict(st.seconds, total=time.perf_counter() - t_frame)
        report["frames"].append(fs)
        report["seconds_total"] = time.perf_counter() - t_start
        _write_reports(out, report)   # after every frame: an interrupted run still says what finished
        _say(args, f"  frame {f}: {evaluated} polygon(s) evaluated, {fs['seconds']['total']:.2f} s"
                   + (f", vs Cycles rel. RMSE {fs['cycles']['rel_rmse']:.3g}" if args.cycles else ""))
    report["complete"] = True
    report["seconds_total"] = time.perf_counter() - t_start
    _write_reports(out, report)
    return report


def _compare_with_cycles(args, scene, col, camera, render_preview, preview, out, f, both) -> dict:
    from .blender.cycles_reference import render_reference
    from .core.errors import ShgradError
    from .core.lights import fan_triangles
    from .render.compare import LUMA, comparison_mask, compare_images, diff_image, false_colour, srgb_to_linear

    try:
        with _Silenced(args.quiet):
            ref = both("cycles render", lambda: render_reference(scene, args.cycles,
                                                                 unshadowed=not getattr(args, "shadows", False)),
                       lambda im: f"{im.shape[1]} x {im.shape[0]}, {args.cycles} spp")
    except (RuntimeError, ShgradError) as exc:
        raise BatchError(EXIT_FAILED, f"the Cycles reference render failed at frame {f}: {exc}") from exc
    if ref.shape != preview.shape:
        raise BatchError(EXIT_FAILED, f"Cycles rendered {ref.shape[1]} x {ref.shape[0]} but the preview is "
                                      f"{preview.shape[1]} x {preview.shape[0]}: the cameras disagree")
    # pixels that see an emitter: draw every light polygon (depth ignored: a light
    # hidden behind a receiver drops a few pixels more than needed, never fewer)
    lights = col.lights
    light_cov = np.asarray(render_preview(camera, lights.vertices, fan_triangles(lights.counts),
                                          np.ones((len(lights.vertices), 3)), exposure=0.0))[..., 3]
    mask = comparison_mask(preview[..., 3], ref[..., 3], light_cov)
    stats = both("compare", lambda: compare_images(preview, ref, mask),
                 lambda s: f"rel. RMSE {s['rel_rmse']:.3g}, PSNR {s['psnr']:.1f} dB, mean ratio "
                           f"{s['mean_ratio']:.4f} over {s['pixels']} px")
    d = diff_image(preview, ref, mask)
    vmax = DIFF_SCALE * stats["mean_reference"] if stats["pixels"] else 1.0
    files = dict(cycles_exr=f"cycles_f{f:04d}.exr", diff_exr=f"diff_f{f:04d}.exr", diff_png=f"diff_f{f:04d}.png")
    _write_image("write_exr", out / files["cycles_exr"], ref)
    _write_image("write_exr", out / files["diff_exr"], d)
    _write_image("write_png", out / files["diff_png"], srgb_to_linear(false_colour(d @ LUMA, vmax, mask)))
    # and over the whole picture, lights included: the preview draws the emitters the camera sees
    whole = compare_images(preview, ref, comparison_mask(preview[..., 3], ref[..., 3]))
    stats.update(samples=int(args.cycles), light_pixels_excluded=int((light_cov > 0).sum()),
                 diff_png_white_at=float(vmax), files=files,
                 whole_picture=dict(rel_rmse=whole["rel_rmse"], mean_ratio=whole["mean_ratio"],
                                    pixels=whole["pixels"]),
                 by_material=_by_material(col, camera, render_preview, preview, ref, mask))
    return stats


def _by_material(col, camera, render_preview, preview, ref, mask) -> dict:
    """The comparison over the pixels of each material kind (core.glossy.material_kinds): each
    kind drawn as its own colour channel through the preview's own mesh, a pixel given to the
    kind that covers most of it. The kinds partition the compared pixels; error_share is each
    kind's part of the whole squared error (the shares add up to 1)."""
    from .core.glossy import MATERIAL_KINDS, material_kinds
    from .render.compare import compare_images
    from .render.faces import culled_vertices

    kinds = material_kinds(col.receivers)
    onehot = np.zeros((len(kinds), 3))
    onehot[np.arange(len(kinds)), kinds] = 1.0
    cover = np.asarray(render_preview(camera, col.receivers.positions, col.receiver_triangles, onehot,
                                      exposure=0.0, samples=1, culled=culled_vertices(col.receivers)), np.float64)
    pixel_kind = np.argmax(cover[..., :3], axis=2)
    sq = np.square(np.asarray(preview, np.float64)[..., :3] - np.asarray(ref, np.float64)[..., :3]).sum(axis=2)
    total = float(sq[mask].sum())
    out = {}
    for k, name in enumerate(MATERIAL_KINDS):
        sel = mask & (pixel_kind == k)
        if sel.any():
            s = compare_images(preview, ref, sel)
            out[name] = dict(pixels=s["pixels"], rel_rmse=s["rel_rmse"], mean_ratio=s["mean_ratio"],
                             error_share=float(sq[sel].sum()) / total if total > 0 else 0.0)
    return out


# --------------------------------------------------------------------------- reports

def _write_reports(out: Path, report: dict) -> None:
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
    return "\n".join(md) + "\n"
