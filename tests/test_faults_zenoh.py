"""Faults on the Zenoh side: the router between the daemon and its subscriber goes away and comes back.

    daemon (peer, `proprio run --listen D --connect R`)  ──►  router (this process, listen R)  ──►  subscriber (client, connect R)
       └── D ◄── a second client, straight to the daemon: its wrench and P/status while the router is gone

Measured with zenoh 1.10.2 on this 2-core VM (probes, not asserted): closing the router
drops both transports at once (graceful close, or the kernel's FIN when its process is
killed); the daemon's peer session and the client session then retry their configured
connect endpoint by themselves, forever, at 0, 1, 3, 7, 11, 15 ... s after the loss
(``connect/retry``: ``period_init_ms`` 1000, ``period_increase_factor`` 2, ``period_max_ms``
4000; ``connect/timeout_ms`` and ``exit_on_failure`` only govern the first open), and the
client redeclares its subscriber: the first wrench came 0–3 s after the router was back
(worst case ~4 s + handshake).  Nothing in the product needs to change for this.

Also measured: while the router is gone, a query to the daemon from a client connected
to it directly gets the daemon's reply in 1 ms, but with Zenoh's default consolidation
the reply is only delivered when the query times out (the peer waits for its lost
router: eclipse-zenoh/zenoh#2454), so GatewayClient.query asks for no consolidation.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import zenoh

from conftest import Proc, assert_invalid_only_after_stalls, free_port, wait_for
from proprio.core.client import GatewayClient
from proprio.core.config import default_config_path, load_config
from proprio.core.zenoh_io import open_session
from proprio.estimator.quality import describe

pytestmark = pytest.mark.slow  # every test here runs the daemon, a benchmark or a simulation: seconds to minutes each

KEY_PREFIX = "proprio/grips6"
START_TIMEOUT_S = 30.0  # importing pinocchio and zenoh on a cold, shared 2-core machine
# the router stays closed until the daemon has cycled this much more: ~2 s at 1 kHz (the
# retry 3 s after the loss finds it back), then ~5 s (the one at 7 s, after the backoff doubled)
DOWN_CYCLES = (2000, 5000)
DOWN_TIMEOUT_S = 20.0
# retries at 0, 1, 3, 7, 11 ... s after the loss: the next one is at most 4 s after the
# router is back (+ its 0.5 s open, handshakes and redeclaration); margin for a loaded VM
RECONNECT_TIMEOUT_S = 15.0
AFTER_SAMPLES = 1000
STATUS_TIMEOUT_S = 5.0
WARMUP_MS = load_config(default_config_path()).estimator.warmup_ms  # the daemon runs the default config at 1 kHz


def seq_ok(seqs: np.ndarray) -> bool:
    """Strictly increasing, no hole like a lost connection's.  Publishing is CongestionControl.DROP:
    with two subscribers in this process on a loaded 2-core VM (load average 5 measured) a few
    percent are shed in runs of 1-8, which is not what this test is about."""
    gaps = np.diff(seqs)
    return bool(len(seqs) > 1 and np.all(gaps >= 1) and gaps.max() <= 200 and (gaps - 1).sum() <= 0.10 * len(seqs))


def test_router_gone_and_back_daemon_keeps_cycling_and_subscriber_resumes(spawn: Callable[..., Proc]) -> None:
    r_ep, d_ep = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    router: zenoh.Session | None = open_session("router", [r_ep], [])
    sub: GatewayClient | None = None
    direct: GatewayClient | None = None
    measured: list[dict[str, float]] = []
    try:
        gw = spawn("run", "--listen", d_ep, "--connect", r_ep, "--set", "gateway.status_period_s=0.2")
        sub = GatewayClient([r_ep], KEY_PREFIX, connect_timeout_s=START_TIMEOUT_S)
        direct = GatewayClient([d_ep], KEY_PREFIX, connect_timeout_s=START_TIMEOUT_S)
        wait_for(lambda: (w := sub.latest()) is not None and w.valid, START_TIMEOUT_S, "a valid wrench through the router", gw)
        wait_for(direct.status, 10.0, "the daemon's status on its own endpoint", gw)

        def status() -> dict[str, Any] | None:
            t0 = time.monotonic()
            st = direct.status(timeout_s=STATUS_TIMEOUT_S)
            # answered at once, not at the query's timeout (without the client's no-consolidation, 5.0 s)
            assert st is None or time.monotonic() - t0 < STATUS_TIMEOUT_S / 2, f"the status took {time.monotonic() - t0:.2f} s"
            return st

        for rnd, down_cycles in enumerate(DOWN_CYCLES):  # the second loss after a reconnection: the retry starts afresh
            assert sub.connected()
            # ---- the router goes away
            router.close()
            router = None
            t_close, t_close_ns = time.monotonic(), time.time_ns()
            wait_for(lambda: not sub.connected(), 5.0, "the subscriber to lose the router", gw, poll_s=0.01)
            last = sub.latest()
            assert last is not None
            sub.clear()
            direct.clear()
            # the daemon keeps its cycle and keeps publishing, with nobody downstream
            st0 = wait_for(lambda: (s := status()) is not None and s["time_ns"] > t_close_ns and s, 5.0, "a status taken after the router closed", gw)
            st1 = wait_for(
                lambda: (s := status()) is not None and s["cycles"] >= st0["cycles"] + down_cycles and s,
                DOWN_TIMEOUT_S,
                f"{down_cycles} more daemon cycles with the router gone",
                gw,
                poll_s=0.1,
            )
            down_published = st1["published"] - st0["published"]
            down_s = (st1["time_ns"] - st0["time_ns"]) * 1e-9
            assert down_published >= down_cycles, (st0["published"], st1["published"])
            assert st1["cycle_rate_hz"] > 500.0, f"the cycle slowed to {st1['cycle_rate_hz']:.0f} Hz with the router gone"
            assert not st1["bus"]["fault"] and st1["estimator"]["numeric_faults"] == 0, st1
            assert sub.wrench_count() == 0, "a wrench reached the subscriber with the router closed"
            assert not sub.connected()
            # a client straight on the daemon kept receiving throughout
            during = np.array([w.seq for _, w in direct.snapshot()[0]])
            assert len(during) >= 0.7 * down_published, f"the direct client got {len(during)} wrenches while {down_published} were published"
            assert seq_ok(during), np.unique(np.diff(during), return_counts=True)
            assert gw.p.poll() is None

            # ---- the router comes back on the same port
            t_open = time.monotonic()
            router = open_session("router", [r_ep], [])
            t_opened = time.monotonic()
            first = wait_for(sub.latest, RECONNECT_TIMEOUT_S, f"a wrench within {RECONNECT_TIMEOUT_S} s of the router reopening (round {rnd})", gw, poll_s=0.01)
            reconnect_s = time.monotonic() - t_open
            # both sides retry at most every 1 s (docs/deployment.md: 0.5 s measured); 5 s holds
            # on a loaded 2-core host where RECONNECT_TIMEOUT_S only bounds the wait
            assert reconnect_s < 5.0, f"wrenches resumed {reconnect_s:.2f} s after the router reopened (round {rnd})"
            assert sub.connected()
            wait_for(lambda: sub.wrench_count() >= AFTER_SAMPLES, 10.0, f"{AFTER_SAMPLES} wrenches after the reconnection", gw)
            wait_for(lambda: (w := sub.latest()) is not None and w.valid, 10.0, "a valid wrench after the reconnection", gw)
            after = [w for _, w in sub.snapshot()[0]]
            seqs = np.array([w.seq for w in after])

            # seq kept counting across the gap: every cycle published while nobody received
            assert first.seq - last.seq > down_published, f"seq {last.seq} -> {first.seq}, {down_published} published while the router was gone"
            assert seq_ok(seqs), f"seq after the reconnection: {np.unique(np.diff(seqs), return_counts=True)}"
            # the estimator never stopped: valid straight away, except samples flagged by a stall of this
            # shared VM (as in test_e2e: stale, then the restart's warm-up of at most warmup_ms; measured
            # under load, the stalls were as frequent without reconnections as with them).  How often the
            # host stalls is the host's: with a CPU hog beside it, the previous commit's embedded
            # simulator starved the sensor into 666 invalid of 1034; the floor on valid samples
            # still catches an estimator that does not recover.
            invalid = assert_invalid_only_after_stalls(after, WARMUP_MS)
            assert len(invalid) <= 0.75 * len(after), (
                f"{len(invalid)} of {len(after)} invalid after the reconnection: {[describe(w.flags) for w in invalid[:5]]}"
            )
            assert sub.malformed == 0
            assert gw.p.poll() is None
            measured.append(
                {
                    "round": rnd,
                    "closed_s": t_open - t_close,
                    "router_open_s": t_opened - t_open,
                    "reconnect_s": reconnect_s,
                    "seq_jump": first.seq - last.seq,
                    "down_published": down_published,
                    "down_rate_hz": down_published / down_s,
                }
            )
        print("router gone and back:", measured)
    finally:
        if sub is not None:
            sub.close()
        if direct is not None:
            direct.close()
        if router is not None:
            router.close()

    rc, stop_s, out = gw.stop(signal.SIGTERM, timeout_s=10.0)
    assert rc == 0, out
    assert "Traceback" not in out, out
    assert "stopped" in out
