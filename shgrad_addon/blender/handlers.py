"""Live updates and file/undo safety.

depsgraph_update_post follows light edits: it re-collects the lights (cheap:
proportional to the lights, not the receivers), compares a fingerprint of
them with the baked one (collect_lights gives no light_key; state.py) and,
when it differs, lets PreviewBake.update evaluate only
the changed polygons, then bumps the radiance version so the overlay uploads
the new radiance once. Edits that may touch receivers (a receiver mesh moved
or reshaped, objects added or deleted, materials changed) take the full
collect and compare receiver_key: a change re-plans (re-bake), and until then
the preview is marked stale and not drawn.

Undo/redo swap the whole of bpy.data, so afterwards both keys are checked
again. Loading a file drops every preview (load_pre and load_post): a preview
never outlives the data it was baked from.

Handlers never raise: a failed update keeps the previous preview, marks it
stale and says why in the panel.
"""
from __future__ import annotations

import time

import bpy
from bpy.app.handlers import persistent

from ..core import ShgradError
from . import baking, overlay, state

# ID types whose updates can change lights or receivers. Scene-only updates
# (frame, render settings, our own exposure slider) are ignored at once.
_LIGHT_OR_GEOMETRY_TYPES = (bpy.types.Object, bpy.types.Mesh, bpy.types.Light, bpy.types.Material,
                            bpy.types.NodeTree, bpy.types.Collection, bpy.types.Scene)


def _classify(depsgraph, light_objects: set) -> str:
    """'none', 'lights' (only light objects/data changed) or 'scene' (receivers may have changed)."""
    kind = "none"
    for u in depsgraph.updates:
        idb = u.id
        if isinstance(idb, bpy.types.Scene):
            if u.is_updated_geometry or u.is_updated_transform:
                return "scene"        # objects linked/unlinked (added, deleted)
            continue
        if not isinstance(idb, _LIGHT_OR_GEOMETRY_TYPES):
            continue
        if isinstance(idb, bpy.types.Light):
            kind = "lights"
        elif isinstance(idb, bpy.types.Object):
            if idb.name in light_objects or idb.type == 'LIGHT':
                kind = "lights"
            elif idb.type == 'MESH' and (u.is_updated_geometry or u.is_updated_transform):
                return "scene"        # a receiver (or a mesh becoming a light) changed
        elif isinstance(idb, (bpy.types.Material, bpy.types.NodeTree)):
            return "scene"            # emission or albedo may have changed, or a mesh started/stopped emitting
        elif isinstance(idb, bpy.types.Collection):
            if u.is_updated_geometry:
                return "scene"        # membership changed
    return kind


def _apply_lights(scene, preview: state.Preview, lights, light_key, light_objects, left_out, notes) -> None:
    t0 = time.perf_counter()
    evaluated = preview.bake.update(lights)
    preview.radiance = preview.bake.radiance()
    preview.light_key = light_key
    preview.light_fingerprint = state.light_fingerprint(lights)
    preview.stale = ""
    preview.light_objects = list(light_objects)
    preview.light_left_out = list(left_out)
    preview.light_notes = list(notes)
    preview.radiance_version += 1
    preview.updates += 1
    preview.last_update_polygons = int(evaluated)
    preview.last_update_seconds = time.perf_counter() - t0


def _mark_stale(scene, preview: state.Preview, why: str) -> None:
    preview.stale = why
    state.set_message(scene.name, 'WARNING', why)
    overlay.tag_redraw()


def sync(scene, depsgraph, *, force: bool = False) -> str:
    """Brings the scene's preview in line with the depsgraph. Returns what it did
    ('nothing', 'lights', 'rebake', 'stale', 'error'), for tests and timing."""
    preview = state.get(scene.name)
    if preview is None or scene.name in baking.running:
        return "nothing"   # a bake in flight is re-synced when it is installed
    props = scene.shgrad
    if not force and not props.live_update:
        return "nothing"
    t0 = time.perf_counter()
    kind = "scene" if force else _classify(depsgraph, set(preview.light_objects))
    if kind == "none":
        return "nothing"
    try:
        if kind == "lights":
            lights, _, objects, left_out, notes = baking.collect_lights(depsgraph)
            if state.light_fingerprint(lights) == preview.light_fingerprint:
                return "nothing"
            baking.check_lights(lights, left_out)   # e.g. the last light was deleted: say so, keep the preview
            _apply_lights(scene, preview, lights, preview.light_key, objects, left_out, notes)
            preview.last_update_seconds = time.perf_counter() - t0
            overlay.tag_redraw()
            return "lights"
        return _sync_collected(scene, preview, baking.collect_scene(depsgraph), depsgraph, t0)
    except (ShgradError, ValueError) as exc:
        _mark_stale(scene, preview, f"Light edit not applied: {state.describe_error(exc)}")
        return "error"
    except Exception as exc:  # a handler must never take Blender down with it
        _mark_stale(scene, preview, f"Live update failed ({type(exc).__name__}: {exc}); bake again")
        return "error"


def _sync_collected(scene, preview, c, depsgraph, t0) -> str:
    if c.receiver_key != preview.receiver_key:
        if scene.shgrad.auto_rebake:
            _mark_stale(scene, preview, "Receivers changed: re-baking")
            baking.rebake_in_background(scene, depsgraph)
            return "rebake"
        _mark_stale(scene, preview, "Receivers changed: bake again to update the preview")
        return "stale"
    if state.light_fingerprint(c.lights) != preview.light_fingerprint:
        baking.check_lights(c.lights, c.left_out)
        _apply_lights(scene, preview, c.lights, c.light_key, c.light_objects, c.left_out, c.notes)
        preview.last_update_seconds = time.perf_counter() - t0
        overlay.tag_redraw()
        return "lights"
    if preview.stale.startswith("Light edit not applied"):
        preview.stale = ""   # the bad light was fixed or removed and nothing else changed
        overlay.tag_redraw()
    return "nothing"


def resync(scene) -> str:
    """Full check against the current evaluated depsgraph (after a bake, undo, redo)."""
    return sync(scene, bpy.context.evaluated_depsgraph_get(), force=True)


# ---------------------------------------------------------------- handlers

@persistent
def on_depsgraph_update(scene, depsgraph=None, *args) -> None:
    if depsgraph is None or not state.scene_names():
        return   # nothing baked: the cheapest possible exit
    sync(scene, depsgraph)


@persistent
def on_undo_redo(scene=None, *args) -> None:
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
    state.clear_all()
    state.clear_messages()
    overlay.disable()


@persistent
def on_load_post(*args) -> None:
    state.clear_all()     # again: a failed load_pre must not leave a preview of the old file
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
