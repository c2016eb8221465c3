"""The robot's rigid-body model (Pinocchio), built once; per-thread workspaces are separate.

Pinocchio's ``Model`` is constant after construction; each consumer that runs
algorithms owns its own ``Data`` (``RobotModel.new_data()``), as Pinocchio
intends (model/data split).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import pinocchio as pin

from gateway.errors import ModelError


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

    @property
    def nv(self) -> int:
        return int(self.model.nv)

    def new_data(self) -> pin.Data:
        return self.model.createData()

    @staticmethod
    def from_urdf(
        urdf: Path,
        tip_frame: str,
        joint_names: Sequence[str],
        armature_kgm2: Sequence[float] | None = None,
        gravity_m_s2: Sequence[float] = (0.0, 0.0, -9.81),
    ) -> "RobotModel":
        """Build the model from a URDF; the joints must be one-DoF and listed in URDF order."""
        try:
            model = pin.buildModelFromUrdf(str(urdf))
        except Exception as e:  # Pinocchio raises RuntimeError/ValueError with a message
            raise ModelError(f"cannot build a model from {urdf}: {e}") from e
        names = tuple(model.names[i] for i in range(1, model.njoints))
        if names != tuple(joint_names):
            raise ModelError(f"model joints {names} differ from configured joints {tuple(joint_names)}")
        if model.nq != model.nv or model.nv != len(names):
            raise ModelError("only one-DoF revolute/prismatic joints are supported (nq == nv == number of joints)")
        if not model.existFrame(tip_frame):
            raise ModelError(f"tip frame {tip_frame!r} not in {urdf}")
        if armature_kgm2 is not None:
            model.armature = np.asarray(armature_kgm2, dtype=float).copy()
        model.gravity.linear = np.asarray(gravity_m_s2, dtype=float)
        return RobotModel(model=model, tip_frame_id=int(model.getFrameId(tip_frame)), joint_names=names)

    def copy_with_inertia_scale(self, scale: Sequence[float]) -> "RobotModel":
        """A copy whose link masses and inertias are multiplied per link (for model-error studies)."""
        m = self.model.copy()
        for i, s in enumerate(scale, start=1):
            inert = m.inertias[i]
            m.inertias[i] = pin.Inertia(inert.mass * s, inert.lever.copy(), inert.inertia * s)
        return RobotModel(model=m, tip_frame_id=self.tip_frame_id, joint_names=self.joint_names)
