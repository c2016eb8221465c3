"""Small numeric helpers for the per-cycle code, where numpy's per-call overhead on
6-element arrays (~1 µs for ``np.isfinite(x).all()``) is most of the cost."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def all_finite(x: NDArray[np.float64]) -> bool:
    """True if no element of the 1-D array ``x`` is NaN or ±inf (~0.3 µs for 6 elements).

    The sum of Python floats is NaN or inf if any element is; it can also overflow to inf
    for huge finite elements, and only then is the exact elementwise test run."""
    return math.isfinite(sum(x.tolist())) or bool(np.isfinite(x).all())
