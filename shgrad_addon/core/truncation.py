"""The SH truncation error of diffuse shading, estimated before any bake.

On a few sample receivers the exact irradiance of every light (Lambert's formula for polygons,
horizon-clipped; a Gauss-Legendre rule over sphere caps; an environment's own bands) is
compared with its SH-truncated shading at each odd order, so the plan raises the order only
when this scene's lights need it, and can say which lights need the bands.
"""
from __future__ import annotations

import numpy as np

from .lights import LightSet, polygon_geometry
from .metrics import relative_errors
from .receivers import Receivers
from .sh import sh_eval
from .transfer import diffuse_transfer_vectors

DIFFUSE_ORDERS = (3, 5, 7, 9, 11, 13, 15)  # odd N: even bands l >= 3 add nothing to diffuse shading


def lambert_irradiance(x, n, V):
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


def exact_irradiance(lights: LightSet, normal: np.ndarray, x: np.ndarray, n: np.ndarray) -> np.ndarray:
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
            total += lights.radiance[ids[g]] * lambert_irradiance(x, n, V[g])
    return total / np.pi


def sphere_irradiance(spheres, x: np.ndarray, n: np.ndarray, nodes: int = 24) -> np.ndarray:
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


def truncation_errors(lights: LightSet, receivers: Receivers, samples: int, rng, *, why_above: int = 9):
    """({order: RMS relative error of SH-truncated diffuse shading}, on sample receivers, and a
    function saying light by light what is left at `why_above` bands: truncation_by_light)."""
    idx = receivers.sample(rng, samples)
    x, n = receivers.positions[idx], receivers.normals[idx]
    normal = polygon_geometry(lights)[3]
    exact = np.array([exact_irradiance(lights, normal, x[k], n[k]) for k in range(len(idx))]).reshape(-1, 3)
    exact = exact + sphere_irradiance(lights.spheres, x, n)
    if lights.environment is not None:   # an environment's own bands are its exact radiance
        E = int(round(np.sqrt(len(lights.environment))))
        exact = exact + np.einsum("ki,ic->kc", diffuse_transfer_vectors(n, E), lights.environment)
    coeffs = sh_eval(x, lights, DIFFUSE_ORDERS[-1], gradients=False)
    errs = {}
    for N in DIFFUSE_ORDERS:
        approx = np.einsum("ki,kic->kc", diffuse_transfer_vectors(n, N), coeffs[:, :N * N])
        errs[N] = relative_errors(approx, exact)[0]
    return errs, (lambda: truncation_by_light(lights, normal, x, n, exact, why_above))


def truncation_by_light(lights: LightSet, normal, x, n, exact, N: int, most: int = 64):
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
        e = np.array([exact_irradiance(one, normal[j:j + 1], x[k], n[k]) for k in range(len(x))])
        a = np.einsum("ki,kic->kc", t, sh_eval(x, one, N, gradients=False))
        height = np.einsum("kvc,kc->kv", one.vertices[None, :, :] - x[:, None, :], n)
        straddle = float(np.mean((height.max(1) > 0) & (height.min(1) < 0)))
        out.append((j, float(np.sqrt(np.sum((a - e) ** 2))) / norm, straddle))
    return sorted(out, key=lambda r: -r[1])
