"""Closed triangle meshes for the occlusion tests (tests/native, tests/core)."""
from __future__ import annotations

import numpy as np


def icosphere(subdivisions, radius=1.0, centre=(0.0, 0.0, 0.0)):
    """Closed, consistently wound triangle mesh with shared vertices."""
    t = (1 + 5 ** 0.5) / 2
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
         [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6],
         [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
         [8, 6, 7], [9, 8, 1]]
    v = [np.array(p, float) / np.linalg.norm(p) for p in v]
    for _ in range(subdivisions):
        cache, nf = {}, []

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = v[a] + v[b]
                v.append(m / np.linalg.norm(m))
                cache[key] = len(v) - 1
            return cache[key]
        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            nf += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        f = nf
    return np.asarray(centre) + radius * np.array(v), np.array(f, dtype=np.int32)


def sheet(z, x0, x1, y0, y1, n, up):
    """An n x n grid of quads on the plane z over [x0, x1] x [y0, y1], as (vertices, triangles,
    normals): triangles counter-clockwise seen from +z when `up` (normals +z), else flipped
    (normals -z)."""
    xs, ys = np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1)
    x, y = np.meshgrid(xs, ys, indexing="ij")
    v = np.c_[x.ravel(), y.ravel(), np.full(x.size, z)]
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    t = np.r_[np.c_[a, a + n + 1, a + n + 2], np.c_[a, a + n + 2, a + 1]]
    return v, (t if up else t[:, ::-1]), np.tile([0.0, 0.0, 1.0 if up else -1.0], (len(v), 1))
