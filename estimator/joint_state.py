"""Raw decoded signals → joint state (q, q̇) and measured joint torque τm.

Calibration q = scale·raw + offset; q̇ from the causal Savitzky-Golay
differentiator over each joint's recent raw positions (sampled at the sensor
period); τm from each joint's actuator model.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from proprio.estimator import kernels
from proprio.estimator.actuators import Actuator, Electric, LinearCylinder, RotaryVane
from proprio.estimator.differentiation import causal_sg_coefficients


def _kernel_actuator(act: Actuator) -> tuple[int, list[float]] | None:
    """(kind code, 5 parameters) of an actuator the compiled kernel implements, else None."""
    t = type(act)
    if t is RotaryVane:
        return 0, [act.d, 0.0, 0.0, 0.0, 0.0]  # type: ignore[attr-defined]
    if t is LinearCylinder:
        return 1, [act.area_a, act.area_b, act.a, act.b, act.theta0]  # type: ignore[attr-defined]
    if t is Electric:
        return 2, [act.k, 0.0, 0.0, 0.0, 0.0]  # type: ignore[attr-defined]
    return None


class JointStateBuilder:
    def __init__(
        self,
        actuators: Sequence[Actuator],
        position_scale: Sequence[float],
        position_offset_rad: Sequence[float],
        velocity_window: int,
        velocity_polyorder: int,
        sample_period_s: float,
        use_kernels: bool | None = None,
    ) -> None:
        """:param use_kernels: compute in :mod:`estimator._kernels` (default: where built and not
        disabled, see :mod:`estimator.kernels`); an actuator it does not know keeps Python."""
        n = len(actuators)
        self.actuators = list(actuators)
        self.scale = np.asarray(position_scale, dtype=float)
        self.offset = np.asarray(position_offset_rad, dtype=float)
        self.window = int(velocity_window)
        self.coeffs = causal_sg_coefficients(velocity_window, velocity_polyorder, 1, sample_period_s)
        self.q_rad = np.zeros(n)
        self.dq_rad_s = np.zeros(n)
        self.tau_m_nm = np.zeros(n)
        self._kernel = None
        acts = [_kernel_actuator(a) for a in self.actuators]
        known = [a for a in acts if a is not None]
        if (kernels.enabled() if use_kernels is None else use_kernels) and kernels.kernels is not None and len(known) == len(acts):
            self._kernel = kernels.kernels.JointStateKernel(
                self.coeffs.tolist(),
                self.scale.tolist(),
                self.offset.tolist(),
                [a[0] for a in known],
                [a[1] for a in known],
                self.q_rad,
                self.dq_rad_s,
                self.tau_m_nm,
            )

    @property
    def compiled(self) -> bool:
        """True if the compiled kernel (:mod:`estimator.kernels`) does this object's arithmetic."""
        return self._kernel is not None

    def update(
        self,
        position_history: NDArray[np.float64],
        p_a_pa: NDArray[np.float64],
        p_b_pa: NDArray[np.float64],
        current_a: NDArray[np.float64],
    ) -> None:
        """``position_history``: (n, ≥window) raw positions, newest last."""
        if self._kernel is not None:
            self._kernel.update(position_history, p_a_pa, p_b_pa, current_a)
            return
        hist = position_history[:, -self.window :]
        np.multiply(hist[:, -1], self.scale, out=self.q_rad)
        self.q_rad += self.offset
        np.dot(hist, self.coeffs, out=self.dq_rad_s)
        self.dq_rad_s *= self.scale
        # on Python floats (indexing a numpy array yields a numpy scalar, ~10× slower in scalar math)
        self.tau_m_nm[:] = [
            act.torque_nm(q, pa, pb, cur)
            for act, q, pa, pb, cur in zip(self.actuators, self.q_rad.tolist(), p_a_pa.tolist(), p_b_pa.tolist(), current_a.tolist())
        ]
