"""collect: the evaluated Blender scene as plain arrays for the bpy-free core.

Walks the *evaluated* depsgraph (modifiers, instancing and geometry nodes applied)
in world space and returns a CollectedScene: a LightSet of the lights with the
radiance Cycles renders, and Receivers (vertex positions, split normals, albedo,
specular lobe) with triangles for drawing. It owns the walk, the evaluated meshes
and the result; what a material means is materials.py's, what a Light or the World
is light_objects.py's, and the array work core/mesh_arrays.py's. Everything that is
not previewed is listed in ``left_out`` with a reason, and every approximation is
stated in ``notes``; nothing is dropped or simplified silently.

Conventions, each measured against Cycles 5.0 renders (tests/blender/test_collect.py
pins them, so a Blender version that changes one fails a test):

Emissive meshes
  - Each face emits what its material emits on each side (materials.py): the same
    on both sides gives a two-sided polygon; a back-only emitter becomes a polygon
    with reversed winding, and different emission on the two sides gives two
    one-sided polygons.
  - A material that only emits makes a light and not a receiver. A material that
    emits and also reflects makes both: Cycles lights other surfaces with it and
    it reflects light.
  - Planar faces stay whole polygons (CCW = Blender's face normal, flipped for
    negative-determinant transforms so that the front stays where Cycles puts
    it); non-planar faces are replaced by their loop triangles; zero-area faces
    are skipped and listed in left_out (they emit nothing).
  - An object whose ray visibility for diffuse rays is off does not light
    diffuse surfaces in Cycles: left out.
  - A receiver whose ray visibility for shadows is off (Object > Visibility >
    Ray Visibility > Shadow) casts no shadow with shadows on, as in Cycles
    (receiver_casts_shadow); it is still lit and shadowed by others.

Receivers
  - Meshes (and curves, text, metaballs: anything with to_mesh()) whose faces
    have a reflecting material. One output vertex per distinct (mesh vertex,
    material slot, split normal): smooth meshes keep their vertex count, hard
    edges and material borders split. Normals are Blender's corner normals
    (custom and sharp edges included), transformed by the inverse transpose.
  - A colour texture on the albedo (materials.py) is sampled at each corner's UV
    (nearest texel, repeat) and averaged per output vertex.

Hidden (eye icon), disabled in viewports, in hidden collections, or in a
collection excluded from the view layer: left out and listed by name (the
viewport depsgraph omits them, so they are found by scanning the view layer).

Bad input: a face that the LightSet would refuse (zero area) is skipped with a
left_out entry; if LightSet still refuses a polygon, the error names the object
and face: InvalidInputError("object 'X' face 12: ...").

Precision: Blender stores float32; everything here is converted to float64
before transforming, because the kernel needs double-precision light vertices
(MATH.md 7) and planarity is judged in float64.
"""
from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import InvalidInputError
from ..core.light_shapes import disk_side_count, transform
from ..core.lights import LightSet, Spheres
from ..core.mesh_arrays import face_polygons, sided_polygons, texture_per_vertex, weld_corners, world_normals
from ..core.receivers import Receivers
from . import light_objects
from .light_objects import ZERO_STRENGTH
from .materials import BLACK, DEFAULT_ALBEDO, Images, Materials

__all__ = ["CollectedScene", "collect_scene", "collect_lights", "disk_side_count", "DEFAULT_ALBEDO"]

GEOMETRY_TYPES = {"MESH", "CURVE", "SURFACE", "FONT", "META"}


@dataclass
class CollectedScene:
    lights: LightSet
    light_owner: np.ndarray                 # (P,) int64: index into light_objects, per polygon
    light_objects: list                     # object names ("Name" or "Name [instance i]")
    receivers: Receivers
    receiver_triangles: np.ndarray          # (T, 3) uint32 indices into receivers
    receiver_objects: list                  # (name, first receiver vertex, count)
    left_out: list                          # (object name, reason)
    notes: list                             # user-facing statements about approximations
    receiver_key: bytes                     # digest of receiver positions, normals, albedo, triangles
    light_key: bytes                        # digest of the lights
    # per receiver object (parallel to receiver_objects): does it cast shadows
    # (Object > Visibility > Ray Visibility > Shadow, which Cycles honours too)
    receiver_casts_shadow: list = field(default_factory=list)
    # per light polygon: drawn by the preview as an emitter (render/faces.py emitter_mesh)
    light_seen: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    # the preview mesh's sample points (core/refine.py): None until the bake refines the receivers,
    # which then replace the collected ones here (receiver_key stays the collected mesh's)
    refinement: object = None
    # the world as a light: True when a constant-colour world is previewed (then a Cycles
    # reference keeps the world), False when there is none or it is left out (see left_out)
    world_previewed: bool = False
    # lights previewed, by kind: {"polygons": P, "point": n, "spot": n, "sun": n, "world": 0/1}
    light_kinds: dict = field(default_factory=dict)

    def summary(self) -> str:
        return (f"{len(self.lights)} light polygons from {len(self.light_objects)} objects, "
                f"{len(self.receivers)} receiver vertices / {len(self.receiver_triangles)} triangles "
                f"from {len(self.receiver_objects)} objects, {len(self.left_out)} left out")


# --------------------------------------------------------------------------- geometry

@dataclass
class _Mesh:
    """One evaluated mesh in local space, arrays only (the bpy mesh is freed at once)."""
    co: np.ndarray            # (V, 3) float64
    corner_vert: np.ndarray   # (C,) int64
    loop_start: np.ndarray    # (F,) int64
    loop_total: np.ndarray    # (F,) int64
    mat_index: np.ndarray     # (F,) int64, clamped to the slots
    tri_corners: np.ndarray   # (T, 3) int64 corner indices
    tri_face: np.ndarray      # (T,) int64
    corner_normals: np.ndarray | None = None   # (C, 3) float32, receivers only
    uv: dict = field(default_factory=dict)     # uv map name -> (C, 2) float32
    uv_default: str | None = None


def _read_mesh(mesh, n_slots: int, want_receiver: bool, uv_names) -> _Mesh:
    V, C, F = len(mesh.vertices), len(mesh.loops), len(mesh.polygons)
    co = np.empty(V * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    cv = np.empty(C, np.int32)
    mesh.loops.foreach_get("vertex_index", cv)
    ls = np.empty(F, np.int32)
    lt = np.empty(F, np.int32)
    mesh.polygons.foreach_get("loop_start", ls)
    mesh.polygons.foreach_get("loop_total", lt)
    mi = np.empty(F, np.int32)
    mesh.polygons.foreach_get("material_index", mi)
    # Cycles (like Blender) clamps out-of-range material indices to the last slot.
    mi = np.clip(mi, 0, max(n_slots - 1, 0))
    mesh.calc_loop_triangles()
    T = len(mesh.loop_triangles)
    tl = np.empty(T * 3, np.int32)
    mesh.loop_triangles.foreach_get("loops", tl)
    tp = np.empty(T, np.int32)
    mesh.loop_triangles.foreach_get("polygon_index", tp)
    m = _Mesh(co.reshape(V, 3).astype(np.float64), cv.astype(np.int64), ls.astype(np.int64), lt.astype(np.int64),
              mi.astype(np.int64), tl.reshape(T, 3).astype(np.int64), tp.astype(np.int64))
    if want_receiver:
        n = np.empty(C * 3, np.float32)
        mesh.corner_normals.foreach_get("vector", n)   # Blender 4.1+ (4.2 LTS and 5.0 have it)
        m.corner_normals = n.reshape(C, 3)
        active = mesh.uv_layers.active_render if hasattr(mesh.uv_layers, "active_render") else None
        if active is None:
            active = next((u for u in mesh.uv_layers if u.active_render), None)
        m.uv_default = active.name if active is not None else None
        for name in uv_names:
            layer = mesh.uv_layers.get(name if name is not None else (m.uv_default or ""))
            if layer is not None and layer.name not in m.uv:
                uv = np.empty(C * 2, np.float32)
                layer.uv.foreach_get("vector", uv)
                m.uv[layer.name] = uv.reshape(C, 2)
    return m


# --------------------------------------------------------------------------- lights

def light_set_of_objects(verts, counts, radiance, two_sided, owner, object_names, where, occludes=False) -> LightSet:
    """LightSet.from_polygons, with a refused polygon named by its object and
    face (`where[i]`) rather than by its index in the whole scene."""
    try:
        return LightSet.from_polygons(verts, counts, radiance, two_sided, occludes=occludes)
    except InvalidInputError as exc:
        m = re.search(r"polygon (\d+)", str(exc))
        if not m:
            raise
        i = int(m.group(1))
        raise InvalidInputError(f"object '{object_names[owner[i]]}' {where[i]}: {exc}") from exc


# --------------------------------------------------------------------------- the walk

def slot_materials(obj) -> list:
    """The materials a geometry object's faces use, by slot ([None] for no material)."""
    slots = [s.material for s in obj.material_slots]
    if not slots and getattr(obj.data, "materials", None) is not None:
        slots = list(obj.data.materials)
    return slots or [None]


def emissive_objects(scene) -> set:
    """The names of the scene's geometry objects whose materials emit (as collect reads them)."""
    mats = Materials(Images())
    return {ob.name for ob in scene.objects if ob.type in GEOMETRY_TYPES
            and any(mats.surface(m, ob.name).emits for m in slot_materials(ob))}


class SceneCollector:
    def __init__(self, depsgraph, tolerance, want_receivers):
        self.dg = depsgraph
        self.tol = tolerance
        self.want_receivers = want_receivers
        self.images = Images()
        self.mats = Materials(self.images)
        self.left_out: list = []
        self.notes: list = []
        self._note_set = set()
        # lights
        self.l_verts, self.l_counts, self.l_rad, self.l_two, self.l_owner, self.l_where, self.l_seen = \
            [], [], [], [], [], [], []
        self.l_occludes: list = []
        self.light_objects: list = []
        self.s_centre, self.s_radius, self.s_rad, self.s_soft = [], [], [], []   # sphere lights
        self.s_cone = []
        self.kinds: dict = {}                # previewed lights by kind (CollectedScene.light_kinds)
        self.world_previewed = False
        self.environment = None              # (E*E, 3) SH of a world that is not constant (world_light "map")
        self.render_worlds = True            # may render a world map (False in handlers: the cached map only)
        # receivers
        self.r_pos, self.r_nrm, self.r_alb, self.r_tri, self.r_emit = [], [], [], [], []
        self.r_culled, self.r_emit_back = [], []
        self.r_spec = []   # per receiver object: (bsdf, roughness, metallic, level, ior, colour) per vertex
        self.receiver_objects: list = []
        self.receiver_casts: list = []
        self.r_total = 0
        self._mesh_cache = {}

    def note(self, text):
        if text not in self._note_set:
            self._note_set.add(text)
            self.notes.append(text)

    # -- invisible objects (the viewport depsgraph omits them)
    def scan_hidden(self):
        vl = self.dg.view_layer
        listed = set()

        def relevant(o):
            if o.type == "LIGHT":
                return True
            if o.type in GEOMETRY_TYPES:
                # the lights-only path reports only meshes that would emit
                return self.want_receivers or any(
                    self.mats.surface(s.material, o.name).emits for s in o.material_slots)
            return o.type == "EMPTY" and o.instance_type == "COLLECTION" and o.instance_collection is not None

        in_layer = set()
        for o in vl.objects:
            in_layer.add(o.name)
            if not relevant(o) or o.visible_get(view_layer=vl):
                continue
            if o.hide_viewport:
                why = "disabled in viewports"
            elif o.hide_get(view_layer=vl):
                why = "hidden"
            else:
                why = "in a hidden collection"
            self.left_out.append((o.name, why))
            listed.add(o.name)

        def walk(lc):
            for child in lc.children:
                if child.exclude:
                    for o in child.collection.all_objects:
                        if o.name not in in_layer and o.name not in listed and relevant(o):
                            self.left_out.append((o.name, f"collection '{child.collection.name}' "
                                                          f"is excluded from the view layer"))
                            listed.add(o.name)
                else:
                    walk(child)
        walk(vl.layer_collection)

    def run(self):
        self.scan_hidden()
        self.world(self.dg.scene)
        counters: dict = {}
        for inst in self.dg.object_instances:
            obj = inst.object
            if obj is None or not inst.show_self:
                continue
            base = obj.original.name if obj.original is not None else obj.name
            if inst.is_instance:
                k = counters.get(base, 0)
                counters[base] = k + 1
                name = f"{base} [instance {k}]"
            else:
                name = base
            self.collect_object(name, base, obj, np.array(inst.matrix_world, dtype=np.float64))

    def collect_object(self, name, base, obj, M):
        """One evaluated object (light or geometry) at world matrix M; others give nothing.
        The incremental light cache (light_cache.py) calls this per changed object."""
        if obj.type == "LIGHT" and obj.data.type in ("POINT", "SPOT"):
            self.point_light(name, obj, M)
        elif obj.type == "LIGHT" and obj.data.type == "SUN":
            self.sun_light(name, obj, M)
        elif obj.type == "LIGHT":
            self.area_light(name, obj, M)
        elif obj.type in GEOMETRY_TYPES:
            self.geometry(name, base, obj, M)

    # -- lights
    def add_polys(self, name, polys, rad, two, where, seen, occludes):
        """polys: list of (E, 3) arrays; rad (P, 3); two (P,) bool; where: per-polygon labels;
        seen (P,) bool: drawn by the preview as an emitter (the camera sees it, and no receiver
        of the preview draws its surface); occludes: faces of a mesh (LightSet.occludes), not
        a Light object's shape."""
        if not polys:
            return
        owner = len(self.light_objects)
        self.light_objects.append(name)
        self.l_verts.extend(polys)
        self.l_counts.extend(len(p) for p in polys)
        self.l_rad.append(np.asarray(rad, dtype=np.float64).reshape(-1, 3))
        self.l_two.append(np.asarray(two, dtype=bool).reshape(-1))
        self.l_owner.append(np.full(len(polys), owner, dtype=np.int64))
        self.l_where.extend(where)
        self.l_seen.append(np.broadcast_to(np.asarray(seen, dtype=bool), (len(polys),)).copy())
        self.l_occludes.append(np.full(len(polys), bool(occludes)))

    def add_sphere(self, centre, radius, radiance, soft, cone):
        self.s_centre.append(centre)
        self.s_radius.append(radius)
        self.s_rad.append(radiance)
        self.s_soft.append(soft)
        self.s_cone.append(cone)

    def point_light(self, name, obj, M):
        sphere = light_objects.point_light(name, obj, M, self.left_out, self.note)
        if sphere is not None:
            self.add_sphere(*sphere)
            kind = obj.data.type.lower()
            self.kinds[kind] = self.kinds.get(kind, 0) + 1

    def sun_light(self, name, obj, M):
        sphere = light_objects.sun_light(name, obj, M, self.left_out, self.note)
        if sphere is not None:
            self.add_sphere(*sphere)
            self.kinds["sun"] = self.kinds.get("sun", 0) + 1

    def world(self, scene):
        sphere, environment = light_objects.world_as_light(scene, self.render_worlds, self.left_out, self.note)
        if environment is not None:
            self.environment = environment
            self.world_previewed = True
        if sphere is not None:
            self.world_previewed = True
            self.add_sphere(*sphere)

    def spheres(self) -> Spheres | None:
        if not self.s_centre:
            return None
        return Spheres.of(np.array(self.s_centre), np.array(self.s_radius), np.array(self.s_rad),
                          np.array(self.s_soft, bool), np.array(self.s_cone))

    def area_light(self, name, obj, M):
        polygon = light_objects.area_light(name, obj, M, self.tol, self.left_out, self.note)
        if polygon is not None:
            P, L, camera = polygon
            self.add_polys(name, [P], L[None, :], [False], ["area light"], camera, occludes=False)

    # -- meshes
    def geometry(self, name, base, obj, M):
        slots = slot_materials(obj)
        surfaces = [self.mats.surface(m, name) for m in slots]
        for s, m in zip(surfaces, slots):
            for t in s.notes:
                self.note(f"'{base}': {t}")
        emits = [s.emits for s in surfaces]
        reflects = [s.albedo is not None for s in surfaces]
        if not any(emits) and not any(reflects):
            if any(s.has_emission for s in surfaces):
                self.left_out.append((name, ZERO_STRENGTH))
            elif self.want_receivers:
                self.left_out.append((name, "its material neither emits nor reflects"))
            return
        if not any(emits) and not self.want_receivers:
            return
        if any(emits) and not obj.visible_diffuse:
            # Cycles: diffuse surfaces do not see it, so it lights nothing in this preview.
            self.left_out.append((name, "emits but is not visible to diffuse rays (Object > Visibility)"))
            emits = [False] * len(emits)
            if not (self.want_receivers and any(reflects)):
                return
        uv_names = {s.albedo_texture[1] for s in surfaces
                    if s.albedo_texture is not None and s.albedo_texture[1] is not False}
        want_rec = self.want_receivers and any(reflects)
        key = (obj.original.as_pointer() if obj.original is not None else 0,
               obj.data.as_pointer() if obj.data is not None else 0,
               tuple(m.as_pointer() if m is not None else 0 for m in slots), want_rec)
        mesh = self._mesh_cache.get(key)
        if mesh is None:
            try:
                bm = obj.to_mesh()
            except RuntimeError:
                bm = None
            if bm is None:
                self.left_out.append((name, "has no mesh geometry"))
                return
            try:
                mesh = _read_mesh(bm, len(slots), want_rec, uv_names)
            finally:
                obj.to_mesh_clear()
            self._mesh_cache[key] = mesh
        if len(mesh.loop_total) == 0:
            self.left_out.append((name, "has no faces"))
            return
        flip = np.linalg.det(M[:3, :3]) < 0
        if any(emits):
            light_objects.linking_note(name, obj, self.note)
            # (an object with Ray Visibility > Shadow off stops no shadow ray: its faces hide nothing)
            self.mesh_lights(name, mesh, M, surfaces, flip, camera=bool(getattr(obj, "visible_camera", True)),
                             occludes=bool(getattr(obj, "visible_shadow", True)))
        if want_rec:
            self.receiver(name, mesh, M, surfaces, reflects, flip,
                          casts_shadow=bool(getattr(obj, "visible_shadow", True)))

    def mesh_lights(self, name, mesh, M, surfaces, flip, camera=True, occludes=True):
        emit_mask = np.array([s.emits for s in surfaces])[mesh.mat_index]
        faces = np.flatnonzero(emit_mask)
        if faces.size == 0:
            return
        polys, face_of, degenerate, nonplanar = face_polygons(
            transform(M, mesh.co), mesh.corner_vert, mesh.loop_start, mesh.loop_total, mesh.tri_corners,
            mesh.tri_face, faces)
        for f in faces[degenerate][:20]:
            self.left_out.append((name, f"face {int(f)} has zero area: skipped"))
        if degenerate.sum() > 20:
            self.left_out.append((name, f"{int(degenerate.sum()) - 20} more zero-area faces skipped"))
        if nonplanar.any():
            self.note(f"'{name}': {int(nonplanar.sum())} non-planar emissive faces triangulated")
        if not polys:
            return
        face_of = np.asarray(face_of, dtype=np.int64)
        front = np.array([s.front for s in surfaces])[mesh.mat_index[face_of]]
        back = np.array([s.back for s in surfaces])[mesh.mat_index[face_of]]
        # a face whose material also reflects is a receiver, which draws it (with its emission)
        seen = camera & ~np.array([s.albedo is not None for s in surfaces])[mesh.mat_index[face_of]]
        out_p, out_L, out_two, out_i, out_seen = sided_polygons(polys, front, back, seen, flip)
        self.add_polys(name, out_p, out_L, out_two, [f"face {int(face_of[i])}" for i in out_i], out_seen,
                       occludes)

    def receiver(self, name, mesh, M, surfaces, reflects, flip, casts_shadow=True):
        rec_face = np.array(reflects)[mesh.mat_index]
        if not rec_face.any():
            return
        corner_face = np.repeat(np.arange(len(mesh.loop_total)), mesh.loop_total)
        corner_ok = rec_face[corner_face]
        cmat = mesh.mat_index[corner_face]
        n_mat = int(mesh.mat_index.max()) + 1 if len(mesh.mat_index) else 1
        out, first = weld_corners(mesh.corner_vert, cmat, mesh.corner_normals, corner_ok, len(mesh.co), n_mat)
        n_out = len(first)
        sel = np.flatnonzero(corner_ok)
        pos = transform(M, mesh.co[mesh.corner_vert[first]])
        n_out_nrm, n_bad = world_normals(M, mesh.corner_normals[first])
        if n_bad:
            self.note(f"'{name}': {n_bad} vertices of degenerate faces have no normal; +Z used")
        # albedo per output vertex
        alb = np.zeros((n_out, 3))
        mats_alb = np.array([s.albedo if s.albedo is not None else BLACK for s in surfaces])
        alb[:] = mats_alb[cmat[first]]
        for mi, s in enumerate(surfaces):
            if s.albedo_texture is None or not reflects[mi]:
                continue
            image, uvname = s.albedo_texture
            mc = sel[cmat[sel] == mi]
            if mc.size == 0:
                continue
            layer = (uvname if uvname else mesh.uv_default) if uvname is not False else None
            px = self.images.pixels(image, self.notes, f"'{name}'")
            if layer is None or layer not in mesh.uv:
                self.note(f"'{name}': colour texture '{image.name}' has no UV map to sample; "
                          f"previewed with its mean colour")
                continue
            means, has = texture_per_vertex(px, mesh.uv[layer][mc], out[mc], n_out)
            alb[has] = means
            self.note(f"'{name}': base colour is textured ('{image.name}'); sampled at the corners "
                      f"and averaged per vertex")
        tri_ok = rec_face[mesh.tri_face]
        tris = out[mesh.tri_corners[tri_ok]]
        if flip:
            tris = tris[:, ::-1]   # keep triangles CCW around the (transformed) normal
        self.r_pos.append(pos)
        self.r_nrm.append(n_out_nrm)
        self.r_alb.append(alb)
        vm = cmat[first]   # the material slot of each output vertex
        self.r_spec.append((np.array([s.bsdf for s in surfaces], np.int8)[vm],
                            np.array([s.roughness for s in surfaces])[vm],
                            np.array([s.metallic for s in surfaces])[vm],
                            np.array([s.specular_level for s in surfaces])[vm],
                            np.array([s.ior for s in surfaces])[vm],
                            np.array([s.specular_colour if s.specular_colour is not None else BLACK
                                      for s in surfaces])[vm],
                            np.array([s.specular_tint if s.specular_tint is not None else np.ones(3)
                                      for s in surfaces])[vm],
                            np.array([s.multiscatter for s in surfaces], bool)[vm]))
        # what the surface emits itself (Principled emission): the preview draws it on top
        self.r_emit.append(np.array([s.front for s in surfaces])[vm])
        self.r_emit_back.append(np.array([s.back for s in surfaces])[vm])
        self.r_culled.append(np.array([s.culled for s in surfaces], bool)[vm])
        self.r_tri.append((tris + self.r_total).astype(np.uint32))
        self.receiver_objects.append((name, self.r_total, n_out))
        self.receiver_casts.append(casts_shadow)
        self.r_total += n_out

    # -- results
    def lightset(self):
        ls, owner, seen = self._lightset()
        return ls.with_environment(self.environment), owner, seen

    def _lightset(self):
        spheres = self.spheres()
        if not self.l_verts:
            return LightSet.empty().with_spheres(spheres or Spheres.none()), np.zeros(0, np.int64), np.zeros(0, bool)
        verts = np.concatenate(self.l_verts)
        counts = np.array(self.l_counts, dtype=np.int64)
        rad = np.concatenate(self.l_rad)
        two = np.concatenate(self.l_two)
        owner = np.concatenate(self.l_owner)
        ls = light_set_of_objects(verts, counts, rad, two, owner, self.light_objects, self.l_where,
                                  np.concatenate(self.l_occludes))
        return (ls if spheres is None else ls.with_spheres(spheres)), owner, np.concatenate(self.l_seen)

    def receivers(self):
        if not self.r_pos:
            z = np.zeros((0, 3))
            return Receivers.from_arrays(z, z, z), np.zeros((0, 3), np.uint32)
        spec = {}
        if any(np.any(b != 0) for b, *_ in self.r_spec):   # glossy fields only where a lobe exists
            cols = [np.concatenate(c) for c in zip(*self.r_spec)]
            spec = dict(zip(("bsdf", "roughness", "metallic", "specular_level", "ior", "specular_colour",
                             "specular_tint", "multiscatter"), cols))
        if any(np.any(e != 0) for e in self.r_emit):
            spec["emission"] = np.concatenate(self.r_emit)
        if any(np.any(e != b) for e, b in zip(self.r_emit, self.r_emit_back)):
            spec["emission_back"] = np.concatenate(self.r_emit_back)
        if any(c.any() for c in self.r_culled):
            spec["culled"] = np.concatenate(self.r_culled)
        return (Receivers.from_arrays(np.concatenate(self.r_pos), np.concatenate(self.r_nrm),
                                      np.concatenate(self.r_alb), **spec),
                np.concatenate(self.r_tri))


def _digest(*arrays) -> bytes:
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.digest()


def _light_key(ls: LightSet) -> bytes:
    sp = ls.spheres
    env = [] if ls.environment is None else [ls.environment]
    return _digest(ls.vertices, ls.counts, ls.radiance, ls.two_sided, ls.occludes, sp.centres, sp.radii,
                   sp.radiance, sp.soft, *env)


def collect_lights(depsgraph, *, polygon_tolerance: float = 1e-3):
    """Lights only (for live updates): (lights, light_owner, light_objects, left_out, notes, light_seen).

    Meshes whose materials cannot emit are not converted at all."""
    c = SceneCollector(depsgraph, polygon_tolerance, want_receivers=False)
    c.render_worlds = False     # (live updates: the bake rendered the world's map; a changed one waits)
    c.run()
    ls, owner, seen = c.lightset()
    return ls, owner, c.light_objects, c.left_out, c.notes, seen


def collect_scene(depsgraph, *, polygon_tolerance: float = 1e-3, render_worlds: bool = True) -> CollectedScene:
    """The evaluated scene as lights and receivers (see the module docstring for every convention).
    render_worlds=False (inside depsgraph or undo handlers, which must not render): a world whose
    map is not cached is left out, and world_probe.wanted says which (handlers render it later)."""
    c = SceneCollector(depsgraph, polygon_tolerance, want_receivers=True)
    c.render_worlds = render_worlds
    c.run()
    ls, owner, seen = c.lightset()
    rec, tris = c.receivers()
    return CollectedScene(
        lights=ls, light_owner=owner, light_objects=c.light_objects, receivers=rec,
        receiver_triangles=tris, receiver_objects=c.receiver_objects, left_out=c.left_out, notes=c.notes,
        receiver_casts_shadow=list(c.receiver_casts), light_seen=seen, world_previewed=c.world_previewed,
        light_kinds=dict(polygons=len(ls), **c.kinds, world=int(c.world_previewed)),
        receiver_key=_digest(rec.positions, rec.normals, rec.albedo, tris, np.array(c.receiver_casts, bool),
                             *([] if rec.emission is None else [rec.emission]),
                             *([] if rec.culled is None else [rec.culled]),
                             *([] if rec.emission_back is None else [rec.emission_back]),
                             *([rec.bsdf, rec.roughness, rec.metallic, rec.specular_level, rec.ior,
                                rec.specular_colour, rec.specular_tint, rec.multiscatter]
                               if rec.bsdf is not None else [])),
        light_key=_light_key(ls))
