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

:class:`WrenchFrame` re-expresses that wrench in the frame a user chose
(``estimator.wrench.frame``): the tip's own axes, the base, or any URDF frame.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from proprio.estimator import kernels
from proprio.estimator.errors import ModelError
from proprio.estimator.model import RobotModel

WORLD_ALIGNED = "world_aligned"
TIP = "tip"
BASE = "base"
FRAME_KINDS = (WORLD_ALIGNED, TIP, BASE)  # or the name of any URDF frame (link or joint)


class WrenchMap:
    """:param use_kernels: ``mode="force"`` in :mod:`estimator._kernels` (default: where built and
    not disabled, see :mod:`estimator.kernels`)."""

    def __init__(
        self,
        robot: RobotModel,
        max_damping: float,
        singular_threshold: float,
        mode: str = "wrench",
        joint_torque_std_nm: NDArray[np.float64] | None = None,
        use_kernels: bool | None = None,
    ) -> None:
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
        self._kernel = None
        if mode == "force" and (kernels.enabled() if use_kernels is None else use_kernels) and kernels.kernels is not None:
            self._kernel = kernels.kernels.ForceMapKernel(self.w_sqrt.tolist(), self.lambda_max_sq, self.eps, self.wrench)

    @property
    def compiled(self) -> bool:
        """True if the compiled kernel (:mod:`estimator.kernels`) does this object's arithmetic."""
        return self._kernel is not None

    def update(self, q_rad: NDArray[np.float64], tau_ext_nm: NDArray[np.float64]) -> bool:
        """Fill ``wrench`` and ``condition``; False if the SVD failed or the result is not finite."""
        jac = self.robot.frame_jacobian(self.data, q_rad, self.tip)
        return self._map(jac, tau_ext_nm)

    def operator(self, q_rad: NDArray[np.float64], out: NDArray[np.float64]) -> bool:
        """The map's linear operator W at ``q_rad`` into ``out`` (6 × n): wrench = W τ̂ext (in
        ``force`` mode the torque rows are 0).  Column j is this map applied to the unit torque
        on joint j, by the same arithmetic as :meth:`update` (so the two cannot disagree);
        ``wrench`` is left as it was.  False if the map fails at this q."""
        jac = self.robot.frame_jacobian(self.data, q_rad, self.tip)
        kept = self.wrench.copy()
        unit = np.zeros(out.shape[1])
        ok = True
        for j in range(out.shape[1]):
            unit[j] = 1.0
            ok = self._map(jac, unit) and ok
            out[:, j] = self.wrench
            unit[j] = 0.0
        self.wrench[:] = kept
        return ok

    def _map(self, jac: NDArray[np.float64], tau_ext_nm: NDArray[np.float64]) -> bool:
        if self.mode == "force":
            kernel = self._kernel
            if kernel is not None:
                ok: bool = kernel.update(jac, tau_ext_nm)
                self.sigma_min = kernel.sigma_min
                self.condition = kernel.condition
                return ok
            return self._update_force(jac[:3], tau_ext_nm)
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
        gain = s / (s * s + lam_sq) if lam_sq > 0.0 else 1.0 / np.maximum(s, 1e-300)
        np.dot(u, gain * (vt @ tau_ext_nm), out=self.wrench)
        return bool(np.isfinite(self.wrench).all())

    def _update_force(self, jl: NDArray[np.float64], tau_ext_nm: NDArray[np.float64]) -> bool:
        """The point-contact map with 3×3 algebra in closed form: σ² are the eigenvalues of
        J_lin·J_linᵀ (symmetric 3×3, trigonometric solution), and the weighted damped normal
        equations (Ã Ãᵀ + λ²I) F = Ã W½τ, Ã = J_lin W½, are solved by the adjugate.  Same
        result as SVD + ``np.linalg.solve`` (tested to 1e-9), measured ~3× faster: at this size
        the LAPACK calls' overhead is most of the cost."""
        (a00, a01, a02), (_, a11, a12), (_, _, a22) = (jl @ jl.T).tolist()
        l_max, l_min = _sym3_eig_extremes(a00, a01, a02, a11, a12, a22)
        smin = math.sqrt(l_min) if l_min > 0.0 else 0.0
        smax = math.sqrt(l_max) if l_max > 0.0 else 0.0
        self.sigma_min = smin
        self.condition = smax / smin if smin > 0.0 else float("inf")
        lam_sq = self.lambda_max_sq * (1.0 - (smin / self.eps) ** 2) if smin < self.eps else 0.0
        jw = jl * self.w_sqrt
        np.multiply(tau_ext_nm, self.w_sqrt, out=self._tau_w)
        (b00, b01, b02), (_, b11, b12), (_, _, b22) = (jw @ jw.T).tolist()
        r0, r1, r2 = (jw @ self._tau_w).tolist()
        b00 += lam_sq
        b11 += lam_sq
        b22 += lam_sq
        c00 = b11 * b22 - b12 * b12
        c01 = b02 * b12 - b01 * b22
        c02 = b01 * b12 - b02 * b11
        det = b00 * c00 + b01 * c01 + b02 * c02
        w = self.wrench
        if not det > 1e-300 * max(b00 * b11 * b22, 1e-300):  # singular (or NaN): no force can be fitted
            w[:] = 0.0
            return False
        c11 = b00 * b22 - b02 * b02
        c12 = b01 * b02 - b00 * b12
        c22 = b00 * b11 - b01 * b01
        inv = 1.0 / det
        w[0] = (c00 * r0 + c01 * r1 + c02 * r2) * inv
        w[1] = (c01 * r0 + c11 * r1 + c12 * r2) * inv
        w[2] = (c02 * r0 + c12 * r1 + c22 * r2) * inv
        w[3] = w[4] = w[5] = 0.0
        if math.isfinite(w[0]) and math.isfinite(w[1]) and math.isfinite(w[2]):
            return True
        w[:3] = 0.0
        return False


def _sym3_eig_extremes(a00: float, a01: float, a02: float, a11: float, a12: float, a22: float) -> tuple[float, float]:
    """Largest and smallest eigenvalue of a symmetric 3×3 matrix (Smith, 1961)."""
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    if p1 == 0.0:
        return max(a00, a11, a22), min(a00, a11, a22)
    d0, d1, d2 = a00 - q, a11 - q, a22 - q
    p = math.sqrt((d0 * d0 + d1 * d1 + d2 * d2 + 2.0 * p1) / 6.0)
    if p == 0.0:
        return q, q
    inv_p = 1.0 / p
    b00, b11, b22, b01, b02, b12 = d0 * inv_p, d1 * inv_p, d2 * inv_p, a01 * inv_p, a02 * inv_p, a12 * inv_p
    r = 0.5 * (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02))
    r = -1.0 if r < -1.0 else (1.0 if r > 1.0 else r)
    phi = math.acos(r) / 3.0
    return q + 2.0 * p * math.cos(phi), q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)


class WrenchFrame:
    """The tip wrench (at the tip origin, world axes: :class:`WrenchMap`'s) expressed in the
    frame ``target`` names: ``"world_aligned"`` (unchanged), ``"tip"`` (the tip origin, the
    tip's own axes, as a wrist F/T sensor reports), ``"base"`` (the model's root: its origin
    and axes, the moment taken about the base) or a URDF frame's name (its origin and axes).

    With F's origin p_F and rotation R_F (world ← F): f_F = R_Fᵀ f and m_F = R_Fᵀ (m + (p_tip −
    p_F) × f), the same wrench as a force acting along the same line.  ``data`` is the wrench
    map's Pinocchio data after its :meth:`WrenchMap.update` at the same q (its joint and tip
    placements are that q's); a frame off the tip's chain has its joints' placements computed
    here.  Forces in N, moments in N·m.

    :raises ModelError: ``target`` is neither a kind nor a frame of the model."""

    def __init__(self, robot: RobotModel, data: pin.Data, target: str) -> None:
        self.robot = robot
        self.data = data
        self.target = target
        self.identity = target == WORLD_ALIGNED
        model = robot.model
        if target in (WORLD_ALIGNED, TIP):
            self.frame_id = robot.tip_frame_id
        elif target == BASE:
            self.frame_id = 0  # the universe frame: the fixed base's root
        elif model.existFrame(target):
            self.frame_id = int(model.getFrameId(target))
        else:
            raise ModelError(f"{target!r} is none of {', '.join(FRAME_KINDS)} and no frame of the URDF")
        tip_joint = model.frames[robot.tip_frame_id].parentJoint
        frame_joint = model.frames[self.frame_id].parentJoint
        # Pinocchio's frame Jacobian places the joints that carry the tip; another branch's are stale
        self._needs_kinematics = frame_joint not in set(model.supports[tip_joint])
        self._tree_q = np.zeros(model.nq)

    def express(self, q_rad: NDArray[np.float64], wrench: NDArray[np.float64], out: NDArray[np.float64]) -> None:
        """``out`` ← ``wrench`` (fx fy fz tx ty tz, tip origin, world axes) in the target frame
        at joint positions ``q_rad`` (rad, the actuated coordinates)."""
        if self.identity:
            out[:] = wrench
            return
        model, data = self.robot.model, self.data
        tip = data.oMf[self.robot.tip_frame_id]
        if self.target == TIP:
            rot = tip.rotation
            out[:3] = rot.T @ wrench[:3]
            out[3:] = rot.T @ wrench[3:]
            return
        fx, fy, fz, mx, my, mz = wrench.tolist()
        rx, ry, rz = tip.translation.tolist()
        if self.target == BASE:  # the universe frame: origin 0, world axes
            out[:] = (fx, fy, fz, mx + ry * fz - rz * fy, my + rz * fx - rx * fz, mz + rx * fy - ry * fx)
            return
        if self._needs_kinematics:
            G = self.robot.G
            self._tree_q[:] = q_rad if G is None else G @ q_rad
            pin.forwardKinematics(model, data, self._tree_q)
        frame = pin.updateFramePlacement(model, data, self.frame_id)
        px, py, pz = frame.translation.tolist()
        rx, ry, rz = rx - px, ry - py, rz - pz  # from F's origin to the tip
        rot_t = frame.rotation.T
        out[:3] = rot_t @ wrench[:3]
        out[3:] = rot_t @ (mx + ry * fz - rz * fy, my + rz * fx - rx * fz, mz + rx * fy - ry * fx)
