"""Grid shading benchmark: fused PRT radiance per vertex for trilinear,
hermite and hermite_fd, per SH order, with the ratio to trilinear (the
baseline) measured in the same run. Points are sorted by cell, as a bake
shades them.

    .venv/bin/python bench/bench_interp.py            # 1.3 M vertices (~30 s)
    .venv/bin/python bench/bench_interp.py --smoke    # CI
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from shgrad_addon.core import LightSet, SHGrid, default_isa  # noqa: E402
from shgrad_addon.core.grid_layout import cell_of_points, flat_cell_index  # noqa: E402
from shgrad_addon.core.transfer import diffuse_transfer_vectors  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=1_300_000)
    ap.add_argument("--orders", default="3,4,5,7")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args(argv)
    if args.smoke:
        args.points, args.orders, args.repeats = 20_000, "3", 1
    rng = np.random.default_rng(0)
    tris = rng.uniform([-3, -3, 2.5], [3, 3, 4], (20, 1, 3)) + rng.uniform(-0.3, 0.3, (20, 3, 3))
    lights = LightSet.from_triangles(tris, rng.uniform(0, 1, (20, 3)), True)
    lo, hi, shape = np.array([-2.0, -2, 0]), np.array([2.0, 2, 1.5]), (33, 33, 7)
    pts = rng.uniform(lo, hi, (args.points, 3))
    pts = np.ascontiguousarray(pts[np.argsort(flat_cell_index(cell_of_points(pts, lo, (hi - lo) / (np.array(shape) - 1), shape),
                                                              shape))])
    albedo = np.full((args.points, 3), 0.8)
    print(f"{args.points} vertices sorted by cell, grid {shape}, path {default_isa()}, median of {args.repeats}")
    print("| N | method | ms | ns / vertex | x trilinear time |")
    print("|---|---|---|---|---|")
    for order in [int(o) for o in args.orders.split(",")]:
        grid = SHGrid.build(lights, lo, hi, shape, order, receivers=pts)
        transfer = diffuse_transfer_vectors(rng.normal(size=(args.points, 3)), order)
        times = {m: [] for m in ("trilinear", "hermite", "hermite_fd")}
        for _ in range(args.repeats):  # interleaved
            for m in times:
                t0 = time.perf_counter()
                grid.radiance(pts, transfer, albedo, m)
                times[m].append(time.perf_counter() - t0)
        base = statistics.median(times["trilinear"])
        for m, ts in times.items():
            t = statistics.median(ts)
            print(f"| {order} | {m} | {1e3 * t:.1f} | {1e9 * t / args.points:.0f} | {t / base:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
