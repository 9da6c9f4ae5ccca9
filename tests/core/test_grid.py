"""SHGrid: sparse nodes, interpolation, fused shading, incremental updates.

References: a pure-numpy Hermite/trilinear implementation (tests/oracle/interp.py),
exact per-point evaluation (sh_eval), and full rebuilds."""
from __future__ import annotations

import numpy as np
import pytest
from oracle.interp import ORDERS_B, interpolate as ref_interpolate

from shgrad_addon.core import Cancelled, InvalidInputError, LightSet, SHGrid, available_isas, new_job, sh_eval
from shgrad_addon.core.grid_layout import cell_of_points, flat_cell_index
from shgrad_addon.core.transfer import diffuse_transfer, diffuse_transfer_vectors, shade

BLOCK_OF = {o: b for b, o in enumerate(ORDERS_B)}


def relrms(a, b):
    return np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2))


def far_lights(rng, P=6, z=(2.6, 3.2)):
    centres = rng.uniform([-1.5, -1.5, z[0]], [1.5, 1.5, z[1]], (P, 1, 3))
    tris = centres + rng.uniform(-0.5, 0.5, (P, 3, 3)) * [1, 1, 0]
    return LightSet.from_triangles(tris, rng.uniform(0.2, 1.0, (P, 3)), two_sided=True)


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(11)
    lights = far_lights(rng)
    recv = rng.uniform([-1, -1, 0], [1, 1, 1], (400, 3))
    grid = SHGrid.build(lights, [-1, -1, 0], [1, 1, 1], (6, 6, 4), 4, receivers=recv)
    return lights, recv, grid


@pytest.mark.parametrize("method", ["trilinear", "hermite", "hermite_fd"])
def test_interpolation_reproduces_node_values_exactly(setup, method):
    _, _, grid = setup
    pos = grid.node_positions()
    c = grid.interpolate(pos, method)
    np.testing.assert_allclose(c, grid.values, rtol=0, atol=1e-14 * np.abs(grid.values).max())


@pytest.mark.parametrize("method", ["hermite", "hermite_fd"])
def test_hermite_interpolant_has_the_analytic_node_gradients(setup, method):
    _, recv, grid = setup
    # interior nodes only, so that +-delta stays in stored cells
    inner = np.flatnonzero(np.all((grid.node_index > 0) & (grid.node_index < np.array(grid.shape) - 1), axis=1))
    inner = [i for i in inner if all(grid.node_slot[tuple(grid.node_index[i] + d)] >= 0
                                     for d in np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1])).reshape(3, -1).T)]
    assert inner, "the fixture has no interior node"
    pos = grid.node_positions()[inner]
    # The interpolant is C1 across cell faces but its second derivative jumps
    # there, so a central difference straddling the node would err by
    # ~delta*jump/2. A one-sided second-order stencil stays inside one cell,
    # where the interpolant is a cubic: error delta^2 f3/3 plus rounding eps*f/delta.
    delta = 1e-4 * grid.spacing.min()
    for axis in range(3):
        e = np.zeros(3)
        e[axis] = delta
        f0, f1, f2 = (grid.interpolate(pos + k * e, method) for k in (0, 1, 2))
        fd = (-3 * f0 + 4 * f1 - f2) / (2 * delta)
        want = grid.gradients[inner, :, :, axis]
        np.testing.assert_allclose(fd, want, rtol=0, atol=1e-7 * np.abs(want).max())


@pytest.mark.parametrize("isa", available_isas())
@pytest.mark.parametrize("method", ["trilinear", "hermite", "hermite_fd"])
def test_native_interpolation_matches_the_numpy_reference_on_random_cells(method, isa):
    rng = np.random.default_rng(3)
    lights = far_lights(rng, P=1)
    grid = SHGrid.build(lights, [-1, -2, 0.5], [2, 1, 1.5], (4, 5, 3), 3)
    grid.nodes = rng.normal(size=grid.nodes.shape)  # arbitrary node data: the interpolator must not care
    grid.isa = isa

    def node_at(i, j, k, order):
        return grid.block(BLOCK_OF[order])[grid.node_slot[i, j, k]]  # (N*N, 3)

    pts = rng.uniform([-1, -2, 0.5], [2, 1, 1.5], (25, 3))
    got = grid.interpolate(pts, method)
    for p, g in zip(pts, got):
        np.testing.assert_allclose(g, ref_interpolate(grid.lo, grid.spacing, node_at, p, method), rtol=0, atol=1e-12)


@pytest.mark.parametrize("method", ["trilinear", "hermite", "hermite_fd"])
def test_every_isa_interpolates_the_same_numbers(setup, method):
    _, recv, grid = setup
    results = []
    for isa in available_isas():
        grid.isa = isa
        results.append(grid.interpolate(recv, method))
    grid.isa = None
    for r in results[1:]:  # fused vs separate multiply-adds: rounding only
        np.testing.assert_allclose(r, results[0], rtol=0, atol=1e-14 * np.abs(results[0]).max())


def test_hermite_converges_at_the_expected_rates_on_a_smooth_field():
    """Far lights (planes above the box): trilinear ~h^2, Hermite with FD
    cross terms ~h^4 (MATH.md 4.5); Hermite >= 10x trilinear at equal nodes."""
    rng = np.random.default_rng(5)
    lights = far_lights(rng, P=4, z=(3.9, 4.1))  # ~2.5 above the box, as in MATH.md 4.5's far case
    pts = rng.uniform([-2, -2, 0], [2, 2, 1.5], (300, 3))
    exact = sh_eval(pts, lights, 4, gradients=False)
    errs = {m: [] for m in ("trilinear", "hermite", "hermite_fd")}
    ns = (5, 9, 17)
    for n in ns:
        grid = SHGrid.build(lights, [-2, -2, 0], [2, 2, 1.5], (n, n, n), 4)
        for m in errs:
            errs[m].append(relrms(grid.interpolate(pts, m), exact))
    h = np.log(1.0 / (np.array(ns) - 1))
    slope = {m: np.polyfit(h, np.log(e), 1)[0] for m, e in errs.items()}
    assert 1.7 < slope["trilinear"] < 2.4, (slope, errs)
    assert slope["hermite_fd"] > 3.3, (slope, errs)
    assert slope["hermite"] > 2.3, (slope, errs)
    assert errs["hermite"][1] * 10 < errs["trilinear"][1], errs
    assert errs["hermite_fd"][1] * 30 < errs["trilinear"][1], errs


def test_fused_radiance_equals_shading_the_interpolated_coefficients(setup):
    _, recv, grid = setup
    rng = np.random.default_rng(1)
    normals = rng.normal(size=recv.shape)
    albedo = rng.uniform(0, 1, recv.shape)
    for method in ("trilinear", "hermite", "hermite_fd"):
        fused = grid.radiance(recv, diffuse_transfer_vectors(normals, 4), albedo, method)
        ref = shade(grid.interpolate(recv, method), diffuse_transfer(normals, albedo, 4))
        np.testing.assert_allclose(fused, ref, rtol=1e-13, atol=1e-15)


def test_only_the_corners_of_occupied_cells_are_stored(setup):
    _, recv, grid = setup
    f = (recv - grid.lo) / grid.spacing
    cells = {tuple(c) for c in np.clip(np.floor(f).astype(int), 0, np.array(grid.shape) - 2)}
    corners = {(i + a, j + b, k + c) for (i, j, k) in cells for a in (0, 1) for b in (0, 1) for c in (0, 1)}
    assert {tuple(i) for i in grid.node_index} == corners
    assert (grid.node_slot >= 0).sum() == len(corners)


def test_a_point_in_a_cell_without_receivers_is_refused_by_name():
    rng = np.random.default_rng(0)
    lights = far_lights(rng, P=2)
    grid = SHGrid.build(lights, [0, 0, 0], [4, 4, 4], (5, 5, 5), 3, receivers=[[0.5, 0.5, 0.5]])
    with pytest.raises(InvalidInputError, match=r"points\[1\].*not evaluated"):
        grid.interpolate([[0.5, 0.6, 0.5], [3.5, 3.5, 3.5]])
    with pytest.raises(InvalidInputError, match=r"points\[0\].*outside the grid"):
        grid.interpolate([[-1.0, 0.5, 0.5]])


def _apply_random_edit(rng, lights):
    verts, counts, rad, two = (lights.vertices.copy(), lights.counts.copy(), lights.radiance.copy(),
                               lights.two_sided.copy())
    P = len(counts)
    kind = rng.integers(4)
    i = int(rng.integers(P))
    if kind == 0:  # move
        verts[3 * i:3 * i + 3] += rng.normal(size=3) * 0.2
    elif kind == 1:  # recolour
        rad[i] = rng.uniform(0, 3, 3)
    elif kind == 2:  # add
        new = np.array([[0, 0, 3.0], [0.4, 0, 3.0], [0, 0.4, 3.0]]) + rng.normal(size=3) * [1, 1, 0.1]
        verts, counts = np.vstack([verts, new]), np.append(counts, 3)
        rad, two = np.vstack([rad, rng.uniform(0, 2, (1, 3))]), np.append(two, True)
    elif P > 1:  # delete
        keep = np.ones(len(verts), bool)
        keep[3 * i:3 * i + 3] = False
        verts, counts, rad, two = verts[keep], np.delete(counts, i), np.delete(rad, i, 0), np.delete(two, i)
    return LightSet.from_polygons(verts, counts, rad, two), kind


def test_any_sequence_of_incremental_updates_equals_a_full_rebuild():
    rng = np.random.default_rng(21)
    lights = far_lights(rng, P=10)
    recv = rng.uniform([-1, -1, 0], [1, 1, 1], (200, 3))
    grid = SHGrid.build(lights, [-1, -1, 0], [1, 1, 1], (5, 5, 4), 5, receivers=recv)
    for step in range(40):
        lights, kind = _apply_random_edit(rng, lights)
        evaluated = grid.update(lights)
        assert evaluated <= 2
        fresh = SHGrid.build(lights, [-1, -1, 0], [1, 1, 1], (5, 5, 4), 5, receivers=recv)
        err = np.abs(grid.nodes - fresh.nodes).max() / np.abs(fresh.nodes).max()
        assert err <= 1e-10, (step, kind, err)
    assert grid.update(lights) == 0


def test_a_huge_transient_light_triggers_an_exact_rebuild_instead_of_leaving_drift():
    rng = np.random.default_rng(2)
    lights = far_lights(rng, P=3)
    grid = SHGrid.build(lights, [-1, -1, 0], [1, 1, 1], (4, 4, 4), 4)
    flood = LightSet.concatenate(lights, LightSet.from_triangles([[[0, 0, 2.0], [1, 0, 2], [0, 1, 2]]], [[1e9] * 3],
                                                                 True))
    grid.update(flood)
    grid.update(lights)
    fresh = SHGrid.build(lights, [-1, -1, 0], [1, 1, 1], (4, 4, 4), 4)
    assert np.abs(grid.nodes - fresh.nodes).max() <= 1e-10 * np.abs(fresh.nodes).max()
    assert grid.updates_since_rebuild == 0  # the removal's drift bound forced a rebuild


def test_cancelled_builds_and_updates_leave_the_previous_grid_intact():
    rng = np.random.default_rng(4)
    lights = far_lights(rng, P=40)
    grid = SHGrid.build(lights, [-1, -1, 0], [1, 1, 1], (9, 9, 9), 6)
    before = grid.nodes.copy()
    job = new_job()
    job.cancel()
    with pytest.raises(Cancelled):
        SHGrid.build(lights, [-1, -1, 0], [1, 1, 1], (9, 9, 9), 6, job=job)
    moved, _ = _apply_random_edit(np.random.default_rng(9), lights)
    with pytest.raises(Cancelled):
        grid.update(moved, job=job)
    assert np.array_equal(grid.nodes, before) and grid.lights is lights


@pytest.mark.parametrize("kwargs,message", [
    (dict(shape=(1, 4, 4)), "shape must be 3 integers >= 2"),
    (dict(hi=[-1, 1, 1]), "finite lo < hi"),
    (dict(order=17), "order must be"),
    (dict(receivers=[[5.0, 0, 0]]), r"receivers\[0\].*outside the grid box"),
])
def test_bad_grid_arguments_are_refused_clearly(kwargs, message):
    args = dict(lights=far_lights(np.random.default_rng(0), P=1), lo=[-1, -1, 0], hi=[1, 1, 1], shape=(4, 4, 4),
                order=3)
    args.update(kwargs)
    with pytest.raises(InvalidInputError, match=message):
        SHGrid.build(**args)


def test_an_unknown_method_is_refused(setup):
    _, recv, grid = setup
    with pytest.raises(InvalidInputError, match="method must be one of"):
        grid.interpolate(recv[:2], "cubic")


def test_non_finite_points_are_refused_by_name(setup):
    _, recv, grid = setup
    pts = recv[:5].copy()
    pts[3, 1] = np.nan
    with pytest.raises(InvalidInputError, match=r"points\[3\].*not finite"):
        grid.interpolate(pts)


def test_receivers_on_cell_boundaries_always_find_their_stored_cell():
    """Python decides which cells to store, C which cell a point falls in: on
    boundaries (node planes with inexact spacings) they must agree exactly."""
    rng = np.random.default_rng(8)
    lights = far_lights(rng, P=2)
    lo, hi = np.array([-1.0, -0.3, 0.1]), np.array([1.0, 0.7, 0.8])
    shape = (8, 6, 5)
    spacing = (hi - lo) / (np.array(shape) - 1)
    k = rng.integers(0, np.array(shape), (500, 3))
    on_nodes = lo + k * spacing                          # exactly on node planes, as Python rounds them
    jitter = on_nodes + rng.choice([-1, 0, 1], (500, 3)) * np.spacing(np.abs(on_nodes) + 1)
    pts = np.clip(np.vstack([on_nodes, jitter]), lo, hi)
    for sub in (pts[:50], pts[::7], pts):
        grid = SHGrid.build(lights, lo, hi, shape, 2, receivers=sub)
        assert np.isfinite(grid.interpolate(sub, "hermite_fd")).all()


def test_fused_radiance_can_take_points_in_any_order_and_accumulate(setup):
    _, recv, grid = setup
    rng = np.random.default_rng(6)
    tr, alb = diffuse_transfer_vectors(rng.normal(size=recv.shape), 4), rng.uniform(0, 1, recv.shape)
    plain = grid.radiance(recv, tr, alb)
    perm = rng.permutation(len(recv))
    base = rng.normal(size=recv.shape)
    got = grid.radiance(recv[perm], tr[perm], alb[perm], rows=perm, add_to=base.copy())
    np.testing.assert_allclose(got, plain + base, rtol=0, atol=1e-15 * np.abs(plain).max() + 1e-15)
    with pytest.raises(InvalidInputError, match=r"rows\[0\] = -1 is not a row"):
        grid.radiance(recv, tr, alb, rows=np.r_[-1, perm[1:]])


@pytest.mark.parametrize("method", ["trilinear", "hermite", "hermite_fd"])
def test_a_vertex_gets_the_same_bits_whatever_its_neighbours_and_wide_path(method):
    """Sorted by cell, the wide paths shade several vertices per vector
    (interp_impl.h's lane path); shuffled, one at a time. A vertex's radiance
    must not depend on that, nor on AVX2 vs AVX-512 (both fuse the same
    multiply-adds)."""
    rng = np.random.default_rng(11)
    lights = LightSet.from_triangles(rng.uniform([-2, -2, 2], [2, 2, 3], (6, 3, 3)), rng.uniform(0, 1, (6, 3)))
    lo, hi, shape = np.array([-1.0, -1, 0]), np.array([1.0, 1, 1]), (5, 5, 3)
    pts = rng.uniform(lo, hi, (4000, 3))
    pts = pts[np.argsort(flat_cell_index(cell_of_points(pts, lo, (hi - lo) / (np.array(shape) - 1), shape), shape))]
    for order in (3, 4):
        grid = SHGrid.build(lights, lo, hi, shape, order, receivers=pts)
        tr, alb = diffuse_transfer_vectors(rng.normal(size=pts.shape), order), rng.uniform(0, 1, pts.shape)
        normals = rng.normal(size=pts.shape)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        normals[: len(pts) // 2] = [0.0, 0.0, 1.0]  # a flat half: runs that share one transfer vector
        tr[: len(pts) // 2] = diffuse_transfer_vectors(normals[:1], order)
        perm = rng.permutation(len(pts))
        wide = [isa for isa in available_isas() if isa != "scalar"]
        results = []
        for isa in wide:
            grid.isa = isa
            sorted_ = grid.radiance(pts, tr, alb, method)
            shuffled = grid.radiance(pts[perm], tr[perm], alb[perm], method, rows=perm)
            assert np.array_equal(sorted_, shuffled), (isa, order)
            diffuse = grid.diffuse_radiance(pts, normals, alb, method)
            assert np.array_equal(diffuse, grid.diffuse_radiance(pts[perm], normals[perm], alb[perm], method,
                                                                 rows=perm)), (isa, order)
            results.append((sorted_, diffuse))
        grid.isa = None
        for r in results[1:]:
            assert np.array_equal(r[0], results[0][0]) and np.array_equal(r[1], results[0][1]), order


@pytest.mark.parametrize("isa", available_isas())
def test_diffuse_radiance_from_normals_equals_shading_with_the_transfer_vectors(isa):
    """The kernel's own SH basis x clamped-cosine bands (grid.diffuse_radiance)
    against core.transfer's numpy transfer vectors, for every order the
    zero-band skipping changes (odd bands above 1 vanish)."""
    rng = np.random.default_rng(12)
    lights = LightSet.from_triangles(rng.uniform([-2, -2, 2], [2, 2, 3], (5, 3, 3)), rng.uniform(0, 1, (5, 3)))
    lo, hi = np.array([-1.0, -1, 0]), np.array([1.0, 1, 1])
    pts = rng.uniform(lo, hi, (3000, 3))
    normals = rng.normal(size=pts.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    alb = rng.uniform(0, 1, pts.shape)
    for order in (1, 2, 3, 4, 5, 8, 12):
        grid = SHGrid.build(lights, lo, hi, (4, 4, 3), order, receivers=pts, isa=isa)
        for method in ("trilinear", "hermite", "hermite_fd"):
            ref = grid.radiance(pts, diffuse_transfer_vectors(normals, order), alb, method)
            got = grid.diffuse_radiance(pts, normals, alb, method)
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13 * np.abs(ref).max())


def test_in_place_and_cancellable_updates_give_the_same_bits():
    """update() without a job adds natively in place; with one it evaluates aside first
    (a cancel must leave the grid intact): both are old + new, rounded once."""
    rng = np.random.default_rng(31)
    lights = far_lights(rng, P=8)
    recv = rng.uniform([-1, -1, 0], [1, 1, 1], (300, 3))
    a = SHGrid.build(lights, [-1, -1, 0], [1, 1, 1], (6, 6, 4), 5, receivers=recv)
    b = SHGrid.build(lights, [-1, -1, 0], [1, 1, 1], (6, 6, 4), 5, receivers=recv)
    for step in range(12):
        lights, _ = _apply_random_edit(rng, lights)
        a.update(lights)
        b.update(lights, job=new_job())
        assert np.array_equal(a.nodes, b.nodes) and a.drift_bound == b.drift_bound, step
