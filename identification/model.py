"""The identification model: joint torques linear in the dynamic parameters.

    τm = Y(q, q̇, q̈)·π + diag(q̈)·Ia + diag(tanh(q̇/v_s))·Fc + diag(q̇)·Fv + τ0

π: Pinocchio's 10 dynamic parameters per body (m, m·c, inertia about the joint
frame origin: Ixx Ixy Iyy Ixz Iyz Izz), Y from ``computeJointTorqueRegressor``;
Ia the armature (rotor/actuator inertia, N·m·s²/rad), Fc and Fv the estimator's
Coulomb (smooth sign, as in :mod:`estimator.friction`) and viscous friction, τ0 a
constant torque per joint (N·m; a current sensor's zero offset: without it the fit
puts that offset into the gravity parameters, see docs/accuracy.md).
The full vector θ = [π (10 per tree body), Ia, Fc, Fv, τ0 (per actuated joint)] is
not identifiable as a whole; for a closed chain Y is Gᵀ·Y_tree; :mod:`identification.base` reduces it to base parameters.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from proprio.core.build import build_plant_robot
from proprio.core.config.schema import Config
from proprio.estimator.friction import CoulombViscous
from proprio.estimator.model import RobotModel

INERTIAL_NAMES = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
# per actuated joint, in θ's order after the bodies; the first POSITIVE_JOINT_PARAMETERS are > 0
JOINT_PARAMETER_NAMES = ("armature", "coulomb", "viscous", "offset")
POSITIVE_JOINT_PARAMETERS = 3


class IdentificationModel:
    """:param robot: gives the kinematics (and, through :meth:`theta_of`, a prior).
    :param smooth_velocity_rad_s: v_s of the Coulomb term per joint (as the estimator uses)."""

    def __init__(self, robot: RobotModel, smooth_velocity_rad_s: Sequence[float] | NDArray[np.float64]) -> None:
        self.robot = robot
        self.model = robot.model
        self.data = robot.new_data()
        self.n = robot.nv
        self.nb = len(robot.body_names)  # moving bodies of the (spanning) tree
        self.smooth_velocity_rad_s = np.asarray(smooth_velocity_rad_s, dtype=float)
        self.inv_vs = 1.0 / self.smooth_velocity_rad_s
        n, nb = self.n, self.nb
        self.p = 10 * nb + len(JOINT_PARAMETER_NAMES) * n
        self.names = [f"{j}.{k}" for j in robot.body_names for k in INERTIAL_NAMES] + [f"{j}.{k}" for k in JOINT_PARAMETER_NAMES for j in robot.joint_names]
        # the actuated joints' armature sits on their tree counterparts (same names)
        self._arm_idx = np.array([robot.body_names.index(j) for j in robot.joint_names])

    # views into θ
    def body(self, theta: NDArray[np.float64], i: int) -> NDArray[np.float64]:
        """The 10 dynamic parameters of tree body ``i``."""
        return theta[10 * i : 10 * i + 10]

    def armature(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        return theta[10 * self.nb : 10 * self.nb + self.n]

    def coulomb(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        return theta[10 * self.nb + self.n : 10 * self.nb + 2 * self.n]

    def viscous(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        return theta[10 * self.nb + 2 * self.n : 10 * self.nb + 3 * self.n]

    def offset(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        """τ0 per joint (N·m)."""
        return theta[10 * self.nb + 3 * self.n :]

    def friction(self, theta: NDArray[np.float64]) -> CoulombViscous:
        """θ's friction model (Fc, Fv, τ0), with this model's smoothing speed v_s."""
        return CoulombViscous(self.coulomb(theta), self.viscous(theta), self.smooth_velocity_rad_s, self.offset(theta))

    def regressor(
        self, q: NDArray[np.float64], dq: NDArray[np.float64], ddq: NDArray[np.float64], coulomb: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """Y (n × p) at one sample; ``coulomb`` replaces tanh(q̇/v_s) (filtered data, see
        :func:`identification.data.prepare`)."""
        n, b = self.n, 10 * self.nb
        out = np.zeros((n, self.p))
        out[:, :b] = self.robot.torque_regressor(self.data, q, dq, ddq)
        idx = np.arange(n)
        out[idx, b + idx] = ddq
        out[idx, b + n + idx] = np.tanh(dq * self.inv_vs) if coulomb is None else coulomb
        out[idx, b + 2 * n + idx] = dq
        out[idx, b + 3 * n + idx] = 1.0
        return out

    def stack(
        self, q: NDArray[np.float64], dq: NDArray[np.float64], ddq: NDArray[np.float64], coulomb: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """Regressors of N samples stacked sample by sample: (N·n × p); rows of sample k are k·n … k·n+n−1."""
        N = len(q)
        out = np.zeros((N * self.n, self.p))
        for k in range(N):
            out[k * self.n : (k + 1) * self.n] = self.regressor(q[k], dq[k], ddq[k], None if coulomb is None else coulomb[k])
        return out

    def theta_of(self, robot: RobotModel, friction: CoulombViscous) -> NDArray[np.float64]:
        """θ of a model (its link inertias and armature) and a friction model."""
        m = robot.model
        pi = np.concatenate([m.inertias[i].toDynamicParameters() for i in range(1, m.njoints)])
        return np.concatenate([pi, np.asarray(m.armature, dtype=float)[self._arm_idx], friction.fc, friction.fv, friction.offset])

    def apply(self, robot: RobotModel, theta: NDArray[np.float64]) -> RobotModel:
        """A copy of ``robot`` with θ's inertias and armature (its friction: :meth:`friction`)."""
        n, b = self.n, 10 * self.nb
        m = robot.model.copy()
        for i in range(self.nb):
            m.inertias[i + 1] = pin.Inertia.FromDynamicParameters(np.asarray(theta[10 * i : 10 * i + 10], dtype=float))
        arm = np.zeros(m.nv)
        arm[self._arm_idx] = theta[b : b + n]
        m.armature = arm
        return RobotModel(model=m, tip_frame_id=robot.tip_frame_id, joint_names=robot.joint_names, G=robot.G, loops=robot.loops)


def model_for(cfg: Config) -> IdentificationModel:
    """The identification model of a configured installation: its plant URDF and each joint's friction smoothing speed."""
    return IdentificationModel(build_plant_robot(cfg), [j.friction.smooth_velocity_rad_s for j in cfg.joints])
