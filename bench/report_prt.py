"""Shadowed and glossy previews against Cycles by SH order, and the transfer precompute
(issue: "The error-against-run-time report gains the transfer precompute (rays/s, vertices/s,
time to first preview) and the error of shadowed and glossy previews against Cycles by SH order").

Every scene is a real bpy scene, rendered by real Cycles (blender/cycles_reference.render_reference:
direct light only, *with shadows*, BOX filter, fixed seeds) and previewed by the add-on's own path
(collect_scene on the depsgraph -> plan_scene -> PreviewBake -> render_preview), in one process:

  shadowed   the scenes of tests/blender/test_shadows_vs_cycles.py (tests/blender/_cycles_scenes.py,
             SHADOW_SCENES: a soft shadow, a contact shadow, a partly blocked light, an emitter between
             a light and the floor). At each SH order: plan_scene(shadows=True, order=N) -> PreviewBake
             (shadows = the receivers' own triangles, ShadowInputs.from_receiver_mesh) -> radiance ->
             render_preview, against the mean of two Cycles seeds; also the unshadowed preview at the
             same order (the shadow must be there) and the shadowed preview traced with a second ray
             seed (the preview's own ray noise: rel.RMSE(P0, P1) / sqrt 2).
  glossy     the scenes of tests/blender/test_glossy_vs_cycles.py (GLOSSY_SCENES: Glossy BSDF floors
             at roughness 0.2 / 0.4 / 0.7, a metallic Principled sphere at 0.4): plan_scene(order=N)
             at every order the glossy shader supports (core.glossy.MAX_GLOSSY_ORDER = 8), drawn with
             each coefficient window core.glossy.draw_inputs offers (none, the default; hanning;
             lanczos). Glossy lobes are unshadowed in the preview; these scenes have no occluder.
  noise      every Cycles reference is the mean of two renders (seeds 1 and 2); its residual noise
             is rel.RMSE(A, B) / 2 on the compared pixels (render/compare.comparison_mask), stated
             beside every error, and each error is also given with it taken off in quadrature.
  precompute the demo scene (core/demo_scene.stained_glass, 713 lights, ~200 k receiver vertices: a
             floor grid and three spheres whose hulls shadow it) as Blender objects
             (bench/_bpy_demo_scene.py). Time to first preview, shadows on and off side by side
             (alternating, medians): collect -> plan -> [occluders -> trace (BVH + occlusion rays,
             through a fresh ShadowedTransferCache, what PreviewBake.build does)] -> grid (the rest
             of PreviewBake.build: grid nodes, stiff cells) -> shade (radiance of every vertex):
             the first radiance ready to draw. The BVH build is timed apart (OcclusionScene
             .from_triangles); rays/s and receiver vertices/s come from the trace stage (with and
             without the BVH); the trace rate at each SH order on a subset of the receivers.

    .venv/bin/python bench/report_prt.py --out out/report_prt          # ~10-15 min on 2 shared cores
    .venv/bin/python bench/report_prt.py --smoke --out /tmp/x          # < 1 min (CI)
    .venv/bin/python bench/report_prt.py --out out/report_prt --figure docs/figures/prt_error_by_order.png
    .venv/bin/python bench/report_prt.py --replot out/report_prt/report.json --out out/report_prt
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for _p in (ROOT, ROOT / "bench", ROOT / "tests", ROOT / "tests" / "blender"):
    sys.path.insert(0, str(_p))
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="shgrad-blender-user-"))

from report_cycles import _Quiet, _json_default, _write, log, save_figure, timed  # noqa: E402

from shgrad_addon.core import native_version, plan_scene  # noqa: E402
from shgrad_addon.core.bake import PreviewBake, ShadowInputs, shadowed_transfer  # noqa: E402
from shgrad_addon.core import shadow as shadow_mod  # noqa: E402
from shgrad_addon.core.shadow import OcclusionScene, ShadowedTransferCache, shadowed_transfer_vectors  # noqa: E402
from shgrad_addon.render.compare import compare_images, comparison_mask  # noqa: E402

SIZES = {
    "full": dict(shadow_res=96, shadow_spp=512, shadow_orders=(3, 5, 7, 9, 13),
                 glossy_res=96, glossy_spp=512, glossy_orders=(1, 2, 3, 4, 5, 6, 7, 8),
                 windows=("none", "hanning", "lanczos"), preview_samples=4,
                 lights=713, receivers=200_000, repeats=5, rate_subset=20_000, rate_orders=(3, 5, 7, 9, 13)),
    "smoke": dict(shadow_res=24, shadow_spp=16, shadow_orders=(5,),
                  glossy_res=24, glossy_spp=16, glossy_orders=(4,),
                  windows=("none", "hanning", "lanczos"), preview_samples=2,
                  lights=40, receivers=3_000, repeats=1, rate_subset=500, rate_orders=(5,)),
}
SEEDS = (1, 2)          # the two Cycles renders of every reference (spp each)
TOL = 0.01              # the plan's tolerance (the add-on's default): 256 rays per receiver


def _noise_free(err, noise):
    return math.sqrt(max(err * err - noise * noise, 0.0))


def _reference(scene, spp, render_reference):
    """Mean of two Cycles seeds, with shadows; (mean, A, B, seconds per render)."""
    imgs, secs = [], []
    for s in SEEDS:
        with _Quiet():
            img, t = timed(lambda: render_reference(scene, spp, unshadowed=False, seed=s))
        imgs.append(img.astype(np.float64))
        secs.append(t)
    return 0.5 * (imgs[0] + imgs[1]), imgs[0], imgs[1], secs


# --------------------------------------------------------------------------- shadowed diffuse

def shadow_study(cfg):
    import bpy

    import _cycles_scenes as S
    from shgrad_addon.blender.camera import camera_from_scene
    from shgrad_addon.blender.collect import collect_scene
    from shgrad_addon.blender.cycles_reference import render_reference
    from shgrad_addon.render.headless import render_preview

    out = {}
    for name, build in S.SHADOW_SCENES.items():
        S.reset()
        build()
        S.shadow_camera(cfg["shadow_res"])
        scene = bpy.context.scene
        dg = bpy.context.evaluated_depsgraph_get()
        col = collect_scene(dg)
        cam = camera_from_scene(scene, dg)
        C, A, B, secs = _reference(scene, cfg["shadow_spp"], render_reference)
        occ = ShadowInputs.from_receiver_mesh(col.receivers, col.receiver_triangles, col.receiver_objects)

        def draw(radiance):
            return np.asarray(render_preview(cam, col.receivers.positions, col.receiver_triangles, radiance,
                                             samples=cfg["preview_samples"]), np.float64)

        auto = plan_scene(col.lights, col.receivers, TOL, shadows=True,
                          occluder_triangles=len(col.receiver_triangles))
        rows, mask, noise = [], None, None
        for N in cfg["shadow_orders"]:
            plan, t_plan = timed(lambda: plan_scene(col.lights, col.receivers, TOL, order=N, shadows=True,
                                                    occluder_triangles=len(col.receiver_triangles)))
            bake, t_bake = timed(lambda: PreviewBake.build(plan, col.lights, col.receivers, shadows=occ))
            rad, t_shade = timed(bake.radiance)
            P = draw(rad)
            U = draw(PreviewBake.build(plan, col.lights, col.receivers).radiance())
            P1 = draw(PreviewBake.build(plan, col.lights, col.receivers, shadows=occ,
                                        shadow_cache=ShadowedTransferCache(plan.order, plan.shadow_rays,
                                                                           seed=1)).radiance())
            if mask is None:
                mask = comparison_mask(P[..., 3], C[..., 3])
                if not mask.any():
                    raise RuntimeError(f"{name}: no pixel to compare")
                noise = compare_images(A, B, mask)["rel_rmse"] / 2
            cp, cu = compare_images(P, C, mask), compare_images(U, C, mask)
            band = (getattr(bake, "shadow_band_error", None) or {}).get("by_order", {})
            rows.append(dict(order=plan.order, rays=plan.shadow_rays, shadowed=cp["rel_rmse"],
                             shadowed_minus_noise=_noise_free(cp["rel_rmse"], noise), unshadowed=cu["rel_rmse"],
                             mean_ratio=cp["mean_ratio"], mean_ratio_unshadowed=cu["mean_ratio"], flip=cp.get("flip"),
                             ray_noise=compare_images(P, P1, mask)["rel_rmse"] / math.sqrt(2),
                             plan_s=t_plan, bake_s=t_bake, shade_s=t_shade,
                             sh_truncation_estimate=float(plan.truncation_error),
                             band_limit_estimate=band.get(plan.order, band.get(str(plan.order)))))
            r = rows[-1]
            log(f"  shadowed {name:8s} N={N:2d}: rel.RMSE {r['shadowed']:.4f} (unshadowed {r['unshadowed']:.4f}, "
                f"mean ratio {r['mean_ratio']:.3f}, ray noise {r['ray_noise']:.4f}, the bake's band-limit "
                f"estimate {_f(r['band_limit_estimate'], '.4f')}); bake {t_bake:.2f} s")
        out[name] = dict(vertices=len(col.receivers), occluder_triangles=int(len(col.receiver_triangles)),
                         lights=len(col.lights), pixels=int(mask.sum()), cycles_noise=noise, cycles_s=secs,
                         plan_order=int(auto.order), rows=rows)
        log(f"shadowed {name}: Cycles {cfg['shadow_spp']} spp x 2 seeds ({secs[0]:.1f} + {secs[1]:.1f} s), "
            f"noise of their mean {noise:.4f}; plan picks N = {auto.order}")
    return out


# --------------------------------------------------------------------------- glossy

def glossy_study(cfg):
    import bpy

    import _cycles_scenes as S
    from shgrad_addon.blender.camera import camera_from_scene
    from shgrad_addon.blender.collect import collect_scene
    from shgrad_addon.blender.cycles_reference import render_reference
    from shgrad_addon.core import glossy
    from shgrad_addon.render.headless import render_preview

    out = {}
    for name, (build, rough) in S.GLOSSY_SCENES.items():
        build(rough, cfg["glossy_res"])
        scene = bpy.context.scene
        dg = bpy.context.evaluated_depsgraph_get()
        col = collect_scene(dg)
        cam = camera_from_scene(scene, dg)
        C, A, B, secs = _reference(scene, cfg["glossy_spp"], render_reference)
        auto = plan_scene(col.lights, col.receivers, TOL)
        rows, mask, noise = [], None, None
        for N in cfg["glossy_orders"]:
            plan = plan_scene(col.lights, col.receivers, TOL, order=N)
            bake, t_bake = timed(lambda: PreviewBake.build(plan, col.lights, col.receivers))
            rad = bake.radiance()
            row = dict(order=N, glossy_order=int(plan.glossy_order), bake_s=t_bake,
                       energy_beyond=float(glossy.energy_beyond(rough, N)))
            for w in cfg["windows"]:
                gd = glossy.draw_inputs(bake, window_kind=w)
                img = np.asarray(render_preview(cam, col.receivers.positions, col.receiver_triangles, rad,
                                                glossy=gd, samples=cfg["preview_samples"]), np.float64)
                if mask is None:
                    mask = comparison_mask(img[..., 3], C[..., 3])
                    if not mask.any():
                        raise RuntimeError(f"{name}: no pixel to compare")
                    noise = compare_images(A, B, mask)["rel_rmse"] / 2
                c = compare_images(img, C, mask)
                row[w] = dict(rel_rmse=c["rel_rmse"], minus_noise=_noise_free(c["rel_rmse"], noise),
                              mean_ratio=c["mean_ratio"], flip=c.get("flip"))
            rows.append(row)
            log(f"  glossy {name:9s} N={N}: " + ", ".join(f"{w} {row[w]['rel_rmse']:.4f}" for w in cfg["windows"])
                + f" (mean ratio {row['none']['mean_ratio']:.3f})")
        out[name] = dict(roughness=rough, vertices=len(col.receivers), pixels=int(mask.sum()), cycles_noise=noise,
                         cycles_s=secs, plan_order=int(auto.order), plan_glossy_order=int(auto.glossy_order),
                         notes=[n for n in auto.notes if "glossy" in n], rows=rows)
        log(f"glossy {name}: Cycles {cfg['glossy_spp']} spp x 2 seeds ({secs[0]:.1f} + {secs[1]:.1f} s), "
            f"noise of their mean {noise:.4f}; plan picks N = {auto.order} (glossy {auto.glossy_order})")
    return out


# --------------------------------------------------------------------------- transfer precompute

def precompute_study(cfg):
    import bpy

    import _bpy_demo_scene as bds
    from shgrad_addon.blender.collect import collect_scene
    from shgrad_addon.cli import DEMO_CAMERA
    from shgrad_addon.core.demo_scene import stained_glass
    from shgrad_addon.render.camera import Camera

    settings = dict(DEMO_CAMERA)
    camera = Camera.look_at(settings.pop("eye"), settings.pop("target"), **settings)
    demo = stained_glass(lights=cfg["lights"], receivers=cfg["receivers"])
    _, t_build = timed(lambda: bds.build(bpy, demo, camera))

    def first_preview(shadows: bool):
        """One first preview from the depsgraph to the first radiance; {stage: s} and what it made."""
        st = {}
        col, st["collect"] = timed(lambda: collect_scene(bpy.context.evaluated_depsgraph_get()))
        T = len(col.receiver_triangles)
        plan, st["plan"] = timed(lambda: plan_scene(col.lights, col.receivers, TOL, shadows=shadows,
                                                    occluder_triangles=T if shadows else None))
        cache = sh = None
        if shadows:
            sh, st["occluders"] = timed(lambda: ShadowInputs.from_receiver_mesh(
                col.receivers, col.receiver_triangles, col.receiver_objects))
            (_, cache), st["trace"] = timed(lambda: shadowed_transfer(plan, col.receivers, sh, lights=col.lights))
            if cache.retraced != len(col.receivers):
                raise RuntimeError(f"the trace stage did not trace every receiver: {cache.message}")
        bake, st["grid"] = timed(lambda: PreviewBake.build(plan, col.lights, col.receivers, shadows=sh,
                                                           shadow_cache=cache))
        out = np.empty((len(col.receivers), 3))
        _, st["shade"] = timed(lambda: bake.radiance(out))
        st["total"] = sum(st.values())
        if shadows and cache.retraced != 0:
            raise RuntimeError(f"PreviewBake.build re-traced after the trace stage: {cache.message}")
        return st, col, plan, sh, bake, out

    runs = {"shadows": [], "no shadows": []}
    for k in range(cfg["repeats"]):
        for mode in (("shadows", "no shadows") if k % 2 == 0 else ("no shadows", "shadows")):
            st, col, plan, sh, bake, rad = first_preview(mode == "shadows")
            runs[mode].append(st)
            if mode == "shadows":
                plan_s, sh_s, rad_s = plan, sh, rad
            else:
                plan_u, rad_u = plan, rad
            log(f"  first preview, {mode:10s}: " + ", ".join(f"{a} {b:.2f} s" for a, b in st.items()))
            del bake
    med = {m: {k: float(np.median([r[k] for r in rs])) for k in rs[0]} for m, rs in runs.items()}
    # the BVH alone (what the trace stage builds first), median of three
    bvh_times, info = [], None
    for _ in range(3):
        scene, t = timed(lambda: OcclusionScene.from_triangles(sh_s.vertices, sh_s.triangles))
        bvh_times.append(t)
        info = scene.info()
    bvh = float(np.median(bvh_times))
    # the band-limit pilot that a shadowed PreviewBake.build traces besides the transfer (in the grid stage)
    pilot_s = None
    if hasattr(shadow_mod, "band_pilot"):
        _, pilot_s = timed(lambda: shadow_mod.band_pilot(scene, col.receivers.positions, col.receivers.normals,
                                                         plan_s.order))
    M, R = len(col.receivers), plan_s.shadow_rays
    trace = med["shadows"]["trace"]
    rays_only = max(trace - bvh, 1e-9)
    # trace rate by SH order on a random subset of the receivers (rays only: the BVH above is reused)
    rng = np.random.default_rng(0)
    idx = np.sort(rng.choice(M, size=min(cfg["rate_subset"], M), replace=False))
    p, n = col.receivers.positions[idx], col.receivers.normals[idx]
    times = {N: [] for N in cfg["rate_orders"]}
    for _ in range(3):                       # round-robin over the orders, medians: the machine is shared
        for N in cfg["rate_orders"]:
            times[N].append(timed(lambda: shadowed_transfer_vectors(scene, p, n, N, R))[1])
    by_order = []
    for N, ts in times.items():
        t = float(np.median(ts))
        by_order.append(dict(order=N, seconds=t, seconds_all=ts, rays_per_s=len(idx) * R / t,
                             vertices_per_s=len(idx) / t))
        log(f"  trace rate at N = {N:2d}: {len(idx) * R / t / 1e6:.2f} M rays/s, {len(idx) / t:.0f} vertices/s "
            f"({len(idx)} receivers x {R} rays, median {t:.2f} s of {', '.join(f'{x:.2f}' for x in ts)})")
    # how much the shadows change the demo's lighting (a check that they are there)
    shadow_effect = float(np.sqrt(np.mean((rad_s - rad_u) ** 2) / np.mean(rad_u ** 2)))
    res = dict(lights=len(col.lights), lights_kept=int(len(plan_s.kept)), receivers=M,
               occluder_triangles=int(len(sh_s.triangles)), bpy_build_s=t_build, order=int(plan_s.order),
               order_unshadowed=int(plan_u.order), rays_per_receiver=int(R), plan_estimated_trace_s=float(
                   plan_s.shadow_seconds), bvh_s=bvh, bvh_s_all=bvh_times,
               bvh=dict(nodes=int(info.get("nodes", 0)), leaves=int(info.get("leaves", 0)),
                        depth=int(info.get("depth", 0))),
               band_pilot_s=pilot_s, trace_s=trace, rays=M * R, rays_per_s_with_bvh=M * R / trace, rays_per_s=M * R / rays_only,
               vertices_per_s_with_bvh=M / trace, vertices_per_s=M / rays_only,
               median=med, runs=runs, rate_by_order=by_order, rate_subset=int(len(idx)),
               shadowed_vs_unshadowed_radiance_rel_rms=shadow_effect)
    log(f"precompute: {M} receivers x {R} rays at N = {plan_s.order}: BVH {bvh:.2f} s ({len(sh_s.triangles)} "
        f"triangles), trace {trace:.2f} s -> {res['rays_per_s'] / 1e6:.2f} M rays/s, {res['vertices_per_s']:.0f} "
        f"vertices/s (with the BVH {res['rays_per_s_with_bvh'] / 1e6:.2f} M rays/s); first preview "
        f"{med['shadows']['total']:.2f} s with shadows, {med['no shadows']['total']:.2f} s without")
    return res


# --------------------------------------------------------------------------- figure and text

def plot(r, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 6.4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (name, s) in enumerate(r["shadowed"].items()):
        c = colours[k % len(colours)]
        o = [x["order"] for x in s["rows"]]
        a1.semilogy(o, [x["shadowed"] for x in s["rows"]], "o-", color=c,
                    label=f"{name}: shadowed preview (plan picks N = {s['plan_order']})")
        a1.semilogy(o, [x["unshadowed"] for x in s["rows"]], "--", color=c, linewidth=1, alpha=0.8)
        if any(x["ray_noise"] > 0 for x in s["rows"]):   # none where nothing occludes (emitter: the floor only)
            a1.semilogy(o, [x["ray_noise"] for x in s["rows"]], "x-", color=c, linewidth=0.6, markersize=4,
                        alpha=0.7)
        est = [(x["order"], x.get("band_limit_estimate")) for x in s["rows"]]
        est = [(a, b) for a, b in est if b is not None and b > 0]
        if est:
            a1.semilogy(*zip(*est), "v", color=c, markersize=5, mfc="none", alpha=0.8)
        a1.axhline(s["cycles_noise"], color=c, linestyle=":", linewidth=0.9)
    a1.plot([], [], "kv", markersize=5, mfc="none", label="the bake's own band-limit estimate (lower bound)")
    a1.plot([], [], "k--", linewidth=1, label="unshadowed preview (emitter: the same)")
    a1.plot([], [], "kx-", linewidth=0.6, markersize=4, label="the preview's ray noise (2 ray seeds)")
    a1.plot([], [], "k:", linewidth=0.9, label="Cycles noise of the reference (2 seeds)")
    m = r["meta"]["config"]
    a1.set_title(f"shadowed diffuse vs Cycles with shadows ({m['shadow_res']} px, {m['shadow_spp']} spp x 2)",
                 fontsize=10)
    a1.set_xlabel("SH order N (bands)")
    a1.set_ylabel("relative RMSE vs Cycles (compared pixels)")
    a1.set_xticks(list(m["shadow_orders"]))
    a1.grid(True, which="both", alpha=0.3)
    a1.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, frameon=False)
    styles = {"none": "o-", "hanning": "s--", "lanczos": "^:"}
    for k, (name, s) in enumerate(r["glossy"].items()):
        c = colours[k % len(colours)]
        o = [x["order"] for x in s["rows"]]
        for w in m["windows"]:
            a2.semilogy(o, [x[w]["rel_rmse"] for x in s["rows"]], styles.get(w, "o-"), color=c,
                        markersize=4 if w != "none" else 5, linewidth=1.4 if w == "none" else 0.8,
                        alpha=1.0 if w == "none" else 0.7,
                        label=f"{name} (plan: N = {s['plan_glossy_order']})" if w == "none" else None)
        a2.axhline(s["cycles_noise"], color=c, linestyle=":", linewidth=0.9)
    for w in m["windows"]:
        a2.plot([], [], styles.get(w, "o-"), color="k", markersize=4,
                label=f"window: {w}" + (" (default)" if w == "none" else ""))
    a2.plot([], [], "k:", linewidth=0.9, label="Cycles noise of the reference (2 seeds)")
    a2.set_title(f"glossy (GGX) vs Cycles ({m['glossy_res']} px, {m['glossy_spp']} spp x 2)", fontsize=10)
    a2.set_xlabel("SH order N (bands; glossy shading uses min(N, 8))")
    a2.set_xticks(list(m["glossy_orders"]))
    a2.grid(True, which="both", alpha=0.3)
    a2.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=100)


def _f(x, fmt=".3f"):
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def shadow_table(r) -> list:
    orders = r["meta"]["config"]["shadow_orders"]
    out = ["| scene | " + " | ".join(f"N = {n}" for n in orders) + " | unshadowed | Cycles noise | plan's N |",
           "|---|" + "---|" * (len(orders) + 3)]
    for name, s in r["shadowed"].items():
        rows = {x["order"]: x for x in s["rows"]}
        out.append(f"| {name} | " + " | ".join(_f(rows[n]["shadowed"]) for n in orders)
                   + f" | {_f(s['rows'][-1]['unshadowed'])} | {_f(s['cycles_noise'], '.4f')} | {s['plan_order']} |")
    return out


def glossy_table(r, window="none") -> list:
    orders = r["meta"]["config"]["glossy_orders"]
    out = ["| scene | " + " | ".join(f"N = {n}" for n in orders) + " | Cycles noise | plan's N |",
           "|---|" + "---|" * (len(orders) + 2)]
    for name, s in r["glossy"].items():
        out.append(f"| {name} | " + " | ".join(_f(x[window]["rel_rmse"]) for x in s["rows"])
                   + f" | {_f(s['cycles_noise'], '.4f')} | {s['plan_glossy_order']} |")
    return out


def precompute_table(p) -> list:
    sh, un = p["median"]["shadows"], p["median"]["no shadows"]
    out = ["| stage (median s) | shadows on | shadows off |", "|---|---|---|"]
    for k, label in (("collect", "collect (depsgraph)"), ("plan", "plan"),
                     ("occluders", "occluders (ShadowInputs)"),
                     ("trace", f"trace: BVH ({p['bvh_s']:.2f} s apart) + {p['rays_per_receiver']} rays x "
                               f"{p['receivers']} vertices"),
                     ("grid", "grid + stiff cells (rest of PreviewBake.build" + (
                         f"; with shadows also the band-limit pilot, {p['band_pilot_s']:.2f} s apart, and the "
                         "occluders-behind-lights check)" if p.get("band_pilot_s") is not None else ")")),
                     ("shade", "shade every vertex"),
                     ("total", "**time to first preview (first radiance)**")):
        out.append(f"| {label} | {_f(sh.get(k), '.2f')} | {_f(un.get(k), '.2f')} |")
    return out


def markdown(r) -> str:
    m, p = r["meta"], r["precompute"]
    cfg = m["config"]
    out = [
        "# shgrad: shadowed and glossy previews against Cycles by SH order; the transfer precompute", "",
        f"Blender {m['blender']}, native {m['native']}, {m['cpu_count']} CPU cores **shared with other work** "
        f"(load average {m['load_average_start'][0]:.1f} at the start, {m['load_average_end'][0]:.1f} at the end); "
        f"times vary ±40 % run to run. Run time {m['seconds']:.0f} s.", "",
        "Errors are relative RMSE of the preview against Cycles **with shadows** (direct light only, "
        "`render_reference(..., unshadowed=False)`) over the compared pixels (`comparison_mask`: receiver in the "
        "preview, fully covered in Cycles). Each Cycles reference is the mean of two seeds "
        f"({SEEDS[0]}, {SEEDS[1]}); its noise, rel.RMSE(A, B) / 2, is stated per scene.", "",
        f"## Shadowed diffuse by SH order ({cfg['shadow_res']} x {cfg['shadow_res']} px, Cycles "
        f"{cfg['shadow_spp']} spp x 2 seeds, preview {cfg['preview_samples']}x{cfg['preview_samples']} "
        f"samples/px, {r['shadowed'][next(iter(r['shadowed']))]['rows'][0]['rays']} rays per receiver)", "",
        *shadow_table(r), "",
        "Unshadowed: the unshadowed preview at the highest order, against the same shadowed Cycles image. "
        "Per order, the mean brightness ratio (preview / Cycles), the preview's own ray noise (a second ray seed: "
        "rel.RMSE(P0, P1) / sqrt 2), the bake's own estimate of its shadows' band-limit error "
        "(PreviewBake.shadow_band_error: pilot receivers traced at N + 4, a lower estimate) and the bake time "
        "(plan excluded: trace + grid + stiff cells + the pilot):", "",
        "| scene | N | rel. RMSE | minus Cycles noise | the bake's band-limit estimate | mean ratio | ray noise | "
        "HDR-FLIP | bake s |",
        "|---|---|---|---|---|---|---|---|---|"]
    for name, s in r["shadowed"].items():
        for x in s["rows"]:
            out.append(f"| {name} | {x['order']} | {_f(x['shadowed'], '.4f')} | {_f(x['shadowed_minus_noise'], '.4f')} "
                       f"| {_f(x.get('band_limit_estimate'), '.4f')} | {_f(x['mean_ratio'])} | "
                       f"{_f(x['ray_noise'], '.4f')} | {_f(x['flip'])} | {_f(x['bake_s'], '.2f')} |")
    out += ["", "- `emitter`: an emissive panel between a 100 W light and the floor. Emitters never occlude in the "
            "preview (core/bake.ShadowInputs), so its shadow of the light is missing at every order (mean ratio "
            "> 1): the error there is that rule, not the SH order.", "",
            f"## Glossy by SH order ({cfg['glossy_res']} x {cfg['glossy_res']} px, Cycles {cfg['glossy_spp']} spp "
            "x 2 seeds)", "",
            "Coefficient window `none` (the default, `core.glossy.DEFAULT_WINDOW`); \"plan's N\" is the glossy "
            "order the plan picks on its own (capped at the shader's 8 bands):", "", *glossy_table(r, "none"), ""]
    for w in cfg["windows"]:
        if w != "none":
            out += [f"Window `{w}`:", "", *glossy_table(r, w), ""]
    out += ["Energy of the GGX lobe beyond N bands (core.glossy.energy_beyond), mean brightness ratio at N = "
            f"{cfg['glossy_orders'][-1]} (window none), and the plan's notes:", ""]
    for name, s in r["glossy"].items():
        last = s["rows"][-1]
        out.append(f"- {name}: lobe energy beyond N = {last['order']}: {100 * last['energy_beyond']:.1f} %; mean "
                   f"ratio {_f(last['none']['mean_ratio'])}; " + "; ".join(s["notes"]))
    sh, un = p["median"]["shadows"], p["median"]["no shadows"]
    out += ["", f"## Transfer precompute (demo scene: {p['lights']} lights, {p['receivers']} receiver vertices, "
            f"{p['occluder_triangles']} occluder triangles)", "",
            f"Shadows on and off measured side by side ({cfg['repeats']} runs each, alternating, medians); the plan "
            f"picks N = {p['order']} (shadows off: {p['order_unshadowed']}) and {p['rays_per_receiver']} rays per "
            f"receiver (tolerance {TOL:g}). From the depsgraph to the first radiance of every vertex:", "",
            *precompute_table(p), "",
            f"- **Time to first preview: {sh['total']:.2f} s with shadows, {un['total']:.2f} s without** "
            f"({sh['total'] / un['total']:.1f}x).",
            f"- BVH build: {p['bvh_s']:.2f} s for {p['occluder_triangles']} triangles "
            f"({p['bvh']['nodes']} nodes, depth {p['bvh']['depth']}; median of 3, measured apart).",
            f"- Occlusion rays: **{p['rays_per_s'] / 1e6:.2f} M rays/s**, **{p['vertices_per_s']:.0f} receiver "
            f"vertices/s** (trace stage minus the BVH); with the BVH {p['rays_per_s_with_bvh'] / 1e6:.2f} M rays/s, "
            f"{p['vertices_per_s_with_bvh']:.0f} vertices/s. The plan estimated {p['plan_estimated_trace_s']:.1f} s "
            f"for the trace (plan.SHADOW_RAYS_PER_SECOND); measured {p['trace_s']:.1f} s.",
            f"- The shadows change the demo's per-vertex radiance by {100 * p['shadowed_vs_unshadowed_radiance_rel_rms']:.1f} % "
            "(relative RMS, shadowed vs unshadowed).", "",
            f"Trace rate by SH order ({p['rate_subset']} random receivers x {p['rays_per_receiver']} rays, the BVH "
            "reused; 3 runs per order, round-robin, median):", "", "| N | M rays/s | vertices/s | s |", "|---|---|---|---|"]
    for x in p["rate_by_order"]:
        out.append(f"| {x['order']} | {x['rays_per_s'] / 1e6:.2f} | {x['vertices_per_s']:.0f} | {x['seconds']:.2f} |")
    out += ["", "## How it was measured", "",
            "- Scenes: tests/blender/_cycles_scenes.py (SHADOW_SCENES, GLOSSY_SCENES), the same builders the tests "
            "use, at this report's resolution; the demo through bench/_bpy_demo_scene.py.",
            "- Cycles: " + "; ".join(m["notes"]) + "; with shadows (visible_shadow left on), CPU.",
            "- Preview: collect_scene -> plan_scene(tolerance 0.01, order forced to N; shadows=True for the "
            "shadowed scenes, occluders = the receivers' own triangles) -> PreviewBake.build -> radiance -> "
            "render_preview (glossy: core.glossy.draw_inputs with the window named) on Mesa llvmpipe through EGL.",
            "", "![error by SH order](prt_error_by_order.png)", ""]
    return "\n".join(out)


# --------------------------------------------------------------------------- main

def run(cfg, out: Path, figure: Path | None):
    import bpy

    from shgrad_addon.blender.cycles_reference import REFERENCE_NOTES
    from shgrad_addon.render import headless

    t0 = time.perf_counter()
    meta = dict(native=native_version(), blender=bpy.app.version_string, cpu_count=os.cpu_count(),
                machine=platform.machine(), load_average_start=list(os.getloadavg()), config=cfg,
                seeds=list(SEEDS), tolerance=TOL, notes=list(REFERENCE_NOTES))
    headless.context()   # the GL context once, before anything is timed
    log("--- shadowed diffuse by SH order")
    shadowed, t_sh = timed(lambda: shadow_study(cfg))
    log(f"({t_sh:.0f} s)\n--- glossy by SH order")
    gl, t_gl = timed(lambda: glossy_study(cfg))
    log(f"({t_gl:.0f} s)\n--- transfer precompute")
    pre, t_pre = timed(lambda: precompute_study(cfg))
    log(f"({t_pre:.0f} s)")
    meta.update(load_average_end=list(os.getloadavg()), seconds=time.perf_counter() - t0,
                section_seconds=dict(shadowed=t_sh, glossy=t_gl, precompute=t_pre))
    result = dict(meta=meta, shadowed=shadowed, glossy=gl, precompute=pre)
    out.mkdir(parents=True, exist_ok=True)
    plot(result, out / "prt_error_by_order.png")
    if figure is not None:
        plot(result, figure)
    _write(out / "report.json", json.dumps(result, indent=1, default=_json_default) + "\n")
    _write(out / "report.md", markdown(result))
    log(f"wrote {out / 'report.md'}, report.json, prt_error_by_order.png" + (f", {figure}" if figure else ""))
    return result


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out/report_prt"))
    ap.add_argument("--smoke", action="store_true", help="tiny sizes, one order (CI, < 1 min)")
    ap.add_argument("--figure", type=Path, help="also write the figure here (docs/figures/prt_error_by_order.png)")
    ap.add_argument("--receivers", type=int, help="receiver vertices of the precompute scene (default 200000)")
    ap.add_argument("--spp", type=int, help="Cycles samples per seed (two seeds per reference)")
    ap.add_argument("--res", type=int, help="image size (square) of the Cycles comparisons")
    ap.add_argument("--replot", type=Path, metavar="REPORT_JSON",
                    help="measure nothing: rewrite the figure and report.md from a report.json")
    args = ap.parse_args(argv)
    if args.replot is not None:
        r = json.loads(args.replot.read_text(encoding="utf-8"))
        args.out.mkdir(parents=True, exist_ok=True)
        for path in [args.out / "prt_error_by_order.png"] + ([args.figure] if args.figure else []):
            plot(r, path)
        _write(args.out / "report.md", markdown(r))
        return 0
    cfg = dict(SIZES["smoke" if args.smoke else "full"])
    if args.receivers is not None:
        cfg["receivers"] = args.receivers
    for k in ("spp", "res"):
        if getattr(args, k) is not None:
            cfg[f"shadow_{k}"] = cfg[f"glossy_{k}"] = getattr(args, k)
    t0 = time.perf_counter()
    r = run(cfg, args.out, args.figure)
    log(f"done in {time.perf_counter() - t0:.0f} s")
    if args.smoke:
        for s in r["shadowed"].values():
            for x in s["rows"]:
                assert all(math.isfinite(x[k]) for k in ("shadowed", "unshadowed", "ray_noise")), x
        for name in ("soft", "contact", "partial"):   # the shadow is there even at the smoke size
            x = r["shadowed"][name]["rows"][0]
            assert x["shadowed"] < x["unshadowed"], (name, x)
        for s in r["glossy"].values():
            for x in s["rows"]:
                assert all(math.isfinite(x[w]["rel_rmse"]) for w in cfg["windows"]), x
        p = r["precompute"]
        assert p["rays_per_s"] > 0 and p["median"]["shadows"]["trace"] > 0, p
        assert p["shadowed_vs_unshadowed_radiance_rel_rms"] > 0, p
    return 0


if __name__ == "__main__":
    sys.exit(main())
