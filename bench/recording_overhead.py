"""Measure what recording costs the daemon's cycle: the same daemon with and without
``--record``, in the same invocation, alternating, on the embedded default (simulated
arm on the virtual bus, Zenoh on a free loopback port).

Per run: overrun % of cycles, cycle lateness p50/p99 (µs), frames decoded per
second, and for the recorded runs what the recorder wrote and dropped.  Prints a
table and writes JSON.

    python -m proprio.bench.recording_overhead --seconds 10 --repeats 2 --json overhead.json
"""

from __future__ import annotations

import argparse
import json
import platform
import socket
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from proprio.core.config import default_config_path, load_config
from proprio.gateway.daemon import Gateway


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def one_run(seconds: float, record_dir: str | None, overrides: dict[str, Any]) -> dict[str, Any]:
    cfg = load_config(default_config_path(), overrides)
    gw = Gateway(cfg, listen=[f"tcp/127.0.0.1:{free_port()}"], record_dir=record_dir, status_sink=lambda line: None)
    gw.start()
    try:
        warm = int(cfg.gateway.rate_hz * 2.0)  # imports, first chunk, estimator warm-up
        gw.run(max_cycles=warm)
        o0, d0, c0 = gw.stats.overruns, gw.ingest.counters.frames_decoded, gw.stats.cycles
        gw.stats.reset_lateness()
        t0 = time.monotonic()
        gw.run(max_cycles=warm + int(cfg.gateway.rate_hz * seconds))
        wall = time.monotonic() - t0
        cycles = gw.stats.cycles - c0
        p50, p99 = gw.stats.lateness_percentiles()
        out: dict[str, Any] = {
            "recording": record_dir is not None,
            "cycles": cycles,
            "overrun_pct": 100.0 * (gw.stats.overruns - o0) / max(1, cycles),
            "lateness_p50_us": p50,
            "lateness_p99_us": p99,
            "frames_decoded_per_s": (gw.ingest.counters.frames_decoded - d0) / wall,
        }
    finally:
        gw.close()
    if gw.recorder is not None:
        st = gw.recorder.stats()
        out.update({"written": st["written"], "dropped": st["dropped"], "mb": st["bytes"] / 1e6, "mb_per_min": st["bytes"] / 1e6 / (wall + 2.0) * 60.0})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override (YAML value)")
    args = ap.parse_args()
    import yaml

    overrides = {k: yaml.safe_load(v) for k, _, v in (s.partition("=") for s in args.set)}
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="proprio-overhead-") as tmp:
        for i in range(args.repeats):
            for rec in (False, True):
                r = one_run(args.seconds, str(Path(tmp) / f"run{i}") if rec else None, overrides)
                runs.append(r)
                print(
                    f"{'recording' if rec else 'baseline '}  overruns {r['overrun_pct']:5.2f} %  lateness p50 {r['lateness_p50_us']:6.1f} µs  p99 {r['lateness_p99_us']:7.1f} µs  frames {r['frames_decoded_per_s']:6.0f}/s"
                    + (f"  written {r['written']}  dropped {r['dropped']}  {r['mb_per_min']:.1f} MB/min" if rec else ""),
                    flush=True,
                )

    def agg(rec: bool, key: str) -> float:
        return float(np.median([r[key] for r in runs if r["recording"] == rec]))

    summary = {
        "machine": f"{platform.machine()} {platform.processor() or ''} {platform.python_version()}".strip(),
        "seconds_per_run": args.seconds,
        "runs": runs,
        "baseline": {k: agg(False, k) for k in ("overrun_pct", "lateness_p50_us", "lateness_p99_us", "frames_decoded_per_s")},
        "recording": {k: agg(True, k) for k in ("overrun_pct", "lateness_p50_us", "lateness_p99_us", "frames_decoded_per_s", "dropped", "mb_per_min")},
    }
    summary["lateness_p99_ratio"] = summary["recording"]["lateness_p99_us"] / max(summary["baseline"]["lateness_p99_us"], 1e-9)
    print(
        f"median: baseline overruns {summary['baseline']['overrun_pct']:.2f} %, p99 {summary['baseline']['lateness_p99_us']:.0f} µs; recording overruns {summary['recording']['overrun_pct']:.2f} %, p99 {summary['recording']['lateness_p99_us']:.0f} µs (×{summary['lateness_p99_ratio']:.2f}), {summary['recording']['mb_per_min']:.1f} MB/min"
    )
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
