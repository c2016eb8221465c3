"""``proprio bench perf``: latency, jitter, throughput and memory, each next to its baseline.

Everything is measured in one run on this machine, and every figure that depends
on the machine is shown beside a baseline measured in the same run:

1. **Estimator CPU** per step (µs, p50/p99) for each estimator and reference robot,
   broken down as the cycle runs it: decode (the cycle's frames through the ingest),
   actuator model (joint state from positions and pressures/currents), dynamics (the
   estimator), wrench map, pack (the wire-format messages).
2. **End-to-end latency**: from a CAN frame's receive timestamp (the newest frame a
   wrench is computed from: its ``sample_time_ns``) to the wrench received by a Zenoh
   subscriber in this (another) process, against a bare Zenoh publisher → subscriber
   hop between two processes with the gateway's session settings and QoS.  Measured
   on the daemon as deployed (no simulator thread in its process; a sensor process
   replays frames on its own clock, 100 ppm off the host's like a real one, each frame no
   earlier than its slot on a 1 Mbit/s bus, through the kernel with the kernel's receive
   timestamp), with the cycle's grid free-running and with ``gateway.phase_lock`` (asleep
   and busy-waiting); with the sensor as a thread of the daemon (frames back to back on
   the virtual bus); and with the simulator embedded (``make run``).
3. **Cycle timing** of the daemon at 1 kHz (lateness p50/p99, overruns) against a bare
   loop with the same scheduling (:mod:`bench.perf_peer`), in alternating pairs (the
   median pair's ratio is reported).
4. **Ingest**: the highest frame rate the drivers decode with zero loss and without
   falling behind (python-can ``virtual`` bus, a sender thread, the ingest drained
   once per 1 ms cycle).
5. **Control rate**: the highest of 1, 2, 4 kHz the daemon as deployed (fed by the sensor
   process, the default free-running grid) sustains with < 0.1 % overruns, each next to a
   bare loop at the same rate; and the same with the simulator embedded.
6. **Memory**: the daemon's RSS at steady state and its slope.
7. **Dashboards**: what ``proprio watch`` and ``proprio foxglove`` (with a WebSocket client
   subscribed to every channel) cost the 1 kHz cycle at their default rate: overruns and
   deadline → wrench put beside a run without them, and their own CPU.

``--quick`` shortens every phase (CI: no assertions on timings).
"""

from __future__ import annotations

import json
import os
import platform
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from proprio.bench.perf_peer import other_cpus
from proprio.core.config import load_config, reference_config_dir
from proprio.core.config.schema import Config
from proprio.core.loop import set_process_affinity, thread_ids
from proprio.estimator import kernels
from proprio.estimator.base import ESTIMATOR_NAMES

ESTIMATORS = ESTIMATOR_NAMES
ROBOTS = ("grips6", "pallet4")
RATES_HZ = (1000.0, 2000.0, 4000.0)
OWN_CORE_PRIORITY = 50  # the rate sweep's own-core rows: the cycle's SCHED_FIFO priority (and the bare loop's)
INGEST_RATES_FPS = (2000, 4000, 8000, 16000, 32000, 64000)
# the jitter pairs of a full run: five, each side 9 s, so that the daemon's lateness ring
# (8192 cycles, 8.2 s at 1 kHz) holds cycles of its measured window only, not its start-up
JITTER_PAIRS = 5
JITTER_PAIR_S = 9.0
Say = Callable[[str], None]


def _die_with_parent() -> None:
    """``preexec_fn`` of every process this benchmark starts: SIGTERM it when the benchmark's
    process dies, even by SIGKILL (a test's timeout), so no daemon outlives the run (Linux
    ``prctl(PR_SET_PDEATHSIG)``; elsewhere a no-op)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _pct(a: list[float] | np.ndarray) -> dict[str, float]:
    x = np.asarray(a, dtype=float)
    if x.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    p50, p99 = np.percentile(x, [50, 99])
    return {"p50": float(p50), "p99": float(p99), "max": float(x.max()), "n": int(x.size)}


# ----------------------------------------------------------------- 1. estimator CPU
def _recorded_stretch(cfg: Config, cycles: int) -> tuple[list[list[Any]], Any]:
    """``cycles`` ticks of the simulated arm's frames (stamped 1 ms apart from t = 1.8e9 s)
    and a fresh :class:`gateway.pipeline.Pipeline` to feed them to, as the daemon builds it."""
    import can

    from proprio.core import build
    from proprio.core.pipeline import Pipeline
    from proprio.core.tare import TareControl
    from proprio.simulator.arm import SimulatedArm

    arm = SimulatedArm(cfg)
    frames = [[can.Message(arbitration_id=i, data=d, timestamp=1.8e9 + k * 1e-3, is_extended_id=False) for i, d in arm.tick()[0]] for k in range(cycles)]
    stage = build.build_stage(cfg)
    pipe = Pipeline(
        build.build_ingest(cfg), build.build_joint_state_builder(cfg), stage, TareControl(stage, 1), cfg.can.stale_after_ms * 1e-3, cfg.can.error_hold_ms * 1e-3
    )
    return frames, pipe


def estimator_cpu(cfg: Config, kind: str, cycles: int) -> dict[str, Any]:
    """Per-step CPU of the daemon's cycle parts, on a recorded stretch of the simulated arm."""
    from dataclasses import replace

    cfg = replace(cfg, estimator=replace(cfg.estimator, kind=kind))  # type: ignore[arg-type]
    warm = 300
    frames, pipe = _recorded_stretch(cfg, cycles + warm)
    ingest, builder, stage = pipe.ingest, pipe.builder, pipe.stage
    store, est, wm = ingest.store, stage.estimator, stage.wrench_map
    parts: dict[str, list[float]] = {k: [] for k in ("decode", "actuators", "dynamics", "wrench_map", "pack", "step")}
    clock = time.perf_counter_ns
    handle = ingest.handle
    for k, fr in enumerate(frames):
        now = 1.8e9 + k * 1e-3 + 3e-4
        t0 = clock()
        for m in fr:
            handle(m)
        t1 = clock()
        builder.update(store.position_history, store.p_a_pa, store.p_b_pa, store.current_a)
        t2 = clock()
        est.update(builder.q_rad, builder.dq_rad_s, builder.tau_m_nm, 1e-3)
        t3 = clock()
        wm.update(builder.q_rad, est.tau_ext_nm)
        t4 = clock()
        pipe.step(
            now, 1e-3, False, False
        )  # the whole step as the daemon runs it; the parts above were extra calls on the same state, for the breakdown only (the estimate itself is not used)
        t5 = clock()
        pipe.pack(int(now * 1e9))
        t6 = clock()
        if k >= warm:
            parts["decode"].append((t1 - t0) / 1e3)
            parts["actuators"].append((t2 - t1) / 1e3)
            parts["dynamics"].append((t3 - t2) / 1e3)
            parts["wrench_map"].append((t4 - t3) / 1e3)
            parts["step"].append((t5 - t4) / 1e3)
            parts["pack"].append((t6 - t5) / 1e3)
    out = {k: _pct(v) for k, v in parts.items()}
    # the estimator step as the issue counts it: actuator model + dynamics + wrench map
    est_step = np.array(parts["actuators"]) + np.array(parts["dynamics"]) + np.array(parts["wrench_map"])
    out["estimator_step"] = _pct(est_step)
    out["cycle_total"] = _pct(np.array(parts["decode"]) + np.array(parts["step"]) + np.array(parts["pack"]))
    return out


def ingest_cpu(cfg: Config, ticks: int) -> dict[str, Any]:
    """CPU to take one tick's frames (six for grips6) off a socket into the store, as the daemon
    does with the embedded simulator's datagram link (the way it reads SocketCAN): the compiled
    ingest reading its socket; python-can's receive with the kernel decoding each message (the
    path of a recorder tap or another bus); and the Python reference (python-can and
    drivers/ingest.py).  The same ticks go to the three, interleaved in one run (µs per drain)."""
    import can

    from proprio.core import build
    from proprio.drivers import kernel
    from proprio.drivers.dgram_bus import DatagramBus, frame_socket_pair
    from proprio.simulator.arm import SimulatedArm

    arm = SimulatedArm(cfg)
    templates = [[can.Message(arbitration_id=f, data=d, is_extended_id=False) for f, d in arm.tick()[0]] for _ in range(16)]  # counters 0..15
    ings = {"socket_compiled": build.build_ingest(cfg), "python_can_compiled_decode": build.build_ingest(cfg)}
    with kernel.reference():
        ings["python_reference"] = build.build_ingest(cfg)
    ings["python_can_compiled_decode"].tap = lambda msg: None  # a tap: python-can receives, the kernel decodes
    links = {k: frame_socket_pair() for k in ings}
    rx = {k: DatagramBus(k, sock=a) for k, (a, _) in links.items()}
    tx = {k: DatagramBus(k, sock=b) for k, (_, b) in links.items()}
    us: dict[str, list[float]] = {k: [] for k in ings}
    clock = time.perf_counter_ns
    try:
        for t in range(ticks + 200):
            for k in ings:
                for m in templates[t % 16]:
                    tx[k].send(m)
            for k, ing in ings.items():
                t0 = clock()
                n = ing.drain(rx[k])
                dt_us = (clock() - t0) / 1e3
                if n != len(templates[0]):
                    raise RuntimeError(f"ingest_cpu: {k} drained {n} frames of {len(templates[0])}")
                if t >= 200:
                    us[k].append(dt_us)
    finally:
        for bus in (*rx.values(), *tx.values()):
            bus.shutdown()
    out: dict[str, Any] = {k: _pct(v) for k, v in us.items()}
    out["frames_per_tick"] = len(templates[0])
    out["compiled"] = ings["socket_compiled"].compiled
    out["speedup_p50"] = out["python_reference"]["p50"] / out["socket_compiled"]["p50"]
    return out


def publish_cpu(cfg: Config, cycles: int) -> dict[str, Any]:
    """CPU of the cycle's three puts, as the daemon declares them (the wrench express, τ̂ext and
    the joint state batched; drop, real-time priority) from a listening peer session, with a
    subscriber of all three in another process (``perf_peer sub``): one put of each per ms,
    asleep between, the payloads a recorded stretch's messages (µs per put).  The publish part
    of the cycle's breakdown; what the hop then takes is the latency rows'."""
    import select

    from proprio.core.zenoh_io import Keys, open_session, realtime_publisher

    frames, pipe = _recorded_stretch(cfg, 50)
    _timed_steps(pipe, frames, 0, len(frames), None, pack=False)  # the pipeline's state after a stretch
    joint, wrench, tau = pipe.pack(int((1.8e9 + len(frames) * 1e-3) * 1e9))
    if joint is None or wrench is None or tau is None:
        raise RuntimeError("publish_cpu: the recorded stretch produced no messages to put")
    keys = Keys(cfg.gateway.zenoh.key_prefix)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    session = open_session("peer", [endpoint], [])
    sub = None
    us: dict[str, list[float]] = {"wrench_express": [], "tau_ext_batched": [], "joint_state_batched": [], "all_three": []}
    try:
        pubs = (
            realtime_publisher(session, keys.wrench),
            realtime_publisher(session, keys.tau_ext, express=False),
            realtime_publisher(session, keys.joint_state, express=False),
        )
        sub = subprocess.Popen(
            [sys.executable, "-m", "proprio.bench.perf_peer", "sub", "--connect", endpoint, "--prefix", keys.prefix, "--seconds", f"{cycles * 1e-3 + 60:g}"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert sub.stdout is not None
        if sub.stdout.readline().strip() != "ready":
            raise RuntimeError(f"the subscriber failed: {sub.stderr.read() if sub.stderr else ''}")
        deadline = time.monotonic() + 30.0  # put until the subscriber has its first wrench (routes up), then 200 more
        warmup = 0
        while not select.select([sub.stdout], [], [], 0)[0]:
            if time.monotonic() > deadline or sub.poll() is not None:
                raise RuntimeError("publish_cpu: the subscriber received nothing")
            pubs[0].put(wrench)
            warmup += 1
            time.sleep(1e-3)
        if sub.stdout.readline().strip() != "first":
            raise RuntimeError("publish_cpu: the subscriber said something else than 'first'")
        clock = time.perf_counter_ns
        sent = 0
        for k in range(cycles + 200):
            time.sleep(1e-3)  # as the cycle: asleep between, the caches cold
            t0 = clock()
            pubs[0].put(wrench)
            t1 = clock()
            pubs[1].put(tau)
            t2 = clock()
            pubs[2].put(joint)
            t3 = clock()
            sent += 1
            if k >= 200:
                us["wrench_express"].append((t1 - t0) / 1e3)
                us["tau_ext_batched"].append((t2 - t1) / 1e3)
                us["joint_state_batched"].append((t3 - t2) / 1e3)
                us["all_three"].append((t3 - t0) / 1e3)
        time.sleep(0.2)  # the batched streams' last batch out
        sub.send_signal(signal.SIGTERM)
        out_text, _ = sub.communicate(timeout=30.0)
        received = json.loads(out_text.strip().splitlines()[-1])
    finally:
        if sub is not None and sub.poll() is None:
            stop_process(sub)
        session.close()
    out: dict[str, Any] = {k: _pct(v) for k, v in us.items()}
    out["sent_each"] = sent  # after the first wrench arrived
    out["wrench_warmup_puts"] = warmup  # the wrenches put before it, which the subscriber's count includes
    out["received"] = received  # a put under congestion is dropped, not queued (as the daemon's): fewer may arrive
    out["payload_bytes"] = {"wrench": len(wrench), "tau_ext": len(tau), "joint_state": len(joint)}
    return out


def _timed_steps(pipe: Any, frames: list[list[Any]], first: int, count: int, between: Callable[[], None] | None, pack: bool = True) -> list[float]:
    """Ticks ``first`` … ``first + count − 1`` of a recorded stretch: each tick's frames handled,
    then ``pipe.step`` timed (µs, returned), then the messages packed (``pack``) and
    ``between()`` run before the next tick (None: straight on)."""
    clock = time.perf_counter_ns
    ingest = pipe.ingest
    us = []
    for k in range(first, first + count):
        for m in frames[k]:
            ingest.handle(m)
        now = 1.8e9 + k * 1e-3 + 3e-4
        t0 = clock()
        pipe.step(now, 1e-3, False, False)
        us.append((clock() - t0) / 1e3)
        if pack:
            pipe.pack(int(now * 1e9))
        if between is not None:
            between()
    return us


def paced_step(cfg: Config, cycles: int, timer_slack_us: float) -> dict[str, Any]:
    """The pipeline step (grips6, the config's estimator) timed back to back, then once per
    millisecond with the thread asleep between steps (as the daemon's cycle runs), then once
    per millisecond busy-waiting between steps: what sleeping costs the next step (caches,
    and on a VM the halted vCPU) — the daemon pays the paced figure, not the tight one;
    and, as the compiled kernels' baseline, the Python reference back to back."""
    from proprio.core.loop import set_thread_timer_slack, thread_timer_slack_ns

    warm = 300
    frames, pipe = _recorded_stretch(cfg, warm + 3 * cycles)
    slack_before_ns = thread_timer_slack_ns()
    set_thread_timer_slack(int(round(timer_slack_us * 1e3)))  # as the daemon's cycle thread; restored below
    clock = time.perf_counter_ns

    def asleep() -> None:
        time.sleep(0.0009)

    def busy() -> None:
        until = clock() + 900_000
        while clock() < until:
            pass

    out: dict[str, Any] = {}
    k = 0
    for mode, count, between in (("warm-up", warm, None), ("back_to_back", cycles, None), ("paced_asleep", cycles, asleep), ("paced_busy", cycles, busy)):
        us = _timed_steps(pipe, frames, k, count, between)
        k += count
        if mode != "warm-up":
            out[mode] = _pct(us)
    # the same-run baseline of the compiled kernels: the Python reference, back to back
    with kernels.reference():
        frames_py, pipe_py = _recorded_stretch(cfg, warm + cycles)
    out["back_to_back_python_reference"] = _pct(_timed_steps(pipe_py, frames_py, 0, warm + cycles, None, pack=False)[warm:])
    out["compiled"] = bool(pipe.builder.compiled and pipe.stage.wrench_map.compiled)  # the reference is not, by construction
    if slack_before_ns > 0:
        set_thread_timer_slack(slack_before_ns)  # the benchmark's later phases (and threads) keep their own
    return out


# ----------------------------------------------------------------- daemon and peers as processes
class Daemon:
    """``proprio run`` on a free loopback port (embedded simulator, virtual bus)."""

    def __init__(self, config: Path, rate_hz: float, extra: list[str] | None = None) -> None:
        self.endpoint = f"tcp/127.0.0.1:{_free_port()}"
        args = [
            sys.executable,
            "-m",
            "proprio.cli",
            "run",
            "--config",
            str(config),
            "--listen",
            self.endpoint,
            "--set",
            f"gateway.rate_hz={rate_hz:g}",
            *(extra or []),
        ]
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, preexec_fn=_die_with_parent)

    def rss_mb(self) -> float:
        """The daemon's own resident memory (MB)."""
        return _rss_mb(self.proc.pid)

    def children_rss_mb(self) -> float:
        """The resident memory of the daemon's children (MB): the embedded simulator's process."""
        try:
            kids = Path(f"/proc/{self.proc.pid}/task/{self.proc.pid}/children").read_text().split()
        except OSError:
            return float("nan")
        return float(sum(_rss_mb(int(k)) for k in kids))

    def stop(self) -> int | None:
        return stop_process(self.proc, 15.0)


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def stop_process(p: subprocess.Popen[str], timeout_s: float = 10.0) -> int | None:
    """SIGTERM a process this benchmark started, SIGKILL it if it does not exit in time; its exit code."""
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
    try:
        p.wait(timeout_s)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(5)
    return p.returncode


def _client(endpoint: str, prefix: str) -> Any:
    from proprio.core.client import GatewayClient

    return GatewayClient([endpoint], prefix, history=200_000, connect_timeout_s=60.0)


def _wait(pred: Callable[[], Any], timeout_s: float, what: str, proc: subprocess.Popen[str] | None = None) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"process exited ({proc.returncode}) while waiting for {what}: {proc.stderr.read() if proc.stderr else ''}")
        time.sleep(0.1)
    raise TimeoutError(f"timed out after {timeout_s:g} s waiting for {what}")


def _status_after(client: Any, t_wall_ns: int, proc: subprocess.Popen[str], timeout_s: float = 10.0) -> dict[str, Any]:
    """The first status the daemon built after ``t_wall_ns`` (``time.time_ns``): its queryable
    answers with the monitor's last build, up to a status period old, so the status asked for
    at a window's edge may count cycles from before it."""
    return _wait(lambda: (st := client.status()) is not None and st["time_ns"] >= t_wall_ns and st, timeout_s, "a status built after the window's edge", proc)


def _window(st0: dict[str, Any], st1: dict[str, Any]) -> dict[str, Any]:
    """The cycle counts between two statuses (the window), and whether the later one's
    lateness percentiles come from cycles inside it only (its ring holds no more cycles than
    the window ran): else they include the cycles before it, start-up and connection among them."""
    cycles = st1["cycles"] - st0["cycles"]
    overruns = st1["overruns"] - st0["overruns"]
    samples = st1["lateness_us"].get("samples")
    return {
        "cycles": cycles,
        "overruns": overruns,
        "overrun_pct": 100.0 * overruns / max(cycles, 1),
        "missed_cycles": st1["missed_cycles"] - st0["missed_cycles"],
        "lateness_window_only": samples is not None and samples <= cycles,
        "overruns_since_start": st1["overruns"],
        "cycles_since_start": st1["cycles"],
    }


def daemon_run(
    config: Path,
    cfg: Config,
    seconds: float,
    rss_every_s: float,
    say: Say,
    embedded_sim: bool = True,
    phase_lock: bool = False,
    realtime: tuple[int, int] | None = None,
    extra_set: tuple[str, ...] = (),
) -> dict[str, Any]:
    """One daemon at its configured rate: end-to-end latency, cycle timing, RSS over time.
    ``extra_set``: ``KEY=VALUE`` config overrides.

    ``embedded_sim=False``: the daemon as deployed on a real bus, without the simulator's
    process (on the host's in-process bus no frames then arrive: every sample is flagged
    no_data; the cycle, the drain, packing and publishing run).  ``realtime``: SCHED_FIFO
    priorities (the cycle's, the simulator's), where the benchmark may grant them (root)."""
    extra = ([] if embedded_sim else ["--no-sim"]) + (["--set", "gateway.phase_lock.enabled=true"] if phase_lock else [])
    if realtime is not None:
        extra += ["--set", f"gateway.realtime_priority={realtime[0]}", "--set", f"simulator.realtime_priority={realtime[1]}"]
    for kv in extra_set:
        extra += ["--set", kv]
    d = Daemon(config, cfg.gateway.rate_hz, extra)
    rss: list[tuple[float, float]] = []
    rss_children: list[float] = []
    try:
        with _client(d.endpoint, cfg.gateway.zenoh.key_prefix) as client:
            if embedded_sim:
                _wait(lambda: (w := client.latest()) is not None and w.valid, 90.0, "a valid wrench", d.proc)
            else:
                _wait(lambda: client.latest() is not None, 90.0, "a wrench", d.proc)
            st0 = _status_after(client, time.time_ns(), d.proc)
            client.clear()
            t0 = time.monotonic()
            next_rss = t0
            while time.monotonic() - t0 < seconds:
                if d.proc.poll() is not None:
                    raise RuntimeError(f"the daemon exited: {d.proc.stderr.read() if d.proc.stderr else ''}")
                if time.monotonic() >= next_rss:
                    rss.append((time.monotonic() - t0, d.rss_mb()))
                    rss_children.append(d.children_rss_mb())
                    next_rss += rss_every_s
                time.sleep(0.05)
            st1 = _status_after(client, time.time_ns(), d.proc)
            wrenches, _ = client.snapshot()
    finally:
        rc = d.stop()
    lat = [(t_rx - w.sample_time_ns) / 1e3 for t_rx, w in wrenches if w.valid]
    pub = [(t_rx - w.publish_time_ns) / 1e3 for t_rx, w in wrenches if w.valid]
    win = _window(st0, st1)
    t = np.array([a for a, _ in rss])
    m = np.array([b for _, b in rss])
    half = t >= t[-1] / 2 if len(t) else np.zeros(0, bool)
    slope = float(np.polyfit(t[half] / 60.0, m[half], 1)[0]) if half.sum() >= 3 else float("nan")
    out = {
        "rate_hz": cfg.gateway.rate_hz,
        "embedded_sim": embedded_sim,
        "realtime": st1.get("realtime", {}),
        "simulator": st1.get("simulator", {}),
        "phase_lock": st1.get("phase_lock", {"enabled": False}),
        "seconds": seconds,
        "received": len(wrenches),
        "latency_frame_to_subscriber_us": _pct(lat),
        "latency_publish_to_subscriber_us": _pct(pub),
        "lateness_us": st1["lateness_us"],
        "deadline_to_put_us": st1["deadline_to_put_us"],
        **win,
        "rss_mb": float(np.median(m[half])) if half.any() else float("nan"),
        "rss_slope_mb_per_min": slope,
        "rss_samples": [[float(a), float(b)] for a, b in rss],
        "rss_children_mb": float(np.median(np.array(rss_children)[half])) if half.any() else float("nan"),  # the simulator's process
        "exit_code": rc,
    }
    say(
        f"  daemon at {cfg.gateway.rate_hz:g} Hz {'with' if embedded_sim else 'without'} the embedded simulator for {seconds:g} s: frame→subscriber p50 {out['latency_frame_to_subscriber_us']['p50']:.0f} µs, lateness p99 {out['lateness_us']['p99']:.0f} µs, overruns {out['overrun_pct']:.3f} %, RSS {out['rss_mb']:.1f} MB"
    )
    return out


def deployed_latency(
    config: Path,
    cfg: Config,
    seconds: float,
    say: Say,
    phase_lock: bool,
    sensor: str = "process",
    busy_wait: bool = False,
    sensor_ppm: float = 100.0,
    bitrate_bps: float = 1.0e6,
    rate_hz: float | None = None,
    own_core: int | None = None,
    realtime: int = 0,
    dashboard: str | None = None,
) -> dict[str, Any]:
    """Frame → subscriber latency of the daemon as deployed (no simulator thread in its
    process; a sensor replays frames on its own drifting clock: another process whose frames
    cross the kernel, or a thread on the virtual bus), with or without the phase lock; the
    subscriber is this process.  ``own_core``: the daemon alone on that CPU, the sensor and
    this process (for the run) on the others; ``realtime``: the cycle's SCHED_FIFO priority;
    ``dashboard``: ``watch`` or ``foxglove`` (:data:`DASHBOARDS`) attached for the window."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    args = (
        [
            sys.executable,
            "-m",
            "proprio.bench.perf_peer",
            "gateway",
            "--config",
            str(config),
            "--listen",
            endpoint,
            "--seconds",
            f"{seconds + 60:g}",
            "--sensor-ppm",
            f"{sensor_ppm:g}",
            "--sensor",
            sensor,
            "--bitrate",
            f"{bitrate_bps:g}",
            "--frames-s",  # the window, the start-up's wait for a valid wrench and the lock's settling
            f"{seconds + 10:g}",
        ]
        + (["--rate", f"{rate_hz:g}"] if rate_hz else [])
        + (["--phase-lock"] if phase_lock else [])
        + (["--busy-wait"] if busy_wait else [])
    )
    args += (["--own-core", str(own_core)] if own_core is not None else []) + (["--realtime", str(realtime)] if realtime else [])
    mine = os.sched_getaffinity(0)
    rest = other_cpus(own_core) if own_core is not None else None  # a core not to be had fails here, before anything starts
    dash: dict[str, subprocess.Popen[str]] = {}
    dash_cpu: dict[str, float] = {}
    dash_received: dict[str, Any] = {}
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_die_with_parent)  # with every CPU: it places itself
    if rest is not None:
        set_process_affinity(rest)  # this process's subscriber off the daemon's core, for the run
    try:
        assert p.stdout is not None
        if p.stdout.readline().strip() != "ready":
            raise RuntimeError(f"the gateway peer failed: {p.stderr.read() if p.stderr else ''}")
        with _client(endpoint, cfg.gateway.zenoh.key_prefix) as client:
            _wait(lambda: (w := client.latest()) is not None and w.valid, 90.0, "a valid wrench", p)
            placement = _placement(p.pid, own_core) if own_core is not None else None
            if dashboard is not None:
                dash = attach_dashboard(dashboard, config, endpoint, seconds)
            time.sleep(1.0)  # the lock settles (~20 cycles at gain 0.05; 1 s is plenty)
            st0 = _status_after(client, time.time_ns(), p)  # the window's counts start here
            steal0 = cpu_steal_ms()  # over the window, as its counts
            cpu0 = {name: _cpu_s(q.pid) for name, q in dash.items()}
            client.clear()
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds:
                if p.poll() is not None:
                    raise RuntimeError(f"the gateway peer exited: {p.stderr.read() if p.stderr else ''}")
                for name, q in dash.items():
                    if q.poll() is not None:
                        raise RuntimeError(f"the dashboard's {name} exited ({q.returncode}): {q.stderr.read() if q.stderr else ''}")
                time.sleep(0.05)
            st = _status_after(client, time.time_ns(), p)
            steal = steal_between(steal0, cpu_steal_ms())
            window_s = time.monotonic() - t0
            dash_cpu = {name: 100.0 * (_cpu_s(q.pid) - cpu0[name]) / window_s for name, q in dash.items()}
            rss_mb = _rss_mb(p.pid)  # the daemon's at the end of the run (the sensor is its child process, not counted)
            wrenches, _ = client.snapshot()
    finally:
        for name, q in reversed(list(dash.items())):
            stop_process(q)
            if name == "foxglove_client" and q.stdout is not None:
                lines = [ln for ln in q.stdout.read().splitlines() if ln.startswith("{")]
                dash_received = json.loads(lines[-1]) if lines else {}
        rc = stop_process(p)
        if rest is not None:
            set_process_affinity(mine)
    lat = [(t_rx - w.sample_time_ns) / 1e3 for t_rx, w in wrenches if w.valid]
    pub = [(t_rx - w.publish_time_ns) / 1e3 for t_rx, w in wrenches if w.valid]
    wait = [(w.publish_time_ns - w.sample_time_ns) / 1e3 for _, w in wrenches if w.valid]
    out = {
        "phase_lock": st.get("phase_lock", {}),
        "busy_wait": busy_wait,
        "sensor": sensor,
        "sensor_ppm": sensor_ppm,
        "sensor_bitrate_bps": bitrate_bps if sensor == "process" else 0.0,
        "seconds": seconds,
        "received": len(wrenches),
        "valid": len(lat),
        "invalid_pct": 100.0 * (len(wrenches) - len(lat)) / max(len(wrenches), 1),  # the latency counts valid wrenches only
        "latency_frame_to_subscriber_us": _pct(lat),
        "latency_publish_to_subscriber_us": _pct(pub),
        "frame_to_publish_us": _pct(wait),
        "rate_hz": rate_hz or cfg.gateway.rate_hz,
        **_window(st0, st),
        "rss_mb": rss_mb,
        "steal_ms": steal,
        "lateness_us": st["lateness_us"],
        "deadline_to_put_us": st["deadline_to_put_us"],
        "work_us_max": st["work_us_max"],
        "exit_code": rc,
        "own_core": own_core,
        "placement": placement,
        "realtime": st.get("realtime", {}),
        "dashboard": dashboard,
        "dashboard_cpu_pct": dash_cpu,  # % of one core per process over the window
        "dashboard_received": dash_received,
    }
    where = (
        ""
        if own_core is None
        else f", the daemon alone on CPU {own_core}"
        + (f", its cycle at SCHED_FIFO {realtime} ({'granted' if out['realtime'].get('priority') else 'denied'})" if realtime else "")
    )
    say(
        f"  daemon as deployed at {out['rate_hz']:g} Hz (sensor {sensor}, {sensor_ppm:g} ppm{where}), phase lock {('on, busy wait' if busy_wait else 'on') if phase_lock else 'off'}: overruns {out['overrun_pct']:.3f} %, frame→subscriber p50 {out['latency_frame_to_subscriber_us']['p50']:.0f} µs, p99 {out['latency_frame_to_subscriber_us']['p99']:.0f} µs; frame→publish p50 {out['frame_to_publish_us']['p50']:.0f} µs; publish→subscriber p50 {out['latency_publish_to_subscriber_us']['p50']:.0f} µs"
    )
    return out


DASHBOARDS = ("watch", "foxglove")
DASHBOARD_RUN_FIGURES = ("overrun_pct", "deadline_to_put_us", "lateness_us", "latency_frame_to_subscriber_us", "invalid_pct")  # of each run, with and without


def _cpu_s(pid: int) -> float:
    """A process's CPU time so far (user + system, s), from ``/proc/PID/stat``."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _drain_in_background(stream: Any) -> None:
    """Read a child's output to its end in a daemon thread: it goes nowhere, and a full pipe
    would block the child."""

    def drain() -> None:
        for _ in stream:
            pass

    threading.Thread(target=drain, daemon=True).start()


def attach_dashboard(kind: str, config: Path, endpoint: str, seconds: float) -> dict[str, subprocess.Popen[str]]:
    """Start a dashboard on the daemon at ``endpoint`` with its default (decimated) rate and
    return its processes once it receives: ``watch`` (``proprio watch``, its live view to
    /dev/null) or ``foxglove`` (``proprio foxglove`` and a WebSocket client subscribed to every
    channel, as the Foxglove app would be).  Raises RuntimeError if it does not come up."""
    cli = [sys.executable, "-m", "proprio.cli"]
    common = ["--config", str(config), "--connect", endpoint]
    if kind == "watch":
        w = subprocess.Popen([*cli, "watch", *common], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=_die_with_parent)
        assert w.stdout is not None
        said = []
        for line in w.stdout:  # until its imports are done and its session opens (a warning may come first)
            said.append(line)
            if line.startswith("proprio watch: connecting"):
                break
        else:
            stop_process(w)
            raise RuntimeError(f"proprio watch exited ({w.poll()}) before connecting: {''.join(said)}")
        _drain_in_background(w.stdout)
        return {"watch": w}
    if kind != "foxglove":
        raise ValueError(f"unknown dashboard {kind!r} (known: {DASHBOARDS})")
    port = _free_port()
    bridge = subprocess.Popen(
        [*cli, "foxglove", *common, "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=_die_with_parent
    )
    procs = {"foxglove": bridge}
    try:
        assert bridge.stdout is not None
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            line = bridge.stdout.readline()
            if not line:
                raise RuntimeError(f"proprio foxglove exited ({bridge.poll()}) before serving")
            if "ws://" in line:
                break
        client = subprocess.Popen(
            [sys.executable, "-m", "proprio.bench.perf_peer", "foxglove-client", "--port", str(port), "--seconds", f"{seconds + 60:g}"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=_die_with_parent,
        )
        procs["foxglove_client"] = client
        assert client.stdout is not None
        line = client.stdout.readline()
        if not line.startswith("subscribed"):
            raise RuntimeError(f"the Foxglove client did not subscribe: {line!r} {client.stderr.read() if client.stderr else ''}")
        _drain_in_background(bridge.stdout)
    except BaseException:
        for q in reversed(list(procs.values())):
            stop_process(q)
        raise
    return procs


ROS2_ON = ("gateway.ros2.enabled=true", "estimator.wrench.frame=tip")
ROS2_OFF = ("estimator.wrench.frame=tip",)  # the same frame: moving the wrench to the tip costs a few µs itself


def ros2_cycle_cpu(cfg: Config, cycles: int) -> dict[str, Any]:
    """CPU of :meth:`core.ros2.Ros2Topics.cycle` per cycle (µs): encoding into the preallocated
    buffers and the batched puts with their attachments, a valid sample every cycle, the joint
    topics at ``gateway.ros2.joint_rate_hz``, a subscriber of every key in another process.
    As in the daemon's cycle, each ROS cycle follows the native wrench (express) and τ̂ext puts
    of the same cycle (the first put after the sleep pays the wake-up: ~20 µs here), asleep 1 ms
    between; ``native_us`` is those two puts, ``us_per_cycle`` the ROS topics alone."""
    from dataclasses import replace

    from proprio.core.ros2 import Ros2Topics
    from proprio.core.zenoh_io import Keys, has_subscribers, open_session, realtime_publisher

    c = replace(
        cfg,
        estimator=replace(cfg.estimator, wrench=replace(cfg.estimator.wrench, frame="tip")),
        gateway=replace(cfg.gateway, ros2=replace(cfg.gateway.ros2, enabled=True)),
    )
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    session = open_session("peer", [endpoint], [])
    code = (
        "import sys, time\n"
        "from proprio.core.zenoh_io import open_session\n"
        f"s = open_session('client', [], ['{endpoint}'])\n"
        "n = [0]\n"
        f"sub = s.declare_subscriber('{c.gateway.ros2.domain_id}/**', lambda x: n.__setitem__(0, n[0] + 1))\n"
        f"sub2 = s.declare_subscriber('{c.gateway.zenoh.key_prefix}/**', lambda x: None)\n"
        "print('ready', flush=True)\n"
        "sys.stdin.readline()\n"
        "time.sleep(0.3)\n"
        "print(n[0], flush=True)\n"
        "import os\n"
        "os._exit(0)\n"  # a Zenoh session's threads can hold the interpreter's exit
    )
    sub = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert sub.stdout is not None and sub.stdin is not None
        if sub.stdout.readline().strip() != "ready":
            raise RuntimeError("ros2_cycle_cpu: the subscriber did not start")
        ros = Ros2Topics(c, session, list(c.joint_names))
        keys = Keys(c.gateway.zenoh.key_prefix)
        native = (realtime_publisher(session, keys.wrench), realtime_publisher(session, keys.tau_ext, express=False))
        n = len(c.joints)
        rng = np.random.default_rng(0)
        w, q = rng.normal(size=6), rng.normal(size=n)
        native_payload = bytes(112)
        us: list[float] = []
        native_us: list[float] = []
        clock = time.perf_counter_ns
        _wait(lambda: all(has_subscribers(p) for p in (*native, ros.wrench.pub)), 30.0, "the subscriber's declarations at the publishers")
        for k in range(cycles + 200):
            time.sleep(1e-3)
            t0 = clock()
            native[0].put(native_payload)
            native[1].put(native_payload)
            t1 = clock()
            now = time.time_ns()
            ros.cycle(True, now, now, w, q, q, q, q)
            if k >= 200:
                us.append((clock() - t1) / 1e3)
                native_us.append((t1 - t0) / 1e3)
        sent = ros.wrench.puts
        ros.close()
        sub.stdin.write("done\n")
        sub.stdin.flush()
        received = int(sub.communicate(timeout=30.0)[0].strip().splitlines()[-1])
    finally:
        if sub.poll() is None:
            stop_process(sub)
        session.close()
    return {
        "us_per_cycle": _pct(us),
        "native_us": _pct(native_us),
        "wrench_puts": sent,
        "messages_received": received,
        "joint_rate_hz": c.gateway.ros2.joint_rate_hz,
    }


def ros2_cost(config: Path, cfg: Config, seconds: float, say: Say, pairs: int) -> dict[str, Any]:
    """The daemon with the ROS 2 topics on beside the same daemon without, ``pairs`` times each
    (alternating, the wrench in the tip frame in both): overruns and lateness, and the topics'
    own CPU per cycle (:func:`ros2_cycle_cpu`)."""
    rows = []
    for _ in range(pairs):
        off = daemon_run(config, cfg, seconds, 5.0, say, extra_set=ROS2_OFF)
        on = daemon_run(config, cfg, seconds, 5.0, say, extra_set=ROS2_ON)
        rows.append(
            {
                k: {"overrun_pct": r["overrun_pct"], "lateness_us": r["lateness_us"], "deadline_to_put_us": r["deadline_to_put_us"]}
                for k, r in (("off", off), ("on", on))
            }
        )
    cpu = ros2_cycle_cpu(cfg, 3000)
    say(
        "  ROS 2 topics: overruns "
        + ", ".join(f"{r['off']['overrun_pct']:.3f} % off / {r['on']['overrun_pct']:.3f} % on" for r in rows)
        + f"; the topics' CPU per cycle p50 {cpu['us_per_cycle']['p50']:.1f} µs, p99 {cpu['us_per_cycle']['p99']:.1f} µs"
    )
    return {"seconds": seconds, "pairs": rows, "cycle_cpu": cpu}


def dashboard_cost(config: Path, cfg: Config, seconds: float, say: Say, pairs: int, baseline: dict[str, Any] | None = None) -> dict[str, Any]:
    """What each dashboard costs the 1 kHz cycle: the daemon as deployed (the sensor process,
    the free-running grid) with it attached, beside a run without it just before, ``pairs``
    times each (the median pair's figures by added deadline → put p99).  ``baseline``: a run
    without a dashboard measured already (``--quick``), used for every pair instead."""
    out: dict[str, Any] = {}
    for kind in DASHBOARDS:
        rows = []
        for _ in range(pairs):
            without = baseline if baseline is not None else deployed_latency(config, cfg, seconds, say, phase_lock=False)
            with_it = deployed_latency(config, cfg, seconds, say, phase_lock=False, dashboard=kind)
            rows.append((without, with_it))
        a, b = median_by(rows, lambda ab: ab[1]["deadline_to_put_us"]["p99"] - ab[0]["deadline_to_put_us"]["p99"])
        out[kind] = {
            "seconds": seconds,
            "pairs": pairs,
            "without": {k: a[k] for k in DASHBOARD_RUN_FIGURES},
            "with": {k: b[k] for k in DASHBOARD_RUN_FIGURES},
            "dashboard_cpu_pct": b["dashboard_cpu_pct"],
            "dashboard_received": b["dashboard_received"],
        }
        o = out[kind]
        say(
            f"  {kind}: overruns {o['without']['overrun_pct']:.3f} % → {o['with']['overrun_pct']:.3f} %, deadline → put p50 {o['without']['deadline_to_put_us']['p50']:.0f} → {o['with']['deadline_to_put_us']['p50']:.0f} µs, p99 {o['without']['deadline_to_put_us']['p99']:.0f} → {o['with']['deadline_to_put_us']['p99']:.0f} µs; the dashboard's CPU {', '.join(f'{n} {v:.1f} %' for n, v in o['dashboard_cpu_pct'].items())}"
        )
    return out


def cpu_steal_ms() -> dict[int, float]:
    """Each CPU's steal time so far (ms; ``/proc/stat``, in clock ticks of 10 ms here): the time
    the hypervisor ran something else while this VM's vCPU had work.  Empty where unreadable."""
    tick_ms = 1000.0 / os.sysconf("SC_CLK_TCK")
    out: dict[int, float] = {}
    try:
        for line in Path("/proc/stat").read_text().splitlines():
            f = line.split()
            if f[0].startswith("cpu") and f[0] != "cpu" and len(f) > 8:
                out[int(f[0][3:])] = int(f[8]) * tick_ms
    except (OSError, ValueError):
        return {}
    return out


def steal_between(before: dict[int, float], after: dict[int, float]) -> dict[str, float]:
    """The steal time (ms) each CPU had between two :func:`cpu_steal_ms` readings."""
    return {str(c): after[c] - before[c] for c in after if c in before}


def _placement(pid: int, own_core: int) -> dict[str, Any]:
    """Where a running ``--own-core`` gateway peer's threads may run: the daemon's CPUs (every
    thread's), and how many threads of the sensor process and of this process may still run
    on ``own_core``."""

    def threads(p: int) -> dict[int, set[int]]:
        out = {}
        for tid in thread_ids(p):
            try:
                out[tid] = os.sched_getaffinity(tid)
            except ProcessLookupError:
                pass
        return out

    daemon = threads(pid)
    children = [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    others = [t for c in children for t, cpus in threads(c).items() if own_core in cpus]
    others += [t for t, cpus in threads(os.getpid()).items() if own_core in cpus]
    return {
        "daemon_cpus": sorted(set().union(*daemon.values())),
        "daemon_threads": len(daemon),
        "child_processes": len(children),
        "others_on_own_core": len(others),
    }


def bare_zenoh(seconds: float, rate_hz: float, say: Say) -> dict[str, Any]:
    """A bare publisher process → a subscriber here, same session settings and QoS."""
    import zenoh

    from proprio.core.zenoh_io import open_leaf_session

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    key = "proprio/bench/bare"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "proprio.bench.perf_peer",
            "pub",
            "--listen",
            endpoint,
            "--key",
            key,
            "--rate",
            f"{rate_hz:g}",
            "--seconds",
            f"{seconds + 30:g}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lat: list[float] = []
    stamp = struct.Struct("<q")
    try:
        assert p.stdout is not None
        if p.stdout.readline().strip() != "ready":
            raise RuntimeError(f"bare publisher failed: {p.stderr.read() if p.stderr else ''}")
        session = open_leaf_session([endpoint], 30.0)
        try:
            collecting = threading.Event()

            def on(sample: zenoh.Sample) -> None:
                t = time.time_ns()
                if collecting.is_set():
                    lat.append((t - stamp.unpack_from(sample.payload.to_bytes(), 0)[0]) / 1e3)

            sub = session.declare_subscriber(key, on)
            time.sleep(1.0)  # warm-up: connection and first samples
            collecting.set()
            time.sleep(seconds)
            collecting.clear()
            sub.undeclare()
        finally:
            session.close()
    finally:
        stop_process(p)
    out = _pct(lat)
    say(f"  bare Zenoh hop: p50 {out['p50']:.0f} µs, p99 {out['p99']:.0f} µs ({out['n']} samples)")
    return out


def ratio_p99(a: dict[str, Any], b: dict[str, Any]) -> float:
    """Run ``a``'s p99 cycle lateness over run ``b``'s."""
    return float(a["lateness_us"]["p99"] / max(b["lateness_us"]["p99"], 1e-9))


T = TypeVar("T")


def median_by(items: list[T], key: Callable[[T], float]) -> T:
    """The item whose ``key`` is the median of the items' (the upper one of an even count):
    the jitter pair by its p99 ratio, the phase-locked run by its added latency."""
    return sorted(items, key=key)[len(items) // 2]


def _added(run: dict[str, Any]) -> float:
    """A phase-locked run's frame → subscriber p50 over the bare hop measured just before it (µs)."""
    return float(run["latency_frame_to_subscriber_us"]["p50"] - run["bare_zenoh_just_before"]["p50"])


def bare_loop(
    seconds: float,
    rate_hz: float,
    spin_us: float,
    timer_slack_us: float,
    say: Say,
    own_core: int | None = None,
    realtime: int = 0,
    sensor_config: Path | None = None,
    sensor_ppm: float = 100.0,
    bitrate_bps: float = 1.0e6,
) -> dict[str, Any]:
    """The bare loop's process; ``own_core`` / ``realtime`` as :func:`deployed_latency`'s cycle.
    ``sensor_config``: the sensor process beside it, as :func:`deployed_latency` runs it beside
    the daemon (the same frames, drift and bit rate; ``perf_peer loop --sensor-config``), so
    that the pair differs by the daemon only."""
    args = [
        sys.executable,
        "-m",
        "proprio.bench.perf_peer",
        "loop",
        "--rate",
        f"{rate_hz:g}",
        "--spin-us",
        f"{spin_us:g}",
        "--timer-slack-us",
        f"{timer_slack_us:g}",
        "--seconds",
        f"{seconds:g}",
    ]
    args += (["--own-core", str(own_core)] if own_core is not None else []) + (["--realtime", str(realtime)] if realtime else [])
    args += ["--sensor-config", str(sensor_config), "--sensor-ppm", f"{sensor_ppm:g}", "--bitrate", f"{bitrate_bps:g}"] if sensor_config is not None else []
    steal0 = cpu_steal_ms()
    r = subprocess.run(
        args, capture_output=True, text=True, timeout=seconds + 180, preexec_fn=_die_with_parent
    )  # its sensor process starts first: slow on a loaded host
    steal = steal_between(steal0, cpu_steal_ms())  # the process's start (~0.3 s) included
    if r.returncode != 0:
        raise RuntimeError(f"bare loop failed: {r.stderr}")
    out: dict[str, Any] = json.loads(r.stdout.strip().splitlines()[-1])
    out["steal_ms"] = steal
    out["overrun_pct"] = 100.0 * out["overruns"] / max(out["cycles"], 1)
    where = "" if own_core is None else f" on CPU {own_core}" + (f" at SCHED_FIFO {out['realtime_priority']}" if out["realtime_priority"] else "")
    where += ", the sensor process beside it" if sensor_config is not None else ""
    say(
        f"  bare loop at {rate_hz:g} Hz{where}: lateness p50 {out['lateness_us']['p50']:.0f} µs, p99 {out['lateness_us']['p99']:.0f} µs, overruns {out['overrun_pct']:.3f} %"
    )
    return out


def jitter_pairs(config: Path, cfg: Config, n_pairs: int, seconds: float, say: Say) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """``n_pairs`` alternating (daemon, bare loop) runs of ``seconds`` each at the config's rate:
    the daemon as deployed (:func:`deployed_latency`, free-running), the bare loop beside the
    same sensor process; which side runs first swaps from pair to pair.

    Why pairs: this VM's state changes within minutes (one pair read ×0.27 and another ×1.69
    on the same code), so the row is the median pair by its p99 ratio, each pair kept.  The
    daemon is fed by the sensor process, as deployed, and each bare loop has the same sensor
    process beside it: the benchmark's stand-in for the CAN hardware costs these two vCPUs
    what a bus would not (a bare loop's p99 4.9 µs alone, 17.1 µs beside it), and the pair
    should differ by the daemon only.  The daemon's figures are a window's after its start-up
    and the client's connection (the bare loop has neither): a window of at least 8.2 s at
    1 kHz holds the whole lateness ring."""

    def daemon_side() -> dict[str, Any]:
        return deployed_latency(config, cfg, seconds, say, phase_lock=False)

    def bare_side() -> dict[str, Any]:
        return bare_loop(seconds, cfg.gateway.rate_hz, cfg.gateway.spin_us, cfg.gateway.timer_slack_us, say, sensor_config=config)

    pairs: list[tuple[dict[str, Any], dict[str, Any]]] = []
    for k in range(n_pairs):
        if pair_first(k) == "gateway":
            a = daemon_side()
            pairs.append((a, bare_side()))
        else:
            b = bare_side()
            pairs.append((daemon_side(), b))
    return pairs


def pair_first(k: int) -> str:
    """Which side of :func:`jitter_pairs`'s pair ``k`` (from 0) runs first: "gateway" or "bare"."""
    return "gateway" if k % 2 == 0 else "bare"


def jitter_pair_row(k: int, a: dict[str, Any], b: dict[str, Any], seconds: float) -> dict[str, Any]:
    """What the JSON keeps of :func:`jitter_pairs`'s pair ``k``: the daemon run ``a`` and the
    bare loop ``b``, each ``seconds`` long."""
    return {
        "first": pair_first(k),
        "seconds": seconds,
        "gateway_p99_us": a["lateness_us"]["p99"],
        "bare_p99_us": b["lateness_us"]["p99"],
        "ratio_p99": ratio_p99(a, b),
        "gateway_deadline_to_put_us": a["deadline_to_put_us"],
        "bare_deadline_to_end_us": b["deadline_to_end_us"],
        "gateway_overrun_pct": a["overrun_pct"],
        "bare_overrun_pct": b["overrun_pct"],
        "gateway_lateness_window_only": a["lateness_window_only"],
        "gateway_cycles": a["cycles"],
        "bare_cycles": b["cycles"],
        "gateway_steal_ms": a["steal_ms"],
        "bare_steal_ms": b["steal_ms"],
        "gateway_exit_code": a["exit_code"],
        "bare_sensor_beside": b["sensor_beside"],
        "bare_sensor_frames_drained": b["sensor_frames_drained"],
    }


# ----------------------------------------------------------------- 4. ingest
def ingest_rate(cfg: Config, fps: int, seconds: float, interface: str = "virtual", channel: str | None = None, drain_hz: float = 1000.0) -> dict[str, Any]:
    """A sender thread puts ``fps`` joint frames per second (bursts every 1 ms, rolling counters)
    on a python-can bus (``virtual``; or ``socketcan`` on ``channel``, e.g. vcan0, kernel
    filters as the daemon sets them); a ``drain_hz`` loop (the daemon's cycle) drains it through the ingest."""
    import can

    from proprio.core import build
    from proprio.core.loop import CycleStats, FixedRateLoop, WallClock
    from proprio.drivers.bus import open_bus
    from proprio.simulator.arm import SimulatedArm

    ingest = build.build_ingest(cfg)
    if interface == "virtual":
        channel = f"proprio-bench-{os.getpid()}-{fps}"
        rx = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        tx = can.Bus(interface="virtual", channel=channel)
    else:
        rx = open_bus(interface, channel or cfg.can.channel, None, ingest.can_filters())
        tx = open_bus(interface, channel or cfg.can.channel)
    arm = SimulatedArm(cfg)
    templates: list[list[tuple[int, bytes]]] = [arm.tick()[0] for _ in range(16)]  # counters 0..15
    n_joint = len(templates[0])
    stop = threading.Event()
    sent = [0]
    per_ms = fps / 1000.0

    def send() -> None:
        k = 0
        due = 0.0
        t0 = time.monotonic_ns()
        while not stop.is_set():
            due += per_ms
            while sent[0] < int(due):
                i = sent[0]
                fid, data = templates[(i // n_joint) % 16][i % n_joint]
                tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=time.time()))
                sent[0] += 1
            k += 1
            wait = t0 + k * 1_000_000 - time.monotonic_ns()
            if wait > 0:
                time.sleep(wait / 1e9)

    stats = CycleStats()
    backlog: list[int] = []

    def cycle(t: int, dt: float, late: bool) -> None:
        ingest.drain(rx)
        backlog.append(sent[0] - ingest.counters.frames_received)  # sent but not yet decoded after this cycle's drain

    loop = FixedRateLoop(int(1e9 / drain_hz), WallClock(50_000), cycle, stats)
    th = threading.Thread(target=send, daemon=True)
    t0 = time.monotonic()
    th.start()
    runner = threading.Thread(target=loop.run, args=(int(seconds * drain_hz),), daemon=True)
    runner.start()
    runner.join(seconds + 30)
    stop.set()
    th.join(5)
    elapsed = time.monotonic() - t0
    time.sleep(0.05)
    ingest.drain(rx)
    rx.shutdown()
    tx.shutdown()
    c = ingest.counters
    tail = backlog[len(backlog) // 2 :]
    lost = sent[0] - c.frames_decoded
    return {
        "fps": fps,
        "drain_hz": drain_hz,
        "sent": sent[0],
        "decoded": c.frames_decoded,
        "lost": lost,
        "frames_lost": c.frames_lost,
        "dropped": c.dropped(),
        "backlog_p99_frames": float(np.percentile(tail, 99)) if tail else 0.0,
        "achieved_fps": sent[0] / elapsed,
        "elapsed_s": elapsed,
        "receiver_overrun_pct": 100.0 * stats.overruns / max(stats.cycles, 1),
    }


def ingest_max(
    cfg: Config,
    seconds: float,
    say: Say,
    interface: str = "virtual",
    channel: str | None = None,
    rates: tuple[int, ...] = INGEST_RATES_FPS,
    drain_hz: float = 1000.0,
) -> tuple[int, list[dict[str, Any]]]:
    """The highest of ``rates`` decoded with zero loss and without falling behind (stops at the first failure)."""
    results, best = [], 0
    for fps in rates:
        r = ingest_rate(cfg, fps, seconds, interface, channel, drain_hz)
        r["zero_loss"] = r["lost"] == 0 and r["frames_lost"] == 0 and r["dropped"] == 0
        r["keeps_up"] = r["backlog_p99_frames"] <= 2 * fps / drain_hz and r["receiver_overrun_pct"] < 1.0  # at most 2 cycles' frames behind, the drain on time
        r["achieved"] = r["achieved_fps"] >= 0.95 * fps
        results.append(r)
        say(
            f"  ingest {fps} frames/s: sent {r['sent']} (achieved {r['achieved_fps']:.0f}/s), decoded {r['decoded']}, lost {r['lost']}, backlog p99 {r['backlog_p99_frames']:.0f} frames, receiver overruns {r['receiver_overrun_pct']:.2f} %"
        )
        if not (r["zero_loss"] and r["keeps_up"] and r["achieved"]):
            break
        best = fps
    return best, results


# ----------------------------------------------------------------- the run
def own_core() -> int | None:
    """The CPU the rate sweep gives the cycle alone (the last this process may use); None with
    fewer than two."""
    cpus = sorted(os.sched_getaffinity(0))
    return cpus[-1] if len(cpus) > 1 else None


def sustained_rate_hz(rows: list[dict[str, Any]], key: str = "overrun_pct") -> float:
    """The highest rate of a sweep that stayed under 0.1 % overruns with every lower rate of it
    (0: not even the lowest).  A stall of this VM can push one rate over while a higher one,
    measured a minute later, stays under: that higher one is not a rate the loop sustains."""
    best = 0.0
    for row in sorted(rows, key=lambda r: r["rate_hz"]):
        if row[key] >= 0.1:
            break
        best = row["rate_hz"]
    return best


def own_core_jitter(alone: list[dict[str, Any]], rate_hz: float) -> dict[str, Any] | None:
    """The cycle lateness of the rate sweep's own-core row at ``rate_hz`` next to its bare
    loop's (placed the same, the same SCHED_FIFO priority): the jitter pair of the deployment
    docs/deployment.md recommends.  None without such a row."""
    row = next((x for x in alone if x["rate_hz"] == rate_hz), None)
    if row is None:
        return None
    return {
        "rate_hz": rate_hz,
        "own_core": row["own_core"],
        "gateway_p50_us": row["lateness_us"]["p50"],
        "gateway_p99_us": row["lateness_us"]["p99"],
        "bare_p50_us": row["bare_lateness_us"]["p50"],
        "bare_p99_us": row["bare_lateness_us"]["p99"],
        "ratio_p99": ratio_p99(row, {"lateness_us": row["bare_lateness_us"]}),
    }


def machine() -> dict[str, Any]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "kernel": platform.release(),
        "load_avg_at_start": os.getloadavg(),
        "compiled_kernels": kernels.enabled(),
    }


def main(quick: bool, json_path: Path | None, say: Say = print) -> int:
    t_start = time.monotonic()
    result: dict[str, Any] = {"machine": machine(), "quick": quick}
    configs = {r: reference_config_dir() / f"{r}.yaml" for r in ROBOTS}
    cfgs = {r: load_config(p) for r, p in configs.items()}
    cycles = 1000 if quick else 5000
    say(f"proprio bench perf ({'quick' if quick else 'full'}) on {result['machine']['cpu']}, {result['machine']['cpus']} CPUs")
    say("1. estimator CPU per step (µs), in this process:")
    cpu: dict[str, Any] = {}
    breakdown: dict[str, Any] = {}
    for r in ROBOTS:
        for kind in ESTIMATORS:
            b = estimator_cpu(cfgs[r], kind, cycles)
            name = f"{r}/{kind}"
            cpu[name] = {"p50": b["estimator_step"]["p50"], "p99": b["estimator_step"]["p99"]}
            breakdown[name] = b
            say(
                f"  {name}: estimator step p50 {b['estimator_step']['p50']:.1f}, p99 {b['estimator_step']['p99']:.1f}; decode {b['decode']['p50']:.1f}, actuators {b['actuators']['p50']:.1f}, dynamics {b['dynamics']['p50']:.1f}, wrench map {b['wrench_map']['p50']:.1f}, pack {b['pack']['p50']:.1f}; whole cycle {b['cycle_total']['p50']:.1f}"
            )
    result["estimator_cpu_us"] = cpu
    result["estimator_cpu_breakdown_us"] = breakdown
    paced = paced_step(cfgs["grips6"], 500 if quick else 3000, cfgs["grips6"].gateway.timer_slack_us)
    result["step_paced_us"] = paced
    say(
        f"  the pipeline step (grips6): back to back p50 {paced['back_to_back']['p50']:.1f} µs (compiled kernels: {'yes' if paced['compiled'] else 'NO'}; the Python reference {paced['back_to_back_python_reference']['p50']:.1f}); once per ms, asleep between steps {paced['paced_asleep']['p50']:.1f}; busy between steps {paced['paced_busy']['p50']:.1f}"
    )

    ic = ingest_cpu(cfgs["grips6"], 1000 if quick else 5000)
    result["ingest_cpu_us"] = ic
    say(
        f"  a tick's {ic['frames_per_tick']} frames off the socket into the store (grips6, µs p50 / p99): compiled ingest reading the socket {ic['socket_compiled']['p50']:.1f} / {ic['socket_compiled']['p99']:.1f} (compiled: {'yes' if ic['compiled'] else 'NO'}); python-can + compiled decode {ic['python_can_compiled_decode']['p50']:.1f} / {ic['python_can_compiled_decode']['p99']:.1f}; the Python reference {ic['python_reference']['p50']:.1f} / {ic['python_reference']['p99']:.1f} (×{ic['speedup_p50']:.1f})"
    )

    pc = publish_cpu(cfgs["grips6"], 1000 if quick else 5000)
    result["publish_cpu_us"] = pc
    say(
        f"  the cycle's puts, a subscriber in another process (grips6, µs p50 / p99): the wrench (express) {pc['wrench_express']['p50']:.1f} / {pc['wrench_express']['p99']:.1f}; τ̂ext (batched) {pc['tau_ext_batched']['p50']:.1f} / {pc['tau_ext_batched']['p99']:.1f}; the joint state (batched) {pc['joint_state_batched']['p50']:.1f} / {pc['joint_state_batched']['p99']:.1f}; the three {pc['all_three']['p50']:.1f} / {pc['all_three']['p99']:.1f} (received {pc['received']} of {pc['sent_each']} each after the first)"
    )

    g = cfgs["grips6"]
    # --quick proves every phase runs and fills the JSON (CI); 5 s phases: on a loaded host a
    # 4 s busy-wait run kept 27 valid wrenches of 2214 (a valid sample needs a sensor on time)
    run_s = 5.0 if quick else 180.0
    base_s = 5.0 if quick else 20.0
    say(
        f"2.–3., 6. the daemon at {g.gateway.rate_hz:g} Hz ({run_s:g} s), a subscriber in this process; the daemon without its embedded simulator; then the baselines:"
    )
    # RSS every 0.5 s in --quick: its slope needs 3 samples in the run's second half, and at 1 s a
    # loaded host's 5 s window kept only 2 (the slope read NaN)
    d1 = daemon_run(configs["grips6"], g, run_s, 0.5 if quick else 5.0, say)
    # jitter: the daemon as deployed against the bare loop, the median of alternating pairs
    pair_s = base_s if quick else JITTER_PAIR_S
    pairs = jitter_pairs(configs["grips6"], g, 1 if quick else JITTER_PAIRS, pair_s, say)
    d0, loop = median_by(pairs, lambda ab: ratio_p99(*ab))
    hop = bare_zenoh(base_s, g.gateway.rate_hz, say)
    say(
        "2. latency of the daemon as deployed: frames from a sensor process on its own (drifting) clock, through the kernel; the cycle free-running, then phase-locked; then the sensor as a thread of the daemon's process:"
    )
    free = deployed_latency(configs["grips6"], g, base_s, say, phase_lock=False)
    # the two target rows also get a bare hop measured just before them: this VM's hop moved
    # between 93 and 235 µs p50 within an hour, more than the target.  The phase-locked row is
    # alternating pairs (a hop, then the daemon), its figure the median pair's (one pair
    # read +59 to +105 µs in four runs on one path: the spread is the host's)
    locked_pairs = []
    pair_run_s = base_s if quick else base_s / 2  # a loaded quick run's 2.5 s kept no valid sample
    for _ in range(1 if quick else 3):
        hop_k = bare_zenoh(pair_run_s, g.gateway.rate_hz, say)
        run_k = deployed_latency(configs["grips6"], g, pair_run_s, say, phase_lock=True)
        run_k["bare_zenoh_just_before"] = hop_k
        locked_pairs.append(run_k)
    locked = median_by(locked_pairs, _added)
    hop_locked = locked["bare_zenoh_just_before"]
    hop_busy = bare_zenoh(base_s / 2, g.gateway.rate_hz, say)
    locked_busy = deployed_latency(configs["grips6"], g, base_s, say, phase_lock=True, busy_wait=True)
    locked_busy["bare_zenoh_just_before"] = hop_busy
    locked_thread = deployed_latency(configs["grips6"], g, base_s, say, phase_lock=True, sensor="thread")
    say(
        "7. dashboards: the daemon as deployed (free-running) with `proprio watch`, then `proprio foxglove` and a WebSocket client, each at its default rate, beside a run without:"
    )
    result["dashboards"] = dashboard_cost(configs["grips6"], g, base_s, say, 1 if quick else 3, baseline=free if quick else None)
    if not quick:
        say("7b. the ROS 2 topics (gateway.ros2): the daemon with them beside one without, and their CPU per cycle:")
        result["ros2"] = ros2_cost(configs["grips6"], g, base_s, say, 2)
    gw_lat = locked["latency_frame_to_subscriber_us"]
    result["latency_us"] = {
        "gateway": gw_lat,  # as deployed with gateway.phase_lock on
        "gateway_publish_to_subscriber": locked["latency_publish_to_subscriber_us"],
        "gateway_frame_to_publish": locked["frame_to_publish_us"],
        "gateway_free_running": free["latency_frame_to_subscriber_us"],
        "gateway_free_running_frame_to_publish": free["frame_to_publish_us"],
        "gateway_busy_wait": locked_busy["latency_frame_to_subscriber_us"],
        "gateway_busy_wait_frame_to_publish": locked_busy["frame_to_publish_us"],
        "added_p50_us_busy_wait": locked_busy["latency_frame_to_subscriber_us"]["p50"] - hop["p50"],
        "gateway_sensor_thread": locked_thread["latency_frame_to_subscriber_us"],
        "gateway_sensor_thread_frame_to_publish": locked_thread["frame_to_publish_us"],
        "gateway_embedded_sim": d1["latency_frame_to_subscriber_us"],
        "bare_zenoh": hop,
        "ratio_p50": gw_lat["p50"] / hop["p50"],
        "added_p50_us": gw_lat["p50"] - hop["p50"],
        "added_p50_us_free_running": free["latency_frame_to_subscriber_us"]["p50"] - hop["p50"],
        "added_p50_us_vs_hop_just_before": gw_lat["p50"] - hop_locked["p50"],  # the median pair's
        "phase_locked_pairs": [
            {
                "gateway_p50": x["latency_frame_to_subscriber_us"]["p50"],
                "bare_zenoh_p50": x["bare_zenoh_just_before"]["p50"],
                "added_p50_us": _added(x),
                "frame_to_publish_p50": x["frame_to_publish_us"]["p50"],
                "publish_to_subscriber_p50": x["latency_publish_to_subscriber_us"]["p50"],
            }
            for x in locked_pairs
        ],
        "added_p50_us_busy_wait_vs_hop_just_before": locked_busy["latency_frame_to_subscriber_us"]["p50"] - hop_busy["p50"],
    }
    result["deployed_latency_runs"] = {
        "free_running": free,
        "phase_locked": locked,
        "phase_locked_busy_wait": locked_busy,
        "phase_locked_sensor_thread": locked_thread,
    }
    result["jitter"] = {  # the daemon as deployed (no simulator thread in its process): the median pair
        "gateway_p50_us": d0["lateness_us"]["p50"],
        "gateway_p99_us": d0["lateness_us"]["p99"],
        "bare_p50_us": loop["lateness_us"]["p50"],
        "bare_p99_us": loop["lateness_us"]["p99"],
        "ratio_p99": ratio_p99(d0, loop),
        # what the master sees: each cycle's deadline → its wrench put (a stall included, which
        # lateness alone hides: an overrun moves the next deadline), against the bare loop's
        # deadline → the end of its (empty) step
        "gateway_deadline_to_put_us": d0["deadline_to_put_us"],
        "bare_deadline_to_end_us": loop["deadline_to_end_us"],
        "pairs": [jitter_pair_row(k, a, b, pair_s) for k, (a, b) in enumerate(pairs)],
        "gateway_overrun_pct": 100.0 * sum(a["overruns"] for a, _ in pairs) / max(sum(a["cycles"] for a, _ in pairs), 1),
        "bare_overrun_pct": 100.0 * sum(b["overruns"] for _, b in pairs) / max(sum(b["cycles"] for _, b in pairs), 1),
        "with_embedded_sim_p50_us": d1["lateness_us"]["p50"],
        "with_embedded_sim_p99_us": d1["lateness_us"]["p99"],
        "with_embedded_simratio_p99": ratio_p99(d1, loop),
        "with_embedded_sim_overrun_pct": d1["overrun_pct"],
    }
    # the same with SCHED_FIFO for the cycle (50) and the simulator's process (40): what the
    # scheduler's wake-up latency costs when the plant is a busy process beside the daemon
    d1rt = daemon_run(configs["grips6"], g, base_s if quick else 30.0, 5.0, say, realtime=(50, 40))
    result["jitter"]["with_embedded_sim_realtime_p99_us"] = d1rt["lateness_us"]["p99"]
    result["jitter"]["with_embedded_sim_realtime_overrun_pct"] = d1rt["overrun_pct"]
    result["daemon_1khz_realtime"] = d1rt
    result["rss_mb"] = d1["rss_mb"]
    result["rss_slope_mb_per_min"] = d1["rss_slope_mb_per_min"]
    result["rss_simulator_process_mb"] = d1["rss_children_mb"]
    result["rss_mb_as_deployed"] = d0["rss_mb"]
    result["daemon_1khz"] = d1
    result["daemon_1khz_without_sim"] = d0

    say("4. ingest on the python-can virtual bus (a sender thread, the ingest drained at 1 kHz):")
    best, ing = ingest_max(g, 2.0 if quick else 5.0, say)
    result["ingest_max_fps"] = best
    result["ingest"] = ing

    say(
        "5. control rates: the daemon as deployed (the sensor process, the default free-running grid) next to a bare loop at the same rate, then with the embedded simulator:"
    )
    from dataclasses import replace

    # --quick proves the sweep runs: 1 and 2 kHz (4 kHz is the same code at another rate)
    rates_hz = RATES_HZ[:2] if quick else RATES_HZ
    result["rates_hz"] = list(rates_hz)
    rates = []
    own = own_core()
    for hz in rates_hz:  # as deployed: the sensor process feeds it (its frames at 1 kHz whatever the cycle's rate)
        fed = free if hz == g.gateway.rate_hz else deployed_latency(configs["grips6"], g, base_s, say, phase_lock=False, rate_hz=hz)
        bare = bare_loop(base_s / 2, hz, g.gateway.spin_us, g.gateway.timer_slack_us, say, sensor_config=configs["grips6"])
        rates.append(
            {
                "rate_hz": hz,
                "embedded_sim": False,
                "feed": "sensor process",
                "own_core": None,
                "overrun_pct": fed["overrun_pct"],
                "lateness_us": fed["lateness_us"],
                "seconds": fed["seconds"],
                "bare_overrun_pct": bare["overrun_pct"],
                "bare_lateness_us": bare["lateness_us"],
                "bare_sensor_beside": bare["sensor_beside"],
                "steal_ms": fed["steal_ms"],
                "bare_steal_ms": bare["steal_ms"],
                "exit_code": fed["exit_code"],
            }
        )
        if own is None:
            continue
        # the same with the daemon alone on a core, its cycle at SCHED_FIFO, the sensor and the
        # subscriber on the other: the target's "otherwise idle core", as far as this machine has one
        fed = deployed_latency(configs["grips6"], g, base_s, say, phase_lock=False, rate_hz=hz, own_core=own, realtime=OWN_CORE_PRIORITY)
        bare = bare_loop(
            base_s / 2, hz, g.gateway.spin_us, g.gateway.timer_slack_us, say, own_core=own, realtime=OWN_CORE_PRIORITY, sensor_config=configs["grips6"]
        )
        rates.append(
            {
                "rate_hz": hz,
                "embedded_sim": False,
                "feed": "sensor process",
                "own_core": own,
                "realtime": fed["realtime"],
                "placement": fed["placement"],
                "overrun_pct": fed["overrun_pct"],
                "lateness_us": fed["lateness_us"],
                "seconds": fed["seconds"],
                "bare_overrun_pct": bare["overrun_pct"],
                "bare_lateness_us": bare["lateness_us"],
                "bare_sensor_beside": bare["sensor_beside"],
                "bare_realtime_priority": bare["realtime_priority"],
                "steal_ms": fed["steal_ms"],
                "bare_steal_ms": bare["steal_ms"],
                "exit_code": fed["exit_code"],
            }
        )
    rates.append(
        {
            "rate_hz": g.gateway.rate_hz,
            "embedded_sim": True,
            "feed": "embedded simulator",
            "own_core": None,
            "overrun_pct": d1["overrun_pct"],
            "lateness_us": d1["lateness_us"],
            "seconds": run_s,
        }
    )
    for hz in rates_hz:
        if hz == g.gateway.rate_hz:
            continue
        dr = daemon_run(configs["grips6"], replace(g, gateway=replace(g.gateway, rate_hz=hz)), base_s if quick else 20.0, 10.0, say, embedded_sim=True)
        rates.append(
            {
                "rate_hz": hz,
                "embedded_sim": True,
                "feed": "embedded simulator",
                "own_core": None,
                "overrun_pct": dr["overrun_pct"],
                "lateness_us": dr["lateness_us"],
                "seconds": dr["seconds"],
            }
        )
    rates.sort(key=lambda r: (r["embedded_sim"], r["own_core"] is not None, r["rate_hz"]))
    shared = [r for r in rates if not r["embedded_sim"] and r["own_core"] is None]
    alone = [r for r in rates if r["own_core"] is not None]
    result["rates"] = rates
    result["max_rate_hz"] = sustained_rate_hz(shared)
    result["max_rate_hz_with_embedded_sim"] = sustained_rate_hz([r for r in rates if r["embedded_sim"]])
    result["max_rate_hz_bare_loop"] = sustained_rate_hz(shared, "bare_overrun_pct")
    result["own_core"] = own
    result["max_rate_hz_own_core"] = sustained_rate_hz(alone) if alone else None
    result["max_rate_hz_own_core_bare_loop"] = sustained_rate_hz(alone, "bare_overrun_pct") if alone else None
    result["jitter"]["own_core"] = own_core_jitter(alone, g.gateway.rate_hz)
    result["wall_s"] = time.monotonic() - t_start

    say("")
    say(summary_markdown(result))
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(result, indent=2, default=float))
        say(f"wrote {json_path}")
    return 0


def _rt_text(run: dict[str, Any]) -> str:
    """Whether a run's real-time priorities were granted (the daemon's and its simulator's status)."""
    got = (run.get("realtime", {}).get("priority", 0), run.get("simulator", {}).get("realtime", {}).get("priority", 0))
    return "granted" if all(got) else f"denied: {run.get('realtime', {}).get('error') or run.get('simulator', {}).get('realtime', {}).get('error')}"


def _own_core_text(row: dict[str, Any]) -> str:
    """An own-core row's cycle scheduling as granted, and whether anything else of the run could still run there."""
    prio = row.get("realtime", {}).get("priority", 0)
    sched = f"SCHED_FIFO {prio}" if prio else f"normal scheduling: {row.get('realtime', {}).get('error')}"
    placed = row.get("placement") or {}
    core = str(row.get("own_core"))
    steal = (
        ""
        if core not in row.get("steal_ms", {})
        else f"; the hypervisor's steal on CPU {core}: {row['steal_ms'][core]:.0f} ms in {row['seconds']:g} s, {row['bare_steal_ms'].get(core, float('nan')):.0f} ms in the bare loop's run"
    )
    return sched + steal + ("" if placed.get("others_on_own_core", 0) == 0 else f"; {placed['others_on_own_core']} other threads allowed there")


def summary_markdown(r: dict[str, Any]) -> str:
    lat, jit, runs = r["latency_us"], r["jitter"], r["deployed_latency_runs"]
    pairs_text = ", ".join(f"×{x['ratio_p99']:.2f}" for x in jit["pairs"])
    locked_pairs_text = ", ".join(f"{x['added_p50_us']:+.0f}" for x in lat["phase_locked_pairs"])
    lines = [
        "| measure | gateway | baseline (same run) | ratio / added | target |",
        "|---|---|---|---|---|",
        f"| estimator step, grips6 momentum (µs, p50 / p99) | {r['estimator_cpu_us']['grips6/momentum']['p50']:.1f} / {r['estimator_cpu_us']['grips6/momentum']['p99']:.1f} | — | — | ≤ 50 p50 |",
        f"| frame → subscriber, the shipped default (free-running grid, phase lock off) (µs, p50 / p99; invalid samples, not counted) | {lat['gateway_free_running']['p50']:.0f} / {lat['gateway_free_running']['p99']:.0f}; {runs['free_running']['invalid_pct']:.1f} % invalid | bare Zenoh hop {lat['bare_zenoh']['p50']:.0f} / {lat['bare_zenoh']['p99']:.0f} | {lat['added_p50_us_free_running']:+.0f} µs p50 | ≤ +100 µs p50 |",
        f"| frame → subscriber, `gateway.phase_lock` on (µs, p50 / p99 / max; invalid samples, not counted) | {lat['gateway']['p50']:.0f} / {lat['gateway']['p99']:.0f} / {lat['gateway']['max']:.0f}; {runs['phase_locked']['invalid_pct']:.1f} % invalid | bare Zenoh hop {lat['bare_zenoh']['p50']:.0f} / {lat['bare_zenoh']['p99']:.0f} / {lat['bare_zenoh']['max']:.0f} | ×{lat['ratio_p50']:.2f}, {lat['added_p50_us']:+.0f} µs p50 ({lat['added_p50_us_vs_hop_just_before']:+.0f} vs a hop measured just before: {runs['phase_locked']['bare_zenoh_just_before']['p50']:.0f}; the median of {len(lat['phase_locked_pairs'])} alternating pairs: {locked_pairs_text}) | ≤ +100 µs p50 |",
        f"| frame → publish, phase-locked / busy wait / free-running (µs, p50) | {lat['gateway_frame_to_publish']['p50']:.0f} / {lat['gateway_busy_wait_frame_to_publish']['p50']:.0f} / {lat['gateway_free_running_frame_to_publish']['p50']:.0f} | — | — | — |",
        f"| pipeline step, grips6 (µs, p50): back to back / once per ms asleep between / busy between | {r['step_paced_us']['back_to_back']['p50']:.0f} / {r['step_paced_us']['paced_asleep']['p50']:.0f} / {r['step_paced_us']['paced_busy']['p50']:.0f} | Python reference, back to back {r['step_paced_us']['back_to_back_python_reference']['p50']:.0f} | ×{r['step_paced_us']['back_to_back']['p50'] / r['step_paced_us']['back_to_back_python_reference']['p50']:.2f} | — |",
        f"| frame → subscriber, as deployed, phase-locked with `busy_wait` (µs, p50 / p99) | {lat['gateway_busy_wait']['p50']:.0f} / {lat['gateway_busy_wait']['p99']:.0f} | bare Zenoh hop {lat['bare_zenoh']['p50']:.0f} / {lat['bare_zenoh']['p99']:.0f} | {lat['added_p50_us_busy_wait']:+.0f} µs p50 ({lat['added_p50_us_busy_wait_vs_hop_just_before']:+.0f} vs a hop measured just before: {r['deployed_latency_runs']['phase_locked_busy_wait']['bare_zenoh_just_before']['p50']:.0f}) | ≤ +100 µs p50 |",
        f"| frame → subscriber, phase-locked, sensor a thread of the daemon's process (µs, p50 / p99) | {lat['gateway_sensor_thread']['p50']:.0f} / {lat['gateway_sensor_thread']['p99']:.0f} | bare Zenoh hop {lat['bare_zenoh']['p50']:.0f} / {lat['bare_zenoh']['p99']:.0f} | {lat['gateway_sensor_thread']['p50'] - lat['bare_zenoh']['p50']:+.0f} µs p50 | — |",
        f"| publish → subscriber, phase-locked (µs, p50 / p99) | {lat['gateway_publish_to_subscriber']['p50']:.0f} / {lat['gateway_publish_to_subscriber']['p99']:.0f} | bare Zenoh hop {lat['bare_zenoh']['p50']:.0f} / {lat['bare_zenoh']['p99']:.0f} | {lat['gateway_publish_to_subscriber']['p50'] - lat['bare_zenoh']['p50']:+.0f} µs p50 | — |",
        f"| frame → subscriber, simulator embedded (µs, p50 / p99) | {lat['gateway_embedded_sim']['p50']:.0f} / {lat['gateway_embedded_sim']['p99']:.0f} | — | — | — |",
        f"| deadline → wrench put at 1 kHz, daemon as deployed (µs, p50 / p99 / max) | {jit['gateway_deadline_to_put_us']['p50']:.0f} / {jit['gateway_deadline_to_put_us']['p99']:.0f} / {jit['gateway_deadline_to_put_us']['max']:.0f} | bare loop, deadline → end of its step {jit['bare_deadline_to_end_us']['p50']:.0f} / {jit['bare_deadline_to_end_us']['p99']:.0f} / {jit['bare_deadline_to_end_us']['max']:.0f} | the median jitter pair's | — |",
        f"| cycle lateness at 1 kHz, daemon as deployed (µs, p50 / p99) | {jit['gateway_p50_us']:.0f} / {jit['gateway_p99_us']:.0f} | bare loop, the sensor process beside it {jit['bare_p50_us']:.0f} / {jit['bare_p99_us']:.0f} | ×{jit['ratio_p99']:.2f} p99, the median of {len(jit['pairs'])} alternating pairs ({pairs_text}) | ≤ ×1.3 p99 |",
        *(
            [
                f"| cycle lateness at {oj['rate_hz'] / 1e3:g} kHz, the daemon alone on CPU {oj['own_core']} at SCHED_FIFO {OWN_CORE_PRIORITY}, sensor-fed (µs, p50 / p99) | {oj['gateway_p50_us']:.0f} / {oj['gateway_p99_us']:.0f} | bare loop placed the same {oj['bare_p50_us']:.0f} / {oj['bare_p99_us']:.0f} | ×{oj['ratio_p99']:.2f} p99 | ≤ ×1.3 p99 |"
                for oj in [jit.get("own_core")]
                if oj
            ]
        ),
        f"| cycle lateness at 1 kHz, simulator embedded (µs, p50 / p99) | {jit['with_embedded_sim_p50_us']:.0f} / {jit['with_embedded_sim_p99_us']:.0f} | bare loop {jit['bare_p50_us']:.0f} / {jit['bare_p99_us']:.0f} | ×{jit['with_embedded_simratio_p99']:.2f} p99 | — |",
        f"| overruns at 1 kHz: sensor-fed as deployed, free-running / phase-locked; the jitter pairs (sensor-fed, free-running); simulator embedded | {r['deployed_latency_runs']['free_running']['overrun_pct']:.3f} % / {r['deployed_latency_runs']['phase_locked']['overrun_pct']:.3f} %; {jit['gateway_overrun_pct']:.3f} %; {jit['with_embedded_sim_overrun_pct']:.3f} % | bare loop {jit['bare_overrun_pct']:.3f} % | — | < 0.1 % |",
        f"| simulator embedded, SCHED_FIFO cycle 50 / plant 40 ({_rt_text(r['daemon_1khz_realtime'])}): overruns, lateness p99 | {jit['with_embedded_sim_realtime_overrun_pct']:.3f} %, {jit['with_embedded_sim_realtime_p99_us']:.0f} µs | bare loop {jit['bare_overrun_pct']:.3f} %, {jit['bare_p99_us']:.0f} µs | — | — |",
        f"| a tick's {r['ingest_cpu_us']['frames_per_tick']} frames off the socket into the store (µs, p50 / p99): compiled ingest | {r['ingest_cpu_us']['socket_compiled']['p50']:.1f} / {r['ingest_cpu_us']['socket_compiled']['p99']:.1f} | Python reference (python-can) {r['ingest_cpu_us']['python_reference']['p50']:.1f} / {r['ingest_cpu_us']['python_reference']['p99']:.1f}; python-can + compiled decode {r['ingest_cpu_us']['python_can_compiled_decode']['p50']:.1f} | ×{r['ingest_cpu_us']['speedup_p50']:.1f} p50 | — |",
        f"| the cycle's puts, a subscriber in another process (µs p50): the wrench, express / τ̂ext and the joint state, batched / all three (and their p99) | {r['publish_cpu_us']['wrench_express']['p50']:.1f} / {r['publish_cpu_us']['tau_ext_batched']['p50']:.1f} and {r['publish_cpu_us']['joint_state_batched']['p50']:.1f} / {r['publish_cpu_us']['all_three']['p50']:.1f} ({r['publish_cpu_us']['all_three']['p99']:.1f}) | — | — | — |",
        f"| zero-loss ingest (frames/s) | {r['ingest_max_fps']} | — | — | ≥ 8000 |",
        f"| highest rate with < 0.1 % overruns (and at every lower rate), as deployed (sensor-fed) / simulator embedded | {r['max_rate_hz']:g} Hz / {r['max_rate_hz_with_embedded_sim']:g} Hz | bare loop {r['max_rate_hz_bare_loop']:g} Hz | — | 1 kHz; say what 2 and 4 do |",
        *(
            [
                f"| overruns at 1 kHz, the daemon alone on CPU {own1['own_core']} (its cycle {_own_core_text(own1)}), the sensor and the subscriber on the other CPUs; sensor-fed, free-running | {own1['overrun_pct']:.3f} % | bare loop placed the same {own1['bare_overrun_pct']:.3f} % | — | < 0.1 % on an otherwise idle core |"
                for own1 in r["rates"]
                if own1["own_core"] is not None and own1["rate_hz"] == 1000.0
            ]
        ),
        *(
            [
                f"| the same, the daemon alone on CPU {r['own_core']} (its cycle at SCHED_FIFO {OWN_CORE_PRIORITY}), the sensor and the subscriber on the other CPUs | {r['max_rate_hz_own_core']:g} Hz | bare loop, the same placement {r['max_rate_hz_own_core_bare_loop']:g} Hz | — | 1 kHz on an otherwise idle core |"
            ]
            if r.get("own_core") is not None
            else []
        ),
        *(
            [
                f"| `proprio {k}` attached at its default rate: overruns, deadline → put p50 / p99 (µs); the dashboard's CPU (% of a core) | {d['with']['overrun_pct']:.3f} %, {d['with']['deadline_to_put_us']['p50']:.0f} / {d['with']['deadline_to_put_us']['p99']:.0f}; {', '.join(f'{n} {v:.0f} %' for n, v in d['dashboard_cpu_pct'].items())} | without it {d['without']['overrun_pct']:.3f} %, {d['without']['deadline_to_put_us']['p50']:.0f} / {d['without']['deadline_to_put_us']['p99']:.0f} | {d['with']['deadline_to_put_us']['p99'] - d['without']['deadline_to_put_us']['p99']:+.0f} µs p99 | — |"
                for k, d in r.get("dashboards", {}).items()
            ]
        ),
        f"| RSS (MB) / slope (MB/min): the daemon; beside it the simulator's process, and the daemon as deployed | {r['rss_mb']:.1f} / {r['rss_slope_mb_per_min']:+.3f} | simulator process {r['rss_simulator_process_mb']:.1f}; as deployed {r['rss_mb_as_deployed']:.1f} | — | ≤ 200, flat |",
        "",
        "| estimator | grips6 p50 / p99 µs | pallet4 p50 / p99 µs |",
        "|---|---|---|",
    ]
    for kind in ESTIMATORS:
        a, b = r["estimator_cpu_us"][f"grips6/{kind}"], r["estimator_cpu_us"][f"pallet4/{kind}"]
        lines.append(f"| {kind} | {a['p50']:.1f} / {a['p99']:.1f} | {b['p50']:.1f} / {b['p99']:.1f} |")
    lines += [
        "",
        "| rate | fed by | overruns | lateness p50 / p99 µs | bare loop, same rate (beside the sensor process where the daemon had it): overruns, lateness p99 µs |",
        "|---|---|---|---|---|",
    ]
    for x in r["rates"]:
        bare = f"{x['bare_overrun_pct']:.3f} %, {x['bare_lateness_us']['p99']:.0f}" if "bare_overrun_pct" in x else "—"
        where = "" if x["own_core"] is None else f", the daemon alone on CPU {x['own_core']} (its cycle {_own_core_text(x)})"
        lines.append(
            f"| {x['rate_hz']:g} Hz | {x['feed']}{'' if x['embedded_sim'] else ' (as deployed)'}{where} | {x['overrun_pct']:.3f} % | {x['lateness_us']['p50']:.0f} / {x['lateness_us']['p99']:.0f} | {bare} |"
        )
    return "\n".join(lines)
