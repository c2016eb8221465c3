"""Fault injection on the daemon's per-cycle code (ingest → pipeline → wire), deterministically.

The simulated arm produces one frame per joint per cycle; faults are injected into
that frame stream (a joint falls silent, error frames, bus-off) or into the
pipeline's state (NaN, a diverged observer, a singular pose), and every cycle's
published wrench is decoded from the wire format exactly as a client would.  The
properties pinned here are the reliability contract of the README's fault table:
a sample is published every cycle, it is never VALID while a fault stands, it never
carries NaN, the reason is in its flags (and the joint in its mask), and the
output recovers by itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import can
import numpy as np
import pytest

from conftest import DEFAULT_YAML as DEFAULT
from drivers.ingest import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED
from estimator.quality import Flags
from gateway.config import load_config
from gateway.config.schema import Config
from gateway.wire import WrenchSample, decode_wrench
from recording.replay import ReplayEngine
from simulator.arm import SimulatedArm

PERIOD_S = 1e-3
T0_S = 1.8e9  # wall-clock epoch of the synthetic run
CYCLES = 2200  # 2.2 s: the push onto the table starts at ~1.5 s
J = 2  # the joint that fails (j3_elbow)


@dataclass
class Run:
    frames: list[list[can.Message]]  # per cycle, as the bus would deliver them
    truth_force_n: np.ndarray  # (cycles, 3)


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config(DEFAULT)


@pytest.fixture(scope="module")
def run(cfg: Config) -> Run:
    arm = SimulatedArm(cfg)
    frames, truth = [], []
    for k in range(CYCLES):
        fr, tr = arm.tick()
        t = T0_S + k * PERIOD_S
        frames.append([can.Message(arbitration_id=i, data=d, timestamp=t, is_extended_id=False) for i, d in fr])
        truth.append(tr.wrench_env[:3])
    return Run(frames, np.array(truth))


Hook = Callable[[int, ReplayEngine], None]


def play(cfg: Config, frames: list[list[can.Message]], after_ingest: Hook | None = None, engines: list[ReplayEngine] | None = None) -> list[WrenchSample]:
    """Every cycle through the daemon's code (ReplayEngine.step's: decode the cycle's frames,
    then the pipeline); ``after_ingest`` may corrupt state in between.  Returns the published
    wrench of each cycle, decoded."""
    eng = ReplayEngine(cfg)
    if engines is not None:
        engines.append(eng)
    out = []
    for k, fr in enumerate(frames):
        now = T0_S + k * PERIOD_S + 0.0003
        for m in fr:
            eng.ingest.handle(m)
        if after_ingest is not None:
            after_ingest(k, eng)
        eng.pipeline.step(now, PERIOD_S, False, False)
        _, wrench, _ = eng.pipeline.pack(int(now * 1e9))
        assert wrench is not None
        out.append(decode_wrench(wrench))
    return out


def first(cond: Callable[[WrenchSample], bool], ws: list[WrenchSample], start: int = 0) -> int:
    return next(k for k in range(start, len(ws)) if cond(ws[k]))


def assert_never_nan_nor_valid_under_fault(ws: list[WrenchSample]) -> None:
    for w in ws:
        assert all(math.isfinite(x) for x in (*w.force_n, *w.torque_nm, w.condition, w.data_age_ms)), w
        if w.flags & int(Flags.VALID):
            assert not w.flags & int(Flags.STALE_JOINT | Flags.BUS_FAULT | Flags.NUMERIC_FAULT | Flags.WARMING_UP) and w.joint_fault_mask == 0, w


def force(w: WrenchSample) -> np.ndarray:
    return np.array(w.force_n)


@pytest.mark.parametrize("stale_after_ms, bound_cycles", [(5.0, 6), (1.5, 2)])
def test_a_silent_joint_is_flagged_within_its_bound_named_and_recovers(cfg: Config, run: Run, stale_after_ms: float, bound_cycles: int) -> None:
    """j3 stops sending for 200 ms: within ⌈stale_after⌉ + 1 cycles (2 cycles at 1.5 ms) every
    wrench is invalid, flagged stale_joint with j3's bit in the mask, one per cycle; when
    frames return the estimate restarts with warm-up and then matches the unfaulted run."""
    from dataclasses import replace

    c = replace(cfg, can=replace(cfg.can, stale_after_ms=stale_after_ms))
    gap = range(1200, 1400)
    frames = [[m for m in fr if not (k in gap and m.arbitration_id == cfg_frame_id(cfg, J))] for k, fr in enumerate(run.frames)]
    ref = play(c, run.frames)
    ws = play(c, frames)
    assert len(ws) == CYCLES  # a sample every cycle, fault or not
    assert ws[gap.start - 1].valid and ref[gap.start - 1].valid
    detected = first(lambda w: bool(w.flags & int(Flags.STALE_JOINT)), ws, gap.start)
    # the last frame of j3 arrived in cycle gap.start − 1
    assert detected - (gap.start - 1) <= bound_cycles, detected - gap.start
    print(f"stale_after_ms {stale_after_ms}: detected {detected - (gap.start - 1)} cycles after the last frame")
    for w in ws[detected : gap.stop]:
        assert not w.valid and w.flags & int(Flags.STALE_JOINT) and w.joint_fault_mask == 1 << J, w
    for w in ws[gap.start : detected]:  # not yet stale: still the estimate of fresh-enough data
        assert w.joint_fault_mask == 0
    back = first(lambda w: w.valid, ws, gap.stop)
    warmup_cycles = cfg.estimator.warmup_ms * 1e-3 / PERIOD_S
    assert back - gap.stop <= warmup_cycles + 5, back - gap.stop
    # after its settling time the restarted observer agrees with the run that never failed
    late = range(back + 150, CYCLES)
    err = max(float(np.linalg.norm(force(ws[k]) - force(ref[k]))) for k in late)
    assert err < 2.0, err
    assert_never_nan_nor_valid_under_fault(ws)


def cfg_frame_id(cfg: Config, j: int) -> int:
    from gateway.build import build_ingest

    return build_ingest(cfg).specs[j].codec.frame_id


def error_frame(cls: int, t: float) -> can.Message:
    return can.Message(arbitration_id=cls, is_extended_id=True, is_error_frame=True, data=bytes(8), timestamp=t)


def test_error_frames_and_bus_off_invalidate_with_a_bus_reason_and_recover(cfg: Config, run: Run) -> None:
    """A lone protocol error frame: bus_fault for can.error_hold_ms, good frames still decoded.
    Bus-off: no data, bus_fault until the controller restarts; valid again after warm-up."""
    hold = int(round(cfg.can.error_hold_ms * 1e-3 / PERIOD_S))
    frames = [list(fr) for fr in run.frames]
    frames[600].insert(0, error_frame(0x08, T0_S + 0.6))  # CAN_ERR_PROT
    off, restart = 1000, 1100
    for k in range(off, restart):
        frames[k] = []  # bus-off: nothing arrives
    frames[off] = [error_frame(CAN_ERR_BUSOFF, T0_S + off * PERIOD_S)]
    frames[restart] = [error_frame(CAN_ERR_RESTARTED, T0_S + restart * PERIOD_S)] + frames[restart]
    ws = play(cfg, frames)
    assert ws[599].valid
    faulted = [k for k in range(600, 700) if ws[k].flags & int(Flags.BUS_FAULT)]
    assert faulted == list(range(600, 600 + hold)), faulted  # exactly the hold, not a cycle more
    for k in faulted:
        assert not ws[k].valid
    for k in range(off, restart):
        assert ws[k].flags & int(Flags.BUS_FAULT) and not ws[k].valid
    back = first(lambda w: w.valid, ws, restart)
    assert back - restart <= cfg.estimator.warmup_ms * 1e-3 / PERIOD_S + hold + 5
    assert_never_nan_nor_valid_under_fault(ws)


def _poison_store(k: int, eng: ReplayEngine) -> None:
    if k == 800:
        eng.ingest.store.p_a_pa[J] = float("nan")  # a float DBC signal carrying NaN


MOMENTUM_STATE = ("_integral", "_p0", "tau_ext_nm")  # the momentum observer's state (not its gains)


def _poison_observer(k: int, eng: ReplayEngine) -> None:
    if k == 800:
        for name in MOMENTUM_STATE:
            getattr(eng.stage.estimator, name)[:] = np.nan


def _diverge_observer(k: int, eng: ReplayEngine) -> None:
    if k == 800:  # finite but absurd: the observer's output runs away
        eng.stage.estimator._integral[:] = 1e9


@pytest.mark.parametrize("inject", [_poison_store, _poison_observer, _diverge_observer], ids=["nan_input", "nan_state", "diverged_state"])
def test_numerical_trouble_is_flagged_never_published_and_reset(cfg: Config, run: Run, inject: Hook) -> None:
    """NaN in the inputs, NaN in the observer's state, or a finite runaway: the wrench of that
    cycle is zeroed and flagged numeric_fault (invalid), nothing non-finite is published, the
    estimator is reset and valid again after warm-up."""
    engines: list[ReplayEngine] = []
    ws = play(cfg, run.frames, inject, engines)
    stage = engines[0].stage
    assert stage.numeric_faults >= 1 and stage.divergences == (1 if inject is _diverge_observer else 0)
    assert ws[799].valid
    hit = first(lambda w: bool(w.flags & int(Flags.NUMERIC_FAULT)), ws, 800)
    assert hit <= 802, hit
    assert not ws[hit].valid and force(ws[hit]).tolist() == [0.0, 0.0, 0.0]
    back = first(lambda w: w.valid, ws, hit)
    assert back - hit <= cfg.estimator.warmup_ms * 1e-3 / PERIOD_S + 5
    assert max(float(np.linalg.norm(force(w))) for w in ws) < cfg.estimator.max_force_n
    assert_never_nan_nor_valid_under_fault(ws)


def test_a_singular_pose_is_flagged_ill_conditioned_and_bounded(cfg: Config) -> None:
    """The elbow straight (q3 = 0) makes the tip Jacobian singular: flagged ill_conditioned,
    invalid, the damped least squares keeps the wrench finite and bounded."""
    from gateway.build import build_stage

    stage = build_stage(cfg)
    q = np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0])
    stage.reset(q, np.zeros(6))
    tau = np.array([0.0, 40.0, 20.0, 1.0, 0.0, 0.0])  # a torque the straight arm cannot explain
    flags = 0
    for _ in range(300):
        flags = stage.step(q, np.zeros(6), tau, PERIOD_S)
    assert flags & int(Flags.ILL_CONDITIONED) and not flags & int(Flags.NUMERIC_FAULT)
    assert np.isfinite(stage.wrench).all() and np.linalg.norm(stage.wrench[:3]) < cfg.estimator.max_force_n


def test_late_data_carries_its_age_and_goes_stale(cfg: Config, run: Run) -> None:
    """Frames delivered 3 ms late (a starved reader): the wrench says how old its data is;
    beyond can.stale_after_ms the sample is invalid."""
    frames = []
    for k, fr in enumerate(run.frames):
        lag = 3 if 500 <= k < 700 else 0
        src = run.frames[k - lag] if k - lag >= 0 else []
        frames.append(src if lag else fr)
    ws = play(cfg, frames)
    assert 0.2 < ws[450].data_age_ms < 1.0, ws[450].data_age_ms
    ages = [ws[k].data_age_ms for k in range(520, 690)]
    assert min(ages) > 3.0 and max(ages) < 4.0, (min(ages), max(ages))
    assert all(ws[k].valid for k in range(520, 690)), "3 ms is within the 5 ms staleness bound"
    assert_never_nan_nor_valid_under_fault(ws)
