"""State observers on (q, q̇) with the dynamic model: Luenberger, and Luenberger
plus sliding-mode terms (the seed's second and third estimators).

Model: H(q)q̈ + C(q,q̇)q̇ + g(q) + τf(q̇) = τm + τext.  With x1 = q, x2 = q̇ and
x̃1 = x1 − x̂1 (only the position is measured), the observer

    x̂1' = x̂2 + K1 x̃1 + K3 s(x̃1)
    x̂2' = H⁻¹(τm − C q̇ − g − τf(q̇)) + K2 x̃1 + K4 s(x̃1)

has error dynamics x̃1'' + K1 x̃1' + K2 x̃1 + (K3 d/dt + K4) s(x̃1) = H⁻¹ τext.

One deliberate change from the textbook form: the model terms C q̇ and τf(q̇)
are evaluated at the *measured* velocity (the pipeline's causal Savitzky-Golay
q̇), not at x̂2.  At equilibrium x̂2 = −K1 x̃1 − K3 s ≠ 0, and with the stiff
gains force estimation needs (x̃1 ≈ H⁻¹τext/K2), x̂2 settles near 0.5 rad/s in
a 200 N push on the reference arm: friction and Coriolis evaluated there biased
the estimate by ~40 N (measured).  With measured q̇ the fixed point is exact.
At equilibrium H(K2 x̃1 + K4 s(x̃1)) = τext, hence the estimate

    τ̂ext = H(q) (K2 x̃1 + K4 s(x̃1)),

"scaled by the inertia as the derivation gives".  s = sgn for the pure sliding
observer, or sat(x̃1/φ) with a boundary layer φ against chattering; K3 = K4 = 0
is the Luenberger observer.  K1 = 2ζω, K2 = ω² per joint (ω = 2π·bandwidth).
H⁻¹(τ − C x̂2 − g) is Pinocchio's ABA.  Integrated semi-implicitly at the
cycle period (x̂2 first, then x̂1 with the new x̂2).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from proprio.estimator.friction import CoulombViscous
from proprio.estimator.model import RobotModel


class StateObserver:
    """:param bandwidth_hz: observer bandwidth ω/2π of the linear part.
    :param damping_ratio: ζ of the linear error dynamics.
    :param k3_rad_s, k4_rad_s2: sliding gains (0, 0 = Luenberger).
    :param boundary_layer_rad: φ of sat(x̃1/φ); 0 = pure sign."""

    def __init__(
        self,
        robot: RobotModel,
        friction: CoulombViscous,
        bandwidth_hz: float,
        damping_ratio: float = 1.0,
        k3_rad_s: float = 0.0,
        k4_rad_s2: float = 0.0,
        boundary_layer_rad: float = 0.0,
    ) -> None:
        self.robot = robot
        self.data = robot.new_data()
        self.friction = friction
        n = robot.nv
        w = 2.0 * np.pi * float(bandwidth_hz)
        self.k1 = 2.0 * float(damping_ratio) * w
        self.k2 = w * w
        self.k3 = float(k3_rad_s)
        self.k4 = float(k4_rad_s2)
        self.phi = float(boundary_layer_rad)
        self.x1 = np.zeros(n)
        self.x2 = np.zeros(n)
        self.e1 = np.zeros(n)
        self.s = np.zeros(n)
        self.corr = np.zeros(n)
        self.tau_ext_nm = np.zeros(n)
        self._tau = np.zeros(n)
        self._tau_f = np.zeros(n)
        self._started = False

    def reset(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64]) -> None:
        self.x1[:] = q_rad
        self.x2[:] = dq_rad_s
        self.tau_ext_nm[:] = 0.0
        self._started = True

    def _switch(self) -> None:
        if self.k3 == 0.0 and self.k4 == 0.0:
            self.s[:] = 0.0
        elif self.phi > 0.0:
            np.clip(self.e1 / self.phi, -1.0, 1.0, out=self.s)
        else:
            np.sign(self.e1, out=self.s)

    def update(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64], tau_m_nm: NDArray[np.float64], dt_s: float) -> bool:
        if not self._started:
            self.reset(q_rad, dq_rad_s)
            return True
        robot, data = self.robot, self.data
        np.subtract(q_rad, self.x1, out=self.e1)
        self._switch()
        # correction K2 x̃1 + K4 s(x̃1): the observer's acceleration term, and (×H) the estimate
        np.multiply(self.e1, self.k2, out=self.corr)
        self.corr += self.k4 * self.s
        np.subtract(tau_m_nm, self.friction.torque_nm(dq_rad_s, self._tau_f), out=self._tau)
        acc = robot.aba(data, q_rad, dq_rad_s, self._tau)
        self.x2 += (acc + self.corr) * dt_s
        self.x1 += (self.x2 + self.k1 * self.e1 + self.k3 * self.s) * dt_s
        h = robot.crba(data, q_rad)
        np.dot(h, self.corr, out=self.tau_ext_nm)
        return bool(np.isfinite(self.tau_ext_nm).all() and np.isfinite(self.x2).all())
