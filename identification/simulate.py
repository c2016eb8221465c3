"""Identification runs on the simulator (offline, deterministic): the arm tracks a joint
reference (no wall), and its sensors go through the same DBC decoding and actuator
models as on the bus, so the data is what the gateway would see.

Friction sweeps (as in the seed): one joint at a time moves at constant velocity
across its range, forth and back, at several speeds, the others held.  At the same
position, (τ(+v) − τ(−v))/2 cancels gravity and leaves the friction at speed v;
a line through those points per joint gives Coulomb and viscous friction.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from proprio.core.config import Config, parse_config, set_dotted, to_plain
from proprio.identification.data import JointData
from proprio.identification.excitation import FourierTrajectory, Limits
from proprio.simulator.offline import record
from proprio.simulator.plants import make_arm


def without_wall(cfg: Config, seed: int | None = None) -> Config:
    plain = to_plain(cfg)
    set_dotted(plain, "simulator.wall.enabled", False)
    if seed is not None:
        set_dotted(plain, "simulator.seed", seed)
    plain.pop("source", None)
    return parse_config(plain, cfg.source.parent if cfg.source else Path("."))


def play(cfg: Config, reference: object, duration_s: float, q0: NDArray[np.float64], dq0: NDArray[np.float64], label: str) -> JointData:
    arm = make_arm(cfg)
    arm.set_state(q0, dq0)
    arm.joint_reference = reference  # type: ignore[assignment]
    rec = record(cfg, duration_s, arm)
    return JointData(rec.t_s.copy(), rec.q_rad.copy(), rec.tau_m_nm.copy(), source=label)


def excitation_run(cfg: Config, tr: FourierTrajectory, periods: float = 1.0, seed: int = 0) -> JointData:
    """The arm playing ``tr`` for ``periods`` periods (wall off)."""
    c = without_wall(cfg, seed)
    q0, dq0, _ = tr.sample(0.0)
    return play(c, tr.sample, periods * tr.period_s, q0, dq0, f"simulated excitation ({periods:g} × {tr.period_s:g} s)")


@dataclass(frozen=True)
class SweepSegment:
    joint: int
    velocity_rad_s: float  # signed
    t0_s: float
    t1_s: float  # the constant-velocity part


class SweepReference:
    """Joint ``joint`` sweeps [lo, hi] at each speed, forth and back; the others hold ``hold``."""

    def __init__(self, joint: int, hold: NDArray[np.float64], lo: float, hi: float, speeds: Sequence[float], accel: float) -> None:
        self.j, self.hold, self.lo, self.hi, self.accel = joint, np.asarray(hold, dtype=float), lo, hi, accel
        self.legs: list[tuple[float, float, float, float]] = []  # (t_start, q_start, v, duration)
        self.segments: list[SweepSegment] = []
        t = 0.5  # settle at lo
        for v in speeds:
            for sign, q_start in ((1.0, lo), (-1.0, hi)):
                ramp = v / accel
                dur = (hi - lo) / v + ramp  # trapezoid: accelerate, cruise, decelerate
                self.legs.append((t, q_start, sign * v, dur))
                self.segments.append(SweepSegment(joint, sign * v, t + ramp, t + dur - ramp))
                t += dur + 0.3
        self.duration_s = t

    def __call__(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        q = self.hold.copy()
        dq = np.zeros_like(q)
        ddq = np.zeros_like(q)
        pos = self.lo
        for t0, q_start, v, dur in self.legs:
            if t < t0:
                break
            pos = q_start + np.sign(v) * (self.hi - self.lo)  # end of this leg unless inside it
            if t <= t0 + dur:
                tau = t - t0
                ramp = abs(v) / self.accel
                a = np.sign(v) * self.accel
                if tau < ramp:
                    pos, vel, acc = q_start + 0.5 * a * tau**2, a * tau, a
                elif tau > dur - ramp:
                    r = dur - tau
                    pos, vel, acc = q_start + np.sign(v) * (self.hi - self.lo) - 0.5 * a * r**2, a * r, -a
                else:
                    pos, vel, acc = q_start + 0.5 * a * ramp**2 + v * (tau - ramp), v, 0.0
                q[self.j], dq[self.j], ddq[self.j] = pos, vel, acc
                return q, dq, ddq
        q[self.j] = pos
        return q, dq, ddq


def sweep_runs(
    cfg: Config,
    lim: Limits,
    speeds: Sequence[float] = (0.05, 0.1, 0.2, 0.4),
    accel_rad_s2: float = 1.0,
    range_fraction: float = 0.5,
    seed: int = 0,
    joints: Sequence[int] | None = None,
) -> list[tuple[JointData, list[SweepSegment]]]:
    """One sweep run per joint (all, or ``joints``), the others held mid-range."""
    c = without_wall(cfg, seed)
    n = len(cfg.joints)
    mid = (lim.q_min_rad + lim.q_max_rad) / 2.0
    out = []
    for j in range(n) if joints is None else joints:
        half = (lim.q_max_rad[j] - lim.q_min_rad[j]) / 2.0 * range_fraction
        v_ok = [v for v in speeds if v <= lim.dq_max_rad_s[j]]
        ref = SweepReference(j, mid, mid[j] - half, mid[j] + half, v_ok, accel_rad_s2)
        q0, dq0, _ = ref(0.0)
        data = play(c, ref, ref.duration_s, q0, dq0, f"simulated friction sweep of joint {j}")
        out.append((data, ref.segments))
    return out


def fit_sweeps(
    runs: list[tuple[JointData, list[SweepSegment]]], smooth_velocity_rad_s: Sequence[float], bins: int = 20
) -> tuple[NDArray[np.float64], NDArray[np.float64], list[dict[str, object]]]:
    """(Coulomb Fc, viscous Fv, per-joint points) from sweep runs: at each speed, the mean
    over position bins of (τ(+v) − τ(−v))/2, then a least-squares line Fc·tanh(v/vs) + Fv·v."""
    n = len(runs)
    fc, fv = np.zeros(n), np.zeros(n)  # per run, in the order given
    points: list[dict[str, object]] = []
    for r, (data, segs) in enumerate(runs):
        j = segs[0].joint
        by_speed: dict[float, dict[float, list[NDArray[np.float64]]]] = {}
        levels: list[float] = []  # speeds within 15 % of each other are one level (recorded sweeps)
        for s in segs:
            m = (data.t_s >= s.t0_s) & (data.t_s <= s.t1_s)
            v = abs(s.velocity_rad_s)
            level = next((x for x in levels if abs(v - x) <= 0.15 * x), None)
            if level is None:
                levels.append(v)
                level = v
            d = by_speed.setdefault(level, {})
            sign = float(np.sign(s.velocity_rad_s))
            if sign in d:  # a second sweep at this level and direction: pool it
                d[sign] = [np.concatenate([d[sign][0], data.q_rad[m, j]]), np.concatenate([d[sign][1], data.tau_nm[m, j]])]
            else:
                d[sign] = [data.q_rad[m, j], data.tau_nm[m, j]]
        vs, fs = [], []
        for v, d in sorted(by_speed.items()):
            if 1.0 not in d or -1.0 not in d:
                continue
            (qp, tp), (qn, tn) = d[1.0], d[-1.0]
            lo, hi = max(qp.min(), qn.min()), min(qp.max(), qn.max())
            edges = np.linspace(lo, hi, bins + 1)
            diffs = []
            for a, b in zip(edges[:-1], edges[1:]):
                ip, in_ = (qp >= a) & (qp < b), (qn >= a) & (qn < b)
                if ip.any() and in_.any():
                    diffs.append((tp[ip].mean() - tn[in_].mean()) / 2.0)
            if diffs:
                vs.append(v)
                fs.append(float(np.mean(diffs)))
        if not vs:
            raise ValueError(f"joint {j}: no speed swept in both directions")
        A = np.column_stack([np.tanh(np.array(vs) / smooth_velocity_rad_s[j]), np.array(vs)])
        sol, *_ = np.linalg.lstsq(A, np.array(fs), rcond=None)
        fc[r], fv[r] = sol
        points.append({"joint": j, "velocity_rad_s": vs, "friction_nm": fs})
    return fc, fv, points


def excitation_for(cfg: Config, path: Path | None, seed: int = 0) -> FourierTrajectory:
    """The identification trajectory of an ``excitation.json`` (from ``proprio identify``), or a new design."""
    import json

    from proprio.identification.base import base_parameters
    from proprio.identification.excitation import design
    from proprio.identification.model import model_for

    if path is not None:
        try:
            return FourierTrajectory.from_dict(json.loads(path.read_text())["identification"])
        except (OSError, ValueError, KeyError, TypeError) as e:
            from proprio.core.errors import ConfigError

            raise ConfigError("--excite", f"{path}: not an excitation file from `proprio identify`: {e}") from None
    idm = model_for(cfg)
    base = base_parameters(idm)
    return design(idm, base, Limits.of(idm), seed=seed)[0]


def detect_sweeps(
    data: JointData, min_speed_rad_s: float = 0.02, rest_rad_s: float = 0.01, min_duration_s: float = 0.5, tolerance: float = 0.1
) -> list[tuple[JointData, list[SweepSegment]]]:
    """Constant-velocity sweeps found in recorded data: stretches where one joint moves at a
    steady speed (within ``tolerance`` of its median) above ``min_speed_rad_s`` for at least
    ``min_duration_s`` while the others rest; grouped per joint for :func:`fit_sweeps`."""
    from proprio.identification.data import prepare_segments

    p = prepare_segments(data, min_segment_s=1.0, decimate_to_hz=200.0, trim_s=0.2)
    n = p.q.shape[1]
    jd = JointData(p.t_s, p.q, p.tau, data.source)
    dt = float(np.median(np.diff(p.t_s)))
    out = []
    for j in range(n):
        others = np.delete(np.abs(p.dq), j, axis=1).max(axis=1) if n > 1 else np.zeros(len(p.t_s))
        moving = (np.abs(p.dq[:, j]) > min_speed_rad_s) & (others < rest_rad_s)
        segs: list[SweepSegment] = []
        k = 0
        while k < len(moving):
            if not moving[k]:
                k += 1
                continue
            e = k
            while e < len(moving) and moving[e] and np.sign(p.dq[e, j]) == np.sign(p.dq[k, j]) and (p.t_s[e] - p.t_s[max(e - 1, 0)]) < 5 * dt:
                e += 1
            v = p.dq[k:e, j]
            med = float(np.median(v))
            steady = np.abs(v - med) <= tolerance * abs(med)
            idx = np.nonzero(steady)[0]
            if idx.size and p.t_s[k + idx[-1]] - p.t_s[k + idx[0]] >= min_duration_s:
                segs.append(SweepSegment(j, med, float(p.t_s[k + idx[0]]), float(p.t_s[k + idx[-1]])))
            k = e
        if segs:
            out.append((jd, segs))
    return out
