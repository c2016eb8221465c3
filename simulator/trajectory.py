"""Scripted tip trajectory: minimum-jerk segments through timed waypoints, optionally looping."""

from __future__ import annotations

import bisect
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray


class WaypointTrajectory:
    """:param start_position_m: tip position at t = 0 (the first segment starts there)."""

    def __init__(
        self, start_position_m: NDArray[np.float64], times_s: Sequence[float], positions_m: Sequence[Sequence[float]], loop: bool, loop_from_index: int
    ) -> None:
        self.times = np.concatenate([[0.0], np.asarray(times_s, dtype=float)])
        self.points = np.vstack([np.asarray(start_position_m, dtype=float)[None, :], np.asarray(positions_m, dtype=float)])
        self.loop = loop
        self.loop_start = float(self.times[loop_from_index + 1])
        self.loop_period = float(self.times[-1] - self.loop_start)
        if loop and self.loop_period <= 0.0:
            self.loop = False
        self._times = self.times.tolist()
        self._steps = np.diff(self.points, axis=0)  # p1 − p0 of each segment (m)

    def sample(self, t_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(position m, velocity m/s) at time ``t_s``."""
        t_end = self.times[-1]
        if t_s >= t_end:
            if not self.loop:
                return self.points[-1].copy(), np.zeros(3)
            t_s = self.loop_start + (t_s - t_end) % self.loop_period
        times = self._times
        i = bisect.bisect_right(times, t_s) - 1
        i = min(max(i, 0), len(times) - 2)
        t0, t1 = times[i], times[i + 1]
        step = self._steps[i]
        T = t1 - t0
        s = (t_s - t0) / T
        s = min(max(s, 0.0), 1.0)
        blend = 10 * s**3 - 15 * s**4 + 6 * s**5
        dblend = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        return self.points[i] + step * blend, step * dblend
