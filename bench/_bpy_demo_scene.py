"""The embedded demo scene (core/demo_scene.py, bpy-free arrays) as real Blender objects.

Used by bench/report_cycles.py so that Cycles and the preview see the same scene, and the
preview goes through the same path a user's .blend does (collect_scene on the depsgraph):

  Lights     one mesh "Lights", one triangle face per light, one material per face.
             The material's emission is Color x Strength = the light's radiance
             (colour normalised to its largest channel, strength = that channel).
             One-sided lights (the rose window) use Mix Shader(Fac = Geometry >
             Backfacing, Emission, nothing): only the front (counter-clockwise, the
             LightSet's convention and Blender's face normal) emits; their
             emission_sampling is 'FRONT' (a sampling hint only). Two-sided lights
             (the low LED triangles) use a plain Emission shader.
             The object is invisible to camera rays, so Cycles shows the receivers
             behind an LED triangle as the preview does (no pixel needs to be
             dropped for seeing an emitter).
  Receivers  one mesh "Receivers": the demo's vertices, the floor grid's triangles and
             each sphere's convex hull (core/demo_scene.receiver_triangles) wound
             outward, smooth shaded, with the demo's exact vertex normals as custom
             normals; material 0 (floor) and 1 (spheres) are Diffuse BSDFs with the
             demo's albedo.
  Camera     the render/camera.Camera given (Camera.look_at in the report): its world
             matrix, lens, sensor, clip range, and the scene's render size.

Nothing here times anything; the report does.
"""
from __future__ import annotations

import numpy as np


def _material(bpy, name):
    m = bpy.data.materials.new(name)
    if m.node_tree is None:       # Blender 5.0 deprecates use_nodes, but a new material needs it
        m.use_nodes = True
    nt = m.node_tree
    nt.nodes.clear()
    return m, nt, nt.nodes.new("ShaderNodeOutputMaterial")


def diffuse_material(bpy, name, colour):
    m, nt, out = _material(bpy, name)
    d = nt.nodes.new("ShaderNodeBsdfDiffuse")
    d.inputs["Color"].default_value = (*map(float, colour), 1.0)
    d.inputs["Roughness"].default_value = 0.0            # Lambertian
    nt.links.new(d.outputs[0], out.inputs["Surface"])
    return m


def emission_material(bpy, name, radiance, two_sided):
    rad = np.asarray(radiance, dtype=np.float64)
    strength = float(rad.max())
    colour = rad / strength if strength > 0 else rad
    m, nt, out = _material(bpy, name)
    e = nt.nodes.new("ShaderNodeEmission")
    e.inputs["Color"].default_value = (*map(float, colour), 1.0)
    e.inputs["Strength"].default_value = strength
    if two_sided:
        nt.links.new(e.outputs[0], out.inputs["Surface"])
    else:
        mix = nt.nodes.new("ShaderNodeMixShader")
        geo = nt.nodes.new("ShaderNodeNewGeometry")
        nt.links.new(geo.outputs["Backfacing"], mix.inputs[0])
        nt.links.new(e.outputs[0], mix.inputs[1])          # Fac 0 (front side): the emission
        nt.links.new(mix.outputs[0], out.inputs["Surface"])
        m.cycles.emission_sampling = "FRONT"
    return m


def mesh_from_arrays(bpy, name, vertices, faces, material_index=None, normals=None):
    """A mesh of triangles from numpy arrays (foreach_set: no Python loop over 10^5 faces).
    normals (V, 3): custom per-vertex normals, smooth shading."""
    v = np.ascontiguousarray(vertices, dtype=np.float32)
    f = np.ascontiguousarray(faces, dtype=np.int32)
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(v))
    me.vertices.foreach_set("co", v.ravel())
    me.loops.add(f.size)
    me.loops.foreach_set("vertex_index", f.ravel())
    me.polygons.add(len(f))
    me.polygons.foreach_set("loop_start", np.arange(0, f.size, 3, dtype=np.int32))
    if material_index is not None:
        me.polygons.foreach_set("material_index", np.ascontiguousarray(material_index, dtype=np.int32))
    me.update(calc_edges=True)
    if me.validate(verbose=False):
        raise RuntimeError(f"mesh {name!r} was invalid and had to be corrected")
    if normals is not None:
        me.shade_smooth()
        n = np.asarray(normals, dtype=np.float64)
        n = n / np.linalg.norm(n, axis=1, keepdims=True)
        me.normals_split_custom_set_from_vertices(n.astype(np.float32))
    return me


def outward(triangles, positions, centre):
    """Winds each triangle so that its normal points away from `centre` (convex hulls come unoriented)."""
    t = np.array(triangles, dtype=np.int64)
    a, b, c = (positions[t[:, k]] for k in range(3))
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3 - centre) < 0
    t[flip] = t[flip][:, [0, 2, 1]]
    return t


def receiver_faces(demo):
    """(T, 3) triangles over the demo's receiver vertices, wound outward (floor up, spheres out),
    and each triangle's material index (0 floor, 1 sphere)."""
    from shgrad_addon.core.demo_scene import SPHERES, floor_triangles
    from scipy.spatial import ConvexHull

    pos = demo.positions
    parts = [floor_triangles(demo.floor_resolution).astype(np.int64)]   # (a, a+1, a+r+1): +x then +y, faces +z
    mats = [np.zeros(len(parts[0]), np.int32)]
    start = demo.floor_resolution ** 2
    for (cx, cy, cz, _r), count in zip(SPHERES, demo.sphere_counts):
        if count >= 4:
            hull = ConvexHull(pos[start:start + count])
            parts.append(outward(hull.simplices + start, pos, np.array([cx, cy, cz])))
            mats.append(np.ones(len(parts[-1]), np.int32))
        start += count
    return np.concatenate(parts), np.concatenate(mats)


def build(bpy, demo, camera, *, receivers_name="Receivers"):
    """Empties the bpy session and builds `demo` (a core.demo_scene.DemoScene) lit by its lights,
    seen by `camera` (a render.camera.Camera). Returns the bpy scene."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    lights = demo.lights
    counts = np.asarray(lights.counts)
    if not np.all(counts == 3):
        raise ValueError("the demo's lights are triangles")
    n = len(counts)
    me = mesh_from_arrays(bpy, "Lights", lights.vertices, np.arange(3 * n).reshape(n, 3),
                          material_index=np.arange(n))
    for i in range(n):
        me.materials.append(emission_material(bpy, f"Light{i:04d}", lights.radiance[i], bool(lights.two_sided[i])))
    ob = bpy.data.objects.new("Lights", me)
    ob.visible_camera = False
    scene.collection.objects.link(ob)

    faces, mats = receiver_faces(demo)
    rec = mesh_from_arrays(bpy, receivers_name, demo.positions, faces, material_index=mats, normals=demo.normals)
    floor_albedo = demo.albedo[0]
    sphere_albedo = demo.albedo[-1] if len(demo.albedo) > demo.floor_resolution ** 2 else floor_albedo
    rec.materials.append(diffuse_material(bpy, "Floor", floor_albedo))
    rec.materials.append(diffuse_material(bpy, "Spheres", sphere_albedo))
    scene.collection.objects.link(bpy.data.objects.new(receivers_name, rec))

    cd = bpy.data.cameras.new("Camera")
    cd.type = camera.type
    cd.lens = camera.lens
    cd.sensor_width, cd.sensor_height, cd.sensor_fit = camera.sensor_width, camera.sensor_height, camera.sensor_fit
    cd.clip_start, cd.clip_end = camera.clip_start, camera.clip_end
    cd.shift_x, cd.shift_y, cd.ortho_scale = camera.shift_x, camera.shift_y, camera.ortho_scale
    cam = bpy.data.objects.new("Camera", cd)
    from mathutils import Matrix

    cam.matrix_world = Matrix([list(map(float, row)) for row in camera.matrix_world])
    scene.collection.objects.link(cam)
    scene.camera = cam
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = camera.resolution_x, camera.resolution_y, \
        camera.resolution_percentage
    r.pixel_aspect_x, r.pixel_aspect_y = camera.pixel_aspect_x, camera.pixel_aspect_y
    bpy.context.view_layer.update()
    return scene
