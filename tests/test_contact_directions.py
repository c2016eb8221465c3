"""Contacts in several directions (``--scenarios contacts``): the walls at other orientations,
the tangential push and the forearm contact, their ground truth on the plants, and the
benchmark's figures for them."""

from __future__ import annotations

import math
import subprocess
import sys
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from numpy.typing import NDArray

from conftest import DEFAULT_YAML, REPO
from proprio.bench.accuracy import run_benchmark
from proprio.core.config import load_config
from proprio.core.config.schema import Config
from proprio.core.errors import ConfigError
from proprio.simulator.offline import Recording, record
from proprio.simulator.plants import make_arm
from proprio.simulator.scenarios import POSE_SHIFT_M, SCENARIO_SETS, Scenario, contact_scenarios, pose_scenarios, scenario_set

NEW = ("push_side_wall", "push_inclined_wall", "push_tangential", "forearm_contact", "upper_arm_contact")
BODY = ("forearm_contact", "upper_arm_contact")
DEFAULT = ("free_space", "contact_step", "sustained_push", "sliding", "payload")
HOLD_S = 0.5  # short holds: the steady window is still 0.5 s after the press has settled


def _scenario(cfg: Config, name: str) -> Scenario:
    return next(s for s in contact_scenarios(cfg, hold_s=HOLD_S) if s.name == name)


def _record(name: str, plant: str = "builtin") -> tuple[Scenario, Config, Recording]:
    base = load_config(DEFAULT_YAML)
    sc = _scenario(base, name)
    cfg = load_config(DEFAULT_YAML, {**sc.overrides(), "simulator.plant": plant})
    arm = make_arm(cfg)
    hook = None
    if sc.body_force is not None:
        bf = sc.body_force

        def hook(k: int, t: float, a: Any) -> None:
            if k == 0:
                a.body_force_at(bf.frame, np.array(bf.offset_m))
            a.body_force_n[:] = bf.at(t)

    return sc, cfg, record(cfg, sc.duration_s, arm, hook)


def _window_mean(sc: Scenario, rec: Recording, x: NDArray[np.float64]) -> NDArray[np.float64]:
    assert sc.steady_window_s is not None
    w = (rec.t_s >= sc.steady_window_s[0]) & (rec.t_s < sc.steady_window_s[1])
    return np.asarray(x[w].mean(axis=0), dtype=float)


def test_scenario_sets_keep_the_default_five() -> None:
    cfg = load_config(DEFAULT_YAML)
    assert tuple(s.name for s in scenario_set(cfg, 1.0, "default")) == DEFAULT
    assert tuple(s.name for s in scenario_set(cfg, 1.0, "contacts")) == NEW
    poses = tuple(f"sustained_push_{p}" for p in ("reach_in", "reach_out", "left", "right"))
    assert tuple(s.name for s in scenario_set(cfg, 1.0, "poses")) == poses
    assert tuple(s.name for s in scenario_set(cfg, 1.0, "all")) == DEFAULT + NEW + poses
    assert SCENARIO_SETS == ("default", "contacts", "poses", "all")
    with pytest.raises(ConfigError) as e:
        scenario_set(cfg, 1.0, "bogus")
    assert e.value.key == "--scenarios"


def test_walls_are_placed_from_the_hover_point() -> None:
    """The side wall's normal is horizontal, the inclined one's 45° from vertical; both surfaces
    are WALL_GAP_M from the hover point along the push, and the overrides carry the whole wall."""
    cfg = load_config(DEFAULT_YAML)
    hover = np.array(cfg.simulator.trajectory.waypoints[0].position_m)  # type: ignore[union-attr]
    side, incl = _scenario(cfg, "push_side_wall"), _scenario(cfg, "push_inclined_wall")
    for sc, tilt_deg in ((side, 90.0), (incl, 45.0)):
        assert sc.wall is not None
        n = np.array(sc.wall["normal"])
        assert math.isclose(float(np.degrees(np.arccos(n[2]))), tilt_deg, abs_tol=1e-6), (sc.name, n)
        height = float(np.dot(hover - np.array(sc.wall["point_m"]), n))
        assert math.isclose(height, 0.03, abs_tol=1e-9), (sc.name, height)
        wall = load_config(DEFAULT_YAML, sc.overrides()).simulator.wall
        assert wall.stiffness_n_per_m == cfg.simulator.wall.stiffness_n_per_m and np.allclose(wall.normal, n)
    tang = _scenario(cfg, "push_tangential")
    assert tang.wall is not None and tang.wall["friction_coefficient"] > cfg.simulator.wall.friction_coefficient


@pytest.mark.slow
@pytest.mark.parametrize("name", ["push_side_wall", "push_inclined_wall", "push_tangential"])
def test_wall_truth_points_into_the_wall(name: str) -> None:
    """Builtin plant, steady hold: the true force on the tool is along the wall's outward normal
    (the tool presses into the wall), ~ the controller's press; the walls' force is normal when
    held, and the drag's has a tangential part ≥ 0.3 of the normal one, against the drag."""
    sc, cfg, rec = _record(name)
    assert sc.wall is not None
    n = np.array(sc.wall["normal"], dtype=float)
    f = _window_mean(sc, rec, rec.wrench_true[:, :3])
    fn = float(np.dot(f, n))
    ft = f - fn * n
    assert rec.saturated is not None and not rec.saturated.any()
    assert fn > 50.0, (name, f)  # ~ 12 kN/m × 2 cm through a 200 kN/m wall, minus stiction
    if name == "push_tangential":
        drag = np.array(sc.waypoints[-1][1]) - np.array(sc.waypoints[-2][1])
        assert np.linalg.norm(ft) >= 0.3 * fn, (f, fn)
        assert float(np.dot(ft, drag)) < 0.0  # friction opposes the drag
    else:
        assert np.linalg.norm(ft) < 0.05 * fn, (name, f)
    # the truth's joint torques are Jᵀ of it (no other external force)
    tau = _window_mean(sc, rec, rec.tau_ext_true)
    assert np.linalg.norm(tau) > 1.0


def _pinocchio_tau(cfg: Config, q: NDArray[np.float64], frame: str, offset: NDArray[np.float64], f: NDArray[np.float64]) -> NDArray[np.float64]:
    """Jᵀ·f at ``offset`` in ``frame``, by Pinocchio from the URDF alone: a frame added at the
    point, its world-aligned linear Jacobian."""
    model = pin.buildModelFromUrdf(str(cfg.robot.urdf))
    parent = model.frames[model.getFrameId(frame)]
    placement = parent.placement * pin.SE3(np.eye(3), np.asarray(offset, dtype=float))
    fid = model.addFrame(pin.Frame("contact_point", parent.parentJoint, placement, pin.FrameType.OP_FRAME))
    data = model.createData()
    jac = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
    return np.asarray(jac[:3].T @ f, dtype=float)


@pytest.mark.parametrize("plant", ["builtin", "mujoco"])
def test_forearm_truth_is_jacobian_transpose_of_the_force(plant: str) -> None:
    """At a pose off the hover, the plant's true τext for the forearm force equals Jᵀ_point·f (an
    independent Pinocchio model), and the tool's true wrench stays zero."""
    base = load_config(DEFAULT_YAML)
    sc = _scenario(base, "forearm_contact")
    assert sc.body_force is not None and sc.body_force.frame == "forearm"
    cfg = load_config(DEFAULT_YAML, {**sc.overrides(), "simulator.plant": plant})
    arm = make_arm(cfg)
    q = np.array([0.3, -0.2, 1.1, 0.4, 0.2, -0.1])
    arm.set_state(q, np.zeros(6))
    arm.body_force_at(sc.body_force.frame, np.array(sc.body_force.offset_m))
    f = np.array([40.0, -70.0, -200.0])
    arm.body_force_n[:] = f
    if plant == "builtin":
        arm.plant.update_contact()  # type: ignore[union-attr]
    _, truth = arm.sense()
    expected = _pinocchio_tau(cfg, q, sc.body_force.frame, np.array(sc.body_force.offset_m), f)
    assert np.linalg.norm(expected) > 50.0
    assert np.allclose(truth.tau_ext_nm, expected, rtol=1e-6, atol=1e-6), (truth.tau_ext_nm, expected)
    assert not truth.wrench_env.any()
    assert abs(truth.tau_ext_nm[2]) > 1.0  # the elbow feels a force on the forearm's middle; the wrist none
    assert np.allclose(truth.tau_ext_nm[3:], 0.0, atol=1e-9)


@pytest.mark.slow
def test_forearm_truth_over_a_run() -> None:
    """Builtin plant over the scenario: in the hold the true τext is Jᵀ_point·f at the recorded q
    (Pinocchio, independently), the tool wrench zero."""
    sc, cfg, rec = _record("forearm_contact")
    bf = sc.body_force
    assert bf is not None and sc.steady_window_s is not None
    ks = np.flatnonzero((rec.t_s >= sc.steady_window_s[0]) & (rec.t_s < sc.steady_window_s[1]))[::100]
    assert len(ks) >= 3
    for k in ks:
        expected = _pinocchio_tau(cfg, rec.q_true[k], bf.frame, np.array(bf.offset_m), bf.at(float(rec.t_s[k])))
        assert np.allclose(rec.tau_ext_true[k], expected, rtol=1e-6, atol=1e-6), (k, rec.tau_ext_true[k], expected)
    assert not rec.wrench_true.any()
    assert np.linalg.norm(rec.tau_ext_true[ks[0]]) > 50.0


@pytest.mark.slow
def test_quick_contacts_run_gives_finite_figures() -> None:
    res = run_benchmark(DEFAULT_YAML, quick=True, estimators=("momentum",), conditions=("exact",), log=lambda s: None, scenario_set="contacts")
    assert res["scenario_set"] == "contacts"
    e = res["conditions"]["exact"]["estimators"]["momentum"]
    assert tuple(e["scenarios"]) == NEW
    for name, s in e["scenarios"].items():
        for key in ("steady_state_error_pct", "floor_pct", "rms_error_pct_of_peak"):
            assert isinstance(s[key], float) and math.isfinite(s[key]), (name, key, s[key])
        assert s["saturated_pct"] == 0.0, name
    fa = e["scenarios"]["forearm_contact"]
    assert fa["compared_in"] == "joint torques" and fa["peak_true_torque_nm"] > 50.0
    assert fa["tool_force_estimate_n"] > 10.0  # the map turns the forearm's torques into a phantom tool force
    assert e["scenarios"]["upper_arm_contact"]["compared_in"] == "joint torques" and e["scenarios"]["upper_arm_contact"]["peak_true_torque_nm"] > 50.0
    cd = res["contact_detection"]  # the shipped detector over these: every contact found, none before its onset
    assert cd["estimator"] == "momentum" and cd["contacts"] == len(NEW) and cd["missed"] == 0 and cd["false_positives"] == 0, cd
    assert cd["body_contacts"] == 2 and cd["isolation_correct_pct"] == 100.0, cd
    assert cd["delay_ms_worst"] <= 1e3 / 60.0 + 5.0, cd  # slow presses and ramps: the observer's lag 1/K (17 ms) and the debounce
    assert e["scenarios"]["push_side_wall"]["peak_true_force_n"] > 50.0
    w = e["worst"]
    tool = [n for n in NEW if n not in BODY]
    assert w["steady_state_scenario"] in tool
    assert w["steady_state_error_pct"] == max(e["scenarios"][n]["steady_state_error_pct"] for n in tool)


@pytest.mark.slow
def test_the_pose_scenarios_press_the_same_wall_elsewhere_with_the_joints_elsewhere() -> None:
    """Each of the four other poses: its hover point 8 cm from the first, parallel to the wall; on
    the plant the tool ends up pressing the wall (the true force along the wall's normal, as large
    as the first pose's within a factor of 2) with the joints at another configuration."""
    base = load_config(DEFAULT_YAML)
    n = np.array(base.simulator.wall.normal, dtype=float)
    n /= np.linalg.norm(n)

    def steady(sc: Scenario) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        rec = record(load_config(DEFAULT_YAML, sc.overrides()), sc.duration_s)
        return _window_mean(sc, rec, rec.wrench_true[:, :3]), _window_mean(sc, rec, rec.q_true)

    first = next(s for s in scenario_set(base, HOLD_S) if s.name == "sustained_push")
    f0, q0 = steady(first)
    assert float(-f0 @ n) > 50.0 or float(f0 @ n) > 50.0, f0
    for sc in pose_scenarios(base, HOLD_S):
        shift = np.array(sc.extra["shift_m"])
        assert np.linalg.norm(shift) == pytest.approx(POSE_SHIFT_M, rel=1e-9) and abs(float(shift @ n)) < 1e-12, sc.name
        np.testing.assert_allclose(np.array(sc.waypoints[0][1]) - np.array(first.waypoints[0][1]), shift, atol=1e-12)
        f, q = steady(sc)
        normal = abs(float(f @ n))
        assert 0.5 * np.linalg.norm(f0) < normal < 2.0 * np.linalg.norm(f0), (sc.name, f, f0)
        assert np.linalg.norm(f - float(f @ n) * n) < 0.25 * normal, (sc.name, f)  # pressed straight down: along the normal, within the wall's friction
        assert np.abs(q - q0).max() > 0.05, (sc.name, q, q0)


def test_cli_rejects_an_unknown_scenario_set() -> None:
    cmd = [sys.executable, "-m", "proprio.cli", "bench", "accuracy", "--quick", "--scenarios", "bogus"]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "--scenarios" in r.stdout + r.stderr


def test_forearm_truth_agrees_between_the_plants_on_a_closed_chain() -> None:
    """pallet4's forearm is driven through its parallelogram: the builtin plant's Jᵀ·f (Pinocchio's
    tree Jacobian through G) and MuJoCo's (its own Jacobian and loop closure) agree."""
    yaml = REPO / "configs" / "pallet4.yaml"
    sc = next(s for s in contact_scenarios(load_config(yaml), hold_s=HOLD_S) if s.name == "forearm_contact")
    assert sc.body_force is not None
    taus = []
    for plant in ("builtin", "mujoco"):
        arm = make_arm(load_config(yaml, {**sc.overrides(), "simulator.plant": plant}))
        arm.set_state(np.array([0.2, 0.35, 0.4, 0.3]), np.zeros(4))
        arm.body_force_at(sc.body_force.frame, np.array(sc.body_force.offset_m))
        arm.body_force_n[:] = (50.0, -80.0, -800.0)
        if plant == "builtin":
            arm.plant.update_contact()  # type: ignore[union-attr]
        taus.append(arm.sense()[1].tau_ext_nm)
    assert np.linalg.norm(taus[0]) > 100.0
    assert np.allclose(taus[0], taus[1], rtol=1e-6, atol=1e-6), taus
