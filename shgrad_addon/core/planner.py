"""plan_scene: the least work a scene needs, decided before any is done (a BakePlan).

The error models behind the choices (measured, see docs/results.md):
  - SH truncation of diffuse shading is estimated on sample receivers against Lambert's
    exact polygon irradiance, horizon-clipped (core/truncation.py), so the order rises only
    when this scene's lights need it;
  - Hermite-FD interpolation of one light at distance d with spacing h errs by about
    0.4 (h/d)^4 of that light's contribution (MATH.md 4.5 tables), which sets the spacing
    from the lights' distances;
  - a cell closer to a light than the spacing allows, or cut by a light's plane where the
    light's share of the field is above the tolerance, is "stiff" (core/stiffness.py);
  - each candidate grid is tried on sample receivers (core/trial.py), and the cheapest
    that meets the tolerance wins;
  - shadowed transfer (shadows=True): the ray count from the tolerance
    (core/shadow.rays_for_tolerance: RMS error of a receiver's visible fraction <= tolerance),
    its memory and its estimated trace time from a measured rate (SHADOW_RAYS_PER_SECOND).
A plan over its memory budget is refused before any evaluation starts.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import glossy as _glossy
from . import glossy_materials
from .errors import InvalidInputError
from .grid_layout import cell_of_points, flat_cell_index
from .lights import LightSet, light_geometry, polygon_geometry
from .plan import BakePlan, PlanRefused
from .receivers import Receivers
from .sh import MAX_ORDER
from .shadow import rays_for_tolerance
from .stiffness import HERMITE_ERROR_CONSTANT, stiff_analysis
from .trial import trial_error
from .truncation import DIFFUSE_ORDERS, truncation_errors

BYTES_PER_NODE_VALUE = 8
STIFF_PAIR_COST = 25.0   # a stiff vertex-light pair costs ~25 light-node pairs (measured, see _candidates)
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


@dataclass(frozen=True, eq=False)
class GridLayout:
    """A grid shape for one target spacing: its cells holding receivers and stored nodes."""
    shape: tuple
    spacing: np.ndarray
    occ: np.ndarray          # (C, 3) integer coordinates of the occupied cells
    occ_flat: np.ndarray     # (C,) their flat indices, ascending
    per_cell: np.ndarray     # (C,) receivers in each
    n_nodes: int             # corners of occupied cells: the nodes evaluated

    @classmethod
    def for_spacing(cls, receivers: Receivers, lo, hi, h: float, max_nodes_per_axis: int) -> "GridLayout":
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
        return cls(shape, spacing, occ, occ_flat, per_cell, int(corner.sum()))

    def receivers_in(self, cells) -> int:
        """Receivers in the flat cells `cells` (each occupied)."""
        cells = np.asarray(cells, dtype=np.int64)
        return int(self.per_cell[np.searchsorted(self.occ_flat, cells)].sum()) if cells.size else 0


@dataclass(frozen=True, eq=False)
class Candidate:
    """One grid the plan may choose: its layout, the field estimate and stiff pairs at one
    stiffness slack, and the predicted cost (light-node pairs + stiff vertex-light pairs)."""
    cost: float
    grid: GridLayout
    cell_field: np.ndarray
    stiff_pairs: np.ndarray
    stiff_vertex_light_pairs: int
    stiff_tolerance: float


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
    notes: list = []
    lo_r, hi_r = receivers.positions.min(0), receivers.positions.max(0)
    kept, dropped = _drop_lights(lights, lo_r, hi_r, hidden)
    active = lights.kept(kept)     # every sphere is kept: none is dropped here
    rng = np.random.default_rng(seed)
    N, trunc, reason = _choose_order(active, receivers, tolerance, order, truncation_samples, rng, kept, notes)
    glossy = _glossy_bands(active, receivers, tolerance, order, N, max_memory, notes)
    if glossy["raised_to"]:
        diffuse_N, N = N, glossy["raised_to"]
        reason += (f"; raised to {N} for the sharpest glossy lobe (roughness {glossy['sharp']:g}), diffuse shading "
                   f"stays at {diffuse_N}")
    else:
        diffuse_N = 0   # (0: the grid's order)
    # ---- grid box and spacing
    extent = np.maximum(hi_r - lo_r, 1e-6 * max(np.abs(hi_r - lo_r).max(), 1e-3))
    pad = 1e-6 * extent
    lo, hi = lo_r - pad, hi_r + pad
    # the lights the bake evaluates in the shared index space: the kept polygons, then every
    # sphere (stiff pairs name sphere j as P + j)
    geometry = light_geometry(active)
    light_ids = np.concatenate([kept, P + np.arange(len(lights.spheres))]).astype(np.int64)
    candidates = _candidates(receivers, geometry, light_ids, lo, hi, tolerance, max_nodes_per_axis,
                             slacks=STIFF_SLACKS if verify_samples else (1.0,))
    chosen = candidates[0]
    if len(light_ids) and verify_samples:
        chosen = _verify(candidates, active, receivers, rng, verify_samples, lo, hi, light_ids, N, tolerance, notes)
    grid, stiff = chosen.grid, chosen.stiff_pairs
    stiff_rec = grid.receivers_in(np.unique(stiff[:, 0])) if len(stiff) else 0
    # ---- memory: node blocks + per receiver (cell-ordered position, normal, albedo; correction; output; two
    # indices; the kernel makes diffuse transfer vectors from normals) + stiff corrections
    nc = N * N
    memory = (grid.n_nodes * 8 * 3 * nc + len(receivers) * 17 + stiff_rec * 3 * nc) * BYTES_PER_NODE_VALUE \
        + int(np.prod(grid.shape)) * 4
    if glossy["receivers"]:   # interpolated coefficients + their stiff corrections (float64), texture (float32)
        memory += glossy["receivers"] * 3 * (nc * 16 + glossy["order"] ** 2 * 4)
    shadow_rays, shadow_seconds, shadow_bytes = _shadow_budget(receivers, tolerance, nc, shadows,
                                                               occluder_triangles, notes)
    memory += shadow_bytes
    plan = BakePlan(
        order=N, order_reason=reason, tolerance=tolerance, lo=lo, hi=hi, shape=grid.shape, spacing=grid.spacing,
        occupied_cells=len(grid.occ_flat), nodes=grid.n_nodes, kept=kept,
        dropped={k: np.array(v, dtype=np.int64) for k, v in dropped.items()}, stiff_pairs=stiff,
        occupied=grid.occ_flat, cell_field=chosen.cell_field, stiff_tolerance=chosen.stiff_tolerance,
        stiff_receivers=stiff_rec, stiff_vertex_light_pairs=chosen.stiff_vertex_light_pairs,
        light_node_pairs=grid.n_nodes * len(light_ids), memory_bytes=int(memory), truncation_error=float(trunc),
        notes=notes, glossy_receivers=int(glossy["receivers"]), glossy_order=int(glossy["order"]),
        glossy_energy_beyond=float(glossy["beyond"]), shadow_rays=int(shadow_rays),
        shadow_seconds=float(shadow_seconds), diffuse_order=int(diffuse_N), spheres=int(len(lights.spheres)))
    if memory > max_memory:
        raise PlanRefused(f"the bake needs {memory / 2**20:.0f} MiB, over the budget of {max_memory / 2**20:.0f} MiB "
                          f"(order {N}, {grid.n_nodes} nodes, {len(receivers)} receivers): raise the tolerance, "
                          f"lower the order or split the scene")
    return plan


def _drop_lights(lights: LightSet, lo_r, hi_r, hidden):
    """(kept polygon indices, {reason: dropped indices}): the lights that cannot matter go."""
    P = len(lights)
    dropped = {"hidden": [], "zero radiance": [], "facing away from every receiver": []}
    hid = np.zeros(P, bool) if hidden is None else np.asarray(hidden, bool).reshape(P)
    starts, _, _, normal, _ = polygon_geometry(lights) if P else (None,) * 5
    box_corners = np.array([[a, b, c] for a in (lo_r[0], hi_r[0]) for b in (lo_r[1], hi_r[1])
                            for c in (lo_r[2], hi_r[2])])
    keep = []
    for i in range(P):
        if hid[i]:
            dropped["hidden"].append(i)
        elif not np.any(lights.radiance[i]):
            dropped["zero radiance"].append(i)
        elif not lights.two_sided[i] and np.all((box_corners - lights.vertices[starts[i]]) @ normal[i] <= 0):
            dropped["facing away from every receiver"].append(i)
        else:
            keep.append(i)
    return np.array(keep, dtype=np.int64), dropped


def _choose_order(active: LightSet, receivers, tolerance, order, samples, rng, kept, notes):
    """(N, estimated truncation error at N, why): the caller's order, or the smallest odd one
    whose estimated truncation error is within half the tolerance (half is left for
    interpolation)."""
    if order is not None:
        if not 1 <= int(order) <= MAX_ORDER:
            raise InvalidInputError(f"order must be 1..{MAX_ORDER}, got {order}")
        N = int(order)
        errs = truncation_errors(active, receivers, samples, rng)[0] if active.light_count else {}
        trunc = errs.get(N, errs[min(errs, key=lambda k: abs(k - N))] if errs else 0.0)
        return N, trunc, "fixed by the caller"
    if active.light_count == 0:
        return 1, 0.0, "no light reaches the receivers"
    errs, why = truncation_errors(active, receivers, samples, rng)
    ok = [n for n in DIFFUSE_ORDERS if errs[n] <= 0.5 * tolerance]
    N = ok[0] if ok else DIFFUSE_ORDERS[-1]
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
    return N, errs[N], reason


def _glossy_bands(active: LightSet, receivers, tolerance, order, N, max_memory, notes) -> dict:
    """Glossy lobes: the sharpest material sets the bands it needs (lobe energy beyond them
    within the tolerance), capped by the shader's limit and by the memory the per-vertex
    coefficients of the glossy receivers may take (half the budget). raised_to: the grid's
    order when the lobes need more than the diffuse order (0: they do not)."""
    g_idx = glossy_materials.glossy_indices(receivers)
    out = dict(receivers=len(g_idx), order=0, beyond=0.0, raised_to=0, sharp=0.0)
    if not (len(g_idx) and active.light_count):
        return out
    rough = np.asarray(receivers.roughness, np.float64)[g_idx]
    sharp, dull = float(rough.min()), float(rough.max())
    per_vertex = lambda n: len(g_idx) * n * n * 3 * (8 + 8 + 4)   # noqa: E731  coefficients, corrections, texture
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
        N = out["raised_to"] = min(need, afford)
    g_order = min(N, _glossy.MAX_GLOSSY_ORDER, afford)
    g_beyond = _glossy.energy_beyond(sharp, g_order)
    out.update(order=g_order, beyond=g_beyond, sharp=sharp)
    notes.append(f"glossy: {len(g_idx)} receivers, roughness {sharp:g} .. {dull:g}; lobes shaded with "
                 f"{g_order} bands (the roughest needs {_glossy.order_for(dull, tolerance, max_order=MAX_ORDER)}"
                 f", the sharpest {need})")
    if g_beyond > tolerance:
        cap = ("the shader's limit" if afford >= _glossy.MAX_GLOSSY_ORDER
               else "the memory budget or the coefficient texture's size")
        notes.append(f"glossy: roughness {sharp:g} is too sharp for {g_order} bands ({cap}): "
                     f"{100 * g_beyond:.0f} % of its lobe's energy lies beyond, so its highlights are "
                     f"blurred and may ring (it would need {need} bands)")
    return out


def _candidates(receivers, geometry, light_ids, lo, hi, tolerance, max_nodes_per_axis, slacks) -> list:
    """Candidate grids around the far-field spacing estimate, each with its stiff pairs at each
    slack and its predicted cost, cheapest first. Near lights make cells stiff, and stiff cells
    cost exact per-vertex work; finer grids cost nodes x lights. Measured
    (bench/report_grid.py): a light-node pair (kernel with gradients) ~0.1-0.3 us, a stiff
    vertex-light pair ~5 us. The error model behind these choices is conservative, so the
    cheapest candidate that a trial bake on sample receivers shows to meet the tolerance wins;
    the slack is how much more error than the model predicts a stiff pair may keep, which only
    the trial can judge."""
    diag = float(np.linalg.norm(hi - lo))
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
    candidates = []
    for h_try in sorted({float(np.clip(h_far * 2.0 ** j, h_min, diag)) for j in range(2, -6, -1)}, reverse=True):
        grid = GridLayout.for_spacing(receivers, lo, hi, h_try, max_nodes_per_axis)
        if len(light_ids):
            field_, all_pairs = stiff_analysis(light_ids, geometry, lo, grid.spacing, grid.occ, grid.occ_flat,
                                               [tolerance * sl for sl in slacks])
        else:
            field_, all_pairs = np.zeros(len(grid.occ_flat)), [np.zeros((0, 2), np.int64) for _ in slacks]
        for slack, pairs in zip(slacks, all_pairs):
            stiff_vl = grid.receivers_in(pairs[:, 0]) if len(pairs) else 0
            cost = grid.n_nodes * len(light_ids) + STIFF_PAIR_COST * stiff_vl
            candidates.append(Candidate(cost, grid, field_, pairs, stiff_vl, tolerance * slack))
    candidates.sort(key=lambda c: c.cost)
    return candidates


def _verify(candidates, active, receivers, rng, samples, lo, hi, light_ids, N, tolerance, notes) -> Candidate:
    """The cheapest candidate whose trial bake on sample receivers meets the tolerance (RMS
    within half of it, the worst within it), else the most accurate one tried."""
    sample = receivers.sample(rng, samples)
    tried = []
    for c in candidates:
        rms, worst = trial_error(active, receivers, sample, lo, hi, c, light_ids, N, tolerance)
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
    return chosen


def _shadow_budget(receivers, tolerance, nc, shadows, occluder_triangles, notes):
    """(rays per receiver, estimated trace seconds, bytes) of shadowed transfer; zeros when
    unshadowed."""
    if not shadows:
        return 0, 0.0, 0
    if occluder_triangles == 0:
        notes.append("shadows: no occluder triangles, so the transfer stays unshadowed (it is exact)")
        return 0, 0.0, 0
    rays = rays_for_tolerance(tolerance)
    T = 2 * len(receivers) if occluder_triangles is None else int(occluder_triangles)
    # transfer rows (the cache's + their cell-ordered copy) and the BVH
    shadow_bytes = 2 * len(receivers) * nc * BYTES_PER_NODE_VALUE + T * BVH_BYTES_PER_TRIANGLE
    seconds = len(receivers) * rays / SHADOW_RAYS_PER_SECOND + T / BVH_TRIANGLES_PER_SECOND
    notes.append(f"shadows: {rays} rays per receiver (visible-fraction RMS error <= {tolerance:g}), "
                 f"{len(receivers)} receivers x {T} occluder triangles, estimated trace {seconds:.1f} s "
                 f"at {SHADOW_RAYS_PER_SECOND / 1e6:.0f} M rays/s, {shadow_bytes / 2**20:.0f} MiB; "
                 f"rays end at the lights, emitters cast no shadow on other lights, glossy lobes stay "
                 f"unshadowed")
    return rays, seconds, shadow_bytes
