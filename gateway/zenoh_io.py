"""Zenoh sessions and keys.

Every session this project opens goes through :func:`open_session`, which always
disables multicast scouting and uses only the explicit endpoints given; Zenoh's
default multicast discovery is never used.

Keys under the configured prefix P (e.g. ``proprio/grips6``):

    P/wrench        wrench, binary (gateway.wire)          publisher, 1 per cycle
    P/joint_state   q, q̇, τm, binary                      publisher, 1 per cycle
    P/tau_ext       τ̂ext, binary                          publisher, 1 per cycle
    P/status        status JSON                            publisher (status period) + queryable
    P/config        effective config JSON                  queryable (read-only)
    P/tare          zero the estimate now (JSON reply)     queryable; P/tare/clear removes the offset
    P/alive         liveliness token of the daemon
    P/truth/wrench  the simulator's true wrench, binary    publisher (simulator only)
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from typing import Sequence

import zenoh


@dataclass(frozen=True)
class Keys:
    prefix: str

    @property
    def wrench(self) -> str:
        return f"{self.prefix}/wrench"

    @property
    def joint_state(self) -> str:
        return f"{self.prefix}/joint_state"

    @property
    def tau_ext(self) -> str:
        return f"{self.prefix}/tau_ext"

    @property
    def status(self) -> str:
        return f"{self.prefix}/status"

    @property
    def estimator_status(self) -> str:
        return f"{self.prefix}/estimator/status"

    @property
    def config(self) -> str:
        return f"{self.prefix}/config"

    @property
    def tare(self) -> str:
        return f"{self.prefix}/tare"

    @property
    def alive(self) -> str:
        return f"{self.prefix}/alive"

    def sub(self, name: str) -> str:
        return f"{self.prefix}/{name}"


def make_config(mode: str = "peer", listen: Sequence[str] = (), connect: Sequence[str] = ()) -> zenoh.Config:
    """A Zenoh config with multicast scouting off and explicit endpoints only."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def open_session(mode: str = "peer", listen: Sequence[str] = (), connect: Sequence[str] = ()) -> zenoh.Session:
    return zenoh.open(make_config(mode, listen, connect))


class NotReachable(ConnectionError):
    """No peer or router answered at the given endpoints in time."""


def open_leaf_session(connect: Sequence[str], timeout_s: float | None = 10.0, stop: threading.Event | None = None) -> zenoh.Session:
    """A client-mode session to a gateway that may not be up yet: retry until it answers.

    Subscribing tools open in client mode because, measured with zenoh 1.10, two
    peers that both only *connect* to a third peer never see each other's data
    (gossip tells them to connect directly, and neither listens), whereas a client
    is routed by the peer it connects to: a client sees the daemon's wrench and,
    through the daemon, that of a separate ``proprio estimate`` peer.

    A client session cannot open without a connection, so this retries in bounded
    attempts (each up to 0.5 s, so a stop request is seen); ``timeout_s=None`` waits
    until ``stop`` is set.  Raises :class:`NotReachable` when it gives up.
    """
    conf_timeout_ms = 500
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    last: Exception | None = None
    while stop is None or not stop.is_set():
        conf = make_config("client", [], connect)
        conf.insert_json5("connect/timeout_ms", str(conf_timeout_ms))
        try:
            return zenoh.open(conf)
        except zenoh.ZError as e:
            last = e
        if deadline is not None and time.monotonic() >= deadline:
            break
        time.sleep(0.1)
    raise NotReachable(f"no Zenoh peer or router reachable at {list(connect)}: {last}")


def realtime_publisher(session: zenoh.Session, key: str, express: bool = True) -> zenoh.Publisher:
    """A publisher for per-cycle data: drop rather than block under congestion, highest priority.

    ``express=True`` (no batching) for the latency-critical streams.  Measured on this
    2-core VM with a subscriber in another process: an express put costs the calling
    thread ~24 µs (p50), a batched one ~5 µs, so secondary per-cycle streams are batched.
    """
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME, express=express)
