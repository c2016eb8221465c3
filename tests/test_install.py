"""A non-editable install: one import package, ``proprio``, with its reference configs as package data.

The wheel is built and installed into a temporary folder (``pip install --no-deps
--target``); the commands then run from a directory that is not the checkout, with
that folder first on the path, so nothing of the checkout can stand in for what the
wheel lacks.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO, free_port


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    target = tmp_path_factory.mktemp("site")
    r = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(target), str(REPO)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return target


def _env(site: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(site), "PYTHONNOUSERSITE": "1"}


@pytest.mark.slow
def test_the_wheel_installs_one_package_with_its_configs(installed: Path) -> None:
    top = sorted(p.name for p in installed.iterdir() if not p.name.endswith((".dist-info", ".egg-info")) and p.name != "bin")
    assert top == ["proprio"], top  # no generic top-level names (gateway, drivers, ...) beside it
    pkg = installed / "proprio"
    for sub in ("core", "gateway", "drivers", "estimator", "simulator", "recording", "identification", "teleop", "bench", "configs"):
        assert (pkg / sub / "__init__.py").is_file(), sub
    for data in ("grips6.yaml", "grips6.urdf", "grips6.dbc", "pallet4.yaml", "pallet4.urdf", "pallet4.dbc", "zenoh/acl.json5", "systemd/proprio.service"):
        assert (pkg / "configs" / data).is_file(), data


@pytest.mark.slow
def test_check_config_and_run_from_another_directory(installed: Path, tmp_path: Path) -> None:
    env = _env(installed)
    cmd = [sys.executable, "-m", "proprio"]
    r = subprocess.run([*cmd, "--version"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("proprio "), r.stdout + r.stderr
    r = subprocess.run([*cmd, "check-config"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert str(installed / "proprio" / "configs" / "grips6.yaml") in r.stdout, r.stdout  # the embedded default, from the package
    p = subprocess.Popen(
        [*cmd, "run", "--listen", f"tcp/127.0.0.1:{free_port()}"], cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        assert p.stdout is not None
        deadline = time.monotonic() + 120.0
        line = ""
        while time.monotonic() < deadline and p.poll() is None:
            line = p.stdout.readline()
            if line.startswith("rate") and "valid" in line:  # a status line with a valid wrench: the embedded simulator runs too
                break
        assert line.startswith("rate") and "valid" in line, line
    finally:
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=30)
    assert p.returncode == 0, out
