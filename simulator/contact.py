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
    def __init__(
        self,
        point_m: NDArray[np.float64],
        normal: NDArray[np.float64],
        stiffness_n_per_m: float,
        damping_n_s_per_m: float,
        friction_coefficient: float,
        slip_velocity_m_s: float,
    ) -> None:
        n = np.asarray(normal, dtype=float)
        self.normal = n / np.linalg.norm(n)
        self.point = np.asarray(point_m, dtype=float)
        self.k = float(stiffness_n_per_m)
        self.c = float(damping_n_s_per_m)
        self.mu = float(friction_coefficient)
        self.v_eps = float(slip_velocity_m_s)
        self.force_n = np.zeros(3)
        self._n = tuple(self.normal.tolist())
        self._c = tuple(self.point.tolist())

    def force(self, tip_pos_m: NDArray[np.float64], tip_vel_m_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """The force on the tool (N, world axes) at tip position ``tip_pos_m`` (m) and velocity
        ``tip_vel_m_s`` (m/s); on Python floats (numpy's per-call cost dominates on 3-vectors)."""
        nx, ny, nz = self._n
        px, py, pz = tip_pos_m.tolist()
        cx, cy, cz = self._c
        depth = -((px - cx) * nx + (py - cy) * ny + (pz - cz) * nz)
        f = self.force_n
        if depth <= 0.0:
            f[:] = 0.0
            return f
        vx, vy, vz = tip_vel_m_s.tolist()
        vn = vx * nx + vy * ny + vz * nz
        fn = max(0.0, self.k * depth - self.c * vn)
        tx, ty, tz = vx - vn * nx, vy - vn * ny, vz - vn * nz
        c = self.mu * fn / math.sqrt(tx * tx + ty * ty + tz * tz + self.v_eps * self.v_eps)
        f[:] = (fn * nx - c * tx, fn * ny - c * ty, fn * nz - c * tz)
        return f
