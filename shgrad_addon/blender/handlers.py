"""Live updates and file/undo safety.

depsgraph_update_post follows light edits through a per-scene LightCache
(light_cache.py): from depsgraph.updates it re-collects only the light objects
that changed, appeared or vanished and patches its per-object light table, so
an edit costs the changed lights, not all of them (a full walk when it cannot
tell what changed). When the resulting lights' fingerprint differs from the
baked one (collect_lights gives no light_key; state.py), PreviewBake.update
evaluates only the changed polygons, the radiance is written into the
preview's own buffer, and the radiance version is bumped so the overlay
uploads it once. Edits that may touch receivers (a receiver moved, reshaped,
added, deleted, or its material changed: the cache says 'scene') take the
full collect and compare receiver_key: a change re-plans (re-bake), and until
then the preview is marked stale and not drawn.

The cache must see every update to stay true: an update this module skips
(live updates off, a bake in flight) drops it, and the next edit rebuilds it.
Undo/redo swap the whole of bpy.data (every pointer changes), so afterwards
the caches are dropped and both keys are checked again. Loading a file drops
every preview and cache (load_pre and load_post): a preview never outlives
the data it was baked from.

Handlers never raise: a failed update keeps the previous preview, marks it
stale and says why in the panel.
"""
from __future__ import annotations

import time

import bpy
import numpy as np
from bpy.app.handlers import persistent

from ..core import ShgradError
from ..core.settings import BakeSettings
from . import baking, overlay, state

# Per scene name: the LightCache that follows its depsgraph (see the module docstring).
_caches: dict = {}

# Stage times of the latest live light edit (seconds), for the bench and the panel's curious:
# 'collect' (depsgraph.updates -> LightSet), 'update' (PreviewBake.update), 'radiance'.
last_timing: dict = {}


def drop_caches(scene_name: str | None = None) -> None:
    if scene_name is None:
        _caches.clear()
    else:
        _caches.pop(scene_name, None)


def _cache(scene_name: str, depsgraph=None):
    """The scene's cache, converting curves with the installed preview's polygon tolerance.
    Only the depsgraph of the scene and view layer being edited reports updates, so caches of
    other scenes (or another view layer) may have missed some: they are dropped."""
    layer = depsgraph.view_layer.name if depsgraph is not None else None
    for name in [n for n in _caches if n != scene_name]:
        del _caches[name]
    c = _caches.get(scene_name)
    if c is not None and layer is not None and getattr(c, "view_layer", layer) != layer:
        c = None
    tolerance = _polygon_tolerance(scene_name)
    if c is not None and c.tol != tolerance:
        c = None
    if c is None:
        from .light_cache import LightCache
        c = _caches[scene_name] = LightCache(tolerance)
    if layer is not None:
        c.view_layer = layer
    return c


def _polygon_tolerance(scene_name: str) -> float:
    preview = state.get(scene_name)
    return (preview.settings if preview is not None else BakeSettings()).polygon_tolerance


def _rebuild_cache(scene_name: str, depsgraph) -> None:
    """After a full collect: refreshes the cache now, so the next light edit is incremental."""
    try:
        _cache(scene_name, depsgraph).rebuild(depsgraph)
    except Exception:
        drop_caches(scene_name)   # rebuilt (or the error reported) at the next edit


def drags_keep_visibility() -> bool:
    """With a UI, a shadowed preview keeps its visibility through a drag and settles it once the
    drag stops (baking.schedule_settle); headless there are no timers: it settles at once."""
    return not bpy.app.background


def _apply_lights(scene, preview: state.Preview, lights, light_key, light_objects, left_out, notes, seen) -> None:
    t0 = time.perf_counter()
    evaluated = preview.bake.update(lights, retrace=not drags_keep_visibility())
    t1 = time.perf_counter()
    # Only the cells the edit changed by more than the bake's edit tolerance are reshaded
    # (core/bake.py: every vertex stays within it of a full shade).
    preview.radiance = preview.bake.radiance(out=state.radiance_buffer(preview), incremental=True)
    last_timing["update"] = t1 - t0
    last_timing["radiance"] = time.perf_counter() - t1
    preview.light_key = light_key
    preview.light_fingerprint = state.light_fingerprint(lights)
    preview.stale = ""
    preview.light_objects = list(light_objects)
    preview.light_left_out = list(left_out)
    preview.light_notes = list(notes)
    preview.light_seen = np.asarray(seen, dtype=bool)
    preview.radiance_version += 1
    preview.updates += 1
    preview.last_update_polygons = int(evaluated)
    preview.last_update_seconds = time.perf_counter() - t0
    if preview.bake.visibility_stale:
        baking.schedule_settle(scene)
    baking.schedule_refinement(scene)


def _mark_stale(scene, preview: state.Preview, why: str) -> None:
    preview.stale = why
    state.set_message(scene.name, 'WARNING', why)
    overlay.tag_redraw()


def sync(scene, depsgraph, *, force: bool = False, rebake: bool = True) -> str:
    """Brings the scene's preview in line with the depsgraph. Returns what it did
    ('nothing', 'lights', 'rebake', 'stale', 'error'), for tests and timing.
    rebake=False: a receiver change marks the preview stale even with auto re-bake on."""
    preview = state.get(scene.name)
    if preview is None or scene.name in baking.running:
        drop_caches(scene.name)   # this update is not followed: the cache would go stale
        return "nothing"   # a bake in flight is re-synced when it ends (baking.finish_bake)
    props = scene.shgrad
    if not force and not props.live_update:
        drop_caches(scene.name)
        return "nothing"
    t0 = time.perf_counter()
    try:
        if not force:
            cache = _cache(scene.name, depsgraph)
            what = cache.update(depsgraph)
            if what == "none":
                return "nothing"
            if what != "scene":
                lights, _, objects, left_out, notes, seen = cache.result()
                last_timing.clear()
                last_timing["collect"] = time.perf_counter() - t0
                last_timing["cache"] = what
                if state.light_fingerprint(lights) == preview.light_fingerprint:
                    if preview.stale.startswith("Light edit not applied"):
                        preview.stale = ""   # the bad light was put back as it was baked
                        overlay.tag_redraw()
                    return "nothing"
                baking.check_lights(lights, left_out)   # e.g. the last light was deleted: say so, keep the preview
                _apply_lights(scene, preview, lights, preview.light_key, objects, left_out, notes, seen)
                preview.last_update_seconds = time.perf_counter() - t0
                overlay.tag_redraw()
                return "lights"
        c = baking.collect_scene(depsgraph, render_worlds=False,   # (never render inside a handler)
                                 polygon_tolerance=preview.settings.polygon_tolerance)
        _rebuild_cache(scene.name, depsgraph)
        return _sync_collected(scene, preview, c, depsgraph, t0, rebake)
    except (ShgradError, ValueError) as exc:
        _mark_stale(scene, preview, f"Light edit not applied: {state.describe_error(exc)}")
        return "error"
    except Exception as exc:  # a handler must never take Blender down with it
        drop_caches(scene.name)
        _mark_stale(scene, preview, f"Live update failed ({type(exc).__name__}: {exc}); bake again")
        return "error"


def _sync_collected(scene, preview, c, depsgraph, t0, rebake: bool) -> str:
    if c.receiver_key != preview.receiver_key:
        if rebake and scene.shgrad.auto_rebake:
            _mark_stale(scene, preview, "Receivers changed: re-baking")
            baking.rebake_in_background(scene, depsgraph)
            return "rebake"
        _mark_stale(scene, preview, "Receivers changed: bake again to update the preview")
        return "stale"
    if state.light_fingerprint(c.lights) != preview.light_fingerprint:
        baking.check_lights(c.lights, c.left_out)
        _apply_lights(scene, preview, c.lights, c.light_key, c.light_objects, c.left_out, c.notes, c.light_seen)
        preview.last_update_seconds = time.perf_counter() - t0
        overlay.tag_redraw()
        return "lights"
    if preview.stale.startswith("Light edit not applied"):
        preview.stale = ""   # the bad light was fixed or removed and nothing else changed
        overlay.tag_redraw()
    return "nothing"


def resync(scene, *, rebake: bool = True) -> str:
    """Full check against the current evaluated depsgraph (after a bake, undo, redo)."""
    return sync(scene, bpy.context.evaluated_depsgraph_get(), force=True, rebake=rebake)


baking.set_resync(resync)   # every finished bake (baking.finish_bake) ends with this


def render_wanted_worlds(scene_name: str):
    """Timer: renders the world maps a handler found missing (collect's render_worlds=False left
    them out), then re-syncs the scene so the preview lights with the new world. Returns None
    (runs once); also callable directly (tests)."""
    from . import world_probe

    global _world_timer
    _world_timer = False
    names, world_probe.wanted = set(world_probe.wanted), set()
    scene = bpy.data.scenes.get(scene_name)
    for name in names:
        world = bpy.data.worlds.get(name)
        if world is not None:
            try:
                world_probe.render_world_map(world)
            except Exception as exc:   # the world stays left out, with this reason in the console
                print(f"shgrad: the world '{name}' could not be rendered: {exc}")
    if scene is not None and state.get(scene_name) is not None:
        drop_caches(scene_name)     # the light cache's world entry is rebuilt with the new map
        resync(scene, rebake=False)
    return None


_world_timer = False     # a render_wanted_worlds timer is registered


def _after_sync(scene) -> None:
    global _world_timer
    from . import world_probe

    if world_probe.wanted and not bpy.app.background and not _world_timer:
        _world_timer = True
        name = scene.name
        bpy.app.timers.register(lambda: render_wanted_worlds(name), first_interval=0.05)


# ---------------------------------------------------------------- handlers

@persistent
def on_depsgraph_update(scene, depsgraph=None, *args) -> None:
    if depsgraph is None or not state.scene_names():
        if _caches:
            drop_caches()   # nothing baked: nothing follows the edits, so no cache may outlive them
        return   # nothing baked: the cheapest possible exit
    sync(scene, depsgraph)
    _after_sync(scene)


@persistent
def on_undo_redo(scene=None, *args) -> None:
    drop_caches()   # every ID was replaced: cached pointers mean nothing now
    if not state.scene_names():
        return
    try:
        scene = bpy.context.scene
        if scene is not None and state.get(scene.name) is not None:
            resync(scene)
        # previews of scenes that no longer exist after the undo
        alive = {s.name for s in bpy.data.scenes}
        for name in state.scene_names():
            if name not in alive:
                state.clear(name)
        overlay.sync()
    except Exception as exc:
        print(f"shgrad: preview dropped after undo/redo: {exc}")
        state.clear_all()
        overlay.sync()


@persistent
def on_load_pre(*args) -> None:
    baking.cancel_all(wait=True)
    drop_caches()
    state.clear_all()
    state.clear_messages()
    overlay.disable()


@persistent
def on_load_post(*args) -> None:
    state.clear_all()     # again: a failed load_pre must not leave a preview of the old file
    drop_caches()
    overlay.sync()


_HANDLERS = (
    ("depsgraph_update_post", on_depsgraph_update),
    ("undo_post", on_undo_redo),
    ("redo_post", on_undo_redo),
    ("load_pre", on_load_pre),
    ("load_post", on_load_post),
)


def register() -> None:
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        # by name as well as identity: a reloaded module brings new function objects
        for old in [h for h in lst if getattr(h, "__name__", "") == fn.__name__
                    and getattr(h, "__module__", "") == fn.__module__]:
            lst.remove(old)
        lst.append(fn)


def unregister() -> None:
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        for old in [h for h in lst if h is fn or (getattr(h, "__name__", "") == fn.__name__
                                                  and getattr(h, "__module__", "") == fn.__module__)]:
            lst.remove(old)
