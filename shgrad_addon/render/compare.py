"""Preview against reference: masks, error figures and diff images (bpy-free).

Which pixels are compared: those where the preview drew a receiver (alpha),
the reference is fully covered too (alpha, so silhouette pixels that a box
filter blends with the background are out), and no light is seen directly
(those pixels show the emitter itself, which the preview does not draw as a
receiver; the light mask is dilated by one pixel because a box filter spreads
an emitter's edge into its neighbours).

The figures, over the compared pixels and the three colour channels:
  rel_rmse    sqrt(mean((p - r)^2)) / sqrt(mean(r^2))
  psnr        10 log10(peak^2 / mean((p - r)^2)), peak = max of r over the mask
  mean_ratio  mean(luminance(p)) / mean(luminance(r))  (1 = same overall brightness)
  rel_mean_abs mean|p - r| / mean(r)
  max_rel     max over pixels of |p - r| (luminance) / mean luminance of r
plus per-channel mean ratios and, when the optional `flip_evaluator` package
is importable, the mean HDR-FLIP error over the mask (perceptual, 0 = same).
"""
from __future__ import annotations

import math

import numpy as np

LUMA = np.array([0.2126, 0.7152, 0.0722])   # Rec.709 luminance weights (scene-linear)

__all__ = ["comparison_mask", "compare_images", "diff_image", "false_colour", "dilate", "erode"]


def dilate(mask: np.ndarray, radius: int = 1) -> np.ndarray:
    """Boolean dilation with a (2r+1)^2 square."""
    m = np.asarray(mask, bool)
    h, w = m.shape
    padded = np.pad(m, radius)   # outside the image: False
    out = m.copy()
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            out |= padded[radius + dy:radius + dy + h, radius + dx:radius + dx + w]
    return out


def erode(mask: np.ndarray, radius: int = 1) -> np.ndarray:
    """Boolean erosion; pixels beyond the image border count as inside (the
    border is where the view ends, not where a surface ends)."""
    return ~dilate(~np.asarray(mask, bool), radius)


def comparison_mask(preview_alpha, reference_alpha=None, light_coverage=None, *, light_margin: int = 1,
                    coverage: float = 0.999) -> np.ndarray:
    """The pixels to compare: receiver in the preview, fully covered in the
    reference, no light seen directly (dilated by light_margin pixels)."""
    mask = np.asarray(preview_alpha) >= coverage
    if reference_alpha is not None:
        mask &= np.asarray(reference_alpha) >= coverage
    if light_coverage is not None:
        lights = np.asarray(light_coverage) > 0
        mask &= ~(dilate(lights, light_margin) if light_margin > 0 else lights)
    return mask


def _rgb(img) -> np.ndarray:
    a = np.asarray(img, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] < 3:
        raise ValueError(f"expected an (H, W, 3|4) image, got shape {a.shape}")
    return a[..., :3]


def compare_images(preview, reference, mask) -> dict:
    """Error figures of `preview` against `reference` over `mask` (see the module docstring)."""
    p, r = _rgb(preview), _rgb(reference)
    if p.shape != r.shape:
        raise ValueError(f"preview {p.shape} and reference {r.shape} differ in size")
    m = np.asarray(mask, bool)
    if m.shape != p.shape[:2]:
        raise ValueError(f"mask {m.shape} does not match the images {p.shape[:2]}")
    n = int(m.sum())
    out = dict(pixels=n, pixels_total=int(m.size))
    if n == 0:
        out.update(rel_rmse=math.nan, psnr=math.nan, mean_ratio=math.nan, rel_mean_abs=math.nan, max_rel=math.nan,
                   mean_preview=math.nan, mean_reference=math.nan, channel_mean_ratio=[math.nan] * 3,
                   note="no pixel to compare (nothing covered, or every pixel sees a light)")
        return out
    pm, rm = p[m], r[m]
    d = pm - rm
    mse = float(np.mean(d * d))
    ref_ms = float(np.mean(rm * rm))
    peak = float(rm.max())
    lp, lr = pm @ LUMA, rm @ LUMA
    mean_r = float(lr.mean())
    out.update(
        rel_rmse=math.sqrt(mse / ref_ms) if ref_ms > 0 else math.inf,
        psnr=10 * math.log10(peak * peak / mse) if mse > 0 and peak > 0 else math.inf,
        mean_ratio=float(lp.mean()) / mean_r if mean_r > 0 else math.nan,
        rel_mean_abs=float(np.abs(d).mean()) / float(rm.mean()) if rm.mean() > 0 else math.nan,
        max_rel=float(np.abs(lp - lr).max()) / mean_r if mean_r > 0 else math.nan,
        mean_preview=float(lp.mean()), mean_reference=mean_r,
        channel_mean_ratio=[float(pm[:, k].mean() / rm[:, k].mean()) if rm[:, k].mean() > 0 else math.nan
                            for k in range(3)],
    )
    out.update(_flip(p, r, m))
    return out


def _flip(p, r, m) -> dict:
    """Mean HDR-FLIP over the mask if the optional flip_evaluator package is there."""
    try:
        import flip_evaluator
    except ImportError:
        return dict(flip=None, flip_note="perceptual metric skipped: flip_evaluator is not installed")
    try:
        err = flip_evaluator.evaluate(np.ascontiguousarray(r, np.float32), np.ascontiguousarray(p, np.float32),
                                      "HDR")[0]
        err = np.asarray(err, dtype=np.float64)
        if err.ndim == 3:
            err = err[..., 0]
        return dict(flip=float(err[m].mean()), flip_note="mean HDR-FLIP over the compared pixels")
    except Exception as exc:  # an optional extra must never fail the comparison
        return dict(flip=None, flip_note=f"perceptual metric failed: {exc}")


def diff_image(preview, reference, mask=None) -> np.ndarray:
    """|preview - reference| per channel (H, W, 3) float32, zero outside the mask."""
    d = np.abs(_rgb(preview) - _rgb(reference))
    if mask is not None:
        d[~np.asarray(mask, bool)] = 0.0
    return d.astype(np.float32)


# A small perceptually ordered ramp (black - blue - cyan - green - yellow - red - white),
# display-referred sRGB values: enough to see where the error is and how large.
_RAMP = np.array([[0, 0, 0], [0.1, 0.1, 0.6], [0, 0.6, 0.9], [0.1, 0.8, 0.2], [0.95, 0.9, 0.1], [0.9, 0.1, 0.1],
                  [1, 1, 1]], dtype=np.float64)


def false_colour(values, vmax: float, mask=None) -> np.ndarray:
    """Scalar image -> display-referred RGB in [0, 1] (H, W, 3): 0 black, vmax and above white;
    pixels outside the mask mid-grey so "not compared" differs from "no error"."""
    v = np.asarray(values, dtype=np.float64)
    t = np.clip(v / vmax, 0.0, 1.0) * (len(_RAMP) - 1) if vmax > 0 else np.zeros_like(v)
    i = np.minimum(t.astype(int), len(_RAMP) - 2)
    f = (t - i)[..., None]
    rgb = _RAMP[i] * (1 - f) + _RAMP[i + 1] * f
    if mask is not None:
        rgb[~np.asarray(mask, bool)] = 0.5
    return rgb


def srgb_to_linear(c) -> np.ndarray:
    """Inverse of the sRGB transfer function (so a display-referred image can go through write_png)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
