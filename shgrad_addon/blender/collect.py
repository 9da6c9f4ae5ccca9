"""collect: the evaluated Blender scene as plain arrays for the bpy-free core.

Reads the *evaluated* depsgraph (modifiers, instancing and geometry nodes
applied) in world space and returns a CollectedScene: a LightSet of polygonal
lights with the radiance Cycles renders, and Receivers (vertex positions,
split normals, diffuse albedo) with triangles for drawing. Everything that is
not previewed is listed in ``left_out`` with a reason, and every approximation
is stated in ``notes``; nothing is dropped or simplified silently.

Conventions, each measured against Cycles 5.0 renders (tests/blender/test_collect.py
pins them, so a Blender version that changes one fails a test):

Emissive meshes
  - Emission shader: radiance = Color x Strength. Principled BSDF:
    Emission Color x Emission Strength.
  - Emissive mesh faces emit from both sides in Cycles. A face is one-sided only
    when the material makes it so, which we detect as a Mix Shader whose Fac is
    Geometry > Backfacing: its first shader input is the front side, its second
    the back side (either may carry the emission; a back-only emitter becomes a
    polygon with reversed winding; different emission on the two sides gives
    two one-sided polygons). ``material.cycles.emission_sampling`` ('FRONT',
    'BACK', 'NONE', ...) is only a sampling hint: a face with 'FRONT' still
    lights what lies behind it in a render (measured), so it does not change
    sidedness here.
  - A material that only emits (Emission, or a mix of emission and nothing)
    makes a light and not a receiver. A material that emits and also has a
    reflecting BSDF (Principled with emission, Add/Mix of Emission and a BSDF)
    makes both: Cycles lights other surfaces with it and it reflects light.
  - Planar faces stay whole polygons (CCW = Blender's face normal, flipped for
    negative-determinant transforms so that the front stays where Cycles puts
    it); non-planar faces are replaced by their loop triangles; zero-area faces
    are skipped and listed in left_out (they emit nothing).
  - Textured or node-driven emission colour uses the image's mean colour (or
    the socket's own value for other nodes) and says so in notes.
  - An object whose ray visibility for diffuse rays is off does not light
    diffuse surfaces in Cycles: left out.
  - A receiver whose ray visibility for shadows is off (Object > Visibility >
    Ray Visibility > Shadow) casts no shadow with shadows on, as in Cycles
    (receiver_casts_shadow); it is still lit and shadowed by others.

Area lights
  - radiance = Power x 2^Exposure / (pi x Area) x Color (x blackbody colour when
    "use temperature" is on), emitted only toward the light's local -Z (the
    world direction of the transformed -Z axis: a light mirrored in Z emits the
    other way, one mirrored in X does not). Area = |X axis| x |Y axis| x size x
    size_y in world units (object scale applies), x pi/4 for disks and
    ellipses. With "normalize" off, radiance = Power x 2^Exposure / pi x Color
    (no division by the area). ``diffuse_factor`` does not change Cycles renders
    (measured) and is ignored.
  - Disks and ellipses become regular polygons with the same area as the true
    shape, so the light's power and its radiance (the brightness a camera sees)
    are both exact. The side count is the smallest multiple of 4 for which the
    polygon's boundary stays within ``polygon_tolerance`` x radius of the true
    ellipse: an equal-area N-gon deviates by at most pi^2 / (3 N^2) of the
    radius, so N = ceil(pi / sqrt(3 tol)) (60 sides at the default 1e-3). The
    irradiance error is of that order at receivers next to the rim and far
    smaller elsewhere.
  - spread < 180 deg (not a uniform emitter), portals, zero power or colour,
    zero size, invisible to diffuse rays: left out with the reason. Light node
    trees are not evaluated (noted).
  - Point, spot and sun lights are not polygonal: left out, "not polygonal:
    not previewed".

Receivers
  - Meshes (and curves, text, metaballs: anything with to_mesh()) whose faces
    have a reflecting material. One output vertex per distinct (mesh vertex,
    material slot, split normal): smooth meshes keep their vertex count, hard
    edges and material borders split. Normals are Blender's corner normals
    (custom and sharp edges included), transformed by the inverse transpose.
  - Albedo: Principled "Base Color", Diffuse "Color" (linear RGB). An Image
    Texture on it is sampled at each corner's UV (nearest texel, repeat) and
    averaged per output vertex; colour-managed sRGB byte images are decoded to
    linear. No material: Cycles' default surface, which in Cycles 5.0 is a
    Principled BSDF with base colour 0.8 (measured: it renders up to ~10 %
    brighter than a Diffuse 0.8 where its specular highlight is); we preview it
    as diffuse 0.8 and say so in notes.
  - Specular lobe (Receivers' optional glossy fields; core/glossy.py makes the
    weights): Principled roughness, metallic, Specular IOR Level, IOR and base
    colour; Glossy BSDF colour and roughness (no diffuse part); whether the node's
    distribution is Multiscatter GGX (Cycles' default). Anisotropy and coat are not
    previewed (noted); Beckmann and Ashikhmin-Shirley are previewed as GGX (noted).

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
import math
import re
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..core.environment import project_equirect
from ..core.errors import InvalidInputError
from ..core.light_shapes import (area_light_polygon, area_light_radiance, disk_side_count,  # noqa: F401
                                 point_light_radiance, polygon_shape, spot_cone, sun_light_sphere,
                                 transform, world_sphere)
from ..core.lights import NO_CONE, LightSet, Spheres
from ..core.plan import Receivers

__all__ = ["CollectedScene", "collect_scene", "collect_lights", "disk_side_count", "DEFAULT_ALBEDO"]

DEFAULT_ALBEDO = 0.8          # Cycles' default surface: Principled BSDF, base colour 0.8
NOT_POLYGONAL = "a light of a kind shgrad does not know: not previewed"
# A point light of radius 0 (a delta light in Cycles) becomes a sphere this small, relative to
# its distance from the scene's origin or 1 unit: the kernel is exact for caps far smaller
POINT_RADIUS_FLOOR = 1e-6
ENVIRONMENT_BANDS = 16     # a world map's SH bands (the most any plan uses)
ZERO_STRENGTH = "zero strength"
# A face is kept whole when no vertex leaves its Newell plane by more than this
# fraction of its size (the kernel refuses beyond 1e-6; float32 meshes rotated in
# float64 land around 1e-7, so this leaves margin both ways).
PLANAR_TOL = 1e-7
# Zero-area test, a little stricter than the kernel's (area < 1e-13 size^2).
AREA_TOL = 1e-12
# Split normals are grouped on a grid of 2^-19 (2e-6, invisible in shading); each
# component then needs 0 .. 2^20 after the offset: three 21-bit fields in an int64.
NORMAL_QUANTUM_BITS = 19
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


# --------------------------------------------------------------------------- materials

@dataclass
class _Surface:
    """What a shader (sub)tree means for the preview."""
    front: np.ndarray                        # emitted radiance seen on the front side (3,)
    back: np.ndarray                         # ... on the back side
    albedo: np.ndarray | None = None         # diffuse colour; None: the surface does not reflect
    albedo_texture: tuple | None = None      # (image, uv map name or None) sampled for the albedo
    notes: list = field(default_factory=list)
    has_emission: bool = False               # an Emission shader is present (maybe at strength 0)
    # the specular lobe, as the material states it (core/glossy.py turns it into weights)
    bsdf: int = 0                            # 0 diffuse only, 1 Principled, 2 Glossy BSDF
    roughness: float = 0.5
    metallic: float = 0.0
    specular_level: float = 0.5              # Principled "Specular IOR Level"
    ior: float = 1.5
    specular_colour: np.ndarray | None = None   # Glossy BSDF colour / Principled base colour
    specular_tint: np.ndarray | None = None     # Principled "Specular Tint" (tints the dielectric F0)
    culled: bool = False                     # the material's Backface Culling (viewport: front only)
    multiscatter: bool = False               # the lobe's distribution is Multiscatter GGX

    @property
    def emits(self) -> bool:
        return bool(np.any(self.front != 0) or np.any(self.back != 0))


_BLACK = np.zeros(3)


def _nothing() -> _Surface:
    return _Surface(_BLACK.copy(), _BLACK.copy())


def _srgb_to_linear(c):
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


class _Images:
    """Image pixels as float64 linear RGB (H, W, 3), read once per collect."""

    def __init__(self):
        self._pixels = {}

    def pixels(self, image, notes, who):
        key = image.as_pointer()
        if key not in self._pixels:
            self._pixels[key] = self._read(image, notes, who)
        return self._pixels[key]

    @staticmethod
    def _read(image, notes, who):
        n = len(image.pixels)            # loads the buffer of a file image if needed
        w, h = image.size
        ch = image.channels
        if n == 0 or n != w * h * ch:
            notes.append(f"{who}: image '{image.name}' has no pixels (missing file?); "
                         f"previewed as magenta like Cycles")
            return np.array([[[1.0, 0.0, 1.0]]])
        buf = np.empty(w * h * ch, dtype=np.float32)
        image.pixels.foreach_get(buf)
        px = buf.reshape(h, w, ch).astype(np.float64)
        rgb = px[..., :3] if ch >= 3 else np.repeat(px[..., :1], 3, axis=2)
        space = image.colorspace_settings.name
        if not image.is_float and space in ("sRGB",):
            # Byte images are handed out as encoded values; Cycles decodes sRGB to linear.
            rgb = _srgb_to_linear(rgb)
        elif space not in ("sRGB", "Linear Rec.709", "Linear", "Non-Color", "Raw", "Linear CIE-XYZ E"):
            notes.append(f"{who}: image '{image.name}' colour space '{space}' is not converted")
        return rgb


def _follow(socket):
    """The socket feeding `socket` (through reroutes), or None."""
    seen = 0
    while socket is not None and socket.is_linked and seen < 64:
        link = socket.links[0]
        if not link.is_valid or link.is_muted:
            return None
        node = link.from_node
        if node.bl_idname == "NodeReroute":
            socket = node.inputs[0]
            seen += 1
            continue
        return link.from_socket
    return None


class _Materials:
    """Per-material analysis, cached for one collect."""

    def __init__(self, images: _Images):
        self.images = images
        self._cache = {}

    def surface(self, material, who: str) -> _Surface:
        key = material.as_pointer() if material is not None else 0
        if key not in self._cache:
            self._cache[key] = self._analyse(material)
            self._cache[key].culled = bool(getattr(material, "use_backface_culling", False))
        s = self._cache[key]
        return s

    # -- inputs
    def _color(self, node, name, notes, where):
        sock = node.inputs[name]
        src = _follow(sock)
        if src is None:
            return np.array(sock.default_value[:3], dtype=np.float64), None
        fn = src.node
        if fn.bl_idname == "ShaderNodeRGB":
            return np.array(fn.outputs[0].default_value[:3], dtype=np.float64), None
        if fn.bl_idname == "ShaderNodeValue":
            return np.full(3, float(fn.outputs[0].default_value)), None
        if fn.bl_idname == "ShaderNodeTexImage" and fn.image is not None and src.name == "Color":
            px = self.images.pixels(fn.image, notes, where)
            return px.reshape(-1, 3).mean(axis=0), (fn.image, _uv_map_of(fn))
        notes.append(f"{where}: {name} is driven by node '{fn.name}' ({fn.bl_idname}); "
                     f"previewed with the socket's own value {tuple(round(v, 4) for v in sock.default_value[:3])}")
        return np.array(sock.default_value[:3], dtype=np.float64), None

    def _value(self, node, name, notes, where):
        sock = node.inputs[name]
        src = _follow(sock)
        if src is None:
            return float(sock.default_value)
        if src.node.bl_idname == "ShaderNodeValue":
            return float(src.node.outputs[0].default_value)
        notes.append(f"{where}: {name} is driven by node '{src.node.name}' ({src.node.bl_idname}); "
                     f"previewed with the socket's own value {float(sock.default_value):g}")
        return float(sock.default_value)

    def _specular(self, s: _Surface, node, bsdf: int, colour, where) -> None:
        """Copies a Principled / Glossy node's specular inputs onto the surface (values only)."""
        notes = s.notes
        s.bsdf, s.specular_colour = bsdf, np.array(colour, dtype=np.float64)
        s.roughness = self._value(node, "Roughness", notes, where) if "Roughness" in node.inputs else 0.5
        if bsdf == 1:
            s.metallic = self._value(node, "Metallic", notes, where) if "Metallic" in node.inputs else 0.0
            s.specular_level = (self._value(node, "Specular IOR Level", notes, where)
                                if "Specular IOR Level" in node.inputs else 0.5)
            s.ior = self._value(node, "IOR", notes, where) if "IOR" in node.inputs else 1.5
            tint = node.inputs.get("Specular Tint")
            if tint is not None and tint.type == 'RGBA':   # a colour since Blender 4.0
                s.specular_tint = self._color(node, "Specular Tint", notes, where)[0]
        has_lobe = bsdf == 2 or s.metallic > 0 or s.specular_level > 0
        distribution = getattr(node, "distribution", "GGX")
        s.multiscatter = distribution == "MULTI_GGX"
        if has_lobe and distribution not in ("GGX", "SHARP", "MULTI_GGX"):
            notes.append(f"{where}: {distribution} reflection is previewed as GGX")
        if "Anisotropy" in node.inputs and (node.inputs["Anisotropy"].is_linked
                                            or node.inputs["Anisotropy"].default_value != 0):
            notes.append(f"{where}: anisotropy is not previewed (isotropic GGX)")

    # -- shaders
    def _analyse(self, material) -> _Surface:
        if material is None:
            s = _nothing()
            s.albedo = np.full(3, DEFAULT_ALBEDO)
            # Cycles' default surface: Principled, base colour 0.8, roughness 0.5, IOR 1.5,
            # Specular IOR Level 0.5 (its dielectric layer is previewed like any Principled's)
            s.bsdf, s.specular_colour = 1, s.albedo.copy()
            s.notes.append("no material: Cycles' default surface (Principled, base colour 0.8)")
            return s
        where = f"material '{material.name}'"
        tree = material.node_tree
        if tree is None or not _uses_nodes(material):
            s = _nothing()
            s.albedo = np.array(material.diffuse_color[:3], dtype=np.float64)
            return s
        outputs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"
                   and n.target in ("ALL", "CYCLES")]
        if not outputs:
            s = _nothing()
            s.albedo = _BLACK.copy()
            s.notes.append(f"{where}: no material output for Cycles (renders black)")
            return s
        out = next((n for n in outputs if n.is_active_output), outputs[0])
        src = _follow(out.inputs["Surface"])
        if src is None:
            s = _nothing()
            s.albedo = _BLACK.copy()
            s.notes.append(f"{where}: nothing is connected to Surface (renders black)")
            return s
        return self._shader(src, where, 0)

    def _shader(self, out_socket, where, depth) -> _Surface:
        if out_socket is None:
            return _nothing()
        node = out_socket.node
        kind = node.bl_idname
        notes = []
        if depth > 32:
            s = _nothing()
            s.notes.append(f"{where}: shader tree too deep; rest ignored")
            return s
        if kind == "ShaderNodeEmission":
            c, tex = self._color(node, "Color", notes, where)
            if tex is not None:
                notes.append(f"{where}: emission is textured; previewed with its average colour")
            L = c * self._value(node, "Strength", notes, where)
            return _Surface(L.copy(), L.copy(), notes=notes, has_emission=True)
        if kind == "ShaderNodeBsdfPrincipled":
            base, tex = self._color(node, "Base Color", notes, where)
            ec, etex = self._color(node, "Emission Color", notes, where)
            if etex is not None:
                notes.append(f"{where}: emission is textured; previewed with its average colour")
            L = ec * self._value(node, "Emission Strength", notes, where)
            for name in ("Transmission Weight",):
                if name in node.inputs and (node.inputs[name].is_linked or node.inputs[name].default_value > 0):
                    notes.append(f"{where}: {name} is not previewed (diffuse with the base colour)")
            s = _Surface(L.copy(), L.copy(), base, tex, notes)
            self._specular(s, node, 1, base, where)
            return s
        if kind in ("ShaderNodeBsdfGlossy", "ShaderNodeBsdfAnisotropic"):
            colour, tex = self._color(node, "Color", notes, where)
            if tex is not None:
                notes.append(f"{where}: glossy colour is textured; previewed with its average colour")
            s = _Surface(_BLACK.copy(), _BLACK.copy(), _BLACK.copy(), None, notes)
            self._specular(s, node, 2, colour, where)
            return s
        if kind == "ShaderNodeBsdfDiffuse":
            base, tex = self._color(node, "Color", notes, where)
            return _Surface(_BLACK.copy(), _BLACK.copy(), base, tex, notes)
        if kind == "ShaderNodeAddShader":
            a = self._shader(_follow(node.inputs[0]), where, depth + 1)
            b = self._shader(_follow(node.inputs[1]), where, depth + 1)
            return _combine(a, b, 1.0, 1.0, notes)
        if kind == "ShaderNodeMixShader":
            a = self._shader(_follow(node.inputs[1]), where, depth + 1)
            b = self._shader(_follow(node.inputs[2]), where, depth + 1)
            fac_src = _follow(node.inputs[0])
            if fac_src is not None and fac_src.node.bl_idname == "ShaderNodeNewGeometry" \
                    and fac_src.name == "Backfacing":
                # Fac = 0 on the front, 1 on the back: the first shader is the front side.
                s = _Surface(a.front.copy(), b.back.copy(), notes=a.notes + b.notes + notes,
                             has_emission=a.has_emission or b.has_emission)
                s.albedo, s.albedo_texture = (a.albedo, a.albedo_texture) if a.albedo is not None \
                    else (b.albedo, b.albedo_texture)
                if a.albedo is not None and b.albedo is not None and not np.allclose(a.albedo, b.albedo):
                    s.notes.append(f"{where}: front and back reflect differently; previewed with the front")
                return s
            f = min(max(self._value(node, "Fac", notes, where), 0.0), 1.0)
            return _combine(a, b, 1.0 - f, f, notes)
        if kind in ("ShaderNodeBsdfTransparent", "ShaderNodeHoldout", "ShaderNodeBackground"):
            return _Surface(_BLACK.copy(), _BLACK.copy(), notes=notes)
        if kind == "ShaderNodeGroup":
            s = _nothing()
            s.albedo = np.full(3, DEFAULT_ALBEDO)
            s.notes.append(f"{where}: node group '{node.name}' is not evaluated; previewed as diffuse 0.8")
            return s
        # Another BSDF (glossy, glass, toon, sss, ...): diffuse with its colour, said so.
        s = _nothing()
        if "Color" in node.inputs and node.inputs["Color"].type == "RGBA":
            s.albedo, s.albedo_texture = self._color(node, "Color", notes, where)
        elif "Base Color" in node.inputs:
            s.albedo, s.albedo_texture = self._color(node, "Base Color", notes, where)
        else:
            s.albedo = np.full(3, DEFAULT_ALBEDO)
        s.notes = notes + [f"{where}: shader '{node.name}' ({kind}) is previewed as diffuse with its colour"]
        return s


def _uses_nodes(material) -> bool:
    # Blender 5.0 deprecates Material.use_nodes (always True there); 4.2 still honours it.
    if bpy.app.version >= (5, 0, 0):
        return True
    return bool(material.use_nodes)


def _uv_map_of(image_node):
    src = _follow(image_node.inputs["Vector"])
    if src is None:
        return None                              # the default (active render) UV map
    if src.node.bl_idname == "ShaderNodeUVMap":
        return src.node.uv_map or None
    if src.node.bl_idname == "ShaderNodeTexCoord" and src.name == "UV":
        return None
    return False                                 # other coordinates: not sampled


def _combine(a: _Surface, b: _Surface, wa: float, wb: float, notes) -> _Surface:
    s = _Surface(wa * a.front + wb * b.front, wa * a.back + wb * b.back, notes=a.notes + b.notes + notes,
                 has_emission=a.has_emission or b.has_emission)
    parts = [(w, x) for w, x in ((wa, a), (wb, b)) if x.albedo is not None and w > 0]
    glossy = [(w, x) for w, x in parts if x.bsdf]
    if glossy:   # one lobe kept: the first, its colour weighted by its share of the mix
        w, g = glossy[0]
        s.bsdf, s.roughness, s.metallic, s.specular_level, s.ior = g.bsdf, g.roughness, g.metallic, \
            g.specular_level, g.ior
        s.specular_colour = w * g.specular_colour
        s.specular_tint = g.specular_tint
        s.multiscatter = g.multiscatter
        if len(glossy) > 1 or (g.bsdf == 1 and w != 1.0):
            s.notes.append("mixed glossy shaders are previewed with the first lobe only (Principled inside a "
                           "mix: its dielectric specular is not weighted)")
    if parts:
        s.albedo = sum(w * x.albedo for w, x in parts)
        textured = [x for _, x in parts if x.albedo_texture is not None]
        if len(parts) == 1 and textured:
            s.albedo_texture = textured[0].albedo_texture
            if parts[0][0] != 1.0:
                s.notes.append("a textured colour inside a Mix is previewed with its mean")
                s.albedo_texture = None
        elif textured:
            s.notes.append("textured colours mixed with others are previewed with their mean")
    return s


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


def _faces_corners(loop_start, loop_total, faces):
    """Corner indices of `faces`, concatenated, and each corner's position in its face."""
    counts = loop_total[faces]
    total = int(counts.sum())
    first = np.repeat(np.cumsum(counts) - counts, counts)
    within = np.arange(total) - first
    return np.repeat(loop_start[faces], counts) + within, counts


def _group(a, b):
    """Group ids (0 .. G-1) of the pairs (a[i], b[i]), int64 arrays.

    One quicksort of a 64-bit mix of both keys (np.unique on pairs is ~5x slower
    on millions of corners). Equal pairs always get the same id; two different
    pairs never do (neighbours are compared on both keys, not on the mix). A mix
    collision can only split one group in two, which duplicates a vertex and
    changes no shading."""
    n = len(a)
    if n == 0:
        return np.zeros(0, np.int64)
    h = a.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15) ^ b.astype(np.uint64)   # wraps mod 2^64
    order = np.argsort(h)
    hs, as_, bs = h[order], a[order], b[order]
    new = np.empty(n, dtype=bool)
    new[0] = True
    new[1:] = (hs[1:] != hs[:-1]) | (as_[1:] != as_[:-1]) | (bs[1:] != bs[:-1])
    ids = np.empty(n, dtype=np.int64)
    ids[order] = np.cumsum(new) - 1
    return ids


# --------------------------------------------------------------------------- area lights

def _area_light_polygon(light, M, tolerance):
    return area_light_polygon(M, light.shape, light.size, light.size_y, tolerance)


def _area_light_radiance(light, area):
    temp = light.temperature_color if getattr(light, "use_temperature", False) else None
    return area_light_radiance(light.color, light.energy, getattr(light, "exposure", 0.0),
                               getattr(light, "normalize", True), area, temperature_color=temp)



def world_light(scene, left_out: list | None = None):
    """How the scene's world lights the preview: ("constant", RGB radiance) when its radiance is
    the same in every direction (a Background of constant colour and strength; no node tree:
    its colour), ("map", world) for any other surface (sky and environment textures, mixes:
    rendered and projected to SH, blender/world_probe.py), or None: no world, none visible to
    diffuse rays (the reason appended to `left_out`), no surface, or black."""
    left_out = [] if left_out is None else left_out
    world = getattr(scene, "world", None)
    if world is None:
        return None
    vis = getattr(world, "cycles_visibility", None)
    if vis is not None and not getattr(vis, "diffuse", True):
        left_out.append((f"World '{world.name}'", "not visible to diffuse rays (World > Ray Visibility)"))
        return None
    tree = world.node_tree    # (use_nodes is deprecated in Blender 5: a world with a tree uses it)
    if tree is None:
        L = np.array(world.color[:3], dtype=np.float64)
    else:
        out = next((n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputWorld"
                    and getattr(n, "is_active_output", True)), None)
        link = out.inputs["Surface"].links[0] if out is not None and out.inputs["Surface"].is_linked else None
        node = link.from_node if link is not None else None
        if node is None:
            return None
        if node.bl_idname != "ShaderNodeBackground" or any(node.inputs[k].is_linked for k in ("Color", "Strength")):
            return ("map", world)
        L = np.array(node.inputs["Color"].default_value[:3], dtype=np.float64) * \
            float(node.inputs["Strength"].default_value)
    if not np.all(np.isfinite(L)) or not np.any(L != 0):
        return None
    return ("constant", L)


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
    mats = _Materials(_Images())
    return {ob.name for ob in scene.objects if ob.type in GEOMETRY_TYPES
            and any(mats.surface(m, ob.name).emits for m in slot_materials(ob))}


class _Collector:
    def __init__(self, depsgraph, tolerance, want_receivers):
        self.dg = depsgraph
        self.tol = tolerance
        self.want_receivers = want_receivers
        self.images = _Images()
        self.mats = _Materials(self.images)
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

    def light_node_factor(self, name, light) -> np.ndarray:
        """What a light's own shader nodes multiply its emission by: an Emission node of constant
        Color and Strength into the Light Output gives colour x strength (Cycles multiplies the
        light's colour and power by them); anything else (textures, IES, other shaders) is not
        evaluated, said in a note, and the light is previewed with its colour and power (x 1)."""
        tree = light.node_tree if getattr(light, "use_nodes", False) else None
        if tree is None:
            return np.ones(3)
        out = next((n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputLight"
                    and getattr(n, "is_active_output", True)), None)
        sock = out.inputs.get("Surface") if out is not None else None
        node = sock.links[0].from_node if sock is not None and sock.is_linked else None
        if node is not None and node.bl_idname == "ShaderNodeEmission" and not node.inputs["Color"].is_linked \
                and not node.inputs["Strength"].is_linked:
            return np.array(node.inputs["Color"].default_value[:3], np.float64) * \
                float(node.inputs["Strength"].default_value)
        what = f"'{node.name}' ({node.bl_idname}) or its inputs" if node is not None else "no Emission into its output"
        self.note(f"'{name}': light shader nodes ({what}) are not evaluated; previewed with its colour and power")
        return np.ones(3)

    def linking_note(self, name, obj) -> None:
        """Cycles' light and shadow linking (Object > Shading > Light / Shadow Linking) are not
        previewed: the light lights every receiver and every occluder shadows it. Said per object."""
        link = getattr(obj, "light_linking", None)
        if link is None:
            return
        for what, coll, meaning in (("light linking", link.receiver_collection, "it lights every receiver"),
                                    ("shadow linking", link.blocker_collection, "every occluder shadows it")):
            if coll is not None:
                self.note(f"'{name}': {what} to collection '{coll.name}' is not previewed: {meaning}")

    def point_light(self, name, obj, M):
        """A point light: a sphere light of its radius (Soft Falloff as Cycles' option says), with
        the radiance Cycles gives it (core/light_shapes.py point_light_radiance); a spot light:
        the same with Cycles' cone (light_shapes.spot_cone) of its size and blend, in the frame of
        its object's matrix (a non-uniform scale makes the cone elliptical, as in Cycles)."""
        light = obj.data
        if not obj.visible_diffuse:
            self.left_out.append((name, "not visible to diffuse rays (Object > Visibility)"))
            return
        self.linking_note(name, obj)
        centre = np.asarray(M[:3, 3], dtype=np.float64)
        radius = float(getattr(light, "shadow_soft_size", 0.0))
        if not np.all(np.isfinite(centre)) or not np.isfinite(radius) or radius < 0:
            self.left_out.append((name, "position or radius is not finite"))
            return
        floor = POINT_RADIUS_FLOOR * max(1.0, float(np.abs(centre).max()))
        if radius < floor:
            self.note(f"'{name}': radius {radius:g} previewed as {floor:g} (a point light is the limit of a "
                      f"small sphere of the same power)")
            radius = floor
        temp = light.temperature_color if getattr(light, "use_temperature", False) else None
        L = point_light_radiance(light.color, light.energy, getattr(light, "exposure", 0.0), radius,
                                 temperature_color=temp)
        if not np.any(L != 0):
            self.left_out.append((name, ZERO_STRENGTH))
            return
        L = L * self.light_node_factor(name, light)
        cone = NO_CONE
        if light.type == "SPOT":
            try:
                cone = spot_cone(M[:3, :3], float(light.spot_size), float(light.spot_blend))
            except np.linalg.LinAlgError:
                self.left_out.append((name, "its object's matrix is singular (a zero scale)"))
                return
        self.s_centre.append(centre)
        self.s_radius.append(radius)
        self.s_rad.append(L)
        self.s_soft.append(bool(getattr(light, "use_soft_falloff", True)))
        self.s_cone.append(cone)
        self.kinds[light.type.lower()] = self.kinds.get(light.type.lower(), 0) + 1

    def sun_light(self, name, obj, M):
        """A sun: a disk of angular diameter `angle` at infinity, irradiance Strength at normal
        incidence (light_shapes.sun_light_sphere): previewed as a true sphere SUN_DISTANCE away,
        whose field is the same everywhere in the scene to ~1e-6."""
        light = obj.data
        if not obj.visible_diffuse:
            self.left_out.append((name, "not visible to diffuse rays (Object > Visibility)"))
            return
        self.linking_note(name, obj)
        axis = np.asarray(M[:3, 2], dtype=np.float64)        # the sun shines along its local -Z
        if not np.all(np.isfinite(axis)) or not np.linalg.norm(axis) > 0:
            self.left_out.append((name, "its direction is not finite"))
            return
        temp = light.temperature_color if getattr(light, "use_temperature", False) else None
        centre, radius, L = sun_light_sphere(axis, float(getattr(light, "angle", 0.0)), light.color, light.energy,
                                             getattr(light, "exposure", 0.0), temperature_color=temp)
        if not np.any(L != 0):
            self.left_out.append((name, ZERO_STRENGTH))
            return
        L = L * self.light_node_factor(name, light)
        self.s_centre.append(centre)
        self.s_radius.append(radius)
        self.s_rad.append(L)
        self.s_soft.append(False)
        self.s_cone.append(NO_CONE)
        self.kinds["sun"] = self.kinds.get("sun", 0) + 1

    def world(self, scene):
        """The scene's world as a light (world_light): a constant one as a true sphere of
        WORLD_RADIUS round the origin that every receiver is inside of (radiance L from every
        direction; light_shapes.world_sphere); any other as an environment, its map rendered by
        Cycles and projected to SH (blender/world_probe.py, core/environment.py)."""
        kind = world_light(scene, self.left_out)
        vis = getattr(getattr(scene, "world", None), "cycles_visibility", None)
        if kind is not None and vis is not None and not getattr(vis, "glossy", True):
            self.note(f"World '{scene.world.name}': hidden from glossy rays in Cycles, but the preview's glossy "
                      f"reflections see it (one grid carries both)")
        if kind is not None and kind[0] == "map":
            from . import world_probe
            world = kind[1]
            if not self.render_worlds and not world_probe.cached(world):
                world_probe.wanted.add(world.name)   # (handlers render it outside the handler, then re-sync)
                self.left_out.append((f"World '{world.name}'", "changed: its map is being rendered"))
                return
            try:
                image = world_probe.render_world_map(world)
            except Exception as exc:   # a render failure loses the world light, not the bake
                self.left_out.append((f"World '{world.name}'", f"its map could not be rendered ({exc})"))
                return
            self.environment = project_equirect(image, ENVIRONMENT_BANDS)
            self.world_previewed = True
            self.note(f"World '{world.name}': previewed from a {image.shape[1]} x {image.shape[0]} Cycles map, "
                      f"{ENVIRONMENT_BANDS} bands")
            return
        if kind is not None:
            w = kind[1]
            self.world_previewed = True
            centre, radius, L = world_sphere(w)
            self.s_centre.append(centre)
            self.s_radius.append(radius)
            self.s_rad.append(L)
            self.s_soft.append(False)
            self.s_cone.append(NO_CONE)

    def spheres(self) -> Spheres | None:
        if not self.s_centre:
            return None
        return Spheres.of(np.array(self.s_centre), np.array(self.s_radius), np.array(self.s_rad),
                          np.array(self.s_soft, bool), np.array(self.s_cone))

    def area_light(self, name, obj, M):
        light = obj.data
        if light.type != "AREA":
            self.left_out.append((name, NOT_POLYGONAL))
            return
        if light.cycles.is_portal:
            self.left_out.append((name, "light portal: guides sampling, emits nothing"))
            return
        if light.spread < math.pi - 1e-6:
            self.left_out.append((name, f"spread {math.degrees(light.spread):.1f} deg < 180 deg: "
                                        f"not a uniform polygon light"))
            return
        if not obj.visible_diffuse:
            self.left_out.append((name, "not visible to diffuse rays (Object > Visibility)"))
            return
        self.linking_note(name, obj)
        P, area = _area_light_polygon(light, M, self.tol)
        if area <= 0 or not np.all(np.isfinite(P)):
            self.left_out.append((name, "zero size"))
            return
        L = _area_light_radiance(light, area)
        if L is None or not np.any(L != 0):
            self.left_out.append((name, ZERO_STRENGTH))
            return
        a2, size, _ = polygon_shape(P, np.array([len(P)]))
        if not a2[0] > 2 * AREA_TOL * size[0] ** 2:
            self.left_out.append((name, "zero size"))
            return
        L = L * self.light_node_factor(name, light)
        # Cycles draws an area light for camera rays only with Object > Visibility > Camera
        # (off by default for lights), and only its front: it is one-sided
        self.add_polys(name, [P], L[None, :], [False], ["area light"], bool(getattr(obj, "visible_camera", False)),
                       occludes=False)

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
            self.linking_note(name, obj)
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
        world = transform(M, mesh.co)
        corners, counts = _faces_corners(mesh.loop_start, mesh.loop_total, faces)
        P = world[mesh.corner_vert[corners]]
        area2, size, off = polygon_shape(P, counts)
        degenerate = ~(area2 > 2 * AREA_TOL * size ** 2)
        nonplanar = (off > PLANAR_TOL * size) & ~degenerate
        keep = ~degenerate & ~nonplanar
        for f in faces[degenerate][:20]:
            self.left_out.append((name, f"face {int(f)} has zero area: skipped"))
        if degenerate.sum() > 20:
            self.left_out.append((name, f"{int(degenerate.sum()) - 20} more zero-area faces skipped"))
        # whole planar faces
        starts = np.cumsum(counts) - counts
        polys, face_of = [], []
        keep_idx = np.flatnonzero(keep)
        if keep_idx.size:
            split = np.split(P, starts[1:]) if len(starts) > 1 else [P]
            polys = [split[i] for i in keep_idx]
            face_of = list(faces[keep_idx])
        # non-planar faces: their loop triangles (planar by construction)
        if nonplanar.any():
            bad_faces = faces[nonplanar]
            sel = np.isin(mesh.tri_face, bad_faces)
            tris = world[mesh.corner_vert[mesh.tri_corners[sel]]]       # (t, 3, 3)
            tri_face = mesh.tri_face[sel]
            ta2, tsize, _ = polygon_shape(tris.reshape(-1, 3), np.full(len(tris), 3))
            ok = ta2 > 2 * AREA_TOL * tsize ** 2
            polys += list(tris[ok])
            face_of += list(tri_face[ok])
            self.note(f"'{name}': {int(nonplanar.sum())} non-planar emissive faces triangulated")
        if not polys:
            return
        face_of = np.asarray(face_of, dtype=np.int64)
        front = np.array([s.front for s in surfaces])[mesh.mat_index[face_of]]
        back = np.array([s.back for s in surfaces])[mesh.mat_index[face_of]]
        # Blender's CCW (face normal) is the front; a mirroring transform reverses the
        # world winding, so reverse the vertices to keep CCW on the front side.
        fwd = [p[::-1].copy() if flip else p for p in polys]
        # a face whose material also reflects is a receiver, which draws it (with its emission)
        seen = camera & ~np.array([s.albedo is not None for s in surfaces])[mesh.mat_index[face_of]]
        out_p, out_L, out_two, out_w, out_seen = [], [], [], [], []
        same = np.all(front == back, axis=1)
        for i, p in enumerate(fwd):
            w = f"face {int(face_of[i])}"
            if same[i]:
                out_p.append(p); out_L.append(front[i]); out_two.append(True); out_w.append(w)
                out_seen.append(seen[i])
                continue
            if np.any(front[i] != 0):
                out_p.append(p); out_L.append(front[i]); out_two.append(False); out_w.append(w)
                out_seen.append(seen[i])
            if np.any(back[i] != 0):
                out_p.append(p[::-1].copy()); out_L.append(back[i]); out_two.append(False); out_w.append(w)
                out_seen.append(seen[i])
        self.add_polys(name, out_p, np.array(out_L).reshape(-1, 3), out_two, out_w, out_seen, occludes)

    def receiver(self, name, mesh, M, surfaces, reflects, flip, casts_shadow=True):
        rec_face = np.array(reflects)[mesh.mat_index]
        if not rec_face.any():
            return
        C = len(mesh.corner_vert)
        corner_face = np.repeat(np.arange(len(mesh.loop_total)), mesh.loop_total)
        corner_ok = rec_face[corner_face]
        cmat = mesh.mat_index[corner_face]
        cv = mesh.corner_vert
        nrm = mesh.corner_normals
        # One output vertex per (vertex, material, split normal). Normals are compared
        # quantized (2^-19): flat coplanar faces get float32 normals that differ in the
        # last bits and must not split. Fast path: a corner equal to its vertex's
        # representative corner maps to that vertex; only the rest (hard edges,
        # material borders) is grouped by a sort.
        V = len(mesh.co)
        q = np.rint(nrm * np.float32(1 << NORMAL_QUANTUM_BITS)).astype(np.int64) + (1 << NORMAL_QUANTUM_BITS)
        nkey = (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]          # 3 x 21 bits, no carries
        idx = np.flatnonzero(corner_ok)
        rep = np.full(V, -1, dtype=np.int64)
        rep[cv[idx]] = idx
        rc = rep[cv[idx]]
        same = np.zeros(C, dtype=bool)
        same[idx] = (cmat[idx] == cmat[rc]) & (nkey[idx] == nkey[rc])
        used = rep >= 0
        vid = np.cumsum(used) - 1                   # output id of each used vertex
        n_main = int(used.sum())
        out = np.full(C, -1, dtype=np.int64)
        out[same] = vid[cv[same]]
        rest = np.flatnonzero(corner_ok & ~same)
        if rest.size:
            n_mat = int(mesh.mat_index.max()) + 1 if len(mesh.mat_index) else 1
            out[rest] = n_main + _group(cv[rest] * n_mat + cmat[rest], nkey[rest])
        n_out = int(out.max()) + 1
        first = np.full(n_out, -1, dtype=np.int64)
        sel = np.flatnonzero(corner_ok)
        first[out[sel]] = sel                       # a representative corner per output vertex
        pos = transform(M, mesh.co[cv[first]])
        normal_matrix = np.linalg.inv(M[:3, :3]).T
        n_out_nrm = nrm[first].astype(np.float64) @ normal_matrix.T
        length = np.linalg.norm(n_out_nrm, axis=1)
        bad = ~(length > 1e-30) | ~np.isfinite(length)
        if bad.any():
            # degenerate faces have no normal; any unit vector keeps the arrays valid
            n_out_nrm[bad] = (0.0, 0.0, 1.0)
            length[bad] = 1.0
            self.note(f"'{name}': {int(bad.sum())} vertices of degenerate faces have no normal; +Z used")
        n_out_nrm /= length[:, None]
        # albedo per output vertex
        alb = np.zeros((n_out, 3))
        mats_alb = np.array([s.albedo if s.albedo is not None else _BLACK for s in surfaces])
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
            uv = mesh.uv[layer][mc].astype(np.float64)
            h, w = px.shape[:2]
            # nearest texel, repeat extension (Cycles' default)
            x = np.floor(uv[:, 0] * w).astype(np.int64) % w
            y = np.floor(uv[:, 1] * h).astype(np.int64) % h
            samples = px[y, x]
            ids = out[mc]
            cnt = np.bincount(ids, minlength=n_out).astype(np.float64)
            acc = np.stack([np.bincount(ids, weights=samples[:, k], minlength=n_out) for k in range(3)], 1)
            has = cnt > 0
            alb[has] = acc[has] / cnt[has, None]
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
                            np.array([s.specular_colour if s.specular_colour is not None else _BLACK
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
    c = _Collector(depsgraph, polygon_tolerance, want_receivers=False)
    c.render_worlds = False     # (live updates: the bake rendered the world's map; a changed one waits)
    c.run()
    ls, owner, seen = c.lightset()
    return ls, owner, c.light_objects, c.left_out, c.notes, seen


def collect_scene(depsgraph, *, polygon_tolerance: float = 1e-3, render_worlds: bool = True) -> CollectedScene:
    """The evaluated scene as lights and receivers (see the module docstring for every convention).
    render_worlds=False (inside depsgraph or undo handlers, which must not render): a world whose
    map is not cached is left out, and world_probe.wanted says which (handlers render it later)."""
    c = _Collector(depsgraph, polygon_tolerance, want_receivers=True)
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
