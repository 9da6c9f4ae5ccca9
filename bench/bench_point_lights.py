"""Point lights benchmark: a scene of many point lights (sphere lights, Soft Falloff and true
spheres) through plan, bake and a light edit, against exact per-vertex evaluation of every
light at every receiver (sh_eval + the same transfer), measured in the same run.

    .venv/bin/python bench/bench_point_lights.py            # 1000 point lights, 60 k receivers (~1 min)
    .venv/bin/python bench/bench_point_lights.py --smoke    # CI
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from shgrad_addon.core import LightSet, Receivers, Spheres, plan_scene, sh_eval  # noqa: E402
from shgrad_addon.core.bake import PreviewBake  # noqa: E402
from shgrad_addon.core.metrics import relative_errors  # noqa: E402
from shgrad_addon.core.transfer import diffuse_transfer_vectors  # noqa: E402


def scene(n_lights: int, side: int, seed: int = 4):
    """A side x side floor (8 m) and a wall, under n_lights point lights 0.3-2.5 m up."""
    rng = np.random.default_rng(seed)
    g = np.linspace(-4, 4, side)
    floor = np.array([(x, y, 0.0) for y in g for x in g])
    wall = np.array([(x, 4.0, z) for z in np.linspace(0.05, 3, side // 2) for x in g])
    rec = Receivers.from_arrays(np.concatenate([floor, wall]),
                                np.concatenate([np.tile([0, 0, 1.0], (len(floor), 1)), np.tile([0, -1.0, 0], (len(wall), 1))]),
                                0.8)
    c = np.c_[rng.uniform(-3.8, 3.8, (n_lights, 2)), rng.uniform(0.3, 2.5, n_lights)]
    sp = Spheres.of(c, rng.uniform(0.02, 0.15, n_lights), rng.uniform(20, 200, (n_lights, 3)) * 10,
                    rng.random(n_lights) < 0.7)
    return LightSet.empty().with_spheres(sp), rec


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lights", type=int, default=1000)
    ap.add_argument("--side", type=int, default=200, help="floor vertices per side (the wall has half as many rows)")
    ap.add_argument("--tolerance", type=float, default=0.01)
    ap.add_argument("--edits", type=int, default=9)
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args(argv)
    if args.smoke:
        args.lights, args.side, args.edits = 40, 40, 3
    lights, rec = scene(args.lights, args.side)
    print(f"{args.lights} point lights, {len(rec)} receivers, tolerance {args.tolerance}")
    t0 = time.perf_counter()
    plan = plan_scene(lights, rec, args.tolerance)
    t_plan = time.perf_counter() - t0
    t0 = time.perf_counter()
    bake = PreviewBake.build(plan, lights, rec)
    rad = bake.radiance()
    t_bake = time.perf_counter() - t0
    # the baseline: every light exactly at every receiver, at the plan's order
    t0 = time.perf_counter()
    exact = np.einsum("ki,kic->kc", diffuse_transfer_vectors(rec.normals, plan.order),
                      sh_eval(rec.positions, lights, plan.order, gradients=False)) * rec.albedo
    t_exact = time.perf_counter() - t0
    rms, worst = relative_errors(rad, exact)
    # light edits: one point light moved, the preview followed incrementally
    rng = np.random.default_rng(9)
    out, times = rad.copy(), []
    sp = lights.spheres
    for _ in range(args.edits):
        c = sp.centres.copy()
        c[rng.integers(len(c))] += rng.normal(0, 0.1, 3)
        sp = Spheres.of(c, sp.radii, sp.radiance, sp.soft)
        moved = LightSet.empty().with_spheres(sp)
        t0 = time.perf_counter()
        bake.update(moved)
        bake.radiance(out=out, incremental=True)
        times.append(time.perf_counter() - t0)
    edit = statistics.median(times)
    print(plan)
    print("| stage | seconds | x exact per-vertex (same run) |")
    print("|---|---|---|")
    print(f"| plan | {t_plan:.3f} | |")
    print(f"| bake + radiance | {t_bake:.3f} | {t_exact / t_bake:.1f} x faster |")
    print(f"| plan + bake + radiance | {t_plan + t_bake:.3f} | {t_exact / (t_plan + t_bake):.1f} x faster |")
    print(f"| exact per-vertex, every light | {t_exact:.3f} | 1 |")
    print(f"| one light moved (median of {args.edits}) | {edit:.4f} | {t_exact / edit:.0f} x faster |")
    print(f"radiance error vs exact at the same order: RMS {rms:.2e}, max {worst:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
