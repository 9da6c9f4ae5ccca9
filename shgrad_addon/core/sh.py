"""Exact per-point SH lighting: the per-vertex baseline every faster path is measured against."""
from __future__ import annotations

import numpy as np

from . import _native
from ._arrays import xyz_array
from .errors import InvalidInputError, InvalidTypeError
from .lights import LightSet

MAX_ORDER = 16

# Above this many light-point pairs (~0.05-0.5 s of work) the native call runs
# on a helper thread so that Ctrl-C in the calling thread cancels it cleanly
# instead of waiting for the end; below it the thread would cost more than it saves.
INTERRUPTIBLE_PAIRS = 200_000


def sh_eval(points, lights: LightSet, order: int, gradients: bool = True, *, threads: int | None = None,
            isa: str | None = None, job=None):
    """SH lighting coefficients (and their spatial gradients) of `lights` at `points`.

    points (M, 3); order = number of SH bands N (1..16), N*N coefficients in
    the real orthonormal basis without Condon-Shortley phase, index l*l+l+m.
    Returns coeffs (M, N*N, 3) float64 [point, coefficient, rgb], and with
    gradients=True also grads (M, N*N, 3, 3) [point, coefficient, rgb, xyz],
    summed over lights. Coefficients describe incident radiance over the whole
    sphere (no horizon clipping).

    threads: worker threads (None: one per CPU); isa: force a SIMD path
    ('scalar', 'avx2', 'avx512'; None: the best this CPU has, or the
    SHGRAD_ISA environment variable); job: a Job to watch progress and cancel
    from another thread (raises Cancelled). The GIL is released meanwhile.
    """
    if not isinstance(lights, LightSet):
        raise InvalidTypeError(f"lights must be a LightSet, got {type(lights).__name__}")
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise InvalidTypeError(f"order must be an int (number of SH bands), got {type(order).__name__}")
    if not 1 <= int(order) <= MAX_ORDER:
        raise InvalidInputError(f"order must be the number of SH bands, 1..{MAX_ORDER}, got {order}")
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1):
        raise InvalidInputError(f"threads must be None or a positive int, got {threads!r}")
    pts = xyz_array(points, "points")
    n = int(order)
    coeffs = np.empty((pts.shape[0], n * n, 3))
    grads = np.empty((pts.shape[0], n * n, 3, 3)) if gradients else None
    args = (lights._handle, pts, n, coeffs, grads)
    kwargs = dict(threads=int(threads or 0), isa=isa)
    if pts.shape[0] * lights.light_count < INTERRUPTIBLE_PAIRS:
        _native.call("eval", *args, job=job, **kwargs)
    else:
        # on a helper thread: Ctrl-C cancels the native work (see _native.call_interruptibly)
        _native.call_interruptibly("eval", *args, job=job if job is not None else _native.new_job(), **kwargs)
    env = lights.environment
    if env is not None:   # the same incident radiance everywhere, no gradient
        k = min(n * n, len(env))
        coeffs[:, :k] += env[None, :k]
    return (coeffs, grads) if gradients else coeffs


