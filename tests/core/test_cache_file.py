"""load_cache (shgrad_addon/batch.py) on valid and malformed lighting caches (issue 15):
a valid cache loads exactly as written; anything else -- truncated, bit-flipped,
an array missing, extra, of the wrong dtype or shape, non-finite, inconsistent
with the others, another version or format -- raises CacheFormatError with one
line that names what is wrong, never another exception, and never unpickles."""
from __future__ import annotations

import builtins
import io
import json
import os
import struct
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from shgrad_addon.core.cache_file import (CACHE_ARRAYS, CACHE_FORMAT, CACHE_VERSION, CACHE_VERSIONS_READ, CacheFormatError,
                                _cones_to_cache, load_cache, write_cache)
from shgrad_addon.core import MAX_ORDER, LightSet, Receivers, Spheres, plan_scene
from shgrad_addon.core.lights import NO_CONE
from shgrad_addon.core.bake import PreviewBake
from shgrad_addon.core.cache_file import VERSION_3_ARRAYS
from shgrad_addon.core.glossy import draw_inputs

FLOATS = [n for n, (kinds, _, _) in CACHE_ARRAYS.items() if kinds == "f"]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A real cache from a small bake: (path, bake, radiance, triangles, its arrays)."""
    g = np.linspace(-1, 1, 9)
    floor = np.array([(x, y, 0.0) for y in g for x in g])
    wall = np.array([(-1.0, y, z) for z in np.linspace(0.25, 1, 4) for y in g])   # so some nodes are not stored
    normals = np.concatenate([np.tile([0, 0, 1.0], (len(floor), 1)), np.tile([1.0, 0, 0], (len(wall), 1))])
    emission = np.zeros((len(floor) + len(wall), 3))
    emission[:5] = (0.5, 0.25, 0.0)     # a few receivers emit themselves
    M = len(floor) + len(wall)
    # the floor's first half metal, the rest diffuse; the wall culled from behind
    bsdf = np.zeros(M, np.int8)
    bsdf[:40] = 1
    culled = np.arange(M) >= len(floor)
    rec = Receivers.from_arrays(np.concatenate([floor, wall]), normals, 0.7, emission=emission, bsdf=bsdf,
                                metallic=1.0, roughness=0.4, culled=culled)
    quad = np.array([[-.2, -.2, .6], [.2, -.2, .6], [.2, .2, .6], [-.2, .2, .6]])[::-1]   # facing down
    lights = LightSet.from_polygons(np.concatenate([quad, quad + [.5, 0, .2]]), [4, 4], [[2, 2, 2], [1, .5, .2]],
                                    [False, True], Spheres.of([[-.4, .3, .5], [.3, -.2, .7]], [0.05, 0.02],
                                                              [[30.0, 20.0, 10.0], [50.0, 50.0, 50.0]], True,
                                                              [NO_CONE, np.r_[np.eye(3).reshape(-1), 0.8, np.inf]]),
                                    environment=np.r_[[[0.3, 0.4, 0.5]], np.zeros((3, 3)) + 0.05],
                                    occludes=[True, False])
    bake = PreviewBake.build(plan_scene(lights, rec, 0.02), lights, rec)
    rad = bake.radiance()
    tris = np.array([[0, 1, 10], [0, 10, 9], [1, 2, 11]], np.uint32)
    path = tmp_path_factory.mktemp("cache") / "c.npz"
    glossy = draw_inputs(bake)
    emitters = (quad, np.array([[0, 1, 2], [0, 2, 3]], np.uint32), np.tile([2.0, 2.0, 2.0], (4, 1)))
    write_cache(path, bake, rad, triangles=tris, meta=dict(frame=7), glossy=glossy, emitters=emitters, culled=culled)
    assert (bake.grid.node_slot < 0).any() and len(bake.grid.lights) == 2 and len(bake.glossy.index) == 40
    with np.load(path, allow_pickle=False) as z:
        arrays = dict(z)
    return path, bake, rad, tris, arrays


def save(path, arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def variant(tmp_path, arrays, **changes):
    """The cache's arrays with `changes` (None removes one), saved as an .npz."""
    return save(tmp_path / "variant.npz", {k: v for k, v in {**arrays, **changes}.items() if v is not None})


def refused(path, *words):
    with pytest.raises(CacheFormatError) as e:
        load_cache(path)
    msg = str(e.value)
    assert "\n" not in msg and all(w in msg for w in words), msg
    return msg


def assert_same(c, ref):
    assert (c.version, c.meta, c.order, c.shape) == (ref.version, ref.meta, ref.order, ref.shape)
    for f in ("lo", "spacing", "node_slot", "node_index", "node_blocks", "receiver_positions", "receiver_normals",
              "receiver_albedo", "receiver_triangles", "receiver_radiance", "receiver_emission"):
        a, b = getattr(c, f), getattr(ref, f)
        assert a.dtype == b.dtype and np.array_equal(a, b), f
    for f in ("vertices", "counts", "radiance", "two_sided", "occludes"):
        assert np.array_equal(getattr(c.lights, f), getattr(ref.lights, f)), f


# --------------------------------------------------------------------------- valid caches

def test_a_valid_cache_loads_as_written_and_round_trips(cache, tmp_path):
    path, bake, rad, tris, arrays = cache
    c = load_cache(path)
    assert c.version == CACHE_VERSION and c.frame == 7 and c.order == bake.grid.order
    assert c.shape == tuple(bake.grid.shape) and c.meta["plan"]["nodes"] == bake.plan.nodes
    np.testing.assert_array_equal(c.receiver_radiance, rad)
    np.testing.assert_array_equal(c.receiver_triangles, tris)
    np.testing.assert_array_equal(c.receiver_emission, bake.receivers.emission)
    assert c.receiver_emission[:5].sum() > 0
    np.testing.assert_array_equal(c.node_slot, bake.grid.node_slot)
    np.testing.assert_array_equal(c.node_index, bake.grid.node_index)
    np.testing.assert_array_equal(c.node_blocks[:, 0], bake.grid.values)
    np.testing.assert_array_equal(c.lights.vertices, bake.grid.lights.vertices)
    np.testing.assert_array_equal(c.lights.spheres.centres, bake.grid.lights.spheres.centres)
    np.testing.assert_array_equal(c.lights.spheres.soft, bake.grid.lights.spheres.soft)
    np.testing.assert_array_equal(c.lights.spheres.cones, bake.grid.lights.spheres.cones)   # inf (hard) included
    np.testing.assert_array_equal(c.lights.environment, bake.grid.lights.environment)
    # what the preview draws: the same glossy texture bit for bit, the emitters, the culled faces
    live = draw_inputs(bake)
    again = c.glossy_draw()
    assert again.texture.dtype == np.float32 and np.array_equal(again.texture, live.texture)
    assert np.array_equal(again.gloss_index, live.gloss_index) and np.array_equal(again.normals, live.normals)
    assert np.array_equal(again.table, live.table) and again.order == live.order
    drawing = c.drawing()
    np.testing.assert_array_equal(drawing["radiance"], rad + bake.receivers.emission)
    np.testing.assert_array_equal(drawing["emitters"][1], [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_array_equal(drawing["culled"], np.arange(len(rad)) >= 81)
    pts = 0.9 * bake.receivers.positions[::3] + [0.01, 0.02, 0.0]
    np.testing.assert_array_equal(c.grid().interpolate(pts), bake.grid.interpolate(pts))
    # the loaded fields written back are the same archive, and load the same
    back = dict(format=np.array(CACHE_FORMAT), version=np.array(c.version), meta_json=np.array(json.dumps(c.meta)),
                sh_order=np.array(c.order), grid_lo=c.lo, grid_spacing=c.spacing, grid_shape=np.array(c.shape),
                node_slot=c.node_slot, node_index=c.node_index, node_blocks=c.node_blocks,
                lights_vertices=c.lights.vertices, lights_counts=np.asarray(c.lights.counts, np.int64),
                lights_radiance=c.lights.radiance, lights_two_sided=c.lights.two_sided,
                lights_occludes=c.lights.occludes,
                spheres_centres=c.lights.spheres.centres, spheres_radii=c.lights.spheres.radii,
                spheres_radiance=c.lights.spheres.radiance, spheres_soft=c.lights.spheres.soft,
                spheres_cones=_cones_to_cache(c.lights.spheres.cone_rows()), environment=c.lights.environment,
                receiver_positions=c.receiver_positions, receiver_normals=c.receiver_normals,
                receiver_albedo=c.receiver_albedo, receiver_triangles=c.receiver_triangles,
                receiver_radiance=c.receiver_radiance, receiver_emission=c.receiver_emission,
                receiver_culled=c.receiver_culled, emitters_positions=c.emitters_positions,
                emitters_triangles=c.emitters_triangles, emitters_radiance=c.emitters_radiance,
                **{f"glossy_{k}": v for k, v in c.glossy.items()})
    for k, v in arrays.items():
        assert np.array_equal(back[k], v) and back[k].dtype == v.dtype or k == "meta_json", k
    assert json.loads(str(back["meta_json"])) == json.loads(str(arrays["meta_json"]))
    assert_same(load_cache(save(tmp_path / "back.npz", back)), c)
    # other widths and byte orders of the same kinds load to the same values
    other = {k: (v.astype(">f8") if v.dtype.kind == "f" else v.astype(np.int32) if v.dtype.kind in "iu" else v)
             for k, v in arrays.items()}
    d = load_cache(save(tmp_path / "widths.npz", other))
    np.testing.assert_array_equal(d.node_blocks, c.node_blocks)
    np.testing.assert_array_equal(d.receiver_triangles, c.receiver_triangles)


def test_the_table_is_what_write_cache_writes(cache):
    *_, arrays = cache
    assert set(arrays) == set(CACHE_ARRAYS)   # (the table checks node_index before node_slot)
    assert 16 == MAX_ORDER   # the table's sh_order rule
    kinds = {n: k for n, (k, _, _) in CACHE_ARRAYS.items()}
    assert all(a.dtype.kind in kinds[n] for n, a in arrays.items())


def test_batch_imports_without_bpy():
    code = "import sys, shgrad_addon.batch; assert 'bpy' not in sys.modules"
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root)


# --------------------------------------------------------------------------- not a readable archive

def test_paths_that_are_not_a_cache_file(tmp_path):
    refused(tmp_path / "missing.npz", "not a readable .npz archive", "No such file")
    refused(tmp_path, "not a readable .npz archive")   # a directory
    (tmp_path / "empty.npz").write_bytes(b"")
    refused(tmp_path / "empty.npz", "not a readable .npz archive")
    (tmp_path / "junk.npz").write_text("hello")
    refused(tmp_path / "junk.npz", "not a readable .npz archive")
    np.save(tmp_path / "one.npy", np.arange(3))
    refused(tmp_path / "one.npy", "not a shgrad lighting cache")
    save(tmp_path / "other.npz", dict(x=np.arange(3)))
    refused(tmp_path / "other.npz", "not a shgrad lighting cache", "'format'")


@pytest.mark.parametrize("frac", [0.0001, 0.001, 0.01, 0.1, 0.25, 0.5, 0.9, 0.99, 0.999, -22, -1])
def test_truncated(cache, tmp_path, frac):
    data = cache[0].read_bytes()
    n = int(len(data) * frac) if frac > 0 else len(data) + frac
    (tmp_path / "t.npz").write_bytes(data[:max(n, 1)])
    refused(tmp_path / "t.npz")


def test_byte_flips_load_unchanged_or_are_refused(cache, tmp_path):
    path = cache[0]
    data = path.read_bytes()
    ref = load_cache(path)
    # the structure (local headers, .npy headers, central directory) gets most of the flips
    cd = struct.unpack("<I", data[-6:-2])[0]
    with zipfile.ZipFile(path) as zf:
        heads = [np.arange(i.header_offset, i.header_offset + 200) for i in zf.infolist()]
    structure = np.unique(np.concatenate(heads + [np.arange(cd, len(data))]))
    rng = np.random.default_rng(15)
    where = np.concatenate([rng.choice(structure, 400), rng.integers(0, len(data), 100)])
    loaded = refused_count = 0
    for pos in where:
        flipped = bytearray(data)
        flipped[pos] ^= int(rng.integers(1, 256))
        p = tmp_path / "f.npz"
        p.write_bytes(bytes(flipped))
        try:
            c = load_cache(p)
        except CacheFormatError as exc:
            assert "\n" not in str(exc)
            refused_count += 1
        else:
            assert_same(c, ref)   # only bytes no reader looks at (times, attributes) were flipped
            loaded += 1
    assert refused_count > 300 and loaded + refused_count == len(where)


# --------------------------------------------------------------------------- the set of arrays

@pytest.mark.parametrize("name", list(CACHE_ARRAYS))
def test_each_array_missing(cache, tmp_path, name):
    refused(variant(tmp_path, cache[4], **{name: None}), f"'{name}'")


def test_an_extra_array(cache, tmp_path):
    refused(variant(tmp_path, cache[4], receiver_uvs=np.zeros((3, 2))), "unexpected array 'receiver_uvs'")


def test_every_missing_and_extra_array_is_named(cache, tmp_path):
    msg = refused(variant(tmp_path, cache[4], grid_lo=None, node_blocks=None, extra=np.zeros(2)))
    assert msg.endswith(": missing arrays 'grid_lo', 'node_blocks'; unexpected array 'extra'"), msg


# --------------------------------------------------------------------------- dtypes, shapes, values

def wrong_dtype(a):
    return {"f": lambda: a.astype(np.int64), "i": lambda: a.astype(np.float64), "u": lambda: a.astype(np.float64),
            "b": lambda: a.astype(np.int8), "U": lambda: np.array(str(a).encode())}[a.dtype.kind]()


@pytest.mark.parametrize("name", list(CACHE_ARRAYS))
def test_each_array_of_a_wrong_dtype(cache, tmp_path, name):
    refused(variant(tmp_path, cache[4], **{name: wrong_dtype(cache[4][name])}), f"array '{name}'", "dtype")


@pytest.mark.parametrize("name", list(CACHE_ARRAYS))
def test_each_array_of_a_wrong_shape(cache, tmp_path, name):
    a = cache[4][name]
    refused(variant(tmp_path, cache[4], **{name: a[..., None] if a.ndim else a[None]}), f"array '{name}'", "shape")


@pytest.mark.parametrize("name", FLOATS)
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_each_float_array_non_finite(cache, tmp_path, name, value):
    a = cache[4][name].copy()
    a.flat[a.size // 2] = value
    refused(variant(tmp_path, cache[4], **{name: a}), f"array '{name}'", "finite", repr(float(value)))


def test_sizes_that_disagree_between_arrays(cache, tmp_path):
    d = cache[4]
    K, nx, ny, nz = len(d["node_index"]), *d["grid_shape"]
    cases = dict(
        receiver_normals=(d["receiver_normals"][:-1], f"M={len(d['receiver_positions'])}"),
        receiver_radiance=(np.zeros((len(d["receiver_positions"]) + 1, 3)), "M="),
        node_blocks=(d["node_blocks"][:, :, :-1], "N*N="),
        node_slot=(np.zeros((nx + 1, ny, nz), np.int32), f"nx={nx}"),
        lights_radiance=(d["lights_radiance"][:1], "P="),
        lights_two_sided=(d["lights_two_sided"][:1], "P="),
        grid_lo=(np.zeros(4), "(3,)"),
    )
    assert d["node_blocks"].shape[0] == K
    for name, (a, words) in cases.items():
        refused(variant(tmp_path, d, **{name: a}), f"array '{name}'", "shape", words)
    # sh_order one band more: the blocks no longer hold N*N coefficients
    refused(variant(tmp_path, d, sh_order=d["sh_order"] + 1), "array 'node_blocks'", "N*N=")


def test_values_out_of_range(cache, tmp_path):
    d = cache[4]
    M = len(d["receiver_positions"])
    tris = d["receiver_triangles"].copy()
    tris[1, 2] = M
    counts = d["lights_counts"].copy()
    counts[0] = 2
    index = d["node_index"].copy()
    index[0, 1] = d["grid_shape"][1]
    slot = d["node_slot"].copy()
    slot.flat[np.flatnonzero(slot.reshape(-1) >= 0)[0]] = len(index)
    cases = [
        (dict(sh_order=np.array(0)), "'sh_order'", "1..16", "found 0"),
        (dict(sh_order=np.array(17)), "'sh_order'", "1..16", "found 17"),
        (dict(grid_spacing=d["grid_spacing"] * [1, 0, 1]), "'grid_spacing'", "> 0", "found 0.0 at [1]"),
        (dict(grid_spacing=-d["grid_spacing"]), "'grid_spacing'", "> 0"),
        (dict(grid_shape=np.array([1, 1, 1])), "'grid_shape'", ">= 2"),
        (dict(receiver_triangles=tris), "'receiver_triangles'", f"< M={M}", f"found {M} at [1, 2]"),
        (dict(receiver_triangles=tris.astype(np.int64) - M - 1), "'receiver_triangles'", ">= 0"),
        (dict(lights_counts=counts), "'lights_counts'", ">= 3", "found 2 at [0]"),
        (dict(lights_counts=d["lights_counts"] + [1, 0]), "'lights_counts'", f"V={len(d['lights_vertices'])}"),
        (dict(node_index=index), "'node_index'", "grid_shape"),
        (dict(node_slot=slot), "'node_slot'", f"< K={len(index)}"),
        (dict(node_slot=d["node_slot"] - 2), "'node_slot'", ">= -1"),
    ]
    for changes, *words in cases:
        refused(variant(tmp_path, d, **changes), *words)


def test_node_slot_and_node_index_must_be_inverses(cache, tmp_path):
    d = cache[4]
    K = len(d["node_index"])
    swapped = d["node_index"][[1, 0, *range(2, K)]]
    refused(variant(tmp_path, d, node_index=swapped), "'node_slot' and 'node_index'", "= 1 for k = 0")
    slot = d["node_slot"].copy()
    slot.flat[np.flatnonzero(slot.reshape(-1) < 0)[0]] = 0   # one more node claims row 0
    refused(variant(tmp_path, d, node_slot=slot), "'node_slot' and 'node_index'", f"K={K} nodes", f"found {K + 1}")
    slot = d["node_slot"].copy()
    slot[tuple(d["node_index"][5])] = -1   # a stored node loses its row
    refused(variant(tmp_path, d, node_slot=slot), "'node_slot' and 'node_index'", "= -1 for k = 5")
    refused(variant(tmp_path, d, node_index=np.concatenate([d["node_index"][:1]] * K)), "'node_slot' and 'node_index'")


def test_degenerate_light_polygon(cache, tmp_path):
    v = cache[4]["lights_vertices"].copy()
    v[:4] = v[0]
    refused(variant(tmp_path, cache[4], lights_vertices=v), "'lights_*'", "polygon 0")


# --------------------------------------------------------------------------- version, format, meta

def test_version(cache, tmp_path):
    d = cache[4]
    newer = CACHE_VERSION + 1
    refused(variant(tmp_path, d, version=np.array(newer)), f"version {newer}", "knows versions 1, 2, 3")
    refused(variant(tmp_path, d, version=np.array(0)), "version 0")
    refused(variant(tmp_path, d, version=np.array(1.0)), "array 'version'", "dtype integer")
    refused(variant(tmp_path, d, version=np.array([1])), "array 'version'", "shape")
    refused(variant(tmp_path, d, version=np.array("1")), "array 'version'", "dtype integer")
    # a newer version is refused by its number even when its arrays differ
    refused(variant(tmp_path, d, version=np.array(newer), node_blocks=None, new=np.zeros(2)), f"version {newer}")


def test_a_version_2_cache_loads_with_nothing_drawn_beyond_radiance(cache, tmp_path):
    d = cache[4]
    assert load_cache(cache[0]).lights.occludes.tolist() == [True, False]
    old = load_cache(variant(tmp_path, d, version=np.array(2), **{n: None for n in VERSION_3_ARRAYS}))
    assert old.version == 2 and old.glossy_draw() is None and len(old.emitters_triangles) == 0
    assert not old.lights.occludes.any()
    assert old.receiver_culled.shape == (len(old.receiver_positions),) and not old.receiver_culled.any()
    np.testing.assert_array_equal(old.drawing()["radiance"], old.receiver_radiance + old.receiver_emission)
    refused(variant(tmp_path, d, version=np.array(2)), "unexpected array", "'glossy_coefficients'")
    refused(variant(tmp_path, d, glossy_f0=None), "missing array", "'glossy_f0'")


def test_the_drawing_arrays_are_checked(cache, tmp_path):
    d = cache[4]
    rows = d["glossy_receivers"].copy()
    rows[1] = rows[0]
    refused(variant(tmp_path, d, glossy_receivers=rows), "'glossy_receivers'", "at most once")
    rows[1] = 10 ** 6
    refused(variant(tmp_path, d, glossy_receivers=rows), "'glossy_receivers'", "< M=")
    refused(variant(tmp_path, d, glossy_order=np.array(9)), "'glossy_order'", "0..8")
    refused(variant(tmp_path, d, glossy_window=np.array("gauss")), "'glossy_window'", "hanning")
    refused(variant(tmp_path, d, glossy_coefficients=d["glossy_coefficients"][:, :-1]), "'glossy_coefficients'",
            "shape")
    refused(variant(tmp_path, d, emitters_triangles=d["emitters_triangles"] + 4), "'emitters_triangles'", "< E=4")
    refused(variant(tmp_path, d, receiver_culled=d["receiver_culled"][:-1]), "'receiver_culled'", "shape")


def test_a_version_1_cache_loads_with_no_emission_and_only_with_its_own_arrays(cache, tmp_path):
    d = cache[4]
    old_names = CACHE_VERSIONS_READ[1]
    assert old_names[0] == "receiver_emission" and len(old_names) == 7 + len(VERSION_3_ARRAYS)
    old = load_cache(variant(tmp_path, d, version=np.array(1), **{n: None for n in old_names}))
    assert old.version == 1 and old.receiver_emission.shape == old.receiver_positions.shape
    assert not old.receiver_emission.any()
    np.testing.assert_array_equal(old.receiver_radiance, load_cache(cache[0]).receiver_radiance)
    # a version-1 cache with the version-2 array is not version 1; a version-2 one must have it
    refused(variant(tmp_path, d, version=np.array(1)), "unexpected array", *[repr(n) for n in old_names[:7]])
    assert len(old.lights.spheres) == 0
    refused(variant(tmp_path, d, receiver_emission=None), "missing array", "'receiver_emission'")


def test_format(cache, tmp_path):
    d = cache[4]
    refused(variant(tmp_path, d, format=np.array("some-other-cache")), "not a shgrad lighting cache",
            "'format'", "some-other-cache")
    refused(variant(tmp_path, d, format=np.array([CACHE_FORMAT])), "not a shgrad lighting cache", "shape")


def test_meta_json(cache, tmp_path):
    d = cache[4]
    refused(variant(tmp_path, d, meta_json=np.array('{"frame": 7,')), "array 'meta_json'", "JSON")
    refused(variant(tmp_path, d, meta_json=np.array("[1, 2]")), "array 'meta_json'", "JSON object", "list")
    refused(variant(tmp_path, d, meta_json=np.array("[" * 100000 + "]" * 100000)), "array 'meta_json'")
    refused(variant(tmp_path, d, meta_json=np.array(3)), "array 'meta_json'", "dtype str")


# --------------------------------------------------------------------------- hostile archive members

class _Tripwire:
    def __reduce__(self):
        return exec, ("import builtins; builtins._shgrad_unpickled = True",)


def test_never_unpickles(cache, tmp_path):
    obj = np.empty((), dtype=object)
    obj[()] = _Tripwire()
    p = tmp_path / "pickle.npz"
    with open(p, "wb") as f:
        np.savez(f, **dict(cache[4], meta_json=obj))
    refused(p, "array 'meta_json'", "cannot be read")
    assert not hasattr(builtins, "_shgrad_unpickled")


def test_members_that_are_not_exactly_one_npy_array(cache, tmp_path):
    d = cache[4]
    buf = io.BytesIO()
    np.save(buf, d["grid_lo"])
    for name, content, words in [("grid_lo.npy", buf.getvalue() + b"\0" * 8, "more bytes than its array"),
                                 ("grid_lo.npy", b"not an npy file", "cannot be read"),
                                 ("grid_lo", buf.getvalue(), "cannot be read")]:
        p = tmp_path / "m.npz"
        save(p, {k: v for k, v in d.items() if k != "grid_lo"})
        with zipfile.ZipFile(p, "a") as zf:
            zf.writestr(name, content)
        refused(p, "array 'grid_lo'", words)
