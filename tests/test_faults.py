"""Fault injection on the daemon's per-cycle code (ingest → pipeline → wire), deterministically.

The simulated arm produces one frame per joint per cycle; faults are injected into
that frame stream (a joint falls silent, error frames, bus-off) or into the
pipeline's state (NaN, a diverged observer, a singular pose), and every cycle's
published wrench is decoded from the wire format exactly as a client would.  The
properties pinned here are the reliability contract of the README's fault table:
a sample is published every cycle, it is never VALID while a fault stands, it never
carries NaN, the reason is in its flags (and the joint in its mask), and the
output recovers by itself.

Every test runs twice: on the compiled kernels and ingest (as the daemon runs where they are
built) and on the Python reference implementations, each engine checked to be the one asked.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import can
import numpy as np
import pytest

from conftest import DEFAULT_YAML as DEFAULT
from proprio.core.config import load_config
from proprio.core.config.schema import Config
from proprio.core.wire import WrenchSample, decode_wrench
from proprio.drivers import kernel as ingest_kernel
from proprio.drivers.ingest import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED
from proprio.estimator import kernels
from proprio.estimator.quality import Flags
from proprio.recording.replay import ReplayEngine
from proprio.simulator.arm import SimulatedArm

PERIOD_S = 1e-3
T0_S = 1.8e9  # wall-clock epoch of the synthetic run
CYCLES = 2200  # 2.2 s: the push onto the table starts at ~1.5 s
J = 2  # the joint that fails (j3_elbow)


# per part, whether the engines of the running test must be compiled (False: the Python reference)
EXPECT_COMPILED: dict[str, bool] = {}
PARTS = ("ingest", "joint_state", "observer", "wrench_map")


@pytest.fixture(autouse=True, params=["compiled", "python"])
def implementation(request: pytest.FixtureRequest) -> Iterator[str]:
    """The compiled kernels (and the compiled ingest where it is usable), or, inside
    kernels.reference() and kernel.reference(), the Python reference implementations of all."""
    if request.param == "compiled":
        if not kernels.enabled():
            pytest.skip(f"the compiled kernels are not usable here: {kernels.REASON}")
        EXPECT_COMPILED.update(dict.fromkeys(PARTS, True), ingest=ingest_kernel.kernel_module is not None and not ingest_kernel.kernels_disabled())
        yield request.param
    else:
        EXPECT_COMPILED.update(dict.fromkeys(PARTS, False))
        with kernels.reference(), ingest_kernel.reference():
            yield request.param
    EXPECT_COMPILED.clear()


def assert_implementation(**compiled: bool) -> None:
    """What the objects report about their kernels (``part=obj.compiled``) is what the test asked for."""
    assert EXPECT_COMPILED, "the implementation fixture did not run"
    assert compiled == {k: EXPECT_COMPILED[k] for k in compiled}, compiled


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
    assert_implementation(
        ingest=eng.ingest.compiled, joint_state=eng.builder.compiled, observer=eng.stage.estimator.compiled, wrench_map=eng.stage.wrench_map.compiled
    )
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
    fid = cfg_frame_id(cfg, J)
    frames = [[m for m in fr if not (k in gap and m.arbitration_id == fid)] for k, fr in enumerate(run.frames)]
    ref = play(c, run.frames)
    engines: list[ReplayEngine] = []
    ws = play(c, frames, engines=engines)
    assert len(ws) == CYCLES  # a sample every cycle, fault or not
    # the status's accounting: every invalid sample counted, by reason; one stale episode, one restart
    counts = engines[0].pipeline.counts.as_dict()
    assert counts["samples"] == CYCLES and counts["invalid"] == sum(not w.valid for w in ws), counts
    assert counts["invalid_by_reason"]["stale_joint"] == sum(bool(w.flags & int(Flags.STALE_JOINT)) for w in ws), counts
    assert counts["invalid_by_reason"]["warming_up"] == sum(bool(w.flags & int(Flags.WARMING_UP)) for w in ws), counts
    assert counts["stale_episodes"] == 1 and counts["estimator_restarts"] == 1, counts
    assert counts["invalid_episodes"] == 2, counts  # the start's warm-up, then the gap and its warm-up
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
    # the counter jump when frames return is a gap: the velocity filter's window refills first
    assert back - gap.stop <= cfg.estimator.velocity_filter.window + warmup_cycles + 5, back - gap.stop
    # after its settling time the restarted observer agrees with the run that never failed
    late = range(back + 150, CYCLES)
    err = max(float(np.linalg.norm(force(ws[k]) - force(ref[k]))) for k in late)
    assert err < 2.0, err
    assert_never_nan_nor_valid_under_fault(ws)


@pytest.mark.parametrize("joint", [1, 2])
def test_a_short_gap_while_moving_is_filled_and_never_a_valid_wrong_force(cfg: Config, run: Run, joint: int) -> None:
    """Three or four frames of one joint lost while the arm moves, shorter than
    can.stale_after_ms: when they resume, the velocity filter's history would hold a jump
    that, differentiated, is a force of hundreds of newtons (334 N against a 170 N push,
    measured before the gap check).  The rolling counter says how many were lost: their
    positions are interpolated into the history, every sample stays valid and within a few
    newtons of the unfaulted run, and nothing restarts."""
    ref = play(cfg, run.frames)
    fid = cfg_frame_id(cfg, joint)
    worst = 0.0
    for start in range(300, CYCLES - 300, 137):
        for length in (3, 4):
            gap = range(start, start + length)
            frames = [[m for m in fr if not (k in gap and m.arbitration_id == fid)] for k, fr in enumerate(run.frames)]
            engines: list[ReplayEngine] = []
            ws = play(cfg, frames, engines=engines)
            pipe = engines[0].pipeline
            assert engines[0].ingest.counters.frames_lost == length and pipe.frames_filled == length, (start, length)
            assert pipe.counts.estimator_restarts == 0 and all(w.valid for w in ws[gap.stop : gap.stop + 300]), (start, length)
            for k in range(start, min(start + 300, CYCLES)):
                worst = max(worst, float(np.linalg.norm(force(ws[k]) - force(ref[k]))))
            assert_never_nan_nor_valid_under_fault(ws)
    assert worst < 10.0, worst


def test_a_gap_longer_than_the_filter_window_waits_for_it_to_refill(cfg: Config, run: Run) -> None:
    """Ten frames lost (more than the velocity filter's window), inside a 20 ms staleness
    bound: nothing to interpolate with confidence; the estimate is invalid (warming_up) until
    the window has refilled, then the estimator restarts with warm-up, and no sample published
    as valid is off."""
    from dataclasses import replace

    c = replace(cfg, can=replace(cfg.can, stale_after_ms=20.0))
    ref = play(c, run.frames)
    fid = cfg_frame_id(cfg, 1)
    gap = range(1000, 1010)
    frames = [[m for m in fr if not (k in gap and m.arbitration_id == fid)] for k, fr in enumerate(run.frames)]
    engines: list[ReplayEngine] = []
    ws = play(c, frames, engines=engines)
    refill = cfg.estimator.velocity_filter.window
    assert all(not w.valid and w.flags & int(Flags.WARMING_UP) for w in ws[gap.stop : gap.stop + refill])
    assert engines[0].pipeline.counts.estimator_restarts == 1 and engines[0].pipeline.frames_filled == 0
    back = first(lambda w: w.valid, ws, gap.stop)
    assert back - gap.stop <= refill + c.estimator.warmup_ms + 5
    late = range(back + 150, CYCLES)
    assert max(float(np.linalg.norm(force(ws[k]) - force(ref[k]))) for k in late) < 2.0
    assert_never_nan_nor_valid_under_fault(ws)


def cfg_frame_id(cfg: Config, j: int) -> int:
    from proprio.core.build import build_ingest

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
    from proprio.core.build import build_stage

    stage = build_stage(cfg)
    assert_implementation(observer=stage.estimator.compiled, wrench_map=stage.wrench_map.compiled)
    q = np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0])
    stage.reset(q, np.zeros(6))
    tau = np.array([0.0, 40.0, 20.0, 1.0, 0.0, 0.0])  # a torque the straight arm cannot explain
    flags = 0
    for _ in range(300):
        flags = stage.step(q, np.zeros(6), tau, PERIOD_S)
    assert flags & int(Flags.ILL_CONDITIONED) and not flags & int(Flags.NUMERIC_FAULT)
    assert np.isfinite(stage.wrench).all() and np.linalg.norm(stage.wrench[:3]) < cfg.estimator.max_force_n


def test_late_data_carries_its_age_and_goes_stale(cfg: Config, run: Run) -> None:
    """Frames delivered 3 ms late (a starved reader: nothing for 3 cycles, then each frame 3 ms
    after it was sent, then the backlog at once): the wrench says how old its data is; within
    can.stale_after_ms it stays valid (no frame is lost: the velocity filter's history is whole)."""
    frames: list[list[can.Message]] = []
    for k, fr in enumerate(run.frames):
        if 500 <= k < 503:
            frames.append([])
        elif 503 <= k < 700:
            frames.append(run.frames[k - 3])
        elif k == 700:
            frames.append([m for j in range(697, 701) for m in run.frames[j]])
        else:
            frames.append(fr)
    engines: list[ReplayEngine] = []
    ws = play(cfg, frames, engines=engines)
    assert engines[0].ingest.counters.frames_lost == 0 and engines[0].ingest.counters.duplicate == 0
    assert 0.2 < ws[450].data_age_ms < 1.0, ws[450].data_age_ms
    ages = [ws[k].data_age_ms for k in range(520, 690)]
    assert min(ages) > 3.0 and max(ages) < 4.0, (min(ages), max(ages))
    assert all(ws[k].valid for k in range(520, 690)), "3 ms is within the 5 ms staleness bound"
    assert_never_nan_nor_valid_under_fault(ws)
