"""``bake --cycles``: each frame's preview against a Cycles render set up to match it
(blender/cycles_reference.py), over the pixels both see; with the error broken down by material
kind, and (--by-light-kind) by light kind, each kind's lights baked and rendered alone.
"""
from __future__ import annotations

import dataclasses
import re
import time

import numpy as np

from .batch_outputs import EXIT_FAILED, BatchError, Silenced, write_image

DIFF_SCALE = 0.1   # the false-colour diff saturates at this fraction of the reference's mean luminance

def compare_with_cycles(args, settings, scene, col, bake, camera, render_preview, preview, out, f, both) -> dict:
    from .blender.cycles_reference import render_reference
    from .core.errors import ShgradError
    from .core.lights import fan_triangles
    from .render.compare import LUMA, comparison_mask, compare_images, diff_image, false_colour, srgb_to_linear

    try:
        with Silenced(args.quiet):
            ref = both("cycles render", lambda: render_reference(scene, args.cycles,
                                                                 unshadowed=not settings.shadows),
                       lambda im: f"{im.shape[1]} x {im.shape[0]}, {args.cycles} spp")
    except (RuntimeError, ShgradError) as exc:
        raise BatchError(EXIT_FAILED, f"the Cycles reference render failed at frame {f}: {exc}") from exc
    if ref.shape != preview.shape:
        raise BatchError(EXIT_FAILED, f"Cycles rendered {ref.shape[1]} x {ref.shape[0]} but the preview is "
                                      f"{preview.shape[1]} x {preview.shape[0]}: the cameras disagree")
    # pixels that see an emitter: draw every light polygon (depth ignored: a light
    # hidden behind a receiver drops a few pixels more than needed, never fewer)
    lights = col.lights
    light_cov = np.asarray(render_preview(camera, lights.vertices, fan_triangles(lights.counts),
                                          np.ones((len(lights.vertices), 3)), exposure=0.0))[..., 3]
    mask = comparison_mask(preview[..., 3], ref[..., 3], light_cov)
    stats = both("compare", lambda: compare_images(preview, ref, mask),
                 lambda s: f"rel. RMSE {s['rel_rmse']:.3g}, PSNR {s['psnr']:.1f} dB, mean ratio "
                           f"{s['mean_ratio']:.4f} over {s['pixels']} px")
    d = diff_image(preview, ref, mask)
    vmax = DIFF_SCALE * stats["mean_reference"] if stats["pixels"] else 1.0
    files = dict(cycles_exr=f"cycles_f{f:04d}.exr", diff_exr=f"diff_f{f:04d}.exr", diff_png=f"diff_f{f:04d}.png")
    write_image("write_exr", out / files["cycles_exr"], ref)
    write_image("write_exr", out / files["diff_exr"], d)
    write_image("write_png", out / files["diff_png"], srgb_to_linear(false_colour(d @ LUMA, vmax, mask)))
    # and over the whole picture, lights included: the preview draws the emitters the camera sees
    whole = compare_images(preview, ref, comparison_mask(preview[..., 3], ref[..., 3]))
    stats.update(samples=int(args.cycles), light_pixels_excluded=int((light_cov > 0).sum()),
                 diff_png_white_at=float(vmax), files=files,
                 whole_picture=dict(rel_rmse=whole["rel_rmse"], mean_ratio=whole["mean_ratio"],
                                    pixels=whole["pixels"]),
                 by_material=_by_material(col, camera, render_preview, preview, ref, mask))
    if args.by_light_kind:
        stats["by_light_kind"] = _by_light_kind(args, settings, scene, col, bake, camera, render_preview, ref, mask,
                                                both)
    return stats

def _by_material(col, camera, render_preview, preview, ref, mask) -> dict:
    """The comparison over the pixels of each material kind (core.glossy_materials.material_kinds): each
    kind drawn as its own colour channel through the preview's own mesh, a pixel given to the
    kind that covers most of it. The kinds partition the compared pixels; error_share is each
    kind's part of the whole squared error (the shares add up to 1)."""
    from .core.glossy_materials import MATERIAL_KINDS, material_kinds
    from .render.compare import compare_images
    from .render.faces import culled_vertices

    kinds = material_kinds(col.receivers)
    onehot = np.zeros((len(kinds), 3))
    onehot[np.arange(len(kinds)), kinds] = 1.0
    cover = np.asarray(render_preview(camera, col.receivers.positions, col.receiver_triangles, onehot,
                                      exposure=0.0, samples=1, culled=culled_vertices(col.receivers)), np.float64)
    pixel_kind = np.argmax(cover[..., :3], axis=2)
    sq = np.square(np.asarray(preview, np.float64)[..., :3] - np.asarray(ref, np.float64)[..., :3]).sum(axis=2)
    total = float(sq[mask].sum())
    out = {}
    for k, name in enumerate(MATERIAL_KINDS):
        sel = mask & (pixel_kind == k)
        if sel.any():
            s = compare_images(preview, ref, sel)
            out[name] = dict(pixels=s["pixels"], rel_rmse=s["rel_rmse"], mean_ratio=s["mean_ratio"],
                             error_share=float(sq[sel].sum()) / total if total > 0 else 0.0)
    return out

def _light_kinds(col):
    """(kinds, per polygon, per sphere, the world's, the emissive mesh objects' names): the kind
    (core.light_shapes.LIGHT_KINDS) of each light of a collected scene."""
    import bpy

    from .core.light_shapes import LIGHT_KINDS, sphere_kinds

    base = [re.sub(r" \[instance \d+\]$", "", n) for n in col.light_objects]
    lamp = np.array([getattr(bpy.data.objects.get(n), "type", "") == "LIGHT" for n in base], dtype=bool)
    polygons = np.where(lamp[col.light_owner], "area", "mesh") if len(col.light_owner) else np.zeros(0, object)
    spheres = sphere_kinds(col.lights.spheres)
    world = col.lights.environment is not None
    present = set(polygons) | set(spheres) | ({"world"} if world else set())
    emitting = sorted({n for n, is_lamp in zip(base, lamp) if not is_lamp})
    return [k for k in LIGHT_KINDS if k in present], polygons, spheres, world, emitting

def _by_light_kind(args, settings, scene, col, bake, camera, render_preview, ref, mask, both) -> dict:
    """The comparison for each kind of light alone, when the scene has more than one: the preview
    baked with the other kinds' lights black (LightSet.only: their surfaces still end and stop
    shadow rays) at the frame's order, on its preview mesh, against a Cycles render in which
    the other kinds light no surface (render_reference(kinds=)). error_share: each kind's part of
    the kinds' squared errors. Receivers' own emission and the emitters the camera sees are in
    every kind's picture, as in every kind's Cycles render (and the emitters' pixels are not
    compared)."""
    import copy

    from .blender.cycles_reference import render_reference
    from .core import pipeline
    from .core.glossy import draw_inputs as glossy_draw_inputs
    from .render.compare import compare_images
    from .render.faces import culled_vertices, drawn_radiance, emitter_mesh

    kinds, polygons, spheres, world, emitting = _light_kinds(col)
    if len(kinds) < 2:
        return {k: dict(same_as="the whole picture") for k in kinds}
    fixed = dataclasses.replace(settings, order=int(bake.plan.order))
    emitters, culled = emitter_mesh(col.lights, col.light_seen), culled_vertices(col.receivers)
    out, squares = {}, {}
    for k in kinds:
        t0 = time.perf_counter()
        col_k = dataclasses.replace(col, lights=col.lights.only(polygons == k, spheres == k, world and k == "world"))
        # (through a copy of the frame's cache: it stays as it is)
        bake_k = pipeline.bake_scene(col_k, fixed, refine=False, shadow_cache=copy.copy(bake.shadow_cache)).bake
        image = np.asarray(render_preview(camera, col.receivers.positions, col.receiver_triangles,
                                          drawn_radiance(col.receivers, bake_k.radiance()), exposure=0.0,
                                          samples=args.preview_samples, glossy=glossy_draw_inputs(bake_k),
                                          emitters=emitters, culled=culled), np.float32)
        t1 = time.perf_counter()
        with Silenced(args.quiet):
            ref_k = both(f"cycles render ({k})", lambda: render_reference(
                scene, args.cycles, unshadowed=not settings.shadows, kinds={k}, emitting=emitting))
        s = compare_images(image, ref_k, mask)
        squares[k] = float(np.square(image[..., :3].astype(np.float64) - ref_k[..., :3])[mask].sum())
        out[k] = dict(pixels=s["pixels"], rel_rmse=s["rel_rmse"], mean_ratio=s["mean_ratio"],
                      mean_reference=s["mean_reference"],
                      lights=int(np.count_nonzero(polygons == k) + np.count_nonzero(spheres == k)
                                 + (world and k == "world")),
                      preview_seconds=t1 - t0, cycles_seconds=time.perf_counter() - t1)
    total = sum(squares.values())
    for k in kinds:
        out[k]["error_share"] = squares[k] / total if total > 0 else 0.0
    return out
