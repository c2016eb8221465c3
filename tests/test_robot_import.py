"""Any serial arm from its URDF: continuous joints, joints the site never moves
(``robot.locked_joints``), joint types the project refuses, and the plausibility checks of
``proprio check-config`` (drive torque range vs the URDF effort limits, encoder range vs
joint limits, gravity at the start pose vs the drive)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
import yaml

from conftest import REPO, set_dotted
from proprio.core.build import build_plant_robot, build_robot, build_stage
from proprio.core.config import load_config, read_yaml
from proprio.core.errors import ConfigError, ModelError
from proprio.core.plausibility import check_plausibility
from proprio.estimator.model import RobotModel

LINK = '<link name="{name}"><inertial><origin xyz="{cx} 0 0"/><mass value="{m}"/><inertia ixx="{i}" ixy="0" ixz="0" iyy="{i}" iyz="0" izz="{i}"/></inertial></link>'


def arm_urdf(j1_type: str = "continuous", extra_joint: str = "") -> str:
    """A 3-joint arm (azimuth j1, shoulder j2, elbow j3: the arm stretched along x at q = 0)
    with a two-finger gripper (prismatic, the second mimicking the first, as Franka's)."""
    j1_limit = '<limit effort="100" velocity="2"/>' if j1_type == "continuous" else '<limit lower="-3" upper="3" effort="100" velocity="2"/>'
    links = [
        '<link name="base_link"/>',
        LINK.format(name="turret", cx=0.0, m=5.0, i=0.05),
        LINK.format(name="upper_arm", cx=0.25, m=4.0, i=0.08),
        LINK.format(name="forearm", cx=0.2, m=2.0, i=0.03),
        LINK.format(name="hand", cx=0.03, m=0.4, i=0.001),
        LINK.format(name="finger_left", cx=0.02, m=0.1, i=1e-4),
        LINK.format(name="finger_right", cx=0.02, m=0.1, i=1e-4),
        '<link name="tool0"/>',
        '<link name="left_tip"/>',
    ]
    joints = [
        f'<joint name="j1" type="{j1_type}"><parent link="base_link"/><child link="turret"/><origin xyz="0 0 0.3"/><axis xyz="0 0 1"/>{j1_limit}</joint>',
        '<joint name="j2" type="revolute"><parent link="turret"/><child link="upper_arm"/><origin xyz="0 0 0.2"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="150" velocity="2"/></joint>',
        '<joint name="j3" type="revolute"><parent link="upper_arm"/><child link="forearm"/><origin xyz="0.5 0 0"/><axis xyz="0 1 0"/><limit lower="-2.5" upper="2.5" effort="60" velocity="2"/></joint>',
        '<joint name="hand_joint" type="fixed"><parent link="forearm"/><child link="hand"/><origin xyz="0.4 0 0"/></joint>',
        '<joint name="tool0_joint" type="fixed"><parent link="hand"/><child link="tool0"/><origin xyz="0.1 0 0"/></joint>',
        '<joint name="finger_joint1" type="prismatic"><parent link="hand"/><child link="finger_left"/><origin xyz="0.06 0 0"/><axis xyz="0 1 0"/><limit lower="0" upper="0.04" effort="20" velocity="0.2"/></joint>',
        '<joint name="finger_joint2" type="prismatic"><parent link="hand"/><child link="finger_right"/><origin xyz="0.06 0 0"/><axis xyz="0 -1 0"/><limit lower="0" upper="0.04" effort="20" velocity="0.2"/><mimic joint="finger_joint1"/></joint>',
        '<joint name="left_tip_joint" type="fixed"><parent link="finger_left"/><child link="left_tip"/><origin xyz="0.04 0 0"/></joint>',
        extra_joint,
    ]
    return '<?xml version="1.0"?>\n<robot name="arm3">\n  ' + "\n  ".join(links + joints) + "\n</robot>\n"


GRIPPER = {"finger_joint1": 0.02, "finger_joint2": 0.02}
# Kt·N·η × ±32.767 A (pallet4.dbc's current signals) ≈ the URDF efforts 100, 150, 60 N·m
DRIVES = [(0.1, 30.0), (0.15, 30.0), (0.06, 30.0)]


def arm_config(tmp_path: Path, urdf_text: str | None = None, changes: dict[str, Any] | None = None, name: str = "arm3.yaml") -> Path:
    """A config of the arm above on electric drives, its frames those of configs/pallet4.dbc."""
    (tmp_path / "arm3.urdf").write_text(urdf_text if urdf_text is not None else arm_urdf())
    data = read_yaml(REPO / "configs" / "pallet4.yaml")
    data["robot"] = {"name": "arm3", "urdf": str(tmp_path / "arm3.urdf"), "tip_frame": "tool0", "locked_joints": dict(GRIPPER)}
    data["can"]["dbc"] = str(REPO / "configs" / "pallet4.dbc")
    data["joints"] = [
        {
            "name": f"j{k}",
            "frame": f"J{k}_State",
            "signals": {"position": f"J{k}_Position", "current": f"J{k}_Current", "counter": f"J{k}_Counter", "status": f"J{k}_Status"},
            "actuator": {"kind": "electric", "torque_constant_nm_per_a": kt, "gear_ratio": n, "efficiency": 1.0},
        }
        for k, (kt, n) in enumerate(DRIVES, start=1)
    ]
    sim = data["simulator"]
    sim["initial_q_rad"] = [3.5, 0.3, 0.8]  # j1 past π: continuous
    sim["controller"]["joint_damping_nm_s_per_rad"] = [5.0, 5.0, 2.0]
    del sim["friction"]
    sim["trajectory"] = None  # pallet4's waypoints are out of this arm's way (the start-pose check)
    for k, v in (changes or {}).items():
        set_dotted(data, k, v)
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def check_config(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "proprio.cli", "check-config", str(path)], cwd=REPO, capture_output=True, text=True, timeout=120)


# ------------------------------------------------------------------ continuous joints
def test_continuous_joint_is_an_unbounded_revolute_joint(tmp_path: Path) -> None:
    cfg = load_config(arm_config(tmp_path))
    robot = build_robot(cfg)
    assert robot.nv == robot.model.nq == robot.model.nv == 3 and robot.joint_names == ("j1", "j2", "j3")
    assert robot.model.lowerPositionLimit[0] == -np.inf and robot.model.upperPositionLimit[0] == np.inf
    assert robot.model.effortLimit[0] == 100.0
    lo, hi, _ = robot.limits()
    assert lo[0] == -np.pi and hi[0] == np.pi  # as for any joint without limits

    # the estimator's model runs at an angle past π: a static push at the tool is recovered
    q = np.array([3.5, 0.3, 0.8])
    data = robot.new_data()
    robot.forward_kinematics(data, q)
    J = robot.frame_jacobian(data, q, robot.tip_frame_id)[:3]
    force = np.array([20.0, -10.0, 15.0])
    tau = robot.gravity(data, q) - J.T @ force  # the environment pushes on the tool with force
    stage = build_stage(cfg, robot)
    stage.reset(q, np.zeros(3))
    for _ in range(2000):
        stage.step(q, np.zeros(3), tau, 1e-3)
    assert np.allclose(stage.wrench[:3], force, atol=0.05), stage.wrench


def test_continuous_joint_alone_builds_from_urdf(tmp_path: Path) -> None:
    f = tmp_path / "a.urdf"
    f.write_text(arm_urdf())
    robot = RobotModel.from_urdf(f, "tool0", ["j1", "j2", "j3", "finger_joint1", "finger_joint2"])
    assert robot.model.nq == robot.model.nv == 5
    assert robot.model.effortLimit.tolist() == [100.0, 150.0, 60.0, 20.0, 20.0]
    # a revolute joint of the same axis gives the same dynamics at any angle
    g = tmp_path / "b.urdf"
    g.write_text(arm_urdf("revolute"))
    ref = RobotModel.from_urdf(g, "tool0", robot.joint_names)
    q = np.array([2.9, 0.4, -0.7, 0.01, 0.01])
    v = np.array([0.3, -0.2, 0.5, 0.0, 0.0])
    assert np.allclose(robot.rnea(robot.new_data(), q, v, v), ref.rnea(ref.new_data(), q, v, v))


@pytest.mark.parametrize("jtype", ["floating", "planar", "spherical"])
def test_unsupported_joint_type_names_the_joint(tmp_path: Path, jtype: str) -> None:
    extra = f'<link name="probe"/><joint name="probe_mount" type="{jtype}"><parent link="hand"/><child link="probe"/></joint>'
    urdf = arm_urdf(extra_joint=extra)
    with pytest.raises(ConfigError) as ei:
        load_config(arm_config(tmp_path, urdf))
    assert ei.value.key == "robot.urdf" and "'probe_mount'" in ei.value.message and repr(jtype) in ei.value.message, str(ei.value)
    with pytest.raises(ModelError, match=f"'probe_mount'.*'{jtype}'"):
        RobotModel.from_urdf(tmp_path / "arm3.urdf", "tool0", ["j1", "j2", "j3"])


# ------------------------------------------------------------------ locked joints
def test_locked_joints_reduce_the_model(tmp_path: Path) -> None:
    locked = {**GRIPPER, "j3": 0.7}
    cfg = load_config(_two_joint_config(tmp_path, locked))
    full = RobotModel.from_urdf(cfg.robot.urdf, "tool0", ["j1", "j2", "j3", "finger_joint1", "finger_joint2"])
    for robot in (build_robot(cfg), build_plant_robot(cfg)):
        assert robot.model.nv == robot.nv == 2 and robot.joint_names == ("j1", "j2"), robot.joint_names
        assert robot.body_names == ("j1", "j2")
        y = np.array([0.4, -0.6])
        q_full = np.array([0.4, -0.6, 0.7, 0.02, 0.02])
        d, df = robot.new_data(), full.new_data()
        robot.forward_kinematics(d, y)
        full.forward_kinematics(df, q_full)
        for frame in ("tool0", "left_tip"):  # the locked joints sit where configured
            a, b = d.oMf[robot.model.getFrameId(frame)], df.oMf[full.model.getFrameId(frame)]
            assert np.allclose(a.translation, b.translation, atol=1e-12) and np.allclose(a.rotation, b.rotation, atol=1e-12), frame
        # the locked links still weigh on the joints that move
        assert np.allclose(robot.gravity(d, y), full.gravity(df, q_full)[:2], atol=1e-9)


def _two_joint_config(tmp_path: Path, locked: dict[str, float]) -> Path:
    p = arm_config(tmp_path)
    data = read_yaml(p)
    data["robot"]["locked_joints"] = locked
    data["joints"] = data["joints"][:2]
    data["simulator"]["initial_q_rad"] = [0.5, 0.3]
    data["simulator"]["controller"]["joint_damping_nm_s_per_rad"] = [5.0, 5.0]
    out = tmp_path / "two.yaml"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


LOCKED_CASES: list[tuple[str, dict[str, Any], str, str]] = [
    ("gripper not locked", {"robot.locked_joints": {}}, "joints", "robot.locked_joints"),
    ("one finger not locked", {"robot.locked_joints": {"finger_joint1": 0.0}}, "joints", "less those in robot.locked_joints"),
    ("not a joint", {"robot.locked_joints": {**GRIPPER, "wrist": 0.0}}, "robot.locked_joints.wrist", "not a movable joint"),
    ("a fixed joint", {"robot.locked_joints": {**GRIPPER, "hand_joint": 0.0}}, "robot.locked_joints.hand_joint", "not a movable joint"),
    ("also configured", {"robot.locked_joints": {**GRIPPER, "j3": 0.5}}, "robot.locked_joints.j3", "also configured (joints[2])"),
    ("outside the limits", {"robot.locked_joints": {**GRIPPER, "finger_joint2": 0.08}}, "robot.locked_joints.finger_joint2", "outside the joint's URDF limits"),
    ("not a number", {"robot.locked_joints": {**GRIPPER, "finger_joint2": "open"}}, "robot.locked_joints.finger_joint2", "expected a number"),
]


@pytest.mark.parametrize("name,changes,key,text", LOCKED_CASES, ids=[c[0] for c in LOCKED_CASES])
def test_locked_joints_errors_name_the_key(tmp_path: Path, name: str, changes: dict[str, Any], key: str, text: str) -> None:
    with pytest.raises(ConfigError) as ei:
        load_config(arm_config(tmp_path, changes=changes))
    assert ei.value.key == key, str(ei.value)
    assert text in ei.value.message, str(ei.value)


def test_locked_joint_of_a_closed_chain_linkage_is_refused(write_config: Any) -> None:
    raw = read_yaml(REPO / "configs" / "pallet4.yaml")
    path = write_config({"robot.locked_joints": {"j_coupler": 0.0}}, raw=raw)
    with pytest.raises(ConfigError) as ei:
        load_config(path)
    assert ei.value.key == "robot.locked_joints.j_coupler" and "robot.closed_chain.tree" in ei.value.message, str(ei.value)


# ------------------------------------------------------------------ plausibility at check-config
@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
def test_shipped_configs_pass_check_config_without_warnings() -> None:
    for name in ("grips6.yaml", "pallet4.yaml"):
        cfg = load_config(REPO / "configs" / name)
        assert check_plausibility(cfg) == [], name
    r = check_config(REPO / "configs" / "pallet4.yaml")
    assert r.returncode == 0 and r.stdout.startswith("ok:") and "warning" not in r.stderr, r.stdout + r.stderr


@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
def test_plausible_arm_passes(tmp_path: Path) -> None:
    r = check_config(arm_config(tmp_path))
    assert r.returncode == 0 and r.stdout.startswith("ok:") and r.stderr.strip() == "", r.stdout + r.stderr


PLAUSIBILITY_ERRORS: list[tuple[str, dict[str, Any], str, str]] = [
    # a torque constant in mN·m/A: 1000× too large
    ("Kt in mNm/A", {"joints.1.actuator.torque_constant_nm_per_a": 150.0}, "joints[1].actuator.torque_constant_nm_per_a", "effort limit 150 N·m of j2"),
    ("Kt 1000x too small", {"joints.2.actuator.torque_constant_nm_per_a": 6.0e-5}, "joints[2].actuator.torque_constant_nm_per_a", "effort limit 60 N·m of j3"),
    ("encoder range too small", {"joints.1.position_scale": 0.01}, "joints[1].signals.position", "does not cover j2's URDF range [-2, 2]"),
    ("encoder offset", {"joints.2.position_offset_rad": 49.0}, "joints[2].signals.position", "does not cover j3's URDF range"),
    ("continuous joint encoder below a turn", {"joints.0.position_scale": 0.05}, "joints[0].signals.position", "a full turn"),
    # 0.17× the effort limit (a warning), and below the 29 N·m that hold the stretched arm up
    (
        "gravity above the drive",
        {"joints.1.actuator.torque_constant_nm_per_a": 0.025, "simulator.initial_q_rad": [0.0, 0.0, 0.0]},
        "joints[1].actuator.torque_constant_nm_per_a",
        "cannot hold the arm up",
    ),
]


@pytest.mark.slow
@pytest.mark.parametrize("name,changes,key,text", PLAUSIBILITY_ERRORS, ids=[c[0] for c in PLAUSIBILITY_ERRORS])
def test_check_config_plausibility_errors(tmp_path: Path, name: str, changes: dict[str, Any], key: str, text: str) -> None:
    r = check_config(arm_config(tmp_path, changes=changes))
    assert r.returncode == 2, r.stdout + r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"'{key}'" in lines[0] and text in lines[0], r.stderr
    assert not r.stdout.startswith("ok:")


@pytest.mark.slow
def test_check_config_warns_at_a_factor_of_4(tmp_path: Path) -> None:
    r = check_config(arm_config(tmp_path, changes={"joints.0.actuator.torque_constant_nm_per_a": 0.4}))
    assert r.returncode == 0 and r.stdout.startswith("ok:"), r.stdout + r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("warning: joints[0].actuator.torque_constant_nm_per_a:") and "3.93×" in lines[0], r.stderr


def test_plausibility_of_hydraulic_drives(write_config: Any) -> None:
    """Rotary vane (pressure range × displacement) and linear cylinder (force range × the largest
    lever arm): the reference arm passes; a displacement in cm³/rad, an area in mm² do not."""
    cfg = load_config(write_config())
    assert check_plausibility(cfg) == []
    with pytest.raises(ConfigError) as ei:
        check_plausibility(load_config(write_config({"joints.0.actuator.displacement_m3_per_rad": 40.0e-3})))
    assert ei.value.key == "joints[0].actuator.displacement_m3_per_rad" and "effort limit 800 N·m" in ei.value.message, str(ei.value)
    with pytest.raises(ConfigError) as ei:
        check_plausibility(load_config(write_config({"joints.1.actuator.area_a_m2": 1.963e-6, "joints.1.actuator.area_b_m2": 1.473e-6})))
    assert ei.value.key == "joints[1].actuator" and "lever arm" in ei.value.message, str(ei.value)
    warn = check_plausibility(load_config(write_config({"joints.3.actuator.displacement_m3_per_rad": 4.5e-5})))
    assert len(warn) == 1 and warn[0].startswith("joints[3].actuator.displacement_m3_per_rad:"), warn


def test_full_model_and_reduced_model_agree_with_pinocchio(tmp_path: Path) -> None:
    """The reduction is Pinocchio's own (buildReducedModel): same joints and placements."""
    f = tmp_path / "a.urdf"
    f.write_text(arm_urdf("revolute"))
    robot = RobotModel.from_urdf(f, "tool0", ["j1", "j2", "j3"], locked_joints=GRIPPER)
    ref_full = pin.buildModelFromUrdf(str(f))
    q_ref = pin.neutral(ref_full)
    q_ref[3:] = 0.02
    ref = pin.buildReducedModel(ref_full, [4, 5], q_ref)
    assert list(robot.model.names) == list(ref.names)
    assert all(robot.model.jointPlacements[i].isApprox(ref.jointPlacements[i]) for i in range(ref.njoints))


def test_locked_joint_outside_a_closed_chain(tmp_path: Path, write_config: Any) -> None:
    """A gripper on the palletizer's flange (outside the linkage) is locked; the linkage's tree
    map and loops are unchanged and the loop still closes."""
    text = (REPO / "configs" / "pallet4.urdf").read_text()
    gripper = (
        LINK.format(name="finger", cx=0.0, m=1.5, i=0.002)
        + '<joint name="finger_joint" type="prismatic"><parent link="tool0"/><child link="finger"/><axis xyz="1 0 0"/>'
        + '<limit lower="0" upper="0.05" effort="50" velocity="0.1"/></joint>'
    )
    (tmp_path / "pallet4g.urdf").write_text(text.replace("</robot>", gripper + "\n</robot>"))
    raw = read_yaml(REPO / "configs" / "pallet4.yaml")
    with pytest.raises(ConfigError) as ei:  # the finger is a movable joint the tree map does not cover
        load_config(write_config({"robot.urdf": str(tmp_path / "pallet4g.urdf")}, raw=raw))
    assert ei.value.key == "robot.closed_chain.tree.finger_joint", str(ei.value)
    cfg = load_config(write_config({"robot.urdf": str(tmp_path / "pallet4g.urdf"), "robot.locked_joints": {"finger_joint": 0.03}}, raw=raw, name="g.yaml"))
    robot, ref = build_robot(cfg), build_robot(load_config(REPO / "configs" / "pallet4.yaml"))
    assert robot.body_names == ref.body_names and robot.G is not None and np.array_equal(robot.G, ref.G)
    y = np.array([0.2, 0.3, 0.5, -0.4])
    assert robot.loop_error_m(robot.new_data(), y) < 1e-9
    d, dr = robot.new_data(), ref.new_data()
    robot.forward_kinematics(d, y)
    ref.forward_kinematics(dr, y)
    assert np.allclose(d.oMf[robot.tip_frame_id].translation, dr.oMf[ref.tip_frame_id].translation)
    g, g0 = robot.gravity(d, y), ref.gravity(dr, y)
    assert not np.allclose(g, g0) and np.allclose(g[0], g0[0])  # the gripper's 1.5 kg weigh on the pitch joints
    assert check_plausibility(cfg) == []


@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
def test_a_start_pose_far_from_the_first_waypoint_warns(tmp_path: Path) -> None:
    """The simulated tip moves from its start to the first waypoint by that waypoint's time:
    a start pose found by hand far from it is a warning naming simulator.initial_q_rad."""
    far = {"simulator.trajectory": {"loop": False, "waypoints": [{"t_s": 1.0, "position_m": [0.0, 0.0, 5.0]}]}}
    r = check_config(arm_config(tmp_path, changes=far))
    assert r.returncode == 0 and "warning: simulator.initial_q_rad: the tip starts" in r.stderr and "m/s" in r.stderr, r.stderr
    cfg = load_config(arm_config(tmp_path, name="near.yaml"))
    robot = build_robot(cfg)
    data = robot.new_data()
    robot.forward_kinematics(data, np.array(cfg.simulator.initial_q_rad))
    tip = data.oMf[robot.tip_frame_id].translation.tolist()
    near = {"simulator.trajectory": {"loop": False, "waypoints": [{"t_s": 1.0, "position_m": [tip[0] + 0.1, tip[1], tip[2]]}]}}
    r = check_config(arm_config(tmp_path, changes=near, name="near2.yaml"))
    assert r.returncode == 0 and r.stderr.strip() == "", r.stderr  # 0.1 m in 1 s: no warning
