"""The embedded simulator as a child process (simulator.process): what crosses the socket
pairs, how it starts, fails and ends.

The frames are checked against the child's own ground truth (the true joint state it sends
with each tick): a decoded position equals the true q of its tick to within the DBC's
quantum.  The daemon side (``proprio run``) is covered end to end by test_e2e and the
others; here the process itself, and that the daemon leaves no child behind.
"""

from __future__ import annotations

import dataclasses
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import DEFAULT_YAML, free_port, wait_for
from proprio.core import build
from proprio.core.config import load_config
from proprio.core.wire import decode_joint, decode_wrench
from proprio.drivers.dbc import load_dbc
from proprio.gateway.command import build_setpoint_frames
from proprio.simulator.process import SimProcess


class Collect:
    """A publisher stand-in: keeps every payload put (thread-safe append)."""

    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.payloads.append(bytes(payload))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped) is not running
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
def test_frames_cross_the_socket_pair_carrying_the_true_joint_state() -> None:
    """Every joint's frame arrives, stamped by the kernel after its tick's send time; decoded and
    calibrated, each tick's positions equal the child's true q of that tick within the DBC
    quantum; the truth wrench arrives in the wire format; the status reports the child."""
    cfg = load_config(DEFAULT_YAML)
    truth, truth_joint = Collect(), Collect()
    sim = SimProcess(cfg, truth, truth_joint, follow_setpoints=False)
    sim.start()
    bus = sim.open_bus()
    ingest = build.build_ingest(cfg)
    builder = build.build_joint_state_builder(cfg)
    store = ingest.store
    ticks: list[tuple[float, np.ndarray]] = []  # (the tick's earliest kernel stamp, calibrated q)
    try:
        assert sim.ready.wait(60.0), sim.error
        last = store.frames.copy()
        deadline = time.monotonic() + 30.0
        while len(ticks) < 500 and time.monotonic() < deadline:
            msg = bus.recv(0.5)
            if msg is None:
                continue
            assert ingest.handle(msg) >= 0, ingest.counters
            if (store.frames > last).all():  # every joint's frame of one tick is in
                last = store.frames.copy()
                builder.update(store.position_history, store.p_a_pa, store.p_b_pa, store.current_a)
                ticks.append((float(store.rx_time_s.min()), builder.q_rad.copy()))
        assert len(ticks) >= 500, (len(ticks), ingest.counters)
        wait_for(lambda: sim.report.get("frames_sent", 0) >= 3000, 10.0, "a status report")
        st = sim.status()
        assert st["process"]["running"] and st["process"]["pid"] == sim.pid and st["error"] is None, st
        assert st["frames_sent"] >= 3000 and st["send_errors"] == 0 and st["t_s"] > 0.5 and not st["following_setpoints"], st
    finally:
        bus.shutdown()
        rc = sim.stop()
    assert rc == 0 and not _alive(sim.pid)  # type: ignore[arg-type]
    c = ingest.counters
    assert c.unknown_id == c.wrong_length == c.duplicate == c.decode_errors == 0, c
    joints = [decode_joint(p, 3) for p in truth_joint.payloads]
    t_true = np.array([j.sample_time_ns for j in joints]) * 1e-9
    assert np.all(np.diff(t_true) > 0)
    db = load_dbc(cfg.can.dbc)
    quantum = np.array([db.get_message_by_name(j.frame).get_signal_by_name(j.signals.position).scale * abs(j.position_scale) for j in cfg.joints])
    errors = []
    for rx_s, q in ticks:
        i = int(np.searchsorted(t_true, rx_s, side="right")) - 1  # the tick sent last before the frame was queued
        assert i >= 0, (rx_s, t_true[0])
        errors.append(np.abs(q - joints[i].arrays[0]))
    err = np.array(errors)
    assert np.all(err <= 0.5 * quantum + 1e-9), (err.max(axis=0), quantum)
    w = decode_wrench(truth.payloads[-1])
    assert len(truth.payloads) >= len(joints) - 1 and np.all(np.isfinite([w.force_n, w.torque_nm]))


@pytest.mark.slow
def test_setpoint_frames_reach_the_child_and_it_follows_them() -> None:
    """The daemon's set point frames go down the same socket pair: the child counts them and its
    arm follows (the in-process runner's behaviour, test_command)."""
    cfg = load_config(DEFAULT_YAML)
    sim = SimProcess(cfg, None, None, follow_setpoints=True)
    sim.start()
    bus = sim.open_bus()
    try:
        assert sim.ready.wait(60.0), sim.error
        frames = build_setpoint_frames(cfg)
        q = np.zeros(len(cfg.joints))
        for _ in range(50):
            for f in frames:
                f.pack(q)
                bus.send(f.msg)
            while bus.recv(0.0) is not None:  # keep the sensor frames from filling the pair
                pass
            time.sleep(0.002)
        wait_for(
            lambda: sim.status()["setpoint_frames"] >= 50 * len(frames) and sim.status()["following_setpoints"], 10.0, "the child to follow the set points"
        )
    finally:
        bus.shutdown()
        sim.stop()


@pytest.mark.slow
def test_a_child_that_cannot_start_is_reported_not_fatal(tmp_path: Path) -> None:
    """A URDF that is gone by the time the child builds the arm: it reports why and exits 1;
    the daemon's side records it as the simulator's error, and stop() still returns."""
    cfg = load_config(DEFAULT_YAML)
    cfg = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, urdf=str(tmp_path / "gone.urdf")))
    sim = SimProcess(cfg, None, None, follow_setpoints=False)
    sim.start()
    try:
        wait_for(lambda: sim.error is not None and sim.proc is not None and sim.proc.poll() is not None, 60.0, "the child's error")
        assert "could not start" in sim.error and sim.proc.returncode == 1, sim.error  # type: ignore[operator, union-attr]
        assert not sim.status()["process"]["running"] and not sim.ready.is_set()
    finally:
        sim.stop()


@pytest.mark.slow
def test_the_child_ends_by_itself_when_the_daemon_is_gone() -> None:
    """The daemon killed hard (its sockets closed, no SIGTERM): the child's next send fails and it exits."""
    cfg = load_config(DEFAULT_YAML)
    sim = SimProcess(cfg, Collect(), None, follow_setpoints=False)
    sim.start()
    try:
        assert sim.ready.wait(60.0), sim.error
        assert sim.proc is not None
        sim._stopping = True  # as if the daemon were gone: no SIGTERM, only its sockets closed
        assert sim._can is not None and sim._link is not None
        sim._can.close()
        sim._link.close()
        sim.proc.wait(10.0)
        assert not _alive(sim.proc.pid)
    finally:
        sim.stop()


@pytest.mark.slow
def test_the_daemon_runs_the_simulator_as_its_child_and_ends_it() -> None:
    """``proprio run``'s Gateway with the embedded default: the simulator is a child process
    (status.simulator.process), the wrench goes valid from its frames, and close() ends it."""
    from proprio.estimator.quality import Flags
    from proprio.gateway.daemon import Gateway

    cfg = load_config(DEFAULT_YAML)
    gw = Gateway(cfg, listen=[f"tcp/127.0.0.1:{free_port()}"], status_sink=lambda line: None)
    gw.start()
    th = threading.Thread(target=gw.run, daemon=True)
    th.start()
    pid = None
    try:
        wait_for(lambda: gw.last_flags & int(Flags.VALID), 60.0, "valid output from the child's frames")
        st = gw.status()
        pid = st["simulator"]["process"]["pid"]
        assert pid != os.getpid() and _alive(pid) and st["simulator"]["process"]["running"], st["simulator"]
        assert st["bus"]["transport"].startswith("unix datagram socket pair"), st["bus"]
        # its socket read by the compiled ingest where that was built (else through python-can)
        assert st["ingest"] == {"compiled": gw.ingest.compiled, "reads_socket": gw.ingest.compiled}, st["ingest"]
    finally:
        gw.request_stop()
        th.join(5.0)
        gw.close()
    assert pid is not None and not _alive(pid)


@pytest.mark.slow
def test_the_childs_realtime_priority_is_applied_or_reported() -> None:
    """``simulator.realtime_priority``: as root (CI) the child's loop runs SCHED_FIFO at that
    priority (read back from the kernel); without the privilege the child says why and plays on."""
    cfg = load_config(DEFAULT_YAML, {"gateway.realtime_priority": 50, "simulator.realtime_priority": 40})
    sim = SimProcess(cfg, None, None, follow_setpoints=False)
    sim.start()
    try:
        assert sim.wait_ready(60.0), sim.error
        wait_for(lambda: sim.report.get("frames_sent", 0) > 0, 10.0, "a report after the loop started")
        rt = sim.status()["realtime"]
        if os.geteuid() == 0:
            assert rt == {"priority": 40, "error": None}, rt
            assert os.sched_getscheduler(sim.pid) == os.SCHED_FIFO and os.sched_getparam(sim.pid).sched_priority == 40  # type: ignore[arg-type]
        else:
            assert rt["priority"] == 0 and "PermissionError" in rt["error"], rt
        assert sim.status()["process"]["running"]
    finally:
        sim.stop()


@pytest.mark.slow
def test_frames_queued_before_the_daemon_reads_keep_their_send_stamps() -> None:
    """The child plays before the daemon opens its bus: the backlog must carry the kernel's
    stamps of when each frame was queued, in order with what follows.  (Stamped when read
    instead, as when the receiving end asked for stamps only on opening its bus, the backlog's
    stamps came after those of the frames sent next: a python-can ASC log of such a recording
    then replayed through hours of empty cycles.)"""
    cfg = load_config(DEFAULT_YAML)
    sim = SimProcess(cfg, None, None, follow_setpoints=False)
    sim.start()
    try:
        assert sim.wait_ready(60.0), sim.error
        wait_for(lambda: sim.report.get("frames_sent", 0) >= 300, 10.0, "a backlog of frames")
        bus = sim.open_bus()
        t_open = time.time()
        stamps = []
        try:
            deadline = time.monotonic() + 20.0
            while len(stamps) < 3000 and time.monotonic() < deadline:
                msg = bus.recv(0.5)
                if msg is not None:
                    stamps.append(msg.timestamp)
        finally:
            bus.shutdown()
    finally:
        sim.stop()
    ts = np.array(stamps)
    assert len(ts) >= 3000 and np.all(np.diff(ts) >= 0.0), np.diff(ts).min()
    assert ts[0] < t_open - 0.05  # the backlog's first frame: stamped when sent, well before the bus opened


@pytest.mark.slow
def test_sim_waits_for_the_gateway_before_its_first_frame() -> None:
    """`proprio sim --wait-for-gateway S` sends nothing until a gateway's status says it cycles
    (so a separate gateway receives every frame the simulator says it sent); without a
    gateway it exits 1 after S seconds, naming the option; S ≤ 0 is exit 2."""
    import re
    import signal
    import subprocess
    import sys

    from conftest import REPO, Proc

    r = subprocess.run([sys.executable, "-m", "proprio.cli", "sim", "--wait-for-gateway", "0"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--wait-for-gateway" in r.stderr and "Traceback" not in r.stderr, r.stderr
    ep = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-m", "proprio.cli", "sim", "--connect", ep, "--wait-for-gateway", "2"], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 1 and "--wait-for-gateway" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert time.monotonic() - t0 >= 2.0 and "no frame before a gateway's status" in r.stdout and "stopped after" not in r.stdout, r.stdout
    # a gateway (no simulator of its own: it cycles on no data) started after the simulator
    from proprio.core.client import GatewayClient

    sim = Proc(["sim", "--connect", ep, "--wait-for-gateway", "120"])
    gw = None
    try:
        _wait_for_line(sim, "no frame before a gateway's status", 60.0)  # up and waiting before the gateway starts
        gw = Proc(["run", "--no-sim", "--listen", ep])
        with GatewayClient([ep], load_config(DEFAULT_YAML).gateway.zenoh.key_prefix, connect_timeout_s=60.0, truth=True) as client:
            wait_for(lambda: (st := client.status()) is not None and st["cycles"] > 0, 60.0, "the gateway cycling", gw)
            # it plays now: its true wrench (published with each tick) reaches the client
            wait_for(lambda: len(client.truths) > 100, 30.0, "the simulator's true wrench", gw)
        rc, _, out = sim.stop(signal.SIGTERM, 20.0)
        assert rc == 0, out
        m = re.search(r"stopped after (\d+) frames", out)
        assert m and int(m.group(1)) > 100, out  # 6 frames a tick, more than 100 ticks
    finally:
        sim.kill()
        if gw is not None:
            gw.stop(signal.SIGTERM, 20.0)
            gw.kill()


def _wait_for_line(proc: Any, text: str, timeout_s: float) -> None:
    """Read ``proc``'s output until a line holds ``text``, failing after ``timeout_s`` (s).  The
    lines are read by a thread (a pipe's buffered reader defeats select)."""
    assert proc.p.stdout is not None
    seen: list[str] = []
    found = threading.Event()

    def read() -> None:
        for line in proc.p.stdout:
            seen.append(line)
            if text in line:
                found.set()
                return

    threading.Thread(target=read, daemon=True).start()
    assert found.wait(timeout_s), f"no line with {text!r} within {timeout_s} s: {seen}"
