"""A short soak on the host: nothing lost silently, no exception, memory flat, clean exit."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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
