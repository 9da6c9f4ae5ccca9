"""Live light edit benchmark, through the add-on's own depsgraph handler (real bpy).

Builds a scene of 700 area lights (squares and rectangles) and 13 emissive
triangle objects (713 lights, one object each) over a floor grid of ~1.3 M
vertices, bakes it, then moves one light at a time and reports, as medians
over the edits, the stages of one live edit:

  collect    depsgraph.updates -> LightSet (LightCache: detect + re-collect + splice)
  update     PreviewBake.update (grid and stiff corrections of the changed polygons)
  radiance   PreviewBake.radiance into the preview's persistent buffer, incrementally
             (only the cells the edit changed beyond the bake's edit tolerance)
  upload     float64 -> float32 into the overlay's persistent staging array
  handler    the whole handler (collect .. radiance, fingerprints, bookkeeping)

and, measured in the same run alternating with the edits, what those stages
cost the way they were done before: a full collect_lights, radiance into a
fresh array, a fresh float32 copy. "x" is incremental over full collect.

Then the same edit in the core alone on curved receivers: the embedded demo
scene (713 triangle lights, 1.3 M vertices of which ~30 % on spheres, each
with its own transfer vector; near lights make stiff cells) baked at N = 5 and
N = 3, one light moved per edit; stages (medians): grid nodes (SHGrid.update;
with the previous node path -- sh_eval, transposes, a numpy delta -- timed on
a copy of the same nodes and checked equal), stiff cells (the rest of
PreviewBake.update) and radiance into a persistent buffer.

    .venv/bin/python bench/bench_live_edit.py            # 713 lights, ~1.3 M vertices (minutes: the bake)
    .venv/bin/python bench/bench_live_edit.py --smoke    # CI: seconds
    .venv/bin/python bench/bench_live_edit.py --curved-only   # the core's curved-receiver edit alone (no bpy)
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
sys.path.insert(0, str(ROOT / "tests" / "blender"))


def build(floor_cuts: int, areas: int, triangles: int, seed: int = 0):
    import bpy
    import _ui_helpers as H

    bpy.ops.wm.read_factory_settings(use_empty=True)
    H.register_addon()
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=floor_cuts, y_subdivisions=floor_cuts, size=8.0)
    bpy.context.object.name = "Floor"
    rng = np.random.default_rng(seed)
    coll = bpy.context.scene.collection
    for i in range(areas):
        ld = bpy.data.lights.new(f"Area{i}", 'AREA')
        ld.shape = 'SQUARE' if i % 2 else 'RECTANGLE'
        ld.size, ld.size_y = float(rng.uniform(0.05, 0.2)), float(rng.uniform(0.05, 0.2))
        ld.energy = float(rng.uniform(1, 5))
        ld.color = tuple(rng.uniform(0.5, 1.0, 3))
        ob = bpy.data.objects.new(f"Area{i}", ld)
        ob.location = (*rng.uniform(-3.8, 3.8, 2), float(rng.uniform(0.8, 2.5)))
        coll.objects.link(ob)
    mat = H.emission_material("Glow", (1.0, 0.8, 0.6), 4.0)
    for i in range(triangles):
        me = bpy.data.meshes.new(f"Tri{i}")
        me.from_pydata([(0, 0, 0), (0.12, 0, 0), (0, 0.12, 0)], [], [(0, 2, 1)])   # faces -Z: toward the floor
        me.materials.append(mat)
        ob = bpy.data.objects.new(f"Tri{i}", me)
        ob.location = (*rng.uniform(-3.5, 3.5, 2), float(rng.uniform(1.0, 2.0)))
        coll.objects.link(ob)
    bpy.context.view_layer.update()
    return bpy.context.scene


def curved_edits(receivers: int, lights: int, edits: int, orders=(5, 3)) -> None:
    """The core's light edit on the demo scene (floor + spheres), stage by stage, at each order."""
    sys.path.insert(0, str(ROOT / "bench"))
    from bench_glossy_edit import time_grid_updates
    from shgrad_addon.core import LightSet, plan_scene
    from shgrad_addon.core.bake import PreviewBake
    from shgrad_addon.core.demo_scene import stained_glass

    scene = stained_glass(lights=lights, receivers=receivers)
    for order in orders:
        t0 = time.perf_counter()
        plan = plan_scene(scene.lights, scene.receivers, 0.01, order=order)
        bake = PreviewBake.build(plan, scene.lights, scene.receivers)
        rad = bake.radiance()
        build_s = time.perf_counter() - t0
        grid = bake.grid
        st = {k: [] for k in ("grid nodes (previous)", "grid nodes", "stiff cells", "radiance")}
        undo = time_grid_updates(grid, st, f"curved N={order}")
        tris = scene.lights.vertices.reshape(-1, 3, 3).copy()
        rng = np.random.default_rng(order)
        for e in range(edits):
            tris[int(rng.integers(len(tris)))] += [float(rng.uniform(-0.05, 0.05)), 0.0, 0.0]
            new = LightSet.from_triangles(tris, scene.lights.radiance, scene.lights.two_sided)
            t = time.perf_counter(); bake.update(new); whole = time.perf_counter() - t
            st["stiff cells"].append(whole - st["_wrapper"][-1])   # (the wrapper: copy, previous path, check)
            t = time.perf_counter(); bake.radiance(out=rad); st["radiance"].append(time.perf_counter() - t)
        undo()
        med = {k: 1e3 * statistics.median(v) for k, v in st.items()}
        now = med["grid nodes"] + med["stiff cells"] + med["radiance"]
        before = med["grid nodes (previous)"] + med["stiff cells"] + med["radiance"]
        print(f"curved receivers (demo scene: {len(scene.lights)} lights, {len(scene.receivers)} vertices, "
              f"{sum(scene.sphere_counts)} on spheres), N = {order}, {grid.node_blocks.shape[0]} nodes, "
              f"{len(plan.stiff_pairs)} stiff pairs, bake {build_s:.1f} s; median of {edits} edits")
        print("| stage | previous ms | now ms | previous / now |")
        print("|---|---|---|---|")
        print(f"| grid nodes (SHGrid.update) | {med['grid nodes (previous)']:.2f} | {med['grid nodes']:.2f} | "
              f"{med['grid nodes (previous)'] / max(med['grid nodes'], 1e-6):.1f}x |")
        print(f"| stiff cells (rest of PreviewBake.update) | {med['stiff cells']:.2f} | {med['stiff cells']:.2f} | (same code) |")
        print(f"| radiance (persistent buffer) | {med['radiance']:.2f} | {med['radiance']:.2f} | (same code) |")
        print(f"| whole edit (update + radiance) | {before:.2f} | {now:.2f} | {before / now:.1f}x |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--floor-cuts", type=int, default=1139, help="grid subdivisions: (cuts+1)^2 vertices")
    ap.add_argument("--areas", type=int, default=700)
    ap.add_argument("--triangles", type=int, default=13)
    ap.add_argument("--edits", type=int, default=9)
    ap.add_argument("--smoke", action="store_true", help="tiny scene, 3 edits (CI)")
    ap.add_argument("--curved-only", action="store_true", help="only the core's curved-receiver edit (no bpy)")
    ap.add_argument("--curved-receivers", type=int, default=1_300_000, help="demo scene vertices")
    args = ap.parse_args(argv)
    if args.smoke:
        args.floor_cuts, args.areas, args.triangles, args.edits = 30, 12, 3, 3
        args.curved_receivers = 20_000
    curved = (args.curved_receivers, 60 if args.smoke else args.areas + args.triangles, args.edits)
    if args.curved_only:
        curved_edits(*curved)
        return 0

    import bpy
    from shgrad_addon.blender import handlers, overlay, state
    from shgrad_addon.blender.collect import collect_lights

    t0 = time.perf_counter()
    scene = build(args.floor_cuts, args.areas, args.triangles)
    t1 = time.perf_counter()
    assert bpy.ops.shgrad.bake() == {'FINISHED'}, "bake failed"
    p = state.get(scene.name)
    t2 = time.perf_counter()
    M = len(p.bake.receivers)
    print(f"{args.areas} area lights + {args.triangles} emissive triangles ({len(p.bake.lights)} polygons), "
          f"{M} receiver vertices, order {p.plan.order}, {p.plan.nodes} nodes; "
          f"scene {t2 - t1 + t1 - t0:.1f} s (build {t1 - t0:.1f} s, bake + resync {t2 - t1:.1f} s)")

    stages = {k: [] for k in ("collect", "update", "radiance", "upload", "handler", "view_layer.update")}
    before = {k: [] for k in ("full collect_lights", "radiance (fresh array)", "radiance (persistent buffer, same spot)",
                              "upload (fresh float32)")}
    caches = []
    staging = None
    names = [f"Area{i}" for i in range(0, args.areas, max(1, args.areas // args.edits))][:args.edits]
    rng = np.random.default_rng(1)
    for i, name in enumerate(names):
        ob = bpy.data.objects[name]
        ob.location.x += float(rng.uniform(-0.3, 0.3))
        ta = time.perf_counter()
        bpy.context.view_layer.update()          # runs the handler, as a drag in the UI does
        tb = time.perf_counter()
        assert p.updates == i + 1 and not p.stale, (p.updates, p.stale)
        lt = dict(handlers.last_timing)
        caches.append(lt.get("cache"))
        for k in ("collect", "update", "radiance"):
            stages[k].append(lt[k])
        stages["handler"].append(p.last_update_seconds)
        stages["view_layer.update"].append(tb - ta)
        tc = time.perf_counter()
        staging = overlay.radiance_for_upload(p.radiance, staging)
        stages["upload"].append(time.perf_counter() - tc)
        # the previous way of doing each stage, on the same scene state
        dg = bpy.context.evaluated_depsgraph_get()
        tc = time.perf_counter()
        collect_lights(dg)
        before["full collect_lights"].append(time.perf_counter() - tc)
        # fresh vs persistent buffer at the same point (after the edit, caches alike), alternating
        tc = time.perf_counter()
        p.bake.radiance()
        before["radiance (fresh array)"].append(time.perf_counter() - tc)
        tc = time.perf_counter()
        p.bake.radiance(out=p.radiance)
        before["radiance (persistent buffer, same spot)"].append(time.perf_counter() - tc)
        tc = time.perf_counter()
        np.ascontiguousarray(p.radiance, dtype=np.float32)
        before["upload (fresh float32)"].append(time.perf_counter() - tc)

    med = {k: statistics.median(v) for k, v in stages.items()}
    old = {k: statistics.median(v) for k, v in before.items()}
    print(f"one moved light, median of {len(names)} edits (cache: {', '.join(sorted(set(map(str, caches))))})")
    print("| stage | ms |")
    print("|---|---|")
    for k, v in med.items():
        print(f"| {k} | {1e3 * v:.2f} |")
    print(f"| handler + upload | {1e3 * (med['handler'] + med['upload']):.2f} |")
    print("same run, the previous way (and the persistent radiance buffer timed at the same spot):")
    print("| stage | ms |")
    print("|---|---|")
    for k, v in old.items():
        print(f"| {k} | {1e3 * v:.2f} |")
    print(f"incremental collect / full collect_lights: {med['collect'] / old['full collect_lights']:.4f} "
          f"({old['full collect_lights'] / med['collect']:.0f}x faster)")
    if "patch" not in caches:
        print("error: no edit took the incremental path", file=sys.stderr)
        return 1
    curved_edits(*curved)
    return 0


if __name__ == "__main__":
    sys.exit(main())
