"""`proprio watch` takes the per-cycle topics at a dashboard's rate: the client drops the rest
in its subscriber callbacks, before decoding them, while the view still shows the gateway's
true cycle rate (from its status).  A Zenoh peer in this process (loopback, multicast
scouting off: :func:`proprio.core.zenoh_io.open_session`) plays a 1 kHz gateway."""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from conftest import free_port
from proprio.core.client import DASHBOARD_RATE_HZ, GatewayClient
from proprio.core.wire import JointEncoder, WrenchEncoder
from proprio.core.zenoh_io import Keys, open_session

PREFIX = "test/watch"
NAMES = [f"joint_{i}" for i in range(1, 7)]
STATUS = {"version": 1, "cycle_rate_hz": 1000.0, "overruns": 0, "frames": {"frames_decoded": 123}}


class FakeGateway:
    """A 1 kHz publisher of wire-format wrenches and joint states, with the status and config
    queryables, on a loopback peer session; :attr:`sent` counts the wrenches published."""

    def __init__(self, endpoint: str) -> None:
        self.keys = Keys(PREFIX)
        self.session = open_session("peer", [endpoint], [])
        self.pub_wrench = self.session.declare_publisher(self.keys.wrench)
        self.pub_joint = self.session.declare_publisher(self.keys.joint_state)
        self.queryables = [
            self.session.declare_queryable(self.keys.status, lambda q: q.reply(self.keys.status, json.dumps({**STATUS, "time_ns": time.time_ns()}))),
            self.session.declare_queryable(self.keys.config, lambda q: q.reply(self.keys.config, json.dumps({"joints": [{"name": n} for n in NAMES]}))),
        ]
        self.sent = 0
        self.publishing = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        we, je = WrenchEncoder(), JointEncoder(6, 3)
        z = np.zeros(6)
        while not self._stop.is_set():
            if self.publishing.is_set():
                now = time.time_ns()
                self.pub_wrench.put(bytes(we.pack(1, 0, now, now, np.array([1.0, 2.0, 3.0, 0.0, 0.0, 0.0]), 1.0, 0.1)))
                self.pub_joint.put(bytes(je.pack(1, 0, now, now, 0.001, z, z, z)))
                self.sent += 1
            time.sleep(0.001)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.session.close()


@pytest.fixture
def gateway() -> Iterator[tuple[str, FakeGateway]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    gw = FakeGateway(endpoint)
    try:
        yield endpoint, gw
    finally:
        gw.close()


def test_the_client_decimates_per_cycle_topics_before_decoding(gateway: tuple[str, FakeGateway], monkeypatch: pytest.MonkeyPatch) -> None:
    """rate_hz=20: at most 20 wrenches and 20 joint states a second kept, the rest skipped
    without being decoded; the default (0) keeps every sample, as recorders and tests need."""
    import proprio.core.client as client_module

    endpoint, gw = gateway
    decoded = {"n": 0}
    real_decode = client_module.decode_wrench

    def counting_decode(payload: bytes) -> Any:
        decoded["n"] += 1
        return real_decode(payload)

    monkeypatch.setattr(client_module, "decode_wrench", counting_decode)
    with (
        GatewayClient([endpoint], PREFIX, joints=True, connect_timeout_s=10.0) as full,
        GatewayClient([endpoint], PREFIX, joints=True, connect_timeout_s=10.0, rate_hz=20.0) as dash,
    ):
        assert full.rate_hz == 0.0 and dash.rate_hz == 20.0
        gw.publishing.set()
        deadline = time.monotonic() + 20.0
        while dash.latest() is None or full.latest() is None:  # both subscribed
            assert time.monotonic() < deadline, "no wrench within 20 s"
            time.sleep(0.01)
        full.clear()
        dash.clear()
        s0, n0, d0 = dash.skipped, gw.sent, decoded["n"]
        t0 = time.monotonic()
        time.sleep(1.5)
        gw.publishing.clear()
        elapsed = time.monotonic() - t0
        time.sleep(0.3)  # the last samples in flight
        sent = gw.sent - n0
        kept = dash.wrench_count()
        assert 0 < kept <= 20.0 * elapsed + 2, (kept, elapsed)
        assert 0 < len(dash.joint_states) <= 20.0 * elapsed + 2
        assert dash.skipped - s0 > 0.5 * sent, (dash.skipped - s0, sent)  # wrenches and joint states
        assert full.skipped == 0 and full.wrench_count() > 0.5 * sent, (full.wrench_count(), sent)  # a loaded host may lose a few
        # only the samples kept were decoded: the full-rate client's, and the dashboard's few
        assert decoded["n"] - d0 <= full.wrench_count() + kept + 5
        assert dash.malformed == 0 and full.malformed == 0
    with pytest.raises(ValueError, match="rate_hz"):
        GatewayClient([endpoint], PREFIX, rate_hz=-1.0)


def _watch_once(endpoint: str, rate_hz: float, capsys: pytest.CaptureFixture[str]) -> str:
    from proprio.gateway.watch import watch

    rc = watch([endpoint], PREFIX, once=True, timeout_s=20.0, rate_hz=rate_hz)
    out = capsys.readouterr().out
    assert rc == 0, out
    return out


def test_watch_shows_the_gateways_cycle_rate_not_the_decimated_count(
    gateway: tuple[str, FakeGateway], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("COLUMNS", "250")  # rich: one line per Text
    endpoint, gw = gateway
    gw.publishing.set()
    assert DASHBOARD_RATE_HZ == 50.0
    out = _watch_once(endpoint, 20.0, capsys)
    assert "cycle 1000.0 Hz" in out, out  # the status's, not what this client kept
    m = re.search(r"receive rate\s+([\d.]+) Hz \(decimated to <= 20 Hz", out)
    assert m is not None, out
    assert float(m.group(1)) < 30.0, out
    m = re.search(r"published ([\d.]+) Hz", out)
    assert m is not None and float(m.group(1)) > 200.0, out  # seq advances at the gateway's rate
    for text in ("fx", "VALID", "joint_1", "frames: decoded 123"):
        assert text in out, out
    out = _watch_once(endpoint, 0.0, capsys)  # every sample
    assert "cycle 1000.0 Hz" in out and "decimated to" not in out, out
