"""Closed simulation without a bus or real time, deterministic for a given seed.

``record`` plays the simulated arm and passes its frames through the same decoder
and joint-state builder as the daemon, in lockstep on simulated time, keeping what
an estimator sees (q, q̇, τm per cycle) beside the ground truth.  ``replay`` runs
an estimation stage over such a recording.  Estimators only observe the arm, so
one recording serves every estimator and model condition of a benchmark.
``run_closed`` is the two together.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np
from numpy.typing import NDArray

from proprio.core import build
from proprio.core.config.schema import Config
from proprio.estimator.quality import Flags, finalize
from proprio.estimator.stage import EstimationStage
from proprio.simulator.field import bus_active, stream
from proprio.simulator.plants import Arm, make_arm


@dataclass
class Recording:
    """One row per control cycle.  Times in s; wrenches (N, N·m) on the tool at the tip, world axes."""

    dt_s: float
    t_s: NDArray[np.float64]
    q_rad: NDArray[np.float64]  # (N, n) as decoded (quantized)
    dq_rad_s: NDArray[np.float64]  # (N, n) from the causal SG differentiator
    tau_m_nm: NDArray[np.float64]  # (N, n) from the actuator models (pressure noise included)
    wrench_true: NDArray[np.float64]  # (N, 6)
    tau_ext_true: NDArray[np.float64]  # (N, n)
    tau_friction_true: NDArray[np.float64]  # (N, n) the plant's actual friction torque
    q_true: NDArray[np.float64]
    dq_true: NDArray[np.float64]
    in_contact: NDArray[np.bool_]
    saturated: NDArray[np.bool_] | None = None  # the plant clipped a joint's torque at its effort limit
    frames_dropped: NDArray[np.int64] | None = None  # per joint: frames the bus lost (field errors' frame_loss)
    ingest_counters: dict[str, int] | None = None  # the decoder's counters at the end (frames_lost, counter_jumps, ...)


@dataclass
class ClosedRun:
    """A recording's truth beside an estimator's output."""

    t_s: NDArray[np.float64]
    wrench_true: NDArray[np.float64]
    wrench_est: NDArray[np.float64]
    tau_ext_true: NDArray[np.float64]
    tau_ext_est: NDArray[np.float64]
    flags: NDArray[np.int64]
    in_contact: NDArray[np.bool_]
    dq_rad_s: NDArray[np.float64]
    cpu_ns_per_step: float = 0.0
    wrench_std: NDArray[np.float64] | None = None  # (N, 6) the stage's σ per axis (+inf: unknown)

    @property
    def valid(self) -> NDArray[np.bool_]:
        return (self.flags & int(Flags.VALID)) != 0


Hook = Callable[[int, float, Arm], None]


class SensorPath:
    """The simulated arm's frames through the daemon's decoder and joint-state builder, on
    simulated time: what an estimator sees of the arm (``builder.q_rad``, ``dq_rad_s``,
    ``tau_m_nm``), one ``feed`` per control cycle."""

    def __init__(self, cfg: Config, arm: Arm) -> None:
        self.ingest = build.build_ingest(cfg)
        self.builder = build.build_joint_state_builder(cfg)
        self._msgs = [can.Message(arbitration_id=c.frame_id, is_extended_id=c.is_extended, data=bytes(c.length)) for c in arm.codecs]

    def feed(self, frames: list[tuple[int, bytes]], t_s: float) -> None:
        """Decode one period's frames (bus time ``t_s``) and update the joint state."""
        ingest = self.ingest
        for msg, (_fid, data) in zip(self._msgs, frames):
            msg.data = bytearray(data)
            msg.dlc = len(data)
            msg.timestamp = t_s
            ingest.handle(msg)
        st = ingest.store
        self.builder.update(st.position_history, st.p_a_pa, st.p_b_pa, st.current_a)

    def feed_arrived(self, arrived: list[tuple[int, bytes, float]]) -> None:
        """Decode the frames that reached the decoder this cycle, (joint index, data, receive time)
        each, in arrival order (any number per joint: none when late or lost, two after a late
        one), and update the joint state, as the daemon's drain does."""
        ingest = self.ingest
        for i, data, t_rx in arrived:
            msg = self._msgs[i]
            msg.data = bytearray(data)
            msg.dlc = len(data)
            msg.timestamp = t_rx
            ingest.handle(msg)
        st = ingest.store
        self.builder.update(st.position_history, st.p_a_pa, st.p_b_pa, st.current_a)


def _arrival(e: tuple[float, int, bytes]) -> float:
    return e[0]


class SimulatedBus:
    """The bus between the arm's sensors and the decoder (``simulator.field_errors``): a frame
    sampled at t reaches the decoder at t + latency + U(0, jitter), a joint's frames in order
    (one node's frames queue: a late frame delays the next), and a share ``frame_loss`` is lost.
    ``arrived(t)`` gives what has arrived by the cycle at t."""

    def __init__(self, cfg: Config, n_frames: int) -> None:
        fe = cfg.simulator.field_errors
        self.latency_s = fe.can_latency_ms * 1e-3
        self.jitter_s = fe.can_jitter_ms * 1e-3
        self.loss = float(fe.frame_loss)
        self.rng = stream(cfg, "bus")
        self.dropped = np.zeros(n_frames, dtype=np.int64)
        self._last = [-np.inf] * n_frames
        self._queue: deque[tuple[float, int, bytes]] = deque()  # (arrival, joint, data), arrival order
        self._u = np.zeros(2 * n_frames)
        self.n = n_frames

    def send(self, frames: list[tuple[int, bytes]], t_s: float) -> None:
        self.rng.random(out=self._u)
        u = self._u.tolist()
        n = self.n
        pending = []
        for i, (_fid, data) in enumerate(frames):
            if u[i] < self.loss:
                self.dropped[i] += 1
                continue
            t = max(t_s + self.latency_s + self.jitter_s * u[n + i], self._last[i])
            self._last[i] = t
            pending.append((t, i, data))
        if pending:
            pending.sort(key=_arrival)
            q = self._queue
            in_order = not q or min(p[0] for p in pending) >= q[-1][0]
            q.extend(pending)
            if not in_order:  # keep the queue in arrival order (a few frames in flight; a stable sort keeps each joint's order)
                self._queue = deque(sorted(q, key=_arrival))

    def arrived(self, t_s: float) -> list[tuple[int, bytes, float]]:
        q = self._queue
        out = []
        while q and q[0][0] <= t_s:
            t, i, data = q.popleft()
            out.append((i, data, t))
        return out


def record(cfg: Config, duration_s: float, arm: Arm | None = None, before_tick: Hook | None = None) -> Recording:
    """Play the arm for ``duration_s`` at the gateway rate (needs frame rate == gateway rate).

    ``before_tick(k, t_s, arm)`` may change the plant (e.g. attach a payload)."""
    arm = arm or make_arm(cfg)
    sensors = SensorPath(cfg, arm)
    builder = sensors.builder
    dt = 1.0 / cfg.gateway.rate_hz
    if abs(arm.frame_period_s - dt) > 1e-12:
        raise ValueError("offline runs need simulator.frame_rate_hz == gateway.rate_hz")
    steps = int(round(duration_s / dt))
    n = len(cfg.joints)

    def z(*shape: int) -> NDArray[np.float64]:
        return np.zeros((steps, *shape))

    rec = Recording(dt, np.zeros(steps), z(n), z(n), z(n), z(6), z(n), z(n), z(n), z(n), np.zeros(steps, dtype=bool))
    rec.saturated = saturated = np.zeros(steps, dtype=bool)
    bus = SimulatedBus(cfg, len(arm.codecs)) if bus_active(cfg.simulator.field_errors) else None
    for k in range(steps):
        if before_tick is not None:
            before_tick(k, arm.t_s, arm)
        frames, truth = arm.tick()
        if bus is None:
            sensors.feed(frames, truth.t_s)
        else:  # the cycle at the tick instant decodes what the bus has delivered by then
            bus.send(frames, truth.t_s)
            sensors.feed_arrived(bus.arrived(truth.t_s))
        rec.t_s[k] = truth.t_s
        rec.q_rad[k] = builder.q_rad
        rec.dq_rad_s[k] = builder.dq_rad_s
        rec.tau_m_nm[k] = builder.tau_m_nm
        rec.wrench_true[k] = truth.wrench_env
        rec.tau_ext_true[k] = truth.tau_ext_nm
        rec.tau_friction_true[k] = truth.tau_friction_nm
        rec.q_true[k] = truth.q_rad
        rec.dq_true[k] = truth.dq_rad_s
        rec.in_contact[k] = truth.in_contact
        saturated[k] = truth.saturated
    rec.frames_dropped = bus.dropped.copy() if bus is not None else np.zeros(len(arm.codecs), dtype=np.int64)
    rec.ingest_counters = sensors.ingest.counters.as_dict()
    return rec


def replay(stage: EstimationStage, rec: Recording, on_step: Callable[[int, EstimationStage], None] | None = None) -> ClosedRun:
    """Run ``stage`` over a recording; ``on_step(k, stage)`` runs before step k (e.g. to tare)."""
    steps, n = rec.q_rad.shape
    out = ClosedRun(
        rec.t_s, rec.wrench_true, np.zeros((steps, 6)), rec.tau_ext_true, np.zeros((steps, n)), np.zeros(steps, dtype=np.int64), rec.in_contact, rec.dq_rad_s
    )
    out.wrench_std = np.zeros((steps, 6))
    stage.reset(rec.q_rad[0], rec.dq_rad_s[0])
    dt = rec.dt_s
    cpu_ns = 0
    for k in range(steps):
        if on_step is not None:
            on_step(k, stage)
        t0 = time.perf_counter_ns()
        flags = stage.step(rec.q_rad[k], rec.dq_rad_s[k], rec.tau_m_nm[k], dt)
        cpu_ns += time.perf_counter_ns() - t0
        out.flags[k] = finalize(flags)
        out.wrench_est[k] = stage.wrench
        out.tau_ext_est[k] = stage.tau_ext_nm
        out.wrench_std[k] = stage.wrench_std
    out.cpu_ns_per_step = cpu_ns / max(steps, 1)
    return out


def run_closed(cfg: Config, duration_s: float, stage: EstimationStage | None = None, arm: Arm | None = None) -> ClosedRun:
    """Simulate and estimate together (the estimator does not act on the arm)."""
    return replay(stage or build.build_stage(cfg), record(cfg, duration_s, arm))
