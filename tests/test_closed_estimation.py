"""The momentum observer in closed simulation, checked against the simulator's ground truth.

Plant and estimator share the model (inertia, Coulomb + viscous friction), so the
only differences are sensor noise, quantization and the causal differentiator.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import DEFAULT_YAML, smooth_plant_overrides
from proprio.core.config import load_config
from proprio.simulator.offline import ClosedRun, run_closed


@pytest.fixture(scope="module")
def run() -> ClosedRun:
    cfg = load_config(DEFAULT_YAML, smooth_plant_overrides())
    return run_closed(cfg, 12.0)


def _window(r: ClosedRun, a: float, b: float) -> np.ndarray:
    return (r.t_s >= a) & (r.t_s < b)


@pytest.mark.slow
def test_static_push_force_within_10_percent(run: ClosedRun) -> None:
    m = _window(run, 4.0, 5.0)  # the sustained push, settled
    assert run.in_contact[m].all()
    f_true = run.wrench_true[m, :3]
    f_est = run.wrench_est[m, :3]
    assert np.linalg.norm(f_true.mean(0)) > 100.0, "the scenario must press on the wall"
    err = np.linalg.norm(f_est - f_true, axis=1) / np.linalg.norm(f_true, axis=1)
    assert np.all(err < 0.10), f"worst relative force error {err.max():.3f}"
    assert run.valid[m].all()


def test_sliding_contact_tracks_tangential_force(run: ClosedRun) -> None:
    m = _window(run, 6.0, 7.0)  # sliding along y: friction on the table pushes back
    f_true = run.wrench_true[m, :3].mean(0)
    f_est = run.wrench_est[m, :3].mean(0)
    assert abs(f_true[1]) > 10.0
    assert np.linalg.norm(f_est - f_true) < 0.05 * np.linalg.norm(f_true)


@pytest.mark.parametrize(("window", "min_speed_rad_s"), [((0.5, 1.5), 0.0), ((10.0, 11.5), 0.3)], ids=["hover", "free-motion"])
def test_free_space_force_near_zero(run: ClosedRun, window: tuple[float, float], min_speed_rad_s: float) -> None:
    m = _window(run, *window)
    assert not run.in_contact[m].any()
    assert np.abs(run.dq_rad_s[m]).max() >= min_speed_rad_s, "the arm must be moving in this window"
    f_est = np.linalg.norm(run.wrench_est[m, :3], axis=1)  # pressure noise alone gives ~1-2 N
    assert f_est.mean() < 4.0 and f_est.max() < 12.0, (f_est.mean(), f_est.max())


def test_joint_torques_track_truth(run: ClosedRun) -> None:
    m = _window(run, 1.0, 12.0)
    rms = np.sqrt(np.mean((run.tau_ext_est[m] - run.tau_ext_true[m]) ** 2, axis=0))
    span = np.abs(run.tau_ext_true[m]).max(axis=0)
    assert np.all(rms < 0.05 * span + 0.5), (rms, span)


def test_deterministic_for_a_seed() -> None:
    cfg = load_config(DEFAULT_YAML, smooth_plant_overrides())
    a = run_closed(cfg, 0.3)
    b = run_closed(cfg, 0.3)
    assert np.array_equal(a.wrench_est, b.wrench_est)
