"""The lighting cache file: what a bake leaves for other programs (and for drawing the preview
again): ``write_cache`` writes it, ``load_cache`` reads and checks it. bpy-free.

Lighting cache format ``shgrad-lighting-cache`` version 3
---------------------------------------------------------
A NumPy ``.npz`` archive (no pickled objects: read it with
``numpy.load(path, allow_pickle=False)`` or with ``load_cache``). Units are
Blender's (world space, radiance as Cycles renders it); floats are float64, but
for the glossy arrays, which are float32: what the shader reads.

  format            str   "shgrad-lighting-cache"
  version           int   3 (CACHE_VERSION; load_cache reads 1, 2 and 3 and refuses others)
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

  lights_occludes (P,) bool: the polygons that are emissive mesh faces, which stop other
                          lights' shadow rays as geometry does (LightSet.occludes); version 3,
                          older caches load with none

What the preview draws besides the receivers' radiance (version 3; a cache of an older
version loads with no emitter, no glossy receiver and nothing culled), so that the
preview can be drawn again from the cache alone, from any camera
(``LightingCache.drawing``; the batch command's preview is drawn from these same arrays):
  receiver_culled (M,) bool: vertices whose faces the renderer culls from behind (a
                          material's Backface Culling, a face shaded on both sides)
  emitters_positions (E, 3), emitters_triangles (F, 3) uint32 (every index < E),
  emitters_radiance (E, 3): the light polygons the camera sees (Ray Visibility >
                          Camera), each vertex with the radiance its polygon emits; drawn
                          with back-face culling (a two-sided one comes with its twin)
  glossy_order      int   NG, the bands of the glossy lobes' lighting (0: no glossy receiver)
  glossy_window     str   the band window the lobe table uses ("none", "hanning", "lanczos")
  glossy_receivers (G,)   the receiver row of each glossy record (metals, Glossy BSDF, every
                          Principled's dielectric layer), each row at most once
  glossy_coefficients (G, NG*NG, 3): their incident-radiance SH coefficients (float32,
                          this convention; grid interpolation plus stiff corrections)
  glossy_roughness (G,), glossy_f0 (G, 3), glossy_f90 (G, 3), glossy_f0d (G,): the lobe's
                          roughness and Fresnel terms (core/glossy.py), float32
  glossy_fms (G, 3):      Multiscatter GGX's F_ms (core.glossy.multiscatter_fresnel), float32;
                          zeros for single-scatter GGX
  glossy_visibility (G, NG*NG): shadowed minus unshadowed diffuse transfer (the
                          specular occlusion's input), float32; zeros when unshadowed

A valid cache holds exactly these arrays (``CACHE_ARRAYS`` is this list as
``load_cache`` checks it), each of the dtype kind given (float, integer, bool or
str; a reader accepts any width or byte order) and shape, a letter standing for
the same size in every array; every float is finite.

SH convention (meta_json "sh_convention"): real orthonormal spherical harmonics
without the Condon-Shortley phase, coefficient index i = l*l + l + m, over the
whole sphere of incident directions (no horizon clipping).
"""
from __future__ import annotations

import datetime
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .plan import plan_summary

CACHE_FORMAT = "shgrad-lighting-cache"
CACHE_VERSION = 3
# versions this reader loads, with the arrays a version lacks (loaded as zeros of their shape)
VERSION_3_ARRAYS = ("lights_occludes", "receiver_culled", "emitters_positions", "emitters_triangles",
                    "emitters_radiance", "glossy_order", "glossy_window", "glossy_receivers",
                    "glossy_coefficients", "glossy_roughness", "glossy_f0", "glossy_f90", "glossy_f0d",
                    "glossy_fms", "glossy_visibility")
CACHE_VERSIONS_READ = {1: ("receiver_emission", "spheres_centres", "spheres_radii", "spheres_radiance",
                           "spheres_soft", "spheres_cones", "environment") + VERSION_3_ARRAYS,
                       2: VERSION_3_ARRAYS, 3: ()}
SH_CONVENTION = ("real orthonormal SH, no Condon-Shortley phase, index i = l*l + l + m, "
                 "incident radiance over the whole sphere (no horizon clipping)")
BLOCK_NAMES = ("value", "d/dx", "d/dy", "d/dz")

# The cache format above as load_cache checks it: name -> (dtype kinds, shape, rule). A letter in a
# shape takes its size from the first array that has it and every later one must agree ("N*N" is
# sh_order squared, "NG*NG" glossy_order squared, nx, ny, nz are grid_shape's values); a rule (text, test) must hold for every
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
    "lights_occludes": ("b", ("P",), None),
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
    "receiver_culled": ("b", ("M",), None),
    "emitters_positions": ("f", ("E", 3), None),
    "emitters_triangles": ("iu", ("F", 3), (">= 0 and < E={E}", lambda a, d: (a >= 0) & (a < d["E"]))),
    "emitters_radiance": ("f", ("E", 3), None),
    "glossy_order": ("iu", (), ("in 0..8", lambda a, d: (a >= 0) & (a <= 8))),   # 8: core.glossy.MAX_GLOSSY_ORDER
    "glossy_window": ("U", (), ("one of none, hanning, lanczos",
                                lambda a, d: np.array(str(a) in ("none", "hanning", "lanczos")))),
    "glossy_receivers": ("iu", ("G",), (">= 0 and < M={M}", lambda a, d: (a >= 0) & (a < d["M"]))),
    "glossy_coefficients": ("f", ("G", "NG*NG", 3), None),
    "glossy_roughness": ("f", ("G",), None),
    "glossy_f0": ("f", ("G", 3), None),
    "glossy_f90": ("f", ("G", 3), None),
    "glossy_f0d": ("f", ("G",), None),
    "glossy_fms": ("f", ("G", 3), None),
    "glossy_visibility": ("f", ("G", "NG*NG"), None),
}


# ----------------------------------------------------------------- atomic writes

def tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


def atomic_write(path: Path, write) -> None:
    """write(tmp_path) then rename onto path; the temporary goes away on any failure."""
    tmp = tmp_name(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise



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
    receiver_culled: np.ndarray      # (M,) bool; the arrays below: empty before version 3
    emitters_positions: np.ndarray
    emitters_triangles: np.ndarray
    emitters_radiance: np.ndarray
    glossy: dict                     # the glossy_* arrays by their names less "glossy_"

    def glossy_draw(self):
        """The glossy shader's inputs (core.glossy.GlossyDraw), None without glossy receivers."""
        from .glossy import draw_from_arrays

        g = self.glossy
        if int(g["order"]) == 0 or len(g["receivers"]) == 0:
            return None
        return draw_from_arrays(self.receiver_normals, g["receivers"], g["coefficients"], g["roughness"], g["f0"],
                                g["f90"], g["f0d"], g["fms"], g["visibility"], str(g["window"]))

    def drawing(self) -> dict:
        """What the preview renderers draw, as keyword arguments of render.headless.render_preview
        (after the camera): the receivers with their radiance and emission, the glossy lobes,
        the emitters the camera saw and the culled faces, exactly as the bake drew them."""
        return dict(positions=self.receiver_positions, triangles=self.receiver_triangles,
                    radiance=self.receiver_radiance + self.receiver_emission, glossy=self.glossy_draw(),
                    emitters=(self.emitters_positions, self.emitters_triangles, self.emitters_radiance),
                    culled=self.receiver_culled)

    @property
    def frame(self):
        return self.meta.get("frame")

    def grid(self):
        """The cached grid as a core SHGrid (interpolate it at any point inside the box)."""
        from .grid import SHGrid
        from .grid_layout import BLOCKS, block_stride

        K, nb, nc, _ = self.node_blocks.shape
        blocks = np.zeros((K, BLOCKS, block_stride(self.order)))
        # the grid's native layout: per block [rgb][coefficient], channel-major, zero-padded
        blocks[:, :nb, :3 * nc] = self.node_blocks.transpose(0, 1, 3, 2).reshape(K, nb, 3 * nc)
        return SHGrid(self.lo.copy(), self.spacing.copy(), tuple(self.shape), self.order, self.node_slot.copy(),
                      self.node_index.copy(), blocks, self.lights, cross_terms_stale=True)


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


def write_cache(path, bake, radiance, *, triangles=None, meta: dict | None = None, glossy=None, emitters=None,
                culled=None) -> None:
    """Writes a PreviewBake's lighting cache (format above) atomically; OSError when it cannot.
    What the preview draws besides radiance: glossy, the GlossyDraw it was drawn with (None: no
    glossy receiver); emitters, the (positions, triangles, radiance) of the emitters the camera
    sees (render.faces.emitter_mesh; None: none); culled, per receiver vertex (None: none)."""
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
    M = len(rec)
    tris = np.zeros((0, 3), np.uint32) if triangles is None else np.ascontiguousarray(triangles, np.uint32)
    e_pos, e_tri, e_rad = (np.zeros((0, 3)), np.zeros((0, 3), np.uint32), np.zeros((0, 3))) if emitters is None \
        else emitters
    arrays = dict(
        format=np.array(CACHE_FORMAT), version=np.array(CACHE_VERSION, np.int64), meta_json=np.array(json.dumps(info)),
        sh_order=np.array(grid.order, np.int64), grid_lo=np.asarray(grid.lo, np.float64),
        grid_spacing=np.asarray(grid.spacing, np.float64), grid_shape=np.asarray(grid.shape, np.int64),
        node_slot=np.asarray(grid.node_slot, np.int32), node_index=np.asarray(grid.node_index, np.int64),
        node_blocks=np.ascontiguousarray(blocks.reshape(K, len(BLOCK_NAMES), nc, 3)),
        lights_vertices=lights.vertices, lights_counts=np.asarray(lights.counts, np.int64),
        lights_radiance=lights.radiance, lights_two_sided=np.asarray(lights.two_sided, bool),
        lights_occludes=np.asarray(lights.occludes, bool),
        spheres_centres=lights.spheres.centres, spheres_radii=lights.spheres.radii,
        spheres_radiance=lights.spheres.radiance, spheres_soft=np.asarray(lights.spheres.soft, bool),
        spheres_cones=_cones_to_cache(lights.spheres.cone_rows()),
        environment=np.zeros((0, 3)) if lights.environment is None else lights.environment,
        receiver_positions=rec.positions, receiver_normals=rec.normals, receiver_albedo=rec.albedo,
        receiver_triangles=tris, receiver_radiance=np.asarray(radiance, np.float64),
        receiver_emission=np.zeros_like(rec.positions) if rec.emission is None else rec.emission,
        receiver_culled=np.zeros(M, bool) if culled is None else np.asarray(culled, bool).reshape(M),
        emitters_positions=np.asarray(e_pos, np.float64), emitters_triangles=np.asarray(e_tri, np.uint32),
        emitters_radiance=np.asarray(e_rad, np.float64),
        **{f"glossy_{k}": v for k, v in _glossy_arrays(glossy).items()})

    def save(tmp):
        with open(tmp, "wb") as f:   # a file object: np.savez would otherwise append ".npz" to the name
            np.savez(f, **arrays)

    atomic_write(Path(path), save)


def _glossy_arrays(draw) -> dict:
    """The glossy_* arrays (less their prefix) of a GlossyDraw, None: none."""
    from .glossy import DEFAULT_WINDOW, unpack_draw

    if draw is None:
        return dict(order=np.array(0, np.int64), window=np.array(DEFAULT_WINDOW), receivers=np.zeros(0, np.int64),
                    coefficients=np.zeros((0, 0, 3), np.float32), roughness=np.zeros(0, np.float32),
                    f0=np.zeros((0, 3), np.float32), f90=np.zeros((0, 3), np.float32), f0d=np.zeros(0, np.float32),
                    fms=np.zeros((0, 3), np.float32), visibility=np.zeros((0, 0), np.float32))
    return unpack_draw(draw)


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
    anything that is not a valid shgrad cache of a version it reads (CACHE_ARRAYS,
    CACHE_VERSIONS_READ; never unpickles)."""
    from .lights import LightSet, Spheres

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
            elif name == "glossy_order":
                dims["NG*NG"] = int(a) ** 2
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
    if "glossy_receivers" in d and len(np.unique(d["glossy_receivers"])) != len(d["glossy_receivers"]):
        raise bad("array 'glossy_receivers': expected each receiver row at most once, found a row repeated")
    try:
        meta = json.loads(str(d["meta_json"]))
    except (ValueError, RecursionError) as exc:
        raise bad(f"array 'meta_json': expected JSON text, found invalid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise bad(f"array 'meta_json': expected a JSON object, found a JSON {type(meta).__name__}")
    try:
        lights = LightSet.from_polygons(d["lights_vertices"], d["lights_counts"], d["lights_radiance"],
                                        d["lights_two_sided"], occludes=d.get("lights_occludes", False)) \
            if len(d["lights_counts"]) else LightSet.empty()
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
        receiver_emission=d.get("receiver_emission", np.zeros_like(d["receiver_positions"])),
        receiver_culled=d.get("receiver_culled", np.zeros(dims["M"], bool)),
        emitters_positions=d.get("emitters_positions", np.zeros((0, 3))),
        emitters_triangles=d.get("emitters_triangles", np.zeros((0, 3), np.uint32)),
        emitters_radiance=d.get("emitters_radiance", np.zeros((0, 3))),
        glossy={k[len("glossy_"):]: d[k] for k in VERSION_3_ARRAYS if k.startswith("glossy_") and k in d}
        or _glossy_arrays(None))


