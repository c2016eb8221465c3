"""Rigid-body forward dynamics of the arm (Pinocchio ABA), semi-implicit Euler at a fixed step.

    H(q)q̈ + C q̇ + g = τ_act − τf + Jᵀ F_env
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from estimator.model import RobotModel
from simulator.contact import FlatWall


class PlantFriction(Protocol):
    @property
    def torque(self) -> NDArray[np.float64]: ...

    def reset(self) -> None: ...

    def step(self, v: list[float], dt_s: float) -> list[float]: ...


class Plant:
    def __init__(self, robot: RobotModel, friction: PlantFriction, wall: FlatWall | None, q0_rad: NDArray[np.float64]) -> None:
        self.robot = robot
        self.data = robot.new_data()
        self.tip = robot.tip_frame_id
        self.friction = friction
        self.wall = wall
        self.q = np.asarray(q0_rad, dtype=float).copy()
        self.v = np.zeros(robot.nv)
        self.tau_ext_nm = np.zeros(robot.nv)  # true external joint torque, Jᵀ F_env
        self.wrench_env = np.zeros(6)  # true wrench on the tool at the tip (world axes)
        self.tau_friction_nm = np.zeros(robot.nv)
        self.tip_pos_m = np.zeros(3)
        # a constant world-frame force on the tool besides the wall, e.g. the weight of a
        # grasped payload the estimator does not model; part of the true wrench
        self.extra_force_n = np.zeros(3)
        self.wall_force_n = np.zeros(3)
        self.tip_vel_m_s = np.zeros(3)
        self._tau = np.zeros(robot.nv)  # the substep's joint torque (N·m)
        self._dx = np.zeros(robot.nv)  # the substep's increment of v, then of q
        self._tau_ext_list = [0.0] * robot.nv
        self._update_contact()

    def _update_contact(self) -> None:
        robot, data = self.robot, self.data
        robot.forward_kinematics(data, self.q, self.v)
        self.tip_pos_m[:] = data.oMf[self.tip].translation
        jac = robot.frame_jacobian(data, self.q, self.tip)
        np.dot(jac[:3], self.v, out=self.tip_vel_m_s)
        if self.wall is None:
            self.wall_force_n[:] = 0.0
        else:
            self.wall_force_n[:] = self.wall.force(self.tip_pos_m, self.tip_vel_m_s)
        np.add(self.wall_force_n, self.extra_force_n, out=self.wrench_env[:3])
        self.wrench_env[3:] = 0.0
        if self.wrench_env.any():
            np.dot(jac.T, self.wrench_env, out=self.tau_ext_nm)
            self._tau_ext_list = self.tau_ext_nm.tolist()
        elif any(self._tau_ext_list):
            self.tau_ext_nm[:] = 0.0  # free space: Jᵀ·0
            self._tau_ext_list = [0.0] * len(self._tau_ext_list)

    def advance(self, tau_act_nm: NDArray[np.float64], duration_s: float, substeps: int) -> None:
        """Hold ``tau_act_nm`` for ``duration_s``, integrated in ``substeps`` fixed steps."""
        dt = duration_s / substeps
        tau_act = tau_act_nm.tolist()
        tau, dx = self._tau, self._dx
        for _ in range(substeps):
            tau_f = self.friction.step(self.v.tolist(), dt)
            tau[:] = [a - f + e for a, f, e in zip(tau_act, tau_f, self._tau_ext_list)]
            a = self.robot.aba(self.data, self.q, self.v, tau)
            np.multiply(a, dt, out=dx)
            self.v += dx
            np.multiply(self.v, dt, out=dx)
            self.q += dx
            self._update_contact()
        self.tau_friction_nm[:] = self.friction.torque
