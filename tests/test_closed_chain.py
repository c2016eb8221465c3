"""The second reference robot: a parallelogram palletizer as a spanning tree plus a loop
closure (q_tree = G·y).  G against the URDF's loop geometry, the reduced dynamics, the
simulation's loop constraint, and estimation against the simulator's truth."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import scipy.optimize

from conftest import REPO
from proprio.core.build import build_plant_robot, build_stage
from proprio.core.config import load_config
from proprio.core.errors import ConfigError
from proprio.simulator.arm import SimulatedArm
from proprio.simulator.offline import record, replay

PALLET = REPO / "configs" / "pallet4.yaml"
PASSIVE = ("j3_elbow", "j_wrist", "j_coupler")


@pytest.fixture(scope="module")
def robot() -> Any:
    return build_plant_robot(load_config(PALLET))


def closure_residual(robot: Any, data: Any, q_tree: np.ndarray) -> np.ndarray:
    """What the linkage enforces, from the URDF alone: the coupler's end on the forearm's rear
    lever (3 numbers) and the flange level (its z axis vertical: 2 numbers)."""
    import pinocchio as pin

    pin.framesForwardKinematics(robot.model, data, q_tree)
    ((a, b),) = robot.loops
    tool = data.oMf[robot.tip_frame_id].rotation
    return np.concatenate([data.oMf[a].translation - data.oMf[b].translation, tool[:2, 2]])


def solve_passive(robot: Any, data: Any, y: np.ndarray, guess: np.ndarray) -> np.ndarray:
    """The tree coordinates at actuated y, with the passive joints found numerically."""
    names = robot.body_names
    idx = [names.index(p) for p in PASSIVE]
    base = np.zeros(len(names))
    for k, n in enumerate(robot.joint_names):
        base[names.index(n)] = y[k]

    def res(x: np.ndarray) -> np.ndarray:
        q = base.copy()
        q[idx] = x
        return closure_residual(robot, data, q)

    sol = scipy.optimize.least_squares(res, guess[idx], xtol=1e-14, ftol=1e-14, gtol=1e-14)
    q = base.copy()
    q[idx] = sol.x
    return q


def test_g_is_the_loop_closure_of_the_urdf_and_its_derivative(robot: Any) -> None:
    data = robot.new_data()
    rng = np.random.default_rng(0)
    for _ in range(5):
        y = rng.uniform([-1.0, -0.4, -0.4, -1.0], [1.0, 0.6, 0.7, 1.0])
        q_tree = robot.G @ y
        assert np.abs(closure_residual(robot, data, q_tree)).max() < 1e-12  # G closes the loops exactly
        # solved from the geometry alone (start 0.2 rad off), the passive joints are G's
        q_num = solve_passive(robot, data, y, q_tree + 0.2)
        np.testing.assert_allclose(q_num, q_tree, atol=1e-9)
        # and G is the derivative of that solution (central finite differences)
        h = 1e-6
        for k in range(4):
            e = np.zeros(4)
            e[k] = h
            d = (solve_passive(robot, data, y + e, q_tree) - solve_passive(robot, data, y - e, q_tree)) / (2 * h)
            np.testing.assert_allclose(d, robot.G[:, k], atol=1e-6)


def test_reduced_dynamics_are_consistent(robot: Any) -> None:
    """H_y = GᵀHG is the derivative of τ_y(q̈), forward and inverse dynamics invert each other,
    and J_y = J·G maps q̇ to the tool's velocity."""
    import pinocchio as pin

    data = robot.new_data()
    rng = np.random.default_rng(1)
    q, v, a = rng.uniform(-0.5, 0.5, 4), rng.uniform(-1, 1, 4), rng.uniform(-2, 2, 4)
    tau = robot.rnea(data, q, v, a)
    np.testing.assert_allclose(robot.aba(data, q, v, tau), a, atol=1e-9)
    H = robot.crba(data, q)
    np.testing.assert_allclose(H, H.T, atol=1e-9)
    assert np.linalg.eigvalsh(H).min() > 0
    cols = np.column_stack([robot.rnea(data, q, v, np.eye(4)[k]) - robot.rnea(data, q, v, np.zeros(4)) for k in range(4)])
    np.testing.assert_allclose(cols, H, atol=1e-8)
    # J_y q̇ against the finite difference of the tool position
    h = 1e-7
    robot.forward_kinematics(data, q)
    p0 = data.oMf[robot.tip_frame_id].translation.copy()
    robot.forward_kinematics(data, q + h * v)
    p1 = data.oMf[robot.tip_frame_id].translation.copy()
    J = robot.frame_jacobian(data, q, robot.tip_frame_id)
    np.testing.assert_allclose(J[:3] @ v, (p1 - p0) / h, atol=1e-5)
    # gravity: τ_y at rest equals the reduced generalized gravity
    np.testing.assert_allclose(robot.rnea(data, q, np.zeros(4), np.zeros(4)), robot.gravity(data, q), atol=1e-9)
    assert abs(pin.computeTotalMass(robot.model) - 291.0) < 1e-9  # every body of the tree, bars included


@pytest.mark.slow
def test_the_simulation_keeps_the_loop_and_the_estimate_follows_the_truth() -> None:
    """Frictionless plant and model (so the only error is noise and quantization): the loop
    constraint holds over the run, and the push against the pallet is estimated."""
    names = ["j1_base", "j2_shoulder", "j3_drive", "j4_flange"]
    ov: dict[str, Any] = {"simulator.friction": {n: {"kind": "smooth", "coulomb_nm": 0.0, "viscous_nm_s_per_rad": 0.0} for n in names}}
    for i in range(4):
        ov[f"joints.{i}.friction"] = {"coulomb_nm": 0.0, "viscous_nm_s_per_rad": 0.0}
    cfg = load_config(PALLET, ov)
    arm = SimulatedArm(cfg)
    rec = record(cfg, 6.0, arm)
    data = arm.robot.new_data()
    assert max(arm.robot.loop_error_m(data, q) for q in rec.q_true[::20]) < 1e-6
    f_true = np.linalg.norm(rec.wrench_true[:, :3], axis=1)
    run = replay(build_stage(cfg), rec)
    push = (f_true > 100.0) & run.valid
    assert push.sum() > 1000, "the run pushes on the pallet"
    rel = np.linalg.norm(run.wrench_est[push, :3] - run.wrench_true[push, :3], axis=1) / f_true[push]
    assert np.median(rel) < 0.03, np.median(rel)


def test_closed_chain_config_errors_name_the_key() -> None:
    with pytest.raises(ConfigError) as e:
        load_config(PALLET, {"robot.closed_chain.tree.j_coupler": None})
    assert e.value.key.startswith("robot.closed_chain.tree")
    with pytest.raises(ConfigError) as e:
        load_config(PALLET, {"robot.closed_chain.tree.j3_drive": {"j3_drive": 2.0}})
    assert e.value.key == "robot.closed_chain.tree.j3_drive"
    with pytest.raises(ConfigError) as e:
        load_config(PALLET, {"robot.closed_chain.loops": [["coupler_end", "nowhere"]]})
    assert e.value.key == "robot.closed_chain.loops[0]"
    with pytest.raises(ConfigError) as e:
        load_config(PALLET, {"robot.closed_chain": None})
    assert e.value.key == "joints"
