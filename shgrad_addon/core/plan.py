"""BakePlan: what a bake will do, decided before any work is done (core/planner.py decides it).

A plan is a plain, printable object: the SH order and why, the grid box and spacing, occupied
cells and nodes, the lights dropped and why, the (cell, light) pairs too stiff for
interpolation (core/stiffness.py), predicted light-node pairs and memory, and for shadowed
bakes the ray count and estimated trace time.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ShgradError


class PlanRefused(ShgradError):
    """The plan needs more memory (or work) than it was allowed; nothing was started."""


@dataclass(frozen=True, eq=False, kw_only=True)
class BakePlan:
    """Built by keyword (core/planner.plan_scene, or a trial of one candidate grid)."""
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
