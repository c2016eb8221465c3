"""Contact detection in the accuracy benchmark: delay, false positives, isolation.

The daemon's detector (``estimator.contact``, :func:`proprio.core.build.build_contact_detector`)
runs over each scenario's estimate as the cycle would feed it (valid samples only).  Against
the plant's truth:

- **onset**: the first sample where the true external torque of a joint (or the true tool
  wrench on an axis) reaches that joint's (axis's) contact level, i.e. where a perfect
  estimate would start counting the debounce;
- **delay**: the first contact event at or after the onset, minus the onset (ms): the
  estimator's lag, the debounce and what the estimate's error adds or takes; 0 when the
  estimate already held a level at the onset (``at_level_before_onset``: it read a true
  load still below the levels as above them);
- **false positives**: contact events while the plant has no external load at all (free
  motion; the payload scenario before its grasp); an event under a true load that is still
  below every level is counted apart (``early_events``: a real contact read larger);
- **isolation**: for a contact away from the tool (``Scenario.body_force``), whether the link
  last isolated (each joint entering contact isolates again, so the last saw the most) is
  the link the force is on; a contact whose own joint never feels it beyond the friction
  band is ``isolation_ambiguous`` and left out of the share (no torque can tell it from
  a contact on the link before).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprio.core.build import build_contact_detector
from proprio.core.config.schema import Config
from proprio.estimator.contact import CONTACT, SIGNIFICANT_SHARE, ContactDetector
from proprio.estimator.stage import EstimationStage
from proprio.simulator.offline import ClosedRun, Recording
from proprio.simulator.scenarios import Scenario

SETTLE_S = 0.2  # after a load ends, this long is its tail (12 × the default observer's 1/K)
LEAD_TOLERANCE_S = 0.005  # an event this much before the true onset is the estimate's noise at the edge, not a false alarm


def score_contacts(sc: Scenario, cfg: Config, rec: Recording, run: ClosedRun, stage: EstimationStage) -> dict[str, Any] | None:
    """The detector over one run: ``onset_s`` (None: the truth never reaches a level),
    ``loaded`` (the plant had any external load), ``delay_ms`` (None: no onset, or not
    detected), ``detected``, ``false_positives`` (contact events while the plant had no
    external load at all), ``early_events`` (events under a true load still below every
    level: a real contact, read larger than it is), and for a body contact ``true_link``,
    ``isolated_link`` and ``link_correct``.  None when ``estimator.contact`` is off."""
    if not cfg.estimator.contact.enabled:
        return None
    ct = replace(cfg.estimator.contact, isolate=True)  # offline, the isolation is measured whatever the daemon's default
    det = build_contact_detector(replace(cfg, estimator=replace(cfg.estimator, contact=ct)), stage)
    assert det is not None
    j_thr = det.joints.thresholds[CONTACT]
    a_thr = det.axes.thresholds[CONTACT]
    reached = (np.abs(rec.tau_ext_true) >= j_thr).any(axis=1) | (np.abs(rec.wrench_true) >= a_thr).any(axis=1)
    unloaded: NDArray[np.bool_] = np.asarray(~((np.abs(rec.tau_ext_true) > 1e-9).any(axis=1) | (np.abs(rec.wrench_true) > 1e-9).any(axis=1)), dtype=bool)
    onset_k = int(np.argmax(reached)) if reached.any() else None
    onset_s = float(rec.t_s[onset_k]) if onset_k is not None else None
    rising: list[tuple[int, float]] = []
    fp_signals: dict[str, int] = {}  # the false positives by joint or axis name
    isolation = None
    active_at_onset = False  # the estimate was already at a level when the truth reached one
    valid = run.valid
    for k in range(len(rec.t_s)):
        if not valid[k]:
            continue
        if det.update(float(rec.t_s[k]), rec.q_rad[k], run.tau_ext_est[k], run.wrench_est[k]):
            for ev in det.events:
                if ev.level >= CONTACT and ev.previous == 0:
                    rising.append((k, ev.time_s))
                    if unloaded[k]:
                        fp_signals[ev.name] = fp_signals.get(ev.name, 0) + 1
                if ev.link is not None and not unloaded[k]:
                    isolation = ev.link  # the last: each joint entering contact refines it
            det.events.clear()
        if k == onset_k:
            active_at_onset = det.max_level() >= CONTACT
    false_positives = sum(1 for k, _ in rising if bool(unloaded[k]))
    # free motion: unloaded, and not within SETTLE_S of a load (the estimate decays with the
    # observer's lag after a contact ends: that is the contact's tail, not free motion's error)
    loaded_t = rec.t_s[~unloaded]
    since_load = rec.t_s - loaded_t[np.maximum(np.searchsorted(loaded_t, rec.t_s, side="right") - 1, 0)] if loaded_t.size else np.full(rec.t_s.size, np.inf)
    settled = ~np.isfinite(since_load) | (since_load > SETTLE_S) | (rec.t_s < (loaded_t[0] if loaded_t.size else np.inf))
    free = unloaded & valid & settled
    # the largest |estimate| / level in free motion: levels this many times higher would have
    # raised no false alarm there (above 1: the false positives above)
    peak_share = (
        float(max((np.abs(run.tau_ext_est[free]) / j_thr).max(initial=0.0), (np.abs(run.wrench_est[free]) / a_thr).max(initial=0.0))) if free.any() else None
    )
    loaded_events = [(k, t) for k, t in rising if not unloaded[k]]
    after = [t for _, t in loaded_events if onset_s is not None and t >= onset_s - LEAD_TOLERANCE_S]
    out: dict[str, Any] = {
        "onset_s": onset_s,
        "loaded": bool((~unloaded).any()),
        "detected": active_at_onset or bool(after),
        "delay_ms": 0.0 if active_at_onset else (1e3 * (after[0] - onset_s) if after and onset_s is not None else None),
        "at_level_before_onset": active_at_onset,
        "false_positives": false_positives,
        "early_events": sum(1 for _, t in loaded_events if onset_s is None or t < onset_s - LEAD_TOLERANCE_S),
        "false_positive_signals": fp_signals,
        "free_motion_peak_share": peak_share,
    }
    if sc.body_force is not None:
        out.update({"true_link": sc.body_force.frame, "isolated_link": isolation, "link_correct": isolation == sc.body_force.frame})
        out["isolation_ambiguous"] = _own_joint_unloaded(sc.body_force.frame, cfg, stage, rec.tau_ext_true, det)
    return out


def _own_joint_unloaded(link: str, cfg: Config, stage: EstimationStage, tau_true: NDArray[np.float64], det: ContactDetector) -> bool:
    """Whether the joint that moves ``link`` never feels the true force above the isolator's
    significance (:data:`~proprio.estimator.contact.SIGNIFICANT_SHARE` of its contact level):
    then the same torques come from a force on the link before it, and no estimate can tell
    the two apart (UR5's forearm pushed down near its elbow's axis)."""
    model = stage.robot.model
    if not model.existFrame(link):
        return False
    joint = model.names[model.frames[model.getFrameId(link)].parentJoint]
    if joint not in cfg.joint_names:
        return False  # a closed chain's passive body: judged on the actuated joints only
    i = cfg.joint_names.index(joint)
    return bool(np.abs(tau_true[:, i]).max() < SIGNIFICANT_SHARE * det.joints.thresholds[CONTACT][i])


def summary(per_scenario: list[dict[str, Any]]) -> dict[str, Any]:
    """The benchmark's top-level ``contact_detection`` from scenario scores (every seed and
    condition that ran): the mean and worst delay over the true contacts that reach a level,
    those missed, the true contacts that stay below every level (``below_level``: friction
    hides them; not counted as missed), the false positives (in free motion) summed, and the
    share of body contacts above the levels isolated on the right link."""
    scores = [s for s in per_scenario if s is not None]
    delays = [s["delay_ms"] for s in scores if s["delay_ms"] is not None]
    contacts = [s for s in scores if s["onset_s"] is not None]
    bodies = [s for s in contacts if "link_correct" in s and not s.get("isolation_ambiguous")]
    return {
        "delay_ms": float(np.mean(delays)) if delays else None,
        "delay_ms_worst": float(max(delays)) if delays else None,
        "contacts": len(contacts),
        "missed": sum(1 for s in contacts if not s["detected"]),
        "below_level": sum(1 for s in scores if s["loaded"] and s["onset_s"] is None),
        "false_positives": int(sum(s["false_positives"] for s in scores)),
        "early_events": int(sum(s["early_events"] for s in scores)),
        "free_motion_peak_share": max((s["free_motion_peak_share"] for s in scores if s["free_motion_peak_share"] is not None), default=None),
        "body_contacts": len(bodies),
        "body_contacts_ambiguous": sum(1 for s in contacts if s.get("isolation_ambiguous")),
        "isolation_correct_pct": 100.0 * sum(1 for s in bodies if s["link_correct"]) / len(bodies) if bodies else None,
        "lead_tolerance_ms": 1e3 * LEAD_TOLERANCE_S,
    }
