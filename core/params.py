"""The identified-parameter file (YAML) that a gateway config references as ``robot.parameters``.

    robot: grips6                 # informational
    urdf_sha256: ...              # the URDF the kinematics came from
    bodies:                       # every moving body of the URDF (tree), by its joint's name
      <URDF joint name>:
        dynamic_parameters: [m, mcx, mcy, mcz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz]
                                  # Pinocchio's order, in the joint frame, inertia about its origin:
                                  # what is used (it may be non-physical where the data could not tell)
        body: {mass_kg, com_m: [x, y, z], inertia_kgm2: [Ixx, Ixy, Iyy, Ixz, Iyz, Izz]}
                                  # the same body, readable (inertia about the COM); used only when
                                  # dynamic_parameters is absent (a hand-written file)
    joints:                       # the configured (actuated) joints
      <joint name>:
        armature_kgm2: ...
        coulomb_nm: ...
        viscous_nm_s_per_rad: ...
        torque_offset_nm: ...     # optional (0): the constant torque τ0 of estimator.friction
    identification: {...}         # provenance: sources, condition number, base parameters, validation

The estimators use the bodies' inertias and the armature in place of the URDF's and
the config's, and the friction (with the offset) in place of ``joints[].friction``
(its ``smooth_velocity_rad_s`` stays the config's).
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import yaml
from numpy.typing import NDArray

from proprio.core.errors import ConfigError

KEY = "robot.parameters"


@dataclass(frozen=True)
class JointParameters:
    dynamic: NDArray[np.float64]  # Pinocchio's 10 dynamic parameters of the body
    armature_kgm2: float
    coulomb_nm: float
    viscous_nm_s_per_rad: float
    torque_offset_nm: float = 0.0


def write(path: str | Path, robot_name: str, urdf: Path, idm: Any, theta: NDArray[np.float64], provenance: dict[str, Any]) -> None:
    """``idm``: the :class:`identification.model.IdentificationModel` that θ belongs to."""
    bodies: dict[str, Any] = {}
    for i, name in enumerate(idm.robot.body_names):
        dyn = idm.body(theta, i)
        inert = pin.Inertia.FromDynamicParameters(np.asarray(dyn, dtype=float))
        I = inert.inertia
        bodies[name] = {
            "dynamic_parameters": [float(x) for x in dyn],
            "body": {
                "mass_kg": float(inert.mass),
                "com_m": [float(x) for x in inert.lever],
                "inertia_kgm2": [float(I[0, 0]), float(I[0, 1]), float(I[1, 1]), float(I[0, 2]), float(I[1, 2]), float(I[2, 2])],
            },
        }
    arm, fc, fv, off = idm.armature(theta), idm.coulomb(theta), idm.viscous(theta), idm.offset(theta)
    joints = {
        name: {"armature_kgm2": float(arm[k]), "coulomb_nm": float(fc[k]), "viscous_nm_s_per_rad": float(fv[k]), "torque_offset_nm": float(off[k])}
        for k, name in enumerate(idm.robot.joint_names)
    }
    doc = {
        "robot": robot_name,
        "urdf_sha256": hashlib.sha256(Path(urdf).read_bytes()).hexdigest(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "bodies": bodies,
        "joints": joints,
        "identification": provenance,
    }
    Path(path).write_text("# identified by `proprio identify`; referenced from a gateway config as robot.parameters\n" + yaml.safe_dump(doc, sort_keys=False))


@dataclass(frozen=True)
class Parameters:
    bodies: dict[str, NDArray[np.float64]]  # tree joint name → 10 dynamic parameters
    joints: dict[str, JointParameters]  # actuated joint name → armature and friction


def _body(path: Path, name: str, b: Any) -> NDArray[np.float64]:
    if not isinstance(b, dict):
        raise ConfigError(KEY, f"{path}: body {name!r} missing")
    try:
        if "dynamic_parameters" in b:
            dyn = np.array([float(x) for x in b["dynamic_parameters"]], dtype=float)
            if dyn.shape != (10,):
                raise ValueError("dynamic_parameters needs 10 values")
        else:
            body = b["body"]
            I6 = [float(x) for x in body["inertia_kgm2"]]
            I = np.array([[I6[0], I6[1], I6[3]], [I6[1], I6[2], I6[4]], [I6[3], I6[4], I6[5]]])
            dyn = pin.Inertia(float(body["mass_kg"]), np.array([float(x) for x in body["com_m"]], dtype=float), I).toDynamicParameters().copy()
    except (KeyError, TypeError, ValueError, IndexError, RuntimeError) as e:
        raise ConfigError(KEY, f"{path}: body {name!r}: {type(e).__name__}: {e}") from None
    if not np.isfinite(dyn).all():
        raise ConfigError(KEY, f"{path}: body {name!r}: non-finite value")
    return dyn


def load(path: Path, joint_names: Sequence[str], body_names: Sequence[str]) -> Parameters:
    """Read and check a parameter file; a problem raises ConfigError naming ``robot.parameters``."""
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ConfigError(KEY, f"{path}: cannot read: {e}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("joints"), dict) or not isinstance(doc.get("bodies"), dict):
        raise ConfigError(KEY, f"{path}: expected a mapping with `bodies` and `joints`")
    bodies = {name: _body(path, name, doc["bodies"].get(name)) for name in body_names}
    joints: dict[str, JointParameters] = {}
    for name in joint_names:
        j = doc["joints"].get(name)
        if not isinstance(j, dict):
            raise ConfigError(KEY, f"{path}: joint {name!r} missing")
        try:
            jp = JointParameters(
                bodies.get(name, np.zeros(10)),
                float(j["armature_kgm2"]),
                float(j["coulomb_nm"]),
                float(j["viscous_nm_s_per_rad"]),
                float(j.get("torque_offset_nm", 0.0)),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ConfigError(KEY, f"{path}: joint {name!r}: {type(e).__name__}: {e}") from None
        if not np.isfinite([jp.armature_kgm2, jp.coulomb_nm, jp.viscous_nm_s_per_rad, jp.torque_offset_nm]).all():
            raise ConfigError(KEY, f"{path}: joint {name!r}: non-finite value")
        joints[name] = jp
    for section, names in (("bodies", body_names), ("joints", joint_names)):
        extra = set(doc[section]) - set(names)
        if extra:
            raise ConfigError(KEY, f"{path}: {section} {sorted(extra)} are not in the model")
    return Parameters(bodies, joints)
