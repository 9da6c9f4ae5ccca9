"""A trial bake: one candidate grid of a plan, baked on a few sample receivers and compared
with exact evaluation at the same order. The planner's only evidence that a grid meets the
tolerance: the error model that proposes candidates is conservative but not proven."""
from __future__ import annotations

import numpy as np

from .bake import PreviewBake
from .grid_layout import cell_of_points, flat_cell_index
from .metrics import relative_errors
from .plan import BakePlan
from .receivers import Receivers
from .sh import sh_eval
from .transfer import diffuse_transfer_vectors


def trial_error(active, receivers: Receivers, sample, lo, hi, candidate, light_ids, order: int,
                tolerance: float):
    """(RMS, max) relative radiance error of `candidate` (a planner.Candidate: its grid and stiff
    pairs) on the receivers `sample`, against exact evaluation at the same order. light_ids:
    the shared index (in the plan's lights) of each light of `active`, in its order."""
    grid = candidate.grid
    sub = Receivers(receivers.positions[sample], receivers.normals[sample], receivers.albedo[sample])
    flat = np.unique(flat_cell_index(cell_of_points(sub.positions, lo, grid.spacing, grid.shape), grid.shape))
    pos = np.searchsorted(grid.occ_flat, flat)
    remap = {int(k): i for i, k in enumerate(light_ids)}
    pairs = candidate.stiff_pairs
    mine = pairs[np.isin(pairs[:, 0], flat)]
    trial = BakePlan(order=order, order_reason="trial", tolerance=tolerance, lo=lo, hi=hi, shape=grid.shape,
                     spacing=grid.spacing, occupied_cells=len(flat), nodes=0, kept=np.arange(len(active)),
                     dropped={}, stiff_pairs=np.stack([mine[:, 0], [remap[int(j)] for j in mine[:, 1]]], 1)
                     .astype(np.int64).reshape(-1, 2), occupied=flat, cell_field=candidate.cell_field[pos],
                     stiff_tolerance=candidate.stiff_tolerance, stiff_receivers=0, stiff_vertex_light_pairs=0,
                     light_node_pairs=0, memory_bytes=0, truncation_error=0.0)
    bake = PreviewBake.build(trial, active, sub)
    exact = np.einsum("ki,kic->kc", diffuse_transfer_vectors(sub.normals, order),
                      sh_eval(sub.positions, active, order, gradients=False)) * sub.albedo
    return relative_errors(bake.radiance(), exact)
