"""LightCache: the lights of collect_lights(), kept per object and patched from
depsgraph.updates, so a light edit costs the changed objects and not all of them.

collect_lights() converts every light object on every call (~0.15-0.4 ms each:
numpy set-up per area light dominates), i.e. 100-300 ms for 713 lights. Here
each visible object of the depsgraph has an entry (its polygons' vertices,
counts, radiance and sidedness, its left_out reasons and notes), keyed by the
original object's pointer so that a rename is an update and not a new object.
An edit re-collects only the entries it touches, through the same
SceneCollector.collect_object the full walk uses (so a patched entry is bit for
bit what a full collect gives), and the LightSet is rebuilt from the cached
flat arrays (spliced in place when sizes are unchanged, else concatenated).

What an update touches, from depsgraph.updates (observed on Blender 5.0):
- Object with is_updated_transform / is_updated_geometry: that object (a parent's
  move lists its children too);
- Object with only is_updated_shading: Blender also flags every object this way
  when relations are rebuilt (add, delete, parent), so the entry is re-collected
  only if what it depends on at object level changed (its signature: name, data,
  slot materials, ray visibility, instancing) or its data/material was updated;
- Light / Mesh data: the entries using that data-block (linked duplicates);
- Material, or a material's own node tree: the entries using that material;
- Scene or Collection (link, unlink, hide, exclude; also frame and our own
  settings, which change nothing), an unknown object, or an update listing no
  ID at all: a membership scan of depsgraph.object_instances (~0.5 ms for 713
  objects) plus the hidden-object scan, then the entries that appeared or vanished.

The cache answers 'scene' (receivers may have changed: the caller re-collects
everything and compares receiver keys) whenever a receiver (geometry whose
material reflects) moved, changed, appeared, vanished or had a material
changed, or a node tree the cache cannot attribute changed. It rebuilds from
scratch ('full') when it cannot tell what changed: instanced lights
(collection instances, particles, geometry-node instances) touched by the
edit, an updated image used by a light, an error midway. Either way the result equals
a full collect_lights (tests/blender/test_light_cache.py checks it after
random edit sequences).

The cache belongs to one scene's depsgraph. Undo/redo and file load replace
every ID (pointers change): the owner drops the cache then, and whenever it
skipped an update (live updates off, a bake in flight).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.lights import LightSet, Spheres
from . import collect as _collect

__all__ = ["LightCache", "collect_lights_incremental"]

_EMPTY_V = np.zeros((0, 3))
_EMPTY_I = np.zeros(0, np.int64)
_EMPTY_B = np.zeros(0, bool)


def _ptr(idb) -> int:
    orig = getattr(idb, "original", None)
    return (orig if orig is not None else idb).as_pointer()


@dataclass(eq=False)
class _Entry:
    """One visible object as collect_lights sees it."""
    obj: object                    # the original bpy Object (re-evaluated on each re-collect)
    name: str
    kind: str                      # 'light' (may emit, reflects nothing), 'receiver' (a face reflects), 'other'
    signature: tuple               # object-level inputs that reach its lights without a transform/geometry flag
    data: int = 0                  # pointer of obj.data (0: none)
    materials: tuple = ()          # pointers of its slot materials
    verts: np.ndarray = field(default_factory=lambda: _EMPTY_V)
    counts: np.ndarray = field(default_factory=lambda: _EMPTY_I)
    rad: np.ndarray = field(default_factory=lambda: _EMPTY_V)
    two: np.ndarray = field(default_factory=lambda: _EMPTY_B)
    seen: np.ndarray = field(default_factory=lambda: _EMPTY_B)   # per polygon: drawn as an emitter
    occ: np.ndarray = field(default_factory=lambda: _EMPTY_B)    # per polygon: a mesh face (LightSet.occludes)
    where: list = field(default_factory=list)       # per-polygon labels for error messages
    light_names: list = field(default_factory=list)  # names collect gave polygons to (0 or 1 here)
    left_out: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    textured: bool = False         # a light of it averages an image: an Image update re-collects it
    spheres: object = None         # core.lights.Spheres of a point light (None: none)

    @property
    def polygons(self) -> int:
        return int(self.counts.shape[0])


def _signature(obj) -> tuple:
    data = obj.data
    mats = tuple(_ptr(s.material) if s.material is not None else 0 for s in obj.material_slots) \
        if obj.type in _collect.GEOMETRY_TYPES else ()
    return (obj.name, obj.type, data.as_pointer() if data is not None else 0, mats,
            bool(obj.visible_diffuse), bool(getattr(obj, "visible_shadow", True)), obj.instance_type, len(getattr(obj, "particle_systems", ())),
            # what the preview draws of an emitter follows its camera-ray visibility (collect's light_seen)
            bool(getattr(obj, "visible_camera", True)))


class _NeedFull(Exception):
    """The update cannot be attributed to entries: rebuild from scratch."""


class LightCache:
    """Per-object lights of one scene's evaluated depsgraph (see the module docstring)."""

    def __init__(self, polygon_tolerance: float = 1e-3):
        self.tol = polygon_tolerance
        self.valid = False
        self.entries: dict[int, _Entry] = {}
        self.order: list[int] = []           # entry pointers in depsgraph.object_instances order
        self.hidden: list = []               # scan_hidden's left_out entries
        self.instancing: set = set()         # pointers of objects/data/materials that instanced lights depend on
        self.full_rebuilds = 0               # for tests and the bench
        self.world = (None, [], 0, None)     # the world's sphere, why left out, its pointer, its environment
        self.patched_objects = 0             # entries re-collected by the latest update
        self.last = "full"                   # what the latest update did: 'none', 'patch', 'full', 'scene'
        self._flat = None                    # (verts, counts, rad, two, seen, occ, offsets) of self.order
        self._meta = None                    # (light_objects, owner, where, left_out, notes) of self.order
        self._result = None

    # ---------------------------------------------------------------- walks

    def _collector(self, depsgraph):
        return _collect.SceneCollector(depsgraph, self.tol, want_receivers=False)

    def _collect_entry(self, c, orig, obj, M, name, base=None) -> _Entry:
        """Runs collect_object for one object into a fresh entry (the collector's
        material and mesh caches are shared; its output lists are swapped per object)."""
        c.l_verts, c.l_counts, c.l_rad, c.l_two, c.l_owner, c.l_where, c.l_seen = [], [], [], [], [], [], []
        c.l_occludes = []
        c.s_centre, c.s_radius, c.s_rad, c.s_soft, c.s_cone = [], [], [], [], []
        c.light_objects, c.left_out, c.notes, c._note_set = [], [], [], set()
        c.collect_object(name, base or name, obj, M)
        kind = "other"
        mats = ()
        if obj.type == "LIGHT":
            kind = "light"
        elif obj.type in _collect.GEOMETRY_TYPES:
            slots = _collect.slot_materials(obj)
            mats = tuple(_ptr(m) if m is not None else 0 for m in slots)
            surfaces = [c.mats.surface(m, name) for m in slots]
            kind = "receiver" if any(s.albedo is not None for s in surfaces) else "light"
        data = orig.data.as_pointer() if orig.data is not None else 0
        e = _Entry(orig, name, kind, _signature(orig), data, mats, left_out=c.left_out, notes=c.notes,
                   light_names=c.light_objects, where=c.l_where)
        if c.l_verts:
            e.verts = np.concatenate(c.l_verts)
            e.counts = np.array(c.l_counts, dtype=np.int64)
            e.rad = np.concatenate(c.l_rad)
            e.two = np.concatenate(c.l_two)
            e.seen = np.concatenate(c.l_seen)
            e.occ = np.concatenate(c.l_occludes)
        e.textured = any("textured" in n for n in c.notes)
        e.spheres = c.spheres()
        return e

    def rebuild(self, depsgraph) -> None:
        """Full walk: what collect_lights does, object by object."""
        self.valid = False
        c = self._collector(depsgraph)
        c.scan_hidden()
        hidden = list(c.left_out)
        self._collect_world(c, depsgraph)
        entries, order, instancing = {}, [], set()
        counters: dict = {}
        for inst in depsgraph.object_instances:
            obj = inst.object
            if obj is None or not inst.show_self:
                if obj is not None and not inst.is_instance:
                    instancing.add(_ptr(obj))   # an instancer not drawn itself
                continue
            orig = obj.original if obj.original is not None else obj
            if inst.is_instance:
                # instanced lights are left to full rebuilds: note what they depend on
                base = orig.name
                k = counters.get(base, 0)
                counters[base] = k + 1
                key = ("instance", base, k)
                instancing.update(self._instance_deps(inst, obj))
                e = self._collect_entry(c, orig, obj, np.array(inst.matrix_world, dtype=np.float64),
                                        f"{base} [instance {k}]", base)
                e.kind = "receiver" if e.kind == "receiver" else "instance"
                entries[key] = e
                order.append(key)
                continue
            p = orig.as_pointer()
            entries[p] = self._collect_entry(c, orig, obj, np.array(inst.matrix_world, dtype=np.float64),
                                             orig.name)
            order.append(p)
        self.entries, self.order, self.hidden, self.instancing = entries, order, hidden, instancing
        self._flat = None
        self._meta = None
        self._result = None
        self.valid = True
        self.full_rebuilds += 1
        self.last = "full"

    def _collect_world(self, c, depsgraph) -> None:
        """The world's sphere (collect's world: a constant Background) and why it is left out."""
        c.s_centre, c.s_radius, c.s_rad, c.s_soft, c.s_cone = [], [], [], [], []
        c.left_out, c.environment = [], None
        c.render_worlds = False     # (a depsgraph handler must not render: the bake's map is cached)
        c.world(depsgraph.scene)
        world = getattr(depsgraph.scene, "world", None)
        self.world = (c.spheres(), list(c.left_out), world.as_pointer() if world is not None else 0,
                      c.environment)

    @staticmethod
    def _instance_deps(inst, obj) -> set:
        deps = {_ptr(obj)}
        if obj.data is not None:
            deps.add(_ptr(obj.data))
        if inst.parent is not None:
            deps.add(_ptr(inst.parent))
        if obj.type in _collect.GEOMETRY_TYPES:
            deps.update(_ptr(m) for m in _collect.slot_materials(obj) if m is not None)
        return deps

    # ---------------------------------------------------------------- updates

    def update(self, depsgraph) -> str:
        """Brings the cache in line with `depsgraph` after one depsgraph_update_post.

        Returns 'none' (no light can have changed), 'patch' (entries re-collected),
        'full' (rebuilt from scratch) or 'scene' (receivers may have changed: the
        caller collects the whole scene; the cache is left invalid, to be rebuilt)."""
        if not self.valid:
            self.rebuild(depsgraph)
            return "full"
        try:
            what = self._patch(depsgraph)
        except _NeedFull:
            self.rebuild(depsgraph)
            return "full"
        except Exception:
            self.valid = False     # half-patched: never trust it again
            raise
        self.last = what
        return what

    def _patch(self, depsgraph) -> str:
        import bpy

        users = None                # (by data pointer, by material pointer), built when first needed
        by_tree: dict = {}
        dirty: set = set()
        shading: dict = {}          # entry pointer -> original object, shading-only updates
        structural = False
        receivers_changed = False
        scan_hidden = False
        updates = list(depsgraph.updates)
        if not updates:
            # No per-ID information (seen when a viewport-disabled object is renamed:
            # it is not in the depsgraph). Visible objects' lights change only with an
            # ID update, so what can differ is membership and the hidden list: scan both.
            structural = scan_hidden = True
        for u in updates:
            idb = u.id
            p = _ptr(idb)
            if p in self.instancing:
                raise _NeedFull
            if isinstance(idb, bpy.types.Object):
                e = self.entries.get(p)
                if e is None:
                    structural = True
                    continue
                if u.is_updated_transform or u.is_updated_geometry:
                    if e.kind == "receiver":
                        receivers_changed = True
                    dirty.add(p)
                else:
                    shading[p] = e
            elif isinstance(idb, bpy.types.World):
                raise _NeedFull   # the world's sphere (rare edits: a full walk is simplest)
            elif isinstance(idb, (bpy.types.Scene, bpy.types.Collection)):
                world = getattr(depsgraph.scene, "world", None)
                if (world.as_pointer() if world is not None else 0) != self.world[2]:
                    raise _NeedFull   # another world assigned
                structural = True
                scan_hidden = True
                if isinstance(idb, bpy.types.Collection) and any(
                        isinstance(k, tuple) for k in self.order):
                    raise _NeedFull   # membership of an instanced collection may have changed
            elif isinstance(idb, bpy.types.Material):
                scan_hidden = True    # a hidden object may have started or stopped emitting
                users = users or self._users()
                for q in users[1].get(p, ()):
                    dirty.add(q)
                    receivers_changed |= self.entries[q].kind == "receiver"
            elif isinstance(idb, bpy.types.NodeTree):
                if not by_tree:
                    by_tree = self._tree_owners()
                owner = by_tree.get(p)
                if owner is None:
                    # not a material's own tree (a node group, ...): receivers' albedo may depend on it
                    return self._give_up_to_scene()
                scan_hidden = True
                users = users or self._users()
                for q in users[1].get(owner, ()):
                    dirty.add(q)
                    receivers_changed |= self.entries[q].kind == "receiver"
            elif isinstance(idb, (bpy.types.Light, bpy.types.Mesh, bpy.types.Curve, bpy.types.MetaBall)):
                users = users or self._users()
                for q in users[0].get(p, ()):
                    dirty.add(q)
                    receivers_changed |= self.entries[q].kind == "receiver"
            elif isinstance(idb, bpy.types.Image):
                dirty.update(q for q in self.order if self.entries[q].textured)
        # shading-only object updates: re-collect only if an object-level input changed
        for p, e in shading.items():
            if p in dirty:
                continue
            try:
                sig = _signature(e.obj)
            except ReferenceError:
                structural = True
                continue
            if sig != e.signature:
                dirty.add(p)
                if e.kind == "receiver" and sig[1:] != e.signature[1:]:
                    receivers_changed = True     # not just a rename
        if receivers_changed:
            return self._give_up_to_scene()
        if not dirty and not structural:
            return "none"

        c = self._collector(depsgraph)
        new_order = self.order
        added: dict = {}
        if structural:
            new_order, added, removed = self._membership(depsgraph)
            if any(self.entries[p].kind == "receiver" for p in removed):
                return self._give_up_to_scene()
        if scan_hidden or structural:
            c.scan_hidden()
            hidden = list(c.left_out)
        else:
            hidden = self.hidden
        fresh: dict = {}
        for p in list(dirty) + list(added):
            if p in fresh:
                continue
            orig = added[p] if p in added else self.entries[p].obj
            try:
                obj = orig.evaluated_get(depsgraph)
            except ReferenceError:
                raise _NeedFull from None
            e = self._collect_entry(c, orig, obj, np.array(obj.matrix_world, dtype=np.float64), orig.name)
            if e.kind == "receiver":
                old = self.entries.get(p)
                # a rename of a receiver changes no receiver data; anything else may
                if old is None or old.kind != "receiver" or e.signature[1:] != old.signature[1:]:
                    return self._give_up_to_scene()
            fresh[p] = e
        if not fresh and new_order == self.order and hidden == self.hidden:
            return "none"      # e.g. a frame change or a setting: the scan found nothing new
        changed_sizes = structural and new_order != self.order
        same_meta = not changed_sizes and hidden == self.hidden
        for p, e in fresh.items():
            old = self.entries.get(p)
            if old is None or old.polygons != e.polygons or old.verts.shape != e.verts.shape:
                changed_sizes = True
            elif (old.name, old.left_out, old.notes, old.where, old.light_names) != \
                    (e.name, e.left_out, e.notes, e.where, e.light_names):
                same_meta = False
        # commit
        if structural:
            for p in set(self.order) - set(new_order):
                del self.entries[p]
        self.entries.update(fresh)
        self.hidden = hidden
        if changed_sizes:
            self._flat = None
        elif self._flat is not None and fresh:
            self._splice(fresh)
        self.order = new_order
        self._result = None
        if changed_sizes or not same_meta:
            self._meta = None
        self.patched_objects = len(fresh)
        return "patch"

    def _users(self):
        """Entries by the data-block and by the materials they use."""
        by_data, by_mat = {}, {}
        for p in self.order:
            e = self.entries[p]
            if e.data:
                by_data.setdefault(e.data, []).append(p)
            for m in e.materials:
                by_mat.setdefault(m, []).append(p)
        return by_data, by_mat

    @staticmethod
    def _tree_owners() -> dict:
        """Node-tree pointer -> pointer of the material whose own (embedded) tree it is
        (materials no visible object uses included: a hidden emitter may use one)."""
        import bpy
        return {m.node_tree.as_pointer(): m.as_pointer() for m in bpy.data.materials if m.node_tree is not None}

    def _give_up_to_scene(self) -> str:
        # Receivers may have changed: the caller collects the whole scene; the
        # cache has not been patched and is rebuilt (now by the caller, or at the next update).
        self.valid = False
        return "scene"

    def _membership(self, depsgraph):
        """Current visible objects in object_instances order: (order, {added pointer: original}, removed)."""
        order, seen, added = [], set(), {}
        for inst in depsgraph.object_instances:
            obj = inst.object
            if obj is None:
                continue
            if inst.is_instance or not inst.show_self:
                raise _NeedFull     # instancing appeared: left to the full walk
            orig = obj.original if obj.original is not None else obj
            p = orig.as_pointer()
            order.append(p)
            seen.add(p)
            if p not in self.entries:
                added[p] = orig
        removed = [p for p in self.order if p not in seen]
        return order, added, removed

    # ---------------------------------------------------------------- results

    def _build_flat(self):
        ents = [self.entries[p] for p in self.order]
        with_lights = [e for e in ents if e.polygons]
        if not with_lights:
            self._flat = (_EMPTY_V, _EMPTY_I, _EMPTY_V, _EMPTY_B, _EMPTY_B, _EMPTY_B, {})
            return
        verts = np.concatenate([e.verts for e in with_lights])
        counts = np.concatenate([e.counts for e in with_lights])
        rad = np.concatenate([e.rad for e in with_lights])
        two = np.concatenate([e.two for e in with_lights])
        seen = np.concatenate([e.seen for e in with_lights])
        occ = np.concatenate([e.occ for e in with_lights])
        # offsets of each entry's polygons and vertices in the flat arrays, for splicing
        offsets, pi, vi = {}, 0, 0
        for p in self.order:
            e = self.entries[p]
            if e.polygons:
                offsets[p] = (pi, vi)
                pi += e.polygons
                vi += e.verts.shape[0]
        self._flat = (verts, counts, rad, two, seen, occ, offsets)

    def _splice(self, fresh) -> None:
        """Same-size entries changed: copy the flat arrays (LightSet freezes the ones
        it was given) and overwrite their slices. Memory copies only: no per-polygon work."""
        verts, counts, rad, two, seen, occ, offsets = self._flat
        verts, rad, two, seen, occ = verts.copy(), rad.copy(), two.copy(), seen.copy(), occ.copy()
        for p, e in fresh.items():
            if not e.polygons:
                continue
            pi, vi = offsets[p]
            verts[vi:vi + e.verts.shape[0]] = e.verts
            rad[pi:pi + e.polygons] = e.rad
            two[pi:pi + e.polygons] = e.two
            seen[pi:pi + e.polygons] = e.seen
            occ[pi:pi + e.polygons] = e.occ
        self._flat = (verts, counts, rad, two, seen, occ, offsets)

    def _build_meta(self):
        # Names, owners, labels, left_out and notes change only with membership or
        # an entry's own reasons: a moved light keeps them, so they are cached.
        light_objects, per, where = [], [], []
        left_out = list(self.hidden)
        notes, seen = [], set()
        for p in self.order:
            e = self.entries[p]
            left_out.extend(e.left_out)
            for n in e.notes:
                if n not in seen:
                    seen.add(n)
                    notes.append(n)
            if e.polygons:
                per.append(e.polygons)
                light_objects.append(e.light_names[0] if e.light_names else e.name)
                where.extend(e.where)
        owner = np.repeat(np.arange(len(per), dtype=np.int64), per)
        return light_objects, owner, where, left_out, notes

    def result(self):
        """(lights, light_owner, light_objects, left_out, notes, light_seen), as collect_lights returns them."""
        if self._result is not None:
            return self._result
        if self._flat is None:
            self._build_flat()
        verts, counts, rad, two, seen, occ, _ = self._flat
        if self._meta is None:
            self._meta = self._build_meta()
        light_objects, owner, where, left_out, notes = self._meta
        # copies: callers keep them (the preview stores the lists) and must not alias the cache
        left_out, notes, light_objects, owner = list(left_out), list(notes), list(light_objects), owner.copy()
        if len(counts) == 0:
            ls = LightSet.empty()
        else:
            ls = _collect.light_set_of_objects(verts, counts, rad, two, owner, light_objects, where, occ)
        world_spheres, world_left, _, world_env = self.world
        spheres = ([world_spheres] if world_spheres is not None else []) + \
            [self.entries[p].spheres for p in self.order if self.entries[p].spheres is not None]
        if spheres:
            ls = ls.with_spheres(Spheres.concatenate(*spheres))
        left_out = left_out + world_left
        ls = ls.with_environment(world_env)
        self._result = (ls, owner, light_objects, left_out, notes, seen.copy())
        return self._result


def collect_lights_incremental(depsgraph, cache: LightCache):
    """(what, result): what the cache did ('none', 'patch', 'full', 'scene') and
    collect_lights()'s tuple for the current depsgraph (None for 'none')."""
    what = cache.update(depsgraph)
    if what == "none":
        return what, None
    return what, cache.result()
