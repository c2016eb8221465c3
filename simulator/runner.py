"""Plays the simulated arm on a CAN bus in real time (the HIL plant).

Each sensor period it sends one frame per joint on the bus and publishes the
true tip wrench on Zenoh (``P/truth/wrench``, the wrench wire format, sample time
= the frames' send time) so accuracy can be checked against ground truth.
Used in its own thread by ``proprio run`` (embedded) and alone by ``proprio sim``.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import can

from gateway.config.schema import Config
from gateway.loop import CycleStats, FixedRateLoop, WallClock
from gateway.wire import WrenchEncoder
from simulator.arm import SimulatedArm

log = logging.getLogger(__name__)


class SimRunner:
    """:param bus: an open python-can bus to send on; :param truth_publisher: a Zenoh publisher or None.
    :param spin_us: busy-wait before each deadline; 0 by default, because a spinning
        simulator thread holds the GIL that the gateway's cycle needs (measured: it
        multiplied the embedded daemon's overruns), and the plant's send jitter is
        harmless (frames carry their own timestamps)."""

    def __init__(self, cfg: Config, bus: can.BusABC, truth_publisher: Any | None = None, spin_us: float = 0.0) -> None:
        self.cfg = cfg
        self.arm = SimulatedArm(cfg)
        self.bus = bus
        self.truth_pub = truth_publisher
        self.encoder = WrenchEncoder()
        self.stats = CycleStats()
        self.frames_sent = 0
        self.send_errors = 0
        self.paused_joints: set[int] = set()  # fault injection: joints whose frames are not sent
        period_ns = int(round(1e9 / cfg.simulator.frame_rate_hz))
        self.loop = FixedRateLoop(period_ns, WallClock(int(spin_us * 1000)), self._step, self.stats)
        self._msgs = [can.Message(arbitration_id=c.frame_id, is_extended_id=c.is_extended, data=bytes(c.length)) for c in self.arm.codecs]
        self.thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def _step(self, t_ns: int, dt_s: float, late: bool) -> None:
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

    def _run(self) -> None:
        try:
            self.loop.run()
        except BaseException as e:  # a crashed plant must be visible, not silent
            self.error = e
            log.exception("simulator stopped by an error")

    def start(self) -> None:
        self.thread = threading.Thread(target=self._run, name="proprio-sim", daemon=True)
        self.thread.start()

    def stop(self, timeout_s: float = 1.0) -> None:
        self.loop.stop()
        if self.thread is not None:
            self.thread.join(timeout_s)
