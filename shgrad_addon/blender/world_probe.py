"""The world as an equirectangular radiance map, rendered by Cycles (core/environment.py gives
the layout and projects it to SH).

A world of any node tree (sky, environment textures, mixes) is rendered as Cycles evaluates it:
a temporary scene holding only a panoramic camera turned to look up +Z (so the map's rows run
from +Z down to -Z and its middle column looks along +Y, the layout core/environment.py
expects), the world linked in, no objects, direct light only, BOX filter over each pixel (so
each pixel is the world's radiance averaged over its cell), Standard view transform. The
scene is removed afterwards, also when the render fails; nothing of the user's scene changes.
Maps are cached by a digest of the world's node tree, so live light edits never re-render it.
"""
from __future__ import annotations

import hashlib
import math
import os
import tempfile
from pathlib import Path

import bpy
import numpy as np

MAP_SIZE = (64, 32)        # width x height: 5.6 degrees a pixel, enough for 16 bands of diffuse light
MAP_SAMPLES = 16

_cache: dict = {}          # digest -> map
wanted: set = set()        # names of worlds a handler found without a cached map (render them later)


def world_digest(world) -> str:
    """What the world's radiance depends on, as text digested: every node's type, name and input
    values, the links, images (by name, size and source path) and the world colour."""
    h = hashlib.blake2b(digest_size=16)
    h.update(repr(tuple(world.color)).encode())
    tree = world.node_tree
    if tree is not None:
        for n in tree.nodes:
            h.update(f"{n.bl_idname}|{n.name}|{getattr(n, 'operation', '')}|{getattr(n, 'sky_type', '')}".encode())
            for i in n.inputs:
                v = getattr(i, "default_value", None)
                h.update(repr(tuple(v) if hasattr(v, "__len__") else v).encode())
            for attr in ("sun_elevation", "sun_rotation", "altitude", "air_density", "dust_density",
                         "ozone_density", "sun_size", "sun_intensity", "sun_disc", "projection", "interpolation"):
                if hasattr(n, attr):
                    h.update(repr(getattr(n, attr)).encode())
            image = getattr(n, "image", None)
            if image is not None:
                h.update(f"{image.name}|{tuple(image.size)}|{image.filepath}|{image.is_dirty}".encode())
        for link in tree.links:
            h.update(f"{link.from_node.name}.{link.from_socket.identifier}>{link.to_node.name}."
                     f"{link.to_socket.identifier}".encode())
    return h.hexdigest()


def cached(world, size=MAP_SIZE, samples: int = MAP_SAMPLES) -> bool:
    """Is the world's map, as it is now, already rendered?"""
    return (world_digest(world), tuple(size), int(samples)) in _cache


def render_world_map(world, size=MAP_SIZE, samples: int = MAP_SAMPLES) -> np.ndarray:
    """(H, W, 3) float64 radiance of `world` in core/environment.py's layout (cached by digest)."""
    key = (world_digest(world), tuple(size), int(samples))
    hit = _cache.get(key)
    if hit is not None:
        return hit
    import OpenImageIO as oiio

    scene = bpy.data.scenes.new("shgrad world probe")
    cam_data = bpy.data.cameras.new("shgrad world probe")
    cam = bpy.data.objects.new("shgrad world probe", cam_data)
    try:
        scene.world = world
        cam_data.type = 'PANO'
        if hasattr(cam_data, "panorama_type"):                 # Blender 4.x+ (earlier: cycles.panorama_type)
            cam_data.panorama_type = 'EQUIRECTANGULAR'
        else:
            cam_data.cycles.panorama_type = 'EQUIRECTANGULAR'
        cam.rotation_euler = (math.pi / 2, 0.0, 0.0)           # camera up = +Z: the map's top row looks up
        scene.collection.objects.link(cam)
        scene.camera = cam
        r, c = scene.render, scene.cycles
        r.engine = 'CYCLES'
        c.device = 'CPU'
        c.samples = int(samples)
        c.use_adaptive_sampling = False
        c.use_denoising = False
        c.pixel_filter_type = 'BOX'
        c.filter_width = 1.0
        for attr in ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
                     "volume_bounces", "transparent_max_bounces"):
            setattr(c, attr, 0)
        r.resolution_x, r.resolution_y = int(size[0]), int(size[1])
        r.resolution_percentage = 100
        r.film_transparent = False
        r.use_compositing = False
        r.use_sequencer = False
        scene.view_settings.view_transform = 'Standard'
        scene.view_settings.look = 'None'
        scene.view_settings.exposure = 0.0
        scene.view_settings.gamma = 1.0
        im = r.image_settings
        im.file_format = 'OPEN_EXR'
        im.color_depth = '32'
        with tempfile.TemporaryDirectory(prefix="shgrad-world-") as tmp:
            path = Path(tmp) / "world.exr"
            r.filepath = str(path)
            r.use_file_extension = False
            bpy.ops.render.render(write_still=True, scene=scene.name)
            if not path.exists():
                raise RuntimeError("Cycles wrote no image of the world")
            buf = oiio.ImageBuf(os.fspath(path))
            px = np.asarray(buf.get_pixels(oiio.FLOAT), dtype=np.float64)[..., :3]   # rows top-down
    finally:
        bpy.data.scenes.remove(scene)
        bpy.data.objects.remove(cam)
        bpy.data.cameras.remove(cam_data)
    if len(_cache) > 8:
        _cache.clear()
    _cache[key] = px
    return px
