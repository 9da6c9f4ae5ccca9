"""plan_scene: the least work a scene needs, decided before any is done.

A BakePlan is a plain, printable object: the SH order and why, the grid box
and spacing, occupied cells and nodes, the lights dropped and why, the
(cell, light) pairs too stiff for interpolation and how they are handled,
predicted light-node pairs and memory. A plan over its memory budget is
refused before any evaluation starts.

The error models behind the choices (measured, see the error report):
  - SH truncation of diffuse shading is estimated on sample receivers
    against Lambert's exact polygon irradiance (horizon-clipped), so the
    order rises only when this scene's lights need it;
  - Hermite-FD interpolation of one light at distance d with spacing h errs
    by about 0.4 (h/d)^4 of that light's contribution (MATH.md 4.5 tables),
    which sets the spacing from the lights' distances;
  - a cell closer to a light than the spacing allows, or cut by a light's
    plane where the light's share of the field is above the tolerance, is
    "stiff": that light is taken out of the cell's interpolation and added
    exactly at the cell's receivers (MATH.md 3.6, 4.5b);
  - shadowed transfer (shadows=True): the ray count from the tolerance
    (core/shadow.rays_for_tolerance: RMS error of a receiver's visible
    fraction <= tolerance), its memory and its estimated trace time from a
    measured rate (SHADOW_RAYS_PER_SECOND).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import glossy as _glossy
from ._arrays import real_array, xyz_array
from .errors import InvalidInputError, InvalidTypeError, ShgradError
from .grid import cell_of_points, flat_cell_index
from .lights import LightSet, light_geometry, polygon_geometry
from .metrics import relative_errors
from .sh import MAX_ORDER, sh_eval
from .shadow import rays_for_tolerance
from .transfer import diffuse_transfer_vectors

HERMITE_ERROR_CONSTANT = 0.4   # err ~ C (h/d)^4, fitted to MATH.md 4.5 (far-light table, variant B)
DIFFUSE_ORDERS = (3, 5, 7, 9, 11, 13, 15)  # odd N: even bands l >= 3 add nothing to diffuse shading
BYTES_PER_NODE_VALUE = 8
STIFF_PAIR_COST = 25.0   # a stiff vertex-light pair costs ~25 light-node pairs (measured, see plan_scene)
STIFF_SLACKS = (1.0, 8.0, 64.0)  # multiples of the modelled stiff threshold that a plan may try
# Shadowed transfer, measured on the 2-core machine (bench/report_prt.py, bench/bench_occlusion.py,
# N = 5, 256 rays): the 200 k-vertex demo scene (398 k triangles) traces 14.6-18.7 M rays/s on a
# quiet machine (N = 13 .. 3), closed meshes 12.5-12.7 M rays/s, and a foliage-like cloud of small
# random triangles over a floor only ~2.8 M rays/s (~22 node visits per ray). The estimate uses
# 10 M/s: the demo's rate with room for a loaded machine. The BVH builds at
# ~BVH_TRIANGLES_PER_SECOND and holds ~BVH_BYTES_PER_TRIANGLE.
SHADOW_RAYS_PER_SECOND = 10e6
BVH_TRIANGLES_PER_SECOND = 1.2e6
BVH_BYTES_PER_TRIANGLE = 96


class PlanRefused(ShgradError):
    """The plan needs more memory (or work) than it was allowed; nothing was started."""


@dataclass
class Receivers:
    """Receiver vertices as plain arrays: world positions, unit normals, diffuse albedo.

    Optional glossy material fields (None: every receiver is diffuse; see core/glossy.py
    for how they become the preview's specular lobe): bsdf (M,) int8 0 diffuse, 1
    Principled, 2 Glossy BSDF; roughness (M,) Blender roughness; metallic (M,);
    specular_level (M,) Principled "Specular IOR Level"; ior (M,); specular_colour
    (M, 3) Glossy BSDF colour / Principled base colour; multiscatter (M,) bool: the node's
    distribution is Multiscatter GGX (Cycles' default), whose lobe keeps the energy single-
    scatter GGX loses (None: none is). For Principled, `albedo` is the base colour (the diffuse
    part (1 - metallic) x albedo is derived in core/glossy.py)."""
    # the per-vertex material fields (what a vertex made between two others interpolates),
    # and the one that is a kind, not a quantity
    CONTINUOUS_FIELDS = ("albedo", "roughness", "metallic", "specular_level", "ior", "specular_colour",
                         "specular_tint", "emission", "emission_back")
    DISCRETE_FIELDS = ("bsdf", "multiscatter", "culled", "doubled")

    positions: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    bsdf: np.ndarray | None = None
    roughness: np.ndarray | None = None
    metallic: np.ndarray | None = None
    specular_level: np.ndarray | None = None
    ior: np.ndarray | None = None
    specular_colour: np.ndarray | None = None
    specular_tint: np.ndarray | None = None   # (M, 3) Principled "Specular Tint" (None: white)
    multiscatter: np.ndarray | None = None    # (M,) bool: Multiscatter GGX (None: single-scatter)
    # (M,) the surface area each receiver stands for (core/refine.py sets it: a third of its
    # triangles'); the plan then samples receivers by area, as an image sees them, not by count
    # (a refined mesh crowds its points near lights). None: every receiver counts the same.
    area: np.ndarray | None = None
    # (M, 3) radiance the surface emits itself (a Principled material with emission): drawn on
    # top of the shaded radiance (render/faces.py drawn_radiance); None: it emits nothing
    emission: np.ndarray | None = None
    # (M, 3) what the back side emits where it differs from the front (a Backfacing mix): the
    # side core/sides.py shades from behind (flipped or copied) shows it; None: as the front
    emission_back: np.ndarray | None = None
    # (M,) bool: the vertex's material has Backface Culling on (a viewport setting: EEVEE and
    # Workbench hide its faces from behind; Cycles ignores it). Such faces keep their front
    # side only (core/sides.py) and the renderers cull them (render/faces.py). None: none.
    culled: np.ndarray | None = None
    # (M,) bool: the vertex belongs to a face shaded on both sides (core/sides.py: the front and
    # its back copy); the renderers draw such faces culled, so the camera's side shows. None: none.
    doubled: np.ndarray | None = None

    def sample(self, rng, size: int) -> np.ndarray:
        """`size` distinct receiver indices (at most all), drawn by area when known."""
        size = min(int(size), len(self))
        p = None
        if self.area is not None and np.all(np.isfinite(self.area)) and self.area.sum() > 0:
            p = np.maximum(self.area, 0) / self.area.sum()
            size = min(size, int(np.count_nonzero(p)))
        return rng.choice(len(self), size=size, replace=False, p=p)

    @classmethod
    def from_arrays(cls, positions, normals, albedo=0.8, *, bsdf=None, roughness=0.5, metallic=0.0,
                    specular_level=0.5, ior=1.5, specular_colour=None, specular_tint=None,
                    emission=None, emission_back=None, culled=None, multiscatter=None) -> "Receivers":
        pos = xyz_array(positions, "positions")
        nrm = xyz_array(normals, "normals")
        if nrm.shape != pos.shape:
            raise InvalidInputError(f"normals must have shape {pos.shape}, got {nrm.shape}")
        length = np.linalg.norm(nrm, axis=1)
        if np.any(length == 0):
            raise InvalidInputError(f"normals[{int(np.flatnonzero(length == 0)[0])}] is zero")
        alb = np.ascontiguousarray(np.broadcast_to(real_array(albedo, "albedo"), pos.shape))
        rec = cls(pos, nrm / length[:, None], alb)
        if bsdf is not None:
            M = len(pos)
            rec.bsdf = np.ascontiguousarray(np.broadcast_to(np.asarray(bsdf, dtype=np.int8), (M,)))
            if np.any((rec.bsdf < 0) | (rec.bsdf > 2)):
                raise InvalidInputError("bsdf must be 0 (diffuse), 1 (Principled) or 2 (Glossy BSDF)")
            for name, value in (("roughness", roughness), ("metallic", metallic),
                                ("specular_level", specular_level), ("ior", ior)):
                arr = np.ascontiguousarray(np.broadcast_to(real_array(value, name), (M,)))
                setattr(rec, name, arr)
            rec.specular_colour = np.ascontiguousarray(np.broadcast_to(
                real_array(alb if specular_colour is None else specular_colour, "specular_colour"), pos.shape))
            if specular_tint is not None:
                rec.specular_tint = np.ascontiguousarray(np.broadcast_to(real_array(specular_tint, "specular_tint"),
                                                                         pos.shape))
            if multiscatter is not None:
                flags = np.asarray(multiscatter)
                if flags.dtype != bool:
                    raise InvalidTypeError(f"multiscatter must be booleans, got {flags.dtype}")
                rec.multiscatter = np.ascontiguousarray(np.broadcast_to(flags, (M,)))
        if emission is not None:
            rec.emission = np.ascontiguousarray(np.broadcast_to(real_array(emission, "emission"), pos.shape))
        if emission_back is not None:
            rec.emission_back = np.ascontiguousarray(np.broadcast_to(real_array(emission_back, "emission_back"),
                                                                     pos.shape))
        if culled is not None:
            flags = np.asarray(culled)
            if flags.dtype != bool:
                raise InvalidTypeError(f"culled must be booleans, got {flags.dtype}")
            rec.culled = np.ascontiguousarray(np.broadcast_to(flags, (len(pos),)))
        return rec

    def __len__(self) -> int:
        return int(self.positions.shape[0])


@dataclass
class BakePlan:
    order: int
    order_reason: str
    tolerance: float
    lo: np.ndarray
    hi: np.ndarray
    shape: tuple
    spacing: np.ndarray
    occupied_cells: int
    nodes: int
    kept: np.ndarray                     # indices of the lights the bake evaluates
    dropped: dict                        # reason -> indices
    stiff_pairs: np.ndarray              # (S, 2) [flat cell index, light index]
    occupied: np.ndarray                 # (C,) flat indices of the occupied cells
    cell_field: np.ndarray               # (C,) the field estimate stiffness is judged against (fixed per plan)
    stiff_tolerance: float               # the threshold the stiff pairs were chosen with (tolerance x trial slack)
    stiff_receivers: int                 # receivers in stiff cells
    stiff_vertex_light_pairs: int        # exact per-vertex evaluations they cost
    light_node_pairs: int
    memory_bytes: int
    truncation_error: float              # estimated RMS relative error of diffuse shading at `order`
    notes: list = field(default_factory=list)
    glossy_receivers: int = 0            # receivers with a specular lobe (core/glossy.py)
    glossy_order: int = 0                # bands the glossy shading uses (<= order, <= MAX_GLOSSY_ORDER)
    glossy_energy_beyond: float = 0.0    # the sharpest lobe's energy fraction beyond glossy_order
    shadow_rays: int = 0                 # occlusion rays per receiver (0: unshadowed transfer)
    shadow_seconds: float = 0.0          # estimated trace time (BVH + rays) at SHADOW_RAYS_PER_SECOND
    diffuse_order: int = 0               # bands diffuse shading uses when below `order` (glossy raised it); 0: order
    spheres: int = 0                     # sphere lights (point lights) the bake evaluates, besides `kept`

    @property
    def diffuse_bands(self) -> int:
        """Bands the diffuse (and shadowed diffuse) transfer is shaded with."""
        return self.diffuse_order if 0 < self.diffuse_order < self.order else self.order

    def __str__(self) -> str:
        lines = [
            f"BakePlan (tolerance {self.tolerance:g})",
            f"  SH order N = {self.order} ({self.order ** 2} coefficients): {self.order_reason}",
            f"  grid box {np.round(self.lo, 4).tolist()} .. {np.round(self.hi, 4).tolist()}, "
            f"{self.shape[0]} x {self.shape[1]} x {self.shape[2]} nodes, spacing {np.round(self.spacing, 4).tolist()}",
            f"  occupied cells {self.occupied_cells}, stored nodes {self.nodes}",
            f"  lights: {len(self.kept)}" + (f" polygons and {self.spheres} spheres" if self.spheres else "")
            + " evaluated, "
            + (", ".join(f"{len(v)} dropped ({k})" for k, v in self.dropped.items() if len(v)) or "none dropped"),
            f"  stiff (cell, light) pairs {len(self.stiff_pairs)} in "
            f"{len(np.unique(self.stiff_pairs[:, 0])) if len(self.stiff_pairs) else 0} cells: "
            f"taken out of interpolation, added exactly at {self.stiff_receivers} receivers "
            f"({self.stiff_vertex_light_pairs} vertex-light evaluations)",
            f"  predicted work {self.light_node_pairs} light-node pairs; memory {self.memory_bytes / 2**20:.1f} MiB",
            f"  estimated SH truncation error (diffuse, RMS) {self.truncation_error:.2e}",
        ]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def _trial_error(active, receivers, sample, lo, hi, cand, cell_field, pairs, light_ids, order, tolerance,
                 stiff_tolerance):
    """RMS and max relative radiance error of a candidate grid (with its stiff
    cells) on sample receivers, against exact evaluation at the same order. light_ids: the
    shared index (in the plan's lights) of each light of `active`, in its order."""
    from .bake import PreviewBake  # the bake itself, on a few receivers

    sub = Receivers(receivers.positions[sample], receivers.normals[sample], receivers.albedo[sample])
    flat = np.unique(flat_cell_index(cell_of_points(sub.positions, lo, cand["spacing"], cand["shape"]), cand["shape"]))
    pos = np.searchsorted(cand["occ_flat"], flat)
    remap = {int(k): i for i, k in enumerate(light_ids)}
    mine = pairs[np.isin(pairs[:, 0], flat)]
    trial = BakePlan(order, "trial", tolerance, lo, hi, cand["shape"], cand["spacing"], len(flat), 0,
                     np.arange(len(active)), {}, np.stack([mine[:, 0], [remap[int(j)] for j in mine[:, 1]]], 1)
                     .astype(np.int64).reshape(-1, 2), flat, cell_field[pos], stiff_tolerance, 0, 0, 0, 0, 0.0)
    bake = PreviewBake.build(trial, active, sub)
    exact = np.einsum("ki,kic->kc", diffuse_transfer_vectors(sub.normals, order),
                      sh_eval(sub.positions, active, order, gradients=False)) * sub.albedo
    return relative_errors(bake.radiance(), exact)


def _grid_for_spacing(receivers, lo, hi, h, max_nodes_per_axis) -> dict:
    """Grid shape, occupied cells and stored-node count for a target spacing h."""
    shape = tuple(int(s) for s in np.clip(np.ceil((hi - lo) / h).astype(int) + 1, 2, max_nodes_per_axis))
    spacing = (hi - lo) / (np.array(shape) - 1)
    last = np.array(shape) - 2
    flat = flat_cell_index(cell_of_points(receivers.positions, lo, spacing, shape), shape)
    occ_flat, per_cell = np.unique(flat, return_counts=True)
    occ = np.stack(np.unravel_index(occ_flat, tuple(last + 1)), 1)
    corner = np.zeros(shape, bool)
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                corner[occ[:, 0] + a, occ[:, 1] + b, occ[:, 2] + c] = True
    return dict(shape=shape, spacing=spacing, occ=occ, occ_flat=occ_flat, per_cell=per_cell,
                n_nodes=int(corner.sum()))


def _lambert_irradiance(x, n, V):
    """Exact irradiance at x (normal n) from a unit-radiance polygon V, clipped to x's horizon."""
    # Sutherland-Hodgman against the plane n.(p - x) >= 0
    d = (V - x) @ n
    out = []
    for i in range(len(V)):
        j = (i + 1) % len(V)
        if d[i] >= 0:
            out.append(V[i])
        if (d[i] >= 0) != (d[j] >= 0):
            t = d[i] / (d[i] - d[j])
            out.append(V[i] + t * (V[j] - V[i]))
    if len(out) < 3:
        return 0.0
    w = np.array(out) - x
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    total = 0.0
    for i in range(len(w)):
        a, b = w[i], w[(i + 1) % len(w)]
        c = np.cross(a, b)
        s = np.linalg.norm(c)
        if s > 0:
            total += np.arctan2(s, a @ b) * (n @ c) / s
    return abs(0.5 * total)


def _exact_irradiance(lights: LightSet, normal: np.ndarray, x: np.ndarray, n: np.ndarray) -> np.ndarray:
    """RGB irradiance / pi at x (normal n) from every lit polygon, by Lambert's
    formula: vectorised over polygons wholly above x's horizon, clipped one by
    one for the few that straddle it."""
    starts = lights.starts
    total = np.zeros(3)
    for E in np.unique(lights.counts).tolist():
        ids = np.flatnonzero(lights.counts == E)
        V = np.stack([lights.vertices[starts[i]:starts[i] + E] for i in ids])          # (G, E, 3)
        # a point in a light's plane (an emitter's own vertex, the ceiling around a flush panel)
        # sees it edge-on: no light, and Lambert's edge directions would be 0/0 there
        height = ((x - V[:, 0]) * normal[ids]).sum(1)
        in_plane = np.abs(height) <= 1e-9 * np.abs(V - x).max(axis=(1, 2))
        facing = ((height > 0) | lights.two_sided[ids]) & ~in_plane
        d = (V - x) @ n                                                                # (G, E)
        above = facing & np.all(d >= 0, axis=1)
        straddle = facing & ~above & np.any(d > 0, axis=1)
        if above.any():
            w = V[above] - x
            w /= np.linalg.norm(w, axis=2, keepdims=True)
            c = np.cross(w, np.roll(w, -1, axis=1))
            sn = np.linalg.norm(c, axis=2)
            gamma = np.arctan2(sn, (w * np.roll(w, -1, axis=1)).sum(2))
            term = np.where(sn > 0, gamma * (c @ n) / np.where(sn > 0, sn, 1.0), 0.0)
            irr = np.abs(0.5 * term.sum(1))
            total += irr @ lights.radiance[ids[above]]
        for g in np.flatnonzero(straddle):
            total += lights.radiance[ids[g]] * _lambert_irradiance(x, n, V[g])
    return total / np.pi


def _sphere_irradiance(spheres, x: np.ndarray, n: np.ndarray, nodes: int = 24) -> np.ndarray:
    """(K, 3) irradiance / pi at points x (normals n) from sphere lights, horizon clipped: a
    product Gauss-Legendre rule over each light's cap (uniform radiance on a true sphere's
    cap, L / cos on a soft one's tan-cap; a receiver inside a true sphere: L). Accurate to
    ~1e-3 relative where the horizon cuts a cap (the clamped cosine's kink), far better
    elsewhere: enough for a truncation estimate."""
    out = np.zeros((len(x), 3))
    if len(spheres) == 0 or len(x) == 0:
        return out
    t, wt = np.polynomial.legendre.leggauss(nodes)
    phi = (np.arange(2 * nodes) + 0.5) * (np.pi / nodes)
    for j in range(len(spheres)):
        c, r, L, soft = spheres.centres[j], spheres.radii[j], spheres.radiance[j], bool(spheres.soft[j])
        d_vec = c - x
        d = np.linalg.norm(d_vec, axis=1)
        inside = (d <= r) & (not soft)
        s = r / np.maximum(d, 1e-300)
        mu = 1 / np.sqrt(1 + s * s) if soft else np.sqrt(np.clip((1 - s) * (1 + s), 0, 1))
        w = d_vec / np.maximum(d, 1e-300)[:, None]
        # an orthonormal frame about w
        helper = np.where(np.abs(w[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
        u = np.cross(w, helper)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        v = np.cross(w, u)
        cos_t = 0.5 * (1 - mu)[:, None] * t[None] + 0.5 * (1 + mu)[:, None]            # (K, nodes) in [mu, 1]
        weight = 0.5 * (1 - mu)[:, None] * wt[None] * (np.pi / nodes)                   # dcos x dphi
        if soft:
            weight = weight / cos_t
        sin_t = np.sqrt(np.clip(1 - cos_t ** 2, 0, 1))
        nw, nu, nv = (np.einsum("kc,kc->k", n, a) for a in (w, u, v))
        cosine = (nw[:, None, None] * cos_t[:, :, None]
                  + sin_t[:, :, None] * (nu[:, None, None] * np.cos(phi)[None, None] + nv[:, None, None]
                                         * np.sin(phi)[None, None]))
        e = (np.maximum(cosine, 0).sum(axis=2) * weight).sum(axis=1)
        e = np.where(inside, np.pi, np.where(d > 0, e, 0.0))
        out += e[:, None] * L[None]
    return out / np.pi


def _truncation_errors(lights: LightSet, receivers: Receivers, samples: int, rng, *, why_above: int = 9):
    """({order: RMS relative error of SH-truncated diffuse shading}, on sample receivers, and a
    function saying light by light what is left at `why_above` bands: _truncation_by_light)."""
    idx = receivers.sample(rng, samples)
    x, n = receivers.positions[idx], receivers.normals[idx]
    normal = polygon_geometry(lights)[3]
    exact = np.array([_exact_irradiance(lights, normal, x[k], n[k]) for k in range(len(idx))]).reshape(-1, 3)
    exact = exact + _sphere_irradiance(lights.spheres, x, n)
    if lights.environment is not None:   # an environment's own bands are its exact radiance
        E = int(round(np.sqrt(len(lights.environment))))
        exact = exact + np.einsum("ki,ic->kc", diffuse_transfer_vectors(n, E), lights.environment)
    coeffs = sh_eval(x, lights, DIFFUSE_ORDERS[-1], gradients=False)
    errs = {}
    for N in DIFFUSE_ORDERS:
        approx = np.einsum("ki,kic->kc", diffuse_transfer_vectors(n, N), coeffs[:, :N * N])
        errs[N] = relative_errors(approx, exact)[0]
    return errs, (lambda: _truncation_by_light(lights, normal, x, n, exact, why_above))


def _truncation_by_light(lights: LightSet, normal, x, n, exact, N: int, most: int = 64):
    """[(light, share of the truncation error at N bands, fraction of the samples whose horizon
    it straddles)], largest share first: which lights need the bands beyond N, and the usual
    reason (a light a receiver sees across its horizon: the clamped cosine's kink). Only for
    scenes of at most `most` lights (the exact term is a Python loop per light and sample)."""
    if len(lights) > most or len(x) == 0:
        return []
    t = diffuse_transfer_vectors(n, N)
    norm = float(np.sqrt(np.sum(exact ** 2))) or 1.0
    out = []
    for j in range(len(lights)):
        one = lights.subset([j])
        e = np.array([_exact_irradiance(one, normal[j:j + 1], x[k], n[k]) for k in range(len(x))])
        a = np.einsum("ki,kic->kc", t, sh_eval(x, one, N, gradients=False))
        height = np.einsum("kvc,kc->kv", one.vertices[None, :, :] - x[:, None, :], n)
        straddle = float(np.mean((height.max(1) > 0) & (height.min(1) < 0)))
        out.append((j, float(np.sqrt(np.sum((a - e) ** 2))) / norm, straddle))
    return sorted(out, key=lambda r: -r[1])


def plan_scene(lights: LightSet, receivers: Receivers, tolerance: float = 0.01, *, order: int | None = None,
               hidden=None, max_memory: int = 2 * 2**30, truncation_samples: int = 64,
               max_nodes_per_axis: int = 64, verify_samples: int = 256, seed: int = 0,
               shadows: bool = False, occluder_triangles: int | None = None) -> BakePlan:
    """Turns lights, receivers and a tolerance (relative RMS radiance error) into a BakePlan.

    order: force the number of SH bands (else chosen from the estimated truncation error);
    hidden: (P,) bools, lights hidden by the user (dropped and counted);
    verify_samples: receivers on which each candidate grid is tried (0: trust the error model);
    shadows: plan shadowed diffuse transfer (ray count, memory, estimated trace time; a note
    says them), occluder_triangles: how many triangles occlude (for the estimate; 0 means
    nothing occludes and the plan stays unshadowed; None: about two per receiver).
    Raises PlanRefused when the bake would exceed max_memory bytes.
    """
    if not 0 < tolerance < 1:
        raise InvalidInputError(f"tolerance must be in (0, 1), got {tolerance}")
    if len(receivers) == 0:
        raise InvalidInputError("the scene has no receivers: nothing to light")
    P = len(lights)
    notes = []
    # ---- lights that cannot matter
    dropped = {"hidden": [], "zero radiance": [], "facing away from every receiver": []}
    hid = np.zeros(P, bool) if hidden is None else np.asarray(hidden, bool).reshape(P)
    starts, centroid, radius, normal, area = polygon_geometry(lights) if P else (None,) * 5
    keep = []
    lo_r, hi_r = receivers.positions.min(0), receivers.positions.max(0)
    box_corners = np.array([[a, b, c] for a in (lo_r[0], hi_r[0]) for b in (lo_r[1], hi_r[1])
                            for c in (lo_r[2], hi_r[2])])
    for i in range(P):
        if hid[i]:
            dropped["hidden"].append(i)
        elif not np.any(lights.radiance[i]):
            dropped["zero radiance"].append(i)
        elif not lights.two_sided[i] and np.all((box_corners - lights.vertices[starts[i]]) @ normal[i] <= 0):
            dropped["facing away from every receiver"].append(i)
        else:
            keep.append(i)
    kept = np.array(keep, dtype=np.int64)
    active = lights.kept(kept)     # every sphere is kept: none is dropped here
    # ---- order
    rng = np.random.default_rng(seed)
    if order is not None:
        if not 1 <= int(order) <= MAX_ORDER:
            raise InvalidInputError(f"order must be 1..{MAX_ORDER}, got {order}")
        N = int(order)
        errs = _truncation_errors(active, receivers, truncation_samples, rng)[0] if active.light_count else {}
        trunc = errs.get(N, errs[min(errs, key=lambda k: abs(k - N))] if errs else 0.0)
        reason = "fixed by the caller"
    elif active.light_count == 0:
        N, trunc, reason = 1, 0.0, "no light reaches the receivers"
    else:
        errs, why = _truncation_errors(active, receivers, truncation_samples, rng)
        # half the tolerance for truncation, half for interpolation
        ok = [n for n in DIFFUSE_ORDERS if errs[n] <= 0.5 * tolerance]
        N = ok[0] if ok else DIFFUSE_ORDERS[-1]
        trunc = errs[N]
        reason = (f"diffuse receivers; smallest odd order whose estimated truncation error "
                  f"({errs[N]:.1e}) is within half the tolerance" if ok else
                  f"diffuse receivers; even N = {N} leaves {errs[N]:.1e} > tolerance/2 (the lights are too sharp "
                  f"for SH: see stiff handling)")
        if N > 9:
            worst = [w for w in why() if w[1] > 0.1 * errs[9]][:3]
            if worst:
                notes.append(f"order {N} > 9: at 9 bands the truncation error is {errs[9]:.1e}, mostly from "
                             + ", ".join(f"light {int(kept[j])} ({e:.1e}; across the horizon of "
                                         f"{100 * s:.0f} % of the sampled receivers)" for j, e, s in worst)
                             + ": a light seen across a receiver's horizon puts a kink in the clamped cosine "
                               "that low bands blur")
    diffuse_N = 0   # (0: the grid's order; set when glossy raises the grid's)
    # ---- glossy lobes: the sharpest material sets the bands it needs (lobe energy beyond N
    # within the tolerance), capped by the shader's limit and by the memory the per-vertex
    # coefficients of the glossy receivers may take (half the budget)
    g_idx = _glossy.glossy_indices(receivers)
    g_order, g_beyond = 0, 0.0
    if len(g_idx) and active.light_count:
        rough = np.asarray(receivers.roughness, np.float64)[g_idx]
        sharp, dull = float(rough.min()), float(rough.max())
        per_vertex = lambda n: len(g_idx) * n * n * 3 * (8 + 8 + 4)   # coefficients, corrections, texture
        # and the shader reads one coefficient texture, of at most MAX_TEXTURE_ROWS rows
        fits = lambda n: (len(g_idx) * _glossy.texels_per_vertex(n)   # noqa: E731
                          <= _glossy.MAX_TEXTURE_ROWS * _glossy.TEXTURE_WIDTH)
        afford = max([n for n in range(1, _glossy.MAX_GLOSSY_ORDER + 1)
                      if per_vertex(n) <= max_memory // 2 and fits(n)] or [1])
        if not fits(1):
            raise PlanRefused(f"{len(g_idx)} glossy receivers do not fit the shader's coefficient texture even at "
                              f"1 band; make some materials diffuse")
        need = _glossy.order_for(sharp, tolerance, max_order=MAX_ORDER)
        if order is None and min(need, afford) > N:
            # the grid carries the lobe's bands; diffuse shading keeps its own order (and its
            # truncation estimate): the extra bands would cost every diffuse vertex 2-3x for
            # less than the error the diffuse order was chosen to meet
            diffuse_N = N
            N = min(need, afford)
            reason += (f"; raised to {N} for the sharpest glossy lobe (roughness {sharp:g}), diffuse shading "
                       f"stays at {diffuse_N}")
        g_order = min(N, _glossy.MAX_GLOSSY_ORDER, afford)
        g_beyond = _glossy.energy_beyond(sharp, g_order)
        notes.append(f"glossy: {len(g_idx)} receivers, roughness {sharp:g} .. {dull:g}; lobes shaded with "
                     f"{g_order} bands (the roughest needs {_glossy.order_for(dull, tolerance, max_order=MAX_ORDER)}"
                     f", the sharpest {need})")
        if g_beyond > tolerance:
            cap = ("the shader's limit" if afford >= _glossy.MAX_GLOSSY_ORDER
                   else "the memory budget or the coefficient texture's size")
            notes.append(f"glossy: roughness {sharp:g} is too sharp for {g_order} bands ({cap}): "
                         f"{100 * g_beyond:.0f} % of its lobe's energy lies beyond, so its highlights are "
                         f"blurred and may ring (it would need {need} bands)")
    # ---- grid box and spacing
    extent = np.maximum(hi_r - lo_r, 1e-6 * max(np.abs(hi_r - lo_r).max(), 1e-3))
    pad = 1e-6 * extent
    lo, hi = lo_r - pad, hi_r + pad
    diag = float(np.linalg.norm(hi - lo))
    # the lights the bake evaluates in the shared index space: the kept polygons, then every
    # sphere (stiff pairs name sphere j as P + j)
    geometry = light_geometry(active)
    light_ids = np.concatenate([kept, P + np.arange(len(lights.spheres))]).astype(np.int64)
    if len(light_ids):
        c, r = geometry.centre, geometry.radius
        nearest = np.clip(c, lo, hi)
        dist = np.maximum(np.linalg.norm(c - nearest, axis=1) - r, 0.0)
        far = dist[dist > 0]
        d_eff = float(np.percentile(far, 10)) if far.size else diag / 8
    else:
        d_eff = diag
    h_far = d_eff * (0.5 * tolerance / HERMITE_ERROR_CONSTANT) ** 0.25
    h_min = diag / (4 * max_nodes_per_axis)
    # Candidate spacings around the far-field estimate, each with its stiff
    # pairs and predicted cost. Near lights make cells stiff, and stiff cells
    # cost exact per-vertex work; finer grids cost nodes x lights. Measured
    # (bench/report_grid.py): a light-node pair (kernel with gradients)
    # ~0.1-0.3 us, a stiff vertex-light pair ~5 us. The error model behind
    # these choices is conservative, so the cheapest candidate that a trial
    # bake on sample receivers shows to meet the tolerance wins.
    candidates = []
    for h_try in sorted({float(np.clip(h_far * 2.0 ** j, h_min, diag)) for j in range(2, -6, -1)}, reverse=True):
        cand = _grid_for_spacing(receivers, lo, hi, h_try, max_nodes_per_axis)
        rec_per_cell = dict(zip(cand["occ_flat"].tolist(), cand["per_cell"].tolist()))
        # slack: how much more error than the model predicts a stiff pair may
        # keep; only the trial bake can say which slack the tolerance allows
        slacks = STIFF_SLACKS if verify_samples else (1.0,)
        if len(light_ids):
            field_, all_pairs = _stiff_analysis(light_ids, geometry, lo, cand["spacing"], cand["occ"],
                                                cand["occ_flat"], [tolerance * sl for sl in slacks])
        else:
            field_, all_pairs = np.zeros(len(cand["occ_flat"])), [np.zeros((0, 2), np.int64) for _ in slacks]
        for slack, pairs in zip(slacks, all_pairs):
            stiff_vl = int(sum(rec_per_cell[c] for c in pairs[:, 0].tolist())) if len(pairs) else 0
            cost = cand["n_nodes"] * len(light_ids) + STIFF_PAIR_COST * stiff_vl
            candidates.append((cost, cand, field_, pairs, stiff_vl, rec_per_cell, tolerance * slack))
    candidates.sort(key=lambda c: c[0])
    chosen, verified = candidates[0], None
    if len(light_ids) and verify_samples:
        sample = receivers.sample(rng, verify_samples)
        tried = []
        for c in candidates:
            rms, worst = _trial_error(active, receivers, sample, lo, hi, c[1], c[2], c[3], light_ids, N, tolerance,
                                      c[6])
            tried.append((rms, worst, c))
            if rms <= 0.5 * tolerance and worst <= tolerance:
                chosen, verified = c, (rms, worst)
                break
        else:
            rms, worst, chosen = min(tried, key=lambda t: t[0])
            verified = (rms, worst)
            notes.append(f"no candidate grid met the tolerance on the sample receivers; using the most accurate "
                         f"(RMS {rms:.1e}, max {worst:.1e})")
        notes.append(f"trial bake on {len(sample)} sample receivers: RMS {verified[0]:.1e}, max {verified[1]:.1e} "
                     f"(relative, vs exact evaluation at this order)")
    _, cand, cell_field, stiff, stiff_vl, rec_per_cell, stiff_tol = chosen
    shape, spacing, occ, occ_flat, n_nodes = cand["shape"], cand["spacing"], cand["occ"], cand["occ_flat"], cand["n_nodes"]
    stiff_rec = int(sum(rec_per_cell[c] for c in np.unique(stiff[:, 0]).tolist())) if len(stiff) else 0
    # ---- memory: node blocks + per receiver (cell-ordered position, normal, albedo; correction; output; two
    # indices; the kernel makes diffuse transfer vectors from normals) + stiff corrections
    nc = N * N
    memory = (n_nodes * 8 * 3 * nc + len(receivers) * 17 + stiff_rec * 3 * nc) * BYTES_PER_NODE_VALUE \
        + int(np.prod(shape)) * 4
    if len(g_idx):   # interpolated coefficients + their stiff corrections (float64), texture (float32)
        memory += len(g_idx) * 3 * (nc * 16 + g_order * g_order * 4)
    shadow_rays, shadow_seconds = 0, 0.0
    if shadows and occluder_triangles == 0:
        notes.append("shadows: no occluder triangles, so the transfer stays unshadowed (it is exact)")
    elif shadows:
        shadow_rays = rays_for_tolerance(tolerance)
        T = 2 * len(receivers) if occluder_triangles is None else int(occluder_triangles)
        shadow_bytes = 2 * len(receivers) * nc * BYTES_PER_NODE_VALUE + T * BVH_BYTES_PER_TRIANGLE
        memory += shadow_bytes   # transfer rows (the cache's + their cell-ordered copy) and the BVH
        shadow_seconds = len(receivers) * shadow_rays / SHADOW_RAYS_PER_SECOND + T / BVH_TRIANGLES_PER_SECOND
        notes.append(f"shadows: {shadow_rays} rays per receiver (visible-fraction RMS error <= {tolerance:g}), "
                     f"{len(receivers)} receivers x {T} occluder triangles, estimated trace {shadow_seconds:.1f} s "
                     f"at {SHADOW_RAYS_PER_SECOND / 1e6:.0f} M rays/s, {shadow_bytes / 2**20:.0f} MiB; "
                     f"rays end at the lights, emitters cast no shadow on other lights, glossy lobes stay "
                     f"unshadowed")
    plan = BakePlan(N, reason, tolerance, lo, hi, shape, spacing, len(occ_flat), n_nodes, kept,
                    {k: np.array(v, dtype=np.int64) for k, v in dropped.items()}, stiff, occ_flat, cell_field,
                    stiff_tol, stiff_rec, stiff_vl,
                    n_nodes * len(light_ids), int(memory), float(trunc), notes,
                    int(len(g_idx)), int(g_order), float(g_beyond))
    plan.shadow_rays, plan.shadow_seconds = int(shadow_rays), float(shadow_seconds)
    plan.diffuse_order = int(diffuse_N)
    plan.spheres = int(len(lights.spheres))
    if memory > max_memory:
        raise PlanRefused(f"the bake needs {memory / 2**20:.0f} MiB, over the budget of {max_memory / 2**20:.0f} MiB "
                          f"(order {N}, {n_nodes} nodes, {len(receivers)} receivers): raise the tolerance, lower "
                          f"the order or split the scene")
    return plan


def _cell_terms(geometry, lo, spacing, occ):
    """Per (cell, light): luminance-weighted solid-angle share, gap to the light, height over its
    plane (a sphere has no plane: its height is its distance, so it never counts as cutting a
    cell), for a LightGeometry."""
    c, r, n, A = geometry.centre, geometry.radius, geometry.normal, geometry.area
    half_diag = 0.5 * float(np.linalg.norm(spacing))
    h = float(spacing.max())
    lum = np.abs(geometry.radiance @ np.array([0.2126, 0.7152, 0.0722]))
    centre = lo + (occ + 0.5) * spacing                                   # (C, 3)
    delta = centre[:, None, :] - c[None, :, :]                            # (C, P, 3)
    d = np.linalg.norm(delta, axis=2)
    gap = np.maximum(d - r[None] - half_diag, 1e-12 * h)
    height = np.where(geometry.sphere[None], d, np.abs(np.einsum("cpk,pk->cp", delta, n)))
    # a polygon's projected solid angle ~ A cos / d^2 (cos ~ height / d); a sphere shows its disk
    # to every direction, A / d^2
    facing = np.where(geometry.sphere[None], np.maximum(d, h), height + half_diag)
    share = lum[None] * np.minimum(2 * np.pi, A[None] * facing / np.maximum(d, h) ** 3)
    # a cell wholly inside a true sphere (a world) sees the same radiance everywhere: nothing to
    # interpolate there, so no gap to it
    inside = (geometry.sphere & ~geometry.soft)[None] & (d + half_diag <= r[None])
    gap = np.where(inside, np.inf, gap)
    return share, gap, height, lum, A, h, half_diag


def _cone_edge_error(spots, share, lo, spacing, occ):
    """(C, S) interpolation error estimate where a spot's cone edge crosses a cell: Cycles' spot
    attenuation smoothstep((z - cos_half) x smooth) has a jump at a hard edge (error ~ the whole
    share) and jumps of its second derivative at both ends of a blend (error ~ 0.75 (delta /
    blend width)^2 of the share), delta the cell's angular half-width seen from the light."""
    half_diag = 0.5 * float(np.linalg.norm(spacing))
    centre = lo + (occ + 0.5) * spacing
    M = spots.cone[:, :9].reshape(-1, 3, 3)
    q = np.einsum("sij,csj->csi", M, centre[:, None, :] - spots.centre[None])           # (C, S, 3)
    qn = np.linalg.norm(q, axis=2)
    z = np.clip(-q[..., 2] / np.maximum(qn, 1e-300), -1, 1)
    theta = np.arccos(z)
    cos_half, smooth = spots.cone[:, 9], spots.cone[:, 10]
    outer = np.arccos(np.clip(cos_half, -1, 1))
    inner = np.arccos(np.clip(cos_half + 1 / smooth, -1, 1))
    scale = np.linalg.norm(M, axis=(1, 2))                                              # lengths grow by <= this
    delta = np.minimum(half_diag * scale[None] / np.maximum(qn, 1e-300), np.pi)
    near = (np.abs(theta - outer[None]) < delta) | (np.abs(theta - inner[None]) < delta)
    width = np.maximum(outer - inner, 1e-12)
    weight = np.where(np.isinf(smooth)[None], 1.0, np.minimum(1.0, 0.75 * (delta / width[None]) ** 2))
    return np.where(near, weight * share, 0.0)


def _stiff_pairs(light_ids, geometry, lo, spacing, occ, occ_flat, cell_field, tolerance):
    """(cell, light) pairs whose interpolation error would exceed `tolerance` of the cell's field
    (see _stiff_analysis), judged against a given per-cell field estimate."""
    return _stiff_analysis(light_ids, geometry, lo, spacing, occ, occ_flat, (tolerance,), cell_field)[1][0]


def _stiff_analysis(light_ids, geometry, lo, spacing, occ, occ_flat, tolerances, cell_field=None,
                    chunk: int = 1024):
    """One pass over (cell, light) terms giving the per-cell field estimate
    (unless given) and, for each tolerance, the stiff (cell, light) pairs.

    A light is stiff in a cell when
      (a) near: 0.4 (h/gap)^4 of its own share of the field exceeds the
          tolerance (gap = distance from the cell to the light's bounding sphere), or
      (b) kink: its plane cuts the cell, where the normal derivative of its
          contribution jumps by ~A/rho^3 (one-sided; 2A/rho^3 two-sided), so a
          C1 interpolant errs by ~jump * h / 8 (MATH.md 4.5b).
    Each light is judged on its own against the field estimate, so with the
    plan's fixed estimate an update decides exactly as a rebuild would."""
    n_cells = len(occ)
    field_out = np.zeros(n_cells) if cell_field is None else np.asarray(cell_field)
    pairs_out = [[] for _ in tolerances]
    if len(light_ids) == 0 or n_cells == 0:
        return field_out + 1e-300 * (cell_field is None), [np.zeros((0, 2), np.int64) for _ in tolerances]
    sides = np.where(geometry.two_sided, 2.0, 1.0)
    ids = np.asarray(light_ids)
    for start in range(0, n_cells, chunk):
        share, gap, height, lum, A, h, half_diag = _cell_terms(geometry, lo, spacing, occ[start:start + chunk])
        if cell_field is None:
            field_out[start:start + chunk] = share.sum(1) + 1e-300
        if not tolerances:
            continue
        near_error = HERMITE_ERROR_CONSTANT * np.minimum(h / gap, 10.0) ** 4 * share
        cut = (height < half_diag) & ~geometry.sphere[None]
        kink_error = np.where(cut, lum[None] * sides[None] * A[None] * h / (8 * np.maximum(gap, half_diag) ** 3), 0.0)
        # (a cell that meets a polygon's bounding sphere has h / gap capped at 10: near_error is then
        # 4000 x the polygon's share, so any light whose own vertices -- a surface that emits and
        # reflects -- would be lit by it beyond the tolerance is exact there, and gets none of it)
        worst = np.maximum(near_error, kink_error)
        spots = np.flatnonzero(geometry.cone[:, 9] > -1)
        if spots.size:
            worst[:, spots] = np.maximum(worst[:, spots], _cone_edge_error(geometry.take(spots), share[:, spots], lo,
                                                                          spacing, occ[start:start + chunk]))
        for k, tol in enumerate(tolerances):
            ci, pi = np.nonzero(worst > 0.5 * tol * field_out[start:start + chunk, None])
            pairs_out[k].append(np.stack([occ_flat[start + ci], ids[pi]], 1))
    return field_out, [np.concatenate(p).astype(np.int64) if p else np.zeros((0, 2), np.int64) for p in pairs_out]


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
