"""Receiver refinement benchmark: what making the preview mesh (core/sides.py + core/refine.py)
costs next to the bake it feeds, on coarse scenes and on dense meshes, all in one run.

Per scene: the preview mesh (sides + refinement), then plan + bake + radiance on it, and for
comparison plan + bake + radiance on the collected mesh as it is ("no refinement", what the
preview did before), with the points added, their memory, and one light edit (update +
incremental radiance) on the refined bake. Ratios are against the unrefined first preview
of the same scene, measured in the same run.

    .venv/bin/python bench/bench_refine.py            # coarse scenes and a 1 M-vertex floor (~1 min)
    .venv/bin/python bench/bench_refine.py --smoke    # CI
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from shgrad_addon.core import LightSet, Receivers, plan_scene  # noqa: E402
from shgrad_addon.core.bake import PreviewBake  # noqa: E402
from shgrad_addon.core.refine import refined_scene  # noqa: E402


@dataclass
class Scene:
    lights: LightSet
    receivers: Receivers
    receiver_triangles: np.ndarray
    receiver_objects: list
    receiver_key: bytes = b""
    refinement: object = None


def quad(c, u, v, n):
    c, u, v, n = (np.asarray(a, float) for a in (c, u, v, n))
    P = np.array([c - u - v, c + u - v, c + u + v, c - u + v])
    return P if np.dot(np.cross(u, v), n) > 0 else P[::-1]


def grid_quads(quads, normals, cuts):
    pos, nrm, tri, objs = [], [], [], []
    for k, (Q, n) in enumerate(zip(quads, normals)):
        s = np.linspace(0, 1, cuts + 1)
        a, b = np.meshgrid(s, s, indexing="ij")
        P = (Q[0] * ((1 - a) * (1 - b))[..., None] + Q[1] * (a * (1 - b))[..., None]
             + Q[2] * (a * b)[..., None] + Q[3] * ((1 - a) * b)[..., None]).reshape(-1, 3)
        first = sum(len(p) for p in pos)
        i, j = np.meshgrid(np.arange(cuts), np.arange(cuts), indexing="ij")
        v0 = (i * (cuts + 1) + j).ravel() + first
        v1, v2, v3 = v0 + cuts + 1, v0 + cuts + 2, v0 + 1
        tri.append(np.concatenate([np.stack([v0, v1, v2], 1), np.stack([v0, v2, v3], 1)]))
        pos.append(P)
        nrm.append(np.tile(n, (len(P), 1)))
        objs.append((f"quad{k}", first, len(P)))
    rec = Receivers.from_arrays(np.concatenate(pos), np.concatenate(nrm), 0.8)
    return rec, np.concatenate(tri), objs


def floor_scene(cuts=1, lights=2, seed=0):
    rng = np.random.default_rng(seed)
    rec, tri, objs = grid_quads([quad([0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 1])], [[0, 0, 1.0]], cuts)
    polys = [quad([*rng.uniform(-3, 3, 2), rng.uniform(0.8, 2.5)], [rng.uniform(0.1, 0.5), 0, 0],
                  [0, rng.uniform(0.1, 0.5), 0], [0, 0, -1]) for _ in range(lights)]
    ls = LightSet.from_polygons(np.concatenate(polys), [4] * lights, rng.uniform(1, 6, (lights, 3)))
    return Scene(ls, rec, tri, objs)


def box_scene(outward=False):
    faces = [([0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]), ([0, 0, 2], [1, 0, 0], [0, 1, 0], [0, 0, -1]),
             ([-1, 0, 1], [0, 1, 0], [0, 0, 1], [1, 0, 0]), ([1, 0, 1], [0, 1, 0], [0, 0, 1], [-1, 0, 0]),
             ([0, -1, 1], [1, 0, 0], [0, 0, 1], [0, 1, 0]), ([0, 1, 1], [1, 0, 0], [0, 0, 1], [0, -1, 0])]
    s = -1.0 if outward else 1.0
    rec, tri, objs = grid_quads([quad(c, u, v, np.multiply(n, s)) for c, u, v, n in faces],
                                [np.multiply(f[3], s) for f in faces], 1)
    L = quad([0, 0, 1.999], [0.25, 0, 0], [0, 0.2, 0], [0, 0, -1])
    return Scene(LightSet.from_polygons(L, [4], [[12, 12, 12]]), rec, tri, objs)


def first_preview(scene, tolerance):
    t0 = time.perf_counter()
    plan = plan_scene(scene.lights, scene.receivers, tolerance)
    bake = PreviewBake.build(plan, scene.lights, scene.receivers)
    rad = bake.radiance()
    return time.perf_counter() - t0, bake, rad


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tolerance", type=float, default=0.01)
    ap.add_argument("--dense", type=int, default=1000, help="cuts per side of the dense floor (default 1000: 1 M vertices)")
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args(argv)
    dense = 100 if args.smoke else args.dense
    scenes = [("floor, 4 vertices, 2 lights", floor_scene()),
              ("floor, 4 vertices, 20 lights", floor_scene(lights=20)),
              ("box room, 1 quad per face", box_scene()),
              ("box room, normals outward", box_scene(outward=True)),
              (f"floor {dense} x {dense}, 20 lights", floor_scene(cuts=dense, lights=20))]
    if args.smoke:
        scenes = scenes[:1] + scenes[-1:]
    print(f"tolerance {args.tolerance}; times in seconds, ratios against the unrefined first preview (same run)")
    print("| scene | vertices | added | MiB added | preview mesh s | first preview s, refined | unrefined | x unrefined "
          "| light edit ms | est. interp. error |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, scene in scenes:
        t_plain, _, _ = first_preview(scene, args.tolerance)
        t0 = time.perf_counter()
        refined, r = refined_scene(scene, args.tolerance)
        t_mesh = time.perf_counter() - t0
        t_bake, bake, rad = first_preview(refined, args.tolerance)
        moved = LightSet.from_polygons(scene.lights.vertices + [0.2, 0.1, 0.0], scene.lights.counts,
                                       scene.lights.radiance, scene.lights.two_sided)
        out = rad.copy()
        t1 = time.perf_counter()
        bake.update(moved)
        bake.radiance(out=out, incremental=True)
        t_edit = time.perf_counter() - t1
        total = t_mesh + t_bake
        print(f"| {name} | {len(scene.receivers)} | {r.added} | {r.added_bytes / 2**20:.2f} | {t_mesh:.3f} "
              f"| {total:.3f} | {t_plain:.3f} | {total / t_plain:.2f} | {1e3 * t_edit:.1f} "
              f"| {r.error_rms:.1e} RMS, {r.error_max:.1e} max |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
