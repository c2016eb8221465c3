"""The baselines of ``proprio bench perf``, run as their own processes (``python -m bench.perf_peer``).

* ``pub``: a bare Zenoh publisher — the gateway's session settings and publisher QoS
  (peer, listening, express, drop, real-time priority) — putting wrench-sized
  payloads that carry their send time, at the gateway's rate: the hop the gateway's
  latency is compared with.
* ``loop``: a bare fixed-rate loop — the daemon's :class:`gateway.loop.FixedRateLoop`
  and :class:`gateway.loop.WallClock` with the same spin and GIL switch interval, and a
  step that does nothing — printing its lateness percentiles as JSON: the jitter
  baseline.
"""

from __future__ import annotations

import argparse
import json
import signal
import struct
import sys
import threading
import time

from gateway.loop import CycleStats, FixedRateLoop, WallClock
from gateway.wire import WRENCH
from gateway.zenoh_io import open_session, realtime_publisher

STAMP = struct.Struct("<q")


def run_pub(listen: str, key: str, rate_hz: float, seconds: float) -> None:
    session = open_session("peer", [listen], [])
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        pub = realtime_publisher(session, key)
        payload = bytearray(WRENCH.size)
        period = int(1e9 / rate_hz)
        loop = FixedRateLoop(period, WallClock(50_000), lambda t, dt, late: (STAMP.pack_into(payload, 0, time.time_ns()), pub.put(bytes(payload))))
        loop.stop_event = stop
        print("ready", flush=True)
        threading.Timer(seconds, stop.set).start()
        loop.run()
    finally:
        session.close()


def run_loop(rate_hz: float, spin_us: float, seconds: float) -> None:
    if sys.getswitchinterval() > 0.001:
        sys.setswitchinterval(0.001)  # as the daemon
    stats = CycleStats()
    loop = FixedRateLoop(int(1e9 / rate_hz), WallClock(int(spin_us * 1000)), lambda t, dt, late: None, stats)
    loop.run(int(seconds * rate_hz))
    p50, p99 = stats.lateness_percentiles()
    print(json.dumps({"cycles": stats.cycles, "overruns": stats.overruns, "lateness_us": {"p50": p50, "p99": p99, "max": stats.max_lateness_us}}), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.perf_peer")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("pub")
    p.add_argument("--listen", required=True)
    p.add_argument("--key", required=True)
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--seconds", type=float, default=10.0)
    p = sub.add_parser("loop")
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--spin-us", type=float, default=50.0)
    p.add_argument("--seconds", type=float, default=10.0)
    a = ap.parse_args()
    if a.cmd == "pub":
        run_pub(a.listen, a.key, a.rate, a.seconds)
    else:
        run_loop(a.rate, a.spin_us, a.seconds)


if __name__ == "__main__":
    main()
