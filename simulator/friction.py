"""The plant's friction models, one state per joint (vectorized over joints).

LuGre (Canudas de Wit et al., 1995): a bristle state z per joint,
    g(v)  = Fc + (Fs − Fc)·exp(−(v/vs)²)          (Stribeck curve)
    ż     = v − σ0·|v|·z / g(v)
    τf    = σ0·z + σ1·ż + σ2·v
At rest z (hence τf) holds whatever value the history left, up to the breakaway
level: real stiction, unobservable from joint signals.  z is advanced with the
implicit update z⁺ = (z + v·dt) / (1 + dt·σ0·|v|/g(v)), stable for any step.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


class LuGreFriction:
    def __init__(
        self,
        coulomb_nm: NDArray[np.float64],
        static_nm: NDArray[np.float64],
        viscous_nm_s_per_rad: NDArray[np.float64],
        stribeck_velocity_rad_s: NDArray[np.float64],
        stiffness_nm_per_rad: NDArray[np.float64],
        damping_nm_s_per_rad: NDArray[np.float64],
    ) -> None:
        self.fc = np.asarray(coulomb_nm, dtype=float)
        self.fs = np.maximum(np.asarray(static_nm, dtype=float), self.fc)
        self.fv = np.asarray(viscous_nm_s_per_rad, dtype=float)
        self.vs = np.asarray(stribeck_velocity_rad_s, dtype=float)
        self.sigma0 = np.asarray(stiffness_nm_per_rad, dtype=float)
        self.sigma1 = np.asarray(damping_nm_s_per_rad, dtype=float)
        self.z = np.zeros_like(self.fc)
        self.torque = np.zeros_like(self.fc)

    def reset(self) -> None:
        self.z[:] = 0.0

    def step(self, v: NDArray[np.float64], dt_s: float) -> NDArray[np.float64]:
        """Advance the bristle state over ``dt_s`` at joint velocity ``v``; return τf (N·m)."""
        g = self.fc + (self.fs - self.fc) * np.exp(-np.square(v / self.vs))
        g = np.maximum(g, 1e-9)
        z_new = (self.z + v * dt_s) / (1.0 + dt_s * self.sigma0 * np.abs(v) / g)
        zdot = (z_new - self.z) / dt_s
        self.z = z_new
        np.copyto(self.torque, self.sigma0 * z_new + self.sigma1 * zdot + self.fv * v)
        return self.torque


class SmoothFriction:
    """Exactly the estimator's model: Fc·tanh(v/vs) + Fv·v (for closed, model-exact tests)."""

    def __init__(self, coulomb_nm: NDArray[np.float64], viscous_nm_s_per_rad: NDArray[np.float64], smooth_velocity_rad_s: NDArray[np.float64]) -> None:
        self.fc = np.asarray(coulomb_nm, dtype=float)
        self.fv = np.asarray(viscous_nm_s_per_rad, dtype=float)
        self.vs = np.asarray(smooth_velocity_rad_s, dtype=float)
        self.torque = np.zeros_like(self.fc)

    def reset(self) -> None:
        pass

    def step(self, v: NDArray[np.float64], dt_s: float) -> NDArray[np.float64]:
        np.copyto(self.torque, self.fc * np.tanh(v / self.vs) + self.fv * v)
        return self.torque


class MixedFriction:
    """Per-joint choice between LuGre and smooth, combined into one vector."""

    def __init__(self, lugre: LuGreFriction, smooth: SmoothFriction, use_lugre: NDArray[np.bool_]) -> None:
        self.lugre = lugre
        self.smooth = smooth
        self.use_lugre = np.asarray(use_lugre, dtype=bool)
        self.torque = np.zeros(self.use_lugre.shape)

    def reset(self) -> None:
        self.lugre.reset()

    def step(self, v: NDArray[np.float64], dt_s: float) -> NDArray[np.float64]:
        a = self.lugre.step(v, dt_s)
        b = self.smooth.step(v, dt_s)
        np.copyto(self.torque, np.where(self.use_lugre, a, b))
        return self.torque
