"""The README stays true: its config reference is the schema's, its commands exist."""

from __future__ import annotations

import subprocess
import sys

from conftest import REPO


def test_config_reference_matches_the_schema() -> None:
    sys.path.insert(0, str(REPO / "tools"))
    import config_reference

    assert config_reference.readme_section() == config_reference.reference(), "run: python tools/config_reference.py --update"


def test_every_command_is_documented_and_has_help() -> None:
    from gateway.cli import COMMANDS

    text = (REPO / "README.md").read_text()
    for cmd in COMMANDS:
        assert f"`proprio {cmd}" in text
        r = subprocess.run([sys.executable, "-m", "gateway.cli", cmd, "--help"], cwd=REPO, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and "usage" in r.stdout


def test_ci_runs_exactly_the_readme_test_command() -> None:
    assert "make test" in (REPO / "README.md").read_text()
    ci = [ln for ln in (REPO / ".ci" / "run").read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    assert ci[-1].strip() == "make test"
