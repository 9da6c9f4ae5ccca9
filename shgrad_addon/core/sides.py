"""Receiver sides: shade each surface from the side the lights reach, whatever way its
normals point.

Cycles shades a surface from whichever side a ray arrives on: a wall whose normals
point out of the room (a mirrored object, an imported model, a plane placed by
hand) is lit inside as if they pointed in. The preview's transfer is made from
the vertex normal, so lit_sides decides, per receiver triangle, which of its two
sides any light can reach:

  - a light reaches the side(s) of a vertex's tangent plane its corners lie on, and
    a one-sided light only vertices in the half-space its front faces;
  - a closed object (every edge shared by two of its triangles) with no light
    inside it is only ever seen and lit from outside: its front only (a sphere
    under a lamp must not get its inside lit);
  - a material with Backface Culling shows its front only (the viewport hides
    the back), so its faces keep their front whatever reaches their back;
  - a world (an environment, a true sphere round every receiver) lights both sides
    but decides nothing: it alone does not make a face double (_local).

A triangle lit on its back only is flipped: its vertices' normals negated in place
and its winding reversed, which costs nothing. A triangle lit on both sides keeps
its front and gets a back copy: the back's vertices are copies with negated normals
(added after the object's own), its winding reversed. Every triangle stays
counter-clockwise around its vertices' normals, so the renderers pick the side by
facing (back-face culling; render/faces.py gives one-sided triangles the reversed
twin that keeps them visible from behind).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._arrays import offsets
from .lights import LightSet, polygon_geometry
from .receivers import Receivers

# objects of more triangles are checked for being closed (one sort of their edges) before the
# per-vertex test (vertices x light corners), which a closed object lit from outside does not need
CLOSED_FIRST_TRIANGLES = 20_000


@dataclass(frozen=True)
class Sides:
    """The receivers with each triangle on the side(s) the lights reach.

    flipped: receiver vertices whose normals were negated in place (lit from behind only);
    doubled: how many back copies were added (lit on both sides), after each object's own
    vertices; key: a digest-ready array of the decision (per original triangle: 1 front,
    2 back, 3 both) so a later bake can tell whether the same sides still hold."""
    receivers: Receivers
    triangles: np.ndarray
    objects: list
    flipped: int
    doubled: int
    key: np.ndarray

    def describe(self) -> str:
        if not self.flipped and not self.doubled:
            return ""
        return (f"two-sided receivers: {self.flipped} vertices shaded from their back (the lights are behind "
                f"their normals), {self.doubled} copied to shade both sides")


def lit_sides(lights: LightSet, receivers: Receivers, triangles, objects=None, *, chunk: int = 1 << 22) -> Sides:
    """Which side of each receiver triangle the lights reach, as a mesh of the lit sides (see the
    module docstring). triangles (T, 3) index receivers, CCW around the normals, listed object by
    object; objects: (name, first vertex, count) ranges (default: one)."""
    M = len(receivers)
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    objects = [("", 0, M)] if objects is None else [tuple(o) for o in objects]
    front_v, back_v = np.ones(M, bool), np.zeros(M, bool)
    local_spheres = _local(lights.spheres, receivers.positions)
    starts = np.array([o[1] for o in objects], np.int64)
    tri_owner_all = np.searchsorted(starts, tri[:, 0], side="right") - 1 if len(tri) else np.zeros(0, np.int64)
    for k, (_, start, count) in enumerate(objects):
        mine = tri[tri_owner_all == k]
        rows = slice(start, start + count)
        flat = count > 0 and bool(np.all(receivers.normals[rows] == receivers.normals[start]))   # never closed
        if len(mine) > CLOSED_FIRST_TRIANGLES and not flat and _closed(receivers.positions, mine) \
                and not _contains_a_light(lights, receivers.positions, mine):
            continue   # seen and lit from outside only: its front (the test below would say so too)
        front_v[rows], back_v[rows] = _vertex_sides(lights, receivers.positions[rows], receivers.normals[rows], chunk)
        if len(local_spheres):
            s_front, s_back = _sphere_sides(local_spheres, receivers.positions[rows], receivers.normals[rows], chunk)
            front_v[rows] |= s_front
            back_v[rows] |= s_back
    if receivers.culled is not None:
        back_v &= ~receivers.culled     # Backface Culling: the front side only, however it is lit
    if not back_v.any():   # no light behind any receiver (the usual scene): nothing to change
        return Sides(receivers, tri.astype(np.uint32), objects, 0, 0, np.ones(len(tri), np.int8))
    front_t = front_v[tri].any(axis=1)
    back_t = back_v[tri].any(axis=1)
    owner = np.zeros(M, np.int64)
    for k, (_, start, count) in enumerate(objects):
        owner[start:start + count] = k
    tri_owner = owner[tri[:, 0]] if len(tri) else np.zeros(0, np.int64)
    for k in np.unique(tri_owner[back_t]).tolist():
        mine = np.flatnonzero(tri_owner == k)
        if _closed(receivers.positions, tri[mine]) and not _contains_a_light(lights, receivers.positions, tri[mine]):
            back_t[mine] = False
    front_t |= ~back_t                      # unlit triangles keep their front
    key = front_t.astype(np.int8) + 2 * back_t.astype(np.int8)
    need_front = np.zeros(M, bool)
    need_back = np.zeros(M, bool)
    need_front[tri[front_t].reshape(-1)] = True
    need_back[tri[back_t].reshape(-1)] = True
    flip = need_back & ~need_front
    copy = np.flatnonzero(need_back & need_front)
    if not flip.any() and copy.size == 0:
        return Sides(receivers, tri.astype(np.uint32), objects, 0, 0, key)
    # new order: each object's own vertices, then its back copies
    src = np.concatenate([np.arange(M), copy])
    src_owner = owner[src]
    order = np.argsort(src_owner, kind="stable")
    new_of = np.empty(len(src), np.int64)
    new_of[order] = np.arange(len(src))
    front_id = new_of[:M]
    back_id = np.full(M, -1, np.int64)      # the vertex a back triangle uses: itself flipped, or its copy
    back_id[flip] = front_id[flip]
    back_id[copy] = new_of[M + np.arange(copy.size)]
    negate = np.zeros(len(src), bool)
    negate[np.flatnonzero(flip)] = True
    negate[M:] = True
    normals = receivers.normals[src] * np.where(negate, -1.0, 1.0)[:, None]
    out = Receivers(receivers.positions[src][order], normals[order], receivers.albedo[src][order])
    for f in Receivers.CONTINUOUS_FIELDS[1:] + Receivers.DISCRETE_FIELDS:
        value = getattr(receivers, f)
        if value is not None:
            setattr(out, f, value[src][order])
    # both sides of a doubled face are marked: refinement may split the two differently (each
    # side its own lighting), so the renderers cannot pair them by position; they cull by this
    doubled = np.zeros(len(src), bool)
    doubled[copy] = True
    doubled[M:] = True
    out.doubled = doubled[order] if receivers.doubled is None else (doubled | receivers.doubled[src])[order]
    if receivers.emission_back is not None:
        # the sides shaded from behind show what the back emits (a one-sided emissive receiver)
        emission = receivers.emission if receivers.emission is not None else np.zeros_like(receivers.emission_back)
        shown = np.where(negate[:, None], receivers.emission_back[src], emission[src])
        out.emission = shown[order]
        out.emission_back = None
    parts, part_owner = [], []
    if front_t.any():
        parts.append(front_id[tri[front_t]])
        part_owner.append(tri_owner[front_t])
    if back_t.any():
        parts.append(back_id[tri[back_t]][:, ::-1])
        part_owner.append(tri_owner[back_t])
    tris = np.concatenate(parts)
    tris = tris[np.argsort(np.concatenate(part_owner), kind="stable")]
    counts = np.bincount(src_owner, minlength=len(objects))
    starts = offsets(counts)[:-1]
    objs = [(name, int(s), int(c)) for (name, _, _), s, c in zip(objects, starts, counts)]
    return Sides(out, tris.astype(np.uint32), objs, int(flip.sum()), int(copy.size), key)


def _vertex_sides(lights: LightSet, p: np.ndarray, n: np.ndarray, chunk: int):
    """Per vertex: can a light reach the front (the normal's half-space), the back?

    Exact for planar polygons: a light reaches a side of a vertex's tangent plane when one of
    its corners lies strictly on that side, and a one-sided light lights only the half-space
    its front faces (a vertex in its plane sees it edge-on: no light). Heights are dot
    products, so each chunk is two matrix products."""
    M = len(p)
    front, back = np.zeros(M, bool), np.zeros(M, bool)
    keep = np.flatnonzero(np.any(lights.radiance != 0, axis=1))
    if len(keep) == 0 or M == 0:
        return front, back
    lit = lights.subset(keep)
    starts, c, r, ln, _ = polygon_geometry(lit)
    V = lit.vertices
    one_sided = ~lit.two_sided
    offset = np.einsum("ij,ij->i", c, ln)
    height = np.einsum("ij,ij->i", p, n)
    extent = float(np.abs(p).max()) + 1e-300
    if np.all(n == n[0]) and np.ptp(height) <= 1e-12 * extent:
        # a flat object: one tangent plane, so which side each light reaches is decided once;
        # only whether a vertex is on a one-sided light's front varies (one matrix product)
        corner = V @ n[0] - height[0]
        above = np.maximum.reduceat(corner, starts[:-1]) > 0
        below = np.minimum.reduceat(corner, starts[:-1]) < 0
        # a light whose plane misses the object's box lights all of it or none of it
        box = np.array(np.meshgrid(*zip(p.min(0), p.max(0)), indexing="ij")).reshape(3, -1).T
        side = box @ ln.T - offset[None, :]
        whole = ~one_sided | np.all(side > 0, axis=0)
        none = one_sided & np.all(side <= 0, axis=0)
        front = np.full(M, bool(np.any(whole & above)))
        back = np.full(M, bool(np.any(whole & below)))
        cut = np.flatnonzero(~whole & ~none & (above | below))
        if cut.size:
            emits = p @ ln[cut].T - offset[None, cut] > 0
            front |= np.any(emits & above[cut], axis=1)
            back |= np.any(emits & below[cut], axis=1)
        return front, back
    # Each light's bounding sphere decides most (vertex, light) pairs by one matrix product:
    # a sphere wholly above (below) the tangent plane puts every corner there. Only pairs whose
    # sphere the plane cuts look at the corners.
    counts = np.diff(starts)
    step = max(1, chunk // max(len(lit), 1))
    for s in range(0, M, step):
        ps, ns = p[s:s + step], n[s:s + step]
        h = np.einsum("ij,ij->i", ps, ns)
        centre = ns @ c.T - h[:, None]                                        # (m, P) centre over the plane
        emits = ~one_sided[None, :] | (ps @ ln.T - offset[None, :] > 0)      # vertex on the light's front side
        above = centre > r[None, :]
        below = centre < -r[None, :]
        vi, lj = np.nonzero(emits & ~above & ~below)
        if vi.size:
            k = np.repeat(np.arange(vi.size), counts[lj])
            corner_row = np.repeat(starts[lj], counts[lj]) + (np.arange(k.size) - np.repeat(np.cumsum(counts[lj])
                                                                                          - counts[lj], counts[lj]))
            height = np.einsum("ij,ij->i", V[corner_row], ns[vi[k]]) - h[vi[k]]
            first = np.cumsum(counts[lj]) - counts[lj]
            above[vi, lj] = np.maximum.reduceat(height, first) > 0
            below[vi, lj] = np.minimum.reduceat(height, first) < 0
        front[s:s + step] = np.any(emits & above, axis=1)
        back[s:s + step] = np.any(emits & below, axis=1)
    return front, back


_MIX = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9], dtype=np.uint64)


def _maybe_closed(positions: np.ndarray, tri: np.ndarray) -> bool:
    """False when some geometric edge is surely used an odd number of times (an open mesh: its
    border edges are used once), in O(T) without a sort: the XOR over every edge use of a
    symmetric hash of its ends' position hashes is 0 when each edge is used twice. True can be
    a collision (about 2^-64) or an even count above two; _closed decides those."""
    bits = np.ascontiguousarray(positions, dtype=np.float64).view(np.uint64).reshape(-1, 3)
    with np.errstate(over="ignore"):
        h = (bits * _MIX).sum(axis=1, dtype=np.uint64)
        h ^= h >> np.uint64(31)
        h *= np.uint64(0xBF58476D1CE4E5B9)
        a = h[tri]
        b = np.roll(a, -1, axis=1)
        edge = (a * b) ^ (a + b)          # the same for (a, b) and (b, a)
        edge ^= edge >> np.uint64(29)
        edge *= np.uint64(0x94D049BB133111EB)
    return int(np.bitwise_xor.reduce(edge, axis=None)) == 0


def _local(spheres, positions: np.ndarray):
    """The spheres that light receivers from somewhere: not a true sphere round all of them (a
    world). A world lights every surface from both sides, but does not make a face double: a
    face doubled for other lights gets the world on both sides, any other shows its front's
    shading from behind (where Cycles would show the world's light on its back), which keeps
    open dense meshes (floors, terrain) from doubling in every scene with a world."""
    if len(spheres) == 0 or len(positions) == 0:
        return spheres
    lo, hi = positions.min(0), positions.max(0)
    far = np.maximum(np.abs(lo - spheres.centres), np.abs(hi - spheres.centres))
    world = ~spheres.soft & (np.linalg.norm(far, axis=1) < spheres.radii)
    return spheres if not world.any() else spheres.take(np.flatnonzero(~world))


def _sphere_sides(spheres, p: np.ndarray, n: np.ndarray, chunk: int):
    """Per vertex: does a sphere light reach the front of its tangent plane, the back? A sphere
    reaches the side(s) its body lies on (centre height within its radius: both)."""
    lit = np.flatnonzero(np.any(spheres.radiance != 0, axis=1))
    front, back = np.zeros(len(p), bool), np.zeros(len(p), bool)
    if lit.size == 0:
        return front, back
    c, r = spheres.centres[lit], spheres.radii[lit]
    step = max(1, chunk // len(lit))
    for s in range(0, len(p), step):
        h = n[s:s + step] @ c.T - np.einsum("ij,ij->i", p[s:s + step], n[s:s + step])[:, None]
        front[s:s + step] = np.any(h > -r[None], axis=1)
        back[s:s + step] = np.any(h < r[None], axis=1)
    return front, back


def _closed(positions: np.ndarray, tri: np.ndarray) -> bool:
    """Every geometric edge (vertices welded by position) used by exactly two triangles."""
    if len(tri) == 0 or not _maybe_closed(positions, tri):
        return False
    used = np.unique(tri)
    _, pid = np.unique(positions[used], axis=0, return_inverse=True)
    remap = np.full(int(tri.max()) + 1, -1, np.int64)
    remap[used] = pid.reshape(-1)
    t = remap[tri]
    a = np.concatenate([t[:, 0], t[:, 1], t[:, 2]])
    b = np.concatenate([t[:, 1], t[:, 2], t[:, 0]])
    n = np.int64(len(used))
    _, uses = np.unique(np.minimum(a, b) * n + np.maximum(a, b), return_counts=True)
    return bool(np.all(uses == 2))


def _contains_a_light(lights: LightSet, positions: np.ndarray, tri: np.ndarray) -> bool:
    """Does any light's centroid (a sphere's centre) lie inside this closed mesh (winding number
    over 1/2)? A sphere larger than the mesh (a world, a sun far away) is not inside it."""
    if lights.light_count == 0:
        return False
    lo, hi = positions[tri].min(axis=(0, 1)), positions[tri].max(axis=(0, 1))
    small = lights.spheres.radii < np.linalg.norm(hi - lo)
    c = np.concatenate([polygon_geometry(lights)[1], lights.spheres.centres[small]])
    inside_box = np.flatnonzero(np.all((c >= lo) & (c <= hi), axis=1))
    for j in inside_box.tolist():
        a, b, d = (positions[tri[:, k]] - c[j] for k in range(3))
        la, lb, ld = (np.linalg.norm(v, axis=1) for v in (a, b, d))
        num = np.einsum("ij,ij->i", a, np.cross(b, d))
        den = la * lb * ld + np.einsum("ij,ij->i", a, b) * ld + np.einsum("ij,ij->i", b, d) * la \
            + np.einsum("ij,ij->i", d, a) * lb
        if abs(float(np.sum(2 * np.arctan2(num, den)))) > 2 * np.pi:   # |winding| > 1/2
            return True
    return False
