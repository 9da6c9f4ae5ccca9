"""Preview images round-trip through OpenImageIO with the Standard view transform."""
from __future__ import annotations

import numpy as np

from shgrad_addon.render.image_io import standard_view_transform, write_exr, write_png


def test_standard_view_transform_is_the_srgb_curve():
    # sRGB reference points: 0 -> 0, 0.0031308 -> 0.04045, 0.18 -> 0.4613561, 1 -> 1, above 1 clamps
    got = standard_view_transform(np.array([0.0, 0.0031308, 0.18, 1.0, 4.0]))
    np.testing.assert_allclose(got, [0.0, 0.040449936, 0.46135613, 1.0, 1.0], atol=1e-7)
    np.testing.assert_allclose(standard_view_transform(np.array([0.09]), exposure=1.0), standard_view_transform(
        np.array([0.18])))


def test_exr_and_png_are_written_and_read_back(tmp_path):
    import OpenImageIO as oiio

    img = np.random.default_rng(0).uniform(0, 2, (6, 5, 3))
    write_exr(tmp_path / "a.exr", img)
    write_png(tmp_path / "a.png", img)
    back = oiio.ImageInput.open(str(tmp_path / "a.exr")).read_image("float")
    np.testing.assert_allclose(back, img.astype(np.float32), rtol=1e-3)  # EXR float: half by default
    png = oiio.ImageInput.open(str(tmp_path / "a.png")).read_image("uint8")
    np.testing.assert_array_equal(png, np.round(standard_view_transform(img) * 255).astype(np.uint8))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.exr", "a.png"]  # no temporary left behind
