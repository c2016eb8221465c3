"""``proprio init``: a first installation config, DBC and simulator block from a serial arm's URDF.

What is read from the URDF: the chain of movable joints from the root link to the tip frame
(every other movable joint, e.g. a gripper's fingers, is held in ``robot.locked_joints``), each
joint's limits and effort limit.  What is derived, and must be replaced by the vendor's values
(every such line of the written YAML says so):

- drives scaled from the effort limit E: electric, Kt·N·η·(rated current) = E with a peak
  current twice the rated one; hydraulic, a rotary vane whose displacement gives E at 15 MPa;
- friction: Coulomb 3 % and viscous 2 % (per rad/s) of E; armature E · 1 ms²;
- the start pose: tool down (the tip frame's z axis along world −z), solved by IK at the
  reachable point in front of the base with the best manipulability;
- the hover point above a table 7 cm below it, the controller's stiffness from what the arm
  can push down at the hover pose (a 2 cm press gives about a quarter of it, capped by the
  payload rating), its damping from the tip's effective mass.

The written files pass ``proprio check-config`` and ``proprio bench accuracy`` without edits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprio.core.errors import ConfigError, ModelError
from proprio.estimator.urdf import UrdfJoint, parse_urdf, urdf_joints

PEAK_OVER_RATED = 2.0  # the drive's peak current (the DBC range) over its rated current
RATED_CURRENT_A = 10.0
GEAR_RATIO = 100.0
EFFICIENCY = 0.9
HYDRAULIC_DESIGN_PA = 15.0e6  # the differential pressure that gives the effort limit
COULOMB_OF_EFFORT = 0.03
VISCOUS_OF_EFFORT_S = 0.02  # N·m per rad/s, per N·m of effort limit
ARMATURE_OF_EFFORT_S2 = 1.0e-3  # kg·m² per N·m of effort limit
HOVER_ABOVE_TABLE_M = 0.07
PRESS_DEPTH_M = 0.02  # as the accuracy benchmark presses (simulator/scenarios.py)
PUSH_SHARE = 0.25  # of what the arm can push down at the hover pose


@dataclass
class Arm:
    """What ``init`` takes from the URDF."""

    urdf: Path
    name: str
    tip: str
    chain: list[UrdfJoint]  # the tip's movable joints, root first (the config's joints)
    locked: dict[str, float] = field(default_factory=dict)  # other movable joints → held position


def read_urdf(path: Path) -> tuple[list[UrdfJoint], set[str], str]:
    """(joints in kinematic order, link and joint names, robot name) of a URDF file."""
    try:
        root = parse_urdf(path)
        joints = urdf_joints(root, path.name)
    except ModelError as e:
        raise ConfigError("--urdf", str(e)) from None
    if root.tag != "robot":
        raise ConfigError("--urdf", f"{path} is not a URDF (its root element is <{root.tag}>, not <robot>)")
    return joints, {e.get("name", "") for e in root.iter("link")}, root.get("name", path.stem)


def _limits(j: UrdfJoint) -> tuple[float, float]:
    """(lower, upper): a continuous joint's are ±π here (one turn either way)."""
    if j.lower is None or j.upper is None:
        return -math.pi, math.pi
    return j.lower, j.upper


def _path_to(link: str, joints: list[UrdfJoint]) -> list[UrdfJoint]:
    """The joints from the root link to ``link``, root first."""
    by_child = {j.child: j for j in joints}
    out = []
    while link in by_child:
        j = by_child[link]
        out.append(j)
        link = j.parent
    return out[::-1]


def _default_tip(joints: list[UrdfJoint], links: set[str]) -> str:
    """The link at the end of the arm: the most revolute joints on its path, then the fewest
    prismatic ones (fingers), then the deepest (a flange or tool frame after the last joint)."""

    def key(link: str) -> tuple[int, int, int]:
        p = _path_to(link, joints)
        return (sum(j.type in ("revolute", "continuous") for j in p), -sum(j.type == "prismatic" for j in p), len(p))

    return max(sorted(links), key=key)


def inspect_urdf(urdf: Path, tip: str | None = None, name: str | None = None) -> Arm:
    """The arm's chain to its tip and the joints to lock; errors name the option."""
    joints, links, robot_name = read_urdf(urdf)
    joint_frames = {j.name: j.child for j in joints}
    if tip is None:
        tip = _default_tip(joints, links)
    elif tip not in links and tip not in joint_frames:
        raise ConfigError("--tip", f"{tip!r} is neither a link nor a joint of {urdf.name}")
    chain = [j for j in _path_to(joint_frames.get(tip, tip), joints) if j.movable]
    if not chain:
        raise ConfigError("--tip", f"no movable joint between the root of {urdf.name} and {tip!r}")
    on_chain = {j.name for j in chain}
    locked = {j.name: float(np.clip(0.0, *_limits(j))) for j in joints if j.movable and j.name not in on_chain}
    return Arm(urdf=urdf, name=name or _slug(robot_name), tip=tip, chain=chain, locked=locked)


def _slug(s: str) -> str:
    out = "".join(c if c.isalnum() else "_" for c in s.lower()).strip("_")
    return out or "arm"


# ----------------------------------------------------------------------------- the DBC
def _dbc_text(arm: Arm, hydraulic: bool, position_range: list[float]) -> str:
    lines = ['VERSION ""', "", "NS_ :", "", "BS_:", "", "BU_: ARM GATEWAY", ""]
    for i, (j, rng) in enumerate(zip(arm.chain, position_range), start=1):
        scale = rng / (2**23 - 1)  # 24-bit signed position over ±rng
        lines.append(f"BO_ {256 + i} J{i}_State: 8 ARM")
        lines.append(f' SG_ J{i}_Position : 0|24@1- ({scale:.12g},0) [{-rng:.6g}|{rng:.6g}] "{"m" if j.type == "prismatic" else "rad"}" GATEWAY')
        if hydraulic:
            lines.append(f' SG_ J{i}_PressureA : 24|16@1+ (500,0) [0|32767500] "Pa" GATEWAY')
            lines.append(f' SG_ J{i}_PressureB : 40|16@1+ (500,0) [0|32767500] "Pa" GATEWAY')
        else:
            peak = RATED_CURRENT_A * PEAK_OVER_RATED
            lines.append(f' SG_ J{i}_Current : 24|16@1- ({peak / 32767:.12g},0) [{-peak:g}|{peak:g}] "A" GATEWAY')
        lines.append(f' SG_ J{i}_Counter : 56|4@1+ (1,0) [0|15] "" GATEWAY')
        lines.append(f' SG_ J{i}_Status : 60|4@1+ (1,0) [0|15] "" GATEWAY')
        lines.append("")
    return "\n".join(lines) + "\n"


def _position_range(j: UrdfJoint) -> float:
    """The position signal's ± range: the joint's limits with a margin, at least ±2π for a rotation."""
    m = max(abs(x) for x in _limits(j))
    return max(1.2 * m + 0.1, 2.0 * math.pi) if j.type != "prismatic" else max(1.2 * m + 0.01, 0.1)


# ----------------------------------------------------------------------------- the YAML
def _num(x: float) -> str:
    return f"{x:.6g}"


def _vec(v: Any) -> str:
    return "[" + ", ".join(_num(float(x)) for x in v) + "]"


def _effort(j: UrdfJoint) -> float:
    if j.effort is None or j.effort <= 0.0:
        raise ConfigError("--urdf", f"joint {j.name!r} has no effort limit (<limit effort=...>): init scales its drive from it")
    return j.effort


def _yaml_text(arm: Arm, urdf_ref: str, dbc_name: str, hydraulic: bool, pose: dict[str, Any], port: int) -> str:
    n = len(arm.chain)
    out = [
        f"# proprio installation config for {arm.name}, written by `proprio init` from {arm.urdf.name}.",
        "# Every value marked VENDOR is scaled from the URDF's effort limits: replace it with the",
        "# drive's, the sensor's or the gearbox's data sheet before trusting a figure (docs/new-robot.md).",
        "robot:",
        f"  name: {arm.name}",
        f"  urdf: {urdf_ref}",
        f"  tip_frame: {arm.tip}",
        f"  payload_kg: {_num(pose['payload_kg'])}             # VENDOR: the arm's rated payload",
    ]
    if arm.locked:
        out.append("  locked_joints:                # movable URDF joints held fixed (rad or m): not on the chain to the tip")
        out += [f"    {k}: {_num(v)}" for k, v in arm.locked.items()]
    out += ["", "joints:"]
    for i, j in enumerate(arm.chain, start=1):
        e = _effort(j)
        out.append(f"  - name: {j.name}                # URDF effort limit {_num(e)} {'N' if j.type == 'prismatic' else 'N·m'}")
        out.append(f"    frame: J{i}_State")
        if hydraulic:
            out.append(
                f"    signals: {{position: J{i}_Position, pressure_a: J{i}_PressureA, pressure_b: J{i}_PressureB, counter: J{i}_Counter, status: J{i}_Status}}"
            )
            out.append(f"    actuator: {{kind: rotary_vane, displacement_m3_per_rad: {_num(e / HYDRAULIC_DESIGN_PA)}}}   # VENDOR")
        else:
            kt = e / (RATED_CURRENT_A * GEAR_RATIO * EFFICIENCY)
            out.append(f"    signals: {{position: J{i}_Position, current: J{i}_Current, counter: J{i}_Counter, status: J{i}_Status}}")
            out.append(
                f"    actuator: {{kind: electric, torque_constant_nm_per_a: {_num(kt)}, gear_ratio: {_num(GEAR_RATIO)}, efficiency: {_num(EFFICIENCY)}}}   # VENDOR"
            )
        out.append(
            f"    friction: {{coulomb_nm: {_num(COULOMB_OF_EFFORT * e)}, viscous_nm_s_per_rad: {_num(VISCOUS_OF_EFFORT_S * e)}, smooth_velocity_rad_s: 0.01}}   # VENDOR, or `proprio identify`"
        )
        out.append(f"    armature_kgm2: {_num(ARMATURE_OF_EFFORT_S2 * e)}   # VENDOR: rotor and gearbox inertia reflected to the joint")
    hover = pose["hover_m"]
    table_z = hover[2] - HOVER_ABOVE_TABLE_M
    press_z = table_z - 0.025
    k = pose["stiffness_n_per_m"]
    out += [
        "",
        "can:",
        "  interface: virtual             # python-can interface: socketcan on the arm's bus",
        f"  channel: proprio-{arm.name}",
        f"  dbc: {dbc_name}",
        "  stale_after_ms: 5.0",
        "  sensor_period_ms: 1.0",
        "",
        "estimator:",
        "  kind: momentum",
        "",
        "gateway:",
        "  rate_hz: 1000.0",
        "  zenoh:",
        "    mode: peer                   # multicast scouting is always disabled; endpoints are explicit",
        f"    listen: [tcp/127.0.0.1:{port}]",
        "    connect: []",
        f"    key_prefix: proprio/{arm.name}",
        "",
        "simulator:",
        "  enabled: true",
        "  physics_rate_hz: 2000.0",
        "  frame_rate_hz: 1000.0",
        "  seed: 0",
        f"  initial_q_rad: {_vec(pose['q0'])}   # tool down, solved by IK at the hover point",
        "  wall:                          # a table top below the hover point, +z up",
        "    enabled: true",
        f"    point_m: [0.0, 0.0, {_num(table_z)}]",
        "    normal: [0.0, 0.0, 1.0]",
        f"    stiffness_n_per_m: {_num(20.0 * k)}",
        f"    damping_n_s_per_m: {_num(pose['damping_n_s_per_m'])}",
        "    friction_coefficient: 0.2",
        f"  controller:                    # a 2 cm press gives ~{_num(k * PRESS_DEPTH_M)} N",
        f"    stiffness_n_per_m: {_num(k)}",
        f"    damping_n_s_per_m: {_num(pose['damping_n_s_per_m'])}",
        f"    rot_stiffness_nm_per_rad: {_num(0.01 * k)}",
        f"    rot_damping_nm_s_per_rad: {_num(0.001 * k)}",
        f"    joint_damping_nm_s_per_rad: {_vec([0.01 * _effort(j) for j in arm.chain])}",
        "  trajectory:                    # tool positions (m, world): hover, press 2.5 cm below the table top, slide, lift",
        "    loop: true",
        "    loop_from_index: 0",
        "    waypoints:",
        f"      - {{t_s: 1.5, position_m: {_vec(hover)}}}",
        f"      - {{t_s: 3.0, position_m: {_vec([hover[0], hover[1], press_z])}}}",
        f"      - {{t_s: 5.0, position_m: {_vec([hover[0], hover[1], press_z])}}}",
        f"      - {{t_s: 7.0, position_m: {_vec([hover[0], hover[1] + pose['slide_m'], press_z])}}}",
        f"      - {{t_s: 8.5, position_m: {_vec([hover[0], hover[1] + pose['slide_m'], hover[2]])}}}",
        f"      - {{t_s: 10.0, position_m: {_vec(hover)}}}",
        "  friction:                      # the plant's true friction (LuGre); VENDOR",
    ]
    for j in arm.chain:
        e = _effort(j)
        out.append(
            f"    {j.name}: {{kind: lugre, coulomb_nm: {_num(COULOMB_OF_EFFORT * e)}, static_nm: {_num(1.5 * COULOMB_OF_EFFORT * e)}, viscous_nm_s_per_rad: {_num(VISCOUS_OF_EFFORT_S * e)}, stiffness_nm_per_rad: {_num(1000.0 * e)}}}"
        )
    assert len(pose["q0"]) == n
    return "\n".join(out) + "\n"


# ----------------------------------------------------------------------------- the pose
def _tool_down_pose(cfg: Any, payload_kg: float | None) -> dict[str, Any]:
    """The start pose, hover point and controller gains for a config whose model loads."""
    from proprio.core.build import build_plant_robot
    from proprio.core.mapping import DampedLeastSquaresIK

    robot = build_plant_robot(cfg)
    data = robot.new_data()
    lower, upper, _ = robot.limits()
    lo = np.where(np.isfinite(lower), lower, -math.pi)
    hi = np.where(np.isfinite(upper), upper, math.pi)
    rng = np.random.default_rng(0)
    base = np.zeros(3)
    tips = []
    for _ in range(300):
        robot.forward_kinematics(data, rng.uniform(lo, hi))
        tips.append(data.oMf[robot.tip_frame_id].translation.copy())
    tips_a = np.array(tips)
    reach = float(np.percentile(np.linalg.norm(tips_a[:, :2] - base[:2], axis=1), 95))
    z_mid = float(np.median(tips_a[:, 2]))
    down = np.diag([1.0, -1.0, -1.0])  # the tip's z axis along world −z
    six = robot.nv >= 6
    ik = DampedLeastSquaresIK(robot, damping=0.01, orientation_weight=0.5 if six else 0.0, max_iterations=200, tolerance_m=1e-6)
    best: tuple[float, NDArray[np.float64], NDArray[np.float64]] | None = None
    for frac in (0.45, 0.55, 0.35, 0.65):
        for dz in (0.0, -0.1 * reach, 0.1 * reach, -0.2 * reach):
            target = np.array([frac * reach, 0.0, z_mid + dz])
            for _ in range(6):
                q = ik.solve(rng.uniform(lo, hi) * 0.5, target, down)
                if ik.residual_m > 1e-3:
                    continue
                # the press point must be in reach too
                q_press = ik.solve(q, target - np.array([0.0, 0.0, HOVER_ABOVE_TABLE_M + 0.03]), down)
                if ik.residual_m > 1e-3:
                    continue
                jac = robot.frame_jacobian(data, q, robot.tip_frame_id)[:3]
                w = float(np.sqrt(max(np.linalg.det(jac @ jac.T), 0.0)))
                if best is None or w > best[0]:
                    best = (w, q, q_press)
        if best is not None:
            break
    if best is None:
        raise ConfigError("--tip", f"no tool-down pose of {cfg.robot.tip_frame!r} in reach (tried in front of the base at 35–65 % of its {reach:.2f} m reach)")
    _, q0, _ = best
    robot.forward_kinematics(data, q0)
    hover = data.oMf[robot.tip_frame_id].translation.copy()
    # what the arm can push down (−z) at the hover pose: every joint within its effort limit
    effort = np.array(robot.model.effortLimit, dtype=float)[: robot.nv]
    g = robot.gravity(data, q0)
    jz = robot.frame_jacobian(data, q0, robot.tip_frame_id)[2]
    margin = np.maximum(effort - np.abs(g), 0.0)
    ok = np.abs(jz) > 1e-6
    push_cap_n = float(np.min(margin[ok] / np.abs(jz[ok]))) if ok.any() else 0.0
    hold_kg = push_cap_n / 9.81
    payload = float(payload_kg) if payload_kg is not None else max(0.5, round(0.2 * hold_kg, 1))
    push_n = min(PUSH_SHARE * push_cap_n, 4.0 * 9.81 * payload) if push_cap_n > 0 else 50.0
    k = max(push_n / PRESS_DEPTH_M, 500.0)
    m = robot.crba(data, q0)
    lam_z = 1.0 / float(jz @ np.linalg.solve(m, jz)) if ok.any() else 10.0
    damping = 2.0 * 0.9 * math.sqrt(k * lam_z)
    return {
        "q0": q0.tolist(),
        "hover_m": hover.tolist(),
        "stiffness_n_per_m": round(k, -1),
        "damping_n_s_per_m": round(damping, 1),
        "payload_kg": payload,
        "push_capacity_n": push_cap_n,
        "slide_m": round(min(0.2, 0.25 * reach), 3),
        "reach_m": reach,
    }


def init_robot(
    urdf: Path,
    out_dir: Path,
    actuators: str = "electric",
    tip: str | None = None,
    name: str | None = None,
    payload_kg: float | None = None,
    port: int = 7447,
    force: bool = False,
) -> dict[str, Any]:
    """Write ``<name>.yaml`` and ``<name>.dbc`` into ``out_dir``; what was written and derived.

    :param actuators: ``electric`` (drive currents) or ``hydraulic`` (rotary vanes, chamber pressures).
    :param payload_kg: the arm's rated payload (default: a fifth of what it can hold at the hover pose)."""
    from proprio.core.config import load_config

    if actuators not in ("electric", "hydraulic"):
        raise ConfigError("--actuators", f"must be electric or hydraulic, not {actuators!r}")
    if payload_kg is not None and not payload_kg > 0.0:
        raise ConfigError("--payload-kg", f"must be positive, not {payload_kg}")
    urdf = urdf.expanduser().resolve()
    if not urdf.is_file():
        raise ConfigError("--urdf", f"no such file: {urdf}")
    arm = inspect_urdf(urdf, tip, name)
    for j in arm.chain:
        _effort(j)
    out_dir = out_dir.expanduser().resolve()
    yaml_path, dbc_path = out_dir / f"{arm.name}.yaml", out_dir / f"{arm.name}.dbc"
    for p in (yaml_path, dbc_path):
        if p.exists() and not force:
            raise ConfigError("--out", f"{p} exists (pass --force to overwrite it)")
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        urdf_ref = str(urdf.relative_to(out_dir))
    except ValueError:
        urdf_ref = str(urdf)
    hydraulic = actuators == "hydraulic"
    dbc_path.write_text(_dbc_text(arm, hydraulic, [_position_range(j) for j in arm.chain]))
    n = len(arm.chain)
    first = {
        "q0": [0.0] * n,
        "hover_m": [0.5, 0.0, 0.5],
        "stiffness_n_per_m": 1000.0,
        "damping_n_s_per_m": 100.0,
        "payload_kg": payload_kg or 1.0,
        "slide_m": 0.1,
    }
    yaml_path.write_text(_yaml_text(arm, urdf_ref, dbc_path.name, hydraulic, first, port))
    try:
        pose = _tool_down_pose(load_config(yaml_path), payload_kg)
        yaml_path.write_text(_yaml_text(arm, urdf_ref, dbc_path.name, hydraulic, pose, port))
        load_config(yaml_path)  # what was written loads
    except Exception:
        yaml_path.unlink(missing_ok=True)
        dbc_path.unlink(missing_ok=True)
        raise
    return {"config": yaml_path, "dbc": dbc_path, "joints": [j.name for j in arm.chain], "locked": arm.locked, "tip": arm.tip, **pose}
