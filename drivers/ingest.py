"""Drain the bus once per cycle: decode the configured joint frames into the store.

Every frame that is not used is counted by reason and dropped; nothing here
raises.  Error frames are counted (the pipeline holds ``bus_fault`` for
``can.error_hold_ms`` after one); a bus-off error frame sets :attr:`FrameIngest.bus_off`
until a "restarted" error frame or the next decoded data frame.  A rolling-counter gap is counted (``counter_jumps`` events and
``frames_lost`` frames) and the frame itself is *kept*: it is fresh, valid data,
and dropping it would only lose one more sample.  A repeated counter value is a
duplicate and is dropped.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import can
import numpy as np

from drivers.dbc import MessageCodec
from drivers.store import JointSampleStore

COUNTER_MODULO_DEFAULT = 16
# error classes in a Linux CAN error frame's id (linux/can/error.h), as python-can delivers them
CAN_ERR_BUSOFF = 0x40
CAN_ERR_RESTARTED = 0x100


@dataclass
class IngestCounters:
    """Frame counters since start (all monotonic)."""

    frames_received: int = 0
    frames_decoded: int = 0
    unknown_id: int = 0
    wrong_length: int = 0
    duplicate: int = 0
    counter_jumps: int = 0
    frames_lost: int = 0
    error_frames: int = 0
    remote_frames: int = 0
    decode_errors: int = 0
    bus_errors: int = 0
    bus_off_events: int = 0

    def dropped(self) -> int:
        return self.unknown_id + self.wrong_length + self.duplicate + self.error_frames + self.remote_frames + self.decode_errors

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class JointFrameSpec:
    """How one joint's frame maps into the store.  Signal order in ``codec``:
    position, then (optional) pressure_a, pressure_b, current, counter, status."""

    joint_index: int
    codec: MessageCodec
    has_pressures: bool
    has_current: bool
    has_counter: bool
    has_status: bool
    counter_modulo: int = COUNTER_MODULO_DEFAULT


@dataclass
class FrameIngest:
    specs: Sequence[JointFrameSpec]
    store: JointSampleStore
    counters: IngestCounters = field(default_factory=IngestCounters)
    max_frames_per_drain: int = 10_000
    tap: Callable[[can.Message], None] | None = None  # sees every frame drained (the recorder)
    bus_off: bool = False  # a bus-off error frame was seen, and neither a restart nor data since

    def __post_init__(self) -> None:
        self._by_id: dict[int, JointFrameSpec] = {s.codec.frame_id: s for s in self.specs}
        self._waiting = np.zeros(len(self.store.frames), dtype=bool)  # wait_for's scratch

    @property
    def frame_ids(self) -> list[int]:
        return sorted(self._by_id)

    def can_filters(self) -> list[dict[str, Any]]:
        """python-can filters accepting exactly the configured ids (kernel filters on socketcan)."""
        return [
            {"can_id": s.codec.frame_id, "can_mask": 0x1FFFFFFF if s.codec.is_extended else 0x7FF, "extended": s.codec.is_extended}
            for s in self.specs
        ]

    def drain(self, bus: can.BusABC) -> int:
        """Read every frame already waiting (non-blocking); return how many were read.

        A bus that raises counts a bus error and stops the drain; the caller decides
        about reopening.  Returns -1 in that case.
        """
        n = 0
        recv = bus.recv
        handle = self.handle
        tap = self.tap
        while n < self.max_frames_per_drain:
            try:
                msg = recv(0.0)
            except (can.CanError, OSError, ValueError):
                self.counters.bus_errors += 1
                return -1
            if msg is None:
                break
            if tap is not None:
                tap(msg)
            handle(msg)
            n += 1
        return n

    def wait_for(self, bus: can.BusABC, until_ns: int, frames_before: np.ndarray, busy: bool = False) -> int:
        """Receive, handling each frame as it arrives, until every joint has more frames than
        ``frames_before`` (1), until ``until_ns`` on ``time.monotonic_ns`` (0), or until the bus
        raises (-1, a bus error counted).  ``busy=False``: the thread sleeps in the bus's receive
        (select on SocketCAN) and the kernel wakes it on a frame — no CPU, but a wake-up costs
        tens of µs (on a VM, a halted vCPU: up to ~100); ``busy=True``: it polls (non-blocking
        receives, ``sched_yield`` between polls — not ``sleep(0)``, a timed sleep that waits out
        the timer slack) — a core's time, the frame taken within µs.
        At most ``max_frames_per_drain`` frames: a flood returns 0 and lets the cycle run."""
        recv = bus.recv
        handle = self.handle
        tap = self.tap
        frames = self.store.frames
        waiting = self._waiting  # per joint: still no frame newer than frames_before
        np.less_equal(frames, frames_before, out=waiting)
        missing = int(waiting.sum())
        n = 0
        while n < self.max_frames_per_drain:
            if missing == 0:
                return 1
            timeout_s = (until_ns - time.monotonic_ns()) * 1e-9
            if timeout_s <= 0.0:
                return 0
            try:
                msg = recv(0.0 if busy else timeout_s)
            except (can.CanError, OSError, ValueError):
                self.counters.bus_errors += 1
                return -1
            if msg is None:
                if busy:
                    os.sched_yield()  # let another thread take the GIL (a sender thread in this process, Zenoh's callbacks)
                    continue
                return 0
            if tap is not None:
                tap(msg)
            j = handle(msg)
            if j >= 0 and waiting[j]:
                waiting[j] = False
                missing -= 1
            n += 1
        return 0

    def handle(self, msg: can.Message) -> int:
        """Decode one frame into the store; returns the joint it updated, or -1 (counted: why)."""
        c = self.counters
        c.frames_received += 1
        if msg.is_error_frame:
            c.error_frames += 1
            cls = msg.arbitration_id
            if cls & CAN_ERR_BUSOFF:
                self.bus_off = True
                c.bus_off_events += 1
            elif cls & CAN_ERR_RESTARTED:
                self.bus_off = False
            return -1
        if msg.is_remote_frame:
            c.remote_frames += 1
            return -1
        spec = self._by_id.get(msg.arbitration_id)
        if spec is None or msg.is_extended_id != spec.codec.is_extended:
            c.unknown_id += 1
            return -1
        data = msg.data
        if len(data) != spec.codec.length:
            c.wrong_length += 1
            return -1
        try:
            vals = spec.codec.decode(data)
        except Exception:  # a fallback (cantools) decode of a hostile frame; count, never raise
            c.decode_errors += 1
            return -1
        st = self.store
        j = spec.joint_index
        k = 1
        if spec.has_pressures:
            p_a, p_b = vals[1], vals[2]
            k = 3
        if spec.has_current:
            cur = vals[k]
            k += 1
        if spec.has_counter:
            ctr = int(vals[k])
            k += 1
            last = int(st.counter[j])
            if last >= 0:
                gap = (ctr - last) % spec.counter_modulo
                if gap == 0:
                    c.duplicate += 1
                    return -1
                if gap != 1:
                    c.counter_jumps += 1
                    c.frames_lost += gap - 1
            st.counter[j] = ctr
        if spec.has_status:
            st.status_bits[j] = int(vals[k])
        st.put_position(j, vals[0])
        if spec.has_pressures:
            st.p_a_pa[j] = p_a
            st.p_b_pa[j] = p_b
        if spec.has_current:
            st.current_a[j] = cur
        st.rx_time_s[j] = msg.timestamp
        st.frames[j] += 1
        c.frames_decoded += 1
        if self.bus_off:  # data flows again: the controller has recovered
            self.bus_off = False
        return j
