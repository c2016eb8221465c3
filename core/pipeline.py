"""One cycle's computation, from the decoded frames to the packed messages.

Shared by the daemon (which drains the bus, then calls :meth:`Pipeline.step`)
and by ``proprio replay`` (which feeds recorded frames to the same ingest, then
calls the same method with the recorded cycle inputs), so a replay runs exactly
the code that ran live.  Nothing here logs, raises or allocates beyond the final
``bytes`` of each message; faults become flags.
"""

from __future__ import annotations

import numpy as np

from proprio.core.tare import TareControl
from proprio.core.wire import FRAME_WORLD_ALIGNED, JointEncoder, WrenchEncoder, wrench_frame_id
from proprio.drivers.ingest import FrameIngest
from proprio.estimator.contact import ContactDetector
from proprio.estimator.joint_state import JointStateBuilder
from proprio.estimator.numeric import all_finite
from proprio.estimator.quality import (
    BUS_FAULT_BIT,
    ILL_CONDITIONED_BIT,
    LATE_BIT,
    NO_DATA_BIT,
    NUMERIC_FAULT_BIT,
    SENSOR_FAULT_BIT,
    STALE_JOINT_BIT,
    VALID_BIT,
    WARMING_UP_BIT,
    finalize,
)
from proprio.estimator.stage import EstimationStage

FUTURE_TOLERANCE_S = 1.0  # a frame stamped further ahead of the cycle's clock than this has a broken timestamp
# the reasons an output sample is not valid, counted per sample (status "samples")
INVALID_REASONS = (
    ("no_data", NO_DATA_BIT),
    ("stale_joint", STALE_JOINT_BIT),
    ("bus_fault", BUS_FAULT_BIT),
    ("sensor_fault", SENSOR_FAULT_BIT),
    ("numeric_fault", NUMERIC_FAULT_BIT),
    ("ill_conditioned", ILL_CONDITIONED_BIT),
    ("warming_up", WARMING_UP_BIT),
)


class SampleCounts:
    """How often the output was not valid, and why: plain ints, one branch per valid sample.

    ``invalid``: samples not flagged valid; ``by_reason``: per flag (a sample may have several);
    ``invalid_episodes``: runs of invalid samples; ``stale_episodes``: runs with a stale joint;
    ``estimator_restarts``: the estimator restarted from the current state after a stale joint or
    bus fault (each one warms up again)."""

    __slots__ = ("samples", "invalid", "by_reason", "invalid_episodes", "stale_episodes", "estimator_restarts", "_was_invalid", "_was_stale")

    def __init__(self) -> None:
        self.samples = 0
        self.invalid = 0
        self.by_reason = [0] * len(INVALID_REASONS)
        self.invalid_episodes = 0
        self.stale_episodes = 0
        self.estimator_restarts = 0
        self._was_invalid = False
        self._was_stale = False

    def count(self, flags: int) -> None:
        self.samples += 1
        if flags & VALID_BIT:
            self._was_invalid = self._was_stale = False
            return
        self.invalid += 1
        if not self._was_invalid:
            self.invalid_episodes += 1
            self._was_invalid = True
        stale = bool(flags & STALE_JOINT_BIT)
        if stale and not self._was_stale:
            self.stale_episodes += 1
        self._was_stale = stale
        by = self.by_reason
        for k, (_, bit) in enumerate(INVALID_REASONS):
            if flags & bit:
                by[k] += 1

    def as_dict(self) -> dict[str, object]:
        return {
            "samples": self.samples,
            "invalid": self.invalid,
            "invalid_by_reason": {name: n for (name, _), n in zip(INVALID_REASONS, self.by_reason)},
            "invalid_episodes": self.invalid_episodes,
            "stale_episodes": self.stale_episodes,
            "estimator_restarts": self.estimator_restarts,
        }


class Pipeline:
    """:param stage: the estimator stage, or None when it runs in ``proprio estimate``
    (then only joint state is produced).
    :param stale_after_s: a joint whose newest frame is older than this is stale.
    :param error_hold_s: outputs carry BUS_FAULT this long after the ingest counted a CAN error frame
        (measured on the cycle's clock, so a replay reproduces it)."""

    def __init__(
        self,
        ingest: FrameIngest,
        builder: JointStateBuilder,
        stage: EstimationStage | None,
        tare: TareControl,
        stale_after_s: float,
        error_hold_s: float = 0.0,
        refill_frames: int = 0,
        sensor_period_s: float = 0.0,
        wrench_layout: int = 2,
    ) -> None:
        """:param refill_frames: after a gap in a joint's frames, the estimate stays invalid
            (``warming_up``) until every joint has this many new frames (the velocity filter's
            window: its history is on the sensor grid again), then the estimator restarts;
            0 turns the check off.
        :param sensor_period_s: a joint without a rolling counter has a gap when its newest frame
            comes more than 1.5 periods after the previous one per frame received; 0: by counters only."""
        self.ingest = ingest
        self.refill_frames = int(refill_frames)
        self.sensor_period_s = float(sensor_period_s)
        self._lost_seen = 0
        self._gap_frames: np.ndarray | None = None  # each joint's frame count at the last gap, while refilling
        self._last_frames = ingest.store.frames.copy()
        self._last_rx = ingest.store.rx_time_s.copy()
        self._last_counter = ingest.store.counter.copy()
        modulo = {s.joint_index: s.counter_modulo for s in ingest.specs if s.has_counter}
        self._modulo = [modulo.get(j, 0) for j in range(ingest.store.n)]
        self.frames_filled = 0  # lost frames whose positions were interpolated into the history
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
        self.wrench_enc = WrenchEncoder(
            wrench_frame_id(stage.frame.target) if stage is not None and stage.frame is not None else FRAME_WORLD_ALIGNED, wrench_layout
        )
        self._std_unknown = np.full(6, np.inf)  # σ of a sample that is not an estimate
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
        self.wrench_std: np.ndarray = self._std_unknown
        self.condition = float("inf")
        self.publish_joint = False
        self.tare_applied = 0
        self.last_wrench = np.zeros(6)
        self.last_wrench_std = np.full(6, np.inf)
        self.last_condition = float("inf")
        self.counts = SampleCounts()
        self._started = False  # the estimator has run once (a reset after that is a restart)
        # estimator.contact (core.build sets it): its events are the last step's only, cleared at
        # each step's start; the daemon runs detect_contact after the wrench is out, then
        # publishes and records them
        self.contact: ContactDetector | None = None

    def step(self, now_s: float, dt_s: float, late: bool, bus_fault: bool) -> None:
        """Compute this cycle's outputs from the store (frames already handled by the ingest).

        :param now_s: wall time of the cycle (s since the epoch), for the staleness test.
        :param dt_s: time since the previous cycle (s), the estimator's integration step.
        :param late: the previous cycle overran.  :param bus_fault: the bus is faulty or closed."""
        self.dt_s = dt_s
        contact = self.contact
        if contact is not None and contact.events:
            contact.events.clear()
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
        if self.refill_frames:
            self._gap()  # before the velocity filter reads the history: a short gap is filled in it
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
        if self.refill_frames:
            gf = self._gap_frames
            if gf is not None:
                # off the grid the velocity filter assumes: a differentiated jump would be
                # published as a force; wait until the window has refilled, then restart
                self.needs_reset = True
                if int((store.frames - gf).min()) < self.refill_frames:
                    self._out(flags | WARMING_UP_BIT, mask, newest, oldest, self._zeros, stage.condition, True)
                    return
                self._gap_frames = None
        if flags & (STALE_JOINT_BIT | BUS_FAULT_BIT):
            self.needs_reset = True  # do not integrate frozen data; restart (with warm-up) when fresh
            self._out(flags | WARMING_UP_BIT, mask, newest, oldest, self._zeros, stage.condition, True)
            return
        if self.needs_reset:
            stage.reset(b.q_rad, b.dq_rad_s)
            if contact is not None:
                contact.release_all(newest)
            self.needs_reset = False
            if self._started:
                self.counts.estimator_restarts += 1
            self._started = True
        tare = self.tare
        if tare.request:
            self.tare_applied = tare.request
            tare.apply()
        flags |= stage.step(b.q_rad, b.dq_rad_s, b.tau_m_nm, dt_s)
        if tare.applying:
            tare.poll_done()

        self._out(flags, mask, newest, oldest, stage.wrench_out, stage.condition, True, stage.wrench_std_out)

    def _gap(self) -> bool:
        """Whether a joint's frames have a gap since the last cycle that the history cannot be
        repaired for: a rolling-counter jump (the ingest's ``frames_lost``) that
        :meth:`_fill_lost` cannot fill, or for a joint without a counter its newest frame more
        than 1.5 sensor periods per frame after the previous newest.  Sets :attr:`_gap_frames`
        on a gap.  Runs every cycle (three copies of n numbers: the last counters, counts, times)."""
        st = self.ingest.store
        lost = self.ingest.counters.frames_lost
        gap = False
        if lost != self._lost_seen:
            self._lost_seen = lost
            gap = not self._fill_lost()
        if self.sensor_period_s > 0.0 and int(st.counter.min()) < 0:  # a joint without counters: by time
            got = st.frames - self._last_frames
            late = (got > 0) & (st.counter < 0) & (self._last_frames > 0) & (st.rx_time_s - self._last_rx > (got + 0.5) * self.sensor_period_s)
            gap = gap or bool(late.any())
        self._last_counter[:] = st.counter
        self._last_frames[:] = st.frames
        self._last_rx[:] = st.rx_time_s
        if gap:
            self._gap_frames = st.frames.copy()
        return gap

    def _fill_lost(self) -> bool:
        """After a rolling-counter jump: for each joint that lost m frames and got one since the
        last cycle, put m positions interpolated linearly between its previous and its new
        sample into the history (at 1 kHz the arm's motion is smooth on that scale: the
        velocity filter's grid is whole again).  False where that cannot be known (several
        frames this cycle, a gap longer than the filter's window): a gap to wait out."""
        store = self.ingest.store
        frames, counter, hist = store.frames, store.counter, store.position_history
        ok = True
        for j, modulo in enumerate(self._modulo):
            got = int(frames[j] - self._last_frames[j])
            if not modulo or got <= 0 or self._last_counter[j] < 0:
                continue
            missing = (int(counter[j]) - int(self._last_counter[j])) % modulo - got
            if missing <= 0:
                continue
            recent = self.sensor_period_s <= 0.0 or store.rx_time_s[j] - self._last_rx[j] <= (missing + 1.5) * self.sensor_period_s
            if got != 1 or missing >= self.refill_frames or missing + 2 > hist.shape[1] or not recent:
                ok = False  # a longer silence (the counter wrapped, perhaps): wait for a clean window
                continue
            h = hist[j]
            new, prev = float(h[-1]), float(h[-2])
            h[: -1 - missing] = h[missing:-1]  # the oldest `missing` samples drop out (numpy copies an overlap)
            h[-1 - missing : -1] = prev + (new - prev) * np.arange(1, missing + 1) / (missing + 1)
            self.frames_filled += missing
        return ok

    def _out(
        self,
        flags: int,
        mask: int,
        newest_s: float,
        oldest_s: float,
        wrench: np.ndarray | None,
        condition: float,
        publish_joint: bool,
        wrench_std: np.ndarray | None = None,
    ) -> None:
        """The step's outputs; ``wrench_std``: σ per axis of an estimate (None: +inf, not one)."""
        self.flags = flags = finalize(flags)
        self.counts.count(flags)
        self.mask = mask
        self.newest_s = newest_s
        self.oldest_s = oldest_s
        self.wrench = wrench
        self.wrench_std = wrench_std if wrench_std is not None and flags & VALID_BIT else self._std_unknown
        self.condition = condition
        self.publish_joint = publish_joint

    def detect_contact(self) -> int:
        """The contact detector on the last step's estimate, if it was valid; returns how many
        events it added to ``contact.events``.  Apart from :meth:`step` so that the daemon runs it
        after the wrench is out: a joint entering contact isolates the link (1–2 ms)."""
        contact, stage = self.contact, self.stage
        if contact is None or stage is None or not self.flags & VALID_BIT:
            return 0
        return contact.update(self.newest_s, self.builder.q_rad, stage.tau_ext_nm, stage.wrench)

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
        w = bytes(self.wrench_enc.pack(self.flags, self.mask, int(self.newest_s * 1e9), publish_ns, wrench, self.condition, age_ms, self.wrench_std))
        self.last_wrench[:] = wrench
        self.last_wrench_std[:] = self.wrench_std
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
