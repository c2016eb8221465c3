"""``proprio watch``: a live terminal view of the tip wrench, its validity, rates and fault counters."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Sequence

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from estimator.quality import describe
from gateway.client import GatewayClient
from gateway.zenoh_io import NotReachable

SPARK = "▁▂▃▄▅▆▇█"


def sparkline(values: list[float], width: int = 40) -> str:
    if not values:
        return ""
    vals = values[-width:]
    lo, hi = min(vals), max(vals)
    span = hi - lo or 1.0
    return "".join(SPARK[int((v - lo) / span * (len(SPARK) - 1))] for v in vals)


def joint_table(client: GatewayClient, names: Sequence[str]) -> Table | None:
    """Per-joint estimated external torque τ̂ext (with history), measured torque τm and position q."""
    tau_hist, js_hist = client.joints_snapshot()
    taus = tau_hist[-2000::50]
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
    wrenches, _ = client.snapshot()
    w = wrenches[-1][1] if wrenches else None
    t = Table(title="proprio: tip wrench (environment on tool, world axes)", expand=False)
    t.add_column("axis")
    t.add_column("value", justify="right")
    t.add_column("history (last 2 s, decimated)")
    hist = [s for _, s in wrenches[-2000::50]]
    if w is None:
        t.add_row("-", "no data yet", "")
    else:
        for i, (name, unit) in enumerate([("fx", "N"), ("fy", "N"), ("fz", "N"), ("tx", "N·m"), ("ty", "N·m"), ("tz", "N·m")]):
            val = (w.force_n + w.torque_nm)[i]
            t.add_row(name, f"{val:9.2f} {unit}", sparkline([(h.force_n + h.torque_nm)[i] for h in hist]))
    lines = []
    if w is not None:
        ok = w.valid
        lines.append(Text(f"{'VALID' if ok else 'INVALID'}  flags: {', '.join(describe(w.flags)) or '-'}  seq {w.seq}  cond {w.condition:.1f}  age {w.data_age_ms:.2f} ms", style="bold green" if ok else "bold red"))
        if len(wrenches) > 10:
            (t0, s0), (t1, s1) = wrenches[-min(len(wrenches), 1000)], wrenches[-1]
            rate = (len(wrenches[-1000:]) - 1) / max((t1 - t0) * 1e-9, 1e-9)
            lines.append(Text(f"receive rate {rate:7.1f} Hz   seq span {s1.seq - s0.seq}"))
    if status:
        fr = status.get("frames", {})
        lines.append(Text(f"gateway: cycle {status.get('cycle_rate_hz', 0):.1f} Hz, overruns {status.get('overruns', 0)}, lateness p99 {status.get('lateness_us', {}).get('p99', 0):.0f} µs"))
        lines.append(Text(
            f"frames: decoded {fr.get('frames_decoded', 0)}, dropped {fr.get('dropped', 0)} (unknown id {fr.get('unknown_id', 0)}, wrong length {fr.get('wrong_length', 0)}, "
            f"duplicate {fr.get('duplicate', 0)}, error {fr.get('error_frames', 0)}), lost {fr.get('frames_lost', 0)}, bus errors {fr.get('bus_errors', 0)}"
        ))
        if status.get("faulty_joints"):
            lines.append(Text(f"faulty joints: {', '.join(status['faulty_joints'])}", style="red"))
        rec = status.get("recorder")
        if rec:
            style = "red" if rec.get("error") or rec.get("dropped") else ""
            lines.append(Text(f"recording: {rec.get('file')}, {rec.get('written', 0)} messages, {rec.get('dropped', 0)} dropped, {rec.get('bytes', 0) / 1e6:.1f} MB{', error: ' + rec['error'] if rec.get('error') else ''}", style=style))
    jt = joint_table(client, names)
    return Group(t, *([jt] if jt is not None else []), *lines)


def watch(connect: list[str], key_prefix: str, once: bool = False, timeout_s: float = 5.0, zenoh_config: str | Path | None = None) -> int:
    console = Console()
    if not once:
        console.print(f"proprio watch: connecting to the gateway at {connect} (Ctrl-C to stop)")
    try:
        client = GatewayClient(connect, key_prefix, joints=True, tau=True, connect_timeout_s=timeout_s if once else None, zenoh_config=zenoh_config)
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
            time.sleep(0.3)  # a few hundred samples for the rate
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
