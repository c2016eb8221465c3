"""Plays the simulated arm on a CAN bus in real time (the HIL plant).

Each sensor period it reads the set point frames waiting on its bus (gateway.command;
the arm's controller then follows them, see SimulatedArm.apply_setpoints; the plant is ``simulator.plant``'s, see simulator.plants), sends one
frame per joint on the bus and publishes the true tip wrench on Zenoh
(``P/truth/wrench``, the wrench wire format, sample time = the frames' send time) so
accuracy can be checked against ground truth, and optionally the true joint state
(``P/truth/joint_state``, the joint-state layout: q, q̇, actuator torque).
Run by ``proprio sim``, and by the embedded simulator's process (simulator.process) for ``proprio run``.
"""

from __future__ import annotations

import logging
import os
import time
from typing import Any

import can

from proprio.core.config.schema import Config
from proprio.core.loop import CycleStats, FixedRateLoop, WallClock
from proprio.core.wire import JointEncoder, WrenchEncoder
from proprio.drivers.dbc import MessageCodec, load_dbc
from proprio.simulator.plants import make_arm

log = logging.getLogger(__name__)


class SentFrame(can.Message):
    """A frame the simulator sends.  python-can's ``virtual`` bus hands every receiver a
    ``copy.deepcopy`` of the sent message, and ``Message.__deepcopy__`` deep-copies each
    field: ~14 µs a frame on a 2-core VM, 84 µs of every 1 ms tick for grips6's
    six frames, in the daemon's process when the simulator is embedded.  This copy makes
    the same independent frame (its own data buffer; the other fields are immutable) for
    ~3 µs.  The receivers get plain ``can.Message`` objects."""

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, Any] | None) -> can.Message:
        return can.Message(
            timestamp=self.timestamp,
            arbitration_id=self.arbitration_id,
            is_extended_id=self.is_extended_id,
            is_remote_frame=self.is_remote_frame,
            is_error_frame=self.is_error_frame,
            channel=self.channel,
            dlc=self.dlc,
            data=bytearray(self.data),
            is_fd=self.is_fd,
            is_rx=self.is_rx,
            bitrate_switch=self.bitrate_switch,
            error_state_indicator=self.error_state_indicator,
        )


class SimRunner:
    """:param bus: an open python-can bus to send on; :param truth_publisher: a Zenoh publisher or None.
    :param spin_us: busy-wait before each deadline; 0 by default: a spinning plant takes a
        core from the daemon on a small host (when it was a thread of the daemon it also held
        the cycle's GIL, measured: it multiplied the overruns), and the plant's send jitter is
        harmless (frames carry their own timestamps).
    :param truth_joint_publisher: a Zenoh publisher for the true joint state, or None.
    :param follow_setpoints: read set point frames from the bus and follow them (when every
        joint has set point signals); off, the bus is never read (the embedded simulator of a
        daemon without the command path: nothing to read, no cost)."""

    def __init__(
        self,
        cfg: Config,
        bus: can.BusABC,
        truth_publisher: Any | None = None,
        spin_us: float = 0.0,
        truth_joint_publisher: Any | None = None,
        follow_setpoints: bool = True,
    ) -> None:
        self.cfg = cfg
        self.arm = make_arm(cfg)
        self.bus = bus
        self.truth_pub = truth_publisher
        self.encoder = WrenchEncoder(version=1)  # the truth: no uncertainty to carry
        self.stats = CycleStats()
        self.frames_sent = 0
        self.send_errors = 0
        self.paused_joints: set[int] = set()  # fault injection: joints whose frames are not sent
        period_ns = int(round(1e9 / cfg.simulator.frame_rate_hz))
        self.loop = FixedRateLoop(period_ns, WallClock(int(spin_us * 1000)), self.step, self.stats)
        self._msgs = [SentFrame(arbitration_id=c.frame_id, is_extended_id=c.is_extended, data=bytes(c.length)) for c in self.arm.codecs]
        self.truth_joint_pub = truth_joint_publisher
        self.joint_encoder = JointEncoder(len(cfg.joints), 3)
        # set point frames (sender GATEWAY): frame id → [(joint index, decoder of the signal)]
        self._setpoint_codecs = _setpoint_decoders(cfg) if follow_setpoints else {}
        self.setpoint_frames = 0
        self.setpoint_errors = 0
        self.realtime: dict[str, Any] = {"priority": 0, "error": None}  # what apply_realtime() got

    def _receive_setpoints(self) -> None:
        """Drain the bus (non-blocking): decode set point frames, ignore anything else."""
        codecs = self._setpoint_codecs
        arm = self.arm
        got = False
        for _ in range(256):  # bounded: a flood cannot hold the plant
            try:
                msg = self.bus.recv(0.0)
            except (can.CanError, OSError):
                self.setpoint_errors += 1
                return
            if msg is None:
                break
            entry = codecs.get(msg.arbitration_id) if not msg.is_error_frame else None
            if entry is None:
                continue
            codec, joints = entry
            try:
                values = codec.decode(msg.data)
            except Exception:  # a malformed frame (wrong length): counted, ignored
                self.setpoint_errors += 1
                continue
            for (idx, offset_rad, scale), v in zip(joints, values):
                arm.set_setpoint(idx, v * scale + offset_rad)
            self.setpoint_frames += 1
            got = True
        if got:
            arm.apply_setpoints()

    def step(self, t_ns: int, dt_s: float, late: bool) -> None:
        """One frame period: set points in, the plant advanced, its frames and truth out (the loop's step)."""
        if self._setpoint_codecs:
            self._receive_setpoints()
        frames, truth = self.arm.tick()
        send_ns = time.time_ns()
        for i, (msg, (_fid, data)) in enumerate(zip(self._msgs, frames)):
            if i in self.paused_joints:
                continue
            msg.data = bytearray(data)
            msg.dlc = len(data)
            try:
                self.bus.send(msg)
                self.frames_sent += 1
            except (can.CanError, OSError):
                self.send_errors += 1
        if self.truth_pub is not None:
            payload = self.encoder.pack(1, 0, send_ns, time.time_ns(), truth.wrench_env, 0.0, 0.0)
            self.truth_pub.put(bytes(payload))
        if self.truth_joint_pub is not None:
            self.truth_joint_pub.put(
                bytes(self.joint_encoder.pack(1, 0, send_ns, time.time_ns(), self.arm.frame_period_s, truth.q_rad, truth.dq_rad_s, truth.tau_act_nm))
            )

    def apply_realtime(self) -> None:
        """For the calling thread (the one that runs the loop): ``simulator.realtime_priority``
        as SCHED_FIFO.  Denied is kept in :attr:`realtime` and logged, not raised."""
        prio = self.cfg.simulator.realtime_priority
        if prio <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            self.realtime["priority"] = prio
        except (OSError, ValueError) as e:
            self.realtime["error"] = f"{type(e).__name__}: {e}"
            log.warning("simulator: real-time priority not applied (%s): running with normal scheduling", e)


def _setpoint_decoders(cfg: Config) -> dict[int, tuple[MessageCodec, list[tuple[int, float, float]]]]:
    """frame id → (codec of its position signals, [(joint index, position_offset_rad, position_scale)])."""
    groups: dict[str, list[tuple[int, str, float, float]]] = {}
    for i, j in enumerate(cfg.joints):
        if j.setpoint is not None:
            groups.setdefault(j.setpoint.frame, []).append((i, j.setpoint.position, j.position_offset_rad, j.position_scale))
    if len(groups) == 0 or sum(len(v) for v in groups.values()) != len(cfg.joints):
        return {}  # the arm follows set points only when every joint has its signals
    db = load_dbc(cfg.can.dbc)
    out = {}
    for frame, js in groups.items():
        codec = MessageCodec(db.get_message_by_name(frame), [name for _, name, _, _ in js])
        out[codec.frame_id] = (codec, [(i, off, sc) for i, _, off, sc in js])
    return out
