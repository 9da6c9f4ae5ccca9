"""Runtime state of the preview: what was baked, for which scene, and the
work in flight.

A PreviewBake holds numpy arrays and native handles, which Blender's
properties cannot store, and it must never be saved into a .blend (a file
opened later would show lighting for whatever the scene was when it was
saved). So the preview lives here, in module memory, keyed by scene name,
and is dropped on file load. ``Scene.shgrad`` holds only the user's settings.

Replacing a preview is one dictionary assignment on the main thread: a bake
that fails or is cancelled never reaches it, so the previous preview stays
exactly as it was.
"""
from __future__ import annotations

import hashlib
import threading
import time
import traceback
from dataclasses import dataclass, field

import numpy as np

from ..core import Cancelled, PlanRefused, ShgradError, new_job, pipeline
from ..core.bake import PreviewBake
from ..core.settings import BakeSettings


def light_fingerprint(lights) -> bytes:
    """Identity of a light set's content (polygons, spheres, the environment).

    collect_lights() returns the lights without collect's light_key, so the
    cheap light-only path of the live handler compares this instead; both
    paths use it, so they agree with each other."""
    h = hashlib.blake2b(digest_size=16)
    sp = lights.spheres
    env = () if lights.environment is None else (lights.environment,)
    for a in (lights.vertices, lights.counts, lights.radiance, lights.two_sided, lights.occludes, sp.centres,
              sp.radii, sp.radiance, sp.soft, sp.cone_rows(), *env):
        arr = np.ascontiguousarray(a)
        h.update(str(arr.dtype).encode() + str(arr.shape).encode())
        h.update(arr.tobytes())
    return h.digest()


@dataclass(eq=False)
class Preview:
    """One scene's baked preview and what the panel says about it."""
    bake: PreviewBake
    collected: object                 # the CollectedScene the bake was made from (lights updated live)
    radiance: np.ndarray              # (M, 3) float64, receivers' original order
    light_key: bytes
    receiver_key: bytes
    settings: BakeSettings
    bake_seconds: float
    plan_seconds: float
    # Bumped on every change, so the overlay re-uploads only what changed.
    radiance_version: int = 0
    geometry_version: int = 0
    stale: str = ""                   # non-empty: why the preview no longer matches the scene
    light_fingerprint: bytes = b""    # of the lights the radiance is for (see light_fingerprint())
    light_objects: list = field(default_factory=list)     # names of the objects that gave lights
    light_left_out: list = field(default_factory=list)    # (object, reason) for lights collect skipped
    light_notes: list = field(default_factory=list)
    light_seen: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))   # per light: drawn as an emitter
    last_update_seconds: float = 0.0  # the latest live light edit, handler time
    last_update_polygons: int = 0     # polygons that edit evaluated
    updates: int = 0

    @property
    def plan(self):
        return self.bake.plan


_previews: dict[str, Preview] = {}
_lock = threading.Lock()   # guards _previews against the panel/overlay reading mid-swap


def radiance_buffer(preview: Preview):
    """The preview's own radiance array when a shade can write into it (a fresh 1.3 M-vertex
    array would cost its page faults at every edit), else None."""
    out, M = preview.radiance, len(preview.bake.receivers)
    if (isinstance(out, np.ndarray) and out.shape == (M, 3) and out.dtype == np.float64
            and out.flags.c_contiguous and out.flags.writeable):
        return out
    return None


def get(scene_name: str) -> Preview | None:
    return _previews.get(scene_name)


def install(scene_name: str, preview: Preview) -> None:
    old = _previews.get(scene_name)
    if old is not None:
        # versions keep counting, so an overlay holding the old numbers re-uploads
        preview.radiance_version = old.radiance_version + 1
        preview.geometry_version = old.geometry_version + 1
    with _lock:
        _previews[scene_name] = preview


def clear(scene_name: str) -> bool:
    with _lock:
        return _previews.pop(scene_name, None) is not None


def clear_all() -> None:
    with _lock:
        _previews.clear()


def scene_names() -> list[str]:
    return list(_previews)


# The latest outcome per scene (level, text), for the panel. Kept here and not
# in a Scene property: writing a property from a depsgraph handler would tag
# the scene and trigger another depsgraph update.
_messages: dict[str, tuple[str, str]] = {}


def set_message(scene_name: str, level: str, text: str) -> None:
    _messages[scene_name] = (level, text)


def message(scene_name: str) -> tuple[str, str] | None:
    return _messages.get(scene_name)


def clear_messages() -> None:
    _messages.clear()


# ---------------------------------------------------------------- bake work

@dataclass(eq=False)
class BakeResult:
    bake: PreviewBake
    radiance: np.ndarray
    plan_seconds: float
    bake_seconds: float


# receivers above this many vertices get their first preview before their preview mesh (BakeJob)
DEFER_PREVIEW_MESH_VERTICES = 300_000


class BakeJob:
    """Plan + (shadow trace) + bake of already-collected arrays, on any thread.

    Touches no bpy: the scene was collected on the main thread before, and the
    result is installed on the main thread after (``finish_bake``). The receivers
    are refined into the preview mesh first (core/refine.py; from the installed
    preview's mesh while the receivers are the same), and ``collected`` is then
    that refined scene. The native
    Job reports progress and stops the native loops on cancel; the plan itself
    runs in Python/numpy without a cancel hook, so a cancel during planning
    takes effect when the plan returns (the bake then never starts).

    With settings.shadows the trace runs between plan and bake (phase "tracing
    shadows"), through the previous preview's ShadowedTransferCache
    (``shadow_cache``) so that only changed objects re-trace; the bake then
    finds the traced rows in the cache. One progress bar: planning is the first
    tenth, the trace and the bake share the rest by the plan's estimates.
    """

    def __init__(self, collected, settings: BakeSettings, shadow_cache=None, previous_scene=None,
                 only_if_refined: bool = False, defer_dense: bool = False):
        self.collected = collected
        self.previous_scene = previous_scene   # the installed preview's scene: its preview mesh is refined on
        # a re-check after light edits: stop after refinement when it adds no point to the preview mesh
        self.only_if_refined = only_if_refined
        self.unchanged = False
        # a first bake of receivers this dense skips the preview mesh: the preview shows as fast as
        # before it existed, and the re-check (baking.schedule_refinement) makes it in the
        # background right after, re-baking only if it adds points or changes sides
        self.deferred_mesh = False
        self.defer_dense = defer_dense     # may it (interactive sessions: a timer runs the re-check)
        self.settings = settings
        self.shadow_cache = shadow_cache
        self.trace_seconds = 0.0
        self.trace_message = ""
        self.job = new_job()
        self.result: BakeResult | None = None
        self.error: BaseException | None = None
        self.error_detail = ""
        self.phase = "waiting"
        self._cancel = False
        self._thread: threading.Thread | None = None
        self._trace_share = 0.0      # the trace's part of the progress after planning

    # -- control (main thread)
    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="shgrad-bake", daemon=True)
        self._thread.start()

    def cancel(self) -> None:
        """Safe from any thread; returns at once. The worker stops at its next check."""
        self._cancel = True
        self.job.cancel()

    @property
    def cancelled(self) -> bool:
        return self._cancel

    def done(self) -> bool:
        return self._thread is None or not self._thread.is_alive()

    def join(self, timeout=None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def progress(self) -> float:
        """0..1, for the progress bar: planning counts as the first tenth."""
        if self.phase == "planning" or self.phase == "waiting":
            return 0.0
        if self.phase == "done":
            return 1.0
        total = max(int(self.job.total), 1)
        native = min(int(self.job.progress) / total, 1.0)
        share = self._trace_share
        if self.phase == "tracing shadows":
            return 0.1 + 0.9 * share * native
        return 0.1 + 0.9 * (share + (1 - share) * native)

    # -- the work (worker thread, or the caller's thread when run synchronously)
    def run(self) -> None:
        try:
            self.result = self._work()
        except BaseException as exc:  # every outcome is reported by finish_bake on the main thread
            self.error = exc
            if not isinstance(exc, ShgradError):
                self.error_detail = traceback.format_exc()
        finally:
            self.phase = "done"

    def _check_cancel(self, when: str) -> None:
        if self._cancel or self.job.cancelled:
            raise Cancelled(f"cancelled {when}")

    def _work(self) -> BakeResult:
        c, s = self.collected, self.settings
        self._check_cancel("before planning")
        self.phase = "planning"
        t0 = time.perf_counter()
        # the preview mesh: sample points where the lighting needs them (what finish_bake installs
        # and the overlay draws)
        if self.defer_dense and self.previous_scene is None and not self.only_if_refined and \
                len(c.receivers) > DEFER_PREVIEW_MESH_VERTICES:
            self.deferred_mesh = True
            note = (f"preview mesh deferred: {len(c.receivers)} receiver vertices are shaded as they are first; "
                    f"the preview mesh (sides, sample points) follows in the background")
        else:
            c, refinement = pipeline.preview_mesh(c, s, previous=self.previous_scene)
            note = refinement.describe()
            if self.only_if_refined and self.previous_scene is not None \
                    and len(c.receivers) == len(self.previous_scene.receivers) \
                    and np.array_equal(c.receivers.normals, self.previous_scene.receivers.normals):
                self.unchanged = True
                return None
        self.collected = c
        times, planned = {}, []

        def stage(name, fn):   # (pipeline.bake_scene's steps: phases, cancels and times as the bar shows them)
            if name == "trace shadows":
                self._check_cancel("after planning")
                plan = planned[0]
                grid_guess = 0.3e-6 * plan.light_node_pairs + 5e-6 * plan.stiff_vertex_light_pairs
                self._trace_share = plan.shadow_seconds / max(plan.shadow_seconds + grid_guess, 1e-9)
                self.phase = "tracing shadows"
            elif name == "bake":
                self._check_cancel("after tracing" if "trace shadows" in times else "after planning")
                self.phase = "baking"
            t = time.perf_counter()
            result = fn()
            times[name] = time.perf_counter() - t
            if name == "plan":
                planned[:] = [result, time.perf_counter()]
            elif name == "trace shadows":
                # kept even if the bake is cancelled: the next bake finds these rows traced
                self.shadow_cache, self.trace_seconds = result, times[name]
                self.trace_message = result.message   # the bake's own lookup then says "cached"
            return result

        done = pipeline.bake_scene(c, s, refine=False, plan_note=note, shadow_cache=self.shadow_cache, job=self.job,
                                   stage=stage)
        radiance = done.bake.radiance()
        self._check_cancel("after baking")
        t1 = planned[1]
        return BakeResult(done.bake, radiance, t1 - t0, time.perf_counter() - t1)


def describe_error(exc: BaseException) -> str:
    """One line for the user. Core errors already name the object or polygon."""
    if isinstance(exc, PlanRefused):
        return f"Bake refused: {exc}"
    if isinstance(exc, (ShgradError, ValueError)):
        return str(exc)
    return f"Unexpected error ({type(exc).__name__}): {exc}"
