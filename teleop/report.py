"""``proprio teleop``: PP vs model-based FP teleoperation on the simulated slave, with a
Markdown table, JSON and the talk's joint-2 torque plot (p. 21)."""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from proprio.core import build
from proprio.simulator.conditions import floor_joint_torque, floor_wrench, tared_floor_offset_nm
from proprio.teleop.loop import TeleopOptions, TeleopRun, TeleopSim
from proprio.teleop.metrics import run_metrics
from proprio.teleop.schemes import SCHEMES

DEFAULT_DURATION_S = 10.0  # the operator's script ends at 8 s (retract), then rests


def hold_floor_pct(sim: TeleopSim, run: TeleopRun) -> float | None:
    """The model-error floor (``proprio.simulator.conditions.floor_wrench``: what the estimator's model
    difference from the plant alone implies at the tip) over the hold, in % of the true
    hold force; less what the tare took from it when the estimate was tared."""
    ph = run.phases
    hold = (run.t_s >= 0.5 * (ph.press_s + ph.hold_s)) & (run.t_s < ph.hold_s)
    if not hold.any() or run.estimator_model is None:
        return None
    model = run.estimator_model
    floor_tau = floor_joint_torque(run, _plant(sim), model)  # type: ignore[arg-type]  # duck-typed recording
    if run.tare_index is not None:  # less what the estimator's tare would take from the floor
        tare_cycles = max(1, int(round(sim.cfg.estimator.tare_ms * 1e-3 / run.dt_s)))
        win = slice(run.tare_index, run.tare_index + tare_cycles)
        floor_tau -= tared_floor_offset_nm(sim.cfg, floor_tau[win], run.dq_true[win], model)
    floor_f = floor_wrench(sim.cfg, run, _plant(sim), model, floor_tau=floor_tau)  # type: ignore[arg-type]
    f = floor_f[hold].mean(axis=0)
    ref = float(np.linalg.norm(run.f_env_true_n[hold].mean(axis=0)))
    return 100.0 * float(np.linalg.norm(f)) / ref if ref > 1.0 else None


def _plant(sim: TeleopSim) -> Any:
    return build.build_plant_robot(sim.cfg)


def run_teleop(
    config: Path,
    duration_s: float = DEFAULT_DURATION_S,
    seed: int = 0,
    opts: TeleopOptions | None = None,
    overrides: dict[str, Any] | None = None,
    log: Callable[[str], None] = print,
) -> tuple[dict[str, Any], dict[str, TeleopRun]]:
    """Both schemes on the same script, config and seed; (result, runs)."""
    t0 = time.monotonic()
    sim = TeleopSim(config, opts, seed, overrides)
    o = sim.opts
    runs: dict[str, TeleopRun] = {}
    result: dict[str, Any] = {
        "robot": sim.cfg.robot.name,
        "plant": sim.cfg.simulator.plant,
        "config": Path(config).name,
        "seed": seed,
        "duration_s": duration_s,
        "estimator": o.estimator or sim.cfg.estimator.kind,
        "model": o.model,
        "tare": o.tare,
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "processor": platform.processor() or platform.machine()},
        "mapping": {
            "scale": sim.mapping.scale,
            "force_scale": sim.mapping.force_scale,
            "rotation": sim.mapping.rotation.tolist(),
            "offset_m": sim.mapping.offset_m.tolist(),
        },
        "master": asdict(o.master),
        "hand": asdict(o.hand),
        "gains": {
            "pp": {"stiffness_n_per_m": sim.pp_gains.stiffness_n_per_m, "damping_n_s_per_m": sim.pp_gains.damping_n_s_per_m},
            "fp": {"force_scale": sim.mapping.force_scale, "rendered_stiffness_n_per_m": o.rendered_stiffness_n_per_m},
            "slave_stiffness_n_per_m": sim.cfg.simulator.controller.stiffness_n_per_m,
        },
        "press_force_n": o.press_force_n,
        "schemes": {},
    }
    for scheme in SCHEMES:
        run = sim.run(scheme, duration_s)
        m = run_metrics(run)
        if scheme == "fp":
            m["hold_floor_pct"] = hold_floor_pct(sim, run)
        result["schemes"][scheme] = m
        runs[scheme] = run
        log(f"  {scheme}: {duration_s:g} s simulated in {run.wall_clock_s:.1f} s")
    result["wall_time_s"] = time.monotonic() - t0
    return result, runs


def _fmt(v: Any, spec: str = ".2f") -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    return format(v, spec)


ROWS = [
    ("free-space drag RMS (N at the master)", "free_space_drag_rms_n", ".3f"),
    ("free-space drag max (N)", "free_space_drag_max_n", ".3f"),
    ("contact: felt − true·scale, RMS (N)", "contact_error_rms_n", ".3f"),
    ("contact: RMS error % of true peak", "contact_error_pct_of_peak", ".1f"),
    ("hold: mean felt error % of true", "hold_error_pct", ".1f"),
    ("hold: true push at the slave (N)", "hold_true_slave_n", ".0f"),
    ("true peak at the slave (N)", "true_peak_slave_n", ".0f"),
    ("settling after contact onset (s, ±10 %)", "settle_time_s", ".3f"),
    ("passivity observer min (mJ; ≥ −10 passive)", "passivity_min_energy_mj", ".2f"),
    ("hold: felt force std (N)", "hold_felt_std_n", ".4f"),
    ("max master speed (m/s)", "max_speed_m_s", ".3f"),
    ("motor saturated (fraction of samples)", "saturated_fraction", ".3f"),
    ("stable (passive, bounded, no sustained oscillation)", "stable", ""),
]


def markdown(result: dict[str, Any]) -> str:
    s = result["schemes"]
    g = result["gains"]
    lines = [
        f"{result['robot']}: {result['duration_s']:g} s, seed {result['seed']}, estimator {result['estimator']} (model {result['model']}{', tared' if result['tare'] else ''}); "
        f"scale {result['mapping']['scale']:g}, force scale {result['mapping']['force_scale']:.4g}, "
        f"PP K = {g['pp']['stiffness_n_per_m']:g} N/m, B = {g['pp']['damping_n_s_per_m']:g} N·s/m",
        "",
        "| metric | PP | FP |",
        "|---|---|---|",
    ]
    for label, key, spec in ROWS:
        if key == "passivity_min_energy_mj":
            mj = [round(1e3 * s[k]["passivity_min_energy_j"], 2) + 0.0 for k in ("pp", "fp")]  # + 0.0: no "-0.00"
            lines.append(f"| {label} | {_fmt(mj[0], spec)} | {_fmt(mj[1], spec)} |")
            continue
        lines.append(f"| {label} | {_fmt(s['pp'].get(key), spec)} | {_fmt(s['fp'].get(key), spec)} |")
    fl = s["fp"].get("hold_floor_pct")
    lines.append(f"| hold: model-error floor % (FP's estimator) | – | {_fmt(fl, '.1f')} |")
    return "\n".join(lines) + "\n"


def write_plot(runs: dict[str, TeleopRun], path: Path, joint: int = 1) -> Path:
    """The talk's p. 21: the reaction torque on joint ``joint`` (0-based; 1 = joint 2) felt
    under PP and under FP — Jᵀ of the felt force brought back to the slave — beside the
    environmental torque Jᵀ F_env of the truth; below, the felt force along the wall normal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a0, a1) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    colors = {"pp": "tab:blue", "fp": "tab:red"}
    for scheme, run in runs.items():
        a0.plot(run.t_s, run.tau_react_nm[:, joint], color=colors.get(scheme), lw=1.3, label=f"reaction torque in {scheme.upper()}")
    for scheme, run in runs.items():
        a0.plot(
            run.t_s,
            run.tau_env_true_nm[:, joint],
            color="black",
            lw=1.0,
            ls="-" if scheme == "fp" else ":",
            label=f"environmental torque ({scheme.upper()} run, truth)",
        )
        n_m = np.linalg.norm(run.f_true_m_n, axis=1)
        a1.plot(run.t_s, np.linalg.norm(run.f_felt_n, axis=1), color=colors.get(scheme), lw=1.3, label=f"felt |f| in {scheme.upper()}")
        a1.plot(run.t_s, n_m, color="black", lw=1.0, ls="-" if scheme == "fp" else ":", label=f"force_scale·|F_env| ({scheme.upper()} run)")
    a0.set_ylabel(f"torque on joint {joint + 1} (N·m)")
    a0.set_title("PP vs model-based FP teleoperation (simulated)", fontsize=10)
    a1.set_ylabel("force at the master (N)")
    a1.set_xlabel("time (s)")
    for a in (a0, a1):
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main(
    config: Path, duration_s: float, seed: int, opts: TeleopOptions, json_path: Path | None, plot_path: Path | None, overrides: dict[str, Any] | None = None
) -> int:
    plant = (overrides or {}).get("simulator.plant")
    print(f"proprio teleop: {config.name}, {duration_s:g} s, seed {seed}{f', plant {plant}' if plant else ''}", flush=True)
    result, runs = run_teleop(config, duration_s, seed, opts, overrides, log=lambda s: print(s, flush=True))
    print(markdown(result))
    if json_path is not None:
        json_path.write_text(json.dumps(result, indent=2))
        print(f"wrote {json_path}")
    if plot_path is not None:
        print(f"wrote {write_plot(runs, plot_path)}")
    return 0
