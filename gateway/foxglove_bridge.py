"""Live Foxglove view: the gateway's Zenoh topics republished over a Foxglove WebSocket.

A Zenoh *client* session (through :func:`gateway.zenoh_io.open_leaf_session`:
multicast scouting off, explicit endpoints only) subscribes to

    P/wrench, P/truth/wrench, P/joint_state, P/tau_ext  (binary, gateway.wire)
    P/status                                            (JSON)

and foxglove-sdk's WebSocket server (bound to 127.0.0.1 by default) serves them
with exactly the topics, schema names, JSON schemas and JSON messages of the MCAP
recorder (:mod:`recording.schemas`): a recording and the live view plot with the
same panels and message paths (``/wrench.wrench.force.z``).

Log times are the publish times stamped in the wire header (ns since the Unix
epoch), as in a recording; a /status message's log time is its ``time_ns``.

Conversion is done only for channels a Foxglove client is subscribed to, so an
idle bridge costs the Zenoh callbacks nothing but a check.  Callbacks never raise:
a payload that does not decode is counted in :attr:`FoxgloveBridge.malformed`.

The server (foxglove-sdk 0.30) speaks the Foxglove WebSocket protocol under the
subprotocol names ``foxglove.sdk.v1`` (the v1 messages) and ``foxglove.sdk.v1.1``;
a client offering only the older name ``foxglove.websocket.v1`` is refused with
HTTP 400 (current Foxglove app versions offer ``foxglove.sdk.v1``).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import foxglove
import zenoh

from proprio.core.client import DASHBOARD_RATE_HZ  # the default rate, shared with `proprio watch`
from proprio.core.wire import HEADER
from proprio.core.zenoh_io import Keys, NotReachable, open_leaf_session
from proprio.recording import schemas

_PUBLISH_NS = HEADER.size - 8  # offset of the i64 publish time in the 32-byte wire header


def _publish_ns(payload: bytes) -> int:
    """The wire header's publish time (ns since the Unix epoch)."""
    return int.from_bytes(payload[_PUBLISH_NS : _PUBLISH_NS + 8], "little", signed=True)


class FoxgloveBridge:
    """Subscribe to a gateway's Zenoh topics and serve them to Foxglove over WebSocket.

    :param connect: Zenoh endpoints of the gateway (``tcp/127.0.0.1:7447``); the
        session is a client session, scouting off.
    :param key_prefix: the gateway's key prefix P (``proprio/grips6``).
    :param joint_names: joint names in config order (the ``name`` field of
        /joint_state and /tau_ext).
    :param host: address the WebSocket server binds to.
    :param port: TCP port of the WebSocket server; 0 picks a free one (see :attr:`port`).
    :param truth: also forward the simulator's ``P/truth/wrench`` on /truth/wrench.
    :param zenoh_config: the bridge's own Zenoh config file (``--zenoh-config``: its credentials).
    :param rate_hz: the per-cycle topics (wrench, truth, joint state, τ̂ext) are forwarded at most
        this often (Hz, by receive time; the status always); 0 forwards every sample.  A dashboard
        needs tens of hertz; converting and sending all 1000 a second took a quarter of a core.

    Counters (read them from any thread): :attr:`forwarded` (messages logged to
    Foxglove, per topic), :attr:`skipped` (not forwarded, by the rate) and :attr:`malformed`
    (payloads that did not decode).
    """

    def __init__(
        self,
        connect: list[str],
        key_prefix: str,
        joint_names: Sequence[str],
        host: str = "127.0.0.1",
        port: int = 8765,
        truth: bool = True,
        zenoh_config: str | Path | None = None,
        rate_hz: float = DASHBOARD_RATE_HZ,
    ) -> None:
        if not rate_hz >= 0.0:
            raise ValueError(f"rate_hz must be >= 0, got {rate_hz}")
        self.rate_hz = float(rate_hz)
        self._min_gap_ns = int(1e9 / rate_hz) if rate_hz > 0.0 else 0
        self.connect = list(connect)
        self.zenoh_config = zenoh_config
        self.keys = Keys(key_prefix)
        self.joint_names = list(joint_names)
        self.host = host
        self._port = port
        self.truth = truth
        self.topics: list[str] = [schemas.WRENCH, *([schemas.TRUTH] if truth else []), schemas.JOINT_STATE, schemas.TAU_EXT, schemas.STATUS]
        self.forwarded: dict[str, int] = {t: 0 for t in self.topics}
        self.skipped: dict[str, int] = {t: 0 for t in self.topics}  # not forwarded: within 1/rate_hz of the last one
        self._last_ns: dict[str, int] = {t: 0 for t in self.topics}
        self.malformed = 0
        self._lock = threading.Lock()  # the counters: Zenoh runs callbacks on several threads
        self._context = foxglove.Context()  # private: channels of this bridge go to this server only
        self._session: zenoh.Session | None = None
        self._server: foxglove.WebSocketServer | None = None
        self._channels: dict[str, foxglove.Channel] = {}
        self._subs: list[Any] = []
        self._closed = False

    # ------------------------------------------------------------------ lifecycle
    def start(self, connect_timeout_s: float | None = 10.0, stop: threading.Event | None = None) -> None:
        """Connect to the gateway, start the WebSocket server, advertise the channels, subscribe.

        :param connect_timeout_s: how long to keep trying to reach the gateway (s);
            None: until ``stop`` is set.
        :raises gateway.zenoh_io.NotReachable: no gateway answered in time (nothing is left open).
        :raises RuntimeError: the WebSocket server could not start (e.g. the port is taken).
        """
        if self._session is not None or self._closed:
            raise RuntimeError("FoxgloveBridge.start() may be called once")
        self._session = open_leaf_session(self.connect, connect_timeout_s, stop, self.zenoh_config)
        try:
            self._server = foxglove.start_server(name="proprio", host=self.host, port=self._port, context=self._context)
            for topic in self.topics:
                name, data = schemas.schema_bytes(topic)
                self._channels[topic] = foxglove.Channel(
                    topic,
                    schema=foxglove.Schema(name=name, encoding="jsonschema", data=data),
                    message_encoding="json",
                    context=self._context,
                )
            k = self.keys
            names = schemas.names_json(self.joint_names)
            subs: list[tuple[str, Callable[[Any], None]]] = [
                (k.wrench, self._binary(schemas.WRENCH, schemas.wrench_json)),
                (k.joint_state, self._binary(schemas.JOINT_STATE, lambda p: schemas.joint_json(p, names, 3))),
                (k.tau_ext, self._binary(schemas.TAU_EXT, lambda p: schemas.joint_json(p, names, 1))),
                (k.status, self._on_status),
            ]
            if self.truth:
                subs.append((k.sub("truth/wrench"), self._binary(schemas.TRUTH, schemas.wrench_json)))
            for key, cb in subs:
                self._subs.append(self._session.declare_subscriber(key, cb))
        except BaseException:
            self.close()
            raise

    @property
    def port(self) -> int:
        """The TCP port the WebSocket server listens on (the one picked when ``port=0``)."""
        if self._server is None:
            return self._port
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def close(self) -> None:
        """Unsubscribe, close the Zenoh session, unadvertise and stop the server.  Idempotent."""
        self._closed = True
        subs, self._subs = self._subs, []
        for s in subs:
            try:
                s.undeclare()
            except Exception:  # the session may already be gone
                pass
        session, self._session = self._session, None
        if session is not None:
            try:
                session.close()
            except Exception:
                pass
        channels, self._channels = self._channels, {}
        for ch in channels.values():
            ch.close()
        server, self._server = self._server, None
        if server is not None:
            server.stop()

    def __enter__(self) -> FoxgloveBridge:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ callbacks (Zenoh threads; never raise)
    def _count(self, topic: str) -> None:
        with self._lock:
            self.forwarded[topic] += 1

    def _bad(self) -> None:
        with self._lock:
            self.malformed += 1

    def _binary(self, topic: str, convert: Callable[[bytes], bytes]) -> Callable[[Any], None]:
        """A callback converting a wire payload with the recorder's own formatter (same bytes as in a recording)."""

        def on_sample(sample: Any) -> None:
            ch = self._channels.get(topic)
            if ch is None or not ch.has_sinks():
                return
            gap = self._min_gap_ns
            if gap:  # decimated: a dashboard needs tens of hertz, converting every cycle's sample costs a core's share
                now = time.monotonic_ns()
                with self._lock:
                    if now - self._last_ns[topic] < gap:
                        self.skipped[topic] += 1
                        return
                    self._last_ns[topic] = now
            try:
                payload = sample.payload.to_bytes()
                msg = convert(payload)
                ch.log(msg, log_time=_publish_ns(payload))
            except Exception:
                # WireFormatError: not the wire layout; OverflowError: a negative publish
                # time (foxglove's log_time is u64); anything else: never raise into Zenoh
                self._bad()
                return
            self._count(topic)

        return on_sample

    def _on_status(self, sample: Any) -> None:
        ch = self._channels.get(schemas.STATUS)
        if ch is None or not ch.has_sinks():
            return
        try:
            data = sample.payload.to_bytes()
            st = json.loads(data)
            t = st.get("time_ns") if isinstance(st, dict) else None
            log_ns = t if isinstance(t, int) and t >= 0 else time.time_ns()
            ch.log(data, log_time=log_ns)  # forwarded as published
        except Exception:  # not JSON / not UTF-8 / anything else: counted, never raised
            self._bad()
            return
        self._count(schemas.STATUS)


def run_bridge(
    connect: list[str],
    key_prefix: str,
    joint_names: Sequence[str],
    host: str,
    port: int,
    stop: threading.Event,
    say: Callable[[str], None],
    connect_timeout_s: float | None = 10.0,
    zenoh_config: str | Path | None = None,
    rate_hz: float = 0.0,
) -> int:
    """``proprio foxglove``: serve the gateway to Foxglove until ``stop`` is set; the exit code.

    ``say`` prints one line (it adds the ``proprio foxglove: `` prefix, like the
    other commands' ``say``).  Returns 1 with a message if no gateway is reachable
    within ``connect_timeout_s`` (s) or the server cannot bind ``host:port``.
    """
    bridge = FoxgloveBridge(connect, key_prefix, joint_names, host=host, port=port, zenoh_config=zenoh_config, rate_hz=rate_hz)
    try:
        bridge.start(connect_timeout_s, stop)
    except NotReachable as e:
        say(str(e))
        return 1
    except RuntimeError as e:  # foxglove.FoxgloveError, e.g. "Failed to bind port"
        say(f"cannot serve WebSocket on {host}:{port}: {e}")
        return 1
    try:
        say(f"{bridge.url} (open it in Foxglove: Open connection → Foxglove WebSocket)")
        while not stop.wait(0.5):
            pass
    finally:
        bridge.close()
    return 0
