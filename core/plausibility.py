"""Plausibility of a loaded config against its URDF and DBC: the checks that catch a unit
slip (a torque constant in mN·m/A, a displacement in cm³/rad) which every type and range
check lets through.

For each configured joint:

- the drive's torque range — electric: Kt·N·η × the current signal's DBC range; rotary
  vane: the pressure signals' range (the largest |pA − pB|) × displacement; linear
  cylinder: the largest |pA·AA − pB·AB| × the largest lever arm dL/dq over the joint's
  URDF range — against the URDF effort limit of the joint (none or zero: not checked);
- the encoder's range (the position signal's DBC range × ``position_scale`` +
  ``position_offset_rad``) against the URDF joint limits (a continuous joint: a full turn);
- the gravity torque at the start pose (``simulator.initial_q_rad``, else the model's
  neutral) against the drive's torque range.

And once: the simulated arm's start tip against its trajectory's first waypoint (a warning
when reaching it in time needs more than ``START_SPEED_M_S``).

A factor of 10 (drive range above 10× or below 1/10 of the effort limit; gravity above
the drive's range; an encoder range that does not cover the joint's) is a
:class:`ConfigError` naming the key; a factor of 3 (drive range above 3× or below 1/3 of
the effort limit; gravity above a third of the drive's range) is a warning, returned.
``proprio check-config`` prints the warnings on stderr (``warning: ...``), ``proprio run``
logs them once at start-up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from proprio.core.config.schema import Config, ElectricActuator, JointConfig, LinearCylinderActuator, RotaryVaneActuator
from proprio.core.errors import ConfigError
from proprio.drivers.dbc import signal_range
from proprio.estimator.actuators import LinearCylinder
from proprio.estimator.model import RobotModel

ERROR_FACTOR = 10.0
WARNING_FACTOR = 3.0
START_SPEED_M_S = 0.25  # the simulated tip's mean speed from its start to the first waypoint above which it warns
_LEVER_SAMPLES = 721  # points of the joint range where a cylinder's lever arm is evaluated


@dataclass(frozen=True)
class DriveRange:
    """The largest joint torque a joint's drive can report (N·m), how it was found, and the key
    of the parameter a unit slip would be in."""

    torque_nm: float
    how: str
    key: str


def _signal(db: Any, frame: str, name: str) -> Any:
    return db.get_message_by_name(frame).get_signal_by_name(name)


def drive_range(db: Any, i: int, j: JointConfig, q_lo: float, q_hi: float) -> DriveRange | None:
    """Joint ``i``'s drive torque range (None where a DBC range is unknown)."""
    a = j.actuator
    key = f"joints[{i}].actuator"
    if isinstance(a, ElectricActuator):
        assert j.signals.current is not None  # load_config checked
        r = signal_range(_signal(db, j.frame, j.signals.current))
        if r is None:
            return None
        i_max = max(abs(r[0]), abs(r[1]))
        k = a.torque_constant_nm_per_a * a.gear_ratio * a.efficiency
        return DriveRange(
            k * i_max,
            f"Kt·N·η = {a.torque_constant_nm_per_a:g}·{a.gear_ratio:g}·{a.efficiency:g} × ±{i_max:g} A ({j.signals.current}'s DBC range)",
            f"{key}.torque_constant_nm_per_a",
        )
    assert j.signals.pressure_a is not None and j.signals.pressure_b is not None  # load_config checked
    ra, rb = signal_range(_signal(db, j.frame, j.signals.pressure_a)), signal_range(_signal(db, j.frame, j.signals.pressure_b))
    if ra is None or rb is None:
        return None
    pressures = f"{j.signals.pressure_a} [{ra[0]:g}, {ra[1]:g}] Pa, {j.signals.pressure_b} [{rb[0]:g}, {rb[1]:g}] Pa in the DBC"
    if isinstance(a, RotaryVaneActuator):
        dp = max(abs(ra[1] - rb[0]), abs(rb[1] - ra[0]))
        return DriveRange(
            dp * a.displacement_m3_per_rad, f"|pA − pB| ≤ {dp:g} Pa ({pressures}) × D = {a.displacement_m3_per_rad:g} m³/rad", f"{key}.displacement_m3_per_rad"
        )
    assert isinstance(a, LinearCylinderActuator)
    force = max(abs(ra[1] * a.area_a_m2 - rb[0] * a.area_b_m2), abs(rb[1] * a.area_b_m2 - ra[0] * a.area_a_m2))
    cyl = LinearCylinder(a.area_a_m2, a.area_b_m2, a.base_anchor_m, a.rod_anchor_m, a.angle_offset_rad)
    levers = [abs(cyl.lever_arm_m(float(q))) for q in np.linspace(q_lo, q_hi, _LEVER_SAMPLES)]
    lever = max((x for x in levers if math.isfinite(x)), default=0.0)
    return DriveRange(
        force * lever,
        f"|pA·AA − pB·AB| ≤ {force:g} N ({pressures}) × the largest lever arm dL/dq {lever:.4g} m over [{q_lo:g}, {q_hi:g}] rad",
        key,
    )


def _joint_range(model: Any, iq: int) -> tuple[float, float, bool]:
    """(lower, upper, bounded) of a joint from the model; ±π for an unbounded (continuous) one."""
    lo, hi = float(model.lowerPositionLimit[iq]), float(model.upperPositionLimit[iq])
    if math.isfinite(lo) and math.isfinite(hi):
        return lo, hi, True
    return -math.pi, math.pi, False


def check_plausibility(cfg: Config, robot: RobotModel | None = None) -> list[str]:
    """Raise :class:`ConfigError` (naming the key) at the first implausibility off by a factor
    of 10; return the warnings (a factor of 3), one line each.  ``robot``: the estimators'
    model (default: built from ``cfg``)."""
    from proprio.core.build import build_robot
    from proprio.drivers.dbc import load_dbc

    robot = robot or build_robot(cfg)
    model = robot.model
    db = load_dbc(cfg.can.dbc)
    warnings: list[str] = []
    sim = cfg.simulator
    q0 = np.array(sim.initial_q_rad, dtype=float) if sim.initial_q_rad else robot.neutral()
    where = "simulator.initial_q_rad" if sim.initial_q_rad else "the model's neutral pose"
    gravity = robot.gravity(robot.new_data(), q0)
    urdf = cfg.robot.urdf.name
    for i, j in enumerate(cfg.joints):
        jid = model.getJointId(j.name)
        iq, iv = model.joints[jid].idx_q, model.joints[jid].idx_v
        lo, hi, bounded = _joint_range(model, iq)

        # the encoder can represent the whole joint range
        pr = signal_range(_signal(db, j.frame, j.signals.position))
        if pr is not None and bounded and lo < hi:
            e_lo, e_hi = sorted((pr[0] * j.position_scale + j.position_offset_rad, pr[1] * j.position_scale + j.position_offset_rad))
            tol = 1e-6 * max(1.0, hi - lo)
            if e_lo > lo + tol or e_hi < hi - tol:
                raise ConfigError(
                    f"joints[{i}].signals.position",
                    f"the encoder reads [{e_lo:g}, {e_hi:g}] ({j.signals.position}'s DBC range [{pr[0]:g}, {pr[1]:g}] × position_scale {j.position_scale:g} + position_offset_rad {j.position_offset_rad:g}), which does not cover {j.name}'s URDF range [{lo:g}, {hi:g}]",
                )
        elif pr is not None and not bounded:
            span = abs(pr[1] - pr[0]) * abs(j.position_scale)
            if span < 2.0 * math.pi * (1.0 - 1e-6):
                raise ConfigError(
                    f"joints[{i}].signals.position",
                    f"the encoder spans {span:g} rad ({j.signals.position}'s DBC range [{pr[0]:g}, {pr[1]:g}] × position_scale {j.position_scale:g}): {j.name} is continuous in {urdf}, a full turn (±π) is needed",
                )

        dr = drive_range(db, i, j, lo, hi)
        if dr is None or not dr.torque_nm > 0.0:
            continue
        # the drive's torque range against the URDF's effort limit
        effort = float(model.effortLimit[iv])
        if math.isfinite(effort) and effort > 0.0:
            ratio = dr.torque_nm / effort
            text = f"the drive's torque range ±{dr.torque_nm:.4g} N·m ({dr.how}) is {ratio:.3g}× the effort limit {effort:g} N·m of {j.name} in {urdf}: a unit off?"
            if ratio > ERROR_FACTOR or ratio < 1.0 / ERROR_FACTOR:
                raise ConfigError(dr.key, f"{text} (more than {ERROR_FACTOR:g}× apart is an error)")
            if ratio > WARNING_FACTOR or ratio < 1.0 / WARNING_FACTOR:
                warnings.append(f"{dr.key}: {text} (more than {WARNING_FACTOR:g}× apart)")
        # the gravity torque of the start pose against what the drive can give
        g = abs(float(gravity[i]))
        gtext = f"the gravity torque {g:.4g} N·m on {j.name} at the start pose ({where}) against the drive's torque range ±{dr.torque_nm:.4g} N·m ({dr.how})"
        if g > dr.torque_nm:
            raise ConfigError(dr.key, f"{gtext}: the drive cannot hold the arm up (a unit off, or the URDF's masses?)")
        if g > dr.torque_nm / WARNING_FACTOR:
            warnings.append(f"{dr.key}: {gtext}: more than 1/{WARNING_FACTOR:g} of the range holds the arm up")
    # the simulated arm moves from its start tip to the first waypoint by that waypoint's
    # time: a start pose far from it (a pose found by hand) makes that a violent move
    tr = sim.trajectory
    if sim.enabled and tr is not None and tr.waypoints and sim.initial_q_rad:
        data = robot.new_data()
        robot.forward_kinematics(data, q0)
        first = tr.waypoints[0]
        gap = float(np.linalg.norm(data.oMf[robot.tip_frame_id].translation - np.asarray(first.position_m, dtype=float)))
        speed = gap / max(first.t_s, 1e-3)
        if speed > START_SPEED_M_S:
            warnings.append(
                f"simulator.initial_q_rad: the tip starts {gap:.3f} m from simulator.trajectory.waypoints[0], to be reached in {first.t_s:g} s ({speed:.2f} m/s, more than {START_SPEED_M_S:g}): start nearer it (`proprio init` solves the start pose by IK)"
            )
    return warnings
