"""The estimator's friction model: Coulomb with a smooth sign, plus viscous.

τf = Fc·tanh(q̇ / v_s) + Fv·q̇  (N·m), linear in (Fc, Fv) so it can be identified
with the rest.  The tanh avoids chatter at rest; at rest it is 0, because
friction at rest is unobservable from joint signals.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


class CoulombViscous:
    def __init__(self, coulomb_nm: NDArray[np.float64], viscous_nm_s_per_rad: NDArray[np.float64], smooth_velocity_rad_s: NDArray[np.float64]) -> None:
        self.fc = np.asarray(coulomb_nm, dtype=float).copy()
        self.fv = np.asarray(viscous_nm_s_per_rad, dtype=float).copy()
        self.inv_vs = 1.0 / np.asarray(smooth_velocity_rad_s, dtype=float)
        self._tmp = np.zeros_like(self.fc)

    def torque_nm(self, dq_rad_s: NDArray[np.float64], out: NDArray[np.float64]) -> NDArray[np.float64]:
        """Write τf(q̇) into ``out`` and return it."""
        np.multiply(dq_rad_s, self.inv_vs, out=self._tmp)
        np.tanh(self._tmp, out=self._tmp)
        np.multiply(self._tmp, self.fc, out=out)
        out += self.fv * dq_rad_s
        return out
