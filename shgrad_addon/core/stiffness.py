"""When interpolation is not good enough: the (cell, light) pairs that are "stiff".

A light is stiff in a grid cell when the grid's interpolation of its own contribution there
would err by more than the tolerance allows of the cell's field: the cell is too close to the
light for the spacing, or the light's plane (or a spot's cone edge) cuts the cell. The bake
takes such a light out of the cell's interpolation and adds it exactly at the cell's receivers
(MATH.md 3.6, 4.5b). The plan chooses the pairs; the bake re-derives them with the plan's fixed
field estimate when lights are added or move, so an edit decides exactly as a rebuild would.
"""
from __future__ import annotations

import numpy as np

HERMITE_ERROR_CONSTANT = 0.4   # err ~ C (h/d)^4, fitted to MATH.md 4.5 (far-light table, variant B)
LUMA = np.array([0.2126, 0.7152, 0.0722])


def cell_terms(geometry, lo, spacing, occ):
    """Per (cell, light): luminance-weighted solid-angle share, gap to the light, height over its
    plane (a sphere has no plane: its height is its distance, so it never counts as cutting a
    cell), for a LightGeometry."""
    c, r, n, A = geometry.centre, geometry.radius, geometry.normal, geometry.area
    half_diag = 0.5 * float(np.linalg.norm(spacing))
    h = float(spacing.max())
    lum = np.abs(geometry.radiance @ LUMA)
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


def cone_edge_error(spots, share, lo, spacing, occ):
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


def stiff_pairs(light_ids, geometry, lo, spacing, occ, occ_flat, cell_field, tolerance):
    """(cell, light) pairs whose interpolation error would exceed `tolerance` of the cell's field
    (see stiff_analysis), judged against a given per-cell field estimate."""
    return stiff_analysis(light_ids, geometry, lo, spacing, occ, occ_flat, (tolerance,), cell_field)[1][0]


def stiff_analysis(light_ids, geometry, lo, spacing, occ, occ_flat, tolerances, cell_field=None,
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
        share, gap, height, lum, A, h, half_diag = cell_terms(geometry, lo, spacing, occ[start:start + chunk])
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
            worst[:, spots] = np.maximum(worst[:, spots], cone_edge_error(geometry.take(spots), share[:, spots], lo,
                                                                          spacing, occ[start:start + chunk]))
        for k, tol in enumerate(tolerances):
            ci, pi = np.nonzero(worst > 0.5 * tol * field_out[start:start + chunk, None])
            pairs_out[k].append(np.stack([occ_flat[start + ci], ids[pi]], 1))
    return field_out, [np.concatenate(p).astype(np.int64) if p else np.zeros((0, 2), np.int64) for p in pairs_out]
