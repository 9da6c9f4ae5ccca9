"""Time to a first shadowed preview, and the trace rate behind plan.SHADOW_RAYS_PER_SECOND.

Scene: the demo (core/demo_scene.stained_glass: a floor and three spheres under
a stained-glass window of lights) at a given receiver count; occluders are the
receivers' own triangles (floor grid + the spheres' hulls), as the add-on gives.
Stages, timed in one run: plan (shadows=True), trace (shadowed_transfer: BVH +
rays through a fresh ShadowedTransferCache), grid + stiff cells (the rest of
PreviewBake.build; the cache is hit), radiance, then a light edit (update +
radiance, never traced) and the same light edit without shadows for comparison.

usage: python bench/bench_shadowed_bake.py [--receivers N] [--lights L] [--trace-only] [--smoke]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shgrad_addon.core import plan_scene  # noqa: E402
from shgrad_addon.core.bake import PreviewBake, ShadowInputs, shadowed_transfer  # noqa: E402
from shgrad_addon.core.demo_scene import receiver_triangles, stained_glass  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--receivers", type=int, default=100_000)
    ap.add_argument("--lights", type=int, default=713)
    ap.add_argument("--tolerance", type=float, default=0.01)
    ap.add_argument("--trace-only", action="store_true")
    ap.add_argument("--smoke", action="store_true", help="tiny sizes (CI)")
    a = ap.parse_args()
    if a.smoke:
        a.receivers, a.lights = 3000, 40
    sc = stained_glass(lights=a.lights, receivers=a.receivers)
    rec, tris = sc.receivers, receiver_triangles(sc)
    sh = ShadowInputs.from_receiver_mesh(rec, tris)
    print(f"{len(rec)} receivers, {len(tris)} occluder triangles, {len(sc.lights)} lights", flush=True)
    t0 = time.perf_counter()
    plan = plan_scene(sc.lights, rec, a.tolerance, shadows=True, occluder_triangles=len(tris),
                      verify_samples=0 if a.trace_only else 256)
    t1 = time.perf_counter()
    print(f"plan {t1 - t0:.2f} s: order {plan.order}, {plan.shadow_rays} rays, estimated trace "
          f"{plan.shadow_seconds:.1f} s", flush=True)
    _, cache = shadowed_transfer(plan, rec, sh)
    t2 = time.perf_counter()
    rays = len(rec) * plan.shadow_rays
    print(f"trace {t2 - t1:.2f} s: {len(rec) / (t2 - t1):.0f} vertices/s, {rays / (t2 - t1) / 1e6:.1f} M rays/s "
          f"(incl. BVH build)", flush=True)
    if a.trace_only:
        return
    bake = PreviewBake.build(plan, sc.lights, rec, shadows=sh, shadow_cache=cache)
    t3 = time.perf_counter()
    out = np.empty((len(rec), 3))
    bake.radiance(out)
    t4 = time.perf_counter()
    print(f"grid + stiff {t3 - t2:.2f} s, radiance {1e3 * (t4 - t3):.0f} ms; first shadowed preview "
          f"{t4 - t0:.2f} s after the plan started", flush=True)
    moved = sc.lights.translated(np.array([0.05, 0, 0]), [0]) if hasattr(sc.lights, "translated") else None
    if moved is None:
        v = sc.lights.vertices.copy()
        v[:sc.lights.counts[0]] += [0.05, 0, 0]
        from shgrad_addon.core import LightSet
        moved = LightSet.from_polygons(v, sc.lights.counts, sc.lights.radiance, sc.lights.two_sided)
    plain = PreviewBake.build(plan, sc.lights, rec)
    out2 = np.empty_like(out)
    plain.radiance(out2)
    for name, b, o in (("shadowed", bake, out), ("unshadowed", plain, out2)):
        ts = []
        for k in range(3):
            t = time.perf_counter()
            b.update(moved if k % 2 == 0 else sc.lights)
            b.radiance(o)
            ts.append(time.perf_counter() - t)
        print(f"light edit ({name}): median {1e3 * sorted(ts)[1]:.1f} ms", flush=True)


if __name__ == "__main__":
    main()
