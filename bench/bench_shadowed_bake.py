"""Time to a first shadowed preview, and the trace rate behind plan.SHADOW_RAYS_PER_SECOND.

Scene: the demo (core/demo_scene.stained_glass: a floor and three spheres under
a stained-glass window of lights) at a given receiver count; occluders are the
receivers' own triangles (floor grid + the spheres' hulls), as the add-on gives.
Stages, timed in one run: plan (shadows=True), trace (shadowed_transfer: BVH +
rays through a fresh ShadowedTransferCache), grid + stiff cells (the rest of
PreviewBake.build; the cache is hit), radiance, then a sequence of light edits (drags and jumps), each shaded
incrementally (PreviewBake.radiance(out, incremental=True)) and, on a second bake, in
full, side by side, with and without shadows; the incremental edits' stages (update,
radiance, glossy texture) are printed as medians per kind. Shadowed, the incremental bake
keeps its visibility during a drag (update(retrace=False), as the add-on does) and settles
it when the drag stops (settle_visibility: visibility ends at the lights), timed apart; the
full one is exact at every step (re-traced where a light moved). With glossy receivers, each
incremental edit also makes the inputs of the GPU's own interpolation of the glossy
coefficients (glossy_nodes.draw_nodes: what the overlay does on a hardware GPU instead of the
glossy texture), timed on its own: an edit on that path costs update + radiance + it on
the CPU, plus the GPU's pass (bench/bench_glossy_gpu.py times the GPU side).

usage: python bench/bench_shadowed_bake.py [--receivers N] [--lights L] [--glossy ROUGHNESS] [--trace-only] [--smoke]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dataclasses  # noqa: E402

from shgrad_addon.core import glossy, plan_scene  # noqa: E402
from shgrad_addon.core import glossy_nodes  # noqa: E402
from shgrad_addon.core.receivers import Receivers  # noqa: E402
from shgrad_addon.core.bake import PreviewBake, ShadowInputs, shadowed_transfer  # noqa: E402
from shgrad_addon.core.demo_scene import receiver_triangles, stained_glass  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--receivers", type=int, default=100_000)
    ap.add_argument("--lights", type=int, default=713)
    ap.add_argument("--tolerance", type=float, default=0.01)
    ap.add_argument("--trace-only", action="store_true")
    ap.add_argument("--glossy", type=float, default=None, metavar="ROUGHNESS",
                    help="the spheres glossy metal (Principled, metallic 0.9) of this roughness: the edits then "
                         "also write the glossy coefficient texture (glossy.draw_inputs)")
    ap.add_argument("--smoke", action="store_true", help="tiny sizes (CI)")
    a = ap.parse_args()
    if a.smoke:
        a.receivers, a.lights = 3000, 40
    sc = stained_glass(lights=a.lights, receivers=a.receivers)
    rec, tris = sc.receivers, receiver_triangles(sc)
    if a.glossy is not None:   # every vertex off the floor (the spheres) glossy
        on = rec.positions[:, 2] > 1e-6
        rec = Receivers.from_arrays(rec.positions, rec.normals, rec.albedo, bsdf=np.where(on, 1, 0),
                                    roughness=a.glossy, metallic=np.where(on, 0.9, 0.0))
        sc = dataclasses.replace(sc, receivers=rec)
    sh = ShadowInputs.from_receiver_mesh(rec, tris)
    print(f"{len(rec)} receivers, {len(tris)} occluder triangles, {len(sc.lights)} lights", flush=True)
    t0 = time.perf_counter()
    plan = plan_scene(sc.lights, rec, a.tolerance, shadows=True, occluder_triangles=len(tris),
                      verify_samples=0 if a.trace_only else 256)
    t1 = time.perf_counter()
    print(f"plan {t1 - t0:.2f} s: order {plan.order} (diffuse {plan.diffuse_bands}, glossy {plan.glossy_order}, "
          f"{plan.glossy_receivers} glossy receivers), {plan.shadow_rays} rays, estimated trace "
          f"{plan.shadow_seconds:.1f} s", flush=True)
    _, cache = shadowed_transfer(plan, rec, sh, lights=sc.lights)   # (rays end at the lights, as the bake traces them)
    t2 = time.perf_counter()
    rays = len(rec) * plan.shadow_rays
    print(f"trace {t2 - t1:.2f} s: {len(rec) / (t2 - t1):.0f} vertices/s, {rays / (t2 - t1) / 1e6:.1f} M rays/s "
          f"(incl. BVH build)", flush=True)
    if a.trace_only:
        return
    bake = PreviewBake.build(plan, sc.lights, rec, shadows=sh, shadow_cache=cache)
    t3 = time.perf_counter()
    if bake.shadow_cache.retraced:
        raise RuntimeError(f"PreviewBake.build re-traced after the trace stage: {bake.shadow_cache.message}")
    out = np.empty((len(rec), 3))
    bake.radiance(out)
    t4 = time.perf_counter()
    print(f"grid + stiff {t3 - t2:.2f} s, radiance {1e3 * (t4 - t3):.0f} ms; first shadowed preview "
          f"{t4 - t0:.2f} s after the plan started", flush=True)
    edit_sequence(sc, plan, rec, sh, cache, bake, out, edits=10 if a.smoke else 40)


def drag_sequence(lights, rng, edits, kinds=None):
    """Light edits as an artist makes them: drags (a light moved in 10 small steps, one per
    redraw) of random lights, and every fifth edit a jump of one light across the room.
    kinds: a list that gets "jump" or "drag" for each edit yielded."""
    starts = np.concatenate([[0], np.cumsum(lights.counts)])
    from shgrad_addon.core import LightSet
    k = 0
    while k < edits:
        i = int(rng.integers(len(lights)))
        step = rng.normal(0, 0.02, 3)
        for j in range(10 if k % 5 else 1):
            v = lights.vertices.copy()
            v[starts[i]:starts[i + 1]] += step if k % 5 else rng.normal(0, 0.8, 3)
            lights = LightSet.from_polygons(v, lights.counts, lights.radiance, lights.two_sided)
            if kinds is not None:
                kinds.append("drag" if k % 5 else "jump")
            yield lights
            k += 1
            if k == edits:
                return


def edit_sequence(sc, plan, rec, sh, cache, bake, out, edits):
    """The same edits applied to an incrementally shaded bake and to one shaded in full
    every time, side by side (shadowed, then unshadowed): per-edit time and how far the
    incremental shade is from the full one (max over vertices, relative to the RMS)."""
    for name, shadows in (("shadowed", sh), ("unshadowed", None)):
        inc = bake if shadows is not None else PreviewBake.build(plan, sc.lights, rec)
        full = PreviewBake.build(plan, sc.lights, rec, shadows=shadows, shadow_cache=cache)
        full.edit_tolerance = 0.0   # (its glossy texture, too, is rewritten whole at every edit)
        o_inc = out if shadows is not None else inc.radiance()
        o_full = full.radiance()
        g_inc, g_full = glossy.draw_inputs(inc), glossy.draw_inputs(full)   # (None: no glossy receiver)
        n_inc = glossy_nodes.draw_nodes(inc)
        t_inc, t_full, errs, share, kinds, stages, t_nodes, sent = [], [], [], [], [], [], [], []
        settles, settled = [], []   # (seconds, receivers whose rows changed) per settle; drags' last steps
        seq = list(drag_sequence(sc.lights, np.random.default_rng(11), edits, kinds))
        for k, lights in enumerate(seq):
            # the add-on's drag: visibility kept during the steps, settled once the drag stops
            # (the last step of a drag, and every jump)
            last = k + 1 == len(seq) or kinds[k + 1] == "jump" or kinds[k] == "jump" or k % 10 == 9
            t = time.perf_counter()
            inc.update(lights, retrace=False)
            t1 = time.perf_counter()
            inc.radiance(o_inc, incremental=True)
            t2 = time.perf_counter()
            if g_inc is not None:
                g_inc = glossy.draw_inputs(inc, previous=g_inc)
            t_inc.append(time.perf_counter() - t)
            stages.append((t1 - t, t2 - t1, t + t_inc[-1] - t2))
            if n_inc is not None:   # the GPU path's per-edit CPU work, instead of the texture
                t3 = time.perf_counter()
                n_new = glossy_nodes.draw_nodes(inc, previous=n_inc)
                t_nodes.append(time.perf_counter() - t3)
                sent.append(n_new.edit_nbytes(n_inc))
                n_inc = n_new
            if last and inc.visibility_stale:
                ts = time.perf_counter()
                changed = inc.settle_visibility()
                inc.radiance(o_inc, incremental=True)
                settles.append(time.perf_counter() - ts)
                settled.append(changed)
            t = time.perf_counter()
            full.update(lights)       # visibility exact at every step: a re-trace where a light moved
            full.radiance(o_full)
            if g_full is not None:
                g_full = glossy.draw_inputs(full, previous=g_full)
            t_full.append(time.perf_counter() - t)
            if not inc.visibility_stale:
                errs.append(float(np.abs(o_inc - o_full).max() / np.sqrt(np.mean(o_full ** 2))))
            share.append(inc.last_shade.touched / len(rec))
        ti, tf = np.array(t_inc) * 1e3, np.array(t_full) * 1e3
        if g_inc is not None:
            name += f", glossy texture of {len(inc.glossy.index)} rows at {g_inc.order} bands"
        print(f"light edits ({name}, {edits} edits: drags of 10 steps and jumps): incremental median "
              f"{np.median(ti):.1f} ms (p90 {np.percentile(ti, 90):.1f}, max {ti.max():.1f}), full shade median "
              f"{np.median(tf):.1f} ms (p90 {np.percentile(tf, 90):.1f}); ratio of medians "
              f"{np.median(tf) / np.median(ti):.1f}x; reshaded {100 * np.mean(share):.0f} % of the vertices on "
              f"average; max |incremental - full| / RMS {max(errs):.2e} (bound "
              f"{inc.incremental_tolerance:.2e})", flush=True)
        if settles:
            ts = np.array(settles) * 1e3
            print(f"  shadows settled after {len(ts)} drags and jumps (visibility ends at the lights: the receivers "
                  f"whose rays can meet a moved light's old or new surface re-traced, the changed rows reshaded): "
                  f"median {np.median(ts):.1f} ms (p90 {np.percentile(ts, 90):.1f}, max {ts.max():.1f}); "
                  f"rows changed median {int(np.median(settled))} of {len(rec)}", flush=True)
        jump = np.array(kinds) == "jump"
        print(f"  by kind: {int(jump.sum())} jumps median {np.median(ti[jump]):.1f} ms (max {ti[jump].max():.1f}; "
              f"full {np.median(tf[jump]):.1f}), {int((~jump).sum())} drag steps median {np.median(ti[~jump]):.1f} ms "
              f"(p90 {np.percentile(ti[~jump], 90):.1f}, max {ti[~jump].max():.1f})", flush=True)
        st = np.array(stages) * 1e3
        for kind, sel in (("jumps", jump), ("drag steps", ~jump)):
            u, r, g = np.median(st[sel], axis=0)
            print(f"  {kind}, median per stage: update {u:.1f} ms, radiance {r:.1f} ms"
                  + (f", glossy texture {g:.1f} ms" if g_inc is not None else ""), flush=True)
            if n_inc is not None:
                tn = np.array(t_nodes)[sel] * 1e3
                cpu = st[sel, 0] + st[sel, 1] + tn
                up = np.array(sent)[sel]
                print(f"    glossy on the GPU instead: its inputs {np.median(tn):.1f} ms (the texture's "
                      f"{g / np.median(tn):.1f}x), so an edit costs the CPU {np.median(cpu):.1f} ms median "
                      f"(max {cpu.max():.1f}) and uploads {np.median(up) / 2**20:.1f} MiB median (max "
                      f"{up.max() / 2**20:.1f}), not {n_inc.texture_nbytes / 2**20:.1f} MiB "
                      f"(1/{n_inc.texture_nbytes / np.median(up):.1f})",
                      flush=True)
        assert max(errs) <= inc.incremental_tolerance * (1 + 1e-9), "the incremental shade left its bound"

if __name__ == "__main__":
    main()
