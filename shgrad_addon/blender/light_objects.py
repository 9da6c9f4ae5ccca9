"""light_objects: Blender's Light objects and the World as the preview's lights.

Reads a Light's data (kind, power, colour, size and shape, temperature, its own shader
nodes) and the World's surface, and gives them in the core's terms through
core/light_shapes.py: an area light as a polygon with its radiance; point, spot and sun
lights and a constant world as sphere lights; any other world as SH projected from a
Cycles render of it (blender/world_probe.py). What is not previewed is appended to
``left_out`` with the reason, and every approximation goes to ``note``.

Conventions, each measured against Cycles 5.0 renders (tests/blender/test_collect.py
pins them):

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
    zero size, invisible to diffuse rays: left out with the reason.

Every light
  - A light's own shader nodes: an Emission of constant Color and Strength multiplies
    its emission; any other tree is not evaluated (noted).
  - Light and shadow linking are not previewed (noted).
"""
from __future__ import annotations

import math

import numpy as np

from ..core.environment import project_equirect
from ..core.light_shapes import (area_light_polygon, area_light_radiance, point_light_radiance, polygon_shape,
                                 spot_cone, sun_light_sphere, world_sphere)
from ..core.lights import NO_CONE
from ..core.mesh_arrays import has_area

NOT_POLYGONAL = "a light of a kind shgrad does not know: not previewed"
# A point light of radius 0 (a delta light in Cycles) becomes a sphere this small, relative to
# its distance from the scene's origin or 1 unit: the kernel is exact for caps far smaller
POINT_RADIUS_FLOOR = 1e-6
ENVIRONMENT_BANDS = 16     # a world map's SH bands (the most any plan uses)
# why a light, or a mesh whose material has an Emission shader, that emits nothing is left out
ZERO_STRENGTH = "zero strength"
NOT_DIFFUSE = "not visible to diffuse rays (Object > Visibility)"


def light_node_factor(name, light, note) -> np.ndarray:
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
    note(f"'{name}': light shader nodes ({what}) are not evaluated; previewed with its colour and power")
    return np.ones(3)


def linking_note(name, obj, note) -> None:
    """Cycles' light and shadow linking (Object > Shading > Light / Shadow Linking) are not
    previewed: the light lights every receiver and every occluder shadows it. Said per object."""
    link = getattr(obj, "light_linking", None)
    if link is None:
        return
    for what, coll, meaning in (("light linking", link.receiver_collection, "it lights every receiver"),
                                ("shadow linking", link.blocker_collection, "every occluder shadows it")):
        if coll is not None:
            note(f"'{name}': {what} to collection '{coll.name}' is not previewed: {meaning}")


def point_light(name, obj, M, left_out, note):
    """A point light: a sphere light of its radius (Soft Falloff as Cycles' option says), with
    the radiance Cycles gives it (core/light_shapes.py point_light_radiance); a spot light:
    the same with Cycles' cone (light_shapes.spot_cone) of its size and blend, in the frame of
    its object's matrix (a non-uniform scale makes the cone elliptical, as in Cycles).
    Returns (centre, radius, radiance, soft falloff, cone), or None when left out."""
    light = obj.data
    if not obj.visible_diffuse:
        left_out.append((name, NOT_DIFFUSE))
        return None
    linking_note(name, obj, note)
    centre = np.asarray(M[:3, 3], dtype=np.float64)
    radius = float(getattr(light, "shadow_soft_size", 0.0))
    if not np.all(np.isfinite(centre)) or not np.isfinite(radius) or radius < 0:
        left_out.append((name, "position or radius is not finite"))
        return None
    floor = POINT_RADIUS_FLOOR * max(1.0, float(np.abs(centre).max()))
    if radius < floor:
        note(f"'{name}': radius {radius:g} previewed as {floor:g} (a point light is the limit of a "
             f"small sphere of the same power)")
        radius = floor
    temp = light.temperature_color if getattr(light, "use_temperature", False) else None
    L = point_light_radiance(light.color, light.energy, getattr(light, "exposure", 0.0), radius,
                             temperature_color=temp)
    if not np.any(L != 0):
        left_out.append((name, ZERO_STRENGTH))
        return None
    L = L * light_node_factor(name, light, note)
    cone = NO_CONE
    if light.type == "SPOT":
        try:
            cone = spot_cone(M[:3, :3], float(light.spot_size), float(light.spot_blend))
        except np.linalg.LinAlgError:
            left_out.append((name, "its object's matrix is singular (a zero scale)"))
            return None
    return centre, radius, L, bool(getattr(light, "use_soft_falloff", True)), cone


def sun_light(name, obj, M, left_out, note):
    """A sun: a disk of angular diameter `angle` at infinity, irradiance Strength at normal
    incidence (light_shapes.sun_light_sphere): previewed as a true sphere SUN_DISTANCE away,
    whose field is the same everywhere in the scene to ~1e-6. Returns (centre, radius,
    radiance, soft falloff, cone) as point_light does, or None when left out."""
    light = obj.data
    if not obj.visible_diffuse:
        left_out.append((name, NOT_DIFFUSE))
        return None
    linking_note(name, obj, note)
    axis = np.asarray(M[:3, 2], dtype=np.float64)        # the sun shines along its local -Z
    if not np.all(np.isfinite(axis)) or not np.linalg.norm(axis) > 0:
        left_out.append((name, "its direction is not finite"))
        return None
    temp = light.temperature_color if getattr(light, "use_temperature", False) else None
    centre, radius, L = sun_light_sphere(axis, float(getattr(light, "angle", 0.0)), light.color, light.energy,
                                         getattr(light, "exposure", 0.0), temperature_color=temp)
    if not np.any(L != 0):
        left_out.append((name, ZERO_STRENGTH))
        return None
    L = L * light_node_factor(name, light, note)
    return centre, radius, L, False, NO_CONE


def _area_light_polygon(light, M, tolerance):
    return area_light_polygon(M, light.shape, light.size, light.size_y, tolerance)


def _area_light_radiance(light, area):
    temp = light.temperature_color if getattr(light, "use_temperature", False) else None
    return area_light_radiance(light.color, light.energy, getattr(light, "exposure", 0.0),
                               getattr(light, "normalize", True), area, temperature_color=temp)


def area_light(name, obj, M, tolerance, left_out, note):
    """An area light (or any other kind the preview does not know, left out) as a one-sided
    polygon. Returns (polygon (E, 3), radiance (3,), seen by the camera), or None."""
    light = obj.data
    if light.type != "AREA":
        left_out.append((name, NOT_POLYGONAL))
        return None
    if light.cycles.is_portal:
        left_out.append((name, "light portal: guides sampling, emits nothing"))
        return None
    if light.spread < math.pi - 1e-6:
        left_out.append((name, f"spread {math.degrees(light.spread):.1f} deg < 180 deg: "
                               f"not a uniform polygon light"))
        return None
    if not obj.visible_diffuse:
        left_out.append((name, NOT_DIFFUSE))
        return None
    linking_note(name, obj, note)
    P, area = _area_light_polygon(light, M, tolerance)
    if area <= 0 or not np.all(np.isfinite(P)):
        left_out.append((name, "zero size"))
        return None
    L = _area_light_radiance(light, area)
    if L is None or not np.any(L != 0):
        left_out.append((name, ZERO_STRENGTH))
        return None
    a2, size, _ = polygon_shape(P, np.array([len(P)]))
    if not has_area(a2[0], size[0]):
        left_out.append((name, "zero size"))
        return None
    L = L * light_node_factor(name, light, note)
    # Cycles draws an area light for camera rays only with Object > Visibility > Camera
    # (off by default for lights), and only its front: it is one-sided
    return P, L, bool(getattr(obj, "visible_camera", False))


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


def world_as_light(scene, render_worlds, left_out, note):
    """The scene's world as a light (world_light): a constant one as a true sphere of
    WORLD_RADIUS round the origin that every receiver is inside of (radiance L from every
    direction; light_shapes.world_sphere); any other as an environment, its map rendered by
    Cycles and projected to SH (blender/world_probe.py, core/environment.py).
    render_worlds=False: only a map already rendered is used (a handler must not render).
    Returns (sphere, environment): the sphere as point_light gives it, or the (E*E, 3) SH;
    (None, None) when the world is not previewed."""
    kind = world_light(scene, left_out)
    vis = getattr(getattr(scene, "world", None), "cycles_visibility", None)
    if kind is not None and vis is not None and not getattr(vis, "glossy", True):
        note(f"World '{scene.world.name}': hidden from glossy rays in Cycles, but the preview's glossy "
             f"reflections see it (one grid carries both)")
    if kind is not None and kind[0] == "map":
        from . import world_probe
        world = kind[1]
        if not render_worlds and not world_probe.cached(world):
            world_probe.wanted.add(world.name)   # (handlers render it outside the handler, then re-sync)
            left_out.append((f"World '{world.name}'", "changed: its map is being rendered"))
            return None, None
        try:
            image = world_probe.render_world_map(world)
        except Exception as exc:   # a render failure loses the world light, not the bake
            left_out.append((f"World '{world.name}'", f"its map could not be rendered ({exc})"))
            return None, None
        environment = project_equirect(image, ENVIRONMENT_BANDS)
        note(f"World '{world.name}': previewed from a {image.shape[1]} x {image.shape[0]} Cycles map, "
             f"{ENVIRONMENT_BANDS} bands")
        return None, environment
    if kind is not None:
        centre, radius, L = world_sphere(kind[1])
        return (centre, radius, L, False, NO_CONE), None
    return None, None
