"""The haptic master: a low-inertia 3-DoF Cartesian device (three linear motor axes).

Its kinematics differ from the slave's on purpose (three orthogonal prismatic axes
in the master's base frame, x right, y up, z toward the operator, against the
slave's revolute chain); ``teleop.mapping.WorkspaceMapping`` takes it to the slave.
Per axis, with the operator's hand holding the handle:

    m_m · ẍ = f_motor + f_hand − b_m · ẋ,      |f_motor,i| ≤ f_max   (per axis)

integrated by semi-implicit Euler at the control period.  ``f_motor`` is what the
device renders, i.e. the force the operator feels (``f_felt_n``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class MasterParams:
    """:param mass_kg: apparent moving mass per axis (kg); a desktop device is 0.1–0.5 kg.
    :param damping_n_s_per_m: the device's own viscous friction per axis (N·s/m).
    :param force_limit_n: the motors' peak force per axis (N)."""

    mass_kg: float = 0.25
    damping_n_s_per_m: float = 0.5
    force_limit_n: float = 6.0

    def __post_init__(self) -> None:
        if not (self.mass_kg > 0.0 and self.force_limit_n > 0.0 and self.damping_n_s_per_m >= 0.0):
            raise ValueError(f"master parameters out of range: {self}")


class CartesianMaster:
    """State ``x_m`` (m) and ``v_m`` (m/s) in the master's base axes, preallocated.

    The hand is not part of this object: ``step`` takes the force the hand applies
    to the handle, computed by the operator model from the state before the step."""

    def __init__(self, params: MasterParams, x0_m: NDArray[np.float64] | None = None) -> None:
        self.params = params
        self.x_m = np.zeros(3) if x0_m is None else np.asarray(x0_m, dtype=float).copy()
        self.v_m = np.zeros(3)
        self.a_m_s2 = np.zeros(3)
        self.f_motor_n = np.zeros(3)

    def saturate(self, f_cmd_n: NDArray[np.float64]) -> NDArray[np.float64]:
        """The force the motors actually produce for a command (N, clipped per axis); stored in ``f_motor_n``."""
        lim = self.params.force_limit_n
        np.clip(f_cmd_n, -lim, lim, out=self.f_motor_n)
        return self.f_motor_n

    def step(self, f_hand_n: NDArray[np.float64], extra_mass_kg: float, dt_s: float) -> None:
        """Advance by ``dt_s`` under the motor force set by ``saturate`` and the hand's force.

        ``extra_mass_kg`` is the hand's mass moving rigidly with the handle."""
        p = self.params
        np.subtract(self.f_motor_n + f_hand_n, p.damping_n_s_per_m * self.v_m, out=self.a_m_s2)
        self.a_m_s2 /= p.mass_kg + extra_mass_kg
        self.v_m += self.a_m_s2 * dt_s
        self.x_m += self.v_m * dt_s
