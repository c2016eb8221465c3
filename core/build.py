"""Config → objects: the one place that turns a validated config into models,
actuators, the ingest and the estimation stage (used by the daemon, the
estimator process, the simulator and the benchmarks)."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from proprio.core.config.schema import Config, JointConfig
from proprio.core.errors import ConfigError
from proprio.core.pipeline import Pipeline
from proprio.core.tare import TareControl
from proprio.drivers.dbc import MessageCodec, SignalError, load_dbc, signal_range
from proprio.drivers.ingest import FrameIngest, JointFrameSpec
from proprio.drivers.store import JointSampleStore
from proprio.estimator.actuators import Actuator, make_actuator
from proprio.estimator.base import estimator_class
from proprio.estimator.contact import ContactDetector, ContactIsolator
from proprio.estimator.errors import ModelError
from proprio.estimator.friction import CoulombViscous
from proprio.estimator.joint_state import JointStateBuilder
from proprio.estimator.model import RobotModel
from proprio.estimator.stage import EstimationStage
from proprio.estimator.uncertainty import WrenchUncertainty
from proprio.estimator.wrench import WrenchFrame, WrenchMap

# the velocity differentiator and later estimators read this many past positions
HISTORY_LEN = 64


def build_plant_robot(cfg: Config) -> RobotModel:
    """The URDF's model with the config's armature and locked joints: the simulator's truth."""
    cc = cfg.robot.closed_chain
    return RobotModel.from_urdf(
        cfg.robot.urdf,
        cfg.robot.tip_frame,
        cfg.joint_names,
        armature_kgm2=[j.armature_kgm2 for j in cfg.joints],
        gravity_m_s2=cfg.robot.gravity_m_s2,
        closed_chain=None if cc is None else {k: dict(v) for k, v in cc.tree.items()},
        loops=() if cc is None else cc.loops,
        locked_joints=cfg.robot.locked_joints,
    )


def _identified(cfg: Config) -> Any:
    if cfg.robot.parameters is None:
        return None
    from proprio.core import params
    from proprio.core.config import model_joint_names

    return params.load(cfg.robot.parameters, cfg.joint_names, model_joint_names(cfg))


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


def _signal_key(i: int, j: JointConfig, signal: str | None) -> str:
    """The config key of joint ``i``'s ``signal`` (its frame if no role names it)."""
    for role in ("position", "pressure_a", "pressure_b", "current", "counter", "status"):
        if signal is not None and getattr(j.signals, role) == signal:
            return f"joints[{i}].signals.{role}"
    return f"joints[{i}].frame"


def build_codecs(cfg: Config) -> list[MessageCodec]:
    """Each joint's sensor frame codec; a layout no codec path handles is a ConfigError naming the signal's key."""
    db = load_dbc(cfg.can.dbc)
    out = []
    for i, j in enumerate(cfg.joints):
        try:
            out.append(MessageCodec(db.get_message_by_name(j.frame), joint_signal_names(j)))
        except SignalError as e:
            raise ConfigError(_signal_key(i, j, e.signal), str(e)) from None
        except KeyError as e:  # load_config checks the names first; kept so a caller's config cannot traceback here
            raise ConfigError(f"joints[{i}].frame", f"{e.args[0] if e.args else e}") from None
    return out


def build_ingest(cfg: Config) -> FrameIngest:
    """The ingest of the joints' sensor frames; ConfigError (naming the key) for a counter or
    status signal the store cannot hold exactly (``drivers.ingest.JointFrameSpec``)."""
    codecs = build_codecs(cfg)
    specs = []
    for i, (j, codec) in enumerate(zip(cfg.joints, codecs)):
        s = j.signals
        modulo = 16
        if s.counter:
            modulo = 1 << codec.plan(s.counter).length
        try:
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
        except SignalError as e:
            raise ConfigError(_signal_key(i, j, e.signal), str(e)) from None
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
    """The estimators' friction: the joints' (or the identified, with its torque offsets, with ``robot.parameters``)."""
    ident = _identified(cfg)
    vs = np.array([j.friction.smooth_velocity_rad_s for j in cfg.joints])
    if ident is not None:
        j = ident.joints
        return CoulombViscous(
            np.array([j[n].coulomb_nm for n in cfg.joint_names]),
            np.array([j[n].viscous_nm_s_per_rad for n in cfg.joint_names]),
            vs,
            np.array([j[n].torque_offset_nm for n in cfg.joint_names]),
        )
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


TARE_SLIDING_SPEED_FACTOR = 3.0  # a joint slides (for the tare and the uncertainty) above this many smoothing velocities (tanh(3) = 0.995)


def build_stage(cfg: Config, robot: RobotModel | None = None, kind: str | None = None, friction: CoulombViscous | None = None) -> EstimationStage:
    robot = robot or build_robot(cfg)
    friction = friction or build_friction(cfg)
    est_cfg = cfg.estimator
    estimator = build_estimator(cfg, robot, kind, friction)
    wm = est_cfg.wrench
    wrench_map = build_wrench_map(cfg, robot, friction)
    try:
        frame = WrenchFrame(robot, wrench_map.data, wm.frame)
    except ModelError as e:
        raise ConfigError("estimator.wrench.frame", str(e)) from None
    return EstimationStage(
        robot,
        estimator,
        wrench_map,
        wm.max_condition,
        est_cfg.warmup_ms * 1e-3,
        est_cfg.max_force_n,
        est_cfg.max_torque_nm,
        frame,
        *tare_bands(cfg, friction),
        uncertainty=build_uncertainty(cfg, robot, wrench_map, frame, friction),
    )


def build_uncertainty(cfg: Config, robot: RobotModel, wrench_map: WrenchMap, frame: WrenchFrame, friction: CoulombViscous) -> WrenchUncertainty | None:
    """``estimator.uncertainty``'s per-axis σ for this stage (None when off)."""
    u = cfg.estimator.uncertainty
    if not u.enabled:
        return None
    n = robot.nv
    for key, vals in (("model_torque_std_nm", u.model_torque_std_nm), ("joint_torque_std_nm", u.joint_torque_std_nm)):
        if vals and len(vals) != n:
            raise ConfigError(f"estimator.uncertainty.{key}", f"has {len(vals)} values, the arm has {n} joints")
        if any(not np.isfinite(v) or v < 0.0 for v in vals):
            raise ConfigError(f"estimator.uncertainty.{key}", "values must be finite and ≥ 0 (N·m)")
    rate = cfg.gateway.rate_hz
    return WrenchUncertainty(
        robot,
        wrench_map,
        frame,
        friction.fc,
        friction.fv,
        TARE_SLIDING_SPEED_FACTOR / friction.inv_vs,
        u.breakaway_ratio,
        u.friction_share,
        u.gravity_share,
        np.array(u.model_torque_std_nm, dtype=float) if u.model_torque_std_nm else None,
        np.array(u.joint_torque_std_nm, dtype=float) if u.joint_torque_std_nm else None,
        noise_mean_s=0.02,
        noise_var_s=u.noise_window_ms * 1e-3,
        refresh_cycles=max(1, int(round(u.refresh_ms * 1e-3 * rate))),
        actuators=build_actuators(cfg) if u.pressure_offset_share > 0.0 or u.current_offset_share > 0.0 else None,
        signal_offset_bound=_signal_offset_bounds(cfg) if u.pressure_offset_share > 0.0 or u.current_offset_share > 0.0 else None,
        torque_gain_share=u.torque_gain_share,
    )


def _signal_offset_bounds(cfg: Config) -> NDArray[np.float64]:
    """(n, 3) the ± bound of each joint's p_a, p_b (Pa) and current (A) zero: the configured share
    of each signal's DBC range (0 where the joint has no such signal or the DBC gives no range)."""
    u = cfg.estimator.uncertainty
    db = load_dbc(cfg.can.dbc)
    out = np.zeros((len(cfg.joints), 3))
    for i, j in enumerate(cfg.joints):
        for k, (name, share) in enumerate(
            ((j.signals.pressure_a, u.pressure_offset_share), (j.signals.pressure_b, u.pressure_offset_share), (j.signals.current, u.current_offset_share))
        ):
            if not name or share <= 0.0:
                continue
            r = signal_range(db.get_message_by_name(j.frame).get_signal_by_name(name))
            if r is not None:
                out[i, k] = share * (r[1] - r[0])
    return out


def tare_bands(cfg: Config, friction: CoulombViscous) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The tare's (stuck band (N·m), sliding band (N·m), sliding speed (rad/s)) per joint, from
    ``estimator.tare_*_friction_factor`` and the friction model (:mod:`estimator.tare`)."""
    fc = np.abs(np.asarray(friction.fc, dtype=float))
    est_cfg = cfg.estimator
    return est_cfg.tare_stuck_friction_factor * fc, est_cfg.tare_sliding_friction_factor * fc, TARE_SLIDING_SPEED_FACTOR / friction.inv_vs


def build_contact_detector(cfg: Config, stage: EstimationStage, friction: CoulombViscous | None = None) -> ContactDetector | None:
    """``estimator.contact``'s detector for ``stage``'s robot and wrench map (None when off).

    Default levels: the contact and collision factors times what each joint's friction can
    hide at rest (its Coulomb level), and for the tip axes the largest value each axis reads
    when every joint's friction band is mapped through the wrench map at the start pose
    (the bands' worst-case signs), so that friction alone cannot reach a default level."""
    ct = cfg.estimator.contact
    if not ct.enabled:
        return None
    fr = friction or build_friction(cfg)
    fc = np.asarray(fr.fc, dtype=float)
    ratio = ct.collision_friction_factor / ct.contact_friction_factor
    j_contact = np.array(ct.joint_contact_nm, dtype=float) if ct.joint_contact_nm else np.maximum(ct.contact_friction_factor * fc, 0.5)
    if ct.joint_collision_nm:
        j_collision = np.array(ct.joint_collision_nm, dtype=float)
    else:
        j_collision = np.maximum(ct.collision_friction_factor * fc, 1.0) if not ct.joint_contact_nm else ratio * j_contact
    band = _axis_friction_band(cfg, stage, fc)
    seen = band > 1e-9  # an axis the map leaves at 0 never triggers
    a_contact = np.array(ct.axis_contact, dtype=float) if ct.axis_contact else np.where(seen, ct.contact_friction_factor * band, np.inf)
    if ct.axis_collision:
        a_collision = np.array(ct.axis_collision, dtype=float)
    else:
        a_collision = np.where(seen, ct.collision_friction_factor * band, np.inf) if not ct.axis_contact else ratio * a_contact
    isolator = ContactIsolator(stage.robot, np.maximum(fc, 0.1)) if ct.isolate else None
    debounce = max(1, int(round(ct.debounce_ms * 1e-3 * cfg.gateway.rate_hz)))
    return ContactDetector(tuple(cfg.joint_names), j_contact, j_collision, a_contact, a_collision, ct.release_ratio, debounce, isolator)


def _axis_friction_band(cfg: Config, stage: EstimationStage, fc: np.ndarray) -> np.ndarray:
    """Per tip axis: Σ_i |w_axis(e_i·fc_i)|, the wrench map's reading of each joint's friction
    level at the start pose, summed with the worst signs."""
    wm = build_wrench_map(cfg, stage.robot)
    q = np.array(cfg.simulator.initial_q_rad, dtype=float) if cfg.simulator.initial_q_rad else np.zeros(len(cfg.joints))
    band = np.zeros(6)
    for i, level in enumerate(fc):
        tau = np.zeros(len(cfg.joints))
        tau[i] = level
        if wm.update(q, tau):
            band += np.abs(wm.wrench)
    return band


def build_wrench_map(cfg: Config, robot: RobotModel, friction: CoulombViscous | None = None) -> WrenchMap:
    wm = cfg.estimator.wrench
    fr = friction or build_friction(cfg)
    std = np.array(wm.joint_torque_std_nm, dtype=float) if wm.joint_torque_std_nm else np.maximum(fr.fc, 0.1)
    return WrenchMap(robot, wm.max_damping, wm.singular_threshold, wm.mode, std)


def build_pipeline(cfg: Config, ingest: FrameIngest, builder: JointStateBuilder, stage: EstimationStage | None, tare: TareControl) -> Pipeline:
    """The per-cycle pipeline of the daemon and of replay (the same, so replay is bit for bit):
    staleness, error hold, and the gap check on the velocity filter's window."""
    pipe = Pipeline(
        ingest,
        builder,
        stage,
        tare,
        cfg.can.stale_after_ms * 1e-3,
        cfg.can.error_hold_ms * 1e-3,
        refill_frames=cfg.estimator.velocity_filter.window,
        sensor_period_s=cfg.can.sensor_period_ms * 1e-3,
        wrench_layout=cfg.gateway.zenoh.wrench_layout,
    )
    if stage is not None:
        pipe.contact = build_contact_detector(cfg, stage)
    return pipe
