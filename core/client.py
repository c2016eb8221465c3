"""A small Python client for the gateway: typed wrench samples, status and config.

    with GatewayClient(["tcp/127.0.0.1:7447"], "proprio/grips6") as c:
        s = c.wait_for_wrench(timeout_s=2.0)
        print(s.force_n, s.valid)

Used by ``proprio watch`` and the tests; the wire format it decodes is documented
in docs/wire-format.md so a C++ haptic client can implement the same.
"""

from __future__ import annotations

import collections
import json
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from proprio.core.errors import WireFormatError
from proprio.core.wire import DASHBOARD_RATE_HZ, JointSample, WrenchSample, decode_joint, decode_wrench
from proprio.core.zenoh_io import Keys, open_leaf_session

__all__ = ["DASHBOARD_RATE_HZ", "GatewayClient"]  # the rate re-exported: it is the client's default for dashboards


class GatewayClient:
    """:param connect: Zenoh endpoints of the gateway (explicit; scouting is off).
    :param history: how many recent samples of each stream are kept.
    :param connect_timeout_s: how long to keep trying to reach the gateway
        (raises ``gateway.zenoh_io.NotReachable`` after that; None: until interrupted).
    :param zenoh_config: the client's own Zenoh config file (JSON5): its credentials
        (``transport/auth/usrpwd`` user and password) or TLS client certificate, for a
        gateway that authenticates its peers (docs/security.md).
    :param rate_hz: keep at most this many samples a second (Hz, by receive time) of each
        per-cycle stream (wrench, truth, τ̂ext, joint state); the rest are dropped in the
        subscriber callback before they are decoded and counted in :attr:`skipped`.  The
        default 0 keeps every sample (what the tests and a recorder need); a dashboard
        passes :data:`DASHBOARD_RATE_HZ`.  Status and queries are never decimated."""

    def __init__(
        self,
        connect: list[str],
        key_prefix: str,
        history: int = 20000,
        truth: bool = False,
        joints: bool = False,
        tau: bool = False,
        connect_timeout_s: float | None = 10.0,
        zenoh_config: str | Path | None = None,
        rate_hz: float = 0.0,
    ) -> None:
        if not rate_hz >= 0.0:
            raise ValueError(f"rate_hz must be >= 0 (0 = every sample), got {rate_hz}")
        self.rate_hz = float(rate_hz)
        self._min_gap_ns = int(1e9 / rate_hz) if rate_hz > 0.0 else 0
        # per stream: monotonic ns of the last sample kept; written by the callbacks only
        self._last_kept_ns = {"wrench": 0, "truth": 0, "tau": 0, "joint": 0}
        self.skipped = 0  # per-cycle samples dropped by rate_hz (all streams)
        self.keys = Keys(key_prefix)
        self.session = open_leaf_session(connect, connect_timeout_s, config_file=zenoh_config)
        self._lock = threading.Lock()
        self.wrenches: collections.deque[tuple[int, WrenchSample]] = collections.deque(maxlen=history)  # (receive ns, sample)
        self.truths: collections.deque[tuple[int, WrenchSample]] = collections.deque(maxlen=history)
        self.tau_ext: collections.deque[JointSample] = collections.deque(maxlen=history)
        self.joint_states: collections.deque[JointSample] = collections.deque(maxlen=history)
        self.status_updates: collections.deque[dict[str, Any]] = collections.deque(maxlen=100)
        self.contacts: collections.deque[dict[str, Any]] = collections.deque(maxlen=1000)  # P/contact events, decoded
        self.malformed = 0
        self._event = threading.Event()
        self._subs = [
            self.session.declare_subscriber(self.keys.wrench, self._on_wrench),
            self.session.declare_subscriber(self.keys.status, self._on_status),
            self.session.declare_subscriber(self.keys.contact, lambda sample: self._on_json(sample, self.contacts)),
        ]
        if tau:
            self._subs.append(self.session.declare_subscriber(self.keys.tau_ext, self._on_tau))
        if truth:
            self._subs.append(self.session.declare_subscriber(self.keys.sub("truth/wrench"), self._on_truth))
        if joints:
            self._subs.append(self.session.declare_subscriber(self.keys.joint_state, self._on_joint))

    # callbacks run on Zenoh's threads: decode, store, never raise
    def _decimated(self, stream: str) -> bool:
        """True if this sample of ``stream`` comes within 1/rate_hz of the last one kept (drop it).

        The first thing a per-cycle callback does, before touching the payload: a dropped
        sample costs a clock read and a comparison.  No lock: a race between two Zenoh
        threads can at worst keep one extra sample."""
        gap = self._min_gap_ns
        if not gap:
            return False
        now = time.monotonic_ns()
        if now - self._last_kept_ns[stream] < gap:
            self.skipped += 1
            return True
        self._last_kept_ns[stream] = now
        return False

    def _on_wrench(self, sample: Any) -> None:
        if self._decimated("wrench"):
            return
        t = time.time_ns()
        try:
            w = decode_wrench(sample.payload.to_bytes())
        except WireFormatError:
            self.malformed += 1
            return
        with self._lock:
            self.wrenches.append((t, w))
        self._event.set()

    def _on_truth(self, sample: Any) -> None:
        if self._decimated("truth"):
            return
        t = time.time_ns()
        try:
            w = decode_wrench(sample.payload.to_bytes())
        except WireFormatError:
            self.malformed += 1
            return
        with self._lock:
            self.truths.append((t, w))

    def _on_tau(self, sample: Any) -> None:
        self._keep_joint_sample(sample, "tau", 1, self.tau_ext)

    def _on_joint(self, sample: Any) -> None:
        self._keep_joint_sample(sample, "joint", 3, self.joint_states)

    def _keep_joint_sample(self, sample: Any, stream: str, n_arrays: int, into: collections.deque[JointSample]) -> None:
        """Decode a joint-layout sample of ``n_arrays`` arrays into ``into`` (kept unless decimated;
        a malformed one is counted)."""
        if self._decimated(stream):
            return
        try:
            j = decode_joint(sample.payload.to_bytes(), n_arrays)
        except WireFormatError:
            self.malformed += 1
            return
        with self._lock:
            into.append(j)

    def _on_status(self, sample: Any) -> None:
        self._on_json(sample, self.status_updates)

    def _on_json(self, sample: Any, into: collections.deque[dict[str, Any]]) -> None:
        try:
            msg = json.loads(sample.payload.to_string())
        except (ValueError, UnicodeDecodeError):
            self.malformed += 1
            return
        with self._lock:
            into.append(msg)

    # ------------------------------------------------------------------ API
    def latest(self) -> WrenchSample | None:
        with self._lock:
            return self.wrenches[-1][1] if self.wrenches else None

    def wrench_count(self) -> int:
        """How many wrenches are held (cheap: no copy)."""
        with self._lock:
            return len(self.wrenches)

    def wait_for_wrench(self, timeout_s: float = 2.0) -> WrenchSample | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            w = self.latest()
            if w is not None:
                return w
            self._event.wait(0.05)
        return None

    def snapshot(self) -> tuple[list[tuple[int, WrenchSample]], list[tuple[int, WrenchSample]]]:
        """Copies of (wrench history, truth history) as (receive ns, sample) pairs."""
        with self._lock:
            return list(self.wrenches), list(self.truths)

    def joints_snapshot(self) -> tuple[list[JointSample], list[JointSample]]:
        """Copies of (τ̂ext history, joint-state history), oldest first."""
        with self._lock:
            return list(self.tau_ext), list(self.joint_states)

    def clear(self) -> None:
        with self._lock:
            self.wrenches.clear()
            self.truths.clear()
            self.tau_ext.clear()
            self.joint_states.clear()

    def query(self, key: str, timeout_s: float = 2.0) -> dict[str, Any] | None:
        """A JSON queryable's answer (status, config), or None if nobody answered in time.

        The first answer is returned as soon as it arrives (no consolidation): with the
        default one Zenoh holds the replies until the query is complete, and measured
        with 1.10, a query to a peer that has lost its router (eclipse-zenoh/zenoh#2454)
        is never complete before its timeout, although the gateway answered in 1 ms."""
        for reply in self.session.get(key, timeout=timeout_s, consolidation=zenoh.ConsolidationMode.NONE):
            if reply.ok is not None:
                try:
                    return json.loads(reply.ok.payload.to_string())
                except ValueError:
                    self.malformed += 1
        return None

    def status(self, timeout_s: float = 2.0) -> dict[str, Any] | None:
        return self.query(self.keys.status, timeout_s)

    def config(self, timeout_s: float = 2.0) -> dict[str, Any] | None:
        return self.query(self.keys.config, timeout_s)

    def tare(self, clear: bool = False, timeout_s: float = 5.0) -> dict[str, Any] | None:
        """Zero the gateway's estimate at the current pose (or remove the offset); its JSON reply.

        None if nobody answered: the gateway declares ``P/tare`` only with
        ``gateway.zenoh.allow_tare: true`` (which needs authentication), and its
        access control may deny this client the query."""
        return self.query(self.keys.tare + ("/clear" if clear else ""), timeout_s)

    def alive(self, timeout_s: float = 2.0) -> bool:
        return any(r.ok is not None for r in self.session.liveliness().get(self.keys.alive, timeout=timeout_s))

    def connected(self) -> bool:
        """Whether the session has a transport to a router or peer right now (cheap, no traffic).

        When it loses it (router or gateway gone), Zenoh itself retries the connect
        endpoints, measured with 1.10 at 0, 1, 3, 7 s and then every 4 s after the loss
        (``connect/retry``: 1 s doubling to 4 s), and redeclares the subscribers, so the
        wrenches resume without anything done here."""
        info = self.session.info
        return bool(info.routers_zid() or info.peers_zid())

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self.session.close()

    def __enter__(self) -> GatewayClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
