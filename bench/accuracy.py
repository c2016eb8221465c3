"""``proprio bench accuracy``: every estimator on the same simulated runs, against ground truth.

The scenarios are ``--scenarios``' set (``simulator/scenarios.py``: ``default``, the five the
figures and tests pin; ``contacts``, walls at other orientations, a tangential push and a
forearm contact; ``all``).  A contact away from the tool (``forearm_contact``) is scored in joint
space: τ̂ext against the true Jᵀ_point·f (:func:`joint_space_metrics`); the tool wrench is not
defined there.  Each estimator's entry carries ``worst``: its worst tool-force scenario.

For each scenario the simulator is played once, offline and deterministic (the
estimators only observe the arm, so one recording serves them all); then each
estimator runs over it under three model conditions:

- ``exact``: the plant's inertial parameters, and the best Coulomb + viscous fit
  of the plant's LuGre friction (least squares on its steady-state curve; the MuJoCo
  plant's friction, Coulomb + viscous already, as it is);
- ``perturbed``: every link's mass and inertia off by 15 % and every joint's
  friction coefficients off by 30 %, each with a seeded random sign;
- ``tared``: perturbed, with the estimate zeroed in free space at the hover pose
  just before the scenario's contact or grasp;
- ``identified``: the model identified (``identification``) from the simulator's
  excitation recording, starting from the perturbed model as the prior (the plant
  unchanged): what ``proprio identify`` gives an installation.

The model-error floor: at each sample the simulator knows both models and the
plant's actual friction torque, so the tip error that the model difference alone
implies is  F_floor = DLS(Jᵀ)⁻¹ [ (RNEA_est − RNEA_plant)(q, q̇, 0) + τf_est(q̇) − τf_plant ],
taken in the steady window (minus its value at the tare instant for ``tared``).
No estimator can beat it without more information.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprio.bench.contact import score_contacts
from proprio.bench.contact import summary as contact_summary
from proprio.core.build import build_plant_robot
from proprio.core.config import load_config
from proprio.core.config.schema import Config
from proprio.core.errors import ConfigError
from proprio.estimator.base import ESTIMATOR_NAMES
from proprio.estimator.model import RobotModel
from proprio.simulator.conditions import EstimatorModel, condition_models, floor_joint_torque, floor_wrench, make_stage, tared_floor_offset_nm
from proprio.simulator.offline import ClosedRun, Recording, record, replay
from proprio.simulator.plants import Arm, make_arm
from proprio.simulator.scenarios import SCENARIO_SETS, Scenario
from proprio.simulator.scenarios import scenario_set as select_scenarios

ESTIMATORS = ESTIMATOR_NAMES
CONDITIONS = ("exact", "perturbed", "tared", "identified", "field", "field_tared", "field_identified")
DEFAULT_CONDITIONS = ("exact", "perturbed", "tared", "identified")  # the field conditions on request (``--conditions``)
FIELD_CONDITIONS = ("field", "field_tared", "field_identified")
# the ``field`` condition's errors (simulator.field_errors; docs/accuracy.md): the plant differs from
# the nominal URDF and config the estimator keeps
FIELD_PRESET: dict[str, float] = {
    "inertia_rel": 0.15,
    "friction_rel": 0.30,
    "link_length_m": 0.002,
    "joint_axis_rad": float(np.deg2rad(0.2)),
    "encoder_offset_rad": 0.5e-3,
    "pressure_offset_rel": 0.005,
    "pressure_gain_rel": 0.01,
    "anchor_m": 0.001,
    "current_offset_rel": 0.01,
    "torque_constant_rel": 0.05,
    "band_pressure_noise_pa": 1.0e4,
    "band_current_noise_a": 0.01,
    "band_corner_hz": 20.0,
    "can_latency_ms": 0.2,
    "can_jitter_ms": 1.0,
    "frame_loss": 0.001,
}


def field_uncertainty(preset: dict[str, float]) -> dict[str, float]:
    """What a site with the field preset's errors would declare in ``estimator.uncertainty``: the
    preset's own sizes (its model, friction and sensor errors; the kinematic, encoder and bus
    errors are not among the uncertainty's terms). One gain share for every joint: the larger
    of the pressure transmitters' and the drives' torque constants'."""
    return {
        "estimator.uncertainty.gravity_share": preset["inertia_rel"],
        "estimator.uncertainty.friction_share": preset["friction_rel"],
        "estimator.uncertainty.pressure_offset_share": preset["pressure_offset_rel"],
        "estimator.uncertainty.current_offset_share": preset["current_offset_rel"],
        "estimator.uncertainty.torque_gain_share": max(preset["pressure_gain_rel"], preset["torque_constant_rel"]),
    }


WORST_METRICS = ("rms_error_pct_of_peak", "steady_state_error_pct", "floor_pct", "free_space_bias_n", "delay_ms")
WARMUP_S = 0.5  # samples before this are not scored (the observers start from rest)
PLANTS = {
    "builtin": "builtin (Pinocchio forward dynamics, LuGre friction, spring-damper wall; shares the estimator's model code and the gateway's codec)",
    "mujoco": "MuJoCo (its own integrator, contact solver and joint friction; sensors encoded by cantools; shares no code with the estimator)",
}
PLANT_FRICTION = {
    "builtin": "LuGre per joint from simulator.friction (Coulomb, Stribeck breakaway, viscous, presliding stiction)",
    "mujoco": "MuJoCo per joint from simulator.friction: frictionloss = Coulomb (a soft constraint: holds any torque up to it at rest), damping = viscous",
}


def identified_model(cfg: Config, plant: RobotModel, prior: EstimatorModel, seed: int, quick: bool) -> tuple[EstimatorModel, dict[str, Any]]:
    """Identify the estimator's model from an excitation run of the simulated arm."""
    from proprio.identification import data as iddata
    from proprio.identification.base import base_parameters
    from proprio.identification.excitation import Limits, design
    from proprio.identification.model import IdentificationModel
    from proprio.identification.simulate import excitation_run
    from proprio.identification.solve import DEFAULT_MIN_SPEED_RAD_S, solve

    vs = np.array([j.friction.smooth_velocity_rad_s for j in cfg.joints])
    idm = IdentificationModel(plant, vs)
    base = base_parameters(idm)
    tr, cond = design(idm, base, Limits.of(idm), seed=seed, candidates=10 if quick else 30, refine_evals=40 if quick else 150)
    periods = 1.5 if quick else 3.0
    data = excitation_run(cfg, tr, periods, seed=seed)
    ident = solve(idm, base, iddata.prepare(data, smooth_velocity_rad_s=vs), idm.theta_of(prior.robot, prior.friction), DEFAULT_MIN_SPEED_RAD_S)
    robot = idm.apply(plant, ident.theta)
    info = {
        "excitation_periods": periods,
        "period_s": tr.period_s,
        "design_condition_number": cond,
        "condition_number": ident.condition,
        "base_parameters": base.r,
        "plausible": ident.plausible,
    }
    return EstimatorModel(robot, idm.friction(ident.theta)), info


# ----------------------------------------------------------------- metrics
def _t90(t: NDArray[np.float64], f: NDArray[np.float64], after_s: float, level: float, hold: int = 10) -> float | None:
    """First time after ``after_s`` from which ``f`` stays at or above ``level`` for ``hold`` samples
    (so a noise spike does not count as the rise)."""
    above = (t >= after_s) & (f >= level)
    run = np.convolve(above.astype(float), np.ones(hold), mode="full")[: len(above)]  # trailing window sums
    idx = np.nonzero(run >= hold)[0]
    return float(t[idx[0] - hold + 1]) if len(idx) else None


def _lag_ms(a: NDArray[np.float64], b: NDArray[np.float64], dt_s: float, max_lag: int = 200) -> float:
    """Lag of ``a`` behind ``b`` (ms) maximizing their cross-correlation."""
    a = a - a.mean()
    b = b - b.mean()
    if not np.any(a) or not np.any(b):
        return 0.0
    lags = np.arange(0, max_lag + 1)
    c = [float(np.dot(a[lag:], b[: len(b) - lag])) for lag in lags]
    return float(lags[int(np.argmax(c))] * dt_s * 1e3)


def _against_truth(
    sc: Scenario,
    t: NDArray[np.float64],
    scored: NDArray[np.bool_],
    est: NDArray[np.float64],
    true: NDArray[np.float64],
    floor: NDArray[np.float64],
    dt_s: float,
) -> dict[str, Any]:
    """What both comparisons (the tool force, N; the external joint torques, N·m) take from an
    estimated series ``est`` against the ``true`` one, rows per sample: the error's RMS, the true
    peak, the lag, and over the scenario's steady window (``steady_ref`` below 1: no contact there,
    the steady keys None) the steady-state error, its and the ``floor``'s share of the true mean,
    and the 90 % rise delay after the step."""
    err = np.linalg.norm(est - true, axis=1)
    mag_true = np.linalg.norm(true, axis=1)
    mag_est = np.linalg.norm(est, axis=1)
    peak = float(mag_true[scored].max())
    rms = float(np.sqrt(np.mean(err[scored] ** 2)))
    out: dict[str, Any] = {
        "rms": rms,
        "peak": peak,
        "rms_pct_of_peak": 100.0 * rms / peak if peak > 1.0 else None,
        "lag_ms": _lag_ms(mag_est[scored], mag_true[scored], dt_s) if peak > 1.0 else None,
        "mag_true": mag_true,
        "mag_est": mag_est,
        "window": None,
        "steady_ref": None,
        "steady_error": None,
        "steady_pct": None,
        "floor_pct": None,
        "delay_ms": None,
    }
    if sc.steady_window_s is None:
        return out
    w = (t >= sc.steady_window_s[0]) & (t < sc.steady_window_s[1])
    mean_true = true[w].mean(axis=0)
    ref = float(np.linalg.norm(mean_true))
    out["window"], out["steady_ref"] = w, ref
    if ref < 1.0:  # the scripted contact did not happen (e.g. the arm stuck in its stiction)
        return out
    out["steady_error"] = float(np.linalg.norm(est[w].mean(axis=0) - mean_true))
    out["steady_pct"] = 100.0 * out["steady_error"] / ref
    out["floor_pct"] = 100.0 * float(np.linalg.norm(floor[w].mean(axis=0))) / ref
    if sc.step_time_s is not None:
        t_true = _t90(t, mag_true, sc.step_time_s, 0.9 * ref)
        t_est = _t90(t, mag_est, sc.step_time_s, 0.9 * ref)
        if t_true is not None and t_est is not None:
            out["delay_ms"] = (t_est - t_true) * 1e3
    return out


def scenario_metrics(sc: Scenario, run: ClosedRun, floor_f: NDArray[np.float64], dt_s: float) -> dict[str, Any]:
    t = run.t_s
    scored = t >= WARMUP_S
    f_true = run.wrench_true[:, :3]
    f_est = run.wrench_est[:, :3]
    c = _against_truth(sc, t, scored, f_est, f_true, floor_f, dt_s)
    out: dict[str, Any] = {
        "rms_error_n": c["rms"],
        "rms_error_pct_of_peak": c["rms_pct_of_peak"],
        "peak_true_force_n": c["peak"],
        "steady_state_error_pct": None,
        "steady_state_error_n": None,
        "floor_pct": None,
        "free_space_bias_n": None,
        "delay_ms": None,
        "lag_ms": c["lag_ms"],
        "cpu_us_per_step": run.cpu_ns_per_step * 1e-3,
        "valid_fraction": float(run.valid[scored].mean()),
        **uncertainty_metrics(run, scored),
    }
    free = scored & (c["mag_true"] == 0.0)
    if free.any():
        out["free_space_bias_n"] = float(np.linalg.norm(f_est[free].mean(axis=0)))
        out["free_space_rms_n"] = float(np.sqrt(np.mean(c["mag_est"][free] ** 2)))
    if c["window"] is not None:
        if c["steady_error"] is None:
            out["note"] = "no contact force in the steady window"
            return out
        out["steady_state_error_n"] = c["steady_error"]
        out["steady_state_error_pct"] = c["steady_pct"]
        out["floor_pct"] = c["floor_pct"]
        out["delay_ms"] = c["delay_ms"]
    return out


def uncertainty_metrics(run: ClosedRun, scored: NDArray[np.bool_]) -> dict[str, float | None]:
    """How honest the published σ is, on the tool force's three axes over the scored valid samples
    where σ is known: ``coverage_2sigma_pct``, the share of axis samples whose true error lies
    within ±2σ (a calibrated Gaussian σ: 95.4 %), and ``sharpness``, mean 2σ over the RMS error
    (1 would be a band as wide as the typical error; large: a band too wide to use)."""
    none: dict[str, float | None] = {"coverage_2sigma_pct": None, "sharpness": None}
    if run.wrench_std is None:
        return none
    use = scored & run.valid
    err = np.abs(run.wrench_est[use, :3] - run.wrench_true[use, :3])
    two_sigma = 2.0 * run.wrench_std[use, :3]
    known = np.isfinite(two_sigma)
    if not known.any():
        return none
    e, b = err[known], two_sigma[known]
    rms = float(np.sqrt(np.mean(e**2)))
    return {"coverage_2sigma_pct": 100.0 * float(np.mean(e <= b)), "sharpness": float(np.mean(b)) / rms if rms > 0.0 else None}


JOINT_SPACE = "joint torques"  # a scenario's ``compared_in`` when its contact is not at the tool


def joint_space_metrics(sc: Scenario, run: ClosedRun, floor_tau: NDArray[np.float64], dt_s: float) -> dict[str, Any]:
    """A contact away from the tool (``sc.body_force``): the estimated external joint torques τ̂ext
    against the true ones (Jᵀ_point·f), in the same keys as :func:`scenario_metrics` with the
    percentages of the true joint-torque norm; the N-valued keys are None (the tool wrench is not
    defined).  A tared run's τ̂ext is tared by the stage; pass its floor tared the same way.
    Adds ``tool_force_estimate_n``: the norm of the mean tool force the map reports in the steady
    window (a phantom force, the truth at the tool being zero)."""
    t = run.t_s
    scored = t >= WARMUP_S
    tau_true = run.tau_ext_true
    tau_est = run.tau_ext_est
    c = _against_truth(sc, t, scored, tau_est, tau_true, floor_tau, dt_s)
    out: dict[str, Any] = {
        "compared_in": JOINT_SPACE,
        "rms_error_n": None,
        "rms_error_nm": c["rms"],
        "rms_error_pct_of_peak": c["rms_pct_of_peak"],
        "peak_true_force_n": None,
        "peak_true_torque_nm": c["peak"],
        "steady_state_error_pct": None,
        "steady_state_error_n": None,
        "steady_state_error_nm": None,
        "floor_pct": None,
        "free_space_bias_n": None,
        "delay_ms": None,
        "lag_ms": c["lag_ms"],
        "cpu_us_per_step": run.cpu_ns_per_step * 1e-3,
        "valid_fraction": float(run.valid[scored].mean()),
        "tool_force_estimate_n": None,
        **uncertainty_metrics(run, scored),
    }
    w = c["window"]
    if w is None:
        return out
    if c["steady_error"] is None:
        out["note"] = "no external joint torque in the steady window"
        return out
    out["steady_state_error_nm"] = c["steady_error"]
    out["steady_state_error_pct"] = c["steady_pct"]
    out["floor_pct"] = c["floor_pct"]
    out["tool_force_estimate_n"] = float(np.linalg.norm(run.wrench_est[w, :3].mean(axis=0)))
    out["delay_ms"] = c["delay_ms"]
    return out


def worst_over_scenarios(per_scenario: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The worst tool-force scenario per metric (steady-state error %, RMS % of peak), with its name;
    joint-space scenarios (``compared_in``) are left out (their figures are another quantity)."""
    out: dict[str, Any] = {}
    for key, label in (("steady_state_error_pct", "steady_state_scenario"), ("rms_error_pct_of_peak", "rms_scenario")):
        vals = [(v[key], n) for n, v in per_scenario.items() if v.get(key) is not None and v.get("compared_in") != JOINT_SPACE]
        best = max(vals, key=lambda x: float(x[0])) if vals else (None, None)
        out[key], out[label] = (float(best[0]) if best[0] is not None else None), best[1]
    return out


def aggregate(per_scenario: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Condition-level figures: RMS % of peak averaged over the contact scenarios;
    steady-state and floor from the sustained push; bias from free space; delay
    from the force step; CPU averaged."""

    def mean(key: str, names: list[str]) -> float | None:
        vals = [per_scenario[n][key] for n in names if n in per_scenario and per_scenario[n].get(key) is not None]
        return float(np.mean(vals)) if vals else None

    contact = [n for n in per_scenario if n != "free_space" and per_scenario[n].get("compared_in") != JOINT_SPACE]
    push = per_scenario.get("sustained_push", {})
    return {
        "rms_error_pct_of_peak": mean("rms_error_pct_of_peak", contact),
        "steady_state_error_pct": push.get("steady_state_error_pct"),
        "floor_pct": push.get("floor_pct"),
        "free_space_bias_n": per_scenario.get("free_space", {}).get("free_space_bias_n"),
        "delay_ms": per_scenario.get("contact_step", {}).get("delay_ms"),
        "cpu_us_per_step": mean("cpu_us_per_step", list(per_scenario)),
        # the published σ on the tool force, every scenario (joint-space ones too: their tool force is a phantom)
        "coverage_2sigma_pct": mean("coverage_2sigma_pct", list(per_scenario)),
        "sharpness": mean("sharpness", list(per_scenario)),
    }


# ----------------------------------------------------------------- the run
def _score(
    sc: Scenario,
    cfg: Config,
    rec: Recording,
    arm: Arm,
    conds: tuple[str, ...],
    estimators: tuple[str, ...],
    models: dict[str, EstimatorModel],
    slots: dict[str, dict[str, dict[str, Any]]],
    traces: dict[Any, Any] | None,
    contacts: list[dict[str, Any]] | None = None,
    seed: int | None = None,
) -> None:
    """Every estimator over one recording under each of ``conds`` (the estimator's model
    ``models[condition]``): the scenario's metrics into ``slots[condition][estimator][scenario]``.  The floor is the model error against the recording
    plant's own model (``arm.robot``) and friction truth; ``*tared`` conditions zero the estimate
    (and the floor) at the hover pose before contact.  ``contacts``: each run's contact
    detection (:func:`proprio.bench.contact.score_contacts`), labelled, appended."""
    k_tare = int(round(sc.tare_s / rec.dt_s))  # the tare is complete here
    tare_cycles = max(1, int(round(cfg.estimator.tare_ms * 1e-3 / rec.dt_s)))
    saturated_pct = 100.0 * float(rec.saturated.mean()) if rec.saturated is not None else 0.0
    if traces is not None:
        traces.setdefault("t", rec.t_s)
        traces.setdefault("true", rec.wrench_true[:, :3].copy())
    for cond in conds:
        m = models[cond]
        tared = cond in ("tared", "field_tared")
        floor_tau = floor_joint_torque(rec, arm.robot, m)
        if tared:  # the floor less what the same tare would take from it over its window
            win = slice(max(0, k_tare - tare_cycles), k_tare)
            floor_tau -= tared_floor_offset_nm(cfg, floor_tau[win], rec.dq_rad_s[win], m)
        floor_f = floor_wrench(cfg, rec, arm.robot, m, floor_tau=floor_tau)
        for est in estimators:
            stage = make_stage(cfg, est, m)
            on_step = (lambda k, s, n=tare_cycles, at=k_tare - tare_cycles: s.tare(n) if k == at else None) if tared else None
            run = replay(stage, rec, on_step)
            if sc.body_force is not None:  # a contact away from the tool: joint space
                metrics = joint_space_metrics(sc, run, floor_tau, rec.dt_s)
            else:
                metrics = scenario_metrics(sc, run, floor_f, rec.dt_s)
            slots[cond][est][sc.name] = {**metrics, "saturated_pct": saturated_pct}
            if contacts is not None and (cs := score_contacts(sc, cfg, rec, run, stage)) is not None:
                contacts.append({"condition": cond, "estimator": est, "scenario": sc.name, "seed": seed, **cs})
            if traces is not None:
                traces[(cond, est)] = run.wrench_est[:, :3].copy()
                if cond in FIELD_CONDITIONS:
                    traces[("true", cond)] = rec.wrench_true[:, :3].copy()


def _mean(vals: list[Any]) -> float | None:
    nums = [v for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool)]
    return float(np.mean(nums)) if nums else None


def _worst(vals: list[Any]) -> float | None:
    """The worst of a metric over seeds: the largest (for the delay, the largest in magnitude, signed)."""
    nums = [float(v) for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool)]
    return max(nums, key=abs) if nums else None


def _mean_over_seeds(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per metric the mean over the seeds' figures, in a condition entry's shape (scenarios too)."""
    out: dict[str, Any] = {"scenarios": {}}
    for name in runs[0]["scenarios"]:
        per = [r["scenarios"][name] for r in runs]
        out["scenarios"][name] = {k: (_mean([p.get(k) for p in per]) if not isinstance(v, str) else v) for k, v in per[0].items()}
    for k in runs[0]:
        if k not in ("scenarios", "worst"):
            out[k] = _mean([r[k] for r in runs])
    return out


def run_benchmark(
    config_path: Path,
    seed: int = 0,
    quick: bool = False,
    estimators: tuple[str, ...] = ESTIMATORS,
    plots: Path | None = None,
    log: Any = print,
    overrides: dict[str, Any] | None = None,
    conditions: tuple[str, ...] = DEFAULT_CONDITIONS,
    seeds: int = 1,
    scenario_set: str = "default",
) -> dict[str, Any]:
    """Every scenario of ``scenario_set`` (``SCENARIO_SETS``: ``default``, the five; ``contacts``,
    the walls at other orientations, the tangential push and the forearm contact; ``all``) under each model condition in ``conditions`` (default: the four nominal
    ones; the identification run is made only when ``identified`` is among them) for each
    estimator.  The field conditions (``field``, ``field_tared``, ``field_identified``) run on a
    second recording per scenario from the field plant (``FIELD_PRESET``), once per seed of
    ``seed .. seed + seeds − 1``, the estimator keeping the nominal model; they report the mean
    over the seeds, each seed's figures and draws, and the worst."""
    if scenario_set not in SCENARIO_SETS:
        raise ConfigError("--scenarios", f"unknown scenario set {scenario_set!r} (known: {list(SCENARIO_SETS)})")
    overrides = dict(overrides or {})
    base = load_config(config_path, overrides)
    nominal_conds = tuple(c for c in conditions if c not in FIELD_CONDITIONS)
    field_conds = tuple(c for c in conditions if c in FIELD_CONDITIONS)
    seed_list = list(range(seed, seed + max(1, int(seeds)))) if field_conds else []
    result: dict[str, Any] = {
        "robot": base.robot.name,
        "plant": base.simulator.plant,
        "seed": seed,
        "quick": quick,
        "scenario_set": scenario_set,
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "processor": platform.processor() or platform.machine()},
        "overrides": overrides,
        "wrench_mode": base.estimator.wrench.mode,
        "plant_friction": PLANT_FRICTION[base.simulator.plant],
        "conditions": {c: {"estimators": {e: {"scenarios": {}} for e in estimators}} for c in conditions},
    }
    if field_conds:
        result["field_errors"] = {
            "preset": FIELD_PRESET,
            "seeds": seed_list,
            "floor": "model part only: the plant's own rigid-body model (its altered URDF) and friction against the nominal model; sensor, actuator-geometry and bus errors are not in it",
            "declared_uncertainty": field_uncertainty(FIELD_PRESET),
        }
        for c in field_conds:
            result["conditions"][c] = {
                "estimators": {},
                "seeds": [{"seed": s, "estimators": {e: {"scenarios": {}} for e in estimators}} for s in seed_list],
                "worst": {},
            }
    traces: dict[str, dict[Any, Any]] = {}  # per scenario: 't', 'true', and (condition, estimator) → force
    contacts: list[dict[str, Any]] = []  # each run's contact detection (bench/contact.py)
    t_start = time.monotonic()
    plant0 = build_plant_robot(base)  # the plant's rigid-body model, as make_arm's arms have it (``arm.robot``)
    ident_model = None
    if "identified" in conditions:
        ident_model, result["identification"] = identified_model(base, plant0, condition_models(base, plant0, seed)["perturbed"], seed, quick)
        log(
            f"  identification: {result['identification']['excitation_periods']:g} × {result['identification']['period_s']:g} s excitation, {time.monotonic() - t_start:.0f} s elapsed"
        )
    field_ident: dict[int, EstimatorModel] = {}
    if "field_identified" in field_conds:
        for s in seed_list:
            fcfg = load_config(config_path, {**overrides, "simulator.seed": s, "simulator.field_errors": FIELD_PRESET})
            nominal = condition_models(base, plant0, seed)["exact"]  # the prior: the nominal URDF and friction
            field_ident[s], info = identified_model(fcfg, plant0, nominal, s, quick)
            result.setdefault("field_identification", {})[str(s)] = info
            log(f"  field identification, seed {s}: {time.monotonic() - t_start:.0f} s elapsed")
    for sc in select_scenarios(base, hold_s=1.0 if quick else 2.0, which=scenario_set):
        cfg = load_config(config_path, {**overrides, **sc.overrides(), "simulator.seed": seed})
        g = float(np.linalg.norm(cfg.robot.gravity_m_s2))
        hook = None
        if sc.payload_kg > 0:

            def hook(k: int, t: float, a: Arm, sc: Scenario = sc, g: float = g) -> None:
                a.extra_force_n[:] = (0.0, 0.0, -sc.payload_kg * g) if t >= sc.payload_attach_s else 0.0

        elif sc.body_force is not None:

            def hook(k: int, t: float, a: Arm, sc: Scenario = sc, g: float = g) -> None:
                bf = sc.body_force
                assert bf is not None
                if k == 0:
                    a.body_force_at(bf.frame, np.array(bf.offset_m))
                a.body_force_n[:] = bf.at(t)

        traces[sc.name] = {}
        if field_conds:
            exact_nominal = condition_models(cfg, plant0, seed)["exact"]  # what the estimator keeps under field errors
            # the estimator's config, declaring the field's errors in its uncertainty
            est_field_cfg = load_config(config_path, {**overrides, **sc.overrides(), "simulator.seed": seed, **field_uncertainty(FIELD_PRESET)})
            for i_seed, s in enumerate(seed_list):
                fcfg = load_config(config_path, {**overrides, **sc.overrides(), "simulator.seed": s, "simulator.field_errors": FIELD_PRESET})
                farm = make_arm(fcfg)
                frec = record(fcfg, sc.duration_s, farm, hook)
                if farm.field is not None and "errors" not in result["conditions"][field_conds[0]]["seeds"][i_seed]:
                    errors = farm.field.as_json(fcfg)
                    for c in field_conds:
                        result["conditions"][c]["seeds"][i_seed]["errors"] = errors
                for c in field_conds:
                    result["conditions"][c]["seeds"][i_seed].setdefault("bus", {})[sc.name] = {
                        "frames_dropped": int(frec.frames_dropped.sum()) if frec.frames_dropped is not None else 0,
                        "frames_lost_counted": int((frec.ingest_counters or {}).get("frames_lost", 0)),
                    }
                _score(
                    sc,
                    est_field_cfg,
                    frec,
                    farm,
                    field_conds,
                    estimators,
                    {c: field_ident[s] if c == "field_identified" else exact_nominal for c in field_conds},
                    {c: {e: result["conditions"][c]["seeds"][i_seed]["estimators"][e]["scenarios"] for e in estimators} for c in field_conds},
                    traces[sc.name] if i_seed == 0 else None,
                    contacts,
                    s,
                )
        if not nominal_conds:
            log(f"  {sc.name}: {sc.duration_s:.1f} s simulated ×{len(seed_list)} (field), {time.monotonic() - t_start:.0f} s elapsed")
            continue
        arm = make_arm(cfg)
        rec = record(cfg, sc.duration_s, arm, hook)
        models = condition_models(cfg, arm.robot, seed)  # arm.robot: see floor_wrench on the MuJoCo plant's
        if ident_model is not None:
            models["identified"] = ident_model
        traces[sc.name].update({"t": rec.t_s, "true": rec.wrench_true[:, :3].copy()})
        saturated_pct = 100.0 * float(rec.saturated.mean()) if rec.saturated is not None else 0.0
        result.setdefault("saturated_pct", {})[sc.name] = saturated_pct  # of the scenario's samples, a joint at its URDF effort limit
        if saturated_pct > 0.0:
            sat = arm.saturation.joint_ticks
            log(
                f"  warning: {sc.name} drove {', '.join(f'{cfg.joints[i].name} ({100.0 * sat[i] / len(rec.t_s):.1f} %)' for i in np.flatnonzero(sat))} to the URDF's effort limit: the scenario asks more than this arm gives"
            )
        _score(
            sc,
            cfg,
            rec,
            arm,
            nominal_conds,
            estimators,
            models,
            {c: {e: result["conditions"][c]["estimators"][e]["scenarios"] for e in estimators} for c in nominal_conds},
            traces[sc.name],
            contacts,
            seed,
        )
        log(f"  {sc.name}: {sc.duration_s:.1f} s simulated, {time.monotonic() - t_start:.0f} s elapsed")
    for cond in nominal_conds:
        for est in estimators:
            entry = result["conditions"][cond]["estimators"][est]
            entry.update(aggregate(entry["scenarios"]))
    for cond in field_conds:
        c = result["conditions"][cond]
        for per_seed in c["seeds"]:
            for est in estimators:
                per_seed["estimators"][est].update(aggregate(per_seed["estimators"][est]["scenarios"]))
        for est in estimators:
            runs = [per_seed["estimators"][est] for per_seed in c["seeds"]]
            c["estimators"][est] = _mean_over_seeds(runs)
            c["worst"][est] = {m: _worst([r[m] for r in runs]) for m in WORST_METRICS}
            c["worst"][est]["scenarios"] = {  # per scenario, each metric's worst over the seeds
                name: {m: _worst([r["scenarios"][name].get(m) for r in runs]) for m in ("steady_state_error_pct", "floor_pct", "rms_error_pct_of_peak")}
                for name in runs[0]["scenarios"]
            }
    for cond in conditions:  # the worst tool-force scenario of each estimator (of the seeds' mean, for the field conditions)
        for est in estimators:
            entry = result["conditions"][cond]["estimators"][est]
            entry["worst"] = worst_over_scenarios(entry["scenarios"])
    default = base.estimator.kind if base.estimator.kind in estimators else estimators[0]
    mine = [c for c in contacts if c["estimator"] == default]
    result["contact_detection"] = {
        "estimator": default,  # the shipped default's figures, over every condition, scenario and seed that ran
        **contact_summary(mine),
        "by_condition": {cond: contact_summary([c for c in mine if c["condition"] == cond]) for cond in conditions},
        "by_estimator": {est: contact_summary([c for c in contacts if c["estimator"] == est]) for est in estimators},
        "runs": contacts,
    }
    result["wall_time_s"] = time.monotonic() - t_start
    if plots is not None:
        result["plots"] = write_plots(traces, plots, estimators, conditions)
    return result


# ----------------------------------------------------------------- output
def _fmt(v: float | None, spec: str = ".1f") -> str:
    return "–" if v is None else format(v, spec)


def markdown(result: dict[str, Any]) -> str:
    lines = []
    saturated = {k: v for k, v in result.get("saturated_pct", {}).items() if v > 0.0}
    if saturated:
        lines.append(
            "\n**saturated**: a joint at its URDF effort limit in "
            + ", ".join(f"{k} ({v:.1f} % of samples)" for k, v in saturated.items())
            + ": those scenarios ask more than this arm gives (the plant clips at the limit)\n"
        )
    for cond, c in result["conditions"].items():
        lines.append(f"\n**{cond}**\n")
        lines.append("| estimator | RMS error % of peak | steady-state error % | floor % | free-space bias N | delay ms | CPU µs/step |")
        lines.append("|---|---|---|---|---|---|---|")
        for est, e in c["estimators"].items():
            lines.append(
                f"| {est} | {_fmt(e['rms_error_pct_of_peak'])} | {_fmt(e['steady_state_error_pct'])} | {_fmt(e['floor_pct'])} | {_fmt(e['free_space_bias_n'])} | {_fmt(e['delay_ms'], '.0f')} | {_fmt(e['cpu_us_per_step'], '.0f')} |"
            )
        if "worst" in c:  # a field condition: the rows above are the mean over its seeds
            n_seeds = len(c["seeds"])
            for est, w in c["worst"].items():
                lines.append(
                    f"| {est}, worst of {n_seeds} seed{'s' if n_seeds != 1 else ''} | {_fmt(w['rms_error_pct_of_peak'])} | {_fmt(w['steady_state_error_pct'])} | {_fmt(w['floor_pct'])} | {_fmt(w['free_space_bias_n'])} | {_fmt(w['delay_ms'], '.0f')} | – |"
                )
            lines.append(
                f"\n(mean over seeds {[x['seed'] for x in c['seeds']]}; the floor is the model part only: sensor, actuator and bus errors are not in it)"
            )
    lines.append("\nPer scenario, steady-state error % (floor %) / RMS % of peak:\n")
    names = list(next(iter(next(iter(result["conditions"].values()))["estimators"].values()))["scenarios"])
    worst_col = result.get("scenario_set", "default") != "default"  # the default table stays as it was
    lines.append("| condition | estimator | " + " | ".join(names) + (" | worst (scenario) |" if worst_col else " |"))
    lines.append("|---|---|" + "---|" * (len(names) + int(worst_col)))
    for cond, c in result["conditions"].items():
        for est, e in c["estimators"].items():
            cells = []
            for n in names:
                s = e["scenarios"][n]
                joint = "τ " if s.get("compared_in") == JOINT_SPACE else ""  # joint torques, % of the true norm
                if s["steady_state_error_pct"] is None:
                    cells.append(f"bias {_fmt(s['free_space_bias_n'])} N" if not joint else "–")
                else:
                    cells.append(f"{joint}{_fmt(s['steady_state_error_pct'])} ({_fmt(s['floor_pct'])}) / {_fmt(s['rms_error_pct_of_peak'])}")
            if worst_col:
                w = e.get("worst") or {}
                cells.append(
                    f"{_fmt(w.get('steady_state_error_pct'))} ({w.get('steady_state_scenario') or '–'}) / {_fmt(w.get('rms_error_pct_of_peak'))} ({w.get('rms_scenario') or '–'})"
                )
            lines.append(f"| {cond} | {est} | " + " | ".join(cells) + " |")
            if worst_col and "worst" in c:  # a field condition: the row above is the seeds' mean; this one each cell's worst seed
                per = c["worst"][est].get("scenarios", {})
                joint_space = {n for n in names if e["scenarios"][n].get("compared_in") == JOINT_SPACE}
                cells = [
                    f"{'τ ' if n in joint_space else ''}{_fmt(per[n]['steady_state_error_pct'])} ({_fmt(per[n]['floor_pct'])}) / {_fmt(per[n]['rms_error_pct_of_peak'])}"
                    if n in per
                    else "–"
                    for n in names
                ]
                w = worst_over_scenarios({n: {**per[n], "compared_in": JOINT_SPACE if n in joint_space else None} for n in per})
                cells.append(
                    f"{_fmt(w.get('steady_state_error_pct'))} ({w.get('steady_state_scenario') or '–'}) / {_fmt(w.get('rms_error_pct_of_peak'))} ({w.get('rms_scenario') or '–'})"
                )
                lines.append(f"| {cond}, worst of {len(c['seeds'])} seeds | {est} | " + " | ".join(cells) + " |")
    first = next(iter(next(iter(result["conditions"].values()))["estimators"].values()))["scenarios"]
    if any(s.get("compared_in") == JOINT_SPACE for s in first.values()):
        lines.append(
            "\nτ: a contact away from the tool, compared in joint space (the estimated external joint torques against the true Jᵀ·f, % of the true norm); the tool wrench is not defined there"
        )
    if worst_col:
        lines.append("worst: the largest steady-state error and RMS over the tool-force scenarios (joint-space ones left out)")
    cd = result.get("contact_detection")
    if cd:
        iso = cd["isolation_correct_pct"]
        lines.append(
            f"\ncontact detection ({cd['estimator']}, every condition and seed): delay {_fmt(cd['delay_ms'])} ms mean, {_fmt(cd['delay_ms_worst'])} worst over {cd['contacts']} contacts ({cd['missed']} missed); "
            f"false positives {cd['false_positives']}; body contacts isolated on the right link {_fmt(iso, '.0f')} % of {cd['body_contacts']}"
        )
    return "\n".join(lines) + "\n"


def write_plots(traces: dict[str, dict[Any, Any]], out_dir: Path, estimators: tuple[str, ...], conditions: tuple[str, ...] = DEFAULT_CONDITIONS) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    for name, tr in traces.items():
        t, true = tr["t"], tr["true"]
        axis = int(np.argmax(np.abs(true).max(axis=0))) if np.abs(true).max() > 0 else 2
        fig, axes = plt.subplots(len(conditions), 1, figsize=(9, 2.6 * len(conditions)), sharex=True, squeeze=False)
        axes = axes[:, 0]
        for ax, cond in zip(axes, conditions):
            ax.plot(t, tr.get(("true", cond), true)[:, axis], color="black", lw=2.0, label="true")
            for est in estimators:
                ax.plot(t, tr[(cond, est)][:, axis], lw=1.0, label=est)
            ax.set_ylabel(f"F{'xyz'[axis]} (N)")
            ax.set_title(f"{name}: {cond}", fontsize=10)
            ax.grid(alpha=0.3)
        axes[0].legend(ncol=5, fontsize=8, loc="best")
        axes[-1].set_xlabel("time (s)")
        fig.tight_layout()
        p = out_dir / f"accuracy_{name}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        files.append(str(p))
    return files


def main(
    config: Path,
    seed: int,
    quick: bool,
    json_path: Path | None,
    plots: Path | None,
    estimators: tuple[str, ...] = ESTIMATORS,
    overrides: dict[str, Any] | None = None,
    conditions: tuple[str, ...] = DEFAULT_CONDITIONS,
    seeds: int = 1,
    scenario_set: str = "default",
) -> int:
    print(f"proprio bench accuracy: {config.name}, seed {seed}{' (quick)' if quick else ''}, scenarios {scenario_set}, overrides {overrides or {}}", flush=True)
    res = run_benchmark(
        config,
        seed,
        quick,
        estimators,
        plots,
        log=lambda s: print(s, flush=True),
        overrides=overrides,
        conditions=conditions,
        seeds=seeds,
        scenario_set=scenario_set,
    )
    print(f"\nplant: {PLANTS[res['plant']]}")
    print(markdown(res))
    print(f"wall time {res['wall_time_s']:.0f} s")
    if json_path is not None:
        json_path.write_text(json.dumps(res, indent=2))
        print(f"wrote {json_path}")
    return 0
