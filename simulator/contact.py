"""A flat stiff surface: the environment the tip pushes into and slides along.

Normal force F_n = max(0, k·δ + c·δ̇) for penetration δ > 0 (n points out of the
surface), tangential friction F_t = −μ·F_n·v_t/√(|v_t|² + v_ε²) (smoothed
Coulomb).  The returned force is the force the surface applies *to the tool*, at
the tip point, in world axes; its moment about the tip point is zero.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


class FlatWall:
    def __init__(self, point_m: NDArray[np.float64], normal: NDArray[np.float64], stiffness_n_per_m: float, damping_n_s_per_m: float, friction_coefficient: float, slip_velocity_m_s: float) -> None:
        n = np.asarray(normal, dtype=float)
        self.normal = n / np.linalg.norm(n)
        self.point = np.asarray(point_m, dtype=float)
        self.k = float(stiffness_n_per_m)
        self.c = float(damping_n_s_per_m)
        self.mu = float(friction_coefficient)
        self.v_eps = float(slip_velocity_m_s)
        self.force_n = np.zeros(3)

    def force(self, tip_pos_m: NDArray[np.float64], tip_vel_m_s: NDArray[np.float64]) -> NDArray[np.float64]:
        n = self.normal
        depth = -float(np.dot(tip_pos_m - self.point, n))
        f = self.force_n
        if depth <= 0.0:
            f[:] = 0.0
            return f
        vn = float(np.dot(tip_vel_m_s, n))
        fn = max(0.0, self.k * depth - self.c * vn)
        vt = tip_vel_m_s - vn * n
        speed = math.sqrt(float(np.dot(vt, vt)) + self.v_eps * self.v_eps)
        f[:] = fn * n - (self.mu * fn / speed) * vt
        return f
