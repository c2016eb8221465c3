"""A second simulated plant on MuJoCo: an independent judge of the estimator.

The builtin plant (``simulator.arm.SimulatedArm``) integrates the estimator's own
Pinocchio model and encodes its frames with the gateway's codec.  This one shares
neither: MuJoCo loads the config's URDF (``robot.urdf``) and integrates it with its own
integrator (implicitfast), its own joint friction (``frictionloss`` — a Coulomb level
held as a soft constraint, so a joint at rest holds any torque up to it — and viscous
``damping``), its own armature, and its own contact solver between a tool sphere at the
tip frame and the wall.  The truth is what MuJoCo computed: the contact force on the
tool (``mj_contactForce``), the joint friction it applied (the frictionloss constraint
forces plus damping), Jᵀ of the contact wrench from its own Jacobians.  The arm's
controller runs on MuJoCo's kinematics and dynamics, and the sensors and the bus are
``simulator.mujoco_sensors`` (cantools straight from the DBC).

The MuJoCo model, built with ``mujoco.MjSpec`` from the URDF:

- the URDF's links and joints, inertials as given; fixed joints kept as bodies (the tip
  frame may be one); link geometry (visual and collision, meshes included) dropped: the
  tool sphere is the only geometry that touches anything;
- a sphere of ``TOOL_RADIUS_M`` at the tip frame, and the wall (``simulator.wall``) as a
  plane ``TOOL_RADIUS_M`` below the configured surface, so the tip point touches the
  surface where the builtin plant's does; friction ``friction_coefficient`` (elliptic
  cone), soft-contact parameters (direct solref, constant impedance) giving the
  configured stiffness and damping in N/m and N·s/m;
- per configured joint: a torque motor, ``frictionloss`` = Coulomb and ``damping`` =
  viscous of ``simulator.friction`` (else the joint's own friction), armature from
  ``armature_kgm2``; joint limits off (the builtin plant has none: a stop would be an
  external torque the truth does not carry);
- gravity ``robot.gravity_m_s2``, time step 1/``simulator.physics_rate_hz``;
- a closed chain (``robot.closed_chain``): the URDF's spanning tree, each loop of
  ``loops`` closed by a ``connect`` equality between sites at its two frames, and a passive
  joint the tree map drives from one configured joint alone (a linkage the URDF does not
  draw) by a ``joint`` equality; the configured joints are the actuated coordinates, and
  the velocity map G (q̇_tree = G·q̇) comes from MuJoCo's own closure Jacobian (``_Coupling``).
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from proprio.core.build import build_plant_robot
from proprio.core.config.schema import Config
from proprio.core.errors import ConfigError
from proprio.simulator import field
from proprio.simulator.arm import Truth
from proprio.simulator.limits import Saturation, actuated_effort_limits
from proprio.simulator.mujoco_sensors import FrameDescriptor, MujocoSensors
from proprio.simulator.trajectory import WaypointTrajectory

log = logging.getLogger(__name__)

TOOL_RADIUS_M = 0.005  # the tool sphere: small, so friction's moment about the tip stays small
CONTACT_IMPEDANCE = 0.95  # MuJoCo's solimp d (constant over depth)
TIP_SITE = "proprio_tip"
TOOL_GEOM = "proprio_tool"
WALL_GEOM = "proprio_wall"

JointReference = Callable[[float], tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]


def mujoco_joint_friction(cfg: Config) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(Coulomb N·m, viscous N·m·s/rad) per joint as this plant has them: ``simulator.friction``'s
    ``coulomb_nm`` and ``viscous_nm_s_per_rad`` (MuJoCo's frictionloss has one level: no Stribeck
    breakaway), else the joint's own ``friction``."""
    fc, fv = [], []
    for j in cfg.joints:
        p = cfg.simulator.friction.get(j.name)
        src = p if p is not None else j.friction
        fc.append(float(src.coulomb_nm))
        fv.append(float(src.viscous_nm_s_per_rad))
    return np.array(fc), np.array(fv)


def _rpy_matrix(rpy: NDArray[np.float64]) -> NDArray[np.float64]:
    """URDF's fixed-axis roll-pitch-yaw: R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    cr, sr, cp, sp, cy, sy = math.cos(rpy[0]), math.sin(rpy[0]), math.cos(rpy[1]), math.sin(rpy[1]), math.cos(rpy[2]), math.sin(rpy[2])
    return np.array(
        [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], [-sp, cp * sr, cp * cr]]
    )


def _matrix_rpy(r: NDArray[np.float64]) -> list[float]:
    pitch = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
    if abs(math.cos(pitch)) < 1e-9:  # gimbal lock: yaw absorbs roll
        return [0.0, pitch, math.atan2(-float(r[0, 1]), float(r[1, 1]))]
    return [math.atan2(float(r[2, 1]), float(r[2, 2])), pitch, math.atan2(float(r[1, 0]), float(r[0, 0]))]


def _lock(joint: ET.Element, position: float) -> None:
    """A movable URDF joint made fixed at ``position`` (rad or m): its origin moved along or
    turned about its axis by that much (``robot.locked_joints``, as Pinocchio's reduced model)."""
    origin = joint.find("origin")
    if origin is None:
        origin = ET.SubElement(joint, "origin")
    xyz = np.array([float(x) for x in origin.get("xyz", "0 0 0").split()])
    rpy = np.array([float(x) for x in origin.get("rpy", "0 0 0").split()])
    axis_el = joint.find("axis")
    axis = np.array([float(x) for x in (axis_el.get("xyz", "1 0 0") if axis_el is not None else "1 0 0").split()])
    axis /= np.linalg.norm(axis)
    r = _rpy_matrix(rpy)
    if joint.get("type") == "prismatic":
        xyz = xyz + r @ axis * position
    else:  # revolute, continuous: R·Rot(axis, position)
        k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
        turn = np.eye(3) + math.sin(position) * k + (1.0 - math.cos(position)) * (k @ k)
        r = r @ turn
    origin.set("xyz", " ".join(f"{x:.17g}" for x in xyz))
    origin.set("rpy", " ".join(f"{x:.17g}" for x in _matrix_rpy(r)))
    joint.set("type", "fixed")
    for tag in ("axis", "limit", "mimic", "dynamics", "safety_controller", "calibration"):
        for el in joint.findall(tag):
            joint.remove(el)


def _urdf_text(path: Any, locked: dict[str, float] | None = None) -> str:
    """The URDF for MuJoCo's importer: link geometry dropped, fixed joints kept as bodies, the
    locked joints fixed at their positions."""
    try:
        root = ET.parse(str(path)).getroot()
    except (OSError, ET.ParseError) as e:
        raise ConfigError("robot.urdf", f"{path}: cannot read it for the MuJoCo plant: {e}") from None
    for joint in root.findall("joint"):
        if locked and joint.get("name") in locked:
            _lock(joint, float(locked[joint.get("name", "")]))
    meshes = 0
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                meshes += len(el.findall(".//mesh"))
                link.remove(el)
    if meshes:
        log.info("MuJoCo plant: %d mesh(es) of %s not loaded: the plant's only geometry is the tool sphere and the wall", meshes, path)
    for el in root.findall("mujoco"):
        root.remove(el)
    ext = ET.SubElement(root, "mujoco")
    ET.SubElement(ext, "compiler", {"fusestatic": "false", "discardvisual": "true", "strippath": "false"})
    return ET.tostring(root, encoding="unicode")


def _frame_body(cfg: Config, frame: str, key: str) -> str:
    """The URDF link whose frame is ``frame`` (a link, or a joint: its child link)."""
    root = ET.parse(str(cfg.robot.urdf)).getroot()
    if any(link.get("name") == frame for link in root.findall("link")):
        return frame
    for j in root.findall("joint"):
        if j.get("name") == frame:
            child = j.find("child")
            if child is not None and child.get("link"):
                return str(child.get("link"))
    raise ConfigError(key, f"{frame!r} is neither a link nor a joint of {cfg.robot.urdf}")


def _quat_z_to(normal: NDArray[np.float64]) -> list[float]:
    """The unit quaternion (w, x, y, z) turning +z onto ``normal``."""
    z = np.array([0.0, 0.0, 1.0])
    n = normal / np.linalg.norm(normal)
    c = float(np.dot(z, n))
    if c < -1.0 + 1e-12:
        return [0.0, 1.0, 0.0, 0.0]
    axis = np.cross(z, n)
    w = math.sqrt(0.5 * (1.0 + c))
    xyz = axis / (2.0 * w)
    return [w, float(xyz[0]), float(xyz[1]), float(xyz[2])]


def build_model(cfg: Config, friction_scale: NDArray[np.float64] | None = None) -> mujoco.MjModel:
    """The MuJoCo model of the config's arm, tool and wall (see the module's docstring);
    ``friction_scale`` (2, n): factors of each joint's Coulomb and viscous friction (field errors)."""
    sim = cfg.simulator
    try:
        spec = mujoco.MjSpec.from_string(_urdf_text(cfg.robot.urdf, dict(cfg.robot.locked_joints)))
    except Exception as e:
        raise ConfigError("robot.urdf", f"MuJoCo cannot load {cfg.robot.urdf}: {e}") from None
    dt = 1.0 / sim.physics_rate_hz
    spec.option.timestep = dt
    spec.option.gravity = list(cfg.robot.gravity_m_s2)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    body = spec.body(_frame_body(cfg, cfg.robot.tip_frame, "robot.tip_frame"))
    if body is None:
        raise ConfigError("robot.tip_frame", f"MuJoCo has no body for {cfg.robot.tip_frame!r}")
    body.add_site(name=TIP_SITE, pos=[0.0, 0.0, 0.0])
    w = sim.wall
    mu = float(w.friction_coefficient)
    body.add_geom(
        name=TOOL_GEOM, type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[TOOL_RADIUS_M, 0, 0], density=0.0, contype=1, conaffinity=1, condim=3, friction=[mu, 0.0, 0.0]
    )
    n = np.array(w.normal, dtype=float)
    n /= np.linalg.norm(n)
    on = w.enabled
    spec.worldbody.add_geom(
        name=WALL_GEOM,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0.0, 0.0, 1.0],
        pos=(np.array(w.point_m, dtype=float) - TOOL_RADIUS_M * n).tolist(),
        quat=_quat_z_to(n),
        contype=1 if on else 0,
        conaffinity=1 if on else 0,
        condim=3,
        friction=[mu, 0.0, 0.0],
    )
    fc, fv = mujoco_joint_friction(cfg)
    if friction_scale is not None:
        fc, fv = fc * friction_scale[0], fv * friction_scale[1]
    for i, j in enumerate(cfg.joints):
        jnt = spec.joint(j.name)
        if jnt is None:
            raise ConfigError(f"joints[{i}].name", f"MuJoCo has no joint {j.name!r} in {cfg.robot.urdf}")
        jnt.frictionloss = float(fc[i])
        jnt.damping = [float(fv[i]), 0.0, 0.0]  # linear (viscous); no polynomial terms
        jnt.armature = float(j.armature_kgm2)
        jnt.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        jnt.solref_friction = [2.0 * dt, 1.0]  # stiction as stiff as the step allows
        act = spec.add_actuator()
        act.name = f"{j.name}_motor"
        act.target = j.name
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_motor()
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    for jnt in spec.joints:
        jnt.limited = mujoco.mjtLimited.mjLIMITED_FALSE
    cc = cfg.robot.closed_chain
    if cc is not None:
        _close_loops(spec, cfg, dt)
    try:
        model = spec.compile()
    except Exception as e:
        raise ConfigError("robot.urdf", f"MuJoCo cannot compile {cfg.robot.urdf}: {e}") from None
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, k) for k in range(model.njnt)]
    if model.nq != model.nv or model.njnt != model.nv:
        raise ConfigError("robot.urdf", f"the MuJoCo plant simulates revolute and prismatic joints only: {cfg.robot.urdf} has others")
    if cc is None and names != list(cfg.joint_names):
        raise ConfigError(
            "joints", f"the MuJoCo plant needs the URDF's movable joints to be the configured ones, in order: URDF {names}, config {list(cfg.joint_names)}"
        )
    _set_contact(model, w.stiffness_n_per_m, w.damping_n_s_per_m)
    return model


def _close_loops(spec: mujoco.MjSpec, cfg: Config, dt: float) -> None:
    """``robot.closed_chain`` in MuJoCo: each loop's two frames held together by a ``connect``
    equality (between sites at the frames); each passive tree joint that the map drives from one
    configured joint alone (q_p = c·q_a: a linkage the URDF does not draw, e.g. one that keeps a
    flange level) by a ``joint`` equality.  ``_Coupling`` checks that what is left free are
    exactly the configured joints."""
    cc = cfg.robot.closed_chain
    assert cc is not None
    configured = set(cfg.joint_names)
    for k, (a, b) in enumerate(cc.loops):
        sites = []
        for side, frame in enumerate((a, b)):
            body = spec.body(_frame_body(cfg, frame, f"robot.closed_chain.loops[{k}]"))
            name = f"proprio_loop{k}_{side}"
            body.add_site(name=name, pos=[0.0, 0.0, 0.0])
            sites.append(name)
        eq = spec.add_equality()
        eq.type = mujoco.mjtEq.mjEQ_CONNECT
        eq.objtype = mujoco.mjtObj.mjOBJ_SITE
        eq.name1, eq.name2 = sites
        eq.solref = [2.0 * dt, 1.0]
    for joint, row in cc.tree.items():
        if joint in configured or len(row) != 1:
            continue
        ((driver, coef),) = row.items()
        eq = spec.add_equality()
        eq.type = mujoco.mjtEq.mjEQ_JOINT
        eq.name1, eq.name2 = joint, driver
        eq.data[:5] = [0.0, float(coef), 0.0, 0.0, 0.0]  # q_joint = coef·q_driver
        eq.solref = [2.0 * dt, 1.0]


def _set_contact(model: mujoco.MjModel, k_n_per_m: float, c_n_s_per_m: float) -> None:
    """Direct solref (−K, −B) and a constant impedance d on the tool and the wall, so that the
    contact's normal force is k·penetration + c·penetration rate.  MuJoCo's soft contact gives
    f = (K·d·r + B·v)·d / ((1 − d)·A) with A its diagonal approximation of the contact's inverse
    mass (the tool body's translational ``body_invweight0``) and K = K'/d², B = B'/d for direct
    parameters K', B': so K' = k·(1 − d)·A and B' = c·(1 − d)·A."""
    tool = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, TOOL_GEOM)
    wall = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, WALL_GEOM)
    a = float(model.body_invweight0[model.geom_bodyid[tool], 0])
    d = CONTACT_IMPEDANCE
    for g in (tool, wall):
        model.geom_solref[g] = (-k_n_per_m * (1.0 - d) * a, -c_n_s_per_m * (1.0 - d) * a)
        model.geom_solimp[g] = (d, d, 0.001, 0.5, 2.0)


class _Coupling:
    """The configured joints (the actuated coordinates y) in MuJoCo's tree: positions
    q_tree = P·q_y (``robot.closed_chain.tree``'s constant map; a selection for a serial arm), and
    velocities q̇_tree = G·q̇_y with G from MuJoCo's own loop-closure Jacobian: the null space N
    of the closure rows (each loop's site-position difference, each joint equality), scaled so
    that its rows of the configured joints are the identity, G = N·N_y⁻¹.  A serial arm's G is P."""

    def __init__(self, model: mujoco.MjModel, cfg: Config) -> None:
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, k) for k in range(model.njnt)]
        self.nv, self.n = model.nv, len(cfg.joints)
        self.act = np.array([names.index(j) for j in cfg.joint_names])
        self.pos_map = np.zeros((self.nv, self.n))
        cc = cfg.robot.closed_chain
        self.serial = cc is None
        if cc is None:
            self.pos_map[self.act, np.arange(self.n)] = 1.0
        else:
            col = {j: i for i, j in enumerate(cfg.joint_names)}
            for joint, row in cc.tree.items():
                for driver, coef in row.items():
                    self.pos_map[names.index(joint), col[driver]] = float(coef)
        self.loop_sites = [
            (mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"proprio_loop{k}_0"), mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"proprio_loop{k}_1"))
            for k in range(len(cc.loops) if cc is not None else 0)
        ]
        self.joint_rows = []  # (passive dof, driver dof, coefficient) of the joint equalities
        for e in range(model.neq):
            if model.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT:
                self.joint_rows.append((int(model.jnt_dofadr[model.eq_obj1id[e]]), int(model.jnt_dofadr[model.eq_obj2id[e]]), float(model.eq_data[e, 1])))
        self._jp = np.zeros((3, self.nv))
        self._jq = np.zeros((3, self.nv))

    def tree_q(self, q_y: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.pos_map @ q_y

    def G(self, model: mujoco.MjModel, data: mujoco.MjData) -> NDArray[np.float64]:
        """q̇_tree = G·q̇_y at ``data``'s kinematics (after mj_kinematics and mj_comPos)."""
        if self.serial:
            return self.pos_map
        rows = []
        for a, b in self.loop_sites:
            mujoco.mj_jacSite(model, data, self._jp, None, a)
            mujoco.mj_jacSite(model, data, self._jq, None, b)
            rows.append(self._jp - self._jq)
        for p, dr, c in self.joint_rows:
            r = np.zeros((1, self.nv))
            r[0, p], r[0, dr] = 1.0, -c
            rows.append(r)
        jc = np.vstack(rows)
        _u, sv, vt = np.linalg.svd(jc)
        k = self.nv - self.n  # closure rank the configured joints need
        if len(sv) < k or sv[k - 1] <= 1e-6 * sv[0]:
            free = self.nv - int(np.sum(sv > 1e-6 * sv[0]))
            raise ConfigError(
                "robot.closed_chain",
                f"the MuJoCo plant's loop closures leave {free} free joints, not the {self.n} configured ones: every passive joint must be closed by a loop or driven by one configured joint",
            )
        null = vt[k:].T  # the n directions the closures leave free (redundant rows, e.g. a planar loop's third, drop out)
        return null @ np.linalg.inv(null[self.act])


class _Kinematics:
    """MuJoCo's kinematics and dynamics of the plant's model on a scratch MjData, in the configured
    joints' coordinates (``_Coupling``)."""

    def __init__(self, model: mujoco.MjModel, site: int, coupling: _Coupling) -> None:
        self.m = model
        self.d = mujoco.MjData(model)
        self.site = site
        self.c = coupling
        self.G = coupling.pos_map
        self.jacp = np.zeros((3, model.nv))
        self.jacr = np.zeros((3, model.nv))
        self._out = np.zeros(model.nv)

    def at(self, q: NDArray[np.float64], v: NDArray[np.float64] | None = None) -> None:
        d = self.d
        d.qpos[:] = self.c.tree_q(q)
        mujoco.mj_kinematics(self.m, d)
        mujoco.mj_comPos(self.m, d)
        self.G = self.c.G(self.m, d)
        d.qvel[:] = 0.0 if v is None else self.G @ v

    def tip(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(position, rotation matrix) of the tip site."""
        return self.d.site_xpos[self.site].copy(), self.d.site_xmat[self.site].reshape(3, 3).copy()

    def jacobian(self) -> NDArray[np.float64]:
        """The tip site's world-axes Jacobian (6 × configured joints)."""
        mujoco.mj_jacSite(self.m, self.d, self.jacp, self.jacr, self.site)
        return np.vstack([self.jacp, self.jacr]) @ self.G

    def rne(self, qacc_y: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """Gᵀ·RNE at the scratch state: M·q̈ + c + g (``qacc_y`` given), or c + g."""
        if qacc_y is not None:
            self.d.qacc[:] = self.G @ qacc_y
        mujoco.mj_rne(self.m, self.d, int(qacc_y is not None), self._out)
        return self.G.T @ self._out


def _rotation_error(r_d: NDArray[np.float64], r: NDArray[np.float64]) -> NDArray[np.float64]:
    """log(R_d Rᵀ) as a rotation vector (MuJoCo's quaternion functions)."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (r_d @ r.T).ravel())
    if quat[0] < 0.0:
        quat = -quat
    out = np.zeros(3)
    mujoco.mju_quat2Vel(out, quat, 1.0)
    return out


class MujocoImpedanceController:
    """The builtin controller's law on MuJoCo's kinematics and dynamics:
    τ = g(q) + Jᵀ [Kp(x_d − x) + Kd(ẋ_d − ẋ);  Kr·log(R_d Rᵀ) − Dr·ω] − D_j q̇, J the tip
    site's world-axes Jacobian (``mj_jacSite``), g from MuJoCo's RNE at q̇ = 0."""

    def __init__(
        self, kin: _Kinematics, kp: float, kd: float, kr: float, dr: float, joint_damping: NDArray[np.float64], rotation_target: NDArray[np.float64]
    ) -> None:
        self.kin = kin
        self.kp, self.kd, self.kr, self.dr = kp, kd, kr, dr
        self.joint_damping = np.asarray(joint_damping, dtype=float)
        self.rotation_target = np.asarray(rotation_target, dtype=float)

    def torque(self, q: NDArray[np.float64], v: NDArray[np.float64], x_d: NDArray[np.float64], xd_d: NDArray[np.float64]) -> NDArray[np.float64]:
        kin = self.kin
        kin.at(q)
        x, rot = kin.tip()
        jac = kin.jacobian()
        tw = jac @ v
        task = np.empty(6)
        task[:3] = self.kp * (x_d - x) + self.kd * (xd_d - tw[:3])
        task[3:] = self.kr * _rotation_error(self.rotation_target, rot) - self.dr * tw[3:]
        return kin.rne(None) + jac.T @ task - self.joint_damping * v


class MujocoJointController:
    """Computed torque on MuJoCo's model (identification runs), friction not compensated:
    τ = M(q)(q̈_d + Kp(q_d − q) + Kd(q̇_d − q̇)) + c(q, q̇) + g(q), M with the armature."""

    def __init__(self, kin: _Kinematics, armature: NDArray[np.float64], bandwidth_rad_s: float = 30.0, damping_ratio: float = 1.0) -> None:
        self.kin = kin
        self.armature = armature  # of the configured joints (mj_rne leaves it out)
        self.kp = bandwidth_rad_s**2
        self.kd = 2.0 * damping_ratio * bandwidth_rad_s

    def torque(
        self, q: NDArray[np.float64], v: NDArray[np.float64], q_d: NDArray[np.float64], dq_d: NDArray[np.float64], ddq_d: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        a = ddq_d + self.kp * (q_d - q) + self.kd * (dq_d - v)
        self.kin.at(q, v)
        return self.kin.rne(a) + self.armature * a


class MujocoPlant:
    """The MuJoCo model and its state.  ``q`` and ``v`` read the configured joints' position and
    velocity (copies; ``set_state`` writes them); ``extra_force_n`` is a constant world-frame
    force on the tool at the tip (a payload), part of the true wrench, as on the builtin plant."""

    def __init__(self, model: mujoco.MjModel, coupling: _Coupling, q0: NDArray[np.float64]) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.coupling = coupling
        self.tool_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, TOOL_GEOM)
        self.wall_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, WALL_GEOM)
        self.tip_site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, TIP_SITE)
        self.tool_body = int(model.site_bodyid[self.tip_site])
        self.extra_force_n = np.zeros(3)
        # a world-frame force (N) on a point of another body (``body_force_at``), e.g. the forearm:
        # in the true joint torques, not in the tool's wrench
        self.body_force_n = np.zeros(3)
        self._body: int | None = None
        self._body_offset_m = np.zeros(3)
        self._act = coupling.act
        self.set_state(q0, np.zeros(coupling.n))

    def body_force_at(self, frame: str, offset_m: NDArray[np.float64]) -> None:
        """Where ``body_force_n`` acts: ``offset_m`` (m) in the body of the URDF link ``frame`` (its
        frame is the link's); a ValueError naming it if MuJoCo has no such body."""
        b = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, frame)
        if b < 0:
            raise ValueError(f"the MuJoCo plant has no body {frame!r} for a body force")
        self._body = int(b)
        self._body_offset_m = np.asarray(offset_m, dtype=float).copy()

    def body_point(self) -> NDArray[np.float64]:
        """The body force's point (m, world) at the current kinematics."""
        if self._body is None:
            raise ValueError("body_force_n is set but body_force_at was not called: no point to apply it at")
        d = self.data
        return np.asarray(d.xpos[self._body] + d.xmat[self._body].reshape(3, 3) @ self._body_offset_m, dtype=float)

    @property
    def q(self) -> NDArray[np.float64]:
        return self.data.qpos[self._act]

    @property
    def v(self) -> NDArray[np.float64]:
        return self.data.qvel[self._act]

    def set_state(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64]) -> None:
        """Put the plant at (q, q̇) of the configured joints (the tree follows: ``_Coupling``)."""
        m, d = self.model, self.data
        d.qpos[:] = self.coupling.tree_q(np.asarray(q_rad, dtype=float))
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)  # the Jacobians need it
        d.qvel[:] = self.coupling.G(m, d) @ np.asarray(dq_rad_s, dtype=float)
        mujoco.mj_forward(m, d)

    def remove_wall(self) -> None:
        self.model.geom_contype[self.wall_geom] = 0
        self.model.geom_conaffinity[self.wall_geom] = 0

    def truth(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], bool]:
        """(wrench on the tool at the tip in world axes, Jᵀ of it, joint friction torque, in contact)
        at the current state and controls, in the configured joints; runs ``mj_forward``."""
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        nv = m.nv
        tip = d.site_xpos[self.tip_site]
        wrench = np.zeros(6)
        tau_ext = np.zeros(nv)  # tree joints
        jacp = np.zeros((3, nv))
        f6 = np.zeros(6)
        touching = False
        for i in range(d.ncon):
            c = d.contact[i]
            if self.tool_geom not in (c.geom1, c.geom2):
                continue
            mujoco.mj_contactForce(m, d, i, f6)
            fw = c.frame.reshape(3, 3).T @ f6[:3]  # contact frame → world: the force on geom2
            if c.geom1 == self.tool_geom:
                fw = -fw
            if not fw.any():
                continue
            touching = True
            wrench[:3] += fw
            wrench[3:] += np.cross(c.pos - tip, fw)
            mujoco.mj_jac(m, d, jacp, None, c.pos, self.tool_body)
            tau_ext += jacp.T @ fw
        if self.extra_force_n.any():
            wrench[:3] += self.extra_force_n
            mujoco.mj_jac(m, d, jacp, None, tip, self.tool_body)
            tau_ext += jacp.T @ self.extra_force_n
        if self.body_force_n.any():  # not on the tool: in τext only
            assert self._body is not None
            mujoco.mj_jac(m, d, jacp, None, self.body_point(), self._body)
            tau_ext += jacp.T @ self.body_force_n
        # friction: the frictionloss rows' constraint forces (they oppose motion) and damping
        tau_f = m.dof_damping * d.qvel
        f0, f1 = d.ne, d.ne + d.nf  # MuJoCo orders its rows equality, friction, limit, contact
        if f1 > f0:  # one frictionloss row per dof that has one (dof friction only: no tendons here)
            tau_f[d.efc_id[f0:f1]] -= d.efc_force[f0:f1]
        act = self._act
        if not self.coupling.serial:  # virtual work on the configured joints: Gᵀ (only they have friction)
            tau_ext = self.coupling.G(m, d).T @ tau_ext
            return wrench, tau_ext, tau_f[act], touching
        return wrench, tau_ext[act], tau_f[act], touching

    def advance(self, tau_act_nm: NDArray[np.float64], extra_tau_nm: NDArray[np.float64], substeps: int) -> None:
        m, d = self.model, self.data
        d.ctrl[:] = tau_act_nm
        zero3 = np.zeros(3)
        act = self._act
        for _ in range(substeps):
            d.qfrc_applied[:] = 0.0
            d.qfrc_applied[act] = extra_tau_nm
            if self.extra_force_n.any():  # at the tip point (kinematics of the last step)
                mujoco.mj_applyFT(m, d, self.extra_force_n, zero3, d.site_xpos[self.tip_site].copy(), self.tool_body, d.qfrc_applied)
            if self.body_force_n.any():
                assert self._body is not None
                mujoco.mj_applyFT(m, d, self.body_force_n, zero3, self.body_point(), self._body, d.qfrc_applied)
            mujoco.mj_step(m, d)


class MujocoArm:
    """The simulated arm on MuJoCo, with the interface of ``SimulatedArm`` that the runner, the
    offline recorder, the benchmarks, teleop and identification use.

    :attr robot: the plant's rigid-body model as Pinocchio sees it (the same URDF and armature):
        what the accuracy benchmark's floor (the estimator's model error against the plant) and
        teleop's IK use; never used by this plant's physics, controller or sensors."""

    def __init__(self, cfg: Config) -> None:
        sim = cfg.simulator
        self.cfg = cfg
        # field errors (simulator.field_errors): the plant's own URDF, friction, actuators and sensors
        self.field = field.draw(cfg)
        pcfg = field.plant_config(cfg, self.field)
        model = build_model(pcfg, None if self.field is None else self.field.friction_scale)
        coupling = _Coupling(model, pcfg)
        n = coupling.n
        q0 = np.array(sim.initial_q_rad, dtype=float) if sim.initial_q_rad else np.zeros(n)
        self.plant = MujocoPlant(model, coupling, q0)
        self.robot = build_plant_robot(pcfg)  # see the class docstring
        site = self.plant.tip_site
        kin = _Kinematics(model, site, coupling)
        kin.at(q0)
        start, start_rot = kin.tip()
        c = sim.controller
        jd = np.array(c.joint_damping_nm_s_per_rad, dtype=float) if c.joint_damping_nm_s_per_rad else np.zeros(n)
        self.controller = MujocoImpedanceController(
            _Kinematics(model, site, coupling),
            c.stiffness_n_per_m,
            c.damping_n_s_per_m,
            c.rot_stiffness_nm_per_rad,
            c.rot_damping_nm_s_per_rad,
            jd,
            start_rot,
        )
        tr = sim.trajectory
        if tr is None:
            self.trajectory = WaypointTrajectory(start, [1.0], [start.tolist()], False, 0)
        else:
            self.trajectory = WaypointTrajectory(start, [wp.t_s for wp in tr.waypoints], [wp.position_m for wp in tr.waypoints], tr.loop, tr.loop_from_index)
        self.sensors = MujocoSensors(pcfg, self.field)
        self.codecs: list[FrameDescriptor] = self.sensors.descriptors
        self.frame_period_s = 1.0 / sim.frame_rate_hz
        self.substeps = max(1, int(round(sim.physics_rate_hz / sim.frame_rate_hz)))
        self.t_s = 0.0
        self.tau_act_nm = self.controller.torque(self.plant.q, self.plant.v, start, np.zeros(3))
        self.saturation = Saturation(actuated_effort_limits(self.robot))  # the drives give at most the URDF's effort
        self.extra_tau_nm = np.zeros(n)
        self.joint_reference: JointReference | None = None
        self.joint_controller = MujocoJointController(_Kinematics(model, site, coupling), model.dof_armature[coupling.act].copy())
        self.setpoint_q_rad = np.zeros(n)
        self._setpoint_seen = np.zeros(n, dtype=bool)
        self.following = False
        self.setpoint_updates = 0
        self._sp_kin = _Kinematics(model, site, coupling)
        self._x_set = start.copy()

    @property
    def extra_force_n(self) -> NDArray[np.float64]:
        return self.plant.extra_force_n

    @property
    def body_force_n(self) -> NDArray[np.float64]:
        """A world-frame force (N) at the point ``body_force_at`` set (as ``SimulatedArm.body_force_n``)."""
        return self.plant.body_force_n

    def body_force_at(self, frame: str, offset_m: NDArray[np.float64]) -> None:
        """Apply ``body_force_n`` at ``offset_m`` (m) in the URDF link ``frame``'s body."""
        self.plant.body_force_at(frame, offset_m)

    def set_setpoint(self, joint_index: int, q_rad: float) -> None:
        self.setpoint_q_rad[joint_index] = q_rad
        self._setpoint_seen[joint_index] = True

    def apply_setpoints(self) -> None:
        """The controller's target follows FK(set point) (MuJoCo's ``mj_kinematics``) once every
        joint has a set point (as ``SimulatedArm.apply_setpoints``)."""
        if not self.following:
            if not self._setpoint_seen.all():
                return
            self.following = True
        self._sp_kin.at(self.setpoint_q_rad)
        x, rot = self._sp_kin.tip()
        self._x_set[:] = x
        self.controller.rotation_target = rot
        self.setpoint_updates += 1

    def set_state(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64]) -> None:
        self.plant.set_state(q_rad, dq_rad_s)

    def excite(self, trajectory: Any) -> None:
        """Play a joint trajectory from its start, wall removed (as ``SimulatedArm.excite``)."""
        self.plant.remove_wall()
        q0, dq0, _ = trajectory.sample(0.0)
        self.set_state(q0, dq0)
        self.t_s = 0.0
        self.joint_reference = trajectory.sample

    def sense(self) -> tuple[list[tuple[int, bytes]], Truth]:
        p = self.plant
        p.data.ctrl[:] = self.tau_act_nm  # the torque acting now (a caller may have set it)
        wrench, tau_ext, tau_f, touching = p.truth()
        q = p.q
        frames = self.sensors.frames(q, self.tau_act_nm)
        truth = Truth(
            t_s=self.t_s,
            wrench_env=wrench,
            tau_ext_nm=tau_ext,
            tau_friction_nm=tau_f,
            tau_act_nm=self.tau_act_nm.copy(),
            q_rad=q,
            dq_rad_s=p.v,
            in_contact=touching,
            saturated=self.saturation.last,
        )
        return frames, truth

    def advance(self) -> None:
        p = self.plant
        q, v = p.q, p.v
        if self.joint_reference is not None:
            q_d, dq_d, ddq_d = self.joint_reference(self.t_s + self.frame_period_s)
            self.tau_act_nm = self.joint_controller.torque(q, v, q_d, dq_d, ddq_d)
        elif self.following:
            self.tau_act_nm = self.controller.torque(q, v, self._x_set, np.zeros(3))
        else:
            x_d, xd_d = self.trajectory.sample(self.t_s)
            self.tau_act_nm = self.controller.torque(q, v, x_d, xd_d)
        self.saturation.clip(self.tau_act_nm)
        p.advance(self.tau_act_nm, self.extra_tau_nm, self.substeps)
        self.t_s += self.frame_period_s
        if not (np.isfinite(p.data.qpos).all() and np.isfinite(p.data.qvel).all()):
            raise FloatingPointError(
                f"the MuJoCo plant diverged at t = {self.t_s:.3f} s: raise simulator.physics_rate_hz (now {self.cfg.simulator.physics_rate_hz:g}) or lower the controller gains"
            )

    def tick(self) -> tuple[list[tuple[int, bytes]], Truth]:
        frames, truth = self.sense()
        self.advance()
        return frames, truth
