"""A light edit's glossy work, both ways, on the headless renderer's GPU (whatever OpenGL
device moderngl's EGL context gets: Mesa's llvmpipe, the CPU, on a machine without a GPU).

Scene: the demo (core/demo_scene.stained_glass) with its spheres glossy metal (Principled,
metallic 0.9, roughness 0.4), unshadowed. Per edit (a jump of one light, the worst case for
the texture: it reaches nearly every glossy row), after PreviewBake.update and radiance:
  - baseline, the CPU's texture: glossy.draw_inputs(previous=...) (the incremental native
    write) then PreviewRenderer.set_glossy, which uploads the whole texture;
  - the GPU's interpolation: glossy_nodes.draw_nodes(previous=...) (the nodes, cells and stiff
    corrections) then set_glossy, which uploads those and runs the compute pass.
Each stage is timed (the GL ones with a glFinish), medians over the edits, with the ratio
of the two ways and the bytes each uploads per edit. On llvmpipe the pass runs on the CPU's
two cores, which is why the overlay keeps the CPU's texture on software renderers.

usage: python bench/bench_glossy_gpu.py [--receivers N] [--lights L] [--edits E] [--smoke]
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shgrad_addon.core import glossy, plan_scene  # noqa: E402
from shgrad_addon.core import glossy_nodes  # noqa: E402
from shgrad_addon.core.bake import PreviewBake  # noqa: E402
from shgrad_addon.core.demo_scene import receiver_triangles, stained_glass  # noqa: E402
from shgrad_addon.core.receivers import Receivers  # noqa: E402
from shgrad_addon.render import headless  # noqa: E402


def jumps(lights, rng, edits):
    """Each edit: one random light moved across the room."""
    from shgrad_addon.core import LightSet

    starts = np.concatenate([[0], np.cumsum(lights.counts)])
    for _ in range(edits):
        i = int(rng.integers(len(lights)))
        v = lights.vertices.copy()
        v[starts[i]:starts[i + 1]] += rng.normal(0, 0.8, 3)
        lights = LightSet.from_polygons(v, lights.counts, lights.radiance, lights.two_sided)
        yield lights


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--receivers", type=int, default=1_300_000)
    ap.add_argument("--lights", type=int, default=713)
    ap.add_argument("--edits", type=int, default=5)
    ap.add_argument("--smoke", action="store_true", help="tiny sizes (CI)")
    a = ap.parse_args()
    if a.smoke:
        a.receivers, a.lights, a.edits = 3000, 40, 2
    sc = stained_glass(lights=a.lights, receivers=a.receivers)
    rec, tris = sc.receivers, receiver_triangles(sc)
    on = rec.positions[:, 2] > 1e-6            # every vertex off the floor (the spheres) glossy
    rec = Receivers.from_arrays(rec.positions, rec.normals, rec.albedo, bsdf=np.where(on, 1, 0),
                                roughness=0.4, metallic=np.where(on, 0.9, 0.0))
    plan = plan_scene(sc.lights, rec, 0.01, verify_samples=0)
    bake = PreviewBake.build(plan, sc.lights, rec)
    rad = np.empty((len(rec), 3))
    bake.radiance(rad)
    cpu, gpu_in = glossy.draw_inputs(bake), glossy_nodes.draw_nodes(bake)
    print(f"{len(rec)} receivers, {len(bake.glossy.index)} glossy at {cpu.order} bands, "
          f"{bake.grid.channel_blocks(1).shape[0]} grid nodes, {len(sc.lights)} lights", flush=True)
    times = {k: [] for k in ("texture", "texture upload", "nodes", "nodes upload + pass")}
    sent = []
    with headless.PreviewRenderer(rec.positions, tris, rad) as r:
        ctx = r.ctx
        with headless.gl():
            print(f"GL device: {ctx.info['GL_RENDERER']} (OpenGL {ctx.version_code})", flush=True)
        r.set_glossy(cpu)                      # first uploads (per bake) out of the timing
        r.set_glossy(gpu_in)
        for lights in jumps(sc.lights, np.random.default_rng(5), a.edits):
            bake.update(lights)
            bake.radiance(rad, incremental=True)
            r.set_radiance(rad)
            t0 = time.perf_counter()
            cpu = glossy.draw_inputs(bake, previous=cpu)
            t1 = time.perf_counter()
            r.set_glossy(cpu)
            with headless.gl():
                ctx.finish()
            t2 = time.perf_counter()
            new_in = glossy_nodes.draw_nodes(bake, previous=gpu_in)
            t3 = time.perf_counter()
            sent.append(new_in.edit_nbytes(gpu_in))
            gpu_in = new_in
            r.set_glossy(gpu_in)
            with headless.gl():
                ctx.finish()
            t4 = time.perf_counter()
            for k, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                times[k].append(1e3 * dt)
        # the check that the GPU's pass wrote the coefficients (the last edit's): to float32
        tex = r.glossy_texture()
    N = gpu_in.order
    G, per, q = len(bake.glossy.index), glossy.texels_per_vertex(N), (N * N + 3) // 4
    got = tex.reshape(-1, 4)[:G * per].reshape(G, per, 4)[:, glossy.HEADER_TEXELS:glossy.HEADER_TEXELS + 3 * q]
    want = bake.glossy_coefficients()[:, :N * N]
    got = got.reshape(G, 3, 4 * q)[:, :, :N * N].transpose(0, 2, 1)
    rel = float(np.abs(got - want).max() / max(np.abs(want).max(), 1e-300))
    med = {k: float(np.median(v)) for k, v in times.items()}
    base, new = med["texture"] + med["texture upload"], med["nodes"] + med["nodes upload + pass"]
    print(f"per edit, medians over {a.edits} jumps: CPU texture {med['texture']:.1f} ms + upload "
          f"{med['texture upload']:.1f} ms ({cpu.texture.nbytes / 2**20:.1f} MiB) = {base:.1f} ms; GPU interpolation: "
          f"inputs {med['nodes']:.1f} ms + upload and pass {med['nodes upload + pass']:.1f} ms "
          f"({np.median(sent) / 2**20:.1f} MiB) = {new:.1f} ms", flush=True)
    print(f"ratios (GPU interpolation / CPU texture): CPU work {med['nodes'] / med['texture']:.2f}x, "
          f"uploaded bytes {np.median(sent) / cpu.texture.nbytes:.3f}x, on this GL device in all "
          f"{new / base:.2f}x; the GPU's coefficients are within {rel:.1e} of the largest float64 one", flush=True)
    assert rel < 1e-5, "the GPU's pass did not write the coefficients"


if __name__ == "__main__":
    main()
