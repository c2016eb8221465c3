"""The accuracy benchmark's scenarios: scripted tip trajectories on the reference arm.

Table top at z = −0.15 m (the default config's wall).  Every scenario starts by
moving to a hover point 7 cm above the table, where the ``tared`` condition zeros
the estimate just before anything touches the tool.  ``hold_s`` scales the holds
(``--quick`` shortens them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

HOVER = [0.80, 0.00, -0.08]
PRESS = [0.80, 0.00, -0.17]  # 2 cm below the table top: ~200 N with the controller's stiffness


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


def scenarios(hold_s: float = 2.0) -> list[Scenario]:
    h = float(hold_s)
    return [
        Scenario(
            "free_space", "free motion in the air (no contact): bias and noise",
            [(1.5, HOVER), (3.0, [0.65, -0.15, 0.05]), (4.5, [0.80, 0.15, -0.05]), (6.0, HOVER)],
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
            [(1.5, HOVER), (3.0, PRESS), (3.5, PRESS), (3.5 + 1.0 + h, [0.80, 0.20, -0.17])],
            3.5 + 1.0 + h + 0.5, (3.5 + 0.25 * (1.0 + h), 3.5 + 0.75 * (1.0 + h)),
        ),
        Scenario(
            "payload", "grasp an unmodelled 5 kg payload at 2.5 s and hold it, no contact",
            [(1.5, HOVER)],
            2.5 + 1.0 + h, (3.5, 3.5 + h), step_time_s=2.5, payload_kg=5.0, payload_attach_s=2.5,
        ),
    ]
