"""The tare that knows the friction state (estimator/tare.py): it removes model offset, not stiction.

The guarantee is checked on random draws: with the true friction inside the band, a joint's
offset after the tare is never larger than before. The stage is checked end to end on grips6's
model with a known offset injected into the motor torques: a stuck joint keeps its band, a
sliding one only the kinetic band, factors of 0 give the plain tare.
"""

from __future__ import annotations

import json
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import DEFAULT_YAML
from proprio.core import build
from proprio.core.config import load_config
from proprio.core.config.schema import Config
from proprio.core.tare import TARE, TareControl
from proprio.estimator.stage import EstimationStage
from proprio.estimator.tare import SLIDING_SHARE, sliding_joints, tare_offset_nm

finite = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(
    model_offset=st.lists(finite, min_size=1, max_size=8),
    data=st.data(),
)
def test_a_tare_never_makes_a_joints_offset_worse(model_offset: list[float], data: Any) -> None:
    """For any model offset m and any friction f inside the band b (|f| ≤ b), the tare of
    r = m + f leaves |m − δ| ≤ |m|, and δ has the sign of m (or is 0)."""
    m = np.array(model_offset)
    n = len(m)
    band = np.array(data.draw(st.lists(st.floats(min_value=0.0, max_value=1e4), min_size=n, max_size=n)))
    share = np.array(data.draw(st.lists(st.floats(min_value=-1.0, max_value=1.0), min_size=n, max_size=n)))
    f = share * band
    d = tare_offset_nm(m + f, band)
    assert np.all(np.abs(m - d) <= np.abs(m) + 1e-9 * (1.0 + np.abs(m) + band))
    assert np.all(d * m >= 0.0)


def test_the_offset_is_the_residual_beyond_the_band() -> None:
    r = np.array([5.0, -5.0, 1.0, -1.0, 0.0, 3.0])
    b = np.array([2.0, 2.0, 2.0, 2.0, 2.0, 0.0])
    assert tare_offset_nm(r, b).tolist() == [3.0, -3.0, 0.0, 0.0, 0.0, 3.0]
    assert tare_offset_nm(r, np.zeros(6)).tolist() == r.tolist()  # band 0: the plain tare


def test_a_joint_slides_when_enough_of_its_samples_move() -> None:
    n = 100
    speed = np.array([0.1, 0.1, 0.1])
    k = int(np.ceil(SLIDING_SHARE * n))
    dq = np.zeros((n, 3))
    dq[:k, 0] = 0.2  # just enough samples
    dq[: k - 1, 1] = -0.2  # one short (either sign counts)
    dq[:, 2] = 0.0999  # never fast enough
    assert sliding_joints(dq, speed).tolist() == [True, False, False]


# ------------------------------------------------------------------ the stage, end to end
def _config(stuck: float, sliding: float) -> Config:
    cfg = load_config(DEFAULT_YAML)
    return replace(cfg, estimator=replace(cfg.estimator, kind="direct", tare_stuck_friction_factor=stuck, tare_sliding_friction_factor=sliding))


def _run(stage: EstimationStage, q: np.ndarray, dq: np.ndarray, offset_nm: np.ndarray, steps: int, tare_at: int | None = None, tare_cycles: int = 50) -> None:
    """Start at ``q`` and move at a constant ``dq`` (rad/s, so slowly that the pose barely changes) with motor
    torques that the model explains but for ``offset_nm``, which τ̂ext should then read:
    τm = RNEA(q, q̇, 0) + τf(q̇) − offset (an external torque helps the motors)."""
    robot = stage.robot
    data = robot.new_data()
    fr = stage.estimator.friction  # type: ignore[attr-defined]
    tau_f = np.zeros(robot.nv)
    dt = 1e-3
    for k in range(steps):
        if k == tare_at:
            stage.tare(tare_cycles)
        qk = q + dq * (k * dt)  # constant speed: the direct estimator differentiates q
        tau_m = robot.rnea(data, qk, dq, np.zeros(robot.nv)) + fr.torque_nm(dq, tau_f) - offset_nm
        stage.step(qk, dq, tau_m, dt)


@pytest.fixture
def pose() -> tuple[np.ndarray, np.ndarray]:
    cfg = load_config(DEFAULT_YAML)
    return np.array(cfg.simulator.initial_q_rad), np.zeros(len(cfg.joints))


def test_a_stuck_joint_keeps_its_band(pose: tuple[np.ndarray, np.ndarray]) -> None:
    """At rest each joint's friction band (2 × Coulomb) stays: only the excess is removed, and
    the reply names the stuck joints."""
    cfg = _config(2.0, 0.3)
    stage = build.build_stage(cfg)
    q, dq = pose
    fc = np.abs(stage.estimator.friction.fc)  # type: ignore[attr-defined]
    offset = 2.0 * fc * np.array([1.5, -1.5, 0.5, -0.5, 3.0, 0.0])
    _run(stage, q, dq, offset, 400, tare_at=200)
    expected = tare_offset_nm(offset, 2.0 * fc)
    assert stage.tared and stage.last_tare is not None
    assert not any(stage.last_tare["sliding"])
    np.testing.assert_allclose(stage.tare_joint_nm, expected, atol=1e-6 * fc.max())
    np.testing.assert_allclose(stage.tau_ext_nm, offset - expected, atol=1e-6 * fc.max())
    assert np.all(np.abs(stage.tau_ext_nm) <= np.abs(offset) + 1e-6 * fc.max())
    tc = TareControl(stage, 50, joint_names=tuple(cfg.joint_names))
    body = tc.describe(stage.last_tare)
    assert set(body["joints"]) == set(cfg.joint_names) and "note" not in body
    assert body["joints"][cfg.joint_names[0]]["state"] == "stuck"
    assert body["joints"][cfg.joint_names[0]]["removed_nm"] == pytest.approx(expected[0])


def test_within_the_bands_nothing_is_removed_and_the_reply_says_why(pose: tuple[np.ndarray, np.ndarray]) -> None:
    cfg = _config(2.0, 0.3)
    stage = build.build_stage(cfg)
    q, dq = pose
    fc = np.abs(stage.estimator.friction.fc)  # type: ignore[attr-defined]
    _run(stage, q, dq, 1.9 * fc, 400, tare_at=200)
    assert stage.tared and np.all(stage.tare_joint_nm == 0.0)
    body = tc_body(stage, cfg)
    assert "nothing removed" in body["note"] and cfg.joint_names[0] in body["note"]
    json.dumps(body)


def tc_body(stage: EstimationStage, cfg: Config) -> dict[str, Any]:
    assert stage.last_tare is not None
    return TareControl(stage, 50, joint_names=tuple(cfg.joint_names)).describe(stage.last_tare)


def test_a_sliding_joint_keeps_only_the_kinetic_band(pose: tuple[np.ndarray, np.ndarray]) -> None:
    """Joint 1 moves during the window (faster than its sliding speed): its band is 0.3 × Coulomb."""
    cfg = _config(2.0, 0.3)
    stage = build.build_stage(cfg)
    q, _ = pose
    fc = np.abs(stage.estimator.friction.fc)  # type: ignore[attr-defined]
    speed = build.tare_bands(cfg, stage.estimator.friction)[2]  # type: ignore[attr-defined]
    dq = np.zeros(len(q))
    dq[1] = 2.0 * speed[1]
    offset = 1.5 * fc
    _run(stage, q, dq, offset, 400, tare_at=200)
    assert stage.last_tare is not None
    assert stage.last_tare["sliding"] == [i == 1 for i in range(len(q))]
    band = np.where(np.arange(len(q)) == 1, 0.3 * fc, 2.0 * fc)
    np.testing.assert_allclose(stage.tare_joint_nm, tare_offset_nm(offset, band), atol=1e-3 * fc.max())
    assert stage.tare_joint_nm[1] == pytest.approx(1.2 * fc[1], rel=1e-3)


def test_zero_factors_give_the_plain_tare_and_clear_removes_it(pose: tuple[np.ndarray, np.ndarray]) -> None:
    cfg = _config(0.0, 0.0)
    stage = build.build_stage(cfg)
    q, dq = pose
    offset = np.linspace(-3.0, 4.0, len(q))
    _run(stage, q, dq, offset, 400, tare_at=200)
    np.testing.assert_allclose(stage.tare_joint_nm, offset, atol=1e-6)
    np.testing.assert_allclose(stage.tau_ext_nm, 0.0, atol=1e-6)
    np.testing.assert_allclose(stage.wrench, 0.0, atol=1e-5)
    assert np.linalg.norm(stage.tare_wrench) > 0.1  # the offset, as a wrench at the tare's pose
    stage.clear_tare()
    _run(stage, q, dq, offset, 5)
    assert not stage.tared and np.all(stage.tare_joint_nm == 0.0)
    np.testing.assert_allclose(stage.tau_ext_nm, offset, atol=1e-6)


def test_the_tare_control_applies_a_request_between_steps(pose: tuple[np.ndarray, np.ndarray]) -> None:
    """The daemon's path: a request taken by the cycle completes after the window, and the reply
    carries the per-joint account."""
    cfg = _config(2.0, 0.3)
    stage = build.build_stage(cfg)
    q, dq = pose
    tc = TareControl(stage, 20, joint_names=tuple(cfg.joint_names))
    _run(stage, q, dq, np.zeros(len(q)), 200)
    tc.request, tc.request_seq = TARE, 1
    tc.apply()
    for _ in range(25):
        _run(stage, q, dq, np.zeros(len(q)), 1)
        if tc.applying:
            tc.poll_done()
    assert tc.served_seq == 1 and stage.tared and stage.last_tare is not None
    assert len(stage.last_tare["removed_nm"]) == len(q)
