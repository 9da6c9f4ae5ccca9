"""Kernel benchmark: microseconds per light-point pair, per SIMD path, order and thread count.

Every number is compared with the project's own plain scalar path
(one thread, same order, same inputs) measured in the same run, so ratios
hold even on a noisy shared machine. Timings are medians of interleaved
repeats.

    .venv/bin/python bench/bench_kernel.py            # full table (~2 min on 2 cores)
    .venv/bin/python bench/bench_kernel.py --smoke    # seconds; what CI runs
    .venv/bin/python bench/bench_kernel.py --json out/bench_kernel.json
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from shgrad_addon.core import LightSet, available_isas, native_version, sh_eval  # noqa: E402

# TARGETS.md: >= 10x the plain scalar port's pairs/s with gradients at N = 4
# on 2 cores, and <= 0.35 us per pair with gradients at N = 9.
TARGET_RATIO_N4 = 10.0
TARGET_US_N9 = 0.35
# TARGETS.md's anchor: a plain scalar float32 C port of MATH.md 2-3, one
# thread, measured on this machine kind: ~1.1 us/pair with gradients at N = 4.
# A figure from elsewhere, not remeasured here: our own scalar path (double,
# measured in the same run) is the baseline of every ratio in the table.
ANCHOR_PORT_US_N4 = 1.1


def scene(n_lights: int, n_points: int, seed: int = 1):
    """Coloured triangle lights of ~0.3 size above a box of receiver points
    (the shape of a grid bake: every node sees most lights)."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform([-3, -3, 2.5], [3, 3, 4.0], (n_lights, 1, 3))
    tris = centres + rng.uniform(-0.3, 0.3, (n_lights, 3, 3))
    lights = LightSet.from_polygons(tris.reshape(-1, 3), [3] * n_lights, rng.uniform(0, 1, (n_lights, 3)),
                                    two_sided=True)
    points = rng.uniform([-2, -2, 0], [2, 2, 1.5], (n_points, 3))
    return lights, points


def time_once(points, lights, order, gradients, isa, threads):
    t0 = time.perf_counter()
    sh_eval(points, lights, order, gradients=gradients, isa=isa, threads=threads)
    return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--smoke", action="store_true", help="tiny sizes, one repeat (CI)")
    ap.add_argument("--orders", default="3,4,6,9,16")
    ap.add_argument("--lights", type=int, default=64)
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", type=Path, help="also write the results here")
    args = ap.parse_args(argv)
    if args.smoke:
        args.orders, args.lights, args.points, args.repeats = "3,4,9", 8, 64, 1
    orders = [int(o) for o in args.orders.split(",")]
    isas = available_isas()
    threads_list = [1, 2] if (os.cpu_count() or 1) >= 2 else [1]
    lights, points = scene(args.lights, args.points)
    pairs = args.lights * args.points
    print(f"shgrad_native {native_version()}, paths {isas}, {args.lights} lights x {args.points} points, "
          f"median of {args.repeats}")
    rows = []
    for order in orders:
        # Smaller point sets at high order keep the table's run time flat.
        pts = points[: max(64, int(args.points * min(1.0, 16.0 / order ** 2)))]
        n_pairs = args.lights * len(pts)
        configs = [(isa, th, g) for g in (False, True) for isa in isas for th in threads_list]
        samples = {c: [] for c in configs}
        sh_eval(pts[:8], lights, order, isa="scalar")  # warm-up (thread pool, caches)
        for _ in range(args.repeats):  # interleave configs so drift hits all alike
            for c in configs:
                samples[c].append(time_once(pts, lights, order, c[2], c[0], c[1]))
        for g in (False, True):
            base = statistics.median(samples[("scalar", 1, g)])
            for isa in isas:
                for th in threads_list:
                    t = statistics.median(samples[(isa, th, g)])
                    rows.append(dict(order=order, gradients=g, isa=isa, threads=th,
                                     us_per_pair=t / n_pairs * 1e6, ratio_vs_scalar_1t=base / t))
    print()
    print("| N | output | path | threads | µs / pair | × scalar 1-thread |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['order']} | {'coeffs+grads' if r['gradients'] else 'coeffs'} | {r['isa']} | {r['threads']} "
              f"| {r['us_per_pair']:.3f} | {r['ratio_vs_scalar_1t']:.1f} |")

    def best(order, grads=True):
        cands = [r for r in rows if r["order"] == order and r["gradients"] == grads]
        return min(cands, key=lambda r: r["us_per_pair"]) if cands else None

    print()
    b4, b9 = best(4), best(9)
    if b4:
        print(f"N=4 with gradients, best ({b4['isa']}, {b4['threads']} threads): {b4['us_per_pair']:.3f} µs/pair, "
              f"{b4['ratio_vs_scalar_1t']:.1f}x our scalar path in this run, "
              f"{ANCHOR_PORT_US_N4 / b4['us_per_pair']:.1f}x the TARGETS.md plain-scalar-port anchor "
              f"({ANCHOR_PORT_US_N4} µs; target >= {TARGET_RATIO_N4:.0f}x)")
    if b9:
        print(f"N=9 with gradients, best ({b9['isa']}, {b9['threads']} threads): {b9['us_per_pair']:.3f} µs/pair "
              f"(target <= {TARGET_US_N9} µs/pair)")
    sphere_rows = spheres_vs_polygons(args, isas, threads_list[-1])
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(dict(version=native_version(), lights=args.lights, points=args.points,
                                             pairs=pairs, rows=rows, spheres=sphere_rows), indent=1))
    return 0


def spheres_vs_polygons(args, isas, threads):
    """Sphere lights (point lights: soft and true spheres) against the triangle lights of the same
    scene shape, at N = 9 with gradients, per path, in the same run: pairs per second and the ratio."""
    rng = np.random.default_rng(2)
    polys, points = scene(args.lights, args.points)
    centres = rng.uniform([-3, -3, 2.5], [3, 3, 4.0], (args.lights, 3))
    kinds = {"triangles": polys,
             "soft spheres": LightSet.from_spheres(centres, rng.uniform(0.05, 0.3, args.lights),
                                                   rng.uniform(0, 1, (args.lights, 3)), True),
             "true spheres": LightSet.from_spheres(centres, rng.uniform(0.05, 0.3, args.lights),
                                                   rng.uniform(0, 1, (args.lights, 3)), False)}
    order = 9
    pts = points[: max(64, int(args.points * 16.0 / order ** 2))]
    n_pairs = args.lights * len(pts)
    samples = {(k, isa): [] for k in kinds for isa in isas}
    for _ in range(args.repeats):
        for (k, isa) in samples:
            samples[(k, isa)].append(time_once(pts, kinds[k], order, True, isa, threads))
    print()
    print(f"| N = 9, coeffs+grads, {threads} threads | path | M pairs / s | x triangles (same path, same run) |")
    print("|---|---|---|---|")
    rows = []
    for isa in isas:
        base = statistics.median(samples[("triangles", isa)])
        for k in kinds:
            t = statistics.median(samples[(k, isa)])
            rows.append(dict(kind=k, isa=isa, threads=threads, mpairs_per_s=n_pairs / t / 1e6, ratio=base / t))
            print(f"| {k} | {isa} | {n_pairs / t / 1e6:.2f} | {base / t:.2f} |")
    return rows


if __name__ == "__main__":
    sys.exit(main())
