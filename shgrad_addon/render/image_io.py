"""Writing preview images: linear float RGB to EXR, and to PNG through
Blender's "Standard" view transform (exposure, then the sRGB transfer
function, clamped to [0, 1]). Files are written to a temporary name and
renamed, so an interrupted run never leaves a half-written image."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def standard_view_transform(linear: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Display-referred sRGB values in [0, 1], as Blender's Standard view transform."""
    x = np.clip(np.asarray(linear, dtype=np.float64) * 2.0 ** exposure, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def _write(path: Path, pixels: np.ndarray, fmt) -> None:
    import OpenImageIO as oiio

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}{path.suffix}")
    h, w, c = pixels.shape
    out = oiio.ImageOutput.create(str(tmp))
    if out is None:
        raise OSError(f"cannot write {path}: {oiio.geterror()}")
    try:
        if not out.open(str(tmp), oiio.ImageSpec(w, h, c, fmt)) or not out.write_image(pixels):
            raise OSError(f"cannot write {path}: {out.geterror()}")
    finally:
        out.close()
    os.replace(tmp, path)


def write_exr(path, linear_rgb: np.ndarray) -> None:
    _write(path, np.ascontiguousarray(linear_rgb, dtype=np.float32), "float")


def write_png(path, linear_rgb: np.ndarray, exposure: float = 0.0) -> None:
    srgb = standard_view_transform(linear_rgb, exposure)
    _write(path, np.ascontiguousarray(np.round(srgb * 255), dtype=np.uint8), "uint8")
