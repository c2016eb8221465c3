"""``proprio record``: record a running gateway from outside, as a Zenoh subscriber.

Subscribes to ``P/wrench``, ``P/joint_state``, ``P/tau_ext``, ``P/status`` and the
simulator's ``P/truth/wrench``, and writes them with the same recorder, topics and
schemas as ``proprio run --record`` (the session metadata holds the effective
config the gateway reports on ``P/config``).  Raw CAN frames are not on Zenoh, so
such a file is for dashboards and plots; for replay record with ``run --record``.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from proprio.core.config.schema import RecordingConfig
from proprio.core.zenoh_io import Keys, NotReachable, open_leaf_session
from proprio.recording.session import SessionInfo
from proprio.recording.writer import Recorder, recorder_from_config


def _gateway_config(session: Any, key: str, timeout_s: float) -> dict[str, Any] | None:
    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is not None:
            try:
                return json.loads(reply.ok.payload.to_string())
            except ValueError:
                return None
    return None


def record_command(
    connect: list[str],
    key_prefix: str,
    directory: str,
    rec_cfg: RecordingConfig,
    fallback_config: dict[str, Any],
    duration_s: float | None,
    stop: threading.Event,
    say: Callable[[str], None],
    connect_timeout_s: float = 10.0,
    zenoh_config: str | Path | None = None,
) -> int:
    """Record until ``stop`` is set or ``duration_s`` has passed; returns the exit code."""
    keys = Keys(key_prefix)
    try:
        session = open_leaf_session(connect, connect_timeout_s, stop, zenoh_config)
    except NotReachable as e:
        say(str(e))
        return 1
    subs: list[Any] = []
    rec: Recorder | None = None
    try:
        plain = _gateway_config(session, keys.config, 3.0)
        if plain is None:
            say(f"warning: no gateway answered on {keys.config}; the session metadata holds the local config instead")
            plain = fallback_config
        names = [j["name"] for j in plain.get("joints", [])]
        rec = recorder_from_config(rec_cfg, directory, SessionInfo.from_config(plain, "proprio record"), names, prefix="proprio-record")
        rec.start()
        r = rec

        def on(put: Callable[[bytes], None]) -> Callable[[Any], None]:
            return lambda sample: put(sample.payload.to_bytes())

        subs = [
            session.declare_subscriber(keys.wrench, on(r.wrench)),
            session.declare_subscriber(keys.joint_state, on(r.joint_state)),
            session.declare_subscriber(keys.tau_ext, on(r.tau_ext)),
            session.declare_subscriber(keys.sub("truth/wrench"), on(r.truth)),
            session.declare_subscriber(keys.status, lambda s: r.status(s.payload.to_string(), time.time_ns())),
            session.declare_subscriber(keys.contact, lambda s: r.contact(s.payload.to_string(), time.time_ns())),
        ]
        say(f"recording {key_prefix}/* from {connect} to {rec.current_file}; Ctrl-C to stop")
        stop.wait(duration_s)
    finally:
        for s in subs:
            try:
                s.undeclare()
            except Exception:  # the session may already be gone
                pass
        if rec is not None:
            rec.close()
        session.close()
    st = rec.stats()
    say(
        f"recorded {st['written']} messages in {st['files']} file(s), {st['dropped']} dropped, {st['encode_errors']} malformed{', error: ' + st['error'] if st['error'] else ''}: {rec.current_file}"
    )
    return 0 if st["error"] is None else 1
