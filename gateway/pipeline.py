"""One cycle's computation, from the decoded frames to the packed messages.

Shared by the daemon (which drains the bus, then calls :meth:`Pipeline.step`)
and by ``proprio replay`` (which feeds recorded frames to the same ingest, then
calls the same method with the recorded cycle inputs), so a replay runs exactly
the code that ran live.  Nothing here logs, raises or allocates beyond the final
``bytes`` of each message; faults become flags.
"""

from __future__ import annotations

import numpy as np

from drivers.ingest import FrameIngest
from estimator.joint_state import JointStateBuilder
from estimator.numeric import all_finite
from estimator.quality import BUS_FAULT_BIT, LATE_BIT, NO_DATA_BIT, SENSOR_FAULT_BIT, STALE_JOINT_BIT, VALID_BIT, WARMING_UP_BIT, finalize
from estimator.stage import EstimationStage
from gateway.tare import TareControl
from gateway.wire import JointEncoder, WrenchEncoder


FUTURE_TOLERANCE_S = 1.0  # a frame stamped further ahead of the cycle's clock than this has a broken timestamp


class Pipeline:
    """:param stage: the estimator stage, or None when it runs in ``proprio estimate``
    (then only joint state is produced).
    :param stale_after_s: a joint whose newest frame is older than this is stale.
    :param error_hold_s: outputs carry BUS_FAULT this long after the ingest counted a CAN error frame
        (measured on the cycle's clock, so a replay reproduces it)."""

    def __init__(self, ingest: FrameIngest, builder: JointStateBuilder, stage: EstimationStage | None, tare: TareControl, stale_after_s: float, error_hold_s: float = 0.0) -> None:
        self.ingest = ingest
        self.error_hold_s = float(error_hold_s)
        self._error_frames_seen = 0
        self._bus_error_until_s = float("-inf")
        self.builder = builder
        self.stage = stage
        self.tare = tare
        self.stale_after_s = float(stale_after_s)
        self.n = ingest.store.n
        self._bit = (1 << np.arange(self.n)).astype(np.int64)
        self._zeros = np.zeros(6)
        self._all_seen = False  # every joint has had a frame (the store's counts only grow)
        self.wrench_enc = WrenchEncoder()
        self.joint_enc = JointEncoder(self.n, 3)
        self.tau_enc = JointEncoder(self.n, 1)
        self._tau_zero = np.zeros(self.n)
        self.needs_reset = True
        self.dt_s = 0.0
        # the outputs of the last step (plain values, read by the monitor too)
        self.flags = NO_DATA_BIT
        self.mask = (1 << self.n) - 1
        self.newest_s = 0.0
        self.oldest_s = 0.0
        self.wrench: np.ndarray | None = None
        self.condition = float("inf")
        self.publish_joint = False
        self.tare_applied = 0
        self.last_wrench = np.zeros(6)
        self.last_condition = float("inf")

    def step(self, now_s: float, dt_s: float, late: bool, bus_fault: bool) -> None:
        """Compute this cycle's outputs from the store (frames already handled by the ingest).

        :param now_s: wall time of the cycle (s since the epoch), for the staleness test.
        :param dt_s: time since the previous cycle (s), the estimator's integration step.
        :param late: the previous cycle overran.  :param bus_fault: the bus is faulty or closed."""
        self.dt_s = dt_s
        store = self.ingest.store
        flags = LATE_BIT if late else 0
        ingest = self.ingest
        ef = ingest.counters.error_frames
        if ef != self._error_frames_seen:
            self._error_frames_seen = ef
            self._bus_error_until_s = now_s + self.error_hold_s
        if ingest.bus_off or now_s < self._bus_error_until_s:
            bus_fault = True
        if bus_fault:
            flags |= BUS_FAULT_BIT
        self.tare_applied = 0
        if not self._all_seen:
            seen = store.frames > 0
            if not seen.all():
                self._out(flags | NO_DATA_BIT, int(self._bit[~seen].sum()), now_s, now_s, self._zeros, float("inf"), False)
                return
            self._all_seen = True
        b = self.builder
        b.update(store.position_history, store.p_a_pa, store.p_b_pa, store.current_a)
        rx = store.rx_time_s
        rx_list = rx.tolist()
        newest = max(rx_list)
        oldest = min(rx_list)
        # the common case in a few scalar tests: every timestamp finite, the oldest fresh, the
        # newest not from the future, no sensor status bit; otherwise joint by joint below
        if all_finite(rx) and now_s - oldest <= self.stale_after_s and newest - now_s <= FUTURE_TOLERANCE_S and not any(store.status_bits.tolist()):
            mask = 0
        else:
            age = now_s - rx
            # fresh: not older than the bound and not from the future (a NaN/inf or far-future bus
            # timestamp is a broken clock: the joint is faulty, and its time is not trusted below)
            stale = ~((age <= self.stale_after_s) & (age >= -FUTURE_TOLERANCE_S))
            sensor_fault = store.status_bits != 0
            faulty = stale | sensor_fault
            mask = int(self._bit[faulty].sum()) if faulty.any() else 0
            if stale.any():
                flags |= STALE_JOINT_BIT
                rx = np.where(np.isfinite(age) & (age >= -FUTURE_TOLERANCE_S), rx, now_s)  # only on a fault
            if sensor_fault.any():
                flags |= SENSOR_FAULT_BIT
            newest = float(rx.max())
            oldest = float(rx.min())
        stage = self.stage
        if stage is None:  # the estimator runs in its own process: joint state only
            self._out(flags, mask, newest, oldest, None, 0.0, True)
            return
        if flags & (STALE_JOINT_BIT | BUS_FAULT_BIT):
            self.needs_reset = True  # do not integrate frozen data; restart (with warm-up) when fresh
            self._out(flags | WARMING_UP_BIT, mask, newest, oldest, self._zeros, stage.condition, True)
            return
        if self.needs_reset:
            stage.reset(b.q_rad, b.dq_rad_s)
            self.needs_reset = False
        tare = self.tare
        if tare.request:
            self.tare_applied = tare.request
            tare.apply()
        flags |= stage.step(b.q_rad, b.dq_rad_s, b.tau_m_nm, dt_s)
        if tare.applying:
            tare.poll_done()
        self._out(flags, mask, newest, oldest, stage.wrench, stage.condition, True)

    def _out(self, flags: int, mask: int, newest_s: float, oldest_s: float, wrench: np.ndarray | None, condition: float, publish_joint: bool) -> None:
        self.flags = finalize(flags)
        self.mask = mask
        self.newest_s = newest_s
        self.oldest_s = oldest_s
        self.wrench = wrench
        self.condition = condition
        self.publish_joint = publish_joint

    def pack(self, publish_ns: int) -> tuple[bytes | None, bytes | None, bytes | None]:
        """(joint state, wrench, τ̂ext) messages of the last step in the wire format; None where not produced."""
        wrench = self.pack_wrench(publish_ns)
        joint, tau = self.pack_rest(publish_ns)
        return joint, wrench, tau

    def pack_wrench(self, publish_ns: int) -> bytes | None:
        """The wrench message of the last step (None where not produced): packed first, so the
        daemon can put it before anything else is built (the haptic loop waits for it)."""
        wrench = self.wrench
        if wrench is None:
            return None
        age_ms = (publish_ns * 1e-9 - self.oldest_s) * 1e3
        w = bytes(self.wrench_enc.pack(self.flags, self.mask, int(self.newest_s * 1e9), publish_ns, wrench, self.condition, age_ms))
        self.last_wrench[:] = wrench
        self.last_condition = self.condition
        return w

    def pack_rest(self, publish_ns: int) -> tuple[bytes | None, bytes | None]:
        """(joint state, τ̂ext) of the last step, after :meth:`pack_wrench` with the same ``publish_ns``."""
        flags, mask = self.flags, self.mask
        sample_ns = int(self.newest_s * 1e9)
        dt_s = self.dt_s
        b = self.builder
        joint = bytes(self.joint_enc.pack(flags, mask, sample_ns, publish_ns, dt_s, b.q_rad, b.dq_rad_s, b.tau_m_nm)) if self.publish_joint else None
        if self.wrench is None:
            return joint, None
        tau_src = self.stage.tau_ext_nm if self.stage is not None and flags & VALID_BIT else self._tau_zero
        tau = bytes(self.tau_enc.pack(flags, mask, sample_ns, publish_ns, dt_s, tau_src))
        return joint, tau
