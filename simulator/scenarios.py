"""The accuracy benchmark's scenarios: scripted tip trajectories, placed relative to the robot.

The hover point is the first waypoint of the config's trajectory (above its wall);
pressing goes 2 cm through the wall's surface below it; sliding moves 20 cm along
y; free motion goes 15 cm around the hover point.

The forces fit the robot (:func:`capacity`): the press is shallower where 2 cm of the
controller's stiffness would ask more than half of what the arm can push into the wall
at the hover pose within its URDF effort limits, and the payload is ``robot.payload_kg``
(default 5 kg), at most a fifth of what the arm can hold there.  For the reference arm (table
top at z = −0.15 m) that is a hover 7 cm above the table.  Every scenario starts by
moving to the hover point, where the ``tared`` condition zeros the estimate just
before anything touches the tool.  ``hold_s`` scales the holds (``--quick``
shortens them).

Those five are the ``default`` set.  :func:`contact_scenarios` (the ``contacts`` set,
``--scenarios contacts``) adds contacts in other directions: a side wall, an
inclined wall, a push with a tangential part, and a force on the forearm with the tool free
(compared in joint space).  :func:`pose_scenarios` (the ``poses`` set) repeats the sustained
push at four other hover points around the first, so the figures are not those of one
configuration of the arm; ``all`` is every set.  Their walls are the scenario's ``simulator.wall`` override, so
both plants use them; the forearm force is a ``body_force`` the benchmark's hook applies.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprio.core.config.schema import Config
from proprio.core.errors import ConfigError

PRESS_DEPTH_M = 0.02  # below the surface: ~200 N with the reference arm's controller stiffness
PUSH_SHARE = 0.5  # at most this share of what the arm can push at the hover pose
PAYLOAD_SHARE = 0.2  # a payload at most this share of what it can hold there
DEFAULT_PAYLOAD_KG = 5.0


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
    wall: dict[str, Any] | None = None  # this scenario's ``simulator.wall`` (its fields), None = the config's
    body_force: BodyForce | None = None  # a force on a link before the tool (compared in joint space)

    def overrides(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "simulator.trajectory": {"loop": False, "waypoints": [{"t_s": t, "position_m": p} for t, p in self.waypoints]},
        }
        if self.wall is not None:
            out["simulator.wall"] = dict(self.wall)
        return out


@dataclass(frozen=True)
class BodyForce:
    """A world-frame force (N) on a point of a link other than the tool: ``offset_m`` (m) in the
    link's frame ``frame`` (a URDF link: a Pinocchio body frame and a MuJoCo body), ramped in
    linearly over ``ramp_s`` (s) from ``on_s`` (s).  The tool wrench is not defined for it: the
    benchmark compares the estimated external joint torques with the true Jᵀ_point·f."""

    frame: str
    offset_m: tuple[float, float, float]
    force_n: tuple[float, float, float]
    on_s: float
    ramp_s: float = 0.3

    def at(self, t_s: float) -> NDArray[np.float64]:
        """The force (N, world axes) at time ``t_s`` (s)."""
        s = min(max((t_s - self.on_s) / self.ramp_s, 0.0), 1.0) if self.ramp_s > 0 else float(t_s >= self.on_s)
        return s * np.array(self.force_n, dtype=float)


def anchor_points(cfg: Config, press_depth_m: float = PRESS_DEPTH_M) -> tuple[list[float], list[float]]:
    """(hover, press) of a config: its trajectory's first waypoint, and that point moved to
    ``press_depth_m`` below its wall along the wall's normal."""
    tr = cfg.simulator.trajectory
    if tr is None or not tr.waypoints:
        raise ValueError("the accuracy benchmark needs simulator.trajectory (its first waypoint is the hover point)")
    hover = np.array(tr.waypoints[0].position_m, dtype=float)
    w = cfg.simulator.wall
    n = np.array(w.normal, dtype=float)
    n /= np.linalg.norm(n)
    height = float(np.dot(hover - np.array(w.point_m), n))
    press = hover - (height + press_depth_m) * n
    return hover.tolist(), press.tolist()


@dataclass(frozen=True)
class Capacity:
    """What the arm can do at the hover pose within its URDF effort limits (N, kg)."""

    push_n: float  # a force on the tool into the wall (along −normal)
    hold_kg: float  # a weight on the tool (along gravity)
    press_depth_m: float  # the scenarios' press below the wall's surface
    payload_kg: float  # the payload scenario's mass


def _along(effort: NDArray[np.float64], gravity_nm: NDArray[np.float64], jac_col: NDArray[np.float64]) -> float:
    """The largest force along a direction whose joint torques Jᵀ·f stay within the effort limits
    on top of gravity's (inf where no joint limits it)."""
    margin = np.maximum(effort - np.abs(gravity_nm), 0.0)
    limited = (np.abs(jac_col) > 1e-9) & np.isfinite(effort) & (effort > 0.0)
    return float(np.min(margin[limited] / np.abs(jac_col[limited]))) if limited.any() else float("inf")


def _hover_pose(cfg: Config) -> tuple[Any, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(plant robot model, q at the hover point by IK from the start pose, gravity torques N·m,
    the actuated joints' URDF effort limits N·m); a ConfigError where gravity alone exceeds one."""
    from proprio.core.build import build_plant_robot
    from proprio.core.mapping import DampedLeastSquaresIK

    robot = build_plant_robot(cfg)
    hover, _ = anchor_points(cfg)
    q0 = np.array(cfg.simulator.initial_q_rad, dtype=float) if cfg.simulator.initial_q_rad else robot.neutral()
    ik = DampedLeastSquaresIK(robot, max_iterations=100)
    q = ik.solve(q0, np.array(hover))
    data = robot.new_data()
    g = robot.gravity(data, q)
    tree_effort = np.asarray(robot.model.effortLimit, dtype=float)
    effort = np.array([tree_effort[robot.body_names.index(name)] for name in robot.joint_names])  # the actuated joints' (closed chains too)
    over = np.abs(g) >= effort
    if over.any():
        i = int(np.flatnonzero(over)[0])
        raise ConfigError(
            "simulator.trajectory.waypoints[0]",
            f"at the hover point gravity alone asks {abs(g[i]):.4g} N·m of {robot.joint_names[i]}, beyond its URDF effort limit {effort[i]:g}: the arm cannot hold itself there",
        )
    return robot, q, g, effort


def capacity(cfg: Config) -> Capacity:
    """The push and hold capacity at the hover point (the tip put there by IK from the start
    pose), and the press depth and payload that fit them."""
    robot, q, g, effort = _hover_pose(cfg)
    data = robot.new_data()
    jac = robot.frame_jacobian(data, q, robot.tip_frame_id)[:3]
    w = cfg.simulator.wall
    n = np.array(w.normal, dtype=float) / np.linalg.norm(w.normal)
    grav = np.array(cfg.robot.gravity_m_s2, dtype=float)
    g_dir = grav / max(float(np.linalg.norm(grav)), 1e-9)
    push = _along(effort, g, jac.T @ n)
    hold = _along(effort, g, jac.T @ g_dir) / max(float(np.linalg.norm(grav)), 1e-9)
    depth = min(PRESS_DEPTH_M, PUSH_SHARE * push / cfg.simulator.controller.stiffness_n_per_m)
    rated = cfg.robot.payload_kg if cfg.robot.payload_kg is not None else DEFAULT_PAYLOAD_KG
    return Capacity(push_n=push, hold_kg=hold, press_depth_m=depth, payload_kg=min(rated, PAYLOAD_SHARE * hold))


def scenarios(cfg: Config, hold_s: float = 2.0) -> list[Scenario]:
    h = float(hold_s)
    cap = capacity(cfg)
    HOVER, PRESS = anchor_points(cfg, cap.press_depth_m)
    payload = round(cap.payload_kg, 2)
    hx, hy, hz = HOVER

    def at(dx: float, dy: float, dz: float) -> list[float]:
        return [hx + dx, hy + dy, hz + dz]

    SLIDE = [PRESS[0], PRESS[1] + 0.20, PRESS[2]]
    return [
        Scenario(
            "free_space",
            "free motion in the air (no contact): bias and noise",
            [(1.5, HOVER), (3.0, at(-0.15, -0.15, 0.13)), (4.5, at(0.0, 0.15, 0.03)), (6.0, HOVER)],
            6.0 + 0.5 * h,
            None,
            contact=False,
        ),
        Scenario(
            "contact_step",
            "a fast press onto the table (force step)",
            [(1.5, HOVER), (2.5, HOVER), (2.62, PRESS)],
            2.62 + 1.5 + h,
            (2.62 + 1.5, 2.62 + 1.5 + h),
            step_time_s=2.5,
        ),
        Scenario(
            "sustained_push",
            "press slowly and hold (static contact)",
            [(1.5, HOVER), (3.0, PRESS)],
            3.0 + 1.0 + h,
            (4.0, 4.0 + h),
        ),
        Scenario(
            "sliding",
            "press, then slide 20 cm along the table while pushing",
            [(1.5, HOVER), (3.0, PRESS), (3.5, PRESS), (3.5 + 1.0 + h, SLIDE)],
            3.5 + 1.0 + h + 0.5,
            (3.5 + 0.25 * (1.0 + h), 3.5 + 0.75 * (1.0 + h)),
        ),
        Scenario(
            "payload",
            f"grasp an unmodelled {payload:g} kg payload at 2.5 s and hold it, no contact",
            [(1.5, HOVER)],
            2.5 + 1.0 + h,
            (3.5, 3.5 + h),
            step_time_s=2.5,
            payload_kg=payload,
            payload_attach_s=2.5,
        ),
    ]


# ----------------------------------------------------------------- contacts in several directions
SCENARIO_SETS = ("default", "contacts", "poses", "all")  # ``--scenarios``: the five above, the ones below, or all
WALL_GAP_M = 0.03  # the side and inclined walls' surface this far from the hover point along the push
TANGENTIAL_FRICTION = 0.5  # the wall's friction coefficient in push_tangential (a rubber pad on the tool)
TANGENTIAL_DRAG_M = 0.10  # push_tangential drags the pressed tool this far towards the base
INCLINE_RAD = float(np.deg2rad(45.0))  # push_inclined_wall's normal, tilted from vertical towards the base


def _unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return v / float(np.linalg.norm(v))


def _frames(cfg: Config, hover: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(up, reach, side) unit vectors at the hover point (world axes): up against gravity, reach
    the horizontal direction from the base's origin to the hover point (+x where it is above the
    base), side = up × reach (to the left of the reach)."""
    grav = np.array(cfg.robot.gravity_m_s2, dtype=float)
    up = -_unit(grav) if np.linalg.norm(grav) > 1e-9 else np.array([0.0, 0.0, 1.0])
    horizontal = hover - float(np.dot(hover, up)) * up
    if np.linalg.norm(horizontal) < 1e-6:
        horizontal = np.array([1.0, 0.0, 0.0]) - up[0] * up
    reach = _unit(horizontal)
    return up, reach, np.cross(up, reach)


def _wall(cfg: Config, point_m: NDArray[np.float64], normal: NDArray[np.float64], **changes: float) -> dict[str, Any]:
    """The config's ``simulator.wall`` with its surface moved (``point_m``, ``normal``) and ``changes``
    (the override replaces the whole section, so every field is given)."""
    w = dataclasses.asdict(cfg.simulator.wall)
    w.update(enabled=True, point_m=[float(x) for x in point_m], normal=[float(x) for x in _unit(normal)], **changes)
    return w


def _forearm(robot: Any, q: NDArray[np.float64], upper_arm: bool = False) -> tuple[str, NDArray[np.float64], NDArray[np.float64]]:
    """The forearm contact point at ``q``: the middle of the longest link between two joints of the
    tip's chain from its third joint on (grips6: the forearm j3→j4; pallet4: the forearm j3_elbow→j_wrist);
    ``upper_arm``: the middle of the link from the chain's second joint to its third (grips6's and
    pallet4's upper arm).  Returns (the link's frame name, the point in that frame (m), the point
    in the world (m))."""
    import pinocchio as pin

    m = robot.model
    data = robot.new_data()
    robot.forward_kinematics(data, q)
    chain = []
    j = int(m.frames[robot.tip_frame_id].parentJoint)
    while j > 0:
        chain.append(j)
        j = int(m.parents[j])
    chain.reverse()  # root → tip
    if len(chain) < 4:
        raise ConfigError("robot.urdf", f"forearm_contact needs at least 4 joints on the tip's chain, {len(chain)} here")
    best = (
        1
        if upper_arm
        else max(range(2, len(chain) - 1), key=lambda k: float(np.linalg.norm(data.oMi[chain[k + 1]].translation - data.oMi[chain[k]].translation)))
    )
    ja, jb = chain[best], chain[best + 1]
    mid = 0.5 * (data.oMi[ja].translation + data.oMi[jb].translation)
    name = next(
        (f.name for f in m.frames if f.type == pin.FrameType.BODY and int(f.parentJoint) == ja and np.allclose(f.placement.homogeneous, np.eye(4))), None
    )
    if name is None:
        raise ConfigError("robot.urdf", f"no link frame at joint {m.names[ja]!r} for forearm_contact")
    offset = data.oMi[ja].rotation.T @ (mid - data.oMi[ja].translation)
    return str(name), offset, mid


def contact_scenarios(cfg: Config, hold_s: float = 2.0) -> list[Scenario]:
    """Contacts in several directions, placed from the hover point and the arm's capacity there:

    - ``push_side_wall``: a vertical wall ``WALL_GAP_M`` to the side of the hover point (its normal
      horizontal, across the reach), pressed into and held;
    - ``push_inclined_wall``: a wall whose normal is tilted 45° from vertical towards the base,
      ``WALL_GAP_M`` from the hover point along the push (out and down), pressed into and held;
    - ``push_tangential``: the config's wall with friction ``TANGENTIAL_FRICTION``: press, then drag
      ``TANGENTIAL_DRAG_M`` towards the base while pressing; the friction adds a tangential force
      (about half the normal one) to the true force;
    - ``forearm_contact``: the tool free at the hover point, a force along gravity on the middle of
      the forearm (:func:`_forearm`) ramped in at 2.5 s and held.  The tool wrench is not defined
      there (the truth at the tool is zero); the benchmark compares joint torques;
    - ``upper_arm_contact``: the same on the middle of the upper arm.

    Each press goes ``PRESS_DEPTH_M`` through its surface, or less where that asks more than
    ``PUSH_SHARE`` of what the arm can push along it at the hover pose; the forearm force is the
    controller stiffness × the default press depth, at most ``PUSH_SHARE`` of what the joints
    give at that point.  A wall that the start pose would be behind is a ConfigError."""
    h = float(hold_s)
    cap = capacity(cfg)
    robot, q, g, effort = _hover_pose(cfg)
    hover_l, press_l = anchor_points(cfg, cap.press_depth_m)
    hover, press = np.array(hover_l), np.array(press_l)
    up, reach, side = _frames(cfg, hover)
    kc = cfg.simulator.controller.stiffness_n_per_m
    data = robot.new_data()
    jac = robot.frame_jacobian(data, q, robot.tip_frame_id)[:3]
    q0 = np.array(cfg.simulator.initial_q_rad, dtype=float) if cfg.simulator.initial_q_rad else robot.neutral()
    robot.forward_kinematics(data, q0)
    start = data.oMf[robot.tip_frame_id].translation.copy()

    def wall_push(name: str, description: str, push_dir: NDArray[np.float64]) -> Scenario:
        d = _unit(push_dir)
        depth = min(PRESS_DEPTH_M, PUSH_SHARE * _along(effort, g, jac.T @ d) / kc)
        surface = hover + WALL_GAP_M * d
        if float(np.dot(start - surface, -d)) <= 0.0:
            raise ConfigError("simulator.initial_q_rad", f"{name}: the start pose's tool is behind the scenario's wall at {surface.round(3).tolist()}")
        target = (hover + (WALL_GAP_M + depth) * d).tolist()
        return Scenario(
            name, description, [(1.5, hover_l), (3.0, target)], 3.0 + 1.0 + h, (4.0, 4.0 + h), wall=_wall(cfg, surface, -d), extra={"press_depth_m": depth}
        )

    n0 = _unit(np.array(cfg.simulator.wall.normal, dtype=float))
    drag = -reach - float(np.dot(-reach, n0)) * n0  # towards the base, along the config's wall
    drag_to = (press + TANGENTIAL_DRAG_M * _unit(drag)).tolist()

    def body_push(name: str, upper_arm: bool) -> Scenario:
        frame, offset, point = _forearm(robot, q, upper_arm)
        data = robot.new_data()
        robot.forward_kinematics(data, q)
        fid = robot.model.getFrameId(frame)
        j_frame = robot.frame_jacobian(data, q, fid)
        r = point - data.oMf[fid].translation
        j_point = j_frame[:3] - np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]]) @ j_frame[3:]
        f_dir = -up
        f_mag = min(kc * PRESS_DEPTH_M, PUSH_SHARE * _along(effort, g, j_point.T @ f_dir))
        fx, fy, fz = (float(x) for x in f_mag * f_dir)
        return Scenario(
            name,
            f"a {f_mag:.0f} N force down on the middle of {frame} at 2.5 s, the tool free (compared in joint space)",
            [(1.5, hover_l)],
            2.5 + 1.0 + h,
            (3.5, 3.5 + h),
            step_time_s=2.5,
            body_force=BodyForce(frame, (float(offset[0]), float(offset[1]), float(offset[2])), (fx, fy, fz), on_s=2.5),
        )

    return [
        wall_push("push_side_wall", "press into a vertical wall to the side (normal across the reach) and hold", side),
        wall_push(
            "push_inclined_wall",
            "press into a wall tilted 45° (normal up and towards the base) and hold",
            np.cos(INCLINE_RAD) * -up + np.sin(INCLINE_RAD) * reach,
        ),
        Scenario(
            "push_tangential",
            f"press, then drag {100 * TANGENTIAL_DRAG_M:.0f} cm towards the base on a μ = {TANGENTIAL_FRICTION:g} wall (a tangential force)",
            [(1.5, hover_l), (3.0, press_l), (3.5, press_l), (3.5 + 1.0 + h, drag_to)],
            3.5 + 1.0 + h + 0.5,
            (3.5 + 0.25 * (1.0 + h), 3.5 + 0.75 * (1.0 + h)),
            wall=_wall(cfg, np.array(cfg.simulator.wall.point_m, dtype=float), n0, friction_coefficient=TANGENTIAL_FRICTION),
        ),
        body_push("forearm_contact", False),
        body_push("upper_arm_contact", True),
    ]


def scenario_set(cfg: Config, hold_s: float = 2.0, which: str = "default") -> list[Scenario]:
    """``which`` of ``SCENARIO_SETS``: ``default`` (:func:`scenarios`, the five), ``contacts``
    (:func:`contact_scenarios`) or ``all`` (both); anything else is a ConfigError naming ``--scenarios``."""
    if which not in SCENARIO_SETS:
        raise ConfigError("--scenarios", f"unknown scenario set {which!r} (known: {list(SCENARIO_SETS)})")
    out = scenarios(cfg, hold_s) if which in ("default", "all") else []
    if which in ("contacts", "all"):
        out += contact_scenarios(cfg, hold_s)
    if which in ("poses", "all"):
        out += pose_scenarios(cfg, hold_s)
    return out


# ----------------------------------------------------------------- the static push at other poses
POSE_SHIFT_M = 0.08  # the other hover points: this far from the first, along the reach and to each side
POSES = (("reach_in", -1.0, 0.0), ("reach_out", 1.0, 0.0), ("left", 0.0, 1.0), ("right", 0.0, -1.0))  # (name, × reach, × side)


def pose_scenarios(cfg: Config, hold_s: float = 2.0) -> list[Scenario]:
    """``sustained_push_<pose>``: the sustained push (press slowly through the config's wall and
    hold) at the hover point moved ``POSE_SHIFT_M`` along the reach (towards the base and away)
    and to either side, parallel to the wall.  The joints sit elsewhere, so gravity, friction and
    the Jacobian through which joint errors reach the tool differ from the first pose's; the
    press depth is the first pose's.  The tool moves to its pose's hover point first (where
    ``tared`` zeros the estimate), then presses."""
    h = float(hold_s)
    cap = capacity(cfg)
    hover_l, press_l = anchor_points(cfg, cap.press_depth_m)
    hover, press = np.array(hover_l), np.array(press_l)
    _, reach, side = _frames(cfg, hover)
    n = _unit(np.array(cfg.simulator.wall.normal, dtype=float))
    out = []
    for name, a, b in POSES:
        shift = POSE_SHIFT_M * (a * reach + b * side)
        shift -= float(np.dot(shift, n)) * n  # parallel to the wall: the same height above it
        out.append(
            Scenario(
                f"sustained_push_{name}",
                f"press slowly and hold, {POSE_SHIFT_M * 100:g} cm {name.replace('_', ' ')} of the first hover point",
                [(1.5, (hover + shift).tolist()), (3.0, (press + shift).tolist())],
                3.0 + 1.0 + h,
                (4.0, 4.0 + h),
                extra={"shift_m": shift.tolist()},
            )
        )
    return out
