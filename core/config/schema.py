"""The installation config: one YAML file per robot installation.

Sections: ``robot``, ``joints``, ``can``, ``estimator``, ``gateway``,
``simulator``.  Units are in the key names.  See docs/config.md (generated from this file).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from proprio.core.config.typed import documented, num
from proprio.estimator.base import EstimatorKind


# --------------------------------------------------------------------- robot
@dataclass(frozen=True)
class ClosedChainConfig:
    """A closed-chain arm (e.g. a parallelogram linkage) as its URDF's spanning tree plus a
    constant map from the configured (actuated) joints to every tree joint, q_tree = G·q."""

    tree: dict[str, dict[str, float]] = field(
        metadata={"doc": "every movable URDF joint → {configured joint: coefficient}; a configured joint maps to itself with 1"}
    )
    loops: tuple[tuple[str, str], ...] = documented((), "pairs of URDF frames the linkage keeps together (the loop closure; checked by the simulator's tests)")


@dataclass(frozen=True)
class RobotConfig:
    name: str = documented(doc="installation name, shown in status")
    urdf: Path = documented(doc="the arm's URDF (relative to the config file)")
    tip_frame: str = documented(doc="URDF link or joint frame where the wrench is estimated")
    gravity_m_s2: tuple[float, float, float] = documented((0.0, 0.0, -9.81), "gravity in the URDF base frame")
    closed_chain: ClosedChainConfig | None = documented(
        None, "spanning tree + loop closure of a closed-chain arm; none = a serial arm whose movable URDF joints are the configured joints"
    )
    parameters: Path | None = documented(
        None,
        "identified dynamic parameters (`proprio identify`): the estimators use its inertias, armature and friction instead of the URDF's and the joints' (the simulator keeps the URDF: it is the truth)",
    )
    payload_kg: float | None = num(
        None,
        gt=0.0,
        doc="the arm's rated payload (kg): the accuracy benchmark's payload scenario grasps this much (none: 5 kg, at most a fifth of what the arm holds at its hover pose)",
    )
    locked_joints: dict[str, float] = field(
        default_factory=dict,
        metadata={
            "doc": "movable URDF joints the site never moves (a gripper, a joint bolted in place) → the position they are held at (rad or m); the model keeps them fixed there and `joints` lists the other movable joints"
        },
    )


# --------------------------------------------------------------------- joints
@dataclass(frozen=True)
class JointSignals:
    """DBC signal names of one joint's frame."""

    position: str = documented(doc="joint position signal (rad after DBC scaling)")
    counter: str | None = documented(None, "rolling counter signal (gaps and duplicates are counted)")
    pressure_a: str | None = documented(None, "chamber A pressure signal (Pa); hydraulic actuators")
    pressure_b: str | None = documented(None, "chamber B pressure signal (Pa); hydraulic actuators")
    current: str | None = documented(None, "motor current signal (A); electric actuators")
    status: str | None = documented(None, "sensor status signal; non-zero marks the joint faulty")


@dataclass(frozen=True)
class SetpointSignals:
    """DBC signals of one joint's position set point, in a frame the gateway sends to the arm
    (``gateway.command``); joints may share a frame (then they share its counter)."""

    frame: str = documented(doc="DBC message carrying the set point (sender GATEWAY)")
    position: str = documented(doc="set point position signal (rad after DBC scaling; `position_offset_rad` and `position_scale` apply as for the state frame)")
    counter: str | None = documented(None, "the frame's rolling counter signal (+1 per frame sent)")


@dataclass(frozen=True)
class RotaryVaneActuator:
    """Rotary hydraulic actuator: tau = (pA - pB) * D."""

    kind: Literal["rotary_vane"]
    displacement_m3_per_rad: float = num(gt=0.0)


@dataclass(frozen=True)
class LinearCylinderActuator:
    """Double-acting cylinder between a base anchor on the parent link and a rod anchor on
    the child link.  Cylinder length L(q) = sqrt(a^2 + b^2 - 2ab cos(q + theta0));
    joint torque tau = (pA*AA - pB*AB) * dL/dq."""

    kind: Literal["linear_cylinder"]
    area_a_m2: float = num(gt=0.0, doc="piston (cap) side area")
    area_b_m2: float = num(gt=0.0, doc="rod side (annulus) area")
    base_anchor_m: float = num(gt=0.0, doc="distance joint axis -> cylinder base pivot (a)")
    rod_anchor_m: float = num(gt=0.0, doc="distance joint axis -> rod-end pivot (b)")
    angle_offset_rad: float = num(gt=0.0, lt=3.141592653589793, doc="theta0: angle between the anchors at q=0")


@dataclass(frozen=True)
class ElectricActuator:
    """Brushless AC motor with gearing: tau = Kt * i_rms * N * efficiency."""

    kind: Literal["electric"]
    torque_constant_nm_per_a: float = num(gt=0.0)
    gear_ratio: float = num(gt=0.0)
    efficiency: float = num(1.0, gt=0.0, le=1.0)


ActuatorConfig = RotaryVaneActuator | LinearCylinderActuator | ElectricActuator


@dataclass(frozen=True)
class FrictionConfig:
    """The estimator's friction model: tau_f = Fc * tanh(dq / v_s) + Fv * dq."""

    coulomb_nm: float = num(0.0, ge=0.0)
    viscous_nm_s_per_rad: float = num(0.0, ge=0.0)
    smooth_velocity_rad_s: float = num(0.01, gt=0.0)


@dataclass(frozen=True)
class JointConfig:
    name: str = documented(doc="URDF joint name; joints are listed in URDF order")
    frame: str = documented(doc="DBC message carrying this joint's signals")
    signals: JointSignals  # type: ignore[misc]  # documented() above is a field without a default
    actuator: ActuatorConfig = documented(doc="pressures/current → joint torque model, chosen by `kind`")
    friction: FrictionConfig = FrictionConfig()
    position_offset_rad: float = documented(0.0, "added to the scaled position (encoder zero)")
    position_scale: float = num(1.0, doc="multiplies the decoded position (use -1 to flip an encoder)")
    armature_kgm2: float = num(0.0, ge=0.0, doc="reflected actuator inertia added to the model's diagonal")
    setpoint: SetpointSignals | None = documented(None, "the joint's set point signals (needed by `gateway.command`)")


# --------------------------------------------------------------------- CAN
@dataclass(frozen=True)
class CanConfig:
    dbc: Path = documented(doc="the CAN signal map (relative to the config file)")
    interface: str = documented(
        "virtual", "python-can interface: `virtual` (in-process; with `simulator.enabled`, the embedded simulator), `socketcan` (Linux), ..."
    )
    channel: str = documented("proprio0", "python-can channel, e.g. `vcan0`, `can0`")
    bitrate: int | None = num(None, gt=0, doc="bit/s, for interfaces that set it (not virtual/socketcan)")
    stale_after_ms: float = num(5.0, gt=0.0, le=1000.0, doc="a joint whose newest frame is older is stale")
    sensor_period_ms: float = num(1.0, gt=0.0, le=100.0, doc="nominal period of each joint's frames")
    kernel_filters: bool = documented(True, "install receive filters for the configured ids (kernel-side on socketcan)")
    error_hold_ms: float = num(
        20.0,
        ge=0.0,
        le=10000.0,
        doc="outputs carry bus_fault for this long after a CAN error frame (bus-off: until the controller restarts or data flows again)",
    )


# --------------------------------------------------------------------- estimator
@dataclass(frozen=True)
class MomentumParams:
    gain_per_s: float = num(60.0, gt=0.0, doc="observer bandwidth K (first-order lag 1/K)")


@dataclass(frozen=True)
class DirectParams:
    """Direct evaluation of the dynamics with q̇, q̈ from a causal Savitzky-Golay filter."""

    window: int = num(31, ge=3, le=201, doc="Savitzky-Golay window (cycles) for q̇ and q̈")
    polyorder: int = num(2, ge=2, le=5, doc="Savitzky-Golay order (≥ 2 for q̈)")
    lowpass_hz: float = num(30.0, ge=0.0, doc="first-order output low-pass cut-off (0 = none)")


@dataclass(frozen=True)
class ObserverParams:
    """State observer on (q, q̇): Luenberger, or with sliding terms (``kind: sliding``)."""

    bandwidth_hz: float | None = num(None, gt=0.0, doc="linear observer bandwidth; null = gateway.rate_hz / 40")
    damping_ratio: float = num(1.0, gt=0.0, doc="zeta of the linear error dynamics")
    k3_rad_s: float = num(0.0, ge=0.0, doc="sliding gain on the position equation (sliding only)")
    k4_rad_s2: float = num(20.0, ge=0.0, doc="sliding gain on the velocity equation (sliding only); tau gets H*k4*s")
    boundary_layer_rad: float = num(1.0e-3, ge=0.0, doc="phi of sat(e/phi) against chattering; 0 = pure sign (sliding only)")


@dataclass(frozen=True)
class VelocityFilterConfig:
    """Causal Savitzky-Golay differentiator of the encoder positions."""

    window: int = num(7, ge=2, le=101, doc="samples in the causal Savitzky-Golay window")
    polyorder: int = num(2, ge=1, le=5, doc="polynomial order (< window)")


@dataclass(frozen=True)
class WrenchMapConfig:
    """F = pinv(J^T) tau by damped least squares (damping grows near singularities)."""

    max_damping: float = num(0.05, ge=0.0, doc="lambda_max of the adaptive damping")
    singular_threshold: float = num(0.05, gt=0.0, doc="smallest singular value of J below which damping starts")
    max_condition: float = num(200.0, gt=1.0, doc="above this condition number the wrench is flagged ill-conditioned")
    mode: Literal["wrench", "force"] = documented(
        "force", "`wrench`: full 6-D map; `force`: point contact, 3 forces fitted to all joints by weighted least squares, torques 0"
    )
    joint_torque_std_nm: tuple[float, ...] = documented(
        (), "force mode: expected torque error per joint (weights 1/std²); empty = each joint's Coulomb friction (min 0.1)"
    )
    frame: str = documented(
        "world_aligned",
        "the frame the published wrench is expressed in (its id in the wire's frame byte): `world_aligned` (0: the tip origin, world axes), `tip` (1: the tip origin and axes, as a wrist F/T sensor), `base` (2: the base origin and axes, the moment about the base), or a URDF link or joint name (3: its origin and axes)",
    )


@dataclass(frozen=True)
class ContactConfig:
    """Contact and collision events from τ̂ext and the tip wrench (estimator/contact.py)."""

    enabled: bool = documented(True, "detect contact and collision per joint and per tip axis; each change is published on `P/contact` and recorded")
    joint_contact_nm: tuple[float, ...] = documented(
        (), "per joint: the |τ̂ext| (N·m) from which the joint is in contact; empty = `contact_friction_factor` × each joint's Coulomb friction (at least 0.5)"
    )
    joint_collision_nm: tuple[float, ...] = documented(
        (), "per joint: the collision level (N·m, above contact); empty = `collision_friction_factor` × each joint's Coulomb friction (at least 1)"
    )
    contact_friction_factor: float = num(
        3.0, gt=0.0, doc="default contact levels in units of the friction a joint can hide at rest: what the model cannot see must not read as a contact"
    )
    collision_friction_factor: float = num(8.0, gt=0.0, doc="default collision levels, the same units (above `contact_friction_factor`)")
    axis_contact: tuple[float, ...] = documented(
        (),
        "per tip axis fx fy fz (N), tx ty tz (N·m), in the wrench map's frame (tip origin, world axes): the contact level; empty = `contact_friction_factor` × the largest value each axis reads from the joints' friction bands at the start pose (an axis the map does not estimate, e.g. torques in `force` mode, never triggers)",
    )
    axis_collision: tuple[float, ...] = documented((), "per tip axis: the collision level; empty = `collision_friction_factor` × the same")
    release_ratio: float = num(0.7, gt=0.0, lt=1.0, doc="a level ends when its signal falls below this share of its threshold (hysteresis)")
    debounce_ms: float = num(2.0, ge=0.0, le=100.0, doc="a level starts when its signal has stayed at or above its threshold this long (at least one cycle)")
    isolate: bool = documented(
        False,
        "on each joint's entry into contact, name the touched link and the contact point (least squares on τ̂ext; 1.5-3 ms, after that cycle's wrench); off by default: in the daemon it adds a one-off ~28 MB of RSS in the first seconds (tools/soak, 20 s on grips6's scripted run: flat after, slope 0; cause not identified, offline 3000 isolations add none); `proprio bench accuracy` runs it offline",
    )


@dataclass(frozen=True)
class UncertaintyConfig:
    """The per-axis standard uncertainty published with every wrench (estimator/uncertainty.py): what the site knows of its model's and sensors' errors, mapped to the tip."""

    enabled: bool = documented(True, "estimate σ per axis on every sample (wire layout 2 carries it); off: σ is published as +inf (unknown)")
    friction_share: float = num(
        0.3,
        ge=0.0,
        le=10.0,
        doc="the joints' friction coefficients are known to ± this share (a sliding joint's friction error; it widens a stuck joint's band too)",
    )
    breakaway_ratio: float = num(
        1.5, ge=0.0, le=10.0, doc="a stuck joint can hold up to this × its Coulomb friction (× 1 + `friction_share`), any value in between, unseen by the model"
    )
    gravity_share: float = num(
        0.10,
        ge=0.0,
        le=10.0,
        doc="the model's gravity torque is known to this share (1σ): the URDF's mass and centre-of-mass error (CAD: 5-15 %); not used where `model_torque_std_nm` is given",
    )
    model_torque_std_nm: tuple[float, ...] = documented(
        (),
        "per joint, the model's torque error (1σ, N·m), e.g. from `proprio identify`'s validation RMS; empty = `gravity_share` × the gravity torque at the current pose",
    )
    pressure_offset_share: float = num(
        0.0, ge=0.0, le=1.0, doc="each pressure signal's zero is known to ± this share of its DBC range (a transmitter's offset accuracy, % FS / 100)"
    )
    current_offset_share: float = num(0.0, ge=0.0, le=1.0, doc="each current signal's zero is known to ± this share of its DBC range")
    torque_gain_share: float = num(
        0.0, ge=0.0, le=1.0, doc="the measured torque's gain is known to ± this share (a transmitter's gain accuracy, a drive's torque constant)"
    )
    joint_torque_std_nm: tuple[float, ...] = documented((), "per joint, a further independent torque error (1σ, N·m); empty = none")
    noise_window_ms: float = num(500.0, gt=0.0, le=60000.0, doc="time constant of the running variance of τ̂ext that measures its noise")
    refresh_ms: float = num(
        10.0,
        gt=0.0,
        le=1000.0,
        doc="the map's operator, the gravity torque and the sensors' torque per unit (which change with the pose only) are refreshed at this period",
    )


@dataclass(frozen=True)
class EstimatorConfig:
    kind: EstimatorKind = documented("momentum", "which estimator runs in the cycle")
    momentum: MomentumParams = MomentumParams()
    direct: DirectParams = DirectParams()
    luenberger: ObserverParams = ObserverParams()
    sliding: ObserverParams = ObserverParams()
    velocity_filter: VelocityFilterConfig = VelocityFilterConfig()
    wrench: WrenchMapConfig = WrenchMapConfig()
    contact: ContactConfig = ContactConfig()
    uncertainty: UncertaintyConfig = UncertaintyConfig()
    warmup_ms: float = num(100.0, ge=0.0, doc="outputs are flagged invalid until the estimator has run this long")
    tare_ms: float = num(100.0, ge=0.0, le=10000.0, doc="a tare averages the estimate over this long before zeroing it")
    tare_stuck_friction_factor: float = num(
        2.0,
        ge=0.0,
        doc="a tare leaves alone, on each joint that stuck during its window, this many times the joint's Coulomb friction (its breakaway, with the model's uncertainty): only what friction cannot explain is removed, so a tare cannot make a joint's offset worse (docs/accuracy.md); 0: the plain tare",
    )
    tare_sliding_friction_factor: float = num(
        0.3,
        ge=0.0,
        doc="the same on a joint that slid during the window (faster than 3 × its `friction.smooth_velocity_rad_s` in 90 % of the samples): the kinetic-friction uncertainty; a tare taken while moving slowly removes more",
    )
    max_force_n: float = num(20000.0, gt=0.0, doc="an estimated tip force above this is a diverged estimate: flagged numeric_fault, estimator reset")
    max_torque_nm: float = num(5000.0, gt=0.0, doc="the same bound for the estimated tip torque")


# --------------------------------------------------------------------- gateway
@dataclass(frozen=True)
class ZenohConfig:
    mode: Literal["peer", "client", "router"] = documented("peer", "Zenoh session mode of the daemon")
    listen: tuple[str, ...] = documented(("tcp/127.0.0.1:7447",), "explicit endpoints, e.g. `tcp/127.0.0.1:7447` (scouting is always off)")
    connect: tuple[str, ...] = documented((), "endpoints to connect to (a router, another peer)")
    key_prefix: str = documented("proprio/grips6", "prefix P of every key (P/wrench, P/status, ...)")
    config_file: Path | None = documented(
        None,
        "the daemon's Zenoh config file (JSON5; relative to the config file): TLS, `transport/auth/usrpwd`, `access_control`; mode, scouting and the endpoints above are applied on top (examples: `configs/zenoh/`)",
    )
    allow_tare: bool = documented(
        False,
        "declare the `P/tare` queryables (a network write: it changes the estimate); true needs authentication in `config_file` (usrpwd, or mutual TLS on TLS-only endpoints)",
    )
    wrench_layout: Literal[1, 2] = documented(
        2,
        "the `P/wrench` layout: 2 carries σ per axis (112 bytes); 1 is the 88-byte layout without it, for a client that reads only 1 (such a client rejects a 2 by its size and version byte: it fails loudly, never misreads)",
    )


@dataclass(frozen=True)
class PhaseLockConfig:
    enabled: bool = documented(
        False,
        "slide the cycle's deadline grid, at most `max_step_us` per cycle, so the newest sensor frame lands `margin_us` before a deadline, and start a cycle early once every joint's new frame is in (cuts frame → wrench latency when the sensor and the cycle share a rate; off: a fixed grid)",
    )
    margin_us: float = num(
        200.0,
        ge=0.0,
        le=5000.0,
        doc="how long before the deadline the newest frame should arrive: above the frames' arrival jitter (a cycle starts when its frames are in, so a wider margin costs no latency)",
    )
    wait_us: float = num(
        450.0,
        gt=0.0,
        le=5000.0,
        doc="from this long before each deadline the cycle waits on the bus (asleep in its receive, or polling it with `busy_wait`) and starts as soon as every joint's new frame is in; above `margin_us` plus the OS's wake-up lateness (tens of µs), below the period",
    )
    busy_wait: bool = documented(
        False,
        "wait for the frames by polling the bus (a core's time for `wait_us` of each period; the frame is taken within µs) instead of asleep in its receive (no CPU; the kernel's wake-up costs tens of µs, up to ~100 on a VM)",
    )
    max_step_us: float = num(20.0, gt=0.0, le=500.0, doc="the largest shift of one deadline")


@dataclass(frozen=True)
class CommandMappingConfig:
    """Master → slave: slave tip target = offset_m + scale · R(rotation_rpy_rad) · master position."""

    scale: float = num(1.0, gt=0.0, doc="slave metres per master metre")
    offset_m: tuple[float, float, float] = documented((0.0, 0.0, 0.0), "slave tip position (world) for the master at its origin")
    rotation_rpy_rad: tuple[float, float, float] = documented((0.0, 0.0, 0.0), "roll, pitch, yaw of the master's base axes in the slave's world axes")
    force_scale: float = num(1.0, gt=0.0, doc="master newtons per slave newton, for the client that renders the wrench (the gateway publishes slave newtons)")


@dataclass(frozen=True)
class CommandLimitsConfig:
    workspace_min_m: tuple[float, float, float] = documented((-5.0, -5.0, -5.0), "lower corner of the box (world) the slave tip target must stay in")
    workspace_max_m: tuple[float, float, float] = documented((5.0, 5.0, 5.0), "upper corner of that box")
    max_speed_m_s: float = num(0.25, gt=0.0, doc="pose mode: the set point slews toward the target at most this fast (tip)")
    max_joint_speed_rad_s: float = num(1.0, gt=0.0, doc="the set point slews at most this fast per joint (both modes)")
    max_step_m: float = num(0.05, gt=0.0, doc="pose mode: a target further than this from the previous one (or from the held set point) is rejected")
    max_joint_step_rad: float = num(0.2, gt=0.0, doc="joint mode: the same bound per joint")
    joint_limit_margin_rad: float = num(0.0, ge=0.0, doc="targets must stay this far inside the URDF joint limits")
    timeout_ms: float = num(
        100.0, gt=0.0, le=10000.0, doc="no accepted command for this long: hold the set point where it is (status `command.state: holding`)"
    )


@dataclass(frozen=True)
class CommandIkConfig:
    """Damped least squares IK (proprio.core.mapping.DampedLeastSquaresIK), solved when a pose command arrives."""

    damping: float = num(0.02, gt=0.0, doc="lambda of the damped least squares step (m)")
    orientation_weight: float = num(
        0.3,
        ge=0.0,
        doc="m/rad of the orientation error against the position error (the tool keeps its orientation at engagement unless the command carries one); 0 = position only; arms with fewer than 6 joints solve position only",
    )
    max_iterations: int = num(30, ge=1, le=1000, doc="iterations per solve (seeded with the last solution)")
    max_residual_m: float = num(0.002, gt=0.0, doc="a target the IK leaves further than this (weighted error) is unreachable: rejected")


@dataclass(frozen=True)
class CommandConfig:
    """The command path: a haptic master's set points in over Zenoh, validated, out on CAN (docs/command-path.md)."""

    enabled: bool = documented(
        False,
        "subscribe to `P/<key>` and send set point frames on CAN (a network write that moves the arm: true needs authentication in `gateway.zenoh.config_file`, as `allow_tare`)",
    )
    key: str = documented("command", "key under the prefix P")
    mode: Literal["pose", "joint"] = documented(
        "pose", "`pose`: tool position (optionally orientation) in master axes, through the mapping and the IK; `joint`: joint positions (rad)"
    )
    mapping: CommandMappingConfig = CommandMappingConfig()
    limits: CommandLimitsConfig = CommandLimitsConfig()
    ik: CommandIkConfig = CommandIkConfig()


@dataclass(frozen=True)
class Ros2TopicsConfig:
    """ROS 2 topic names: relative to `gateway.ros2.namespace` unless they start with `/`."""

    wrench: str = documented("wrench", "`geometry_msgs/msg/WrenchStamped`: the tip wrench, valid samples only")
    wrench_valid: str = documented("wrench_valid", "`std_msgs/msg/Bool`: whether the wrench is valid, on every change and every status period")
    joint_states: str = documented("joint_states", "`sensor_msgs/msg/JointState`: q (rad), q̇ (rad/s), measured τm (N·m)")
    tau_ext: str = documented("tau_ext", "`sensor_msgs/msg/JointState`: τ̂ext (N·m) as `effort` (position and velocity empty), valid samples only")
    diagnostics: str = documented("/diagnostics", "`diagnostic_msgs/msg/DiagnosticArray`: the status, every status period")


@dataclass(frozen=True)
class Ros2Config:
    """ROS 2 topics straight onto the gateway's Zenoh session, as rmw_zenoh publishes them (docs/ros2.md)."""

    enabled: bool = documented(False, "publish the ROS 2 topics (rmw_zenoh's key expressions, CDR payloads, attachments and liveliness tokens)")
    domain_id: int = num(0, ge=0, le=232, doc="ROS_DOMAIN_ID of the ROS 2 machines that should see the topics")
    namespace: str = documented("/proprio", "the node's namespace (absolute; `/` = none)")
    node_name: str = documented("proprio_gateway", "the node's name as `ros2 node list` shows it")
    frame_id: str | None = documented(
        None,
        "`header.frame_id` of the wrench; none = the frame `estimator.wrench.frame` names (`tip`: the tip frame, `base`: the URDF's root link, a URDF frame: its name; `world_aligned` is no TF frame: set one explicitly)",
    )
    joint_rate_hz: float = num(
        100.0, ge=0.0, le=4000.0, doc="at most this many joint-state and τ̂ext messages a second (0: every cycle); the wrench goes every valid cycle"
    )
    topics: Ros2TopicsConfig = Ros2TopicsConfig()


@dataclass(frozen=True)
class GatewayConfig:
    rate_hz: float = num(1000.0, ge=100.0, le=4000.0, doc="control cycle rate: one wrench per cycle")
    spin_us: float = num(50.0, ge=0.0, le=5000.0, doc="busy-wait this long before each deadline")
    estimator_in_process: bool = documented(True, "run the estimator in the daemon's cycle (measured faster than `proprio estimate`)")
    status_period_s: float = num(1.0, gt=0.0, le=60.0, doc="status print/publish period")
    realtime_priority: int = num(
        0,
        ge=0,
        le=99,
        doc="SCHED_FIFO priority of the cycle thread (needs CAP_SYS_NICE or LimitRTPRIO; 0 = normal scheduling; denied = a warning, not an error)",
    )
    cpu_affinity: tuple[int, ...] = documented(
        (),
        "CPUs the daemon may run on (e.g. an isolated core): all its threads, moved when the cycle starts (the embedded simulator's and the recorder's processes keep the CPUs it was started with); empty = any",
    )
    timer_slack_us: float = num(
        1.0,
        ge=0.0,
        le=1000.0,
        doc="the cycle thread's timer slack (Linux `PR_SET_TIMERSLACK`): how late the kernel may wake its sleeps; 0 = the kernel's default (50 µs, measured: each wake 40–80 µs late here); SCHED_FIFO threads have none",
    )
    phase_lock: PhaseLockConfig = PhaseLockConfig()
    zenoh: ZenohConfig = ZenohConfig()
    command: CommandConfig = CommandConfig()
    ros2: Ros2Config = Ros2Config()


@dataclass(frozen=True)
class RecordingConfig:
    """MCAP recording by the daemon (``proprio run --record DIR`` sets ``directory``)
    and by ``proprio record``.  The daemon hands its records to a writer process
    (``proprio.recording.pipe``) through a bounded buffer: when it is full, records are
    counted as dropped, the cycle never waits."""

    directory: str | None = documented(None, "record into this directory, created if missing; relative to the working directory (none = do not record)")
    raw_frames: bool = documented(True, "record every received CAN frame (needed for `proprio replay`)")
    queue_items: int = num(200_000, ge=100, le=10_000_000, doc="bound of the writer queue (items; about 20 s of a 6-joint arm at 1 kHz)")
    flush_s: float = num(0.5, gt=0.0, le=60.0, doc="close the open chunk at least this often: at most this much is lost on a hard kill")
    chunk_kb: int = num(1024, ge=16, le=65536, doc="chunk size before compression")
    compression: Literal["zstd", "lz4", "none"] = documented("zstd", "chunk compression")
    rotate_mb: float = num(1024.0, gt=0.0, doc="start a new file when the current one reaches this size")
    rotate_s: float = num(3600.0, gt=0.0, doc="start a new file after this long")


# --------------------------------------------------------------------- simulator
@dataclass(frozen=True)
class PlantFrictionConfig:
    """The simulator's friction: LuGre (Coulomb + static/Stribeck + viscous + presliding
    stiction whose value at rest depends on history), or ``smooth`` (exactly the
    estimator's Coulomb+viscous model, for closed tests)."""

    kind: Literal["lugre", "smooth"] = documented("lugre", "plant friction law")
    coulomb_nm: float = num(0.0, ge=0.0)
    static_nm: float = num(0.0, ge=0.0, doc="breakaway torque (>= coulomb)")
    viscous_nm_s_per_rad: float = num(0.0, ge=0.0)
    stribeck_velocity_rad_s: float = num(0.02, gt=0.0)
    stiffness_nm_per_rad: float = num(1.0e4, gt=0.0, doc="LuGre sigma0 (presliding stiffness)")
    damping_ratio: float = num(0.7, ge=0.0, doc="LuGre sigma1 as a damping ratio of the presliding mode")
    smooth_velocity_rad_s: float = num(0.01, gt=0.0, doc="for kind=smooth")


@dataclass(frozen=True)
class Waypoint:
    t_s: float = num(ge=0.0, doc="time of arrival (s from start)")
    position_m: tuple[float, float, float] = documented((0.0, 0.0, 0.0), "tip position, world frame")


@dataclass(frozen=True)
class TrajectoryConfig:
    """Tip position waypoints (world frame), joined by minimum-jerk segments; the tool
    keeps the orientation it has at start.  After the last waypoint it loops back to
    ``loop_from_index``."""

    waypoints: tuple[Waypoint, ...]
    loop: bool = documented(True, "repeat after the last waypoint")
    loop_from_index: int = num(0, ge=0, doc="waypoint the loop restarts from")


@dataclass(frozen=True)
class WallConfig:
    """A flat stiff surface: spring-damper normal force, Coulomb friction along it."""

    enabled: bool = documented(True, "simulate the wall")
    point_m: tuple[float, float, float] = documented((0.0, 0.0, 0.0), "a point on the surface, world frame")
    normal: tuple[float, float, float] = documented((0.0, 0.0, 1.0), "outward normal (normalized on load)")
    stiffness_n_per_m: float = num(2.0e5, gt=0.0)
    damping_n_s_per_m: float = num(500.0, ge=0.0)
    friction_coefficient: float = num(0.2, ge=0.0, le=2.0)
    slip_velocity_m_s: float = num(0.02, gt=0.0, doc="velocity scale of the smoothed Coulomb friction")


@dataclass(frozen=True)
class ControllerConfig:
    """Slave controller: Cartesian impedance + gravity compensation + joint damping."""

    stiffness_n_per_m: float = num(8000.0, gt=0.0)
    damping_n_s_per_m: float = num(400.0, ge=0.0)
    rot_stiffness_nm_per_rad: float = num(300.0, gt=0.0)
    rot_damping_nm_s_per_rad: float = num(15.0, ge=0.0)
    joint_damping_nm_s_per_rad: tuple[float, ...] = documented((), "per-joint damping (one value per joint)")


@dataclass(frozen=True)
class SensorNoiseConfig:
    pressure_noise_pa: float = num(2.0e4, ge=0.0, doc="std of additive pressure transducer noise")
    current_noise_a: float = num(0.02, ge=0.0)
    mean_pressure_pa: float = num(1.0e7, gt=0.0, doc="chamber mean pressure (about half the supply)")


@dataclass(frozen=True)
class FieldErrorsConfig:
    """How the simulated plant differs from the config and the URDF the estimator knows, as a real
    installation does (``simulator/field.py``).  Each size bounds an error drawn once from
    ``simulator.seed``, each source from its own stream: inertia and friction get a random sign of
    their size, the others a uniform draw in ±size.  0 switches a source off (the default: all
    off).  Both plants apply them; the bus errors are the offline recorder's (``proprio bench
    accuracy``, identification runs).  The benchmark's ``field`` condition sets its own preset."""

    inertia_rel: float = num(0.0, ge=0.0, lt=1.0, doc="each URDF link's mass and inertia × (1 ± this) (share; random sign per link)")
    friction_rel: float = num(
        0.0,
        ge=0.0,
        lt=1.0,
        doc="the plant friction's Coulomb (and breakaway) and viscous coefficients × (1 ± this) (share; random sign per joint and coefficient)",
    )
    link_length_m: float = num(
        0.0,
        ge=0.0,
        le=0.1,
        doc="each URDF joint's origin shifted by up to this (m), in a random direction (serial arms; a closed chain keeps its nominal geometry)",
    )
    joint_axis_rad: float = num(0.0, ge=0.0, le=0.1, doc="each movable joint's axis tilted by up to this (rad) about a random perpendicular (serial arms)")
    encoder_offset_rad: float = num(0.0, ge=0.0, le=0.1, doc="encoder zero error per joint (rad): the encoder reports q + offset")
    pressure_offset_rel: float = num(0.0, ge=0.0, le=0.1, doc="pressure transducer offset per chamber, as a share of the signal's DBC range")
    pressure_gain_rel: float = num(0.0, ge=0.0, le=0.5, doc="pressure transducer gain error per chamber (share): it reports p·(1 + error)")
    anchor_m: float = num(0.0, ge=0.0, le=0.05, doc="linear cylinders: the plant's base and rod anchor distances off the config's by up to this (m)")
    current_offset_rel: float = num(0.0, ge=0.0, le=0.1, doc="motor current sensor offset per joint, as a share of the signal's DBC range")
    torque_constant_rel: float = num(0.0, ge=0.0, le=0.5, doc="electric drives: the plant's torque constant = the config's × (1 + error) (share)")
    band_pressure_noise_pa: float = num(
        0.0,
        ge=0.0,
        doc="std (Pa) of band-limited pressure noise per chamber (white noise through a first-order low-pass), on top of `sensors.pressure_noise_pa`",
    )
    band_current_noise_a: float = num(0.0, ge=0.0, doc="std (A) of band-limited current noise, on top of `sensors.current_noise_a`")
    band_corner_hz: float = num(20.0, gt=0.0, doc="corner frequency (Hz) of the band-limited noise's low-pass")
    can_latency_ms: float = num(0.0, ge=0.0, le=100.0, doc="bus latency (ms): each frame reaches the decoder this long after it was sampled (offline recorder)")
    can_jitter_ms: float = num(
        0.0, ge=0.0, le=100.0, doc="receive jitter (ms): each frame a further uniform 0..this late (a joint's frames stay in order; offline recorder)"
    )
    frame_loss: float = num(0.0, ge=0.0, lt=1.0, doc="probability that a frame is lost on the bus (offline recorder)")


@dataclass(frozen=True)
class SimulatorConfig:
    enabled: bool = documented(
        True,
        "`proprio run` embeds the simulator when the interface is `virtual`: the arm plays in a child process, its frames crossing a Unix datagram socket pair (received as SocketCAN frames are)",
    )
    plant: Literal["builtin", "mujoco"] = documented(
        "builtin",
        "the simulated plant: `builtin` (Pinocchio forward dynamics, LuGre friction, a spring-damper wall: fast) or `mujoco` (MuJoCo loads the same URDF: its own integrator, contact solver, joint friction and loop closures, sensors encoded by cantools; shares no code with the estimator); `--plant` overrides it",
    )
    physics_rate_hz: float = num(2000.0, ge=100.0, le=20000.0, doc="plant integration rate (a multiple of frame_rate_hz; ≥ 1 kHz with the stiff wall)")
    frame_rate_hz: float = num(1000.0, ge=10.0, le=4000.0)
    seed: int = documented(0, "seed of the sensor noise")
    initial_q_rad: tuple[float, ...] = documented((), "start configuration (one value per joint)")
    trajectory: TrajectoryConfig | None = documented(None, "scripted tip trajectory; none = hold the start pose")
    wall: WallConfig = WallConfig()
    controller: ControllerConfig = ControllerConfig()
    sensors: SensorNoiseConfig = SensorNoiseConfig()
    field_errors: FieldErrorsConfig = documented(
        FieldErrorsConfig(),
        "how the plant differs from the config and the URDF, as a real installation does: each size bounds an error drawn from `seed` (random signs for inertia and friction, uniform in ±size otherwise); all 0 (off) by default; `proprio bench accuracy`'s `field` conditions apply their own preset (docs/accuracy.md)",
    )
    friction: dict[str, PlantFrictionConfig] = field(
        default_factory=dict, metadata={"doc": "the plant's true friction per joint name (default: the estimator's model)"}
    )
    truth_key: str = documented("truth/wrench", "key under the prefix for the true wrench")
    realtime_priority: int = num(
        0,
        ge=0,
        le=99,
        doc="SCHED_FIFO priority of the simulator's loop (`proprio sim`, and the embedded simulator's process); below `gateway.realtime_priority`, so the cycle preempts the plant (needs CAP_SYS_NICE; 0 = normal scheduling; denied = reported in status, not an error)",
    )


# --------------------------------------------------------------------- root
@dataclass(frozen=True)
class Config:
    robot: RobotConfig
    joints: tuple[JointConfig, ...]
    can: CanConfig
    estimator: EstimatorConfig = EstimatorConfig()
    gateway: GatewayConfig = GatewayConfig()
    recording: RecordingConfig = RecordingConfig()
    simulator: SimulatorConfig = SimulatorConfig()
    source: Path | None = field(default=None, compare=False, metadata={"internal": True})

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)
