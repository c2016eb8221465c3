"""The closed teleoperation loop, lockstep on simulated time (no bus, no real time).

One control period dt (the gateway's rate, 1 ms by default), at t_k:

1. the simulated slave's sensors are sampled and encoded (``SimulatedArm.sense``, or the MuJoCo plant's: ``simulator.plant``);
   the frames go through the daemon's decoder and joint-state builder and the
   configured estimation stage, exactly as in ``simulator.offline.record`` +
   ``replay``, giving the estimated tip wrench F̂ (what the gateway would publish);
2. the scheme (PP or FP) computes the master's force from the master state, the
   slave's *measured* tip (forward kinematics of the decoded encoders) and F̂; the
   motors saturate it;
3. the operator's hand pushes on the handle; the master + hand are integrated over dt;
4. the new master position is mapped to a slave tip target, solved by damped least
   squares IK within the joint limits, and FK of the IK solution becomes the
   slave's Cartesian impedance target (the config's controller: pressing the target
   below the wall gives ≈ Kp·depth); the slave's plant is integrated over dt.

The truth (contact force, Jᵀ F_env, friction) comes from the plant and is only
recorded, never fed back.  Deterministic for a seed (sensor noise, perturbation).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprio.core import build
from proprio.core.config import load_config
from proprio.core.config.schema import Config
from proprio.core.mapping import DampedLeastSquaresIK, WorkspaceMapping
from proprio.estimator.quality import finalize
from proprio.simulator.conditions import EstimatorModel, condition_models, make_stage
from proprio.simulator.offline import SensorPath
from proprio.simulator.plants import make_arm
from proprio.simulator.scenarios import anchor_points
from proprio.teleop.master import CartesianMaster, MasterParams
from proprio.teleop.operator import HandParams, Operator, Phases, scripted_operator
from proprio.teleop.schemes import ForcePosition, PositionPosition, PPGains

MODELS = ("config", "exact", "perturbed")

# master axes x right, y up, z toward the operator (a desktop stylus device) → slave
# world x forward, y left, z up: columns are the images of the master's axes
MASTER_TO_WORLD = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class TeleopOptions:
    """:param scale: slave metres per master metre.
    :param rendered_stiffness_n_per_m: the slave controller's stiffness Kp as felt at the
        master (N/m); sets force_scale = this / (scale · Kp), and K_pp to this.
    :param pp_damping_n_s_per_m: B_pp (N·s/m at the master).
    :param press_force_n: the push (N at the slave) the operator means to make; the hand
        aims below the surface by the depth that gives it through the rendered
        stiffness in series with its own: (F/(scale·Kp))·(1 + k_r/K_h) (master m).
    :param estimator: estimator kind (None: the config's).
    :param model: the estimator's model: ``config`` (what the gateway builds from the
        config), ``exact`` or ``perturbed`` (``proprio bench accuracy``'s conditions).
    :param tare: FP: zero the estimate at rest in free space before moving (as one
        zeroes a force sensor), averaged over ``estimator.tare_ms``.
    :param time_scale: the operator script's times × this."""

    scale: float = 4.0
    rendered_stiffness_n_per_m: float = 500.0
    pp_damping_n_s_per_m: float = 10.0
    press_force_n: float = 150.0
    estimator: str | None = None
    model: str = "config"
    tare: bool = True
    time_scale: float = 1.0
    master: MasterParams = field(default_factory=MasterParams)
    hand: HandParams = field(default_factory=HandParams)


@dataclass
class TeleopRun:
    """One scheme's run, one row per control period.  Master quantities in master axes,
    slave quantities in the slave's world axes; forces in N, positions in m."""

    scheme: str
    dt_s: float
    force_scale: float
    phases: Phases
    t_s: NDArray[np.float64]
    x_m: NDArray[np.float64]  # (N, 3) master position
    v_m: NDArray[np.float64]  # (N, 3) master velocity (m/s)
    x_i_m: NDArray[np.float64]  # (N, 3) the operator's intended position
    f_felt_n: NDArray[np.float64]  # (N, 3) what the motors render (after saturation)
    f_cmd_n: NDArray[np.float64]  # (N, 3) the scheme's command (before saturation)
    f_true_m_n: NDArray[np.float64]  # (N, 3) force_scale · Rᵀ · F_env,true: the ideal felt force
    f_env_true_n: NDArray[np.float64]  # (N, 3) true contact force on the slave's tool (world)
    f_env_est_n: NDArray[np.float64]  # (N, 3) the gateway's estimate (world)
    est_flags: NDArray[np.int64]
    x_s_m: NDArray[np.float64]  # (N, 3) slave tip, from the decoded encoders
    x_d_m: NDArray[np.float64]  # (N, 3) slave impedance target (FK of the IK solution)
    ik_residual_m: NDArray[np.float64]
    tau_env_true_nm: NDArray[np.float64]  # (N, n) Jᵀ F_env (truth)
    tau_react_nm: NDArray[np.float64]  # (N, n) Jᵀ (R f_felt / force_scale): the felt force as a slave joint torque
    energy_in_j: NDArray[np.float64]  # energy the hand has put into the teleoperator through the handle (J)
    in_contact: NDArray[np.bool_]
    q_true: NDArray[np.float64]
    dq_true: NDArray[np.float64]
    tau_friction_true: NDArray[np.float64]
    tare_index: int | None
    estimator_model: EstimatorModel | None = None  # the FP estimator's model (for the floor)
    wall_clock_s: float = 0.0


class TeleopSim:
    """Everything but the scheme, built once per config; ``run`` builds a fresh slave,
    master, operator and estimator for each scheme so runs are independent."""

    def __init__(self, config: Path | Config, opts: TeleopOptions | None = None, seed: int = 0, overrides: dict[str, Any] | None = None) -> None:
        self.opts = opts or TeleopOptions()
        if isinstance(config, Config):
            self.cfg = config
        else:
            self.cfg = load_config(config, {**(overrides or {}), "simulator.seed": seed})
        self.seed = seed
        cfg = self.cfg
        if self.opts.model not in MODELS:
            raise ValueError(f"unknown estimator model {self.opts.model!r} (known: {list(MODELS)})")
        if abs(cfg.simulator.frame_rate_hz - cfg.gateway.rate_hz) > 1e-9:
            raise ValueError("teleop needs simulator.frame_rate_hz == gateway.rate_hz (lockstep)")
        if not cfg.simulator.wall.enabled:
            raise ValueError("teleop needs simulator.wall.enabled (the environment to touch)")
        hover, _press = anchor_points(cfg)
        self.hover_m = np.array(hover)
        w = cfg.simulator.wall
        self.wall_point_m = np.array(w.point_m, dtype=float)
        self.wall_normal = np.array(w.normal, dtype=float) / np.linalg.norm(w.normal)
        kp = cfg.simulator.controller.stiffness_n_per_m
        o = self.opts
        self.mapping = WorkspaceMapping(
            scale=o.scale, offset_m=self.hover_m, rotation=MASTER_TO_WORLD, force_scale=o.rendered_stiffness_n_per_m / (o.scale * kp)
        )
        self.pp_gains = PPGains(o.rendered_stiffness_n_per_m, o.pp_damping_n_s_per_m)
        self.phases = Phases().scaled(o.time_scale)

    def estimator_model(self, plant_robot: Any) -> EstimatorModel:
        if self.opts.model == "config":
            return EstimatorModel(build.build_robot(self.cfg), build.build_friction(self.cfg))
        return condition_models(self.cfg, plant_robot, self.seed)[self.opts.model]

    def operator(self) -> Operator:
        o = self.opts
        depth_m = (
            o.press_force_n / (o.scale * self.cfg.simulator.controller.stiffness_n_per_m) * (1.0 + o.rendered_stiffness_n_per_m / o.hand.stiffness_n_per_m)
        )
        return scripted_operator(self.mapping, self.hover_m, self.wall_point_m, self.wall_normal, self.opts.hand, depth_m, self.phases)

    def run(self, scheme: str, duration_s: float) -> TeleopRun:
        """One scheme over ``duration_s`` of simulated time (s), from rest at the hover point."""
        cfg, o, mapping = self.cfg, self.opts, self.mapping
        if scheme == "pp":
            law: PositionPosition | ForcePosition = PositionPosition(mapping, self.pp_gains)
        elif scheme == "fp":
            law = ForcePosition(mapping)
        else:
            raise ValueError(f"unknown scheme {scheme!r} (pp or fp)")
        arm = make_arm(cfg)
        robot = arm.robot
        n = robot.nv
        model = self.estimator_model(robot)
        stage = make_stage(cfg, o.estimator or cfg.estimator.kind, model)
        sensors = SensorPath(cfg, arm)
        builder = sensors.builder
        ik = DampedLeastSquaresIK(robot, orientation_weight=0.3 if n >= 6 else 0.0)
        r_target = arm.controller.rotation_target if n >= 6 else None
        # the slave starts at rest at the hover point (the master's origin)
        q_ik = ik.solve(arm.plant.q, self.hover_m, r_target)
        arm.set_state(q_ik, np.zeros(n))
        target = _Target(ik.tip_pose(q_ik).translation)
        arm.trajectory = target  # type: ignore[assignment]  # the arm samples (x_d, ẋ_d) from it
        arm.tau_act_nm = arm.controller.torque(arm.plant.q, arm.plant.v, target.x_d, target.xd_d)
        master = CartesianMaster(o.master)
        op = self.operator()
        dt = 1.0 / cfg.gateway.rate_hz
        steps = int(round(duration_s / dt))
        tare_cycles = max(1, int(round(cfg.estimator.tare_ms * 1e-3 / dt)))
        k_tare = int(round(self.phases.rest_s * 0.8 / dt)) - tare_cycles if (o.tare and scheme == "fp") else None
        if k_tare is not None and k_tare * dt < cfg.estimator.warmup_ms * 1e-3:
            raise ValueError("the rest phase is too short to tare after the estimator's warm-up")

        def z(*shape: int) -> NDArray[np.float64]:
            return np.zeros((steps, *shape))

        out = TeleopRun(
            scheme,
            dt,
            mapping.force_scale,
            self.phases,
            z(),
            z(3),
            z(3),
            z(3),
            z(3),
            z(3),
            z(3),
            z(3),
            z(3),
            np.zeros(steps, dtype=np.int64),
            z(3),
            z(3),
            z(),
            z(n),
            z(n),
            z(),
            np.zeros(steps, dtype=bool),
            z(n),
            z(n),
            z(n),
            k_tare,
        )
        data = robot.new_data()
        tip = robot.tip_frame_id
        rt_fs = mapping.force_scale * mapping.rotation.T
        r_over_fs = mapping.rotation / mapping.force_scale
        m_m, b_m = o.master.mass_kg, o.master.damping_n_s_per_m
        x_d_prev = target.x_d.copy()
        e_ctrl = e_diss = 0.0
        v_s = np.zeros(3)
        t_wall = time.perf_counter()
        for k in range(steps):
            frames, truth = arm.sense()
            t = truth.t_s
            sensors.feed(frames, t)
            if k == 0:
                stage.reset(builder.q_rad, builder.dq_rad_s)
            if k == k_tare:
                stage.tare(tare_cycles)
            flags = finalize(stage.step(builder.q_rad, builder.dq_rad_s, builder.tau_m_nm, dt))
            robot.forward_kinematics(data, builder.q_rad)
            x_s = data.oMf[tip].translation
            jac = robot.frame_jacobian(data, builder.q_rad, tip)
            np.dot(jac[:3], builder.dq_rad_s, out=v_s)
            f_cmd = law.command(master.x_m, master.v_m, x_s, v_s, stage.wrench, flags)
            out.f_cmd_n[k] = f_cmd
            f_felt = master.saturate(f_cmd)
            f_hand = op.force(t, master.x_m, master.v_m)
            # record the state at t_k
            out.t_s[k] = t
            out.x_m[k] = master.x_m
            out.v_m[k] = master.v_m
            out.x_i_m[k] = op.x_i_m
            out.f_felt_n[k] = f_felt
            out.f_env_true_n[k] = truth.wrench_env[:3]
            np.dot(rt_fs, truth.wrench_env[:3], out=out.f_true_m_n[k])
            out.f_env_est_n[k] = stage.wrench[:3]
            out.est_flags[k] = flags
            out.x_s_m[k] = x_s
            out.x_d_m[k] = target.x_d
            out.ik_residual_m[k] = ik.residual_m
            out.tau_env_true_nm[k] = truth.tau_ext_nm
            np.dot(jac[:3].T, r_over_fs @ f_felt, out=out.tau_react_nm[k])
            out.in_contact[k] = truth.in_contact
            out.q_true[k] = truth.q_rad
            out.dq_true[k] = truth.dq_rad_s
            out.tau_friction_true[k] = truth.tau_friction_nm
            # master + hand over [t_k, t_k+1]; energy through the handle (hand → teleoperator)
            master.step(f_hand, o.hand.mass_kg, dt)
            v = master.v_m
            e_ctrl -= float(f_felt @ v) * dt
            e_diss += b_m * float(v @ v) * dt
            out.energy_in_j[k] = 0.5 * m_m * float(v @ v) + e_diss + e_ctrl
            # the slave's target for [t_k, t_k+1]
            q_ik = ik.solve(q_ik, mapping.slave_position_m(master.x_m), r_target)
            robot.forward_kinematics(data, q_ik)
            target.x_d[:] = data.oMf[tip].translation
            np.subtract(target.x_d, x_d_prev, out=target.xd_d)
            target.xd_d /= dt
            x_d_prev[:] = target.x_d
            arm.advance()
        out.wall_clock_s = time.perf_counter() - t_wall
        out.estimator_model = model
        return out


class _Target:
    """The slave's Cartesian impedance target, set each period by the loop (duck-types
    ``WaypointTrajectory.sample``)."""

    def __init__(self, x0_m: NDArray[np.float64]) -> None:
        self.x_d = np.asarray(x0_m, dtype=float).copy()
        self.xd_d = np.zeros(3)

    def sample(self, t_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self.x_d, self.xd_d
