"""Which simulated plant plays the arm: ``simulator.plant`` (``--plant`` on the command line).

- ``builtin``: ``simulator.arm.SimulatedArm``, Pinocchio forward dynamics, LuGre friction, a
  spring-damper wall; fast;
- ``mujoco``: ``simulator.mujoco_arm.MujocoArm``, MuJoCo's integrator, contact solver and
  joint friction, its own sensors and cantools encoding: shares no code with the estimator
  or the gateway's codec; closed chains closed by MuJoCo equality constraints.

Both have the interface the runner, the offline recorder, the benchmarks, teleop and
identification use (``tick``, ``sense``, ``advance``, ``codecs``, ``plant.q``, ...).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeAlias

from proprio.core.config.schema import Config
from proprio.simulator.arm import SimulatedArm

if TYPE_CHECKING:
    from proprio.simulator.mujoco_arm import MujocoArm

Arm: TypeAlias = "SimulatedArm | MujocoArm"  # what make_arm gives: the same interface


def make_arm(cfg: Config) -> Arm:
    """The simulated arm of ``simulator.plant``: ``builtin`` (``SimulatedArm``) or ``mujoco``
    (``MujocoArm``, the independent judge)."""
    if cfg.simulator.plant == "mujoco":
        from proprio.simulator.mujoco_arm import MujocoArm

        return MujocoArm(cfg)
    return SimulatedArm(cfg)
