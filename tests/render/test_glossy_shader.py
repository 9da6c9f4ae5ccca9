"""The glossy variant of the shared GLSL (headless moderngl path) against
core.glossy.shade, the numpy evaluation of the same formula, vertex by vertex.

A floor of vertices every 0.2 seen straight down by a camera whose pixels are
0.1 wide with centres on the vertices: a plane parallel to the image plane maps
affinely even in perspective, so the pixel over a vertex carries exactly that
vertex's shaded value (per-vertex evaluation, linear interpolation between).
The perspective camera makes the view direction differ per vertex. Rendering
runs in a subprocess (one GL path per process: STACK.md)."""
from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from shgrad_addon.core import LightSet, glossy, plan_scene
from shgrad_addon.core.bake import PreviewBake
from shgrad_addon.core.receivers import Receivers
from shgrad_addon.render.camera import Camera

pytest.importorskip("moderngl")
ROOT = Path(__file__).resolve().parents[2]

CHILD = r"""
import pickle, sys
from shgrad_addon.render import headless
with open(sys.argv[1], "rb") as f:
    jobs = pickle.load(f)
out = {name: headless.render_preview(cam, pos, tris, rad, glossy=gd) for name, cam, pos, tris, rad, gd in jobs}
with open(sys.argv[2], "wb") as f:
    pickle.dump(out, f)
"""


def _render(jobs):
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp, "in.pkl"), Path(tmp, "out.pkl")
        src.write_bytes(pickle.dumps(jobs))
        proc = subprocess.run([sys.executable, "-c", CHILD, str(src), str(dst)], capture_output=True, text=True,
                              timeout=120, env=dict(os.environ, PYTHONPATH=str(ROOT)), cwd=str(ROOT))
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
        return pickle.loads(dst.read_bytes())


def _scene(order):
    n = 20
    t = np.linspace(-2, 2, n + 1)
    X, Y = np.meshgrid(t, t)
    pos = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    a = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    tris = np.concatenate([np.stack([a, a + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + n + 1], 1)])
    # left half: metal of varying roughness; right half: a Glossy BSDF; one column diffuse
    bsdf = np.where(pos[:, 0] < 0, 1, 2)
    bsdf[np.isclose(pos[:, 0], 1.0)] = 0
    # the upper half Multiscatter GGX (its gain depends on the view: what the shader computes)
    rec = Receivers.from_arrays(pos, np.tile([0, 0, 1.0], (len(pos), 1)), [0.6, 0.5, 0.4], bsdf=bsdf,
                                roughness=0.3 + 0.5 * (pos[:, 1] + 2) / 4, metallic=0.7,
                                specular_colour=[0.9, 0.7, 0.5], multiscatter=pos[:, 1] > 0)
    V = np.array([[-0.6, -0.4, 1.2], [-0.6, 0.6, 1.4], [0.7, 0.6, 1.4], [0.7, -0.4, 1.2]])
    lights = LightSet.from_polygons(V, [4], [[3.0, 2.5, 2.0]])
    plan = plan_scene(lights, rec, 0.05, order=order, verify_samples=0)
    bake = PreviewBake.build(plan, lights, rec)
    return pos, tris.astype(np.uint32), rec, bake


def _expected(bake, rec, rad, gd, view_origin):
    rows = bake.glossy.index
    m = bake.glossy.material
    N = gd.order
    out = rad.copy()
    out[rows] = glossy.shade(bake.glossy_coefficients()[:, :N * N], rec.normals[rows], rec.positions[rows],
                             view_origin, m["roughness"], m["f0"], m["f90"], m["f0d"], rad[rows],
                             window_factors=glossy.window(N), fms=m["fms"])
    assert np.any(m["fms"] > 0.1) and np.any(m["fms"] == 0)
    return out


@pytest.mark.parametrize("order", [3, 6, 8])
def test_glossy_shader_equals_the_numpy_formula_at_every_vertex(order):
    pos, tris, rec, bake = _scene(order)
    rad = bake.radiance()
    gd = glossy.draw_inputs(bake)
    assert gd.order == order
    persp = Camera(matrix_world=np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 3.0], [0, 0, 0, 1]]),
                   lens=36 * 3 / 4.1, resolution_x=41, resolution_y=41)
    ortho = Camera(matrix_world=persp.matrix_world, type="ORTHO", ortho_scale=4.1, resolution_x=41,
                   resolution_y=41)
    out = _render([("persp", persp, pos, tris, rad, gd), ("ortho", ortho, pos, tris, rad, gd)])
    inner = np.all(np.abs(pos[:, :2]) < 1.99, axis=1)       # outline vertices sit on the fill rule's edges
    i = np.round((pos[:, 0] + 2.05) / 0.1 - 0.5).astype(int)
    j = 40 - np.round((pos[:, 1] + 2.05) / 0.1 - 0.5).astype(int)   # rows top-down
    for name, vo in (("persp", (0, 0, 3.0, 1.0)), ("ortho", (0, 0, 1.0, 0.0))):
        want = _expected(bake, rec, rad, gd, vo)
        got = out[name][j, i, :3]
        assert np.abs(want - rad).max() > 0.05 * want.max()   # the lobe is really there
        # float32 on the GPU (coefficients, table, basis) against float64: 2e-4 of the brightest
        np.testing.assert_allclose(got[inner], want[inner], rtol=0, atol=2e-4 * want.max(), err_msg=name)
    diffuse = rec.bsdf == 0
    np.testing.assert_allclose(out["persp"][j, i, :3][inner & diffuse], rad[inner & diffuse], rtol=2e-6, atol=1e-7)


def test_windowed_table_changes_only_the_lobe_sum():
    pos, tris, rec, bake = _scene(6)
    rad = bake.radiance()
    plain = glossy.draw_inputs(bake)
    hann = glossy.draw_inputs(bake, window_kind="hanning")
    assert np.array_equal(plain.texture, hann.texture)
    w = glossy.window(6, "hanning")
    # lobe weights (every row but the last, the cosine's band weights) are windowed; the axis
    # and delta columns and the cosine row are not
    np.testing.assert_allclose(hann.table[:-1, :6], plain.table[:-1, :6] * w, rtol=1e-6)
    np.testing.assert_allclose(hann.table[:, -2:], plain.table[:, -2:])
    np.testing.assert_array_equal(hann.table[-1], plain.table[-1])


def test_specular_occlusion_of_a_shadowed_bake_equals_the_numpy_formula():
    """A shadowed bake (a plate over part of the floor, an occluder only): the texture
    carries D = T_sh - T_un, and the shader's dimmed lobe equals core.glossy.shade with
    visibility=D at every vertex; the dimming is really there under the plate."""
    from shgrad_addon.core.bake import ShadowInputs

    pos, tris, rec, plain_bake = _scene(6)
    plate = np.array([[-0.8, -0.8, 0.6], [0.4, -0.8, 0.6], [0.4, 0.4, 0.6], [-0.8, 0.4, 0.6]])
    occ = ShadowInputs(np.array([[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]]), plate)
    plan = plain_bake.plan
    bake = PreviewBake.build(plan, plain_bake.lights, rec, shadows=occ)
    assert bake.shadowed
    rad = bake.radiance()
    gd = glossy.draw_inputs(bake)
    N = gd.order
    ortho = Camera(matrix_world=np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 3.0], [0, 0, 0, 1]]),
                   type="ORTHO", ortho_scale=4.1, resolution_x=41, resolution_y=41)
    got = _render([("ortho", ortho, pos, tris, rad, gd)])["ortho"]
    rows, m = bake.glossy.index, bake.glossy.material
    vis = bake.glossy_visibility_rows(N)
    args = (bake.glossy_coefficients()[:, :N * N], rec.normals[rows], rec.positions[rows], (0, 0, 1.0, 0.0),
            m["roughness"], m["f0"], m["f90"], m["f0d"], rad[rows])
    want, lit = rad.copy(), rad.copy()
    want[rows] = glossy.shade(*args, visibility=vis, fms=m["fms"])
    lit[rows] = glossy.shade(*args, fms=m["fms"])
    inner = np.all(np.abs(pos[:, :2]) < 1.99, axis=1)
    i = np.round((pos[:, 0] + 2.05) / 0.1 - 0.5).astype(int)
    j = 40 - np.round((pos[:, 1] + 2.05) / 0.1 - 0.5).astype(int)
    # (the deep shadow's SH ringing goes below 0 in the diffuse part: the shader clamps it)
    np.testing.assert_allclose(got[j, i, :3][inner], np.maximum(want[inner], 0), rtol=0, atol=2e-4 * want.max())
    # the lobe (what F0 and F90 add over the dimmed diffuse part) is scaled by s, nothing else
    zero = np.zeros_like(m["f0"])
    base = glossy.shade(*args[:5], zero, zero, *args[7:], fms=m["fms"])
    s = glossy.specular_occlusion(args[0], args[1], vis)
    assert s.min() < 0.5 and s.max() == 1.0 and np.all((0 <= s) & (s <= 1))
    np.testing.assert_allclose(want[rows] - base, (lit[rows] - base) * s[:, None], rtol=1e-9, atol=1e-12)
