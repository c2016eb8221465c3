"""The per-axis uncertainty published with every wrench (estimator/uncertainty.py, wire layout 2).

The propagation is checked against Monte Carlo: joint torque errors drawn from the declared
distributions (uniform friction within the band, uniform sensor zeros within their bounds) are
pushed through the wrench map's own ``update`` (not the operator the uncertainty uses) and, for
another frame, through Pinocchio's spatial algebra; their standard deviation per axis must match
σ. The operator itself is checked against ``update`` on random poses and torques.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import DEFAULT_YAML, REPO
from proprio.core import build
from proprio.core.config import load_config
from proprio.core.config.schema import Config
from proprio.core.wire import WrenchEncoder
from proprio.estimator.stage import EstimationStage
from proprio.estimator.wrench import WrenchMap
from proprio.recording import schemas

SAMPLES = 20000  # Monte Carlo draws: the standard deviation's relative error is about 1/√(2N) = 0.5 %


def _cfg(path: Any = DEFAULT_YAML, **uncertainty: Any) -> Config:
    cfg = load_config(path)
    return replace(cfg, estimator=replace(cfg.estimator, uncertainty=replace(cfg.estimator.uncertainty, **uncertainty)))


@pytest.mark.parametrize(
    "config, mode, kernels",
    [("grips6.yaml", "force", True), ("grips6.yaml", "force", False), ("grips6.yaml", "wrench", False), ("pallet4.yaml", "force", False)],
)
def test_the_operator_is_the_map(config: str, mode: str, kernels: bool) -> None:
    cfg = load_config(REPO / "configs" / config)
    robot = build.build_robot(cfg)
    fr = build.build_friction(cfg)
    wm = WrenchMap(robot, cfg.estimator.wrench.max_damping, cfg.estimator.wrench.singular_threshold, mode, np.maximum(fr.fc, 0.1), use_kernels=kernels)
    rng = np.random.default_rng(3)
    q0 = np.array(cfg.simulator.initial_q_rad)
    op = np.zeros((6, robot.nv))
    for _ in range(20):
        q = q0 + rng.uniform(-0.3, 0.3, robot.nv)
        tau = rng.normal(0.0, 20.0, robot.nv)
        assert wm.operator(q, op)
        assert wm.update(q, tau)
        np.testing.assert_allclose(op @ tau, wm.wrench, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(wm.wrench).max()))
        before = wm.wrench.copy()
        wm.operator(q, op)
        assert np.array_equal(wm.wrench, before)  # operator() leaves the last wrench alone
    if mode == "force":
        assert np.all(op[3:] == 0.0)


def _stage_at_rest(cfg: Config, steps: int = 50) -> tuple[EstimationStage, np.ndarray, np.ndarray]:
    stage = build.build_stage(cfg)
    robot = stage.robot
    q = np.array(cfg.simulator.initial_q_rad)
    dq = np.zeros(robot.nv)
    tau = robot.rnea(robot.new_data(), q, dq, dq)
    for _ in range(steps):
        stage.step(q, dq, tau, 1e-3)
    return stage, q, tau


def _monte_carlo_std(stage: EstimationStage, q: np.ndarray, draws: np.ndarray) -> np.ndarray:
    """σ per axis of the wrench map's update over joint-torque error draws (N, n)."""
    wm = stage.wrench_map
    out = np.zeros((len(draws), 6))
    for k, e in enumerate(draws):
        assert wm.update(q, e)
        out[k] = wm.wrench
    return np.asarray(out.std(axis=0))


def test_sigma_at_rest_is_the_spread_of_the_stuck_friction_through_the_map() -> None:
    """At rest with no model or sensor term: every joint stuck, friction uniform in ±b with
    b = breakaway × (1 + share) × Fc. The map of such draws has σ's spread."""
    cfg = _cfg(gravity_share=0.0, friction_share=0.3, breakaway_ratio=1.5)
    stage, q, _ = _stage_at_rest(cfg)
    u = stage.uncertainty
    assert u is not None
    fc = np.abs(build.build_friction(cfg).fc)
    b = 1.5 * 1.3 * fc
    np.testing.assert_allclose(u.tau_std_nm, b / math.sqrt(3.0), rtol=0.02, atol=0.02)  # the noise term is near 0 here
    draws = np.random.default_rng(0).uniform(-1.0, 1.0, (SAMPLES, len(fc))) * b
    mc = _monte_carlo_std(stage, q, draws)
    np.testing.assert_allclose(stage.wrench_std[:3], mc[:3], rtol=0.03)
    assert np.all(stage.wrench_std[3:] == 0.0)  # force mode: the tip torques are 0 by definition


def test_sigma_in_the_tip_frame_is_pinocchios_rotation_of_the_errors() -> None:
    cfg = _cfg(gravity_share=0.1)
    cfg = replace(cfg, estimator=replace(cfg.estimator, wrench=replace(cfg.estimator.wrench, frame="tip")))
    stage, q, tau = _stage_at_rest(cfg)
    u = stage.uncertainty
    assert u is not None and u.frame is not None
    sd = u.tau_std_nm.copy()  # the per-joint σ it mapped (friction, gravity share, noise)
    draws = np.random.default_rng(1).normal(0.0, 1.0, (SAMPLES, len(sd))) * sd
    wm = stage.wrench_map
    robot = stage.robot
    data = robot.model.createData()
    q_tree = q if robot.G is None else robot.G @ q
    pin.framesForwardKinematics(robot.model, data, q_tree)
    rot = data.oMf[robot.tip_frame_id].rotation
    errs = np.zeros((SAMPLES, 3))
    for k, e in enumerate(draws):
        wm.update(q, e)
        errs[k] = rot.T @ wm.wrench[:3]
    np.testing.assert_allclose(stage.wrench_std_out[:3], errs.std(axis=0), rtol=0.03)
    assert not np.allclose(stage.wrench_std_out[:3], stage.wrench_std[:3], rtol=0.05)  # the frame matters here


def test_a_sensors_zero_enters_through_its_actuator() -> None:
    """Pressure zeros uniform within ± share × DBC range, through the actuator model's torque
    (the joint-state builder's), give the per-joint σ the uncertainty adds."""
    base = _cfg(gravity_share=0.0, friction_share=0.0, breakaway_ratio=0.0)
    with_sensors = _cfg(gravity_share=0.0, friction_share=0.0, breakaway_ratio=0.0, pressure_offset_share=0.005)
    s0, q, _ = _stage_at_rest(base)
    s1, _, _ = _stage_at_rest(with_sensors)
    assert s0.uncertainty is not None and s1.uncertainty is not None
    extra = np.sqrt(np.maximum(s1.uncertainty.tau_std_nm**2 - s0.uncertainty.tau_std_nm**2, 0.0))
    acts = build.build_actuators(with_sensors)
    from proprio.drivers.dbc import load_dbc, signal_range

    db = load_dbc(with_sensors.can.dbc)
    rng = np.random.default_rng(2)
    checked = 0
    for i, j in enumerate(with_sensors.joints):
        if not j.signals.pressure_a:
            assert extra[i] < 1e-6
            continue
        ra = signal_range(db.get_message_by_name(j.frame).get_signal_by_name(j.signals.pressure_a))
        rb = signal_range(db.get_message_by_name(j.frame).get_signal_by_name(j.signals.pressure_b))
        assert ra is not None and rb is not None
        pa = rng.uniform(-1.0, 1.0, SAMPLES) * 0.005 * (ra[1] - ra[0])
        pb = rng.uniform(-1.0, 1.0, SAMPLES) * 0.005 * (rb[1] - rb[0])
        p0 = 50e5  # the actuator is linear in its pressures: any operating point
        t = np.array([acts[i].torque_nm(float(q[i]), p0 + a, p0 + b, 0.0) for a, b in zip(pa, pb)])
        assert extra[i] == pytest.approx(float(t.std()), rel=0.03)
        checked += 1
    assert checked > 0


def test_a_stage_without_uncertainty_and_a_fault_publish_unknown() -> None:
    cfg = _cfg(enabled=False)
    stage, q, tau = _stage_at_rest(cfg)
    assert stage.uncertainty is None and np.all(np.isinf(stage.wrench_std))
    stage2, q2, tau2 = _stage_at_rest(_cfg())
    assert np.all(np.isfinite(stage2.wrench_std[:3]))
    stage2.step(q2, np.zeros_like(q2), np.full_like(tau2, np.nan), 1e-3)  # a numeric fault
    assert np.all(np.isinf(stage2.wrench_std)) and not np.isnan(stage2.wrench_std).any()


def test_sliding_narrows_the_band() -> None:
    """A stuck joint's band (breakaway) is wider than a sliding joint's (the friction model's
    share): an arm that moves from the start (no transient in the noise term) has a smaller σ
    than the same arm at rest, at nearly the same pose."""
    cfg = _cfg(gravity_share=0.0)
    _, q, _ = _stage_at_rest(cfg)
    at_rest = _stage_at_rest(cfg, 300)[0].wrench_std[:3].copy()
    stage = build.build_stage(cfg)
    dq = np.full(len(q), 0.05)
    robot = stage.robot
    data = robot.new_data()
    fr = stage.estimator.friction  # type: ignore[attr-defined]
    tau_f = np.zeros(len(q))
    for k in range(300):
        qk = q + dq * (k - 300) * 1e-3  # arrives at q at the end
        stage.step(qk, dq, robot.rnea(data, qk, dq, np.zeros(len(q))) + fr.torque_nm(dq, tau_f), 1e-3)
    assert np.all(stage.wrench_std[:3] < 0.8 * at_rest), (stage.wrench_std[:3], at_rest)


@pytest.mark.parametrize("key, value", [("model_torque_std_nm", [1.0, 2.0]), ("joint_torque_std_nm", [1.0] * 5 + [-1.0])])
def test_a_wrong_per_joint_list_is_a_config_error(key: str, value: list[float]) -> None:
    from proprio.core.errors import ConfigError

    with pytest.raises(ConfigError, match=f"estimator.uncertainty.{key}"):
        build.build_stage(_cfg(**{key: tuple(value)}))


sigma = st.one_of(st.floats(min_value=0.0, max_value=1e6), st.just(float("inf")), st.just(float("nan")), st.just(-1.0))
value = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    version=st.sampled_from([1, 2]),
    frame=st.integers(0, 3),
    flags=st.integers(0, 0xFFFF),
    w=st.lists(value, min_size=6, max_size=6),
    std=st.lists(sigma, min_size=6, max_size=6),
    cond=st.floats(min_value=0.0, max_value=1e40),
)
def test_the_recorders_fast_path_is_the_message(version: int, frame: int, flags: int, w: list[float], std: list[float], cond: float) -> None:
    """The recorder's and the bridge's direct JSON formatting equals ``encode(wrench_message)``,
    both layouts, σ unknown (null) included."""
    payload = bytes(WrenchEncoder(frame, version).pack(flags, 5, 123, 456, np.array(w), cond, 0.25, np.array(std)))
    assert schemas.wrench_json(payload) == schemas.encode(schemas.wrench_message(payload))
