"""RefiningMesh: the receiver mesh while core/refine.py splits its edges.

Receiver arrays grow as edges are split (every per-vertex material field interpolated, the kinds
copied from the first end); each vertex's radiance is evaluated once, exactly (per-point SH at
REFERENCE_ORDER, every light; with shadows, what shadowing takes from it), so the midpoint test
compares the radiance at an edge's midpoint with the mean of its ends. Splits are kept
consistent (an edge split on both of its triangles, a triangle's longest edge split with any
other) and triangles are cut by the template of their split count, winding kept.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ._arrays import offsets
from .receivers import Receivers
from .sh import sh_eval
from .transfer import diffuse_transfer_vectors

if TYPE_CHECKING:
    from .refine import RefineLights

REFERENCE_ORDER = 7           # bands of the radiance the midpoint test evaluates (diffuse: l = 0, 1, 2, 4, 6)
RMS_FLOOR = 0.05              # share of the scene's RMS radiance added to every local scale
LUMA = np.array([0.2126, 0.7152, 0.0722])


class RefiningMesh:
    """Receiver arrays that grow as edges are split; radiance kept per vertex once evaluated."""

    def __init__(self, receivers: Receivers, tri: np.ndarray, fixed: np.ndarray):
        self.n0 = len(receivers)
        self.pos = [receivers.positions]
        self.nrm = [receivers.normals]
        self.extra = {f: [getattr(receivers, f)] for f in Receivers.CONTINUOUS_FIELDS
                      if getattr(receivers, f) is not None}
        self.kinds = {f: [getattr(receivers, f)] for f in Receivers.DISCRETE_FIELDS
                      if getattr(receivers, f) is not None}
        self.parent = [np.arange(self.n0)]          # the original vertex each vertex descends from (first end)
        self.tri = tri
        self.fixed = fixed            # per triangle: a halo triangle, whose edges are never split
        # position ids: vertices at the same place share one, so geometric edges can be found
        # (among the vertices of the triangles being refined; the rest get ids of their own)
        used = np.unique(tri)
        self.pid = np.arange(self.n0, dtype=np.int64) + self.n0
        if used.size:
            _, inv = np.unique(receivers.positions[used], axis=0, return_inverse=True)
            self.pid[used] = inv.reshape(-1)
        self.n_pid = 2 * self.n0
        # per vertex, filled as the test needs them: the luminance the test interpolates (the
        # radiance, or with shadows what shadowing takes from it) and that of the radiance (its scale)
        self.value = np.full((self.n0, 2), np.nan)
        # edges that passed the midpoint test (vertex ids never change: vertices are only
        # appended), with their relative error: not tested again, and the final estimate's
        self.passed_key = np.zeros(0, np.int64)
        self.passed_error = np.zeros(0)
        self._flat()

    @property
    def added(self) -> int:
        return len(self.P) - self.n0

    def _flat(self):
        self.P = np.concatenate(self.pos) if len(self.pos) > 1 else self.pos[0]
        self.N = np.concatenate(self.nrm) if len(self.nrm) > 1 else self.nrm[0]
        self.pos, self.nrm = [self.P], [self.N]
        for f, parts in self.extra.items():
            self.extra[f] = [np.concatenate(parts)] if len(parts) > 1 else parts
        for f, parts in self.kinds.items():
            self.kinds[f] = [np.concatenate(parts)] if len(parts) > 1 else parts
        if len(self.parent) > 1:
            self.parent = [np.concatenate(self.parent)]

    def albedo(self, idx):
        return self.extra["albedo"][0][idx]

    def edges(self) -> np.ndarray:
        """Unique topological edges (E, 2) [lower vertex id, higher], with self.tri_edge (T, 3)
        the edge of each triangle side (side k joins corners k and k+1)."""
        t = self.tri
        a = np.stack([t[:, 0], t[:, 1], t[:, 2]], 1).reshape(-1)
        b = np.stack([t[:, 1], t[:, 2], t[:, 0]], 1).reshape(-1)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        key = lo * len(self.P) + hi
        uniq, inv = np.unique(key, return_inverse=True)
        self.tri_edge = inv.reshape(-1, 3)
        return np.stack([uniq // len(self.P), uniq % len(self.P)], 1)

    def edge_lengths(self, edges):
        return np.linalg.norm(self.P[edges[:, 1]] - self.P[edges[:, 0]], axis=1)

    def midpoints(self, edges):
        return 0.5 * (self.P[edges[:, 0]] + self.P[edges[:, 1]])

    def _geometric(self, edges):
        pa, pb = self.pid[edges[:, 0]], self.pid[edges[:, 1]]
        _, gid = np.unique(np.minimum(pa, pb) * self.n_pid + np.maximum(pa, pb), return_inverse=True)
        return gid.reshape(-1)

    def _radiance(self, points, normals, albedo, lights: RefineLights) -> np.ndarray:
        coeffs = sh_eval(points, lights.lights, REFERENCE_ORDER, gradients=False)
        t = (diffuse_transfer_vectors(normals, REFERENCE_ORDER) if lights.shadows is None
             else lights.shadows.transfer(points, normals))
        v = (np.einsum("ki,kic->kc", t, coeffs) * albedo) @ LUMA
        if lights.shadows is None:
            out = np.c_[v, v]
        else:   # the unshadowed pass took care of the light itself: test what the shadows add
            u = (np.einsum("ki,kic->kc", diffuse_transfer_vectors(normals, REFERENCE_ORDER), coeffs) * albedo) @ LUMA
            out = np.c_[v - u, v]
        return np.where(np.isfinite(out), out, np.nan)

    def vertex_values(self, idx, lights: RefineLights) -> np.ndarray:
        need = idx[np.isnan(self.value[idx, 0])]
        if need.size:
            need = np.unique(need)
            self.value[need] = self._radiance(self.P[need], self.N[need], self.albedo(need), lights)
            self.value[need] = np.nan_to_num(self.value[need], nan=0.0)
        return self.value[idx]

    @staticmethod
    def _key(edges):
        return edges[:, 0].astype(np.int64) * (1 << 32) + edges[:, 1]

    def untested(self, edges, idx):
        """The edges at idx that have not passed the midpoint test before."""
        return idx[~np.isin(self._key(edges[idx]), self.passed_key)]

    def remember(self, edges, rel_error):
        key = np.concatenate([self.passed_key, self._key(edges)])
        err = np.concatenate([self.passed_error, rel_error])
        key, first = np.unique(key, return_index=True)
        self.passed_key, self.passed_error = key, err[first]

    def midpoint_error(self, edges, lights: RefineLights):
        """(|B(mid) - mean of the ends|, the local scale, the midpoint's values) per edge, B the
        luminance the test interpolates (the radiance; with shadows what shadowing takes from it),
        the scale that of the radiance."""
        a, b = edges[:, 0], edges[:, 1]
        va = self.vertex_values(a, lights)
        vb = self.vertex_values(b, lights)
        n = self.N[a] + self.N[b]
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        vm = np.nan_to_num(self._radiance(self.midpoints(edges), n, 0.5 * (self.albedo(a) + self.albedo(b)), lights),
                           nan=0.0)
        known = self.value[~np.isnan(self.value[:, 1]), 1]
        rms = float(np.sqrt(np.mean(known ** 2))) if known.size else 0.0
        scale = np.maximum(np.maximum(np.abs(va[:, 1]), np.abs(vb[:, 1])), np.abs(vm[:, 1])) + RMS_FLOOR * rms
        return np.abs(vm[:, 0] - 0.5 * (va[:, 0] + vb[:, 0])), np.maximum(scale, 1e-300), vm

    def close_splits(self, edges, split, length):
        """Splits made consistent: every geometric edge split on both sides, and every triangle
        with a split edge splitting its longest one too; no edge of a halo triangle split."""
        gid = self._geometric(edges)
        te = self.tri_edge
        frozen_g = np.zeros(int(gid.max()) + 1, bool)
        frozen_g[gid[te[self.fixed].reshape(-1)]] = True
        frozen = frozen_g[gid]
        longest = te[np.arange(len(te)), np.argmax(length[te], axis=1)]
        split = split & ~frozen
        while True:
            g = np.zeros(int(gid.max()) + 1, bool)
            g[gid[split]] = True
            split = g[gid] & ~frozen
            touched = split[te].any(axis=1)
            grow = ~split[longest[touched]] & ~frozen[longest[touched]]
            if not grow.any():
                return split
            split[longest[touched][grow]] = True

    def split(self, edges, split, at_mid):
        """One pass of splits: a vertex per split edge, each triangle cut by its template."""
        sel = np.flatnonzero(split)
        a, b = edges[sel, 0], edges[sel, 1]
        first = len(self.P)
        new_id = np.full(len(edges), -1, np.int64)
        new_id[sel] = first + np.arange(len(sel))
        # positions: the same expression for both sides of a geometric edge (a + b in id order is
        # commutative in floating point, so welded ends give one welded midpoint)
        mid = 0.5 * (self.P[a] + self.P[b])
        n = self.N[a] + self.N[b]
        length = np.linalg.norm(n, axis=1, keepdims=True)
        n = np.where(length > 1e-12, n / np.maximum(length, 1e-300), self.N[a])
        self.pos.append(mid)
        self.nrm.append(n)
        for f in self.extra:
            self.extra[f].append(0.5 * (self.extra[f][0][a] + self.extra[f][0][b]))
        for f in self.kinds:
            self.kinds[f].append(self.kinds[f][0][a])
        self.parent.append(self.parent[0][a])
        groups, ginv = np.unique(self._geometric(edges)[sel], return_inverse=True)
        self.pid = np.concatenate([self.pid, self.n_pid + ginv.reshape(-1)])
        self.n_pid += len(groups)
        self.value = np.concatenate([self.value, at_mid[sel]])   # NaN where the test did not evaluate it
        self._flat()
        kept = (new_id[self.tri_edge] < 0).all(axis=1)
        self.tri = cut_triangles(self.tri, new_id[self.tri_edge])
        self.fixed = np.r_[self.fixed[kept], np.zeros(len(self.tri) - int(kept.sum()), bool)]   # _cut's order

    def final_error(self, lights: RefineLights, smooth, min_edge):
        edges = self.edges()
        length = self.edge_lengths(edges)
        cand = np.flatnonzero(length > min_edge)
        if cand.size == 0:
            return 0.0, 0.0, 0
        d = lights.distance(self.midpoints(edges[cand]), limit=length[cand] / smooth)
        test = cand[length[cand] > smooth * d]
        if test.size == 0:
            return 0.0, 0.0, 0
        key = self._key(edges[test])
        known = np.isin(key, self.passed_key)
        rel = np.empty(len(test))
        rel[known] = self.passed_error[np.searchsorted(self.passed_key, key[known])]
        fresh = test[~known]
        if fresh.size:
            err, scale, _ = self.midpoint_error(edges[fresh], lights)
            rel[~known] = err / scale
        return float(np.sqrt(np.mean(rel ** 2))), float(rel.max()), int(fresh.size)

    def ordered(self, objects, untouched):
        """Receivers, triangles (the refined ones and the `untouched`) and object ranges, with each
        object's added vertices after its own."""
        owner0 = np.zeros(self.n0, np.int64)
        for k, (_, start, count) in enumerate(objects):
            owner0[start:start + count] = k
        owner = owner0[self.parent[0]]
        order = np.argsort(owner, kind="stable")      # originals keep their order, then the added
        inverse = np.empty_like(order)
        inverse[order] = np.arange(len(order))
        counts = np.bincount(owner, minlength=len(objects))
        starts = offsets(counts)[:-1]
        objs = [(name, int(s), int(c)) for (name, _, _), s, c in zip(objects, starts, counts)]
        added = [(name, int(c - c0)) for (name, _, c0), c in zip(objects, counts)]
        kw = {f: self.extra[f][0][order] for f in self.extra}
        rec = Receivers(self.P[order], self.N[order], kw.pop("albedo"))
        for f in self.kinds:
            setattr(rec, f, self.kinds[f][0][order])
        for f, v in kw.items():
            setattr(rec, f, v)
        tris = inverse[np.concatenate([self.tri, untouched])]
        tris = tris[np.argsort(owner[order][tris[:, 0]], kind="stable")]   # listed object by object, as collected
        rec.area = vertex_areas(rec.positions, tris)
        return rec, tris.astype(np.uint32).reshape(-1, 3), objs, added


def vertex_areas(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(M,) a third of the area of every triangle at each vertex: the surface it stands for."""
    tri = np.asarray(triangles, dtype=np.int64)
    area = np.zeros(len(positions))
    if len(tri):   # float32 is ample: the plan only samples by these weights
        P = np.asarray(positions, dtype=np.float32)
        a, b, c = (P[tri[:, k]] for k in range(3))
        u, v = b - a, c - a
        cx = u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1]
        cy = u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2]
        cz = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
        third = np.sqrt(cx * cx + cy * cy + cz * cz).astype(np.float64) / 6
        for k in range(3):
            area += np.bincount(tri[:, k], weights=third, minlength=len(P))
    return area


def cut_triangles(tri: np.ndarray, mid: np.ndarray) -> np.ndarray:
    """Triangles (T, 3) cut at the new vertices `mid` (T, 3) of their sides (-1: side not split;
    side k joins corners k and k + 1), each by the template of its split count, winding kept."""
    split = mid >= 0
    count = split.sum(1)
    out = [tri[count == 0]]
    # rotate each triangle so that its pattern is canonical: one split on side 0; two on sides 0, 1
    for c, canonical in ((1, (True, False, False)), (2, (True, True, False)), (3, (True, True, True))):
        sel = np.flatnonzero(count == c)
        if sel.size == 0:
            continue
        t, m, s = tri[sel], mid[sel], split[sel]
        rot = np.zeros(len(sel), np.int64)
        for r in (1, 2):   # side k of the rotated triangle is side k + r of the original
            rot = np.where(np.all(np.roll(s, -r, axis=1) == canonical, axis=1), r, rot)
        ix = (np.arange(3)[None, :] + rot[:, None]) % 3
        v = np.take_along_axis(t, ix, axis=1)
        m = np.take_along_axis(m, ix, axis=1)
        v0, v1, v2, m0, m1, m2 = v[:, 0], v[:, 1], v[:, 2], m[:, 0], m[:, 1], m[:, 2]
        if c == 1:
            out += [np.stack([v0, m0, v2], 1), np.stack([m0, v1, v2], 1)]
        elif c == 2:
            out.append(np.stack([m0, v1, m1], 1))
            out += [np.stack([v0, m0, m1], 1), np.stack([v0, m1, v2], 1)]
        else:
            out += [np.stack([v0, m0, m2], 1), np.stack([m0, v1, m1], 1), np.stack([m2, m1, v2], 1),
                    np.stack([m0, m1, m2], 1)]
    return np.concatenate(out).astype(np.int64)
