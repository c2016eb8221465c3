"""The identified-parameter file (YAML) that a gateway config references as ``robot.parameters``.

    robot: grips6                 # informational
    urdf_sha256: ...              # the URDF the kinematics came from
    joints:
      <joint name>:
        dynamic_parameters: [m, mcx, mcy, mcz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz]
                                  # Pinocchio's order, in the joint frame, inertia about its origin:
                                  # what is used (it may be non-physical where the data could not tell)
        body: {mass_kg, com_m: [x, y, z], inertia_kgm2: [Ixx, Ixy, Iyy, Ixz, Iyz, Izz]}
                                  # the same body, readable (inertia about the COM); used only when
                                  # dynamic_parameters is absent (a hand-written file)
        armature_kgm2: ...
        coulomb_nm: ...
        viscous_nm_s_per_rad: ...
    identification: {...}         # provenance: sources, condition number, base parameters, validation

The estimators use the bodies' inertias and the armature in place of the URDF's and
the config's, and the friction in place of ``joints[].friction`` (its
``smooth_velocity_rad_s`` stays the config's).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pinocchio as pin
import yaml
from numpy.typing import NDArray

from gateway.errors import ConfigError

KEY = "robot.parameters"


@dataclass(frozen=True)
class JointParameters:
    dynamic: NDArray[np.float64]  # Pinocchio's 10 dynamic parameters of the body
    armature_kgm2: float
    coulomb_nm: float
    viscous_nm_s_per_rad: float


def write(path: str | Path, robot_name: str, urdf: Path, joint_names: Sequence[str], theta: NDArray[np.float64], provenance: dict[str, Any]) -> None:
    n = len(joint_names)
    joints: dict[str, Any] = {}
    for i, name in enumerate(joint_names):
        inert = pin.Inertia.FromDynamicParameters(np.asarray(theta[10 * i : 10 * i + 10], dtype=float))
        I = inert.inertia
        joints[name] = {
            "dynamic_parameters": [float(x) for x in theta[10 * i : 10 * i + 10]],
            "body": {"mass_kg": float(inert.mass), "com_m": [float(x) for x in inert.lever], "inertia_kgm2": [float(I[0, 0]), float(I[0, 1]), float(I[1, 1]), float(I[0, 2]), float(I[1, 2]), float(I[2, 2])]},
            "armature_kgm2": float(theta[10 * n + i]),
            "coulomb_nm": float(theta[11 * n + i]),
            "viscous_nm_s_per_rad": float(theta[12 * n + i]),
        }
    doc = {
        "robot": robot_name,
        "urdf_sha256": hashlib.sha256(Path(urdf).read_bytes()).hexdigest(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "joints": joints,
        "identification": provenance,
    }
    Path(path).write_text("# identified by `proprio identify`; referenced from a gateway config as robot.parameters\n" + yaml.safe_dump(doc, sort_keys=False))


def load(path: Path, joint_names: Sequence[str]) -> dict[str, JointParameters]:
    """Read and check a parameter file; a problem raises ConfigError naming ``robot.parameters``."""
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ConfigError(KEY, f"{path}: cannot read: {e}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("joints"), dict):
        raise ConfigError(KEY, f"{path}: expected a mapping with `joints`")
    out: dict[str, JointParameters] = {}
    for name in joint_names:
        j = doc["joints"].get(name)
        if not isinstance(j, dict):
            raise ConfigError(KEY, f"{path}: joint {name!r} missing")
        try:
            if "dynamic_parameters" in j:
                dyn = np.array([float(x) for x in j["dynamic_parameters"]], dtype=float)
                if dyn.shape != (10,):
                    raise ValueError("dynamic_parameters needs 10 values")
            else:
                b = j["body"]
                I6 = [float(x) for x in b["inertia_kgm2"]]
                I = np.array([[I6[0], I6[1], I6[3]], [I6[1], I6[2], I6[4]], [I6[3], I6[4], I6[5]]])
                dyn = pin.Inertia(float(b["mass_kg"]), np.array([float(x) for x in b["com_m"]], dtype=float), I).toDynamicParameters().copy()
            jp = JointParameters(dyn, float(j["armature_kgm2"]), float(j["coulomb_nm"]), float(j["viscous_nm_s_per_rad"]))
        except (KeyError, TypeError, ValueError, IndexError, RuntimeError) as e:
            raise ConfigError(KEY, f"{path}: joint {name!r}: {type(e).__name__}: {e}") from None
        vals = np.concatenate([jp.dynamic, [jp.armature_kgm2, jp.coulomb_nm, jp.viscous_nm_s_per_rad]])
        if not np.isfinite(vals).all():
            raise ConfigError(KEY, f"{path}: joint {name!r}: non-finite value")
        out[name] = jp
    extra = set(doc["joints"]) - set(joint_names)
    if extra:
        raise ConfigError(KEY, f"{path}: joints {sorted(extra)} are not in the config")
    return out
