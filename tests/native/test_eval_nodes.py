"""shgrad_native.eval_nodes: the kernel written straight into grid node blocks
(what SHGrid builds and light edits use) gives exactly shg_eval's numbers, and
adding in place gives exactly old + new."""
from __future__ import annotations

import numpy as np
import pytest

import shgrad_native as native
from shgrad_addon.core import LightSet, available_isas, sh_eval


def _lights(rng, n=5):
    tris = rng.uniform(-1, 1, (n, 3, 3)) + [0, 0, 2.5]
    return LightSet.from_triangles(tris, rng.uniform(0.2, 2, (n, 3)), rng.integers(0, 2, n).astype(bool))


def _public_to_blocks(c, g, S):
    K, nc = c.shape[:2]
    out = np.zeros((K, 8, S))
    out[:, 0, :3 * nc] = c.transpose(0, 2, 1).reshape(K, -1)
    for a in range(3):
        out[:, 1 + a, :3 * nc] = g[..., a].transpose(0, 2, 1).reshape(K, -1)
    return out


@pytest.mark.parametrize("isa", available_isas())
@pytest.mark.parametrize("order", [1, 3, 5, 8])
def test_node_blocks_hold_exactly_the_public_evaluation(isa, order):
    rng = np.random.default_rng(order)
    lights, pts = _lights(rng), rng.uniform(-1, 1, (37, 3))
    S = -(-3 * order * order // 8) * 8
    c, g = sh_eval(pts, lights, order, isa=isa)
    want = _public_to_blocks(c, g, S)
    nodes = np.full((37, 8, S), 7.0)
    nodes[:, :4] = 0.0
    nodes[:, :4, :3 * order * order] = np.nan    # every entry written is overwritten
    native.eval_nodes(lights._handle, pts, order, nodes, isa=isa)
    assert np.array_equal(nodes[:, :4], want[:, :4])
    assert np.all(nodes[:, 4:] == 7.0)           # the other blocks are not touched


@pytest.mark.parametrize("isa", available_isas())
def test_accumulating_in_place_is_old_plus_new_bit_for_bit_with_its_maxima(isa):
    rng = np.random.default_rng(7)
    lights, pts, order = _lights(rng), rng.uniform(-1, 1, (50, 3)), 4
    old = rng.normal(size=(50, 8, 48))
    c, g = sh_eval(pts, lights, order, isa=isa)
    delta = _public_to_blocks(c, g, 48)
    nodes = old.copy()
    stats = native.eval_nodes(lights._handle, pts, order, nodes, accumulate=True, threads=2, isa=isa)
    want = old[:, :4] + delta[:, :4]
    want[:, :, 48:] = old[:, :4, 48:]
    assert np.array_equal(nodes[:, :4, :48], want[:, :, :48])
    assert np.array_equal(nodes[:, 4:], old[:, 4:])
    assert stats == (np.abs(old[:, 0, :48]).max(), np.abs(delta[:, 0]).max(), np.abs(nodes[:, 0, :48]).max())


def test_values_only_and_bad_layouts():
    rng = np.random.default_rng(1)
    lights, pts = _lights(rng), rng.uniform(-1, 1, (9, 3))
    nodes = np.zeros((9, 1, 27))
    native.eval_nodes(lights._handle, pts, 3, nodes, grads=False)
    assert np.array_equal(nodes[:, 0], sh_eval(pts, lights, 3, gradients=False).transpose(0, 2, 1).reshape(9, -1))
    with pytest.raises(ValueError, match="blocks"):
        native.eval_nodes(lights._handle, pts, 3, np.zeros((9, 3, 27)))          # gradients need 4 blocks
    with pytest.raises(ValueError, match="3\\*N\\*N"):
        native.eval_nodes(lights._handle, pts, 3, np.zeros((9, 4, 26)))
    with pytest.raises(ValueError, match="extent"):
        native.eval_nodes(lights._handle, pts, 3, np.zeros((8, 4, 27)))
    with pytest.raises(ValueError, match="C-contiguous"):
        native.eval_nodes(lights._handle, pts, 3, np.zeros((9, 8, 27))[:, :4])
