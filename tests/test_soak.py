"""A short soak on the host: nothing lost silently, no exception, memory flat, clean exit."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import LOAD_SENSITIVE, REPO

pytestmark = pytest.mark.slow  # every test here runs the daemon, a benchmark or a simulation: seconds to minutes each


@LOAD_SENSITIVE
def test_short_soak_on_the_virtual_bus(tmp_path: Path) -> None:
    out = tmp_path / "soak.json"
    r = subprocess.run(
        [sys.executable, str(REPO / "tools" / "soak"), "--duration", "8", "--json", str(out)], cwd=REPO, capture_output=True, text=True, timeout=180
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["ok"] and res["exceptions"] == 0 and res["exit_codes"] == {"gateway": 0}
    f = res["frames"]
    # sent, as the simulator process last reported it (every 0.1 s), less what the gateway counted
    # after it: at most the 4 frames per joint in flight; at least -0.2 s of frames (sent since).
    # How many were sent depends on the machine's load (a loaded plant misses ticks, counted in
    # its status): the floor here only proves that the plant ran for more than a second.
    assert f["sent"] > 6 * 1000 * 1, res
    assert -(1200 + 24) <= f["unaccounted"] <= 24, res
    assert f["frames_lost"] == 0 and f["dropped"] == 0, res
    assert res["published"]["cycles"] > 2000, res
    # the daemon alone (the issue's ≤ 200 MB, with room for a slower allocator), and with the
    # embedded simulator's process beside it (Pinocchio and numpy in each: ~180 + ~220 MB here)
    assert res["rss_mb"]["daemon_alone_max"] < 300 and res["rss_mb"]["max"] < 600, res["rss_mb"]


def _soak_module() -> Any:
    import importlib.util
    from importlib.machinery import SourceFileLoader

    loader = SourceFileLoader("proprio_soak_tool", str(REPO / "tools" / "soak"))
    spec = importlib.util.spec_from_loader(loader.name, loader)
    assert spec is not None
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


def _readings(duration_s: float, slope_mb_per_min: float, warmup_mb: float = 0.0, base_mb: float = 350.0) -> list[tuple[float, float, float]]:
    """RSS readings every 0.5 s: a start-up growth of ``warmup_mb`` over the first 1.5 s, then a
    steady leak of ``slope_mb_per_min``, with ±0.1 MB of allocator jitter."""
    rng = np.random.default_rng(0)
    t = np.arange(0.5, duration_s + 1e-9, 0.5)
    m = base_mb + warmup_mb * np.minimum(t / 1.5, 1.0) + slope_mb_per_min * t / 60.0 + rng.uniform(-0.1, 0.1, len(t))
    return [(float(a), float(b), float(b) / 2.0) for a, b in zip(t, m)]


def test_the_memory_check_sees_a_leak_an_8_s_run_can_show() -> None:
    """An 8 s run leaking 37 MB/min (+4.9 MB) passed the old check (5 MB over the whole run, and
    2 MB/min); the check now fails on the growth fitted past the warm-up, and says the slope it
    could have seen.  A flat run with a start-up growth passes; a one-hour flat run sees slopes of
    a few hundredths of a MB/min."""
    soak = _soak_module()
    figures, problem = soak.memory_verdict(_readings(8.0, 37.0))
    assert problem is not None and "RSS grows" in problem, figures
    assert figures["detectable_slope_mb_per_min"] < 37.0
    figures, problem = soak.memory_verdict(_readings(8.0, 0.0, warmup_mb=3.0))
    assert problem is None, (problem, figures)
    figures, problem = soak.memory_verdict(_readings(3600.0, 0.0, warmup_mb=3.0))
    assert problem is None and figures["detectable_slope_mb_per_min"] < 0.05, figures
    figures, problem = soak.memory_verdict(_readings(3600.0, 0.1))  # 0.1 MB/min: +4.8 MB over the 48 min window
    assert problem is not None, figures
    figures, problem = soak.memory_verdict(_readings(1.0, 0.0))
    assert figures is None and problem is not None and "not checked" in problem
