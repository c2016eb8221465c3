"""Config loading is strict: each kind of mistake stops start-up with exit code 2 and one
message naming the key path; nothing is started."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from conftest import DELETE, REPO
from proprio.core.config import default_config_path, load_config
from proprio.core.errors import ConfigError


def test_default_config_loads() -> None:
    cfg = load_config(default_config_path())
    assert cfg.joint_names[0] == "j1_azimuth" and len(cfg.joints) == 6
    assert cfg.gateway.rate_hz == 1000.0
    assert cfg.simulator.wall.stiffness_n_per_m == 2.0e5  # YAML 1.2 float "2.0e5", not a string
    assert cfg.robot.urdf.is_absolute() and cfg.robot.urdf.is_file()


CASES: list[tuple[str, dict[str, Any], str, str]] = [
    ("unknown key", {"gateway.rate_hzz": 1000}, "gateway.rate_hzz", "unknown key"),
    ("unknown nested key", {"joints.1.actuator.bore_m": 0.05}, "joints[1].actuator.bore_m", "unknown key"),
    ("wrong type", {"gateway.rate_hz": "fast"}, "gateway.rate_hz", "expected a number"),
    ("wrong type bool", {"simulator.enabled": "yes"}, "simulator.enabled", "true or false"),
    ("out of range high", {"gateway.rate_hz": 10000.0}, "gateway.rate_hz", "<= 4000"),
    ("out of range low", {"gateway.rate_hz": 50.0}, "gateway.rate_hz", ">= 100"),
    ("negative area", {"joints.1.actuator.area_a_m2": -1.0}, "joints[1].actuator.area_a_m2", "> 0"),
    ("missing required", {"joints.0.actuator.displacement_m3_per_rad": DELETE}, "joints[0].actuator.displacement_m3_per_rad", "required"),
    ("unknown actuator kind", {"joints.0.actuator": {"kind": "pneumatic"}}, "joints[0].actuator.kind", "unknown kind"),
    ("unknown estimator", {"estimator.kind": "magic"}, "estimator.kind", "expected one of"),
    ("missing URDF file", {"robot.urdf": "/nonexistent/arm.urdf"}, "robot.urdf", "file not found"),
    ("missing DBC file", {"can.dbc": "/nonexistent/arm.dbc"}, "can.dbc", "file not found"),
    ("unknown tip frame", {"robot.tip_frame": "flange"}, "robot.tip_frame", "flange"),
    ("joint not in URDF", {"joints.2.name": "j3_knee"}, "joints[2].name", "not a movable joint"),
    ("signal not in DBC", {"joints.1.signals.pressure_a": "J2_PresA"}, "joints[1].signals.pressure_a", "not in message"),
    ("frame not in DBC", {"joints.3.frame": "J9_State"}, "joints[3].frame", "not in the DBC"),
    ("bad endpoint", {"gateway.zenoh.listen": ["127.0.0.1:7447"]}, "gateway.zenoh.listen[0]", "explicit endpoint"),
    ("initial q length", {"simulator.initial_q_rad": [0.0, 0.1]}, "simulator.initial_q_rad", "expected 6 values"),
    ("plant friction for unknown joint", {"simulator.friction.j7": {"kind": "lugre"}}, "simulator.friction.j7", "not a configured joint"),
    ("unknown CAN interface", {"can.interface": "socketcann"}, "can.interface", "unknown python-can interface"),
    ("torque std length", {"estimator.wrench.joint_torque_std_nm": [1.0, 2.0]}, "estimator.wrench.joint_torque_std_nm", "expected 6 positive"),
    ("SG order vs window", {"estimator.direct.window": 3, "estimator.direct.polyorder": 3}, "estimator.direct.polyorder", "smaller than"),
    ("unknown estimator section key", {"estimator.sliding.k5": 1.0}, "estimator.sliding.k5", "unknown key"),
    ("non-finite number", {"estimator.momentum.gain_per_s": float("nan")}, "estimator.momentum.gain_per_s", "finite"),
    ("tare without authentication", {"gateway.zenoh.allow_tare": True}, "gateway.zenoh.allow_tare", "needs authentication"),
    ("command without authentication", {"gateway.command.enabled": True}, "gateway.command.enabled", "needs authentication"),
    ("missing Zenoh config file", {"gateway.zenoh.config_file": "/nonexistent/zenoh.json5"}, "gateway.zenoh.config_file", "file not found"),
    (
        "phase lock waits less than its margin",
        {"gateway.phase_lock.enabled": True, "gateway.phase_lock.margin_us": 300.0, "gateway.phase_lock.wait_us": 200.0},
        "gateway.phase_lock.wait_us",
        "above margin_us",
    ),
    (
        "phase lock waits a whole period",
        {"gateway.phase_lock.enabled": True, "gateway.rate_hz": 4000.0, "gateway.phase_lock.wait_us": 400.0},
        "gateway.phase_lock.wait_us",
        "below the period",
    ),
    ("plant above the cycle's priority", {"simulator.realtime_priority": 40}, "simulator.realtime_priority", "below gateway.realtime_priority"),
]


@pytest.mark.parametrize("name,changes,key,text", CASES, ids=[c[0] for c in CASES])
def test_bad_config_names_the_key(write_config: Callable[..., Path], name: str, changes: dict[str, Any], key: str, text: str) -> None:
    path = write_config(changes)
    with pytest.raises(ConfigError) as ei:
        load_config(path)
    assert ei.value.key == key, str(ei.value)
    assert text in ei.value.message, str(ei.value)


@pytest.mark.slow
@pytest.mark.parametrize("name,changes,key,text", [CASES[0], CASES[2], CASES[4], CASES[10], CASES[11]], ids=["unknown", "type", "range", "urdf", "dbc"])
def test_cli_exit_code_2_and_one_line(write_config: Callable[..., Path], name: str, changes: dict[str, Any], key: str, text: str) -> None:
    path = write_config(changes)
    for cmd in (["check-config", str(path)], ["run", "--config", str(path), "--listen", "tcp/127.0.0.1:1"]):
        r = subprocess.run([sys.executable, "-m", "proprio.cli", *cmd], cwd=REPO, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (cmd, r.stdout, r.stderr)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and f"'{key}'" in lines[0] and text in lines[0], r.stderr
        assert "proprio:" not in r.stdout  # nothing was started


@pytest.mark.slow
def test_check_config_ok() -> None:
    r = subprocess.run([sys.executable, "-m", "proprio.cli", "check-config", str(default_config_path())], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("ok:"), r.stdout + r.stderr


def test_invalid_yaml_is_a_config_error(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("robot: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(p)


@pytest.mark.slow
def test_set_override_on_cli(write_config: Callable[..., Path]) -> None:
    r = subprocess.run([sys.executable, "-m", "proprio.cli", "run", "--set", "gateway.rate_hz=99999"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "'gateway.rate_hz'" in r.stderr
