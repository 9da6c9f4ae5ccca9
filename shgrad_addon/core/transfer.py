"""PRT transfer: what a receiver does with incident SH lighting.

Only diffuse unshadowed transfer so far (MATH.md 5.1 without visibility):
radiance B = (albedo / pi) * integral of L(w) max(0, n.w) dw. By Funk-Hecke
the clamped cosine acts on band l as the factor
  lambda_l = 2 pi * integral_0^1 t P_l(t) dt,
so B = (albedo / pi) * sum_lm lambda_l L_lm Y_lm(n).
"""
from __future__ import annotations

import numpy as np

from .basis import legendre, sh_basis


def clamped_cosine_bands(order: int) -> np.ndarray:
    """lambda_l for l < order (pi, 2 pi / 3, pi / 4, 0, -pi / 24, ...).

    t P_l(t) is a polynomial of degree l + 1, so Gauss-Legendre with
    order // 2 + 2 nodes on [0, 1] integrates it exactly.
    """
    nodes, weights = np.polynomial.legendre.leggauss(order // 2 + 2)
    t, w = 0.5 * (nodes + 1.0), 0.5 * weights
    return 2 * np.pi * (legendre(order - 1, t) * t) @ w


def diffuse_transfer_vectors(normals, order: int) -> np.ndarray:
    """Albedo-free transfer (K, order*order): radiance_c = albedo_c * sum_i t_i L_i,c.
    t_i = lambda_l Y_i(n) / pi for unshadowed diffuse receivers."""
    n = np.asarray(normals, dtype=np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    per_coeff = np.repeat(clamped_cosine_bands(order), 2 * np.arange(order) + 1)  # lambda_l for every (l, m)
    return sh_basis(order, n) * (per_coeff / np.pi)[None, :]


def diffuse_transfer(normals, albedo, order: int) -> np.ndarray:
    """Per-receiver transfer vectors T (K, order*order, 3): radiance_rgb = sum_i T[:, i] * L[:, i]."""
    t = diffuse_transfer_vectors(normals, order)
    alb = np.broadcast_to(np.asarray(albedo, dtype=np.float64), (t.shape[0], 3))
    return t[:, :, None] * alb[:, None, :]


def shade(coeffs, transfer) -> np.ndarray:
    """RGB radiance (K, 3) from lighting coefficients (K, N*N, 3) and transfer vectors of the same shape."""
    return np.einsum("kic,kic->kc", coeffs, transfer)
