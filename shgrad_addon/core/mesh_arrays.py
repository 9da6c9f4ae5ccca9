"""mesh_arrays: the array work of turning a mesh's faces and corners into lights and receivers.

Plain numpy on the arrays blender/collect.py reads from an evaluated mesh (vertex
positions, corner -> vertex, face loop ranges, loop triangles, corner normals, UVs):
emissive faces as world polygons (whole when planar, their loop triangles when not),
split into one-sided polygons per emitting side; corners welded into receiver vertices;
normals through the inverse transpose; textures sampled at the corners and averaged per
vertex; sRGB decoded to linear. bpy-free, so that blender/ does no maths.
"""
from __future__ import annotations

import numpy as np

from .light_shapes import polygon_shape

# A face is kept whole when no vertex leaves its Newell plane by more than this
# fraction of its size (the kernel refuses beyond 1e-6; float32 meshes rotated in
# float64 land around 1e-7, so this leaves margin both ways).
PLANAR_TOL = 1e-7
# Zero-area test, a little stricter than the kernel's (area < 1e-13 size^2).
AREA_TOL = 1e-12
# Split normals are grouped on a grid of 2^-19 (2e-6, invisible in shading); each
# component then needs 0 .. 2^20 after the offset: three 21-bit fields in an int64.
NORMAL_QUANTUM_BITS = 19


def srgb_to_linear(c):
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def has_area(area2, size):
    """Which polygons of polygon_shape's (twice the area, size) have an area (AREA_TOL)."""
    return area2 > 2 * AREA_TOL * size ** 2


def faces_corners(loop_start, loop_total, faces):
    """Corner indices of `faces`, concatenated, and each corner's position in its face."""
    counts = loop_total[faces]
    total = int(counts.sum())
    first = np.repeat(np.cumsum(counts) - counts, counts)
    within = np.arange(total) - first
    return np.repeat(loop_start[faces], counts) + within, counts


def face_polygons(world, corner_vert, loop_start, loop_total, tri_corners, tri_face, faces):
    """The faces `faces` of a mesh with vertices at `world`, as polygons for a LightSet.

    Returns (polys, face_of, degenerate, nonplanar): polys, a list of (E, 3) arrays in
    Blender's winding, are the planar faces whole (in `faces` order), then the loop
    triangles with an area of the non-planar ones; face_of, the face of each; degenerate
    and nonplanar, masks over `faces` (a zero-area face gives no polygon)."""
    corners, counts = faces_corners(loop_start, loop_total, faces)
    P = world[corner_vert[corners]]
    area2, size, off = polygon_shape(P, counts)
    degenerate = ~has_area(area2, size)
    nonplanar = (off > PLANAR_TOL * size) & ~degenerate
    keep = ~degenerate & ~nonplanar
    starts = np.cumsum(counts) - counts
    polys, face_of = [], []
    keep_idx = np.flatnonzero(keep)
    if keep_idx.size:
        split = np.split(P, starts[1:]) if len(starts) > 1 else [P]
        polys = [split[i] for i in keep_idx]
        face_of = list(faces[keep_idx])
    # non-planar faces: their loop triangles (planar by construction)
    if nonplanar.any():
        bad_faces = faces[nonplanar]
        sel = np.isin(tri_face, bad_faces)
        tris = world[corner_vert[tri_corners[sel]]]       # (t, 3, 3)
        tri_face = tri_face[sel]
        ta2, tsize, _ = polygon_shape(tris.reshape(-1, 3), np.full(len(tris), 3))
        ok = has_area(ta2, tsize)
        polys += list(tris[ok])
        face_of += list(tri_face[ok])
    return polys, face_of, degenerate, nonplanar


def sided_polygons(polys, front, back, seen, flip):
    """Emitting polygons as the LightSet takes them, from each face's (polys[i]) radiance on
    its front (front[i]) and back (back[i]) side: one two-sided polygon where both sides
    are the same, else a one-sided one per emitting side (the back one reversed).
    Returns (polygons, radiance, two_sided, index of the source polygon, seen)."""
    # Blender's CCW (face normal) is the front; a mirroring transform reverses the
    # world winding, so reverse the vertices to keep CCW on the front side.
    fwd = [p[::-1].copy() if flip else p for p in polys]
    out_p, out_L, out_two, out_i, out_seen = [], [], [], [], []
    same = np.all(front == back, axis=1)
    for i, p in enumerate(fwd):
        if same[i]:
            out_p.append(p); out_L.append(front[i]); out_two.append(True); out_i.append(i)
            out_seen.append(seen[i])
            continue
        if np.any(front[i] != 0):
            out_p.append(p); out_L.append(front[i]); out_two.append(False); out_i.append(i)
            out_seen.append(seen[i])
        if np.any(back[i] != 0):
            out_p.append(p[::-1].copy()); out_L.append(back[i]); out_two.append(False); out_i.append(i)
            out_seen.append(seen[i])
    return out_p, np.array(out_L).reshape(-1, 3), out_two, out_i, out_seen


def group_pairs(a, b):
    """Group ids (0 .. G-1) of the pairs (a[i], b[i]), int64 arrays.

    One quicksort of a 64-bit mix of both keys (np.unique on pairs is ~5x slower
    on millions of corners). Equal pairs always get the same id; two different
    pairs never do (neighbours are compared on both keys, not on the mix). A mix
    collision can only split one group in two, which duplicates a vertex and
    changes no shading."""
    n = len(a)
    if n == 0:
        return np.zeros(0, np.int64)
    h = a.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15) ^ b.astype(np.uint64)   # wraps mod 2^64
    order = np.argsort(h)
    hs, as_, bs = h[order], a[order], b[order]
    new = np.empty(n, dtype=bool)
    new[0] = True
    new[1:] = (hs[1:] != hs[:-1]) | (as_[1:] != as_[:-1]) | (bs[1:] != bs[:-1])
    ids = np.empty(n, dtype=np.int64)
    ids[order] = np.cumsum(new) - 1
    return ids


def weld_corners(corner_vert, corner_mat, corner_normals, corner_ok, n_vertices, n_materials):
    """One output vertex per distinct (vertex, material, split normal) among the corners
    where corner_ok. Returns (out, first): each corner's output vertex (-1 for the others)
    and a representative corner of each output vertex. The mesh's vertices come first, in
    their order (a corner like its vertex's representative corner maps to it), then the
    splits."""
    cv, cmat = corner_vert, corner_mat
    C = len(cv)
    # Normals are compared quantized (2^-19): flat coplanar faces get float32 normals
    # that differ in the last bits and must not split. Only the corners unlike their
    # vertex's representative (hard edges, material borders) need the sort.
    q = np.rint(corner_normals * np.float32(1 << NORMAL_QUANTUM_BITS)).astype(np.int64) + (1 << NORMAL_QUANTUM_BITS)
    nkey = (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]          # 3 x 21 bits, no carries
    idx = np.flatnonzero(corner_ok)
    rep = np.full(n_vertices, -1, dtype=np.int64)
    rep[cv[idx]] = idx
    rc = rep[cv[idx]]
    same = np.zeros(C, dtype=bool)
    same[idx] = (cmat[idx] == cmat[rc]) & (nkey[idx] == nkey[rc])
    used = rep >= 0
    vid = np.cumsum(used) - 1                   # output id of each used vertex
    n_main = int(used.sum())
    out = np.full(C, -1, dtype=np.int64)
    out[same] = vid[cv[same]]
    rest = np.flatnonzero(corner_ok & ~same)
    if rest.size:
        out[rest] = n_main + group_pairs(cv[rest] * n_materials + cmat[rest], nkey[rest])
    n_out = int(out.max()) + 1
    first = np.full(n_out, -1, dtype=np.int64)
    sel = np.flatnonzero(corner_ok)
    first[out[sel]] = sel
    return out, first


def world_normals(M, normals):
    """`normals` (N, 3) of a mesh transformed by M, as unit vectors (the inverse transpose).
    Returns (normals, how many had no direction: +Z for those)."""
    normal_matrix = np.linalg.inv(M[:3, :3]).T
    n = normals.astype(np.float64) @ normal_matrix.T
    length = np.linalg.norm(n, axis=1)
    bad = ~(length > 1e-30) | ~np.isfinite(length)
    if bad.any():
        # degenerate faces have no normal; any unit vector keeps the arrays valid
        n[bad] = (0.0, 0.0, 1.0)
        length[bad] = 1.0
    n /= length[:, None]
    return n, int(bad.sum())


def texture_per_vertex(pixels, uv, ids, n):
    """An (H, W, 3) image sampled at corners' `uv` (nearest texel, repeat extension:
    Cycles' default) and averaged per output vertex (`ids`, 0 .. n-1).
    Returns (means, has): the means of the vertices that have a corner, and which."""
    h, w = pixels.shape[:2]
    uv = uv.astype(np.float64)
    x = np.floor(uv[:, 0] * w).astype(np.int64) % w
    y = np.floor(uv[:, 1] * h).astype(np.int64) % h
    samples = pixels[y, x]
    cnt = np.bincount(ids, minlength=n).astype(np.float64)
    acc = np.stack([np.bincount(ids, weights=samples[:, k], minlength=n) for k in range(3)], 1)
    has = cnt > 0
    return acc[has] / cnt[has, None], has
