"""``proprio init`` on real arms' URDFs (UR5, Franka Panda from example-robot-data): the written
config passes check-config and runs the accuracy benchmark without edits."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, example_robot_urdf
from proprio.bringup.scaffold import init_robot, inspect_urdf
from proprio.core.build import build_plant_robot
from proprio.core.config import load_config
from proprio.core.errors import ConfigError

ARMS = {"ur5": "ur_description/urdf/ur5_robot.urdf", "panda": "panda_description/urdf/panda.urdf"}


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "proprio.cli", *args], cwd=REPO, capture_output=True, text=True, timeout=300)


def test_the_chain_to_the_tip_and_the_joints_to_lock() -> None:
    panda = inspect_urdf(example_robot_urdf(ARMS["panda"]))
    assert [j.name for j in panda.chain] == [f"panda_joint{i}" for i in range(1, 8)]
    assert set(panda.locked) == {"panda_finger_joint1", "panda_finger_joint2"} and panda.tip == "panda_hand_tcp"
    ur5 = inspect_urdf(example_robot_urdf(ARMS["ur5"]), tip="tool0")
    assert len(ur5.chain) == 6 and not ur5.locked and ur5.tip == "tool0"


@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
@pytest.mark.parametrize("arm", sorted(ARMS))
def test_init_writes_a_config_that_checks_and_stands_tool_down(arm: str, tmp_path: Path) -> None:
    r = _cli("init", "--urdf", str(example_robot_urdf(ARMS[arm])), "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    cfg_path = tmp_path / f"{arm}.yaml"
    assert (tmp_path / f"{arm}.dbc").is_file() and "VENDOR" in cfg_path.read_text()
    chk = _cli("check-config", str(cfg_path))
    assert chk.returncode == 0 and "ok:" in chk.stdout and "error" not in chk.stderr, chk.stderr
    cfg = load_config(cfg_path)
    robot = build_plant_robot(cfg)
    data = robot.new_data()
    robot.forward_kinematics(data, np.array(cfg.simulator.initial_q_rad))
    tip = data.oMf[robot.tip_frame_id]
    assert tip.rotation[:, 2] @ np.array([0.0, 0.0, -1.0]) > 0.99  # tool down
    hover = np.array(cfg.simulator.trajectory.waypoints[0].position_m)  # type: ignore[union-attr]
    assert np.linalg.norm(tip.translation - hover) < 1e-3  # the start pose is at the first waypoint
    assert hover[2] - cfg.simulator.wall.point_m[2] == pytest.approx(0.07, abs=1e-5)  # the table below it (6 significant digits in the YAML)
    # every joint's drive range covers its effort limit, within the plausibility checks' factor
    effort = np.array(robot.model.effortLimit)[: robot.nv]
    for j, e in zip(cfg.joints, effort):
        a = j.actuator
        assert a.kind == "electric"
        peak = a.torque_constant_nm_per_a * a.gear_ratio * a.efficiency * 20.0  # the DBC's ±20 A
        assert 1.0 <= peak / e <= 3.0, (j.name, peak, e)


@pytest.mark.slow
@pytest.mark.parametrize("arm", sorted(ARMS))
def test_init_then_a_quick_benchmark(arm: str, tmp_path: Path) -> None:
    from proprio.bench.accuracy import run_benchmark

    init_robot(example_robot_urdf(ARMS[arm]), tmp_path)
    res = run_benchmark(tmp_path / f"{arm}.yaml", quick=True, estimators=("momentum",), conditions=("exact",), log=lambda s: None)
    e = res["conditions"]["exact"]["estimators"]["momentum"]
    assert res["robot"] == arm
    # the estimator sits on the floor of the model's own friction: nothing else is wrong
    assert abs(e["steady_state_error_pct"] - e["floor_pct"]) < 2.0, e
    assert e["scenarios"]["free_space"]["free_space_bias_n"] < 5.0, e["scenarios"]["free_space"]


def test_hydraulic_init(tmp_path: Path) -> None:
    r = init_robot(example_robot_urdf(ARMS["ur5"]), tmp_path, actuators="hydraulic", name="ur5h")
    cfg = load_config(r["config"])
    assert cfg.robot.name == "ur5h" and all(j.actuator.kind == "rotary_vane" and j.signals.pressure_a for j in cfg.joints)


@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
def test_init_errors_name_the_option(tmp_path: Path) -> None:
    urdf = str(example_robot_urdf(ARMS["panda"]))
    not_urdf = tmp_path / "x.urdf"
    not_urdf.write_text("<mujoco/>")
    cases = [
        (["--urdf", str(tmp_path / "missing.urdf"), "--out", str(tmp_path)], "--urdf"),
        (["--urdf", str(not_urdf), "--out", str(tmp_path)], "--urdf"),
        (["--urdf", urdf, "--out", str(tmp_path), "--tip", "no_such_link"], "--tip"),
        (["--urdf", urdf, "--out", str(tmp_path), "--payload-kg", "-1"], "--payload-kg"),
    ]
    for args, option in cases:
        r = _cli("init", *args)
        assert r.returncode == 2 and option in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
    assert _cli("init", "--urdf", urdf, "--out", str(tmp_path)).returncode == 0
    again = _cli("init", "--urdf", urdf, "--out", str(tmp_path))  # nothing is overwritten unasked
    assert again.returncode == 2 and "--force" in again.stderr
    with pytest.raises(ConfigError, match="--actuators"):
        init_robot(Path(urdf), tmp_path, actuators="pneumatic")
