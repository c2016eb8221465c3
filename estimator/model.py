"""The robot's rigid-body model (Pinocchio), built once; per-thread workspaces are separate.

Pinocchio's ``Model`` is constant after construction; each consumer that runs
algorithms owns its own ``Data`` (``RobotModel.new_data()``), as Pinocchio
intends (model/data split).

Closed chains (a parallelogram linkage) are modelled as the URDF's spanning tree
plus a constant map from the actuated coordinates y to the tree's,
q_tree = G·y (parallelogram loops are linear in the joint angles), so every
quantity follows from the tree's: τ_y = Gᵀτ_tree, H_y = GᵀHG, C_y = GᵀCG,
g_y = Gᵀg, J_y = J·G, Y_y = GᵀY (Ġ = 0).  The methods below (``rnea``, ``crba``,
``aba``, ``gravity``, ``coriolis``, ``frame_jacobian``, ``torque_regressor``,
``forward_kinematics``) work in the actuated coordinates either way; for a
serial arm (G = None) they are Pinocchio's own calls, with no extra work.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from proprio.estimator.errors import ModelError
from proprio.estimator.urdf import build_model, lock_joints


@dataclass(frozen=True)
class RobotModel:
    """A Pinocchio model with the project's conventions.

    :param model: Pinocchio model (revolute joints, one DoF each, in config order).
    :param tip_frame_id: id of the tip frame in ``model.frames``.
    :param joint_names: joint names in the order of q.
    """

    model: pin.Model
    tip_frame_id: int
    joint_names: tuple[str, ...]
    G: NDArray[np.float64] | None = None  # (tree nv × n): q_tree = G·y; None for a serial arm
    loops: tuple[tuple[int, int], ...] = ()  # frame id pairs that a closed chain keeps together

    @property
    def nv(self) -> int:
        """Number of actuated coordinates (the configured joints)."""
        return len(self.joint_names)

    @property
    def closed(self) -> bool:
        return self.G is not None

    def tree(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        return y if self.G is None else self.G @ y

    # ---------------------------------------------------------------- dynamics in actuated coordinates
    def rnea(self, data: pin.Data, q: NDArray[np.float64], v: NDArray[np.float64], a: NDArray[np.float64]) -> NDArray[np.float64]:
        G = self.G
        if G is None:
            return pin.rnea(self.model, data, q, v, a)
        return G.T @ pin.rnea(self.model, data, G @ q, G @ v, G @ a)

    def gravity(self, data: pin.Data, q: NDArray[np.float64]) -> NDArray[np.float64]:
        G = self.G
        if G is None:
            return pin.computeGeneralizedGravity(self.model, data, q)
        return G.T @ pin.computeGeneralizedGravity(self.model, data, G @ q)

    def coriolis(self, data: pin.Data, q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        G = self.G
        if G is None:
            return pin.computeCoriolisMatrix(self.model, data, q, v)
        return G.T @ pin.computeCoriolisMatrix(self.model, data, G @ q, G @ v) @ G

    def crba(self, data: pin.Data, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """The full (symmetric) inertia matrix."""
        G = self.G
        if G is None:
            return pin.crba(self.model, data, q)  # pin >= 3 fills the whole matrix
        return G.T @ pin.crba(self.model, data, G @ q) @ G

    def aba(self, data: pin.Data, q: NDArray[np.float64], v: NDArray[np.float64], tau: NDArray[np.float64]) -> NDArray[np.float64]:
        """Forward dynamics: the accelerations under the joint torques ``tau``."""
        G = self.G
        if G is None:
            return pin.aba(self.model, data, q, v, tau)
        h = self.crba(data, q)
        nle = G.T @ pin.rnea(self.model, data, G @ q, G @ v, np.zeros(self.model.nv))
        return np.linalg.solve(h, tau - nle)

    def forward_kinematics(self, data: pin.Data, q: NDArray[np.float64], v: NDArray[np.float64] | None = None) -> None:
        """Joint and frame placements (and velocities) at q (q̇)."""
        if v is None:
            pin.framesForwardKinematics(self.model, data, self.tree(q))
        else:
            pin.forwardKinematics(self.model, data, self.tree(q), self.tree(v))
            pin.updateFramePlacements(self.model, data)

    def frame_jacobian(
        self, data: pin.Data, q: NDArray[np.float64], frame_id: int, reference: pin.ReferenceFrame = pin.LOCAL_WORLD_ALIGNED
    ) -> NDArray[np.float64]:
        G = self.G
        if G is None:
            return pin.computeFrameJacobian(self.model, data, q, frame_id, reference)
        return pin.computeFrameJacobian(self.model, data, G @ q, frame_id, reference) @ G

    def torque_regressor(self, data: pin.Data, q: NDArray[np.float64], v: NDArray[np.float64], a: NDArray[np.float64]) -> NDArray[np.float64]:
        """Y (n × 10·bodies) with τ = Y·π, π the tree bodies' dynamic parameters."""
        G = self.G
        if G is None:
            return pin.computeJointTorqueRegressor(self.model, data, q, v, a)
        return G.T @ pin.computeJointTorqueRegressor(self.model, data, G @ q, G @ v, G @ a)

    def limits(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(lower, upper position, velocity) limits of the actuated joints, from the URDF
        (their tree counterparts for a closed chain); ±π and 1 rad/s where the URDF has none."""
        m = self.model
        idx = [self.model.names.tolist().index(n) - 1 for n in self.joint_names] if self.G is not None else list(range(self.nv))
        lo, hi, vel = (np.asarray(x, dtype=float)[idx] for x in (m.lowerPositionLimit, m.upperPositionLimit, m.velocityLimit))
        return np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi), np.where(vel > 0, vel, 1.0)

    def neutral(self) -> NDArray[np.float64]:
        return pin.neutral(self.model) if self.G is None else np.zeros(self.nv)

    def loop_error_m(self, data: pin.Data, q: NDArray[np.float64]) -> float:
        """Largest distance between the frames each loop keeps together (m)."""
        if not self.loops:
            return 0.0
        self.forward_kinematics(data, q)
        return max(float(np.linalg.norm(data.oMf[a].translation - data.oMf[b].translation)) for a, b in self.loops)

    def new_data(self) -> pin.Data:
        return self.model.createData()

    @staticmethod
    def from_urdf(
        urdf: Path,
        tip_frame: str,
        joint_names: Sequence[str],
        armature_kgm2: Sequence[float] | None = None,
        gravity_m_s2: Sequence[float] = (0.0, 0.0, -9.81),
        closed_chain: dict[str, dict[str, float]] | None = None,
        loops: Sequence[tuple[str, str]] = (),
        locked_joints: Mapping[str, float] | None = None,
    ) -> RobotModel:
        """Build the model from a URDF; the joints must be one-DoF and listed in URDF order.

        Continuous joints are unbounded revolute joints (``estimator.urdf.build_model``).

        :param closed_chain: for a spanning tree with loops: every tree joint → {actuated joint:
            coefficient} (q_tree = G·y); each actuated joint is also a tree joint mapped to itself.
            The armature is then that of the actuated joints' tree counterparts.
        :param locked_joints: movable URDF joints held fixed at these positions (rad or m):
            Pinocchio's reduced model, whose tree joints are the others."""
        urdf = Path(urdf)
        model = lock_joints(build_model(urdf), dict(locked_joints or {}), urdf.name)
        names = tuple(model.names[i] for i in range(1, model.njoints))
        if model.nq != model.nv or model.nv != len(names):  # build_model refuses other joint types, naming them
            raise ModelError("only one-DoF revolute/prismatic joints are supported (nq == nv == number of joints)")
        if not model.existFrame(tip_frame):
            raise ModelError(f"tip frame {tip_frame!r} not in {urdf}")
        G = None
        if closed_chain is None:
            if names != tuple(joint_names):
                raise ModelError(f"model joints {names} differ from configured joints {tuple(joint_names)}")
            if armature_kgm2 is not None:
                model.armature = np.asarray(armature_kgm2, dtype=float).copy()
        else:
            G = np.zeros((len(names), len(joint_names)))
            col = {n: k for k, n in enumerate(joint_names)}
            for i, tn in enumerate(names):
                for an, c in closed_chain.get(tn, {}).items():
                    G[i, col[an]] = float(c)
            arm = np.zeros(len(names))
            if armature_kgm2 is not None:
                for k, an in enumerate(joint_names):
                    arm[names.index(an)] = armature_kgm2[k]
            model.armature = arm
        model.gravity.linear = np.asarray(gravity_m_s2, dtype=float)
        loop_ids = tuple((int(model.getFrameId(a)), int(model.getFrameId(b))) for a, b in loops)
        return RobotModel(model=model, tip_frame_id=int(model.getFrameId(tip_frame)), joint_names=tuple(joint_names), G=G, loops=loop_ids)

    @property
    def body_names(self) -> tuple[str, ...]:
        """The tree's joints (one moving body each), in the order of the regressor's blocks."""
        return tuple(self.model.names[i] for i in range(1, self.model.njoints))

    def copy_with_inertia_scale(self, scale: Sequence[float]) -> RobotModel:
        """A copy whose link masses and inertias are multiplied per link (for model-error studies)."""
        m = self.model.copy()
        for i, s in enumerate(scale, start=1):
            inert = m.inertias[i]
            m.inertias[i] = pin.Inertia(inert.mass * s, inert.lever.copy(), inert.inertia * s)
        return RobotModel(model=m, tip_frame_id=self.tip_frame_id, joint_names=self.joint_names, G=self.G, loops=self.loops)
