"""``proprio watch``: a live terminal view of the tip wrench, its validity, rates and fault counters.

The per-cycle topics are taken at a dashboard's rate by default (``rate_hz``,
:data:`proprio.core.client.DASHBOARD_RATE_HZ`; ``--rate-hz 0``: every sample): the
client drops the rest in its subscriber callbacks before decoding them, so watching a
1 kHz gateway costs tens of decodes a second, not a thousand.  The gateway's true
cycle rate comes from its status, never from the decimated count.
"""

from __future__ import annotations

import bisect
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from proprio.core.client import DASHBOARD_RATE_HZ, GatewayClient
from proprio.core.zenoh_io import NotReachable
from proprio.estimator.quality import describe

SPARK = "▁▂▃▄▅▆▇█"
HISTORY_S = 2.0  # the sparklines' span (s)
HISTORY_POINTS = 40  # the sparklines' width (characters)
FULL_RATE_HZ = 1000.0  # what --rate-hz 0 is assumed to deliver, for the history's length (a 1 kHz gateway)

T = TypeVar("T")


def sparkline(values: list[float], width: int = 40) -> str:
    if not values:
        return ""
    vals = values[-width:]
    lo, hi = min(vals), max(vals)
    span = hi - lo or 1.0
    return "".join(SPARK[int((v - lo) / span * (len(SPARK) - 1))] for v in vals)


def recent(samples: Sequence[T], rate_hz: float) -> list[T]:
    """The last :data:`HISTORY_S` seconds of ``samples`` received at ``rate_hz`` (Hz; 0: every
    sample, taken as :data:`FULL_RATE_HZ`), thinned to at most about :data:`HISTORY_POINTS`."""
    n = max(1, round(HISTORY_S * (rate_hz or FULL_RATE_HZ)))
    step = max(1, math.ceil(n / HISTORY_POINTS))
    return list(samples[-n::step])


def joint_table(client: GatewayClient, names: Sequence[str]) -> Table | None:
    """Per-joint estimated external torque τ̂ext (N·m, with history), measured torque τm (N·m) and position q (rad)."""
    tau_hist, js_hist = client.joints_snapshot()
    taus = recent(tau_hist, client.rate_hz)
    latest_tau = tau_hist[-1] if tau_hist else None
    js = js_hist[-1] if js_hist else None
    if latest_tau is None and js is None:
        return None
    t = Table(title="joints", expand=False)
    for col, just in (("joint", "left"), ("τ̂ext N·m", "right"), ("τ̂ext history (2 s)", "left"), ("τm N·m", "right"), ("q rad", "right")):
        t.add_column(col, justify=just)  # type: ignore[arg-type]
    n = len(latest_tau.arrays[0]) if latest_tau is not None else len(js.arrays[0])  # type: ignore[union-attr]
    for i in range(n):
        name = names[i] if i < len(names) else f"joint {i}"
        tau = f"{latest_tau.arrays[0][i]:8.2f}" if latest_tau is not None else "-"
        hist = sparkline([float(s.arrays[0][i]) for s in taus], width=40) if taus else ""
        tau_m = f"{js.arrays[2][i]:9.1f}" if js is not None else "-"
        q = f"{js.arrays[0][i]:7.3f}" if js is not None else "-"
        t.add_row(name, tau, hist, tau_m, q)
    return t


def render(client: GatewayClient, status: dict[str, Any] | None, names: Sequence[str] = ()) -> Group:
    """One frame of the view: the latest wrench (N, N·m) with its history, the receive rate, and
    the gateway's status (``status``: its JSON, None before the first answer)."""
    wrenches, _ = client.snapshot()
    w = wrenches[-1][1] if wrenches else None
    t = Table(title="proprio: tip wrench (environment on tool, world axes)", expand=False)
    t.add_column("axis")
    t.add_column("value", justify="right")
    t.add_column("±2σ", justify="right")
    t.add_column("history (last 2 s, decimated)")
    hist = [s for _, s in recent(wrenches, client.rate_hz)]
    if w is None:
        t.add_row("-", "no data yet", "", "")
    else:
        std = (w.force_std_n + w.torque_std_nm) if w.force_std_n is not None and w.torque_std_nm is not None else None
        for i, (name, unit) in enumerate([("fx", "N"), ("fy", "N"), ("fz", "N"), ("tx", "N·m"), ("ty", "N·m"), ("tz", "N·m")]):
            val = (w.force_n + w.torque_nm)[i]
            band = "-" if std is None or not math.isfinite(std[i]) else f"{2.0 * std[i]:8.2f}"
            t.add_row(name, f"{val:9.2f} {unit}", band, sparkline([(h.force_n + h.torque_nm)[i] for h in hist]))
    lines = []
    if w is not None:
        ok = w.valid
        lines.append(
            Text(
                f"{'VALID' if ok else 'INVALID'}  flags: {', '.join(describe(w.flags)) or '-'}  seq {w.seq}  cond {w.condition:.1f}  age {w.data_age_ms:.2f} ms",
                style="bold green" if ok else "bold red",
            )
        )
        window = wrenches[bisect.bisect_left(wrenches, wrenches[-1][0] - HISTORY_S * 1e9, key=lambda x: x[0]) :]  # the last 2 s received
        if len(window) > 10:
            (t0, s0), (t1, s1) = window[0], window[-1]
            dt_s = max((t1 - t0) * 1e-9, 1e-9)
            rate = (len(window) - 1) / dt_s
            decimated = f" (decimated to <= {client.rate_hz:g} Hz by --rate-hz; 0 = every sample)" if client.rate_hz > 0 else ""
            lines.append(Text(f"receive rate {rate:7.1f} Hz{decimated}   seq span {s1.seq - s0.seq}: published {(s1.seq - s0.seq) / dt_s:.1f} Hz"))
    if status:
        fr = status.get("frames", {})
        lines.append(
            Text(
                f"gateway: cycle {status.get('cycle_rate_hz', 0):.1f} Hz, overruns {status.get('overruns', 0)}, lateness p99 {status.get('lateness_us', {}).get('p99', 0):.0f} µs, deadline → put p99 {status.get('deadline_to_put_us', {}).get('p99', 0):.0f} µs"
            )
        )
        lines.append(
            Text(
                f"frames: decoded {fr.get('frames_decoded', 0)}, dropped {fr.get('dropped', 0)} (unknown id {fr.get('unknown_id', 0)}, wrong length {fr.get('wrong_length', 0)}, "
                f"duplicate {fr.get('duplicate', 0)}, error {fr.get('error_frames', 0)}), lost {fr.get('frames_lost', 0)}, bus errors {fr.get('bus_errors', 0)}"
            )
        )
        sm = status.get("samples")
        if sm:
            reasons = ", ".join(f"{k} {n}" for k, n in sm.get("invalid_by_reason", {}).items() if n)
            share = 100.0 * sm.get("invalid", 0) / max(sm.get("samples", 0), 1)
            lines.append(
                Text(
                    f"samples: {sm.get('invalid', 0)} of {sm.get('samples', 0)} invalid ({share:.2f} %{': ' + reasons if reasons else ''}), "
                    f"{sm.get('invalid_episodes', 0)} episodes, {sm.get('stale_episodes', 0)} stale, {sm.get('estimator_restarts', 0)} estimator restarts",
                    style="yellow" if sm.get("invalid_episodes", 0) > 1 else "",
                )
            )
        if status.get("faulty_joints"):
            lines.append(Text(f"faulty joints: {', '.join(status['faulty_joints'])}", style="red"))
        rec = status.get("recorder")
        if rec:
            style = "red" if rec.get("error") or rec.get("dropped") else ""
            lines.append(
                Text(
                    f"recording: {rec.get('file')}, {rec.get('written', 0)} messages, {rec.get('dropped', 0)} dropped, {rec.get('bytes', 0) / 1e6:.1f} MB{', error: ' + rec['error'] if rec.get('error') else ''}",
                    style=style,
                )
            )
    jt = joint_table(client, names)
    return Group(t, *([jt] if jt is not None else []), *lines)


def watch(
    connect: list[str],
    key_prefix: str,
    once: bool = False,
    timeout_s: float = 5.0,
    zenoh_config: str | Path | None = None,
    rate_hz: float = DASHBOARD_RATE_HZ,
) -> int:
    """``proprio watch``: the live view until Ctrl-C (or one snapshot with ``once``); the exit code.

    :param timeout_s: with ``once``, how long (s) to wait for the gateway and a wrench (exit 1 after).
    :param rate_hz: take the per-cycle topics at most this often (Hz); 0: every sample.
    """
    console = Console()
    if not once:
        console.print(f"proprio watch: connecting to the gateway at {connect} (Ctrl-C to stop)")
    try:
        client = GatewayClient(
            connect, key_prefix, joints=True, tau=True, connect_timeout_s=timeout_s if once else None, zenoh_config=zenoh_config, rate_hz=rate_hz
        )
    except NotReachable:
        console.print(f"no wrench: no gateway reachable at {connect} within {timeout_s:.0f} s (or it refused this client's credentials: --zenoh-config)")
        return 1
    except KeyboardInterrupt:
        return 0
    with client:
        remote = client.config(min(timeout_s, 2.0))
        names: list[str] = [j["name"] for j in remote.get("joints", [])] if remote else []
        if once:
            w = client.wait_for_wrench(timeout_s)
            if w is None:
                console.print(f"no wrench received on {client.keys.wrench} within {timeout_s:.0f} s (is the gateway running and reachable at {connect}?)")
                return 1
            time.sleep(max(0.3, 15.0 / rate_hz) if rate_hz > 0 else 0.3)  # enough samples (> 10) for the receive rate
            console.print(render(client, client.status(timeout_s), names))
            return 0
        status: dict[str, Any] | None = None
        last_q = 0.0
        with Live(render(client, status, names), console=console, refresh_per_second=10) as live:
            try:
                while True:
                    time.sleep(0.1)
                    if time.monotonic() - last_q > 1.0:
                        status = client.status(0.5)
                        last_q = time.monotonic()
                    live.update(render(client, status, names))
            except KeyboardInterrupt:
                pass
    return 0
