"""The command path: a haptic master's set points in over Zenoh, validated, out on CAN.

Two sides, two threads, one hand-over:

* **Zenoh's thread** (:meth:`CommandPath.on_sample`, per command received): decode
  (gateway.wire, layout version 1), check mode, size, finite values, sequence and
  timestamp; a pose goes through the workspace mapping (teleop.mapping.WorkspaceMapping)
  and the damped least squares IK seeded with the last solution (an unreachable target is
  rejected); the target must lie in the workspace box and the joint limits, and not jump
  further than ``max_step`` from the previous target.  An accepted target is handed to the
  cycle as one new immutable object assigned to one attribute (``_slot``): a reference
  assignment is atomic under the GIL, so the hand-over takes no lock and the cycle never
  waits for the IK.
* **The cycle** (:meth:`CommandPath.cycle`, once per control period): take the newest
  target if there is one, slew the joint set point toward it at a bounded speed, apply the
  staleness watchdog (no accepted command for ``timeout_ms``: hold the set point where it
  is, counted and reported), encode the set point frames (DBC) into preallocated messages
  and send them.  It allocates no arrays, logs nothing and raises nothing (send errors are
  counted).

Every rejected command is counted by reason (``REASONS``), reported in status
(``command.rejected``) like the frame counters.  A bad command never raises out of the
callback (an unexpected exception is counted as ``internal``).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import can
import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from proprio.core.config.schema import Config
from proprio.core.errors import ConfigError, WireFormatError
from proprio.core.mapping import DampedLeastSquaresIK, WorkspaceMapping
from proprio.core.wire import CMD_HAS_ORIENTATION, CMD_JOINT, CMD_POSE, CMD_POSE_COUNT, JointEncoder, decode_command
from proprio.estimator.model import RobotModel

#: why a command was rejected (status ``command.rejected``)
REASONS = (
    "malformed",  # size does not match the layout
    "version",  # unknown layout version
    "mode",  # a pose to a joint-mode gateway or the reverse, or a wrong joint count
    "non_finite",  # NaN or ±inf, or a quaternion that is not a unit one
    "seq",  # seq not above the last accepted one (repeated, reordered, replayed)
    "timestamp",  # sample time older than timeout_ms or more than 1 s in the future
    "not_ready",  # no valid joint state yet to engage from
    "workspace",  # target tip outside the workspace box
    "joint_limits",  # joint target outside the URDF limits (minus the margin)
    "unreachable",  # the IK left more than max_residual_m
    "step",  # further than max_step from the previous target (or the held set point)
    "internal",  # an unexpected exception in the callback (never expected; counted, not raised)
)

IDLE, TRACKING, HOLDING = 0, 1, 2
STATE_NAMES = {IDLE: "idle", TRACKING: "tracking", HOLDING: "holding"}
FUTURE_TOLERANCE_NS = 1_000_000_000
MAX_SLEW_DT_S = 0.01  # a stalled cycle moves the set point at most this long's worth


@dataclass(frozen=True)
class _Target:
    """One accepted target, handed to the cycle by a single reference assignment."""

    q_rad: NDArray[np.float64]
    rate_rad_s: float  # max-norm joint speed of the slew toward it
    arrival_ns: int  # time.monotonic_ns() at arrival (the cycle's clock)
    seq: int
    start_q_rad: NDArray[np.float64] | None  # engagement: the set point starts at this measured q


class _SetpointFrame:
    """One set point message: its joints' positions and its rolling counter, packed by the one
    DBC plan (:class:`drivers.dbc.FrameEncoder`: any byte order, integer or float signals).

    Per position signal the value sent is ``(q − position_offset_rad) / position_scale`` (the
    joint's state-frame scaling, inverted), its raw value rounded and saturated to the
    signal's raw range; the counter's raw bits count +1 per frame, modulo its width."""

    def __init__(self, message: Any, joints: list[tuple[int, str, float, float]], counter: str | None) -> None:
        from proprio.drivers.dbc import FrameEncoder, MessageCodec

        self.msg = can.Message(arbitration_id=message.frame_id, is_extended_id=message.is_extended_frame, data=bytes(message.length), dlc=message.length)
        self.length = message.length
        codec = MessageCodec(message, [name for _, name, _, _ in joints])
        self.encoder = FrameEncoder(codec, [(name, idx, offset_rad, pscale) for idx, name, offset_rad, pscale in joints], counter)

    @property
    def count(self) -> int:
        """The counter's raw value in the next frame."""
        return self.encoder.count

    def pack(self, q_rad: NDArray[np.float64]) -> None:
        """Pack the set point ``q_rad`` (finite, rad; the joints' indices) into :attr:`msg`."""
        self.msg.data = bytearray(self.encoder.pack(q_rad.tolist()))  # Python floats: numpy scalars' arithmetic costs ~3x


def mapping_from_config(cfg: Config) -> WorkspaceMapping:
    m = cfg.gateway.command.mapping
    return WorkspaceMapping(m.scale, np.array(m.offset_m, dtype=float), pin.rpy.rpyToMatrix(np.array(m.rotation_rpy_rad, dtype=float)), m.force_scale)


def build_setpoint_frames(cfg: Config) -> list[_SetpointFrame]:
    """The set point messages of the config's joints, grouped by frame, in first-use order."""
    from proprio.drivers.dbc import SignalError, load_dbc

    db = load_dbc(cfg.can.dbc)
    groups: dict[str, list[tuple[int, str, float, float]]] = {}
    counters: dict[str, str | None] = {}
    first: dict[str, int] = {}
    for i, j in enumerate(cfg.joints):
        sp = j.setpoint
        if sp is None:
            raise ConfigError(f"joints[{i}].setpoint", "required by the command path: the DBC frame and signals of the joint's set point")
        groups.setdefault(sp.frame, []).append((i, sp.position, j.position_offset_rad, j.position_scale))
        counters[sp.frame] = sp.counter
        first.setdefault(sp.frame, i)
    frames = []
    for f, js in groups.items():
        try:
            frames.append(_SetpointFrame(db.get_message_by_name(f), js, counters[f]))
        except SignalError as e:  # load_config checks the same layouts first: kept so no layout can traceback here
            i = next((i for i, name, _, _ in js if name == e.signal), first[f])
            role = "position" if any(name == e.signal for _, name, _, _ in js) else "counter" if e.signal is not None else "frame"
            raise ConfigError(f"joints[{i}].setpoint.{role}", f"message {f!r}: {e}") from None
    return frames


class CommandPath:
    """:param cfg: the installation config (``gateway.command``, the joints' set point signals).
    :param robot: the slave's kinematic model (the IK and FK use their own data)."""

    def __init__(self, cfg: Config, robot: RobotModel, period_s: float) -> None:
        c = cfg.gateway.command
        self.cfg = c
        self.robot = robot
        self.n = robot.nv
        self.period_s = float(period_s)
        self.mode = CMD_POSE if c.mode == "pose" else CMD_JOINT
        self.mapping = mapping_from_config(cfg)
        lim = c.limits
        self.ws_min_m = np.array(lim.workspace_min_m, dtype=float)
        self.ws_max_m = np.array(lim.workspace_max_m, dtype=float)
        lo, hi, _ = robot.limits()
        self.q_min_rad = lo + lim.joint_limit_margin_rad
        self.q_max_rad = hi - lim.joint_limit_margin_rad
        w = c.ik.orientation_weight if robot.nv >= 6 else 0.0
        self.ik = DampedLeastSquaresIK(robot, c.ik.damping, w, c.ik.max_iterations)
        self.ik.lower, self.ik.upper = self.q_min_rad.copy(), self.q_max_rad.copy()
        self.timeout_ns = int(lim.timeout_ms * 1e6)
        self.frames = build_setpoint_frames(cfg)
        self._fk_data = robot.new_data()  # Zenoh thread
        self._mon_data = robot.new_data()  # monitor thread (status)
        self._lock = threading.Lock()  # serializes callbacks (Zenoh may call from several threads)

        # ---- Zenoh side (written by the callback)
        self.accepted = 0
        self.rejected = {r: 0 for r in REASONS}
        self.last_reason = ""
        self.last_seq = -1
        self.ik_us_max = 0.0
        self.ik_us_sum = 0.0
        self.ik_solves = 0
        self.ik_iterations_max = 0
        self._ref_q: NDArray[np.float64] | None = None  # the last accepted target (IK seed, step reference)
        self._engage_q_rad: NDArray[np.float64] = np.zeros(self.n)  # the measured q at engagement (set before any slot)
        self._ref_x = np.zeros(3)
        self._rot_hold: NDArray[np.float64] | None = None  # tool orientation kept when a pose has none
        self._holds_seen = 0
        self._slot: _Target | None = None

        # ---- cycle side (preallocated)
        self.state = IDLE
        self.q_meas_rad = np.zeros(self.n)  # written by the cycle, read by the callback to engage
        self.q_meas_valid = False
        self.q_set_rad = np.zeros(self.n)
        self.q_target_rad = np.zeros(self.n)
        self.q_hold_rad = np.zeros(self.n)  # the set point where the last hold began
        self.holds = 0  # timeouts: the cycle held the set point (the callback re-references on change)
        self._d = np.zeros(self.n)
        self._abs = np.zeros(self.n)
        self._taken: _Target | None = None
        self._rate_rad_s = 0.0
        self._last_arrival_ns = 0
        self.frames_sent = 0
        self.send_errors = 0
        self.cycle_ns_sum = 0
        self.cycle_ns_max = 0
        self.cycles = 0
        self._setpoint_enc = JointEncoder(self.n, 1)  # the recorder's /command/setpoint

    # ================================================================ Zenoh's thread
    def on_sample(self, sample: Any) -> None:
        """The subscriber callback: never raises."""
        try:
            payload = sample.payload.to_bytes()
        except Exception:
            payload = b""
        self.submit(payload)

    def submit(self, payload: bytes | bytearray | memoryview, mono_ns: int | None = None, wall_ns: int | None = None) -> str | None:
        """Validate one command; None if accepted, else the reason (counted in ``rejected``)."""
        with self._lock:
            try:
                reason = self._submit(payload, time.monotonic_ns() if mono_ns is None else mono_ns, time.time_ns() if wall_ns is None else wall_ns)
            except Exception:  # a bad command never takes the daemon down
                reason = "internal"
            if reason is None:
                self.accepted += 1
            else:
                self.rejected[reason] += 1
                self.last_reason = reason
            return reason

    def _submit(self, payload: bytes | bytearray | memoryview, mono_ns: int, wall_ns: int) -> str | None:
        try:
            cmd = decode_command(payload)
        except WireFormatError as e:
            return "version" if str(e).startswith("version") else "malformed"
        if cmd.mode != self.mode:
            return "mode"
        expected = CMD_POSE_COUNT if self.mode == CMD_POSE else self.n
        if len(cmd.values) != expected:
            return "mode"
        if not all(map(math.isfinite, cmd.values)):
            return "non_finite"
        if cmd.seq <= self.last_seq:
            return "seq"
        age_ns = wall_ns - cmd.sample_time_ns
        if age_ns > self.timeout_ns or age_ns < -FUTURE_TOLERANCE_NS:
            return "timestamp"
        # the reference the step is measured from: the last target, or after a hold the held set point
        engaging = self._ref_q is None
        if engaging:
            if not self.q_meas_valid:
                return "not_ready"
            ref_q = self.q_meas_rad.copy()
        elif self.holds != self._holds_seen:
            ref_q = self.q_hold_rad.copy()
        else:
            assert self._ref_q is not None  # not engaging: a target was accepted before
            ref_q = self._ref_q
        ref_x = self._tip(ref_q)[0] if (engaging or self.holds != self._holds_seen) else self._ref_x

        if self.mode == CMD_JOINT:
            q = np.array(cmd.values, dtype=float)
            if np.any(q < self.q_min_rad) or np.any(q > self.q_max_rad):
                return "joint_limits"
            x, _ = self._tip(q)
            if np.any(x < self.ws_min_m) or np.any(x > self.ws_max_m):
                return "workspace"
            dq = q - ref_q
            if float(np.max(np.abs(dq))) > self.cfg.limits.max_joint_step_rad:
                return "step"
            rate = self.cfg.limits.max_joint_speed_rad_s
        else:
            v = cmd.values
            x = self.mapping.slave_position_m(np.array(v[:3]))
            if np.any(x < self.ws_min_m) or np.any(x > self.ws_max_m):
                return "workspace"
            if float(np.linalg.norm(x - ref_x)) > self.cfg.limits.max_step_m:
                return "step"
            rot = None
            if self.ik.orientation_weight > 0.0:
                if cmd.flags & CMD_HAS_ORIENTATION:
                    quat = np.array(v[3:7])
                    nq = float(np.linalg.norm(quat))
                    if abs(nq - 1.0) > 1e-3:
                        return "non_finite"
                    r_m = pin.Quaternion(quat[3], quat[0], quat[1], quat[2]).normalized().toRotationMatrix()
                    rot = self.mapping.rotation @ r_m
                else:
                    if engaging or self._rot_hold is None:
                        self._rot_hold = self._tip(ref_q)[1].copy()
                    rot = self._rot_hold
            t0 = time.perf_counter_ns()
            q = self.ik.solve(ref_q, x, rot)
            dt_us = (time.perf_counter_ns() - t0) * 1e-3
            self.ik_solves += 1
            self.ik_us_sum += dt_us
            self.ik_us_max = max(self.ik_us_max, dt_us)
            self.ik_iterations_max = max(self.ik_iterations_max, self.ik.iterations)
            if not self.ik.residual_m <= self.cfg.ik.max_residual_m:
                return "unreachable"
            if np.any(q < self.q_min_rad - 1e-12) or np.any(q > self.q_max_rad + 1e-12):
                return "joint_limits"
            # bound the tip speed along the segment the set point will travel (from where it is now
            # to q): joint rate = v_max · |Δq|∞ / |Δx| (the slew is a straight line in joint space)
            q_from = ref_q if engaging else self.q_set_rad.copy()
            x_from = ref_x if engaging else self._tip(q_from)[0]
            dx = float(np.linalg.norm(x - x_from))
            mq = float(np.max(np.abs(q - q_from)))
            rate = self.cfg.limits.max_joint_speed_rad_s
            if dx > 1e-6:
                rate = min(rate, self.cfg.limits.max_speed_m_s * mq / dx)
            rate = max(rate, 1e-6)
        # accepted: the new reference, and the hand-over to the cycle (one reference assignment)
        self._holds_seen = self.holds
        self._ref_q = q
        self._ref_x = x
        self.last_seq = cmd.seq
        if engaging:
            self._engage_q_rad = ref_q  # before the slot: a cycle that sees this slot sees it too
        self._slot = _Target(q_rad=q, rate_rad_s=float(rate), arrival_ns=mono_ns, seq=cmd.seq, start_q_rad=ref_q if engaging else None)
        return None

    def _tip(self, q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        d = self._fk_data
        self.robot.forward_kinematics(d, q)
        m = d.oMf[self.robot.tip_frame_id]
        return m.translation.copy(), m.rotation.copy()

    # ================================================================ the cycle
    def cycle(self, t_ns: int, dt_s: float, q_meas_rad: NDArray[np.float64], q_valid: bool, bus: can.BusABC | None) -> None:
        """Once per control cycle (the daemon's thread), after the joint state is built.

        :param t_ns: the cycle's time (time.monotonic_ns).  :param dt_s: since the previous cycle.
        :param q_meas_rad: the measured joint positions; :param q_valid: whether they are fresh.
        :param bus: the bus to send the set point frames on (None: not sent)."""
        t0 = time.perf_counter_ns()
        if q_valid:
            self.q_meas_rad[:] = q_meas_rad
        self.q_meas_valid = q_valid
        s = self._slot
        if s is not self._taken and s is not None:
            self._taken = s
            if s.start_q_rad is not None:
                self.q_set_rad[:] = s.start_q_rad
            elif self.state == IDLE:  # the engaging command was overtaken before this cycle took it:
                self.q_set_rad[:] = self._engage_q_rad  # still start from the measured q, never from 0
            self.q_target_rad[:] = s.q_rad
            self._rate_rad_s = s.rate_rad_s
            self._last_arrival_ns = s.arrival_ns
            self.state = TRACKING
        state = self.state
        if state == IDLE:
            return
        if state == TRACKING and t_ns - self._last_arrival_ns > self.timeout_ns:
            self.q_hold_rad[:] = self.q_set_rad
            self.q_target_rad[:] = self.q_set_rad  # hold the last safe position
            self.state = HOLDING
            self.holds += 1
        # slew the set point toward the target, at most rate·dt in every joint (one straight line)
        d = self._d
        np.subtract(self.q_target_rad, self.q_set_rad, out=d)
        np.abs(d, out=self._abs)
        m = float(self._abs.max())
        step = self._rate_rad_s * (dt_s if dt_s < MAX_SLEW_DT_S else MAX_SLEW_DT_S)
        if m > step:
            d *= step / m
            self.q_set_rad += d
        else:
            self.q_set_rad[:] = self.q_target_rad
        if bus is not None:
            q = self.q_set_rad
            for f in self.frames:
                f.pack(q)
                try:
                    bus.send(f.msg)
                    self.frames_sent += 1
                except (can.CanError, OSError, ValueError):
                    self.send_errors += 1
        dt = time.perf_counter_ns() - t0
        self.cycle_ns_sum += dt
        self.cycles += 1
        if dt > self.cycle_ns_max:
            self.cycle_ns_max = dt

    def pack_setpoint(self, sample_ns: int, publish_ns: int, dt_s: float) -> bytearray | None:
        """The set point this cycle sent, in the joint wire layout (1 array, rad) for the recorder;
        flags VALID while tracking a fresh command, 0 while holding; None before engagement."""
        if self.state == IDLE:
            return None
        return self._setpoint_enc.pack(1 if self.state == TRACKING else 0, 0, sample_ns, publish_ns, dt_s, self.q_set_rad)

    # ================================================================ status (monitor thread)
    def status(self) -> dict[str, Any]:
        d = self._mon_data
        q_set = self.q_set_rad.copy()
        self.robot.forward_kinematics(d, self.q_meas_rad.copy())
        tip = d.oMf[self.robot.tip_frame_id].translation.tolist()
        self.robot.forward_kinematics(d, q_set)
        set_tip = d.oMf[self.robot.tip_frame_id].translation.tolist()
        return {
            "enabled": True,
            "mode": self.cfg.mode,
            "state": STATE_NAMES[self.state],
            "accepted": self.accepted,
            "rejected": dict(self.rejected),
            "rejected_total": sum(self.rejected.values()),
            "last_rejection": self.last_reason,
            "timeouts": self.holds,
            "last_seq": self.last_seq,
            "q_set_rad": q_set.tolist(),
            "q_target_rad": self.q_target_rad.tolist(),
            "setpoint_tip_m": set_tip,
            "measured_tip_m": tip,
            "measured_valid": self.q_meas_valid,
            "frames_sent": self.frames_sent,
            "send_errors": self.send_errors,
            "cycle_us": {"mean": self.cycle_ns_sum / self.cycles * 1e-3 if self.cycles else 0.0, "max": self.cycle_ns_max * 1e-3},
            "ik_us": {"mean": self.ik_us_sum / self.ik_solves if self.ik_solves else 0.0, "max": self.ik_us_max, "iterations_max": self.ik_iterations_max},
        }
