"""Least squares on the base regressor, a physically consistent full parameter set, and validation.

Two-step weighted least squares (Gautier): ordinary LS, then each joint's rows
weighted by 1/σ_j of its residual, so a joint with large torques does not drown
the others.  The standard deviation of each base parameter comes from the
weighted residual and (WᵀW)⁻¹.

A full θ consistent with the identified β (β = T·θ) is the one nearest to a
prior (the URDF's values) in relative terms (:func:`nearest_full`).  Its physical plausibility
is checked per body (mass > 0, pseudo-inertia positive definite, i.e. the
inertia is that of a real mass distribution) and per joint (armature, friction ≥ 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from identification.base import BaseParameters
from identification.data import Prepared
from identification.model import IdentificationModel


@dataclass
class Identified:
    beta: NDArray[np.float64]
    beta_std: NDArray[np.float64]
    theta: NDArray[np.float64]  # full, nearest to the prior
    joint_weights: NDArray[np.float64]  # 1/σ_j used
    residual_rms_nm: NDArray[np.float64]  # per joint, on the identification data
    condition: float  # of the column-normalized weighted base regressor
    samples: int
    plausibility: list[dict[str, Any]] = field(default_factory=list)

    @property
    def plausible(self) -> bool:
        return all(p["ok"] for p in self.plausibility)


def predict(idm: IdentificationModel, base: BaseParameters, beta: NDArray[np.float64], d: Prepared) -> NDArray[np.float64]:
    """Predicted joint torques (N, n)."""
    return (base.columns(idm.stack(d.q, d.dq, d.ddq, d.coulomb)) @ beta).reshape(len(d.q), idm.n)


def solve(idm: IdentificationModel, base: BaseParameters, d: Prepared, theta_prior: NDArray[np.float64]) -> Identified:
    n = idm.n
    W = base.columns(idm.stack(d.q, d.dq, d.ddq, d.coulomb))
    y = d.tau.reshape(-1)
    beta0, *_ = np.linalg.lstsq(W, y, rcond=None)
    res = (y - W @ beta0).reshape(-1, n)
    sigma = np.sqrt(np.mean(res**2, axis=0))
    w = 1.0 / np.maximum(sigma, 1e-9 * max(float(sigma.max()), 1e-12))
    rows_w = np.tile(w, len(d.q))
    Ww, yw = W * rows_w[:, None], y * rows_w
    beta, *_ = np.linalg.lstsq(Ww, yw, rcond=None)
    resw = yw - Ww @ beta
    dof = max(1, len(yw) - base.r)
    s2 = float(resw @ resw) / dof
    cov = s2 * np.linalg.pinv(Ww.T @ Ww)
    norms = np.linalg.norm(Ww, axis=0)
    cond = float(np.linalg.cond(Ww / np.where(norms > 0, norms, 1.0)))
    theta = nearest_full(idm, base, beta, theta_prior)
    residual = (y - W @ beta).reshape(-1, n)
    out = Identified(beta, np.sqrt(np.maximum(np.diag(cov), 0.0)), theta, w, np.sqrt(np.mean(residual**2, axis=0)), cond, len(d.q))
    out.plausibility = plausibility(idm, theta)
    return out


def nearest_full(idm: IdentificationModel, base: BaseParameters, beta: NDArray[np.float64], theta_prior: NDArray[np.float64]) -> NDArray[np.float64]:
    """The full θ with T·θ = β nearest to the prior in relative terms:
    min Σ((θ−θ₀)/s)², s = |θ₀| (floored per body at 1 % of its largest value), so
    parameters the data cannot see keep their prior values and small ones stay small."""
    s = np.abs(theta_prior).astype(float)
    for i in range(idm.nb):
        blk = slice(10 * i, 10 * i + 10)
        s[blk] = np.maximum(s[blk], 0.01 * max(float(s[blk].max()), 1e-6))
    s[10 * idm.nb :] = np.maximum(s[10 * idm.nb :], 1e-3)
    T = base.matrix(idm.p)
    S2 = s**2
    A = (T * S2) @ T.T
    return theta_prior + S2 * (T.T @ np.linalg.solve(A, beta - T @ theta_prior))


def plausibility(idm: IdentificationModel, theta: NDArray[np.float64]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    act = {name: k for k, name in enumerate(idm.robot.joint_names)}
    arms, fcs, fvs = idm.armature(theta), idm.coulomb(theta), idm.viscous(theta)
    for i, name in enumerate(idm.robot.body_names):
        pi = idm.body(theta, i)
        mass = float(pi[0])
        eig = np.linalg.eigvalsh(pin.PseudoInertia.FromDynamicParameters(np.asarray(pi, dtype=float)).toMatrix())
        k = act.get(name)
        arm, fc, fv = (float(arms[k]), float(fcs[k]), float(fvs[k])) if k is not None else (0.0, 0.0, 0.0)
        problems = []
        if mass <= 0.0:
            problems.append(f"mass {mass:.3g} kg ≤ 0")
        if eig.min() <= 0.0:
            problems.append(f"pseudo-inertia not positive definite (min eigenvalue {eig.min():.3g})")
        if arm < 0.0:
            problems.append(f"armature {arm:.3g} < 0")
        if fc < 0.0 or fv < 0.0:
            problems.append(f"friction Fc {fc:.3g}, Fv {fv:.3g} not ≥ 0")
        out.append({"joint": name, "mass_kg": mass, "min_pseudo_inertia_eig": float(eig.min()), "armature_kgm2": arm, "coulomb_nm": fc, "viscous_nm_s_per_rad": fv, "ok": not problems, "problems": problems})
    return out


def validation(idm: IdentificationModel, base: BaseParameters, beta: NDArray[np.float64], d: Prepared) -> dict[str, Any]:
    """Torque prediction error per joint on held-out data: RMS (N·m) and % of the joint's measured torque range."""
    pred = predict(idm, base, beta, d)
    err = pred - d.tau
    rms = np.sqrt(np.mean(err**2, axis=0))
    rng = d.tau.max(axis=0) - d.tau.min(axis=0)
    return {
        "rms_nm": rms.tolist(),
        "range_nm": rng.tolist(),
        "rms_pct_of_range": (100.0 * rms / np.maximum(rng, 1e-9)).tolist(),
        "t_s": d.t_s,
        "measured": d.tau,
        "predicted": pred,
    }
