"""The glossy texture written natively (PreviewBake.glossy_coefficients_f32 through
SHGrid.interpolate_f32, shg_interp_coeffs_f32): the same texels as packing the float64
coefficients with glossy.pack_texture, for every order, ISA and method, across edits."""
from __future__ import annotations

import numpy as np
import pytest

from shgrad_addon.core import InvalidInputError, LightSet, available_isas, plan_scene
from shgrad_addon.core import glossy
from shgrad_addon.core.bake import PreviewBake
from shgrad_addon.core.receivers import Receivers


def _floor(n=16, size=4.0, **material):
    t = np.linspace(-size / 2, size / 2, n + 1)
    X, Y = np.meshgrid(t, t)
    pos = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    return Receivers.from_arrays(pos, np.tile([0, 0, 1.0], (len(pos), 1)), 0.8, **material)


def _light(z=0.15, s=0.3, L=10.0, dx=0.0):
    V = np.array([[-s, -s, z], [-s, s, z], [s, s, z], [s, -s, z]]) + [dx, 0, 0]
    return LightSet.from_polygons(V, [4], [[L, L, L]])


def _packed(bake, N):
    m = bake.glossy.material
    return glossy.pack_texture(bake.glossy_coefficients()[:, :N * N], m["roughness"], m["f0"], m["f90"], m["f0d"])


@pytest.fixture(scope="module", params=[5, 8])
def bake(request):
    # half metal, every other vertex diffuse: glossy rows are a subset, some stiff-corrected
    rec = _floor(bsdf=[1, 0] * (17 * 17 // 2) + [1], roughness=0.5, metallic=0.5)
    near = _light()
    plan = plan_scene(near, rec, 0.02, order=request.param)
    return PreviewBake.build(plan, near, rec)


def test_native_texture_is_the_packed_float64_coefficients(bake):
    """edit_tolerance 0 (nothing may be left out): float64 accumulation, every texel the
    packed float64 coefficient bit for bit; by default float32 accumulation, within its bound
    (and not bit for bit: the float32 pass was taken)."""
    assert len(bake.corrections.glossy_rows()) > 0
    bake.edit_tolerance = 0.0
    try:
        for N in range(1, bake.plan.order + 1):
            d = glossy.draw_inputs(bake, order=N)
            assert np.array_equal(d.texture, _packed(bake, N)), N
    finally:
        bake.edit_tolerance = None
    differs = False
    for N in range(1, bake.plan.order + 1):
        d, packed = glossy.draw_inputs(bake, order=N).texture, _packed(bake, N)
        lay = glossy.coefficient_layout(N)
        G, off, ps, cs = len(bake.glossy.index), lay["offset"], lay["point_stride"], lay["chan_stride"]
        coef = np.zeros(d.size, bool)
        idx = off + np.arange(G)[:, None, None] * ps + np.arange(3)[None, :, None] * cs + np.arange(N * N)
        coef[idx.ravel()] = True
        assert np.array_equal(d.reshape(-1)[~coef], packed.reshape(-1)[~coef])   # headers, padding
        err = np.linalg.norm(d.reshape(-1)[idx].astype(np.float64) - packed.reshape(-1)[idx], axis=2)   # (G, 3)
        assert np.all(err <= _float32_bound(bake, bake.glossy.positions, N * N)[:, None]), N
        differs |= bool(err.max() > 0)
    assert differs


def _float32_bound(bake, pts, n):
    """Per point: F32_ACCUMULATION_GAMMA x the largest over its cell's corners and channels of
    ||value|| + sum over axes spacing/3 ||d/d axis|| (first n coefficients), computed here from
    the grid's public blocks, plus one float32 rounding of the float64 value (a row written in
    float64 instead differs from the exact value by that)."""
    from shgrad_addon.core.grid_layout import F32_ACCUMULATION_GAMMA, cell_of_points, flat_cell_index

    grid = bake.grid
    val = np.linalg.norm(grid.values[:, :n], axis=1)                       # (K, 3)
    grad = np.linalg.norm(grid.gradients[:, :n], axis=1)                   # (K, 3, 3)
    node = (val + grad @ (grid.spacing / 3.0)).max(axis=1)
    cells = flat_cell_index(cell_of_points(pts, grid.lo, grid.spacing, grid.shape), grid.shape)
    corners = grid.cell_corner_slots(cells)
    exact = np.linalg.norm(grid.interpolate(pts, bake.method)[:, :n], axis=1).max(axis=1)
    return F32_ACCUMULATION_GAMMA * node[corners].max(axis=1) + 2.0 ** -24 * exact * 1.01 + 1e-30


@pytest.mark.parametrize("isa", available_isas())
@pytest.mark.parametrize("method", ["trilinear", "hermite", "hermite_fd"])
def test_float32_accumulation_is_within_its_bound(bake, isa, method):
    """interpolate_f32(accumulation="float32"): every ISA path within the stated bound of the
    float64 coefficients, and not bit for bit (trilinear and hermite); hermite_fd keeps the
    float64 pass (its cross terms are not copied): the same bits as the default."""
    grid, pts = bake.grid, bake.glossy.positions
    nc = bake.plan.order ** 2
    grid.isa = isa
    try:
        lay = dict(offset=0, point_stride=3 * nc, chan_stride=nc, n_coeffs=nc)
        f64 = grid.interpolate_f32(pts, np.zeros(len(pts) * 3 * nc, np.float32), **lay, method=method)
        f32 = grid.interpolate_f32(pts, np.zeros(len(pts) * 3 * nc, np.float32), **lay, method=method,
                                   accumulation="float32")
        if method == "hermite_fd":
            assert np.array_equal(f32, f64)
            return
        ref = np.transpose(grid.interpolate(pts, method), (0, 2, 1))          # (G, 3, nc) float64
        err = np.linalg.norm(f32.reshape(-1, 3, nc) - ref, axis=2)
        saved, bake.method = bake.method, method
        try:
            assert np.all(err <= _float32_bound(bake, pts, nc)[:, None])
        finally:
            bake.method = saved
        assert not np.array_equal(f32, f64)
    finally:
        grid.isa = None
    with pytest.raises(InvalidInputError, match="accumulation"):
        grid.interpolate_f32(pts, f32, **lay, accumulation="half")


@pytest.mark.parametrize("f32_rows_per_node", [16, 0])
def test_light_edits_rewrite_only_the_coefficients_of_the_reused_texture(bake, f32_rows_per_node, monkeypatch):
    """Within the edit bound after each edit; f32_rows_per_node 0: every incremental write (the
    changes added, the cells rewritten) accumulated in float32, its bound carried too."""
    from shgrad_addon.core import incremental

    monkeypatch.setattr(incremental, "F32_ROWS_PER_NODE", f32_rows_per_node)
    N = bake.plan.order
    d = glossy.draw_inputs(bake, order=N)
    lights = bake.lights
    for edit in (_light(dx=0.4), LightSet.from_polygons(np.vstack([_light(dx=0.4).vertices, _light(dx=-0.6).vertices]),
                                                        [4, 4], [[10.0] * 3] * 2), _light(dx=-0.6)):
        bake.update(edit)
        d2 = glossy.draw_inputs(bake, order=N, previous=d)
        assert d2.texture is d.texture and d2.table is d.table and d2.normals is d.normals
        _within_the_edit_bound(bake, d2.texture, _packed(bake, N))
        d = d2
    bake.update(lights)
    _within_the_edit_bound(bake, glossy.draw_inputs(bake, order=N, previous=d).texture, _packed(bake, N))


def _within_the_edit_bound(bake, texture, packed):
    """Every texel within edit_tolerance x the texture's RMS coefficient norm of a full write
    (rewritten cells equal it bit for bit; cells that had the edit's change added differ by
    its float32 rounding, bounded in what the incremental write leaves out)."""
    followed = bake.glossy.followed
    G = len(bake.glossy.index)
    bound = bake.incremental_tolerance * followed.rms(3 * G)
    assert np.abs(texture.astype(np.float64) - packed).max() <= bound * (1 + 1e-6)
    assert bake.glossy.last_write.skipped <= bake.incremental_tolerance * (1 + 1e-9)


def test_sparse_correction_matches_the_dense_one(bake):
    dense = bake.grid.interpolate(bake.glossy.positions, bake.method) + bake.corrections.glossy_correction
    np.testing.assert_allclose(bake.glossy_coefficients(), dense, rtol=0, atol=1e-12 * np.abs(dense).max())


@pytest.mark.parametrize("isa", available_isas())
@pytest.mark.parametrize("method", ["trilinear", "hermite", "hermite_fd"])
def test_interpolate_f32_is_interpolate_rounded_once(bake, isa, method):
    grid, pts = bake.grid, bake.glossy.positions
    grid.isa = isa
    try:
        ref = grid.interpolate(pts, method)
        nc = bake.plan.order ** 2
        for n, cs, ps in ((nc, nc, 3 * nc), (nc - 1, nc + 3, 3 * nc + 11), (1, 2, 7)):
            off = 5
            out = np.full(off + (len(pts) - 1) * ps + 2 * cs + n + 3, -7.0, np.float32)
            grid.interpolate_f32(pts, out, offset=off, point_stride=ps, chan_stride=cs, n_coeffs=n, method=method)
            idx = off + np.arange(len(pts))[:, None, None] * ps + np.arange(3)[None, :, None] * cs + np.arange(n)
            assert np.array_equal(out[idx], np.transpose(ref[:, :n], (0, 2, 1)).astype(np.float32))
            untouched = np.ones(len(out), bool)
            untouched[idx.ravel()] = False
            assert np.all(out[untouched] == -7.0)   # nothing else written
    finally:
        grid.isa = None


def test_interpolate_f32_refuses_bad_layouts(bake):
    grid, pts = bake.grid, bake.glossy.positions[:3]
    nc = bake.plan.order ** 2
    ok = dict(offset=0, point_stride=3 * nc, chan_stride=nc, n_coeffs=nc)
    out = np.zeros(9 * nc, np.float32)
    grid.interpolate_f32(pts, out, **ok)
    for bad in (dict(n_coeffs=nc + 1, chan_stride=nc + 1, point_stride=3 * nc + 3), dict(n_coeffs=0),
                dict(chan_stride=nc - 1), dict(point_stride=3 * nc - 1), dict(offset=1), dict(offset=-1)):
        with pytest.raises(InvalidInputError):
            grid.interpolate_f32(pts, out, **{**ok, **bad})
    with pytest.raises(InvalidInputError):
        grid.interpolate_f32(pts, np.zeros(9 * nc), **ok)                # float64
    with pytest.raises(InvalidInputError):
        grid.interpolate_f32(pts, np.zeros((3, 3 * nc), np.float32), **ok)   # not flat
    with pytest.raises(InvalidInputError):
        grid.interpolate_f32([[99.0, 0, 0]], out, **ok)                # outside the grid


def test_f32_coefficients_into_a_tight_buffer_with_the_last_row_corrected(bake):
    bake.edit_tolerance = 0.0   # (float64 accumulation: the packed coefficients bit for bit)
    try:
        _tight_buffer(bake)
    finally:
        bake.edit_tolerance = None


def _tight_buffer(bake):
    nc = bake.plan.order ** 2
    G = len(bake.glossy.index)
    ref = bake.glossy_coefficients().astype(np.float32)
    for last_corrected in (False, True):
        if last_corrected:   # make the last glossy row a corrected one (its own code path): a zero entry
            last = bake.glossy.index[G - 1:]
            bake.corrections.add(b"test: last row", last, np.zeros((1, 3)), np.zeros((1, nc, 3)))
            assert bake.corrections.glossy_rows()[-1] == G - 1
            rows = bake.corrections.glossy_rows()
            want = bake.grid.interpolate(bake.glossy.positions, bake.method)
            want[rows] += bake.corrections.glossy_correction[rows]
            want = want.astype(np.float32)
        else:
            want = ref
        ps, cs = 3 * nc + 2, nc
        out = np.full(3 + (G - 1) * ps + 3 * nc, np.nan, np.float32)   # ends right after the last value
        bake.glossy_coefficients_f32(out, offset=3, point_stride=ps, chan_stride=cs, n_coeffs=nc)
        idx = 3 + np.arange(G)[:, None, None] * ps + np.arange(3)[None, :, None] * cs + np.arange(nc)
        assert np.array_equal(out[idx], np.transpose(want, (0, 2, 1)))
    assert bake.corrections.drop_latest(b"test: last row")


@pytest.mark.parametrize("isa", available_isas())
def test_interpolate_f32_adds_the_listed_rows_addends_before_its_one_rounding(bake, isa):
    grid, pts = bake.grid, bake.glossy.positions
    nc = bake.plan.order ** 2
    rng = np.random.default_rng(3)
    addend = rng.normal(size=(len(pts), nc, 3)) * 1e-3
    rows = np.sort(rng.choice(len(pts), size=len(pts) // 5, replace=False)).astype(np.int64)
    rows = np.unique(np.r_[0, rows, len(pts) - 1])       # the first and last points too
    grid.isa = isa
    try:
        want = grid.interpolate(pts, bake.method)
        want[rows] += addend[rows]
        out = np.zeros(len(pts) * 3 * nc, np.float32)
        grid.interpolate_f32(pts, out, offset=0, point_stride=3 * nc, chan_stride=nc, n_coeffs=nc,
                             method=bake.method, add_rows=rows, addend=addend)
        assert np.array_equal(out.reshape(-1, 3, nc), np.transpose(want, (0, 2, 1)).astype(np.float32))
    finally:
        grid.isa = None
    ok = dict(offset=0, point_stride=3 * nc, chan_stride=nc, n_coeffs=nc)
    for bad_rows in (rows[::-1].copy(), np.array([0, 0], np.int64), np.array([len(pts)], np.int64),
                     np.array([-1], np.int64)):
        with pytest.raises(InvalidInputError, match="add_rows"):
            grid.interpolate_f32(pts, out, **ok, add_rows=bad_rows, addend=addend)
    with pytest.raises(InvalidInputError, match="addend"):
        grid.interpolate_f32(pts, out, **ok, add_rows=rows, addend=addend[:-1])


def test_a_texture_too_large_for_the_gpu_is_refused_with_the_numbers():
    from shgrad_addon.core import InvalidInputError

    per = glossy.texels_per_vertex(8)
    most = glossy.MAX_TEXTURE_ROWS * glossy.TEXTURE_WIDTH // per
    assert glossy.texture_shape(most, 8)[0] <= glossy.MAX_TEXTURE_ROWS
    with pytest.raises(InvalidInputError, match=f"at most {most} glossy vertices"):
        glossy.texture_shape(most + glossy.TEXTURE_WIDTH, 8)
