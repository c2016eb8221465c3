"""The live Foxglove bridge, end to end in this process: a Zenoh peer publishes
wire-format payloads on a free loopback port, the bridge (a Zenoh client) serves
them over foxglove-sdk's WebSocket server, and a minimal Foxglove WebSocket
protocol v1 client (the `websockets` library) checks the advertised channels and
the messages, which must be the recorder's (recording.schemas) with the publish
time as log time."""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from websockets.sync.client import ClientConnection, connect

from conftest import free_port
from proprio.core.wire import JointEncoder, WrenchEncoder
from proprio.core.zenoh_io import Keys, open_session
from proprio.gateway.foxglove_bridge import FoxgloveBridge
from proprio.recording import schemas

PREFIX = "test/fox"
NAMES = [f"joint_{i}" for i in range(1, 7)]
# foxglove-sdk 0.30 speaks the v1 protocol under the name "foxglove.sdk.v1" (same messages
# as "foxglove.websocket.v1", which it rejects with HTTP 400); "foxglove.sdk.v1.1" would
# advertise schemas separately (schemaId)
SUBPROTOCOL = "foxglove.sdk.v1"
DEADLINE_S = 20.0
MESSAGE_DATA = struct.Struct("<BIQ")  # opcode 0x01, subscription id, log time ns; then the payload


def _recv_json_until(ws: ClientConnection, done: Callable[[list[dict[str, Any]]], bool], timeout_s: float) -> list[dict[str, Any]]:
    """Collect the server's JSON (text) messages until ``done(collected)``."""
    got: list[dict[str, Any]] = []
    deadline = time.monotonic() + timeout_s
    while not done(got):
        left = deadline - time.monotonic()
        if left <= 0:
            raise AssertionError(f"timed out waiting for the server's JSON messages; got {[m.get('op') for m in got]}")
        try:
            m = ws.recv(timeout=left)
        except TimeoutError:
            continue
        if isinstance(m, str):
            got.append(json.loads(m))
    return got


def _publish_until_message(ws: ClientConnection, sub_id: int, publish: Callable[[], None], timeout_s: float = DEADLINE_S) -> tuple[int, bytes]:
    """Publish every ~10 ms until a message for ``sub_id`` arrives: (log time ns, payload)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        publish()
        try:
            m = ws.recv(timeout=0.01)
        except TimeoutError:
            continue
        while True:  # drain what is queued before publishing again
            if isinstance(m, bytes) and m[0] == 0x01:
                op, sid, log_ns = MESSAGE_DATA.unpack_from(m, 0)
                if sid == sub_id:
                    return log_ns, m[MESSAGE_DATA.size :]
            try:
                m = ws.recv(timeout=0)
            except TimeoutError:
                break
    raise AssertionError(f"no message on subscription {sub_id} within {timeout_s} s")


def _wait(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.01)


def test_bridge_serves_recorder_topics_over_foxglove_websocket() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys(PREFIX)
    session = open_session("peer", [endpoint], [])
    try:
        pub_wrench = session.declare_publisher(keys.wrench)
        pub_joint = session.declare_publisher(keys.joint_state)
        pub_status = session.declare_publisher(keys.status)

        bridge = FoxgloveBridge([endpoint], PREFIX, NAMES, port=0, rate_hz=0.0)  # every sample: the malformed one below too
        try:
            bridge.start(connect_timeout_s=10.0)
            assert bridge.port > 0
            with connect(f"ws://127.0.0.1:{bridge.port}", subprotocols=[SUBPROTOCOL], open_timeout=10.0, close_timeout=2.0) as ws:  # type: ignore[list-item]
                assert ws.subprotocol == SUBPROTOCOL
                wanted = {schemas.WRENCH, schemas.TRUTH, schemas.JOINT_STATE, schemas.TAU_EXT, schemas.STATUS}

                def advertised(ms: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
                    return {c["topic"]: c for m in ms if m.get("op") == "advertise" for c in m["channels"]}

                msgs = _recv_json_until(ws, lambda ms: any(m.get("op") == "serverInfo" for m in ms) and wanted <= advertised(ms).keys(), DEADLINE_S)
                info = next(m for m in msgs if m["op"] == "serverInfo")
                assert info["name"] == "proprio"
                channels = advertised(msgs)
                for topic in wanted:
                    ch = channels[topic]
                    name, data = schemas.schema_bytes(topic)
                    assert (ch["encoding"], ch["schemaEncoding"], ch["schemaName"]) == ("json", "jsonschema", name), topic
                    assert json.loads(ch["schema"]) == json.loads(data), topic
                wschema = json.loads(channels[schemas.WRENCH]["schema"])
                assert wschema["properties"]["header"]["properties"]["stamp"]["required"] == ["sec", "nsec"]
                assert set(wschema["properties"]["wrench"]["properties"]["force"]["properties"]) == {"x", "y", "z"}
                assert set(wschema["properties"]["wrench"]["properties"]["torque"]["properties"]) == {"x", "y", "z"}

                ws.send(
                    json.dumps(
                        {
                            "op": "subscribe",
                            "subscriptions": [
                                {"id": 1, "channelId": channels[schemas.WRENCH]["id"]},
                                {"id": 2, "channelId": channels[schemas.JOINT_STATE]["id"]},
                                {"id": 3, "channelId": channels[schemas.STATUS]["id"]},
                            ],
                        }
                    )
                )

                # /wrench
                enc = WrenchEncoder()
                w = np.array([1.5, -2.0, 3.25, 0.1, 0.2, 0.3])
                sent_w: dict[int, int] = {}  # seq → publish ns

                def put_wrench() -> None:
                    pub_ns = time.time_ns()
                    sent_w[enc.seq] = pub_ns
                    pub_wrench.put(bytes(enc.pack(1, 0, pub_ns - 2_000_000, pub_ns, w, 4.0, 0.7)))

                log_ns, payload = _publish_until_message(ws, 1, put_wrench)
                m = json.loads(payload)
                assert m["wrench"] == {"force": {"x": 1.5, "y": -2.0, "z": 3.25}, "torque": {"x": 0.1, "y": 0.2, "z": 0.3}}
                assert m["valid"] is True and m["flags"] == 1 and m["joint_fault_mask"] == 0
                assert m["seq"] in sent_w
                pub_ns = sent_w[m["seq"]]
                assert log_ns == pub_ns
                assert m["publish_time"] == {"sec": pub_ns // 10**9, "nsec": pub_ns % 10**9}
                assert m["header"]["stamp"] == schemas.stamp(pub_ns - 2_000_000)
                assert m["condition"] == 4.0 and m["data_age_ms"] == float(np.float32(0.7))
                assert payload == schemas.encode(m)  # the recorder's exact bytes

                # /joint_state
                jenc = JointEncoder(len(NAMES), 3)
                q = np.linspace(-1.0, 1.0, len(NAMES))
                dq = np.arange(len(NAMES), dtype=float) * 0.25
                tau = -np.arange(len(NAMES), dtype=float)
                sent_j: dict[int, int] = {}

                def put_joint() -> None:
                    pub_ns = time.time_ns()
                    sent_j[jenc.seq] = pub_ns
                    pub_joint.put(bytes(jenc.pack(1, 0, pub_ns - 1_000_000, pub_ns, 0.001, q, dq, tau)))

                log_ns, payload = _publish_until_message(ws, 2, put_joint)
                m = json.loads(payload)
                assert m["name"] == NAMES
                assert m["position"] == q.tolist() and m["velocity"] == dq.tolist() and m["effort"] == tau.tolist()
                assert m["valid"] is True and m["dt_s"] == 0.001
                assert m["seq"] in sent_j and log_ns == sent_j[m["seq"]]

                # /status: the JSON as published, log time = its time_ns
                status_ns = time.time_ns()
                status = json.dumps({"version": 1, "robot": "grips6", "time_ns": status_ns})
                log_ns, payload = _publish_until_message(ws, 3, lambda: pub_status.put(status))
                assert payload == status.encode() and log_ns == status_ns

                # a malformed payload is counted, never raised, and the bridge keeps forwarding
                assert bridge.malformed == 0
                pub_wrench.put(b"\x01not a wrench")
                _wait(lambda: bridge.malformed >= 1, 5.0, "the malformed wrench to be counted")
                _publish_until_message(ws, 1, put_wrench)
                assert bridge.forwarded[schemas.WRENCH] >= 2 and bridge.forwarded[schemas.JOINT_STATE] >= 1 and bridge.forwarded[schemas.STATUS] >= 1
        finally:
            bridge.close()
            bridge.close()  # idempotent
    finally:
        session.close()


def test_the_bridge_forwards_a_dashboards_rate_by_default() -> None:
    """1 kHz of wrenches in, at most the bridge's rate (50 Hz by default) out to Foxglove; the
    rest counted as skipped; the status is never skipped."""
    from proprio.gateway.foxglove_bridge import DASHBOARD_RATE_HZ

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys(PREFIX)
    session = open_session("peer", [endpoint], [])
    try:
        pub_wrench = session.declare_publisher(keys.wrench)
        bridge = FoxgloveBridge([endpoint], PREFIX, NAMES, port=0)
        assert bridge.rate_hz == DASHBOARD_RATE_HZ == 50.0
        try:
            bridge.start(connect_timeout_s=10.0)
            with connect(f"ws://127.0.0.1:{bridge.port}", subprotocols=[SUBPROTOCOL], open_timeout=10.0, close_timeout=2.0) as ws:  # type: ignore[list-item]
                msgs = _recv_json_until(ws, lambda ms: any(m.get("op") == "advertise" for m in ms), DEADLINE_S)
                ch = {c["topic"]: c for m in msgs if m.get("op") == "advertise" for c in m["channels"]}[schemas.WRENCH]
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": ch["id"]}]}))
                _publish_until_message(ws, 1, lambda: pub_wrench.put(bytes(WrenchEncoder().pack(1, 0, time.time_ns(), time.time_ns(), np.zeros(6), 1.0, 0.1))))
                enc = WrenchEncoder()
                f0, s0 = bridge.forwarded[schemas.WRENCH], bridge.skipped[schemas.WRENCH]
                t0 = time.monotonic()
                for _ in range(2000):  # ~2 s at ~1 kHz
                    now = time.time_ns()
                    pub_wrench.put(bytes(enc.pack(1, 0, now, now, np.zeros(6), 1.0, 0.1)))
                    time.sleep(0.001)
                elapsed = time.monotonic() - t0
                _wait(lambda: bridge.forwarded[schemas.WRENCH] + bridge.skipped[schemas.WRENCH] - f0 - s0 >= 1900, 10.0, "the wrenches to arrive")
                forwarded = bridge.forwarded[schemas.WRENCH] - f0
                assert 0 < forwarded <= DASHBOARD_RATE_HZ * elapsed + 2, (forwarded, elapsed)
                assert bridge.skipped[schemas.WRENCH] - s0 > 1500
        finally:
            bridge.close()
    finally:
        session.close()
    with pytest.raises(ValueError, match="rate_hz"):
        FoxgloveBridge([endpoint], PREFIX, NAMES, rate_hz=-1.0)
