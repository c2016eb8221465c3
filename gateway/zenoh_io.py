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
    P/alive         liveliness token of the daemon
    P/truth/wrench  the simulator's true wrench, binary    publisher (simulator only)
"""

from __future__ import annotations

import json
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


def realtime_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher for per-cycle data: drop rather than block under congestion, highest priority, no batching."""
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME, express=True)
