"""Receivers: the vertices a bake shades, as plain arrays (positions, normals, albedo) with
their optional material fields. Every stage reads them (plan, refine, sides, bake, glossy);
none owns them, so they live here."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._arrays import real_array, xyz_array
from .errors import InvalidInputError, InvalidTypeError


@dataclass
class Receivers:
    """Receiver vertices as plain arrays: world positions, unit normals, diffuse albedo.

    Optional glossy material fields (None: every receiver is diffuse; see core/glossy.py
    for how they become the preview's specular lobe): bsdf (M,) int8 0 diffuse, 1
    Principled, 2 Glossy BSDF; roughness (M,) Blender roughness; metallic (M,);
    specular_level (M,) Principled "Specular IOR Level"; ior (M,); specular_colour
    (M, 3) Glossy BSDF colour / Principled base colour; multiscatter (M,) bool: the node's
    distribution is Multiscatter GGX (Cycles' default), whose lobe keeps the energy single-
    scatter GGX loses (None: none is). For Principled, `albedo` is the base colour (the diffuse
    part (1 - metallic) x albedo is derived in core/glossy.py)."""
    # the per-vertex material fields (what a vertex made between two others interpolates),
    # and the one that is a kind, not a quantity
    CONTINUOUS_FIELDS = ("albedo", "roughness", "metallic", "specular_level", "ior", "specular_colour",
                         "specular_tint", "emission", "emission_back")
    DISCRETE_FIELDS = ("bsdf", "multiscatter", "culled", "doubled")

    positions: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    bsdf: np.ndarray | None = None
    roughness: np.ndarray | None = None
    metallic: np.ndarray | None = None
    specular_level: np.ndarray | None = None
    ior: np.ndarray | None = None
    specular_colour: np.ndarray | None = None
    specular_tint: np.ndarray | None = None   # (M, 3) Principled "Specular Tint" (None: white)
    multiscatter: np.ndarray | None = None    # (M,) bool: Multiscatter GGX (None: single-scatter)
    # (M,) the surface area each receiver stands for (core/refine.py sets it: a third of its
    # triangles'); the plan then samples receivers by area, as an image sees them, not by count
    # (a refined mesh crowds its points near lights). None: every receiver counts the same.
    area: np.ndarray | None = None
    # (M, 3) radiance the surface emits itself (a Principled material with emission): drawn on
    # top of the shaded radiance (render/faces.py drawn_radiance); None: it emits nothing
    emission: np.ndarray | None = None
    # (M, 3) what the back side emits where it differs from the front (a Backfacing mix): the
    # side core/sides.py shades from behind (flipped or copied) shows it; None: as the front
    emission_back: np.ndarray | None = None
    # (M,) bool: the vertex's material has Backface Culling on (a viewport setting: EEVEE and
    # Workbench hide its faces from behind; Cycles ignores it). Such faces keep their front
    # side only (core/sides.py) and the renderers cull them (render/faces.py). None: none.
    culled: np.ndarray | None = None
    # (M,) bool: the vertex belongs to a face shaded on both sides (core/sides.py: the front and
    # its back copy); the renderers draw such faces culled, so the camera's side shows. None: none.
    doubled: np.ndarray | None = None

    def sample(self, rng, size: int) -> np.ndarray:
        """`size` distinct receiver indices (at most all), drawn by area when known."""
        size = min(int(size), len(self))
        p = None
        if self.area is not None and np.all(np.isfinite(self.area)) and self.area.sum() > 0:
            p = np.maximum(self.area, 0) / self.area.sum()
            size = min(size, int(np.count_nonzero(p)))
        return rng.choice(len(self), size=size, replace=False, p=p)

    @classmethod
    def from_arrays(cls, positions, normals, albedo=0.8, *, bsdf=None, roughness=0.5, metallic=0.0,
                    specular_level=0.5, ior=1.5, specular_colour=None, specular_tint=None,
                    emission=None, emission_back=None, culled=None, multiscatter=None) -> "Receivers":
        pos = xyz_array(positions, "positions")
        nrm = xyz_array(normals, "normals")
        if nrm.shape != pos.shape:
            raise InvalidInputError(f"normals must have shape {pos.shape}, got {nrm.shape}")
        length = np.linalg.norm(nrm, axis=1)
        if np.any(length == 0):
            raise InvalidInputError(f"normals[{int(np.flatnonzero(length == 0)[0])}] is zero")
        alb = np.ascontiguousarray(np.broadcast_to(real_array(albedo, "albedo"), pos.shape))
        rec = cls(pos, nrm / length[:, None], alb)
        if bsdf is not None:
            M = len(pos)
            rec.bsdf = np.ascontiguousarray(np.broadcast_to(np.asarray(bsdf, dtype=np.int8), (M,)))
            if np.any((rec.bsdf < 0) | (rec.bsdf > 2)):
                raise InvalidInputError("bsdf must be 0 (diffuse), 1 (Principled) or 2 (Glossy BSDF)")
            for name, value in (("roughness", roughness), ("metallic", metallic),
                                ("specular_level", specular_level), ("ior", ior)):
                arr = np.ascontiguousarray(np.broadcast_to(real_array(value, name), (M,)))
                setattr(rec, name, arr)
            rec.specular_colour = np.ascontiguousarray(np.broadcast_to(
                real_array(alb if specular_colour is None else specular_colour, "specular_colour"), pos.shape))
            if specular_tint is not None:
                rec.specular_tint = np.ascontiguousarray(np.broadcast_to(real_array(specular_tint, "specular_tint"),
                                                                         pos.shape))
            if multiscatter is not None:
                rec.multiscatter = _flags(multiscatter, "multiscatter", M)
        if emission is not None:
            rec.emission = np.ascontiguousarray(np.broadcast_to(real_array(emission, "emission"), pos.shape))
        if emission_back is not None:
            rec.emission_back = np.ascontiguousarray(np.broadcast_to(real_array(emission_back, "emission_back"),
                                                                     pos.shape))
        if culled is not None:
            rec.culled = _flags(culled, "culled", len(pos))
        return rec

    def __len__(self) -> int:
        return int(self.positions.shape[0])


def _flags(value, name: str, M: int) -> np.ndarray:
    """(M,) bool from booleans broadcast to every receiver; anything else is refused by name."""
    flags = np.asarray(value)
    if flags.dtype != bool:
        raise InvalidTypeError(f"{name} must be booleans, got {flags.dtype}")
    return np.ascontiguousarray(np.broadcast_to(flags, (M,)))
