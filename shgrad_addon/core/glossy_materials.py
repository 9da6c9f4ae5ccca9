"""How a receiver's material splits into a diffuse albedo and a specular lobe's weights.

Blender's Principled BSDF (base colour, metallic, Specular IOR Level, IOR, Specular Tint) and
Glossy BSDF become, per receiver, the diffuse albedo the diffuse shading uses and the Fresnel
weights (F0, F90, the diffuse-Fresnel F0_d) of the GGX lobe core/glossy.py reflects. A
dielectric's Schlick curve is matched to the exact Fresnel albedo of its IOR, so its lobe keeps
the energy Cycles' does.
"""
from __future__ import annotations

import numpy as np

BSDF_DIFFUSE, BSDF_PRINCIPLED, BSDF_GLOSSY = 0, 1, 2


def is_glossy(receivers) -> bool:
    return getattr(receivers, "bsdf", None) is not None and bool(np.any(receivers.bsdf != BSDF_DIFFUSE))


def material_weights(receivers):
    """Per receiver: (F0 (M, 3), F90 (M, 3), F0_d (M,), diffuse albedo (M, 3)) as the module
    docstring derives them; receivers without glossy fields get zeros and their albedo."""
    M = len(receivers)
    f0 = np.zeros((M, 3))
    f90 = np.zeros((M, 3))
    f0d = np.zeros(M)
    albedo = np.array(receivers.albedo, dtype=np.float64, copy=True)
    if not is_glossy(receivers):
        return f0, f90, f0d, albedo
    kind = np.asarray(receivers.bsdf)
    colour = _field(receivers, "specular_colour", (M, 3), 0.0)
    metallic = np.clip(_field(receivers, "metallic", (M,), 0.0), 0.0, 1.0)
    level = np.maximum(_field(receivers, "specular_level", (M,), 0.5), 0.0)
    ior = np.maximum(_field(receivers, "ior", (M,), 1.5), 1.0)
    gl = kind == BSDF_GLOSSY
    f0[gl] = colour[gl]
    f90[gl] = colour[gl]
    albedo[gl] = 0.0
    # Every Principled surface has its dielectric layer, as Cycles renders it (the default
    # material included: a ~4 % highlight, and the diffuse dimmed by the layer's albedo);
    # Specular IOR Level 0 and no metal leave it diffuse (F0 = F90 = 0).
    pr = kind == BSDF_PRINCIPLED
    d, d90 = dielectric_schlick(ior, level)
    # Specular Tint colours the dielectric's reflection at normal incidence (its grazing
    # reflection stays white); the diffuse is dimmed by the tinted layer's luminance
    tint = np.clip(_field(receivers, "specular_tint", (M, 3), 1.0), 0.0, 1.0)
    m = metallic[:, None]
    f0[pr] = (m * colour + (1 - m) * d[:, None] * tint)[pr]
    f90[pr] = (m * metal_f90(colour, tint) + (1 - m) * d90[:, None])[pr]
    f0d[pr] = (d * (tint @ np.array([0.2126, 0.7152, 0.0722])))[pr]
    albedo[pr] = ((1 - m) * albedo)[pr]
    return f0, f90, f0d, albedo


F82_COSINE = 1.0 / 7.0     # the angle (about 82 degrees) where Cycles' metal Fresnel takes Specular Tint


def dielectric_fresnel_average(ior) -> np.ndarray:
    """2 int_0^1 F(mu) mu dmu of the exact dielectric Fresnel reflectance (unpolarised, from
    outside, relative IOR `ior` >= 1), by 64-point Gauss-Legendre in mu (per unique IOR)."""
    ior = np.asarray(ior, np.float64)
    values, inverse = np.unique(ior.reshape(-1), return_inverse=True)
    x, w = np.polynomial.legendre.leggauss(64)
    mu = (x + 1.0) / 2.0
    n = values[:, None]
    cos_t = np.sqrt(np.maximum(1.0 - (1.0 - mu * mu) / (n * n), 0.0))
    rs = (mu - n * cos_t) / (mu + n * cos_t)
    rp = (n * mu - cos_t) / (n * mu + cos_t)
    average = np.sum(w * mu * 0.5 * (rs * rs + rp * rp), axis=1)   # (the weights sum to 2: dmu = dx / 2)
    return average[inverse].reshape(ior.shape)


def dielectric_schlick(ior, specular_level) -> tuple[np.ndarray, np.ndarray]:
    """(F0_d, F90_d) of the Principled dielectric layer (module docstring): the Schlick curve
    with the hemispherical albedo of the exact Fresnel curve Cycles gives it, that of the IOR
    whose normal reflectance is F0 = F0(ior) * 2 * Specular IOR Level."""
    ior = np.maximum(np.asarray(ior, np.float64), 1.0)
    f0 = np.minimum(((ior - 1.0) / (ior + 1.0)) ** 2 * 2.0 * np.maximum(np.asarray(specular_level, np.float64),
                                                                       0.0), 1.0)
    f90 = np.minimum(1.0, 50.0 * f0)
    root = np.sqrt(np.minimum(f0, 1.0 - 1e-12))
    fss = dielectric_fresnel_average((1.0 + root) / (1.0 - root))   # the IOR of that F0
    return np.where(f0 > 0, np.clip((fss - f90 / 21.0) * 21.0 / 20.0, 0.0, 1.0), 0.0), f90


def metal_f90(f0, tint) -> np.ndarray:
    """The Schlick F90 (..., 3) standing for Cycles' F82-tint metal Fresnel with base colour f0 and
    Specular Tint `tint` (module docstring): 1 - b/6, clamped at 0, b = Schlick(f0, 1/7) (1 - tint)
    / (mu (1 - mu)^6) at mu = 1/7."""
    f0 = np.clip(np.asarray(f0, np.float64), 0.0, 1.0)
    tint = np.clip(np.asarray(tint, np.float64), 0.0, 1.0)
    mu = F82_COSINE
    schlick = f0 + (1.0 - f0) * (1.0 - mu) ** 5
    b = schlick * (1.0 - tint) / (mu * (1.0 - mu) ** 6)
    return np.maximum(1.0 - b / 6.0, 0.0)


def glossy_indices(receivers) -> np.ndarray:
    """Receivers that reflect a specular lobe (some F0 or F90 above zero)."""
    if not is_glossy(receivers):
        return np.zeros(0, dtype=np.int64)
    f0, f90, _, _ = material_weights(receivers)
    return np.flatnonzero(np.any(f0 > 0, axis=1) | np.any(f90 > 0, axis=1))


MATERIAL_KINDS = ("diffuse", "dielectric", "metal")


def material_kinds(receivers) -> np.ndarray:
    """(M,) int8 index into MATERIAL_KINDS of what each receiver's material is as the preview
    shades it: metal (a Glossy BSDF, or Principled with Metallic >= 0.5), dielectric (the
    rest that reflect a specular lobe: every Principled's layer with some Specular IOR Level),
    diffuse (no lobe). What an error breakdown by material kind groups pixels by."""
    M = len(receivers)
    out = np.zeros(M, np.int8)
    if not is_glossy(receivers):
        return out
    glossy = np.zeros(M, bool)
    glossy[glossy_indices(receivers)] = True
    kind = np.asarray(receivers.bsdf)
    metallic = _field(receivers, "metallic", (M,), 0.0)
    metal = glossy & ((kind == BSDF_GLOSSY) | ((kind == BSDF_PRINCIPLED) & (metallic >= 0.5)))
    out[glossy] = 1
    out[metal] = 2
    return out


def _field(receivers, name, shape, default):
    v = getattr(receivers, name, None)
    if v is None:
        return np.full(shape, default, dtype=np.float64)
    return np.broadcast_to(np.asarray(v, dtype=np.float64), shape)
