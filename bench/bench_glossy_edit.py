"""Light edit with glossy receivers: the per-edit stages, before and after, in one run.

A floor of ~200 k vertices, all glossy (Principled, half metal, roughness 0.5),
under 40 small area lights (a quarter of them low: stiff cells, exact corrections), baked at grid order N = 5 and N = 8 (the glossy
lobe uses all N bands). Each edit moves one light; per edit (medians):

  grid update         PreviewBake.update (the changed polygon's nodes and stiff cells)
  diffuse radiance    PreviewBake.radiance into a persistent buffer (the diffuse part)
  glossy coeffs       before: grid.interpolate (float64 (G, N*N, 3)) + the dense stiff
                      correction, as PreviewBake.glossy_coefficients did
  texture packing     before: glossy.pack_texture into the previous texture buffer
  coeffs -> texture   after: glossy.draw_inputs(previous=...), i.e. the native float32
                      interpolation straight into the texture + the sparse stiff rows
  upload prep         before: table_texture rebuilt, texture and table copied to bytes
                      (what render/headless did per edit); after: the cached table (not
                      re-uploaded) and the texture handed over as a buffer (no copy)

"before" and "after" run alternately on the same bake state, and the after
texture is checked equal to the before one (every value the float64
coefficient rounded once to float32).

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

from shgrad_addon.core import LightSet, plan_scene  # noqa: E402
from shgrad_addon.core import glossy  # noqa: E402
from shgrad_addon.core.bake import PreviewBake  # noqa: E402
from shgrad_addon.core.plan import Receivers  # noqa: E402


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
    out = bake.grid.interpolate(bake._glossy_pos, bake.method)
    out += bake.glossy_correction
    return out


def old_upload_prep(d) -> int:
    table = glossy.table_texture.__wrapped__(d.order)      # rebuilt per edit
    return len(np.ascontiguousarray(d.texture, np.float32).tobytes()) + len(table.tobytes())


def new_upload_prep(d, last_table) -> int:
    n = memoryview(np.ascontiguousarray(d.texture, np.float32)).nbytes
    if d.table is not last_table:
        n += memoryview(d.table).nbytes
    return n


def run(order: int, rec, lights, edits: int, rng) -> dict:
    t0 = time.perf_counter()
    plan = plan_scene(lights, rec, 0.02, order=order, verify_samples=0)
    bake = PreviewBake.build(plan, lights, rec)
    build_s = time.perf_counter() - t0
    N = min(order, glossy.MAX_GLOSSY_ORDER)
    m = bake.glossy_material
    rad = np.empty((len(rec), 3))
    prev = glossy.draw_inputs(bake, order=N)
    old_tex = prev.texture.copy()
    st = {k: [] for k in ("grid update", "diffuse radiance", "glossy coeffs (before)", "texture packing (before)",
                          "coeffs -> texture (after)", "upload prep (before)", "upload prep (after)")}
    cur = lights
    for e in range(edits):
        cur = moved(cur, int(rng.integers(len(cur.counts))), np.r_[rng.uniform(-0.2, 0.2, 2), 0.0])
        t = time.perf_counter(); bake.update(cur); st["grid update"].append(time.perf_counter() - t)
        t = time.perf_counter(); bake.radiance(out=rad); st["diffuse radiance"].append(time.perf_counter() - t)
        t = time.perf_counter(); c = old_coefficients(bake); st["glossy coeffs (before)"].append(time.perf_counter() - t)
        t = time.perf_counter()
        glossy.pack_texture(c[:, :N * N], m["roughness"], m["f0"], m["f90"], m["f0d"], out=old_tex)
        st["texture packing (before)"].append(time.perf_counter() - t)
        del c
        last_table = prev.table
        t = time.perf_counter(); prev = glossy.draw_inputs(bake, order=N, previous=prev)
        st["coeffs -> texture (after)"].append(time.perf_counter() - t)
        t = time.perf_counter(); old_upload_prep(prev); st["upload prep (before)"].append(time.perf_counter() - t)
        t = time.perf_counter(); new_upload_prep(prev, last_table); st["upload prep (after)"].append(time.perf_counter() - t)
        # the dense correction keeps rounding residue of removed stiff entries that the sparse one drops
        if not np.allclose(prev.texture, old_tex, rtol=1e-6, atol=1e-6 * float(np.abs(old_tex).max())):
            raise SystemExit(f"N={order}: the native texture differs from pack_texture's")
    med = {k: 1e3 * statistics.median(v) for k, v in st.items()}
    med["_build_s"] = build_s
    med["_glossy"] = len(bake.glossy_index)
    med["_stiff_rows"] = len(bake.glossy_corrected_rows())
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
              f"{args.lights} lights, bake {r['_build_s']:.1f} s; median of {args.edits} edits")
        print("| stage | before ms | after ms | before / after |")
        print("|---|---|---|---|")
        for k in ("grid update", "diffuse radiance"):
            print(f"| {k} | {r[k]:.2f} | {r[k]:.2f} | (unchanged) |")
        b = r["glossy coeffs (before)"] + r["texture packing (before)"]
        a = r["coeffs -> texture (after)"]
        print(f"| glossy coeffs | {r['glossy coeffs (before)']:.2f} | - | |")
        print(f"| texture packing | {r['texture packing (before)']:.2f} | - | |")
        print(f"| glossy coeffs + texture packing | {b:.2f} | {a:.2f} | {b / a:.1f}x |")
        ub, ua = r["upload prep (before)"], r["upload prep (after)"]
        print(f"| upload prep | {ub:.2f} | {ua:.2f} | {ub / max(ua, 1e-6):.1f}x |")
        base = r["grid update"] + r["diffuse radiance"]
        print(f"| whole edit (update + radiance + glossy + upload prep) | {base + b + ub:.2f} | {base + a + ua:.2f} "
              f"| {(base + b + ub) / (base + a + ua):.1f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
