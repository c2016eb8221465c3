"""Lock the cycle's phase to the sensor frames (``gateway.phase_lock``, off by default).

On a free-running grid a frame waits for the next deadline: uniformly up to one period
when the sensor's clock and the cycle's are not locked (measured: the main share of
frame → subscriber latency).  When the sensor and the cycle share a rate, sliding the
deadlines so the newest frame of a period arrives ``margin`` before a deadline removes
most of that wait, and the daemon then also starts a cycle as soon as every joint's new
frame is in, rather than at the deadline — the rest of the wait: from
``gateway.phase_lock.wait_us`` before each deadline the cycle thread waits on the bus
(blocking: asleep in the bus's receive, woken by the frame, no CPU spent), so frames that
arrive within their jitter of the margin are taken the moment the last one lands (a
frame that landed before the previous deadline does not start a cycle early: see
``Gateway._input_ready``).  Each
cycle measures the newest frame's age at its deadline,

    e = wrap(age − margin)   (wrapped into [−P/2, P/2): a frame that just missed a
                              deadline looks a whole period old, and means "later")

and asks the loop to move the next deadline by −gain·e (the loop clamps each move to
``gateway.phase_lock.max_step_us``).  A frame that arrives after the deadline but before the drain
is caught by that cycle and has a negative age: it also means "later".  Cycles without
a new frame leave the phase alone (a silent bus does not drag the grid).  The result
is a slow first-order lock (gain 0.05: ~20 cycles' averaging of the arrival jitter),
with the schedule's other rules unchanged: no burst, overruns skip whole periods.
"""

from __future__ import annotations


class PhaseLock:
    """:param period_ns: the cycle period; :param margin_ns: target age of the newest frame at
    a cycle's deadline; :param gain: fraction of the phase error corrected per cycle
    (0 < gain ≤ 1).  The loop bounds each move (``FixedRateLoop.max_phase_step_ns``)."""

    def __init__(self, period_ns: int, margin_ns: int, gain: float = 0.05) -> None:
        if not 0.0 < gain <= 1.0:
            raise ValueError("gain must be in (0, 1]")
        self.period_ns = int(period_ns)
        self.margin_ns = int(margin_ns)
        self.gain = float(gain)
        self.error_ns = 0.0  # the phase error, low-passed by the same gain (for status)
        self.updates = 0
        self._last_rx_s = 0.0

    def update(self, deadline_s: float, newest_rx_s: float) -> int:
        """The deadline shift (ns) to request for the next cycle, from the newest frame's
        receive time and this cycle's deadline (both wall-clock seconds); 0 without a new frame."""
        if newest_rx_s == self._last_rx_s or not newest_rx_s > 0.0:  # no new frame (or no time yet)
            return 0
        self._last_rx_s = newest_rx_s
        p = self.period_ns
        age_ns = (deadline_s - newest_rx_s) * 1e9
        if not -p < age_ns < 2 * p:  # an old or broken timestamp says nothing about the phase
            return 0
        half = p // 2
        e = (age_ns - self.margin_ns + half) % p - half
        self.error_ns += self.gain * (e - self.error_ns)
        self.updates += 1
        return int(-self.gain * e)

    def status(self) -> dict[str, float | int]:
        return {"margin_us": self.margin_ns / 1e3, "error_us": self.error_ns / 1e3, "updates": self.updates}
