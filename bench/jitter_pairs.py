"""Sets of the benchmark's jitter pairs, each set's median: whether the shared jitter row holds.

The daemon as deployed at 1 kHz (``bench.perf.deployed_latency``: fed by the sensor process,
free-running, normal scheduling, every process free to use every CPU) against the bare loop
beside the same sensor process (``bench.perf.bare_loop``), in alternating pairs
(``bench.perf.jitter_pairs``: which side runs first swaps from pair to pair; the daemon's
figures a window's after its start-up).  ``proprio bench perf`` runs one set of five; this
runs ``--sets`` of them back to back, for the spread one set hides.  Prints a table per set,
writes JSON.

    python -m proprio.bench.jitter_pairs --sets 2 --json docs/jitter_pairs.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from proprio.bench.perf import JITTER_PAIR_S, JITTER_PAIRS, jitter_pair_row, jitter_pairs, machine, median_by, ratio_p99
from proprio.core.config import default_config_path, load_config


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=int, default=2)
    ap.add_argument("--pairs", type=int, default=JITTER_PAIRS, help="pairs per set")
    ap.add_argument(
        "--seconds",
        type=float,
        default=JITTER_PAIR_S,
        help="each side of a pair (≥ 8.2 s keeps the daemon's 8192-cycle lateness ring inside its window at 1 kHz)",
    )
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    config = default_config_path()
    cfg = load_config(config)
    started = time.strftime("%Y-%m-%d %H:%M:%S")
    sets: list[dict[str, Any]] = []
    for i in range(a.sets):
        pairs = jitter_pairs(config, cfg, a.pairs, a.seconds, lambda line: None)
        rows = [jitter_pair_row(k, d, b, a.seconds) for k, (d, b) in enumerate(pairs)]
        med = median_by(pairs, lambda ab: ratio_p99(*ab))
        sets.append({"medianratio_p99": ratio_p99(*med), "pairs": rows})
        print(
            f"set {i + 1}: the daemon as deployed at {cfg.gateway.rate_hz:g} Hz against the bare loop beside the sensor process, {a.seconds:g} s a side, median ×{sets[-1]['medianratio_p99']:.2f}"
        )
        print("| pair | first | daemon p99 µs | bare loop p99 µs | ratio | steal, daemon / bare (ms, both vCPUs) |")
        print("|---|---|---|---|---|---|")
        for k, x in enumerate(rows, 1):
            print(
                f"| {k} | {x['first']} | {x['gateway_p99_us']:.1f} | {x['bare_p99_us']:.1f} | ×{x['ratio_p99']:.2f} | {sum(x['gateway_steal_ms'].values()):.0f} / {sum(x['bare_steal_ms'].values()):.0f} |"
            )
    ratios = [x["ratio_p99"] for s in sets for x in s["pairs"]]
    print(f"{len(ratios)} pairs: ×{min(ratios):.2f} … ×{max(ratios):.2f}; the sets' medians " + ", ".join(f"×{s['medianratio_p99']:.2f}" for s in sets))
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(
            json.dumps({"machine": machine(), "started": started, "rate_hz": cfg.gateway.rate_hz, "seconds": a.seconds, "sets": sets}, indent=2, default=float)
        )
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
