"""Rigid-body forward dynamics of the arm (Pinocchio ABA), semi-implicit Euler at a fixed step.

H(q)q̈ + C q̇ + g = τ_act − τf + Jᵀ F_env
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from proprio.estimator.model import RobotModel
from proprio.simulator.contact import FlatWall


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
        # a world-frame force (N) on a point of another link (``body_force_at``), e.g. a contact on
        # the forearm: in the true joint torques, not in the tool's wrench
        self.body_force_n = np.zeros(3)
        self._body_frame: int | None = None
        self._body_offset_m = np.zeros(3)
        self.tip_vel_m_s = np.zeros(3)
        self._tau = np.zeros(robot.nv)  # the substep's joint torque (N·m)
        self._dx = np.zeros(robot.nv)  # the substep's increment of v, then of q
        self._tau_ext_list = [0.0] * robot.nv
        self.update_contact()

    def body_force_at(self, frame: str, offset_m: NDArray[np.float64]) -> None:
        """Where ``body_force_n`` acts: the point ``offset_m`` (m) in the frame ``frame`` (a link or
        joint frame of the model); a ValueError naming it if the model has no such frame."""
        m = self.robot.model
        if not m.existFrame(frame):
            raise ValueError(f"the plant's model has no frame {frame!r} for a body force")
        self._body_frame = int(m.getFrameId(frame))
        self._body_offset_m = np.asarray(offset_m, dtype=float).copy()

    def body_point(self) -> NDArray[np.float64]:
        """The body force's point (m, world) at the last kinematics (``update_contact``)."""
        if self._body_frame is None:
            raise ValueError("body_force_at was not called")
        return np.asarray(self.data.oMf[self._body_frame].act(self._body_offset_m), dtype=float)

    def _body_tau(self) -> NDArray[np.float64]:
        """Jᵀ of the body force at its point: the frame's Jacobian (world-aligned, at its origin)
        applied to the wrench (f, r × f) that the force makes about the frame's origin."""
        if self._body_frame is None:
            raise ValueError("body_force_n is set but body_force_at was not called: no point to apply it at")
        fid = self._body_frame
        r = self.body_point() - self.data.oMf[fid].translation
        w = np.concatenate([self.body_force_n, np.cross(r, self.body_force_n)])
        return np.asarray(self.robot.frame_jacobian(self.data, self.q, fid).T @ w, dtype=float)

    def update_contact(self) -> None:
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
        body = self.body_force_n.any()
        if self.wrench_env.any():
            np.dot(jac.T, self.wrench_env, out=self.tau_ext_nm)
            if body:
                self.tau_ext_nm += self._body_tau()
            self._tau_ext_list = self.tau_ext_nm.tolist()
        elif body:
            self.tau_ext_nm[:] = self._body_tau()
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
            self.update_contact()
        self.tau_friction_nm[:] = self.friction.torque
