"""Joint torques → tip wrench: F̂ = pinv(Jᵀ) τ̂ext by damped least squares.

J is the 6×n tip Jacobian in LOCAL_WORLD_ALIGNED (tip origin, world axes), so F̂
is the wrench applied to the tool at the tip point, in world axes.  From the SVD
J = U Σ Vᵀ:  F̂ = U · diag(σ / (σ² + λ²)) · Vᵀ τ̂ext, with the damping
λ² = λmax²·(1 − (σmin/ε)²) when σmin < ε and 0 otherwise (Nakamura/Maciejewski).
The condition number σmax/σmin (linear rows in m, angular rows in rad) is reported
so the haptic master knows when to trust the estimate.

``mode="force"`` is the point-contact map: the environment touches the tool at
the tip and applies a force but no moment there, so only the 3 linear rows of J
are used and the 3 force components are fitted to all n joint torques by
weighted least squares, F̂ = pinv(W½ J_linᵀ) W½ τ̂ext with W = diag(1/σᵢ²), σᵢ
the expected torque error of joint i (e.g. its unmodelled stiction).  With 6
joints, errors of the wrist joints (short lever arms to the tip) are averaged
down instead of being amplified into large forces, as the full 6-D map must.
The published torques are then 0.  ``mode="wrench"`` is the full 6-D map.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from estimator.model import RobotModel


class WrenchMap:
    def __init__(self, robot: RobotModel, max_damping: float, singular_threshold: float, mode: str = "wrench", joint_torque_std_nm: NDArray[np.float64] | None = None) -> None:
        if mode not in ("wrench", "force"):
            raise ValueError(f"unknown wrench map mode {mode!r}")
        self.rows = 6 if mode == "wrench" else 3
        self.mode = mode
        n = robot.nv
        std = np.ones(n) if joint_torque_std_nm is None else np.asarray(joint_torque_std_nm, dtype=float)
        w_sqrt = 1.0 / std
        self.w_sqrt = w_sqrt / np.sqrt(np.mean(w_sqrt**2))  # RMS 1: weights change the fit, not the scale
        self._tau_w = np.zeros(n)
        self.robot = robot
        self.data = robot.new_data()
        self.tip = robot.tip_frame_id
        self.lambda_max_sq = float(max_damping) ** 2
        self.eps = float(singular_threshold)
        self.wrench = np.zeros(6)  # fx fy fz (N), tx ty tz (N·m)
        self.condition = float("inf")
        self.sigma_min = 0.0

    def update(self, q_rad: NDArray[np.float64], tau_ext_nm: NDArray[np.float64]) -> bool:
        """Fill ``wrench`` and ``condition``; False if the SVD failed or the result is not finite."""
        jac = self.robot.frame_jacobian(self.data, q_rad, self.tip)
        if self.mode == "force":
            jac = jac[:3]
        try:
            u, s, vt = np.linalg.svd(jac, full_matrices=False)
        except np.linalg.LinAlgError:
            self.wrench[:] = 0.0
            self.condition = float("inf")
            return False
        smin = float(s[-1])
        self.sigma_min = smin
        self.condition = float(s[0] / smin) if smin > 0.0 else float("inf")
        # singularity and damping are judged on the geometric Jacobian, unweighted
        lam_sq = self.lambda_max_sq * (1.0 - (smin / self.eps) ** 2) if smin < self.eps else 0.0
        if self.mode == "force":
            # weighted damped least squares: F = (Ã Ãᵀ + λ²I)⁻¹ Ã W½τ with Ã = J_lin W½
            jw = jac * self.w_sqrt
            np.multiply(tau_ext_nm, self.w_sqrt, out=self._tau_w)
            a = jw @ jw.T
            a[np.diag_indices(3)] += lam_sq
            try:
                self.wrench[:3] = np.linalg.solve(a, jw @ self._tau_w)
            except np.linalg.LinAlgError:
                self.wrench[:] = 0.0
                return False
            self.wrench[3:] = 0.0
            return bool(np.isfinite(self.wrench).all())
        gain = s / (s * s + lam_sq) if lam_sq > 0.0 else 1.0 / np.maximum(s, 1e-300)
        np.dot(u, gain * (vt @ tau_ext_nm), out=self.wrench)
        return bool(np.isfinite(self.wrench).all())
