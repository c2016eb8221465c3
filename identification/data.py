"""Identification data: joint positions and measured joint torques over time, from
recordings (MCAP ``/joint_state``), python-can logs (decoded by the same drivers
and actuator models as the daemon), CSV files, or the offline simulator; and the
offline preparation (zero-phase filtering, differentiation).

CSV columns (a header row, comma-separated, one row per sample, uniform rate):
``t_s``, then ``q_<joint>`` (rad) and ``tau_<joint>`` (N·m, the measured actuator
torque) for every configured joint, e.g. ``t_s,q_j1,q_j2,tau_j1,tau_j2``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.signal
from numpy.typing import NDArray

from proprio.core.config.schema import Config


@dataclass
class JointData:
    t_s: NDArray[np.float64]  # (N,)
    q_rad: NDArray[np.float64]  # (N, n)
    tau_nm: NDArray[np.float64]  # (N, n) measured actuator torque
    source: str = ""

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass
class Prepared:
    """Filtered samples ready for the regressor (decimated)."""

    q: NDArray[np.float64]
    dq: NDArray[np.float64]
    ddq: NDArray[np.float64]
    tau: NDArray[np.float64]
    t_s: NDArray[np.float64]
    coulomb: NDArray[np.float64] | None = None  # tanh(q̇/v_s) filtered like τ (see prepare)


def from_mcap(paths: Sequence[str | Path], joint_names: Sequence[str]) -> JointData:
    """``/joint_state`` of a recording (valid samples only), in the config's joint order."""
    from proprio.recording import schemas
    from proprio.recording.reader import RecordingFile, recording_files

    t, q, tau = [], [], []
    for f in recording_files(paths):
        for m in RecordingFile(f).messages([schemas.JOINT_STATE]):
            d = m.data
            if not d.get("valid", True):
                continue
            idx = [d["name"].index(n) for n in joint_names]
            st = d["header"]["stamp"]
            t.append(st["sec"] + st["nsec"] * 1e-9)
            q.append([d["position"][i] for i in idx])
            tau.append([d["effort"][i] for i in idx])
    if not t:
        raise ValueError(f"{[str(p) for p in paths]}: no valid /joint_state messages")
    return JointData(np.array(t), np.array(q), np.array(tau), source=", ".join(map(str, paths)))


# receive-time jitter (in sensor periods) allowed when deciding that a rolling counter wrapped
# during an outage: a real bus's is well under a period; a sensor that stalls (the simulator on
# a starved machine: 8–13 ms seen) is not mistaken for lost frames unless it stalls longer than
# (modulo − this) periods
_RX_JITTER_PERIODS = 2.0
# a gap long enough to hold a wrap is taken as whole lost moduli only if the receive times say
# so to within this (periods): a sensor on time after an outage does; one that stalled about
# a modulo's worth (the simulator on a loaded host: 14+ ms at 1 kHz) does not, and its gap is
# ambiguous — the samples before and after it go into separate stretches (CUT_S apart on the
# time axis, so prepare_segments cuts there) rather than onto a guessed time axis
_WRAP_MATCH_PERIODS = 0.5
# the step put on the time axis at such a cut (s): it works as a cut only while it is longer
# than any gap prepare_segments joins over (its max_gap_s, 0.05 s by default; a test holds it)
CUT_S = 1.0


def from_frames(frames: Iterable[Any], cfg: Config, source: str) -> JointData:
    """Joint samples from CAN frames on the *sensor's* clock: one sample per tick of the last
    configured joint's frame, at t = k·``can.sensor_period_ms`` with k advanced by its rolling
    counter (lost frames leave gaps), so the bus's receive-time jitter does not enter the
    derivatives; the receive times only tell how many times the counter wrapped in an
    outage (a gap of (c + m·modulo) frames, m from the receive times with
    ``_RX_JITTER_PERIODS`` of tolerance), and where they do not match m wraps to within
    ``_WRAP_MATCH_PERIODS`` the data is cut there (``CUT_S`` on the time axis): a stall and an
    outage cannot be told apart.  Without a counter signal the receive timestamps are used.

    A tick in which some other joint sent no new frame (lost on the bus, or in a recording the
    recorder dropped a cycle's frames: a tick's frames may straddle two cycles) gives no sample:
    its stale position would enter the derivatives as a jump.  The time axis still advances."""
    from proprio.core import build

    ingest = build.build_ingest(cfg)
    builder = build.build_joint_state_builder(cfg)
    store = ingest.store
    last = len(cfg.joints) - 1
    last_id = ingest.specs[last].codec.frame_id
    has_counter = ingest.specs[last].has_counter
    modulo = ingest.specs[last].counter_modulo
    period = cfg.can.sensor_period_ms * 1e-3
    t, q, tau = [], [], []
    k = 0
    prev_ctr = -1
    prev_ts = None
    at_last_sample = np.zeros_like(store.frames)  # every joint's frame count when the last tick was taken
    for msg in frames:
        before = int(store.frames[last])
        ingest.handle(msg)
        if msg.arbitration_id != last_id or int(store.frames[last]) == before:
            continue
        complete = bool((store.frames > at_last_sample).all())
        at_last_sample[:] = store.frames
        ts = float(msg.timestamp)
        if has_counter:
            ctr = int(store.counter[last])
            gap = 1 if prev_ctr < 0 else max((ctr - prev_ctr) % modulo, 1)
            if prev_ts is not None:  # the counter wrapped (a whole modulo of frames lost) only if the receive times prove it
                wraps = max(0, int((ts - prev_ts - gap * period + _RX_JITTER_PERIODS * period) // (modulo * period)))
                if wraps:
                    gap += modulo * wraps
                    if abs(ts - prev_ts - gap * period) > _WRAP_MATCH_PERIODS * period:
                        gap += int(math.ceil(CUT_S / period))  # ambiguous: a stall or lost moduli; cut here
            k += gap
            prev_ctr, prev_ts = ctr, ts
            now = k * period
        else:
            now = ts
        if not complete:
            continue
        builder.update(store.position_history, store.p_a_pa, store.p_b_pa, store.current_a)
        t.append(now)
        q.append(builder.q_rad.copy())
        tau.append(builder.tau_m_nm.copy())
    if not t:
        raise ValueError(f"{source}: no complete set of joint frames")
    return JointData(np.array(t), np.array(q), np.array(tau), source=source)


def from_mcap_frames(paths: Sequence[str | Path], cfg: Config) -> JointData | None:
    """:func:`from_frames` over a recording's ``/can/frames`` (None if it has none)."""
    from proprio.recording import schemas
    from proprio.recording.reader import RecordingFile, recording_files

    def frames() -> Iterator[Any]:
        for f in recording_files(paths):
            for m in RecordingFile(f).messages([schemas.CAN_FRAMES]):
                for fr in m.data["frames"]:
                    yield schemas.frame_from_json(fr)

    it = frames()
    first = next(it, None)
    if first is None:
        return None
    import itertools

    return from_frames(itertools.chain([first], it), cfg, ", ".join(map(str, paths)))


def from_csv(path: str | Path, joint_names: Sequence[str]) -> JointData:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ValueError(f"{path}: empty")
    header = [h.strip() for h in rows[0]]
    need = ["t_s"] + [f"q_{n}" for n in joint_names] + [f"tau_{n}" for n in joint_names]
    missing = [c for c in need if c not in header]
    if missing:
        raise ValueError(f"{path}: missing columns {missing} (expected {need})")
    col = {h: i for i, h in enumerate(header)}
    try:
        data = np.array([[float(r[col[c]]) for c in need] for r in rows[1:] if r], dtype=float)
    except (ValueError, IndexError) as e:
        raise ValueError(f"{path}: not numeric: {e}") from None
    n = len(joint_names)
    return JointData(data[:, 0], data[:, 1 : 1 + n], data[:, 1 + n :], source=str(path))


def write_csv(path: str | Path, data: JointData, joint_names: Sequence[str]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s"] + [f"q_{n}" for n in joint_names] + [f"tau_{n}" for n in joint_names])
        for k in range(len(data)):
            w.writerow([repr(float(data.t_s[k]))] + [repr(float(x)) for x in data.q_rad[k]] + [repr(float(x)) for x in data.tau_nm[k]])


def prepare(
    data: JointData, cutoff_hz: float = 10.0, decimate_to_hz: float = 100.0, trim_s: float = 0.5, smooth_velocity_rad_s: NDArray[np.float64] | None = None
) -> Prepared:
    """Zero-phase low-pass (4th-order Butterworth, forward-backward) of q and τ, q̇ and q̈ by
    central differences of the filtered q, edges trimmed, decimated.  Offline only.

    With ``smooth_velocity_rad_s``, the Coulomb column tanh(q̇/v_s) is computed from a
    lightly filtered q̇ (5 × the cutoff) and then low-passed with the same filter as τ
    ("parallel filtering"): filtering τ smooths its friction steps at velocity
    reversals, and the regressor must see the same smoothing or Fc and Fv come out
    biased (measured: up to 21 % on a 3-joint arm at a 10 Hz cutoff, < 2 % with it)."""
    t = data.t_s
    if len(t) < 50:
        raise ValueError(f"{data.source}: too few samples ({len(t)})")
    dt = float(np.median(np.diff(t)))
    fs = 1.0 / dt
    b, a = scipy.signal.butter(4, min(cutoff_hz / (fs / 2.0), 0.99))
    q = scipy.signal.filtfilt(b, a, data.q_rad, axis=0)
    tau = scipy.signal.filtfilt(b, a, data.tau_nm, axis=0)
    dq = np.gradient(q, dt, axis=0)
    ddq = np.gradient(dq, dt, axis=0)
    k0 = int(trim_s / dt)
    step = max(1, int(round(fs / decimate_to_hz)))
    sl = slice(k0, len(t) - k0, step)
    coulomb = None
    if smooth_velocity_rad_s is not None:
        bf, af = scipy.signal.butter(4, min(5.0 * cutoff_hz / (fs / 2.0), 0.99))
        dq_fast = np.gradient(scipy.signal.filtfilt(bf, af, data.q_rad, axis=0), dt, axis=0)
        coulomb = scipy.signal.filtfilt(b, a, np.tanh(dq_fast / np.asarray(smooth_velocity_rad_s, dtype=float)), axis=0)[sl]
    return Prepared(q[sl], dq[sl], ddq[sl], tau[sl], t[sl], coulomb)


def prepare_segments(data: JointData, min_segment_s: float = 3.0, max_gap_s: float = 0.05, **kw: Any) -> Prepared:
    """:func:`prepare` for data sampled live: repeated stamps dropped, each stretch without a
    gap over ``max_gap_s`` (e.g. samples dropped as invalid) resampled onto a uniform grid
    at the median period (linear interpolation), prepared on its own, and the results
    joined; stretches shorter than ``min_segment_s`` are skipped."""
    t_all, idx = np.unique(data.t_s, return_index=True)
    if len(t_all) < 2:
        raise ValueError(f"{data.source}: too few samples ({len(t_all)})")
    q_all, tau_all = data.q_rad[idx], data.tau_nm[idx]
    dt = float(np.median(np.diff(t_all)))
    cuts = np.nonzero(np.diff(t_all) > max(max_gap_s, 3.0 * dt))[0] + 1
    parts = []
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(t_all)]):
        t = t_all[a:b]
        if t[-1] - t[0] < min_segment_s:
            continue
        grid = np.arange(t[0], t[-1], dt)
        q = np.column_stack([np.interp(grid, t, q_all[a:b, j]) for j in range(q_all.shape[1])])
        tau = np.column_stack([np.interp(grid, t, tau_all[a:b, j]) for j in range(tau_all.shape[1])])
        parts.append(prepare(JointData(grid, q, tau, data.source), **kw))
    if not parts:
        raise ValueError(f"{data.source}: no stretch of {min_segment_s:g} s without a gap over {max_gap_s:g} s")
    coulomb = None if parts[0].coulomb is None else np.concatenate([p.coulomb for p in parts if p.coulomb is not None])

    def joined(name: str) -> NDArray[np.float64]:
        return np.concatenate([getattr(p, name) for p in parts])

    return Prepared(joined("q"), joined("dq"), joined("ddq"), joined("tau"), joined("t_s"), coulomb)
