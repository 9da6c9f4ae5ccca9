"""render/compare.py: masks, error figures and diff images (bpy-free)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from shgrad_addon.render.compare import (LUMA, comparison_mask, compare_images, diff_image, dilate, erode,
                                         false_colour, srgb_to_linear)
from shgrad_addon.render.image_io import standard_view_transform


def _image(h=8, w=10, seed=0):
    rng = np.random.default_rng(seed)
    img = np.ones((h, w, 4), np.float32)
    img[..., :3] = rng.uniform(0.2, 2.0, (h, w, 3))
    return img


def test_identical_images():
    a = _image()
    s = compare_images(a, a, np.ones(a.shape[:2], bool))
    assert s["rel_rmse"] == 0 and s["psnr"] == math.inf and s["mean_ratio"] == 1 and s["max_rel"] == 0
    assert s["pixels"] == a.shape[0] * a.shape[1]


def test_scaled_preview_gives_exact_figures():
    ref = _image()
    m = np.ones(ref.shape[:2], bool)
    s = compare_images(ref * 1.1, ref, m)
    assert s["rel_rmse"] == pytest.approx(0.1, rel=1e-6)
    assert s["mean_ratio"] == pytest.approx(1.1, rel=1e-6)
    assert s["channel_mean_ratio"] == pytest.approx([1.1] * 3, rel=1e-6)
    assert s["rel_mean_abs"] == pytest.approx(0.1, rel=1e-6)
    r = ref[..., :3].astype(np.float64)
    mse = np.mean((0.1 * r) ** 2)
    assert s["psnr"] == pytest.approx(10 * np.log10(r.max() ** 2 / mse), rel=1e-5)


def test_only_masked_pixels_count():
    ref = _image()
    pre = ref.copy()
    pre[0, 0, :3] = 1e6          # a directly seen light, say
    m = np.ones(ref.shape[:2], bool)
    m[0, 0] = False
    s = compare_images(pre, ref, m)
    assert s["rel_rmse"] == 0 and s["pixels"] == m.sum()
    empty = compare_images(pre, ref, np.zeros_like(m))
    assert empty["pixels"] == 0 and math.isnan(empty["rel_rmse"]) and "note" in empty


def test_shape_checks():
    a = _image()
    with pytest.raises(ValueError):
        compare_images(a, _image(9, 10), np.ones((8, 10), bool))
    with pytest.raises(ValueError):
        compare_images(a, a, np.ones((8, 9), bool))
    with pytest.raises(ValueError):
        compare_images(a[..., 0], a[..., 0], np.ones((8, 10), bool))


def test_dilate_erode():
    m = np.zeros((5, 5), bool)
    m[2, 2] = True
    d = dilate(m)
    assert d.sum() == 9 and d[1:4, 1:4].all()
    assert dilate(m, 2).all()
    assert erode(d).sum() == 1 and erode(d)[2, 2]
    full = np.ones((4, 4), bool)
    assert erode(full).all()    # the image border is not a surface border


def test_comparison_mask():
    h, w = 6, 6
    pa = np.ones((h, w))
    pa[:, 0] = 0.0               # preview: nothing drawn in column 0
    ra = np.ones((h, w))
    ra[0, :] = 0.5               # reference: a half-covered silhouette row
    lights = np.zeros((h, w))
    lights[4, 4] = 1.0           # a light seen directly
    m = comparison_mask(pa, ra, lights)
    assert not m[:, 0].any() and not m[0, :].any()
    assert not m[3:6, 3:6].any()          # the light and its one-pixel margin
    assert m[2, 2] and m[1, 1]
    assert m.sum() == (h - 1) * (w - 1) - 9  # 5x5 minus the 3x3 light block (inside it)


def test_diff_image_and_false_colour():
    ref = _image()
    pre = ref.copy()
    pre[1, 1, :3] += 0.5
    m = np.ones(ref.shape[:2], bool)
    m[7, 9] = False
    d = diff_image(pre, ref, m)
    assert d.shape == (8, 10, 3) and d.dtype == np.float32
    assert np.allclose(d[1, 1], 0.5) and d.sum() == pytest.approx(1.5, rel=1e-6)
    fc = false_colour(d @ LUMA, 0.5, m)
    assert fc.shape == (8, 10, 3) and fc.min() >= 0 and fc.max() <= 1
    assert np.allclose(fc[0, 0], 0) and np.allclose(fc[1, 1], 1) and np.allclose(fc[7, 9], 0.5)
    # display-referred values survive write_png's view transform
    x = np.linspace(0, 1, 101)
    np.testing.assert_allclose(standard_view_transform(srgb_to_linear(x)), x, atol=1e-12)


def test_the_perceptual_metric_is_computed_and_orders_differences():
    """The pinned FLIP package is installed (requirements.txt): the metric must
    not be skipped, is near 0 for identical images (HDR-FLIP's tone-mapping
    exposures leave ~1e-3 there, measured) and grows with the difference."""
    import numpy as np

    from shgrad_addon.render.compare import compare_images

    rng = np.random.default_rng(3)
    ref = np.concatenate([rng.uniform(0.05, 1.0, (24, 24, 3)), np.ones((24, 24, 1))], axis=2).astype(np.float32)
    mask = np.ones((24, 24), bool)
    same = compare_images(ref, ref, mask)
    assert same["flip"] is not None, same.get("flip_note")
    small = compare_images(ref * np.float32(1.02), ref, mask)["flip"]
    large = compare_images(ref * np.float32(1.3), ref, mask)["flip"]
    assert same["flip"] < 0.005 and same["flip"] < small < large
