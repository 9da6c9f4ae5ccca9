"""A light edit on a live PreviewRenderer: glossy.draw_inputs(previous=...) rewrites the reused
texture in place and set_glossy uploads only it (normals, indices and the cached table stay);
the picture equals a fresh renderer's of the edited bake."""
from __future__ import annotations

import dataclasses
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from shgrad_addon.core import LightSet, plan_scene
from shgrad_addon.core import glossy
from shgrad_addon.core.bake import PreviewBake
from shgrad_addon.core.receivers import Receivers
from shgrad_addon.render.camera import Camera

pytest.importorskip("moderngl")
ROOT = Path(__file__).resolve().parents[2]

CHILD = r"""
import pickle, sys
from shgrad_addon.render import headless
with open(sys.argv[1], "rb") as f:
    cam, pos, tris, frames, fresh = pickle.load(f)
out = []
with headless.PreviewRenderer(pos, tris, frames[0][0]) as r:      # one renderer, edit after edit
    for rad, gd in frames:
        r.set_radiance(rad)
        r.set_glossy(gd)
        out.append(r.render(cam))
rad, gd = fresh
with headless.PreviewRenderer(pos, tris, rad) as r:
    r.set_glossy(gd)
    out.append(r.render(cam))
with open(sys.argv[2], "wb") as f:
    pickle.dump(out, f)
"""


def test_an_edit_uploads_the_rewritten_texture_and_draws_what_a_fresh_renderer_does():
    n = 16
    t = np.linspace(-2, 2, n + 1)
    X, Y = np.meshgrid(t, t)
    pos = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    a = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    tris = np.concatenate([np.stack([a, a + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + n + 1], 1)])
    rec = Receivers.from_arrays(pos, np.tile([0, 0, 1.0], (len(pos), 1)), 0.5, bsdf=1, roughness=0.4,
                                metallic=0.8, specular_colour=[0.9, 0.7, 0.5])
    V = np.array([[-0.5, -0.5, 1.0], [-0.5, 0.5, 1.0], [0.5, 0.5, 1.0], [0.5, -0.5, 1.0]])
    lights = LightSet.from_polygons(V, [4], [[3.0, 3.0, 3.0]])
    bake = PreviewBake.build(plan_scene(lights, rec, 0.05, order=5, verify_samples=0), lights, rec)
    d1 = glossy.draw_inputs(bake)
    # the first frame as drawn (its texture as it was: the edit rewrites that buffer in place)
    frames = [(bake.radiance(), dataclasses.replace(d1, texture=d1.texture.copy()))]
    bake.update(LightSet.from_polygons(V + [0.8, 0.3, 0.2], [4], lights.radiance))
    d2 = glossy.draw_inputs(bake, previous=d1)
    assert d2.texture is d1.texture and d2.table is d1.table and d2.normals is d1.normals
    # pickled in one go, the frames keep sharing normals, indices and table (set_glossy skips them)
    frames.append((bake.radiance(), d2))
    fresh = (bake.radiance(), glossy.draw_inputs(bake))
    cam = Camera(matrix_world=np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 3.0], [0, 0, 0, 1]]),
                 lens=36 * 3 / 4.1, resolution_x=33, resolution_y=33)
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp, "in.pkl"), Path(tmp, "out.pkl")
        src.write_bytes(pickle.dumps((cam, pos, tris.astype(np.uint32), frames, fresh)))
        proc = subprocess.run([sys.executable, "-c", CHILD, str(src), str(dst)], capture_output=True, text=True,
                              timeout=120, env=dict(os.environ, PYTHONPATH=str(ROOT)), cwd=str(ROOT))
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
        out = pickle.loads(dst.read_bytes())
    assert np.abs(out[1] - out[0]).max() > 1e-3        # the edit shows
    # and equals a fresh upload of the edited bake: to the float32 rounding of the change added
    # to the reused texture's rows (a stale or partial upload is off by the edit itself, > 1e-3)
    np.testing.assert_allclose(out[1], out[2], rtol=0, atol=1e-5 * np.abs(out[2]).max())
