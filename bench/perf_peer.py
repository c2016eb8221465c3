"""The baselines of ``proprio bench perf``, run as their own processes (``python -m bench.perf_peer``).

* ``pub``: a bare Zenoh publisher — the gateway's session settings and publisher QoS
  (peer, listening, express, drop, real-time priority) — putting wrench-sized
  payloads that carry their send time, at the gateway's rate: the hop the gateway's
  latency is compared with.
* ``gateway``: the daemon as deployed on a real bus — :class:`gateway.daemon.Gateway`
  without the simulator's physics thread — fed by a sensor thread that replays the
  simulated arm's frames (encoded beforehand) at 1 kHz on its own clock, as a CAN
  controller delivers them: only ``bus.send`` runs in Python per period.  The frame →
  subscriber latency of the deployed daemon, with or without ``gateway.phase_lock``.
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
        timer = threading.Timer(seconds, stop.set)
        timer.daemon = True  # a SIGTERM before it fires must not leave the process waiting for it
        timer.start()
        loop.run()
    finally:
        session.close()


def run_gateway(config: str, listen: str, seconds: float, phase_lock: bool, sensor_ppm: float) -> None:
    """The daemon (no simulator thread) with a replaying sensor thread on the same virtual bus.
    The sensor's clock runs ``sensor_ppm`` fast against the host's, as a real one drifts: over a
    run its frames slide through every phase of the cycle's grid."""
    from dataclasses import replace

    import can

    from gateway.config import load_config
    from gateway.daemon import Gateway
    from simulator.arm import SimulatedArm

    cfg = load_config(config)
    channel = f"perf-sensor-{time.monotonic_ns()}"
    cfg = replace(cfg, can=replace(cfg.can, interface="virtual", channel=channel), gateway=replace(cfg.gateway, phase_lock=replace(cfg.gateway.phase_lock, enabled=phase_lock)))
    arm = SimulatedArm(cfg)
    ticks = int((seconds + 5.0) * cfg.simulator.frame_rate_hz)
    recorded = [[can.Message(arbitration_id=fid, data=data, is_extended_id=False) for fid, data in arm.tick()[0]] for _ in range(ticks)]
    gw = Gateway(cfg, listen=[listen], embed_sim=False, status_sink=lambda line: None)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: (stop.set(), gw.request_stop()))
    sensor_bus = can.Bus(interface="virtual", channel=channel)
    k = [0]

    def send(t_ns: int, dt_s: float, late: bool) -> None:
        for msg in recorded[k[0] % ticks]:
            sensor_bus.send(msg)
        k[0] += 1

    sensor = FixedRateLoop(int(round(1e9 / cfg.simulator.frame_rate_hz / (1.0 + sensor_ppm * 1e-6))), WallClock(0), send)
    sensor.stop_event = stop
    gw.start()
    th = threading.Thread(target=sensor.run, name="sensor", daemon=True)
    th.start()
    print("ready", flush=True)
    timer = threading.Timer(seconds, lambda: (stop.set(), gw.request_stop()))
    timer.daemon = True  # a SIGTERM before it fires must not leave the process waiting for it
    timer.start()
    try:
        gw.run()
    finally:
        stop.set()
        th.join(2.0)
        gw.close()
        sensor_bus.shutdown()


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
    p = sub.add_parser("gateway")
    p.add_argument("--config", required=True)
    p.add_argument("--listen", required=True)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--phase-lock", action="store_true")
    p.add_argument("--sensor-ppm", type=float, default=100.0, help="the sensor clock's drift against the host's")
    a = ap.parse_args()
    if a.cmd == "pub":
        run_pub(a.listen, a.key, a.rate, a.seconds)
    elif a.cmd == "gateway":
        run_gateway(a.config, a.listen, a.seconds, a.phase_lock, a.sensor_ppm)
    else:
        run_loop(a.rate, a.spin_us, a.seconds)


if __name__ == "__main__":
    main()
