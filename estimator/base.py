"""The estimator interface and its registry by name (imported lazily).

An estimator turns joint state and measured joint torque into the external joint
torque τ̂ext (N·m), with the sign convention

    H(q)q̈ + C(q,q̇)q̇ + g(q) + τf(q̇) = τm + τext,   τext = J(q)ᵀ F_env

i.e. τext is the torque the environment's wrench F_env (the wrench applied *to*
the tool) produces at the joints.  ``update`` never raises and never allocates
beyond numpy temporaries; it writes into a preallocated output and returns
whether the result is finite.
"""

from __future__ import annotations

import importlib
from typing import Any, Literal, Protocol, get_args

import numpy as np
from numpy.typing import NDArray


class Estimator(Protocol):
    tau_ext_nm: NDArray[np.float64]  # output, preallocated, length nv

    def reset(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64]) -> None:
        """Restart from the given state (estimate 0)."""

    def update(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64], tau_m_nm: NDArray[np.float64], dt_s: float) -> bool:
        """Advance one control cycle of ``dt_s`` seconds; fill ``tau_ext_nm``; False if not finite."""


# The one list of estimator names: the config's ``estimator.kind``, the CLI's choices
# and the benchmarks all take it from here (the default first).
EstimatorKind = Literal["momentum", "direct", "luenberger", "sliding"]

# name -> "module:Class"; modules are imported only when their estimator is chosen
ESTIMATORS: dict[str, str] = {
    "momentum": "proprio.estimator.momentum:MomentumObserver",
    "direct": "proprio.estimator.direct:DirectEstimator",
    "luenberger": "proprio.estimator.luenberger:StateObserver",
    "sliding": "proprio.estimator.luenberger:StateObserver",
}


ESTIMATOR_NAMES: tuple[str, ...] = get_args(EstimatorKind)


def estimator_class(name: str) -> Any:
    try:
        target = ESTIMATORS[name]
    except KeyError:
        raise ValueError(f"unknown estimator {name!r}; known: {sorted(ESTIMATORS)}") from None
    module, cls = target.split(":")
    return getattr(importlib.import_module(module), cls)
