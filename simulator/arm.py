"""The simulated arm as a whole, built from the installation config: plant, controller,
trajectory, sensors and DBC encoding.  ``tick()`` produces one sensor period's frames.
``simulator.plants.make_arm(cfg)`` builds the plant ``simulator.plant`` names: this builtin
one (Pinocchio) or the MuJoCo plant (``simulator.mujoco_arm``), which shares no code with the
estimator.

Per tick at time t_k: the sensors sample the state and the chamber pressures of the
torque acting now, frames are encoded (quantization comes from the DBC scaling);
then the controller computes the next torque from the state at t_k and the plant
is integrated to t_{k+1}.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprio.core.build import build_actuators, build_codecs, build_plant_robot
from proprio.core.config.schema import Config
from proprio.drivers.dbc import MessageCodec
from proprio.estimator.actuators import Actuator
from proprio.estimator.model import RobotModel
from proprio.estimator.numeric import all_finite
from proprio.simulator import field
from proprio.simulator.contact import FlatWall
from proprio.simulator.controller import ImpedanceController, JointTrackingController
from proprio.simulator.friction import LuGreFriction, MixedFriction, SmoothFriction
from proprio.simulator.limits import Saturation, actuated_effort_limits
from proprio.simulator.plant import Plant
from proprio.simulator.trajectory import WaypointTrajectory

JointReference = Callable[[float], tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]


@dataclass
class Truth:
    """Ground truth at a sample time (what no sensor on the real arm gives)."""

    t_s: float
    wrench_env: NDArray[np.float64]  # wrench on the tool at the tip, world axes (N, N·m)
    tau_ext_nm: NDArray[np.float64]
    tau_friction_nm: NDArray[np.float64]
    tau_act_nm: NDArray[np.float64]
    q_rad: NDArray[np.float64]
    dq_rad_s: NDArray[np.float64]
    in_contact: bool  # the tool touches the wall
    saturated: bool = False  # the commanded torque was clipped at a joint's effort limit


def build_plant_friction(cfg: Config, robot: RobotModel, q0: NDArray[np.float64], scale: NDArray[np.float64] | None = None) -> MixedFriction:
    """The plant's friction; ``scale`` (2, n): its Coulomb (and breakaway) and viscous coefficients'
    factors per joint (field errors), none = as configured."""
    n = len(cfg.joints)
    data = robot.new_data()
    m_diag = np.diag(robot.crba(data, q0)).copy()
    cols: dict[str, list[float]] = {k: [] for k in ("fc", "fs", "fv", "vs", "s0", "s1", "svs")}
    use_lugre = []
    for i, j in enumerate(cfg.joints):
        fr = cfg.simulator.friction.get(j.name)
        if fr is None:  # no plant friction configured: take the estimator's, smooth
            cols["fc"].append(j.friction.coulomb_nm)
            cols["fs"].append(j.friction.coulomb_nm)
            cols["fv"].append(j.friction.viscous_nm_s_per_rad)
            cols["vs"].append(0.02)
            cols["s0"].append(1e4)
            cols["s1"].append(0.0)
            cols["svs"].append(j.friction.smooth_velocity_rad_s)
            use_lugre.append(False)
            continue
        cols["fc"].append(fr.coulomb_nm)
        cols["fs"].append(max(fr.static_nm, fr.coulomb_nm))
        cols["fv"].append(fr.viscous_nm_s_per_rad)
        cols["vs"].append(fr.stribeck_velocity_rad_s)
        cols["s0"].append(fr.stiffness_nm_per_rad)
        cols["s1"].append(2.0 * fr.damping_ratio * float(np.sqrt(fr.stiffness_nm_per_rad * m_diag[i])))
        cols["svs"].append(fr.smooth_velocity_rad_s)
        use_lugre.append(fr.kind == "lugre")
    a = {k: np.array(v, dtype=float) for k, v in cols.items()}
    if scale is not None:
        a["fc"] *= scale[0]
        a["fs"] *= scale[0]
        a["fv"] *= scale[1]
    lugre = LuGreFriction(a["fc"], a["fs"], a["fv"], a["vs"], a["s0"], a["s1"])
    smooth = SmoothFriction(a["fc"], a["fv"], a["svs"])
    assert len(use_lugre) == n
    return MixedFriction(lugre, smooth, np.array(use_lugre))


class SimulatedArm:
    """:param robot: the plant's model (defaults to the config's URDF and armature: the truth,
    never ``robot.parameters``)."""

    def __init__(self, cfg: Config, robot: RobotModel | None = None) -> None:
        sim = cfg.simulator
        self.cfg = cfg
        # field errors (simulator.field_errors): the plant's own URDF, actuators and sensors
        self.field = field.draw(cfg)
        pcfg = field.plant_config(cfg, self.field)
        self.robot = robot or build_plant_robot(pcfg)
        n = self.robot.nv
        q0 = np.array(sim.initial_q_rad, dtype=float) if sim.initial_q_rad else self.robot.neutral()
        w = sim.wall
        wall = (
            FlatWall(np.array(w.point_m), np.array(w.normal), w.stiffness_n_per_m, w.damping_n_s_per_m, w.friction_coefficient, w.slip_velocity_m_s)
            if w.enabled
            else None
        )
        self.plant = Plant(self.robot, build_plant_friction(cfg, self.robot, q0, None if self.field is None else self.field.friction_scale), wall, q0)
        data = self.robot.new_data()
        self.robot.forward_kinematics(data, q0)
        start = data.oMf[self.robot.tip_frame_id]
        c = sim.controller
        jd = np.array(c.joint_damping_nm_s_per_rad, dtype=float) if c.joint_damping_nm_s_per_rad else np.zeros(n)
        self.controller = ImpedanceController(
            self.robot, c.stiffness_n_per_m, c.damping_n_s_per_m, c.rot_stiffness_nm_per_rad, c.rot_damping_nm_s_per_rad, jd, start.rotation.copy()
        )
        tr = sim.trajectory
        if tr is None:
            self.trajectory = WaypointTrajectory(start.translation, [1.0], [start.translation.tolist()], False, 0)
        else:
            self.trajectory = WaypointTrajectory(
                start.translation, [wp.t_s for wp in tr.waypoints], [wp.position_m for wp in tr.waypoints], tr.loop, tr.loop_from_index
            )
        self.actuators = build_actuators(pcfg)  # the plant's (its anchors and torque constants, under field errors)
        self._field_sensors = None if self.field is None else field.FieldSensors(cfg, self.field)
        self.codecs: list[MessageCodec] = build_codecs(cfg)
        self.frame_period_s = 1.0 / sim.frame_rate_hz
        self.substeps = max(1, int(round(sim.physics_rate_hz / sim.frame_rate_hz)))
        self.rng = np.random.default_rng(sim.seed)
        self.t_s = 0.0
        self.tau_act_nm = self.controller.torque(self.plant.q, self.plant.v, start.translation, np.zeros(3))
        self.saturation = Saturation(actuated_effort_limits(self.robot))  # the drives give at most the URDF's effort
        self._counters = [0] * n
        self._sensing = _sensor_plan(cfg, self.codecs, self.actuators)
        self.extra_tau_nm = np.zeros(n)  # an unmodelled torque added to the plant (e.g. a payload); 0 by default
        # joint-space reference (identification runs): t → (q_d, q̇_d, q̈_d); replaces the Cartesian trajectory
        self.joint_reference: JointReference | None = None
        self.joint_controller = JointTrackingController(self.robot)
        # joint set points received from the gateway (gateway.command): once every joint has one,
        # the impedance controller's target is FK(set point) instead of the scripted trajectory
        self.setpoint_q_rad = np.zeros(n)
        self._setpoint_seen = np.zeros(n, dtype=bool)
        self.following = False
        self.setpoint_updates = 0
        self._sp_data = self.robot.new_data()
        self._x_set = start.translation.copy()
        self._zero3 = np.zeros(3)

    def set_setpoint(self, joint_index: int, q_rad: float) -> None:
        """A joint's position set point (rad), as decoded from a set point frame."""
        self.setpoint_q_rad[joint_index] = q_rad
        self._setpoint_seen[joint_index] = True

    def apply_setpoints(self) -> None:
        """After the frames of one period are in: the controller's target follows FK(set point).
        Until every joint has a set point, the scripted trajectory goes on; when the set points
        stop, the last target holds."""
        if not self.following:
            if not self._setpoint_seen.all():
                return
            self.following = True
        self.robot.forward_kinematics(self._sp_data, self.setpoint_q_rad)
        m = self._sp_data.oMf[self.robot.tip_frame_id]
        self._x_set[:] = m.translation
        self.controller.rotation_target = m.rotation.copy()
        self.setpoint_updates += 1

    def set_state(self, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64]) -> None:
        """Put the plant at (q, q̇) (e.g. the start of an excitation trajectory), friction at rest."""
        p = self.plant
        p.q[:] = q_rad
        p.v[:] = dq_rad_s
        p.friction.reset()
        p.update_contact()

    def excite(self, trajectory: Any) -> None:
        """Play a joint trajectory from its start, wall removed (``proprio sim --excite``,
        ``proprio run --excite``).  ``trajectory.sample(t_s)`` gives (q_d, q̇_d, q̈_d), e.g. an
        identification ``FourierTrajectory``."""
        self.plant.wall = None
        q0, dq0, _ = trajectory.sample(0.0)
        self.set_state(q0, dq0)
        self.t_s = 0.0
        self.joint_reference = trajectory.sample

    @property
    def extra_force_n(self) -> NDArray[np.float64]:
        """A constant world-frame force on the tool at the tip (e.g. a payload's weight), part of the true wrench."""
        return self.plant.extra_force_n

    @property
    def body_force_n(self) -> NDArray[np.float64]:
        """A world-frame force (N) at the point ``body_force_at`` set, on a link other than the
        tool (e.g. the forearm): in the true joint torques, not in the tool's wrench."""
        return self.plant.body_force_n

    def body_force_at(self, frame: str, offset_m: NDArray[np.float64]) -> None:
        """Apply ``body_force_n`` at ``offset_m`` (m) in the link frame ``frame`` (a URDF link)."""
        self.plant.body_force_at(frame, offset_m)

    def sense(self) -> tuple[list[tuple[int, bytes]], Truth]:
        """Sample the sensors now: encoded frames (frame id, data) and the truth at this instant."""
        p = self.plant
        plan = self._sensing
        q = p.q.tolist()
        tau = self.tau_act_nm.tolist()
        # one draw for the tick's noise, in the order joint by joint (chamber A, chamber B, current)
        # that per-signal draws would take: the same stream (Generator.normal is loc + scale·z)
        z = self.rng.standard_normal(plan.draws).tolist() if plan.draws else ()
        k = 0
        frames = []
        counters = self._counters
        mean_pa = plan.mean_pressure_pa
        fs = self._field_sensors
        if fs is not None:
            fs.tick()
        for i, js in enumerate(plan.joints):
            p_a, p_b, cur = js.actuator.signals_for_torque(q[i], tau[i], mean_pa)
            values: dict[str, float] = {js.position: ((q[i] if fs is None else fs.position(i, q[i])) - js.offset_rad) / js.scale}
            if fs is not None:
                p_a, p_b = fs.pressures(i, p_a, p_b)
                cur = fs.current(i, cur)
            if js.pressure_a is not None:
                if plan.pressure_noise_pa > 0:
                    p_a += 0.0 + plan.pressure_noise_pa * z[k]
                    p_b += 0.0 + plan.pressure_noise_pa * z[k + 1]
                    k += 2
                values[js.pressure_a] = p_a
                values[js.pressure_b] = p_b  # type: ignore[index]
            if js.current is not None:
                if plan.current_noise_a > 0:
                    cur += 0.0 + plan.current_noise_a * z[k]
                    k += 1
                values[js.current] = cur
            if js.counter is not None:
                values[js.counter] = counters[i]
                counters[i] = (counters[i] + 1) % 16
            frames.append((js.codec.frame_id, js.codec.encode(values)))
        truth = Truth(
            t_s=self.t_s,
            wrench_env=p.wrench_env.copy(),
            tau_ext_nm=p.tau_ext_nm.copy(),
            tau_friction_nm=p.tau_friction_nm.copy(),
            tau_act_nm=self.tau_act_nm.copy(),
            q_rad=p.q.copy(),
            dq_rad_s=p.v.copy(),
            in_contact=bool(p.wall_force_n.any()),
            saturated=self.saturation.last,
        )
        return frames, truth

    def advance(self) -> None:
        """Compute the controller's next torque and integrate the plant over one sensor period."""
        p = self.plant
        if self.joint_reference is not None:
            q_d, dq_d, ddq_d = self.joint_reference(self.t_s + self.frame_period_s)
            self.tau_act_nm = self.joint_controller.torque(p.q, p.v, q_d, dq_d, ddq_d)
        elif self.following:
            self.tau_act_nm = self.controller.torque(p.q, p.v, self._x_set, self._zero3)
        else:
            x_d, xd_d = self.trajectory.sample(self.t_s)
            self.tau_act_nm = self.controller.torque(p.q, p.v, x_d, xd_d)
        self.saturation.clip(self.tau_act_nm)
        p.advance(self.tau_act_nm + self.extra_tau_nm, self.frame_period_s, self.substeps)
        self.t_s += self.frame_period_s
        if not (all_finite(p.q) and all_finite(p.v)):
            raise FloatingPointError(
                f"the simulated plant diverged at t = {self.t_s:.3f} s: raise simulator.physics_rate_hz (now {self.cfg.simulator.physics_rate_hz:g}) or, at a low frame_rate_hz (the controller's update rate), lower the controller gains"
            )

    def tick(self) -> tuple[list[tuple[int, bytes]], Truth]:
        frames, truth = self.sense()
        self.advance()
        return frames, truth


@dataclass(frozen=True)
class _JointSensors:
    """What ``sense`` needs of one joint, looked up once."""

    codec: MessageCodec
    actuator: Actuator
    position: str
    offset_rad: float
    scale: float
    pressure_a: str | None  # both chamber signals, or None
    pressure_b: str | None
    current: str | None
    counter: str | None


@dataclass(frozen=True)
class _SensorPlan:
    joints: tuple[_JointSensors, ...]
    draws: int  # noise samples per tick
    pressure_noise_pa: float
    current_noise_a: float
    mean_pressure_pa: float


def _sensor_plan(cfg: Config, codecs: list[MessageCodec], actuators: list[Actuator]) -> _SensorPlan:
    sens = cfg.simulator.sensors
    joints = []
    draws = 0
    for j, codec, act in zip(cfg.joints, codecs, actuators):
        s = j.signals
        hydraulic = bool(s.pressure_a and s.pressure_b)
        joints.append(
            _JointSensors(
                codec,
                act,
                s.position,
                j.position_offset_rad,
                j.position_scale,
                s.pressure_a if hydraulic else None,
                s.pressure_b if hydraulic else None,
                s.current or None,
                s.counter or None,
            )
        )
        draws += (2 if hydraulic and sens.pressure_noise_pa > 0 else 0) + (1 if s.current and sens.current_noise_a > 0 else 0)
    return _SensorPlan(tuple(joints), draws, float(sens.pressure_noise_pa), float(sens.current_noise_a), float(sens.mean_pressure_pa))
