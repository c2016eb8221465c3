"""Generalized momentum observer (De Luca & Mattone, 2005).

With p = H(q)q̇ and Ḣ = C + Cᵀ, the dynamics give ṗ = τm − τf + Cᵀq̇ − g + τext, so

    r(t) = K ( p(t) − p(0) − ∫₀ᵗ (τm − τf + Cᵀq̇ − g + r) ds )

obeys ṙ = K (τext − r): a first-order low-pass of τext with time constant 1/K.
It needs q̇ but neither q̈ nor H⁻¹.  Discretized explicitly (r from the previous
step in the integral); stable for K·dt < 1.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from proprio.estimator import kernels
from proprio.estimator.friction import CoulombViscous
from proprio.estimator.model import RobotModel
from proprio.estimator.numeric import all_finite


class MomentumObserver:
    """:param gain_per_s: observer gain K (1/s), scalar or one per joint.
    :param use_kernels: the step after the dynamics in :mod:`estimator._kernels` (default: where
        built and not disabled, see :mod:`estimator.kernels`)."""

    def __init__(self, robot: RobotModel, friction: CoulombViscous, gain_per_s: float | NDArray[np.float64], use_kernels: bool | None = None) -> None:
        self.robot = robot
        self.data = robot.new_data()
        self.friction = friction
        n = robot.nv
        self.k = np.broadcast_to(np.asarray(gain_per_s, dtype=float), (n,)).copy()
        self.tau_ext_nm = np.zeros(n)
        self._p0 = np.zeros(n)
        self._integral = np.zeros(n)
        self._tau_f = np.zeros(n)
        self._beta = np.zeros(n)
        self._p = np.zeros(n)
        self._zero = np.zeros(n)
        self._g = np.zeros(n)
        self._started = False
        self._kernel = None
        if (kernels.enabled() if use_kernels is None else use_kernels) and kernels.kernels is not None:
            f = friction
            self._kernel = kernels.kernels.MomentumKernel(
                self.k.tolist(), f.fc.tolist(), f.fv.tolist(), f.inv_vs.tolist(), f.offset.tolist(), self._integral, self._p0, self.tau_ext_nm
            )

    @property
    def compiled(self) -> bool:
        """True if the compiled kernel (:mod:`estimator.kernels`) does this object's arithmetic."""
        return self._kernel is not None

    def reset(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64]) -> None:
        self._momentum(q_rad, dq_rad_s, self._p0)
        self._integral[:] = 0.0
        self.tau_ext_nm[:] = 0.0
        self._started = True

    def _momentum(self, q: NDArray[np.float64], dq: NDArray[np.float64], out: NDArray[np.float64], g: NDArray[np.float64] | None = None) -> None:
        """p = H(q)q̇, as rnea(q, 0, q̇) − g(q): no dependence on how crba fills H's lower triangle.
        ``g``: g(q) if already computed at this q."""
        out[:] = self.robot.rnea(self.data, q, self._zero, dq)
        out -= self.robot.gravity(self.data, q) if g is None else g

    def update(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64], tau_m_nm: NDArray[np.float64], dt_s: float) -> bool:
        if not self._started:
            self.reset(q_rad, dq_rad_s)
            return True
        robot, data = self.robot, self.data
        c = robot.coriolis(data, q_rad, dq_rad_s)
        kernel = self._kernel
        if kernel is not None:  # the same step, after the dynamics, in one call
            g = robot.gravity(data, q_rad)
            return kernel.update(c, g, robot.rnea(data, q_rad, self._zero, dq_rad_s), tau_m_nm, dq_rad_s, dt_s)
        g = self._g
        g[:] = robot.gravity(data, q_rad)  # a copy: the rnea below may reuse Pinocchio's buffers
        np.dot(c.T, dq_rad_s, out=self._beta)  # Cᵀq̇
        self._beta -= g  # Cᵀq̇ − g
        self.friction.torque_nm(dq_rad_s, self._tau_f)
        # ∫ (τm − τf + Cᵀq̇ − g + r) dt
        self._integral += (tau_m_nm - self._tau_f + self._beta + self.tau_ext_nm) * dt_s
        self._momentum(q_rad, dq_rad_s, self._p, g)
        np.subtract(self._p, self._p0, out=self.tau_ext_nm)
        self.tau_ext_nm -= self._integral
        self.tau_ext_nm *= self.k
        return all_finite(self.tau_ext_nm)
