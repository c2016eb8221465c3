"""The accuracy benchmark's scenarios: scripted tip trajectories, placed relative to the robot.

The hover point is the first waypoint of the config's trajectory (above its wall);
pressing goes 2 cm through the wall's surface below it; sliding moves 20 cm along
y; free motion goes 15 cm around the hover point.  For the reference arm (table
top at z = −0.15 m) that is a hover 7 cm above the table.  Every scenario starts by
moving to the hover point, where the ``tared`` condition zeros the estimate just
before anything touches the tool.  ``hold_s`` scales the holds (``--quick``
shortens them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gateway.config.schema import Config

PRESS_DEPTH_M = 0.02  # below the surface: ~200 N with the reference arm's controller stiffness


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    waypoints: list[tuple[float, list[float]]]
    duration_s: float
    steady_window_s: tuple[float, float] | None  # where the steady-state error and the floor are taken
    step_time_s: float | None = None  # a force step starts here (rise time / delay)
    payload_kg: float = 0.0
    payload_attach_s: float = 0.0
    tare_s: float = 1.4
    contact: bool = True
    extra: dict[str, Any] = field(default_factory=dict)

    def overrides(self) -> dict[str, Any]:
        return {
            "simulator.trajectory": {"loop": False, "waypoints": [{"t_s": t, "position_m": p} for t, p in self.waypoints]},
        }


def anchor_points(cfg: Config) -> tuple[list[float], list[float]]:
    """(hover, press) of a config: its trajectory's first waypoint, and that point moved to
    ``PRESS_DEPTH_M`` below its wall along the wall's normal."""
    tr = cfg.simulator.trajectory
    if tr is None or not tr.waypoints:
        raise ValueError("the accuracy benchmark needs simulator.trajectory (its first waypoint is the hover point)")
    hover = np.array(tr.waypoints[0].position_m, dtype=float)
    w = cfg.simulator.wall
    n = np.array(w.normal, dtype=float)
    n /= np.linalg.norm(n)
    height = float(np.dot(hover - np.array(w.point_m), n))
    press = hover - (height + PRESS_DEPTH_M) * n
    return hover.tolist(), press.tolist()


def scenarios(cfg: Config, hold_s: float = 2.0) -> list[Scenario]:
    h = float(hold_s)
    HOVER, PRESS = anchor_points(cfg)
    hx, hy, hz = HOVER

    def at(dx: float, dy: float, dz: float) -> list[float]:
        return [hx + dx, hy + dy, hz + dz]

    SLIDE = [PRESS[0], PRESS[1] + 0.20, PRESS[2]]
    return [
        Scenario(
            "free_space", "free motion in the air (no contact): bias and noise",
            [(1.5, HOVER), (3.0, at(-0.15, -0.15, 0.13)), (4.5, at(0.0, 0.15, 0.03)), (6.0, HOVER)],
            6.0 + 0.5 * h, None, contact=False,
        ),
        Scenario(
            "contact_step", "a fast press onto the table (force step)",
            [(1.5, HOVER), (2.5, HOVER), (2.62, PRESS)],
            2.62 + 1.5 + h, (2.62 + 1.5, 2.62 + 1.5 + h), step_time_s=2.5,
        ),
        Scenario(
            "sustained_push", "press slowly and hold (static contact)",
            [(1.5, HOVER), (3.0, PRESS)],
            3.0 + 1.0 + h, (4.0, 4.0 + h),
        ),
        Scenario(
            "sliding", "press, then slide 20 cm along the table while pushing",
            [(1.5, HOVER), (3.0, PRESS), (3.5, PRESS), (3.5 + 1.0 + h, SLIDE)],
            3.5 + 1.0 + h + 0.5, (3.5 + 0.25 * (1.0 + h), 3.5 + 0.75 * (1.0 + h)),
        ),
        Scenario(
            "payload", "grasp an unmodelled 5 kg payload at 2.5 s and hold it, no contact",
            [(1.5, HOVER)],
            2.5 + 1.0 + h, (3.5, 3.5 + h), step_time_s=2.5, payload_kg=5.0, payload_attach_s=2.5,
        ),
    ]
