"""The simulated actuators' torque limits: the URDF's effort limits of the configured joints."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from proprio.estimator.model import RobotModel


def actuated_effort_limits(robot: RobotModel) -> NDArray[np.float64]:
    """Each configured (actuated) joint's URDF effort limit (N·m or N); inf where the URDF
    gives none (0 or missing).  For a closed chain, the actuated joints' tree counterparts'."""
    tree = np.asarray(robot.model.effortLimit, dtype=float)
    out = np.array([tree[robot.body_names.index(name)] for name in robot.joint_names], dtype=float)
    out[~(out > 0.0) | ~np.isfinite(out)] = np.inf
    return out


class Saturation:
    """Clips a commanded joint torque at the effort limits, in place, and counts the ticks
    (and per joint) at which it had to: a scenario beyond the arm is reported, not run as if
    the drives could give anything."""

    def __init__(self, effort_nm: NDArray[np.float64]) -> None:
        self.effort_nm = np.asarray(effort_nm, dtype=float)
        self.ticks = 0  # ticks at which any joint was clipped
        self.joint_ticks = np.zeros(len(self.effort_nm), dtype=np.int64)
        self.last = False  # the last tick was clipped

    def clip(self, tau_nm: NDArray[np.float64]) -> NDArray[np.float64]:
        over = np.abs(tau_nm) > self.effort_nm
        self.last = bool(over.any())
        if self.last:
            self.ticks += 1
            self.joint_ticks += over
            np.clip(tau_nm, -self.effort_nm, self.effort_nm, out=tau_nm)
        return tau_nm
