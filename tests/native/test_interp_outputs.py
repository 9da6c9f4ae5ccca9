"""Grid sampling through the one entry point (shg_interp_sample), one output kind at a time:
interp_coeffs, interp_fused, interp_fused_change, interp_coeffs_f32, interp_coeffs_f32_change.
Every kind gives the same bits on every SIMD path with fused multiply-adds (avx2, avx512; the
scalar path's multiply-adds are unfused, so it agrees to rounding), for any thread count, and
from a Context reused across calls of every kind as from a fresh one."""
from __future__ import annotations

import numpy as np
import pytest
import shgrad_native as native

from shgrad_addon.core import LightSet, SHGrid, available_isas
from shgrad_addon.core.grid_layout import F32_ACCUMULATION_GAMMA, F32_CHANGE_GAMMA, METHODS, cell_of_points, diffuse_band_weights, flat_cell_index, interleaved_transfer
from shgrad_addon.core.transfer import diffuse_transfer_vectors

FMA_PATHS = [isa for isa in available_isas() if isa != "scalar"]
N = 4
NC = N * N


def _f32_copy(nodes, values):
    """The float32 copy of blocks 0..3 the float32 accumulation reads (shg_grid_desc.nodes_f32)."""
    K, B = nodes.shape[0], min(nodes.shape[1], 4)
    out = np.zeros((K, B, -(-values // 16) * 16), np.float32)
    out[:, :, :values] = nodes[:, :B, :values]
    return out


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(11)
    P = 5
    quads = [rng.uniform([-2, -2, 2.0], [2, 2, 3.0]) + np.array([[0, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0], [0, 0.5, 0]])
             for _ in range(P)]
    V, counts, rad = np.concatenate(quads), np.full(P, 4), rng.uniform(0.2, 1, (P, 3))
    lights = LightSet.from_polygons(V, counts, rad, np.ones(P, bool))
    lo, hi, shape = np.array([-2.0, -2, 0]), np.array([2.0, 2, 1.5]), (7, 7, 4)
    M = 2100   # several chunks of 512 points: the thread count matters
    pts = rng.uniform(lo, hi, (M, 3))
    cells = flat_cell_index(cell_of_points(pts, lo, (hi - lo) / (np.array(shape) - 1), shape), shape)
    pts = np.ascontiguousarray(pts[np.argsort(cells, kind="stable")])   # cell order, as a bake shades
    grid = SHGrid.build(lights, lo, hi, shape, N, receivers=pts)
    nodes = grid.nodes                                                    # (K, 8, S), cross terms made
    changes = {}
    moved = V.copy()
    moved[4:8] += [0.2, -0.1, 0.05]
    recoloured = rad.copy()
    recoloured[2] *= [0.5, 1.0, 2.0]
    for name, edited in (("one factor", LightSet.from_polygons(moved, counts, rad, np.ones(P, bool))),
                         ("two factors", LightSet.from_polygons(V, counts, recoloured, np.ones(P, bool)))):
        g = SHGrid.build(lights, lo, hi, shape, N, receivers=pts)
        g.update(edited, keep_change=True)
        changes[name] = (g.last_change.nodes.copy(), g.last_change.mix.copy())
    T = diffuse_transfer_vectors(rng.normal(size=(M, 3)), N)
    T[200:400] = T[200]                                                  # a flat receiver: shared rows
    nrm = rng.normal(size=(M, 3))
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    nrm[600:900] = nrm[600]
    return dict(grid=grid, nodes=nodes, changes=changes, pts=pts, M=M, T=T, TL=interleaved_transfer(T),
                T2=np.ascontiguousarray(T[:, :4]), nrm=nrm, bw=diffuse_band_weights(N),
                alb=rng.uniform(0, 1, (M, 3)), perm=rng.permutation(M).astype(np.int64),
                ranges=np.array([[0, 512], [700, 1300], [1600, 2100]], np.int64),
                add_rows=np.sort(rng.choice(M, 250, replace=False)).astype(np.int64),
                addend=rng.normal(size=(M, NC, 3)) * 1e-3, base=rng.normal(size=(M, 3)))


def _grid_args(s, nodes, method):
    g = s["grid"]
    return (g.lo, g.spacing, g.node_slot, nodes, N, s["pts"], METHODS[method])


# Each case: (kind, variant) -> a function (ctx, scene, method) -> the arrays it wrote, from
# outputs filled afresh with the same values each time.
def _coeffs(ctx, s, method):
    out = np.full((s["M"], NC, 3), -3.0)
    native.interp_coeffs(ctx, *_grid_args(s, s["nodes"], method), out)
    return [out]


def _fused(variant):
    def run(ctx, s, method):
        out = s["base"].copy()
        kw = dict(transfer=s["T"])
        if variant == "interleaved rows":
            kw = dict(transfer=s["TL"])
        elif variant == "normals":
            kw = dict(normals=s["nrm"], band_weights=s["bw"])
        elif variant == "fewer bands, rows, accumulated":
            kw = dict(transfer=s["T2"], rows=s["perm"], accumulate=True)
        elif variant == "ranges":
            kw = dict(transfer=s["T"], rows=s["perm"], ranges=s["ranges"])
        native.interp_fused(ctx, *_grid_args(s, s["nodes"], method), s["alb"], out, **kw)
        return [out]
    return run


def _fused_change(variant):
    def run(ctx, s, method):
        nodes, mix = s["changes"]["two factors" if variant == "two factors" else "one factor"]
        out = s["base"].copy()
        kw = dict(normals=s["nrm"], band_weights=s["bw"]) if variant == "normals" else dict(transfer=s["TL"])
        if variant == "float32 lanes":
            kw["nodes_f32"] = _f32_copy(nodes, NC)
        native.interp_fused_change(ctx, *_grid_args(s, nodes, method), s["alb"], out, s["perm"], s["ranges"], mix,
                                   **kw)
        return [out]
    return run


LAYOUT = dict(offset=3, point_stride=3 * NC + 5, chan_stride=NC + 1, n_coeffs=NC - 3)


def _flat_out(s, fill):
    return np.full(3 + s["M"] * LAYOUT["point_stride"], fill, np.float32)


def _coeffs_f32(variant):
    def run(ctx, s, method):
        out, sq = _flat_out(s, -9.0), np.full(s["M"], -1.0)
        kw = {}
        if variant == "addend, ranges, row sums":
            kw = dict(add_rows=s["add_rows"], addend=s["addend"], ranges=s["ranges"], row_sumsq=sq)
        elif variant == "float32 accumulation" and method != "hermite_fd":
            kw = dict(nodes_f32=_f32_copy(s["nodes"], 3 * NC), row_sumsq=sq)
        native.interp_coeffs_f32(ctx, *_grid_args(s, s["nodes"], method), out, *LAYOUT.values(), **kw)
        return [out, sq]
    return run


def _coeffs_f32_change(variant):
    def run(ctx, s, method):
        nodes, mix = s["changes"]["two factors" if variant == "two factors" else "one factor"]
        out, sq = _flat_out(s, 0.5), np.full(s["M"], -1.0)
        kw = dict(ranges=s["ranges"], row_sumsq=sq)
        if variant == "float32 accumulation":
            kw["nodes_f32"] = _f32_copy(nodes, NC)
        native.interp_coeffs_f32_change(ctx, *_grid_args(s, nodes, method), out, *LAYOUT.values(), mix, **kw)
        return [out, sq]
    return run


CASES = {
    ("coeffs", "float64"): _coeffs,
    **{("fused", v): _fused(v) for v in ("rows", "interleaved rows", "normals", "fewer bands, rows, accumulated",
                                          "ranges")},
    **{("fused_change", v): _fused_change(v) for v in ("interleaved rows", "normals", "two factors",
                                                        "float32 lanes")},
    **{("coeffs_f32", v): _coeffs_f32(v) for v in ("plain", "addend, ranges, row sums", "float32 accumulation")},
    **{("coeffs_f32_change", v): _coeffs_f32_change(v) for v in ("one factor", "two factors",
                                                                  "float32 accumulation")},
}
METHODS_OF = {k: (("trilinear", "hermite") if k[0].endswith("change") else ("trilinear", "hermite", "hermite_fd"))
              for k in CASES}
PARAMS = [(k, m) for k in CASES for m in METHODS_OF[k]]
IDS = [f"{k[0]}-{k[1]}-{m}" for k, m in PARAMS]


def _tolerance(case, arrays):
    """How far the scalar path (unfused multiply-adds) may be from the fused ones: float64
    rounding on float64 outputs, one float32 rounding flipped on float32 ones, and the stated
    float32 accumulation bounds (at most, relative to the output's scale) where they accumulate."""
    kind, variant = case
    scale = max(float(np.abs(a).max()) for a in arrays)
    if variant in ("float32 accumulation", "float32 lanes"):
        gamma = F32_CHANGE_GAMMA if kind == "fused_change" else F32_ACCUMULATION_GAMMA
        return 4 * gamma * scale
    return (4e-7 if kind.startswith("coeffs_f32") else 1e-13) * scale


@pytest.mark.parametrize("case, method", PARAMS, ids=IDS)
def test_every_output_kind_gives_the_same_bits_on_every_path_with_fused_multiply_adds(scene, case, method):
    run = CASES[case]
    got = {isa: run(native.Context(threads=2, isa=isa), scene, method) for isa in available_isas()}
    if FMA_PATHS:
        ref = got[FMA_PATHS[0]]
        for isa in FMA_PATHS[1:]:
            if case == ("fused_change", "float32 lanes"):
                # lane groups as wide as the path's float32 vector (shgrad.h): within the bound
                for a, b in zip(got[isa], ref):
                    np.testing.assert_allclose(a, b, rtol=0, atol=_tolerance(case, ref))
                continue
            for a, b in zip(got[isa], ref):
                assert a.tobytes() == b.tobytes(), f"{isa} differs from {FMA_PATHS[0]}"
    if "scalar" in got and FMA_PATHS:
        for a, b in zip(got["scalar"], got[FMA_PATHS[0]]):
            np.testing.assert_allclose(a, b, rtol=0, atol=_tolerance(case, got[FMA_PATHS[0]]))


@pytest.mark.parametrize("isa", available_isas())
def test_a_reused_context_gives_the_bits_of_a_fresh_one_for_every_kind_and_thread_count(scene, isa):
    fresh = {(case, m): CASES[case](native.Context(threads=2, isa=isa), scene, m) for case, m in PARAMS}
    # one context through every kind, twice, in two orders (its scratch grows and is reused
    # across kinds of different sizes), then other thread counts
    kept = native.Context(threads=2, isa=isa)
    for order in (PARAMS, PARAMS[::-1]):
        for case, m in order:
            for a, b in zip(CASES[case](kept, scene, m), fresh[(case, m)]):
                assert a.tobytes() == b.tobytes(), f"reused context differs: {case} {m}"
    for threads in (1, 3):
        ctx = native.Context(threads=threads, isa=isa)
        for case, m in PARAMS:
            for a, b in zip(CASES[case](ctx, scene, m), fresh[(case, m)]):
                assert a.tobytes() == b.tobytes(), f"{threads} threads differ: {case} {m}"


def test_a_context_says_its_path_and_refuses_an_unknown_one():
    for isa in available_isas():
        ctx = native.Context(threads=3, isa=isa)
        assert (ctx.isa, ctx.threads) == (isa, 3)
    assert native.Context().isa == native.default_isa()
    with pytest.raises(ValueError, match="isa 'sse9' is unknown"):
        native.Context(isa="sse9")
    with pytest.raises(TypeError, match="isa must be None or one of"):
        native.Context(isa=3)


def test_a_job_is_the_call_s_own_and_a_cancel_does_not_stick_to_the_context(scene):
    ctx = native.Context(threads=2)
    job = native.Job()
    want = _coeffs(native.Context(threads=2), scene, "hermite")[0]
    out = np.zeros_like(want)
    native.interp_coeffs(ctx, *_grid_args(scene, scene["nodes"], "hermite"), out, job=job)
    assert np.array_equal(out, want) and job.progress == job.total == scene["M"]
    job.cancel()
    with pytest.raises(native.Cancelled):
        native.interp_coeffs(ctx, *_grid_args(scene, scene["nodes"], "hermite"), out, job=job)
    out[:] = 0.0
    native.interp_coeffs(ctx, *_grid_args(scene, scene["nodes"], "hermite"), out)   # no job now
    assert np.array_equal(out, want)


def _bad_calls(s):
    """(call, exception, message): each kind's arguments refused by name, before any work."""
    g = _grid_args(s, s["nodes"], "hermite")
    ctx, M = native.Context(), s["M"]
    nodes1, mix1 = s["changes"]["one factor"]
    c = _grid_args(s, nodes1, "hermite")
    rad = np.zeros((M, 3))
    flat = _flat_out(s, 0.0)
    return [
        (lambda: native.interp_coeffs(None, *g, np.zeros((M, NC, 3))), TypeError, "ctx must be a shgrad_native.Context"),
        (lambda: native.interp_coeffs(ctx, *g, np.zeros((M, NC, 2))), ValueError, "coeffs has extent 2 along axis 2"),
        (lambda: native.interp_fused(ctx, *g, s["alb"], rad, transfer=s["T"], normals=s["nrm"],
                                     band_weights=s["bw"]), ValueError, "give transfer, or normals and band_weights"),
        (lambda: native.interp_fused(ctx, *g, s["alb"], rad, normals=s["nrm"]), ValueError,
         "give transfer, or normals and band_weights"),
        (lambda: native.interp_fused(ctx, *g, s["alb"], rad, transfer=np.ascontiguousarray(s["T"][:, :10])),
         ValueError, r"need Nt\*Nt"),
        (lambda: native.interp_fused(ctx, *g, s["alb"], rad, transfer=s["T"], rows=s["perm"][:-1]), ValueError,
         "rows has extent"),
        (lambda: native.interp_fused(ctx, *g, s["alb"], rad, transfer=s["T"], ranges=np.array([[5, 3]])),
         ValueError, "point range 0"),
        (lambda: native.interp_fused(ctx, *g, s["alb"], rad, normals=s["nrm"] * 2, band_weights=s["bw"]),
         ValueError, r"normals\[0\].*not a unit vector"),
        (lambda: native.interp_fused_change(ctx, *c, s["alb"], rad, s["perm"], None, mix1, transfer=s["TL"]),
         ValueError, "ranges is None"),
        (lambda: native.interp_fused_change(ctx, *c, s["alb"], rad, s["perm"], s["ranges"], np.ones((3, 4)),
                                            transfer=s["TL"]), ValueError, r"mix must have shape \(3, 1..3\)"),
        (lambda: native.interp_fused_change(ctx, *c, s["alb"], rad, s["perm"], s["ranges"], mix1 * np.nan,
                                            transfer=s["TL"]), ValueError, r"mix\[0\]\[0\] = nan is not finite"),
        (lambda: native.interp_coeffs_f32(ctx, *g, flat, 3, 3 * NC + 5, NC + 1, NC + 1), ValueError, "n_coeffs"),
        (lambda: native.interp_coeffs_f32(ctx, *g, flat, 3, 3 * NC + 5, NC + 1, NC, add_rows=s["add_rows"]),
         ValueError, "give both add_rows and addend"),
        (lambda: native.interp_coeffs_f32(ctx, *g, flat, 3, 3 * NC + 5, NC + 1, NC, add_rows=s["add_rows"][::-1].copy(),
                                          addend=s["addend"]), ValueError, "add_rows"),
        (lambda: native.interp_coeffs_f32(ctx, *g, flat[:100], 3, 3 * NC + 5, NC + 1, NC), ValueError,
         "out holds 100 floats"),
        (lambda: native.interp_coeffs_f32(ctx, *g, flat, 3, 3 * NC + 5, NC + 1, NC,
                                          nodes_f32=np.zeros((2, 4, 16), np.float32)), ValueError, "nodes_f32 has extent"),
        (lambda: native.interp_coeffs_f32_change(ctx, *c, flat, 3, 3 * NC + 5, NC + 1, NC, None), TypeError, "mix"),
        (lambda: native.interp_coeffs(ctx, *g[:-1], 7, np.zeros((M, NC, 3))),
         ValueError, "unknown interpolation method 7"),
    ]


def test_each_kind_refuses_bad_arguments_naming_them(scene):
    for call, exc, message in _bad_calls(scene):
        with pytest.raises(exc, match=message):
            call()


@pytest.mark.parametrize("isa", available_isas())
def test_cells_whose_corner_rows_differ_only_past_corner_0_are_shaded_from_their_own_corners(isa):
    """node_slot may give two nodes one row: two cells can then share their corner-0 row and
    differ elsewhere. The fused loops' caches of a cell's corner sums (a flat receiver's shared
    transfer; the float32 change's corner rows) must tell them apart by all eight rows."""
    rng = np.random.default_rng(5)
    n_bands, blocks, stride = 2, 8, 16
    nc = n_bands * n_bands
    slot = np.arange(3 * 2 * 2, dtype=np.int32).reshape(3, 2, 2)
    slot[1, 0, 0] = slot[0, 0, 0]            # cell 1's corner 0 is stored in cell 0's corner-0 row
    nodes = np.zeros((12, blocks, stride))
    nodes[:, :, :3 * nc] = rng.uniform(0, 1, (12, blocks, 3 * nc))
    lo, spacing = np.zeros(3), np.ones(3)
    M = 64                                    # 32 points in cell 0, then 32 in cell 1
    pts = np.concatenate([rng.uniform([0.05, 0.05, 0.05], [0.95, 0.95, 0.95], (32, 3)),
                          rng.uniform([1.05, 0.05, 0.05], [1.95, 0.95, 0.95], (32, 3))])
    ctx = native.Context(threads=1, isa=isa)
    grid = (lo, spacing, slot, nodes, n_bands, pts)
    coeffs = np.zeros((M, nc, 3))
    native.interp_coeffs(ctx, *grid, METHODS["hermite"], coeffs)
    alb = rng.uniform(0.5, 1, (M, 3))
    # a flat receiver: one normal everywhere, so its transfer's corner sums are shared
    normal = np.tile([0.0, 0.6, 0.8], (M, 1))
    bw = diffuse_band_weights(n_bands)
    t = diffuse_transfer_vectors(normal[:1], n_bands)[0]
    want = alb * np.einsum("i,pic->pc", t, coeffs)
    got = np.zeros((M, 3))
    native.interp_fused(ctx, *grid, METHODS["hermite"], alb, got, normals=normal, band_weights=bw)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # a change of one factor (channel 0), added in float32 lanes from a float32 copy
    T = rng.normal(size=(M, nc))
    mix = np.array([[0.7], [1.3], [-0.4]])
    want = alb * mix[:, 0] * np.einsum("pi,pi->p", T, coeffs[:, :, 0])[:, None]
    for kw in ({}, dict(nodes_f32=_f32_copy(nodes, nc))):
        got = np.zeros((M, 3))
        native.interp_fused_change(ctx, *grid, METHODS["hermite"], alb, got, np.arange(M), np.array([[0, M]]), mix,
                                   transfer=interleaved_transfer(T), **kw)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-4 * np.abs(want).max())   # (float32: gamma-sized)
