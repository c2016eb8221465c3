"""An example haptic master client for the command path (docs/command-path.md).

It connects to the gateway at explicit endpoints (client mode, scouting off) with its own
Zenoh config file for credentials (``--zenoh-config``), subscribes to the wrench, and
publishes pose commands (``P/command``, the command wire format) from a scripted master
motion: from where the slave is, to above the table of the config, down into it by
``--depth-m`` (the slave's controller then pushes ≈ Kp·depth), a sustained press, and
back up.  It prints the force the operator would feel (the gateway's wrench through the
mapping's ``force_scale`` and rotation) and, at the end, one JSON line with the phases
(wall-clock times, slave targets), what it sent and what the gateway counted.

    python examples/haptic_master.py --connect tcp/127.0.0.1:7447 \\
        --zenoh-config configs/zenoh/haptic-client.json5 --duration 10

The gateway must run with ``gateway.command.enabled: true`` (which needs authentication).
Exit codes: 0 done, 1 gateway not reachable or its command path off, 2 bad arguments/config.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from typing import Any

import numpy as np

from proprio.core.client import GatewayClient
from proprio.core.config import default_config_path, load_config
from proprio.core.errors import ConfigError
from proprio.core.wire import CMD_POSE, CommandEncoder
from proprio.core.zenoh_io import Keys, NotReachable
from proprio.gateway.command import mapping_from_config


def min_jerk(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    """Minimum-jerk interpolation from a to b, s in [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return a + (b - a) * (10 * s**3 - 15 * s**4 + 6 * s**5)


class Script:
    """Slave-space waypoints (m, world), timed; the master positions are their inverse mapping.

    Phases: approach (start → above the table), hover, press down, push (held below the
    table surface), lift (back above), hover until the end."""

    def __init__(self, start_m: np.ndarray, above_m: np.ndarray, press_m: np.ndarray, max_speed_m_s: float) -> None:
        def dur(a: np.ndarray, b: np.ndarray, floor_s: float) -> float:
            return max(floor_s, 1.875 * float(np.linalg.norm(b - a)) / (0.8 * max_speed_m_s))  # min-jerk peak = 1.875·d/T

        self.phases: list[tuple[str, float, np.ndarray, np.ndarray]] = [
            ("approach", dur(start_m, above_m, 1.0), start_m, above_m),
            ("hover", 0.7, above_m, above_m),
            ("press", dur(above_m, press_m, 1.2), above_m, press_m),
            ("push", 2.0, press_m, press_m),
            ("lift", dur(press_m, above_m, 1.2), press_m, above_m),
            ("hover_end", float("inf"), above_m, above_m),
        ]

    def at(self, t_s: float) -> tuple[str, np.ndarray]:
        t0 = 0.0
        for name, d, a, b in self.phases:
            if t_s < t0 + d:
                return name, min_jerk(a, b, (t_s - t0) / d if np.isfinite(d) else 1.0)
            t0 += d
        return self.phases[-1][0], self.phases[-1][3]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(default_config_path()), help="the installation YAML (mapping, table, key prefix)")
    ap.add_argument("--connect", action="append", default=None, help="gateway endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    ap.add_argument("--zenoh-config", default=None, help="this client's own Zenoh config file (its credentials)")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds of commanded motion")
    ap.add_argument("--rate-hz", type=float, default=500.0, help="command rate")
    ap.add_argument("--depth-m", type=float, default=0.02, help="how far below the table surface the master asks the slave to go")
    ap.add_argument("--hover-m", type=float, default=0.07, help="height above the table of the hover point")
    ap.add_argument("--print-hz", type=float, default=4.0, help="felt-force lines per second (0: none)")
    ap.add_argument("--timeout", type=float, default=15.0, help="seconds to wait for the gateway")
    ap.add_argument("--json", action="store_true", help="end with one JSON line (phases, counts, forces)")
    a = ap.parse_args(argv)
    try:
        cfg = load_config(a.config)
    except ConfigError as e:
        print(f"haptic_master: {e}", file=sys.stderr)
        return 2
    if a.duration <= 0 or a.rate_hz <= 0:
        print("haptic_master: --duration and --rate-hz must be positive", file=sys.stderr)
        return 2
    cmd_cfg = cfg.gateway.command
    if cmd_cfg.mode != "pose":
        print("haptic_master: this example sends poses: the gateway's gateway.command.mode must be 'pose'", file=sys.stderr)
        return 2
    connect = a.connect or list(cfg.gateway.zenoh.listen)
    keys = Keys(cfg.gateway.zenoh.key_prefix)
    mapping = mapping_from_config(cfg)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        client = GatewayClient(connect, keys.prefix, connect_timeout_s=a.timeout, zenoh_config=a.zenoh_config, history=2000, joints=True)
    except NotReachable as e:
        print(f"haptic_master: {e}", file=sys.stderr)
        return 1
    except ConfigError as e:
        print(f"haptic_master: {e}", file=sys.stderr)
        return 2
    try:
        return _run(a, cfg, client, keys, mapping, stop)
    finally:
        client.close()


def _run(a: argparse.Namespace, cfg: Any, client: GatewayClient, keys: Keys, mapping: Any, stop: threading.Event) -> int:
    import zenoh

    from proprio.core.build import build_plant_robot

    robot = build_plant_robot(cfg)
    data = robot.new_data()
    deadline = time.monotonic() + a.timeout
    st: dict[str, Any] | None = None
    while time.monotonic() < deadline and not stop.is_set() and st is None:
        st = client.status(timeout_s=1.0)
    if st is None:
        print("haptic_master: no status from the gateway (not running, or its access control denies this user)", file=sys.stderr)
        return 1
    if not st.get("command", {}).get("enabled"):
        print("haptic_master: the gateway's command path is off (gateway.command.enabled: false)", file=sys.stderr)
        return 1
    # where the slave is now: its joint state (P/joint_state, at the cycle rate) through forward kinematics
    js = None
    while time.monotonic() < deadline and not stop.is_set():
        states = client.joint_states
        js = states[-1] if states else None
        if js is not None and js.flags & 1:
            break
        time.sleep(0.01)
    if js is None or not js.flags & 1:
        print("haptic_master: no valid joint state from the gateway to engage from", file=sys.stderr)
        return 1
    wall = cfg.simulator.wall
    n = np.array(wall.normal, dtype=float)
    n /= np.linalg.norm(n)
    off = mapping.offset_m
    on_table = off - float((off - np.array(wall.point_m)) @ n) * n  # the mapping's centre, projected on the table
    above, press = on_table + a.hover_m * n, on_table - a.depth_m * n
    robot.forward_kinematics(data, client.joint_states[-1].arrays[0])
    start = data.oMf[robot.tip_frame_id].translation.copy()
    script = Script(start, above, press, cfg.gateway.command.limits.max_speed_m_s)
    pub = client.session.declare_publisher(
        keys.sub(cfg.gateway.command.key), congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME, express=True
    )
    enc = CommandEncoder(CMD_POSE)
    period_ns = int(1e9 / a.rate_hz)
    t0_ns = time.monotonic_ns()
    wall0_ns = time.time_ns()
    next_ns = t0_ns
    print_every = int(a.rate_hz / a.print_hz) if a.print_hz > 0 else 0
    phase_log: list[dict[str, Any]] = []
    felt: dict[str, list[list[float]]] = {}
    sent = 0
    k = 0
    print(
        f"haptic_master: engaging from slave tip {np.round(start, 3).tolist()} m; table at {np.round(on_table, 3).tolist()} m; {a.rate_hz:g} Hz for {a.duration:g} s"
    )
    try:
        while not stop.is_set():
            now_ns = time.monotonic_ns()
            t_s = (now_ns - t0_ns) * 1e-9
            if t_s >= a.duration:
                break
            phase, x_slave = script.at(t_s)
            x_master = mapping.master_position_m(x_slave)
            w_ns = time.time_ns()
            pub.put(enc.pack(x_master, w_ns, w_ns))
            sent += 1
            if not phase_log or phase_log[-1]["phase"] != phase:
                if phase_log:
                    phase_log[-1]["end_ns"] = w_ns
                phase_log.append(
                    {"phase": phase, "start_ns": w_ns, "end_ns": None, "slave_target_m": script.phases[[p[0] for p in script.phases].index(phase)][3].tolist()}
                )
            w = client.latest()
            if w is not None and w.valid:
                felt.setdefault(phase, []).append(mapping.master_force_n(np.array(w.force_n)).tolist())
            if print_every and k % print_every == 0:
                f_txt = (
                    "no valid wrench"
                    if w is None or not w.valid
                    else "felt F = [" + " ".join(f"{v:+6.2f}" for v in mapping.master_force_n(np.array(w.force_n))) + "] N"
                )
                print(f"t={t_s:5.2f} s  {phase:9s} master x = [" + " ".join(f"{v * 1e3:+6.1f}" for v in x_master) + f"] mm  {f_txt}", flush=True)
            k += 1
            next_ns += period_ns
            sleep_ns = next_ns - time.monotonic_ns()
            if sleep_ns > 0:
                time.sleep(sleep_ns * 1e-9)
            else:
                next_ns = time.monotonic_ns()  # behind: do not burst
    finally:
        pub.undeclare()
    if phase_log:
        phase_log[-1]["end_ns"] = time.time_ns()
    st_end = client.status(timeout_s=2.0) or {}
    c = st_end.get("command", {})
    push = np.array(felt.get("push", [])[len(felt.get("push", [])) // 2 :])
    mean_push = push.mean(axis=0).tolist() if len(push) else None
    print(
        f"haptic_master: sent {sent} commands; gateway accepted {c.get('accepted')} rejected {c.get('rejected_total')} ({ {k: v for k, v in (c.get('rejected') or {}).items() if v} }); felt while pushing {np.round(mean_push, 2).tolist() if mean_push else None} N"
    )
    if a.json:
        print(
            json.dumps(
                {
                    "sent": sent,
                    "start_wall_ns": wall0_ns,
                    "phases": phase_log,
                    "felt_push_mean_n": mean_push,
                    "force_scale": mapping.force_scale,
                    "command_status": c,
                }
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
