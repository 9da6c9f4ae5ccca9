"""Scenes and independent reference images for tests/blender/test_vs_cycles.py.

Each scene is a horizontal diffuse floor (a subdivided quad, normal +Z) lit
from above by polygonal lights, built with bpy in the running process, plus a
scene camera. Besides Blender objects, a scene returns the floor as plain
numbers (centre, half sizes, albedo) so that an exact image can be computed
here without any shgrad code:

  exact_image(): every pixel's box average (sub x sub point samples) of
      albedo / pi x sum_k L_k E_k(x), E_k by Lambert's polygon formula
      (tests/oracle/lambert.py) at the point where the pixel's ray meets the
      floor. It uses the *collected* lights, so Cycles against it checks the
      conventions of collect (radiance, sidedness, colour, area-light power)
      and of the camera, and the preview against it checks the SH/PRT side.

Rays come from the same Camera numbers the preview uses (render/camera.py,
itself checked against Blender in tests/render/test_camera.py), built here
from the view plane by hand, not from the GL matrices.
"""
from __future__ import annotations

import math

import bpy
import numpy as np
from mathutils import Matrix

from bpy_helpers import material_tree
from oracle.lambert import polygon_irradiance


# --------------------------------------------------------------------------- bpy building blocks

def reset() -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)




def diffuse(color, name="Floor"):
    m, nt, out = material_tree(name)
    d = nt.nodes.new("ShaderNodeBsdfDiffuse")
    d.inputs["Color"].default_value = (*color, 1)
    nt.links.new(d.outputs[0], out.inputs["Surface"])
    return m


def emission(color=(1, 1, 1), strength=1.0, front_only=False, name="Emit"):
    """Plain Emission (two-sided in Cycles), or front side only: Mix(Backfacing, Emission, black)."""
    m, nt, out = material_tree(name)
    e = nt.nodes.new("ShaderNodeEmission")
    e.inputs["Color"].default_value = (*color, 1)
    e.inputs["Strength"].default_value = strength
    if front_only:
        mix = nt.nodes.new("ShaderNodeMixShader")
        geo = nt.nodes.new("ShaderNodeNewGeometry")
        nt.links.new(geo.outputs["Backfacing"], mix.inputs[0])
        nt.links.new(e.outputs[0], mix.inputs[1])
        nt.links.new(mix.outputs[0], out.inputs["Surface"])
    else:
        nt.links.new(e.outputs[0], out.inputs["Surface"])
    return m


def mesh(name, verts, faces, materials, location=(0, 0, 0), rotation=(0, 0, 0), scale=(1, 1, 1)):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(map(float, v)) for v in verts], [], [tuple(f) for f in faces])
    me.update()
    for m in materials:
        me.materials.append(m)
    ob = bpy.data.objects.new(name, me)
    ob.location, ob.rotation_euler, ob.scale = location, rotation, scale
    bpy.context.scene.collection.objects.link(ob)
    return ob


def area_light(name, shape, size, energy, location, rotation=(0, 0, 0), size_y=None, color=(1, 1, 1),
               camera_visible=True):
    L = bpy.data.lights.new(name, "AREA")
    L.shape, L.size, L.energy, L.color = shape, size, energy, color
    if size_y is not None:
        L.size_y = size_y
    ob = bpy.data.objects.new(name, L)
    ob.location, ob.rotation_euler = location, rotation
    ob.visible_camera = camera_visible
    bpy.context.scene.collection.objects.link(ob)
    return ob


def floor(center, half, cuts, albedo):
    """A horizontal floor: (cuts x cuts) quads over [c - half, c + half]^2 at height c_z, normal +Z."""
    cx, cy, cz = center
    n = cuts + 1
    xs = np.linspace(-half, half, n)
    verts = [(cx + x, cy + y, cz) for y in xs for x in xs]
    faces = [(j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i) for j in range(cuts) for i in range(cuts)]
    mesh("Floor", verts, faces, [diffuse(albedo)])
    return dict(center=np.array(center, float), half=float(half), albedo=np.array(albedo, float))


def camera(location, target, resolution, lens=50.0, ortho_scale=None, clip=(0.1, 100.0), up=(0, 0, 1)):
    """A scene camera at `location` looking at `target` (image up along `up`)."""
    from shgrad_addon.render.camera import Camera

    m = Camera.look_at(location, target, up=up).matrix_world
    cam = bpy.data.cameras.new("Camera")
    if ortho_scale is not None:
        cam.type, cam.ortho_scale = "ORTHO", ortho_scale
    cam.lens = lens
    cam.clip_start, cam.clip_end = clip
    ob = bpy.data.objects.new("Camera", cam)
    sc = bpy.context.scene
    sc.collection.objects.link(ob)
    ob.matrix_world = Matrix([list(r) for r in m])   # after linking: an unlinked object keeps identity
    sc.camera = ob
    sc.render.resolution_x = sc.render.resolution_y = resolution
    sc.render.resolution_percentage = 100
    return ob


# --------------------------------------------------------------------------- the exact image

def pixel_rays(cam, sub: int):
    """World-space ray origins and unit directions (H, W, sub*sub, 3) through the sub x sub
    point samples (k + 1/2) / sub of every pixel (rows top-down, as the preview's image)."""
    w, h = cam.pixel_size()
    l, r, b, t = cam.viewplane()
    s = (np.arange(sub) + 0.5) / sub
    u = (np.arange(w)[:, None] + s[None, :]).ravel() / w           # (w*sub,) left to right
    v = (np.arange(h)[:, None] + s[None, :]).ravel() / h           # (h*sub,) top to bottom
    X = l + u * (r - l)
    Y = t - v * (t - b)
    YY, XX = np.meshgrid(Y, X, indexing="ij")                       # (h*sub, w*sub)
    m = cam.camera_to_world()
    R, o = m[:3, :3], m[:3, 3]
    if cam.type == "ORTHO":
        local = np.stack([XX, YY, np.zeros_like(XX)], -1)
        origins = local @ R.T + o
        dirs = np.broadcast_to(R @ np.array([0.0, 0.0, -1.0]), origins.shape)
    else:
        local = np.stack([XX, YY, np.full_like(XX, -cam.clip_start)], -1)
        dirs = local @ R.T
        dirs = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
        origins = np.broadcast_to(o, dirs.shape)

    def per_pixel(a):
        return np.ascontiguousarray(a.reshape(h, sub, w, sub, 3).transpose(0, 2, 1, 3, 4).reshape(h, w, sub * sub, 3))

    return per_pixel(origins), per_pixel(dirs)


def exact_image(cam, fl: dict, lights, sub: int = 4) -> np.ndarray:
    """(H, W, 4) float64: albedo/pi x exact irradiance of `lights` on the floor `fl`, box-averaged over
    sub x sub samples per pixel; alpha = fraction of samples on the floor."""
    org, dirs = pixel_rays(cam, sub)
    h, w, n, _ = org.shape
    o, d = org.reshape(-1, 3), dirs.reshape(-1, 3)
    c, half = fl["center"], fl["half"]
    with np.errstate(divide="ignore", invalid="ignore"):
        tt = (c[2] - o[:, 2]) / d[:, 2]
    p = o + tt[:, None] * d
    hit = (tt > 0) & (np.abs(p[:, 0] - c[0]) <= half) & (np.abs(p[:, 1] - c[1]) <= half)
    pts = p[hit]
    # relative to the floor centre: the same geometry, better conditioned far from the origin
    rel = pts - c
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    E = np.zeros((len(pts), 3))
    for i in range(len(lights)):
        E += polygon_irradiance(rel, nrm, lights.polygon(i) - c, one_sided=not lights.two_sided[i])[:, None] \
            * lights.radiance[i][None, :]
    rgb = np.zeros((len(o), 3))
    rgb[hit] = fl["albedo"] / np.pi * E
    out = np.zeros((h, w, 4))
    out[..., :3] = rgb.reshape(h, w, n, 3).mean(axis=2)
    out[..., 3] = hit.reshape(h, w, n).mean(axis=2)
    return out


def exact_vertex_radiance(receivers, lights, origin) -> np.ndarray:
    """(M, 3) albedo/pi x exact irradiance at the receivers' vertices (for a Gouraud-shaded image of
    the exact answer: separates the mesh's interpolation error from the SH error)."""
    rel = receivers.positions - origin
    E = np.zeros((len(rel), 3))
    for i in range(len(lights)):
        E += polygon_irradiance(rel, receivers.normals, lights.polygon(i) - origin,
                                one_sided=not lights.two_sided[i])[:, None] * lights.radiance[i][None, :]
    return receivers.albedo / np.pi * E


# --------------------------------------------------------------------------- the scenes

def _quad_verts(half):
    return [(-half, -half, 0), (half, -half, 0), (half, half, 0), (-half, half, 0)]


def scene_quad(facing_floor=True, **_):
    """One one-sided emissive quad (0.6 m, strength 5) 0.9 m over a 2 x 2 m grey floor, tilted;
    front side toward the floor (or, facing_floor=False, the same quad turned over)."""
    fl = floor((0, 0, 0), 1.0, 48, (0.8, 0.8, 0.8))
    faces = [(3, 2, 1, 0)] if facing_floor else [(0, 1, 2, 3)]     # CW from above = front side down
    mesh("Panel", _quad_verts(0.3), faces, [emission((1, 1, 1), 5.0, front_only=True)],
         location=(0.15, -0.1, 0.9), rotation=(0.35, 0.0, 0.3))
    camera((0, 0, 3.0), (0, 0, 0), 48, lens=60.0, up=(0, 1, 0))
    return fl


def scene_disk(**_):
    """A 60 W disk Area light (size 0.8) 0.7 m over a warm floor, oblique perspective camera."""
    fl = floor((0, 0, 0), 1.2, 56, (0.7, 0.55, 0.4))
    area_light("Disk", "DISK", 0.8, 60.0, (0.1, 0.05, 0.7), rotation=(0.2, -0.15, 0.0))
    camera((0.4, -2.4, 2.6), (0, -0.1, 0), 48, lens=42.0)
    return fl


def scene_rectangle(**_):
    """A 37 W orange rectangle Area light (0.7 x 0.25) over a blue-green floor, orthographic camera."""
    fl = floor((0, 0, 0), 1.0, 48, (0.25, 0.6, 0.8))
    area_light("Strip", "RECTANGLE", 0.7, 37.0, (-0.1, 0.2, 0.6), rotation=(0.25, 0.1, 0.6), size_y=0.25,
               color=(1.0, 0.45, 0.12))
    camera((0, 0, 4.0), (0, 0, 0), 48, ortho_scale=1.9, up=(0, 1, 0))
    return fl


def scene_many(count=120, seed=3, keep=None, **_):
    """`count` two-sided emissive triangles, 12 colours x strengths, random orientation, 0.7-1.5 m up."""
    rng = np.random.default_rng(seed)
    fl = floor((0, 0, 0), 1.0, 48, (0.8, 0.8, 0.8))
    mats = [emission(tuple(rng.uniform(0.1, 1.0, 3)), float(rng.uniform(2, 8)), name=f"E{k}") for k in range(12)]
    verts, faces = [], []
    for t in range(count):
        c = np.array([rng.uniform(-1.1, 1.1), rng.uniform(-1.1, 1.1), rng.uniform(0.7, 1.5)])
        a, b = rng.normal(size=3), rng.normal(size=3)
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        r = rng.uniform(0.05, 0.14)
        tri = [c + r * a, c + r * b, c - r * (a + b) / max(np.linalg.norm(a + b), 0.3)]
        # keep every vertex well above the floor (Lambert's formula needs the light above the horizon)
        tri = [np.array([p[0], p[1], max(p[2], 0.4)]) for p in tri]
        if keep is not None and not keep(t, np.array(tri)):
            continue
        faces.append((len(verts), len(verts) + 1, len(verts) + 2))
        verts += [tuple(p) for p in tri]
    ob = mesh("Triangles", verts, faces, mats)
    for t, poly in enumerate(ob.data.polygons):
        poly.material_index = t % 12
    ob.visible_camera = False        # the floor under them is what is compared
    camera((0, 0, 3.0), (0, 0, 0), 48, lens=60.0, up=(0, 1, 0))
    # measured here: without the light tree Cycles is 1.6x faster on this scene and a little less
    # noisy (seeds 0/1 at 1024 spp: 5.9e-3 vs 6.5e-3); the reference render leaves this setting alone
    bpy.context.scene.cycles.use_light_tree = False
    return fl


def scene_grazing(**_):
    """A vertical emissive strip (two-sided, strength 12) standing 2 cm above the floor, 0.3 m beyond
    its -X edge, lighting it at grazing angles (elevation 1-30 deg over the seen floor)."""
    fl = floor((0, 0, 0), 1.0, 48, (0.8, 0.8, 0.8))
    mesh("Strip", [(-1.3, -0.6, 0.02), (-1.3, 0.6, 0.02), (-1.3, 0.6, 0.35), (-1.3, -0.6, 0.35)],
         [(0, 1, 2, 3)], [emission((1, 0.9, 0.8), 12.0)])
    camera((0, 0, 3.0), (0, 0, 0), 48, lens=60.0, up=(0, 1, 0))
    return fl


def scene_close(**_):
    """A 100 W square Area light (0.3 m) 4 cm over the floor (the stiff case), invisible to the camera
    so that the floor under it is compared; the camera frames the 1.2 m around it."""
    fl = floor((0, 0, 0), 0.6, 72, (0.8, 0.8, 0.8))
    area_light("Close", "SQUARE", 0.3, 100.0, (0.05, 0.02, 0.04), rotation=(0.0, 0.0, 0.4), camera_visible=False)
    camera((0, 0, 2.0), (0, 0, 0), 48, lens=65.0, up=(0, 1, 0))
    return fl


def scene_scaled(scale=1000.0, **_):
    """A square Area light (100 W x scale^2) and a two-sided emissive quad over a floor, everything
    x `scale` (2 km floor); irradiance does not change with scale, so neither should the image."""
    s = scale
    fl = floor((0, 0, 0), 1.0 * s, 48, (0.8, 0.8, 0.8))
    area_light("Area", "SQUARE", 0.5 * s, 100.0 * s * s, (-0.3 * s, 0.2 * s, 0.9 * s), rotation=(0.2, 0, 0))
    mesh("Panel", [tuple(s * np.array(v)) for v in _quad_verts(0.2)], [(0, 1, 2, 3)], [emission((1, 0.6, 0.3), 4.0)],
         location=(0.5 * s, -0.4 * s, 0.7 * s))
    camera((0, 0, 3.0 * s), (0, 0, 0), 48, lens=60.0, clip=(0.1 * s, 100.0 * s), up=(0, 1, 0))
    return fl


FAR = np.array([6000.0, -8000.0, 0.0])     # |FAR| = 1e4


def scene_far(**_):
    """The scaled scene's lights at scale 1, the whole scene moved 1e4 m from the origin."""
    o = FAR
    fl = floor(tuple(o), 1.0, 48, (0.8, 0.8, 0.8))
    area_light("Area", "SQUARE", 0.5, 100.0, tuple(o + [-0.3, 0.2, 0.9]), rotation=(0.2, 0, 0))
    mesh("Panel", _quad_verts(0.2), [(0, 1, 2, 3)], [emission((1, 0.6, 0.3), 4.0)], location=tuple(o + [0.5, -0.4, 0.7]))
    camera(tuple(o + [0, 0, 3.0]), tuple(o), 48, lens=60.0, up=(0, 1, 0))
    return fl


SCENES = {
    "quad": scene_quad,
    "disk": scene_disk,
    "rectangle": scene_rectangle,
    "many_triangles": scene_many,
    "grazing": scene_grazing,
    "close": scene_close,
    "facing_away": lambda **kw: scene_quad(facing_floor=False),
    "scaled_x1000": scene_scaled,
    "far_1e4": scene_far,
}


# --------------------------------------------------------------------------- shadowed scenes
# tests/blender/test_shadows_vs_cycles.py and bench/report_prt.py: a diffuse floor (2 x 2 m,
# 48 x 48 quads, normal +Z), an occluder that is itself a receiver, an Area light invisible to the
# camera, and shadow_camera(): orthographic, from above.

def grid_quads(cx, cy, z, hx, hy, cuts):
    """(verts, quads) of a horizontal (cuts x cuts) grid over [cx - hx, cx + hx] x [cy - hy, cy + hy] at z,
    counter-clockwise from above (normal +Z)."""
    xs, ys = np.linspace(cx - hx, cx + hx, cuts + 1), np.linspace(cy - hy, cy + hy, cuts + 1)
    verts = [(x, y, z) for y in ys for x in xs]
    n = cuts + 1
    return verts, [(j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i)
                   for j in range(cuts) for i in range(cuts)]


def box(name, lo, hi, cuts=6, albedo=(0.6, 0.6, 0.6)):
    """A closed box of six subdivided faces (outward normals)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    verts, faces = [], []
    for axis in range(3):
        for side in (0, 1):
            a, b = [k for k in range(3) if k != axis]
            u = np.linspace(lo[a], hi[a], cuts + 1)
            w = np.linspace(lo[b], hi[b], cuts + 1)
            base = len(verts)
            for j in range(cuts + 1):
                for i in range(cuts + 1):
                    p = np.zeros(3)
                    p[axis], p[a], p[b] = (hi if side else lo)[axis], u[i], w[j]
                    verts.append(p)
            n = cuts + 1
            for j in range(cuts):
                for i in range(cuts):
                    q = (base + j * n + i, base + j * n + i + 1, base + (j + 1) * n + i + 1, base + (j + 1) * n + i)
                    # (a, b, axis) right-handed for axis 0 and 2, left-handed for 1: flip to face outward
                    outward = side == 1 if axis != 1 else side == 0
                    faces.append(q if outward else q[::-1])
    return mesh(name, verts, faces, [diffuse(albedo, name=name)])


def shadow_camera(resolution):
    """Orthographic, 4 m above the origin looking down, framing the 2 x 2 m floor (image up = +Y)."""
    return camera((0, 0, 4.0), (0, 0, 0), resolution, ortho_scale=2.0, clip=(0.1, 20.0), up=(0, 1, 0))


def scene_soft_shadow():
    """A 0.4 m plate 0.5 m over the floor, lit obliquely by a 0.5 m square light: a soft
    shadow displaced to +x, beside the plate (seen from above)."""
    floor((0, 0, 0), 1.0, 48, (0.8, 0.8, 0.8))
    v, f = grid_quads(-0.35, 0.0, 0.5, 0.2, 0.2, 6)
    mesh("Plate", v, f, [diffuse((0.7, 0.7, 0.7), name="Plate")])
    area_light("Key", "SQUARE", 0.5, 120.0, (-0.9, 0.0, 1.3), rotation=(0.0, -0.6, 0.0), camera_visible=False)


def scene_contact_shadow():
    """A 0.4 m box resting on the floor (1 mm gap), lit from above and to the side: contact
    shadows along its base and a cast shadow."""
    floor((0, 0, 0), 1.0, 48, (0.8, 0.8, 0.8))
    box("Box", (-0.2, -0.2, 0.001), (0.2, 0.2, 0.401))
    area_light("Key", "SQUARE", 0.6, 100.0, (-0.6, -0.3, 1.2), rotation=(0.25, -0.45, 0.0), camera_visible=False)


def scene_partly_blocked():
    """A wall (0.6 m tall) under a long light that straddles it: floor beyond the wall
    sees only part of the light (a partly blocked light)."""
    floor((0, 0, 0), 1.0, 48, (0.8, 0.8, 0.8))
    cuts = 8
    verts = [(0.0, -0.8 + 1.6 * i / cuts, 0.6 * j / cuts) for j in range(cuts + 1) for i in range(cuts + 1)]
    n = cuts + 1
    faces = [(j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i) for j in range(cuts) for i in range(cuts)]
    mesh("Wall", verts, faces, [diffuse((0.7, 0.7, 0.7), name="Wall")])   # normal -X
    area_light("Strip", "RECTANGLE", 1.0, 90.0, (-0.15, 0.0, 0.9), size_y=0.3, camera_visible=False)


def scene_emitter_between():
    """An emissive panel (one-sided, shining down, strength 1.5) 0.55 m over the floor, under
    a 100 W square light: in Cycles the panel also shadows the light above it."""
    floor((0, 0, 0), 1.0, 48, (0.8, 0.8, 0.8))
    v, f = grid_quads(0.0, 0.0, 0.55, 0.22, 0.22, 1)
    f = [tuple(reversed(q)) for q in f]    # front side down
    m = emission((1, 1, 1), 1.5, front_only=True, name="Panel")
    m.cycles.emission_sampling = 'FRONT'   # a sampling hint: the Mix(Backfacing) already blacks the back
    mesh("Panel", v, f, [m])
    area_light("Key", "SQUARE", 0.5, 100.0, (0.15, 0.0, 1.5), camera_visible=False)


SHADOW_SCENES = {"soft": scene_soft_shadow, "contact": scene_contact_shadow, "partial": scene_partly_blocked,
                 "emitter": scene_emitter_between}


# --------------------------------------------------------------------------- glossy scenes
# tests/blender/test_glossy_vs_cycles.py and bench/report_prt.py: a Glossy BSDF floor (GGX) under a
# rectangular Area light seen at a glancing angle (the light's reflection in view), and a metallic
# Principled sphere. Each builder resets the file and takes the roughness and the image size.

def glossy_material(roughness, colour=(0.8, 0.8, 0.8)):
    m, nt, out = material_tree("Gloss")
    g = nt.nodes.new("ShaderNodeBsdfGlossy")
    g.distribution = "GGX"
    g.inputs["Color"].default_value = (*colour, 1)
    g.inputs["Roughness"].default_value = roughness
    nt.links.new(g.outputs[0], out.inputs["Surface"])
    return m


def metal_material(roughness, colour=(0.9, 0.6, 0.3)):
    m, nt, out = material_tree("Metal")
    p = nt.nodes.new("ShaderNodeBsdfPrincipled")
    p.distribution = "GGX"
    p.inputs["Base Color"].default_value = (*colour, 1)
    p.inputs["Metallic"].default_value = 1.0
    p.inputs["Roughness"].default_value = roughness
    nt.links.new(p.outputs[0], out.inputs["Surface"])
    return m


def glossy_floor_scene(roughness, resolution):
    """A 4 x 4 m Glossy BSDF floor (40 x 40 quads) under a 1 x 0.5 m, 60 W rectangle light."""
    reset()
    n, half = 40, 2.0
    xs = np.linspace(-half, half, n + 1)
    verts = [(x, y, 0.0) for y in xs for x in xs]
    faces = [(j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1, (j + 1) * (n + 1) + i)
             for j in range(n) for i in range(n)]
    mesh("Floor", verts, faces, [glossy_material(roughness)])
    area_light("Area", "RECTANGLE", 1.0, 60.0, (0, 0.6, 1.2), size_y=0.5, camera_visible=False)
    camera((0, -3.2, 1.6), (0, 0.6, 0), resolution, lens=40)


def metal_sphere_scene(roughness, resolution):
    """A smooth-shaded UV sphere (64 x 32, radius 1) of metallic Principled under an 80 W square light."""
    reset()
    bpy.ops.mesh.primitive_uv_sphere_add(segments=64, ring_count=32, radius=1.0, location=(0, 0, 0))
    ob = bpy.context.active_object
    ob.data.materials.append(metal_material(roughness))
    bpy.ops.object.shade_smooth()
    area_light("Area", "SQUARE", 1.0, 80.0, (0.8, -1.2, 2.0), rotation=(0.6, 0.35, 0), camera_visible=False)
    camera((0, -4.0, 0.6), (0, 0, 0), resolution, lens=50)


# name -> (builder, roughness)
GLOSSY_SCENES = {"floor0.2": (glossy_floor_scene, 0.2), "floor0.4": (glossy_floor_scene, 0.4),
                 "floor0.7": (glossy_floor_scene, 0.7), "sphere0.4": (metal_sphere_scene, 0.4)}
