"""Causal Savitzky-Golay differentiation of sampled joint positions.

scipy's ``savgol_coeffs`` with ``pos = window - 1`` gives the derivative of the
local polynomial fit evaluated at the newest sample: causal (no look-ahead), at
the cost of more noise than the centred filter.  Delay is roughly
(window - 1) / 2 samples for the centred fit and close to zero at the newest
sample for a polynomial that fits the motion.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_coeffs


def causal_sg_coefficients(window: int, polyorder: int, deriv: int, sample_period_s: float) -> NDArray[np.float64]:
    """Coefficients c (oldest → newest) such that ``history @ c`` is the ``deriv``-th derivative at the newest sample."""
    if polyorder >= window:
        raise ValueError(f"polyorder ({polyorder}) must be smaller than the window ({window})")
    if deriv > polyorder:
        raise ValueError(f"derivative order {deriv} needs polyorder >= {deriv}")
    c = savgol_coeffs(window, polyorder, deriv=deriv, delta=sample_period_s, pos=window - 1, use="dot")
    return np.ascontiguousarray(c, dtype=float)
