"""Field errors: how a real installation differs from the config and the URDF the estimator
knows (``simulator.field_errors``).  Both plants apply them, the offline recorder applies the
bus's.

Every error is drawn once, from ``simulator.seed``, each source from its own stream (switching
one source on or off leaves the others' draws as they were): inertia and friction get a random
sign of their size (as the benchmark's ``perturbed``), the others a uniform draw in ±size.  With
every size 0 (the default) nothing is drawn and both plants and the recorder run exactly as
without this module.

- plant model: the URDF the plant is built from is altered before either plant builds its model
  (``plant_config``): every link's mass and inertia scaled, every joint's origin shifted (a
  serial arm's only: a closed chain's loop closure assumes its nominal geometry), every movable
  joint's axis tilted; the plant's friction coefficients scaled;
- actuators: a linear cylinder's anchor distances and an electric drive's torque constant of the
  plant differ from the config's (the plant turns torque into pressures or currents with its
  own);
- sensors (``FieldSensors``): encoder zero offsets, pressure offsets (a share of the signal's DBC
  range) and gains, current offsets (a share of the DBC range), band-limited noise (white noise
  through a first-order low-pass at ``band_corner_hz``) on pressures and currents;
- bus (``simulator.offline``): latency, receive jitter and frame loss.
"""

from __future__ import annotations

import hashlib
import math
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cantools
import numpy as np
from numpy.typing import NDArray

from proprio.core.config.schema import Config, ElectricActuator, FieldErrorsConfig, LinearCylinderActuator
from proprio.core.plausibility import signal_range

FIELD_TAG = 0x6669656C64  # "field": the field streams' seed tag, apart from the sensor noise's stream
_SOURCES = ("inertia", "friction", "origin", "axis", "encoder", "pressure_offset", "pressure_gain", "anchor", "current_offset", "kt", "band_noise", "bus")


def stream(cfg: Config, source: str) -> np.random.Generator:
    """The seeded random stream of one error source."""
    return np.random.default_rng([int(cfg.simulator.seed), FIELD_TAG, _SOURCES.index(source)])


def active(fe: FieldErrorsConfig) -> bool:
    """Any plant or sensor error on (the bus's are ``bus_active``)."""
    return any(
        v > 0.0
        for v in (
            fe.inertia_rel,
            fe.friction_rel,
            fe.link_length_m,
            fe.joint_axis_rad,
            fe.encoder_offset_rad,
            fe.pressure_offset_rel,
            fe.pressure_gain_rel,
            fe.anchor_m,
            fe.current_offset_rel,
            fe.torque_constant_rel,
            fe.band_pressure_noise_pa,
            fe.band_current_noise_a,
        )
    )


def bus_active(fe: FieldErrorsConfig) -> bool:
    return fe.can_latency_ms > 0.0 or fe.can_jitter_ms > 0.0 or fe.frame_loss > 0.0


def _signs(rng: np.random.Generator, shape: Any) -> NDArray[np.float64]:
    return rng.choice([-1.0, 1.0], shape)


def _sig_range(db: Any, frame: str, signal: str | None) -> float:
    """max − min of a signal's physical range (its DBC [min|max], else what its bits hold; 0 for none)."""
    if not signal:
        return 0.0
    r = signal_range(db.get_message_by_name(frame).get_signal_by_name(signal))
    return 0.0 if r is None else r[1] - r[0]


@dataclass(frozen=True)
class FieldDraws:
    """The errors drawn for one seed (SI units); ``as_json`` for the benchmark's record."""

    links: tuple[str, ...]  # URDF links with an inertial
    inertia_scale: NDArray[np.float64]  # per link
    friction_scale: NDArray[np.float64]  # (2, n): Coulomb (and breakaway), viscous
    origin_shift_m: dict[str, list[float]]  # per URDF joint
    axis_tilt_rad: dict[str, float]  # per movable URDF joint
    axes: dict[str, list[float]]  # the tilted axes
    encoder_offset_rad: NDArray[np.float64]  # (n,)
    pressure_offset_pa: NDArray[np.float64]  # (n, 2) chambers A, B
    pressure_gain: NDArray[np.float64]  # (n, 2) the factor (1 + δ)
    anchor_m: NDArray[np.float64]  # (n, 2) base, rod: the plant's − the config's
    current_offset_a: NDArray[np.float64]  # (n,)
    kt_scale: NDArray[np.float64]  # (n,) the plant's Kt / the config's

    def as_json(self, cfg: Config) -> dict[str, Any]:
        out: dict[str, Any] = {"links": {k: {"inertia_scale": float(s)} for k, s in zip(self.links, self.inertia_scale)}, "joints": {}}
        for i, j in enumerate(cfg.joints):
            out["joints"][j.name] = {
                "friction_scale_coulomb": float(self.friction_scale[0, i]),
                "friction_scale_viscous": float(self.friction_scale[1, i]),
                "encoder_offset_rad": float(self.encoder_offset_rad[i]),
                "pressure_offset_pa": self.pressure_offset_pa[i].tolist(),
                "pressure_gain": self.pressure_gain[i].tolist(),
                "anchor_error_m": self.anchor_m[i].tolist(),
                "current_offset_a": float(self.current_offset_a[i]),
                "torque_constant_scale": float(self.kt_scale[i]),
            }
        out["urdf_joints"] = {k: {"origin_shift_m": v, "axis_tilt_rad": self.axis_tilt_rad.get(k, 0.0)} for k, v in self.origin_shift_m.items()}
        return out


def draw(cfg: Config) -> FieldDraws | None:
    """The field errors of ``cfg`` (None when every plant and sensor error is off)."""
    fe = cfg.simulator.field_errors
    if not active(fe):
        return None
    n = len(cfg.joints)
    root = ET.parse(str(cfg.robot.urdf)).getroot()
    links = tuple(str(link.get("name")) for link in root.findall("link") if link.find("inertial") is not None)
    inertia = 1.0 + fe.inertia_rel * _signs(stream(cfg, "inertia"), len(links))
    friction = 1.0 + fe.friction_rel * _signs(stream(cfg, "friction"), (2, n))
    serial = cfg.robot.closed_chain is None
    shifts: dict[str, list[float]] = {}
    tilts: dict[str, float] = {}
    axes: dict[str, list[float]] = {}
    r_o, r_a = stream(cfg, "origin"), stream(cfg, "axis")
    for jn in root.findall("joint"):
        name = str(jn.get("name"))
        d = r_o.standard_normal(3)
        d *= fe.link_length_m * r_o.uniform(-1.0, 1.0) / max(float(np.linalg.norm(d)), 1e-12)
        shifts[name] = (d if serial else np.zeros(3)).tolist()
        if jn.get("type") in ("revolute", "continuous", "prismatic"):
            ax_el = jn.find("axis")
            axis = np.array([float(x) for x in (ax_el.get("xyz", "1 0 0") if ax_el is not None else "1 0 0").split()])
            axis /= np.linalg.norm(axis)
            perp = np.cross(axis, r_a.standard_normal(3))
            perp /= max(float(np.linalg.norm(perp)), 1e-12)
            angle = fe.joint_axis_rad * r_a.uniform(-1.0, 1.0) if serial else 0.0
            tilts[name] = float(angle)
            # Rodrigues about perp (⊥ axis): axis·cos + (perp × axis)·sin
            axes[name] = (axis * math.cos(angle) + np.cross(perp, axis) * math.sin(angle)).tolist()
    enc = fe.encoder_offset_rad * stream(cfg, "encoder").uniform(-1.0, 1.0, n)
    db = cantools.database.load_file(str(cfg.can.dbc))
    p_range = np.array([[_sig_range(db, j.frame, j.signals.pressure_a), _sig_range(db, j.frame, j.signals.pressure_b)] for j in cfg.joints])
    p_off = fe.pressure_offset_rel * p_range * stream(cfg, "pressure_offset").uniform(-1.0, 1.0, (n, 2))
    p_gain = 1.0 + fe.pressure_gain_rel * stream(cfg, "pressure_gain").uniform(-1.0, 1.0, (n, 2))
    cyl = np.array([isinstance(j.actuator, LinearCylinderActuator) for j in cfg.joints], dtype=float)
    anchor = fe.anchor_m * stream(cfg, "anchor").uniform(-1.0, 1.0, (n, 2)) * cyl[:, None]
    i_range = np.array([_sig_range(db, j.frame, j.signals.current) for j in cfg.joints])
    i_off = fe.current_offset_rel * i_range * stream(cfg, "current_offset").uniform(-1.0, 1.0, n)
    elec = np.array([isinstance(j.actuator, ElectricActuator) for j in cfg.joints], dtype=float)
    kt = 1.0 + fe.torque_constant_rel * stream(cfg, "kt").uniform(-1.0, 1.0, n) * elec
    return FieldDraws(links, inertia, friction, shifts, tilts, axes, enc, p_off, p_gain, anchor, i_off, kt)


def _fmt(v: float) -> str:
    return repr(float(v))


def field_urdf(cfg: Config, d: FieldDraws) -> str:
    """The plant's URDF text: inertials scaled, joint origins shifted, axes tilted."""
    root = ET.parse(str(cfg.robot.urdf)).getroot()
    scale = dict(zip(d.links, d.inertia_scale.tolist()))
    for link in root.findall("link"):
        inertial = link.find("inertial")
        s = scale.get(str(link.get("name")))
        if inertial is None or s is None:
            continue
        mass = inertial.find("mass")
        if mass is not None:
            mass.set("value", _fmt(float(mass.get("value", "0")) * s))
        inertia = inertial.find("inertia")
        if inertia is not None:
            for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
                if inertia.get(k) is not None:
                    inertia.set(k, _fmt(float(inertia.get(k, "0")) * s))
    for jn in root.findall("joint"):
        name = str(jn.get("name"))
        shift = d.origin_shift_m.get(name)
        if shift is not None and any(shift):
            origin = jn.find("origin")
            if origin is None:
                origin = ET.SubElement(jn, "origin", {"xyz": "0 0 0", "rpy": "0 0 0"})
            xyz = [float(x) for x in origin.get("xyz", "0 0 0").split()]
            origin.set("xyz", " ".join(_fmt(a + b) for a, b in zip(xyz, shift)))
        if d.axis_tilt_rad.get(name):
            ax_el = jn.find("axis")
            if ax_el is None:
                ax_el = ET.SubElement(jn, "axis")
            ax_el.set("xyz", " ".join(_fmt(a) for a in d.axes[name]))
    return ET.tostring(root, encoding="unicode")


def plant_config(cfg: Config, d: FieldDraws | None) -> Config:
    """The config as the plant is: its URDF altered (written to a file the plant's model is built
    from, beside nothing of the user's: the system's temporary folder, named by its content), its
    cylinders' anchors and its drives' torque constants off.  ``cfg`` itself when ``d`` is None."""
    if d is None:
        return cfg
    text = field_urdf(cfg, d)
    folder = Path(tempfile.gettempdir()) / "proprio-field-urdf"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{Path(str(cfg.robot.urdf)).stem}-{hashlib.sha256(text.encode()).hexdigest()[:16]}.urdf"
    if not path.exists():
        tmp = path.with_suffix(f".{id(d)}.tmp")
        tmp.write_text(text)
        tmp.replace(path)
    joints = []
    for i, j in enumerate(cfg.joints):
        a = j.actuator
        if isinstance(a, LinearCylinderActuator):
            a = replace(a, base_anchor_m=a.base_anchor_m + float(d.anchor_m[i, 0]), rod_anchor_m=a.rod_anchor_m + float(d.anchor_m[i, 1]))
        elif isinstance(a, ElectricActuator):
            a = replace(a, torque_constant_nm_per_a=a.torque_constant_nm_per_a * float(d.kt_scale[i]))
        joints.append(replace(j, actuator=a))
    return replace(cfg, robot=replace(cfg.robot, urdf=path), joints=tuple(joints))


class FieldSensors:
    """The sensor errors, per tick: ``tick()`` draws the band-limited noise (no allocation), then
    ``position``, ``pressures`` and ``current`` turn a true value into what the sensor reports."""

    def __init__(self, cfg: Config, d: FieldDraws) -> None:
        fe = cfg.simulator.field_errors
        n = len(cfg.joints)
        self.enc = d.encoder_offset_rad.tolist()
        self.pa_gain, self.pb_gain = d.pressure_gain[:, 0].tolist(), d.pressure_gain[:, 1].tolist()
        self.pa_off, self.pb_off = d.pressure_offset_pa[:, 0].tolist(), d.pressure_offset_pa[:, 1].tolist()
        self.i_off = d.current_offset_a.tolist()
        self.sigma_p = float(fe.band_pressure_noise_pa)
        self.sigma_i = float(fe.band_current_noise_a)
        dt = 1.0 / cfg.simulator.frame_rate_hz
        self.a = math.exp(-2.0 * math.pi * fe.band_corner_hz * dt)
        self.b = math.sqrt(1.0 - self.a * self.a)
        self.rng = stream(cfg, "band_noise")
        self.on = self.sigma_p > 0.0 or self.sigma_i > 0.0
        # the noise states (unit variance), chambers A, B and current per joint; stationary at start
        self._x = self.rng.standard_normal(3 * n) if self.on else np.zeros(3 * n)
        self._z = np.zeros(3 * n)
        self._noise: list[float] = [0.0] * (3 * n)

    def tick(self) -> None:
        if not self.on:
            return
        self.rng.standard_normal(out=self._z)
        x = self._x
        x *= self.a
        self._z *= self.b
        x += self._z
        self._noise = x.tolist()

    def position(self, i: int, q: float) -> float:
        return q + self.enc[i]

    def pressures(self, i: int, p_a: float, p_b: float) -> tuple[float, float]:
        nz = self._noise
        s = self.sigma_p
        return p_a * self.pa_gain[i] + self.pa_off[i] + s * nz[3 * i], p_b * self.pb_gain[i] + self.pb_off[i] + s * nz[3 * i + 1]

    def current(self, i: int, cur: float) -> float:
        return cur + self.i_off[i] + self.sigma_i * self._noise[3 * i + 2]
