"""The simulated drives give at most the URDF's effort limits; a scenario beyond them is reported."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from proprio.core.config import load_config
from proprio.core.errors import ConfigError
from proprio.simulator.limits import Saturation, actuated_effort_limits
from proprio.simulator.offline import record
from proprio.simulator.plants import make_arm
from proprio.simulator.scenarios import capacity, scenarios


def test_saturation_clips_in_place_and_counts() -> None:
    s = Saturation(np.array([10.0, np.inf, 5.0]))
    tau = np.array([12.0, 1e9, -4.0])
    assert s.clip(tau) is tau and tau.tolist() == [10.0, 1e9, -4.0] and s.last and s.ticks == 1 and s.joint_ticks.tolist() == [1, 0, 0]
    tau[:] = (-20.0, 0.0, -6.0)
    s.clip(tau)
    assert tau.tolist() == [-10.0, 0.0, -5.0] and s.ticks == 2 and s.joint_ticks.tolist() == [2, 0, 1]
    tau[:] = (1.0, 2.0, 3.0)
    s.clip(tau)
    assert not s.last and s.ticks == 2


def _weak_grips6(tmp_path: Path, factor: float) -> Path:
    """grips6 with every URDF effort limit divided by ``factor``; the drives' DBC ranges scaled
    to match (so the plausibility checks still pass)."""
    urdf = (REPO / "configs" / "grips6.urdf").read_text()
    urdf = re.sub(r'effort="([0-9.eE+-]+)"', lambda m: f'effort="{float(m.group(1)) / factor:g}"', urdf)
    (tmp_path / "weak.urdf").write_text(urdf)
    text = (
        (REPO / "configs" / "grips6.yaml")
        .read_text()
        .replace("urdf: grips6.urdf", "urdf: weak.urdf")
        .replace("dbc: grips6.dbc", f"dbc: {REPO / 'configs' / 'grips6.dbc'}")
    )
    path = tmp_path / "weak.yaml"
    path.write_text(text)
    return path


@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
@pytest.mark.parametrize("plant", ["builtin", "mujoco"])
def test_a_press_beyond_the_effort_limits_is_clipped_and_reported(tmp_path: Path, plant: str) -> None:
    cfg_path = _weak_grips6(tmp_path, 8.0)
    base = load_config(cfg_path, {"simulator.plant": plant})
    step = next(s for s in scenarios(base, hold_s=0.3) if s.name == "contact_step")
    cfg = load_config(cfg_path, {**step.overrides(), "simulator.plant": plant})
    arm = make_arm(cfg)
    effort = actuated_effort_limits(arm.robot)
    tau_max = np.zeros(len(effort))

    def watch(k: int, t: float, a: object) -> None:
        np.maximum(tau_max, np.abs(arm.tau_act_nm), out=tau_max)

    rec = record(cfg, step.duration_s, arm, watch)
    assert rec.saturated is not None and rec.saturated.any()  # the fast press asks more than the weakened arm gives
    assert arm.saturation.ticks == int(rec.saturated.sum()) or arm.saturation.ticks == int(rec.saturated.sum()) + 1  # the last advance is after the last sample
    assert np.all(tau_max <= effort * (1 + 1e-12)), (tau_max, effort)


def test_the_reference_robots_do_not_saturate_and_keep_their_scenarios() -> None:
    for name in ("grips6", "pallet4"):
        cfg = load_config(REPO / "configs" / f"{name}.yaml")
        cap = capacity(cfg)
        assert cap.press_depth_m == 0.02 and cap.payload_kg == 5.0, (name, cap)
        assert cap.push_n > 1000.0 and cap.hold_kg > 100.0, (name, cap)


def test_scenarios_fit_a_small_arm(tmp_path: Path) -> None:
    """A weak arm gets a shallower press and a lighter payload than the reference's 2 cm and 5 kg."""
    cfg = load_config(_weak_grips6(tmp_path, 10.0))
    cap = capacity(cfg)
    assert cap.press_depth_m < 0.02 and cap.payload_kg < 5.0, cap
    assert cap.press_depth_m * cfg.simulator.controller.stiffness_n_per_m <= 0.5 * cap.push_n + 1e-9
    payload = next(s for s in scenarios(cfg, hold_s=0.3) if s.name == "payload")
    assert payload.payload_kg == pytest.approx(cap.payload_kg, abs=0.01) and f"{payload.payload_kg:g} kg" in payload.description
    rated = load_config(_weak_grips6(tmp_path, 10.0), {"robot.payload_kg": 0.5})
    assert capacity(rated).payload_kg == 0.5
    with pytest.raises(ConfigError, match=r"simulator.trajectory.waypoints\[0\].*cannot hold itself"):
        capacity(load_config(_weak_grips6(tmp_path, 40.0)))
