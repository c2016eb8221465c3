"""A physically consistent full parameter set that reproduces the identified base parameters.

The base parameters β say nothing about θ's null space, and the θ that matches β
exactly nearest to the prior (:func:`identification.solve.nearest_full`) may give a body an inertia no
mass distribution has (pseudo-inertia not positive definite).  Here each body's
10 parameters are written in log-Cholesky form (Rucker & Wensing, 2022; Pinocchio's
``LogCholeskyParameters``): J = U·Uᵀ with U upper triangular and positive
diagonal, so every candidate is a real rigid body (m > 0, J ≻ 0, triangle
inequalities).  Armature and friction are bounded ≥ 0.  Nonlinear least squares:

    min ‖(T·θ(x) − β) / σβ‖² + λ²·‖(θ(x) − θ₀) / s‖²

σβ: the standard deviations of β (the data's confidence), s: the prior's scale
(:func:`prior_scale`, as ``nearest_full`` uses), λ small: the data decide what they see, the prior the rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import scipy.optimize
from numpy.typing import NDArray

from identification.base import BaseParameters
from identification.model import IdentificationModel

_REVERSE = np.eye(4)[::-1]


def log_cholesky_of(pi: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pinocchio's log-Cholesky coordinates (α, d1, d2, d3, s12, s23, s13, t1, t2, t3) of a
    body's 10 dynamic parameters; a pseudo-inertia that is not positive definite is first
    moved to the nearest one with eigenvalues ≥ 1e-9 of its largest."""
    J = pin.PseudoInertia.FromDynamicParameters(np.asarray(pi, dtype=float)).toMatrix()
    w, V = np.linalg.eigh(J)
    floor = 1e-9 * max(float(w.max()), 1e-12)
    if w.min() < floor:
        J = (V * np.maximum(w, floor)) @ V.T
    U = _REVERSE @ np.linalg.cholesky(_REVERSE @ J @ _REVERSE) @ _REVERSE  # J = U·Uᵀ, U upper
    u = U / U[3, 3]
    return np.array([np.log(U[3, 3]), np.log(u[0, 0]), np.log(u[1, 1]), np.log(u[2, 2]), u[0, 1], u[1, 2], u[0, 2], u[0, 3], u[1, 3], u[2, 3]])


def prior_scale(idm: IdentificationModel, theta_prior: NDArray[np.float64]) -> NDArray[np.float64]:
    """The scale of each parameter in a relative distance to the prior: |θ₀|, floored per body at
    1 % of its largest value (so small parameters stay small) and at 1e-3 for the joints'."""
    s = np.abs(theta_prior).astype(float)
    for i in range(idm.nb):
        blk = slice(10 * i, 10 * i + 10)
        s[blk] = np.maximum(s[blk], 0.01 * max(float(s[blk].max()), 1e-6))
    s[10 * idm.nb :] = np.maximum(s[10 * idm.nb :], 1e-3)
    return s


@dataclass
class ConsistentFit:
    theta: NDArray[np.float64]
    beta_error_sigma_max: float  # max |T·θ − β| / σβ
    beta_error_sigma_rms: float
    success: bool
    message: str


def consistent_full(idm: IdentificationModel, base: BaseParameters, beta: NDArray[np.float64], beta_std: NDArray[np.float64], theta_prior: NDArray[np.float64], prior_weight: float = 1e-2) -> ConsistentFit:
    """The physically consistent θ that best reproduces β (in units of its standard deviation)."""
    nb, p = idm.nb, idm.p
    T = base.matrix(p)
    sig = np.maximum(np.asarray(beta_std, dtype=float), 1e-6 * np.maximum(np.abs(beta), 1e-9))
    s = prior_scale(idm, theta_prior)
    rest0 = np.maximum(theta_prior[10 * nb :], 0.0)
    x0 = np.concatenate([*(log_cholesky_of(idm.body(theta_prior, i)) for i in range(nb)), rest0])
    # α and d are logarithms: bounded to keep exp() finite while the solver explores
    log_bound = np.tile(np.r_[np.full(4, 30.0), np.full(6, np.inf)], nb)
    lower = np.concatenate([-log_bound, np.zeros(p - 10 * nb)])
    upper = np.concatenate([log_bound, np.full(p - 10 * nb, np.inf)])
    theta = np.zeros(p)
    dtheta = np.zeros((p, p))
    dtheta[10 * nb :, 10 * nb :] = np.eye(p - 10 * nb)

    def body_params(x: NDArray[np.float64]) -> None:
        for i in range(nb):
            lc = pin.LogCholeskyParameters(np.asarray(x[10 * i : 10 * i + 10], dtype=float))
            theta[10 * i : 10 * i + 10] = lc.toDynamicParameters()
            dtheta[10 * i : 10 * i + 10, 10 * i : 10 * i + 10] = lc.calculateJacobian()
        theta[10 * nb :] = x[10 * nb :]

    def residual(x: NDArray[np.float64]) -> NDArray[np.float64]:
        body_params(x)
        return np.concatenate([(T @ theta - beta) / sig, prior_weight * (theta - theta_prior) / s])

    def jacobian(x: NDArray[np.float64]) -> NDArray[np.float64]:
        body_params(x)
        return np.vstack([(T / sig[:, None]) @ dtheta, prior_weight * dtheta / s[:, None]])

    x0 = np.clip(x0, lower, upper)
    sol = scipy.optimize.least_squares(residual, x0, jac=jacobian, bounds=(lower, upper), method="trf", x_scale="jac", max_nfev=1000)
    body_params(sol.x)
    err = np.abs(T @ theta - beta) / sig
    return ConsistentFit(theta.copy(), float(err.max()), float(np.sqrt(np.mean(err**2))), bool(sol.success), str(sol.message))
