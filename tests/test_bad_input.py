"""Bad input a user makes: files that are no recording, damaged bus logs.  Each is one line
on stderr and exit 1 (an input with nothing usable) or 2 (an option or key given wrong),
never a traceback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import DEFAULT_YAML, REPO


def cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "proprio.cli", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


def one_clean_line(r: subprocess.CompletedProcess[str]) -> str:
    err = r.stderr.strip()
    assert "Traceback" not in r.stderr and "site-packages" not in r.stderr and ".cargo" not in r.stderr, r.stderr
    assert err.startswith("proprio: ") and len(err.splitlines()) == 1, r.stderr
    return err


@pytest.fixture()
def garbage(tmp_path: Path) -> dict[str, Path]:
    files = {
        "random": tmp_path / "random.mcap",
        "text": tmp_path / "notes.mcap",
        "empty": tmp_path / "empty.mcap",
        "blf": tmp_path / "random.blf",
        "log": tmp_path / "broken.log",
    }
    files["random"].write_bytes(os.urandom(4096))
    files["text"].write_text("this is not a recording\n" * 20)
    files["empty"].write_bytes(b"")
    files["blf"].write_bytes(os.urandom(4096))
    files["log"].write_text("(1700000000.000000) vcan0\nnot a frame at all\n")
    return files


@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
@pytest.mark.parametrize("kind", ["random", "text", "empty"])
@pytest.mark.parametrize("with_config", [False, True])
def test_replay_of_a_file_that_is_no_recording_fails(garbage: dict[str, Path], kind: str, with_config: bool) -> None:
    args = [str(garbage[kind]), "--fast", "--no-publish", *(["--config", str(DEFAULT_YAML)] if with_config else [])]
    for extra in ([], ["--verify"]):
        r = cli("replay", *args, *extra)
        line = one_clean_line(r)
        assert r.returncode == 1, r.stdout + r.stderr
        assert "nothing to replay" in line and str(garbage[kind]) in line and "--config" not in line, line  # not the advice for an MCAP without a config


@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
@pytest.mark.parametrize("kind", ["blf", "log"])
def test_replay_of_a_damaged_bus_log_fails_without_a_traceback(garbage: dict[str, Path], kind: str) -> None:
    r = cli("replay", str(garbage[kind]), "--fast", "--no-publish")
    line = one_clean_line(r)
    assert r.returncode == 1 and "not a readable python-can log" in line, line


@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
def test_replay_of_an_mcap_without_cycles_fails(tmp_path: Path) -> None:
    """What `proprio record` writes (the Zenoh topics, no CAN frames): nothing the daemon's
    cycle can be fed with."""
    from mcap.writer import Writer

    path = tmp_path / "topics.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("proprio.Wrench", "jsonschema", b"{}")
        cid = w.register_channel("/wrench", "json", sid)
        for k in range(10):
            w.add_message(cid, log_time=k * 1000, publish_time=k * 1000, data=json.dumps({"seq": k}).encode())
        w.finish()
    r = cli("replay", str(path), "--fast", "--no-publish", "--config", str(DEFAULT_YAML), "--out", str(tmp_path / "out.mcap"))
    line = one_clean_line(r)
    assert r.returncode == 1 and "nothing to replay" in line and "no /cycle channel" in line, line
    assert not (tmp_path / "out.mcap").exists()  # nothing replayed, nothing written
    r = cli("replay", str(path), "--fast", "--no-publish")  # no config in it: the option to give
    assert r.returncode == 2 and "--config" in one_clean_line(r)


@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
@pytest.mark.parametrize("endpoint", ["foo", "tcp/0.0.0.0", "tcp/127.0.0.1:99999", "tcp/127.0.0.1", "udp127.0.0.1:7447"])
def test_a_malformed_endpoint_is_exit_2_naming_the_option(endpoint: str) -> None:
    for command, option in (("run", "--listen"), ("watch", "--connect"), ("sim", "--connect")):
        r = cli(command, option, endpoint, timeout=30.0)
        line = one_clean_line(r)
        assert r.returncode == 2 and f"'{option}'" in line and endpoint in line, (command, line)


@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
def test_a_port_in_use_is_exit_2_naming_the_endpoint_options() -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = cli("run", "--listen", f"tcp/127.0.0.1:{port}", timeout=60.0)
    line = one_clean_line(r)
    assert r.returncode == 2 and "--listen" in line and "Address already in use" in line and ".rs:" not in line, line


@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
def test_config_file_errors_name_the_file(tmp_path: Path) -> None:
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    broken = tmp_path / "broken.yaml"
    broken.write_text("robot:\n  name: [grips6\n  urdf: x.urdf\n")
    listed = tmp_path / "list.yaml"
    listed.write_text("- robot\n- joints\n")
    cases = [(tmp_path, "is a directory"), (empty, "is empty"), (broken, "line 3, column"), (listed, "must be a YAML mapping")]
    for path, what in cases:
        r = cli("check-config", str(path))
        line = one_clean_line(r)
        assert r.returncode == 2 and str(path) in line and what in line and "<unicode string>" not in line, line
    r = cli("check-config", "--config", str(DEFAULT_YAML))  # as every other command takes it
    assert r.returncode == 0 and r.stdout.startswith("ok:"), r.stderr
