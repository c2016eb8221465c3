"""``proprio estimate``: the estimator stage as its own process, fed from Zenoh.

Subscribes to ``P/joint_state`` (q, q̇, τm and the upstream flags), runs the
configured estimator and wrench map on each message in the subscriber's callback
(no extra queue, lowest latency), and publishes ``P/wrench`` and ``P/tau_ext`` in
the same layouts as the in-process daemon, plus ``P/estimator/status``.
Works the same on live data, on replayed data, or on another machine.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from proprio.core import build
from proprio.core.config.schema import Config
from proprio.core.errors import ConfigError, WireFormatError
from proprio.core.status import to_json
from proprio.core.tare import TareControl
from proprio.core.wire import JointEncoder, WrenchEncoder, decode_joint, wrench_frame_id
from proprio.core.zenoh_io import Keys, authentication, is_loopback, make_config, realtime_publisher
from proprio.estimator import kernels
from proprio.estimator.quality import Flags, finalize

log = logging.getLogger(__name__)

UPSTREAM_INVALID = int(Flags.STALE_JOINT | Flags.BUS_FAULT | Flags.NO_DATA)


class EstimatorProcess:
    def __init__(self, cfg: Config, listen: list[str], connect: list[str], zenoh_config: str | Path | None = None) -> None:
        """:param zenoh_config: this process's own Zenoh config file (``--zenoh-config``: its credentials);
        with ``gateway.zenoh.allow_tare`` it must authenticate this session's peers too."""
        self.cfg = cfg
        self.zenoh_config = zenoh_config
        self.keys = Keys(cfg.gateway.zenoh.key_prefix)
        self.stage = build.build_stage(cfg)
        self.contact = build.build_contact_detector(cfg, self.stage)  # its events on P/contact, as the daemon's
        self.n = len(cfg.joints)
        self.listen, self.connect = listen, connect
        self.wrench_enc = WrenchEncoder(wrench_frame_id(cfg.estimator.wrench.frame), cfg.gateway.zenoh.wrench_layout)
        self._std_unknown = np.full(6, np.inf)
        self.tau_enc = JointEncoder(self.n, 1)
        self.received = 0
        self.malformed = 0
        self.gaps = 0
        self._last_seq: int | None = None
        self._needs_reset = True
        self._lock = threading.Lock()
        self._zeros = np.zeros(6)
        self.stop_event = threading.Event()
        self.tare = TareControl(self.stage, int(round(cfg.estimator.tare_ms * 1e-3 * cfg.gateway.rate_hz)), joint_names=tuple(cfg.joint_names))

    def start(self) -> None:
        kernels.announce()  # once per process: a missing or stale compiled module, loudly
        # a peer (not a client): it opens without the gateway and connects when it comes up
        tare = self.cfg.gateway.zenoh.allow_tare  # it declares the tare queryables itself in the split wiring
        endpoints = [*self.listen, *self.connect]
        z = self.cfg.gateway.zenoh
        conf = make_config(z.mode, self.listen, self.connect, self.zenoh_config, "--zenoh-config", "gateway.zenoh.allow_tare" if tare else None)
        if not all(is_loopback(e) for e in endpoints) and authentication(conf, endpoints) is None:
            # the joint state it estimates from arrives over the network: whoever can publish it
            # changes the wrench, so off this machine the session must authenticate its peers
            raise ConfigError(
                "gateway.estimator_in_process",
                f"false (the split wiring): `proprio estimate` takes its joint state from Zenoh, and on non-loopback endpoints {[e for e in endpoints if not is_loopback(e)]} that needs an authenticating --zenoh-config (usrpwd or mutual TLS; docs/security.md)",
            )
        self.session = zenoh.open(conf)
        self.pub_wrench = realtime_publisher(self.session, self.keys.wrench)
        self.pub_tau = realtime_publisher(self.session, self.keys.tau_ext, express=False)
        self.pub_status = self.session.declare_publisher(self.keys.estimator_status)
        self.pub_contact = self.session.declare_publisher(self.keys.contact)
        self.sub = self.session.declare_subscriber(self.keys.joint_state, self._on_joint_state)
        self.q_tare = self.tare.declare(self.session, self.keys.tare) if tare else []

    def _on_joint_state(self, sample: Any) -> None:
        try:
            js = decode_joint(sample.payload.to_bytes(), 3)
        except WireFormatError:
            self.malformed += 1
            return
        if len(js.arrays[0]) != self.n:
            self.malformed += 1
            return
        with self._lock:  # Zenoh may call back from several threads
            self._step(js)

    def _step(self, js: Any) -> None:
        self.received += 1
        if self._last_seq is not None and js.seq != self._last_seq + 1:
            self.gaps += 1
            self._needs_reset = js.seq <= self._last_seq  # a restarted upstream: start over
        self._last_seq = js.seq
        q, dq, tau_m = js.arrays
        flags = js.flags & ~int(Flags.VALID) & ~int(Flags.LATE)
        if flags & UPSTREAM_INVALID:
            self._needs_reset = True
            self._publish(finalize(flags | Flags.WARMING_UP), js, self._zeros, float("inf"))
            return
        if self._needs_reset:
            self.stage.reset(q, dq)
            self._needs_reset = False
            if self.contact is not None and self.contact.release_all(js.sample_time_ns * 1e-9):
                self._contact_out()
        if self.tare.request:
            self.tare.apply()
        flags |= self.stage.step(q, dq, tau_m, js.dt_s)
        if self.tare.applying:
            self.tare.poll_done()
        flags = finalize(flags)
        self._publish(flags, js, self.stage.wrench_out, self.stage.condition)
        contact = self.contact
        if contact is not None and flags & Flags.VALID and contact.update(js.sample_time_ns * 1e-9, q, self.stage.tau_ext_nm, self.stage.wrench):
            self._contact_out()

    def _contact_out(self) -> None:
        """Publish the detector's events on P/contact (the daemon's JSON) and clear them."""
        assert self.contact is not None
        pub_ns = time.time_ns()
        for ev in self.contact.events:
            self.pub_contact.put(json.dumps({**ev.to_plain(), "publish_time_ns": pub_ns}))
        self.contact.events.clear()

    def _publish(self, flags: int, js: Any, wrench: Any, condition: float) -> None:
        pub_ns = time.time_ns()
        age_ms = (pub_ns - js.sample_time_ns) * 1e-6
        std = self.stage.wrench_std_out if flags & Flags.VALID else self._std_unknown
        self.pub_wrench.put(bytes(self.wrench_enc.pack(flags, js.joint_fault_mask, js.sample_time_ns, pub_ns, wrench, condition, age_ms, std)))
        tau = self.stage.tau_ext_nm if flags & Flags.VALID else np.zeros(self.n)
        self.pub_tau.put(bytes(self.tau_enc.pack(flags, js.joint_fault_mask, js.sample_time_ns, pub_ns, js.dt_s, tau)))

    def status(self) -> dict[str, Any]:
        return {
            "version": 1,
            "received": self.received,
            "malformed": self.malformed,
            "seq_gaps": self.gaps,
            "numeric_faults": self.stage.numeric_faults,
            "estimator": self.cfg.estimator.kind,
        }

    def run(self) -> None:
        period = self.cfg.gateway.status_period_s
        while not self.stop_event.wait(period):
            st = self.status()
            self.pub_status.put(to_json(st))
            print(f"estimator: received {st['received']} joint states, {st['seq_gaps']} gaps, {st['malformed']} malformed", flush=True)

    def close(self) -> None:
        self.stop_event.set()
        try:
            self.sub.undeclare()
        except Exception:
            pass
        self.session.close()
