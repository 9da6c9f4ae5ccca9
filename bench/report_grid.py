"""The error-against-run-time report of the grid (issue: SH grid, Hermite, plan, report).

For the demo scene and a near-light scene: radiance error at vertices (RMS
and max, relative to exact per-vertex evaluation at the same SH order)
against wall time, for exact per-vertex evaluation, trilinear, hermite and
hermite_fd over a range of grid sizes and SH orders, plus memory; the
plan's own bake (with its stiff cells); the ratio to exact per-vertex at
equal error; incremental updates. Exact evaluation of all vertices is timed
on a random subset and scaled (said in the report).

    .venv/bin/python bench/report_grid.py --out out/report            # ~2-4 min
    .venv/bin/python bench/report_grid.py --out out/report --full     # the seed's 1.3 M vertices
    .venv/bin/python bench/report_grid.py --smoke                     # seconds (CI)
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from shgrad_addon.core import LightSet, Receivers, SHGrid, native_version, plan_scene, sh_eval  # noqa: E402
from shgrad_addon.core.bake import PreviewBake  # noqa: E402
from shgrad_addon.core.demo_scene import stained_glass  # noqa: E402
from shgrad_addon.core.grid_layout import cell_of_points, flat_cell_index  # noqa: E402
from shgrad_addon.core.metrics import relative_errors  # noqa: E402
from shgrad_addon.core.transfer import diffuse_transfer_vectors  # noqa: E402


def near_light_scene(receivers: int, seed: int = 1):
    """A bumpy floor with 25 two-sided lights hanging just above it, their planes cutting the receivers."""
    rng = np.random.default_rng(seed)
    n = max(8, int(np.sqrt(receivers)))
    g = np.linspace(-1.5, 1.5, n)
    xx, yy = np.meshgrid(g, g)
    pos = np.c_[xx.ravel(), yy.ravel(), 0.2 * np.sin(2 * xx.ravel())]
    rec = Receivers.from_arrays(pos, np.tile([0, 0, 1.0], (len(pos), 1)), 0.8)
    centres = rng.uniform([-1.4, -1.4, 0.15], [1.4, 1.4, 0.9], (25, 1, 3))
    lights = LightSet.from_triangles(centres + rng.uniform(-0.25, 0.25, (25, 3, 3)), rng.uniform(0.5, 2, (25, 3)),
                                     two_sided=True)
    return lights, rec


def cell_ordered(rec, grid):
    """The receivers in the grid's cell order (what PreviewBake shades in), and that order."""
    order = np.argsort(flat_cell_index(cell_of_points(rec.positions, grid.lo, grid.spacing, grid.shape), grid.shape),
                       kind="stable")
    return order, *(np.ascontiguousarray(a[order]) for a in (rec.positions, rec.normals, rec.albedo))


def timed(fn, repeats=1):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def study(name, lights, rec, orders, sizes, check, log):
    rng = np.random.default_rng(0)
    sub = np.sort(rng.choice(len(rec), size=min(check, len(rec)), replace=False))
    lo, hi = rec.positions.min(0) - 1e-6, rec.positions.max(0) + 1e-6
    rows = []
    for N in orders:
        t = diffuse_transfer_vectors(rec.normals, N)
        coeffs_sub, t_exact_sub = timed(lambda: sh_eval(rec.positions[sub], lights, N, gradients=False))
        exact = np.einsum("ki,kic->kc", t[sub], coeffs_sub) * rec.albedo[sub]
        exact_all = t_exact_sub * len(rec) / len(sub)
        rows.append(dict(scene=name, order=N, method="exact per-vertex", nodes=0, build_s=0.0, shade_s=exact_all,
                         total_s=exact_all, rms=0.0, max=0.0, memory_mb=0.0, scaled=True))
        for n in sizes:
            shape = tuple(int(max(2, round(n * e / (hi - lo).max()))) for e in (hi - lo))
            # Per receiver geometry, once (as PRT precomputes transfer): the
            # occupied cells and the cell order the bake shades in. Per
            # lighting: node evaluation (grid.rebuild) and shading.
            grid, t_first = timed(lambda: SHGrid.build(lights, lo, hi, shape, N, receivers=rec.positions))
            _, tb = timed(grid.rebuild, repeats=2)
            (order, pts_s, nrm_s, alb_s), t_sort = timed(lambda: cell_ordered(rec, grid))
            out = np.empty((len(rec), 3))
            for method in ("trilinear", "hermite", "hermite_fd"):
                def shade():
                    out[:] = 0.0
                    return grid.diffuse_radiance(pts_s, nrm_s, alb_s, method, rows=order, add_to=out)
                rad, ts = timed(shade, repeats=3)
                rms, mx = relative_errors(rad[sub], exact)
                # trilinear needs only values: its node evaluation could skip gradients (~half the time)
                rows.append(dict(scene=name, order=N, method=method, nodes=int(grid.nodes.shape[0]), build_s=tb,
                                 geometry_s=max(t_first - tb, 0.0) + t_sort, shade_s=ts, total_s=tb + ts, rms=rms,
                                 max=mx, memory_mb=grid.memory_bytes / 2**20, scaled=False, shape=shape))
                log(f"  {name:6s} N={N} {method:10s} {str(shape):14s} nodes {grid.nodes.shape[0]:6d} "
                    f"nodes {tb:7.3f}s shade {ts:7.3f}s (geometry once {t_first - tb + t_sort:6.3f}s) "
                    f"rms {rms:.1e} max {mx:.1e}")
        for tol in (0.02, 0.005):
            plan = plan_scene(lights, rec, tol, order=N)
            bake, t_first = timed(lambda: PreviewBake.build(plan, lights, rec))
            _, tb = timed(bake.rebuild)  # per lighting: grid nodes + the stiff cells' exact corrections
            out = np.empty((len(rec), 3))
            rad, ts = timed(lambda: bake.radiance(out=out), repeats=3)
            rms, mx = relative_errors(rad[sub], exact)
            rows.append(dict(scene=name, order=N, method=f"plan (tol {tol})", nodes=plan.nodes, build_s=tb,
                             geometry_s=max(t_first - tb, 0.0), shade_s=ts, total_s=tb + ts, rms=rms, max=mx,
                             memory_mb=plan.memory_bytes / 2**20,
                             scaled=False, shape=plan.shape, stiff_pairs=int(len(plan.stiff_pairs)),
                             stiff_receivers=plan.stiff_receivers))
            # the same plan (nodes and stiff cells) shaded trilinearly: Hermite's gain once stiff cells are handled
            tri = PreviewBake.build(plan, lights, rec, method="trilinear")
            rms_t, mx_t = relative_errors(tri.radiance()[sub], exact)
            rows[-1].update(trilinear_same_plan_rms=rms_t, trilinear_same_plan_max=mx_t)
            del tri
            log(f"  {name:6s} N={N} plan tol {tol}: {plan.shape} nodes {plan.nodes} stiff pairs "
                f"{len(plan.stiff_pairs)} ({plan.stiff_receivers} receivers) build {tb:.3f}s shade {ts:.3f}s "
                f"rms {rms:.1e} max {mx:.1e}")
            if tol == 0.005:
                # incremental update: move one light, update, re-shade
                tris_v = lights.vertices.copy()
                tris_v[: lights.counts[0]] += [0.05, 0.0, 0.0]
                moved = LightSet.from_polygons(tris_v, lights.counts, lights.radiance, lights.two_sided)
                _, tu = timed(lambda: bake.update(moved))
                rad2, ts2 = timed(lambda: bake.radiance(out=out), repeats=3)
                upd = bake.radiance()
                bake.rebuild()
                drift = float(np.abs(upd - bake.radiance()).max() / np.abs(bake.radiance()).max())
                rows.append(dict(scene=name, order=N, method="update: move 1 light", update_s=tu, shade_s=ts2,
                                 total_s=tu + ts2, drift_vs_rebuild=drift))
                log(f"  {name:6s} N={N} update one light {1e3 * tu:.1f} ms + shade {1e3 * ts2:.1f} ms; "
                    f"vs rebuild {drift:.1e}")
    return rows


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = sorted({r["scene"] for r in rows})
    fig, axes = plt.subplots(1, len(scenes), figsize=(6.5 * len(scenes), 5), squeeze=False)
    colours = {"trilinear": "tab:blue", "hermite": "tab:orange", "hermite_fd": "tab:green"}
    for ax, scene in zip(axes[0], scenes):
        for order in sorted({r["order"] for r in rows if r["scene"] == scene}):
            for method, colour in colours.items():
                pts = [(r["total_s"], r["rms"]) for r in rows if r["scene"] == scene and r["order"] == order
                       and r["method"] == method]
                if pts:
                    x, y = zip(*sorted(pts))
                    ax.loglog(x, y, "o-" if order == min(r["order"] for r in rows) else "s--", color=colour,
                              label=f"{method}, N={order}")
            plans = [(r["total_s"], r["rms"]) for r in rows if r["scene"] == scene and r["order"] == order
                     and r["method"].startswith("plan")]
            if plans:
                ax.loglog(*zip(*plans), "k*", markersize=12, label=f"plan + stiff cells, N={order}")
            ex = [r["total_s"] for r in rows if r["scene"] == scene and r["order"] == order
                  and r["method"] == "exact per-vertex"]
            if ex:
                ax.axvline(ex[0], color="gray", linestyle=":", label=f"exact per-vertex, N={order} (scaled)")
        ax.set_xlabel("wall time per lighting: node evaluation + shading every vertex (s, 2 cores)")
        ax.set_ylabel("RMS radiance error relative to exact")
        ax.set_title(f"{scene} scene")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)


def markdown(rows, meta) -> str:
    out = [f"# shgrad grid report", "",
           f"native {meta['native']}, {meta['receivers_demo']} demo receivers, {meta['lights_demo']} demo lights; "
           f"exact per-vertex times are measured on {meta['check']} random vertices and scaled to all (marked *).",
           "Errors: radiance at vertices vs exact per-vertex evaluation at the same SH order (RMS and max, relative).",
           "Per lighting (what a new light configuration costs): node evaluation (`nodes s`, for plans with the "
           "stiff cells' exact corrections) + shading every vertex (`shade s`) = `total s`. Per receiver geometry, "
           "once (occupied cells, cell order; like PRT's transfer precomputation): `geometry s`.",
           "", "| scene | N | method | grid | nodes | nodes s | shade s | total s | geometry s | RMS | max | MiB |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["method"].startswith("update"):
            continue
        out.append(f"| {r['scene']} | {r['order']} | {r['method']} | {r.get('shape', '')} | {r['nodes']} | "
                   f"{r['build_s']:.3f} | {r['shade_s']:.3f}{'*' if r['scaled'] else ''} | {r['total_s']:.3f} | "
                   f"{r.get('geometry_s', 0.0):.3f} | {r['rms']:.1e} | {r['max']:.1e} | {r['memory_mb']:.1f} |")
    out += ["", "## Hermite vs trilinear at equal node count", ""]
    for scene in sorted({r["scene"] for r in rows}):
        for N in sorted({r["order"] for r in rows if r["scene"] == scene}):
            by = {}
            for r in rows:
                if r["scene"] == scene and r["order"] == N and r["method"] in ("trilinear", "hermite", "hermite_fd"):
                    by.setdefault(r["nodes"], {})[r["method"]] = r["rms"]
            for nodes, m in sorted(by.items()):
                out.append(f"- {scene} N={N}, {nodes} nodes: trilinear/hermite {m['trilinear'] / m['hermite']:.0f}x, "
                           f"trilinear/hermite_fd {m['trilinear'] / m['hermite_fd']:.0f}x")
    out += ["", "## Hermite vs trilinear on the same plan (same nodes, stiff cells handled the same way)", ""]
    for r in rows:
        if "trilinear_same_plan_rms" in r:
            out.append(f"- {r['scene']} N={r['order']} {r['method']} {r.get('shape', '')}: RMS hermite "
                       f"{r['rms']:.1e}, trilinear {r['trilinear_same_plan_rms']:.1e}: "
                       f"{r['trilinear_same_plan_rms'] / max(r['rms'], 1e-300):.0f}x")
    out += ["", "## Stiff cells: why exact per-vertex corrections", "",
            "Near a light the field varies faster than a cell and its gradient grows like 1/distance; across a "
            "light's plane the gradient jumps. Refining the grid there would have to resolve a kink of zero width "
            "(the error falls only like h^1.7 across planes, MATH.md 4.5b), and refined cells would still straddle "
            "the plane. Instead the plan finds the (cell, light) pairs whose modelled error exceeds the tolerance, "
            "takes those lights out of those cells' interpolation and adds their exact per-vertex contribution. It "
            "costs one exact evaluation per affected (vertex, light) pair, only in the affected cells (a few % of "
            "the vertices in the demo), and it is exact by construction: vertices next to a light or on its plane "
            "get the analytic value of that light. The rows above show what it buys at equal nodes: compare a "
            "plan row with the plain grid of similar node count (same scene, same order).", ""]
    out += ["", "## Speed-up against exact per-vertex evaluation at <= 1 % RMS error", ""]
    for scene in sorted({r["scene"] for r in rows}):
        for N in sorted({r["order"] for r in rows if r["scene"] == scene}):
            ex = [r for r in rows if r["scene"] == scene and r["order"] == N and r["method"] == "exact per-vertex"][0]
            ok = [r for r in rows if r["scene"] == scene and r["order"] == N and "rms" in r and r["rms"] <= 0.01
                  and r["method"] != "exact per-vertex"]
            if ok:
                best = min(ok, key=lambda r: r["total_s"])
                out.append(f"- {scene} N={N}: {best['method']} {best.get('shape', '')} in {best['total_s']:.3f} s vs "
                           f"{ex['total_s']:.1f} s* exact: {ex['total_s'] / best['total_s']:.0f}x "
                           f"(RMS {best['rms']:.1e}, max {best['max']:.1e})")
    out += ["", "## Incremental updates (move one light; update the grid and stiff cells, re-shade every vertex)", ""]
    for r in rows:
        if r["method"].startswith("update"):
            out.append(f"- {r['scene']} N={r['order']}: update {1e3 * r['update_s']:.1f} ms + shade "
                       f"{1e3 * r['shade_s']:.1f} ms; difference to an exact rebuild {r['drift_vs_rebuild']:.1e}")
    out += ["", "![error against run time](error_vs_time.png)", ""]
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out/report"))
    ap.add_argument("--full", action="store_true", help="the seed's 1.3 M receiver vertices")
    ap.add_argument("--smoke", action="store_true", help="tiny sizes (CI)")
    args = ap.parse_args(argv)
    if args.smoke:
        receivers, lights_n, orders, sizes, check = 3000, 40, (3,), (5, 9), 300
    elif args.full:
        receivers, lights_n, orders, sizes, check = 1_300_000, 713, (3, 5), (5, 9, 17, 33), 2000
    else:
        receivers, lights_n, orders, sizes, check = 200_000, 713, (3, 5), (5, 9, 17, 33), 2000
    args.out.mkdir(parents=True, exist_ok=True)
    log = lambda s: print(s, flush=True)  # noqa: E731
    demo = stained_glass(lights=lights_n, receivers=receivers)
    log(f"demo scene: {len(demo.lights)} lights, {len(demo.receivers)} receivers")
    rows = study("demo", demo.lights, demo.receivers, orders, sizes, check, log)
    near_lights, near_rec = near_light_scene(receivers // 4)
    log(f"near-light scene: {len(near_lights)} lights, {len(near_rec)} receivers")
    rows += study("near", near_lights, near_rec, orders, sizes, check, log)
    meta = dict(native=native_version(), receivers_demo=len(demo.receivers), lights_demo=len(demo.lights),
                check=check)
    plot(rows, args.out / "error_vs_time.png")
    for name, text in (("report.md", markdown(rows, meta)), ("report.json", json.dumps(dict(meta=meta, rows=rows),
                                                                                            indent=1, default=str))):
        tmp = args.out / f".{name}.tmp"
        tmp.write_text(text)
        tmp.replace(args.out / name)
    log(f"wrote {args.out / 'report.md'}, report.json, error_vs_time.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
