"""The kernel's nested zonal lobe set (tools/gen_lobes.py, committed in
native/src/lobes_data.h) is well conditioned for every band, and its ZH->SH
matrices are exactly what the directions imply. Both are recomputed here
from the numbers the compiled module actually uses, with the independent
scipy-based SH basis of tests/oracle."""
from __future__ import annotations

import numpy as np
import pytest
from oracle.sh import sh_basis

from shgrad_addon.core import MAX_ORDER, lobe_directions, zh2sh_matrix

# Max per-band condition number allowed for the leading 2l+1 directions.
# Errors in the ZH integrals are amplified by up to this factor (MATH.md
# 7.3); a naive Fibonacci set reaches 1.8e17 (singular) and the public
# 17-direction set 5.6e3. The generator reaches far less (see tools/README.md);
# the bounds leave headroom only for rounding, so a regression shows.
COND_BOUND = {4: 3.0, 9: 10.0, 16: 25.0}


def band_matrix(l):
    W = lobe_directions()[: 2 * l + 1]
    return sh_basis(l + 1, W)[:, l * l:(l + 1) ** 2]


def test_there_are_2n_minus_1_unit_directions():
    W = lobe_directions()
    assert W.shape == (2 * MAX_ORDER - 1, 3)
    np.testing.assert_allclose(np.linalg.norm(W, axis=1), 1.0, atol=1e-15)


@pytest.mark.parametrize("order", sorted(COND_BOUND))
def test_every_band_is_well_conditioned(order):
    conds = [np.linalg.cond(band_matrix(l)) for l in range(order)]
    assert max(conds) <= COND_BOUND[order], conds


@pytest.mark.parametrize("l", range(MAX_ORDER))
def test_zh2sh_matrix_is_the_scaled_inverse_of_the_lobe_matrix(l):
    A = zh2sh_matrix(l)
    expected = (2 * l + 1) / (4 * np.pi) * np.linalg.inv(band_matrix(l))
    np.testing.assert_allclose(A, expected, rtol=0, atol=1e-13 * np.abs(expected).max())


@pytest.mark.parametrize("l", [0, 1, 3, 8, 15])
def test_zh2sh_turns_zonal_samples_of_a_direction_into_its_sh_values(l):
    """For a delta light in direction u, S_l(w_d) = P_l(w_d . u), and A_l must give back Y_lm(u)."""
    rng = np.random.default_rng(l)
    u = rng.normal(size=(5, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    W = lobe_directions()[: 2 * l + 1]
    P = np.polynomial.legendre.legval(u @ W.T, np.eye(l + 1)[l])  # P_l(w_d . u), (5, 2l+1)
    got = P @ zh2sh_matrix(l).T
    want = sh_basis(l + 1, u)[:, l * l:(l + 1) ** 2]
    np.testing.assert_allclose(got, want, atol=1e-12)
