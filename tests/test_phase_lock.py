"""gateway.phase_lock: the cycle's grid slides so the newest frame lands `margin` before a
deadline — on simulated time, against a sensor whose frame times are known exactly."""

from __future__ import annotations

import numpy as np
import pytest

from proprio.core.loop import FixedRateLoop, SimulatedClock
from proprio.gateway.phase_lock import PhaseLock

P = 1_000_000  # 1 kHz


def run(
    phase_ns: int, margin_ns: int, cycles: int, sensor_period_ns: int = P, jitter_ns: int = 0, silent: tuple[int, int] | None = None, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """The cycle against a sensor sending at phase_ns + k·sensor_period (+ jitter); returns per
    cycle the age of the newest frame at the cycle's start (ns), the deadlines, and the shifts."""
    rng = np.random.default_rng(seed)
    clock = SimulatedClock(start_ns=10 * P)
    pl = PhaseLock(P, margin_ns)
    ages: list[float] = []
    deadlines: list[int] = []
    shifts: list[int] = []
    emissions = phase_ns + np.arange(0, 20 * P * cycles // sensor_period_ns + 40) * sensor_period_ns
    emissions = emissions + (rng.integers(-jitter_ns, jitter_ns + 1, len(emissions)) if jitter_ns else 0)

    def step(t_ns: int, dt_s: float, late: bool) -> None:
        k = int(np.searchsorted(emissions, t_ns, side="right")) - 1
        if silent is not None and silent[0] <= len(deadlines) < silent[1]:
            newest = emissions[min(k, int(np.searchsorted(emissions, deadlines[silent[0] - 1], side="right")) - 1)]
        else:
            newest = emissions[k]
        deadlines.append(loop.stats.deadline_ns)
        ages.append(t_ns - newest)
        loop.phase_adjust_ns = pl.update(t_ns * 1e-9, newest * 1e-9)
        shifts.append(loop.phase_adjust_ns)

    loop = FixedRateLoop(P, clock, step)
    loop.max_phase_step_ns = 20_000
    loop.run(cycles)
    return np.array(ages), np.array(deadlines, dtype=np.int64), shifts


@pytest.mark.parametrize("phase_ns", [50_000, 300_000, 620_000, 950_000])
def test_the_lock_brings_the_newest_frame_to_the_margin(phase_ns: int) -> None:
    ages, d, shifts = run(phase_ns, 100_000, 1500)
    assert np.all(np.abs(np.diff(d) - P) <= 20_000), "no deadline moves by more than max_step"
    assert np.all(np.abs(ages[-200:] - 100_000) < 2_000), (ages[:5], ages[-5:])


def test_free_running_grid_waits_up_to_a_period_and_the_lock_removes_it() -> None:
    """Without the lock the wait is the fixed phase difference; with it, the margin."""
    free = [
        run(
            ph,
            100_000,
            1,
        )[0][0]
        for ph in (100_000, 400_000, 800_000)
    ]
    assert max(free) > 800_000
    locked = [run(ph, 100_000, 1500)[0][-1] for ph in (100_000, 400_000, 800_000)]
    assert max(abs(a - 100_000) for a in locked) < 2_000


def test_the_lock_follows_a_sensor_clock_that_drifts() -> None:
    """A sensor 200 ppm fast: the grid keeps sliding with it and the age stays near the margin."""
    ages, d, _ = run(500_000, 100_000, 4000, sensor_period_ns=P - 200)
    assert np.all(np.abs(ages[-1000:] - 100_000) < 10_000)


def test_jittery_frames_keep_the_lock_near_the_margin() -> None:
    ages, _, _ = run(700_000, 150_000, 3000, jitter_ns=40_000, seed=2)
    tail = ages[-1000:]
    assert abs(np.median(tail) - 150_000) < 20_000
    assert np.percentile(tail, 99) < 150_000 + 80_000 + 5_000  # never wraps to a period late


def test_a_silent_sensor_does_not_move_the_grid() -> None:
    ages, d, shifts = run(300_000, 100_000, 1200, silent=(600, 900))
    assert all(s == 0 for s in shifts[601:900])
    assert np.all(np.diff(d[601:900]) == P)


def test_broken_timestamps_are_ignored() -> None:
    pl = PhaseLock(P, 100_000)
    assert pl.update(100.0, 0.0) == 0  # no time yet
    assert pl.update(100.0, 50.0) == 0  # 50 s old
    assert pl.update(100.0, 100.5) == 0  # from the future
    assert pl.update(100.0, float("nan")) == 0
    assert pl.updates == 0
    with pytest.raises(ValueError):
        PhaseLock(P, 0, gain=0.0)


@pytest.mark.slow
def test_the_daemon_locks_onto_the_embedded_simulators_frames() -> None:
    """Live: gateway.phase_lock on, the embedded simulator's frames; the deadlines move by at
    most max_step, the lock reports its state, and the wrench stays valid."""
    from dataclasses import replace

    from conftest import DEFAULT_YAML, free_port, run_cycles
    from proprio.core.config import load_config
    from proprio.gateway.daemon import Gateway

    cfg = load_config(DEFAULT_YAML)
    cfg = replace(cfg, gateway=replace(cfg.gateway, phase_lock=replace(cfg.gateway.phase_lock, enabled=True, margin_us=120.0)))
    gw = Gateway(cfg, listen=[f"tcp/127.0.0.1:{free_port()}"], status_sink=lambda line: None)
    deadlines: list[int] = []
    real = gw._cycle

    def cycle(t_ns: int, dt_s: float, late: bool) -> None:
        deadlines.append(gw.stats.deadline_ns)
        real(t_ns, dt_s, late)

    gw.loop.step = cycle
    st = run_cycles(gw, 3000)
    pl = st["phase_lock"]
    assert pl["enabled"] is True and pl["margin_us"] == 120.0 and pl["updates"] > 1000, pl
    steps = np.diff(np.array(deadlines, dtype=np.int64))
    shift = (steps + P // 2) % P - P // 2  # overruns skip whole periods; each deadline moves by at most max_step
    assert np.all(np.abs(shift) <= 20_000) and np.any(shift != 0) and steps.min() > P // 2


@pytest.mark.parametrize("busy", [False, True], ids=["asleep", "busy_wait"])
def test_a_tick_that_landed_before_the_previous_deadline_does_not_start_the_cycle(busy: bool) -> None:
    """The daemon's wait before a deadline takes the frames already waiting.  A tick that landed
    before the previous deadline (after the last cycle had started) is the cycle's data if
    nothing newer comes, but not a reason to start early; a tick spread over the window's
    opening (some frames waiting, the rest arriving) starts it when its last frame is in.
    Starting on the former locked the daemon, in one benchmark run of five, one period late:
    each cycle started at its window's opening on the tick before, while the lock's error
    (modulo the period) read as locked."""
    import threading
    import time
    from dataclasses import replace

    import can
    from test_ingest import frame

    from conftest import DEFAULT_YAML, free_port
    from proprio.core.config import load_config
    from proprio.drivers.bus import open_bus
    from proprio.gateway.daemon import Gateway

    cfg = load_config(DEFAULT_YAML)
    cfg = replace(cfg, gateway=replace(cfg.gateway, phase_lock=replace(cfg.gateway.phase_lock, enabled=True, busy_wait=busy)))
    gw = Gateway(cfg, listen=[f"tcp/127.0.0.1:{free_port()}"], embed_sim=False, status_sink=lambda line: None)
    channel = f"proprio-test-window-{busy}"
    rx = open_bus("virtual", channel)
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)  # frames keep the times given here
    gw.bus = rx
    store = gw.ingest.store
    period_s = gw.period_ns * 1e-9

    def deadline_in(s: float) -> tuple[int, float]:
        """A deadline ``s`` from now (monotonic ns) and the previous one's wall time."""
        return time.monotonic_ns() + int(s * 1e9), time.time() + s - period_s

    def send(joints: range, counter: int, t: float, delay_s: float = 0.0) -> None:
        time.sleep(delay_s)
        for j in joints:
            tx.send(frame(gw.ingest, j, counter, t=t))

    try:
        # the slipped tick: landed 178 µs before the previous deadline -> the wait runs to the deadline
        deadline, previous_s = deadline_in(0.1)
        send(range(6), 1, previous_s - 178e-6)
        before = store.frames.copy()
        assert gw._input_ready(deadline) is False
        assert time.monotonic_ns() >= deadline  # it waited to the deadline
        assert (store.frames == before + 1).all() and not gw._input_complete  # taken: the cycle uses them
        gw._frames_at_cycle[:] = store.frames  # a cycle ran on them
        # a spread tick: three frames landed after the previous deadline, three arrive in the window
        deadline, previous_s = deadline_in(2.0)
        send(range(3), 2, previous_s + 300e-6)
        th = threading.Thread(target=send, args=(range(3, 6), 2, previous_s + 900e-6, 0.03))
        th.start()
        t0 = time.monotonic()
        assert gw._input_ready(deadline) is True
        th.join()
        assert 0.025 < time.monotonic() - t0 < 1.0  # started by the last frame, long before the deadline
        assert (store.frames == before + 2).all() and gw._input_complete
    finally:
        tx.shutdown()
        rx.shutdown()
