"""Hostile input and concurrency: random and malformed arrays end in a clean
error or finite output; progress and cancel work from another thread while
the GIL is released; the AddressSanitizer build survives its fuzz run."""
from __future__ import annotations

import shutil
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from shgrad_addon.core import Cancelled, LightSet, ShgradError, new_job, sh_eval

ROOT = Path(__file__).resolve().parents[2]

HOSTILE_VALUES = np.array([0.0, -0.0, 1.0, -1.0, 1e-300, 5e-324, 1e-12, 1e12, 1e13, 1e300, -1e300,
                           np.nan, np.inf, -np.inf])


def hostile_polygons(rng, n):
    """Polygons mixing ordinary, tiny, huge, degenerate, non-planar, duplicated and special values."""
    counts = rng.integers(0, 40, n)
    verts = []
    for E in counts:
        kind = rng.integers(6)
        if kind == 0:
            v = rng.normal(size=(E, 3))                                  # random: mostly non-planar
        elif kind == 1:
            v = np.c_[rng.normal(size=(E, 2)), np.full(E, 2.0)]          # planar, possibly self-intersecting
        elif kind == 2:
            v = np.c_[rng.normal(size=(E, 2)) * 1e-9, np.full(E, 1e-3)]  # tiny, near the points
        elif kind == 3:
            v = np.repeat(rng.normal(size=(1, 3)), E, axis=0)           # all one point
        elif kind == 4:
            v = rng.choice(HOSTILE_VALUES, size=(E, 3))                  # special values
        else:
            v = np.c_[rng.normal(size=(E, 2)) * 1e6, np.full(E, -5.0)]   # huge
        verts.append(v.reshape(-1, 3))
    return np.concatenate(verts) if verts else np.zeros((0, 3)), counts


@pytest.mark.parametrize("seed", range(12))
def test_random_hostile_lights_end_in_a_clear_error_or_finite_results(seed):
    rng = np.random.default_rng(seed)
    points = np.concatenate([rng.normal(size=(20, 3)) * 3, rng.choice(HOSTILE_VALUES[:10], size=(4, 3)),
                             np.zeros((1, 3))])
    for trial in range(25):
        verts, counts = hostile_polygons(rng, int(rng.integers(1, 5)))
        radiance = rng.choice(np.r_[HOSTILE_VALUES[:9], 0.5, 2.0], size=(len(counts), 3))
        try:
            lights = LightSet.from_polygons(verts, counts, radiance, two_sided=rng.integers(0, 2, len(counts)))
            c, g = sh_eval(points, lights, int(rng.integers(1, 17)))
        except (ValueError, TypeError) as exc:
            assert isinstance(exc, ShgradError) and str(exc)
            continue
        assert np.isfinite(c).all() and np.isfinite(g).all()


def test_points_on_vertices_edges_and_planes_give_finite_zero_or_real_values():
    quad = np.array([[0, 0, 0.0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    lights = LightSet.from_polygons(quad, [4], [[1, 2, 3]], two_sided=True)
    pts = np.r_[quad, (quad + np.roll(quad, -1, 0)) / 2, [[0.5, 0.5, 0], [3, 3, 0], [0.5, 0.5, 1e-300]]]
    c, g = sh_eval(pts, lights, 16)
    assert np.isfinite(c).all() and np.isfinite(g).all()
    assert not c[:-1].any() and not g[:-1].any()  # in the light's plane: nothing is seen


def busy_scene():
    rng = np.random.default_rng(3)
    P = 200
    v = rng.uniform(-1, 1, (P, 3, 3)) * 0.5 + rng.uniform(-4, 4, (P, 1, 3))
    return LightSet.from_polygons(v.reshape(-1, 3), [3] * P, np.ones((P, 3)), True), rng.uniform(-1, 1, (4000, 3))


def test_progress_is_visible_from_another_thread_while_the_gil_is_released():
    lights, pts = busy_scene()
    job = new_job()
    seen, ticks = [], [0]
    worker = threading.Thread(target=lambda: sh_eval(pts, lights, 9, job=job, threads=1))
    worker.start()
    while worker.is_alive():
        seen.append(job.progress)
        ticks[0] += 1  # this loop only runs if the evaluating thread let go of the GIL
        time.sleep(0.002)
    worker.join()
    assert job.total == len(pts) and job.progress == len(pts)
    intermediate = [s for s in seen if 0 < s < len(pts)]
    assert ticks[0] > 3 and intermediate, "no intermediate progress was observed"
    assert intermediate == sorted(intermediate)


def test_cancel_from_another_thread_stops_the_work_early():
    lights, pts = busy_scene()
    pts = np.repeat(pts, 10, axis=0)
    job = new_job()
    threading.Timer(0.05, job.cancel).start()
    t0 = time.perf_counter()
    with pytest.raises(Cancelled):
        sh_eval(pts, lights, 9, job=job)
    assert job.cancelled and job.progress < len(pts)
    assert time.perf_counter() - t0 < 5.0


def test_a_job_cancelled_before_the_start_does_nothing():
    lights, pts = busy_scene()
    job = new_job()
    job.cancel()
    with pytest.raises(Cancelled):
        sh_eval(pts, lights, 3, job=job)
    assert job.progress == 0


def test_evaluations_from_several_python_threads_are_serialised_safely():
    lights, pts = busy_scene()
    ref = sh_eval(pts[:300], lights, 5, gradients=False)
    results = [None] * 4

    def run(i):
        results[i] = sh_eval(pts[:300], lights, 5, gradients=False)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for r in results:
        assert np.array_equal(r, ref)


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is needed for the sanitizer build")
def test_the_c_api_survives_fuzzing_under_address_and_undefined_behaviour_sanitizers():
    run = subprocess.run(["bash", str(ROOT / "native" / "tests" / "sanitize.sh"), "4000"], capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "fuzz: ok" in run.stdout


def test_ctrl_c_in_the_calling_thread_cancels_a_long_evaluation():
    import _thread
    import signal

    lights, pts = busy_scene()
    pts = np.repeat(pts, 20, axis=0)  # ~10 s of work at N = 9 if it were not cancelled
    job = new_job()
    # Python's own Ctrl-C handler for the test: a process started in the background by a
    # non-interactive shell inherits SIGINT ignored, and interrupt_main then does nothing
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        threading.Timer(0.2, _thread.interrupt_main).start()
        t0 = time.perf_counter()
        with pytest.raises(KeyboardInterrupt):
            sh_eval(pts, lights, 9, job=job)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert job.cancelled and 0 < job.progress < len(pts)
    assert time.perf_counter() - t0 < 3.0
    # the pool is free again and computes correctly afterwards
    small = sh_eval(pts[:5], lights, 3, gradients=False)
    assert np.isfinite(small).all()
