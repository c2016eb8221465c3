"""`proprio bench perf --quick` runs end to end and writes the documented JSON shape.

No assertion on timings (a shared 2-core VM): the figures are the benchmark's output,
the README's table, not a test's pass criterion.  What is pinned: every phase ran,
with its baseline in the same run, and the counts that must hold whatever the speed
(no frame lost at the rates reported as zero-loss, the daemons exited cleanly).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import LOAD_SENSITIVE, REPO
from proprio.core.wire import DT, HEADER, WRENCH_V2
from proprio.drivers import kernel as ingest_kernel
from proprio.estimator import kernels


@pytest.mark.slow
@LOAD_SENSITIVE
def test_bench_perf_quick_writes_the_documented_json(tmp_path: Path) -> None:
    out = tmp_path / "perf.json"
    r = subprocess.run(
        [sys.executable, "-m", "proprio.cli", "bench", "perf", "--quick", "--json", str(out)], cwd=REPO, capture_output=True, text=True, timeout=1800
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    res = json.loads(out.read_text())
    for name in ("grips6/momentum", "grips6/direct", "grips6/luenberger", "grips6/sliding", "pallet4/momentum"):
        cpu = res["estimator_cpu_us"][name]
        assert 0.0 < cpu["p50"] <= cpu["p99"], (name, cpu)
        parts = res["estimator_cpu_breakdown_us"][name]
        assert all(parts[k]["n"] == 1000 for k in ("decode", "actuators", "dynamics", "wrench_map", "pack"))
    lat = res["latency_us"]
    for k in ("gateway", "bare_zenoh"):  # the gateway's counts valid wrenches only (see the runs below)
        assert lat[k]["n"] >= (100 if k == "gateway" else 1000) and 0.0 < lat[k]["p50"] <= lat[k]["p99"] <= lat[k]["max"], (k, lat[k])
    assert math.isclose(lat["ratio_p50"], lat["gateway"]["p50"] / lat["bare_zenoh"]["p50"])
    runs = res["deployed_latency_runs"]
    assert runs["phase_locked"]["phase_lock"]["enabled"] is True and runs["phase_locked"]["phase_lock"]["updates"] > 1000, runs["phase_locked"]["phase_lock"]
    assert runs["free_running"]["phase_lock"] == {"enabled": False}
    assert runs["phase_locked_sensor_thread"]["phase_lock"]["enabled"] is True
    assert [runs[k]["sensor"] for k in ("free_running", "phase_locked", "phase_locked_busy_wait", "phase_locked_sensor_thread")] == [
        "process",
        "process",
        "process",
        "thread",
    ]
    assert runs["phase_locked_busy_wait"]["phase_lock"]["busy_wait"] is True and runs["phase_locked"]["phase_lock"]["busy_wait"] is False
    for k in ("phase_locked", "phase_locked_busy_wait"):  # each target row has its own bare hop, measured just before it
        hop = runs[k]["bare_zenoh_just_before"]
        assert hop["n"] > 500 and 0.0 < hop["p50"] <= hop["p99"], (k, hop)
    assert math.isclose(lat["added_p50_us_vs_hop_just_before"], lat["gateway"]["p50"] - runs["phase_locked"]["bare_zenoh_just_before"]["p50"])
    pairs = lat["phase_locked_pairs"]  # the phase-locked row is the median of alternating (hop, daemon) pairs: one in --quick
    assert len(pairs) == 1 and all(math.isclose(x["added_p50_us"], x["gateway_p50"] - x["bare_zenoh_p50"]) for x in pairs), pairs
    assert math.isclose(lat["added_p50_us_vs_hop_just_before"], sorted(x["added_p50_us"] for x in pairs)[len(pairs) // 2])
    assert runs["phase_locked"]["sensor_bitrate_bps"] == 1e6 and runs["phase_locked_sensor_thread"]["sensor_bitrate_bps"] == 0.0
    assert all(res["step_paced_us"][k]["n"] == 500 for k in ("back_to_back", "paced_asleep", "paced_busy", "back_to_back_python_reference"))
    assert res["step_paced_us"]["compiled"] is kernels.enabled() and res["machine"]["compiled_kernels"] is kernels.enabled()
    pc = res["publish_cpu_us"]  # the cycle's three puts, a subscriber in another process that received them
    assert all(pc[k]["n"] == 1000 and 0.0 < pc[k]["p50"] <= pc[k]["p99"] for k in ("wrench_express", "tau_ext_batched", "joint_state_batched", "all_three")), pc
    # the subscriber got them: each stream, at most what was put (the publishers drop under
    # congestion, as the daemon's: a loaded VM may drop some, so no exact count is pinned)
    got, sent = pc["received"], pc["sent_each"]
    assert sent == 1200 and 0 < got["tau_ext"] <= sent and 0 < got["joint_state"] <= sent and 0 < got["wrench"] <= sent + pc["wrench_warmup_puts"], (
        got,
        sent,
        pc["wrench_warmup_puts"],
    )
    assert pc["payload_bytes"] == {
        "wrench": WRENCH_V2.size,  # the default layout, with σ
        "tau_ext": HEADER.size + DT.size + 8 * 6,
        "joint_state": HEADER.size + DT.size + 8 * 6 * 3,
    }  # grips6's six joints: τ̂ext; q, q̇, τm
    ic = res["ingest_cpu_us"]  # the compiled ingest and its baselines, the same ticks
    assert all(x["bare_sensor_beside"] and x["bare_sensor_frames_drained"] > 1000 for x in res["jitter"]["pairs"]), res["jitter"]["pairs"]
    assert all(ic[k]["n"] == 1000 and 0.0 < ic[k]["p50"] <= ic[k]["p99"] for k in ("socket_compiled", "python_can_compiled_decode", "python_reference")), ic
    assert ic["frames_per_tick"] == 6 and ic["compiled"] is (ingest_kernel.kernel_module is not None and not ingest_kernel.DISABLED)
    assert math.isclose(ic["speedup_p50"], ic["python_reference"]["p50"] / ic["socket_compiled"]["p50"])
    for run in runs.values():
        # latency counts valid wrenches only; a loaded VM stalls the sensor past
        # can.stale_after_ms now and then (flagged stale, as it should be), so not all are:
        # under two CPU hogs the sensor process (six sleeps per tick) gave 46 % valid in one
        # run, and 271 valid of the busy-wait run's wrenches (its spin yields to the hogs)
        assert run["exit_code"] == 0 and run["received"] > 1000 and run["valid"] >= 100, run
        assert math.isclose(run["invalid_pct"], 100.0 * (run["received"] - run["valid"]) / run["received"]), run  # shown beside the latency
    jit = res["jitter"]
    assert jit["gateway_p99_us"] > 0.0 and jit["bare_p99_us"] > 0.0 and math.isclose(jit["ratio_p99"], jit["gateway_p99_us"] / jit["bare_p99_us"])
    assert len(jit["pairs"]) == 1 and jit["ratio_p99"] in [x["ratio_p99"] for x in jit["pairs"]]  # --quick: one pair
    assert jit["pairs"][0]["first"] == "gateway" and jit["pairs"][0]["seconds"] == 5.0
    for key, side in (("gateway_deadline_to_put_us", "gateway"), ("bare_deadline_to_end_us", "bare")):
        d = jit[key]  # deadline → the wrench put (the bare loop: → the end of its step), stalls included
        assert d["samples"] > 1000 and d["p50"] <= d["p99"] <= d["max"] and d == jit["pairs"][0][key], (key, d)
        if side == "bare":
            assert d["p50"] >= 0.0  # it starts at or after its deadline
    assert "| deadline → wrench put at 1 kHz" in r.stdout
    rows = [ln for ln in r.stdout.splitlines() if ln.startswith("| frame → subscriber")]
    assert "the shipped default" in rows[0] and "% invalid" in rows[0], rows  # the table leads with the default config
    for run in [*runs.values(), res["daemon_1khz"]]:  # counts from a window after start-up: fewer than since the start
        assert 0 < run["cycles"] < run["cycles_since_start"] and 0 <= run["overruns"] <= run["overruns_since_start"], run
        assert run["lateness_us"]["samples"] > 0 and run["lateness_window_only"] is (run["lateness_us"]["samples"] <= run["cycles"]), run
    # the lowest rate tried decodes every frame (a failure here is a decoding bug); whether the
    # drain also kept time (ingest_max_fps) depends on the machine: a full run on this VM under
    # a noisy neighbour had it at 1.4 % overruns at 2000 frames/s, so ingest_max_fps read 0
    first = res["ingest"][0]
    assert first["fps"] == 2000 and first["zero_loss"] and first["decoded"] == first["sent"] > 0, first
    assert res["ingest_max_fps"] in (0, *[row["fps"] for row in res["ingest"]])
    for row in res["ingest"]:
        if row["zero_loss"]:
            assert row["decoded"] == row["sent"] and row["lost"] == 0
    own = res["own_core"]
    placements = (False, True) if own is not None else (False,)  # own-core rows need a second CPU
    assert res["rates_hz"] == [1000.0, 2000.0]  # --quick: the sweep's first two rates (a full run: 1, 2, 4 kHz)
    assert sorted((x["rate_hz"], x["embedded_sim"], x["own_core"] is not None) for x in res["rates"]) == sorted(
        [(hz, True, False) for hz in res["rates_hz"]] + [(hz, False, alone) for hz in res["rates_hz"] for alone in placements]
    )
    for x in res["rates"]:  # as deployed: fed by the sensor process, next to a bare loop at its rate
        if not x["embedded_sim"]:
            assert x["feed"] == "sensor process" and x["exit_code"] == 0 and 0.0 <= x["bare_overrun_pct"] <= 100.0 and x["bare_lateness_us"]["p99"] > 0.0, x
            assert x["bare_sensor_beside"] is True, x  # the pair differs by the daemon only
        if x["own_core"] is not None:  # the daemon alone on its core while it ran: every thread of it, nothing else of the run
            assert x["own_core"] == own and x["placement"]["daemon_cpus"] == [own] and x["placement"]["others_on_own_core"] == 0, x["placement"]
            assert x["placement"]["child_processes"] == 1 and x["realtime"]["affinity"] == [own], x
            if os.geteuid() == 0:  # CI runs as root: SCHED_FIFO granted to the cycle and to its bare loop
                assert x["realtime"]["priority"] == 50 and x["bare_realtime_priority"] == 50, x
    assert res["rates"][0]["overrun_pct"] == runs["free_running"]["overrun_pct"]  # 1 kHz: the free-running latency run
    assert res["max_rate_hz"] in (0.0, 1000.0, 2000.0, 4000.0) and res["max_rate_hz_bare_loop"] in (0.0, 1000.0, 2000.0, 4000.0)
    if own is not None:
        assert res["max_rate_hz_own_core"] in (0.0, 1000.0, 2000.0, 4000.0) and res["max_rate_hz_own_core_bare_loop"] in (0.0, 1000.0, 2000.0, 4000.0)
        oj, own1 = res["jitter"]["own_core"], next(x for x in res["rates"] if x["own_core"] is not None and x["rate_hz"] == 1000.0)
        assert oj["own_core"] == own and oj["gateway_p99_us"] == own1["lateness_us"]["p99"] and oj["bare_p99_us"] == own1["bare_lateness_us"]["p99"], oj
        assert math.isclose(oj["ratio_p99"], oj["gateway_p99_us"] / max(oj["bare_p99_us"], 1e-9))
    else:
        assert res["jitter"]["own_core"] is None
    assert 50.0 < res["rss_mb"] < 1000.0 and math.isfinite(res["rss_slope_mb_per_min"])
    assert 50.0 < res["rss_simulator_process_mb"] < 1000.0 and 50.0 < res["rss_mb_as_deployed"] < 1000.0  # the child is measured apart
    assert res["daemon_1khz"]["exit_code"] == 0 and res["daemon_1khz_without_sim"]["exit_code"] == 0
    # the real-time run asked for SCHED_FIFO; the daemon and its simulator report what they got
    rt = res["daemon_1khz_realtime"]
    assert rt["exit_code"] == 0 and rt["cycles"] > 1000 and rt["simulator"]["process"]["running"], rt
    if os.geteuid() == 0:  # CI runs as root: granted
        assert rt["realtime"]["priority"] == 50 and rt["simulator"]["realtime"] == {"priority": 40, "error": None}, (rt["realtime"], rt["simulator"])
    assert 0.0 <= res["jitter"]["with_embedded_sim_realtime_overrun_pct"] <= 100.0
    # each dashboard attached to the daemon as deployed, beside a run without it; it received
    # (the Foxglove client subscribed to every advertised channel got messages) and its CPU is measured
    assert set(res["dashboards"]) == {"watch", "foxglove"}, res.get("dashboards")
    for kind, d in res["dashboards"].items():
        assert 0.0 <= d["with"]["overrun_pct"] <= 100.0 and d["with"]["deadline_to_put_us"]["p99"] > 0.0, (kind, d)
        assert d["without"]["deadline_to_put_us"]["p99"] > 0.0, (kind, d)
        assert all(math.isfinite(v) and v >= 0.0 for v in d["dashboard_cpu_pct"].values()) and d["dashboard_cpu_pct"], (kind, d)
    assert set(res["dashboards"]["foxglove"]["dashboard_cpu_pct"]) == {"foxglove", "foxglove_client"}
    assert res["dashboards"]["foxglove"]["dashboard_received"]["messages"] > 0, res["dashboards"]["foxglove"]
    assert "| `proprio foxglove` attached at its default rate" in r.stdout
    assert "| measure | gateway | baseline (same run) |" in r.stdout


def test_the_phase_locked_latency_is_the_median_pairs() -> None:
    """Of alternating (hop, daemon) pairs, the row quotes the pair whose added latency is the
    median: not the best, not the worst, and the pair's own hop."""
    from proprio.bench.perf import _added, median_by

    def run(gateway_p50: float, hop_p50: float) -> dict[str, dict[str, float]]:
        return {"latency_frame_to_subscriber_us": {"p50": gateway_p50}, "bare_zenoh_just_before": {"p50": hop_p50}}

    runs = [run(300.0, 150.0), run(200.0, 160.0), run(260.0, 170.0)]  # +150, +40, +90
    assert median_by(runs, _added) is runs[2] and _added(runs[2]) == 90.0
    assert median_by(runs[:1], _added) is runs[0]
    assert median_by(runs[1:], _added) is runs[2]  # an even count: the upper of the two


def test_the_jitter_row_is_the_median_pair_by_its_ratio() -> None:
    from proprio.bench.perf import median_by, ratio_p99

    def pair(gw: float, bare: float) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]]]:
        return {"lateness_us": {"p99": gw}}, {"lateness_us": {"p99": bare}}

    pairs = [pair(30.0, 10.0), pair(5.0, 10.0), pair(12.0, 10.0), pair(40.0, 50.0), pair(9.0, 3.0)]  # x3, x0.5, x1.2, x0.8, x3
    assert median_by(pairs, lambda ab: ratio_p99(*ab)) is pairs[2]


def test_a_window_counts_the_cycles_between_its_two_statuses() -> None:
    """Overruns from the window only (not start-up); its lateness is the window's only when
    the later status's ring holds no more cycles than the window ran."""
    from proprio.bench.perf import _window

    def st(cycles: int, overruns: int, samples: int | None) -> dict[str, object]:
        lat: dict[str, float] = {"p50": 1.0, "p99": 9.0}
        if samples is not None:
            lat["samples"] = samples
        return {"cycles": cycles, "overruns": overruns, "missed_cycles": 2 * overruns, "lateness_us": lat}

    w = _window(st(3000, 40, 3000), st(13000, 45, 8192))
    assert (w["cycles"], w["overruns"], w["missed_cycles"]) == (10000, 5, 10) and w["overrun_pct"] == 0.05 and w["lateness_window_only"] is True
    assert (w["overruns_since_start"], w["cycles_since_start"]) == (45, 13000)
    assert _window(st(3000, 40, 3000), st(9000, 45, 8192))["lateness_window_only"] is False  # the ring reaches back before the window
    assert _window(st(0, 0, None), st(20000, 0, None))["lateness_window_only"] is False  # a daemon that does not say: not claimed


def test_the_sustained_rate_is_the_highest_with_every_lower_rate_under_a_tenth_of_a_percent() -> None:
    from proprio.bench.perf import sustained_rate_hz

    def rows(*pct: float) -> list[dict[str, float]]:
        return [{"rate_hz": hz, "overrun_pct": p} for hz, p in zip((4000.0, 1000.0, 2000.0), pct)]  # any order

    assert sustained_rate_hz(rows(0.05, 0.02, 0.099)) == 4000.0
    assert sustained_rate_hz(rows(0.5, 0.02, 0.05)) == 2000.0
    assert sustained_rate_hz(rows(0.05, 0.02, 0.1)) == 1000.0  # 4 kHz under, 2 kHz not: 2 kHz is not sustained, so neither is 4
    assert sustained_rate_hz(rows(0.05, 0.24, 0.0)) == 0.0  # a stalled 1 kHz run: nothing is
    assert sustained_rate_hz([]) == 0.0


def test_an_own_core_run_needs_that_cpu_and_another() -> None:
    from proprio.bench.perf_peer import other_cpus

    cpus = os.sched_getaffinity(0)
    with pytest.raises(ValueError, match="--own-core 4096"):
        other_cpus(4096)
    if len(cpus) == 1:
        with pytest.raises(ValueError, match="needs that CPU and another"):
            other_cpus(min(cpus))
    else:
        assert other_cpus(max(cpus)) == cpus - {max(cpus)}


@pytest.mark.slow
def test_the_bare_loop_can_have_the_sensor_process_beside_it() -> None:
    """``perf_peer loop --sensor-config``: the fed daemon's sensor process runs beside the bare
    loop, sending a tick of frames (six for grips6) per ms to the loop's socket, which each
    cycle empties; the run says so.  Without it, nothing beside the loop."""
    args = [sys.executable, "-m", "proprio.bench.perf_peer", "loop", "--rate", "1000", "--seconds", "1"]
    r = subprocess.run(args + ["--sensor-config", "configs/grips6.yaml", "--bitrate", "1e6"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["cycles"] == 1000 and out["sensor_beside"] is True
    assert 6 * 800 <= out["sensor_frames_drained"] <= 6 * 1200, out  # ~6 per cycle: the sensor ran for the whole loop
    r = subprocess.run(args[:-1] + ["0.2"], cwd=REPO, capture_output=True, text=True, timeout=60)
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert r.returncode == 0 and out["sensor_beside"] is False and out["sensor_frames_drained"] == 0, out


def test_the_bare_loop_on_its_own_core_reports_where_it_ran() -> None:
    """``perf_peer loop --own-core``: the loop's process on that CPU only (the own-core rows'
    baseline); SCHED_FIFO granted or, without the privilege, reported as denied, not a crash."""
    cpu = max(os.sched_getaffinity(0))
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("an own core needs two CPUs")
    r = subprocess.run(
        [sys.executable, "-m", "proprio.bench.perf_peer", "loop", "--rate", "1000", "--seconds", "0.2", "--own-core", str(cpu), "--realtime", "50"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["cpus"] == [cpu] and out["cycles"] == 200
    assert (out["realtime_priority"], out["realtime_error"] is None) in ((50, True), (0, False)), out
    if os.geteuid() == 0:
        assert out["realtime_priority"] == 50


def test_steal_time_is_read_per_cpu_and_never_goes_back() -> None:
    from proprio.bench.perf import cpu_steal_ms, steal_between

    a = cpu_steal_ms()
    b = cpu_steal_ms()
    assert set(a) == set(b) and len(a) >= len(os.sched_getaffinity(0)), (a, b)
    d = steal_between(a, b)
    assert set(d) == {str(c) for c in a} and all(v >= 0.0 for v in d.values()), d


@pytest.mark.slow
def test_own_core_overruns_tool_writes_its_pairs(tmp_path: Path) -> None:
    """``python -m proprio.bench.own_core_overruns``: each pair's daemon alone on the last CPU (every thread of
    it), its bare loop there too, each with the steal time of that CPU."""
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("an own core needs two CPUs")
    out = tmp_path / "own.json"
    r = subprocess.run(
        [sys.executable, "-m", "proprio.bench.own_core_overruns", "--seconds", "2", "--pairs", "1", "--json", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    res = json.loads(out.read_text())
    core = str(res["own_core"])
    (pair,) = res["pairs"]
    d, b = pair["daemon"], pair["bare_loop"]
    assert d["exit_code"] == 0 and d["cycles"] > 1000 and d["placement"]["daemon_cpus"] == [res["own_core"]] and d["placement"]["others_on_own_core"] == 0, d
    assert b["cycles"] == 2000 and core in d["steal_ms"] and core in b["steal_ms"], (d, b)
    if os.geteuid() == 0:
        assert d["realtime"]["priority"] == 50 and b["realtime_priority"] == 50
    assert "| pair | daemon: overruns |" in r.stdout


@pytest.mark.slow
def test_jitter_pairs_tool_writes_its_sets(tmp_path: Path) -> None:
    """``python -m proprio.bench.jitter_pairs``: each set's pairs alternate which side runs first, the daemon's
    figures from its window, the set's median one of its pairs' ratios."""
    out = tmp_path / "jitter.json"
    r = subprocess.run(
        [sys.executable, "-m", "proprio.bench.jitter_pairs", "--sets", "1", "--pairs", "2", "--seconds", "2", "--json", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    res = json.loads(out.read_text())
    (one,) = res["sets"]
    assert [x["first"] for x in one["pairs"]] == ["gateway", "bare"]
    assert all(
        x["gateway_exit_code"] == 0 and x["bare_cycles"] == 2000 and x["gateway_cycles"] > 1000 and x["gateway_p99_us"] > 0.0 and x["bare_p99_us"] > 0.0
        for x in one["pairs"]
    ), one
    assert all(math.isclose(x["ratio_p99"], x["gateway_p99_us"] / x["bare_p99_us"]) for x in one["pairs"])
    assert one["medianratio_p99"] == max(x["ratio_p99"] for x in one["pairs"])  # of two, the upper
    assert all(x["gateway_lateness_window_only"] is False for x in one["pairs"])  # 2 s windows: the 8192-cycle ring reaches back before them
    assert "| pair | first |" in r.stdout


def test_the_datagram_bus_carries_frames_across_the_kernel(tmp_path: Path) -> None:
    """drivers.dgram_bus (the latency benchmark's stand-in for SocketCAN): every field of a frame
    arrives, stamped by the kernel when it was queued (after the sender's call began, before the
    receiver got it, in send order); a receive times out empty; the path is freed at shutdown."""
    import time

    import can

    from proprio.drivers.dgram_bus import DatagramBus

    path = str(tmp_path / "can.sock")
    rx = DatagramBus(path, bind=True)
    tx = DatagramBus(path, bind=False)
    try:
        assert rx.recv(0.0) is None
        t0 = time.time()
        tx.send(can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x01\x02\x03"))
        tx.send(can.Message(arbitration_id=0x111, is_extended_id=False, data=bytes(range(8))))
        a, b = rx.recv(1.0), rx.recv(1.0)
        assert a is not None and b is not None
        assert (a.arbitration_id, a.is_extended_id, bytes(a.data), a.dlc) == (0x1ABCDE, True, b"\x01\x02\x03", 3)
        assert (b.arbitration_id, b.is_extended_id, bytes(b.data)) == (0x111, False, bytes(range(8)))
        assert t0 <= a.timestamp <= b.timestamp <= time.time()
        # the stamp is the kernel's: a datagram whose own time field says 0 s is stamped when sent,
        # not when received 50 ms later
        import socket

        from proprio.drivers.dgram_bus import _FRAME

        raw = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        t_sent = time.time()
        raw.sendto(_FRAME.pack(0.0, 0x222, 0, 1, b"\x07"), path)
        t_after_send = time.time()
        raw.close()
        time.sleep(0.05)
        c = rx.recv(1.0)
        assert c is not None and c.arbitration_id == 0x222
        assert t_sent <= c.timestamp <= t_after_send, (c.timestamp - t_sent, t_after_send - t_sent)
        t1 = time.monotonic()
        assert rx.recv(0.05) is None and time.monotonic() - t1 >= 0.045
    finally:
        tx.shutdown()
        rx.shutdown()
    assert not Path(path).exists()
    DatagramBus(path, bind=True).shutdown()  # a reopened bus binds the same path


@pytest.mark.slow
def test_the_benchmark_sensor_spaces_its_frames_by_their_wire_time() -> None:
    """The latency benchmark's sensor sends each frame of a tick no earlier than its slot on a
    CAN bus (the wire time of the frames before it: 47 + 8·dlc bits each, 67 + 8·dlc with a
    29-bit id), one tick per period."""
    import threading
    import time

    import can

    from proprio.bench.perf_peer import _sensor_loop, wire_time_s
    from proprio.core.config import load_config

    assert wire_time_s(can.Message(arbitration_id=1, is_extended_id=False, data=bytes(8)), 1e6) == pytest.approx(111e-6)
    assert wire_time_s(can.Message(arbitration_id=1, is_extended_id=True, data=bytes(2)), 500e3) == pytest.approx(166e-6)

    class Recording(can.BusABC):
        def __init__(self) -> None:
            self.sent: list[tuple[float, can.Message]] = []
            super().__init__(channel="recording")

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            self.sent.append((time.monotonic(), msg))

        def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
            return None, False

    cfg = load_config(REPO / "configs" / "grips6.yaml")
    bus = Recording()
    loop = _sensor_loop(cfg, bus, 1.0, 0.0, threading.Event(), bitrate_bps=1e6)
    loop.run(20)
    bus.shutdown()
    n = len(cfg.joints)
    assert len(bus.sent) == 20 * n
    for k in range(20):
        tick = bus.sent[k * n : (k + 1) * n]
        slot = 0.0
        for t, m in tick:
            assert t - tick[0][0] >= slot - 1e-6
            slot += wire_time_s(m, 1e6)
        assert tick[-1][0] - tick[0][0] >= (n - 1) * 111e-6 - 1e-6  # 8-byte frames: the tick spans the wire time
