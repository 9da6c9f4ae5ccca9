"""Light edit with glossy receivers: the per-edit stages, before and after, in one run.

A floor of ~200 k vertices, all glossy (Principled, half metal, roughness 0.5),
under 40 small area lights (a quarter of them low: stiff cells, exact corrections), baked at grid order N = 5 and N = 8 (the glossy
lobe uses all N bands). Each edit moves one light; per edit (medians):

  grid nodes          SHGrid.update inside PreviewBake.update: the moved polygon (old
                      out, new in) at every stored node. now: the kernel adds into the
                      node blocks in place (shg_eval_nodes, the drift bound's maxima in
                      the same pass); previous: sh_eval into fresh arrays, transposes to
                      the node layout, a (K, 4, S) delta added in numpy, whole-grid maxima
                      (timed on a copy of the same nodes; the results are checked equal)
  stiff cells         the rest of PreviewBake.update (the moved polygon's stiff cells:
                      part grid, exact values, corrections)
  diffuse radiance    PreviewBake.radiance into a persistent buffer (the diffuse part)
  coeffs -> texture   now: glossy.draw_inputs(previous=...): one native float32 pass
                      straight into the texture, the stiff rows' float64 corrections added
                      before the rounding (shg_interp_coeffs_f32_add); previous: the same
                      pass without them, then the stiff rows interpolated again in float64,
                      corrected, transposed and scattered in numpy (checked equal)
  glossy coeffs + texture packing (oldest): grid.interpolate (float64 (G, N*N, 3)) + the
                      dense stiff correction + glossy.pack_texture (checked close)
  upload prep         oldest: table_texture rebuilt, texture and table copied to bytes;
                      now: the cached table (not re-uploaded) and the texture handed over
                      as a buffer (no copy)

Every path runs on the same bake state within each edit. Those stages are full writes
(edit_tolerance 0, so the paths can be checked equal); "incremental" then times a second
bake taking the same edits the way the viewport does (PreviewBake.radiance(incremental=True),
draw_inputs(previous=...) rewriting only the texture rows of cells the edit changed by more
than edit_tolerance), with its largest departure from the full bake.

    .venv/bin/python bench/bench_glossy_edit.py            # ~200 k glossy vertices, 40 lights
    .venv/bin/python bench/bench_glossy_edit.py --smoke    # CI: seconds
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from shgrad_addon.core import LightSet, plan_scene, sh_eval  # noqa: E402
from shgrad_addon.core import glossy  # noqa: E402
from shgrad_addon.core.bake import PreviewBake  # noqa: E402
from shgrad_addon.core.lights import polygon_difference  # noqa: E402
from shgrad_addon.core.receivers import Receivers  # noqa: E402


def scene(cuts: int, n_lights: int, seed: int = 0):
    t = np.linspace(-4.0, 4.0, cuts + 1)
    X, Y = np.meshgrid(t, t)
    pos = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    rec = Receivers.from_arrays(pos, np.tile([0, 0, 1.0], (len(pos), 1)), 0.8, bsdf=1, roughness=0.5,
                                metallic=0.5)
    rng = np.random.default_rng(seed)
    verts, rad = [], []
    for i in range(n_lights):
        # every fourth light low over the floor: stiff cells there, exact glossy corrections
        c = np.r_[rng.uniform(-3.5, 3.5, 2), 0.15 if i % 4 == 0 else rng.uniform(0.6, 2.0)]
        sx, sy = rng.uniform(0.05, 0.2, 2)
        verts.append(c + np.array([[-sx, -sy, 0], [-sx, sy, 0], [sx, sy, 0], [sx, -sy, 0]]))   # facing down
        rad.append(rng.uniform(2, 8, 3))
    return rec, LightSet.from_polygons(np.vstack(verts), [4] * n_lights, np.array(rad))


def moved(lights: LightSet, i: int, d) -> LightSet:
    v = lights.vertices.copy()
    v[4 * i:4 * i + 4] += d
    return LightSet.from_polygons(v, lights.counts, lights.radiance)


def old_coefficients(bake) -> np.ndarray:
    """PreviewBake.glossy_coefficients as it was: float64 interpolation + the dense correction."""
    out = bake.grid.interpolate(bake.glossy.positions, bake.method)
    out += bake.corrections.glossy_correction
    return out


def previous_grid_nodes(grid, old: LightSet, new: LightSet, nodes: np.ndarray) -> None:
    """SHGrid.update's node work as it was before shg_eval_nodes, on `nodes` (a copy of
    the grid's): sh_eval of new minus old into fresh arrays, transposed into a (K, 4, S)
    delta, added in numpy, with the drift bound's whole-grid maxima."""
    removed, added = polygon_difference(old, new)
    delta_lights = LightSet.concatenate(old.subset(removed).scaled(-1.0), new.subset(added))
    K, S, nc = nodes.shape[0], nodes.shape[2], grid.order ** 2
    coeffs, grads = sh_eval(grid.node_positions(), delta_lights, grid.order)
    delta = np.zeros((K, 4, S))
    delta[:, 0, :3 * nc] = coeffs.transpose(0, 2, 1).reshape(K, 3 * nc)
    for a in range(3):
        delta[:, 1 + a, :3 * nc] = grads[..., a].transpose(0, 2, 1).reshape(K, 3 * nc)
    scale = max(np.abs(nodes[:, 0]).max(initial=0.0), 1e-300)
    nodes[:, :4] += delta
    _ = scale + np.abs(delta[:, 0]).max(initial=0.0) + np.abs(nodes[:, 0]).max(initial=0.0)


def time_grid_updates(grid, st: dict, name: str):
    """Wraps grid.update (called by PreviewBake.update) so that each call first runs the
    previous node path on a copy of the same nodes (st["grid nodes (previous)"]), then
    the real update (st["grid nodes"]), and checks both left the same numbers (unless
    the drift bound made the update rebuild). Returns the function that unwraps it."""
    real = grid.update

    def timed(lights_, job=None, change=None, keep_change=False):
        t_all = time.perf_counter()
        scratch, drift, old = grid.node_blocks.copy(), grid.drift_bound, grid.lights
        t = time.perf_counter(); previous_grid_nodes(grid, old, lights_, scratch)
        st["grid nodes (previous)"].append(time.perf_counter() - t)
        t = time.perf_counter(); r = real(lights_, job=job, change=change, keep_change=keep_change)
        st["grid nodes"].append(time.perf_counter() - t)
        # the same bits, or (colour factors: the change made as colour x geometry) to rounding
        a, b = scratch[:, :4], grid.node_blocks[:, :4]
        same = (np.abs(a - b).max() <= 1e-13 * np.abs(a).max()) if keep_change else np.array_equal(a, b)
        if grid.drift_bound > drift and not same:
            raise SystemExit(f"{name}: the in-place node update differs from the previous numpy path")
        st.setdefault("_wrapper", []).append(time.perf_counter() - t_all)
        return r

    grid.update = timed
    return lambda: setattr(grid, "update", real)


def previous_texture(bake, tex: np.ndarray, lay: dict, cache: dict) -> None:
    """PreviewBake.glossy_coefficients_f32 as it was: the native float32 pass without the
    corrections, then the stiff rows again (float64 interpolation + correction, transposed,
    scattered into the texture); its inputs cached until the corrections change, as they were."""
    flat = tex.reshape(-1)
    bake.grid.interpolate_f32(bake.glossy.positions, flat, **lay, method=bake.method)
    rows = bake.corrections.glossy_rows()
    if not len(rows):
        return
    if cache.get("rows") is not rows:
        cache.update(rows=rows, pos=np.ascontiguousarray(bake.glossy.positions[rows]), corr=bake.corrections.glossy_correction[rows],
                     exact=np.empty_like(bake.corrections.glossy_correction[:len(rows)]))
    pos, corr, exact = cache["pos"], cache["corr"], cache["exact"]
    bake.grid.interpolate(pos, bake.method, out=exact)
    exact += corr
    n, ps, cs, off = lay["n_coeffs"], lay["point_stride"], lay["chan_stride"], lay["offset"]
    vals = np.ascontiguousarray(np.transpose(exact[:, :n], (0, 2, 1)), dtype=np.float32)
    G = len(bake.glossy.index)
    fit = min(G, (len(flat) - off) // ps)
    view = flat[off:off + fit * ps].reshape(fit, ps)
    inside = rows < fit
    r_in, v_in = (rows, vals) if inside.all() else (rows[inside], vals[inside])
    for c in range(3):
        view[r_in, c * cs:c * cs + n] = v_in[:, c]
    for k in np.flatnonzero(~inside):
        base = off + int(rows[k]) * ps
        for c in range(3):
            flat[base + c * cs:base + c * cs + n] = vals[k, c]


def old_upload_prep(d) -> int:
    table = glossy.table_texture.__wrapped__(d.order)      # rebuilt per edit
    return len(np.ascontiguousarray(d.texture, np.float32).tobytes()) + len(table.tobytes())


def new_upload_prep(d, last_table) -> int:
    n = memoryview(np.ascontiguousarray(d.texture, np.float32)).nbytes
    if d.table is not last_table:
        n += memoryview(d.table).nbytes
    return n


STAGES = ("grid nodes (previous)", "grid nodes", "stiff cells", "diffuse radiance", "texture (previous)",
          "coeffs -> texture", "glossy coeffs (oldest)", "texture packing (oldest)", "upload prep (oldest)",
          "upload prep")


def run(order: int, rec, lights, edits: int, rng) -> dict:
    t0 = time.perf_counter()
    plan = plan_scene(lights, rec, 0.02, order=order, verify_samples=0)
    bake = PreviewBake.build(plan, lights, rec)
    bake.edit_tolerance = 0.0   # full writes: the stages below are checked equal to each other
    build_s = time.perf_counter() - t0
    inc = PreviewBake.build(plan, lights, rec)   # the viewport's way: incremental writes
    inc_rad = inc.radiance()
    N = min(order, glossy.MAX_GLOSSY_ORDER)
    m = bake.glossy.material
    rad = np.empty((len(rec), 3))
    prev = glossy.draw_inputs(bake, order=N)
    inc_prev = glossy.draw_inputs(inc, order=N)
    old_tex = prev.texture.copy()
    prev_tex, lay, tex_cache = prev.texture.copy(), glossy.coefficient_layout(N), {}
    st = {k: [] for k in STAGES}
    st["incremental"], st["_inc_err"], st["_inc_rows"] = [], [], []
    grid = bake.grid
    undo = time_grid_updates(grid, st, f"N={order}")
    cur = lights
    for e in range(edits):
        cur = moved(cur, int(rng.integers(len(cur.counts))), np.r_[rng.uniform(-0.2, 0.2, 2), 0.0])
        t = time.perf_counter(); bake.update(cur); whole = time.perf_counter() - t
        # (whole includes the wrapper: the copy, the previous node path, the check; take it out)
        st["stiff cells"].append(whole - st["_wrapper"][-1])
        t = time.perf_counter(); bake.radiance(out=rad); st["diffuse radiance"].append(time.perf_counter() - t)
        t = time.perf_counter(); c = old_coefficients(bake); st["glossy coeffs (oldest)"].append(time.perf_counter() - t)
        t = time.perf_counter()
        glossy.pack_texture(c[:, :N * N], m["roughness"], m["f0"], m["f90"], m["f0d"], out=old_tex)
        st["texture packing (oldest)"].append(time.perf_counter() - t)
        del c
        t = time.perf_counter(); previous_texture(bake, prev_tex, lay, tex_cache)
        st["texture (previous)"].append(time.perf_counter() - t)
        last_table = prev.table
        t = time.perf_counter(); prev = glossy.draw_inputs(bake, order=N, previous=prev)
        st["coeffs -> texture"].append(time.perf_counter() - t)
        t = time.perf_counter(); old_upload_prep(prev); st["upload prep (oldest)"].append(time.perf_counter() - t)
        t = time.perf_counter(); new_upload_prep(prev, last_table); st["upload prep"].append(time.perf_counter() - t)
        t = time.perf_counter()
        inc.update(cur)
        inc.radiance(inc_rad, incremental=True)
        last_table = inc_prev.table
        inc_prev = glossy.draw_inputs(inc, order=N, previous=inc_prev)
        new_upload_prep(inc_prev, last_table)
        st["incremental"].append(time.perf_counter() - t)
        st["_inc_rows"].append(inc.glossy.last_write.vertices / max(len(inc.glossy.index), 1))
        st["_inc_err"].append(max(float(np.abs(inc_rad - rad).max() / np.sqrt(np.mean(rad ** 2))),
                                  float(np.abs(inc_prev.texture - prev.texture).max() / np.abs(prev.texture).max())))
        if not np.array_equal(prev.texture, prev_tex):
            raise SystemExit(f"N={order}: the one-pass texture differs from the previous two-pass one")
        # the dense correction keeps rounding residue of removed stiff entries that the sparse one drops
        if not np.allclose(prev.texture, old_tex, rtol=1e-6, atol=1e-6 * float(np.abs(old_tex).max())):
            raise SystemExit(f"N={order}: the native texture differs from pack_texture's")
    undo()
    inc_err, inc_rows = max(st.pop("_inc_err")), statistics.mean(st.pop("_inc_rows"))
    med = {k: 1e3 * statistics.median(v) for k, v in st.items()}
    med["_inc_err"], med["_inc_rows"], med["_inc_tol"] = inc_err, inc_rows, inc.incremental_tolerance
    med["_build_s"] = build_s
    med["_glossy"] = len(bake.glossy.index)
    med["_stiff_rows"] = len(bake.corrections.glossy_rows())
    med["_nodes"] = grid.node_blocks.shape[0]
    return med


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cuts", type=int, default=447, help="floor subdivisions: (cuts+1)^2 glossy vertices")
    ap.add_argument("--lights", type=int, default=40)
    ap.add_argument("--edits", type=int, default=7)
    ap.add_argument("--orders", type=int, nargs="+", default=[5, 8])
    ap.add_argument("--smoke", action="store_true", help="tiny scene, 2 edits (CI)")
    args = ap.parse_args(argv)
    if args.smoke:
        args.cuts, args.lights, args.edits = 40, 6, 2
    rec, lights = scene(args.cuts, args.lights)
    rng = np.random.default_rng(1)
    for order in args.orders:
        r = run(order, rec, lights, args.edits, rng)
        print(f"N = {order}: {r['_glossy']} glossy vertices ({r['_stiff_rows']} stiff-corrected), "
              f"{args.lights} lights, {r['_nodes']} grid nodes, bake {r['_build_s']:.1f} s; median of {args.edits} edits")
        print("| stage | previous ms | now ms | previous / now |")
        print("|---|---|---|---|")

        def row(name, before, after):
            ratio = f"{before / max(after, 1e-6):.1f}x" if before is not None else "(same code)"
            print(f"| {name} | {before if before is not None else after:.2f} | {after:.2f} | {ratio} |")

        row("grid nodes (SHGrid.update)", r["grid nodes (previous)"], r["grid nodes"])
        row("stiff cells (rest of PreviewBake.update)", None, r["stiff cells"])
        row("diffuse radiance", None, r["diffuse radiance"])
        row("coeffs -> texture (stiff rows in the native pass)", r["texture (previous)"], r["coeffs -> texture"])
        row("upload prep", None, r["upload prep"])
        now = r["grid nodes"] + r["stiff cells"] + r["diffuse radiance"] + r["coeffs -> texture"] + r["upload prep"]
        before = (r["grid nodes (previous)"] + r["stiff cells"] + r["diffuse radiance"] + r["texture (previous)"]
                  + r["upload prep"])
        row("whole edit (update + radiance + texture + upload prep)", before, now)
        print(f"| whole edit, incremental (the viewport's way) | {now:.2f} (full) | {r['incremental']:.2f} | "
              f"{now / max(r['incremental'], 1e-6):.1f}x |")
        print(f"incremental: {100 * r['_inc_rows']:.0f} % of the glossy rows rewritten on average; largest "
              f"departure from the full bake {r['_inc_err']:.1e} (radiance / RMS, texture / max; bound "
              f"{r['_inc_tol']:.1e} x RMS)")
        oldest = (r["grid nodes (previous)"] + r["stiff cells"] + r["diffuse radiance"] + r["glossy coeffs (oldest)"]
                  + r["texture packing (oldest)"] + r["upload prep (oldest)"])
        print(f"oldest path (float64 coefficients + pack_texture + bytes copies, same run): glossy coeffs "
              f"{r['glossy coeffs (oldest)']:.2f} + packing {r['texture packing (oldest)']:.2f} + upload prep "
              f"{r['upload prep (oldest)']:.2f} ms; whole edit {oldest:.2f} ms ({oldest / now:.1f}x now). "
              f"Diffuse radiance and the texture pass also gained from native changes not timed side by side "
              f"here (compare an older build).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
