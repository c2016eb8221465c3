"""``proprio teleop``: PP vs model-based FP on the simulated slave, judged against the
simulator's ground truth (its contact force and Jᵀ F_env), never against the
estimate itself."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import DEFAULT_YAML
from proprio.cli import main as cli_main
from proprio.teleop.loop import TeleopOptions, TeleopRun, TeleopSim
from proprio.teleop.master import CartesianMaster, MasterParams
from proprio.teleop.metrics import run_metrics
from proprio.teleop.report import run_teleop

pytestmark = pytest.mark.slow  # every test here runs the daemon, a benchmark or a simulation: seconds to minutes each

# The open-loop accuracy benchmark (README "Estimators and their accuracy", momentum,
# `exact` condition: the plant's inertia, friction fitted): steady-state error 16.6 %
# of the push, RMS 21.5 % of the peak over the contact scenarios.  FP renders the
# estimate, so in the closed loop the felt force may not be worse than that.  The
# default run uses the config's model (plant inertia, the config's Coulomb + viscous
# friction) and a tare at rest, i.e. no worse a model than `exact`.
BENCH_STEADY_ERROR_PCT = 16.6
BENCH_RMS_ERROR_PCT_OF_PEAK = 21.5


@pytest.fixture(scope="module")
def default_run() -> tuple[dict[str, Any], dict[str, TeleopRun]]:
    """Both schemes, default gains and script, 10 s each (~6 s of CPU)."""
    return run_teleop(DEFAULT_YAML, 10.0, seed=0, log=lambda s: None)


def _free_window(run: TeleopRun) -> np.ndarray:
    """Free-space motion from the truth: moving, before the first contact, no true force."""
    onset = int(np.argmax(run.in_contact))
    w = np.zeros(len(run.t_s), dtype=bool)
    w[:onset] = True
    w &= run.t_s >= run.phases.rest_s
    return w


def test_fp_has_less_free_space_drag_than_pp(default_run: tuple[dict[str, Any], dict[str, TeleopRun]]) -> None:
    result, runs = default_run
    drag = {}
    for scheme, run in runs.items():
        w = _free_window(run)
        assert w.sum() > 2000  # > 2 s of free-space motion
        assert np.all(run.f_env_true_n[w] == 0.0), "the truth says nothing touches the tool here"
        speed = np.linalg.norm(run.v_m[w], axis=1)
        assert speed.max() > 0.03  # the operator really moves (m/s at the master)
        felt = np.linalg.norm(run.f_felt_n[w], axis=1)  # every newton felt here is drag
        drag[scheme] = (float(np.sqrt(np.mean(felt**2))), float(felt.max()))
        assert result["schemes"][scheme]["free_space_drag_rms_n"] == pytest.approx(drag[scheme][0])
    # PP needs a position error to move the slave (friction, inertia): a drag one feels
    assert drag["pp"][0] > 0.2
    assert drag["fp"][0] < 0.3 * drag["pp"][0]
    assert drag["fp"][1] < 0.5 * drag["pp"][1]


def test_fp_felt_force_tracks_the_true_environment_force(default_run: tuple[dict[str, Any], dict[str, TeleopRun]]) -> None:
    result, runs = default_run
    fp = runs["fp"]
    ph = fp.phases
    hold = (fp.t_s >= 0.5 * (ph.press_s + ph.hold_s)) & (fp.t_s < ph.hold_s)
    assert fp.in_contact[hold].all()
    f_true = fp.f_env_true_n[hold].mean(axis=0)  # N at the slave, from the plant's contact model
    assert np.linalg.norm(f_true) > 80.0  # a real push happened
    ideal = fp.force_scale * (fp_rotation_t(result) @ f_true)  # what a perfect FP would render
    felt = fp.f_felt_n[hold].mean(axis=0)
    steady_pct = 100.0 * np.linalg.norm(felt - ideal) / np.linalg.norm(ideal)
    assert steady_pct < BENCH_STEADY_ERROR_PCT
    c = fp.in_contact & (fp.t_s < ph.hold_s)
    ideal_c = fp.force_scale * (fp_rotation_t(result) @ fp.f_env_true_n[c].T).T
    err = np.linalg.norm(fp.f_felt_n[c] - ideal_c, axis=1)
    rms_pct = 100.0 * np.sqrt(np.mean(err**2)) / np.linalg.norm(ideal_c, axis=1).max()
    assert rms_pct < BENCH_RMS_ERROR_PCT_OF_PEAK
    # the error is what the estimator's model difference implies, not a loop artefact
    m = result["schemes"]["fp"]
    assert m["hold_floor_pct"] is not None and abs(m["hold_error_pct"] - m["hold_floor_pct"]) < 5.0
    # PP renders the slave's position error, friction included: it misreports the push
    pp = result["schemes"]["pp"]
    assert pp["hold_error_pct"] > 2.0 * m["hold_error_pct"]


def fp_rotation_t(result: dict[str, Any]) -> np.ndarray:
    return np.array(result["mapping"]["rotation"]).T


def test_reaction_torque_on_joint_2_follows_the_environmental_torque_in_fp(default_run: tuple[dict[str, Any], dict[str, TeleopRun]]) -> None:
    _, runs = default_run
    fp = runs["fp"]
    ph = fp.phases
    hold = (fp.t_s >= 0.5 * (ph.press_s + ph.hold_s)) & (fp.t_s < ph.hold_s)
    env = fp.tau_env_true_nm[hold, 1].mean()  # N·m, Jᵀ F_env of the truth
    assert abs(env) > 30.0
    assert fp.tau_react_nm[hold, 1].mean() == pytest.approx(env, rel=BENCH_STEADY_ERROR_PCT / 100.0)


def test_the_loop_stays_bounded_for_the_default_gains(default_run: tuple[dict[str, Any], dict[str, TeleopRun]]) -> None:
    result, runs = default_run
    for scheme, run in runs.items():
        m = result["schemes"][scheme]
        assert np.isfinite(run.x_m).all() and np.isfinite(run.f_felt_n).all()
        assert np.linalg.norm(run.v_m, axis=1).max() < 0.3, scheme  # m/s; the script peaks near 0.07
        assert m["saturated_fraction"] == 0.0, scheme
        assert m["passivity_min_energy_j"] > -0.01, scheme  # no energy generated at the handle
        ph = run.phases
        hold = (run.t_s >= 0.5 * (ph.press_s + ph.hold_s)) & (run.t_s < ph.hold_s)
        felt = np.linalg.norm(run.f_felt_n[hold], axis=1)
        assert felt.std() < 0.05 * felt.mean(), scheme  # no sustained oscillation in contact
        assert m["settle_time_s"] is not None and m["settle_time_s"] < 1.0, scheme
        assert m["stable"], scheme


def test_the_stability_indicator_catches_fp_limit_cycling_at_a_high_rendered_stiffness() -> None:
    """Above ~700 N/m at the master (the estimator's 1/60 s lag against the hand's damping)
    FP bounces on the wall; the indicator must say so, and PP at the same gain must not."""
    sim = TeleopSim(DEFAULT_YAML, TeleopOptions(rendered_stiffness_n_per_m=1000.0))
    fp = run_metrics(sim.run("fp", 7.0))
    assert not fp["stable"]
    assert fp["passivity_min_energy_j"] < -0.05  # the loop gave energy back to the hand
    assert fp["hold_felt_std_n"] > 0.2 * fp["hold_felt_n"]
    pp = run_metrics(sim.run("pp", 7.0))
    assert pp["stable"]


def test_a_run_is_deterministic_for_a_seed() -> None:
    a = TeleopSim(DEFAULT_YAML, seed=3).run("fp", 0.8)
    b = TeleopSim(DEFAULT_YAML, seed=3).run("fp", 0.8)
    assert np.array_equal(a.f_felt_n, b.f_felt_n) and np.array_equal(a.x_s_m, b.x_s_m)
    assert np.any(a.f_env_est_n != 0.0)


def test_master_integrates_newton_and_saturates_per_axis() -> None:
    m = CartesianMaster(MasterParams(mass_kg=0.2, damping_n_s_per_m=0.0, force_limit_n=3.0))
    f = m.saturate(np.array([10.0, -1.0, -10.0]))
    assert np.array_equal(f, [3.0, -1.0, -3.0])
    dt, steps = 1e-3, 500
    for _ in range(steps):
        m.step(np.zeros(3), extra_mass_kg=0.3, dt_s=dt)
    t = dt * steps
    assert m.v_m == pytest.approx(np.array([3.0, -1.0, -3.0]) / 0.5 * t)
    assert m.x_m == pytest.approx(np.array([3.0, -1.0, -3.0]) / 0.5 * t * t / 2, rel=1e-2)


def test_cli_writes_the_json_and_the_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    js, png = tmp_path / "teleop.json", tmp_path / "teleop.png"
    assert cli_main(["teleop", "--duration", "5", "--json", str(js), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "| free-space drag RMS (N at the master) |" in out
    res = json.loads(js.read_text())
    assert set(res) >= {"robot", "seed", "duration_s", "estimator", "model", "tare", "mapping", "master", "hand", "gains", "schemes", "wall_time_s"}
    assert res["robot"] == "grips6" and res["estimator"] == "momentum" and res["duration_s"] == 5.0
    keys = {
        "free_space_drag_rms_n",
        "free_space_drag_max_n",
        "contact_error_rms_n",
        "contact_error_pct_of_peak",
        "hold_error_pct",
        "settle_time_s",
        "passivity_min_energy_j",
        "max_speed_m_s",
        "stable",
    }
    for scheme in ("pp", "fp"):
        assert keys <= set(res["schemes"][scheme])
        assert isinstance(res["schemes"][scheme]["free_space_drag_rms_n"], float)
        assert isinstance(res["schemes"][scheme]["stable"], bool)
    assert "hold_floor_pct" in res["schemes"]["fp"]
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert cli_main(["teleop", "--estimator", "nope"]) == 2
