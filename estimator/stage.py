"""The estimation stage: (q, q̇, τm, dt) → τ̂ext → tip wrench, with quality flags.

The same object runs inside the daemon's cycle and in ``proprio estimate``
(fed from Zenoh), and offline on recorded or simulated data.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from proprio.estimator.base import Estimator
from proprio.estimator.model import RobotModel
from proprio.estimator.numeric import all_finite
from proprio.estimator.quality import ILL_CONDITIONED_BIT, NUMERIC_FAULT_BIT, TARED_BIT, WARMING_UP_BIT
from proprio.estimator.wrench import WrenchFrame, WrenchMap


class EstimationStage:
    """:param warmup_s: outputs carry WARMING_UP until the estimator has run this long.
    :param max_force_n, max_torque_nm: an estimated tip force (torque) whose norm exceeds this is
        a diverged estimate, not a measurement: flagged NUMERIC_FAULT and the estimator reset.
    :param frame: the frame the published wrench is expressed in (``estimator.wrench.frame``);
        None: the tip origin in world axes.

    :attr wrench: the (tared) wrench at the tip origin in world axes, what the benchmarks and
        teleop use; :attr wrench_out: the same in ``frame``, what is published (the same array
        when ``frame`` is world-aligned).  The tare and the divergence bounds are taken on
        :attr:`wrench`."""

    def __init__(
        self,
        robot: RobotModel,
        estimator: Estimator,
        wrench_map: WrenchMap,
        max_condition: float,
        warmup_s: float,
        max_force_n: float = float("inf"),
        max_torque_nm: float = float("inf"),
        frame: WrenchFrame | None = None,
    ) -> None:
        self.robot = robot
        self.estimator = estimator
        self.wrench_map = wrench_map
        self.max_condition = float(max_condition)
        self.warmup_s = float(warmup_s)
        n = robot.nv
        self.tau_ext_nm = np.zeros(n)
        self.wrench = np.zeros(6)
        self.frame = None if frame is None or frame.identity else frame
        self.wrench_out = self.wrench if self.frame is None else np.zeros(6)
        self.tare_wrench = np.zeros(6)
        self.tared = False
        self.run_time_s = 0.0
        self.numeric_faults = 0  # NaN/inf steps and diverged estimates, both reset the estimator
        self.divergences = 0  # of which: a finite estimate beyond the bounds
        self._max_force2 = float(max_force_n) ** 2
        self._max_torque2 = float(max_torque_nm) ** 2
        self._tare_left = 0  # cycles still to average for a pending tare
        self._tare_n = 0
        self._tare_sum = np.zeros(6)

    def reset(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64]) -> None:
        self.estimator.reset(q_rad, dq_rad_s)
        self.run_time_s = 0.0

    def tare(self, average_cycles: int = 1) -> None:
        """Zero the wrench at the current pose, as one zeroes a force sensor: the mean
        estimate over the next ``average_cycles`` cycles (1 = the present value) is
        subtracted from then on.  Averaging keeps the estimator's noise out of the offset."""
        if average_cycles <= 1:
            self.tare_wrench[:] += self.wrench
            self.tared = True
            return
        self._tare_sum[:] = 0.0
        self._tare_n = 0
        self._tare_left = int(average_cycles)

    @property
    def tare_pending(self) -> bool:
        return self._tare_left > 0

    def clear_tare(self) -> None:
        self.tare_wrench[:] = 0.0
        self.tared = False
        self._tare_left = 0

    def step(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64], tau_m_nm: NDArray[np.float64], dt_s: float) -> int:
        """One estimation step; returns flags (NUMERIC_FAULT, ILL_CONDITIONED, WARMING_UP, TARED)."""
        flags = 0
        ok = all_finite(q_rad) and all_finite(dq_rad_s) and all_finite(tau_m_nm)
        ok = ok and self.estimator.update(q_rad, dq_rad_s, tau_m_nm, dt_s)
        if ok:
            self.tau_ext_nm[:] = self.estimator.tau_ext_nm
            ok = self.wrench_map.update(q_rad, self.tau_ext_nm)
        if ok:
            w0, w1, w2, w3, w4, w5 = self.wrench_map.wrench.tolist()
            f2 = w0 * w0 + w1 * w1 + w2 * w2
            t2 = w3 * w3 + w4 * w4 + w5 * w5
            if f2 > self._max_force2 or t2 > self._max_torque2:
                self.divergences += 1
                ok = False
        if not ok:
            self.numeric_faults += 1
            self.tau_ext_nm[:] = 0.0
            self.wrench[:] = 0.0
            self.wrench_out[:] = 0.0
            if np.isfinite(q_rad).all() and np.isfinite(dq_rad_s).all():
                self.reset(q_rad, dq_rad_s)
            else:
                self.run_time_s = 0.0
            return NUMERIC_FAULT_BIT | WARMING_UP_BIT
        np.subtract(self.wrench_map.wrench, self.tare_wrench, out=self.wrench)
        if self._tare_left > 0:
            self._tare_sum += self.wrench
            self._tare_n += 1
            self._tare_left -= 1
            if self._tare_left == 0:
                self.tare_wrench += self._tare_sum / self._tare_n
                self.tared = True
        if self.frame is not None:
            self.frame.express(q_rad, self.wrench, self.wrench_out)
        if self.wrench_map.condition > self.max_condition:
            flags |= ILL_CONDITIONED_BIT
        self.run_time_s += dt_s
        if self.run_time_s < self.warmup_s:
            flags |= WARMING_UP_BIT
        if self.tared:
            flags |= TARED_BIT
        return flags

    @property
    def condition(self) -> float:
        return self.wrench_map.condition
