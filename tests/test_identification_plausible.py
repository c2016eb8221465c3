"""Identified full parameters are physically plausible: the prior (the URDF) decides what the data
cannot see.  grips6's first axis is vertical, so the turret's mass never enters the dynamics; the
wrist masses enter only as sums.  A fit that let those collapse (the turret at 0.003 kg for 12 kg,
the wrist yaw at 0.046 kg for 2.5 kg) still reproduced β, so the base-parameter figures did not
show it: these tests look at the full parameters, on data generated from known parameters."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import REPO
from proprio.core.build import build_friction, build_robot
from proprio.core.config import load_config
from proprio.identification.base import BaseParameters, base_parameters, random_states
from proprio.identification.data import Prepared
from proprio.identification.model import IdentificationModel, model_for
from proprio.identification.run import true_theta
from proprio.identification.solve import Identified, prior_decided, solve, validation

MIN_SPEED = 0.1  # rad/s, as identify's default


def _data(idm: IdentificationModel, theta: np.ndarray, samples: int, noise_nm: np.ndarray, seed: int) -> Prepared:
    """Joint torques of ``theta`` at random states, plus white noise (N·m per joint)."""
    rng = np.random.default_rng(seed)
    q, dq, ddq = random_states(idm, samples, rng)
    dq = np.sign(dq) * (0.15 + np.abs(dq))  # above the fit's min speed
    tau = (idm.stack(q, dq, ddq) @ theta).reshape(samples, idm.n) + rng.normal(0.0, 1.0, (samples, idm.n)) * noise_nm
    return Prepared(q, dq, ddq, tau, 0.01 * np.arange(samples))


@pytest.fixture(scope="module")
def grips6() -> tuple[IdentificationModel, BaseParameters, np.ndarray, np.ndarray]:
    cfg = load_config(REPO / "configs" / "grips6.yaml")
    idm = model_for(cfg)
    return idm, base_parameters(idm), true_theta(cfg, idm), idm.theta_of(build_robot(cfg), build_friction(cfg))


def _masses(idm: IdentificationModel, theta: np.ndarray) -> np.ndarray:
    return np.array([theta[10 * i] for i in range(idm.nb)])


def _check_physical(idm: IdentificationModel, ident: Identified) -> None:
    for i, name in enumerate(idm.robot.body_names):
        w = np.linalg.eigvalsh(pin.PseudoInertia.FromDynamicParameters(np.asarray(idm.body(ident.theta, i), dtype=float)).toMatrix())
        assert w.min() > 1e-6 * w.max(), f"{name}: pseudo-inertia degenerate or indefinite, eigenvalues {w}"
        I = pin.Inertia.FromDynamicParameters(np.asarray(idm.body(ident.theta, i), dtype=float)).inertia  # at the centre of mass
        p = np.linalg.eigvalsh(I)
        assert p.min() > 0.0 and all(p[k] < p[(k + 1) % 3] + p[(k + 2) % 3] for k in range(3)), f"{name}: principal moments {p}"
    assert (idm.armature(ident.theta) > 0).all() and (idm.coulomb(ident.theta) > 0).all() and (idm.viscous(ident.theta) > 0).all()
    assert ident.plausible, ident.plausibility


@pytest.mark.parametrize("prior_factor", [1.0, 1.3])
def test_identified_masses_stay_near_the_prior_where_the_data_cannot_see_them(
    grips6: tuple[IdentificationModel, BaseParameters, np.ndarray, np.ndarray], prior_factor: float
) -> None:
    """Every link mass within 0.5–2× the prior (the URDF), every body a real rigid body, the
    turret's unobservable mass the prior's, and the base parameters still the data's.
    ``prior_factor``: the prior's inertial parameters that far from the truth (1.3: 30 % too heavy)."""
    idm, base, truth, prior = grips6
    prior = prior.copy()
    prior[: 10 * idm.nb] *= prior_factor
    noise = np.array([0.5, 0.8, 0.5, 0.1, 0.05, 0.02])  # N·m per joint, ≈ the simulator's residual
    ident = solve(idm, base, _data(idm, truth, 1500, noise, seed=1), prior, MIN_SPEED)
    m, m0 = _masses(idm, ident.theta), _masses(idm, prior)
    assert ((m > 0.5 * m0) & (m < 2.0 * m0)).all(), f"masses {np.round(m, 3)} kg against the prior's {np.round(m0, 3)}"
    _check_physical(idm, ident)
    # the first axis is vertical: the turret's mass is in no base parameter, the prior decides it
    decided = prior_decided(idm, ident.seen)
    assert "j1_azimuth.m" in decided["unobserved"] and "j5_wrist_yaw.m" in decided["in_combinations"]
    assert abs(m[0] / m0[0] - 1.0) < 0.05, m[0]
    # what the data do see is still the data's: the significant base parameters and the torques
    bt = base.project(truth)
    big = np.abs(bt) > 0.05 * np.abs(bt).max()
    rel = np.abs(base.project(ident.theta) - bt)[big] / np.abs(bt)[big]
    assert rel.max() < 0.02, f"the parameter file's base parameters off by up to {100 * rel.max():.2f} %"
    held = _data(idm, truth, 300, noise, seed=2)
    val = validation(idm, base, base.project(ident.theta), held, MIN_SPEED)["rms_nm"]
    val_beta = validation(idm, base, ident.beta, held, MIN_SPEED)["rms_nm"]
    assert (np.array(val) < 1.05 * np.array(val_beta)).all(), (val, val_beta)
