"""Status: the counters a user needs to trust the gateway, as one JSON document.

Assembled off the real-time path (the monitor thread) from plain counters that the
cycle writes.  Published on ``P/status`` every status period and answered by the
``P/status`` queryable.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from proprio.estimator.quality import describe


@dataclass
class Rates:
    """Turns monotonic counters into per-second rates between two snapshots."""

    _last: dict[str, float] = field(default_factory=dict)
    _t: float = 0.0

    def update(self, counters: dict[str, float]) -> dict[str, float]:
        now = time.monotonic()
        dt = now - self._t if self._t else 0.0
        out = {k: ((v - self._last.get(k, 0.0)) / dt if dt > 0 else 0.0) for k, v in counters.items()}
        self._last = dict(counters)
        self._t = now
        return out


def status_line(st: dict[str, Any]) -> str:
    """The one-line status printed every second by ``proprio run``."""
    fr = st.get("frames", {})
    head = (
        f"rate {st.get('cycle_rate_hz', 0.0):7.1f} Hz | overruns {st.get('overruns', 0)} | "
        f"frames {st.get('frames_decoded_per_s', 0.0):6.0f}/s decoded, {fr.get('dropped', 0)} dropped, {fr.get('frames_lost', 0)} lost | "
    )
    w = st.get("wrench")
    if w is None:  # split wiring: the wrench comes from `proprio estimate`
        line = head + f"joint state {_validity(st.get('flags_text', []))} (wrench from `proprio estimate`)"
    else:
        f = w["force_n"]
        line = head + f"F [{f[0]:7.1f} {f[1]:7.1f} {f[2]:7.1f}] N {_validity(w.get('flags_text', []))}"
    sm = st.get("samples")
    if sm and sm.get("invalid"):
        worst = sorted(((n, k) for k, n in sm.get("invalid_by_reason", {}).items() if n), reverse=True)[:2]
        line += f" | invalid {sm['invalid']} ({', '.join(f'{k} {n}' for n, k in worst)}), {sm.get('stale_episodes', 0)} stale episodes, {sm.get('estimator_restarts', 0)} restarts"
    cmd = st.get("command")
    if cmd and cmd.get("enabled"):
        line += f" | command {cmd.get('state', '?')}, {cmd.get('accepted', 0)} accepted, {cmd.get('rejected_total', 0)} rejected"
    rec = st.get("recorder")
    if rec:
        line += f" | rec {rec.get('bytes', 0) / 1e6:.1f} MB, {rec.get('dropped', 0)} dropped" + (" ERROR" if rec.get("error") else "")
    # a compiled module not built or stale (not PROPRIO_NO_KERNELS, which is deliberate): the slower Python reference runs
    bad = [f"{k} {v['state']}" for k, v in st.get("kernels", {}).items() if v.get("state") in ("missing", "stale")]
    if bad:
        line += f" | compiled {', '.join(bad)}: Python reference"
    return line


def _validity(flags: list[str]) -> str:
    return "valid" if "valid" in flags else "INVALID(" + ",".join(flags) + ")"


def flags_text(flags: int) -> list[str]:
    return describe(flags)


def to_json(st: dict[str, Any]) -> str:
    """The status as JSON; a non-finite float (a singular pose's ``condition``, a NaN counter)
    becomes ``null``, so the document stays valid JSON.  Encoded once in the common case: a
    walk of the whole document before encoding it would be a third of the monitor's status
    build, CPU spent in the cycle's process each status period."""
    try:
        return json.dumps(st, default=_plain, allow_nan=False)
    except ValueError:  # a NaN or ±inf somewhere: encode a sanitized copy
        return json.dumps(_sanitize(st), allow_nan=False)


def _plain(o: Any) -> Any:
    """json's ``default``: numpy scalars and arrays as Python numbers and lists."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serializable")


def _sanitize(x: Any) -> Any:
    """A copy of ``x`` with numpy values made plain and every non-finite float made None."""
    if isinstance(x, (np.generic, np.ndarray)):
        x = x.tolist()  # a scalar's .tolist() is its Python value
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _sanitize(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_sanitize(v) for v in x]
    return x
