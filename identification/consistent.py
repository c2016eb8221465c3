"""A physically consistent full parameter set that reproduces the identified base parameters.

The base parameters β say nothing about θ's null space (T·θ = β leaves p − r
directions free), and the θ that matches β exactly nearest to the prior
(:func:`identification.solve.nearest_full`) may give a body an inertia no mass
distribution has.  Here the full θ is the maximum a posteriori estimate of a convex
problem in θ itself (Lee, Wensing & Park, "Geometric robot dynamic identification:
a convex programming approach", IEEE T-RO 2020)::

    min_θ  ½·‖(T·θ − β) / σβ‖²  +  λ·[ Σ_bodies D(J_b(θ) ‖ J0_b)  +  Σ_joint params d(a ‖ a0) ]

J_b: body b's 4×4 pseudo-inertia [[Σ, m·c], [m·cᵀ, m]] (linear in its 10
parameters; J ≻ 0 ⇔ m > 0 and the inertia is that of a real mass distribution,
triangle inequalities included), J0_b the prior's (the URDF).  D is the log-det
(Burg) divergence D(J‖J0) = tr(J0⁻¹J) − log det(J0⁻¹J) − 4, the one the
affine-invariant geometry of positive definite matrices gives; d(a‖a0) = a/a0 −
log(a/a0) − 1 its 1×1 case for armature and friction (> 0).  A joint's constant
torque τ0 (a sensor offset, either sign) has a Gaussian prior instead,
½·((τ0 − τ0_prior)/s0)² with s0 the prior's Coulomb friction (at least
:data:`OFFSET_PRIOR_STD_FLOOR_NM`): an offset of the order of the joint's friction.
The data fix τ0 on its own wherever gravity has no constant part at that joint;
on a vertical prismatic joint it sums with the masses above it, and this prior
and the masses' split it.  Near the prior
D ≈ ½‖J0^-½·δJ·J0^-½‖²: λ = 1/ε² makes the prior a Gaussian of relative standard
deviation ε; far from it D grows linearly as a body gets heavier and without bound
as it approaches a degenerate one (the boundary of the cone), so no mass or
principal moment can collapse to 0.  The problem is convex (quadratic + log-det
barrier on the cone), solved by Newton's method with a backtracking line search
that stays inside the cone: one global optimum, reached in a few iterations.

Why the previous fit gave the grips6 turret 0.003 kg (12 kg in the URDF), the wrist
yaw 0.046 kg (2.5 kg): the first axis is vertical, so gravity never acts on the
turret and of its 10 parameters only Izz enters β, in a sum with eight others;
its mass, first moments, Ixx, Iyy and products are held only by the prior.  That
fit was a nonlinear least squares in log-Cholesky coordinates (mass = e^{2α}) with a
prior weight of 10⁻² (a prior 100 times looser than its own scale): nonconvex, the
data term ~10⁵ times stiffer than the prior term, and the prior's pull on a body
vanishing as e^{2α} → 0.  Its first steps scaled the whole turret down (the cheapest
way to move Izz), it stopped at the evaluation limit (not converged) with the mass on
that flat plateau.  The wrist masses enter β only as sums (m4 + m5 + m6, m5 + m6)
and, individually, through small inertia combinations that the unmodelled
dynamics bias by several σβ (σβ, from the residual of a model assumed exact,
understates them: the simulator's truth itself is up to 7.5 σβ from β on grips6);
with the prior that weak, the fit shifted kilograms between links to follow them.
Here the prior is a real prior (ε = 10 %: a URDF from CAD), far looser than what the
data determine well (σβ of the significant β ≪ 1 %), and it decides what the data
cannot see or see only weakly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import scipy.linalg
from numpy.typing import NDArray

from proprio.identification.base import BaseParameters
from proprio.identification.model import POSITIVE_JOINT_PARAMETERS, IdentificationModel

_REVERSE = np.eye(4)[::-1]
# J(π) = Σ_k π_k·_PSEUDO[k]: the pseudo-inertia is linear in the 10 dynamic parameters
_PSEUDO = np.stack([pin.PseudoInertia.FromDynamicParameters(e).toMatrix() for e in np.eye(10)])
# the prior's relative standard deviation (λ = 1/ε²): link inertias from CAD, armature and friction from a data sheet
DEFAULT_PRIOR_REL_STD = 0.1
# a degenerate prior body (a rod, a point mass, massless) is first made positive definite:
# eigenvalues of its pseudo-inertia floored at this fraction of its largest (of the largest
# body's, for a massless one)
PRIOR_EIG_FLOOR = 1e-4
# armature and friction priors ≤ 0 (unknown) are taken as this (kg·m², N·m, N·m·s/rad)
PRIOR_JOINT_FLOOR = 1e-3
# the smallest standard deviation of a joint's constant-torque prior (N·m)
OFFSET_PRIOR_STD_FLOOR_NM = 1.0


def pseudo_inertia(pi: NDArray[np.float64]) -> NDArray[np.float64]:
    """The 4×4 pseudo-inertia of a body's 10 dynamic parameters (kg, kg·m, kg·m²)."""
    return np.asarray(np.einsum("k,kij->ij", np.asarray(pi, dtype=float), _PSEUDO))


def dynamic_parameters(J: NDArray[np.float64]) -> NDArray[np.float64]:
    """The 10 dynamic parameters of a (symmetric) 4×4 pseudo-inertia (inverse of :func:`pseudo_inertia`)."""
    return np.asarray(np.linalg.lstsq(_PSEUDO.reshape(10, 16).T, np.asarray(J, dtype=float).reshape(16), rcond=None)[0])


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


def offset_prior_std(idm: IdentificationModel, theta_prior: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per joint, the standard deviation of the constant torque's Gaussian prior (N·m): the
    prior's Coulomb friction, at least :data:`OFFSET_PRIOR_STD_FLOOR_NM`."""
    return np.maximum(idm.coulomb(theta_prior), OFFSET_PRIOR_STD_FLOOR_NM)


def prior_scale(idm: IdentificationModel, theta_prior: NDArray[np.float64]) -> NDArray[np.float64]:
    """The scale of each parameter in a relative distance to the prior: |θ₀|, floored per body at
    1 % of its largest value (so small parameters stay small) and at 1e-3 for the joints'; an
    offset's is that of its Gaussian prior (see the module docstring)."""
    s = np.abs(theta_prior).astype(float)
    for i in range(idm.nb):
        blk = slice(10 * i, 10 * i + 10)
        s[blk] = np.maximum(s[blk], 0.01 * max(float(s[blk].max()), 1e-6))
    b0 = 10 * idm.nb
    s[b0:] = np.maximum(s[b0:], 1e-3)
    s[b0 + POSITIVE_JOINT_PARAMETERS * idm.n :] = np.maximum(np.abs(idm.offset(theta_prior)), offset_prior_std(idm, theta_prior))
    return s


def prior_pseudo_inertias(idm: IdentificationModel, theta_prior: NDArray[np.float64]) -> NDArray[np.float64]:
    """(nb, 4, 4) the prior's pseudo-inertias, made positive definite (:data:`PRIOR_EIG_FLOOR`)."""
    Js = np.stack([pseudo_inertia(idm.body(theta_prior, i)) for i in range(idm.nb)])
    eig = [np.linalg.eigh(J) for J in Js]
    largest = max(max(float(w.max()) for w, _ in eig), 1e-9)
    out = np.empty_like(Js)
    for i, (w, V) in enumerate(eig):
        floor = PRIOR_EIG_FLOOR * (float(w.max()) if w.max() > PRIOR_EIG_FLOOR * largest else largest)
        out[i] = (V * np.maximum(w, floor)) @ V.T
    return out


@dataclass
class ConsistentFit:
    theta: NDArray[np.float64]
    beta_error_sigma_max: float  # max |T·θ − β| / σβ
    beta_error_sigma_rms: float
    success: bool
    message: str
    iterations: int = 0
    prior_divergence: float = 0.0  # Σ D(J‖J0) + Σ d(a‖a0) at θ (dimensionless; ≈ ½ Σ relative deviation²)


def consistent_full(
    idm: IdentificationModel,
    base: BaseParameters,
    beta: NDArray[np.float64],
    beta_std: NDArray[np.float64],
    theta_prior: NDArray[np.float64],
    prior_rel_std: float = DEFAULT_PRIOR_REL_STD,
    max_iterations: int = 200,
) -> ConsistentFit:
    """The physically consistent θ (every tree body a real rigid body, armature and friction > 0)
    maximizing the posterior of β (standard deviations ``beta_std``) and a prior at ``theta_prior``
    of relative standard deviation ``prior_rel_std`` (see the module docstring)."""
    nb, p, n = idm.nb, idm.p, idm.n
    b0 = 10 * nb  # θ[b0:b0+npos] armature and friction (> 0), θ[b0+npos:] the offsets
    npos = POSITIVE_JOINT_PARAMETERS * n
    lam = 1.0 / prior_rel_std**2
    sl = np.sqrt(lam)
    T = base.matrix(p)
    sig = np.maximum(np.asarray(beta_std, dtype=float), 1e-6 * np.maximum(np.abs(beta), 1e-9))
    Ts, bs = T / sig[:, None], beta / sig
    J0 = prior_pseudo_inertias(idm, theta_prior)
    # tr(J0⁻¹·A_k): the linear part of D in each body's parameters
    c = np.einsum("bij,kji->bk", np.linalg.inv(J0), _PSEUDO)
    logdet0 = float(sum(np.linalg.slogdet(J)[1] for J in J0))
    a0 = np.where(theta_prior[b0 : b0 + npos] > 0.0, theta_prior[b0 : b0 + npos], PRIOR_JOINT_FLOOR)
    o0 = theta_prior[b0 + npos :].astype(float)
    so = offset_prior_std(idm, theta_prior)

    def chol(theta: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """Cholesky factors of the bodies' pseudo-inertias, None outside the domain."""
        if (theta[b0 : b0 + npos] <= 0.0).any():
            return None
        try:
            return np.asarray(np.linalg.cholesky(np.einsum("bk,kij->bij", theta[: 10 * nb].reshape(nb, 10), _PSEUDO)))
        except np.linalg.LinAlgError:
            return None

    def divergence(theta: NDArray[np.float64], L: NDArray[np.float64]) -> float:
        logdet = 2.0 * float(np.log(np.diagonal(L, axis1=1, axis2=2)).sum())
        ra = theta[b0 : b0 + npos] / a0
        return float((c * theta[:b0].reshape(nb, 10)).sum()) - logdet + logdet0 - 4.0 * nb + float((ra - np.log(ra) - 1.0).sum())

    def offset_term(theta: NDArray[np.float64]) -> float:
        return 0.5 * float((((theta[b0 + npos :] - o0) / so) ** 2).sum())

    def objective(theta: NDArray[np.float64]) -> tuple[float, NDArray[np.float64] | None]:
        L = chol(theta)
        if L is None:
            return np.inf, None
        r = Ts @ theta - bs
        return 0.5 * float(r @ r) + lam * divergence(theta, L) + offset_term(theta), L

    theta = np.concatenate([*(dynamic_parameters(J) for J in J0), a0, o0])
    f, L = objective(theta)
    assert L is not None  # the prior made positive definite is inside the domain
    eye16 = np.eye(4).reshape(16)
    success, message, it = False, f"no convergence in {max_iterations} Newton iterations", 0
    for it in range(1, max_iterations + 1):
        # Newton step as a linear least squares (better conditioned than the normal equations):
        # the Hessian of the prior term is Gᵀ·G, G's columns vec(L⁻¹·A_k·L⁻ᵀ) per body (J = L·Lᵀ),
        # and its gradient Gᵀ·u
        G = np.zeros((16 * nb + npos + n, p))
        u = np.zeros(16 * nb + npos + n)
        r = Ts @ theta - bs
        g = Ts.T @ r
        for b in range(nb):
            Li = scipy.linalg.solve_triangular(L[b], np.eye(4), lower=True)
            Gb = np.einsum("ij,kjl,ml->kim", Li, _PSEUDO, Li).reshape(10, 16).T
            gb = lam * (c[b] - Gb.T @ eye16)  # ∂D/∂π_k = tr(J0⁻¹A_k) − tr(J⁻¹A_k)
            g[10 * b : 10 * b + 10] += gb
            G[16 * b : 16 * b + 16, 10 * b : 10 * b + 10] = sl * Gb
            u[16 * b : 16 * b + 16] = np.linalg.lstsq(sl * Gb.T, gb, rcond=None)[0]
        a = theta[b0 : b0 + npos]
        ga = lam * (1.0 / a0 - 1.0 / a)
        g[b0 : b0 + npos] += ga
        G[16 * nb : 16 * nb + npos, b0 : b0 + npos] = np.diag(sl / a)
        u[16 * nb : 16 * nb + npos] = ga * a / sl
        do = (theta[b0 + npos :] - o0) / so  # the offsets' prior: quadratic, its Newton rows exact
        g[b0 + npos :] += do / so
        G[16 * nb + npos :, b0 + npos :] = np.diag(1.0 / so)
        u[16 * nb + npos :] = do
        step = np.linalg.lstsq(np.vstack([Ts, G]), -np.concatenate([r, u]), rcond=None)[0]
        decrement = -float(g @ step)  # Newton decrement², ≈ 2·(f − f*) near the optimum
        if decrement <= 1e-10 * max(1.0, abs(f)):
            success, message = True, f"converged in {it - 1} Newton iterations"
            break
        t = 1.0
        while True:
            fn, Ln = objective(theta + t * step)
            if fn <= f - 0.25 * t * decrement:
                break
            t *= 0.5
            if t < 1e-12:
                break
        if t < 1e-12:  # no further decrease representable: at the optimum to rounding
            success, message = decrement <= 1e-6 * max(1.0, abs(f)), f"line search stalled after {it} Newton iterations (decrement {decrement:.3g})"
            break
        assert Ln is not None  # a decrease means inside the domain
        theta, f, L = theta + t * step, fn, Ln
    err = np.abs(T @ theta - beta) / sig
    return ConsistentFit(theta.copy(), float(err.max()), float(np.sqrt(np.mean(err**2))), bool(success), message, it, divergence(theta, L))
