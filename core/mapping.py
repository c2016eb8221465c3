"""From the haptic master's workspace to the slave's: the tool-pose mapping and the
slave's inverse kinematics.

A master is kinematically dissimilar to the slave (a desktop device with a few cm of
travel, a slave arm with a metre of reach), so a master tool position x_m (m, master
base axes) maps to a slave tip target

    x_s = offset_m + scale · R · x_m,

and a force felt on the master is the slave's force brought back the same way,
f_m = force_scale · Rᵀ · f_s.  The slave's joint set point for x_s is found by damped
least squares on the Pinocchio tip Jacobian (Levenberg–Marquardt steps
Δq = Jᵀ(JJᵀ + λ²I)⁻¹e, clamped to the joint limits), seeded with the previous
solution so consecutive set points stay on one branch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from proprio.estimator.model import RobotModel


@dataclass
class WorkspaceMapping:
    """:param scale: slave metres per master metre (> 0).
    :param offset_m: slave tip position (world axes) for the master at its origin.
    :param rotation: 3×3 rotation from the master's base axes to the slave's world axes.
    :param force_scale: master newtons per slave newton (> 0): a 300 N push felt as 3 N is 0.01."""

    scale: float = 1.0
    offset_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    rotation: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))
    force_scale: float = 1.0

    def __post_init__(self) -> None:
        self.offset_m = np.asarray(self.offset_m, dtype=float).reshape(3)
        self.rotation = np.asarray(self.rotation, dtype=float).reshape(3, 3)
        if not (self.scale > 0.0 and np.isfinite(self.scale)):
            raise ValueError(f"scale must be a positive number, not {self.scale!r}")
        if not (self.force_scale > 0.0 and np.isfinite(self.force_scale)):
            raise ValueError(f"force_scale must be a positive number, not {self.force_scale!r}")
        if not np.allclose(self.rotation @ self.rotation.T, np.eye(3), atol=1e-6) or np.linalg.det(self.rotation) < 0.0:
            raise ValueError("rotation must be a proper rotation matrix")

    def slave_position_m(self, master_position_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """Slave tip target (m, world) for a master tool position (m, master axes)."""
        return self.offset_m + self.scale * (self.rotation @ np.asarray(master_position_m, dtype=float))

    def master_position_m(self, slave_position_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """The inverse map: the master position that corresponds to a slave tip position."""
        return self.rotation.T @ (np.asarray(slave_position_m, dtype=float) - self.offset_m) / self.scale

    def master_force_n(self, slave_force_n: NDArray[np.float64]) -> NDArray[np.float64]:
        """Force to render on the master (N, master axes) for a force on the slave's tool (N, world)."""
        return self.force_scale * (self.rotation.T @ np.asarray(slave_force_n, dtype=float))


class DampedLeastSquaresIK:
    """Position inverse kinematics of the slave's tip (orientation held near a target when
    the arm has the joints for it).

    :param robot: the slave's model (actuated coordinates; closed chains through G).
    :param damping: λ of the damped least squares step (m); larger is more robust near
        singularities, slower to converge.
    :param orientation_weight: weight (m/rad) of the orientation error against the position
        error; 0 solves position only (3 equations), as for a 4-joint palletizer.
    :param max_iterations: Newton iterations per solve.
    :param tolerance_m: stop when the weighted error norm is below this.
    """

    def __init__(self, robot: RobotModel, damping: float = 0.02, orientation_weight: float = 0.0, max_iterations: int = 30, tolerance_m: float = 1e-5) -> None:
        self.robot = robot
        self.data = robot.new_data()
        self.tip = robot.tip_frame_id
        self.damping = float(damping)
        self.orientation_weight = float(orientation_weight)
        self.max_iterations = int(max_iterations)
        self.tolerance_m = float(tolerance_m)
        self.lower, self.upper, _ = robot.limits()
        m = 6 if self.orientation_weight > 0.0 else 3
        self._err = np.zeros(m)
        self._eye = np.eye(m) * self.damping**2
        self.iterations = 0
        self.residual_m = 0.0

    def tip_pose(self, q_rad: NDArray[np.float64]) -> pin.SE3:
        """The tip frame's placement at q (world)."""
        self.robot.forward_kinematics(self.data, q_rad)
        return self.data.oMf[self.tip]

    def solve(
        self, q_seed_rad: NDArray[np.float64], target_position_m: NDArray[np.float64], target_rotation: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """Joint angles (rad) that put the tip at ``target_position_m``, within the joint limits.

        Sets ``residual_m`` (the remaining weighted error: large when the target is out of
        reach) and ``iterations``."""
        robot, data = self.robot, self.data
        q = np.clip(np.asarray(q_seed_rad, dtype=float).copy(), self.lower, self.upper)
        err = self._err
        w = self.orientation_weight
        norm = np.inf
        k = 0
        for k in range(self.max_iterations):  # noqa: B007 (k is read after the loop: the iteration count)
            robot.forward_kinematics(data, q)
            oMf = data.oMf[self.tip]
            err[:3] = target_position_m - oMf.translation
            if w > 0.0:
                r_d = oMf.rotation if target_rotation is None else target_rotation
                err[3:] = w * pin.log3(r_d @ oMf.rotation.T)
            norm = float(np.linalg.norm(err))
            if norm < self.tolerance_m:
                break
            jac = robot.frame_jacobian(data, q, self.tip)
            j = jac[:3] if w == 0.0 else np.vstack([jac[:3], w * jac[3:]])
            dq = j.T @ np.linalg.solve(j @ j.T + self._eye, err)
            q = np.clip(q + dq, self.lower, self.upper)
        self.iterations = k + 1
        self.residual_m = norm
        return q
