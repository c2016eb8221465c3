"""Direct evaluation of the dynamics equation (the seed's first estimator).

    τ̂ext = H(q)q̈ + C(q,q̇)q̇ + g(q) + τf(q̇) − τm

with q̇ and q̈ from a causal Savitzky-Golay differentiator of the encoder
positions (its own window and order: acceleration needs a longer window than the
velocity the rest of the pipeline uses), then an optional first-order low-pass
against the noise that double differentiation amplifies.  Simple and
memoryless, but the noisiest and, through the filter, the slowest.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from proprio.estimator.differentiation import causal_sg_coefficients
from proprio.estimator.friction import CoulombViscous
from proprio.estimator.model import RobotModel


class DirectEstimator:
    """:param window, polyorder: Savitzky-Golay window (samples) and order for q̇ and q̈.
    :param sample_period_s: period of the positions handed to ``update`` (the cycle period).
    :param lowpass_hz: cut-off of the output's first-order low-pass (0 = none)."""

    def __init__(self, robot: RobotModel, friction: CoulombViscous, window: int, polyorder: int, sample_period_s: float, lowpass_hz: float) -> None:
        self.robot = robot
        self.data = robot.new_data()
        self.friction = friction
        n = robot.nv
        self.c1 = causal_sg_coefficients(window, polyorder, 1, sample_period_s)
        self.c2 = causal_sg_coefficients(window, polyorder, 2, sample_period_s)
        self.hist = np.zeros((n, window))
        self.dq = np.zeros(n)
        self.ddq = np.zeros(n)
        self.lowpass_hz = float(lowpass_hz)
        self.tau_ext_nm = np.zeros(n)
        self._raw = np.zeros(n)
        self._tau_f = np.zeros(n)
        self._started = False

    def reset(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64]) -> None:
        self.hist[:] = q_rad[:, None]
        self.tau_ext_nm[:] = 0.0
        self._started = True

    def update(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64], tau_m_nm: NDArray[np.float64], dt_s: float) -> bool:
        if not self._started:
            self.reset(q_rad, dq_rad_s)
        h = self.hist
        h[:, :-1] = h[:, 1:]
        h[:, -1] = q_rad
        np.dot(h, self.c1, out=self.dq)
        np.dot(h, self.c2, out=self.ddq)
        self._raw[:] = self.robot.rnea(self.data, q_rad, self.dq, self.ddq)
        self._raw += self.friction.torque_nm(self.dq, self._tau_f)
        self._raw -= tau_m_nm
        if self.lowpass_hz > 0.0:
            a = 1.0 - np.exp(-2.0 * np.pi * self.lowpass_hz * dt_s)
            self.tau_ext_nm += a * (self._raw - self.tau_ext_nm)
        else:
            self.tau_ext_nm[:] = self._raw
        return bool(np.isfinite(self.tau_ext_nm).all())
