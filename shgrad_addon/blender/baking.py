"""The bake, end to end, as the operator and the live handler both run it:
collect on the main thread, plan + bake on a worker (or inline when headless),
install on the main thread.

Blender's data is not thread-safe, so the split is strict: ``collect_for_bake``
and ``finish_bake`` run on the main thread and touch bpy; ``BakeJob.run``
(state.py) sees only the collected numpy arrays.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import bpy

from ..core import Cancelled, InvalidInputError, ShgradError, plan_scene
from ..core.bake import PreviewBake, ShadowInputs, shadowed_transfer
from . import overlay, state

# Bakes in flight, by scene name (one at a time per scene).
running: dict[str, state.BakeJob] = {}


def _collect_module():
    # Imported when first needed, not at add-on import: collection is its own
    # module (owned separately) and needs a depsgraph anyway.
    from . import collect
    return collect


@dataclass
class Settings(state.BakeSettings):
    """BakeSettings plus the shadow switch (Scene.shgrad.shadows)."""
    shadows: bool = False


def settings_of(scene) -> state.BakeSettings:
    p = scene.shgrad
    return Settings(tolerance=float(p.tolerance),
                    order=None if p.order_mode == 'AUTO' else int(p.order),
                    max_nodes_per_axis=int(p.grid_detail),
                    shadows=bool(getattr(p, "shadows", False)))


class ShadowedBakeJob(state.BakeJob):
    """state.BakeJob with shadowed transfer: plan (with the ray count), trace (phase
    "tracing shadows", through the previous preview's ShadowedTransferCache so that only
    changed objects re-trace), then the bake, which finds the traced rows in the cache.
    One progress bar: planning is the first tenth, the trace and the bake share the rest
    by the plan's estimates. No bpy here either: it runs on the worker thread."""

    def __init__(self, collected, settings, shadow_cache=None):
        super().__init__(collected, settings)
        self.shadow_cache = shadow_cache
        self.trace_seconds = 0.0
        self._trace_share = 0.5

    def progress(self) -> float:
        base = super().progress()
        if self.phase == "tracing shadows":
            return 0.1 + self._trace_share * (base - 0.1)
        if self.phase == "baking":
            return 0.1 + 0.9 * self._trace_share + (1 - self._trace_share) * (base - 0.1)
        return base

    def _work(self) -> state.BakeResult:
        c, s = self.collected, self.settings
        if self._cancel:
            raise Cancelled("cancelled before planning")
        self.phase = "planning"
        t0 = time.perf_counter()
        plan = plan_scene(c.lights, c.receivers, s.tolerance, order=s.order, max_nodes_per_axis=s.max_nodes_per_axis,
                          shadows=True, occluder_triangles=len(c.receiver_triangles))
        t1 = time.perf_counter()
        if self._cancel:
            raise Cancelled("cancelled after planning")
        shadows = ShadowInputs.from_receiver_mesh(c.receivers, c.receiver_triangles, c.receiver_objects)
        grid_guess = 0.3e-6 * plan.light_node_pairs + 5e-6 * plan.stiff_vertex_light_pairs
        self._trace_share = plan.shadow_seconds / max(plan.shadow_seconds + grid_guess, 1e-9)
        self.phase = "tracing shadows"
        _, cache = shadowed_transfer(plan, c.receivers, shadows, self.shadow_cache, job=self.job)
        self.shadow_cache = cache
        self.trace_seconds = time.perf_counter() - t1
        if self._cancel or self.job.cancelled:
            raise Cancelled("cancelled")
        self.phase = "baking"
        bake = PreviewBake.build(plan, c.lights, c.receivers, job=self.job, shadows=shadows, shadow_cache=cache)
        radiance = bake.radiance()
        if self._cancel or self.job.cancelled:
            raise Cancelled("cancelled")
        return state.BakeResult(bake, radiance, t1 - t0, time.perf_counter() - t1)


def collect_scene(depsgraph):
    return _collect_module().collect_scene(depsgraph)


def collect_lights(depsgraph):
    return _collect_module().collect_lights(depsgraph)


def check_lights(lights, left_out) -> None:
    if len(lights) == 0:
        skipped = "; ".join(f"{name}: {why}" for name, why in list(left_out)[:5])
        raise InvalidInputError("no polygonal lights found (emissive meshes or Area lights)"
                                + (f"; left out: {skipped}" if skipped else ""))


def check_collected(collected) -> None:
    """Refuses scenes the plan cannot do anything useful with, naming what was left out."""
    if len(collected.receivers) == 0:
        raise InvalidInputError("no receivers: the scene has no visible non-emissive mesh to light")
    check_lights(collected.lights, collected.left_out)


def collect_for_bake(context_or_scene, depsgraph=None):
    """Main thread. Returns (collected, settings); raises ShgradError/ValueError with a message for the user."""
    scene = getattr(context_or_scene, "scene", context_or_scene)
    if depsgraph is None:
        depsgraph = bpy.context.evaluated_depsgraph_get()
    collected = collect_scene(depsgraph)
    check_collected(collected)
    return collected, settings_of(scene)


def start_job(scene, collected, settings, *, threaded: bool) -> state.BakeJob:
    if getattr(settings, "shadows", False):
        previous = state.get(scene.name)
        job = ShadowedBakeJob(collected, settings,
                              getattr(previous.bake, "shadow_cache", None) if previous is not None else None)
    else:
        job = state.BakeJob(collected, settings)
    running[scene.name] = job
    if threaded:
        job.start()
    else:
        job.run()
    return job


def finish_bake(scene, job: state.BakeJob) -> tuple[str, str]:
    """Main thread, after the job ended. Installs a successful result; on failure
    or cancel leaves the previous preview untouched. Returns (level, message)
    with level one of 'INFO', 'WARNING', 'ERROR', 'CANCELLED'."""
    if running.get(scene.name) is not job:
        # cancel_all() let go of it (a file was loaded, the add-on disabled):
        # its result belongs to data that is gone
        return 'CANCELLED', "Bake abandoned: the file or add-on changed while it ran"
    del running[scene.name]
    if job.error is not None:
        from ..core import Cancelled
        if isinstance(job.error, Cancelled):
            return 'CANCELLED', "Bake cancelled; the previous preview is kept"
        msg = state.describe_error(job.error)
        if job.error_detail:
            print("shgrad: bake failed\n" + job.error_detail)  # the traceback goes to the console only
        return 'ERROR', msg + ("; the previous preview is kept" if state.get(scene.name) else "")
    r, c = job.result, job.collected
    preview = state.Preview(r.bake, c, r.radiance, c.light_key, c.receiver_key, job.settings,
                            bake_seconds=r.bake_seconds, plan_seconds=r.plan_seconds,
                            light_fingerprint=state.light_fingerprint(c.lights),
                            light_objects=list(c.light_objects),
                            light_left_out=list(c.left_out), light_notes=list(c.notes))
    state.install(scene.name, preview)
    overlay.sync()
    plan = r.bake.plan
    shadow = ""
    if getattr(r.bake, "shadowed", False):
        cache = r.bake.shadow_cache
        shadow = (f"; shadows {plan.shadow_rays} rays/vertex, {getattr(job, 'trace_seconds', 0.0):.2f} s "
                  f"({cache.message})")
    return 'INFO', (f"shgrad: baked {len(plan.kept)} of {len(c.lights)} lights onto {len(c.receivers)} vertices "
                    f"in {r.plan_seconds + r.bake_seconds:.2f} s (order {plan.order}, {plan.nodes} nodes){shadow}")


def bake_now(scene, depsgraph=None) -> tuple[str, str]:
    """Synchronous bake (headless, batch, EXEC_DEFAULT, re-bake in background mode)."""
    try:
        collected, settings = collect_for_bake(scene, depsgraph)
    except (ShgradError, ValueError) as exc:
        return 'ERROR', state.describe_error(exc)
    return finish_bake(scene, start_job(scene, collected, settings, threaded=False))


# ------------------------------------------------------ timer-driven re-bake

def _poll_background_job(scene_name: str, job: state.BakeJob):
    """bpy.app.timers callback for a re-bake started by the live handler (no operator to drive it)."""
    if not job.done():
        return 0.2
    scene = bpy.data.scenes.get(scene_name)
    if scene is None or running.get(scene_name) is not job:
        return None  # the scene went away, or a file load cancelled the job
    level, msg = finish_bake(scene, job)
    state.set_message(scene_name, level, msg)
    overlay.tag_redraw()
    return None


def rebake_in_background(scene, depsgraph) -> None:
    """Re-plan after a receiver change. With a UI: a worker thread polled by a
    timer, the old preview hidden meanwhile. Headless (no event loop to run
    timers): inline."""
    if scene.name in running:
        return
    if bpy.app.background:
        level, msg = bake_now(scene, depsgraph)
        state.set_message(scene.name, level, msg)
        return
    try:
        collected, settings = collect_for_bake(scene, depsgraph)
    except (ShgradError, ValueError) as exc:
        state.set_message(scene.name, 'ERROR', state.describe_error(exc))
        return
    job = start_job(scene, collected, settings, threaded=True)
    name = scene.name  # not the scene itself: undo may replace the ID while the job runs
    bpy.app.timers.register(lambda: _poll_background_job(name, job), first_interval=0.2)


def cancel_all(wait: bool = True) -> None:
    """Stops every bake in flight (file load, unregister): no thread outlives its job."""
    for name, job in list(running.items()):
        job.cancel()
        if wait:
            job.join()
        running.pop(name, None)
