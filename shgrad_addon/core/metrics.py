"""Error measures shared by the plan's trial bakes, the demo and the reports."""
from __future__ import annotations

import numpy as np


def relative_errors(got, want) -> tuple[float, float]:
    """(RMS, max) of got - want, relative to the RMS and the max magnitude of `want`."""
    err = np.asarray(got) - np.asarray(want)
    rms_ref = float(np.sqrt(np.mean(np.square(want)))) or 1.0
    max_ref = float(np.abs(want).max()) if np.size(want) else 1.0
    return float(np.sqrt(np.mean(err ** 2))) / rms_ref, float(np.abs(err).max()) / (max_ref or 1.0)
