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

import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from proprio.drivers.dbc import INT, MessageCodec, SignalError, SignalPlan
from proprio.drivers.framelog import FrameLog
from proprio.drivers.kernel import kernel_module, kernels_disabled
from proprio.drivers.store import JointSampleStore

_logger = logging.getLogger(__name__)

COUNTER_MODULO_DEFAULT = 16
# error classes in a Linux CAN error frame's id (linux/can/error.h), as python-can delivers them
CAN_ERR_BUSOFF = 0x40
CAN_ERR_RESTARTED = 0x100


COUNTER_NAMES = (
    "frames_received",
    "frames_decoded",
    "unknown_id",
    "wrong_length",
    "duplicate",
    "counter_jumps",
    "frames_lost",
    "error_frames",
    "remote_frames",
    "decode_errors",
    "bus_errors",
    "bus_off_events",
)  # the order drivers/_ingest.c counts them in
(
    _RECEIVED,
    _DECODED,
    _UNKNOWN_ID,
    _WRONG_LENGTH,
    _DUPLICATE,
    _COUNTER_JUMPS,
    _FRAMES_LOST,
    _ERROR_FRAMES,
    _REMOTE_FRAMES,
    _DECODE_ERRORS,
    _BUS_ERRORS,
    _BUS_OFF_EVENTS,
) = range(len(COUNTER_NAMES))


class IngestCounters:
    """Frame counters since start (all monotonic), one int64 each in :attr:`values` (which the
    compiled ingest writes in place); read and written as attributes."""

    __slots__ = ("values",)
    frames_received: int
    frames_decoded: int
    unknown_id: int
    wrong_length: int
    duplicate: int
    counter_jumps: int
    frames_lost: int
    error_frames: int
    remote_frames: int
    decode_errors: int
    bus_errors: int
    bus_off_events: int

    def __init__(self) -> None:
        self.values = np.zeros(len(COUNTER_NAMES), dtype=np.int64)

    def dropped(self) -> int:
        return self.unknown_id + self.wrong_length + self.duplicate + self.error_frames + self.remote_frames + self.decode_errors

    def as_dict(self) -> dict[str, int]:
        return dict(zip(COUNTER_NAMES, map(int, self.values)))

    def __repr__(self) -> str:
        return f"IngestCounters({', '.join(f'{k}={v}' for k, v in self.as_dict().items())})"


def _counter_property(i: int) -> property:
    def get(self: IngestCounters) -> int:
        return int(self.values[i])

    def set_(self: IngestCounters, value: int) -> None:
        self.values[i] = value

    return property(get, set_)


for _i, _name in enumerate(COUNTER_NAMES):
    setattr(IngestCounters, _name, _counter_property(_i))


_EXACT_INT = 2**53  # a counter or status value the store's int64 and the kernel's double both hold exactly


@dataclass(frozen=True)
class JointFrameSpec:
    """How one joint's frame maps into the store.  Signal order in ``codec``:
    position, then (optional) pressure_a, pressure_b, current, counter, status.

    SignalError (naming the signal) for a counter or status signal that is not an integer
    signal whose values stay below 2**53 in magnitude (the store holds them as int64, the
    compiled ingest computes them in doubles: both exactly), or a counter modulo outside
    1..2**53; ValueError if the codec's signals do not match the flags."""

    joint_index: int
    codec: MessageCodec
    has_pressures: bool
    has_current: bool
    has_counter: bool
    has_status: bool
    counter_modulo: int = COUNTER_MODULO_DEFAULT

    def __post_init__(self) -> None:
        c = self.codec
        need = 1 + 2 * self.has_pressures + self.has_current + self.has_counter + self.has_status
        if len(c.plans) != need:
            raise ValueError(f"joint {self.joint_index}: message {c.name} has {len(c.plans)} signals selected, its flags need {need}")
        k = need - self.has_counter - self.has_status
        roles = (["counter"] if self.has_counter else []) + (["status"] if self.has_status else [])
        for role, p in zip(roles, c.plans[k:]):
            if p.kind != INT or not p.value_bound < _EXACT_INT:
                raise SignalError(p.name, f"{role} signal {p.name} of message {c.name} must be an integer signal with values below 2**53 in magnitude")
        if not 1 <= self.counter_modulo <= _EXACT_INT:
            raise SignalError(c.plans[k].name if self.has_counter else None, f"counter modulo {self.counter_modulo} outside 1..2**53")


class FrameIngest:
    """The frames of the configured joints into ``store``; every other frame counted by reason.

    ``compiled``: use :mod:`drivers._ingest` (C) for the per-frame work — ``None`` (default)
    where it was built and ``PROPRIO_NO_KERNELS`` is unset; ``False`` the Python
    implementation here, the reference.  Per message, not per ingest: a message whose layout
    the kernel's plan lacks (multiplexed, or an integer signal whose conversion is exact only
    in Python's integers) is decoded by :meth:`MessageCodec.decode <drivers.dbc.MessageCodec.decode>`,
    called from the kernel, and the rest of its frame's work (counter, store) stays in C; the
    other messages stay compiled.  Each such message is named in one warning at construction.
    With the kernel, a SocketCAN bus (python-can's ``socketcan``) or a
    :class:`~drivers.dgram_bus.DatagramBus` is read straight from its socket, no
    ``can.Message`` made per frame, unless a ``tap`` wants the messages (the frame ``log``
    the recorder uses does not); any other bus is read through python-can and each message
    decoded by the kernel."""

    def __init__(
        self,
        specs: Sequence[JointFrameSpec],
        store: JointSampleStore,
        max_frames_per_drain: int = 10_000,
        tap: Callable[[can.Message], None] | None = None,
        compiled: bool | None = None,
    ) -> None:
        self.specs = specs
        self.store = store
        self.counters = IngestCounters()
        self.max_frames_per_drain = max_frames_per_drain
        self.tap = tap  # sees every frame drained, as a can.Message (frames then go through python-can)
        self._log: FrameLog | None = None
        self._by_id: dict[int, JointFrameSpec] = {s.codec.frame_id: s for s in self.specs}
        self._waiting = np.zeros(len(self.store.frames), dtype=bool)  # wait_for's scratch
        self._state = np.zeros(1, dtype=np.int64)  # [0]: a bus-off error frame was seen, and neither a restart nor data since
        self._kernel: Any = None
        if compiled is None:
            compiled = kernel_module is not None and not kernels_disabled()
        #: per message the compiled path leaves to Python: its name → why
        self.off_compiled: dict[str, str] = {}
        if compiled:
            if kernel_module is None:
                raise RuntimeError("the compiled ingest (drivers._ingest) was not built")
            kspecs = []
            for s in self.specs:
                why = _kernel_lacks(s)
                if why is None:
                    kspecs.append(_kernel_spec(s))
                    continue
                self.off_compiled[s.codec.name] = why
                _logger.warning("ingest: message %s (id 0x%X) is decoded in Python, the rest of the ingest compiled: %s", s.codec.name, s.codec.frame_id, why)
                kspecs.append(_kernel_spec(s, s.codec.decode))
            st = store
            self._kernel = kernel_module.IngestKernel(
                kspecs,
                st.position_history,
                st.p_a_pa,
                st.p_b_pa,
                st.current_a,
                st.rx_time_s,
                st.counter,
                st.frames,
                st.status_bits,
                self.counters.values,
                self._state,
            )
            self.handle = self._handle_compiled  # type: ignore[method-assign]
        else:
            for s in self.specs:
                if s.codec.fallback:
                    _logger.warning("ingest: message %s (id 0x%X) is decoded by cantools: %s", s.codec.name, s.codec.frame_id, _MULTIPLEXED)
        self._socket: tuple[Any, tuple[Callable[[], int], int] | None] = (None, None)  # the bus last read, and how (one store: atomic)

    @property
    def log(self) -> FrameLog | None:
        """Where every frame received is also packed (the recorder's raw frames), or None."""
        return self._log

    @log.setter
    def log(self, log: FrameLog | None) -> None:
        self._log = log
        if self._kernel is not None:
            if log is None:
                self._kernel.set_log(None)
            else:
                self._kernel.set_log(log.buf, log.meta)

    @property
    def compiled(self) -> bool:
        """True if the per-frame work runs in :mod:`drivers._ingest`."""
        return self._kernel is not None

    @property
    def bus_off(self) -> bool:
        """A bus-off error frame was seen, and neither a "restarted" error frame nor data since."""
        return bool(self._state[0])

    @bus_off.setter
    def bus_off(self, value: bool) -> None:
        self._state[0] = int(bool(value))

    def can_filters(self) -> list[dict[str, Any]]:
        """python-can filters accepting exactly the configured ids (kernel filters on socketcan)."""
        return [{"can_id": s.codec.frame_id, "can_mask": 0x1FFFFFFF if s.codec.is_extended else 0x7FF, "extended": s.codec.is_extended} for s in self.specs]

    def reads_socket(self, bus: can.BusABC | None) -> bool:
        """True if :meth:`drain` and :meth:`wait_for` read ``bus``'s socket in C (no tap, a bus the kernel knows)."""
        return bus is not None and self._kernel is not None and self.tap is None and _bus_socket(bus) is not None

    def _socket_of(self, bus: can.BusABC) -> tuple[Callable[[], int], int] | None:
        """(its socket's ``fileno``, wire format) to read ``bus`` with the kernel, or None (through
        python-can).  The descriptor is asked for at every call: a closed socket's is -1 (a bus
        error), never a number the process may have reused since."""
        cached_bus, how = self._socket
        if bus is not cached_bus:
            how = _bus_socket(bus)
            self._socket = (bus, how)
        return how

    def drain(self, bus: can.BusABC) -> int:
        """Read every frame already waiting (non-blocking); return how many were read.

        A bus that raises counts a bus error and stops the drain; the caller decides
        about reopening.  Returns -1 in that case.
        """
        if self._kernel is not None and self.tap is None:
            sock = self._socket_of(bus)
            if sock is not None:
                return int(self._kernel.drain(sock[0](), sock[1], self.max_frames_per_drain))
        n = 0
        recv = bus.recv
        handle = self.handle
        tap = self.tap
        log = self._log
        while n < self.max_frames_per_drain:
            try:
                msg = recv(0.0)
            except (can.CanError, OSError, ValueError):
                self.counters.values[_BUS_ERRORS] += 1
                return -1
            if msg is None:
                break
            if log is not None:
                log.append(msg)
            if tap is not None:
                tap(msg)
            handle(msg)
            n += 1
        return n

    def wait_for(self, bus: can.BusABC, until_ns: int, frames_before: np.ndarray, busy: bool = False) -> int:
        """Receive, handling each frame as it arrives, until every joint has more frames than
        ``frames_before`` (1), until ``until_ns`` on ``time.monotonic_ns`` (0), or until the bus
        raises (-1, a bus error counted).  ``busy=False``: the thread sleeps in the bus's receive
        (select on SocketCAN; ``ppoll`` in the kernel, the GIL released) and the kernel wakes it
        on a frame — no CPU, but a wake-up costs tens of µs (on a VM, a halted vCPU: up to
        ~100); ``busy=True``: it polls (non-blocking receives, ``sched_yield`` between polls —
        not ``sleep(0)``, a timed sleep that waits out the timer slack) — a core's time, the
        frame taken within µs.
        At most ``max_frames_per_drain`` frames: a flood returns 0 and lets the cycle run."""
        if self._kernel is not None and self.tap is None:
            sock = self._socket_of(bus)
            if sock is not None:
                return int(self._kernel.wait_for(sock[0](), sock[1], until_ns, frames_before, busy, self.max_frames_per_drain))
        recv = bus.recv
        handle = self.handle
        tap = self.tap
        log = self._log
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
                self.counters.values[_BUS_ERRORS] += 1
                return -1
            if msg is None:
                if busy:
                    os.sched_yield()  # let another thread take the GIL (a sender thread in this process, Zenoh's callbacks)
                    continue
                return 0
            if log is not None:
                log.append(msg)
            if tap is not None:
                tap(msg)
            j = handle(msg)
            if j >= 0 and waiting[j]:
                waiting[j] = False
                missing -= 1
            n += 1
        return 0

    def _handle_compiled(self, msg: can.Message) -> int:
        """:meth:`handle` by the kernel."""
        return int(self._kernel.handle(msg.timestamp, msg.arbitration_id, msg.is_extended_id, msg.is_error_frame, msg.is_remote_frame, msg.data))

    def handle(self, msg: can.Message) -> int:
        """Decode one frame into the store; returns the joint it updated, or -1 (counted: why).
        The reference for the kernel's (which replaces this method where it runs)."""
        c = self.counters.values  # in place, by index (COUNTER_NAMES): the attributes cost a conversion each
        c[_RECEIVED] += 1
        if msg.is_error_frame:
            c[_ERROR_FRAMES] += 1
            cls = msg.arbitration_id
            if cls & CAN_ERR_BUSOFF:
                self._state[0] = 1
                c[_BUS_OFF_EVENTS] += 1
            elif cls & CAN_ERR_RESTARTED:
                self._state[0] = 0
            return -1
        if msg.is_remote_frame:
            c[_REMOTE_FRAMES] += 1
            return -1
        spec = self._by_id.get(msg.arbitration_id)
        if spec is None or msg.is_extended_id != spec.codec.is_extended:
            c[_UNKNOWN_ID] += 1
            return -1
        data = msg.data
        if len(data) != spec.codec.length:
            c[_WRONG_LENGTH] += 1
            return -1
        try:
            vals = spec.codec.decode(data)
        except Exception:  # a non-finite value, or cantools' decode of a hostile multiplexed frame: count, never raise
            c[_DECODE_ERRORS] += 1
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
                    c[_DUPLICATE] += 1
                    return -1
                if gap != 1:
                    c[_COUNTER_JUMPS] += 1
                    c[_FRAMES_LOST] += gap - 1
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
        c[_DECODED] += 1
        self._state[0] = 0  # data flows again: the controller has recovered (if it was off)
        return j


_MULTIPLEXED = "multiplexed, so cantools decodes it (the plan has no multiplexer pages)"


def _c_exact(p: SignalPlan) -> bool:
    """The kernel's double arithmetic, ``(double)raw * scale + offset``, gives what Python's
    ``raw * scale + offset`` on cantools' conversion objects gives, for every raw value."""
    try:
        if not (math.isfinite(float(p.scale)) and math.isfinite(float(p.offset))):
            return False
    except OverflowError:  # an integer past a double's range
        return False
    if p.kind != INT or p.identity or isinstance(p.scale, float):
        return True  # a float times an int is a float times the int's nearest double in both
    m = max(-p.raw_min, p.raw_max)
    if isinstance(p.offset, float):
        return m <= _EXACT_INT  # raw * scale is one rounding of an exact product in both
    return m * abs(p.scale) + abs(p.offset) <= _EXACT_INT  # Python's exact integers: a double holds every one


def _kernel_lacks(spec: JointFrameSpec) -> str | None:
    """Why the kernel's plan cannot decode this message exactly as :class:`MessageCodec`
    does, or None."""
    c = spec.codec
    if c.fallback:
        return _MULTIPLEXED
    for p in c.plans:
        if p.length > 64:
            return f"signal {p.name} is {p.length} bits wide, the compiled plan's limit is 64"
        if not _c_exact(p):
            return f"signal {p.name}'s conversion (scale {p.scale}, offset {p.offset}) over its {p.length}-bit raw values is exact only in Python's integers, as cantools computes it"
    return None


def _kernel_spec(spec: JointFrameSpec, decode: Callable[[bytes], Sequence[float]] | None = None) -> tuple[Any, ...]:
    """The kernel's spec of one message: its plans, or (``decode``) none and the Python
    decoder the kernel calls for each of its frames."""
    c = spec.codec
    plans = () if decode is not None else tuple((p.shift, p.mask, p.sign_bit, float(p.scale), float(p.offset), int(p.big_endian), p.kind) for p in c.plans)
    return (
        c.frame_id,
        int(c.is_extended),
        c.length,
        spec.joint_index,
        int(spec.has_pressures),
        int(spec.has_current),
        int(spec.has_counter),
        int(spec.has_status),
        spec.counter_modulo,
        plans,
        decode,
    )


def _bus_socket(bus: can.BusABC) -> tuple[Callable[[], int], int] | None:
    """The ``fileno`` of the socket the kernel can read ``bus`` from, and its wire format; None
    for any other bus."""
    if kernel_module is None:
        return None
    from proprio.drivers.dgram_bus import DatagramBus

    if isinstance(bus, DatagramBus):
        return bus.fileno, int(kernel_module.FMT_DGRAM)
    try:
        from can.interfaces.socketcan import SocketcanBus
    except ImportError:  # not Linux
        return None
    if isinstance(bus, SocketcanBus):
        return bus.socket.fileno, int(kernel_module.FMT_SOCKETCAN)
    return None
