"""Base parameters: the identifiable combinations of θ, by QR with column pivoting.

Columns of the stacked regressor W that are linear combinations of others (a
body's parameters that never move, parameters only seen through a sum) are found
numerically on random samples (Gautier's method): W·P = Q·R, rank r from R's
diagonal, then with W = [W_b W_d] (independent, dependent columns)
W_d = W_b·K, K = R₁⁻¹R₂, so W·θ = W_b·β with β = θ_b + K·θ_d.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from proprio.identification.model import IdentificationModel


@dataclass(frozen=True)
class BaseParameters:
    independent: NDArray[np.int64]  # indices of θ that are base parameters (with K's combinations)
    dependent: NDArray[np.int64]
    K: NDArray[np.float64]  # (r × p−r)
    names: tuple[str, ...]  # readable: "j2.mcx + 0.4·j3.m + ..."

    @property
    def r(self) -> int:
        return len(self.independent)

    def project(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        """β of a full θ."""
        return theta[self.independent] + self.K @ theta[self.dependent]

    def columns(self, W: NDArray[np.float64]) -> NDArray[np.float64]:
        return W[:, self.independent]

    def matrix(self, p: int) -> NDArray[np.float64]:
        """T (r × p) with β = T·θ."""
        T = np.zeros((self.r, p))
        T[np.arange(self.r), self.independent] = 1.0
        T[:, self.dependent] = self.K
        return T

    def seen(self, p: int, tol: float = 1e-9) -> NDArray[np.str_]:
        """What the data can say about each of the ``p`` full parameters, from the structure alone:
        ``"identified"`` (θ_i is a combination of the base parameters: the data fix it),
        ``"in_combinations"`` (it enters β only in sums with others: the data fix the sums, the
        prior splits them), ``"unobserved"`` (it enters no base parameter: its value is the prior's,
        e.g. the mass of a body turning about a vertical first axis)."""
        T = self.matrix(p)
        _, sv, Vt = np.linalg.svd(T, full_matrices=False)
        V = Vt[sv > tol * sv.max()]
        in_rows = np.einsum("ki,ki->i", V, V)  # ‖P·e_i‖², P the projector on T's row space
        out = np.full(p, "in_combinations", dtype="<U15")
        out[in_rows > 1.0 - 1e-8] = "identified"
        out[np.abs(T).max(axis=0) == 0.0] = "unobserved"
        return out


def random_states(idm: IdentificationModel, samples: int, rng: np.random.Generator) -> tuple[NDArray[np.float64], ...]:
    lo, hi, _ = idm.robot.limits()
    q = rng.uniform(lo, hi, (samples, idm.n))
    dq = rng.uniform(-2.0, 2.0, (samples, idm.n))
    ddq = rng.uniform(-5.0, 5.0, (samples, idm.n))
    return q, dq, ddq


def base_parameters(idm: IdentificationModel, samples: int = 300, seed: int = 0, rel_tol: float = 1e-8) -> BaseParameters:
    """Base parameters of the model's structure (independent of its parameter values)."""
    W = idm.stack(*random_states(idm, samples, np.random.default_rng(seed)))
    _, R, perm = scipy.linalg.qr(W, mode="economic", pivoting=True)
    diag = np.abs(np.diag(R))
    r = int((diag > rel_tol * diag[0]).sum())
    ib, id_ = perm[:r], perm[r:]
    K = scipy.linalg.solve_triangular(R[:r, :r], R[:r, r:]) if id_.size else np.zeros((r, 0))
    K[np.abs(K) < 1e-10] = 0.0
    names = []
    for row, i in enumerate(ib):
        terms = [idm.names[i]] + [f"{K[row, c]:+.4g}·{idm.names[j]}" for c, j in enumerate(id_) if K[row, c] != 0.0]
        names.append(" ".join(terms))
    # keep θ's order among the base parameters (readable reports)
    order = np.argsort(ib)
    return BaseParameters(ib[order], id_, K[order], tuple(names[o] for o in order))
