"""Joint torques → tip wrench: F̂ = pinv(Jᵀ) τ̂ext by damped least squares.

J is the 6×n tip Jacobian in LOCAL_WORLD_ALIGNED (tip origin, world axes), so F̂
is the wrench applied to the tool at the tip point, in world axes.  From the SVD
J = U Σ Vᵀ:  F̂ = U · diag(σ / (σ² + λ²)) · Vᵀ τ̂ext, with the damping
λ² = λmax²·(1 − (σmin/ε)²) when σmin < ε and 0 otherwise (Nakamura/Maciejewski).
The condition number σmax/σmin (linear rows in m, angular rows in rad) is reported
so the haptic master knows when to trust the estimate.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from estimator.model import RobotModel


class WrenchMap:
    def __init__(self, robot: RobotModel, max_damping: float, singular_threshold: float) -> None:
        self.model = robot.model
        self.data = robot.new_data()
        self.tip = robot.tip_frame_id
        self.lambda_max_sq = float(max_damping) ** 2
        self.eps = float(singular_threshold)
        self.wrench = np.zeros(6)  # fx fy fz (N), tx ty tz (N·m)
        self.condition = float("inf")
        self.sigma_min = 0.0

    def update(self, q_rad: NDArray[np.float64], tau_ext_nm: NDArray[np.float64]) -> bool:
        """Fill ``wrench`` and ``condition``; False if the SVD failed or the result is not finite."""
        jac = pin.computeFrameJacobian(self.model, self.data, q_rad, self.tip, pin.LOCAL_WORLD_ALIGNED)
        try:
            u, s, vt = np.linalg.svd(jac, full_matrices=False)
        except np.linalg.LinAlgError:
            self.wrench[:] = 0.0
            self.condition = float("inf")
            return False
        smin = float(s[-1])
        self.sigma_min = smin
        self.condition = float(s[0] / smin) if smin > 0.0 else float("inf")
        lam_sq = self.lambda_max_sq * (1.0 - (smin / self.eps) ** 2) if smin < self.eps else 0.0
        gain = s / (s * s + lam_sq) if lam_sq > 0.0 else 1.0 / np.maximum(s, 1e-300)
        np.dot(u, gain * (vt @ tau_ext_nm), out=self.wrench)
        return bool(np.isfinite(self.wrench).all())
