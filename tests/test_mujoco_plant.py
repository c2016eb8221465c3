"""The MuJoCo plant (simulator.mujoco_arm): an independent judge of the estimator.

Checked against Pinocchio, which the MuJoCo plant does not use for its physics: statics of
the tool pressed on the wall, and the free arm's acceleration at rest; its frames decoded by
cantools and by the gateway's own decoder; the CLI's ``--plant``; and its frames crossing the
embedded simulator's socket pair.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import cantools
import mujoco
import numpy as np
import pytest

from conftest import DEFAULT_YAML
from proprio.core import build
from proprio.core.config import load_config
from proprio.core.wire import decode_joint
from proprio.estimator.actuators import make_actuator
from proprio.simulator.mujoco_arm import TOOL_RADIUS_M, MujocoArm
from proprio.simulator.mujoco_sensors import _torque_to_signals
from proprio.simulator.offline import SensorPath
from proprio.simulator.plants import make_arm

REPO = Path(__file__).resolve().parents[1]
PALLET4 = REPO / "configs" / "pallet4.yaml"
MJ = {"simulator.plant": "mujoco"}


def _mujoco() -> MujocoArm:
    arm = make_arm(load_config(DEFAULT_YAML, MJ))
    assert isinstance(arm, MujocoArm)
    return arm


def test_static_press_matches_statics() -> None:
    """The tool held on a frictionless wall by a constant joint torque τ0 = g(q*) − Jᵀ(q*)·F*
    (F* = 150 N up, from Pinocchio's Jacobian and gravity) plus a joint spring around q*: once
    settled, MuJoCo's contact force is the force that statics implies at the settled pose,
    Jᵀ F = g(q) − τ_applied, and is F* within the contact's compliance."""
    cfg0 = load_config(DEFAULT_YAML, MJ)
    robot = build.build_plant_robot(cfg0)
    data = robot.new_data()
    q_star = np.array(cfg0.simulator.initial_q_rad)
    robot.forward_kinematics(data, q_star)
    tip_z = float(data.oMf[robot.tip_frame_id].translation[2])
    cfg = load_config(DEFAULT_YAML, {**MJ, "simulator.wall.point_m": [0.0, 0.0, tip_z], "simulator.wall.friction_coefficient": 0.0})
    arm = make_arm(cfg)
    assert isinstance(arm, MujocoArm)
    m, d = arm.plant.model, arm.plant.data
    m.dof_frictionloss[:] = 0.0  # stiction would hold part of the load: statics needs it gone
    m.dof_damping[:] = 5.0 * m.dof_damping + 5.0  # settles faster (no force at rest)
    f_star = np.array([0.0, 0.0, 150.0])
    jac = robot.frame_jacobian(data, q_star, robot.tip_frame_id)
    tau0 = robot.gravity(data, q_star) - jac[:3].T @ f_star
    kp = 400.0
    arm.set_state(q_star, np.zeros(6))
    for _ in range(int(3.0 / m.opt.timestep)):
        d.ctrl[:] = tau0 + kp * (q_star - d.qpos)
        d.qfrc_applied[:] = 0.0
        mujoco.mj_step(m, d)
    q = d.qpos.copy()
    tau_applied = tau0 + kp * (q_star - q)
    arm.tau_act_nm = tau_applied
    _frames, truth = arm.sense()
    assert truth.in_contact and np.abs(truth.dq_rad_s).max() < 1e-4, truth.dq_rad_s
    # statics from Pinocchio at the settled pose; the contact point is the tool sphere's bottom
    robot.forward_kinematics(data, q)
    jac = robot.frame_jacobian(data, q, robot.tip_frame_id)
    rhs = robot.gravity(data, q) - tau_applied
    f_statics, *_ = np.linalg.lstsq(jac[:3].T, rhs, rcond=None)
    f_mj = truth.wrench_env[:3]
    assert np.linalg.norm(f_mj - f_statics) <= 0.02 * np.linalg.norm(f_statics), (f_mj, f_statics)
    assert np.linalg.norm(f_mj - f_star) <= 0.05 * 150.0, f_mj
    assert np.allclose(truth.wrench_env[3:], 0.0, atol=1e-6)  # frictionless: the force points at the tip
    assert np.allclose(truth.tau_ext_nm, rhs, atol=0.02 * np.abs(rhs).max()), (truth.tau_ext_nm, rhs)
    # and the contact compliance is the configured stiffness (within 10 %)
    depth = tip_z - float(data.oMf[robot.tip_frame_id].translation[2])
    k = f_mj[2] / depth
    assert 0.9 * cfg.simulator.wall.stiffness_n_per_m < k < 1.1 * cfg.simulator.wall.stiffness_n_per_m, (k, depth)


def test_free_arm_accelerates_as_pinocchio_aba_says() -> None:
    """Zero torque, no friction, at rest: MuJoCo's q̈ at t = 0 equals Pinocchio's ABA (same URDF,
    armature, gravity)."""
    arm = _mujoco()
    m, d = arm.plant.model, arm.plant.data
    m.dof_frictionloss[:] = 0.0
    m.dof_damping[:] = 0.0
    q = np.array([0.3, -0.2, 0.9, 0.4, -0.3, 0.2])
    arm.set_state(q, np.zeros(6))
    d.ctrl[:] = 0.0
    mujoco.mj_forward(m, d)
    robot = build.build_plant_robot(arm.cfg)
    expected = robot.aba(robot.new_data(), q, np.zeros(6), np.zeros(6))
    assert np.allclose(d.qacc, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max()), (d.qacc, expected)
    # and a few steps later the velocity is about a·t (implicitfast, 2 kHz)
    for _ in range(10):
        mujoco.mj_step(m, d)
    t = 10 * m.opt.timestep
    assert np.allclose(d.qvel, expected * t, rtol=0.02, atol=0.02 * np.abs(expected).max() * t)


def test_frames_decode_to_q_and_to_the_actuator_torque() -> None:
    """Decoded by cantools: the positions give back the true q within the DBC's quantum, the
    chamber pressures (noise off) the actuator torque through the estimator's own actuator
    models; through the gateway's decoder (SensorPath) τm equals the actuator torque."""
    cfg = load_config(DEFAULT_YAML, {**MJ, "simulator.sensors.pressure_noise_pa": 0.0})
    arm = make_arm(cfg)
    db = cantools.database.load_file(str(cfg.can.dbc))
    acts = [make_actuator(j.actuator.kind, **{k: v for k, v in vars(j.actuator).items() if k != "kind"}) for j in cfg.joints]
    path = SensorPath(cfg, arm)
    counters = []
    for k in range(300):
        frames, truth = arm.tick()
        path.feed(frames, truth.t_s)
        if k % 50 != 49:
            continue
        row = []
        for i, (j, (fid, data)) in enumerate(zip(cfg.joints, frames)):
            msg = db.get_message_by_frame_id(fid)
            assert msg.name == j.frame
            v = msg.decode(data)
            quantum = msg.get_signal_by_name(j.signals.position).scale
            assert abs(v[j.signals.position] * j.position_scale + j.position_offset_rad - truth.q_rad[i]) <= 0.5 * quantum + 1e-12
            pa_q = msg.get_signal_by_name(j.signals.pressure_a).scale
            tau = acts[i].torque_nm(float(truth.q_rad[i]), v[j.signals.pressure_a], v[j.signals.pressure_b], 0.0)
            tol = acts[i].torque_nm(float(truth.q_rad[i]), pa_q, -pa_q, 0.0)  # one quantum in each chamber
            assert abs(tau - truth.tau_act_nm[i]) <= abs(tol) + 1e-9, (i, tau, truth.tau_act_nm[i])
            row.append(v[j.signals.counter])
        counters.append(row)
        assert np.allclose(path.builder.tau_m_nm, truth.tau_act_nm, atol=0.02 * np.abs(truth.tau_act_nm).max() + 0.5)
    assert all(c == (49 + 50 * r) % 16 for r, row in enumerate(counters) for c in row)
    c = path.ingest.counters
    assert c.unknown_id == c.wrong_length == c.duplicate == c.decode_errors == 0, c


def test_electric_current_and_cylinder_pressures_invert_the_estimator_models() -> None:
    """The plant's own torque → signal laws agree with the estimator's signal → torque models."""
    from proprio.core.config.schema import ElectricActuator, LinearCylinderActuator

    e = ElectricActuator(kind="electric", torque_constant_nm_per_a=1.2, gear_ratio=160.0, efficiency=0.85)
    cyl = LinearCylinderActuator(kind="linear_cylinder", area_a_m2=1.963e-3, area_b_m2=1.473e-3, base_anchor_m=0.3, rod_anchor_m=0.1, angle_offset_rad=1.5708)
    for a in (e, cyl):
        model = make_actuator(a.kind, **{k: v for k, v in vars(a).items() if k != "kind"})
        law = _torque_to_signals(a)
        for q, tau in ((0.0, 100.0), (0.7, -250.0), (-0.4, 40.0)):
            p_a, p_b, i = law(q, tau, 1.0e7)
            assert model.torque_nm(q, p_a, p_b, i) == pytest.approx(tau, rel=1e-9)
            if a is cyl:
                assert (p_a + p_b) / 2 == pytest.approx(1.0e7)


@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
def test_truth_has_friction_and_contact_while_pressing() -> None:
    """Over the config's trajectory the tool reaches the table (truth in contact, ~Kp·depth up),
    and the friction truth is MuJoCo's: bounded by Coulomb + viscous·|q̇| per joint."""
    arm = _mujoco()
    fc = arm.plant.model.dof_frictionloss
    fv = arm.plant.model.dof_damping
    pressed = []
    for _ in range(4500):
        _f, truth = arm.tick()
        assert np.all(np.abs(truth.tau_friction_nm) <= fc + fv * np.abs(truth.dq_rad_s) + 1e-6)
        if truth.t_s > 4.0:
            pressed.append(truth.wrench_env[:3].copy())
    f = np.mean(pressed, axis=0)
    assert truth.in_contact and 100.0 < f[2] < 300.0 and abs(f[0]) < 0.1 * f[2], f
    assert TOOL_RADIUS_M < 0.01


@pytest.mark.slow
def test_closed_chain_closes_in_mujoco_and_its_truth_matches_pinocchio() -> None:
    """pallet4's parallelogram in MuJoCo (connect + joint equalities): at start MuJoCo's velocity
    map G is the config's tree map, the loop stays closed while the tool presses on the stack,
    and the true external torque on the configured joints is Pinocchio's J_yᵀ·W (its own
    closed-chain model) of MuJoCo's contact wrench."""
    cfg = load_config(PALLET4, MJ)
    arm = make_arm(cfg)
    assert isinstance(arm, MujocoArm)
    m, d = arm.plant.model, arm.plant.data
    cpl = arm.plant.coupling
    assert np.allclose(cpl.G(m, d), cpl.pos_map, atol=1e-9)
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"proprio_loop0_{k}") for k in (0, 1)]
    robot = arm.robot
    data = robot.new_data()
    for _ in range(4500):
        _f, truth = arm.tick()
        assert np.linalg.norm(d.site_xpos[sites[0]] - d.site_xpos[sites[1]]) < 1e-3
    assert truth.in_contact and truth.wrench_env[2] > 200.0, truth.wrench_env
    robot.forward_kinematics(data, truth.q_rad)
    jac = robot.frame_jacobian(data, truth.q_rad, robot.tip_frame_id)
    expected = jac.T @ truth.wrench_env
    assert np.allclose(truth.tau_ext_nm, expected, atol=0.005 * np.abs(expected).max()), (truth.tau_ext_nm, expected)


def test_bad_plant_value_exits_2_naming_the_option() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "proprio.cli", "bench", "accuracy", "--plant", "bogus", "--quick"], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2 and "--plant" in r.stderr and "Traceback" not in r.stderr, r.stderr
    from proprio.core.errors import ConfigError

    with pytest.raises(ConfigError) as e:  # the config key itself is checked as strictly
        load_config(DEFAULT_YAML, {"simulator.plant": "bogus"})
    assert e.value.key == "simulator.plant"


@pytest.mark.slow
def test_bench_accuracy_runs_on_the_mujoco_plant(tmp_path: Path) -> None:
    out = tmp_path / "acc.json"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "proprio.cli",
            "bench",
            "accuracy",
            "--plant",
            "mujoco",
            "--quick",
            "--estimators",
            "momentum",
            "--conditions",
            "exact",
            "--json",
            str(out),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["plant"] == "mujoco" and res["robot"] == "grips6"
    assert "plant: MuJoCo" in r.stdout
    e = res["conditions"]["exact"]["estimators"]["momentum"]
    assert e["steady_state_error_pct"] is not None and e["steady_state_error_pct"] < 50.0, e
    assert res["conditions"]["exact"]["estimators"]["momentum"]["scenarios"]["sustained_push"]["peak_true_force_n"] > 100.0


class _Collect:
    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.payloads.append(bytes(payload))


@pytest.mark.slow
def test_embedded_simulator_plays_the_mujoco_plant() -> None:
    """``proprio run``'s embedded simulator (its child process) on the MuJoCo plant: the gateway's
    decoder takes every frame, and the decoded positions are the child's true q within the
    DBC's quantum."""
    from proprio.drivers.dbc import load_dbc
    from proprio.simulator.process import SimProcess

    cfg = load_config(DEFAULT_YAML, MJ)
    truth_joint = _Collect()
    sim = SimProcess(cfg, None, truth_joint, follow_setpoints=False)
    sim.start()
    bus = sim.open_bus()
    ingest = build.build_ingest(cfg)
    builder = build.build_joint_state_builder(cfg)
    store = ingest.store
    ticks: list[tuple[float, np.ndarray]] = []
    try:
        assert sim.ready.wait(60.0), sim.error
        last = store.frames.copy()
        deadline = time.monotonic() + 30.0
        while len(ticks) < 300 and time.monotonic() < deadline:
            msg = bus.recv(0.5)
            if msg is None:
                continue
            assert ingest.handle(msg) >= 0, ingest.counters
            if (store.frames > last).all():
                last = store.frames.copy()
                builder.update(store.position_history, store.p_a_pa, store.p_b_pa, store.current_a)
                ticks.append((float(store.rx_time_s.min()), builder.q_rad.copy()))
        assert len(ticks) >= 300, (len(ticks), ingest.counters, sim.error)
        assert sim.error is None
    finally:
        bus.shutdown()
        rc = sim.stop()
    assert rc == 0
    c = ingest.counters
    assert c.unknown_id == c.wrong_length == c.duplicate == c.decode_errors == 0, c
    joints = [decode_joint(p, 3) for p in truth_joint.payloads]
    t_true = np.array([j.sample_time_ns for j in joints]) * 1e-9
    db = load_dbc(cfg.can.dbc)
    quantum = np.array([db.get_message_by_name(j.frame).get_signal_by_name(j.signals.position).scale for j in cfg.joints])
    for rx_s, q in ticks:
        i = int(np.searchsorted(t_true, rx_s, side="right")) - 1
        assert i >= 0
        assert np.all(np.abs(q - joints[i].arrays[0]) <= 0.5 * quantum + 1e-9)


def test_the_plant_shares_no_code_with_the_estimator_or_the_codec() -> None:
    """The plant's sensor and bus module imports neither the estimator nor the gateway's codec."""
    import ast

    for name in ("mujoco_sensors.py", "mujoco_arm.py"):
        tree = ast.parse((REPO / "simulator" / name).read_text())
        mods = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)} | {
            a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names
        }
        assert not any(m and (m.startswith("proprio.estimator") or m.startswith("proprio.drivers")) for m in mods), (name, mods)


@pytest.mark.parametrize(
    "urdf, tip, locked, position",
    [
        ("ur_description/urdf/ur5_robot.urdf", "tool0", "wrist_3_joint", 0.7),  # revolute, upstream of the tip
        ("panda_description/urdf/panda.urdf", "panda_leftfinger", "panda_finger_joint1", 0.03),  # prismatic, the tip's own link
    ],
)
def test_locked_joints_are_fixed_where_the_config_holds_them(tmp_path: Path, urdf: str, tip: str, locked: str, position: float) -> None:
    """robot.locked_joints on the MuJoCo plant: a joint on the tip's chain locked away from
    zero; MuJoCo's tip equals the Pinocchio reduced model's at the same configured q."""
    import yaml

    from conftest import example_robot_urdf
    from proprio.bringup.scaffold import init_robot
    from proprio.core.build import build_plant_robot
    from proprio.simulator.mujoco_arm import MujocoArm

    r = init_robot(example_robot_urdf(urdf), tmp_path, tip=tip)
    data = yaml.safe_load(Path(r["config"]).read_text())
    k = [j["name"] for j in data["joints"]].index(locked)
    data["joints"].pop(k)
    data["robot"].setdefault("locked_joints", {})[locked] = position
    sim = data["simulator"]
    for key in ("initial_q_rad",):
        sim[key].pop(k)
    sim["controller"]["joint_damping_nm_s_per_rad"].pop(k)
    sim["friction"].pop(locked)
    path = tmp_path / "locked.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    cfg = load_config(path, {"simulator.plant": "mujoco"})
    robot = build_plant_robot(cfg)
    arm = MujocoArm(cfg)
    q0 = np.array(cfg.simulator.initial_q_rad)
    lo, hi, _ = robot.limits()
    for dq in (0.0, 0.1, -0.2):
        q = np.clip(q0 + dq, lo, hi)
        arm._sp_kin.at(q)
        tip_mj, rot_mj = arm._sp_kin.tip()
        pin_data = robot.new_data()
        robot.forward_kinematics(pin_data, q)
        m = pin_data.oMf[robot.tip_frame_id]
        assert np.linalg.norm(tip_mj - m.translation) < 1e-6 and np.abs(rot_mj - m.rotation).max() < 1e-6, (dq, tip_mj)
    unlocked = load_config(path, {"simulator.plant": "mujoco", "robot.locked_joints": {**cfg.robot.locked_joints, locked: 0.0}})
    moved = MujocoArm(unlocked)
    moved._sp_kin.at(q0)
    arm._sp_kin.at(q0)
    (p0, r0), (p1, r1) = moved._sp_kin.tip(), arm._sp_kin.tip()
    assert np.linalg.norm(p0 - p1) + np.abs(r0 - r1).max() > 1e-3  # the lock's position matters
