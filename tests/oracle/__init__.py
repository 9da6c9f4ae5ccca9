"""Independent reference implementations ("oracles") for shgrad's tests.

Nothing here imports shgrad_addon: every module is plain numpy / scipy /
mpmath written against MATH.md, so a bug in the product cannot hide in a
shared helper.

Modules
    sh        real orthonormal SH basis (scipy route, own recurrence, mpmath)
    ref64     float64 boundary algorithm (coefficients + analytic gradient)
    refmp     the same algorithm in mpmath (the reference for stiff cases)
    quad      area quadrature and Monte Carlo over the light polygon
    geometry  light generators, rotations, Biot-Savart, hemisphere values
    golden    MATH.md section 8 golden numbers as data
"""

from .sh import sh_basis, sh_basis_recur, sh_basis_mp  # noqa: F401
from .ref64 import polygon_sh  # noqa: F401
from .refmp import polygon_sh_mp  # noqa: F401
from .quad import polygon_sh_quad, polygon_sh_quad_grad_fd, polygon_sh_mc  # noqa: F401
