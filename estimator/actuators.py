"""Actuator models: measured signals → joint torque (and back, for the simulator).

Registry by name (``ACTUATORS``), as the config's ``actuator.kind`` picks them.
All torques in N·m, pressures in Pa, currents in A, angles in rad.
"""

from __future__ import annotations

import math
from typing import Protocol


class Actuator(Protocol):
    def torque_nm(self, q_rad: float, p_a_pa: float, p_b_pa: float, current_a: float) -> float:
        """Joint torque implied by the measured signals."""

    def signals_for_torque(self, q_rad: float, tau_nm: float, mean_pressure_pa: float) -> tuple[float, float, float]:
        """(p_a_pa, p_b_pa, current_a) that produce ``tau_nm`` at ``q_rad`` (used by the simulator)."""


class RotaryVane:
    """Rotary hydraulic actuator: τ = (pA − pB)·D, D in m³/rad."""

    def __init__(self, displacement_m3_per_rad: float) -> None:
        self.d = float(displacement_m3_per_rad)

    def torque_nm(self, q_rad: float, p_a_pa: float, p_b_pa: float, current_a: float) -> float:
        return (p_a_pa - p_b_pa) * self.d

    def signals_for_torque(self, q_rad: float, tau_nm: float, mean_pressure_pa: float) -> tuple[float, float, float]:
        dp = tau_nm / self.d
        return mean_pressure_pa + 0.5 * dp, mean_pressure_pa - 0.5 * dp, 0.0


class LinearCylinder:
    """Double-acting linear cylinder driving a revolute joint through a triangle linkage.

    The cylinder spans from a base pivot at distance ``a`` from the joint axis (on the
    parent link) to a rod pivot at distance ``b`` (on the child link); the angle
    between the two at the joint is θ = q + θ0.  Then
    L(q) = √(a² + b² − 2ab·cos θ),  ∂L/∂q = a·b·sin θ / L,
    F = pA·AA − pB·AB (N, positive extends), and τ = F·∂L/∂q (virtual work).
    """

    def __init__(self, area_a_m2: float, area_b_m2: float, base_anchor_m: float, rod_anchor_m: float, angle_offset_rad: float) -> None:
        self.area_a = float(area_a_m2)
        self.area_b = float(area_b_m2)
        self.a = float(base_anchor_m)
        self.b = float(rod_anchor_m)
        self.theta0 = float(angle_offset_rad)

    def length_m(self, q_rad: float) -> float:
        """L (m); NaN for a non-finite angle (``math.cos`` would raise on ±inf), as the compiled
        kernel gives."""
        th = q_rad + self.theta0
        if not math.isfinite(th):
            return math.nan
        sq = self.a * self.a + self.b * self.b - 2.0 * self.a * self.b * math.cos(th)
        return math.sqrt(sq) if sq >= 0.0 else math.nan  # < 0 only by rounding, at a degenerate linkage (a = b, θ = 0)

    def lever_arm_m(self, q_rad: float) -> float:
        """∂L/∂q in m/rad: the moment arm of the cylinder force about the joint; NaN where the
        length is not positive (a non-finite angle, a degenerate linkage) instead of raising."""
        th = q_rad + self.theta0
        length = self.length_m(q_rad)
        return self.a * self.b * math.sin(th) / length if length > 0.0 else math.nan

    def torque_nm(self, q_rad: float, p_a_pa: float, p_b_pa: float, current_a: float) -> float:
        return (p_a_pa * self.area_a - p_b_pa * self.area_b) * self.lever_arm_m(q_rad)

    def signals_for_torque(self, q_rad: float, tau_nm: float, mean_pressure_pa: float) -> tuple[float, float, float]:
        force_n = tau_nm / self.lever_arm_m(q_rad)
        p_b = mean_pressure_pa - 0.5 * force_n / self.area_b
        p_a = (force_n + p_b * self.area_b) / self.area_a
        return p_a, p_b, 0.0


class Electric:
    """Brushless AC motor through a gearbox: τ = Kt·i_rms·N·η."""

    def __init__(self, torque_constant_nm_per_a: float, gear_ratio: float, efficiency: float = 1.0) -> None:
        self.k = float(torque_constant_nm_per_a) * float(gear_ratio) * float(efficiency)

    def torque_nm(self, q_rad: float, p_a_pa: float, p_b_pa: float, current_a: float) -> float:
        return current_a * self.k

    def signals_for_torque(self, q_rad: float, tau_nm: float, mean_pressure_pa: float) -> tuple[float, float, float]:
        return 0.0, 0.0, tau_nm / self.k


ACTUATORS: dict[str, type] = {"rotary_vane": RotaryVane, "linear_cylinder": LinearCylinder, "electric": Electric}


def make_actuator(kind: str, **params: float) -> Actuator:
    """Build an actuator model by registry name; an unknown name is a clear error."""
    try:
        cls = ACTUATORS[kind]
    except KeyError:
        raise ValueError(f"unknown actuator kind {kind!r}; known: {sorted(ACTUATORS)}") from None
    return cls(**params)
