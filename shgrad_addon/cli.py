"""Command-line entry points (no Blender binary needed).

    python -m shgrad_addon demo [--out DIR] [--order N] [--lights P] [--resolution R]

`demo` builds the embedded procedural scene, evaluates its SH lighting and
gradients exactly at every receiver point, shades it (diffuse, unshadowed),
and prints timings and a coarse picture of the floor. Later issues add the
grid bake, the image render and `bake SCENE.blend`.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _ascii_picture(values, resolution: int, width: int = 32) -> str:
    import numpy as np

    img = values.reshape(resolution, resolution)
    step = max(1, resolution // width)
    img = img[::step, ::step]
    ramp = " .:-=+*#%@"
    lo, hi = img.min(), img.max()
    norm = (img - lo) / max(hi - lo, 1e-30)
    return "\n".join("".join(ramp[min(len(ramp) - 1, int(v * (len(ramp) - 1) + 0.5))] * 2 for v in row)
                     for row in norm[::-1])


def cmd_demo(args) -> int:
    import numpy as np

    from .core import default_isa, native_version, sh_eval
    from .core.demo_scene import stained_glass
    from .core.transfer import diffuse_transfer, shade

    t0 = time.perf_counter()
    scene = stained_glass(lights=args.lights, resolution=args.resolution)
    t1 = time.perf_counter()
    coeffs, grads = sh_eval(scene.positions, scene.lights, args.order)
    t2 = time.perf_counter()
    radiance = shade(coeffs, diffuse_transfer(scene.normals, scene.albedo, args.order))
    t3 = time.perf_counter()
    pairs = len(scene.lights) * len(scene.positions)
    luminance = radiance @ np.array([0.2126, 0.7152, 0.0722])
    print(f"shgrad demo: {len(scene.lights)} triangle lights, {len(scene.positions)} receiver points, "
          f"SH order N={args.order} ({args.order ** 2} coefficients), native {native_version()} [{default_isa()}]")
    print(f"  scene built        {1e3 * (t1 - t0):8.1f} ms")
    print(f"  exact SH + grads   {1e3 * (t2 - t1):8.1f} ms  ({pairs} light-point pairs, "
          f"{1e6 * (t2 - t1) / pairs:.3f} us/pair)")
    print(f"  diffuse shading    {1e3 * (t3 - t2):8.1f} ms")
    print(f"  floor radiance (rgb) min {radiance.min(0).round(4).tolist()}  mean {radiance.mean(0).round(4).tolist()}"
          f"  max {radiance.max(0).round(4).tolist()}")
    print(f"  |grad L00| max {np.abs(grads[:, 0]).max():.4f} per unit length")
    print("  floor luminance, seen from above:")
    print("\n".join("    " + row for row in _ascii_picture(luminance, scene.resolution).splitlines()))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        np.save(out / "radiance.npy", radiance.reshape(scene.resolution, scene.resolution, 3))
        report = dict(lights=len(scene.lights), points=len(scene.positions), order=args.order,
                      isa=default_isa(), native=native_version(),
                      seconds=dict(scene=t1 - t0, sh_eval=t2 - t1, shade=t3 - t2),
                      us_per_pair=1e6 * (t2 - t1) / pairs,
                      radiance_mean=radiance.mean(0).tolist())
        tmp = out / "report.json.tmp"
        tmp.write_text(json.dumps(report, indent=1))
        tmp.replace(out / "report.json")
        print(f"  wrote {out / 'report.json'} and {out / 'radiance.npy'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m shgrad_addon", description="shgrad batch tools")
    sub = ap.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="evaluate and print the lighting of the embedded demo scene")
    demo.add_argument("--out", help="directory for report.json and radiance.npy")
    demo.add_argument("--order", type=int, default=4, help="SH bands N (default 4)")
    demo.add_argument("--lights", type=int, default=48, help="number of triangle lights (default 48)")
    demo.add_argument("--resolution", type=int, default=64, help="receiver grid is R x R points (default 64)")
    demo.set_defaults(func=cmd_demo)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from .core.errors import ShgradError

    try:
        return args.func(args)
    except ShgradError as exc:
        print(f"shgrad: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"shgrad: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
