"""The compiled kernels (estimator/_kernels.c) against the Python reference implementations.

Each kernel is fed the same inputs as its Python counterpart: random ones (seeded), edge
cases (singular Jacobians, NaN, all three actuator kinds), and the simulated arm's frames
through the whole pipeline on both reference robots.  The estimate against the simulator's
true force is the accuracy tests' subject (tests/test_bench_accuracy.py, test_e2e.py): they
run on the kernels, as every estimator object built by default does.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from estimator import kernels
from estimator.actuators import Electric, LinearCylinder, RotaryVane
from estimator.friction import CoulombViscous
from estimator.joint_state import JointStateBuilder
from estimator.momentum import MomentumObserver
from estimator.wrench import WrenchMap
from gateway import build
from gateway.config import load_config
from gateway.pipeline import Pipeline
from gateway.tare import TareControl

REPO = Path(__file__).resolve().parents[1]
needs_kernels = pytest.mark.skipif(kernels.kernels is None, reason="estimator._kernels not built")


def test_the_kernels_are_built() -> None:
    """The install compiles them (optional in pyproject so that a machine without a C compiler
    still installs; CI has one, and a silent fallback would only show as a slower cycle)."""
    assert kernels.kernels is not None, "estimator._kernels was not built: pip install -e . needs a C compiler and Python's headers"
    assert kernels.enabled() or os.environ.get("PROPRIO_NO_KERNELS")


@needs_kernels
def test_joint_state_kernel_equals_python_for_every_actuator_kind() -> None:
    rng = np.random.default_rng(7)
    acts = [RotaryVane(4.0e-5), LinearCylinder(1.963e-3, 1.473e-3, 0.30, 0.10, math.pi / 2), Electric(0.12, 100.0, 0.9), LinearCylinder(2e-3, 1e-3, 0.4, 0.12, 1.2), RotaryVane(2.0e-5)]
    n = len(acts)
    args = (acts, rng.uniform(0.5, 2.0, n), rng.uniform(-0.1, 0.1, n), 7, 2, 1e-3)
    ref, fast = JointStateBuilder(*args, use_kernels=False), JointStateBuilder(*args, use_kernels=True)
    assert ref._kernel is None and fast._kernel is not None
    for _ in range(200):
        hist = np.cumsum(rng.normal(0.0, 1e-3, (n, 10)), axis=1) + rng.uniform(-1.0, 1.0, (n, 1))
        p_a, p_b, cur = rng.uniform(1e5, 2e7, n), rng.uniform(1e5, 2e7, n), rng.uniform(-20.0, 20.0, n)
        ref.update(hist, p_a, p_b, cur)
        fast.update(hist, p_a, p_b, cur)
        for a, b in ((ref.q_rad, fast.q_rad), (ref.dq_rad_s, fast.dq_rad_s), (ref.tau_m_nm, fast.tau_m_nm)):
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
    # a Fortran-ordered, strided history view gives the same as a contiguous copy
    h = np.asfortranarray(hist)
    fast.update(h, p_a[::1], p_b, cur)
    np.testing.assert_allclose(fast.dq_rad_s, ref.dq_rad_s, rtol=1e-12, atol=1e-12)


def test_an_actuator_the_kernel_does_not_know_keeps_python() -> None:
    class Custom(RotaryVane):
        pass

    b = JointStateBuilder([Custom(1e-5), RotaryVane(1e-5)], [1.0, 1.0], [0.0, 0.0], 5, 2, 1e-3, use_kernels=True)
    assert b._kernel is None
    b.update(np.ones((2, 6)), np.array([2e6, 1e6]), np.zeros(2), np.zeros(2))
    np.testing.assert_allclose(b.tau_m_nm, [20.0, 10.0])


def _observers(seed: int) -> tuple[MomentumObserver, MomentumObserver]:
    cfg = load_config(REPO / "configs" / "grips6.yaml")
    robot = build.build_robot(cfg)
    n = robot.nv
    rng = np.random.default_rng(seed)
    fr = CoulombViscous(rng.uniform(0.0, 20.0, n), rng.uniform(0.0, 5.0, n), rng.uniform(0.01, 0.1, n))
    k = rng.uniform(10.0, 100.0, n)
    return MomentumObserver(robot, fr, k, use_kernels=False), MomentumObserver(robot, fr, k, use_kernels=True)


@needs_kernels
def test_momentum_kernel_equals_python_over_a_trajectory() -> None:
    ref, fast = _observers(3)
    assert ref._kernel is None and fast._kernel is not None
    n = ref.robot.nv
    rng = np.random.default_rng(4)
    q, dq = rng.uniform(-1.0, 1.0, n), rng.uniform(-0.5, 0.5, n)
    ref.reset(q, dq)
    fast.reset(q, dq)
    for _ in range(500):
        dq = dq + rng.normal(0.0, 0.05, n)
        q = q + dq * 1e-3
        tau = rng.uniform(-50.0, 50.0, n)
        assert ref.update(q, dq, tau, 1e-3) and fast.update(q, dq, tau, 1e-3)
        np.testing.assert_allclose(fast.tau_ext_nm, ref.tau_ext_nm, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fast._integral, ref._integral, rtol=1e-9, atol=1e-9)
    # non-finite input: both report it
    tau[2] = np.nan
    assert not ref.update(q, dq, tau, 1e-3)
    assert not fast.update(q, dq, tau, 1e-3)


@needs_kernels
def test_force_map_kernel_equals_python_including_singular_and_nan() -> None:
    cfg = load_config(REPO / "configs" / "grips6.yaml")
    robot = build.build_robot(cfg)
    n = robot.nv
    std = np.linspace(0.5, 3.0, n)
    ref = WrenchMap(robot, 0.05, 0.05, "force", std, use_kernels=False)
    fast = WrenchMap(robot, 0.05, 0.05, "force", std, use_kernels=True)
    assert ref._kernel is None and fast._kernel is not None
    rng = np.random.default_rng(11)
    lo, hi, _ = robot.limits()
    for _ in range(300):
        q = rng.uniform(lo, hi)
        tau = rng.normal(0.0, 30.0, n)
        assert ref.update(q, tau) == fast.update(q, tau)
        np.testing.assert_allclose(fast.wrench, ref.wrench, rtol=1e-9, atol=1e-9)
        assert fast.condition == pytest.approx(ref.condition, rel=1e-9)
        assert fast.sigma_min == pytest.approx(ref.sigma_min, rel=1e-9, abs=1e-12)
    # on Jacobians given directly: zero (singular: no force), rank 1 (σmin = 0 < ε: the damped branch), NaN
    k = fast._kernel
    for jac in (np.zeros((6, n)), np.outer([1.0, 2.0, 0.5, 0, 0, 0], np.ones(n)), np.full((6, n), np.nan)):
        ok = k.update(jac, np.ones(n))
        ref_ok = ref._update_force(jac[:3], np.ones(n))
        assert ok == ref_ok
        np.testing.assert_allclose(fast.wrench, ref.wrench, rtol=1e-9, atol=1e-12)
        assert (k.condition == ref.condition) or (math.isnan(k.condition) and math.isnan(ref.condition)) or k.condition == pytest.approx(ref.condition, rel=1e-9)
    assert not k.update(np.full((6, n), np.nan), np.ones(n)) and not fast.wrench.any()


@needs_kernels
def test_kernel_arguments_of_the_wrong_shape_or_type_raise() -> None:
    b = JointStateBuilder([RotaryVane(1e-5)] * 3, [1.0] * 3, [0.0] * 3, 5, 2, 1e-3, use_kernels=True)
    with pytest.raises(ValueError):
        b.update(np.ones((2, 6)), np.zeros(3), np.zeros(3), np.zeros(3))  # 2 joints, not 3
    with pytest.raises(ValueError):
        b.update(np.ones((3, 4)), np.zeros(3), np.zeros(3), np.zeros(3))  # shorter than the window
    with pytest.raises(TypeError):
        b.update(np.ones((3, 6), dtype=np.float32), np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError):
        kernels.kernels.JointStateKernel([1.0], [1.0], [0.0], [7], [[0.0] * 5], np.zeros(1), np.zeros(1), np.zeros(1))  # unknown kind
    with pytest.raises(TypeError):  # a kernel binds its arrays once
        b._kernel.__init__([1.0] * 5, [1.0] * 3, [0.0] * 3, [0] * 3, [[1e-5] * 5] * 3, np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError):  # outputs must be writable (numpy refuses a writable buffer)
        ro = np.zeros(1)
        ro.flags.writeable = False
        kernels.kernels.JointStateKernel([1.0], [1.0], [0.0], [0], [[1.0] * 5], ro, np.zeros(1), np.zeros(1))


def _run_pipeline(robot: str, cycles: int) -> tuple[np.ndarray, np.ndarray]:
    """The simulated arm's frames through a pipeline built as the daemon builds it: per cycle
    (wrench, τ̂ext, q, q̇, τm) and the flags."""
    from simulator.arm import SimulatedArm

    cfg = load_config(REPO / "configs" / f"{robot}.yaml")
    arm = SimulatedArm(cfg)
    stage = build.build_stage(cfg)
    pipe = Pipeline(build.build_ingest(cfg), build.build_joint_state_builder(cfg), stage, TareControl(stage, 1), 1e9, 0.0)
    out, flags = [], []
    for k in range(cycles):
        frames, _ = arm.tick()
        for fid, data in frames:
            pipe.ingest.handle(can.Message(arbitration_id=fid, data=data, timestamp=1.8e9 + k * 1e-3, is_extended_id=False))
        pipe.step(1.8e9 + k * 1e-3 + 3e-4, 1e-3, False, False)
        out.append(np.r_[pipe.wrench, stage.tau_ext_nm, pipe.builder.q_rad, pipe.builder.dq_rad_s, pipe.builder.tau_m_nm])
        flags.append(pipe.flags)
    return np.array(out), np.array(flags)


@needs_kernels
@pytest.mark.parametrize("robot", ["grips6", "pallet4"])
def test_the_pipeline_with_kernels_equals_the_python_reference_on_the_simulated_arm(robot: str) -> None:
    with kernels.reference():
        ref, ref_flags = _run_pipeline(robot, 2500)
    fast, fast_flags = _run_pipeline(robot, 2500)
    np.testing.assert_array_equal(fast_flags, ref_flags)
    assert (fast_flags & 1).sum() > 2000  # valid after the warm-up: the comparison covers the estimate
    scale = np.abs(ref).max(axis=0) + 1e-9
    assert float((np.abs(fast - ref) / scale).max()) < 1e-9


def test_proprio_no_kernels_selects_the_python_reference() -> None:
    code = "from gateway import build; from gateway.config import load_config; c = load_config('configs/grips6.yaml'); s = build.build_stage(c); b = build.build_joint_state_builder(c); print(b._kernel is None, s.estimator._kernel is None, s.wrench_map._kernel is None)"
    env = dict(os.environ, PROPRIO_NO_KERNELS="1")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["True", "True", "True"]
