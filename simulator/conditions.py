"""The estimator's model under each benchmark condition, and the model-error floor.

- ``exact``: the plant's inertial parameters, and the best Coulomb + viscous fit of
  the plant's friction (least squares on its steady-state curve; the MuJoCo plant's
  friction is Coulomb + viscous already: its own coefficients);
- ``perturbed``: every link's mass and inertia off by 15 % and every joint's
  friction coefficients off by 30 %, each with a seeded random sign;
- ``tared``: perturbed (the tare is applied by the run, not the model; its floor is the
  floor minus what the same tare takes from the floor, :func:`tared_floor_offset_nm`).

The floor: at each sample the simulator knows both models and the plant's actual
friction torque, so the tip error that the model difference alone implies is
F_floor = DLS(Jᵀ)⁻¹ [ (RNEA_est − RNEA_plant)(q, q̇, 0) + τf_est(q̇) − τf_plant ].

Shared by ``proprio bench accuracy`` and the teleoperation study.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from proprio.core import build
from proprio.core.config.schema import Config
from proprio.estimator.friction import CoulombViscous
from proprio.estimator.model import RobotModel
from proprio.estimator.stage import EstimationStage
from proprio.estimator.tare import friction_bands_nm, sliding_joints, tare_offset_nm
from proprio.simulator.offline import Recording

INERTIA_ERROR = 0.15  # relative error of every link's mass and inertia in ``perturbed``
FRICTION_ERROR = 0.30  # relative error of every friction coefficient in ``perturbed``


def plant_coulomb_viscous(cfg: Config) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(Coulomb, viscous) per joint closest to the friction of ``simulator.plant``'s plant."""
    if cfg.simulator.plant == "mujoco":
        from proprio.simulator.mujoco_arm import mujoco_joint_friction

        return mujoco_joint_friction(cfg)
    return fit_coulomb_viscous(cfg)


def fit_coulomb_viscous(cfg: Config) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Least-squares Coulomb + viscous fit of each joint's plant friction on its
    steady-state curve Fc + (Fs − Fc)·exp(−(v/vs)²) + Fv·v, for 0.01 ≤ v ≤ 1 rad/s."""
    v = np.linspace(0.01, 1.0, 200)
    fc, fv = [], []
    for j in cfg.joints:
        p = cfg.simulator.friction.get(j.name)
        if p is None:
            fc.append(j.friction.coulomb_nm)
            fv.append(j.friction.viscous_nm_s_per_rad)
            continue
        if p.kind == "smooth":
            curve = p.coulomb_nm * np.tanh(v / p.smooth_velocity_rad_s) + p.viscous_nm_s_per_rad * v
        else:
            fs = max(p.static_nm, p.coulomb_nm)
            curve = p.coulomb_nm + (fs - p.coulomb_nm) * np.exp(-((v / p.stribeck_velocity_rad_s) ** 2)) + p.viscous_nm_s_per_rad * v
        a = np.column_stack([np.ones_like(v), v])
        sol, *_ = np.linalg.lstsq(a, curve, rcond=None)
        fc.append(max(0.0, float(sol[0])))
        fv.append(max(0.0, float(sol[1])))
    return np.array(fc), np.array(fv)


@dataclass
class EstimatorModel:
    robot: RobotModel
    friction: CoulombViscous


def condition_models(cfg: Config, plant: RobotModel, seed: int) -> dict[str, EstimatorModel]:
    fc, fv = plant_coulomb_viscous(cfg)
    vs = np.array([j.friction.smooth_velocity_rad_s for j in cfg.joints])
    rng = np.random.default_rng(seed)
    n_links = plant.model.nbodies - 1
    inertia_scale = 1.0 + INERTIA_ERROR * rng.choice([-1.0, 1.0], n_links)
    fric_scale = 1.0 + FRICTION_ERROR * rng.choice([-1.0, 1.0], (2, len(fc)))
    exact = EstimatorModel(plant, CoulombViscous(fc, fv, vs))
    perturbed = EstimatorModel(plant.copy_with_inertia_scale(inertia_scale), CoulombViscous(fc * fric_scale[0], fv * fric_scale[1], vs))
    return {"exact": exact, "perturbed": perturbed, "tared": perturbed}


def make_stage(cfg: Config, kind: str, m: EstimatorModel) -> EstimationStage:
    return build.build_stage(cfg, robot=m.robot, kind=kind, friction=m.friction)


def floor_joint_torque(rec: Recording, plant: RobotModel, m: EstimatorModel) -> NDArray[np.float64]:
    """(N, n) the external joint-torque error (N·m) that the model difference alone implies, at each
    sample: (RNEA_est − RNEA_plant)(q, q̇, 0) + τf_est(q̇) − τf_plant.

    ``plant`` is the plant's rigid-body model as Pinocchio sees it; for the MuJoCo plant that
    is a Pinocchio model of the same URDF and armature (``MujocoArm.robot``): the floor is the
    benchmark's judge of the estimator's model error, not part of the plant, so its RNEA may
    be Pinocchio's, while the friction torque is the plant's own truth (MuJoCo's
    frictionloss and damping forces for the MuJoCo plant)."""
    dp, de = plant.new_data(), m.robot.new_data()
    zero = np.zeros(plant.nv)
    tau_f = np.zeros(plant.nv)
    out = np.zeros_like(rec.q_true)
    for k in range(len(rec.t_s)):
        q, dq = rec.q_true[k], rec.dq_true[k]
        out[k] = m.robot.rnea(de, q, dq, zero) - plant.rnea(dp, q, dq, zero) + m.friction.torque_nm(dq, tau_f) - rec.tau_friction_true[k]
    return out


def tared_floor_offset_nm(
    cfg: Config, floor_tau_window_nm: NDArray[np.float64], dq_window_rad_s: NDArray[np.float64], m: EstimatorModel
) -> NDArray[np.float64]:
    """The joint offset (N·m) the estimator's tare (:mod:`estimator.tare`) would take from the
    floor over the tare's window ((N, n) floor torques and joint speeds in it): the floor's mean
    beyond each joint's friction band, stuck or sliding as the speeds say."""
    stuck, sliding_band, speed = build.tare_bands(cfg, m.friction)
    sliding = sliding_joints(dq_window_rad_s, speed)
    return tare_offset_nm(floor_tau_window_nm.mean(axis=0), friction_bands_nm(sliding, stuck, sliding_band))


def floor_wrench(cfg: Config, rec: Recording, plant: RobotModel, m: EstimatorModel, floor_tau: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """(N, 3) tip force error implied by the model difference alone, at each sample: the wrench
    map of :func:`floor_joint_torque` (or of ``floor_tau`` when given, e.g. a tared one)."""
    if floor_tau is None:
        floor_tau = floor_joint_torque(rec, plant, m)
    wm = build.build_wrench_map(cfg, m.robot, m.friction)
    out = np.zeros((len(rec.t_s), 3))
    for k in range(len(rec.t_s)):
        wm.update(rec.q_true[k], floor_tau[k])
        out[k] = wm.wrench[:3]
    return out
