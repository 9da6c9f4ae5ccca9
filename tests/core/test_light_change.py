"""A light edit's change, kept and shaded on its own (SHGrid.update(keep_change=True),
shade_change, colour_factors) and the interleaved transfer rows: against what they
stand for, computed independently: a full shade of the grid before and after the
edit (their difference), the unfactored update, and the row-major transfer."""
from __future__ import annotations

import numpy as np
import pytest

from shgrad_addon.core import LightSet, SHGrid
from shgrad_addon.core.grid_layout import colour_factors, interleaved_transfer


def _quads(rng, n):
    """n downward-facing quads above the box [0, 2]^2 x [0, 1], random colours."""
    corners = np.array([[0, 0, 0], [0, 0.3, 0], [0.3, 0.3, 0], [0.3, 0, 0]])
    v = np.concatenate([np.array([rng.uniform(0, 1.7), rng.uniform(0, 1.7), rng.uniform(1.3, 2.0)]) + corners
                        for _ in range(n)])
    return LightSet.from_polygons(v, np.full(n, 4), rng.uniform(0.2, 2.0, (n, 3)))


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(5)
    lights = _quads(rng, 12)
    pts = rng.uniform([0, 0, 0], [2, 2, 1], (3001, 3))
    T = rng.normal(0, 0.3, (len(pts), 25))
    n = rng.normal(size=(len(pts), 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    return lights, pts, T, n, rng.uniform(0.1, 0.9, (len(pts), 3))


def _grid(lights, pts):
    return SHGrid.build(lights, [-0.1, -0.1, -0.1], [2.1, 2.1, 1.1], (7, 7, 5), 5, receivers=pts)


def _edited(lights, rng, kind):
    v, rad = lights.vertices.copy(), lights.radiance.copy()
    if kind == "move":
        v[8:12] += rng.normal(0, 0.3, 3)
    elif kind == "move two":      # two lights of different colours: two factors
        v[8:12] += rng.normal(0, 0.3, 3)
        v[20:24] += rng.normal(0, 0.3, 3)
    elif kind == "recolour":      # old colour out, new in: two factors
        rad[3] *= [0.5, 1.0, 2.0]
    elif kind == "many":          # four colours change: the channels themselves
        for i in range(4):
            v[4 * i:4 * i + 4] += 0.05
    return LightSet.from_polygons(v, lights.counts, rad, lights.two_sided)


@pytest.mark.parametrize("kind, factors", [("move", 1), ("move two", 2), ("recolour", 2), ("many", 3)])
@pytest.mark.parametrize("method", ["trilinear", "hermite"])
def test_the_added_change_is_the_difference_of_full_shades(scene, kind, factors, method):
    lights, pts, T, n, alb = scene
    edited = _edited(lights, np.random.default_rng(1), kind)
    before, after, kept = _grid(lights, pts), _grid(edited, pts), _grid(lights, pts)
    assert kept.update(edited, keep_change=True) > 0
    change = kept.last_change
    assert change.mix.shape == (3, factors)
    # the grid itself: the same as without factors, to rounding
    plain = _grid(lights, pts)
    plain.update(edited)
    scale = np.abs(plain.nodes).max()
    assert np.abs(kept.nodes - plain.nodes).max() <= 1e-14 * scale
    rows = np.random.default_rng(2).permutation(len(pts))
    for kw, full_before, full_after in (
            (dict(transfer=T), before.radiance(pts, T, alb, method), after.radiance(pts, T, alb, method)),
            (dict(transfer=interleaved_transfer(T)), before.radiance(pts, T, alb, method),
             after.radiance(pts, T, alb, method)),
            (dict(normals=n), before.diffuse_radiance(pts, n, alb, method), after.diffuse_radiance(pts, n, alb, method))):
        out = np.full((len(pts), 3), np.nan)
        out[rows] = full_before
        ranges = np.array([[0, 700], [1203, 1990], [2500, 3001]])
        kept.shade_change(pts, alb, rows, out, ranges, method, change=change, **kw)
        inside = np.zeros(len(pts), bool)
        for a, b in ranges:
            inside[a:b] = True
        size = np.abs(full_after - full_before).max()
        assert size > 1e-3 * np.abs(full_after).max()            # the edit changed something
        assert np.abs(out[rows[inside]] - full_after[inside]).max() <= 1e-12 * np.abs(full_after).max()
        assert np.array_equal(out[rows[~inside]], full_before[~inside])   # nothing else written


def test_colour_factors_rebuild_every_radiance_bit_for_bit():
    rng = np.random.default_rng(3)
    c = rng.uniform(0, 3, (3, 3))
    rad = np.array([c[0], -c[0], c[1], 0 * c[0], -c[1], c[2], c[0]])
    fac, mix = colour_factors(rad)
    assert mix.shape == (3, 3)
    assert np.array_equal(fac[:, :3] @ mix.T, rad)
    assert set(np.unique(np.abs(fac))) <= {0.0, 1.0} and np.all((fac != 0).sum(axis=1) <= 1)
    fac, mix = colour_factors(rad[:2])                       # a moved light: one factor
    assert mix.shape == (3, 1) and np.array_equal(fac[:, :1] @ mix.T, rad[:2]) and not fac[:, 1:].any()
    four = np.concatenate([rad, [rng.uniform(0, 3, 3)]])     # four colours: the channels themselves
    fac, mix = colour_factors(four)
    assert np.array_equal(mix, np.eye(3)) and np.array_equal(fac, four)
    fac, mix = colour_factors(np.zeros((2, 3)))
    assert not fac.any() and mix.shape == (3, 1)


def test_interleaved_rows_shade_as_the_row_major_ones(scene):
    lights, pts, T, _, alb = scene
    grid = _grid(lights, pts)
    TL = interleaved_transfer(T)
    assert TL.shape == (376, 25, 8) and np.array_equal(TL[5, :, 3], T[43]) and not TL[-1, :, 1:].any()
    rows = np.arange(len(pts))
    a, b = np.zeros((len(pts), 3)), np.zeros((len(pts), 3))
    grid.shade_ranges(pts, alb, rows, a, np.array([[0, len(pts)]]), transfer=T)
    grid.shade_ranges(pts, alb, rows, b, np.array([[0, len(pts)]]), transfer=TL)
    assert np.array_equal(a, b)   # (no two rows repeat: the same path, the same bits)


def test_the_factored_evaluation_refuses_what_it_cannot_hold(scene):
    from shgrad_addon.core import _native
    lights, pts, _, _, _ = scene
    grid = _grid(lights, pts)
    K, S = grid.node_blocks.shape[0], grid.node_blocks.shape[2]
    nodes, fac = np.zeros((K, 8, S)), np.zeros((K, 4, S))
    two = LightSet.from_polygons(lights.vertices[:8], np.full(2, 4), np.array([[1.0, 0, 0], [0, 2.0, 0]]))
    with pytest.raises(ValueError, match="polygon 1 has radiance in channel 1"):
        _native.call("eval_nodes", two._handle, grid.node_positions(), 5, nodes, factor_nodes=fac, mix=np.ones((3, 1)))
    with pytest.raises(ValueError, match="not finite"):
        _native.call("eval_nodes", two._handle, grid.node_positions(), 5, nodes, factor_nodes=fac,
                     mix=np.array([[1.0, np.nan]] * 3))
    with pytest.raises(ValueError, match="both factor_nodes and mix"):
        _native.call("eval_nodes", two._handle, grid.node_positions(), 5, nodes, factor_nodes=fac)
    assert not nodes.any() and not fac.any()
    change = grid.last_change
    assert change is None
    with pytest.raises(ValueError, match="mix"):
        _native.call("interp_fused_change", _native.new_context(), grid.lo, grid.spacing, grid.node_slot, fac, 5,
                     pts, 1, np.ones((len(pts), 3)), np.zeros((len(pts), 3)), np.arange(len(pts)), None,
                     np.ones((3, 1)), normals=pts * 0 + [0, 0, 1.0], band_weights=np.ones(5))   # mix without ranges


@pytest.mark.parametrize("kind", ["move", "recolour"])
def test_the_change_added_to_float32_coefficients_is_the_new_coefficients(scene, kind):
    """interpolate_f32(change=...): old float32 texture + the change = the new coefficients,
    to the float32 rounding of each add; rows outside the ranges untouched."""
    lights, pts, _, _, _ = scene
    edited = _edited(lights, np.random.default_rng(4), kind)
    kept = _grid(lights, pts)
    nc, G = 25, len(pts)
    lay = dict(offset=3, point_stride=3 * nc + 2, chan_stride=nc, n_coeffs=nc)
    tex = np.full(3 + G * lay["point_stride"], -9.0, np.float32)
    kept.interpolate_f32(pts, tex, **lay)
    before = tex.copy()
    kept.update(edited, keep_change=True)
    ranges = np.array([[10, 900], [1500, 3001]])
    sumsq = np.zeros(G)
    kept.interpolate_f32(pts, tex, **lay, ranges=ranges, row_sumsq=sumsq, change=kept.last_change)
    want = kept.interpolate(pts)                                    # (G, nc, 3), float64
    view = tex[3:].reshape(G, -1)[:, :3 * nc].reshape(G, 3, nc)
    inside = np.zeros(G, bool)
    for a, b in ranges:
        inside[a:b] = True
    exact = np.transpose(want, (0, 2, 1))[inside]
    assert np.abs(view[inside] - exact).max() <= 4 * 2.0 ** -24 * np.abs(exact).max()
    assert np.array_equal(tex[3:].reshape(G, -1)[~inside], before[3:].reshape(G, -1)[~inside])
    assert np.allclose(sumsq[inside], np.square(view[inside].astype(np.float64)).sum(axis=(1, 2)), rtol=1e-12)


def test_transfer_rows_of_fewer_bands_contract_the_grids_first_coefficients(scene):
    """Rows of Nt*Nt < N*N coefficients shade as the same rows padded with zeros (bit for bit:
    the zero terms add nothing); widths that are no Nt*Nt are refused by name."""
    lights, pts, T, n, alb = scene
    grid = _grid(lights, pts)
    rows, whole = np.arange(len(pts)), np.array([[0, len(pts)]])
    short = np.ascontiguousarray(T[:, :9])
    padded = np.zeros_like(T)
    padded[:, :9] = short
    for a, b in ((short, padded), (interleaved_transfer(short), interleaved_transfer(padded))):
        x, y = np.zeros((len(pts), 3)), np.zeros((len(pts), 3))
        grid.shade_ranges(pts, alb, rows, x, whole, transfer=a)
        grid.shade_ranges(pts, alb, rows, y, whole, transfer=b)
        assert np.array_equal(x, y) and np.abs(x).max() > 0
    x, y = np.zeros((len(pts), 3)), np.zeros((len(pts), 3))
    grid.shade_ranges(pts, alb, rows, x, whole, normals=n, bands=3)
    from shgrad_addon.core.transfer import diffuse_transfer_vectors
    want = grid.radiance(pts, np.pad(diffuse_transfer_vectors(n, 3), ((0, 0), (0, 16))), alb)
    assert np.allclose(x, want, rtol=1e-12, atol=1e-14 * np.abs(want).max())
    with pytest.raises(ValueError, match="need Nt\\*Nt"):
        grid.shade_ranges(pts, alb, rows, y, whole, transfer=np.ascontiguousarray(T[:, :10]))


def test_a_glossy_raised_order_leaves_diffuse_shading_at_its_own():
    """Glossy receivers raise the grid's order; the diffuse (and shadowed) shading stays at the
    diffuse order: the bake's radiance equals the grid contracted with diffuse-order transfer
    (zero-padded to the grid's bands) plus the stiff corrections, unshadowed and shadowed."""
    from shgrad_addon.core import plan_scene
    from shgrad_addon.core.bake import PreviewBake, ShadowInputs
    from shgrad_addon.core.demo_scene import receiver_triangles, stained_glass
    from shgrad_addon.core.receivers import Receivers
    from shgrad_addon.core.transfer import diffuse_transfer_vectors
    demo = stained_glass(lights=60, receivers=20_000, seed=2)
    base = demo.receivers
    glossy = np.zeros(len(base), bool)
    glossy[-len(base) // 4:] = True   # a quarter of the vertices (on the spheres) glossy metal
    rec = Receivers.from_arrays(base.positions, base.normals, base.albedo, bsdf=np.where(glossy, 1, 0),
                                roughness=0.3, metallic=np.where(glossy, 0.9, 0.0))
    tris = receiver_triangles(demo)
    for shadows in (False, True):
        plan = plan_scene(demo.lights, rec, 0.01, shadows=shadows, occluder_triangles=len(tris) if shadows else 0,
                          verify_samples=0)
        nd, N = plan.diffuse_bands, plan.order
        assert plan.glossy_receivers and nd < N, (nd, N, plan.order_reason)
        assert f"diffuse shading stays at {nd}" in plan.order_reason
        extra = dict(shadows=ShadowInputs.from_receiver_mesh(rec, tris)) if shadows else {}
        bake = PreviewBake.build(plan, demo.lights, rec, **extra)
        got = bake.radiance()
        t = (bake.shadows.transfer[:, :nd * nd] if shadows else diffuse_transfer_vectors(rec.normals, nd))
        want = bake.grid.radiance(rec.positions, np.pad(t, ((0, 0), (0, N * N - nd * nd))), bake.diffuse_albedo,
                                  bake.method) + bake.corrections.correction
        assert np.abs(got - want).max() <= 1e-10 * np.abs(want).max()


@pytest.mark.parametrize("method", ["trilinear", "hermite"])
def test_a_change_added_in_float32_is_within_its_stated_bound(scene, method):
    """shade_change(accumulation="float32") (one factor, interleaved rows): every added value
    within F32_CHANGE_GAMMA x |albedo mix| x sum_l ||t_l|| B_l of the float64 add, B_l the
    change's per-band corner bound computed here from its node blocks; not bit for bit (the
    float32 lanes ran: points in cell order share cells eight at a time); rows outside the
    ranges untouched. Every ISA path."""
    from shgrad_addon.core import available_isas
    from shgrad_addon.core.grid_layout import F32_CHANGE_GAMMA, cell_of_points, flat_cell_index

    lights, pts, T, _, alb = scene
    edited = _edited(lights, np.random.default_rng(1), "move")
    kept = _grid(lights, pts)
    kept.update(edited, keep_change=True)
    change = kept.last_change
    assert change.mix.shape == (3, 1)
    cells = flat_cell_index(cell_of_points(pts, kept.lo, kept.spacing, kept.shape), kept.shape)
    order = np.argsort(cells, kind="stable")                  # cell order, as a bake gives them
    p, t, a = pts[order], T[order], alb[order]
    rows = np.random.default_rng(2).permutation(len(pts))
    ranges = np.array([[3, 700], [1203, 1990], [2500, 3001]])
    # the bound, from the change's factor channel: per node and band, |value_l| + sum h/3 |grad_l|
    nc, N = 25, 5
    band = np.repeat(np.arange(N), 2 * np.arange(N) + 1)
    blocks = change.nodes[:, :, :nc]                                            # (K, 4, nc)
    norms = np.sqrt(np.stack([np.square(blocks[:, :, band == l]).sum(axis=2) for l in range(N)], 2))   # (K, 4, N)
    node = norms[:, 0] if method == "trilinear" else norms[:, 0] + np.einsum("a,kal->kl", kept.spacing / 3, norms[:, 1:])
    B = node[kept.cell_corner_slots(cells[order])].max(axis=1)                  # (M, N)
    tl = np.sqrt(np.stack([np.square(t[:, band == l]).sum(axis=1) for l in range(N)], 1))   # (M, N)
    bound = F32_CHANGE_GAMMA * np.abs(a * change.mix[:, 0]) * (tl * B).sum(axis=1)[:, None]
    inside = np.zeros(len(pts), bool)
    for lo, hi in ranges:
        inside[lo:hi] = True
    for isa in available_isas():
        kept.isa = isa
        try:
            base = np.random.default_rng(3).normal(size=(len(pts), 3))
            f64, f32 = base.copy(), base.copy()
            kw = dict(transfer=interleaved_transfer(t), change=change)
            kept.shade_change(p, a, rows, f64, ranges, method, **kw)
            kept.shade_change(p, a, rows, f32, ranges, method, accumulation="float32", **kw)
        finally:
            kept.isa = None
        err = np.abs(f32[rows] - f64[rows])
        assert np.all(err <= bound + 4 * 2.0 ** -53 * np.abs(f64[rows])), isa
        assert err[inside].max() > 0, isa                    # the float32 lanes ran
        assert np.array_equal(f32[rows[~inside]], base[rows[~inside]]), isa
    with pytest.raises(Exception, match="accumulation"):
        kept.shade_change(p, a, rows, f32, ranges, method, accumulation="half", **kw)
