"""The master-to-slave mapping and the slave's damped least squares IK."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import REPO
from proprio.core.build import build_plant_robot
from proprio.core.config import load_config
from proprio.core.mapping import DampedLeastSquaresIK, WorkspaceMapping

CONFIGS = REPO / "configs"


@pytest.mark.parametrize("robot", ["grips6", "pallet4"])
def test_ik_reaches_targets_in_the_workspace_within_limits(robot: str) -> None:
    cfg = load_config(CONFIGS / f"{robot}.yaml")
    model = build_plant_robot(cfg)
    q0 = np.array(cfg.simulator.initial_q_rad) if cfg.simulator.initial_q_rad else model.neutral()
    ik = DampedLeastSquaresIK(model, orientation_weight=0.3 if model.nv >= 6 else 0.0)
    rng = np.random.default_rng(3)
    lo, hi, _ = model.limits()
    start = ik.tip_pose(q0)
    x0, r0 = start.translation.copy(), start.rotation.copy()
    for _ in range(20):
        # targets from reachable configurations near the start, so the truth is known to be reachable
        q_true = np.clip(q0 + rng.uniform(-0.25, 0.25, model.nv), lo, hi)
        target = ik.tip_pose(q_true).translation.copy()
        q = ik.solve(q0, target, r0 if ik.orientation_weight else None)
        assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
        data = model.new_data()
        model.forward_kinematics(data, q)
        assert np.linalg.norm(data.oMf[model.tip_frame_id].translation - target) < 1e-3, (q_true, q)
    assert np.linalg.norm(x0) > 0.1


def test_ik_out_of_reach_reports_the_residual_and_stays_in_limits() -> None:
    cfg = load_config(CONFIGS / "grips6.yaml")
    model = build_plant_robot(cfg)
    ik = DampedLeastSquaresIK(model)
    q = ik.solve(np.array(cfg.simulator.initial_q_rad), np.array([10.0, 0.0, 0.0]))
    lo, hi, _ = model.limits()
    assert ik.residual_m > 5.0 and np.all(q >= lo) and np.all(q <= hi)


def test_mapping_is_consistent_both_ways() -> None:
    rot = pin.rpy.rpyToMatrix(0.1, -0.2, 0.7)
    m = WorkspaceMapping(scale=4.0, offset_m=np.array([0.8, 0.0, -0.05]), rotation=rot, force_scale=0.02)
    x_m = np.array([0.01, -0.03, 0.02])
    x_s = m.slave_position_m(x_m)
    assert np.allclose(m.master_position_m(x_s), x_m)
    assert np.isclose(np.linalg.norm(x_s - m.offset_m), 4.0 * np.linalg.norm(x_m))
    f_s = np.array([0.0, 0.0, 150.0])
    assert np.isclose(np.linalg.norm(m.master_force_n(f_s)), 3.0)
    # the force felt along a master direction is the slave force along the mapped direction
    d = np.array([0.0, 0.0, 1.0])
    assert np.isclose(m.master_force_n(f_s) @ d, 0.02 * f_s @ (rot @ d))
    for bad in ({"scale": 0.0}, {"scale": float("nan")}, {"force_scale": -1.0}, {"rotation": np.diag([1.0, 1.0, -1.0])}):
        with pytest.raises(ValueError):
            WorkspaceMapping(**bad)
