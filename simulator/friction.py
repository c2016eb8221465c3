"""The plant's friction models, one state per joint (vectorized over joints).

LuGre (Canudas de Wit et al., 1995): a bristle state z per joint,
    g(v)  = Fc + (Fs − Fc)·exp(−(v/vs)²)          (Stribeck curve)
    ż     = v − σ0·|v|·z / g(v)
    τf    = σ0·z + σ1·ż + σ2·v
At rest z (hence τf) holds whatever value the history left, up to the breakaway
level: real stiction, unobservable from joint signals.  z is advanced with the
implicit update z⁺ = (z + v·dt) / (1 + dt·σ0·|v|/g(v)), stable for any step.

The models step on Python floats, joint by joint: for the few joints of an arm this is
~4× cheaper than numpy's fixed cost per call (26 → 6 µs a LuGre step on a 2-core
VM).
``z`` and ``torque`` read out as arrays.
"""

from __future__ import annotations

import math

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
        self._rows = list(zip(self.fc.tolist(), (self.fs - self.fc).tolist(), self.fv.tolist(), self.vs.tolist(), self.sigma0.tolist(), self.sigma1.tolist()))
        self._z = [0.0] * len(self._rows)
        self._torque = [0.0] * len(self._rows)

    @property
    def z(self) -> NDArray[np.float64]:
        """The bristle states (rad)."""
        return np.array(self._z)

    @property
    def torque(self) -> NDArray[np.float64]:
        """τf of the last step (N·m)."""
        return np.array(self._torque)

    def reset(self) -> None:
        self._z = [0.0] * len(self._rows)

    def step(self, v: list[float], dt_s: float) -> list[float]:
        """Advance the bristle state over ``dt_s`` at joint velocities ``v`` (rad/s); return τf (N·m) per joint."""
        z, out, exp = self._z, self._torque, math.exp
        for i, (fc, dfs, fv, vs, sigma0, sigma1) in enumerate(self._rows):
            vi = v[i]
            r = vi / vs
            g = fc + dfs * exp(-(r * r))
            if g < 1e-9:
                g = 1e-9
            z_old = z[i]
            z_new = (z_old + vi * dt_s) / (1.0 + dt_s * sigma0 * abs(vi) / g)
            z[i] = z_new
            out[i] = sigma0 * z_new + sigma1 * ((z_new - z_old) / dt_s) + fv * vi
        return out


class SmoothFriction:
    """Exactly the estimator's model: Fc·tanh(v/vs) + Fv·v (for closed, model-exact tests)."""

    def __init__(self, coulomb_nm: NDArray[np.float64], viscous_nm_s_per_rad: NDArray[np.float64], smooth_velocity_rad_s: NDArray[np.float64]) -> None:
        self.fc = np.asarray(coulomb_nm, dtype=float)
        self.fv = np.asarray(viscous_nm_s_per_rad, dtype=float)
        self.vs = np.asarray(smooth_velocity_rad_s, dtype=float)
        self._rows = list(zip(self.fc.tolist(), self.fv.tolist(), self.vs.tolist()))
        self._torque = [0.0] * len(self._rows)

    @property
    def torque(self) -> NDArray[np.float64]:
        """τf of the last step (N·m)."""
        return np.array(self._torque)

    def reset(self) -> None:
        pass

    def step(self, v: list[float], dt_s: float) -> list[float]:
        """τf (N·m) per joint at joint velocities ``v`` (rad/s)."""
        out, tanh = self._torque, math.tanh
        for i, (fc, fv, vs) in enumerate(self._rows):
            out[i] = fc * tanh(v[i] / vs) + fv * v[i]
        return out


class MixedFriction:
    """Per-joint choice between LuGre and smooth, combined into one vector."""

    def __init__(self, lugre: LuGreFriction, smooth: SmoothFriction, use_lugre: NDArray[np.bool_]) -> None:
        self.lugre = lugre
        self.smooth = smooth
        self.use_lugre = np.asarray(use_lugre, dtype=bool)
        self._pick = self.use_lugre.tolist()
        self._torque = [0.0] * len(self._pick)
        self._last: list[float] = self._torque

    @property
    def torque(self) -> NDArray[np.float64]:
        """τf of the last step (N·m)."""
        return np.array(self._last)

    def reset(self) -> None:
        self.lugre.reset()

    def step(self, v: list[float], dt_s: float) -> list[float]:
        """τf (N·m) per joint: each joint's own model (a model no joint uses is not stepped)."""
        pick = self._pick
        if all(pick):
            out = self.lugre.step(v, dt_s)
        elif not any(pick):
            out = self.smooth.step(v, dt_s)
        else:
            a = self.lugre.step(v, dt_s)
            b = self.smooth.step(v, dt_s)
            out = self._torque
            for i, use in enumerate(pick):
                out[i] = a[i] if use else b[i]
        self._last = out
        return out
