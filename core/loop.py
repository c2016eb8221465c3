"""The fixed-rate cycle: absolute deadlines, a pluggable clock, overrun accounting.

One loop, read → update → write: ``step(t_ns, dt_s, late)`` is called once per
period with the time measured once at the start of the cycle.  The clock decides
how to wait: ``WallClock`` sleeps until shortly before the deadline and then
spins to it (never ``sleep(period)``, which would accumulate drift);
``SimulatedClock`` jumps straight to the deadline, so the simulator, replay
and tests run the same loop deterministically.

When a cycle's work runs past the next deadline it is an overrun: it is counted,
the missed periods are skipped (the schedule stays on its original grid, it
neither drifts nor bursts to catch up).  The step may ask for the next deadline to be
moved by ``phase_adjust_ns`` (clamped to ``max_phase_step_ns``, applied once): how
:mod:`gateway.phase_lock` slides the grid slowly onto the sensor's frames; and a
``ready(deadline_ns)`` callable, called ``ready_window_ns`` before each deadline, waits
for the cycle's input (at most to the deadline) and lets the cycle start before its
deadline as soon as that input is complete (the next deadline stays on the grid).
"""

from __future__ import annotations

import ctypes
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30


def set_thread_timer_slack(slack_ns: int) -> bool:
    """Set the calling thread's timer slack (Linux ``prctl(PR_SET_TIMERSLACK)``, ns): how late
    the kernel may fire its sleeps to batch wake-ups.  The default 50 µs makes every
    ``time.sleep`` (even ``sleep(0)``) wake 40–80 µs late on this machine; a loop that
    sleeps to its deadline wants ~1 µs.  False where unsupported (not Linux) or refused."""
    if slack_ns <= 0 or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(int(slack_ns)), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def thread_ids(pid: int | None = None) -> list[int]:
    """The thread ids of process ``pid`` (None: this one), from ``/proc/PID/task`` (Linux).
    A thread may end between this listing and what is done with it."""
    return [int(tid) for tid in os.listdir(f"/proc/{'self' if pid is None else pid}/task")]


def set_process_affinity(cpus: set[int]) -> list[int]:
    """Every thread of this process onto ``cpus`` (Linux): affinity is per thread, so
    ``sched_setaffinity(0)`` would move only the caller, and Zenoh's runtime threads and the
    monitor exist before the cycle starts.  A thread of the daemon left on a busy CPU while
    the cycle has its own is a priority inversion through the GIL: measured here, a cycle
    thread alone on its core at SCHED_FIFO 50 with the daemon's other threads on the other
    core overran 0.09–0.42 % at 1 kHz, with the whole daemon on its core 0.015–0.020 %
    (alternating 20 s runs, sensor-fed).  Threads started later inherit the caller's CPUs;
    processes already started keep theirs.  Returns the caller's CPUs after; raises
    ``OSError`` / ``ValueError`` as ``os.sched_setaffinity`` does (the caller's first)."""
    os.sched_setaffinity(0, cpus)
    for tid in thread_ids():
        try:
            os.sched_setaffinity(tid, cpus)
        except ProcessLookupError:  # the thread ended since the listing
            pass
    return sorted(os.sched_getaffinity(0))


def thread_timer_slack_ns() -> int:
    """The calling thread's timer slack (ns; ``prctl(PR_GET_TIMERSLACK)``), -1 where unknown."""
    if not sys.platform.startswith("linux"):
        return -1
    try:
        return int(ctypes.CDLL(None, use_errno=True).prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0))
    except (OSError, AttributeError):
        return -1


class Clock(Protocol):
    def now_ns(self) -> int: ...

    def sleep_until(self, deadline_ns: int) -> None: ...

    def nap_until(self, t_ns: int) -> None: ...


class WallClock:
    """time.monotonic_ns; sleeps until ``spin_ns`` before the deadline, then busy-waits."""

    def __init__(self, spin_ns: int = 200_000) -> None:
        self.spin_ns = int(spin_ns)

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int) -> None:
        """Wait for the deadline: sleep to ``spin_ns`` before it, then busy-wait."""
        remaining = deadline_ns - time.monotonic_ns()
        if remaining > self.spin_ns:
            time.sleep((remaining - self.spin_ns) * 1e-9)
        while time.monotonic_ns() < deadline_ns:
            pass

    def nap_until(self, t_ns: int) -> None:
        """Sleep until about ``t_ns`` (no busy-wait: the OS wakes the thread, tens of µs late)."""
        remaining = t_ns - time.monotonic_ns()
        if remaining > 0:
            time.sleep(remaining * 1e-9)


class SimulatedClock:
    """Simulated time: sleeping jumps to the deadline; work takes ``work_ns`` (default 0)."""

    def __init__(self, start_ns: int = 0, work_ns: int = 0) -> None:
        self.t_ns = int(start_ns)
        self.work_ns = int(work_ns)

    def now_ns(self) -> int:
        return self.t_ns

    def sleep_until(self, deadline_ns: int) -> None:
        if deadline_ns > self.t_ns:
            self.t_ns = deadline_ns

    def nap_until(self, t_ns: int) -> None:
        self.sleep_until(t_ns)

    def spend(self, ns: int) -> None:
        """Pretend the current cycle's work took ``ns`` nanoseconds."""
        self.t_ns += int(ns)


class LatencyRing:
    """The most recent ``size`` values of a per-cycle time (µs) and the largest since the last
    reset, with percentiles computed without allocating (the monitor reads them each status
    period, in the cycle's process)."""

    def __init__(self, size: int = 8192) -> None:
        self.values_us = np.zeros(size)
        self._scratch = np.empty(size)  # the monitor's copy of the ring, partitioned in place
        self._i = 0
        self.max_us = 0.0

    def record(self, ns: int) -> None:
        us = ns * 1e-3
        self.values_us[self._i % len(self.values_us)] = us
        self._i += 1
        if us > self.max_us:
            self.max_us = us

    def reset(self) -> None:
        self.values_us[:] = 0.0
        self._i = 0
        self.max_us = 0.0

    @property
    def samples(self) -> int:
        """How many cycles the ring holds now: the most recent ones, at most its size."""
        return min(self._i, len(self.values_us))

    def percentiles(self) -> tuple[float, float]:
        """(p50, p99) of the ring (µs), as ``np.percentile``'s default (linear) method gives
        them.  It partitions a preallocated copy around the four ranks it reads instead of
        calling ``np.percentile`` (on the 8192-sample ring: 46 µs against 90 µs)."""
        n = self.samples
        if n == 0:
            return 0.0, 0.0
        a = self._scratch[:n]
        a[:] = self.values_us[:n]
        r50, r99 = 0.5 * (n - 1), 0.99 * (n - 1)
        lo50, lo99 = int(r50), int(r99)
        ranks = sorted({lo50, min(lo50 + 1, n - 1), lo99, min(lo99 + 1, n - 1)})
        a.partition(ranks)
        return _lerp(a, lo50, r50 - lo50), _lerp(a, lo99, r99 - lo99)

    def summary(self) -> dict[str, float | int]:
        """p50, p99, max (µs) and how many cycles they span."""
        p50, p99 = self.percentiles()
        return {"p50": p50, "p99": p99, "max": self.max_us, "samples": self.samples}


class CycleStats:
    """Counters written by the loop, read by the monitor (plain ints and two rings).

    ``lateness``: the wake-up's lateness after the deadline (0 for a cycle started early).
    ``response``: deadline → the cycle's output (the step calls :meth:`record_response` when
    its output is on its way, e.g. the daemon after the wrench put; otherwise the loop records
    the end of the step).  Lateness alone flatters a stalling cycle: an overrun moves the next
    deadline, so the cycles after a stall wake on time; the response shows the stall itself."""

    def __init__(self, ring: int = 8192) -> None:
        self.cycles = 0
        self.overruns = 0
        self.missed_cycles = 0
        self.lateness = LatencyRing(ring)
        self.response = LatencyRing(ring)
        self.step_records_response = False  # the step calls record_response itself
        self.max_work_us = 0.0  # the longest a cycle's step took (µs): where an overrun shows
        self.early_starts = 0  # cycles started before their deadline because their input was complete
        self.deadline_ns = 0  # the deadline of the cycle now running (on the loop's grid)

    @property
    def lateness_us(self) -> np.ndarray:
        return self.lateness.values_us

    @property
    def max_lateness_us(self) -> float:
        return self.lateness.max_us

    def record_lateness(self, late_ns: int) -> None:
        self.lateness.record(late_ns)

    def record_response(self, t_ns: int) -> None:
        """The cycle's output left at ``t_ns`` (the loop clock's ns): deadline → output,
        negative when a cycle started early (its input complete) put it before its deadline."""
        self.response.record(t_ns - self.deadline_ns)

    def reset_lateness(self) -> None:
        """Empty both rings and their maxima (a benchmark's window starts)."""
        self.lateness.reset()
        self.response.reset()

    @property
    def lateness_samples(self) -> int:
        return self.lateness.samples

    def lateness_percentiles(self) -> tuple[float, float]:
        """(p50, p99) of the lateness ring (µs): see :meth:`LatencyRing.percentiles`."""
        return self.lateness.percentiles()


def _lerp(partitioned: np.ndarray, lo: int, frac: float) -> float:
    """The value at fractional rank ``lo + frac`` of an array partitioned around ``lo`` and ``lo + 1``."""
    below = float(partitioned[lo])
    if frac == 0.0:
        return below
    return below + (float(partitioned[lo + 1]) - below) * frac


StepFn = Callable[[int, float, bool], None]


class FixedRateLoop:
    """:param period_ns: cycle period; ``step(t_ns, dt_s, late)`` runs once per period."""

    def __init__(self, period_ns: int, clock: Clock, step: StepFn, stats: CycleStats | None = None) -> None:
        if period_ns <= 0:
            raise ValueError("period must be positive")
        self.period_ns = int(period_ns)
        self.clock = clock
        self.step = step
        self.stats = stats or CycleStats()
        self.stop_event = threading.Event()
        # a phase correction the step may request for the next deadline (ns, bounded by
        # max_phase_step_ns, applied once): how a phase lock slides the grid slowly
        self.phase_adjust_ns = 0
        self.max_phase_step_ns = 0
        # called ready_window_ns before each deadline with that deadline: waits for the cycle's
        # input (blocking, at most to the deadline); true = it is complete, start the cycle now
        self.ready: Callable[[int], bool] | None = None
        self.ready_window_ns = 0

    def run(self, max_cycles: int | None = None) -> None:
        clock, period, stats = self.clock, self.period_ns, self.stats
        deadline = clock.now_ns() + period
        t_prev = deadline - period
        late_flag = False
        while not self.stop_event.is_set() and (max_cycles is None or stats.cycles < max_cycles):
            ready = self.ready
            if ready is None:
                clock.sleep_until(deadline)
            else:
                clock.nap_until(deadline - self.ready_window_ns)
                if not ready(deadline):
                    clock.sleep_until(deadline)
            t = clock.now_ns()
            stats.deadline_ns = deadline
            if t >= deadline:
                stats.record_lateness(t - deadline)
            else:  # started early (its input was complete): on time
                stats.record_lateness(0)
                stats.early_starts += 1
            self.step(t, (t - t_prev) * 1e-9, late_flag)
            t_prev = t
            stats.cycles += 1
            adj = self.phase_adjust_ns
            if adj:
                lim = self.max_phase_step_ns
                adj = lim if adj > lim else -lim if adj < -lim else adj
                self.phase_adjust_ns = 0
            deadline += period + adj
            end = clock.now_ns()
            if not stats.step_records_response:  # stats.deadline_ns is still this cycle's
                stats.record_response(end)
            work_us = (end - t) * 1e-3
            if work_us > stats.max_work_us:
                stats.max_work_us = work_us
            late_flag = end > deadline
            if late_flag:
                missed = (end - deadline) // period + 1
                stats.overruns += 1
                stats.missed_cycles += int(missed)
                deadline += int(missed) * period

    def stop(self) -> None:
        self.stop_event.set()
