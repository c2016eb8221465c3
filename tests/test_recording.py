"""Recording, replay and their failure modes: `proprio run --record`, the mcap reader,
SIGKILL, rotation, a full queue, python-can logs, `proprio record`."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from conftest import (
    LOAD_SENSITIVE,
    REPO,
    Proc,
    assert_invalid_only_after_stalls,
    free_port,
    set_dotted,
    smooth_plant_overrides,
    wait_for,
    write_client_auth,
    write_usrpwd,
)
from proprio.core.client import GatewayClient
from proprio.core.config import load_config, to_plain
from proprio.core.config.schema import RecordingConfig
from proprio.core.wire import WrenchEncoder, decode_wrench
from proprio.recording import schemas
from proprio.recording.pipe import PipeRecorder
from proprio.recording.reader import RecordingFile, read_topic, recording_files
from proprio.recording.replay import ReplayEngine, canlog_cycles, grid_cycles, mcap_cycles, recorded_config
from proprio.recording.session import SessionInfo
from proprio.recording.writer import Recorder

KEY_PREFIX = "proprio/grips6"
START_TIMEOUT_S = 30.0


def wait_until(pred: Any, timeout_s: float, what: str, proc: Proc | None = None) -> Any:
    return wait_for(pred, timeout_s, what, proc, poll_s=0.1)


def smooth_config(dirpath: Path, extra: dict[str, Any] | None = None) -> Path:
    data = yaml.safe_load((REPO / "configs" / "grips6.yaml").read_text())
    for k, v in {**smooth_plant_overrides(), **(extra or {})}.items():
        set_dotted(data, k, v)
    for key in ("urdf",):
        data["robot"][key] = str(REPO / "configs" / data["robot"][key])
    data["can"]["dbc"] = str(REPO / "configs" / data["can"]["dbc"])
    p = dirpath / "cfg.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def record_run(
    dirpath: Path, seconds_valid: float, extra: dict[str, Any] | None = None, tare: bool = False
) -> tuple[Path, Path, tuple[int | None, float, str]]:
    """`proprio run --record` until ``seconds_valid`` of valid wrenches reached a client, then signal it
    (``tare``: the gateway allows tare, with user-password authentication, and the client tares once)."""
    auth = None
    if tare:
        extra = {**(extra or {}), "gateway.zenoh.config_file": str(write_usrpwd(dirpath, {"operator": "operator-secret"})), "gateway.zenoh.allow_tare": True}
        auth = write_client_auth(dirpath, "operator", "operator-secret")
    cfg = smooth_config(dirpath, extra)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rec_dir = dirpath / "rec"
    proc = Proc(["run", "--config", str(cfg), "--listen", endpoint, "--record", str(rec_dir)])
    try:
        with GatewayClient([endpoint], KEY_PREFIX, connect_timeout_s=START_TIMEOUT_S, zenoh_config=auth) as client:
            wait_until(lambda: (w := client.latest()) is not None and w.valid, START_TIMEOUT_S, "a valid wrench", proc)
            client.clear()
            if tare:  # in free space (the scripted push starts at 1.5 s): replay must reproduce it
                reply = client.tare(timeout_s=10.0)
                assert reply is not None and reply["ok"], reply
            wait_until(lambda: client.wrench_count() >= seconds_valid * 1000 * 0.8, 60.0, f"{seconds_valid} s of wrenches", proc)
        result = proc.stop(signal.SIGTERM, timeout_s=10.0)
    finally:
        proc.kill()
    return cfg, rec_dir, result


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Path, tuple[int | None, float, str]]]:
    """One recorded session covering free space and the push (the scripted trajectory pushes from 1.5 s to 5 s)."""
    yield record_run(tmp_path_factory.mktemp("recorded"), 6.5, tare=True)


def replay_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "proprio.cli", "replay", *args], cwd=REPO, capture_output=True, text=True, timeout=300)


def match_truth(wrenches: list[dict[str, Any]], truths: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(estimated force, true force at the same sample time, valid) per estimated wrench."""

    def t(m: dict[str, Any]) -> int:
        return m["header"]["stamp"]["sec"] * 1_000_000_000 + m["header"]["stamp"]["nsec"]

    def f(m: dict[str, Any]) -> list[float]:
        return [m["wrench"]["force"][a] for a in "xyz"]

    tt = np.array([t(m) for m in truths])
    idx = np.searchsorted(tt, np.array([t(m) for m in wrenches]), side="right") - 1
    ok = idx >= 0
    est = np.array([f(m) for m in wrenches])[ok]
    true = np.array([f(truths[i]) for i in idx[ok]])
    valid = np.array([m["valid"] for m in wrenches])[ok]
    return est, true, valid


def push_error(est: np.ndarray, true: np.ndarray, valid: np.ndarray) -> float:
    push = (np.linalg.norm(true, axis=1) > 100.0) & valid
    assert push.sum() > 500, "the recording must include the push against the table"
    return float(np.median(np.linalg.norm(est[push] - true[push], axis=1) / np.linalg.norm(true[push], axis=1)))


# ------------------------------------------------------------------ the recording itself
@pytest.mark.slow
def test_run_record_stops_cleanly_and_the_mcap_reader_decodes_every_channel(recorded: tuple[Path, Path, Any]) -> None:
    cfg_path, rec_dir, (rc, stop_s, out) = recorded
    assert rc == 0, out
    assert stop_s < 2.0, f"took {stop_s:.2f} s to stop with the recorder"
    assert "recorded" in out and " 0 dropped" in out, out
    assert "| rec " in out, "the status line shows the recording"
    files = recording_files([rec_dir])
    assert len(files) == 1
    with open(files[0], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "a cleanly stopped recording has its summary and index"
        topics = {ch.topic: ch for ch in summary.channels.values()}
        for topic in (schemas.WRENCH, schemas.JOINT_STATE, schemas.TAU_EXT, schemas.CAN_FRAMES, schemas.CYCLE, schemas.STATUS, schemas.TRUTH):
            assert topic in topics, f"{topic} missing: {sorted(topics)}"
            ch = topics[topic]
            assert ch.message_encoding == "json"
            sch = summary.schemas[ch.schema_id]
            assert sch.encoding == "jsonschema" and sch.data, f"{topic} has no schema"
        counts = summary.statistics.channel_message_counts
        assert counts[topics[schemas.WRENCH].id] > 5000
        # the wrench decodes to the WrenchStamped fields
        wrench_schema = __import__("json").loads(summary.schemas[topics[schemas.WRENCH].schema_id].data)
        assert set(wrench_schema["properties"]["wrench"]["properties"]) == {"force", "torque"}
        n = 0
        for _, _channel, message in reader.iter_messages(topics=[schemas.WRENCH]):
            m = __import__("json").loads(message.data)
            assert set(m["header"]) == {"stamp", "frame_id"} and set(m["header"]["stamp"]) == {"sec", "nsec"}
            assert set(m["wrench"]["force"]) == {"x", "y", "z"} and set(m["wrench"]["torque"]) == {"x", "y", "z"}
            assert message.log_time == m["publish_time"]["sec"] * 10**9 + m["publish_time"]["nsec"]
            n += 1
        assert n == counts[topics[schemas.WRENCH].id]
        # session metadata: effective config, digests, version, start time; the inputs attached
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["proprio.session"]
        assert meta["recorder"] == "proprio run" and meta["version"] and meta["start_time"].endswith("Z")
        assert meta["urdf_sha256"] == hashlib.sha256((REPO / "configs" / "grips6.urdf").read_bytes()).hexdigest()
        assert meta["dbc_sha256"] == hashlib.sha256((REPO / "configs" / "grips6.dbc").read_bytes()).hexdigest()
        plain = __import__("json").loads(meta["config_json"])
        assert plain == __import__("json").loads(__import__("json").dumps(to_plain(load_config(cfg_path))))
        names = {a.name for a in reader.iter_attachments()}
        assert names == {"robot.urdf", "signals.dbc"}
        # the push (150 N) crossed the default contact levels: its events, as on P/contact
        assert schemas.CONTACT in topics, sorted(topics)
        events = [__import__("json").loads(m.data) for _, _, m in reader.iter_messages(topics=[schemas.CONTACT])]
        assert any(e["level"] in ("contact", "collision") and e["previous"] == "none" for e in events), events
        assert all(set(e) >= {"time_s", "source", "index", "name", "level", "previous", "value", "publish_time_ns"} for e in events), events


@pytest.mark.slow
def test_replay_is_bit_for_bit_and_re_estimation_is_deterministic_and_accurate(recorded: tuple[Path, Path, Any], tmp_path: Path) -> None:
    _, rec_dir, _ = recorded
    # the recording's own config: the replayed wrench is the published one, bit for bit
    r = replay_cli(str(rec_dir), "--fast", "--no-publish", "--verify")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "identical to the recording" in r.stdout, r.stdout
    cycles = [m.data for m in read_topic(rec_dir, schemas.CYCLE)]
    assert sum(c["tare"] == 1 for c in cycles) == 1, "the recorded session includes a tare"
    assert any(m.data["flags"] & (1 << 8) for m in read_topic(rec_dir, schemas.WRENCH)), "and tared wrenches"
    # another estimator, twice, into new MCAPs: the same wrench run after run
    outs = []
    for name in ("a", "b"):
        out = tmp_path / f"{name}.mcap"
        r = replay_cli(str(rec_dir), "--fast", "--no-publish", "--estimator", "sliding", "--out", str(out))
        assert r.returncode == 0, r.stdout + r.stderr
        outs.append([m.data for m in read_topic(out, schemas.WRENCH)])
    assert len(outs[0]) > 5000 and outs[0] == outs[1]
    # --verify with another estimator has nothing to compare against: not verified, exit 1
    r = replay_cli(str(rec_dir), "--fast", "--no-publish", "--estimator", "sliding", "--verify")
    assert r.returncode == 1 and "not verified" in r.stdout and "Traceback" not in r.stderr, r.stdout + r.stderr
    recorded_live = [m.data for m in read_topic(rec_dir, schemas.WRENCH)]
    assert outs[0] != recorded_live, "another estimator must give another wrench"
    # and it is checked against the simulator's ground truth, not against itself
    truths = [m.data for m in read_topic(rec_dir, schemas.TRUTH)]
    err = push_error(*match_truth(outs[0], truths))
    assert err < 0.10, f"median relative force error of the re-estimated push {err:.3f}"
    err_live = push_error(*match_truth(recorded_live, truths))
    assert err_live < 0.10, f"median relative force error of the live push {err_live:.3f}"


@pytest.mark.slow
def test_replay_publishes_on_zenoh_as_the_daemon(recorded: tuple[Path, Path, Any]) -> None:
    _, rec_dir, _ = recorded
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = Proc(["replay", str(rec_dir), "--speed", "1", "--listen", endpoint])
    try:
        with GatewayClient([endpoint], KEY_PREFIX, tau=True, connect_timeout_s=START_TIMEOUT_S) as client:
            wait_until(lambda: client.wrench_count() > 1500 and len(client.tau_ext) > 100, 30.0, "replayed wrenches on Zenoh", proc)
            wrenches, _ = client.snapshot()
            seqs = np.array([s.seq for _, s in wrenches])
            assert np.all(np.diff(seqs) >= 1)
            # 1x real time: the replay keeps the recording's pace, so the seq range received spans the
            # wall time it spanned when it was recorded (not a fixed 1000 per second: a live daemon
            # starved by the machine skipped periods, so its recording holds fewer cycles per second;
            # CI saw 560). Compared over the seqs received: the publisher drops rather than queues.
            recorded_pub_ns = {
                m.data["seq"]: m.data["publish_time"]["sec"] * 10**9 + m.data["publish_time"]["nsec"] for m in read_topic(rec_dir, schemas.WRENCH)
            }
            recv_span_s = (wrenches[-1][0] - wrenches[0][0]) * 1e-9
            rec_span_s = (recorded_pub_ns[int(seqs[-1])] - recorded_pub_ns[int(seqs[0])]) * 1e-9
            assert rec_span_s > 1.0
            assert 0.75 < recv_span_s / rec_span_s < 1.33, f"{recv_span_s:.2f} s to receive what took {rec_span_s:.2f} s to record"
            assert client.alive(2.0)
    finally:
        proc.stop(signal.SIGINT, 10.0)


@pytest.mark.slow
def test_plot_of_a_recorded_session_writes_non_empty_pngs(recorded: tuple[Path, Path, Any], tmp_path: Path) -> None:
    from matplotlib.image import imread

    _, rec_dir, _ = recorded
    r = subprocess.run(
        [sys.executable, "-m", "proprio.cli", "plot", str(rec_dir), "--out", str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stdout + r.stderr
    for name in ("wrench.png", "joint_torques.png"):
        png = tmp_path / name
        assert png.stat().st_size > 20_000
        img = imread(png)
        assert img.std() > 0.05, f"{name} is blank"


# ------------------------------------------------------------------ hard kills
def pid_alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def start_recording_daemon(tmp_path: Path, seconds: float) -> tuple[Proc, GatewayClient, Path, int]:
    cfg = smooth_config(tmp_path, {"recording.flush_s": 0.2})
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rec_dir = tmp_path / "rec"
    proc = Proc(["run", "--config", str(cfg), "--listen", endpoint, "--record", str(rec_dir)])
    client = GatewayClient([endpoint], KEY_PREFIX, connect_timeout_s=START_TIMEOUT_S)
    wait_until(lambda: (w := client.latest()) is not None and w.valid, START_TIMEOUT_S, "a valid wrench", proc)
    client.clear()
    wait_until(lambda: client.wrench_count() >= seconds * 800, 60.0, f"{seconds} s of wrenches", proc)
    st = wait_until(lambda: (x := client.status()) is not None and x.get("recorder", {}).get("writer_pid") and x, 10.0, "the recorder in the status")
    return proc, client, rec_dir, int(st["recorder"]["writer_pid"])


@pytest.mark.slow
def test_a_daemon_killed_hard_still_leaves_a_finalized_recording(tmp_path: Path) -> None:
    proc, client, rec_dir, writer_pid = start_recording_daemon(tmp_path, 2.0)
    try:
        proc.p.kill()
        out, _ = proc.p.communicate(timeout=20)  # to EOF: the writer process shares the daemon's stderr
    finally:
        client.close()
        proc.kill()
    # the writer process sees the pipe close, writes what it holds and the summary, exits
    wait_until(lambda: not pid_alive(writer_pid), 20.0, "the writer process to finish")
    text = out.decode(errors="replace") if isinstance(out, bytes) else str(out)
    assert "Traceback" not in text and "BrokenPipeError" not in text, text[-3000:]  # its stats have nobody to read them: not an error
    (path,) = recording_files([rec_dir])
    f = RecordingFile(path)
    assert sum(1 for _ in f.messages([schemas.WRENCH])) > 1000
    assert f.complete and not f.truncated
    r = replay_cli(str(path), "--fast", "--no-publish", "--verify")
    assert r.returncode == 0 and "identical" in r.stdout, r.stdout + r.stderr


@pytest.mark.slow
@LOAD_SENSITIVE
def test_a_writer_killed_hard_leaves_a_readable_file_and_the_daemon_runs_on(tmp_path: Path) -> None:
    proc, client, rec_dir, writer_pid = start_recording_daemon(tmp_path, 2.0)
    try:
        kill_time_s = time.time()
        os.kill(writer_pid, signal.SIGKILL)  # the child this test's daemon started
        # the daemon notices, reports it, and keeps publishing valid wrenches
        st = wait_until(lambda: (x := client.status()) is not None and x["recorder"]["error"] and x, 10.0, "the recorder error in the status", proc)
        assert "writer process" in st["recorder"]["error"]
        client.clear()

        def valid_count() -> int:
            return sum(1 for _, w in client.snapshot()[0] if w.valid)

        # 500 valid wrenches after the writer died, within 30 s: invalid ones only where the host
        # stalled the simulator (flagged stale, then a warm-up of at most warmup_ms: the daemon's
        # contract).  How often this shared VM stalls is the host's: a fresh-clone run on a slower
        # host saw 519 invalid in the first 519 samples, so the share of invalid ones is not asserted.
        wait_until(lambda: valid_count() >= 500, 30.0, "500 valid wrenches after the writer died", proc)
        samples = [w for _, w in client.snapshot()[0]]
        assert_invalid_only_after_stalls(samples, load_config(tmp_path / "cfg.yaml").estimator.warmup_ms)  # the config smooth_config wrote
        rc, _, out = proc.stop(signal.SIGTERM, 10.0)
        assert rc == 0, out
    finally:
        client.close()
        proc.kill()
    (path,) = recording_files([rec_dir])
    f = RecordingFile(path)
    wrenches_rec = [m.data for m in f.messages([schemas.WRENCH])]
    assert not f.complete, "a killed writer leaves no footer"
    assert f.session["config_json"], "the metadata written at the start survives"
    # everything up to the last chunk closed before the kill (flush every 0.2 s; the writer
    # lags behind on a loaded 2-core machine: 2.1 s under three CPU hogs)
    assert len(wrenches_rec) > 300
    assert all(set(m["wrench"]["force"]) == {"x", "y", "z"} for m in wrenches_rec)
    seqs = [m["seq"] for m in wrenches_rec]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "no gaps in what was flushed"
    last = wrenches_rec[-1]["publish_time"]
    lost_s = kill_time_s - (last["sec"] + last["nsec"] * 1e-9)
    assert lost_s < 5.0, f"the last {lost_s:.2f} s before the kill were lost"
    # and it replays, identical to the part that was recorded
    r = replay_cli(str(path), "--fast", "--no-publish", "--verify")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "cut short" in r.stdout and "identical" in r.stdout, r.stdout


# ------------------------------------------------------------------ the recorder in isolation
def _session() -> SessionInfo:
    return SessionInfo.from_config(to_plain(load_config(REPO / "configs" / "grips6.yaml")), "test")


def _wrench(enc: WrenchEncoder, i: int) -> bytes:
    t = 1_700_000_000_000_000_000 + i * 1_000_000
    return bytes(enc.pack(1, 0, t, t + 1000, np.array([i, -i, 0.5 * i, 0.0, 1.0, 2.0]), 3.0, 0.25))


def test_a_full_queue_drops_and_counts_instead_of_blocking(tmp_path: Path) -> None:
    gate_open = [False]
    rec = Recorder(tmp_path, _session(), [f"j{i}" for i in range(6)], queue_items=100, may_work=lambda: gate_open[0])
    rec.start()
    enc = WrenchEncoder()
    t0 = time.perf_counter()
    for i in range(1000):
        rec.wrench(_wrench(enc, i))
    offer_s = time.perf_counter() - t0
    assert rec.enqueued == 100 and rec.dropped == 900
    assert offer_s < 1.0, "offering never waits"
    gate_open[0] = True
    rec.close()
    assert rec.written == 100
    msgs = [m.data for m in RecordingFile(rec.current_file).messages([schemas.WRENCH])]  # type: ignore[arg-type]
    assert [m["seq"] for m in msgs] == list(range(100))
    assert msgs[7]["wrench"]["force"] == {"x": 7.0, "y": -7.0, "z": 3.5}


def test_rotation_by_size_keeps_every_message_in_order(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, _session(), [f"j{i}" for i in range(6)], flush_s=0.02, chunk_bytes=16 * 1024, compression="none", rotate_bytes=64 * 1024)
    rec.start()
    enc = WrenchEncoder()
    for burst in range(3):  # 1000 wrenches ≈ 300 kB uncompressed: more than one file each
        for i in range(1000 * burst, 1000 * (burst + 1)):
            rec.wrench(_wrench(enc, i))
        wait_for(lambda: rec.stats()["queued"] == 0 and len(rec.files) >= burst + 2, 10.0, "the writer to rotate", poll_s=0.01)
    rec.close()
    files = recording_files([tmp_path])
    assert len(files) >= 3, files
    seqs: list[int] = []
    for p in files:
        f = RecordingFile(p)
        seqs += [m.data["seq"] for m in f.messages([schemas.WRENCH])]
        assert f.complete and f.session["file_index"] == str(files.index(p))
    assert seqs == list(range(3000))


def test_rotation_by_time(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, _session(), ["j0"], flush_s=0.02, rotate_s=0.1)
    rec.start()
    enc = WrenchEncoder()
    deadline = time.monotonic() + 0.5
    i = 0
    while time.monotonic() < deadline:
        rec.wrench(_wrench(enc, i))
        i += 1
        time.sleep(0.002)
    rec.close()
    assert len(recording_files([tmp_path])) >= 3
    assert sum(1 for p in recording_files([tmp_path]) for _ in RecordingFile(p).messages([schemas.WRENCH])) == i


@pytest.mark.slow
def test_an_unwritable_directory_is_an_error_at_start(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(OSError):
        Recorder(blocker / "sub", _session(), ["j0"]).start()
    with pytest.raises(OSError, match="recording"):
        PipeRecorder(blocker / "sub", _session(), ["j0"], RecordingConfig()).start()
    r = subprocess.run(
        [sys.executable, "-m", "proprio.cli", "run", "--record", str(blocker / "sub"), "--listen", f"tcp/127.0.0.1:{free_port()}"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 1 and "cannot start" in r.stderr and str(blocker) in r.stderr, r.stdout + r.stderr


def test_the_daemon_side_never_waits_on_a_stalled_writer_process(tmp_path: Path) -> None:
    """The writer process stopped (SIGSTOP): the pipe and the buffer fill, then records are
    dropped and counted; offering stays cheap; after SIGCONT the file holds what was kept."""
    rec = PipeRecorder(tmp_path, _session(), [f"j{i}" for i in range(6)], RecordingConfig(), buffer_bytes=64 * 1024, hand_over_s=0.0)
    rec.start()
    pid = rec.pid
    assert pid is not None
    enc = WrenchEncoder()
    os.kill(pid, signal.SIGSTOP)  # the child this test started
    try:
        worst = 0.0
        for i in range(30000):  # 30000 × 93 bytes: far more than the pipe (1 MiB) and the buffer
            t0 = time.perf_counter()
            rec.wrench(_wrench(enc, i))
            rec.flush()
            worst = max(worst, time.perf_counter() - t0)
        assert rec.dropped > 0, "a full pipe and buffer must drop"
        assert rec.enqueued + rec.dropped == 30000
        assert worst < 0.05, f"an offer took {worst * 1e3:.1f} ms"
    finally:
        os.kill(pid, signal.SIGCONT)
    rec.close()
    st = rec.stats()
    assert st["error"] is None and st["dropped"] == rec.dropped
    seqs = [m.data["seq"] for m in RecordingFile(rec.current_file).messages([schemas.WRENCH])]  # type: ignore[arg-type]
    assert len(seqs) == rec.enqueued and seqs == sorted(seqs) and seqs[0] == 0


def test_a_malformed_payload_is_counted_not_fatal(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, _session(), ["j0"])
    rec.start()
    rec.wrench(b"\x01short")
    rec.wrench(_wrench(WrenchEncoder(), 0))
    rec.close()
    assert rec.encode_errors == 1 and rec.written == 1 and rec.error is None


# ------------------------------------------------------------------ python-can logs
@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_python_can_logs_replay_deterministically_and_match_truth(recorded: tuple[Path, Path, Any], tmp_path: Path, suffix: str) -> None:
    cfg_path, rec_dir, _ = recorded
    files = recording_files([rec_dir])
    frames = [m for c in mcap_cycles(files, []) for m in c.frames]
    assert len(frames) > 20000
    log = tmp_path / f"bus{suffix}"
    with can.Logger(str(log)) as writer:  # python-can's own writers, as can.logger uses them
        for m in frames:
            writer.on_message_received(m)
    cfg = load_config(cfg_path)
    runs = [ReplayEngine(cfg).run(canlog_cycles(log, cfg.gateway.rate_hz)) for _ in range(2)]
    assert runs[0].wrenches == runs[1].wrenches, "the same log gives the same wrench, bit for bit"
    assert runs[0].frames == len(frames)
    est = [schemas.wrench_message(w) for w in runs[0].wrenches]
    truths = [m.data for m in read_topic(rec_dir, schemas.TRUTH)]
    if suffix == ".asc":  # ASC keeps time relative to the start of the log: put it back on the recording's clock
        offset_ns = round(float(frames[0].timestamp) * 1e9) - (est[0]["header"]["stamp"]["sec"] * 10**9 + est[0]["header"]["stamp"]["nsec"])
        for m in est:
            t = m["header"]["stamp"]["sec"] * 10**9 + m["header"]["stamp"]["nsec"] + offset_ns
            m["header"]["stamp"] = schemas.stamp(t)
    err = push_error(*match_truth(est, truths))
    assert err < 0.12, f"median relative force error from the {suffix} log {err:.3f}"
    # what the log replays to is what its frames do on the same grid straight from the recording:
    # the format keeps the timestamps that decide which cycle drains each frame. (Not compared
    # with the live run's validity: a live daemon starved by the machine skips the missed periods
    # and publishes nothing for them, while the grid has a cycle, invalid, for every period of the
    # stall — CI saw 0.79 valid on the grid against 0.97 live on a loaded machine.)
    ref = ReplayEngine(cfg).run(grid_cycles(frames, cfg.gateway.rate_hz))
    assert len(runs[0].wrenches) == pytest.approx(len(ref.wrenches), abs=2)
    valid = np.mean([decode_wrench(w).valid for w in runs[0].wrenches])
    ref_valid = np.mean([decode_wrench(w).valid for w in ref.wrenches])
    assert valid == pytest.approx(ref_valid, abs=0.01), f"valid {valid:.3f} from the log, {ref_valid:.3f} from the recorded frames"
    ref_err = push_error(*match_truth([schemas.wrench_message(w) for w in ref.wrenches], truths))
    assert err == pytest.approx(ref_err, abs=0.005), f"push error {err:.4f} from the log, {ref_err:.4f} from the recorded frames"


@pytest.mark.slow
def test_recorded_config_uses_the_attachments_when_the_files_are_gone(recorded: tuple[Path, Path, Any], tmp_path: Path) -> None:
    _, rec_dir, _ = recorded
    files = recording_files([rec_dir])
    import json

    head = RecordingFile(files[0]).scan()
    plain = json.loads(head.session["config_json"])
    cfg = recorded_config(files, workdir=tmp_path)
    assert str(cfg.robot.urdf) == plain["robot"]["urdf"]  # present and unchanged: used in place
    assert plain["gateway"]["zenoh"]["allow_tare"] and plain["gateway"]["zenoh"]["config_file"]  # recorded with tare on, behind usrpwd
    assert cfg.gateway.zenoh.config_file is None and not cfg.gateway.zenoh.allow_tare  # the daemon's Zenoh file is not replay's
    # a recording moved to a machine without the URDF/DBC: the attached copies are used
    plain["robot"]["urdf"] = str(tmp_path / "gone.urdf")
    plain["can"]["dbc"] = str(tmp_path / "gone.dbc")
    moved = tmp_path / "moved.mcap"
    rec = Recorder(
        tmp_path,
        SessionInfo(plain, "test", attachments=head.attachments, digests={k: v for k, v in head.session.items() if k.endswith("sha256")}),
        ["j0"],
        file_path=moved,
    )
    rec.start()
    rec.close()
    cfg2 = recorded_config([moved], workdir=tmp_path / "w")
    assert cfg2.robot.urdf.read_bytes() == (REPO / "configs" / "grips6.urdf").read_bytes()
    assert cfg2.can.dbc.read_bytes() == (REPO / "configs" / "grips6.dbc").read_bytes()


# ------------------------------------------------------------------ proprio record
@pytest.mark.slow
def test_proprio_record_subscribes_and_writes_the_same_schemas(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    gw = Proc(["run", "--listen", endpoint])
    try:
        with GatewayClient([endpoint], KEY_PREFIX, connect_timeout_s=START_TIMEOUT_S) as client:
            wait_until(lambda: client.latest() is not None, START_TIMEOUT_S, "the gateway", gw)
        r = subprocess.run(
            [sys.executable, "-m", "proprio.cli", "record", "--connect", endpoint, "--out", str(tmp_path), "--duration", "2.5"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0, r.stdout + r.stderr
    finally:
        gw.stop(signal.SIGTERM, 10.0)
    (path,) = recording_files([tmp_path])
    f = RecordingFile(path)
    counts: dict[str, int] = {}
    for m in f.messages():
        counts[m.topic] = counts.get(m.topic, 0) + 1
    assert counts.get(schemas.WRENCH, 0) > 1000 and counts.get(schemas.JOINT_STATE, 0) > 1000 and counts.get(schemas.TAU_EXT, 0) > 1000
    assert counts.get(schemas.STATUS, 0) >= 1
    assert f.complete and f.session["recorder"] == "proprio record"
    import json

    assert json.loads(f.session["config_json"])["robot"]["name"] == "grips6"
    assert all(f.schemas[ch.schema_id].encoding == "jsonschema" for ch in f.channels.values())


@pytest.mark.slow
def test_recording_with_the_estimator_in_its_own_process_keeps_the_joint_state(tmp_path: Path) -> None:
    """Split wiring (`--estimator-process`): the daemon publishes joint state only, and its
    recording holds it (no wrench from this process), without a recorder error."""
    import threading

    from proprio.gateway.daemon import Gateway

    cfg = load_config(REPO / "configs" / "grips6.yaml")
    gw = Gateway(cfg, listen=[f"tcp/127.0.0.1:{free_port()}"], estimator_in_process=False, record_dir=str(tmp_path), status_sink=lambda line: None)
    gw.start()
    th = threading.Thread(target=gw.run, args=(500,), daemon=True)
    th.start()
    th.join(60.0)
    assert not th.is_alive()
    gw.close()
    stats = gw.recorder.stats()
    assert stats["error"] is None and stats["dropped"] == 0, stats
    assert len(read_topic(tmp_path, schemas.JOINT_STATE)) >= 400
    assert not read_topic(tmp_path, schemas.WRENCH) and not read_topic(tmp_path, schemas.TAU_EXT)
