"""The bake's options, written once: the sidebar panel (blender/properties.py) and the batch
command (batch.py) are both built from ``OPTIONS``, so every option exists on both paths with
one name, one default, one range and one help text, and ``BakeSettings`` is what one bake runs
with, however it was asked for.

Names: an option ``grid_detail`` is the panel's ``Scene.shgrad.grid_detail`` and the command
line's ``--grid-detail``. The order is the one option with an "automatic" value: None on the
command line (no ``--order``), ``order_mode = 'AUTO'`` in the panel.

Options that only make sense on one path stay there and say why: the viewport's Show Preview,
Live Update and Re-bake on Geometry Change follow an interactive session; the batch command's
--frames, --cycles, --resolution-percentage, --preview-samples and --quiet shape files written
by a run nobody watches.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

from .errors import InvalidInputError
from .sh import MAX_ORDER


@dataclass(frozen=True)
class Option:
    """One bake option. lo/hi bound it inclusively (None: any finite value); soft_lo/soft_hi are
    the panel slider's range; fixed_default is the order's value when it is not automatic."""
    name: str
    label: str
    kind: type
    default: object
    help: str
    lo: float | None = None
    hi: float | None = None
    soft_lo: float | None = None
    soft_hi: float | None = None
    precision: int = 3
    fixed_default: int | None = None

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    def check(self, value):
        """`value` converted to the option's kind; InvalidInputError naming the option (as both
        paths spell it) when it is not a value of that kind inside the range."""
        what = f"{self.label} ({self.flag})"
        if value is None:
            if self.fixed_default is not None:
                return None            # the automatic order
            raise InvalidInputError(f"{what} needs a value")
        if self.kind is bool:
            if not isinstance(value, (bool, int)) or value not in (0, 1):
                raise InvalidInputError(f"{what} must be on or off, got {value!r}")
            return bool(value)
        try:
            v = self.kind(value)
        except (TypeError, ValueError):
            raise InvalidInputError(f"{what} must be a number, got {value!r}") from None
        if self.kind is int and v != value:
            raise InvalidInputError(f"{what} must be a whole number, got {value!r}")
        if not math.isfinite(v) or (self.lo is not None and v < self.lo) or (self.hi is not None and v > self.hi):
            bounds = f"{self.lo:g}..{self.hi:g}" if self.lo is not None else "finite"
            raise InvalidInputError(f"{what} must be {bounds}, got {value!r}")
        return v


OPTIONS = (
    Option("order", "Bands", int, None, "SH bands N (N x N coefficients); automatic: the plan chooses the fewest "
           "that meet the tolerance", 1, MAX_ORDER, fixed_default=3),
    Option("tolerance", "Tolerance", float, 0.01, "relative RMS radiance error the plan aims at",
           1e-4, 0.5, precision=4),
    Option("grid_detail", "Grid Detail", int, 64, "most grid nodes along any axis (finer grids cost memory "
           "and bake time)", 4, 256),
    Option("shadows", "Shadows", bool, False,
           "shadowed diffuse transfer: occlusion rays from every receiver vertex against the receivers' "
           "triangles, ending at the lights as Cycles' shadow rays do (emissive faces hide the lights behind "
           "them); the plan picks the ray count from the tolerance. Off by default: the first bake traces "
           "about 256 rays per vertex (18-55 s per million vertices on two cores, by scene) and holds "
           "2 x N x N numbers more per vertex"),
    Option("polygon_tolerance", "Curve Tolerance", float, 1e-3, "disk and ellipse area lights: how far the "
           "polygon standing for the curve may stray from it, as a fraction of its radius", 1e-6, 0.1,
           precision=5),
    Option("exposure", "Exposure", float, 0.0, "exposure of the preview in stops (radiance is scaled by "
           "2^exposure); EXR outputs stay linear", -16.0, 16.0, soft_lo=-8.0, soft_hi=8.0),
)
OPTION = {o.name: o for o in OPTIONS}


@dataclass(frozen=True)
class BakeSettings:
    """What one bake runs with (OPTIONS' values, checked). exposure only scales what is drawn."""
    order: int | None = OPTION["order"].default
    tolerance: float = OPTION["tolerance"].default
    grid_detail: int = OPTION["grid_detail"].default
    shadows: bool = OPTION["shadows"].default
    polygon_tolerance: float = OPTION["polygon_tolerance"].default
    exposure: float = OPTION["exposure"].default

    def __post_init__(self):
        for f in fields(self):
            object.__setattr__(self, f.name, OPTION[f.name].check(getattr(self, f.name)))

    @classmethod
    def from_values(cls, values: dict) -> "BakeSettings":
        """From a mapping of option names (missing ones take their defaults; others are ignored)."""
        return cls(**{o.name: values[o.name] for o in OPTIONS if o.name in values})

