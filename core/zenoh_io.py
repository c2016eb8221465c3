"""Zenoh sessions and keys.

Every session this project opens goes through :func:`make_config` (via
:func:`open_session` or :func:`open_leaf_session`), which always disables multicast
scouting and uses only the explicit endpoints given; Zenoh's default multicast
discovery is never used.  A session may start from a Zenoh config file (JSON5: TLS,
``transport/auth/usrpwd``, ``access_control``; :func:`load_zenoh_file` checks it),
with these settings applied on top.

Keys under the configured prefix P (e.g. ``proprio/grips6``):

    P/wrench        wrench, binary (gateway.wire)          publisher, 1 per cycle
    P/joint_state   q, q̇, τm, binary                      publisher, 1 per cycle
    P/tau_ext       τ̂ext, binary                          publisher, 1 per cycle
    P/status        status JSON                            publisher (status period) + queryable
    P/config        effective config JSON                  queryable (read-only)
    P/contact       a contact/collision level change, JSON publisher, on each change (estimator.contact)
    P/tare          zero the estimate now (JSON reply)     queryable; P/tare/clear removes the offset;
                                                           only with gateway.zenoh.allow_tare (needs authentication)
    P/alive         liveliness token of the daemon
    P/truth/wrench  the simulator's true wrench, binary    publisher (simulator only)
    P/command       the haptic master's set point, binary  subscriber; only with gateway.command.enabled
                                                           (needs authentication; gateway.command)
    P/truth/joint_state  the simulator's true q, q̇, τ     publisher (embedded simulator, command path on)
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from proprio.core.errors import ConfigError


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
    def contact(self) -> str:
        return f"{self.prefix}/contact"

    @property
    def tare(self) -> str:
        return f"{self.prefix}/tare"

    @property
    def alive(self) -> str:
        return f"{self.prefix}/alive"

    def sub(self, name: str) -> str:
        return f"{self.prefix}/{name}"


#: file paths a Zenoh config file may hold; relative ones are resolved against the file's folder
#: (Zenoh itself would resolve them against the working directory)
PATH_KEYS = (
    "transport/auth/usrpwd/dictionary_file",
    "transport/auth/pubkey/public_key_file",
    "transport/auth/pubkey/private_key_file",
    "transport/auth/pubkey/known_keys_file",
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/connect_certificate",
    "transport/link/tls/connect_private_key",
)

#: settings a Zenoh config file may not turn on: discovery beyond the explicit endpoints,
#: and the only ways a remote peer could change a running session's config or code
FORBIDDEN_TRUE = {
    "scouting/multicast/enabled": "multicast scouting (UDP discovery) is always off: endpoints are explicit",
    "scouting/gossip/multihop": "multi-hop gossip would spread locators through the whole network: endpoints are explicit",
    "adminspace/permissions/write": "a writable admin space lets remote peers change the session's config",
    "plugins_loading/enabled": "plugins are not loaded into proprio's sessions",
}

AUTH_NEEDED = (
    "needs authentication of every peer in the Zenoh config file: transport/auth/usrpwd with user, password and "
    "dictionary_file, or transport/link/tls with enable_mtls: true and root_ca_certificate and only tls/ (or quic/) endpoints"
)


def _get(conf: zenoh.Config, key: str) -> Any:
    return json.loads(conf.get_json(key))


def _one_line(e: Exception) -> str:
    """A Zenoh error's message without its source location (nor the whole config it may dump), on one line."""
    text = " ".join(str(e).split()).split(" at /", 1)[0]
    if text.startswith("Invalid configuration: {"):  # zenoh's own validation prints the full config, not the value
        return "zenoh's validation refused a combination of values, without naming it (e.g. transport/auth/usrpwd needs user and password together)"
    return text


def load_zenoh_file(path: str | Path, listen: Sequence[str] = (), connect: Sequence[str] = (), key: str = "gateway.zenoh.config_file") -> zenoh.Config:
    """The Zenoh config in ``path`` (JSON5, JSON or YAML, read by ``zenoh.Config.from_file``), checked.

    Relative file paths in it (dictionary, certificates, keys) are made relative to the
    file's folder.  Raises :class:`ConfigError` naming ``key`` if zenoh cannot parse the
    file, if it turns on multicast scouting, multi-hop gossip, a writable admin space or
    plugins, if it sets listen/connect endpoints other than this session's (``listen``,
    ``connect``: they come from the YAML or the command line), if a file it names is
    missing, if its user-password dictionary is malformed, or if its access-control
    policies name rules or subjects that it does not define.
    """
    p = Path(path).expanduser()
    if not p.is_file():
        raise ConfigError(key, f"file not found: {p}")
    try:
        conf = zenoh.Config.from_file(str(p))
    except zenoh.ZError as e:
        raise ConfigError(key, f"{p}: zenoh cannot parse it: {_one_line(e)}") from None
    for k, why in FORBIDDEN_TRUE.items():
        if _get(conf, k) is True:
            raise ConfigError(key, f"{p}: sets {k}: true, which proprio refuses ({why})")
    default = zenoh.Config()
    for name, ours in (("listen", listen), ("connect", connect)):
        theirs = _get(conf, f"{name}/endpoints")
        if theirs != _get(default, f"{name}/endpoints") and not (isinstance(theirs, list) and sorted(theirs) == sorted(ours)):
            raise ConfigError(
                key,
                f"{p}: sets {name}/endpoints {theirs}, but this session's are {list(ours)} (from gateway.zenoh.{name} or --{name}): remove them from the file",
            )
    base = p.resolve().parent
    for k in PATH_KEYS:
        v = _get(conf, k)
        if v is None:
            continue
        f = Path(str(v)).expanduser()
        if not f.is_absolute():
            f = base / f
        if not f.is_file():
            raise ConfigError(key, f"{p}: {k} names {f}, which does not exist")
        conf.insert_json5(k, json.dumps(str(f)))
    dictionary = _get(conf, "transport/auth/usrpwd/dictionary_file")
    if dictionary is not None:
        try:
            lines = Path(dictionary).read_text().splitlines()
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(key, f"{dictionary}: cannot be read as a user-password dictionary: {e}") from None
        for i, line in enumerate(lines, 1):
            user, sep, password = line.strip().partition(":")
            if line.strip() and not (sep and user.strip() and password.strip()):
                raise ConfigError(key, f"{dictionary}:{i}: expected 'user:password' (the dictionary has no comments)")
    acl = _get(conf, "access_control") or {}
    if acl.get("enabled"):
        ids = {what: [x.get("id") for x in acl.get(what) or []] for what in ("rules", "subjects")}
        for what, got in ids.items():
            dup = sorted({i for i in got if got.count(i) > 1})
            if dup:
                raise ConfigError(key, f"{p}: access_control.{what} ids {dup} are defined more than once")
        for i, pol in enumerate(acl.get("policies") or []):
            for what in ("rules", "subjects"):
                for ref in pol.get(what) or []:
                    if ref not in ids[what]:
                        raise ConfigError(key, f"{p}: access_control.policies[{i}] names {what[:-1]} {ref!r}, which access_control.{what} does not define")
    return conf


def authentication(conf: zenoh.Config, endpoints: Sequence[str]) -> str | None:
    """How a session with ``conf`` on ``endpoints`` authenticates its peers: ``"usrpwd"``,
    ``"mtls"``, or None (anyone who reaches an endpoint gets a session)."""
    u = _get(conf, "transport/auth/usrpwd") or {}
    if u.get("user") and u.get("password") and u.get("dictionary_file"):
        return "usrpwd"
    t = _get(conf, "transport/link/tls") or {}
    if t.get("enable_mtls") is True and t.get("root_ca_certificate") and endpoints and all(e.split("/", 1)[0] in ("tls", "quic") for e in endpoints):
        return "mtls"
    return None


def is_loopback(endpoint: str) -> bool:
    """``tcp/127.0.0.1:7447``, ``tls/localhost:7447``, ``tcp/[::1]:7447``: reachable from this machine only."""
    addr = endpoint.split("/", 1)[-1].split("#", 1)[0]
    host = addr.rsplit(":", 1)[0].strip("[]")
    return host == "localhost" or host == "::1" or host.startswith("127.")


def make_config(
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | Path | None = None,
    key: str = "--zenoh-config",
    require_auth: str | None = None,
) -> zenoh.Config:
    """A Zenoh config with multicast scouting off and explicit endpoints only.

    :param config_file: a Zenoh config file to start from (:func:`load_zenoh_file`; errors name ``key``);
        mode, scouting and the endpoints given here are applied on top.
    :param require_auth: a config key (``gateway.zenoh.allow_tare``): raise a ConfigError naming it
        unless the session authenticates every peer (:func:`authentication`).
    """
    conf = zenoh.Config() if config_file is None else load_zenoh_file(config_file, listen, connect, key)
    if require_auth is not None and authentication(conf, [*listen, *connect]) is None:
        where = f"{key} {config_file}" if config_file is not None else f"no Zenoh config file ({key}) is given"
        t = _get(conf, "transport/link/tls") or {}
        plain = [e for e in (*listen, *connect) if e.split("/", 1)[0] not in ("tls", "quic")]
        hint = f"; mTLS does not cover the non-TLS endpoints {plain}" if t.get("enable_mtls") is True and plain else ""
        raise ConfigError(require_auth, f"true {AUTH_NEEDED} ({where}{hint})")
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    # a lost router or peer is retried every 250 ms doubling to 1 s (Zenoh's default: 1 s
    # doubling to 4 s); measured with 1.10 (tests/test_faults_zenoh.py): after a 6 s outage the
    # wrench came back 0.77 s after the router did instead of 1.0–4 s
    conf.insert_json5("connect/retry", RECONNECT_RETRY)
    return conf


RECONNECT_RETRY = '{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}'


_RUST_SOURCE = re.compile(r"\s+at\s+/\S+?\.rs:\d+\.?")
_JSON5_MESSAGE = re.compile(r'msg: "(.*?)", location')


def zenoh_error_text(e: BaseException) -> str:
    """A Zenoh error's message for a user: without the Rust source paths (``at /root/.cargo/…/x.rs:62``)
    and the JSON5 wrapper around it."""
    text = str(e)
    m = _JSON5_MESSAGE.search(text)
    if m is not None:
        text = m.group(1)
    return _RUST_SOURCE.sub("", text).strip().rstrip(".")


def open_session(
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | Path | None = None,
    key: str = "--zenoh-config",
    require_auth: str | None = None,
    endpoints_key: str = "--listen/--connect",
) -> zenoh.Session:
    """A session (:func:`make_config`).  Zenoh refusing the endpoints (an address it cannot
    bind, a port in use) is a :class:`ConfigError` naming ``endpoints_key``."""
    conf = make_config(mode, listen, connect, config_file, key, require_auth)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        raise ConfigError(
            endpoints_key, f"Zenoh cannot open a session listening on {list(listen)}, connecting to {list(connect)}: {zenoh_error_text(e)}"
        ) from None


class NotReachable(ConnectionError):
    """No peer or router answered at the given endpoints in time."""


def open_leaf_session(
    connect: Sequence[str], timeout_s: float | None = 10.0, stop: threading.Event | None = None, config_file: str | Path | None = None
) -> zenoh.Session:
    """A client-mode session to a gateway that may not be up yet: retry until it answers.

    Subscribing tools open in client mode because, measured with zenoh 1.10, two
    peers that both only *connect* to a third peer never see each other's data
    (gossip tells them to connect directly, and neither listens), whereas a client
    is routed by the peer it connects to: a client sees the daemon's wrench and,
    through the daemon, that of a separate ``proprio estimate`` peer.

    A client session cannot open without a connection, so this retries in bounded
    attempts (each up to 0.5 s, so a stop request is seen); ``timeout_s=None`` waits
    until ``stop`` is set.  Raises :class:`NotReachable` when it gives up.  A gateway
    that requires authentication refuses a client without (or with wrong) credentials
    during the handshake: measured with zenoh 1.10, that looks the same as nobody
    listening (the attempts time out), hence the hint in the message.

    :param config_file: the client's own Zenoh config file (``--zenoh-config``: its
        credentials or TLS client certificate); errors in it raise ConfigError.
    """
    conf_timeout_ms = 500
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    last: Exception | None = None
    while stop is None or not stop.is_set():
        conf = make_config("client", [], connect, config_file)
        conf.insert_json5("connect/timeout_ms", str(conf_timeout_ms))
        try:
            return zenoh.open(conf)
        except zenoh.ZError as e:
            last = e
        if deadline is not None and time.monotonic() >= deadline:
            break
        time.sleep(0.1)
    auth = "" if config_file is None else f" with {config_file}"
    raise NotReachable(f"no Zenoh peer or router reachable at {list(connect)}{auth} (or it refused the credentials): {_one_line(last) if last else 'stopped'}")


def has_subscribers(pub: zenoh.Publisher) -> bool:
    """Whether a subscriber anywhere matches ``pub``'s key (its declaration has arrived).  zenoh's
    stubs type ``matching_status`` as a bool; at runtime it is a ``MatchingStatus`` (always
    truthy) whose ``matching`` says it."""
    status: Any = pub.matching_status
    return bool(status.matching)


def realtime_publisher(session: zenoh.Session, key: str, express: bool = True) -> zenoh.Publisher:
    """A publisher for per-cycle data: drop rather than block under congestion, highest priority.

    ``express=True`` (no batching) for the latency-critical streams.  Measured on this
    2-core VM with a subscriber in another process: an express put costs the calling
    thread ~24 µs (p50), a batched one ~5 µs, so secondary per-cycle streams are batched.
    """
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME, express=express)
