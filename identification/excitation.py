"""Excitation trajectories: finite Fourier series (Swevers et al. 1997), periodic,
within joint position, velocity and acceleration limits, chosen to make the
stacked base regressor well conditioned.

    q_i(t)  = q0_i + Σ_l  a_il/(ω l)·sin(ω l t) − b_il/(ω l)·cos(ω l t)
    q̇_i(t) = Σ_l  a_il·cos(ω l t) + b_il·sin(ω l t)
    q̈_i(t) = Σ_l −a_il·ω l·sin(ω l t) + b_il·ω l·cos(ω l t)      ω = 2π f0

The condition number reported is that of the base regressor with its columns
scaled to unit norm (so it does not depend on the parameters' units).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.optimize
from numpy.typing import NDArray

from proprio.identification.base import BaseParameters
from proprio.identification.model import IdentificationModel


@dataclass(frozen=True)
class Limits:
    q_min_rad: NDArray[np.float64]
    q_max_rad: NDArray[np.float64]
    dq_max_rad_s: NDArray[np.float64]
    ddq_max_rad_s2: NDArray[np.float64]

    @staticmethod
    def of(idm: IdentificationModel, accel_rad_s2: float = 2.0, margin: float = 0.9) -> Limits:
        """From the URDF's limits (position range shrunk to ``margin`` of it, velocity × margin)."""
        lo, hi, vel = idm.robot.limits()
        mid, half = (lo + hi) / 2.0, (hi - lo) / 2.0 * margin
        vel = vel * margin
        return Limits(mid - half, mid + half, vel, np.full(idm.n, accel_rad_s2))


@dataclass(frozen=True)
class FourierTrajectory:
    f0_hz: float
    a: NDArray[np.float64]  # (n, H) velocity amplitudes of the cosines, rad/s
    b: NDArray[np.float64]  # (n, H) of the sines
    q0_rad: NDArray[np.float64]  # (n,)

    @property
    def period_s(self) -> float:
        return 1.0 / self.f0_hz

    def sample(self, t_s: NDArray[np.float64] | float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(q, q̇, q̈) at the times ``t_s`` (arrays (len(t), n), or (n,) for a scalar)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        w = 2.0 * np.pi * self.f0_hz
        lw = w * np.arange(1, self.a.shape[1] + 1)  # (H,)
        s, c = np.sin(np.outer(t, lw)), np.cos(np.outer(t, lw))  # (T, H)
        q = self.q0_rad + s @ (self.a / lw).T - c @ (self.b / lw).T
        dq = c @ self.a.T + s @ self.b.T
        ddq = -s @ (self.a * lw).T + c @ (self.b * lw).T
        if np.ndim(t_s) == 0:
            return q[0], dq[0], ddq[0]
        return q, dq, ddq

    def to_dict(self) -> dict[str, object]:
        return {"f0_hz": self.f0_hz, "a": self.a.tolist(), "b": self.b.tolist(), "q0_rad": self.q0_rad.tolist()}

    @staticmethod
    def from_dict(d: dict[str, object]) -> FourierTrajectory:
        return FourierTrajectory(float(d["f0_hz"]), np.array(d["a"], dtype=float), np.array(d["b"], dtype=float), np.array(d["q0_rad"], dtype=float))  # type: ignore[arg-type]


def _fit_to_limits(tr: FourierTrajectory, lim: Limits, t: NDArray[np.float64]) -> FourierTrajectory:
    """Scale each joint's oscillation and centre it so the sampled trajectory meets the limits."""
    q, dq, ddq = tr.sample(t)
    osc = q - tr.q0_rad
    lo, hi = osc.min(axis=0), osc.max(axis=0)
    half = (lim.q_max_rad - lim.q_min_rad) / 2.0
    scale = np.minimum.reduce(
        [
            half / np.maximum((hi - lo) / 2.0, 1e-9),
            lim.dq_max_rad_s / np.maximum(np.abs(dq).max(axis=0), 1e-9),
            lim.ddq_max_rad_s2 / np.maximum(np.abs(ddq).max(axis=0), 1e-9),
        ]
    )
    scale = np.minimum(scale, 1e6)[:, None]
    a, b = tr.a * scale, tr.b * scale
    centre = (lim.q_min_rad + lim.q_max_rad) / 2.0 - (lo + hi) / 2.0 * scale[:, 0]
    return FourierTrajectory(tr.f0_hz, a, b, centre)


def condition(idm: IdentificationModel, base: BaseParameters, tr: FourierTrajectory, t: NDArray[np.float64]) -> float:
    """Condition number of the column-normalized base regressor stacked over ``t``."""
    W = base.columns(idm.stack(*tr.sample(t)))
    norms = np.linalg.norm(W, axis=0)
    return float(np.linalg.cond(W / np.where(norms > 0, norms, 1.0)))


def design(
    idm: IdentificationModel,
    base: BaseParameters,
    lim: Limits,
    harmonics: int = 5,
    f0_hz: float = 0.1,
    candidates: int = 30,
    refine_evals: int = 150,
    samples: int = 120,
    seed: int = 0,
) -> tuple[FourierTrajectory, float]:
    """The best of ``candidates`` random trajectories, refined by Powell's method; (trajectory, cond)."""
    rng = np.random.default_rng(seed)
    n = idm.n
    t = np.linspace(0.0, 1.0 / f0_hz, samples, endpoint=False)

    def make(x: NDArray[np.float64]) -> FourierTrajectory:
        a, b = x[: n * harmonics].reshape(n, harmonics), x[n * harmonics :].reshape(n, harmonics)
        return _fit_to_limits(FourierTrajectory(f0_hz, a, b, np.zeros(n)), lim, t)

    def cost(x: NDArray[np.float64]) -> float:
        c = condition(idm, base, make(x), t)
        return float(np.log(c)) if np.isfinite(c) else 1e3

    best_x, best = None, np.inf
    for _ in range(candidates):
        x = rng.normal(0.0, 1.0, 2 * n * harmonics)
        c = cost(x)
        if c < best:
            best_x, best = x, c
    assert best_x is not None
    if refine_evals > 0:
        res = scipy.optimize.minimize(cost, best_x, method="Powell", options={"maxfev": refine_evals, "xtol": 1e-3, "ftol": 1e-4})
        if res.fun < best:
            best_x = res.x
    tr = make(best_x)
    t_fine = np.linspace(0.0, tr.period_s, 4 * samples, endpoint=False)
    return _fit_to_limits(tr, lim, t_fine), condition(idm, base, tr, t_fine)
