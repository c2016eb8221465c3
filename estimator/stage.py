"""The estimation stage: (q, q̇, τm, dt) → τ̂ext → tip wrench, with quality flags.

The same object runs inside the daemon's cycle and in ``proprio estimate``
(fed from Zenoh), and offline on recorded or simulated data.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from estimator.base import Estimator
from estimator.model import RobotModel
from estimator.quality import Flags
from estimator.wrench import WrenchMap


class EstimationStage:
    """:param warmup_s: outputs carry WARMING_UP until the estimator has run this long."""

    def __init__(self, robot: RobotModel, estimator: Estimator, wrench_map: WrenchMap, max_condition: float, warmup_s: float) -> None:
        self.robot = robot
        self.estimator = estimator
        self.wrench_map = wrench_map
        self.max_condition = float(max_condition)
        self.warmup_s = float(warmup_s)
        n = robot.nv
        self.tau_ext_nm = np.zeros(n)
        self.wrench = np.zeros(6)
        self.tare_wrench = np.zeros(6)
        self.tared = False
        self.run_time_s = 0.0
        self.numeric_faults = 0

    def reset(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64]) -> None:
        self.estimator.reset(q_rad, dq_rad_s)
        self.run_time_s = 0.0

    def tare(self) -> None:
        """Zero the wrench at the current pose: subtract the present estimate from now on."""
        self.tare_wrench[:] += self.wrench
        self.tared = True

    def clear_tare(self) -> None:
        self.tare_wrench[:] = 0.0
        self.tared = False

    def step(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64], tau_m_nm: NDArray[np.float64], dt_s: float) -> int:
        """One estimation step; returns flags (NUMERIC_FAULT, ILL_CONDITIONED, WARMING_UP, TARED)."""
        flags = 0
        ok = bool(np.isfinite(q_rad).all() and np.isfinite(dq_rad_s).all() and np.isfinite(tau_m_nm).all())
        ok = ok and self.estimator.update(q_rad, dq_rad_s, tau_m_nm, dt_s)
        if ok:
            self.tau_ext_nm[:] = self.estimator.tau_ext_nm
            ok = self.wrench_map.update(q_rad, self.tau_ext_nm)
        if not ok:
            self.numeric_faults += 1
            self.tau_ext_nm[:] = 0.0
            self.wrench[:] = 0.0
            if np.isfinite(q_rad).all() and np.isfinite(dq_rad_s).all():
                self.reset(q_rad, dq_rad_s)
            else:
                self.run_time_s = 0.0
            return int(Flags.NUMERIC_FAULT | Flags.WARMING_UP)
        np.subtract(self.wrench_map.wrench, self.tare_wrench, out=self.wrench)
        if self.wrench_map.condition > self.max_condition:
            flags |= Flags.ILL_CONDITIONED
        self.run_time_s += dt_s
        if self.run_time_s < self.warmup_s:
            flags |= Flags.WARMING_UP
        if self.tared:
            flags |= Flags.TARED
        return int(flags)

    @property
    def condition(self) -> float:
        return self.wrench_map.condition
