"""Measure the latency of the two wirings: estimator in the daemon vs `proprio estimate`.

Starts `proprio run` (embedded simulator) on a free loopback port, once with the
in-process estimator and once with `--estimator-process` plus `proprio estimate`,
and records for every wrench the client receives: receive time minus sample time
(the virtual bus's receive timestamp of the newest joint frame used), i.e. the
latency from CAN frame to the haptic client.  Both runs happen in the same
invocation on the same machine, so they are comparable.

    python -m proprio.bench.wiring_latency --seconds 10 --json latency.json
"""

from __future__ import annotations

import argparse
import json
import platform
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from proprio.bench.perf import stop_process
from proprio.core.client import GatewayClient

KEY_PREFIX = "proprio/grips6"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def spawn(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "proprio.cli", *args], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, text=True)


def stop(p: subprocess.Popen[str]) -> None:
    stop_process(p)


def measure(split: bool, seconds: float) -> dict[str, float]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    procs = [spawn("run", "--listen", ep, *(["--estimator-process"] if split else []))]
    try:
        if split:
            procs.append(spawn("estimate", "--connect", ep))
        with GatewayClient([ep], KEY_PREFIX, connect_timeout_s=30.0) as c:
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and not ((w := c.latest()) is not None and w.valid):
                time.sleep(0.1)
            time.sleep(1.0)  # past warm-up
            c.clear()
            time.sleep(seconds)
            wrenches, _ = c.snapshot()
    finally:
        for p in reversed(procs):
            stop(p)
    lat_us = np.array([(rx - s.sample_time_ns) * 1e-3 for rx, s in wrenches if s.valid])
    pub_us = np.array([(s.publish_time_ns - s.sample_time_ns) * 1e-3 for _, s in wrenches if s.valid])
    if len(lat_us) == 0:
        raise SystemExit(f"no valid wrench received ({'split' if split else 'in-process'})")
    p50, p99 = np.percentile(lat_us, [50, 99])
    return {
        "samples": int(len(lat_us)),
        "rate_hz": len(wrenches) / seconds,
        "frame_to_client_p50_us": float(p50),
        "frame_to_client_p99_us": float(p99),
        "frame_to_client_max_us": float(lat_us.max()),
        "frame_to_publish_p50_us": float(np.percentile(pub_us, 50)),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    res = {"machine": {"platform": platform.platform(), "cpus": __import__("os").cpu_count(), "python": platform.python_version()}}
    res["in_process"] = measure(False, args.seconds)
    res["split"] = measure(True, args.seconds)
    print(f"{'wiring':<12} {'samples':>8} {'rate Hz':>8} {'p50 µs':>8} {'p99 µs':>8} {'max µs':>9} {'to publish p50 µs':>18}")
    for k in ("in_process", "split"):
        r = res[k]
        print(
            f"{k:<12} {r['samples']:>8d} {r['rate_hz']:>8.1f} {r['frame_to_client_p50_us']:>8.0f} {r['frame_to_client_p99_us']:>8.0f} {r['frame_to_client_max_us']:>9.0f} {r['frame_to_publish_p50_us']:>18.0f}"
        )
    res["split_minus_in_process_p50_us"] = res["split"]["frame_to_client_p50_us"] - res["in_process"]["frame_to_client_p50_us"]
    print(f"split adds {res['split_minus_in_process_p50_us']:.0f} µs at p50")
    if args.json:
        args.json.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
