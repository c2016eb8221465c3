"""Raw decoded signals → joint state (q, q̇) and measured joint torque τm.

Calibration q = scale·raw + offset; q̇ from the causal Savitzky-Golay
differentiator over each joint's recent raw positions (sampled at the sensor
period); τm from each joint's actuator model.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from estimator.actuators import Actuator
from estimator.differentiation import causal_sg_coefficients


class JointStateBuilder:
    def __init__(
        self,
        actuators: Sequence[Actuator],
        position_scale: Sequence[float],
        position_offset_rad: Sequence[float],
        velocity_window: int,
        velocity_polyorder: int,
        sample_period_s: float,
    ) -> None:
        n = len(actuators)
        self.actuators = list(actuators)
        self.scale = np.asarray(position_scale, dtype=float)
        self.offset = np.asarray(position_offset_rad, dtype=float)
        self.window = int(velocity_window)
        self.coeffs = causal_sg_coefficients(velocity_window, velocity_polyorder, 1, sample_period_s)
        self.q_rad = np.zeros(n)
        self.dq_rad_s = np.zeros(n)
        self.tau_m_nm = np.zeros(n)

    def update(
        self,
        position_history: NDArray[np.float64],
        p_a_pa: NDArray[np.float64],
        p_b_pa: NDArray[np.float64],
        current_a: NDArray[np.float64],
    ) -> None:
        """``position_history``: (n, ≥window) raw positions, newest last."""
        hist = position_history[:, -self.window :]
        np.multiply(hist[:, -1], self.scale, out=self.q_rad)
        self.q_rad += self.offset
        np.dot(hist, self.coeffs, out=self.dq_rad_s)
        self.dq_rad_s *= self.scale
        # on Python floats (indexing a numpy array yields a numpy scalar, ~10× slower in scalar math)
        self.tau_m_nm[:] = [act.torque_nm(q, pa, pb, cur) for act, q, pa, pb, cur in zip(self.actuators, self.q_rad.tolist(), p_a_pa.tolist(), p_b_pa.tolist(), current_a.tolist())]
