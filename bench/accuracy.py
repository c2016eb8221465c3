"""``proprio bench accuracy``: every estimator on the same simulated runs, against ground truth.

For each scenario the simulator is played once, offline and deterministic (the
estimators only observe the arm, so one recording serves them all); then each
estimator runs over it under three model conditions:

- ``exact``: the plant's inertial parameters, and the best Coulomb + viscous fit
  of the plant's LuGre friction (least squares on its steady-state curve);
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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from bench.scenarios import Scenario, scenarios
from estimator.friction import CoulombViscous
from estimator.model import RobotModel
from estimator.stage import EstimationStage
from gateway import build
from gateway.config import load_config
from gateway.config.schema import Config
from simulator.arm import SimulatedArm
from simulator.offline import ClosedRun, Recording, record, replay

ESTIMATORS = ("direct", "luenberger", "sliding", "momentum")
CONDITIONS = ("exact", "perturbed", "tared", "identified")
WARMUP_S = 0.5  # samples before this are not scored (the observers start from rest)
INERTIA_ERROR = 0.15
FRICTION_ERROR = 0.30


# ----------------------------------------------------------------- models per condition
def fit_coulomb_viscous(cfg: Config) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Least-squares Coulomb + viscous fit of each joint's plant friction on its
    steady-state curve Fc + (Fs − Fc)·exp(−(v/vs)²) + Fv·v, for 0.01 ≤ v ≤ 1 rad/s."""
    v = np.linspace(0.01, 1.0, 200)
    fc, fv = [], []
    for j in cfg.joints:
        p = cfg.simulator.friction.get(j.name)
        if p is None:
            fc.append(j.friction.coulomb_nm)
            fv.append(j.friction.viscous_nm_s_per_rad)
            continue
        if p.kind == "smooth":
            curve = p.coulomb_nm * np.tanh(v / p.smooth_velocity_rad_s) + p.viscous_nm_s_per_rad * v
        else:
            fs = max(p.static_nm, p.coulomb_nm)
            curve = p.coulomb_nm + (fs - p.coulomb_nm) * np.exp(-((v / p.stribeck_velocity_rad_s) ** 2)) + p.viscous_nm_s_per_rad * v
        a = np.column_stack([np.ones_like(v), v])
        sol, *_ = np.linalg.lstsq(a, curve, rcond=None)
        fc.append(max(0.0, float(sol[0])))
        fv.append(max(0.0, float(sol[1])))
    return np.array(fc), np.array(fv)


@dataclass
class EstimatorModel:
    robot: RobotModel
    friction: CoulombViscous


def condition_models(cfg: Config, plant: RobotModel, seed: int) -> dict[str, EstimatorModel]:
    fc, fv = fit_coulomb_viscous(cfg)
    vs = np.array([j.friction.smooth_velocity_rad_s for j in cfg.joints])
    rng = np.random.default_rng(seed)
    n_links = plant.model.nbodies - 1
    inertia_scale = 1.0 + INERTIA_ERROR * rng.choice([-1.0, 1.0], n_links)
    fric_scale = 1.0 + FRICTION_ERROR * rng.choice([-1.0, 1.0], (2, len(fc)))
    exact = EstimatorModel(plant, CoulombViscous(fc, fv, vs))
    perturbed = EstimatorModel(plant.copy_with_inertia_scale(inertia_scale), CoulombViscous(fc * fric_scale[0], fv * fric_scale[1], vs))
    return {"exact": exact, "perturbed": perturbed, "tared": perturbed}


def identified_model(cfg: Config, plant: RobotModel, prior: EstimatorModel, seed: int, quick: bool) -> tuple[EstimatorModel, dict[str, Any]]:
    """Identify the estimator's model from an excitation run of the simulated arm."""
    from identification import data as iddata
    from identification.base import base_parameters
    from identification.excitation import Limits, design
    from identification.model import IdentificationModel
    from identification.simulate import excitation_run
    from identification.solve import DEFAULT_MIN_SPEED_RAD_S, solve

    vs = np.array([j.friction.smooth_velocity_rad_s for j in cfg.joints])
    idm = IdentificationModel(plant, vs)
    base = base_parameters(idm)
    tr, cond = design(idm, base, Limits.of(idm), seed=seed, candidates=10 if quick else 30, refine_evals=40 if quick else 150)
    periods = 1.5 if quick else 3.0
    data = excitation_run(cfg, tr, periods, seed=seed)
    ident = solve(idm, base, iddata.prepare(data, smooth_velocity_rad_s=vs), idm.theta_of(prior.robot, prior.friction), DEFAULT_MIN_SPEED_RAD_S)
    robot, fc, fv = idm.apply(plant, ident.theta)
    info = {"excitation_periods": periods, "period_s": tr.period_s, "design_condition_number": cond, "condition_number": ident.condition, "base_parameters": base.r, "plausible": ident.plausible}
    return EstimatorModel(robot, CoulombViscous(fc, fv, vs)), info


def make_stage(cfg: Config, kind: str, m: EstimatorModel) -> EstimationStage:
    return build.build_stage(cfg, robot=m.robot, kind=kind, friction=m.friction)


# ----------------------------------------------------------------- the floor
def floor_wrench(cfg: Config, rec: Recording, plant: RobotModel, m: EstimatorModel) -> NDArray[np.float64]:
    """(N, 3) tip force error implied by the model difference alone, at each sample."""
    dp, de = plant.new_data(), m.robot.new_data()
    wm = build.build_wrench_map(cfg, m.robot, m.friction)
    zero = np.zeros(plant.nv)
    tau_f = np.zeros(plant.nv)
    out = np.zeros((len(rec.t_s), 3))
    for k in range(len(rec.t_s)):
        q, dq = rec.q_true[k], rec.dq_true[k]
        d_tau = m.robot.rnea(de, q, dq, zero) - plant.rnea(dp, q, dq, zero)
        d_tau += m.friction.torque_nm(dq, tau_f) - rec.tau_friction_true[k]
        wm.update(q, d_tau)
        out[k] = wm.wrench[:3]
    return out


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


def scenario_metrics(sc: Scenario, run: ClosedRun, floor_f: NDArray[np.float64], dt_s: float) -> dict[str, Any]:
    t = run.t_s
    scored = t >= WARMUP_S
    f_true = run.wrench_true[:, :3]
    f_est = run.wrench_est[:, :3]
    err = np.linalg.norm(f_est - f_true, axis=1)
    mag_true = np.linalg.norm(f_true, axis=1)
    mag_est = np.linalg.norm(f_est, axis=1)
    peak = float(mag_true[scored].max())
    rms = float(np.sqrt(np.mean(err[scored] ** 2)))
    out: dict[str, Any] = {
        "rms_error_n": rms,
        "rms_error_pct_of_peak": 100.0 * rms / peak if peak > 1.0 else None,
        "peak_true_force_n": peak,
        "steady_state_error_pct": None,
        "steady_state_error_n": None,
        "floor_pct": None,
        "free_space_bias_n": None,
        "delay_ms": None,
        "lag_ms": _lag_ms(mag_est[scored], mag_true[scored], dt_s) if peak > 1.0 else None,
        "cpu_us_per_step": run.cpu_ns_per_step * 1e-3,
        "valid_fraction": float(run.valid[scored].mean()),
    }
    free = scored & (mag_true == 0.0)
    if free.any():
        out["free_space_bias_n"] = float(np.linalg.norm(f_est[free].mean(axis=0)))
        out["free_space_rms_n"] = float(np.sqrt(np.mean(mag_est[free] ** 2)))
    if sc.steady_window_s is not None:
        w = (t >= sc.steady_window_s[0]) & (t < sc.steady_window_s[1])
        mean_true = f_true[w].mean(axis=0)
        ref = float(np.linalg.norm(mean_true))
        if ref < 1.0:  # the scripted contact did not happen (e.g. the arm stuck in its stiction)
            out["note"] = "no contact force in the steady window"
            return out
        out["steady_state_error_n"] = float(np.linalg.norm(f_est[w].mean(axis=0) - mean_true))
        out["steady_state_error_pct"] = 100.0 * out["steady_state_error_n"] / ref
        out["floor_pct"] = 100.0 * float(np.linalg.norm(floor_f[w].mean(axis=0))) / ref
        if sc.step_time_s is not None:
            level = 0.9 * float(np.linalg.norm(mean_true))
            t_true = _t90(t, mag_true, sc.step_time_s, level)
            t_est = _t90(t, mag_est, sc.step_time_s, level)
            if t_true is not None and t_est is not None:
                out["delay_ms"] = (t_est - t_true) * 1e3
    return out


def aggregate(per_scenario: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Condition-level figures: RMS % of peak averaged over the contact scenarios;
    steady-state and floor from the sustained push; bias from free space; delay
    from the force step; CPU averaged."""

    def mean(key: str, names: list[str]) -> float | None:
        vals = [per_scenario[n][key] for n in names if n in per_scenario and per_scenario[n][key] is not None]
        return float(np.mean(vals)) if vals else None

    contact = [n for n in per_scenario if n != "free_space"]
    push = per_scenario.get("sustained_push", {})
    return {
        "rms_error_pct_of_peak": mean("rms_error_pct_of_peak", contact),
        "steady_state_error_pct": push.get("steady_state_error_pct"),
        "floor_pct": push.get("floor_pct"),
        "free_space_bias_n": per_scenario.get("free_space", {}).get("free_space_bias_n"),
        "delay_ms": per_scenario.get("contact_step", {}).get("delay_ms"),
        "cpu_us_per_step": mean("cpu_us_per_step", list(per_scenario)),
    }


# ----------------------------------------------------------------- the run
def run_benchmark(config_path: Path, seed: int = 0, quick: bool = False, estimators: tuple[str, ...] = ESTIMATORS, plots: Path | None = None, log: Any = print, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    overrides = dict(overrides or {})
    base = load_config(config_path, overrides)
    result: dict[str, Any] = {
        "robot": base.robot.name,
        "seed": seed,
        "quick": quick,
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "processor": platform.processor() or platform.machine()},
        "overrides": overrides,
        "wrench_mode": base.estimator.wrench.mode,
        "plant_friction": "LuGre per joint from simulator.friction (Coulomb, Stribeck breakaway, viscous, presliding stiction)",
        "conditions": {c: {"estimators": {e: {"scenarios": {}} for e in estimators}} for c in CONDITIONS},
    }
    traces: dict[str, dict[str, Any]] = {}
    t_start = time.monotonic()
    plant0 = SimulatedArm(base).robot
    ident_model, result["identification"] = identified_model(base, plant0, condition_models(base, plant0, seed)["perturbed"], seed, quick)
    log(f"  identification: {result['identification']['excitation_periods']:g} × {result['identification']['period_s']:g} s excitation, {time.monotonic() - t_start:.0f} s elapsed")
    for sc in scenarios(base, hold_s=1.0 if quick else 2.0):
        cfg = load_config(config_path, {**overrides, **sc.overrides(), "simulator.seed": seed})
        arm = SimulatedArm(cfg)
        g = float(np.linalg.norm(arm.robot.model.gravity.linear))
        hook = None
        if sc.payload_kg > 0:
            def hook(k: int, t: float, a: SimulatedArm, sc: Scenario = sc) -> None:
                a.plant.extra_force_n[:] = (0.0, 0.0, -sc.payload_kg * g) if t >= sc.payload_attach_s else 0.0
        rec = record(cfg, sc.duration_s, arm, hook)
        models = {**condition_models(cfg, arm.robot, seed), "identified": ident_model}
        k_tare = int(round(sc.tare_s / rec.dt_s))  # the tare is complete here
        tare_cycles = max(1, int(round(cfg.estimator.tare_ms * 1e-3 / rec.dt_s)))
        traces[sc.name] = {"t": rec.t_s, "true": rec.wrench_true[:, :3].copy()}
        for cond in CONDITIONS:
            m = models[cond]
            floor_f = floor_wrench(cfg, rec, arm.robot, m)
            if cond == "tared":  # the tare removes the floor as it was over the tare's averaging window
                floor_f = floor_f - floor_f[max(0, k_tare - tare_cycles) : k_tare].mean(axis=0)
            for est in estimators:
                stage = make_stage(cfg, est, m)
                on_step = (lambda k, s: s.tare(tare_cycles) if k == k_tare - tare_cycles else None) if cond == "tared" else None
                run = replay(stage, rec, on_step)
                result["conditions"][cond]["estimators"][est]["scenarios"][sc.name] = scenario_metrics(sc, run, floor_f, rec.dt_s)
                traces[sc.name][(cond, est)] = run.wrench_est[:, :3].copy()
        log(f"  {sc.name}: {sc.duration_s:.1f} s simulated, {time.monotonic() - t_start:.0f} s elapsed")
    for cond in CONDITIONS:
        for est in estimators:
            entry = result["conditions"][cond]["estimators"][est]
            entry.update(aggregate(entry["scenarios"]))
    result["wall_time_s"] = time.monotonic() - t_start
    if plots is not None:
        result["plots"] = write_plots(traces, plots, estimators)
    return result


# ----------------------------------------------------------------- output
def _fmt(v: float | None, spec: str = ".1f") -> str:
    return "–" if v is None else format(v, spec)


def markdown(result: dict[str, Any]) -> str:
    lines = []
    for cond, c in result["conditions"].items():
        lines.append(f"\n**{cond}**\n")
        lines.append("| estimator | RMS error % of peak | steady-state error % | floor % | free-space bias N | delay ms | CPU µs/step |")
        lines.append("|---|---|---|---|---|---|---|")
        for est, e in c["estimators"].items():
            lines.append(f"| {est} | {_fmt(e['rms_error_pct_of_peak'])} | {_fmt(e['steady_state_error_pct'])} | {_fmt(e['floor_pct'])} | {_fmt(e['free_space_bias_n'])} | {_fmt(e['delay_ms'], '.0f')} | {_fmt(e['cpu_us_per_step'], '.0f')} |")
    lines.append("\nPer scenario, steady-state error % (floor %) / RMS % of peak:\n")
    names = list(next(iter(next(iter(result["conditions"].values()))["estimators"].values()))["scenarios"])
    lines.append("| condition | estimator | " + " | ".join(names) + " |")
    lines.append("|---|---|" + "---|" * len(names))
    for cond, c in result["conditions"].items():
        for est, e in c["estimators"].items():
            cells = []
            for n in names:
                s = e["scenarios"][n]
                if s["steady_state_error_pct"] is None:
                    cells.append(f"bias {_fmt(s['free_space_bias_n'])} N")
                else:
                    cells.append(f"{_fmt(s['steady_state_error_pct'])} ({_fmt(s['floor_pct'])}) / {_fmt(s['rms_error_pct_of_peak'])}")
            lines.append(f"| {cond} | {est} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_plots(traces: dict[str, dict[str, Any]], out_dir: Path, estimators: tuple[str, ...]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    for name, tr in traces.items():
        t, true = tr["t"], tr["true"]
        axis = int(np.argmax(np.abs(true).max(axis=0))) if np.abs(true).max() > 0 else 2
        fig, axes = plt.subplots(len(CONDITIONS), 1, figsize=(9, 2.6 * len(CONDITIONS)), sharex=True)
        for ax, cond in zip(axes, CONDITIONS):
            ax.plot(t, true[:, axis], color="black", lw=2.0, label="true")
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


def main(config: Path, seed: int, quick: bool, json_path: Path | None, plots: Path | None, estimators: tuple[str, ...] = ESTIMATORS, overrides: dict[str, Any] | None = None) -> int:
    print(f"proprio bench accuracy: {config.name}, seed {seed}{' (quick)' if quick else ''}, overrides {overrides or {}}", flush=True)
    res = run_benchmark(config, seed, quick, estimators, plots, log=lambda s: print(s, flush=True), overrides=overrides)
    print(markdown(res))
    print(f"wall time {res['wall_time_s']:.0f} s")
    if json_path is not None:
        json_path.write_text(json.dumps(res, indent=2))
        print(f"wrote {json_path}")
    return 0
