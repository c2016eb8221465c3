"""Overruns of the daemon alone on a core, next to a bare loop placed the same, with the
hypervisor's steal time on that core in each run: whether what overruns there is ours.

The daemon as deployed (``bench.perf.deployed_latency``: fed by the sensor process, the
default free-running grid) with ``gateway.cpu_affinity`` on the last CPU and its cycle at
SCHED_FIFO, the sensor and the subscriber on the other CPUs; then the bare loop
(``bench.perf.bare_loop``) on that CPU at the same priority, the same sensor process beside it; alternating, ``--pairs`` times.
The daemon's counts are those of its measured window (start-up and the subscriber's
connection left out; ``overruns_since_start`` beside them).
A vCPU's steal time is the time the hypervisor ran something else while it had work: a
stall no placement inside the VM can avoid.  Prints a table and writes JSON.

    python -m proprio.bench.own_core_overruns --seconds 20 --pairs 3 --json docs/own_core.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from proprio.bench.perf import OWN_CORE_PRIORITY, bare_loop, deployed_latency, machine, own_core
from proprio.core.config import default_config_path, load_config


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="each daemon run (the bare loop runs the same)")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--rate", type=float, default=1000.0, help="the cycle's rate (Hz)")
    ap.add_argument("--priority", type=int, default=OWN_CORE_PRIORITY, help="SCHED_FIFO priority of the cycle and of the bare loop")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    core = own_core()
    if core is None:
        print("own_core_overruns: needs two CPUs (one for the daemon, one for the rest)", file=sys.stderr)
        return 2
    config = default_config_path()
    cfg = load_config(config)
    quiet = lambda line: None  # noqa: E731
    pairs: list[dict[str, Any]] = []
    for _ in range(a.pairs):
        d = deployed_latency(config, cfg, a.seconds, quiet, phase_lock=False, rate_hz=a.rate, own_core=core, realtime=a.priority)
        b = bare_loop(a.seconds, a.rate, cfg.gateway.spin_us, cfg.gateway.timer_slack_us, quiet, own_core=core, realtime=a.priority, sensor_config=config)
        pairs.append(
            {
                "daemon": {
                    "overrun_pct": d["overrun_pct"],
                    "overruns": d["overruns"],
                    "cycles": d["cycles"],
                    "lateness_us": d["lateness_us"],
                    "work_us_max": d["work_us_max"],
                    "overruns_since_start": d["overruns_since_start"],
                    "lateness_window_only": d["lateness_window_only"],
                    "steal_ms": d["steal_ms"],
                    "realtime": d["realtime"],
                    "placement": d["placement"],
                    "exit_code": d["exit_code"],
                },
                "bare_loop": {
                    "overrun_pct": b["overrun_pct"],
                    "overruns": b["overruns"],
                    "cycles": b["cycles"],
                    "lateness_us": b["lateness_us"],
                    "steal_ms": b["steal_ms"],
                    "realtime_priority": b["realtime_priority"],
                    "realtime_error": b["realtime_error"],
                },
            }
        )
    key = str(core)
    print(
        f"the daemon alone on CPU {core} at {a.rate:g} Hz (its cycle SCHED_FIFO {a.priority}), {a.seconds:g} s runs, alternating with a bare loop placed the same, the sensor process beside it:"
    )
    print("| pair | daemon: overruns | steal on CPU %s (ms) | bare loop: overruns | steal on CPU %s (ms) |" % (key, key))
    print("|---|---|---|---|---|")
    for i, x in enumerate(pairs, 1):
        d, b = x["daemon"], x["bare_loop"]
        print(
            f"| {i} | {d['overrun_pct']:.3f} % ({d['overruns']} of {d['cycles']}) | {d['steal_ms'].get(key, float('nan')):.0f} | {b['overrun_pct']:.3f} % ({b['overruns']} of {b['cycles']}) | {b['steal_ms'].get(key, float('nan')):.0f} |"
        )
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(
            json.dumps(
                {
                    "machine": machine(),
                    "measured_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                    "rate_hz": a.rate,
                    "seconds": a.seconds,
                    "own_core": core,
                    "priority": a.priority,
                    "pairs": pairs,
                },
                indent=2,
                default=float,
            )
        )
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
