"""Occlusion rays/s and shadowed-transfer vertices/s of the native tracer.

Scene: a generated ~1 M-triangle mesh (a tessellated floor, UV spheres resting
on it, and a cloud of small random triangles above it); rays start at
receiver vertices (floor and spheres) and go over each vertex's hemisphere,
cosine-weighted, one vertex's rays after another (what the fused transfer
shoots). Reports, in one run so the ratios are fair on a shared machine:

- native occlusion rays/s with 1 and 2 threads for every path: the default
  (AVX2 traversal where the CPU has it) and the baseline (SHGRAD_ISA=scalar),
  timed round-robin (median of --repeats runs), as wall-clock rays/s and as
  rays per CPU-second of the process (the fairer figure when other work
  shares the cores: see the load average printed);
- the same rays from receivers taken in mesh order (neighbouring vertices
  one after another, as the fused transfer shoots them);
- Embree 4 (the copy bpy bundles) on the same triangles and rays, through
  bench/embree_probe when its harness is built (bash bench/embree_probe/build.sh):
  rtcOccluded1/4/8/16, robust scene flag, same thread counts;
- the in-run baseline: brute-force numpy ray-triangle tests (every ray
  against every triangle, float64, vectorised over triangles) on a few rays;
- the shadowed transfer's own rays (traced inside it, SH sums included) at
  the ray count rays_for_tolerance(1e-2), random receivers and a mesh-order
  run of vertices: rays/s and per CPU-second, vertices/s, every thread count.

usage: python bench/bench_occlusion.py [--smoke] [--triangles N] [--threads 1,2] [--no-cloud] [--no-embree]
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shgrad_addon.core import default_isa  # noqa: E402
from shgrad_addon.core.shadow import OcclusionScene, rays_for_tolerance, shadowed_transfer_vectors  # noqa: E402


def grid_floor(n, half):
    """(n+1)^2 vertices on z = 0, 2 n^2 triangles, normals +z."""
    u = np.linspace(-half, half, n + 1)
    x, y = np.meshgrid(u, u, indexing="ij")
    v = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    b, c, d = a + (n + 1), a + (n + 2), a + 1
    tris = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    return v, tris, np.tile([0.0, 0.0, 1.0], (len(v), 1))


def uv_sphere(centre, radius, n_lat, n_lon):
    th = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    nrm = np.c_[(np.sin(t) * np.cos(p)).ravel(), (np.sin(t) * np.sin(p)).ravel(), np.cos(t).ravel()]
    nrm = np.r_[[[0, 0, 1.0]], nrm, [[0, 0, -1.0]]]
    ring = lambda r: 1 + r * n_lon + (np.arange(n_lon)) % n_lon  # noqa: E731
    tris = []
    top, bottom = 0, len(nrm) - 1
    for k in range(n_lon):
        tris.append([top, ring(0)[k], ring(0)[(k + 1) % n_lon]])
        last = n_lat - 2
        tris.append([bottom, ring(last)[(k + 1) % n_lon], ring(last)[k]])
    for r in range(n_lat - 2):
        a, b = ring(r), ring(r + 1)
        for k in range(n_lon):
            k1 = (k + 1) % n_lon
            tris.append([a[k], b[k], b[k1]])
            tris.append([a[k], b[k1], a[k1]])
    return np.asarray(centre) + radius * nrm, np.array(tris), nrm


def bench_scene(n_triangles, seed=1, cloud=True):
    """Floor (~30 %), spheres (~50 %), random small triangles (~20 %): vertices, triangles, receivers.
    cloud=False: floor (~30 %) and spheres (~70 %) only, closed meshes without the foliage-like cloud."""
    rng = np.random.default_rng(seed)
    n_floor = int(np.sqrt(0.3 * n_triangles / 2))
    fv, ft, fn = grid_floor(max(n_floor, 2), 10.0)
    verts, tris, recv_p, recv_n = [fv], [ft], [fv], [fn]
    base = len(fv)
    n_sph = 12
    per = max(int((0.5 if cloud else 0.7) * n_triangles / n_sph), 64)
    lat = max(int(np.sqrt(per / 4)), 4)
    for _ in range(n_sph):
        r = rng.uniform(0.4, 1.5)
        c = np.r_[rng.uniform(-8, 8, 2), r]
        sv, st, sn = uv_sphere(c, r, lat, 2 * lat)
        verts.append(sv)
        tris.append(st + base)
        recv_p.append(sv)
        recv_n.append(sn)
        base += len(sv)
    n_rand = max(n_triangles - sum(len(t) for t in tris), 0) if cloud else 0
    cen = np.c_[rng.uniform(-10, 10, (n_rand, 2)), rng.uniform(1.5, 6, n_rand)]
    rv = (cen[:, None, :] + rng.normal(scale=0.05, size=(n_rand, 3, 3))).reshape(-1, 3)
    verts.append(rv)
    tris.append(np.arange(3 * n_rand).reshape(-1, 3) + base)
    return (np.concatenate(verts), np.concatenate(tris).astype(np.int32), np.concatenate(recv_p),
            np.concatenate(recv_n))


def hemisphere_rays(points, normals, rays, rng):
    """Cosine-weighted directions, `rays` consecutive ones per point."""
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    a = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    u1, u2 = rng.random((len(n), rays)), rng.random((len(n), rays))
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    d = (r * np.cos(phi))[..., None] * t1[:, None] + (r * np.sin(phi))[..., None] * t2[:, None] \
        + np.sqrt(1 - u1)[..., None] * n[:, None]
    o = np.repeat(points + 1e-4 * n, rays, axis=0)
    return o, d.reshape(-1, 3)


def brute_force_occluded(verts, tris, origins, directions):
    """float64 Moller-Trumbore of each ray against every triangle (numpy): the baseline."""
    v0, v1, v2 = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    e1, e2 = v1 - v0, v2 - v0
    out = np.zeros(len(origins), dtype=bool)
    for i, (o, d) in enumerate(zip(origins, directions)):
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = o - v0
            u = np.einsum("ij,ij->i", s, p) * inv
            q = np.cross(s, e1)
            v = (q @ d) * inv
            t = np.einsum("ij,ij->i", e2, q) * inv
        out[i] = bool(np.any((det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)))
    return out


ROOT = Path(__file__).resolve().parents[1]
PROBE = ROOT / "build" / "embree_probe" / "probe"
PROBE_LIB = ROOT / "build" / "embree_probe" / "libpath"


@contextlib.contextmanager
def isa_forced(name):
    """SHGRAD_ISA=name for the calls inside (None: the default path)."""
    old = os.environ.get("SHGRAD_ISA")
    if name is None:
        os.environ.pop("SHGRAD_ISA", None)
    else:
        os.environ["SHGRAD_ISA"] = name
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("SHGRAD_ISA", None)
        else:
            os.environ["SHGRAD_ISA"] = old


def dump_scene(path, verts, tris, origins, directions):
    """The binary input of bench/embree_probe/probe.c (float32 / uint32, little endian)."""
    with open(path, "wb") as f:
        f.write(b"SHGOCC01")
        f.write(np.array([len(verts), len(tris), len(origins)], "<u8").tobytes())
        for a, dt in ((verts, "<f4"), (tris, "<u4"), (origins, "<f4"), (directions, "<f4")):
            f.write(np.ascontiguousarray(a, dtype=dt).tobytes())


def run_embree_probe(verts, tris, o, d, threads, repeats):
    """Embree's rates on the same rays (list of dicts), or None with the reason."""
    if not PROBE.exists() or not PROBE_LIB.exists():
        return None, "not built (bash bench/embree_probe/build.sh)"
    lib = PROBE_LIB.read_text().strip()
    if not Path(lib).exists():
        return None, f"library {lib} is gone"
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "scene.bin")
        dump_scene(path, verts, tris, o, d)
        proc = subprocess.run([str(PROBE), path, lib, ",".join(map(str, threads)), str(repeats), "robust"],
                              capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        return None, f"probe failed: {proc.stderr.strip()[-300:]}"
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("JSON ")]
    if not line:
        return None, "probe printed no JSON"
    return json.loads(line[-1][5:]), proc.stderr.strip()


def timed(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny sizes (CI)")
    ap.add_argument("--triangles", type=int, default=1_000_000)
    ap.add_argument("--receivers", type=int, default=2000, help="receiver vertices whose rays are timed")
    ap.add_argument("--rays", type=int, default=256, help="rays per receiver for the occlusion timing")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline-rays", type=int, default=8)
    ap.add_argument("--no-cloud", action="store_true",
                    help="floor and spheres only (closed meshes), without the cloud of random triangles")
    ap.add_argument("--no-embree", action="store_true", help="skip the Embree probe even when it is built")
    args = ap.parse_args(argv)
    if args.smoke:
        args.triangles, args.receivers, args.rays, args.repeats, args.baseline_rays = 20_000, 200, 32, 1, 4
    threads = [int(t) for t in args.threads.split(",")]
    rng = np.random.default_rng(0)

    t0 = time.perf_counter()
    verts, tris, rp, rn = bench_scene(args.triangles, cloud=not args.no_cloud)
    t1 = time.perf_counter()
    scene = OcclusionScene.from_triangles(verts, tris)
    t_build = time.perf_counter() - t1
    info = scene.info()
    print(f"scene: {len(tris)} triangles, {len(rp)} receiver vertices (generated in {t1 - t0:.1f} s); "
          f"BVH build {t_build:.2f} s ({info['nodes']} nodes, {info['leaves']} leaves, depth {info['depth']})")

    pick = rng.choice(len(rp), size=min(args.receivers, len(rp)), replace=False)
    o, d = hemisphere_rays(rp[pick], rn[pick], args.rays, rng)
    n_rays = len(o)
    # mesh order: a run of consecutive receiver vertices (as the transfer shoots them)
    start = int(rng.integers(0, max(len(rp) - len(pick), 1)))
    run = np.arange(start, start + len(pick)) % len(rp)
    o_mesh, d_mesh = hemisphere_rays(rp[run], rn[run], args.rays, rng)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (others' work lowers wall-clock rates; "
          "rays per CPU-second less so)")

    # every native path and thread count, round-robin, median of the repeats
    paths = [("default", None, o, d), ("baseline", "scalar", o, d), ("default, mesh order", None, o_mesh, d_mesh)]
    isa = default_isa()
    default_kernel = "avx2 traversal" if isa in ("avx2", "avx512") else "baseline traversal"
    wall = {(p[0], th): [] for p in paths for th in threads}
    cpu = {(p[0], th): [] for p in paths for th in threads}
    hits = {}
    for _ in range(args.repeats):
        for name, isa, oo, dd in paths:
            for th in threads:
                with isa_forced(isa):
                    t0, c0 = time.perf_counter(), time.process_time()
                    h = scene.occluded(oo, dd, threads=th)
                    wall[name, th].append(time.perf_counter() - t0)
                    cpu[name, th].append(time.process_time() - c0)
                hits[name, th] = h
    for name, isa, oo, dd in paths:
        agree = all(np.array_equal(hits[name, th], hits[name, threads[0]]) for th in threads)
        kernel = "baseline traversal, SHGRAD_ISA=scalar" if isa else f"{default_kernel}, default_isa {default_isa()}"
        print(f"native {name} ({kernel}): {len(oo)} rays "
              f"({hits[name, threads[0]].mean() * 100:.0f} % occluded, same hits for every thread count: {agree}): " +
              ", ".join(f"{th} thread{'s' if th > 1 else ''} {len(oo) / statistics.median(wall[name, th]) / 1e6:.2f} "
                        f"M rays/s ({len(oo) / statistics.median(cpu[name, th]) / 1e6:.2f} per CPU-s)"
                        for th in threads))
    for name, *_ in paths[1:2]:
        if not np.array_equal(hits[name, threads[0]], hits["default", threads[0]]):
            print(f"  WARNING: the {name} path's hits differ from the default path's")
    rates = {th: n_rays / statistics.median(wall["default", th]) for th in threads}
    hits = hits["default", threads[0]]

    if args.no_embree:
        print("embree: skipped (--no-embree)")
    else:
        res, note = run_embree_probe(verts, tris, o, d, threads, args.repeats)
        if res is None:
            print(f"embree: {note}")
        else:
            print(f"embree {res['version']} (bpy's libembree4, robust flag, high-quality build; {note}), same {res['rays']} "
                  f"rays; occluded {res['results'][0]['occluded']} vs native {int(hits.sum())}:")
            for q in ("rtcOccluded1", "rtcOccluded4", "rtcOccluded8", "rtcOccluded16"):
                rs = [r for r in res["results"] if r["query"] == q]
                print(f"  {q}: " + ", ".join(f"{r['threads']} thread{'s' if r['threads'] > 1 else ''} "
                                              f"{r['rays_per_s'] / 1e6:.2f} M rays/s "
                                              f"({r['rays_per_cpu_s'] / 1e6:.2f} per CPU-s)" for r in rs))

    nb = args.baseline_rays
    sel = rng.choice(n_rays, size=nb, replace=False)
    t2 = time.perf_counter()
    ref = brute_force_occluded(verts, tris, o[sel], d[sel])
    base_rate = nb / (time.perf_counter() - t2)
    agree = int((ref == hits[sel]).sum())
    print(f"baseline numpy brute force (float64, 1 thread): {base_rate:.1f} rays/s on {nb} rays "
          f"(agrees with native on {agree}/{nb}); native 1 thread is {rates[threads[0]] / base_rate:.0f}x")

    # The rays the fused transfer shoots (per receiver R Hammersley directions,
    # shifted per receiver), traced inside shg_shadowed_transfer, SH sums
    # included: receivers picked at random, and a run of consecutive vertices
    # in mesh order (how a bake passes a mesh's vertices).
    tol = 1e-2
    R = rays_for_tolerance(tol)
    n_tr = max(len(pick) // 4, 16)
    sets = [("random receivers", rp[pick[:n_tr]], rn[pick[:n_tr]]),
            ("mesh-order run", rp[run[:n_tr]], rn[run[:n_tr]])]
    order = 3
    for label, pp, nn in sets:
        tw = {th: [] for th in threads}
        tc = {th: [] for th in threads}
        for _ in range(args.repeats):
            for th in threads:
                t0, c0 = time.perf_counter(), time.process_time()
                shadowed_transfer_vectors(scene, pp, nn, order, R, threads=th)
                tw[th].append(time.perf_counter() - t0)
                tc[th].append(time.process_time() - c0)
        n_r = len(pp) * R
        print(f"shadowed transfer, {label}: order {order}, {len(pp)} vertices x {R} rays (tolerance {tol}): " +
              ", ".join(f"{th} thread{'s' if th > 1 else ''} {n_r / statistics.median(tw[th]) / 1e6:.2f} M rays/s "
                        f"({n_r / statistics.median(tc[th]) / 1e6:.2f} per CPU-s, "
                        f"{len(pp) / statistics.median(tw[th]):.0f} vertices/s)" for th in threads))
    return 0


if __name__ == "__main__":
    sys.exit(main())
