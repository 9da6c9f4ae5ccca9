"""The bake, end to end, as the operator and the live handler both run it:
collect on the main thread, plan + bake on a worker (or inline when headless),
install on the main thread.

Blender's data is not thread-safe, so the split is strict: ``collect_for_bake``
and ``finish_bake`` run on the main thread and touch bpy; ``BakeJob.run``
(state.py) sees only the collected numpy arrays.
"""
from __future__ import annotations

import time

import bpy
import numpy as np

from ..core import InvalidInputError, ShgradError
from ..core.settings import OPTIONS, BakeSettings
from ..core.shadow import describe_band_limit
from . import overlay, state

# Bakes in flight, by scene name (one at a time per scene).
running: dict[str, state.BakeJob] = {}


def _resync_missing(scene, *, rebake: bool = True) -> str:
    raise RuntimeError("shgrad: blender/handlers.py is not loaded, so a finished bake cannot re-sync its preview")


# How finish_bake brings a preview in line with the scene: handlers.resync, which handlers.py
# hands over when it is imported (register() always imports it). Handed over, not imported
# here: handlers calls into this module, and importing it back would make a cycle.
_resync = _resync_missing


def set_resync(resync) -> None:
    """handlers.py gives finish_bake its full re-sync: resync(scene, *, rebake: bool) -> str."""
    global _resync
    _resync = resync


def _collect_module():
    # Imported when first needed, not at add-on import: collection is its own
    # module (owned separately) and needs a depsgraph anyway.
    from . import collect
    return collect


def settings_of(scene) -> BakeSettings:
    """The panel's values as the bake's settings (core/settings.py: the batch command's too)."""
    p = scene.shgrad
    values = {o.name: getattr(p, o.name) for o in OPTIONS}
    if p.order_mode == 'AUTO':
        values["order"] = None
    return BakeSettings.from_values(values)


def collect_scene(depsgraph, **kw):
    return _collect_module().collect_scene(depsgraph, **kw)


def collect_lights(depsgraph):
    return _collect_module().collect_lights(depsgraph)


def check_lights(lights, left_out) -> None:
    if lights.light_count == 0:
        skipped = "; ".join(f"{name}: {why}" for name, why in list(left_out)[:5])
        raise InvalidInputError("no previewable lights found (emissive meshes, Area or Point lights)"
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
    settings = settings_of(scene)
    collected = collect_scene(depsgraph, polygon_tolerance=settings.polygon_tolerance)
    check_collected(collected)
    return collected, settings


def start_job(scene, collected, settings, *, threaded: bool, only_if_refined: bool = False) -> state.BakeJob:
    previous = state.get(scene.name)
    job = state.BakeJob(collected, settings,
                        getattr(previous.bake, "shadow_cache", None) if previous is not None and settings.shadows
                        else None, previous_scene=previous.collected if previous is not None else None,
                        only_if_refined=only_if_refined, defer_dense=not bpy.app.background)
    running[scene.name] = job
    if threaded:
        job.start()
    else:
        job.run()
    return job


def finish_bake(scene, job: state.BakeJob) -> tuple[str, str]:
    """Main thread, after the job ended: every bake ends here (the operator's modal
    and execute, the re-bake timer, inline bakes). Installs a successful result; on
    failure or cancel leaves the previous preview as it was. Then, whatever the
    level, brings the preview (new or kept) in line with the scene: the live
    handler skips every edit while a bake of the scene runs (handlers.sync), so
    lights moved meanwhile are applied now. After a failure or cancel a receiver
    change only marks the kept preview stale: a re-bake would repeat the failure,
    or undo the user's Esc. Returns (level, message) with level one of 'INFO',
    'WARNING', 'ERROR', 'CANCELLED'."""
    if running.get(scene.name) is not job:
        # cancel_all() let go of it (a file was loaded, the add-on disabled):
        # its result belongs to data that is gone
        return 'CANCELLED', "Bake abandoned: the file or add-on changed while it ran"
    level, message = _install_result(scene, job)
    _resync(scene, rebake=level in ('INFO', 'WARNING'))
    if job.deferred_mesh and level in ('INFO', 'WARNING'):
        schedule_refinement(scene, now=True)
    return level, message


def _install_result(scene, job: state.BakeJob) -> tuple[str, str]:
    del running[scene.name]
    if job.error is not None:
        from ..core import Cancelled
        if isinstance(job.error, Cancelled):
            return 'CANCELLED', "Bake cancelled; the previous preview is kept"
        msg = state.describe_error(job.error)
        if job.error_detail:
            print("shgrad: bake failed\n" + job.error_detail)  # the traceback goes to the console only
        return 'ERROR', msg + ("; the previous preview is kept" if state.get(scene.name) else "")
    if job.unchanged:
        return 'INFO', "shgrad: the preview's sample points still meet the tolerance for the lights as they are"
    r, c = job.result, job.collected
    preview = state.Preview(r.bake, c, r.radiance, c.light_key, c.receiver_key, job.settings,
                            bake_seconds=r.bake_seconds, plan_seconds=r.plan_seconds,
                            light_fingerprint=state.light_fingerprint(c.lights),
                            light_objects=list(c.light_objects),
                            light_left_out=list(c.left_out), light_notes=list(c.notes),
                            light_seen=np.asarray(c.light_seen, dtype=bool))
    state.install(scene.name, preview)
    overlay.sync()
    plan = r.bake.plan
    shadow = ""
    if getattr(r.bake, "shadowed", False):
        cache = r.bake.shadow_cache
        shadow = (f"; shadows {plan.shadow_rays} rays/vertex, {job.trace_seconds:.2f} s "
                  f"({job.trace_message or cache.message})")
        band = describe_band_limit(r.bake.shadow_band_error)
        if band:
            shadow = f"{shadow}; {band}"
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


# ------------------------------------------------------ shadows after light edits

SETTLE_DELAY = 0.15          # seconds without a light edit before a shadowed preview's visibility settles
_settle_due: dict[str, float] = {}
_settling: dict[str, tuple] = {}   # scene name -> (thread, job, bake, lights) of a settle in flight


def settling(scene_name: str) -> bool:
    """Is a shadowed preview's visibility behind its lights (the panel says "refining shadows")?"""
    preview = state.get(scene_name)
    return bool(getattr(getattr(preview, "bake", None), "visibility_stale", False))


def schedule_settle(scene) -> None:
    """After a light edit of a shadowed preview (drawn meanwhile with the rows traced for the
    lights before the drag, core PreviewBake.update(retrace=False)): once edits pause for
    SETTLE_DELAY, a worker re-traces the receivers whose rays can meet a moved light's old or
    new surface (the cache's work, no bpy), then the main thread takes the rows that changed
    and reshades them. An edit meanwhile cancels the worker (the cache is left as it was)."""
    name = scene.name
    flight = _settling.pop(name, None)
    if flight is not None:
        flight[1].cancel()
    first = name not in _settle_due
    _settle_due[name] = time.monotonic() + SETTLE_DELAY
    if first:
        bpy.app.timers.register(lambda: _settle_when_idle(name), first_interval=SETTLE_DELAY)


def _settle_when_idle(scene_name: str):
    due = _settle_due.get(scene_name)
    if due is None:
        return None
    if due - time.monotonic() > 0:
        return due - time.monotonic()
    preview = state.get(scene_name)
    bake = getattr(preview, "bake", None)
    if bake is None or not bake.visibility_stale:
        _settle_due.pop(scene_name, None)
        return None
    if scene_name in running:        # a bake in flight uses the same cache: after it
        return 0.2
    flight = _settling.get(scene_name)
    if flight is None:
        import threading

        from ..core import Cancelled, new_job
        job, lights = new_job(), bake.lights

        def work():
            try:
                bake.shadow_cache.relight(lights, job=job)
            except Cancelled:
                pass

        thread = threading.Thread(target=work, name=f"shgrad settle {scene_name}", daemon=True)
        _settling[scene_name] = (thread, job, bake, lights)
        thread.start()
        return 0.05
    thread, job, fbake, lights = flight
    if thread.is_alive():
        return 0.05
    _settling.pop(scene_name, None)
    _settle_due.pop(scene_name, None)
    if fbake is not bake or lights is not bake.lights:   # edited while it traced: again, for the new lights
        scene = bpy.data.scenes.get(scene_name)
        if scene is not None:
            schedule_settle(scene)
        return None
    # the cache holds these lights' rows now: taking them traces nothing
    bake.settle_visibility()
    preview.radiance = bake.radiance(out=state.radiance_buffer(preview), incremental=True)
    preview.radiance_version += 1
    overlay.tag_redraw()
    return None


def cancel_settles() -> None:
    _settle_due.clear()
    for thread, job, *_ in _settling.values():
        job.cancel()
        thread.join()
    _settling.clear()


# ------------------------------------------------------ refinement after light edits

REFINE_DELAY = 0.75          # seconds without a light edit before the preview mesh is re-checked
_refine_due: dict[str, float] = {}


def refining(scene_name: str) -> bool:
    """Is a re-check of the preview mesh pending or running (the panel says "refining")?"""
    job = running.get(scene_name)
    return scene_name in _refine_due or (job is not None and job.only_if_refined)


def schedule_refinement(scene, *, now: bool = False) -> None:
    """After a light edit: the preview mesh was refined for the lights at bake time. Once edits
    pause for REFINE_DELAY, a background job refines it for the lights as they are and, only if
    that adds sample points, re-bakes on it (the previous preview stays meanwhile, its bound
    the bake-time one). Scenes whose bake added no points (dense meshes) are never re-checked
    after edits; now=True (a first bake that deferred its preview mesh: BakeJob) schedules the
    re-check at once. Headless there are no timers: the pending re-check waits for
    refine_when_idle (tests) or the next bake."""
    preview = state.get(scene.name)
    r = getattr(getattr(preview, "collected", None), "refinement", None)
    if not now and (r is None or r.added == 0 or bpy.app.background):
        return
    delay = 0.0 if now else REFINE_DELAY
    first = scene.name not in _refine_due
    _refine_due[scene.name] = time.monotonic() + delay
    if first and not bpy.app.background:   # (headless: no timers; tests call refine_when_idle)
        name = scene.name
        bpy.app.timers.register(lambda: refine_when_idle(name), first_interval=max(delay, 0.01))


def refine_when_idle(scene_name: str, *, threaded: bool = True):
    """The timer: waits until edits paused, then starts the re-check (returns the seconds to wait
    again, or None when done; threaded=False runs it inline, for tests)."""
    due = _refine_due.get(scene_name)
    if due is None:
        return None
    wait = due - time.monotonic()
    if wait > 0:
        return wait
    del _refine_due[scene_name]
    scene = bpy.data.scenes.get(scene_name)
    if scene is None or state.get(scene_name) is None or scene_name in running:
        return None
    try:
        collected, settings = collect_for_bake(scene)
    except (ShgradError, ValueError) as exc:
        state.set_message(scene_name, 'ERROR', state.describe_error(exc))
        return None
    job = start_job(scene, collected, settings, threaded=threaded, only_if_refined=True)
    if threaded:
        bpy.app.timers.register(lambda: _poll_background_job(scene_name, job), first_interval=0.2)
    else:
        level, msg = finish_bake(scene, job)
        state.set_message(scene_name, level, msg)
    return None


def cancel_all(wait: bool = True) -> None:
    """Stops every bake in flight (file load, unregister): no thread outlives its job."""
    _refine_due.clear()   # pending re-checks belong to data that is going away
    cancel_settles()
    for name, job in list(running.items()):
        job.cancel()
        if wait:
            job.join()
        running.pop(name, None)
