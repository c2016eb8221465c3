"""The estimator's friction model: Coulomb with a smooth sign, plus viscous, plus a constant.

τf = Fc·tanh(q̇ / v_s) + Fv·q̇ + τ0  (N·m), linear in (Fc, Fv, τ0) so it can be
identified with the rest.  The tanh avoids chatter at rest; at rest the friction
part is 0, because friction at rest is unobservable from joint signals.

τ0 is the torque a joint's signal reads that no motion and no load explains, the same
at rest and in motion: a drive's current-sensor zero offset times its torque
constant, a constant preload.  The identification fits it (a column of ones per
joint); 0 where nothing identified it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


class CoulombViscous:
    def __init__(
        self,
        coulomb_nm: NDArray[np.float64],
        viscous_nm_s_per_rad: NDArray[np.float64],
        smooth_velocity_rad_s: NDArray[np.float64],
        offset_nm: NDArray[np.float64] | None = None,
    ) -> None:
        """:param offset_nm: τ0 per joint (N·m); None: zero."""
        self.fc = np.asarray(coulomb_nm, dtype=float).copy()
        self.fv = np.asarray(viscous_nm_s_per_rad, dtype=float).copy()
        self.inv_vs = 1.0 / np.asarray(smooth_velocity_rad_s, dtype=float)
        self.offset = np.zeros_like(self.fc) if offset_nm is None else np.broadcast_to(np.asarray(offset_nm, dtype=float), self.fc.shape).copy()
        self._has_offset = bool(np.any(self.offset != 0.0))
        self._tmp = np.zeros_like(self.fc)

    def torque_nm(self, dq_rad_s: NDArray[np.float64], out: NDArray[np.float64]) -> NDArray[np.float64]:
        """Write τf(q̇) into ``out`` and return it."""
        np.multiply(dq_rad_s, self.inv_vs, out=self._tmp)
        np.tanh(self._tmp, out=self._tmp)
        np.multiply(self._tmp, self.fc, out=out)
        out += self.fv * dq_rad_s
        if self._has_offset:
            out += self.offset
        return out
