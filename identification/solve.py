"""Least squares on the base regressor, a physically consistent full parameter set, and validation.

Two-step weighted least squares (Gautier): ordinary LS, then each joint's rows
weighted by 1/σ_j of its residual, so a joint with large torques does not drown
the others.  The standard deviation of each base parameter comes from the
weighted residual and (WᵀW)⁻¹.

The full θ written to the parameter file is physically consistent: the maximum a
posteriori θ of β and the prior (the URDF's values, a 10 % relative standard
deviation) among real rigid bodies, a convex problem (:mod:`identification.consistent`).
The data decide what they determine well, the prior what they cannot see (the
grips6 turret's mass: its axis is vertical, gravity never acts on it) or see only
weakly; :meth:`BaseParameters.seen` says which parameters are which (``seen``,
reported as ``prior_decided``).  The unconstrained θ with T·θ = β exactly, nearest
to the prior in relative terms (:func:`nearest_full`), is its comparison.
Physical plausibility is checked per body (mass > 0, pseudo-inertia positive
definite, i.e. the inertia is that of a real mass distribution) and per joint
(armature, friction ≥ 0) and reported for both.

Rows of a joint moving slower than ``min_speed_rad_s`` are left out of the fit and
of the validation figure (and counted): near a velocity reversal a joint sticks,
and its friction is then anything up to the breakaway torque — the Coulomb +
viscous model does not hold there and no joint signal says what it is.  Measured
on grips6 (LuGre plant): with every sample even the *true* parameters predict
joint 6 to only 6.9 % of its range, and the fitted base parameters are off by up
to 8.9 %; leaving out rows below 0.1 rad/s gives 0.7 % and 1.6 %.  The
validation also reports the all-samples figure, which shows that floor.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from proprio.identification.base import BaseParameters
from proprio.identification.consistent import DEFAULT_PRIOR_REL_STD, consistent_full, prior_scale
from proprio.identification.data import Prepared
from proprio.identification.model import IdentificationModel


@dataclass
class Identified:
    beta: NDArray[np.float64]
    beta_std: NDArray[np.float64]
    theta: NDArray[np.float64]  # full, physically consistent (what the parameter file holds)
    theta_nearest: NDArray[np.float64]  # full, T·θ = β exactly, nearest to the prior (may be unphysical)
    joint_weights: NDArray[np.float64]  # 1/σ_j used
    residual_rms_nm: NDArray[np.float64]  # per joint, on the identification data
    condition: float  # of the column-normalized weighted base regressor
    samples: int
    kept_fraction: NDArray[np.float64]  # per joint, of the samples' rows used (moving fast enough)
    plausibility: list[dict[str, Any]] = field(default_factory=list)  # of theta
    plausibility_nearest: list[dict[str, Any]] = field(default_factory=list)
    consistency: dict[str, Any] = field(default_factory=dict)  # how well theta reproduces beta (in σ)
    seen: list[str] = field(default_factory=list)  # per full parameter: identified | in_combinations | unobserved (BaseParameters.seen)

    @property
    def plausible(self) -> bool:
        return all(p["ok"] for p in self.plausibility)


def predict(idm: IdentificationModel, base: BaseParameters, beta: NDArray[np.float64], d: Prepared) -> NDArray[np.float64]:
    """Predicted joint torques (N, n)."""
    return (base.columns(idm.stack(d.q, d.dq, d.ddq, d.coulomb)) @ beta).reshape(len(d.q), idm.n)


DEFAULT_MIN_SPEED_RAD_S = 0.1  # rows of slower joints are left out (see the module docstring)


def moving_rows(d: Prepared, min_speed_rad_s: float) -> NDArray[np.bool_]:
    """(N, n) mask: True where the joint moves at ≥ ``min_speed_rad_s`` (rad/s)."""
    return np.abs(d.dq) >= min_speed_rad_s


def solve(idm: IdentificationModel, base: BaseParameters, d: Prepared, theta_prior: NDArray[np.float64], min_speed_rad_s: float = 0.0) -> Identified:
    """Two-step WLS of the base parameters on the rows of joints moving at ≥ ``min_speed_rad_s``."""
    n = idm.n
    keep = moving_rows(d, min_speed_rad_s)
    short = [idm.robot.joint_names[j] for j in range(n) if keep[:, j].sum() < max(10, base.r // n)]
    if short:
        raise ValueError(f"too few samples moving at >= {min_speed_rad_s:g} rad/s for {', '.join(short)} (lower --min-speed or excite them more)")
    mask = keep.reshape(-1)
    W = base.columns(idm.stack(d.q, d.dq, d.ddq, d.coulomb))[mask]
    y = d.tau.reshape(-1)[mask]
    joint_of_row = np.tile(np.arange(n), len(d.q))[mask]
    beta0, *_ = np.linalg.lstsq(W, y, rcond=None)
    res = y - W @ beta0
    sigma = np.sqrt(np.array([np.mean(res[joint_of_row == j] ** 2) for j in range(n)]))
    w = 1.0 / np.maximum(sigma, 1e-9 * max(float(sigma.max()), 1e-12))
    rows_w = w[joint_of_row]
    Ww, yw = W * rows_w[:, None], y * rows_w
    beta, *_ = np.linalg.lstsq(Ww, yw, rcond=None)
    resw = yw - Ww @ beta
    dof = max(1, len(yw) - base.r)
    s2 = float(resw @ resw) / dof
    cov = s2 * np.linalg.pinv(Ww.T @ Ww)
    norms = np.linalg.norm(Ww, axis=0)
    cond = float(np.linalg.cond(Ww / np.where(norms > 0, norms, 1.0)))
    beta_std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    nearest = nearest_full(idm, base, beta, theta_prior)
    fit = consistent_full(idm, base, beta, beta_std, theta_prior)
    residual = y - W @ beta
    rms = np.sqrt(np.array([np.mean(residual[joint_of_row == j] ** 2) for j in range(n)]))
    out = Identified(beta, beta_std, fit.theta, nearest, w, rms, cond, len(d.q), keep.mean(axis=0))
    out.plausibility = plausibility(idm, fit.theta, theta_prior)
    out.plausibility_nearest = plausibility(idm, nearest, theta_prior)
    out.consistency = {
        "beta_error_sigma_max": fit.beta_error_sigma_max,
        "beta_error_sigma_rms": fit.beta_error_sigma_rms,
        "converged": fit.success,
        "message": fit.message,
        "prior_rel_std": DEFAULT_PRIOR_REL_STD,
        "prior_divergence": fit.prior_divergence,
    }
    out.seen = base.seen(idm.p).tolist()
    return out


def nearest_full(idm: IdentificationModel, base: BaseParameters, beta: NDArray[np.float64], theta_prior: NDArray[np.float64]) -> NDArray[np.float64]:
    """The full θ with T·θ = β nearest to the prior in relative terms:
    min Σ((θ−θ₀)/s)², s = |θ₀| (floored per body at 1 % of its largest value), so
    parameters the data cannot see keep their prior values and small ones stay small."""
    s = prior_scale(idm, theta_prior)
    T = base.matrix(idm.p)
    S2 = s**2
    A = (T * S2) @ T.T
    return theta_prior + S2 * (T.T @ np.linalg.solve(A, beta - T @ theta_prior))


def plausibility(idm: IdentificationModel, theta: NDArray[np.float64], theta_prior: NDArray[np.float64] | None = None) -> list[dict[str, Any]]:
    """Per tree body: mass (kg) > 0, pseudo-inertia positive semidefinite, armature (kg·m²) and
    friction (N·m, N·m·s/rad) ≥ 0; with ``theta_prior`` also the prior's mass (kg), for comparison."""
    out: list[dict[str, Any]] = []
    act = {name: k for k, name in enumerate(idm.robot.joint_names)}
    arms, fcs, fvs, offs = idm.armature(theta), idm.coulomb(theta), idm.viscous(theta), idm.offset(theta)
    for i, name in enumerate(idm.robot.body_names):
        pi = idm.body(theta, i)
        mass = float(pi[0])
        eig = np.linalg.eigvalsh(pin.PseudoInertia.FromDynamicParameters(np.asarray(pi, dtype=float)).toMatrix())
        k = act.get(name)
        arm, fc, fv, off = (float(arms[k]), float(fcs[k]), float(fvs[k]), float(offs[k])) if k is not None else (0.0, 0.0, 0.0, 0.0)
        problems = []
        if mass <= 0.0:
            problems.append(f"mass {mass:.3g} kg ≤ 0")
        if eig.min() < -1e-9 * max(float(eig.max()), 1e-12):  # semidefinite (a rod, a plate) is a real limit
            problems.append(f"pseudo-inertia not positive semidefinite (min eigenvalue {eig.min():.3g})")
        if arm < 0.0:
            problems.append(f"armature {arm:.3g} < 0")
        if fc < 0.0 or fv < 0.0:
            problems.append(f"friction Fc {fc:.3g}, Fv {fv:.3g} not ≥ 0")
        out.append(
            {
                "joint": name,
                "mass_kg": mass,
                "min_pseudo_inertia_eig": float(eig.min()),
                "armature_kgm2": arm,
                "coulomb_nm": fc,
                "viscous_nm_s_per_rad": fv,
                "torque_offset_nm": off,  # either sign: no plausibility bound
                "ok": not problems,
                "problems": problems,
            }
        )
        if theta_prior is not None:
            out[-1]["prior_mass_kg"] = float(theta_prior[10 * i])
    return out


def prior_decided(idm: IdentificationModel, seen: list[str]) -> dict[str, list[str]]:
    """The full parameters whose value the prior decides: ``unobserved`` (in no base parameter:
    the prior's value, up to what physical consistency with the rest asks) and
    ``in_combinations`` (the data fix their sums with others, the prior the split)."""
    return {k: [n for n, s in zip(idm.names, seen) if s == k] for k in ("unobserved", "in_combinations")}


def validation(idm: IdentificationModel, base: BaseParameters, beta: NDArray[np.float64], d: Prepared, min_speed_rad_s: float = 0.0) -> dict[str, Any]:
    """Torque prediction error per joint on held-out data: RMS (N·m) and % of the joint's
    measured torque range (all samples), over the samples where the joint moves at
    ≥ ``min_speed_rad_s`` (the model's domain, as fitted) and over all samples."""
    pred = predict(idm, base, beta, d)
    err = pred - d.tau
    keep = moving_rows(d, min_speed_rad_s)
    rms = np.sqrt(np.sum(err**2 * keep, axis=0) / np.maximum(keep.sum(axis=0), 1))
    rms_all = np.sqrt(np.mean(err**2, axis=0))
    rng = d.tau.max(axis=0) - d.tau.min(axis=0)
    return {
        "min_speed_rad_s": min_speed_rad_s,
        "kept_fraction": keep.mean(axis=0).tolist(),
        "rms_nm": rms.tolist(),
        "range_nm": rng.tolist(),
        "rms_pct_of_range": (100.0 * rms / np.maximum(rng, 1e-9)).tolist(),
        "rms_all_nm": rms_all.tolist(),
        "rms_all_pct_of_range": (100.0 * rms_all / np.maximum(rng, 1e-9)).tolist(),
        "t_s": d.t_s,
        "dq": d.dq,
        "measured": d.tau,
        "predicted": pred,
    }
