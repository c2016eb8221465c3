"""An honest uncertainty on every sample: the per-axis standard uncertainty of the tip wrench.

What the estimator knows it cannot see, per joint, as a variance of τ̂ext (N·m²):

- **friction**: the model's friction coefficients are known to ± ``friction_share``. A stuck
  joint (slower than its sliding speed) holds any friction within its breakaway band ±b,
  b = ``breakaway_ratio`` × (1 + share) × its Coulomb friction, which the model cannot see at
  rest: uniform in ±b, variance b²/3. A sliding joint's friction is modelled, to within ± share
  of the model's Coulomb + viscous value: variance (share·(Fc + Fv·|q̇|))²/3.
- **the model**: its gravity torque known to ``gravity_share`` (1σ, relative: the mass and
  centre-of-mass error of a URDF from CAD), or a per-joint model torque error (1σ) when one is
  given (e.g. an identification's residual).
- **the sensors**: each pressure and current signal's zero known to ± a share of its DBC range
  (uniform: variance bound²/3), through the actuator's torque per unit of that signal at the
  current pose; and the measured torque's gain known to ± ``torque_gain_share`` (variance
  (share·τm)²/3: a transmitter's gain, a drive's torque constant).
- **noise**: the running variance of τ̂ext about its running mean (what the output jitters by,
  measured online; a transient raises it for as long as it lasts).

These add (independent), and go through the same weighted map as the force: with the map's
linear operator W at q (wrench = W τ̂ext; :meth:`WrenchMap.operator`), and in the published
frame X W, each axis' variance is Σ_j (X W)²_aj σ²_j — the map's independent-error propagation.
σ is recomputed every ``refresh_cycles`` cycles (``estimator.uncertainty.refresh_ms``, 10 ms
by default) and held in between: the operator's n map evaluations and the per-joint terms cost
about 20 µs, which every cycle would pay for a value that changes with the pose and the friction
state, on the time scale of the motion.

An axis the map does not estimate (the torques in ``force`` mode, at the tip) has σ = 0 in the
tip-origin frames: its value 0 is by definition, not by estimation.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from proprio.estimator.actuators import Actuator
from proprio.estimator.model import RobotModel
from proprio.estimator.wrench import WrenchFrame, WrenchMap


class WrenchUncertainty:
    """:param fc, fv: the friction model's Coulomb (N·m) and viscous (N·m·s/rad) per joint.
    :param sliding_speed_rad_s: per joint, the speed from which it counts as sliding.
    :param model_torque_std_nm: per joint, the model's torque error (1σ, N·m); None: from
        ``gravity_share`` × |gravity torque| at the current pose.
    :param extra_std_nm: per joint, a further independent error (1σ, N·m), e.g. a sensor's.
    :param actuators, signal_offset_bound: per joint its actuator model and the ± bound of the zero
        of each of its signals (p_a Pa, p_b Pa, current A; an (n, 3) array, 0 where none).
    :param torque_gain_share: ± bound of the measured torque's relative gain error.
    :param noise_mean_s, noise_var_s: time constants (s) of the running mean and variance of τ̂ext.

    :attr std_world: σ per axis (fx fy fz N, tx ty tz N·m) of the wrench at the tip origin in
        world axes; :attr std_out: the same in the published frame (the same array when that
        frame is world-aligned)."""

    def __init__(
        self,
        robot: RobotModel,
        wrench_map: WrenchMap,
        frame: WrenchFrame | None,
        fc: NDArray[np.float64],
        fv: NDArray[np.float64],
        sliding_speed_rad_s: NDArray[np.float64],
        breakaway_ratio: float,
        friction_share: float,
        gravity_share: float,
        model_torque_std_nm: NDArray[np.float64] | None,
        extra_std_nm: NDArray[np.float64] | None,
        noise_mean_s: float,
        noise_var_s: float,
        refresh_cycles: int,
        actuators: list[Actuator] | None = None,
        signal_offset_bound: NDArray[np.float64] | None = None,
        torque_gain_share: float = 0.0,
    ) -> None:
        n = robot.nv
        self.robot = robot
        self.data = robot.new_data()
        self.wrench_map = wrench_map
        self.frame = frame if frame is not None and not frame.identity else None
        fc = np.abs(np.asarray(fc, dtype=float))
        share = float(friction_share)
        self.stuck_var = (float(breakaway_ratio) * (1.0 + share) * fc) ** 2 / 3.0
        self.slide_fc = share * fc
        self.slide_fv = share * np.abs(np.asarray(fv, dtype=float))
        self.actuators = list(actuators) if actuators is not None else []
        self.signal_offset_var = (
            None if signal_offset_bound is None or not np.any(signal_offset_bound) else np.asarray(signal_offset_bound, dtype=float) ** 2 / 3.0
        )
        self.gain_var = float(torque_gain_share) ** 2 / 3.0
        self.sliding_speed = np.broadcast_to(np.asarray(sliding_speed_rad_s, dtype=float), (n,)).copy()
        self.gravity_share = float(gravity_share)
        self.model_var = None if model_torque_std_nm is None else np.asarray(model_torque_std_nm, dtype=float) ** 2
        self.extra_var = np.zeros(n) if extra_std_nm is None else np.asarray(extra_std_nm, dtype=float) ** 2
        self.noise_mean_s = float(noise_mean_s)
        self.noise_var_s = float(noise_var_s)
        self.refresh_cycles = max(1, int(refresh_cycles))
        self.std_world = np.zeros(6)
        self.std_out = self.std_world if self.frame is None else np.zeros(6)
        self.tau_std_nm = np.zeros(n)  # per joint, the σ that was mapped (N·m)
        self._op = np.zeros((6, n))  # W (world-aligned)
        self._op_out = np.zeros((6, n))  # X W
        self._m_world = np.zeros((6, n))  # W², elementwise
        self._m_out = self._m_world if self.frame is None else np.zeros((6, n))
        self._static_var = self.extra_var.copy()  # model + extra, refreshed with the pose
        self._var = np.zeros(n)
        self._abs_dq = np.zeros(n)
        self._gain = np.zeros(n)
        self._stuck = np.zeros(n, dtype=bool)
        self._mean = np.zeros(n)
        self._noise_var = np.zeros(n)
        self._dev = np.zeros(n)
        self._zero = np.zeros(n)
        self._unit = np.zeros(6)
        self._x = np.zeros((6, 6))  # the frame's linear map of a wrench
        self._s2 = np.zeros(6)
        self._left = 0  # cycles until the next refresh
        self._elapsed_s = 0.0  # since the last refresh
        self._started = False

    def reset(self) -> None:
        """Forget the noise history and refresh on the next update (after an estimator restart)."""
        self._started = False
        self._left = 0

    def _refresh(self, q_rad: NDArray[np.float64]) -> bool:
        if not self.wrench_map.operator(q_rad, self._op):
            return False
        np.square(self._op, out=self._m_world)
        if self.frame is not None:
            # X is linear: its columns are the frame's transform of the unit wrenches (the wrench
            # map's data holds this q's placements after operator())
            for i in range(6):
                self._unit[:] = 0.0
                self._unit[i] = 1.0
                self.frame.express(q_rad, self._unit, self._x[:, i])
            np.dot(self._x, self._op, out=self._op_out)
            np.square(self._op_out, out=self._m_out)
        if self.model_var is not None:
            self._static_var[:] = self.model_var
        else:
            g = self.robot.rnea(self.data, q_rad, self._zero, self._zero)
            self._static_var[:] = (self.gravity_share * g) ** 2
        self._static_var += self.extra_var
        if self.signal_offset_var is not None:  # torque per unit of each signal at this pose (the models are linear in them)
            for j, act in enumerate(self.actuators):
                qj = float(q_rad[j])
                t0 = act.torque_nm(qj, 0.0, 0.0, 0.0)
                sens = (act.torque_nm(qj, 1.0, 0.0, 0.0) - t0, act.torque_nm(qj, 0.0, 1.0, 0.0) - t0, act.torque_nm(qj, 0.0, 0.0, 1.0) - t0)
                v = self.signal_offset_var[j]
                self._static_var[j] += sens[0] ** 2 * v[0] + sens[1] ** 2 * v[1] + sens[2] ** 2 * v[2]
        return True

    def update(
        self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64], tau_m_nm: NDArray[np.float64], tau_ext_nm: NDArray[np.float64], dt_s: float
    ) -> None:
        """One cycle, after the wrench map's update at the same q: every ``refresh_cycles``
        cycles (and on the first after a reset) σ is recomputed into :attr:`std_world` and
        :attr:`std_out`, and held in between; ``tau_m_nm``: the measured joint torques (N·m)."""
        self._left -= 1
        self._elapsed_s += dt_s
        if self._left > 0 and self._started:
            return
        dt_s, self._elapsed_s = self._elapsed_s, 0.0
        if not self._refresh(q_rad):
            self.std_world[:] = np.inf
            if self.frame is not None:
                self.std_out[:] = np.inf
            return  # and again next cycle
        self._left = self.refresh_cycles
        if not self._started:
            self._mean[:] = tau_ext_nm
            self._noise_var[:] = 0.0
            self._started = True
        else:  # running mean and variance about it (first-order, per refresh)
            a_m = dt_s / (self.noise_mean_s + dt_s)
            a_v = dt_s / (self.noise_var_s + dt_s)
            np.subtract(tau_ext_nm, self._mean, out=self._dev)
            self._mean += a_m * self._dev
            np.square(self._dev, out=self._dev)
            self._dev -= self._noise_var
            self._noise_var += a_v * self._dev
        var = self._var
        np.abs(dq_rad_s, out=self._abs_dq)
        np.less(self._abs_dq, self.sliding_speed, out=self._stuck)
        np.multiply(self.slide_fv, self._abs_dq, out=var)
        var += self.slide_fc
        np.square(var, out=var)
        var *= 1.0 / 3.0
        np.copyto(var, self.stuck_var, where=self._stuck)
        var += self._static_var
        var += self._noise_var
        if self.gain_var > 0.0:
            np.square(tau_m_nm, out=self._gain)
            self._gain *= self.gain_var
            var += self._gain
        np.sqrt(var, out=self.tau_std_nm)
        np.dot(self._m_world, var, out=self._s2)
        np.sqrt(self._s2, out=self.std_world)
        if self.frame is not None:
            np.dot(self._m_out, var, out=self._s2)
            np.sqrt(self._s2, out=self.std_out)
