"""End to end: `proprio run` as a subprocess (embedded simulator on the virtual bus,
Zenoh on a free loopback port), observed from this process with the client."""

from __future__ import annotations

import signal
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import LOAD_SENSITIVE, REPO, Proc, assert_invalid_only_after_stalls, free_port, smooth_plant_overrides, wait_for, write_client_auth, write_usrpwd
from proprio.core.client import GatewayClient
from proprio.core.config import load_config
from proprio.core.zenoh_io import NotReachable
from proprio.estimator import kernels

pytestmark = pytest.mark.slow  # every test here runs the daemon, a benchmark or a simulation: seconds to minutes each

KEY_PREFIX = "proprio/grips6"
START_TIMEOUT_S = 30.0  # importing pinocchio and zenoh on a cold, shared 2-core machine


@pytest.fixture
def smooth_config(write_config: Callable[..., Path]) -> Path:
    return write_config(smooth_plant_overrides())


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def connect(endpoint: str) -> Iterator[Callable[..., GatewayClient]]:
    """Connect a client once the gateway is starting (a client session needs its peer up)."""
    clients: list[GatewayClient] = []

    def _connect(joints: bool = False, zenoh_config: Path | None = None) -> GatewayClient:
        c = GatewayClient([endpoint], KEY_PREFIX, truth=True, joints=joints, tau=joints, connect_timeout_s=START_TIMEOUT_S, zenoh_config=zenoh_config)
        clients.append(c)
        return c

    yield _connect
    for c in clients:
        c.close()


def push_and_free(client: GatewayClient, min_push: int, min_free: int, min_samples: int) -> bool:
    """Has the client collected enough samples in contact (>100 N true) and in free space?

    Cheap until enough samples have arrived: the subscriber's callbacks share this
    process's GIL, and copying thousands of samples every poll delays them enough
    that the publisher's DROP congestion control sheds samples."""
    if client.wrench_count() < min_samples:
        return False
    wrenches, truths = client.snapshot()
    if len(wrenches) < min_samples or not truths:
        return False
    _, f_true = match_truth(wrenches, truths)
    mag = np.linalg.norm(f_true, axis=1)
    return bool((mag > 100.0).sum() >= min_push and (mag == 0.0).sum() >= min_free)


def match_truth(wrenches: list[tuple[int, Any]], truths: list[tuple[int, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """For each estimated wrench, the true wrench of the newest simulator step at or before its sample time."""
    t_true = np.array([s.sample_time_ns for _, s in truths])
    f_true = np.array([s.force_n for _, s in truths])
    t_est = np.array([s.sample_time_ns for _, s in wrenches])
    f_est = np.array([s.force_n for _, s in wrenches])
    idx = np.searchsorted(t_true, t_est, side="right") - 1
    ok = idx >= 0
    return f_est[ok], f_true[idx[ok]]


@LOAD_SENSITIVE
def test_run_publishes_at_rate_tracks_truth_and_stops_on_sigterm(
    spawn: Callable[..., Proc], smooth_config: Path, endpoint: str, connect: Callable[..., GatewayClient]
) -> None:
    proc = spawn("run", "--config", str(smooth_config), "--listen", endpoint)
    client = connect()
    wait_for(lambda: (w := client.latest()) is not None and w.valid, START_TIMEOUT_S, "a valid wrench", proc)
    # the scripted trajectory: hover until 1.5 s, press down by 3 s, push until 5 s, slide until 7.5 s
    st0 = wait_for(client.status, 10.0, "status", proc)
    client.clear()
    t0 = time.monotonic()
    wait_for(lambda: push_and_free(client, 600, 300, 5000), 30.0, "samples in contact and in free space", proc, poll_s=0.25)
    wrenches, truths = client.snapshot()
    elapsed = time.monotonic() - t0
    st1 = wait_for(client.status, 10.0, "status", proc)

    # the rate: the daemon keeps its 1 kHz grid and accounts for every period, run or
    # skipped after an overrun (how many it skips is the host's: with the simulator embedded
    # a slower host published at 545-636 Hz, its physics thread holding the GIL 311 µs
    # per tick), and the subscriber receives every cycle's wrench but for rare drops (the two
    # rates cover windows up to a status period apart: 20 % slack)
    wall_s = (st1["time_ns"] - st0["time_ns"]) * 1e-9
    periods = (st1["cycles"] - st0["cycles"]) + (st1["missed_cycles"] - st0["missed_cycles"])
    assert abs(periods - 1000.0 * wall_s) <= 0.03 * 1000.0 * wall_s + 5, (periods, wall_s)
    rate = len(wrenches) / elapsed
    cycle_rate = (st1["cycles"] - st0["cycles"]) / wall_s
    assert 300.0 < rate < 1100.0 and rate > 0.8 * cycle_rate, f"wrench rate {rate:.0f} Hz, cycles {cycle_rate:.0f} Hz, configured 1000"
    seqs = np.array([s.seq for _, s in wrenches])
    # Publishing is CongestionControl.DROP (the issue asks for it: a late wrench is
    # worse than none), so a subscriber that lags on this shared 2-core machine may
    # lose a sample; what must hold is order, no repeats, and losses that are rare,
    # short and visible in seq (a CI run saw 8 lost in 5010, in runs of 1-2: 0.16 %; the
    # a slower host, loaded, 38 in 5173, in runs of 1-4: 0.73 %; a fresh-clone CI run 96 in
    # 5166, the longest run 14: the subscriber, this test's process, stalled for 14 ms).
    gaps = np.diff(seqs)
    assert np.all(gaps >= 1), "seq must increase strictly"
    assert (gaps - 1).sum() <= 0.02 * len(seqs) and gaps.max() <= 25, f"seq gaps: {np.unique(gaps, return_counts=True)}"
    # once warmed up every sample is valid, except where the machine stalled long enough
    # (this shared VM shows stalls of tens of ms) that a joint's data went stale: then the
    # sample must say so (stale, then the estimator's restart with warm-up), and the warm-up
    # after each stall must last no longer than estimator.warmup_ms.  How often the host
    # stalls is the host's: a fixed share of invalid samples (5 %) failed on
    # a host whose embedded simulator alone took 311 µs of the GIL per 1 ms tick (both this
    # commit and the previous one: 350-882 invalid of ~5100); a floor on the valid share
    # still catches an estimator that does not recover.
    from proprio.estimator.quality import describe

    invalid = assert_invalid_only_after_stalls([s for _, s in wrenches[100:]], load_config(smooth_config).estimator.warmup_ms)  # at 1 kHz, a cycle per ms
    assert len(invalid) <= 0.30 * len(wrenches), f"{len(invalid)} invalid samples: {[describe(s.flags) for s in invalid[:5]]}"
    assert client.malformed == 0

    f_est, f_true = match_truth(wrenches, truths)
    push = np.linalg.norm(f_true, axis=1) > 100.0
    assert push.sum() > 500, "the run must include the push against the table"
    rel = np.linalg.norm(f_est[push] - f_true[push], axis=1) / np.linalg.norm(f_true[push], axis=1)
    assert np.median(rel) < 0.10, f"median relative force error in contact {np.median(rel):.3f}"
    free = np.linalg.norm(f_true, axis=1) == 0.0
    assert free.sum() > 200
    assert np.median(np.linalg.norm(f_est[free], axis=1)) < 5.0

    # layout 2 by default: a valid sample carries a finite σ on the force axes, an invalid one
    # +inf (unknown); in the push most errors lie within ±2σ (the benchmark measures coverage)
    assert all(s.version == 2 and s.force_std_n is not None for _, s in wrenches)
    sig = np.array([s.force_std_n for _, s in wrenches])
    ok = np.array([s.valid for _, s in wrenches])
    assert np.all(np.isfinite(sig[ok]) & (sig[ok] > 0.0)) and np.all(np.isinf(sig[~ok]))
    t_true = np.array([s.sample_time_ns for _, s in truths])
    idx = np.searchsorted(t_true, [s.sample_time_ns for _, s in wrenches], side="right") - 1
    f_true_all = np.array([s.force_n for _, s in truths])[np.maximum(idx, 0)]
    in_push = ok & (idx >= 0) & (np.linalg.norm(f_true_all, axis=1) > 100.0)
    err = np.abs(np.array([s.force_n for _, s in wrenches])[in_push] - f_true_all[in_push])
    assert np.mean(err <= 2.0 * sig[in_push]) > 0.8, np.mean(err <= 2.0 * sig[in_push])

    # every published wrench is data-stamped: age small, sample time before publish time
    ages = np.array([s.data_age_ms for _, s in wrenches])
    assert np.median(ages) < 5.0
    assert all(s.sample_time_ns <= s.publish_time_ns for _, s in wrenches)

    rc, stop_s, out = proc.stop(signal.SIGTERM, timeout_s=10.0)
    assert rc == 0, out
    assert stop_s < 2.0, f"took {stop_s:.2f} s to stop"
    assert "rate" in out and "overruns" in out and "dropped" in out and "F [" in out  # the 1 Hz status line
    assert "stopped" in out


def test_status_config_liveliness_and_joint_topics(spawn: Callable[..., Proc], endpoint: str, connect: Callable[..., GatewayClient]) -> None:
    proc = spawn("run", "--listen", endpoint)
    client = connect(joints=True)
    wait_for(lambda: client.latest() is not None, START_TIMEOUT_S, "a wrench", proc)
    assert wait_for(client.alive, 5.0, "the liveliness token")
    # the first periodic status (the queryable answers the monitor's snapshot)
    wait_for(lambda: len(client.status_updates) >= 1 and list(client.tau_ext), 10.0, "a periodic status", proc)
    st = wait_for(lambda: (x := client.status()) is not None and x["cycle_rate_hz"] > 0 and x, 5.0, "the status queryable")
    assert st["version"] == 1 and st["robot"] and st["rate_hz_configured"] == 1000.0
    assert st["cycles"] > 0 and st["frames"]["frames_decoded"] > 0
    assert 500.0 < st["cycle_rate_hz"] < 1100.0
    for k in ("unknown_id", "wrong_length", "duplicate", "counter_jumps", "frames_lost", "dropped"):
        assert k in st["frames"]
    assert st["estimator"]["kind"] == "momentum" and st["bus"]["fault"] is False
    on = kernels.enabled()  # the daemon runs the compiled kernels where they are built (tests/test_kernels.py)
    assert st["estimator"]["compiled"] == {"joint_state": on, "observer": on, "wrench_map": on}
    cfg = wait_for(client.config, 5.0, "the config queryable")
    assert cfg["gateway"]["rate_hz"] == 1000.0 and len(cfg["joints"]) == 6
    assert cfg["gateway"]["zenoh"]["key_prefix"] == KEY_PREFIX
    assert len(client.status_updates) >= 1  # periodic status on the status key
    js = list(client.joint_states)
    assert js and len(js[-1].arrays) == 3 and js[-1].arrays[0].shape == (6,)
    assert np.isfinite(js[-1].arrays[2]).all()
    assert list(client.tau_ext)
    rc, _, out = proc.stop(signal.SIGINT, timeout_s=10.0)
    assert rc == 0, out
    # after a clean stop the token is gone
    assert wait_for(lambda: not client.alive(0.5), 5.0, "the token to disappear")


def test_split_wiring_estimator_process(spawn: Callable[..., Proc], smooth_config: Path, endpoint: str, connect: Callable[..., GatewayClient]) -> None:
    """`run --estimator-process` publishes joint state only; `proprio estimate` turns it into the wrench."""
    gw = spawn("run", "--config", str(smooth_config), "--listen", endpoint, "--estimator-process")
    client = connect(joints=True)
    wait_for(lambda: list(client.joint_states), START_TIMEOUT_S, "joint state", gw)
    assert client.latest() is None, "the daemon must not publish the wrench in split mode"
    est = spawn("estimate", "--config", str(smooth_config), "--connect", endpoint)
    wait_for(lambda: (w := client.latest()) is not None and w.valid, START_TIMEOUT_S, "a valid wrench from the estimator process", est)
    client.clear()
    wait_for(lambda: push_and_free(client, 400, 0, 3100), 30.0, "samples in contact", est, poll_s=0.25)
    assert any(e["level"] != "none" and e["previous"] == "none" for e in client.contacts), list(client.contacts)  # P/contact, from the estimator process
    wrenches, truths = client.snapshot()
    seqs = np.array([s.seq for _, s in wrenches])
    assert len(wrenches) > 3000 and np.all(np.diff(seqs) >= 1)
    f_est, f_true = match_truth(wrenches, truths)
    push = np.linalg.norm(f_true, axis=1) > 100.0
    assert push.sum() > 300
    rel = np.linalg.norm(f_est[push] - f_true[push], axis=1) / np.linalg.norm(f_true[push], axis=1)
    assert np.median(rel) < 0.10
    for p in (est, gw):
        rc, _, out = p.stop(signal.SIGTERM, timeout_s=10.0)
        assert rc == 0, out


def test_watch_once_prints_a_snapshot(spawn: Callable[..., Proc], endpoint: str) -> None:
    gw = spawn("run", "--listen", endpoint)
    w = spawn("watch", "--once", "--connect", endpoint, "--timeout", str(START_TIMEOUT_S))
    try:
        out, _ = w.p.communicate(timeout=START_TIMEOUT_S + 15.0)
        rc = w.p.returncode
    finally:
        w.kill()
    assert rc == 0, out
    for text in ("fx", "fz", "VALID", "seq", "overruns", "frames: decoded", "τ̂ext N·m", "τm N·m"):
        assert text in out, out
    for name in load_config(REPO / "configs" / "grips6.yaml").joint_names:  # per-joint torques, named
        assert name in out, out
    gw.stop(signal.SIGTERM, timeout_s=10.0)


def test_watch_once_without_gateway_fails_cleanly(spawn: Callable[..., Proc], endpoint: str) -> None:
    w = spawn("watch", "--once", "--connect", endpoint, "--timeout", "1.5")
    out, _ = w.p.communicate(timeout=30.0)
    assert w.p.returncode == 1
    assert "no wrench" in out.lower()


def test_sim_alone_plays_and_publishes_truth(spawn: Callable[..., Proc], endpoint: str) -> None:
    """`proprio sim` alone: runs the plant at its frame rate and publishes the true wrench."""
    sim = spawn("sim", "--listen", endpoint)
    c = GatewayClient([endpoint], KEY_PREFIX, truth=True, connect_timeout_s=START_TIMEOUT_S)
    try:
        wait_for(lambda: len(c.truths) > 0, START_TIMEOUT_S, "the true wrench", sim)
        c.clear()
        wait_for(lambda: len(c.truths) > 1000, 20.0, "1000 true wrenches", sim)
        _, truths = c.snapshot()
        assert len(truths) > 1000, len(truths)
        assert all(np.isfinite(s.force_n).all() for _, s in truths)
    finally:
        c.close()
    rc, stop_s, out = sim.stop(signal.SIGTERM, timeout_s=10.0)
    assert rc == 0 and stop_s < 2.0, out
    assert "stopped after" in out


def test_tare_over_zenoh_and_cli(spawn: Callable[..., Proc], endpoint: str, connect: Callable[..., GatewayClient], tmp_path: Path) -> None:
    """With `gateway.zenoh.allow_tare: true` on an authenticating gateway (usrpwd), `proprio tare`
    with the operator's credentials zeroes the estimate at the current pose; `--clear` removes
    the offset; a client without credentials gets no session at all."""
    daemon_file = write_usrpwd(tmp_path, {"operator": "operator-secret"})
    operator = write_client_auth(tmp_path, "operator", "operator-secret")
    gw = spawn("run", "--listen", endpoint, "--zenoh-config", str(daemon_file), "--set", "gateway.zenoh.allow_tare=true")
    client = connect(zenoh_config=operator)
    wait_for(lambda: (w := client.latest()) is not None and w.valid, START_TIMEOUT_S, "a valid wrench", gw)
    with pytest.raises(NotReachable):  # usrpwd: the handshake refuses a peer without credentials
        GatewayClient([endpoint], KEY_PREFIX, connect_timeout_s=2.0)
    t = spawn("tare", "--connect", endpoint, "--zenoh-config", str(operator))
    out, _ = t.p.communicate(timeout=60)
    assert t.p.returncode == 0, out
    reply = __import__("json").loads(out.strip().splitlines()[-1])
    assert reply["ok"] and reply["tared"] and len(reply["tare_wrench"]) == 6
    # tared is informational: a tared wrench is valid (not necessarily the first: a stall of this
    # shared VM while `proprio tare` starts can make a joint stale, and the estimator warm up again)
    wait_for(lambda: (s := client.latest()) is not None and s.flags & (1 << 8) and s.valid, 5.0, "a valid tared wrench")
    wait_for(lambda: (st := client.status()) is not None and st["estimator"]["tared"] is True, 5.0, "status to report the tare")
    rep = client.tare(clear=True)
    assert rep is not None and rep["ok"] and not rep["tared"] and rep["tare_wrench"] == [0.0] * 6
    wait_for(lambda: (s := client.latest()) is not None and not s.flags & (1 << 8), 5.0, "the tared flag to clear")
    rc, _, out = gw.stop(signal.SIGTERM, timeout_s=10.0)
    assert rc == 0, out


def test_tare_is_off_by_default(spawn: Callable[..., Proc], endpoint: str, connect: Callable[..., GatewayClient]) -> None:
    """The default daemon declares no tare queryable: a query on P/tare gets no reply, the
    estimate is not tared, and `proprio tare` fails saying why."""
    gw = spawn("run", "--listen", endpoint)
    client = connect()
    wait_for(lambda: (w := client.latest()) is not None and w.valid, START_TIMEOUT_S, "a valid wrench", gw)
    assert client.tare(timeout_s=2.0) is None
    assert client.query(f"{KEY_PREFIX}/tare/clear", timeout_s=1.0) is None
    assert client.query(f"{KEY_PREFIX}/**", timeout_s=1.0) is not None  # the read-only queryables do answer
    t = spawn("tare", "--connect", endpoint, "--timeout", "3")
    out, _ = t.p.communicate(timeout=60)
    assert t.p.returncode == 1 and "allow_tare" in out, out
    st = wait_for(client.status, 5.0, "status")
    assert st["estimator"]["tared"] is False and st["estimator"]["tare_requests"] == 0
    client.clear()
    wait_for(lambda: client.wrench_count() >= 200, 10.0, "200 more wrenches", gw)
    wrenches, _ = client.snapshot()
    assert not any(s.flags & (1 << 8) for _, s in wrenches), "no wrench may carry the tared flag"
    rc, _, out = gw.stop(signal.SIGTERM, timeout_s=10.0)
    assert rc == 0, out


@pytest.mark.parametrize("kind", ["direct", "luenberger", "sliding"])
def test_every_estimator_runs_in_the_daemon(spawn: Callable[..., Proc], endpoint: str, connect: Callable[..., GatewayClient], kind: str) -> None:
    gw = spawn("run", "--listen", endpoint, "--set", f"estimator.kind={kind}")
    client = connect()
    wait_for(lambda: (w := client.latest()) is not None and w.valid, START_TIMEOUT_S, f"a valid wrench from {kind}", gw)
    wait_for(lambda: len(client.wrenches) >= 300, 10.0, "300 wrenches", gw)
    wrenches, _ = client.snapshot()
    assert all(np.isfinite(s.force_n).all() for _, s in wrenches)
    st = wait_for(client.status, 5.0, "status")
    assert st["estimator"]["kind"] == kind
    rc, _, out = gw.stop(signal.SIGTERM, timeout_s=10.0)
    assert rc == 0, out


def test_ros2_topics_carry_the_native_wrench(spawn: Callable[..., Proc], endpoint: str, connect: Callable[..., GatewayClient]) -> None:
    """``proprio run`` with ROS 2 on: every ROS wrench equals the native P/wrench of the same
    sample time, and a status period brings a DiagnosticArray."""
    from proprio.core.ros2_cdr import typestore
    from proprio.core.zenoh_io import open_session

    wrench_key = "0/proprio/wrench/geometry_msgs::msg::dds_::WrenchStamped_/RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77"
    gw = spawn("run", "--listen", endpoint, "--set", "gateway.ros2.enabled=true", "--set", "estimator.wrench.frame=tip")
    client = connect()
    sub_s = open_session("client", [], [endpoint])
    ros: list[tuple[bytes, bytes]] = []
    diag: list[bytes] = []
    subs = [
        sub_s.declare_subscriber(wrench_key, lambda s: ros.append((s.payload.to_bytes(), s.attachment.to_bytes() if s.attachment is not None else b""))),
        sub_s.declare_subscriber("0/diagnostics/diagnostic_msgs::msg::dds_::DiagnosticArray_/**", lambda s: diag.append(s.payload.to_bytes())),
    ]
    try:
        wait_for(
            lambda: (w := client.latest()) is not None and w.valid and len(ros) > 500 and len(diag) >= 1, START_TIMEOUT_S, "valid wrenches on both sides", gw
        )
        native = {s.publish_time_ns: s for _, s in client.snapshot()[0]}  # the ROS attachment's source time is the native publish time
    finally:
        for s in subs:
            s.undeclare()
        sub_s.close()
    ts = typestore()
    matched = 0
    for p, att in list(ros):
        m = ts.deserialize_cdr(p, "geometry_msgs/msg/WrenchStamped")
        n = native.get(struct.unpack_from("<q", att, 8)[0])
        if n is None:
            continue
        f = m.wrench.force
        assert (f.x, f.y, f.z) == n.force_n and n.valid and n.frame_id == 1  # the tip frame, as the native one
        assert m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec == n.sample_time_ns
        matched += 1
    assert matched > 100, matched
    d = ts.deserialize_cdr(diag[-1], "diagnostic_msgs/msg/DiagnosticArray")
    assert d.status[0].name.startswith("proprio_gateway") and {kv.key for kv in d.status[0].values} >= {"valid", "force_n", "force_std_n"}
    rc, _, out = gw.stop(signal.SIGTERM, timeout_s=10.0)
    assert rc == 0, out
