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
from proprio.estimator.tare import friction_bands_nm, sliding_from_counts, tare_offset_nm
from proprio.estimator.uncertainty import WrenchUncertainty
from proprio.estimator.wrench import WrenchFrame, WrenchMap


class EstimationStage:
    """:param warmup_s: outputs carry WARMING_UP until the estimator has run this long.
    :param max_force_n, max_torque_nm: an estimated tip force (torque) whose norm exceeds this is
        a diverged estimate, not a measurement: flagged NUMERIC_FAULT and the estimator reset.
    :param frame: the frame the published wrench is expressed in (``estimator.wrench.frame``);
        None: the tip origin in world axes.
    :param tare_stuck_band_nm, tare_sliding_band_nm: per joint, the friction a tare leaves alone
        on a joint that stuck (slid) over its window (N·m; :mod:`estimator.tare`); None: 0, the
        plain tare that removes everything.
    :param tare_sliding_speed_rad_s: per joint, the speed from which a sample counts as sliding
        (rad/s); None: never sliding.
    :param uncertainty: the per-axis standard uncertainty of every sample
        (:mod:`estimator.uncertainty`); None: not estimated (σ = +inf).

    :attr tau_ext_nm: τ̂ext minus the tare's joint offset :attr:`tare_joint_nm` (N·m).
    :attr wrench: the (tared) wrench at the tip origin in world axes, what the benchmarks and
        teleop use; :attr wrench_out: the same in ``frame``, what is published (the same array
        when ``frame`` is world-aligned).  The tare is taken on τ̂ext, before the wrench map;
        :attr:`tare_wrench` is its offset as a wrench at the pose it was taken (informational);
        :attr:`last_tare` says per joint what the last tare saw and removed.  The divergence
        bounds are taken on :attr:`wrench`.
    :attr wrench_std, wrench_std_out: σ per axis of :attr:`wrench` and of :attr:`wrench_out`
        (N, N·m); +inf when not estimated or after a numeric fault."""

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
        tare_stuck_band_nm: NDArray[np.float64] | None = None,
        tare_sliding_band_nm: NDArray[np.float64] | None = None,
        tare_sliding_speed_rad_s: NDArray[np.float64] | None = None,
        uncertainty: WrenchUncertainty | None = None,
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
        self.tare_joint_nm = np.zeros(n)
        self.tare_wrench = np.zeros(6)
        self.tared = False
        self.last_tare: dict[str, list[float] | list[bool]] | None = None
        self.tare_stuck_band_nm = np.zeros(n) if tare_stuck_band_nm is None else np.broadcast_to(np.asarray(tare_stuck_band_nm, dtype=float), (n,)).copy()
        self.tare_sliding_band_nm = np.zeros(n) if tare_sliding_band_nm is None else np.broadcast_to(np.asarray(tare_sliding_band_nm, dtype=float), (n,)).copy()
        speed = np.full(n, np.inf) if tare_sliding_speed_rad_s is None else np.broadcast_to(np.asarray(tare_sliding_speed_rad_s, dtype=float), (n,))
        self.tare_sliding_speed_rad_s = np.array(speed, dtype=float)
        self.uncertainty = uncertainty
        self._std_none = np.full(6, np.inf)
        self.wrench_std = uncertainty.std_world if uncertainty is not None else self._std_none
        self.wrench_std_out = uncertainty.std_out if uncertainty is not None else self._std_none
        self.run_time_s = 0.0
        self.numeric_faults = 0  # NaN/inf steps and diverged estimates, both reset the estimator
        self.divergences = 0  # of which: a finite estimate beyond the bounds
        self._max_force2 = float(max_force_n) ** 2
        self._max_torque2 = float(max_torque_nm) ** 2
        self._tare_left = 0  # cycles still to average for a pending tare
        self._tare_n = 0
        self._tare_sum = np.zeros(n)  # Σ tared τ̂ext over the window (N·m)
        self._tare_moving = np.zeros(n)  # samples of the window in which each joint slid
        self._abs_dq = np.zeros(n)
        self._moving_now = np.zeros(n, dtype=bool)

    def reset(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64]) -> None:
        self.estimator.reset(q_rad, dq_rad_s)
        if self.uncertainty is not None:
            self.uncertainty.reset()
        self.run_time_s = 0.0

    def tare(self, average_cycles: int = 1) -> None:
        """Zero the estimate at the current pose, as one zeroes a force sensor, without taking
        stiction for an offset: over the next ``average_cycles`` steps (at least one) the tared
        τ̂ext is averaged and each joint's friction state observed; at the window's end the
        part of each joint's mean that its friction band cannot explain joins
        :attr:`tare_joint_nm` (:func:`estimator.tare.tare_offset_nm`).  Averaging keeps the
        estimator's noise out of the offset."""
        self._tare_sum[:] = 0.0
        self._tare_moving[:] = 0.0
        self._tare_n = 0
        self._tare_left = max(1, int(average_cycles))

    @property
    def tare_pending(self) -> bool:
        return self._tare_left > 0

    def clear_tare(self) -> None:
        self.tare_joint_nm[:] = 0.0
        self.tare_wrench[:] = 0.0
        self.tared = False
        self._tare_left = 0

    def _finish_tare(self, q_rad: NDArray[np.float64]) -> None:
        """The window is complete: move the unexplained part of the mean into the offset; report
        what was seen. Runs once per tare (allocates)."""
        n = max(1, self._tare_n)
        mean = self._tare_sum / n
        sliding = sliding_from_counts(self._tare_moving, n)
        band = friction_bands_nm(sliding, self.tare_stuck_band_nm, self.tare_sliding_band_nm)
        removed = tare_offset_nm(mean, band)
        self.tare_joint_nm += removed
        self.tau_ext_nm -= removed
        self.tared = True
        self.last_tare = {
            "mean_residual_nm": [float(x) for x in mean],
            "band_nm": [float(x) for x in band],
            "sliding": [bool(x) for x in sliding],
            "removed_nm": [float(x) for x in removed],
        }
        if self.wrench_map.update(q_rad, self.tare_joint_nm):  # the offset as a wrench here (informational)
            self.tare_wrench[:] = self.wrench_map.wrench
        else:
            self.tare_wrench[:] = 0.0

    def step(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64], tau_m_nm: NDArray[np.float64], dt_s: float) -> int:
        """One estimation step; returns flags (NUMERIC_FAULT, ILL_CONDITIONED, WARMING_UP, TARED)."""
        flags = 0
        ok = all_finite(q_rad) and all_finite(dq_rad_s) and all_finite(tau_m_nm)
        ok = ok and self.estimator.update(q_rad, dq_rad_s, tau_m_nm, dt_s)
        if ok:
            np.subtract(self.estimator.tau_ext_nm, self.tare_joint_nm, out=self.tau_ext_nm)
            if self._tare_left > 0:
                self._tare_sum += self.tau_ext_nm
                np.abs(dq_rad_s, out=self._abs_dq)
                np.greater_equal(self._abs_dq, self.tare_sliding_speed_rad_s, out=self._moving_now)
                np.add(self._tare_moving, self._moving_now, out=self._tare_moving)
                self._tare_n += 1
                self._tare_left -= 1
                if self._tare_left == 0:
                    self._finish_tare(q_rad)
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
            self.wrench_std[:] = np.inf
            self.wrench_std_out[:] = np.inf
            if np.isfinite(q_rad).all() and np.isfinite(dq_rad_s).all():
                self.reset(q_rad, dq_rad_s)
            else:
                self.run_time_s = 0.0
            return NUMERIC_FAULT_BIT | WARMING_UP_BIT
        self.wrench[:] = self.wrench_map.wrench
        if self.frame is not None:
            self.frame.express(q_rad, self.wrench, self.wrench_out)
        if self.uncertainty is not None:
            self.uncertainty.update(q_rad, dq_rad_s, tau_m_nm, self.tau_ext_nm, dt_s)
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
