"""materials: what a Blender material means for the preview.

Reads a material's node graph (from the Cycles material output's Surface, through
reroutes and Add / Mix shaders: Emission, Principled, Diffuse, Glossy, other BSDFs)
into a Surface: the radiance it emits on each side, its diffuse albedo (maybe an image
to sample), its specular lobe, and a note for every approximation. Image pixels are read
once per collect, as linear RGB.

Conventions, each measured against Cycles 5.0 renders (tests/blender/test_collect.py
pins them):

Emission
  - Emission shader: radiance = Color x Strength. Principled BSDF:
    Emission Color x Emission Strength.
  - Emissive mesh faces emit from both sides in Cycles. A face is one-sided only
    when the material makes it so, which we detect as a Mix Shader whose Fac is
    Geometry > Backfacing: its first shader input is the front side, its second
    the back side (either may carry the emission). ``material.cycles.emission_sampling``
    ('FRONT', 'BACK', 'NONE', ...) is only a sampling hint: a face with 'FRONT' still
    lights what lies behind it in a render (measured), so it does not change
    sidedness here.
  - A material that only emits (Emission, or a mix of emission and nothing) does
    not reflect (albedo None). One that emits and also has a reflecting BSDF
    (Principled with emission, Add/Mix of Emission and a BSDF) does both.
  - Textured or node-driven emission colour uses the image's mean colour (or
    the socket's own value for other nodes) and says so in notes.

Reflection
  - Albedo: Principled "Base Color", Diffuse "Color" (linear RGB). An Image Texture
    on it is named with its UV map, for collect to sample at each corner's UV;
    colour-managed sRGB byte images are decoded to linear. No material: Cycles'
    default surface, which in Cycles 5.0 is a Principled BSDF with base colour 0.8
    (measured: it renders up to ~10 % brighter than a Diffuse 0.8 where its specular
    highlight is); we preview it as diffuse 0.8 and say so in notes.
  - Specular lobe (Receivers' optional glossy fields; core/glossy.py makes the
    weights): Principled roughness, metallic, Specular IOR Level, IOR and base
    colour; Glossy BSDF colour and roughness (no diffuse part); whether the node's
    distribution is Multiscatter GGX (Cycles' default). Anisotropy and coat are not
    previewed (noted); Beckmann and Ashikhmin-Shirley are previewed as GGX (noted).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import bpy
import numpy as np

from ..core.mesh_arrays import srgb_to_linear

__all__ = ["Surface", "Images", "Materials", "DEFAULT_ALBEDO", "BLACK"]

DEFAULT_ALBEDO = 0.8          # Cycles' default surface: Principled BSDF, base colour 0.8


@dataclass
class Surface:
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


BLACK = np.zeros(3)          # shared, so never written to: a Surface gets copies


def _nothing() -> Surface:
    return Surface(BLACK.copy(), BLACK.copy())


class Images:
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
            rgb = srgb_to_linear(rgb)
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


class Materials:
    """Per-material analysis, cached for one collect."""

    def __init__(self, images: Images):
        self.images = images
        self._cache = {}

    def surface(self, material, who: str) -> Surface:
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

    def _specular(self, s: Surface, node, bsdf: int, colour, where) -> None:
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
    def _analyse(self, material) -> Surface:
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
            s.albedo = BLACK.copy()
            s.notes.append(f"{where}: no material output for Cycles (renders black)")
            return s
        out = next((n for n in outputs if n.is_active_output), outputs[0])
        src = _follow(out.inputs["Surface"])
        if src is None:
            s = _nothing()
            s.albedo = BLACK.copy()
            s.notes.append(f"{where}: nothing is connected to Surface (renders black)")
            return s
        return self._shader(src, where, 0)

    def _shader(self, out_socket, where, depth) -> Surface:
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
            return Surface(L.copy(), L.copy(), notes=notes, has_emission=True)
        if kind == "ShaderNodeBsdfPrincipled":
            base, tex = self._color(node, "Base Color", notes, where)
            ec, etex = self._color(node, "Emission Color", notes, where)
            if etex is not None:
                notes.append(f"{where}: emission is textured; previewed with its average colour")
            L = ec * self._value(node, "Emission Strength", notes, where)
            for name in ("Transmission Weight",):
                if name in node.inputs and (node.inputs[name].is_linked or node.inputs[name].default_value > 0):
                    notes.append(f"{where}: {name} is not previewed (diffuse with the base colour)")
            s = Surface(L.copy(), L.copy(), base, tex, notes)
            self._specular(s, node, 1, base, where)
            return s
        if kind in ("ShaderNodeBsdfGlossy", "ShaderNodeBsdfAnisotropic"):
            colour, tex = self._color(node, "Color", notes, where)
            if tex is not None:
                notes.append(f"{where}: glossy colour is textured; previewed with its average colour")
            s = Surface(BLACK.copy(), BLACK.copy(), BLACK.copy(), None, notes)
            self._specular(s, node, 2, colour, where)
            return s
        if kind == "ShaderNodeBsdfDiffuse":
            base, tex = self._color(node, "Color", notes, where)
            return Surface(BLACK.copy(), BLACK.copy(), base, tex, notes)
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
                s = Surface(a.front.copy(), b.back.copy(), notes=a.notes + b.notes + notes,
                             has_emission=a.has_emission or b.has_emission)
                s.albedo, s.albedo_texture = (a.albedo, a.albedo_texture) if a.albedo is not None \
                    else (b.albedo, b.albedo_texture)
                if a.albedo is not None and b.albedo is not None and not np.allclose(a.albedo, b.albedo):
                    s.notes.append(f"{where}: front and back reflect differently; previewed with the front")
                return s
            f = min(max(self._value(node, "Fac", notes, where), 0.0), 1.0)
            return _combine(a, b, 1.0 - f, f, notes)
        if kind in ("ShaderNodeBsdfTransparent", "ShaderNodeHoldout", "ShaderNodeBackground"):
            return Surface(BLACK.copy(), BLACK.copy(), notes=notes)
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


def _combine(a: Surface, b: Surface, wa: float, wb: float, notes) -> Surface:
    s = Surface(wa * a.front + wb * b.front, wa * a.back + wb * b.back, notes=a.notes + b.notes + notes,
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
