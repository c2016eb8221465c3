"""Tare over Zenoh: zero the estimate at the current pose, as one zeroes a force sensor.

Queryables ``P/tare`` (zero now: of each joint's τ̂ext averaged over ``estimator.tare_ms``,
what its friction band cannot explain becomes the offset, see :mod:`estimator.tare`) and
``P/tare/clear`` (remove the offset).  The request is
handed to the cycle through a plain attribute (the cycle applies it between two
steps, so the estimator is never touched from Zenoh's thread); the reply waits
until the tare is complete and reports, as JSON, the offset and per joint what the tare saw
(mean residual, friction band, stuck or sliding, removed), with a note when friction explained
everything and nothing was removed.

Tare is a network write into the gateway (the other is the command path, gateway.command),
so it is off by default: the daemon
(and ``proprio estimate``) declare these queryables only with
``gateway.zenoh.allow_tare: true``, which is accepted only on a session that
authenticates its peers (:func:`gateway.zenoh_io.authentication`).
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any

from proprio.estimator.stage import EstimationStage

TARE = 1
CLEAR = 2


class TareControl:
    def __init__(self, stage: EstimationStage | None, average_cycles: int, reply_timeout_s: float = 3.0, joint_names: tuple[str, ...] = ()) -> None:
        self.stage = stage
        self.joint_names = tuple(joint_names)
        self.average_cycles = max(1, int(average_cycles))
        self.reply_timeout_s = reply_timeout_s
        self.request = 0  # TARE or CLEAR: written by Zenoh's thread, taken by the cycle
        self.request_seq = 0
        self.applying = 0  # seq of the request the cycle is working on (0: none)
        self.served_seq = 0  # seq of the last request completed
        self._lock = threading.Lock()  # one request at a time
        self.count = 0

    # ------------------------------------------------------------ the cycle side (cheap)
    def apply(self) -> None:
        """Call from the cycle, before the estimator step, when ``request`` is set."""
        req, seq = self.request, self.request_seq
        self.request = 0
        if self.stage is None:
            return
        if req == TARE:
            self.stage.tare(self.average_cycles)
        else:
            self.stage.clear_tare()
        self.applying = seq
        self.count += 1

    def poll_done(self) -> None:
        """Call from the cycle after the step, when ``applying`` is set."""
        if self.stage is not None and not self.stage.tare_pending:
            self.served_seq = self.applying
            self.applying = 0

    # ------------------------------------------------------------ the Zenoh side
    def handle(self, query: Any, key: str, action: int) -> None:
        with self._lock:
            if self.stage is None:
                query.reply(key, json.dumps({"ok": False, "error": "the estimator runs in `proprio estimate`: tare it there"}))
                return
            seq = self.request_seq + 1
            self.request_seq = seq
            self.request = action
            deadline = time.monotonic() + self.reply_timeout_s
            while self.served_seq < seq and time.monotonic() < deadline:
                time.sleep(0.005)
            ok = self.served_seq >= seq
            if not ok:
                self.request = 0
            st = self.stage
            body: dict[str, Any] = {"ok": ok, "tared": st.tared, "tare_wrench": [float(x) for x in st.tare_wrench]}
            if not ok:
                body["error"] = "the cycle did not apply the request in time (no valid data?)"
            elif action == TARE and st.last_tare is not None:
                body.update(self.describe(st.last_tare))
            query.reply(key, json.dumps(body))

    def describe(self, last: dict[str, Any]) -> dict[str, Any]:
        """The reply's per-joint account of a tare, and a note when it removed nothing."""
        n = len(last["removed_nm"])
        names = self.joint_names if len(self.joint_names) == n else tuple(f"joint{i}" for i in range(n))
        joints = {
            name: {
                "mean_residual_nm": last["mean_residual_nm"][i],
                "friction_band_nm": last["band_nm"][i],
                "state": "sliding" if last["sliding"][i] else "stuck",
                "removed_nm": last["removed_nm"][i],
            }
            for i, name in enumerate(names)
        }
        out: dict[str, Any] = {"tare_joint_nm": [float(x) for x in self.stage.tare_joint_nm] if self.stage is not None else [], "joints": joints}
        if not any(abs(x) > 0.0 for x in last["removed_nm"]):
            stuck = [name for name, j in joints.items() if j["state"] == "stuck"]
            out["note"] = (
                "nothing removed: every joint's residual lies within the friction it can hold"
                + (f" (stuck: {', '.join(stuck)})" if stuck else "")
                + "; the offset may be friction, which the next motion changes. Tare while moving the arm slowly to narrow the band"
            )
        return out

    def declare(self, session: Any, tare_key: str) -> list[Any]:
        clear_key = tare_key + "/clear"
        return [
            session.declare_queryable(tare_key, lambda q: self.handle(q, tare_key, TARE)),
            session.declare_queryable(clear_key, lambda q: self.handle(q, clear_key, CLEAR)),
        ]
