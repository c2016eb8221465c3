"""Figures of one teleoperation run, all against the simulator's ground truth.

Windows (from the operator's script and the truth's contact flag):

- free space: from the end of the rest (the first move) to the first contact;
- contact: every sample in contact from the onset to the end of the hold;
- hold: the second half of the hold phase (steady push).

``f_true_m_n`` = force_scale · Rᵀ · F_env,true is the ideal felt force (perfect
transparency); the felt force is what the master's motors rendered.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprio.teleop.loop import TeleopRun

SETTLE_BAND = 0.10  # ± of the hold's mean felt force
PASSIVITY_TOLERANCE_J = 0.01  # energy the teleoperator may give back before it counts as active
OSCILLATION_FRACTION = 0.10  # hold std of the felt force, as a fraction of its mean, above which the loop is oscillating


def _rms(x: NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def settle_time_s(t: NDArray[np.float64], f: NDArray[np.float64], onset_s: float, end_s: float, final: float, band: float = SETTLE_BAND) -> float | None:
    """Time after ``onset_s`` from which |f| stays within ±band·final of ``final`` until ``end_s``."""
    w = (t >= onset_s) & (t < end_s)
    if not w.any() or final <= 0.0:
        return None
    outside = np.abs(f[w] - final) > band * final
    if not outside.any():
        return 0.0
    last = int(np.nonzero(outside)[0][-1])
    if last == int(w.sum()) - 1:
        return None  # never settled
    return float(t[w][last + 1] - onset_s)


def run_metrics(run: TeleopRun) -> dict[str, Any]:
    t, ph = run.t_s, run.phases
    felt = np.linalg.norm(run.f_felt_n, axis=1)
    true = np.linalg.norm(run.f_true_m_n, axis=1)
    err = np.linalg.norm(run.f_felt_n - run.f_true_m_n, axis=1)
    contact_idx = np.nonzero(run.in_contact & (t < ph.hold_s))[0]
    onset = float(t[contact_idx[0]]) if contact_idx.size else None
    free = (t >= ph.rest_s) & ~run.in_contact & (t < (onset if onset is not None else ph.approach_s))
    out: dict[str, Any] = {
        "scheme": run.scheme,
        "free_space_drag_rms_n": _rms(felt[free]),
        "free_space_drag_max_n": float(felt[free].max()) if free.any() else None,
        "contact_onset_s": onset,
        "contact_error_rms_n": None,
        "contact_error_pct_of_peak": None,
        "true_peak_felt_n": None,
        "true_peak_slave_n": None,
        "hold_true_slave_n": None,
        "hold_felt_n": None,
        "hold_error_pct": None,
        "settle_time_s": None,
        "max_speed_m_s": float(np.linalg.norm(run.v_m, axis=1).max()),
        "max_felt_n": float(felt.max()),
        "saturated_fraction": float(np.mean(np.any(np.abs(run.f_cmd_n) > np.abs(run.f_felt_n) + 1e-12, axis=1))),
        "passivity_min_energy_j": float(run.energy_in_j.min()),
        "hold_felt_std_n": None,
        "finite": bool(np.isfinite(run.f_felt_n).all() and np.isfinite(run.x_m).all()),
        "stable": False,
        "wall_clock_s": run.wall_clock_s,
    }
    hold = (t >= 0.5 * (ph.press_s + ph.hold_s)) & (t < ph.hold_s)
    if contact_idx.size:
        c = np.zeros_like(run.in_contact)
        c[contact_idx] = True
        peak = float(true[c].max())
        out["contact_error_rms_n"] = _rms(err[c])
        out["true_peak_felt_n"] = peak
        out["true_peak_slave_n"] = peak / run.force_scale
        out["contact_error_pct_of_peak"] = 100.0 * out["contact_error_rms_n"] / peak
    if hold.any():
        mean_true = run.f_true_m_n[hold].mean(axis=0)
        mean_felt = run.f_felt_n[hold].mean(axis=0)
        ref = float(np.linalg.norm(mean_true))
        out["hold_true_slave_n"] = ref / run.force_scale
        out["hold_felt_n"] = float(np.linalg.norm(mean_felt))
        out["hold_felt_std_n"] = float(np.std(felt[hold]))
        if ref > 0.0:
            out["hold_error_pct"] = 100.0 * float(np.linalg.norm(mean_felt - mean_true)) / ref
        if onset is not None:
            out["settle_time_s"] = settle_time_s(t, felt, onset, ph.hold_s, float(np.mean(felt[hold])))
    osc_ok = out["hold_felt_std_n"] is None or out["hold_felt_std_n"] <= OSCILLATION_FRACTION * max(out["hold_felt_n"] or 0.0, 1e-9)
    out["stable"] = bool(out["finite"] and out["passivity_min_energy_j"] >= -PASSIVITY_TOLERANCE_J and osc_ok)
    return out
