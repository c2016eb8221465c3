"""Config → objects: the one place that turns a validated config into models,
actuators, the ingest and the estimation stage (used by the daemon, the
estimator process, the simulator and the benchmarks)."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np
import pinocchio as pin

from drivers.dbc import MessageCodec, load_dbc
from drivers.ingest import FrameIngest, JointFrameSpec
from drivers.store import JointSampleStore
from estimator.actuators import Actuator, make_actuator
from estimator.base import estimator_class
from estimator.friction import CoulombViscous
from estimator.joint_state import JointStateBuilder
from estimator.model import RobotModel
from estimator.stage import EstimationStage
from estimator.wrench import WrenchMap
from gateway.config.schema import Config, JointConfig

# the velocity differentiator and later estimators read this many past positions
HISTORY_LEN = 64


def build_plant_robot(cfg: Config) -> RobotModel:
    """The URDF's model with the config's armature: the simulator's truth."""
    cc = cfg.robot.closed_chain
    return RobotModel.from_urdf(
        cfg.robot.urdf,
        cfg.robot.tip_frame,
        cfg.joint_names,
        armature_kgm2=[j.armature_kgm2 for j in cfg.joints],
        gravity_m_s2=cfg.robot.gravity_m_s2,
        closed_chain=None if cc is None else {k: dict(v) for k, v in cc.tree.items()},
        loops=() if cc is None else cc.loops,
    )


def _identified(cfg: Config) -> Any:
    if cfg.robot.parameters is None:
        return None
    from gateway.config import urdf_joint_names
    from identification import params

    return params.load(cfg.robot.parameters, cfg.joint_names, urdf_joint_names(cfg.robot.urdf)[0])


def build_robot(cfg: Config) -> RobotModel:
    """The estimators' model: the URDF, with the identified parameters when ``robot.parameters`` is set."""
    robot = build_plant_robot(cfg)
    ident = _identified(cfg)
    if ident is None:
        return robot
    m = robot.model
    bodies = robot.body_names
    for i, name in enumerate(bodies, start=1):
        m.inertias[i] = pin.Inertia.FromDynamicParameters(ident.bodies[name])
    arm = np.zeros(m.nv)
    for n in cfg.joint_names:
        arm[bodies.index(n)] = ident.joints[n].armature_kgm2
    m.armature = arm
    return robot


def build_actuators(cfg: Config) -> list[Actuator]:
    out = []
    for j in cfg.joints:
        params = {k: v for k, v in asdict(j.actuator).items() if k != "kind"}
        out.append(make_actuator(j.actuator.kind, **params))
    return out


def joint_signal_names(j: JointConfig) -> list[str]:
    """Signals in the order the ingest expects: position, [p_a, p_b], [current], [counter], [status]."""
    s = j.signals
    names = [s.position]
    if s.pressure_a and s.pressure_b:
        names += [s.pressure_a, s.pressure_b]
    if s.current:
        names.append(s.current)
    if s.counter:
        names.append(s.counter)
    if s.status:
        names.append(s.status)
    return names


def build_codecs(cfg: Config) -> list[MessageCodec]:
    db = load_dbc(cfg.can.dbc)
    return [MessageCodec(db.get_message_by_name(j.frame), joint_signal_names(j)) for j in cfg.joints]


def build_ingest(cfg: Config) -> FrameIngest:
    codecs = build_codecs(cfg)
    specs = []
    for i, (j, codec) in enumerate(zip(cfg.joints, codecs)):
        s = j.signals
        modulo = 16
        if s.counter:
            sig = codec.message.get_signal_by_name(s.counter)
            modulo = 1 << sig.length
        specs.append(
            JointFrameSpec(
                joint_index=i,
                codec=codec,
                has_pressures=bool(s.pressure_a and s.pressure_b),
                has_current=bool(s.current),
                has_counter=bool(s.counter),
                has_status=bool(s.status),
                counter_modulo=modulo,
            )
        )
    return FrameIngest(specs=specs, store=JointSampleStore(len(cfg.joints), HISTORY_LEN))


def build_joint_state_builder(cfg: Config) -> JointStateBuilder:
    vf = cfg.estimator.velocity_filter
    return JointStateBuilder(
        build_actuators(cfg),
        [j.position_scale for j in cfg.joints],
        [j.position_offset_rad for j in cfg.joints],
        vf.window,
        vf.polyorder,
        cfg.can.sensor_period_ms * 1e-3,
    )


def build_friction(cfg: Config) -> CoulombViscous:
    """The estimators' friction: the joints' (or the identified, with ``robot.parameters``)."""
    ident = _identified(cfg)
    vs = np.array([j.friction.smooth_velocity_rad_s for j in cfg.joints])
    if ident is not None:
        j = ident.joints
        return CoulombViscous(np.array([j[n].coulomb_nm for n in cfg.joint_names]), np.array([j[n].viscous_nm_s_per_rad for n in cfg.joint_names]), vs)
    return CoulombViscous(np.array([j.friction.coulomb_nm for j in cfg.joints]), np.array([j.friction.viscous_nm_s_per_rad for j in cfg.joints]), vs)


def build_estimator(cfg: Config, robot: RobotModel, kind: str | None = None, friction: CoulombViscous | None = None) -> Any:
    """The configured estimator (or ``kind``), with its gains; defaults derived from the rate."""
    est_cfg = cfg.estimator
    kind = kind or est_cfg.kind
    friction = friction or build_friction(cfg)
    cls = estimator_class(kind)
    dt = 1.0 / cfg.gateway.rate_hz
    if kind == "momentum":
        return cls(robot, friction, est_cfg.momentum.gain_per_s)
    if kind == "direct":
        d = est_cfg.direct
        return cls(robot, friction, d.window, d.polyorder, dt, d.lowpass_hz)
    if kind in ("luenberger", "sliding"):
        o = est_cfg.luenberger if kind == "luenberger" else est_cfg.sliding
        bw = o.bandwidth_hz if o.bandwidth_hz is not None else cfg.gateway.rate_hz / 40.0
        if kind == "luenberger":
            return cls(robot, friction, bw, o.damping_ratio)
        return cls(robot, friction, bw, o.damping_ratio, o.k3_rad_s, o.k4_rad_s2, o.boundary_layer_rad)
    raise ValueError(f"estimator {kind!r} is registered but not wired in gateway.build")  # pragma: no cover


def build_stage(cfg: Config, robot: RobotModel | None = None, kind: str | None = None, friction: CoulombViscous | None = None) -> EstimationStage:
    robot = robot or build_robot(cfg)
    friction = friction or build_friction(cfg)
    est_cfg = cfg.estimator
    estimator = build_estimator(cfg, robot, kind, friction)
    wm = est_cfg.wrench
    return EstimationStage(robot, estimator, build_wrench_map(cfg, robot, friction), wm.max_condition, est_cfg.warmup_ms * 1e-3, est_cfg.max_force_n, est_cfg.max_torque_nm)


def build_wrench_map(cfg: Config, robot: RobotModel, friction: CoulombViscous | None = None) -> WrenchMap:
    wm = cfg.estimator.wrench
    fr = friction or build_friction(cfg)
    std = np.array(wm.joint_torque_std_nm, dtype=float) if wm.joint_torque_std_nm else np.maximum(fr.fc, 0.1)
    return WrenchMap(robot, wm.max_damping, wm.singular_threshold, wm.mode, std)
