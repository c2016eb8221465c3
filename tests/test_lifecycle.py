"""The daemon's lifecycle under signals, systemd and a failing bus.

SIGTERM/SIGINT stop within 1 s with the recording finalized and exit code 0;
systemd's notify protocol (readiness, watchdog only while the cycle runs,
stopping); SIGHUP applies ``estimator.*`` live and reports the rest; a python-can
bus that raises is reopened while the daemon keeps publishing invalid samples.
"""

from __future__ import annotations

import signal
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
import yaml

from conftest import DEFAULT_YAML, LOAD_SENSITIVE, Proc, free_port, run_cycles, wait_for
from proprio.core.client import GatewayClient
from proprio.core.config import load_config
from proprio.estimator.quality import Flags

START_TIMEOUT_S = 60.0


class NotifySocket:
    """A stand-in for systemd's NOTIFY_SOCKET: collects the datagrams the daemon sends."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.messages: list[tuple[float, str]] = []

    def poll(self) -> list[str]:
        while True:
            try:
                data = self.sock.recv(65536)
            except (TimeoutError, BlockingIOError):
                break
            self.messages.append((time.monotonic(), data.decode()))
        return [m for _, m in self.messages]

    def has(self, line: str) -> bool:
        return any(line in m.splitlines() for m in self.poll())

    def close(self) -> None:
        self.sock.close()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
@LOAD_SENSITIVE
def test_a_signal_stops_within_a_second_with_the_recording_finalized(tmp_path: Path, sig: int) -> None:
    """Under a systemd-like environment: READY=1 once cycling, WATCHDOG=1 pings at half the
    watchdog period, STOPPING=1, and a stop within 1 s leaving a complete MCAP and exit 0."""
    from proprio.recording.reader import RecordingFile, recording_files

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ns = NotifySocket(tmp_path / "notify.sock")
    proc = Proc(["run", "--listen", endpoint, "--record", str(tmp_path / "rec")], env={"NOTIFY_SOCKET": str(ns.path), "WATCHDOG_USEC": "400000"})
    try:
        wait_for(lambda: ns.has("READY=1"), START_TIMEOUT_S, "READY=1", proc)
        t_ready = time.monotonic()
        with GatewayClient([endpoint], "proprio/grips6", connect_timeout_s=30.0) as client:
            wait_for(lambda: (w := client.latest()) is not None and w.valid, 30.0, "a valid wrench", proc)
        wait_for(lambda: ns.poll() and sum(1 for t, m in ns.messages if t > t_ready and "WATCHDOG=1" in m) >= 3, 5.0, "watchdog pings", proc)
        pings = [t for t, m in ns.messages if "WATCHDOG=1" in m]
        gaps = [b - a for a, b in zip(pings, pings[1:])]
        assert max(gaps[-3:]) < 0.4, gaps  # within the watchdog period (0.2 s nominal)
        assert any(m.startswith("STATUS=") or "\nSTATUS=" in m for m in ns.poll())
        rc, stop_s, out = proc.stop(sig, timeout_s=10.0)
    finally:
        proc.kill()
    ns.poll()
    ns.close()
    assert rc == 0, out
    assert stop_s < 1.0, f"took {stop_s:.2f} s to stop"
    print(f"stopped {stop_s * 1e3:.0f} ms after the signal")
    assert any("STOPPING=1" in m for _, m in ns.messages)
    files = recording_files([tmp_path / "rec"])
    assert files
    rf = RecordingFile(files[-1]).scan()
    assert rf.complete and not rf.truncated, (rf.damage, out)


@pytest.mark.slow
def test_the_watchdog_stays_silent_while_the_cycle_is_stuck(tmp_path: Path) -> None:
    """A cycle that stops making progress gets no keep-alive: systemd would restart the unit."""
    from proprio.gateway.daemon import Gateway
    from proprio.gateway.systemd import SystemdNotifier

    ns = NotifySocket(tmp_path / "notify.sock")
    cfg = load_config(DEFAULT_YAML)
    gw = Gateway(
        cfg,
        listen=[f"tcp/127.0.0.1:{free_port()}"],
        status_sink=lambda line: None,
        notifier=SystemdNotifier({"NOTIFY_SOCKET": str(ns.path), "WATCHDOG_USEC": "200000"}),
    )
    release = threading.Event()
    stuck = threading.Event()
    real = gw._cycle

    def cycle(t_ns: int, dt_s: float, late: bool) -> None:
        if gw.stats.cycles == 300:
            stuck.set()
            release.wait(5.0)  # the cycle hangs (a driver call that never returns)
        real(t_ns, dt_s, late)

    gw.loop.step = cycle
    gw.start()
    th = threading.Thread(target=gw.run, daemon=True)
    th.start()
    try:
        wait_for(lambda: stuck.is_set(), 30.0, "the cycle to hang")
        time.sleep(0.15)  # one ping may already be under way
        ns.poll()
        n0 = sum("WATCHDOG=1" in m for _, m in ns.messages)
        time.sleep(0.6)  # six ping periods
        n1 = sum("WATCHDOG=1" in m for m in ns.poll())
        assert n1 == n0, f"{n1 - n0} pings while stuck"
        release.set()
        wait_for(lambda: sum("WATCHDOG=1" in m for m in ns.poll()) > n1, 5.0, "pings to resume")
    finally:
        release.set()
        gw.request_stop()
        th.join(5.0)
        gw.close()
        ns.close()


def _status(client: GatewayClient) -> dict[str, Any] | None:
    try:
        return client.status()
    except Exception:
        return None


@pytest.mark.slow
def test_sighup_applies_estimator_changes_live_and_reports_the_rest(tmp_path: Path, write_config: Callable[..., Path]) -> None:
    cfg_path = write_config({})
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = Proc(["run", "--config", str(cfg_path), "--listen", endpoint])
    try:
        with GatewayClient([endpoint], "proprio/grips6", connect_timeout_s=30.0) as client:
            wait_for(lambda: (w := client.latest()) is not None and w.valid, START_TIMEOUT_S, "a valid wrench", proc)
            data = yaml.safe_load(cfg_path.read_text())
            data["estimator"]["momentum"]["gain_per_s"] = 30.0
            data["gateway"]["rate_hz"] = 500.0
            cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
            seq0 = client.latest().seq
            proc.p.send_signal(signal.SIGHUP)
            st = wait_for(lambda: (s := _status(client)) is not None and s["reload"]["count"] >= 1 and s, 10.0, "the reload in status", proc)
            assert st["reload"]["applied"] == ["estimator.momentum.gain_per_s"], st["reload"]
            assert st["reload"]["needs_restart"] == ["gateway.rate_hz"] and st["reload"]["error"] is None
            # the new gain is in effect (P/config answers the effective config), the rate unchanged
            eff = wait_for(lambda: client.config(), 5.0, "P/config", proc)
            assert eff["estimator"]["momentum"]["gain_per_s"] == 30.0 and eff["gateway"]["rate_hz"] == 1000.0
            # publishing went on through the swap (one warm-up restart), and is valid again
            wait_for(lambda: (w := client.latest()) is not None and w.valid and w.seq > seq0 + 300, 10.0, "valid wrenches after the reload", proc)
            # a broken file: reported, nothing changes, the daemon keeps running
            data["estimator"]["momentum"]["gain_per_s"] = -1.0
            cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
            proc.p.send_signal(signal.SIGHUP)
            st = wait_for(lambda: (s := _status(client)) is not None and s["reload"]["count"] >= 2 and s, 10.0, "the failed reload in status", proc)
            assert "estimator.momentum.gain_per_s" in st["reload"]["error"], st["reload"]
            seq1 = client.latest().seq
            wait_for(lambda: (w := client.latest()) is not None and w.valid and w.seq > seq1 + 200, 10.0, "valid wrenches after the failed reload", proc)
        rc, _, out = proc.stop(signal.SIGTERM, 10.0)
        assert rc == 0, out
    finally:
        proc.kill()


class FlakyBus(can.BusABC):
    """Wraps a python-can bus; while ``failing`` is set, recv raises as a broken driver does."""

    def __init__(self, inner: can.BusABC, failing: threading.Event) -> None:
        self.inner = inner
        self.failing = failing
        self.channel_info = "flaky"
        super().__init__(channel=None)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.failing.is_set():
            raise can.CanOperationError("driver error (injected)")
        return self.inner.recv(timeout), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()


@pytest.mark.slow
def test_a_bus_that_raises_is_reopened_while_the_daemon_keeps_publishing(tmp_path: Path) -> None:
    from proprio.gateway.daemon import Gateway

    failing = threading.Event()
    opened: list[int] = []

    class FlakyGateway(Gateway):
        def _open_bus(self) -> can.BusABC:
            opened.append(1)
            if failing.is_set() and len(opened) < 4:
                raise can.CanInitializationError("interface not ready (injected)")  # the first reopens fail too
            return FlakyBus(super()._open_bus(), failing)

    cfg = load_config(DEFAULT_YAML)
    gw = FlakyGateway(cfg, listen=[f"tcp/127.0.0.1:{free_port()}"], status_sink=lambda line: None)
    gw.start()
    th = threading.Thread(target=gw.run, daemon=True)
    th.start()
    try:
        wait_for(lambda: gw.last_flags & int(Flags.VALID), START_TIMEOUT_S, "valid output")
        failing.set()
        wait_for(lambda: gw.last_flags & int(Flags.BUS_FAULT), 2.0, "bus_fault")
        c0 = gw.stats.cycles
        wait_for(lambda: len(opened) >= 3, 5.0, "reopen attempts with backoff")
        wait_for(lambda: gw.stats.cycles > c0 + 500, 5.0, "the cycle to keep running while the bus is broken")
        assert not gw.last_flags & int(Flags.VALID)
        assert gw.ingest.counters.bus_errors >= 1
        failing.clear()
        wait_for(lambda: gw.bus_reopens >= 1 and gw.last_flags & int(Flags.VALID), 10.0, "reopened and valid again")
        st = gw.status()
        assert st["bus"]["reopens"] >= 1 and not st["bus"]["fault"]
        assert th.is_alive()
    finally:
        failing.clear()
        gw.request_stop()
        th.join(5.0)
        gw.close()


def test_the_systemd_unit_matches_what_the_daemon_does() -> None:
    """The shipped unit: notify + watchdog (the daemon sends both), SIGHUP reload, non-root
    with only CAP_SYS_NICE (real-time priority), no restart loop on a config error (exit 2)."""
    import configparser
    import shlex

    from conftest import REPO

    unit = configparser.ConfigParser(strict=False, interpolation=None, comment_prefixes=("#", ";"))
    unit.optionxform = str  # type: ignore[assignment,method-assign]
    unit.read(REPO / "configs" / "systemd" / "proprio.service")
    svc = unit["Service"]
    assert svc["Type"] == "notify" and svc["NotifyAccess"] == "main"
    assert svc["WatchdogSec"].endswith("s") and float(svc["WatchdogSec"][:-1]) >= 1.0
    exec_start = shlex.split(svc["ExecStart"])
    assert exec_start[0].endswith("/proprio") and exec_start[1] == "run" and "--config" in exec_start
    assert "-HUP" in svc["ExecReload"]
    assert svc["User"] not in ("", "root") and svc["AmbientCapabilities"] == "CAP_SYS_NICE" == svc["CapabilityBoundingSet"]
    assert int(svc["LimitRTPRIO"]) >= 1 and svc["Restart"] == "on-failure" and svc["RestartPreventExitStatus"] == "2"
    assert "AF_CAN" in svc["RestrictAddressFamilies"].split()
    # the daemon stops within 1 s (test above): the stop timeout leaves margin for the recorder
    assert float(svc["TimeoutStopSec"].rstrip("s")) >= 3.0
    assert unit["Install"]["WantedBy"] == "multi-user.target"


@pytest.mark.slow
def test_realtime_settings_denied_are_reported_not_fatal(tmp_path: Path) -> None:
    """gateway.realtime_priority without the privilege: a warning in status, the cycle runs.
    gateway.cpu_affinity moves every thread of the daemon (Zenoh's, the monitor), not only the
    cycle's; the embedded simulator's process, started before, keeps its CPUs."""
    import os

    from proprio.core.config import load_config as load
    from proprio.core.loop import set_process_affinity
    from proprio.gateway.daemon import Gateway

    mine = os.sched_getaffinity(0)
    cpu = min(mine)
    cfg = load(DEFAULT_YAML, {"gateway.realtime_priority": 50, "gateway.cpu_affinity": [cpu]})
    gw = Gateway(cfg, listen=[f"tcp/127.0.0.1:{free_port()}"], status_sink=lambda line: None)
    gw.start()
    threads_before = set(os.listdir("/proc/self/task"))
    th = threading.Thread(target=gw.run, daemon=True)
    th.start()
    try:
        wait_for(lambda: gw.stats.cycles > 100, 30.0, "cycles")
        rt = gw.status()["realtime"]
        assert rt["affinity"] == [cpu]
        # the threads started before the cycle (Zenoh's runtime, the monitor) are moved too
        moved = {int(t): os.sched_getaffinity(int(t)) for t in threads_before & set(os.listdir("/proc/self/task"))}
        assert len(moved) > 3 and all(cpus == {cpu} for cpus in moved.values()), moved
        assert gw.sim is not None and gw.sim.proc is not None and os.sched_getaffinity(gw.sim.proc.pid) == mine
        assert 0.0 < rt["gil_switch_interval_s"] <= 0.001 + 1e-9, rt  # bounded below Python's 5 ms default
        import gc

        assert rt["gc_frozen_objects"] > 10_000 and gc.get_freeze_count() > 10_000, rt  # start-up's objects out of the collector's scans
        if os.geteuid() == 0:  # root may: SCHED_FIFO granted (CI runs as root)
            assert rt["priority"] == 50 and rt["error"] is None, rt
        else:
            assert rt["priority"] == 0 and "PermissionError" in rt["error"], rt
    finally:
        gw.request_stop()
        th.join(5.0)
        gw.close()
        set_process_affinity(mine)  # the test's process: the daemon moved it with its threads
        import gc

        gc.unfreeze()  # and froze its objects


@pytest.mark.slow
def test_a_starved_cycle_counts_overruns_and_keeps_its_grid() -> None:
    """Every 20th cycle loses 3.5 ms (the CPU taken away): each such cycle is an overrun,
    the missed periods are skipped (deadlines stay on the original 1 ms grid, never two
    cycles for one deadline to catch up), and status reports it.  (The age a wrench carries
    is pinned in test_faults: here the sender keeps running, so the data stays fresh.)"""
    from proprio.gateway.daemon import Gateway

    cfg = load_config(DEFAULT_YAML)
    gw = Gateway(cfg, listen=[f"tcp/127.0.0.1:{free_port()}"], status_sink=lambda line: None)
    starts: list[int] = []
    real = gw._cycle
    period = gw.period_ns

    def cycle(t_ns: int, dt_s: float, late: bool) -> None:
        starts.append(gw.stats.deadline_ns)
        real(t_ns, dt_s, late)
        if gw.stats.cycles >= 500 and gw.stats.cycles % 20 == 0:
            t_end = time.monotonic_ns() + 3_500_000
            while time.monotonic_ns() < t_end:  # busy, as a starved thread would be
                pass

    gw.loop.step = cycle
    st = run_cycles(gw, 3000)
    stalls = sum(1 for k in range(500, 3000) if k % 20 == 0)
    assert gw.stats.overruns >= stalls and gw.stats.missed_cycles >= 3 * stalls, (gw.stats.overruns, gw.stats.missed_cycles, stalls)
    d = np.array(starts, dtype=np.int64)  # each cycle's deadline
    assert ((d - d[0]) % period == 0).all(), "the schedule never drifts off its grid"
    steps = np.diff(d) // period
    assert steps.min() >= 1, "never two cycles on one deadline (no burst to catch up)"
    assert (steps[500:] > 1).sum() >= stalls, "the periods missed in a stall are skipped"
    assert st["overruns"] == gw.stats.overruns and st["missed_cycles"] == gw.stats.missed_cycles
    # the stall shows as the longest step, not as wake-up lateness: the loop wakes on the next
    # grid point after an overrun, so lateness stays the scheduler's jitter
    assert st["work_us_max"] >= 3500.0, st["work_us_max"]
    assert st["lateness_us"]["samples"] == min(st["cycles"], len(gw.stats.lateness_us)), st["lateness_us"]  # how many cycles its percentiles span
    # deadline → the wrench put: every cycle put one (the stall here comes after the put)
    dp = st["deadline_to_put_us"]
    assert dp["samples"] == min(st["cycles"], len(gw.stats.response.values_us)) and dp["p50"] <= dp["p99"] <= dp["max"], dp
