"""Incremental shading of light edits (PreviewBake.radiance(out, incremental=True)):
after any sequence of edits every vertex is within edit_tolerance x RMS of a full
shade of the same grid (the full shade is the reference: the whole-array native
call, the path every earlier test holds to its oracles); the per-cell bound it
rests on holds against the interpolation itself; the range shading gives the
whole call's bits and touches nothing else; and the fallbacks (another buffer,
edit_tolerance 0, a rebuild) shade everything."""
from __future__ import annotations

import numpy as np
import pytest

from shgrad_addon.core import LightSet, plan_scene
from shgrad_addon.core.bake import PreviewBake, ShadowInputs
from shgrad_addon.core.demo_scene import receiver_triangles, stained_glass
from shgrad_addon.core.grid import SHGrid


@pytest.fixture(scope="module")
def demo():
    return stained_glass(lights=160, receivers=40_000, seed=3)


def _bake(demo, shadows=False, **kw):
    rec = demo.receivers
    tris = receiver_triangles(demo)
    plan = plan_scene(demo.lights, rec, 0.01, shadows=shadows, occluder_triangles=len(tris) if shadows else 0,
                      verify_samples=0)
    extra = dict(shadows=ShadowInputs.from_receiver_mesh(rec, tris)) if shadows else {}
    bake = PreviewBake.build(plan, demo.lights, rec, **extra)
    for k, v in kw.items():
        setattr(bake, k, v)
    return bake


def _edits(lights: LightSet, rng, count):
    """Light edits as an artist makes them: small drags, big jumps, recolours, a light
    added and one deleted."""
    starts = np.r_[0, np.cumsum(lights.counts)]
    for k in range(count):
        i = int(rng.integers(len(lights)))
        v, rad = lights.vertices.copy(), lights.radiance.copy()
        kind = k % 5
        if kind in (0, 1):
            v[starts[i]:starts[i + 1]] += rng.normal(0, 0.03, 3)        # a drag step
        elif kind == 2:
            v[starts[i]:starts[i + 1]] += rng.normal(0, 0.6, 3)         # a jump
        elif kind == 3:
            rad[i] *= rng.uniform(0.2, 3.0, 3)                          # a recolour
        lights = LightSet.from_polygons(v, lights.counts, rad, lights.two_sided)
        if kind == 4 and k % 10 == 4:   # delete one light, then (next time round) add a copy back
            keep = np.r_[0:i, i + 1:len(lights)]
            lights = lights.subset(keep)
            starts = np.r_[0, np.cumsum(lights.counts)]
        elif kind == 4:
            lights = LightSet.concatenate(lights, lights.subset([i]).scaled(0.5))
            starts = np.r_[0, np.cumsum(lights.counts)]
        yield lights


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


@pytest.mark.parametrize("shadows, f32_rows_per_node", [(False, 16), (True, 16), (True, 0)],
                         ids=["unshadowed", "shadowed", "shadowed-float32-adds"])
def test_every_vertex_stays_within_the_edit_tolerance_of_a_full_shade(demo, shadows, f32_rows_per_node,
                                                                      monkeypatch):
    """f32_rows_per_node 0: every add of one light's change to shadowed rows runs in float32
    lanes (its error carried in the bound), not only the large ones."""
    from shgrad_addon.core import incremental

    monkeypatch.setattr(incremental, "F32_ROWS_PER_NODE", f32_rows_per_node)
    bake = _bake(demo, shadows)
    assert bake.shadowed == shadows
    tol = bake.incremental_tolerance
    assert tol == pytest.approx(bake.plan.tolerance / 4)
    live = bake.radiance()
    reference = _bake(demo, shadows)   # the same plan and grid, shaded in full at every step
    skipped_some = partial = added = 0
    worst = 0.0
    for lights in _edits(demo.lights, np.random.default_rng(7), 40):
        bake.update(lights)
        reference.update(lights)
        bake.radiance(live, incremental=True)
        full = reference.radiance()
        report = bake.last_shade   # (full when most cells changed: then it is the whole-array pass)
        if report.full:
            assert report.vertices == len(live) and report.skipped == 0 and report.added == 0
        else:
            assert 0 <= report.added and report.vertices >= 0 and report.cells <= 2 * len(bake.cells.keys)
        err = np.abs(live - full).max() / _rms(full)
        assert err <= tol * (1 + 1e-9), (err, tol, report)
        assert 0 <= report.skipped <= tol * (1 + 1e-9)
        assert err <= report.skipped * (1 + 1e-6) + 1e-12, (err, report)   # the report bounds what it left
        worst = max(worst, err)
        skipped_some += report.touched < len(live)
        partial += 0 < report.touched < len(live)
        added += report.added > 0
    # the bound is not vacuous: edits skip work, and what they leave is of the bound's size
    assert skipped_some >= 10 and partial >= 5, (skipped_some, partial)
    assert added >= 3, added   # and some cells took an edit's change added, not recomputed
    assert worst > 0.05 * tol, worst


def test_the_cell_bound_holds_against_the_interpolation_and_is_not_loose(demo):
    """change_bound_per_cell against the interpolated change at random points of every cell."""
    bake = _bake(demo)
    grid = bake.grid
    rng = np.random.default_rng(2)
    starts = np.r_[0, np.cumsum(demo.lights.counts)]
    cells = bake.cells.keys
    corners = grid.cell_corner_slots(cells)
    last = np.array(grid.shape) - 2
    idx = np.stack(np.unravel_index(cells, tuple(last + 1)), 1)
    ratios = []
    for method in ("trilinear", "hermite"):
        for i in rng.choice(len(demo.lights), 4, replace=False):
            v = demo.lights.vertices.copy()
            v[starts[i]:starts[i + 1]] += rng.normal(0, 0.2, 3)
            moved = LightSet.from_polygons(v, demo.lights.counts, demo.lights.radiance, demo.lights.two_sided)
            g = SHGrid(grid.lo, grid.spacing, grid.shape, grid.order, grid.node_slot, grid.node_index,
                       grid.node_blocks.copy(), grid.lights)
            pts = grid.lo + (idx[:, None, :] + rng.uniform(0, 1, (len(cells), 16, 3))) * grid.spacing
            pts = pts.reshape(-1, 3)
            before = g.interpolate(pts, method)
            nodes_before = g.node_blocks[:, :4].copy()
            N = g.order
            change = np.zeros((g.node_blocks.shape[0], 4, 3, N))
            g.update(moved, change=change)
            nc = N * N   # the kernel's norms are those of the nodes' own change, band by band
            band = np.repeat(np.arange(N), 2 * np.arange(N) + 1)
            diff = (g.node_blocks[:, :4] - nodes_before)[:, :, :3 * nc].reshape(-1, 4, 3, nc)
            want = np.sqrt(np.stack([np.square(diff[..., band == l]).sum(-1) for l in range(N)], -1))
            assert np.allclose(change, want, rtol=1e-9, atol=1e-12 * change.max())
            after = g.interpolate(pts, method)
            assert not g.node_blocks[:, :4, 3 * g.order ** 2:].any()   # the padding stays zero
            moved_by = (after - before).reshape(len(cells), 16, nc, 3)
            actual = np.sqrt(np.stack([np.square(moved_by[:, :, band == l]).sum(2) for l in range(N)], -1))
            actual = actual.max(axis=1)                                   # (C, 3, N)
            bound = g.change_bound_per_cell(change, corners, method)
            assert np.all(actual <= bound * (1 + 1e-9) + 1e-300), method
            big = bound > 1e-3 * bound.max()
            ratios.append(float((actual[big] / bound[big]).max()))
    assert min(ratios) > 0.3, ratios   # somewhere the bound is within ~3x of the truth
    assert np.all(np.isinf(grid.change_bound_per_cell(np.zeros((len(grid.node_index), 4, 3, grid.order)),
                                                      corners, "hermite_fd")))


@pytest.mark.parametrize("shadows", [False, True], ids=["normals", "transfer"])
def test_range_shading_gives_the_whole_calls_bits_and_writes_nothing_else(demo, shadows):
    bake = _bake(demo, shadows)
    full = bake.radiance().copy()
    out = np.full_like(full, np.nan)
    C = len(bake.cells.keys)
    # runs of whole cells, as an incremental shade makes them: many, over chunk and lane boundaries
    chosen = np.flatnonzero(np.random.default_rng(4).random(C) < 0.4)
    ranges = np.stack([bake.cells.start[chosen], bake.cells.end[chosen]], 1)
    assert any(a // 512 != (b - 1) // 512 for a, b in ranges) and any(a % 8 for a, _ in ranges)
    kind = (dict(transfer=bake.shadows.sorted) if shadows else dict(normals=bake.cells.normals))
    bake.grid.shade_ranges(bake.cells.positions, bake.cells.albedo, bake.cells.order, out, ranges, bake.method,
                           **kind)
    rows = np.concatenate([bake.cells.order[a:b] for a, b in ranges])
    corrected = np.isin(rows, bake.corrections.rows())
    got, want = out[rows], full[rows] - bake.corrections.correction[rows]
    assert np.array_equal(got[~corrected], full[rows][~corrected])        # bit for bit
    assert np.allclose(got[corrected], want[corrected], rtol=1e-12, atol=1e-15)
    others = np.ones(len(full), bool)
    others[rows] = False
    assert np.all(np.isnan(out[others]))


def test_bad_ranges_are_refused_by_name(demo):
    bake = _bake(demo)
    out = np.zeros((len(bake.receivers), 3))
    M = len(out)
    for bad in ([[5, 3]], [[0, 10], [5, 20]], [[0, M + 1]], [[-1, 4]]):
        with pytest.raises(ValueError, match="point range"):
            bake.grid.shade_ranges(bake.cells.positions, bake.cells.albedo, bake.cells.order, out, np.array(bad),
                                   bake.method, normals=bake.cells.normals)
    assert not out.any()
    bake.grid.shade_ranges(bake.cells.positions, bake.cells.albedo, bake.cells.order, out,
                           np.zeros((0, 2), np.int64), bake.method, normals=bake.cells.normals)
    assert not out.any()


def test_what_falls_back_to_a_full_shade(demo):
    bake = _bake(demo)
    live = bake.radiance()
    moved = next(_edits(demo.lights, np.random.default_rng(1), 1))
    bake.update(moved)
    other = bake.radiance(np.empty_like(live), incremental=True)     # not the array it shaded last
    assert bake.last_shade.full
    bake.update(demo.lights)
    bake.radiance(other, incremental=True)          # `other` is now the one followed
    assert not bake.last_shade.full
    bake.rebuild()
    bake.radiance(other, incremental=True)
    assert bake.last_shade.full
    exact = _bake(demo, edit_tolerance=0.0)
    out = exact.radiance()
    exact.update(moved)
    exact.radiance(out, incremental=True)
    assert exact.last_shade.full
    assert np.array_equal(out, _full(demo, moved))
    with pytest.raises(Exception, match="edit_tolerance"):
        _bake(demo, edit_tolerance=-1.0).radiance()
    # a caller that drops its array stops the bookkeeping; the next shade is a full one
    dropped = _bake(demo)
    dropped.radiance()
    dropped.update(moved)
    assert dropped.followed is None
    again = dropped.radiance(np.empty((len(dropped.receivers), 3)), incremental=True)
    assert dropped.last_shade.full and np.array_equal(again, _full(demo, moved))


def _full(demo, lights):
    b = _bake(demo)
    b.update(lights)
    return b.radiance()


def test_the_glossy_texture_follows_edits_within_the_edit_tolerance(demo):
    """The glossy coefficient texture, rewritten incrementally through draw_inputs(previous=...),
    against a second bake's texture written in full at every edit."""
    from shgrad_addon.core import glossy
    from shgrad_addon.core.receivers import Receivers
    r = demo.receivers
    floor = demo.floor_resolution ** 2
    bsdf = np.r_[np.zeros(floor, np.int8), np.ones(len(r) - floor, np.int8)]     # the spheres are metal
    rec = Receivers.from_arrays(r.positions, r.normals, r.albedo, bsdf=bsdf, roughness=0.45, metallic=1.0)
    plan = plan_scene(demo.lights, rec, 0.01, verify_samples=0)
    live, ref = PreviewBake.build(plan, demo.lights, rec), PreviewBake.build(plan, demo.lights, rec)
    N = glossy.draw_inputs(live).order
    layout = glossy.coefficient_layout(N)
    G = len(live.glossy.index)
    view = lambda d: np.lib.stride_tricks.as_strided(   # noqa: E731  (G, 3, n) coefficients of a texture
        d.texture.reshape(-1)[layout["offset"]:], (G, 3, layout["n_coeffs"]),
        (4 * layout["point_stride"], 4 * layout["chan_stride"], 4)).astype(np.float64)
    d = glossy.draw_inputs(live)
    assert live.glossy.last_write.full
    tol, partial = live.incremental_tolerance, 0
    for lights in _edits(demo.lights, np.random.default_rng(5), 25):
        live.update(lights)
        ref.update(lights)
        d = glossy.draw_inputs(live, previous=d)
        want = view(glossy.draw_inputs(ref))
        report = live.glossy.last_write
        assert not report.full
        partial += 0 < report.touched < G   # (rows rewritten, or with the change added)
        rms = np.sqrt(np.mean(np.square(want).sum(axis=2)))
        err = np.sqrt(np.square(view(d) - want).sum(axis=2)).max()
        assert err <= tol * rms * (1 + 1e-9) + 1e-6 * np.abs(want).max(), (err / rms, tol, report)
    assert partial >= 5, partial


def test_float32_range_writes_match_the_whole_write_and_report_their_norms(demo):
    bake = _bake(demo)
    G = len(bake.receivers)
    pts = bake.cells.positions
    nc = bake.plan.order ** 2
    layout = dict(offset=5, point_stride=3 * nc + 7, chan_stride=nc + 1, n_coeffs=nc)
    size = layout["offset"] + G * layout["point_stride"]
    whole = bake.grid.interpolate_f32(pts, np.zeros(size, np.float32), **layout, method=bake.method)
    part, sq = np.full(size, np.nan, np.float32), np.full(G, -1.0)
    ranges = np.array([[0, 10], [500, 1700], [G - 3, G]])
    bake.grid.interpolate_f32(pts, part, **layout, method=bake.method, ranges=ranges, row_sumsq=sq)
    written = np.zeros(G, bool)
    for a, b in ranges:
        written[a:b] = True
    view = lambda t: np.lib.stride_tricks.as_strided(   # noqa: E731
        t[layout["offset"]:], (G, 3, nc), (4 * layout["point_stride"], 4 * layout["chan_stride"], 4))
    assert np.array_equal(view(part)[written], view(whole)[written])
    assert np.all(np.isnan(view(part)[~written]))
    want = np.square(view(whole)[written].astype(np.float64)).sum(axis=(1, 2))
    assert np.allclose(sq[written], want, rtol=1e-12) and np.all(sq[~written] == -1.0)
