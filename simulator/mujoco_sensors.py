"""The MuJoCo plant's sensors and bus: joint torques → chamber pressures or motor currents,
encoder counts, noise, rolling counters, and CAN frames encoded by cantools straight from
the DBC.

Written for the MuJoCo plant only: it shares nothing with ``proprio.estimator`` (the
actuator models) or ``proprio.drivers.dbc`` (the gateway's codec), so an error in either
cannot cancel itself out between the plant and the estimator that judges against it.

- rotary vane: Δp = τ / D, p_a = p_m + Δp/2, p_b = p_m − Δp/2;
- linear cylinder driving a revolute joint: with the anchors at a (base) and b (rod)
  from the axis and θ = q + θ0 between them, the law of cosines gives the cylinder
  length L² = a² + b² − 2ab·cos θ, and dL/dq = ab·sin θ / L; the rod force is
  F = τ / (dL/dq), and the chamber pressures solve p_a·A_a − p_b·A_b = F with the mean
  (p_a + p_b)/2 = p_m;
- electric: i = τ / (Kt·N·η).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cantools
import numpy as np
from numpy.typing import NDArray

from proprio.core.config.schema import Config
from proprio.core.errors import ConfigError
from proprio.simulator.field import FieldDraws, FieldSensors


@dataclass(frozen=True)
class FrameDescriptor:
    """What the bus side needs of a frame (the same attribute names the gateway's codecs have)."""

    name: str
    frame_id: int
    is_extended: bool
    length: int


def _torque_to_signals(actuator: Any) -> Any:
    """τ (N·m) at q (rad) → (p_a Pa, p_b Pa, i A) for one joint's actuator config."""
    kind = actuator.kind
    if kind == "rotary_vane":
        d = float(actuator.displacement_m3_per_rad)

        def vane(q: float, tau: float, p_m: float) -> tuple[float, float, float]:
            dp = tau / d
            return p_m + 0.5 * dp, p_m - 0.5 * dp, 0.0

        return vane
    if kind == "linear_cylinder":
        a, b = float(actuator.base_anchor_m), float(actuator.rod_anchor_m)
        th0, area_a, area_b = float(actuator.angle_offset_rad), float(actuator.area_a_m2), float(actuator.area_b_m2)

        def cylinder(q: float, tau: float, p_m: float) -> tuple[float, float, float]:
            th = q + th0
            length = math.sqrt(max(a * a + b * b - 2.0 * a * b * math.cos(th), 1e-18))
            dl_dq = a * b * math.sin(th) / length
            force = tau / dl_dq if abs(dl_dq) > 1e-9 else 0.0
            # p_a·A_a − p_b·A_b = F and p_a + p_b = 2·p_m
            p_a = (force + 2.0 * p_m * area_b) / (area_a + area_b)
            return p_a, 2.0 * p_m - p_a, 0.0

        return cylinder
    if kind == "electric":
        k = float(actuator.torque_constant_nm_per_a) * float(actuator.gear_ratio) * float(actuator.efficiency)

        def motor(q: float, tau: float, p_m: float) -> tuple[float, float, float]:
            return 0.0, 0.0, tau / k

        return motor
    raise ValueError(f"the MuJoCo plant has no sensor model for actuator kind {kind!r}")


def _range(sig: Any) -> tuple[float, float]:
    """The physical range a signal can carry: its DBC [min|max], else what its bits can hold."""
    n = sig.length
    raw_lo, raw_hi = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if sig.is_signed else (0, (1 << n) - 1)
    lo, hi = sorted((raw_lo * sig.scale + sig.offset, raw_hi * sig.scale + sig.offset))
    if sig.minimum is not None:
        lo = max(lo, float(sig.minimum))
    if sig.maximum is not None:
        hi = min(hi, float(sig.maximum))
    return lo, hi


@dataclass
class _Joint:
    message: Any  # cantools Message
    values: dict[str, float]  # every signal of the message (those not driven stay 0, clipped to range)
    ranges: dict[str, tuple[float, float]]
    position: str
    offset_rad: float
    scale: float
    pressure: tuple[str, str] | None
    current: str | None
    counter: str | None
    signals: Any  # τ → (p_a, p_b, i)
    frame_id: int
    driven: tuple[str, ...] = ()  # the signals written each tick


class MujocoSensors:
    """Samples the plant's joints into frames: ``frames(q, τ)`` → [(frame id, data)]."""

    def __init__(self, cfg: Config, draws: FieldDraws | None = None) -> None:
        """:param draws: the field errors of the sensors (``simulator.field``), none = exact sensors."""
        db = cantools.database.load_file(str(cfg.can.dbc))
        if not isinstance(db, cantools.database.can.Database):
            raise ConfigError("can.dbc", f"{cfg.can.dbc} is not a CAN database")
        sens = cfg.simulator.sensors
        self.rng = np.random.default_rng(cfg.simulator.seed)
        self.field = None if draws is None else FieldSensors(cfg, draws)
        self.pressure_noise_pa = float(sens.pressure_noise_pa)
        self.current_noise_a = float(sens.current_noise_a)
        self.mean_pressure_pa = float(sens.mean_pressure_pa)
        self.joints: list[_Joint] = []
        self.descriptors: list[FrameDescriptor] = []
        for j in cfg.joints:
            msg = db.get_message_by_name(j.frame)
            s = j.signals
            values = {sig.name: 0.0 for sig in msg.signals}  # status and any signal not driven: 0 (within its range)
            ranges = {sig.name: _range(sig) for sig in msg.signals}
            for name in values:
                lo, hi = ranges[name]
                values[name] = min(max(values[name], lo), hi)
            hydraulic = bool(s.pressure_a and s.pressure_b)
            self.joints.append(
                _Joint(
                    msg,
                    values,
                    ranges,
                    s.position,
                    float(j.position_offset_rad),
                    float(j.position_scale),
                    (s.pressure_a, s.pressure_b) if hydraulic else None,  # type: ignore[arg-type]
                    s.current or None,
                    s.counter or None,
                    _torque_to_signals(j.actuator),
                    int(msg.frame_id),
                )
            )
            self.descriptors.append(FrameDescriptor(msg.name, int(msg.frame_id), bool(msg.is_extended_frame), int(msg.length)))
        self._counter = [0] * len(self.joints)
        for js in self.joints:
            js.driven = tuple(x for x in (js.position, *(js.pressure or ()), js.current, js.counter) if x)
        self._draws = sum(
            (2 if js.pressure is not None and self.pressure_noise_pa > 0.0 else 0) + (1 if js.current and self.current_noise_a > 0.0 else 0)
            for js in self.joints
        )

    def frames(self, q_rad: NDArray[np.float64], tau_nm: NDArray[np.float64]) -> list[tuple[int, bytes]]:
        """One frame per joint for the state q and the actuator torques τ acting now."""
        out = []
        p_m = self.mean_pressure_pa
        z = self.rng.standard_normal(self._draws).tolist() if self._draws else []
        k = 0
        fs = self.field
        if fs is not None:
            fs.tick()
        for i, js in enumerate(self.joints):
            q, tau = float(q_rad[i]), float(tau_nm[i])
            v = js.values
            v[js.position] = ((q if fs is None else fs.position(i, q)) - js.offset_rad) / js.scale  # the gateway computes q = value·scale + offset
            p_a, p_b, cur = js.signals(q, tau, p_m)
            if fs is not None:
                p_a, p_b = fs.pressures(i, p_a, p_b)
                cur = fs.current(i, cur)
            if js.pressure is not None:
                if self.pressure_noise_pa > 0.0:
                    p_a += self.pressure_noise_pa * z[k]
                    p_b += self.pressure_noise_pa * z[k + 1]
                    k += 2
                v[js.pressure[0]], v[js.pressure[1]] = p_a, p_b
            if js.current is not None:
                if self.current_noise_a > 0.0:
                    cur += self.current_noise_a * z[k]
                    k += 1
                v[js.current] = cur
            if js.counter is not None:
                v[js.counter] = self._counter[i]
                self._counter[i] = (self._counter[i] + 1) % 16
            for name in js.driven:  # clipped to what the signal can carry
                lo, hi = js.ranges[name]
                x = v[name]
                if x < lo:
                    v[name] = lo
                elif x > hi:
                    v[name] = hi
            out.append((js.frame_id, bytes(js.message.encode(v, scaling=True, strict=False))))
        return out
