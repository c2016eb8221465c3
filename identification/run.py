"""``proprio identify``: excitation → data → base parameters → weighted LS → validation → parameter file.

Two ways in:

* ``--simulate``: designs an excitation trajectory for the configured arm, plays
  it (and a held-out one, and friction sweeps) on the offline simulator, and
  compares the result with the simulator's truth;
* ``--data FILE...`` (+ ``--validate FILE...``): recorded data — MCAP from the
  recorder, python-can logs, or CSV (columns in :mod:`identification.data`).

Writes into ``--out DIR``: ``parameters.yaml`` (for ``robot.parameters``),
``identification.json`` (everything measured), ``identification.md`` (the tables),
``validation.png``, and for simulated runs ``excitation.json`` and the data as CSV.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from proprio.core import params
from proprio.core.build import build_friction, build_plant_robot, build_robot
from proprio.core.config.schema import Config
from proprio.identification import data as iddata
from proprio.identification.base import BaseParameters, base_parameters
from proprio.identification.excitation import Limits, design
from proprio.identification.model import IdentificationModel, model_for
from proprio.identification.solve import DEFAULT_MIN_SPEED_RAD_S, Identified, prior_decided, solve, validation

Say = Callable[[str], None]


def true_theta(cfg: Config, idm: IdentificationModel) -> NDArray[np.float64]:
    """The simulator's θ: URDF inertias, config armature, the plant's Coulomb and viscous friction."""
    theta = idm.theta_of(build_plant_robot(cfg), build_friction(cfg))
    fcs, fvs = idm.coulomb(theta), idm.viscous(theta)  # views
    for i, j in enumerate(cfg.joints):
        pf = cfg.simulator.friction.get(j.name)
        fcs[i], fvs[i] = (pf.coulomb_nm, pf.viscous_nm_s_per_rad) if pf is not None else (j.friction.coulomb_nm, j.friction.viscous_nm_s_per_rad)
    return theta


def load_data(paths: Sequence[Path], cfg: Config) -> iddata.JointData:
    parts = []
    for p in paths:
        suf = p.suffix.lower()
        if p.is_dir() or suf == ".mcap":  # the raw frames on the sensor clock if recorded, else /joint_state
            parts.append(iddata.from_mcap_frames([p], cfg) or iddata.from_mcap([p], cfg.joint_names))
        elif suf == ".csv":
            parts.append(iddata.from_csv(p, cfg.joint_names))
        else:
            import can

            with can.LogReader(str(p)) as reader:
                parts.append(iddata.from_frames(reader, cfg, str(p)))
    if len(parts) == 1:
        return parts[0]
    raise ValueError("give one file per --data/--validate (concatenating separate recordings would differentiate across their joins)")


def _table(cfg: Config, ident: Identified, val: dict[str, Any]) -> str:
    lines = [
        f"| joint | validation RMS (N·m), moving ≥ {val['min_speed_rad_s']:g} rad/s | % of torque range | all samples, % of range | torque range (N·m) | torque offset τ0 (N·m) | rows used | body consistent |",
        "|---|---|---|---|---|---|---|---|",
    ]
    plaus = {p["joint"]: p for p in ident.plausibility}
    for i, j in enumerate(cfg.joints):
        p = plaus[j.name]
        lines.append(
            f"| {j.name} | {val['rms_nm'][i]:.2f} | {val['rms_pct_of_range'][i]:.2f} | {val['rms_all_pct_of_range'][i]:.2f} | {val['range_nm'][i]:.1f} | {p['torque_offset_nm']:.3g} | {100 * ident.kept_fraction[i]:.0f} % | {'yes' if p['ok'] else '; '.join(p['problems'])} |"
        )
    passive = [p for p in ident.plausibility if p["joint"] not in cfg.joint_names]
    if passive:
        lines.append("")
        lines.append(
            "Passive bodies of the spanning tree: " + "; ".join(f"{p['joint']}: {'plausible' if p['ok'] else ', '.join(p['problems'])}" for p in passive)
        )
    return "\n".join(lines)


def _plot(path: Path, cfg: Config, val: dict[str, Any]) -> None:
    from matplotlib.figure import Figure

    n = len(cfg.joints)
    fig = Figure(figsize=(10, 1.8 * n + 1), constrained_layout=True)
    axes = fig.subplots(n, 1, sharex=True)
    t = val["t_s"] - val["t_s"][0]
    for i, ax in enumerate(np.atleast_1d(axes)):
        ax.plot(t, val["measured"][:, i], lw=1.0, label="measured τm")
        ax.plot(t, val["predicted"][:, i], lw=1.0, ls="--", label="predicted (identified model)")
        ax.set_ylabel(f"{cfg.joints[i].name}\nN·m", fontsize=8)
        slow = np.abs(val["dq"][:, i]) < val["min_speed_rad_s"]
        ax.fill_between(
            t,
            0,
            1,
            where=slow,
            transform=ax.get_xaxis_transform(),
            color="0.85",
            lw=0,
            label=f"|q̇| < {val['min_speed_rad_s']:g} rad/s (not fitted)" if i == 0 else None,
        )
        ax.set_title(
            f"RMS {val['rms_nm'][i]:.2f} N·m = {val['rms_pct_of_range'][i]:.1f} % of range moving, {val['rms_all_pct_of_range'][i]:.1f} % all samples",
            fontsize=8,
            loc="right",
        )
        if i == 0:
            ax.legend(fontsize=8, loc="upper left")
    np.atleast_1d(axes)[-1].set_xlabel("time (s), held-out trajectory")
    fig.suptitle("proprio identify: joint torque prediction on held-out data")
    fig.savefig(path, dpi=100)


def finish(
    cfg: Config,
    idm: IdentificationModel,
    base: BaseParameters,
    ident: Identified,
    val: dict[str, Any],
    out: Path,
    sources: list[str],
    extra: dict[str, Any],
    say: Say,
) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {
        "robot": cfg.robot.name,
        "sources": sources,
        "samples": ident.samples,
        "base_parameters": base.r,
        "full_parameters": idm.p,
        "condition_number": ident.condition,
        "residual_rms_nm": ident.residual_rms_nm.tolist(),
        "validation": {
            k: v
            for k, v in val.items()
            if k in ("min_speed_rad_s", "kept_fraction", "rms_nm", "range_nm", "rms_pct_of_range", "rms_all_nm", "rms_all_pct_of_range")
        },
        "kept_fraction": ident.kept_fraction.tolist(),
        "plausible": ident.plausible,
        "plausibility": ident.plausibility,
        "consistency": ident.consistency,
        "plausible_without_constraints": all(p["ok"] for p in ident.plausibility_nearest),
        # full parameters the data cannot fix: their values (or their split) come from the prior
        "prior_decided": prior_decided(idm, ident.seen),
        "beta": {"names": list(base.names), "values": ident.beta.tolist(), "std": ident.beta_std.tolist()},
        **extra,
    }
    params.write(
        out / "parameters.yaml",
        cfg.robot.name,
        cfg.robot.urdf,
        idm,
        ident.theta,
        {k: report[k] for k in ("sources", "samples", "base_parameters", "condition_number", "validation", "plausible")},
    )
    (out / "identification.json").write_text(json.dumps(report, indent=2, default=float))
    table = _table(cfg, ident, val)
    md = [
        f"# proprio identify: {cfg.robot.name}",
        "",
        f"{base.r} base parameters of {idm.p}; weighted LS over {ident.samples} samples; condition number {ident.condition:.1f} (column-normalized); rows of joints slower than {val['min_speed_rad_s']:g} rad/s left out (sticking)",
        "",
        f"Full parameters (parameters.yaml) physically consistent by construction (convex fit of β and the prior, {100 * ident.consistency['prior_rel_std']:g} % relative standard deviation, among real rigid bodies), reproducing β within {ident.consistency['beta_error_sigma_rms']:.2f} σ RMS, {ident.consistency['beta_error_sigma_max']:.2f} σ max; the unconstrained set nearest the prior is {'also' if all(p['ok'] for p in ident.plausibility_nearest) else 'not'} physical.",
        "",
        f"From the prior (in no base parameter): {', '.join(report['prior_decided']['unobserved']) or 'none'}; split by the prior (in base parameters only as sums with others): {len(report['prior_decided']['in_combinations'])} parameters (identification.json).",
        "",
        "Masses (kg), identified (prior): " + ", ".join(f"{p['joint']} {p['mass_kg']:.3g} ({p['prior_mass_kg']:.3g})" for p in ident.plausibility),
        "",
        table,
    ]
    if "beta_vs_truth" in extra:
        bt = extra["beta_vs_truth"]
        md += [
            "",
            f"Base parameters vs the simulator's truth (|β| > 5 % of the largest): median error {bt['median_rel_error_pct']:.2f} %, max {bt['max_rel_error_pct']:.2f} % (identified β); parameter file {bt['parameter_file_median_rel_error_pct']:.2f} %, max {bt['parameter_file_max_rel_error_pct']:.2f} %.",
        ]
    (out / "identification.md").write_text("\n".join(md) + "\n")
    _plot(out / "validation.png", cfg, val)
    c = ident.consistency
    say(
        f"{base.r} base parameters, condition number {ident.condition:.1f}, {ident.samples} samples; full parameters physically consistent: {'yes' if ident.plausible else 'no (see identification.json)'}, reproducing β within {c['beta_error_sigma_rms']:.2f} σ RMS ({c['beta_error_sigma_max']:.2f} σ max)"
    )
    for line in table.splitlines():
        say(line)
    say(f"wrote {out / 'parameters.yaml'} (set robot.parameters to it), identification.json, identification.md, validation.png")
    return report


def identify_simulated(
    cfg: Config,
    out: Path,
    periods: float,
    harmonics: int,
    f0_hz: float,
    seed: int,
    sweeps: bool,
    say: Say,
    accel_rad_s2: float = 2.0,
    min_speed_rad_s: float = DEFAULT_MIN_SPEED_RAD_S,
) -> dict[str, Any]:
    from proprio.identification.simulate import excitation_run, fit_sweeps, sweep_runs

    idm = model_for(cfg)
    base = base_parameters(idm)
    lim = Limits.of(idm, accel_rad_s2=accel_rad_s2)
    tr, cond = design(idm, base, lim, harmonics=harmonics, f0_hz=f0_hz, seed=seed)
    held, _ = design(idm, base, lim, harmonics=harmonics, f0_hz=f0_hz, seed=seed + 1000)
    say(
        f"excitation: {harmonics} harmonics at {f0_hz:g} Hz ({tr.period_s:g} s period), regressor condition number {cond:.1f}; playing {periods:g} period(s) and a held-out trajectory on the simulator"
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / "excitation.json").write_text(json.dumps({"identification": tr.to_dict(), "validation": held.to_dict()}, indent=2))
    d = excitation_run(cfg, tr, periods, seed=seed)
    v = excitation_run(cfg, held, 1.0, seed=seed + 1)
    iddata.write_csv(out / "excitation.csv", d, cfg.joint_names)
    iddata.write_csv(out / "validation.csv", v, cfg.joint_names)
    prior = idm.theta_of(build_robot(cfg), build_friction(cfg))
    ident = solve(idm, base, iddata.prepare(d, smooth_velocity_rad_s=1.0 / idm.inv_vs), prior, min_speed_rad_s)
    val = validation(idm, base, base.project(ident.theta), iddata.prepare(v, smooth_velocity_rad_s=1.0 / idm.inv_vs), min_speed_rad_s)
    truth = true_theta(cfg, idm)
    bt = base.project(truth)
    big = np.abs(bt) > 0.05 * np.abs(bt).max()
    rel = np.abs(ident.beta - bt) / np.maximum(np.abs(bt), 1e-12)
    rel_file = np.abs(base.project(ident.theta) - bt) / np.maximum(np.abs(bt), 1e-12)
    extra: dict[str, Any] = {
        "excitation": {"harmonics": harmonics, "f0_hz": f0_hz, "periods": periods, "accel_limit_rad_s2": accel_rad_s2, "design_condition_number": cond},
        "beta_vs_truth": {
            "true": bt.tolist(),
            "significant": big.tolist(),
            "median_rel_error_pct": float(100 * np.median(rel[big])),
            "max_rel_error_pct": float(100 * rel[big].max()),
            "parameter_file_median_rel_error_pct": float(100 * np.median(rel_file[big])),
            "parameter_file_max_rel_error_pct": float(100 * rel_file[big].max()),
        },
    }
    if sweeps:
        say("friction sweeps: each joint at constant speeds, forth and back")
        fc, fv, pts = fit_sweeps(sweep_runs(cfg, lim, seed=seed), [j.friction.smooth_velocity_rad_s for j in cfg.joints])
        t_fc, t_fv, i_fc, i_fv = idm.coulomb(truth), idm.viscous(truth), idm.coulomb(ident.theta), idm.viscous(ident.theta)
        extra["friction_sweeps"] = {
            "coulomb_nm": fc.tolist(),
            "viscous_nm_s_per_rad": fv.tolist(),
            "points": pts,
            "true_coulomb_nm": t_fc.tolist(),
            "true_viscous_nm_s_per_rad": t_fv.tolist(),
        }
        for i, j in enumerate(cfg.joints):
            say(f"  {j.name}: sweeps Fc {fc[i]:.2f} N·m, Fv {fv[i]:.2f} N·m·s/rad; LS Fc {i_fc[i]:.2f}, Fv {i_fv[i]:.2f}; plant {t_fc[i]:.2f}, {t_fv[i]:.2f}")
    say(
        f"base parameters vs the simulator's truth: median {extra['beta_vs_truth']['median_rel_error_pct']:.2f} %, max {extra['beta_vs_truth']['max_rel_error_pct']:.2f} % (the {int(big.sum())} significant ones)"
    )
    return finish(cfg, idm, base, ident, val, out, [d.source, v.source], extra, say)


def identify_recorded(
    cfg: Config,
    data_paths: Sequence[Path],
    validate_paths: Sequence[Path],
    out: Path,
    say: Say,
    sweep_paths: Sequence[Path] = (),
    min_speed_rad_s: float = DEFAULT_MIN_SPEED_RAD_S,
) -> dict[str, Any]:
    idm = model_for(cfg)
    base = base_parameters(idm)
    d = load_data(data_paths, cfg)
    v = load_data(validate_paths, cfg) if validate_paths else None
    prep = iddata.prepare_segments(d, smooth_velocity_rad_s=1.0 / idm.inv_vs)
    if v is None:  # hold out the last quarter
        k = int(0.75 * len(prep.q))
        c = prep.coulomb
        fit = iddata.Prepared(prep.q[:k], prep.dq[:k], prep.ddq[:k], prep.tau[:k], prep.t_s[:k], None if c is None else c[:k])
        held = iddata.Prepared(prep.q[k:], prep.dq[k:], prep.ddq[k:], prep.tau[k:], prep.t_s[k:], None if c is None else c[k:])
        say("no --validate data: the last quarter of the data is held out for validation")
    else:
        fit, held = prep, iddata.prepare_segments(v, smooth_velocity_rad_s=1.0 / idm.inv_vs)
    prior = idm.theta_of(build_robot(cfg), build_friction(cfg))
    ident = solve(idm, base, fit, prior, min_speed_rad_s)
    val = validation(idm, base, base.project(ident.theta), held, min_speed_rad_s)
    extra: dict[str, Any] = {}
    if sweep_paths:
        from proprio.identification.simulate import detect_sweeps, fit_sweeps

        runs = detect_sweeps(load_data(sweep_paths, cfg))
        if not runs:
            raise ValueError(f"{[str(p) for p in sweep_paths]}: no constant-velocity sweep found (one joint moving steadily, the others at rest)")
        fc, fv, pts = fit_sweeps(runs, [j.friction.smooth_velocity_rad_s for j in cfg.joints])
        found = [r[1][0].joint for r in runs]
        extra["friction_sweeps"] = {
            "joints": [cfg.joints[j].name for j in found],
            "coulomb_nm": [float(fc[i]) for i in range(len(found))],
            "viscous_nm_s_per_rad": [float(fv[i]) for i in range(len(found))],
            "points": pts,
        }
        i_fc, i_fv = idm.coulomb(ident.theta), idm.viscous(ident.theta)
        for i, j in enumerate(found):
            say(
                f"  {cfg.joints[j].name}: sweeps Fc {fc[i]:.2f} N·m, Fv {fv[i]:.2f} N·m·s/rad ({len(cast(list[float], pts[i]['velocity_rad_s']))} speeds); LS Fc {i_fc[j]:.2f}, Fv {i_fv[j]:.2f}"
            )
    return finish(cfg, idm, base, ident, val, out, [str(p) for p in [*data_paths, *validate_paths, *sweep_paths]], extra, say)
