"""The command path (gateway.command): the command wire format, the validator (every rejection
reason counted, NaN never passes, stale → hold), the set point frames (DBC round trip), the
simulator following them, the config checks, and end to end over the virtual bus with the
example haptic master (tools/haptic_master.py) against an authenticated daemon."""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from conftest import HALF_RATE, REPO, Proc, free_port, smooth_plant_overrides, wait_for, write_client_auth, write_usrpwd
from proprio.core.build import build_plant_robot
from proprio.core.config import load_config
from proprio.core.errors import ConfigError, WireFormatError
from proprio.core.wire import CMD_JOINT, CMD_POSE, CommandEncoder, decode_command
from proprio.gateway.command import HOLDING, IDLE, REASONS, TRACKING, CommandPath, build_setpoint_frames, mapping_from_config

CONFIGS = REPO / "configs"
PERIOD_NS = 1_000_000


@pytest.fixture(scope="module")
def grips6() -> Any:
    return load_config(CONFIGS / "grips6.yaml")


@pytest.fixture(scope="module")
def robot(grips6: Any) -> Any:
    return build_plant_robot(grips6)


def _with_command(cfg: Any, **changes: Any) -> Any:
    """The config with gateway.command fields replaced (``limits=..``, ``mode=..``)."""
    cmd = dataclasses.replace(cfg.gateway.command, **changes)
    return dataclasses.replace(cfg, gateway=dataclasses.replace(cfg.gateway, command=cmd))


class Rig:
    """A CommandPath driven by hand: simulated monotonic and wall clocks, cycles without a bus."""

    def __init__(self, cfg: Any, robot: Any) -> None:
        self.cp = CommandPath(cfg, robot, PERIOD_NS * 1e-9)
        self.q0 = np.array(cfg.simulator.initial_q_rad)
        self.t_ns = 1_000_000_000
        self.wall_ns = time.time_ns()
        self.enc = CommandEncoder(self.cp.mode, self.cp.n)
        self.x0 = self.cp._tip(self.q0)[0]

    def cycle(self, n: int = 1, q_valid: bool = True) -> None:
        for _ in range(n):
            self.t_ns += PERIOD_NS
            self.wall_ns += PERIOD_NS
            self.cp.cycle(self.t_ns, PERIOD_NS * 1e-9, self.q0, q_valid, None)

    def pose(self, slave_x: np.ndarray, **kw: Any) -> str | None:
        """Command the slave tip position ``slave_x`` (through the inverse mapping)."""
        return self.send(self.cp.mapping.master_position_m(slave_x), **kw)

    def send(self, values: Any, sample_ns: int | None = None, payload: bytes | None = None) -> str | None:
        s = self.wall_ns if sample_ns is None else sample_ns
        return self.cp.submit(self.enc.pack(values, s, s) if payload is None else payload, self.t_ns, self.wall_ns)


def test_command_wire_format_round_trip_and_layout() -> None:
    enc = CommandEncoder(CMD_POSE)
    b = enc.pack([0.01, -0.02, 0.03], 123, 456)
    assert len(b) == 88 and b[0] == 1 and b[1] == CMD_POSE
    c = decode_command(b)
    assert c.seq == 0 and c.sample_time_ns == 123 and c.publish_time_ns == 456 and not c.has_orientation
    assert c.values == (0.01, -0.02, 0.03, 0.0, 0.0, 0.0, 1.0)
    assert struct.unpack_from("<I", b, 4)[0] == 7 and struct.unpack_from("<3d", b, 32) == (0.01, -0.02, 0.03)
    j = CommandEncoder(CMD_JOINT, 6)
    b = j.pack(np.arange(6) * 0.1, 1, 2)
    assert len(b) == 32 + 48 and decode_command(b).values == tuple(np.arange(6) * 0.1)
    assert j.seq == 1
    for bad in (b[:20], b[:-1], b + b"\0"):
        with pytest.raises(WireFormatError, match="^malformed"):
            decode_command(bad)
    with pytest.raises(WireFormatError, match="^version"):
        decode_command(bytes([2]) + b[1:])


def test_each_rejection_reason_is_counted(grips6: Any, robot: Any) -> None:
    r = Rig(grips6, robot)
    cp = r.cp
    assert r.pose(r.x0) == "not_ready", "nothing to engage from before a valid joint state"
    r.cycle()
    here = r.x0 + np.array([0.0, 0.0, -0.01])
    good = r.enc.pack(cp.mapping.master_position_m(here), r.wall_ns, r.wall_ns)
    assert r.send(None, payload=good) is None and cp.accepted == 1
    cases: list[tuple[str, Callable[[], str | None]]] = [
        ("malformed", lambda: r.send(None, payload=good[:40])),
        ("version", lambda: r.send(None, payload=bytes([9]) + good[1:])),
        ("mode", lambda: r.send(None, payload=CommandEncoder(CMD_JOINT, 6).pack(r.q0, r.wall_ns, r.wall_ns))),
        ("non_finite", lambda: r.pose(here + np.array([math.nan, 0.0, 0.0]))),
        ("seq", lambda: r.send(None, payload=good)),  # a replay of an accepted command
        ("timestamp", lambda: r.pose(here, sample_ns=r.wall_ns - 10**9)),
        ("workspace", lambda: r.pose(np.array([0.1, 0.0, 0.0]))),
        ("step", lambda: r.pose(here + np.array([0.0, 0.08, 0.0]))),
    ]
    for reason, fn in cases:
        before = dict(cp.rejected)
        assert fn() == reason
        assert cp.rejected[reason] == before[reason] + 1
        assert sum(cp.rejected.values()) == sum(before.values()) + 1, reason
    # unreachable: a wide box and step so that only the IK can refuse it
    wide = _with_command(
        grips6, limits=dataclasses.replace(grips6.gateway.command.limits, workspace_min_m=(-9.0, -9.0, -9.0), workspace_max_m=(9.0, 9.0, 9.0), max_step_m=20.0)
    )
    w = Rig(wide, robot)
    w.cycle()
    assert w.pose(np.array([3.0, 0.0, 0.0])) == "unreachable" and w.cp.rejected["unreachable"] == 1
    # joint mode: limits and step
    jm = Rig(_with_command(grips6, mode="joint"), robot)
    jm.cycle()
    lo, hi, _ = robot.limits()
    assert jm.send(jm.q0 + 0.05) is None
    assert jm.send(np.where(np.arange(6) == 1, hi[1] + 0.01, jm.q0)) == "joint_limits"
    assert jm.send(jm.q0 + np.array([0.5, 0, 0, 0, 0, 0])) == "step"
    assert jm.cp.rejected["joint_limits"] == 1 and jm.cp.rejected["step"] == 1 and jm.cp.accepted == 1
    st = jm.cp.status()
    assert set(st["rejected"]) == set(REASONS) and st["rejected_total"] == 2
    json.dumps(cp.status())  # status is plain JSON


def test_nan_or_garbage_never_passes(grips6: Any, robot: Any) -> None:
    """NaN/inf in any position of a pose or a joint command, and random bytes, are rejected;
    the set point stays finite; nothing raises."""
    rng = np.random.default_rng(4)
    for mode in ("pose", "joint"):
        r = Rig(_with_command(grips6, mode=mode), robot)
        r.cycle()
        base = list(r.cp.mapping.master_position_m(r.x0)) + [0.0, 0.0, 0.0, 1.0] if mode == "pose" else list(r.q0)
        flags = 1 if mode == "pose" else 0
        for i in range(len(base)):
            for bad in (math.nan, math.inf, -math.inf):
                v = list(base)
                v[i] = bad
                assert r.cp.submit(r.enc.pack(v, r.wall_ns, r.wall_ns, flags), r.t_ns, r.wall_ns) == "non_finite"
        for _ in range(300):
            n = int(rng.integers(0, 120))
            assert r.cp.submit(bytes(rng.integers(0, 256, n, dtype=np.uint8)), r.t_ns, r.wall_ns) is not None
        # a NaN sneaking in as a perfectly framed payload with random header bits
        assert r.cp.accepted == 0 and r.cp.state == IDLE and r.cp.rejected["internal"] == 0
        r.cycle(5)
        assert np.isfinite(r.cp.q_set_rad).all()


def test_slew_is_bounded_and_stale_commands_hold(grips6: Any, robot: Any) -> None:
    r = Rig(grips6, robot)
    cp = r.cp
    r.cycle()
    target = r.x0 + np.array([0.0, 0.0, -0.04])
    assert r.pose(target) is None
    tips = []
    for _ in range(60):  # 60 ms, commands refreshed every cycle (same target, new seq)
        r.cycle()
        tips.append(cp._tip(cp.q_set_rad)[0])
        assert r.pose(target) is None
    speed = np.linalg.norm(np.diff(np.array(tips), axis=0), axis=1) / 1e-3
    vmax = grips6.gateway.command.limits.max_speed_m_s
    assert speed.max() <= 1.1 * vmax and speed.max() > 0.5 * vmax, speed.max()
    assert cp.state == TRACKING
    # no command for longer than timeout_ms: hold where the set point is, counted
    q_before = cp.q_set_rad.copy()
    r.cycle(int(grips6.gateway.command.limits.timeout_ms) + 2)
    assert cp.state == HOLDING and cp.holds == 1
    held = cp.q_set_rad.copy()
    assert np.abs(held - q_before).max() <= 1.0 * 0.101  # it moved at most until the timeout
    r.cycle(200)
    assert np.array_equal(cp.q_set_rad, held), "holding: the set point must not move"
    # a fresh command is measured from the held set point: the old target (4 cm below) is a jump now
    x_held = cp._tip(held)[0]
    assert r.pose(x_held + np.array([0.0, 0.0, -0.06])) == "step"
    assert r.pose(x_held + np.array([0.0, 0.0, -0.005])) is None
    r.cycle()
    assert cp.state == TRACKING and cp.status()["timeouts"] == 1


def test_commands_that_overtake_the_engaging_one_still_start_from_the_measured_q(grips6: Any, robot: Any) -> None:
    """Two commands accepted before the cycle runs (Zenoh's thread is faster than the cycle):
    the set point still starts at the measured joint positions, never at 0 (it once did, and
    the simulated arm flew toward q = 0)."""
    r = Rig(grips6, robot)
    cp = r.cp
    r.cycle()
    q_meas = cp.q_meas_rad.copy()
    assert np.abs(q_meas).max() > 0.1
    assert r.pose(r.x0 + np.array([0.0, 0.0, -0.001])) is None
    assert r.pose(r.x0 + np.array([0.0, 0.0, -0.002])) is None  # overtakes the engaging command's slot
    r.cycle()
    assert cp.state == TRACKING
    assert np.abs(cp.q_set_rad - q_meas).max() < 0.01, (cp.q_set_rad, q_meas)


def test_setpoint_frames_round_trip_through_the_dbc(grips6: Any) -> None:
    """The gateway's packed set point frames decode (cantools, and the simulator's decoder) to
    the set point within one quantum; the counter counts."""
    from proprio.drivers.dbc import load_dbc
    from proprio.simulator.runner import _setpoint_decoders

    for cfg in (grips6, load_config(CONFIGS / "pallet4.yaml")):
        frames = build_setpoint_frames(cfg)
        db = load_dbc(cfg.can.dbc)
        sim = _setpoint_decoders(cfg)
        n = len(cfg.joints)
        assert len(frames) == (n + 1) // 2 and set(sim) == {f.msg.arbitration_id for f in frames}
        rng = np.random.default_rng(1)
        for k in range(40):
            q = rng.uniform(-3.0, 3.0, n)
            got = np.full(n, np.nan)
            for f in frames:
                f.pack(q)
                msg = db.get_message_by_frame_id(f.msg.arbitration_id)
                assert msg.senders == ["GATEWAY"] and len(f.msg.data) == msg.length
                ref = msg.decode(bytes(f.msg.data), decode_choices=False)
                counter = [s.name for s in msg.signals if s.name.endswith("SetCounter")][0]
                assert ref[counter] == k % 16
                codec, joints = sim[f.msg.arbitration_id]
                for (i, off, sc), v in zip(joints, codec.decode(f.msg.data)):
                    got[i] = v * sc + off
                    assert float(ref[cfg.joints[i].setpoint.position]) == pytest.approx(v, abs=1e-12)
            quantum = db.get_message_by_name(cfg.joints[0].setpoint.frame).signals[0].scale
            assert np.abs(got - q).max() <= 0.5 * quantum + 1e-12


@pytest.mark.slow
def test_the_simulator_follows_setpoint_frames_and_holds(grips6: Any, robot: Any) -> None:
    """Over a virtual bus: without set points the arm plays its script; with them it follows
    FK(set point) (a set point 2 cm under the table gives ≈ Kp·depth); when they stop it holds."""
    from proprio.simulator.runner import SimRunner

    cfg = load_config(CONFIGS / "grips6.yaml", smooth_plant_overrides())
    chan = f"cmd-test-{free_port()}"
    gw_bus, sim_bus = can.Bus(interface="virtual", channel=chan), can.Bus(interface="virtual", channel=chan)
    try:
        sim = SimRunner(cfg, sim_bus)
        arm = sim.arm
        for _ in range(200):
            sim.step(0, 1e-3, False)
        assert not arm.following and arm.setpoint_updates == 0
        frames = build_setpoint_frames(cfg)
        cp = CommandPath(cfg, robot, 1e-3)
        ik = cp.ik
        q_now = arm.plant.q.copy()
        r_now = ik.tip_pose(q_now).rotation.copy()
        wall_z = cfg.simulator.wall.point_m[2]
        waypoints = [np.array([0.80, 0.0, -0.08]), np.array([0.80, 0.0, wall_z - 0.02])]
        q_set = q_now
        truth: Any = None
        for target, steps in ((waypoints[0], 1500), (waypoints[1], 1500)):
            q_set = ik.solve(q_set, target, r_now)
            assert ik.residual_m < 1e-4
            for _ in range(steps):
                for f in frames:
                    f.pack(q_set)
                    gw_bus.send(f.msg)
                sim.step(0, 1e-3, False)
            assert arm.following
            if target is waypoints[0]:
                _, truth = arm.sense()
                assert np.linalg.norm(ik.tip_pose(truth.q_rad).translation - target) < 0.005
        _, truth = arm.sense()
        kp, kw = cfg.simulator.controller.stiffness_n_per_m, cfg.simulator.wall.stiffness_n_per_m
        expected = kp * kw / (kp + kw) * 0.02
        assert truth.in_contact and truth.wrench_env[2] == pytest.approx(expected, rel=0.15), (truth.wrench_env, expected)
        # the set points stop: the arm holds the last one
        x_hold = ik.tip_pose(truth.q_rad).translation.copy()
        for _ in range(500):
            sim.step(0, 1e-3, False)
        _, truth = arm.sense()
        assert np.linalg.norm(ik.tip_pose(truth.q_rad).translation - x_hold) < 0.002
        assert sim.setpoint_frames == 3 * 3000 and sim.setpoint_errors == 0
    finally:
        gw_bus.shutdown()
        sim_bus.shutdown()


# --------------------------------------------------------------------- config
CONFIG_CASES: list[tuple[str, dict[str, Any], str, str]] = [
    ("enabled without authentication", {"gateway.command.enabled": True}, "gateway.command.enabled", "needs authentication"),
    ("unknown mode", {"gateway.command.mode": "torque"}, "gateway.command.mode", "expected one of"),
    ("empty workspace", {"gateway.command.limits.workspace_min_m": [0.3, 0.6, -0.2]}, "gateway.command.limits.workspace_min_m", "axis y"),
    ("bad key", {"gateway.command.key": "a b"}, "gateway.command.key", "plain key"),
    ("non-positive scale", {"gateway.command.mapping.scale": 0.0}, "gateway.command.mapping.scale", "> 0"),
    ("unknown limit", {"gateway.command.limits.max_accel": 1.0}, "gateway.command.limits.max_accel", "unknown key"),
    ("timeout out of range", {"gateway.command.limits.timeout_ms": 0.0}, "gateway.command.limits.timeout_ms", "> 0"),
    ("setpoint frame not in DBC", {"joints.2.setpoint.frame": "J9_Setpoint"}, "joints[2].setpoint.frame", "not in the DBC"),
    ("setpoint signal not in frame", {"joints.2.setpoint.position": "J9_SetPosition"}, "joints[2].setpoint.position", "not in message"),
    ("setpoint on a sensor frame", {"joints.0.setpoint.frame": "J1_State"}, "joints[0].setpoint.frame", "sensor frame"),
    ("counters differ in one frame", {"joints.1.setpoint.counter": None}, "joints[1].setpoint.counter", "same frame"),
]


@pytest.mark.parametrize("name,changes,key,text", CONFIG_CASES, ids=[c[0] for c in CONFIG_CASES])
def test_command_config_errors_name_the_key(write_config: Callable[..., Path], name: str, changes: dict[str, Any], key: str, text: str) -> None:
    with pytest.raises(ConfigError) as ei:
        load_config(write_config(changes))
    assert ei.value.key == key and text in ei.value.message, str(ei.value)


@pytest.mark.slow
def test_enabling_needs_setpoint_signals_and_authentication(write_config: Callable[..., Path], tmp_path: Path) -> None:
    auth = write_usrpwd(tmp_path, {"haptic": "pw"})
    cfg = load_config(write_config({"gateway.command.enabled": True, "gateway.zenoh.config_file": str(auth)}))
    assert cfg.gateway.command.enabled
    with pytest.raises(ConfigError) as ei:
        load_config(write_config({"gateway.command.enabled": True, "gateway.zenoh.config_file": str(auth), "joints.3.setpoint": None}))
    assert ei.value.key == "joints[3].setpoint" and "gateway.command.enabled" in ei.value.message
    # the CLI: exit 2, one line naming the key, nothing started (and --listen cannot sneak past it)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "proprio.cli",
            "run",
            "--config",
            str(write_config()),
            "--listen",
            f"tcp/127.0.0.1:{free_port()}",
            "--set",
            "gateway.command.enabled=true",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "'gateway.command.enabled'" in lines[0] and "needs authentication" in lines[0], r.stdout + r.stderr


# --------------------------------------------------------------------- set point layouts (the one DBC plan)
GRIPS6_DBC = (REPO / "configs" / "grips6.dbc").read_text()
# J12_Setpoint with Motorola (big-endian) position signals and counter, as some drives want them
BIG_ENDIAN_SETPOINT = (
    GRIPS6_DBC.replace(" SG_ J1_SetPosition : 0|24@1- ", " SG_ J1_SetPosition : 7|24@0- ")
    .replace(" SG_ J2_SetPosition : 24|24@1- ", " SG_ J2_SetPosition : 31|24@0- ")
    .replace(" SG_ J12_SetCounter : 56|4@1+ ", " SG_ J12_SetCounter : 63|4@0+ ")
)
# a float counter (a 16-byte frame to hold it), a multiplexed set point frame, a zero DBC scale
FLOAT_COUNTER = (
    GRIPS6_DBC.replace("BO_ 305 J12_Setpoint: 8 GATEWAY", "BO_ 305 J12_Setpoint: 16 GATEWAY").replace(
        " SG_ J12_SetCounter : 56|4@1+ ", " SG_ J12_SetCounter : 64|32@1+ "
    )
    + "SIG_VALTYPE_ 305 J12_SetCounter : 1;\n"
)
MUX_SETPOINT = GRIPS6_DBC.replace(" SG_ J12_SetCounter : 56|4@1+ ", " SG_ J12_SetCounter M : 56|4@1+ ").replace(
    " SG_ J2_SetPosition : 24|24@1- ", " SG_ J2_SetPosition m1 : 24|24@1- "
)
ZERO_SCALE_SETPOINT = GRIPS6_DBC.replace(" SG_ J2_SetPosition : 24|24@1- (5.992112452678286e-06,0) ", " SG_ J2_SetPosition : 24|24@1- (0,0) ")
# a sensor status signal of 64 bits (a CAN FD frame of 16 bytes): values past what the store holds exactly
WIDE_STATUS = GRIPS6_DBC.replace("BO_ 275 J3_State: 8 ARM", "BO_ 275 J3_State: 16 ARM").replace(" SG_ J3_Status : 60|4@1+ ", " SG_ J3_Status : 64|64@1+ ")


def _dbc_variant(tmp_path: Path, text: str, name: str) -> Path:
    assert text != GRIPS6_DBC, "the variant changed nothing"
    p = tmp_path / name
    p.write_text(text)
    return p


def _check_config(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "proprio.cli", "check-config", str(path)], cwd=REPO, capture_output=True, text=True, timeout=120)


@pytest.mark.slow
def test_a_big_endian_setpoint_passes_check_config_and_runs(write_config: Callable[..., Path], tmp_path: Path) -> None:
    """Motorola set point signals (refused with a traceback at start-up before the one codec):
    check-config says ok, the daemon with the command path enabled builds and runs, and its
    frames decode (cantools, and the simulator's reader) to the set point within a quantum,
    the counter counting."""
    from conftest import run_cycles
    from proprio.drivers.dbc import load_dbc
    from proprio.gateway.daemon import Gateway
    from proprio.simulator.runner import _setpoint_decoders

    dbc = _dbc_variant(tmp_path, BIG_ENDIAN_SETPOINT, "be.dbc")
    auth = write_usrpwd(tmp_path, {"haptic": "pw"})
    path = write_config({"can.dbc": str(dbc), "gateway.command.enabled": True, "gateway.zenoh.config_file": str(auth), **HALF_RATE})
    r = _check_config(path)
    assert r.returncode == 0 and r.stdout.startswith("ok:"), r.stdout + r.stderr
    cfg = load_config(path)
    db = load_dbc(dbc)
    assert db.get_message_by_name("J12_Setpoint").get_signal_by_name("J1_SetPosition").byte_order == "big_endian"
    gw = Gateway(cfg, listen=[f"tcp/127.0.0.1:{free_port()}"], status_sink=lambda line: None)
    assert gw.command is not None
    frames, sim = gw.command.frames, _setpoint_decoders(cfg)
    rng = np.random.default_rng(3)
    quantum = db.get_message_by_name("J12_Setpoint").get_signal_by_name("J1_SetPosition").scale
    for k in range(20):
        q = rng.uniform(-3.0, 3.0, len(cfg.joints))
        for f in frames:
            f.pack(q)
            msg = db.get_message_by_frame_id(f.msg.arbitration_id)
            ref = msg.decode(bytes(f.msg.data), decode_choices=False)
            codec, joints = sim[f.msg.arbitration_id]
            for (i, off, sc), v in zip(joints, codec.decode(f.msg.data)):
                assert float(ref[cfg.joints[i].setpoint.position]) == v  # the plan's decode is cantools'
                assert abs(v * sc + off - q[i]) <= 0.5 * quantum + 1e-12
            counter = next(s.name for s in msg.signals if s.name.endswith("SetCounter"))
            assert ref[counter] == k % 16
    st = run_cycles(gw, 100)
    assert st["command"]["enabled"] and st["command"]["state"] == "idle" and st["command"]["send_errors"] == 0


SETPOINT_LAYOUT_CASES: list[tuple[str, str, dict[str, Any], str, str]] = [
    ("a float counter", FLOAT_COUNTER, {}, "joints[0].setpoint.counter", "integer signal"),
    ("a multiplexed set point frame", MUX_SETPOINT, {}, "joints[0].setpoint.frame", "multiplexed"),
    ("a zero DBC scale", ZERO_SCALE_SETPOINT, {}, "joints[1].setpoint.position", "scale 0"),
    ("a zero position scale", GRIPS6_DBC + " ", {"joints.2.position_scale": 0.0}, "joints[2].position_scale", "non-zero"),
]


@pytest.mark.parametrize("name,text,changes,key,words", SETPOINT_LAYOUT_CASES, ids=[c[0] for c in SETPOINT_LAYOUT_CASES])
def test_a_setpoint_layout_no_path_can_encode_is_a_config_error(
    write_config: Callable[..., Path], tmp_path: Path, name: str, text: str, changes: dict[str, Any], key: str, words: str
) -> None:
    """load_config (check-config's first step) names the key, whether or not the command path is on."""
    path = write_config({"can.dbc": str(_dbc_variant(tmp_path, text, "x.dbc")), **changes})
    with pytest.raises(ConfigError) as ei:
        load_config(path)
    assert ei.value.key == key and words in ei.value.message, str(ei.value)


@pytest.mark.slow
def test_impossible_layouts_exit_2_at_check_config_naming_the_key(write_config: Callable[..., Path], tmp_path: Path) -> None:
    """The CLI: one line naming the key, exit 2 (the systemd unit's no-restart status), no
    traceback — for a set point frame (load_config) and for a sensor status signal the store
    cannot hold exactly (64 bits: build_ingest)."""
    for text, key in ((MUX_SETPOINT, "joints[0].setpoint.frame"), (WIDE_STATUS, "joints[2].signals.status")):
        r = _check_config(write_config({"can.dbc": str(_dbc_variant(tmp_path, text, "bad.dbc"))}))
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and len(lines) == 1 and f"'{key}'" in lines[0] and "Traceback" not in r.stderr, r.stdout + r.stderr


# --------------------------------------------------------------------- end to end
KEY_PREFIX = "proprio/grips6"
START_TIMEOUT_S = 30.0


def _tips(robot: Any, samples: list[tuple[int, Any]], t0_ns: int, t1_ns: int) -> np.ndarray:
    """True tip positions (FK of the simulator's true q) sampled between two wall-clock times."""
    data = robot.new_data()
    out = []
    for _, s in samples:
        if t0_ns <= s.sample_time_ns <= t1_ns:
            robot.forward_kinematics(data, s.arrays[0])
            out.append(data.oMf[robot.tip_frame_id].translation.copy())
    return np.array(out)


@pytest.mark.slow
def test_end_to_end_the_master_drives_the_slave_into_the_table(spawn: Callable[..., Proc], write_config: Callable[..., Path], tmp_path: Path) -> None:
    """A daemon with the embedded simulator and the command path on (usrpwd); the example client
    tools/haptic_master.py drives it down onto the table, pushes and lifts.  The simulator's truth
    (tip from its true q, its true wall force) shows the slave tracked the commands and the force
    rendered to the master is the true one within the e2e accuracy tolerance; afterwards the
    stale command is held, and invalid commands are rejected (counted) while the slave holds."""
    import collections

    from proprio.core.client import GatewayClient
    from proprio.core.wire import decode_joint

    daemon_file = write_usrpwd(tmp_path, {"haptic": "haptic-secret", "tester": "tester-secret"})
    haptic = write_client_auth(tmp_path, "haptic", "haptic-secret")
    tester = write_client_auth(tmp_path, "tester", "tester-secret")
    # at half the default rates: with the command path's IK (Zenoh's thread), the simulator (its own
    # thread) and the cycle sharing one GIL, a daemon at 1 kHz on a slower host ran
    # ~300 cycles a second in the push, most of them warming up after a stall: what this test checks
    # (tracking, the rendered force, the hold, the rejections) does not depend on the rate
    cfg_path = write_config({**smooth_plant_overrides(), **HALF_RATE, "gateway.command.enabled": True, "gateway.zenoh.config_file": str(daemon_file)})
    cfg = load_config(cfg_path)
    robot = build_plant_robot(cfg)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rec_dir = tmp_path / "rec"
    gw = spawn("run", "--config", str(cfg_path), "--listen", endpoint, "--record", str(rec_dir))
    client = GatewayClient([endpoint], KEY_PREFIX, truth=True, connect_timeout_s=START_TIMEOUT_S, zenoh_config=tester)
    truth_q: collections.deque[tuple[int, Any]] = collections.deque(maxlen=60000)
    sub = client.session.declare_subscriber(
        f"{KEY_PREFIX}/truth/joint_state", lambda s: truth_q.append((time.time_ns(), decode_joint(s.payload.to_bytes(), 3)))
    )
    master: subprocess.Popen[str] | None = None
    try:
        wait_for(lambda: (w := client.latest()) is not None and w.valid, START_TIMEOUT_S, "a valid wrench", gw)
        st = wait_for(lambda: (x := client.status()) is not None and "simulator" in x and x, 5.0, "a status from the monitor")
        assert st["command"]["enabled"] and st["command"]["state"] == "idle" and not st["simulator"]["following_setpoints"]
        client.clear()
        t_run = time.monotonic()
        master = subprocess.Popen(
            [
                sys.executable,
                str(REPO / "examples" / "haptic_master.py"),
                "--config",
                str(cfg_path),
                "--connect",
                endpoint,
                "--zenoh-config",
                str(haptic),
                "--duration",
                "8",
                "--rate-hz",
                "250",
                "--json",
            ],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        out, _ = master.communicate(timeout=90)
        run_s = time.monotonic() - t_run
        assert master.returncode == 0, out
        report = json.loads(out.strip().splitlines()[-1])
        assert "felt F" in out
        phases = {p["phase"]: p for p in report["phases"]}
        assert {"approach", "hover", "press", "push", "lift", "hover_end"} <= set(phases), out
        # every command arrived (status is the monitor's, up to a status period old: wait for it)
        st = wait_for(
            lambda: (x := client.status()) is not None and x["command"]["accepted"] + x["command"]["rejected_total"] >= 0.98 * report["sent"] and x,
            5.0,
            "the commands counted",
            gw,
        )
        cs = st["command"]
        assert cs["rejected_total"] <= 0.01 * report["sent"], cs  # none expected
        # (1) the slave tracked: hovering above the table, then on the table under the push
        samples = list(truth_q)
        hov = phases["hover"]
        tips = _tips(robot, samples, hov["end_ns"] - 200_000_000, hov["end_ns"])
        # (the truth streams are batched and dropped under congestion: this loaded VM loses some)
        assert len(tips) > 20 and np.linalg.norm(tips - np.array(hov["slave_target_m"]), axis=1).max() < 0.01, (tips[-1], out, st)
        push = phases["push"]
        t_a, t_b = push["start_ns"] + 1_000_000_000, push["end_ns"]
        tips = _tips(robot, samples, t_a, t_b)
        target = np.array(push["slave_target_m"])
        wall_z = cfg.simulator.wall.point_m[2]
        assert len(tips) > 200
        assert np.abs(tips[:, :2] - target[:2]).max() < 0.01 and np.abs(tips[:, 2] - wall_z).max() < 0.005, (tips.mean(axis=0), target)
        # (2) the wall force: ≈ Kp·depth (in series with the wall's stiffness), and rendered to the
        # master as the true one (its accuracy is checked on the recording below: every cycle's
        # wrench and truth, where Zenoh, under congestion, sheds samples to a slow subscriber)
        _, truths = client.snapshot()
        f_true = np.array([s.force_n for _, s in truths if t_a <= s.sample_time_ns <= t_b])
        assert len(f_true) > 20, len(f_true)
        felt = np.array(report["felt_push_mean_n"])
        assert felt[2] == pytest.approx(cfg.gateway.command.mapping.force_scale * np.median(f_true[:, 2]), rel=0.10)
        # (3) the master stopped: the command goes stale, the set point is held, the slave holds
        st = wait_for(lambda: (x := client.status()) is not None and x["command"]["state"] == "holding" and x, 5.0, "the stale hold")
        assert st["command"]["timeouts"] >= 1 and st["simulator"]["following_setpoints"]
        held_q = np.array(st["command"]["q_set_rad"])
        # (4) invalid commands are rejected and counted; the slave stays where it is
        before = st["command"]["rejected"]
        last_seq = st["command"]["last_seq"]
        pub = client.session.declare_publisher(f"{KEY_PREFIX}/command")
        enc = CommandEncoder(CMD_POSE)
        mapping = mapping_from_config(cfg)
        x_held = np.array(st["command"]["setpoint_tip_m"])
        now = time.time_ns()
        enc.seq = last_seq + 1
        bad = {
            "non_finite": enc.pack([math.nan, 0.0, 0.0], now, now),
            "step": enc.pack(mapping.master_position_m(x_held + np.array([0.0, 0.2, 0.0])), now, now),
            "workspace": enc.pack(mapping.master_position_m(np.array([0.8, 0.0, -0.4])), now, now),
            "malformed": b"\x01\x01" + bytes(10),
            "version": bytes([7]) + enc.pack(mapping.master_position_m(x_held), now, now)[1:],
        }
        enc.seq = 0
        bad["seq"] = enc.pack(mapping.master_position_m(x_held), now, now)
        tips_before = _tips(robot, list(truth_q), now - 300_000_000, now)
        for payload in bad.values():
            pub.put(payload)
        st = wait_for(
            lambda: (x := client.status()) is not None and all(x["command"]["rejected"][r] > before[r] for r in bad) and x, 5.0, "every invalid command counted"
        )
        assert all(st["command"]["rejected"][r] == before[r] + 1 for r in bad), (st["command"]["rejected"], before)
        assert st["command"]["state"] == "holding" and np.array_equal(np.array(st["command"]["q_set_rad"]), held_q)
        t_after = time.time_ns()
        wait_for(lambda: truth_q and truth_q[-1][1].sample_time_ns > t_after + 300_000_000, 5.0, "0.3 s more of truth")
        tips_after = _tips(robot, list(truth_q), t_after, t_after + 300_000_000)
        assert np.linalg.norm(tips_after - tips_before.mean(axis=0), axis=1).max() < 0.002
        assert st["command"]["cycle_us"]["mean"] > 0.0
        print(f"\ncommand path: client ran {run_s:.1f} s; cycle cost {st['command']['cycle_us']}; IK {st['command']['ik_us']}")
        pub.undeclare()
    finally:
        if master is not None and master.poll() is None:
            master.kill()
            master.communicate(timeout=5)
        sub.undeclare()
        client.close()
    rc, _, out = gw.stop(signal.SIGTERM, timeout_s=10.0)
    assert rc == 0, out
    # (5) the recording holds the set point sent each cycle once engaged: it starts where the
    # arm was (never at 0), tracks the push target, and is marked holding after the master left
    # the rendered force within the e2e accuracy tolerance: every valid wrench of the push
    # against the simulator's truth of its sample time (read from the recording, which holds
    # every cycle: on a slower host, loaded, the Zenoh subscriber above got 5-234 of
    # the push window's ~1000 cycles at 1 kHz, 63-75 with a CPU hog beside it)
    from test_recording import match_truth

    from proprio.recording import schemas
    from proprio.recording.reader import read_topic

    def stamp_ns(m: Any) -> int:
        return int(m.data["header"]["stamp"]["sec"]) * 1_000_000_000 + int(m.data["header"]["stamp"]["nsec"])

    rec_truth = read_topic(rec_dir, schemas.TRUTH)
    rec_push = [m for m in read_topic(rec_dir, schemas.WRENCH) if t_a <= stamp_ns(m) <= t_b]
    f_est, f_tr, valid = match_truth([m.data for m in rec_push], [m.data for m in rec_truth])
    assert len(f_est) == len(rec_push) and valid.sum() > 100, (
        int(valid.sum()),
        len(f_est),
        len(rec_push),
        collections.Counter(tuple(m.data["flags_text"]) for m in rec_push),
        out[-1500:],
    )
    rel = np.linalg.norm(f_est[valid] - f_tr[valid], axis=1) / np.linalg.norm(f_tr[valid], axis=1)
    assert np.median(rel) < 0.10, np.median(rel)
    print(f"command path: push error median {np.median(rel):.3f} over {int(valid.sum())} valid of {len(rec_push)} recorded cycles")
    f_push_true_n = float(
        np.median([m.data["wrench"]["force"]["z"] for m in rec_truth if t_a <= stamp_ns(m) <= t_b])
    )  # ≈ Kp·depth of the set point sent (below)
    sp = read_topic(rec_dir, schemas.SETPOINT)
    js = read_topic(rec_dir, schemas.JOINT_STATE)
    assert len(sp) > 3000, len(sp)
    first = np.array(sp[0].data["position"])
    q_then = [m.data["position"] for m in js if m.log_time_ns <= sp[0].log_time_ns][-1]
    assert np.abs(first - np.array(q_then)).max() < 0.05, (first, q_then)
    in_push = [m for m in sp if push["start_ns"] + 1_000_000_000 <= m.log_time_ns <= push["end_ns"]]
    assert in_push and all(m.data["valid"] for m in in_push)
    data = robot.new_data()
    robot.forward_kinematics(data, np.array(in_push[-1].data["position"]))
    x_sent = data.oMf[robot.tip_frame_id].translation.copy()
    assert np.linalg.norm(x_sent - np.array(push["slave_target_m"])) < 0.005
    # the wall force is Kp·depth (in series with the wall's stiffness) of the set point actually
    # sent — the IK may stop a few mm short of the master's target (residual ≤ ik.max_residual_m,
    # more near the joint limits, depending on the pose at engagement)
    kp, kw = cfg.simulator.controller.stiffness_n_per_m, cfg.simulator.wall.stiffness_n_per_m
    # An upper bound, less what the joints' static friction holds: the arm comes to rest moving
    # down, friction opposing it, and sticks with part of the push held (seen now and then at
    # the full 2 cm depth: 186-190 N against 226 N, the rendered force still matching the true)
    depth = cfg.simulator.wall.point_m[2] - x_sent[2]
    f_kp_n = kp * kw / (kp + kw) * depth
    assert 0.75 * f_kp_n <= f_push_true_n <= 1.15 * f_kp_n, (f_push_true_n, f_kp_n, depth)
    assert not sp[-1].data["valid"] and np.allclose(sp[-1].data["position"], held_q)


def test_the_status_line_shows_the_command_path_only_when_enabled() -> None:
    from proprio.core.status import status_line

    base = {"cycle_rate_hz": 1000.0, "frames": {}, "wrench": {"force_n": [0.0, 0.0, 1.0], "flags_text": ["valid"]}}
    assert "command" not in status_line({**base, "command": {"enabled": False}})
    line = status_line({**base, "command": {"enabled": True, "state": "holding", "accepted": 5, "rejected_total": 2}})
    assert "command holding, 5 accepted, 2 rejected" in line
