"""The glossy coefficients interpolated on the GPU (shaders/glossy_interp.glsl, run by the
headless renderer from core.glossy_nodes.draw_nodes) against the native float64 interpolation with
the stiff corrections (PreviewBake.glossy_coefficients), row by row, within the pass's stated
float32 bound, for each interpolation method; before and after a light edit on the same
renderer (the per-edit arrays go up, the per-bake ones stay); and the picture drawn from the
GPU's texture against the one drawn from the CPU's (glossy.draw_inputs). Rendering runs in a
subprocess (one GL path per process: STACK.md)."""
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
from shgrad_addon.core import glossy_nodes  # noqa: E402
from shgrad_addon.core.bake import PreviewBake
from shgrad_addon.core.receivers import Receivers
from shgrad_addon.render.camera import Camera

pytest.importorskip("moderngl")
ROOT = Path(__file__).resolve().parents[2]

CHILD = r"""
import pickle, sys
from shgrad_addon.render import headless
with open(sys.argv[1], "rb") as f:
    cam, pos, tris, frames = pickle.load(f)
out = []
with headless.PreviewRenderer(pos, tris, frames[0][0]) as r:      # one renderer, edit after edit
    for rad, gd in frames:
        r.set_radiance(rad)
        r.set_glossy(gd)
        out.append((r.glossy_texture(), r.render(cam)))
with open(sys.argv[2], "wb") as f:
    pickle.dump(out, f)
"""


def _render(cam, pos, tris, frames):
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp, "in.pkl"), Path(tmp, "out.pkl")
        src.write_bytes(pickle.dumps((cam, pos, tris, frames)))
        proc = subprocess.run([sys.executable, "-c", CHILD, str(src), str(dst)], capture_output=True, text=True,
                              timeout=300, env=dict(os.environ, PYTHONPATH=str(ROOT)), cwd=str(ROOT))
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
        return pickle.loads(dst.read_bytes())


def _floor(n=18):
    t = np.linspace(-2, 2, n + 1)
    X, Y = np.meshgrid(t, t)
    pos = np.stack([X.ravel(), Y.ravel(), 0.25 * np.sin(1.3 * X.ravel()) * np.cos(Y.ravel())], 1)
    a = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    tris = np.concatenate([np.stack([a, a + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + n + 1], 1)])
    return pos, tris.astype(np.uint32)


V = np.array([[-0.5, -0.5, 0.0], [-0.5, 0.5, 0.0], [0.5, 0.5, 0.0], [0.5, -0.5, 0.0]])


def _lights(shift):
    # one light low over the floor (its cells stiff: exact corrections), one high and far
    return LightSet.from_polygons(np.r_[V * 0.6 + [0.3 + shift, -0.2, 0.45], V + [-1.0, 1.2, 2.0]], [4, 4],
                                  [[4.0, 3.0, 2.0], [1.0, 1.5, 2.5]])


def _bake(method, order=6):
    pos, tris = _floor()
    # metal of varying roughness, a diffuse strip
    bsdf = np.where(np.isclose(pos[:, 0], 0.0), 0, 1)
    rec = Receivers.from_arrays(pos, np.tile([0, 0, 1.0], (len(pos), 1)), [0.6, 0.5, 0.4], bsdf=bsdf,
                                roughness=0.3 + 0.4 * (pos[:, 1] + 2) / 4, metallic=0.8,
                                specular_colour=[0.9, 0.7, 0.5])
    lights = _lights(0.0)
    plan = plan_scene(lights, rec, 0.05, order=order, verify_samples=0)
    return pos, tris, PreviewBake.build(plan, lights, rec, method=method)


def _coefficients(tex, N, G):
    """The (G, N*N, 3) coefficients a coefficient texture holds (pack_texture's layout)."""
    q, per = (N * N + 3) // 4, glossy.texels_per_vertex(N)
    rec = tex.reshape(-1, 4)[:G * per].reshape(G, per, 4)
    return rec[:, glossy.HEADER_TEXELS:glossy.HEADER_TEXELS + 3 * q].reshape(G, 3, 4 * q)[:, :, :N * N] \
        .transpose(0, 2, 1).astype(np.float64)


def _bound(bake, N):
    """(G, 3): GPU_INTERP_GAMMA x (the row's cell magnitude + its correction's norm), per channel;
    the magnitude from the grid's public blocks: over the cell's corners, the largest
    sum_b s_b ||block_b|| with s the weights' largest sums over corners (1 for values, h/4 <=
    h/3 per derivative axis, products for the cross terms)."""
    from shgrad_addon.core.grid_layout import METHOD_BLOCKS

    grid, nn = bake.grid, N * N
    h = np.asarray(grid.spacing) / 3.0
    scale = [1.0, h[0], h[1], h[2], h[0] * h[1], h[0] * h[2], h[1] * h[2], h[0] * h[1] * h[2]]
    node = sum(scale[b] * np.linalg.norm(grid.block(b)[:, :nn], axis=1) for b in range(METHOD_BLOCKS[bake.method]))
    corners = grid.cell_corner_slots(bake.cells.cell_of[bake.glossy.index])          # (G, 8)
    magnitude = node[corners].max(axis=1)                                      # (G, 3)
    fix = np.linalg.norm(bake.corrections.glossy_correction[:, :nn], axis=1)
    return glossy_nodes.GPU_INTERP_GAMMA * (magnitude + fix)


def _check_rows(tex, bake, N):
    want = bake.glossy_coefficients()[:, :N * N]
    got = _coefficients(tex, N, len(bake.glossy.index))
    err = np.linalg.norm(got - want, axis=1)                                   # (G, 3)
    bound = _bound(bake, N)
    assert np.all(err <= bound), f"worst row {np.max(err / bound):.3g} x its bound"
    return want


@pytest.mark.parametrize("method, N", [("hermite", 6), ("trilinear", 6), ("hermite_fd", 6), ("hermite", 3)])
def test_the_gpu_pass_writes_the_float64_coefficients_within_its_bound_before_and_after_an_edit(method, N):
    """N = 3 draws fewer bands than the grid holds (6): the pass must read each node's first ones."""
    pos, tris, bake = _bake(method)
    assert len(bake.corrections.glossy_rows()) > 0           # stiff cells' corrections are exercised
    assert bake.plan.order == 6
    first = glossy_nodes.draw_nodes(bake, order=N)
    frames = [(bake.radiance(), first)]
    wants = [bake.glossy_coefficients()[:, :N * N]]
    cpu = [glossy.draw_inputs(bake, order=N)]
    bake.update(_lights(0.35))
    second = glossy_nodes.draw_nodes(bake, order=N, previous=first)
    # the per-bake arrays are the same objects (the renderer uploads them once)
    assert second.statics is first.statics and second.points is first.points and second.normals is first.normals
    frames.append((bake.radiance(), second))
    cpu.append(glossy.draw_inputs(bake, order=N))
    cam = Camera(matrix_world=np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 3.5], [0, 0, 0, 1]], float),
                 lens=30.0, resolution_x=40, resolution_y=40)
    out = _render(cam, pos, tris, frames)
    # the CPU path's pictures, one renderer each (for the picture check below)
    ref = [_render(cam, pos, tris, [(rad, c)])[0] for (rad, _), c in zip(frames, cpu)]

    _check_rows(out[1][0], bake, N)            # after the edit: the edited bake's coefficients
    # before the edit: the first bake's, compared against what glossy_coefficients gave then
    got0 = _coefficients(out[0][0], N, len(bake.glossy.index))
    scale = np.abs(wants[0]).max()
    assert np.abs(got0 - wants[0]).max() <= 1e-5 * scale
    assert np.abs(_coefficients(out[1][0], N, len(bake.glossy.index)) - got0).max() > 1e-2 * scale  # edit shows
    for (tex, img), (ref_tex, ref_img), c in zip(out, ref, cpu):
        G, per = len(bake.glossy.index), glossy.texels_per_vertex(N)
        a, b = (x.reshape(-1, 4)[:G * per].reshape(G, per, 4) for x in (tex, c.texture))
        q = (N * N + 3) // 4
        # headers and visibility rows are the CPU's, bit for bit (written once per bake)
        assert np.array_equal(a[:, :glossy.HEADER_TEXELS], b[:, :glossy.HEADER_TEXELS])
        assert np.array_equal(a[:, glossy.HEADER_TEXELS + 3 * q:], b[:, glossy.HEADER_TEXELS + 3 * q:])
        assert img[..., 3].mean() > 0.5
        np.testing.assert_allclose(img, ref_img, rtol=0, atol=2e-5 * np.abs(ref_img).max())


def test_the_gpu_pass_is_checked_against_its_inputs():
    """Hostile sizes get one clear error naming the array, before anything is uploaded."""
    from shgrad_addon.core.errors import InvalidInputError

    _, _, bake = _bake("hermite", order=5)
    old = glossy.MAX_TEXTURE_ROWS
    rows = glossy.texture_shape(len(bake.glossy.index), glossy_nodes.draw_nodes(bake).order)[0]
    assert glossy_nodes.draw_nodes(bake).nodes.shape[0] > rows
    try:
        glossy.MAX_TEXTURE_ROWS = rows     # room for the per-vertex texture, not for the grid's nodes
        with pytest.raises(InvalidInputError, match="grid nodes"):
            glossy_nodes.draw_nodes(bake)
    finally:
        glossy.MAX_TEXTURE_ROWS = old


def test_cells_and_corrections_are_kept_only_while_no_stiff_correction_changes():
    """An edit that changes no stiff correction (the far light moved) keeps the previous draw's
    cells and corrections (the drawing paths then upload only the nodes); one that does (the
    low light moved) makes new ones. Either way they equal a fresh draw's, bit for bit."""
    _, _, bake = _bake("hermite")
    first = glossy_nodes.draw_nodes(bake)

    def moved(low, high):
        V_low, V_high = V * 0.6 + [0.3 + low, -0.2, 0.45], V + [-1.0 + high, 1.2, 2.0]
        return LightSet.from_polygons(np.r_[V_low, V_high], [4, 4], [[4.0, 3.0, 2.0], [1.0, 1.5, 2.5]])

    version = bake.corrections.glossy_version
    bake.update(moved(0.0, 0.3))
    assert bake.corrections.glossy_version == version        # the far light is stiff nowhere
    kept = glossy_nodes.draw_nodes(bake, previous=first)
    fresh = glossy_nodes.draw_nodes(bake)
    assert kept.cells is first.cells and kept.corrections is first.corrections
    assert kept.edit_nbytes(first) == kept.nodes.nbytes
    assert not np.array_equal(kept.nodes, first.nodes)
    for name in ("cells", "corrections", "nodes", "points", "statics"):
        assert np.array_equal(getattr(kept, name), getattr(fresh, name)), name
    bake.update(moved(0.35, 0.3))
    assert bake.corrections.glossy_version != version
    again = glossy_nodes.draw_nodes(bake, previous=kept)
    fresh = glossy_nodes.draw_nodes(bake)
    assert again.corrections is not kept.corrections and again.edit_nbytes(kept) > again.nodes.nbytes
    for name in ("cells", "corrections", "nodes"):
        assert np.array_equal(getattr(again, name), getattr(fresh, name)), name
