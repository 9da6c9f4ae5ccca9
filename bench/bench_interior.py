"""Light edits in a shadowed interior: visibility that ends at the lights, kept through a drag and
settled when it stops, against a full re-trace.

Scene (core only, no bpy): a 5 x 4 x 2.8 m room of dense grid walls (normals inward), a table
and a cabinet as boxes, a ceiling panel 2 cm under the ceiling, two strips 2 cm off two walls
and a disk light in mid-air; every light but the disk is mounted (core/light_surfaces.py: its
slab keeps its ceiling or wall out of its way). Stages, timed in one run:
  - first bake: plan, trace (ShadowedTransferCache, rays ending at the lights), grid;
  - drags: the ceiling panel slid along the ceiling and a strip along its wall, 10 steps each, and
    jumps of the disk across the room; each step PreviewBake.update(retrace=False) + an
    incremental shade (what the add-on does during a drag), then at the drag's end
    settle_visibility() + shade (what its worker and timer do once edits pause);
  - the same final lights through a fresh cache (a full re-trace), for the ratio, and the check
    that the settled rows equal it bit for bit.
Memory added by where the rays end: the light surfaces and slabs (their scenes' triangles), and
every ray's outcome (2 bits a ray), which lets a settle re-trace only the rays that meet a moved
light's old or new surface.

usage: python bench/bench_interior.py [--receivers N] [--smoke] [--max-memory-gib G]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shgrad_addon.core import LightSet, Receivers, plan_scene  # noqa: E402
from shgrad_addon.core.bake import PreviewBake, ShadowInputs  # noqa: E402
from shgrad_addon.core.shadow import ShadowedTransferCache  # noqa: E402

X, Y, Z = 5.0, 4.0, 2.8


def _sheet(origin, u, v, n_u, n_v):
    """A grid of n_u x n_v quads spanning origin + [0, 1] u + [0, 1] v, normal u x v."""
    a, b = np.meshgrid(np.linspace(0, 1, n_u + 1), np.linspace(0, 1, n_v + 1), indexing="ij")
    P = origin + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
    i, j = np.meshgrid(np.arange(n_u), np.arange(n_v), indexing="ij")
    k = (i * (n_v + 1) + j).ravel()
    T = np.r_[np.c_[k, k + n_v + 1, k + n_v + 2], np.c_[k, k + n_v + 2, k + 1]]
    nrm = np.cross(u, v)
    return P, T, np.tile(nrm / np.linalg.norm(nrm), (len(P), 1))


def _box(lo, hi, n):
    """The five visible faces of a box standing on the floor, outward."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    d = hi - lo
    ex, ey, ez = np.array([d[0], 0, 0]), np.array([0, d[1], 0]), np.array([0, 0, d[2]])
    return [_sheet(lo + ez, ex, ey, n, n), _sheet(lo, ez, ex, n, n), _sheet(lo + ey, ex, ez, n, n),
            _sheet(lo, ey, ez, n, n), _sheet(lo + ex, ez, ey, n, n)]


def room(receivers: int):
    area = 2 * (X * Y + X * Z + Y * Z)
    h = np.sqrt(area / receivers)          # grid spacing for about `receivers` vertices
    o = np.zeros(3)
    ex, ey, ez = np.array([X, 0, 0]), np.array([0, Y, 0]), np.array([0, 0, Z])
    n = lambda length: max(2, int(round(length / h)))  # noqa: E731
    parts = [_sheet(o, ex, ey, n(X), n(Y)),                       # floor, up
             _sheet(o + ez, ey, ex, n(Y), n(X)),                  # ceiling, down
             _sheet(o, ez, ex, n(Z), n(X)), _sheet(o + ey, ex, ez, n(X), n(Z)),   # walls y = 0 and y = Y
             _sheet(o, ey, ez, n(Y), n(Z)), _sheet(o + ex, ez, ey, n(Z), n(Y))]   # walls x = 0 and x = X
    parts += _box((1.2, 1.0, 0.0), (2.4, 1.8, 0.75), 12) + _box((3.8, 3.2, 0.0), (4.6, 3.8, 1.9), 12)
    P, T, N, base = [], [], [], 0
    for p, t, nn in parts:
        P.append(p)
        T.append(t + base)
        N.append(nn)
        base += len(p)
    rec = Receivers.from_arrays(np.concatenate(P), np.concatenate(N), 0.7)
    return rec, np.concatenate(T)


def lights(panel_x=2.0, strip_y=1.0, disk=(3.0, 2.2, 1.6)):
    def quad(c, u, v):   # counter-clockwise about u x v
        c, u, v = map(np.asarray, (c, u, v))
        return c + np.array([-u - v, u - v, u + v, -u + v])
    panel = quad((panel_x, 2.0, Z - 0.02), (0, 0.3, 0), (0.6, 0, 0))          # faces down
    strip_a = quad((X - 0.02, strip_y, 1.2), (0, 0, 0.04), (0, 0.8, 0))        # wall x = X, faces -x
    strip_b = quad((1.5, Y - 0.02, 2.0), (0.8, 0, 0), (0, 0, 0.04))           # wall y = Y, faces -y
    a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    disk_v = np.asarray(disk) + 0.2 * np.c_[np.cos(a), -np.sin(a), np.zeros_like(a)]   # faces down
    V = np.r_[panel, strip_a, strip_b, disk_v]
    return LightSet.from_polygons(V, [4, 4, 4, 24], [[60.0] * 3, [25.0] * 3, [25.0] * 3, [40.0] * 3])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--receivers", type=int, default=200_000)
    ap.add_argument("--smoke", action="store_true", help="tiny sizes (CI)")
    ap.add_argument("--max-memory-gib", type=float, default=2.0,
                    help="the plan's memory budget (default 2: at 1.3 M receivers, N = 9 needs 3.6)")
    a = ap.parse_args()
    if a.smoke:
        a.receivers = 4000
    rec, tris = room(a.receivers)
    ls = lights()
    sh = ShadowInputs.from_receiver_mesh(rec, tris)
    t0 = time.perf_counter()
    plan = plan_scene(ls, rec, 0.01, shadows=True, occluder_triangles=len(tris), verify_samples=0,
                      max_memory=int(a.max_memory_gib * 2**30))
    t1 = time.perf_counter()
    bake = PreviewBake.build(plan, ls, rec, shadows=sh)
    out = bake.radiance()
    t2 = time.perf_counter()
    cache = bake.shadow_cache
    ends = cache.ends
    tri_ends = sum(0 if s is None else s.n_triangles for s in (ends.surfaces, ends.mounts, ends.mount_backs))
    print(f"{len(rec)} receivers, {len(tris)} occluder triangles, {len(ls)} lights; order {plan.order}, "
          f"{plan.shadow_rays} rays; plan {t1 - t0:.2f} s, bake (trace + grid) {t2 - t1:.2f} s; "
          f"rays end at {tri_ends} light-surface and slab triangles (mounted lights: "
          f"{ends.mounts.n_triangles // 2 if ends.mounts else 0}), {tri_ends * 9 * 8 / 1024:.1f} KiB of vertices; "
          f"ray outcomes {cache.codes.nbytes / 2**20:.1f} MiB", flush=True)
    rng = np.random.default_rng(3)
    steps, settles, changed, kinds = [], [], [], []
    state = dict(panel_x=2.0, strip_y=1.0, disk=(3.0, 2.2, 1.6))
    for drag in range(6):
        kind = ("panel", "strip", "disk")[drag % 3]
        n_steps = 1 if kind == "disk" else 10
        for _ in range(n_steps):
            if kind == "panel":
                state["panel_x"] = float(np.clip(state["panel_x"] + rng.normal(0, 0.04), 0.8, 4.2))
            elif kind == "strip":
                state["strip_y"] = float(np.clip(state["strip_y"] + rng.normal(0, 0.04), 1.0, 3.0))
            else:
                state["disk"] = (float(rng.uniform(0.8, 4.2)), float(rng.uniform(0.8, 3.2)), float(rng.uniform(1.0, 2.4)))
            new = lights(**state)
            t = time.perf_counter()
            bake.update(new, retrace=False)
            bake.radiance(out, incremental=True)
            steps.append(time.perf_counter() - t)
            kinds.append(kind)
        t = time.perf_counter()
        changed.append(bake.settle_visibility())
        bake.radiance(out, incremental=True)
        settles.append(time.perf_counter() - t)
    t = time.perf_counter()
    fresh = ShadowedTransferCache(cache.order, cache.rays, cache.seed).compute(
        sh.vertices, sh.triangles, rec.positions, rec.normals, sh.objects, lights=bake.lights)
    full = time.perf_counter() - t
    assert np.array_equal(cache.vectors, fresh), "the settled rows must equal a fresh trace"
    st, se = np.array(steps) * 1e3, np.array(settles) * 1e3
    drag = np.array(kinds) != "disk"
    print(f"drag steps (visibility kept): median {np.median(st[drag]):.1f} ms (p90 {np.percentile(st[drag], 90):.1f}, "
          f"max {st[drag].max():.1f}); jumps median {np.median(st[~drag]):.1f} ms", flush=True)
    print(f"settle after each drag or jump (re-trace of the rays that can meet a moved surface, "
          f"then shade): median {np.median(se):.0f} ms (max {se.max():.0f}); rows changed median "
          f"{int(np.median(changed))} of {len(rec)}; a full re-trace of the final lights {full * 1e3:.0f} ms: "
          f"settle / full re-trace {np.median(se) / (full * 1e3):.2f}", flush=True)
    print("settled rows equal the fresh trace bit for bit", flush=True)


if __name__ == "__main__":
    main()
