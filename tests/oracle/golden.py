"""MATH.md section 8 golden values, as data.

Conventions: MATH.md section 1 (no Condon-Shortley phase, index l*l+l+m,
order Y00, Y1-1(y), Y10(z), Y11(x), Y2-2(xy), Y2-1(yz), Y20, Y21(xz), Y22),
unit radiance, two-sided evaluation. Values are printed to 8 decimals in
MATH.md, so they carry an absolute rounding error of up to 5e-9.
"""

import math

import numpy as np

PRINTED_ABS_TOL = 5e-9          # half a unit in the 8th printed decimal

# ---------------------------------------------------------------- 8.1
OCTANT_VERTICES = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
OCTANT_POINT = np.zeros(3)
OCTANT_OMEGA = math.pi / 2
OCTANT_L00 = 0.44311346
OCTANT_L1 = math.sqrt(3 / (4 * math.pi)) * math.pi / 4          # 0.38374752, each of m=-1,0,1
OCTANT_L2_OFFDIAG = 0.5 * math.sqrt(15 / math.pi) / 3            # 0.36418281 (xy, yz, xz)
OCTANT_GRAD_L00 = np.full(3, 1 / math.sqrt(math.pi))            # 0.56418958 (1,1,1)

# square of half-width 1e4 at z = 1 above the origin ~ upper hemisphere
HEMISPHERE_HALF_WIDTH = 1e4
HEMISPHERE_HEIGHT = 1.0
# exact hemisphere L_l0 = 2 pi sqrt((2l+1)/(4 pi)) int_0^1 P_l, l = 0..8 (6 decimals)
HEMISPHERE_L_M0 = np.array([1.772454, 1.534990, 0.0, -0.586184, 0.0, 0.367410, 0.0, -0.268152, 0.0])
HEMISPHERE_PRINTED_ABS_TOL = 5e-7
# MATH.md: the 1e4 square reproduces the hemisphere to <= 2e-4 (missing sliver),
# and all m != 0 values are <= 2.4e-5
HEMISPHERE_SQUARE_M0_TOL = 2e-4
HEMISPHERE_SQUARE_MNZ_TOL = 2.4e-5

# ---------------------------------------------------------------- 8.2
# rows: L, dL/dx, dL/dy, dL/dz; columns: the 9 coefficients of N = 3
OCTANT_TABLE = np.array([
    [0.44311346, 0.38374752, 0.38374752, 0.38374752, 0.36418281, 0.36418281, 0.0, 0.36418281, 0.0],
    [0.56418958, 0.62804877, 0.62804877, 0.0, 0.0, 0.72836562, 0.31539157, 0.0, -0.54627422],
    [0.56418958, 0.0, 0.62804877, 0.62804877, 0.0, 0.0, 0.31539157, 0.72836562, 0.54627422],
    [0.56418958, 0.62804877, 0.0, 0.62804877, 0.72836562, 0.0, -0.63078313, 0.0, 0.0],
])

TRI2_VERTICES = np.array([[-0.5, -0.4, 1.0], [0.7, -0.3, 1.2], [0.1, 0.8, 0.9]])
TRI2_POINT = np.array([0.1, -0.2, 0.0])
TRI2_TABLE = np.array([
    [0.15111963, 0.05124478, 0.24339122, -0.00742985, 0.00009421, 0.10063742, 0.27111070, -0.01505278, -0.01238203],
    [0.01122525, 0.00804800, 0.01100927, -0.19560919, -0.09227223, 0.01563220, -0.00474127, -0.38592791, 0.01184994],
    [0.05449438, -0.16466915, 0.12136825, 0.00060668, 0.01518793, -0.31604430, 0.21300685, 0.00109327, 0.05804494],
    [0.24039021, 0.11306602, 0.36027833, -0.02313014, -0.00143215, 0.20294479, 0.33916134, -0.04426697, -0.03029112],
])

# ---------------------------------------------------------------- 8.3
NESTED_LOBES_N4 = np.array([
    (-0.063129, 0.321763, 0.944713), (0.728325, 0.682896, 0.056534), (0.331916, -0.322832, 0.886347),
    (-0.535297, -0.444618, 0.718172), (0.968865, 0.18233, -0.167501), (0.423011, 0.45839, 0.781627),
    (0.127207, 0.861551, 0.491476),
])
NESTED_LOBES_N4_CONDS = (1.0, 2.56, 2.56, 2.56)   # printed to 3 digits

# MC check reported in MATH.md 8.2 for TRI2 at N = 9 (2e6 samples)
TRI2_MC_MAX_Z = 1.33
