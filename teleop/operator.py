"""The operator: a hand impedance around an intended motion.

The hand (mass m_h, moving rigidly with the master's handle) is pulled toward the
position the operator intends, x_i(t), by a stiffness and a damping,

    f_hand = K_h (x_i − x_m) + B_h (ẋ_i − ẋ_m),

so the force the master renders moves the hand off its intent (that is how the
operator feels the wall: pressing, the hand stops short of x_i).  The intent is a
script of minimum-jerk segments (``simulator.trajectory.WaypointTrajectory``) built
from points in the *slave's* workspace, so one script serves every robot: rest,
move in free space and back, approach the wall, press through it (the intended
point lies below the surface: the hand's stiffness then sets the push), hold,
retract, rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from proprio.core.mapping import WorkspaceMapping
from proprio.simulator.trajectory import WaypointTrajectory


@dataclass(frozen=True)
class HandParams:
    """Typical of a relaxed grasp on a stylus (Hogan; Kuchenbecker et al.):
    :param mass_kg: hand mass moving with the handle (kg).
    :param stiffness_n_per_m: grasp stiffness (N/m).
    :param damping_n_s_per_m: grasp damping (N·s/m)."""

    mass_kg: float = 0.4
    stiffness_n_per_m: float = 300.0
    damping_n_s_per_m: float = 8.0


@dataclass(frozen=True)
class Phases:
    """Times (s) of the intended motion: each phase ends at the given time."""

    rest_s: float = 0.6  # at the start pose (the FP estimate is tared here)
    out_s: float = 1.8  # free-space move out
    back_s: float = 3.0  # and back
    approach_s: float = 4.0  # down to just above the surface
    press_s: float = 5.0  # press through
    hold_s: float = 7.0  # hold the push
    retract_s: float = 8.0  # back up to the start pose

    def scaled(self, k: float) -> Phases:
        """Every time multiplied by ``k`` (a faster or slower operator)."""
        return Phases(*(k * v for v in (self.rest_s, self.out_s, self.back_s, self.approach_s, self.press_s, self.hold_s, self.retract_s)))


class Operator:
    """:param intent: the intended master position and velocity over time (master axes).
    :param phases: the script's timing (for the metrics' windows)."""

    def __init__(self, hand: HandParams, intent: WaypointTrajectory, phases: Phases) -> None:
        self.hand = hand
        self.intent = intent
        self.phases = phases
        self.f_hand_n = np.zeros(3)
        self.x_i_m = np.zeros(3)

    def force(self, t_s: float, x_m: NDArray[np.float64], v_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """Force of the hand on the handle (N, master axes) at ``t_s``; also sets ``x_i_m``."""
        x_i, v_i = self.intent.sample(t_s)
        self.x_i_m[:] = x_i
        h = self.hand
        np.add(h.stiffness_n_per_m * (x_i - x_m), h.damping_n_s_per_m * (v_i - v_m), out=self.f_hand_n)
        return self.f_hand_n


def scripted_operator(
    mapping: WorkspaceMapping,
    hover_m: NDArray[np.float64],
    wall_point_m: NDArray[np.float64],
    wall_normal: NDArray[np.float64],
    hand: HandParams,
    intended_press_m: float,
    phases: Phases,
    free_move_m: NDArray[np.float64] | None = None,
) -> Operator:
    """The default script, from slave-workspace points (m, world).

    :param hover_m: slave tip position at rest (the master's origin maps here).
    :param intended_press_m: how far *below the surface*, in master metres, the hand
        aims when pressing; the felt force stops it short (≈ K_h·depth·k_r/(K_h + k_r)
        with k_r the stiffness the scheme renders).
    :param free_move_m: the free-space excursion from the hover point (slave m)."""
    n = np.asarray(wall_normal, dtype=float) / np.linalg.norm(wall_normal)
    hover = np.asarray(hover_m, dtype=float)
    free = np.array([0.0, 0.15, 0.05]) if free_move_m is None else np.asarray(free_move_m, dtype=float)
    height = float(np.dot(hover - wall_point_m, n))
    above = hover - (height - 0.01) * n  # 1 cm above the surface
    m_of = mapping.master_position_m
    surface_m = m_of(hover - height * n)
    n_m = mapping.rotation.T @ n
    press_m = surface_m - intended_press_m * n_m
    p = phases
    points = [
        (p.rest_s, m_of(hover)),
        (p.out_s, m_of(hover + free)),
        (p.back_s, m_of(hover)),
        (p.approach_s, m_of(above)),
        (p.press_s, press_m),
        (p.hold_s, press_m),
        (p.retract_s, m_of(hover)),
    ]
    intent = WaypointTrajectory(m_of(hover), [t for t, _ in points], [x.tolist() for _, x in points], False, 0)
    return Operator(hand, intent, phases)
