"""Receiver refinement: sample points where the lighting needs them, not only
at the artist's vertices.

The preview shades per vertex and the rasteriser interpolates linearly across
each triangle (Gouraud). On a 4-vertex floor under a light that misses the
pool of light entirely. refine_receivers subdivides the receiver triangles
into a preview mesh (the original mesh is never touched) until linear
interpolation between sample points meets the tolerance:

  1. sampling density: an edge longer than SAMPLING_RATIO x its distance to
     the nearest light that can light it is split, without looking at the
     lighting. A light at distance d makes features no smaller than ~d (its
     pool, its falloff), so afterwards no feature can hide inside a triangle
     between the points the next step tests;
  2. measured error: for every edge longer than smooth_ratio(tolerance) x
     that distance, the unshadowed diffuse radiance is evaluated at the edge's
     midpoint (with the normal and albedo a new vertex there would get) and
     compared with the mean of its two ends, which is what linear
     interpolation shows there. The edge is split when they differ by more
     than the tolerance of the local radiance (plus a small share of the
     scene's RMS, so that near-black regions are not chased). Shorter edges
     are within the tolerance by the smoothness bound alone (err ~ 3/8 (l/d)^2
     for a light at distance d), so dense meshes cost one distance test per
     edge and no evaluation.

Splits are decided per geometric edge (vertices welded by position), so two
triangles that share an edge split it together even across hard edges and
material borders: the preview mesh has no T-junctions. A triangle with any
split edge also splits its longest edge (Rivara's rule), which keeps the
triangles' shapes from degrading, and is cut by one of three templates (1, 2
or 3 split edges) that keep its winding. A new vertex lies on its parent
edge, with the mean of the two ends' normals (renormalised: what Cycles
shades on smooth faces) and their mean albedo; its discrete material fields
(bsdf, culled) are those of the first end, which are the same as the second's since
collect splits vertices at material borders.

The radiance evaluated here is exact per point SH at REFERENCE_ORDER (the
kernel's sh_eval, every light), not the grid: the refinement runs before the
plan, which then places the grid on the refined receivers. It is the
lighting at bake time: a light moved later keeps the preview mesh of the
bake (its error is then no longer bounded by this step; re-bake to refine).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from .errors import InvalidInputError
from .lights import PLANE_EPSILON, LightSet, light_geometry
from .receivers import Receivers
from .refine_mesh import REFERENCE_ORDER, RefiningMesh
from .sides import lit_sides

SAMPLING_RATIO = 1.0          # step 1: edges longer than this x their light distance are split unseen
MIN_EDGE_FRACTION = 1e-4      # no edge is split below this fraction of the receivers' bounding diagonal,
LIGHT_SCALE_EDGES = 100.0     # ... or of this many times the smallest light's bounding radius
MAX_PASSES = 24
HALO_OBJECT_TRIANGLES = 50_000  # larger objects are refined only near where they need it (_region)
RECHECK_SLACK = 1.5           # a mesh refined before is split again only where it errs by 1.5 x tolerance
DEFAULT_MAX_ADDED = 2_000_000


def smooth_ratio(tolerance: float) -> float:
    """Edges shorter than this x their distance to the nearest light are within `tolerance`
    without a test: a light at distance d curves the radiance by at most ~3 B / d^2 (a small
    light straight above: B ~ (1 + r^2/d^2)^-2), so linear interpolation over an edge of length
    l errs by ~ 3/8 (l/d)^2 of B."""
    return float(np.sqrt(8.0 * tolerance / 3.0))


@dataclass(frozen=True, eq=False)
class Refinement:
    """The preview mesh and what making it cost.

    receivers / triangles / objects: the refined receivers; each object's original vertices
    come first in its range, in their original order, then the vertices refinement added.
    error_rms / error_max: the midpoint test's error over the final mesh's tested edges,
    relative to the local scale the test uses (the a-posteriori estimate of what linear
    interpolation between the sample points still misses; 0 when no edge needed a test)."""
    receivers: Receivers
    triangles: np.ndarray
    objects: list
    original_vertices: int
    original_triangles: int
    passes: int = 0
    evaluated_points: int = 0
    error_rms: float = 0.0
    error_max: float = 0.0
    limited: str = ""
    seconds: float = 0.0
    added_per_object: list = field(default_factory=list)
    sides: str = ""                   # what core/sides.py did (refined_scene), '' when nothing
    sides_key: np.ndarray | None = None

    @property
    def added(self) -> int:
        return len(self.receivers) - self.original_vertices

    @property
    def added_bytes(self) -> int:
        """Memory of the added vertices (float64 position, normal, albedo) and triangles (uint32)."""
        return self.added * 9 * 8 + (len(self.triangles) - self.original_triangles) * 12

    def describe(self) -> str:
        sides = f"; {self.sides}" if self.sides else ""
        if self.added == 0:
            return (f"receivers: no sample points needed beyond the {self.original_vertices} vertices "
                    f"(midpoint error RMS {self.error_rms:.1e}, max {self.error_max:.1e}){sides}")
        where = ", ".join(f"{name} +{n}" for name, n in self.added_per_object if n)
        text = (f"receivers refined: {self.added} sample points added to {self.original_vertices} vertices "
                f"({where}), {len(self.triangles)} triangles, {self.added_bytes / 2**20:.1f} MiB, "
                f"{self.seconds:.2f} s; linear interpolation between them errs by RMS {self.error_rms:.1e}, "
                f"max {self.error_max:.1e} of the local radiance at edge midpoints")
        return text + (f"; stopped early: {self.limited}" if self.limited else "") + sides


@dataclass(frozen=True)
class ShadowProbe:
    """Shadowed radiance for the midpoint test of a shadowed bake: the occluders, where rays end
    (shadow.LightEnds) and the rays per point; `noise` is the relative RMS error of a traced
    transfer (shadow.rays_for_tolerance's model), which the test allows for three times over."""
    scene: object
    ends: object
    rays: int

    @property
    def noise(self) -> float:
        from .shadow import STRATIFIED_C
        return STRATIFIED_C * self.rays ** -0.75

    def transfer(self, points, normals) -> np.ndarray:
        from .shadow import shadowed_transfer_vectors
        return shadowed_transfer_vectors(self.scene, points, normals, REFERENCE_ORDER, self.rays, ends=self.ends)


SHADOW_SMOOTH_SHARE = 0.25    # shadowed: edges down to this x the unshadowed smoothness bound are tested
SHADOW_MAX_GROWTH = 1.0       # the shadowed pass adds at most this x the unshadowed preview mesh's points
SHADOW_PROBE_RAYS = 64        # rays per point of the shadowed test: its noise (3 sigma ~ 8 %) is allowed for, so only
                              # shadow edges of more contrast split; more rays would chase finer ones at 4x the cost


def refine_receivers(lights: LightSet, receivers: Receivers, triangles, tolerance: float = 0.01, *,
                     objects=None, max_added: int = DEFAULT_MAX_ADDED, slack: float = 1.0,
                     shadows: ShadowProbe | None = None) -> Refinement:
    """Subdivides receiver triangles until linear interpolation of the diffuse radiance between
    sample points meets `tolerance` (see the module docstring). shadows: the test interpolates
    what shadowing takes from the radiance instead (shadowed minus unshadowed: for a mesh refined
    for the unshadowed radiance already), relative to the shadowed radiance's scale; edges down to
    SHADOW_SMOOTH_SHARE x the smoothness bound are tested (a shadow's edge is sharper than its
    light's falloff), each split when it errs by more than the tolerance plus three times the
    trace's noise.

    triangles: (T, 3) indices into receivers, counter-clockwise around the normals; objects: the
    receivers' (name, first vertex, count) ranges (default: one unnamed range); max_added: the
    most vertices refinement may add (it stops at the first pass that would exceed it and says so);
    slack: an edge is split by the test when it errs by more than slack x tolerance (refined_scene
    uses RECHECK_SLACK on a mesh refined before, so that a re-check does not chase the small shifts
    of the scale that the added points themselves cause).
    """
    t0 = time.perf_counter()
    if not 0 < tolerance < 1:
        raise InvalidInputError(f"tolerance must be in (0, 1), got {tolerance}")
    M = len(receivers)
    tri = np.asarray(triangles)
    if tri.ndim != 2 or tri.shape[1] != 3 or (tri.size and not np.issubdtype(tri.dtype, np.integer)):
        raise InvalidInputError(f"triangles must be an integer array of shape (T, 3), got {tri.dtype} {tri.shape}")
    tri = tri.astype(np.int64)
    if tri.size and (tri.min() < 0 or tri.max() >= M):
        raise InvalidInputError(f"triangles index vertices 0..{M - 1}, found {int(tri.min())}..{int(tri.max())}")
    objects = [("", 0, M)] if objects is None else [tuple(o) for o in objects]
    lit = RefineLights(lights, receivers.positions.min(0) if M else None, receivers.positions.max(0) if M else None)
    lit.shadows = shadows
    diag = float(np.linalg.norm(receivers.positions.max(0) - receivers.positions.min(0))) if M else 0.0
    # the floor on edge lengths scales with the receivers and, where they dwarf a light, with the
    # light (a 1 km floor under a 10 cm panel needs edges of a few cm, not 1e-4 of a km)
    light_scale = float(lit.radius.min()) if len(lit) else diag
    min_edge = MIN_EDGE_FRACTION * min(diag, LIGHT_SCALE_EDGES * light_scale)
    smooth = smooth_ratio(tolerance) * (SHADOW_SMOOTH_SHARE if shadows is not None else 1.0)
    # only objects with a triangle that may need it (and those they may share edges with) are refined
    work, need = (_objects_to_refine(receivers.positions, tri, objects, lit, smooth, min_edge)
                  if len(lit) and diag > 0 else (np.zeros(len(tri), bool), None))
    if not work.any():   # nothing to refine: the receivers as they are (sampled by count, as before)
        return Refinement(receivers, tri.astype(np.uint32), objects, M, len(tri), seconds=time.perf_counter() - t0,
                          added_per_object=[(o[0], 0) for o in objects])
    # within those objects, the triangles that may need it, and around them a halo of the
    # triangles touching them, kept as they are: their edges are never split, so the rest of a
    # dense mesh next to a small light stays out of every pass
    region, halo = _region(receivers.positions, tri, np.flatnonzero(work), objects, need)
    mesh = RefiningMesh(receivers, np.concatenate([tri[region], tri[halo]]),
                 fixed=np.r_[np.zeros(len(region), bool), np.ones(len(halo), bool)])
    work = np.zeros(len(tri), bool)
    work[region] = work[halo] = True
    passes, evaluated, limited = _refine(mesh, lit, tolerance * slack, smooth, min_edge, max_added)
    err_rms, err_max = 0.0, 0.0
    if len(mesh.tri) and _may_need(mesh.P, mesh.tri, lit, smooth, min_edge).any():
        err_rms, err_max, n_eval = mesh.final_error(lit, smooth, min_edge)
        evaluated += n_eval
    rec, tris, objs, added = mesh.ordered(objects, tri[~work])
    return Refinement(rec, tris, objs, M, len(tri), passes, evaluated, err_rms, err_max, limited,
                      time.perf_counter() - t0, added)


def _refine(mesh, lit: "RefineLights", threshold: float, smooth: float, min_edge: float,
            max_added: int) -> tuple[int, int, str]:
    """The passes of refine_receivers on `mesh` (in place): (passes, points evaluated, why it
    stopped early or ''). An edge tested at its midpoint is split when it errs by more than
    `threshold` of its local scale."""
    passes, evaluated, limited = 0, 0, ""
    while passes < MAX_PASSES:
        if not _may_need(mesh.P, mesh.tri, lit, smooth, min_edge).any():
            break
        edges = mesh.edges()
        length = mesh.edge_lengths(edges)
        long_enough = length > min_edge
        if not long_enough.any():
            break
        mid_d = np.full(len(length), np.inf)
        cand = np.flatnonzero(long_enough)
        mid_d[cand] = lit.distance(mesh.midpoints(edges[cand]), limit=length[cand] / smooth)
        split = long_enough & (length > SAMPLING_RATIO * mid_d)
        test = mesh.untested(edges, np.flatnonzero(long_enough & ~split & (length > smooth * mid_d)))
        at_mid = np.full((len(edges), 2), np.nan)
        if test.size:
            err, scale, at_mid[test] = mesh.midpoint_error(edges[test], lit)
            evaluated += len(test)
            bad = err > (threshold + 3 * lit.noise) * scale
            split[test[bad]] = True
            mesh.remember(edges[test[~bad]], err[~bad] / scale[~bad])
        if not split.any():
            break
        split = mesh.close_splits(edges, split, length)
        n_new = int(split.sum())   # a vertex per topological edge: each side keeps its normal
        if mesh.added + n_new > max_added:
            limited = (f"the next pass would add {n_new} points beyond the budget of {max_added}; "
                       f"the error estimate below holds for the mesh as it stands")
            break
        mesh.split(edges, split, at_mid)
        passes += 1
    else:
        limited = f"{MAX_PASSES} passes"
    return passes, evaluated, limited


def shadow_probe(collected, tolerance: float) -> ShadowProbe | None:
    """The ShadowProbe of a collected scene: its receivers' triangles as occluders (those whose
    objects cast shadows, as a shadowed bake takes them), rays ending at its lights,
    SHADOW_PROBE_RAYS per point. None when nothing occludes."""
    from .bake import ShadowInputs
    from .light_surfaces import LightSurfaces
    from .shadow import LightEnds, OcclusionScene

    occ = ShadowInputs.from_receiver_mesh(collected.receivers, collected.receiver_triangles,
                                          collected.receiver_objects,
                                          casts_shadow=getattr(collected, "receiver_casts_shadow", None))
    if len(occ.triangles) == 0:
        return None
    scene = OcclusionScene.from_triangles(occ.vertices, occ.triangles)
    p = collected.receivers.positions
    ends = LightEnds.of(LightSurfaces.of(collected.lights, p.min(axis=0), p.max(axis=0), scene))
    return ShadowProbe(scene, ends, SHADOW_PROBE_RAYS)


def refined_scene(collected, tolerance: float, *, previous=None, shadows: bool = False, **kw):
    """A collected scene (any dataclass with lights, receivers, receiver_triangles,
    receiver_objects and receiver_key fields) with its receivers replaced by the refined ones,
    and the Refinement itself (stored in a `refinement` field when the dataclass has one).
    shadows: then refine that mesh for the shadowed radiance too (shadow_probe), as a shadowed
    bake shades it: the unshadowed test keeps its tolerance where no shadow falls, the shadowed
    one adds points along the shadows (at most SHADOW_MAX_GROWTH x the mesh's points).

    Receivers are first put on the side the lights reach (core/sides.py), then refined.
    previous: the scene an earlier bake refined. While the receivers are the same (equal
    receiver_key, and the same sides lit) refinement starts from its preview mesh, so it only adds points where the
    current lights need them: a light moved and back, or a re-bake with nothing moved, gives
    the same sample points (and a shadow trace that is still valid for them)."""
    sides = lit_sides(collected.lights, collected.receivers, collected.receiver_triangles,
                      collected.receiver_objects)
    start, slack = (sides.receivers, sides.triangles, sides.objects), 1.0
    before = getattr(previous, "refinement", None)
    if (before is not None and previous.receiver_key == collected.receiver_key
            and before.sides_key is not None and np.array_equal(before.sides_key, sides.key)):
        start, slack = (previous.receivers, previous.receiver_triangles, previous.receiver_objects), RECHECK_SLACK
    r = refine_receivers(collected.lights, *start[:2], tolerance, objects=start[2], slack=slack, **kw)
    probe = None
    if shadows:   # (traced through the sided receivers: the shadowed bake's occluders)
        probe = shadow_probe(dataclasses.replace(collected, receivers=sides.receivers,
                                                 receiver_triangles=sides.triangles,
                                                 receiver_objects=sides.objects), tolerance)
    if probe is not None:
        # then where the shadows need more: the same test on the shadowed radiance, on top of the
        # unshadowed mesh (whose points stay), adding at most SHADOW_MAX_GROWTH x its points
        budget = min(kw.get("max_added", DEFAULT_MAX_ADDED), int(SHADOW_MAX_GROWTH * len(r.receivers)) + 1000)
        s2 = refine_receivers(collected.lights, r.receivers, r.triangles, tolerance, objects=r.objects, slack=slack,
                              shadows=probe, max_added=budget)
        r = dataclasses.replace(s2, passes=r.passes + s2.passes, evaluated_points=r.evaluated_points + s2.evaluated_points,
                                limited="; ".join(x for x in (r.limited, s2.limited) if x),
                                seconds=r.seconds + s2.seconds)
    # counted from the collected mesh (back copies included), not from the mesh it started from
    r = dataclasses.replace(r, original_vertices=len(collected.receivers),
                            original_triangles=len(collected.receiver_triangles),
                            added_per_object=[(name, count - c0) for (name, _, count), (_, _, c0)
                                              in zip(r.objects, collected.receiver_objects)],
                            sides=sides.describe(), sides_key=sides.key)
    changes = dict(receivers=r.receivers, receiver_triangles=r.triangles, receiver_objects=r.objects)
    if any(f.name == "refinement" for f in dataclasses.fields(collected)):
        changes["refinement"] = r
    return dataclasses.replace(collected, **changes), r


# --------------------------------------------------------------------------- the lights, as the test needs them

class RefineLights:
    """The lights that can light something, and a lower bound on the distance to them (and,
    for a shadowed bake, the ShadowProbe the radiance is traced with)."""

    shadows: ShadowProbe | None = None

    @property
    def noise(self) -> float:
        return 0.0 if self.shadows is None else self.shadows.noise

    def __init__(self, lights: LightSet, lo=None, hi=None):
        keep = np.flatnonzero(np.any(lights.radiance != 0, axis=1))
        sp = lights.spheres
        lit = np.any(sp.radiance != 0, axis=1)
        if lo is not None and len(sp):
            # a true sphere round every receiver (a world) lights them all alike: nothing to refine for
            far = np.maximum(np.abs(lo - sp.centres), np.abs(hi - sp.centres))
            lit &= ~(~sp.soft & (np.linalg.norm(far, axis=1) < sp.radii))
        self.lights = lights.subset(keep).with_spheres(sp.take(np.flatnonzero(lit)))
        g = light_geometry(self.lights)      # polygons, then spheres
        self.centre, self.radius, self.normal, self.sphere = g.centre, g.radius, g.normal, g.sphere
        self.one_sided = ~g.two_sided
        self.cone = g.cone
        self.spot = g.cone[:, 9] > -1        # a spot's cone edge is a kink (a jump when hard) anywhere

    def __len__(self) -> int:
        return self.lights.light_count

    def distance(self, points: np.ndarray, limit: np.ndarray, chunk: int = 1 << 21) -> np.ndarray:
        """Per point, a lower bound on the distance to the nearest light polygon (the larger of
        the gaps to its bounding sphere and to its plane) among the lights that can reach it
        (a one-sided light does not light what lies behind its plane), or a value >= `limit`
        when every light is at least that far: callers only ask whether it is below their limit.

        Points are binned on a coarse grid; a light is compared with a bin's points only when
        it is within the bin's largest limit of the bin's bounding box, so a dense mesh far from
        the lights (every limit small) costs one bins x lights pass."""
        out = np.full(len(points), np.inf)
        if len(points) == 0:
            return out
        lo, hi = points.min(0), points.max(0)
        G = int(np.clip(round(len(points) ** (1 / 3) / 2), 1, 32))
        cell = np.minimum(((points - lo) / np.maximum(hi - lo, 1e-300) * G).astype(np.int64), G - 1)
        order = np.argsort((cell[:, 0] * G + cell[:, 1]) * G + cell[:, 2], kind="stable")
        key = ((cell[:, 0] * G + cell[:, 1]) * G + cell[:, 2])[order]
        first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        counts = np.diff(np.r_[first, len(order)])
        p = points[order]
        box_lo, box_hi = np.minimum.reduceat(p, first), np.maximum.reduceat(p, first)
        box_limit = np.maximum.reduceat(limit[order], first)
        d_sorted = np.full(len(p), np.inf)
        step = max(1, chunk // max(len(self), 1))
        for a in range(0, len(first), step):
            b = min(a + step, len(first))
            outside = np.maximum(np.maximum(box_lo[a:b, None] - self.centre[None], self.centre[None] - box_hi[a:b, None]), 0)
            gap = np.linalg.norm(outside, axis=2) - self.radius[None]
            gap[:, self.spot] = -np.inf        # (its cone's edge may pass any bin: always looked at)
            ci, lj = np.nonzero(gap < box_limit[a:b, None])
            if ci.size == 0:
                continue
            n = counts[a + ci]
            within = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
            pi = np.repeat(first[a + ci], n) + within
            j = np.repeat(lj, n)
            for s in range(0, len(pi), chunk):
                self._pair_distance(p, pi[s:s + chunk], j[s:s + chunk], d_sorted)
        out[order] = d_sorted
        return out

    def _pair_distance(self, p, pi, j, out):
        delta = p[pi] - self.centre[j]
        height = np.einsum("ij,ij->i", delta, self.normal[j])
        # the polygon lies in its plane inside its bounding sphere: both distances bound it (a
        # sphere light has no plane: its normal is zero, its height 0)
        d = np.maximum(np.linalg.norm(delta, axis=1) - self.radius[j], np.abs(height))
        # a point in a light's plane sees it edge-on (no light), one behind a one-sided light
        # sees its back: no feature of that light there (an emitter's own vertices, the
        # ceiling around a ceiling panel)
        off = np.where(self.one_sided[j], height, np.abs(height))
        d[(off <= PLANE_EPSILON * self.radius[j]) & ~self.sphere[j]] = np.inf
        # a sphere's field is smooth up to its surface: the gap to it, at least a fraction of its
        # radius inside (a true sphere is constant there; a soft one's disk shrinks to the centre)
        d[self.sphere[j]] = np.maximum(d[self.sphere[j]], 0.1 * self.radius[j][self.sphere[j]])
        spot = self.spot[j]
        if spot.any():
            d[spot] = np.minimum(d[spot], self._cone_distance(p[pi[spot]], j[spot]))
        np.minimum.at(out, pi, d)

    def _cone_distance(self, p, j):
        """A lower bound on the distance from points p to where spot j's attenuation stops being
        smooth (its cone's outer and inner surfaces: a jump, or the blend's ends), floored at a
        fraction of the distance to the light (1 %, or a quarter of the blend's width): a hard
        edge is refined to about a centimetre at a metre, not to the mesh's smallest edge."""
        cone = self.cone[j]
        M = cone[:, :9].reshape(-1, 3, 3)
        q = np.einsum("kij,kj->ki", M, p - self.centre[j])
        qn = np.linalg.norm(q, axis=1)
        theta = np.arccos(np.clip(-q[:, 2] / np.maximum(qn, 1e-300), -1, 1))
        outer = np.arccos(np.clip(cone[:, 9], -1, 1))
        inner = np.arccos(np.clip(cone[:, 9] + 1 / cone[:, 10], -1, 1))
        gap = np.minimum(np.abs(theta - outer), np.abs(theta - inner))
        floor = np.maximum(0.01, 0.25 * (outer - inner))
        return qn / np.linalg.norm(M, axis=(1, 2)) * np.maximum(np.sin(np.minimum(gap, np.pi / 2)), floor)


def _longest_edges(P, tri, block: int = 1 << 20):
    """(longest edge, centroid) per triangle, a block of triangles at a time (a 10 M-triangle
    mesh never holds all its corner coordinates at once)."""
    # float32 (half the memory traffic of the gathers): both are only compared with distances
    # and thresholds, so the longest edge is rounded up by a margin far above float32's error
    # and the centroid's error (1e-7 of the coordinates) is absorbed by that margin
    longest, centroid = np.empty(len(tri)), np.empty((len(tri), 3))
    P32 = np.asarray(P, dtype=np.float32)
    margin = 1e-6 * float(np.abs(P32).max(initial=0.0))   # the coordinates' float32 rounding, with room
    for s in range(0, len(tri), block):
        a, b, c = (P32[tri[s:s + block, k]] for k in range(3))
        ab, bc, ca = b - a, c - b, a - c
        sq = np.maximum(np.maximum(np.einsum("ij,ij->i", ab, ab), np.einsum("ij,ij->i", bc, bc)),
                        np.einsum("ij,ij->i", ca, ca))
        longest[s:s + block] = np.sqrt(sq) * (1 + 1e-5) + margin
        centroid[s:s + block] = (a + b + c) * np.float32(1 / 3)
    return longest, centroid


def _may_need(P, tri, lights: RefineLights, smooth: float, min_edge: float, edges=None) -> np.ndarray:
    """Per triangle: could one of its edges need a test? False when its longest edge l is within
    smooth x the distance bound at its centroid less l (no edge midpoint is farther than l from
    the centroid, and the bound is 1-Lipschitz): one distance query per triangle. edges: the
    triangles' _longest_edges when already known."""
    longest, centroid = _longest_edges(P, tri) if edges is None else edges
    need = longest > min_edge
    idx = np.flatnonzero(need)
    d = lights.distance(centroid[idx], limit=longest[idx] * (1 + 1 / smooth))
    need[idx] = longest[idx] > smooth * (d - longest[idx])
    return need


def _region(P, tri, candidates, objects, may_need):
    """(region, halo) triangle indices among `candidates` (may_need: _may_need per triangle): in
    objects of more than
    HALO_OBJECT_TRIANGLES triangles, those that may need a test, with a halo of those sharing a
    vertex position with one of them (welded by a hash of the exact coordinates); smaller
    objects whole, since a halo's frozen edges would stop splits a neighbour needs (the wall
    edge beside a ceiling light's plane) and their passes cost little anyway."""
    starts = np.array([o[1] for o in objects], np.int64)
    owner = np.searchsorted(starts, tri[candidates, 0], side="right") - 1
    large = np.bincount(owner, minlength=len(objects)) > HALO_OBJECT_TRIANGLES
    need = ~large[owner]
    if need.all():
        return candidates, candidates[:0]
    need |= may_need[candidates]
    region, rest = candidates[need], candidates[~need]
    if rest.size == 0 or region.size == 0:
        return region, rest[:0]
    bits = np.ascontiguousarray(P, dtype=np.float64).view(np.uint64).reshape(-1, 3)
    with np.errstate(over="ignore"):
        h = (bits * _HASH).sum(axis=1, dtype=np.uint64)
    # per vertex (not per corner: a third of the lookups), against the region's few positions
    near = np.unique(h[tri[region]])
    slot = np.minimum(np.searchsorted(near, h), len(near) - 1)
    touch = (near[slot] == h)[tri[rest]].any(axis=1)
    return region, rest[touch]


_HASH = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9], dtype=np.uint64)


def _objects_to_refine(P, tri, objects, lights: RefineLights, smooth: float, min_edge: float):
    """(work, need) per triangle: does it belong to an object refinement may touch (those with a
    triangle that may need it, and every object whose bounding box meets one of theirs: objects
    that touch can share an edge, which both must split alike), and may it need it itself."""
    if len(tri) == 0:
        return np.zeros(0, bool), np.zeros(0, bool)
    starts = np.array([o[1] for o in objects], np.int64)
    owner = np.searchsorted(starts, tri[:, 0], side="right") - 1
    K = len(objects)
    # per object (its vertex range): bounding box and longest triangle edge
    lo, hi = np.full((K, 3), np.inf), np.full((K, 3), -np.inf)
    for k, (_, start, count) in enumerate(objects):
        if count:
            lo[k], hi[k] = P[start:start + count].min(axis=0), P[start:start + count].max(axis=0)
    longest = np.zeros(K)
    per_triangle = _longest_edges(P, tri)
    if np.all(owner[1:] >= owner[:-1]):   # listed object by object (as collected): one reduction
        first = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
        longest[owner[first]] = np.maximum.reduceat(per_triangle[0], first)
    else:
        np.maximum.at(longest, owner, per_triangle[0])
    # whole objects first: every light's bounding sphere at least `gap` from the object's box
    outside = np.maximum(np.maximum(lo[:, None] - lights.centre[None], lights.centre[None] - hi[:, None]), 0)
    gap = (np.linalg.norm(outside, axis=2) - lights.radius[None]).min(axis=1, initial=np.inf)
    maybe = (longest > min_edge) & (longest > smooth * (gap - longest))
    active = np.zeros(K, bool)
    sel = np.flatnonzero(maybe[owner])
    need = np.zeros(len(tri), bool)
    need[sel] = _may_need(P, tri[sel], lights, smooth, min_edge, edges=(per_triangle[0][sel], per_triangle[1][sel]))
    active[np.unique(owner[need])] = True
    if not active.any():
        return np.zeros(len(tri), bool), need
    pad = 1e-9 * max(float(np.abs(hi[np.isfinite(hi)]).max(initial=1.0)), 1.0)
    meets = np.all((lo[:, None] <= hi[None] + pad) & (lo[None] <= hi[:, None] + pad), axis=2)
    while True:
        grown = active | meets[active].any(axis=0)
        if np.array_equal(grown, active):
            return active[owner], need
        active = grown
