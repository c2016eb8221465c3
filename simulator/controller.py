"""The slave's own controller: Cartesian impedance on the tip + gravity compensation + joint damping.

τ = g(q) + Jᵀ [Kp(x_d − x) + Kd(ẋ_d − ẋ);  Kr·log(R_d Rᵀ) − Dr·ω] − D_j q̇
with J the LOCAL_WORLD_ALIGNED tip Jacobian.  Pushing the set point below a surface
gives a contact force ≈ Kp·depth (the surface being much stiffer than Kp).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from proprio.estimator.model import RobotModel


class ImpedanceController:
    def __init__(
        self,
        robot: RobotModel,
        kp_n_per_m: float,
        kd_n_s_per_m: float,
        kr_nm_per_rad: float,
        dr_nm_s_per_rad: float,
        joint_damping: NDArray[np.float64],
        rotation_target: NDArray[np.float64],
    ) -> None:
        self.robot = robot
        self.data = robot.new_data()
        self.tip = robot.tip_frame_id
        self.kp, self.kd, self.kr, self.dr = kp_n_per_m, kd_n_s_per_m, kr_nm_per_rad, dr_nm_s_per_rad
        self.joint_damping = np.asarray(joint_damping, dtype=float)
        self.rotation_target = np.asarray(rotation_target, dtype=float)
        self._task = np.zeros(6)
        self._joint_damping = self.joint_damping.tolist()

    def torque(self, q: NDArray[np.float64], v: NDArray[np.float64], x_d: NDArray[np.float64], xd_d: NDArray[np.float64]) -> NDArray[np.float64]:
        robot, data = self.robot, self.data
        robot.forward_kinematics(data, q, v)
        jac = robot.frame_jacobian(data, q, self.tip)
        oMf = data.oMf[self.tip]
        # on Python floats: numpy's per-call cost dominates on 3-vectors (same arithmetic, same order)
        tw = np.dot(jac, v).tolist()
        x, xd, vd = oMf.translation.tolist(), x_d.tolist(), xd_d.tolist()
        kp, kd, kr, dr = self.kp, self.kd, self.kr, self.dr
        rot = pin.log3(self.rotation_target @ oMf.rotation.T).tolist()
        task = self._task
        task[:] = [kp * (xd[0] - x[0]) + kd * (vd[0] - tw[0]), kp * (xd[1] - x[1]) + kd * (vd[1] - tw[1]), kp * (xd[2] - x[2]) + kd * (vd[2] - tw[2]),
                   kr * rot[0] - dr * tw[3], kr * rot[1] - dr * tw[4], kr * rot[2] - dr * tw[5]]  # fmt: skip
        g = robot.gravity(data, q).tolist()
        jt = np.dot(jac.T, task).tolist()
        return np.array([gi + ji - di * vi for gi, ji, di, vi in zip(g, jt, self._joint_damping, v.tolist())])


class JointTrackingController:
    """Joint-space tracking for identification runs (excitation, friction sweeps):
    computed torque on the plant's own model,

        τ = H(q)(q̈_d + Kp(q_d − q) + Kd(q̇_d − q̇)) + C(q, q̇)q̇ + g(q),

    with Kp = ω², Kd = 2ζω per joint.  Friction is not compensated: it shows up as
    tracking error, as on the real arm.
    """

    def __init__(self, robot: RobotModel, bandwidth_rad_s: float = 30.0, damping_ratio: float = 1.0) -> None:
        self.robot = robot
        self.data = robot.new_data()
        self.kp = bandwidth_rad_s**2
        self.kd = 2.0 * damping_ratio * bandwidth_rad_s

    def torque(
        self, q: NDArray[np.float64], v: NDArray[np.float64], q_d: NDArray[np.float64], dq_d: NDArray[np.float64], ddq_d: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        a = ddq_d + self.kp * (q_d - q) + self.kd * (dq_d - v)
        return self.robot.rnea(self.data, q, v, a).copy()
