"""shgrad's bpy-free core: numpy and the compiled kernel only.

Importable and testable without Blender; never imports bpy, gpu, mathutils,
moderngl or OpenImageIO (DESIGN.md, "Rooms").
"""
from __future__ import annotations

import numpy as np

from . import _native
from .errors import Cancelled, InvalidInputError, InvalidTypeError, NativeModuleMissing, ShgradError
from .grid import SHGrid
from .lights import LightSet, Spheres
from .plan import BakePlan, PlanRefused
from .planner import plan_scene
from .receivers import Receivers
from .sh import MAX_ORDER, sh_eval


def available_isas() -> list[str]:
    """SIMD paths this CPU can run, e.g. ['scalar', 'avx2', 'avx512']."""
    return _native.available_isas()


def default_isa() -> str:
    """The SIMD path used when none is asked for (SHGRAD_ISA can force one)."""
    return _native.default_isa()


def native_version() -> str:
    return _native.version()


def new_job():
    """A progress counter / cancel flag for sh_eval(..., job=...): job.progress, job.total, job.cancel()."""
    return _native.new_job()


def lobe_directions() -> np.ndarray:
    """The kernel's nested zonal lobe directions (31, 3); band l uses the first 2l+1."""
    return np.array(_native.call("lobe_directions"), dtype=np.float64).reshape(-1, 3)


def zh2sh_matrix(band: int) -> np.ndarray:
    """The kernel's A_l = (2l+1)/(4 pi) inv(M_l), shape (2l+1, 2l+1), rows = m+l, columns = lobes."""
    w = 2 * int(band) + 1
    return np.array(_native.call("zh2sh_matrix", int(band)), dtype=np.float64).reshape(w, w)


__all__ = [
    "LightSet", "Spheres", "SHGrid", "sh_eval", "plan_scene", "BakePlan", "Receivers", "PlanRefused", "MAX_ORDER", "available_isas", "default_isa", "native_version", "new_job",
    "lobe_directions", "zh2sh_matrix",
    "ShgradError", "InvalidInputError", "InvalidTypeError", "Cancelled", "NativeModuleMissing",
]
