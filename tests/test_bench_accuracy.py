"""The accuracy benchmark: its JSON shape, the floor, and the seed's claim, checked on one quick run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from conftest import DEFAULT_YAML, REPO
from proprio.bench.accuracy import DEFAULT_CONDITIONS as CONDITIONS
from proprio.bench.accuracy import ESTIMATORS, run_benchmark
from proprio.core.config import load_config

pytestmark = pytest.mark.slow  # every test here runs the daemon, a benchmark or a simulation: seconds to minutes each

METRICS = ("rms_error_pct_of_peak", "steady_state_error_pct", "floor_pct", "free_space_bias_n", "delay_ms", "cpu_us_per_step")
SCENARIOS = ("free_space", "contact_step", "sustained_push", "sliding", "payload")


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    plots = tmp_path_factory.mktemp("plots")
    res = run_benchmark(DEFAULT_YAML, seed=0, quick=True, plots=plots, log=lambda s: None)
    res["_plots_dir"] = plots
    return res


def test_json_shape(quick: dict[str, Any]) -> None:
    assert isinstance(quick["robot"], str) and quick["seed"] == 0
    json.dumps({k: v for k, v in quick.items() if k != "_plots_dir"})  # serializable
    for cond in CONDITIONS:
        ests = quick["conditions"][cond]["estimators"]
        assert set(ests) == set(ESTIMATORS)
        for e in ests.values():
            for m in METRICS:
                assert m in e and isinstance(e[m], float), (cond, m, e.get(m))
            assert set(e["scenarios"]) == set(SCENARIOS)
            for s in e["scenarios"].values():
                for m in METRICS:
                    assert m in s
    pngs = sorted(p.name for p in Path(quick["_plots_dir"]).glob("*.png"))
    assert pngs == sorted(f"accuracy_{s}.png" for s in SCENARIOS)


def test_every_estimator_reaches_the_floor(quick: dict[str, Any]) -> None:
    """Steady state in the sustained push within 2 percentage points of the model-error floor."""
    for cond in CONDITIONS:
        for name, e in quick["conditions"][cond]["estimators"].items():
            assert abs(e["steady_state_error_pct"] - e["floor_pct"]) < 2.0, (cond, name, e["steady_state_error_pct"], e["floor_pct"])
            assert e["steady_state_error_pct"] > e["floor_pct"] - 2.0


def test_observers_rise_within_10_ms(quick: dict[str, Any]) -> None:
    for cond in CONDITIONS:
        for name in ("momentum", "luenberger", "sliding"):
            d = quick["conditions"][cond]["estimators"][name]["delay_ms"]
            assert d is not None and d <= 10.0, (cond, name, d)


def test_seed_claim_sliding_vs_luenberger(quick: dict[str, Any]) -> None:
    """The seed: under model error, sliding beats Luenberger in steady state.  Checked here:
    both have the same fixed point (H(K2·e + K4·s(e)) = τext + model error), so with gains
    high enough to converge they reach the same floor; sliding's gain shows in the
    transient (the force step's RMS error), not in the steady state."""
    p = quick["conditions"]["perturbed"]["estimators"]
    sl, lu = p["sliding"], p["luenberger"]
    assert abs(sl["steady_state_error_pct"] - lu["steady_state_error_pct"]) < 0.5
    assert sl["scenarios"]["contact_step"]["rms_error_pct_of_peak"] < lu["scenarios"]["contact_step"]["rms_error_pct_of_peak"]


def test_tare_lowers_the_error_under_model_error(quick: dict[str, Any]) -> None:
    c = quick["conditions"]
    for name in ESTIMATORS:
        assert c["tared"]["estimators"][name]["steady_state_error_pct"] < c["perturbed"]["estimators"][name]["steady_state_error_pct"]


def test_the_identified_model_beats_the_perturbed_one(quick: dict[str, Any]) -> None:
    """Identification from the simulator's excitation (prior: the perturbed model) lowers every
    estimator's error, in the steady state and over the contact scenarios."""
    c = quick["conditions"]
    assert quick["identification"]["base_parameters"] > 0
    for name in ESTIMATORS:
        ident, pert = c["identified"]["estimators"][name], c["perturbed"]["estimators"][name]
        assert ident["steady_state_error_pct"] < pert["steady_state_error_pct"], (name, ident["steady_state_error_pct"], pert["steady_state_error_pct"])
        assert ident["rms_error_pct_of_peak"] < pert["rms_error_pct_of_peak"], (name, ident["rms_error_pct_of_peak"], pert["rms_error_pct_of_peak"])
        assert ident["floor_pct"] < pert["floor_pct"]


def test_floor_is_zero_without_model_error() -> None:
    """Plant and estimator share the model and neither has friction: floor ~0, error ~0."""
    cfg = load_config(DEFAULT_YAML)
    ov: dict[str, Any] = {}
    for i, j in enumerate(cfg.joints):
        ov[f"joints.{i}.friction"] = {"coulomb_nm": 0.0, "viscous_nm_s_per_rad": 0.0}
        ov[f"simulator.friction.{j.name}"] = {"kind": "smooth", "coulomb_nm": 0.0, "viscous_nm_s_per_rad": 0.0}
    ov["simulator.friction"] = {j.name: {"kind": "smooth", "coulomb_nm": 0.0, "viscous_nm_s_per_rad": 0.0} for j in cfg.joints}
    res = run_benchmark(DEFAULT_YAML, quick=True, estimators=("momentum",), log=lambda s: None, overrides=ov, conditions=("exact",))
    assert set(res["conditions"]) == {"exact"} and "identification" not in res  # only what was asked: no identification run
    e = res["conditions"]["exact"]["estimators"]["momentum"]
    assert e["floor_pct"] < 0.1
    assert e["steady_state_error_pct"] < 1.5  # pressure noise and quantization only
    for s in e["scenarios"].values():
        if s["floor_pct"] is not None:
            assert s["floor_pct"] < 0.1


def test_cli_writes_json_for_the_palletizer(tmp_path: Path) -> None:
    """`proprio bench accuracy --robot pallet4`: the CLI writes the JSON, and the
    closed-chain electric arm goes through the same benchmark and JSON shape (one run for both)."""
    out = tmp_path / "acc.json"
    cmd = [sys.executable, "-m", "proprio.cli", "bench", "accuracy", "--robot", "pallet4", "--quick"]
    r = subprocess.run([*cmd, "--estimators", "momentum", "--json", str(out)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "| momentum |" in r.stdout and "steady-state error %" in r.stdout
    res = json.loads(out.read_text())
    assert res["robot"] == "pallet4" and set(res["conditions"]) == set(CONDITIONS)
    for cond in CONDITIONS:
        assert set(res["conditions"][cond]["estimators"]) == {"momentum"}
        e = res["conditions"][cond]["estimators"]["momentum"]
        assert set(e["scenarios"]) == set(SCENARIOS)
        for m in METRICS:
            assert isinstance(e[m], float), (cond, m)
        # the gearboxes' stiction dominates this arm, and the estimator still sits on the floor
        assert abs(e["steady_state_error_pct"] - e["floor_pct"]) < 3.0, (cond, e["steady_state_error_pct"], e["floor_pct"])
    for bad, option in ((["--estimators", "kalman"], "--estimators"), (["--conditions", "exact,psychic"], "--conditions")):
        r = subprocess.run([sys.executable, "-m", "proprio.cli", "bench", "accuracy", *bad], cwd=REPO, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and option in r.stderr and "Traceback" not in r.stderr, r.stderr
