"""The baselines of ``proprio bench perf``, run as their own processes (``python -m bench.perf_peer``).

* ``pub``: a bare Zenoh publisher — the gateway's session settings and publisher QoS
  (peer, listening, express, drop, real-time priority) — putting wrench-sized
  payloads that carry their send time, at the gateway's rate: the hop the gateway's
  latency is compared with.
* ``gateway``: the daemon as deployed on a real bus — :class:`gateway.daemon.Gateway`
  without the simulator's physics thread — fed by a sensor that replays the simulated
  arm's frames (encoded beforehand) at 1 kHz on its own drifting clock, as a CAN node
  delivers them (``--bitrate``: each frame no earlier than its slot on a bus of that bit
  rate): only ``bus.send`` runs in Python per frame.  ``--sensor process``
  (the default): the ``sensor`` peer below, its frames crossing the kernel on a Unix
  datagram socket (:mod:`drivers.dgram_bus`), as SocketCAN delivers them; ``--sensor
  thread``: a thread of the daemon's process on python-can's ``virtual`` bus, which
  competes with the cycle for the GIL (as the embedded simulator does).  The frame →
  subscriber latency of the deployed daemon, with or without ``gateway.phase_lock``.
* ``sensor``: that sensor process.
* ``sub``: a subscriber of the daemon's three per-cycle streams in its own process, for
  the CPU the cycle's puts cost with a subscriber on the other end (``bench.perf.publish_cpu``).
* ``foxglove-client``: a Foxglove WebSocket client (the ``foxglove.sdk.v1`` subprotocol, the ``websockets`` library)
  of a ``proprio foxglove`` bridge that subscribes to every channel it advertises, as the
  Foxglove app does, and prints what it received: the dashboard whose cost
  ``bench.perf.dashboard_cost`` measures.
* ``loop``: a bare fixed-rate loop — the daemon's :class:`gateway.loop.FixedRateLoop`
  and :class:`gateway.loop.WallClock` with the same spin, timer slack and GIL switch interval, and a
  step that does nothing — printing its lateness percentiles as JSON: the jitter
  baseline.

``--own-core CPU`` (``gateway`` and ``loop``): the daemon alone on that CPU
(``gateway.cpu_affinity``: all its threads), with ``--realtime`` its cycle's SCHED_FIFO
priority, and the rest of the run — the sensor process, the benchmark's subscriber — on the
other CPUs: what ``isolcpus`` and ``gateway.cpu_affinity`` give on a real PC, as far as a
machine without an isolated core can show it (its kernel threads and interrupts still run
there).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from proprio.core.loop import CycleStats, FixedRateLoop, WallClock, set_thread_timer_slack
from proprio.core.wire import WRENCH
from proprio.core.zenoh_io import open_session, realtime_publisher

if TYPE_CHECKING:
    import subprocess

    import can

    from proprio.core.config.schema import Config

STAMP = struct.Struct("<q")


def other_cpus(own_core: int) -> set[int]:
    """The CPUs this process may use, but ``own_core``; a ValueError if none is left."""
    rest = os.sched_getaffinity(0) - {own_core}
    if own_core not in os.sched_getaffinity(0) or not rest:
        raise ValueError(f"--own-core {own_core}: needs that CPU and another among {sorted(os.sched_getaffinity(0))}")
    return rest


def run_pub(listen: str, key: str, rate_hz: float, seconds: float) -> None:
    session = open_session("peer", [listen], [])
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        pub = realtime_publisher(session, key)
        payload = bytearray(WRENCH.size)
        period = int(1e9 / rate_hz)

        def put_stamped(t_ns: int, dt_s: float, late: bool) -> None:
            STAMP.pack_into(payload, 0, time.time_ns())
            pub.put(bytes(payload))

        loop = FixedRateLoop(period, WallClock(50_000), put_stamped)
        loop.stop_event = stop
        print("ready", flush=True)
        timer = threading.Timer(seconds, stop.set)
        timer.daemon = True  # a SIGTERM before it fires must not leave the process waiting for it
        timer.start()
        loop.run()
    finally:
        session.close()


def run_sub(connect: str, prefix: str, seconds: float) -> None:
    """A subscriber of the daemon's three per-cycle streams (wrench, τ̂ext, joint state) under
    ``prefix``, as the haptic master's client: it prints ``first`` when the first wrench
    arrives, and on SIGTERM (or after ``seconds``) the samples it received per stream as JSON."""
    from proprio.core.zenoh_io import Keys, open_leaf_session

    keys = Keys(prefix)
    counts = {"wrench": 0, "tau_ext": 0, "joint_state": 0}
    first = threading.Event()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    def counter(name: str) -> Callable[[object], None]:
        def on(_sample: object) -> None:
            counts[name] += 1
            if name == "wrench" and not first.is_set():
                first.set()
                print("first", flush=True)

        return on

    session = open_leaf_session([connect], 30.0)
    try:
        subs = [
            session.declare_subscriber(key, counter(name))
            for name, key in (("wrench", keys.wrench), ("tau_ext", keys.tau_ext), ("joint_state", keys.joint_state))
        ]
        print("ready", flush=True)
        stop.wait(seconds)
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
    print(json.dumps(counts), flush=True)


FOXGLOVE_SUBPROTOCOL = "foxglove.sdk.v1"  # what the foxglove-sdk server speaks (docs/recording.md)


def run_foxglove_client(port: int, seconds: float) -> None:
    """Subscribe to every channel the bridge on ``port`` advertises; print ``subscribed N`` once
    subscribed, and on SIGTERM (or after ``seconds``) the binary messages received as JSON."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    received = 0
    deadline = time.monotonic() + seconds
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[FOXGLOVE_SUBPROTOCOL], open_timeout=30.0, close_timeout=2.0) as ws:  # type: ignore[list-item]
        channels: dict[int, str] = {}
        t_adv = time.monotonic() + 30.0
        while time.monotonic() < t_adv and not channels:
            m = ws.recv(timeout=5.0)
            if isinstance(m, str):
                msg = json.loads(m)
                if msg.get("op") == "advertise":
                    channels.update({int(c["id"]): str(c["topic"]) for c in msg["channels"]})
        if not channels:
            raise SystemExit("foxglove-client: the bridge advertised no channel")
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": k, "channelId": c} for k, c in enumerate(channels)]}))
        print(f"subscribed {len(channels)}", flush=True)
        while not stop.is_set() and time.monotonic() < deadline:
            try:
                m = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except ConnectionClosed:
                break
            if isinstance(m, bytes):
                received += 1
    print(json.dumps({"messages": received, "channels": len(channels)}), flush=True)


SENSOR_FRAMES_MAX_S = 40.0  # the longest stretch encoded before a run (~12 s of simulation here)


def _sensor_frames(cfg: Config, frames_s: float) -> list[list[can.Message]]:
    """The simulated arm's frames, tick by tick, for ``frames_s`` seconds (at most
    :data:`SENSOR_FRAMES_MAX_S`; replayed in a loop beyond), encoded before the run (the
    replay sends only).  Encoding costs about 0.3 ms a tick: a short run asks for a short
    stretch, not the longest."""
    import can

    from proprio.simulator.arm import SimulatedArm

    arm = SimulatedArm(cfg)
    ticks = max(1, int(min(frames_s, SENSOR_FRAMES_MAX_S) * cfg.simulator.frame_rate_hz))
    return [[can.Message(arbitration_id=fid, data=data, is_extended_id=False) for fid, data in arm.tick()[0]] for _ in range(ticks)]


def wire_time_s(msg: can.Message, bitrate_bps: float) -> float:
    """The time a classic CAN data frame occupies the wire (s): 47 bits of framing (67 with a
    29-bit id) plus 8 per data byte, bit stuffing not counted (so a lower bound)."""
    return ((67 if msg.is_extended_id else 47) + 8 * msg.dlc) / bitrate_bps


def _sensor_loop(cfg: Config, bus: can.BusABC, frames_s: float, sensor_ppm: float, stop: threading.Event, bitrate_bps: float = 0.0) -> FixedRateLoop:
    """A loop sending one tick of frames per sensor period; its clock runs ``sensor_ppm`` fast.
    ``bitrate_bps`` > 0: each frame is sent no earlier than its slot on a bus of that bit rate
    (from when the tick's first frame was out, the wire time of the frames before it), as a
    CAN bus serializes a node's frames (a 6-joint tick of 8-byte frames takes ~0.67 ms at
    1 Mbit/s).  Sleeps, not spins (a spinning sensor would take a core from the daemon on
    this 2-core machine): a frame woken late leaves less than a wire time to the next.
    0: the tick's frames back to back.  ``frames_s``: the stretch it replays (s)."""
    import can

    recorded = _sensor_frames(cfg, frames_s)
    tick0 = recorded[0]  # every tick has the same frames (ids, lengths)
    offsets_s = [sum(wire_time_s(m, bitrate_bps) for m in tick0[:i]) if bitrate_bps > 0 else 0.0 for i in range(len(tick0))]
    k = [0]
    monotonic = time.monotonic

    def send(t_ns: int, dt_s: float, late: bool) -> None:
        t0 = 0.0
        for i, (msg, off) in enumerate(zip(recorded[k[0] % len(recorded)], offsets_s)):
            if i > 0:
                wait = t0 + off - monotonic()
                if wait > 0.0:
                    time.sleep(wait)  # never early; on this VM late by the wake-up (tens of µs)
            try:
                bus.send(msg)
            except can.CanError:  # the daemon is gone (or its socket full): the frame is lost, as on a bus
                pass
            if i == 0:
                t0 = monotonic()  # the others in their slots after the first is out
        k[0] += 1

    loop = FixedRateLoop(int(round(1e9 / cfg.simulator.frame_rate_hz / (1.0 + sensor_ppm * 1e-6))), WallClock(0), send)
    loop.stop_event = stop
    return loop


def run_sensor(config: str, channel: str, seconds: float, sensor_ppm: float, bitrate_bps: float = 0.0, frames_s: float | None = None) -> None:
    """The sensor as its own process: frames to the daemon's datagram socket at ``channel``
    for ``seconds``, replaying a stretch of ``frames_s`` (default: ``seconds`` + 5 s)."""
    from proprio.core.config import load_config
    from proprio.drivers.dgram_bus import DatagramBus

    cfg = load_config(config)
    bus = DatagramBus(channel, bind=False)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    set_thread_timer_slack(1000)  # its sleeps between frames: 1 µs slack, not the kernel's 50
    loop = _sensor_loop(cfg, bus, seconds + 5.0 if frames_s is None else frames_s, sensor_ppm, stop, bitrate_bps)
    print("ready", flush=True)
    timer = threading.Timer(seconds, stop.set)
    timer.daemon = True
    timer.start()
    try:
        loop.run()
    finally:
        bus.shutdown()


def _stop_sensor(peer: subprocess.Popen[str]) -> None:
    """End a sensor process this process started: SIGTERM, then SIGKILL after 5 s."""
    import subprocess

    peer.terminate()
    try:
        peer.wait(5.0)
    except subprocess.TimeoutExpired:
        peer.kill()
        peer.wait(5.0)


def run_gateway(
    config: str,
    listen: str,
    seconds: float,
    phase_lock: bool,
    sensor_ppm: float,
    sensor: str,
    busy_wait: bool = False,
    bitrate_bps: float = 0.0,
    rate_hz: float | None = None,
    own_core: int | None = None,
    realtime: int = 0,
    frames_s: float | None = None,
) -> None:
    """The daemon (no simulator thread) and a replaying sensor: another process on a datagram
    socket, or a thread on the same virtual bus.  The sensor's clock runs ``sensor_ppm`` fast
    against the host's, as a real one drifts: over a run its frames slide through every phase
    of the cycle's grid.  ``rate_hz``: the cycle's rate instead of the config's (the sensor
    keeps its own).  ``own_core``: the daemon alone on that CPU (``gateway.cpu_affinity``),
    the sensor on the others; ``realtime``: the cycle's ``gateway.realtime_priority``;
    ``frames_s``: the stretch the sensor replays (default: ``seconds`` + 5 s, at most 40 s)."""
    frames_s = seconds + 5.0 if frames_s is None else frames_s
    import subprocess
    import tempfile
    from dataclasses import replace
    from pathlib import Path

    import can

    from proprio.core.config import load_config
    from proprio.gateway.daemon import Gateway

    cfg = load_config(config)
    cfg = replace(
        cfg,
        gateway=replace(
            cfg.gateway, rate_hz=rate_hz or cfg.gateway.rate_hz, phase_lock=replace(cfg.gateway.phase_lock, enabled=phase_lock, busy_wait=busy_wait)
        ),
    )
    sensor_cpus: set[int] | None = None
    if own_core is not None:  # the daemon moves itself there when its cycle starts (run())
        sensor_cpus = other_cpus(own_core)
        cfg = replace(cfg, gateway=replace(cfg.gateway, cpu_affinity=(own_core,)))
    if realtime:
        cfg = replace(cfg, gateway=replace(cfg.gateway, realtime_priority=realtime))
    stop = threading.Event()
    tmp = tempfile.TemporaryDirectory(prefix="proprio-perf-")
    if sensor == "process":
        from proprio.drivers.dgram_bus import DatagramBus

        path = str(Path(tmp.name) / "can.sock")
        gw = Gateway(cfg, listen=[listen], embed_sim=False, status_sink=lambda line: None, bus_factory=lambda: DatagramBus(path, bind=True))
    else:
        channel = f"perf-sensor-{time.monotonic_ns()}"
        cfg = replace(cfg, can=replace(cfg.can, interface="virtual", channel=channel))
        gw = Gateway(cfg, listen=[listen], embed_sim=False, status_sink=lambda line: None)
        sensor_bus = can.Bus(interface="virtual", channel=channel)
        sensor_loop = _sensor_loop(cfg, sensor_bus, frames_s, sensor_ppm, stop)

    def stop_all(*_: object) -> None:
        stop.set()
        gw.request_stop()

    signal.signal(signal.SIGTERM, stop_all)
    gw.start()  # opens the bus: the sensor's socket exists from here
    peer: subprocess.Popen[str] | None = None
    th: threading.Thread | None = None
    if sensor == "process":
        peer = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "proprio.bench.perf_peer",
                "sensor",
                "--config",
                config,
                "--channel",
                path,
                "--seconds",
                f"{seconds:g}",
                "--sensor-ppm",
                f"{sensor_ppm:g}",
                "--bitrate",
                f"{bitrate_bps:g}",
                "--frames-s",
                f"{frames_s:g}",
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        if sensor_cpus is not None:  # before it starts a thread (its interpreter is still starting)
            os.sched_setaffinity(peer.pid, sensor_cpus)
        assert peer.stdout is not None
        if peer.stdout.readline().strip() != "ready":
            gw.close()
            raise SystemExit("the sensor process failed to start")
    else:
        th = threading.Thread(target=sensor_loop.run, name="sensor", daemon=True)
        th.start()
    print("ready", flush=True)
    timer = threading.Timer(seconds, stop_all)
    timer.daemon = True  # a SIGTERM before it fires must not leave the process waiting for it
    timer.start()
    try:
        gw.run()
    finally:
        stop.set()
        if peer is not None:
            _stop_sensor(peer)
        if th is not None:
            th.join(2.0)
            sensor_bus.shutdown()
        gw.close()
        tmp.cleanup()


def run_loop(
    rate_hz: float,
    spin_us: float,
    seconds: float,
    timer_slack_us: float,
    own_core: int | None = None,
    realtime: int = 0,
    sensor_config: str | None = None,
    sensor_ppm: float = 100.0,
    bitrate_bps: float = 0.0,
) -> None:
    """``own_core`` / ``realtime``: the loop's CPU and SCHED_FIFO priority, as the daemon's cycle's.
    ``sensor_config``: the sensor process beside the loop, as beside the fed daemon (its frames
    to this process's datagram socket, which each cycle empties without decoding): the
    benchmark's stand-in for the CAN hardware wakes six times a tick on these two vCPUs, and a
    baseline without it credits that load to the daemon (measured, eight alternating rounds
    of 8 s: this loop's p99 lateness 4.9 µs alone, 17.1 µs with the sensor
    beside it, median of the rounds, worse in all eight; the daemon 3.0 unfed, 9.9 fed)."""
    import subprocess
    import tempfile
    from pathlib import Path

    sink: socket.socket | None = None
    peer: subprocess.Popen[str] | None = None
    tmp: tempfile.TemporaryDirectory[str] | None = None
    drained = [0]
    if sensor_config is not None:
        tmp = tempfile.TemporaryDirectory(prefix="proprio-perf-")
        path = str(Path(tmp.name) / "can.sock")
        sink = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sink.bind(path)
        sink.setblocking(False)
        peer = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "proprio.bench.perf_peer",
                "sensor",
                "--config",
                sensor_config,
                "--channel",
                path,
                "--seconds",
                f"{seconds + 5:g}",
                "--sensor-ppm",
                f"{sensor_ppm:g}",
                "--bitrate",
                f"{bitrate_bps:g}",
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        if own_core is not None:
            os.sched_setaffinity(peer.pid, other_cpus(own_core))
        assert peer.stdout is not None
        if peer.stdout.readline().strip() != "ready":
            raise SystemExit("the sensor process failed to start")
    try:
        _run_loop(rate_hz, spin_us, seconds, timer_slack_us, own_core, realtime, sink, drained)
    finally:
        if peer is not None:
            _stop_sensor(peer)
        if sink is not None:
            sink.close()
        if tmp is not None:
            tmp.cleanup()


def _run_loop(
    rate_hz: float, spin_us: float, seconds: float, timer_slack_us: float, own_core: int | None, realtime: int, sink: socket.socket | None, drained: list[int]
) -> None:
    if own_core is not None:
        other_cpus(own_core)  # the same check as the daemon's
        os.sched_setaffinity(0, {own_core})
    realtime_error = None
    if realtime:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(realtime))
        except OSError as e:  # as the daemon: denied = normal scheduling, reported
            realtime_error, realtime = f"{type(e).__name__}: {e}", 0
    if sys.getswitchinterval() > 0.001:
        sys.setswitchinterval(0.001)  # as the daemon
    if timer_slack_us > 0:
        set_thread_timer_slack(int(round(timer_slack_us * 1e3)))  # as the daemon's cycle thread
    stats = CycleStats()

    step: Callable[[int, float, bool], None] = lambda t, dt, late: None  # noqa: E731
    if sink is not None:
        recv = sink.recv

        def step(t_ns: int, dt_s: float, late: bool) -> None:  # the tick's frames, emptied (EAGAIN ends it, as the ingest's drain)
            try:
                while True:
                    recv(64)
                    drained[0] += 1
            except BlockingIOError:
                pass

    loop = FixedRateLoop(int(1e9 / rate_hz), WallClock(int(spin_us * 1000)), step, stats)
    loop.run(int(seconds * rate_hz))
    p50, p99 = stats.lateness_percentiles()
    print(
        json.dumps(
            {
                "cycles": stats.cycles,
                "overruns": stats.overruns,
                "lateness_us": {"p50": p50, "p99": p99, "max": stats.max_lateness_us},
                "deadline_to_end_us": stats.response.summary(),  # deadline → the end of its step (the loop records it)
                "cpus": sorted(os.sched_getaffinity(0)),
                "realtime_priority": realtime,
                "realtime_error": realtime_error,
                "sensor_beside": sink is not None,
                "sensor_frames_drained": drained[0],
            }
        ),
        flush=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.perf_peer")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("pub")
    p.add_argument("--listen", required=True)
    p.add_argument("--key", required=True)
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--seconds", type=float, default=10.0)
    p = sub.add_parser("sub")
    p.add_argument("--connect", required=True)
    p.add_argument("--prefix", required=True, help="the daemon's key prefix")
    p.add_argument("--seconds", type=float, default=60.0)
    p = sub.add_parser("loop")
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--spin-us", type=float, default=50.0)
    p.add_argument("--timer-slack-us", type=float, default=0.0, help="the loop thread's timer slack (0: the kernel's default)")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--own-core", type=int, default=None, help="the loop on this CPU")
    p.add_argument("--realtime", type=int, default=0, help="the loop's SCHED_FIFO priority (0: normal scheduling)")
    p.add_argument(
        "--sensor-config", default=None, help="run the sensor process beside the loop (its frames emptied each cycle, not decoded), as beside the fed daemon"
    )
    p.add_argument("--sensor-ppm", type=float, default=100.0)
    p.add_argument("--bitrate", type=float, default=0.0, help="the sensor's frames spaced by their wire time at this bit rate (bit/s); 0: back to back")
    p = sub.add_parser("gateway")
    p.add_argument("--config", required=True)
    p.add_argument("--listen", required=True)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--phase-lock", action="store_true")
    p.add_argument("--sensor-ppm", type=float, default=100.0, help="the sensor clock's drift against the host's")
    p.add_argument("--busy-wait", action="store_true", help="gateway.phase_lock.busy_wait")
    p.add_argument(
        "--sensor",
        choices=("process", "thread"),
        default="process",
        help="the sensor: its own process (frames through the kernel) or a thread on the virtual bus",
    )
    p.add_argument("--bitrate", type=float, default=0.0, help="the sensor process's frames spaced by their wire time at this bit rate (bit/s); 0: back to back")
    p.add_argument("--rate", type=float, default=None, help="the cycle's rate (Hz) instead of the config's")
    p.add_argument("--own-core", type=int, default=None, help="the daemon alone on this CPU (gateway.cpu_affinity: all its threads), the sensor on the others")
    p.add_argument("--realtime", type=int, default=0, help="the cycle's SCHED_FIFO priority (gateway.realtime_priority; 0: the config's)")
    p.add_argument("--frames-s", type=float, default=None, help="the stretch of frames the sensor replays in a loop (s; default: --seconds + 5, at most 40)")
    p = sub.add_parser("foxglove-client")
    p.add_argument("--port", type=int, required=True, help="the bridge's WebSocket port on 127.0.0.1")
    p.add_argument("--seconds", type=float, default=60.0)
    p = sub.add_parser("sensor")
    p.add_argument("--config", required=True)
    p.add_argument("--channel", required=True, help="the daemon's datagram socket")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--sensor-ppm", type=float, default=100.0)
    p.add_argument("--bitrate", type=float, default=0.0, help="frames spaced by their wire time at this bit rate (bit/s); 0: back to back")
    p.add_argument("--frames-s", type=float, default=None, help="the stretch of frames replayed in a loop (s; default: --seconds + 5, at most 40)")
    a = ap.parse_args()
    if a.cmd == "pub":
        run_pub(a.listen, a.key, a.rate, a.seconds)
    elif a.cmd == "gateway":
        run_gateway(a.config, a.listen, a.seconds, a.phase_lock, a.sensor_ppm, a.sensor, a.busy_wait, a.bitrate, a.rate, a.own_core, a.realtime, a.frames_s)
    elif a.cmd == "sub":
        run_sub(a.connect, a.prefix, a.seconds)
    elif a.cmd == "sensor":
        run_sensor(a.config, a.channel, a.seconds, a.sensor_ppm, a.bitrate, a.frames_s)
    elif a.cmd == "foxglove-client":
        run_foxglove_client(a.port, a.seconds)
    else:
        run_loop(a.rate, a.spin_us, a.seconds, a.timer_slack_us, a.own_core, a.realtime, a.sensor_config, a.sensor_ppm, a.bitrate)


if __name__ == "__main__":
    main()
