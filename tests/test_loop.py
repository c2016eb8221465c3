"""The fixed-rate loop on simulated time: absolute deadlines, overruns, no catch-up burst."""

from __future__ import annotations

from proprio.core.loop import CycleStats, FixedRateLoop, SimulatedClock, WallClock

PERIOD = 1_000_000  # 1 ms


def test_cycles_land_on_the_grid() -> None:
    clock = SimulatedClock(start_ns=5_000)
    times: list[int] = []
    loop = FixedRateLoop(PERIOD, clock, lambda t, dt, late: (times.append(t), clock.spend(300_000)))
    loop.run(max_cycles=100)
    assert times == [5_000 + PERIOD * (k + 1) for k in range(100)]
    assert loop.stats.overruns == 0 and loop.stats.missed_cycles == 0


def test_overrun_is_counted_and_skipped_without_burst() -> None:
    clock = SimulatedClock()
    times: list[int] = []
    lates: list[bool] = []

    def step(t: int, dt: float, late: bool) -> None:
        times.append(t)
        lates.append(late)
        clock.spend(3_500_000 if len(times) == 10 else 100_000)  # cycle 10 takes 3.5 periods

    loop = FixedRateLoop(PERIOD, clock, step)
    loop.run(max_cycles=20)
    assert loop.stats.overruns == 1
    assert loop.stats.missed_cycles == 3
    # after the overrun the schedule resumes on the original grid: no cycles closer than a period
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert min(gaps) == PERIOD
    assert gaps.count(4 * PERIOD) == 1
    assert all(t % PERIOD == 0 for t in times)
    assert lates[10] is True and lates.count(True) == 1


def test_a_stall_shows_in_deadline_to_output_not_in_lateness() -> None:
    """Lateness is the wake-up's only: an overrun moves the next deadline, so a loop that stalls
    wakes on time ever after.  Deadline → output (the end of the step, or where the step says
    its output left) shows the stall itself."""
    clock = SimulatedClock()
    n = [0]

    def step(t: int, dt: float, late: bool) -> None:
        n[0] += 1
        clock.spend(5_000_000 if n[0] % 20 == 0 else 200_000)  # every 20th cycle stalls 5 periods

    loop = FixedRateLoop(PERIOD, clock, step)
    loop.run(max_cycles=200)
    st = loop.stats
    assert st.overruns == 10 and st.max_lateness_us == 0.0 and st.lateness_percentiles() == (0.0, 0.0)
    resp = st.response.summary()
    assert resp["max"] == 5000.0 and resp["p50"] == 200.0 and resp["samples"] == 200
    assert resp["p99"] == 5000.0  # 5 % of the cycles stalled: the p99 is a stall

    # a step that records its own output time: the put, before the rest of its work
    clock2 = SimulatedClock()
    stats = CycleStats()
    stats.step_records_response = True

    def step2(t: int, dt: float, late: bool) -> None:
        clock2.spend(100_000)
        stats.record_response(clock2.now_ns())  # the output leaves 100 µs after the deadline
        clock2.spend(400_000)  # what the cycle does after it

    FixedRateLoop(PERIOD, clock2, step2, stats).run(max_cycles=50)
    assert stats.response.summary() == {"p50": 100.0, "p99": 100.0, "max": 100.0, "samples": 50}
    stats.reset_lateness()
    assert stats.response.samples == 0 and stats.response.max_us == 0.0


def test_dt_reports_the_measured_interval() -> None:
    clock = SimulatedClock()
    dts: list[float] = []
    loop = FixedRateLoop(PERIOD, clock, lambda t, dt, late: dts.append(dt))
    loop.run(max_cycles=5)
    assert all(abs(d - 1e-3) < 1e-12 for d in dts)


def test_wall_clock_keeps_the_average_rate() -> None:
    """Real time: no cycle ever starts before its deadline on the grid (no drift ahead)."""
    clock = WallClock(spin_ns=50_000)
    t: list[int] = []
    loop = FixedRateLoop(PERIOD, clock, lambda tn, dt, late: t.append(tn), CycleStats())
    t_before = clock.now_ns()
    loop.run(max_cycles=200)
    assert all(tk >= t_before + (k + 1) * PERIOD for k, tk in enumerate(t))
    assert loop.stats.cycles == 200
    p50, p99 = loop.stats.lateness_percentiles()
    assert p50 >= 0.0 and p99 >= p50


def test_stop_ends_the_loop() -> None:
    clock = SimulatedClock()
    loop: FixedRateLoop
    n = [0]

    def step(t: int, dt: float, late: bool) -> None:
        n[0] += 1
        if n[0] == 7:
            loop.stop()

    loop = FixedRateLoop(PERIOD, clock, step)
    loop.run()
    assert n[0] == 7


def test_a_cycle_whose_input_is_ready_starts_early_and_the_grid_stays() -> None:
    """`ready(deadline)` is called `ready_window_ns` before each deadline; true starts the cycle
    at once (counted as an early start, lateness 0), false waits for the deadline; either way
    the next deadline is the grid's."""
    clock = SimulatedClock()
    times: list[int] = []
    asked: list[tuple[int, int]] = []

    def ready(deadline_ns: int) -> bool:
        asked.append((clock.now_ns(), deadline_ns))
        if len(asked) % 3 == 0:
            return False  # this period's input is late: the cycle runs at its deadline
        clock.spend(150_000)  # the input arrives 150 µs into the window
        return True

    loop = FixedRateLoop(PERIOD, clock, lambda t, dt, late: (times.append(t), clock.spend(100_000)))
    loop.ready = ready
    loop.ready_window_ns = 400_000
    loop.run(max_cycles=30)
    assert [d for _, d in asked] == [PERIOD * (k + 1) for k in range(30)]
    assert all(d - t == 400_000 for t, d in asked), "asked at the window's start"
    assert times == [PERIOD * (k + 1) - (0 if (k + 1) % 3 == 0 else 250_000) for k in range(30)]
    assert loop.stats.early_starts == 20 and loop.stats.overruns == 0
    assert loop.stats.lateness_percentiles() == (0.0, 0.0)


def test_the_timer_slack_is_set_for_the_calling_thread_only() -> None:
    """gateway.timer_slack_us: prctl(PR_SET_TIMERSLACK) on the cycle thread (read back with
    PR_GET_TIMERSLACK); other threads keep theirs."""
    import sys
    import threading

    import pytest

    from proprio.core.loop import set_thread_timer_slack, thread_timer_slack_ns

    if not sys.platform.startswith("linux"):
        pytest.skip("Linux only")
    seen: dict[str, int] = {}

    def worker() -> None:
        before = thread_timer_slack_ns()
        assert set_thread_timer_slack(1000)
        seen["after"] = thread_timer_slack_ns()
        seen["before"] = before

    main_before = thread_timer_slack_ns()
    th = threading.Thread(target=worker)
    th.start()
    th.join()
    assert seen["after"] == 1000 and seen["before"] != 1000
    assert thread_timer_slack_ns() == main_before
    assert set_thread_timer_slack(0) is False  # 0 = leave the kernel's default


def test_lateness_percentiles_are_numpys_linear_ones_over_the_ring() -> None:
    """The monitor's partition of a copy gives what np.percentile gives, before the ring
    fills, at its size and after it wraps (only the newest ``ring`` samples count), for
    samples with ties and without; and it leaves the ring as the cycle wrote it."""
    import numpy as np
    import pytest

    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 100, 101, 511, 512, 513, 1500):
        for ties in (False, True):
            stats = CycleStats(ring=512)
            late_us = rng.integers(0, 4, n).astype(float) if ties else rng.exponential(40.0, n)
            for us in late_us:
                stats.record_lateness(int(us * 1e3))
            ring = stats.lateness_us.copy()
            newest = np.array([int(us * 1e3) for us in late_us[-512:]]) * 1e-3  # as recorded: whole ns
            want = np.percentile(newest, [50, 99])
            assert stats.lateness_percentiles() == pytest.approx(tuple(want), rel=1e-12, abs=1e-12), (n, ties)
            assert np.array_equal(stats.lateness_us, ring)
            assert stats.lateness_samples == len(newest) == min(n, 512)  # what status reports beside the percentiles
