"""Shared fixtures: the default config, free loopback ports, config variants on disk."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
DEFAULT_YAML = REPO / "configs" / "grips6.yaml"

# A live test whose assertions bound rates, losses or stop times of real processes on this
# 2-core shared host: a throttled stretch of the host (steal, a neighbour) can last tens of
# seconds and fail one run; such a test runs again after a pause (pytest-rerunfailures, shown
# as R in the log and counted in the summary), and a fault that is the code's fails every run.
LOAD_SENSITIVE = pytest.mark.flaky(reruns=2, reruns_delay=20)


# Test files whose tests only compute: no process of ours running beside the test's (a CLI
# command that runs to its exit, as test_bad_input's, is the test's own work), no Zenoh session
# kept open, no wall-clock bound.  `tools/run_tests.py` runs these (marker ``compute``) two at a
# time with pytest-xdist, then the rest (live processes, rates, stop times) one at a time, alone
# on the machine.  A test of such a file that bounds real time, or a LOAD_SENSITIVE one, stays
# serial; a test elsewhere that only computes carries ``@pytest.mark.compute`` itself.
COMPUTE_ONLY_FILES = frozenset(
    {
        "test_actuators.py",
        "test_bad_input.py",
        "test_bench_accuracy.py",
        "test_closed_chain.py",
        "test_closed_estimation.py",
        "test_codec_property.py",
        "test_config.py",
        "test_contact.py",
        "test_contact_directions.py",
        "test_dbc.py",
        "test_estimators.py",
        "test_faults.py",
        "test_field_errors.py",
        "test_identification.py",
        "test_identification_plausible.py",
        "test_init.py",
        "test_kernels.py",
        "test_mujoco_plant.py",
        "test_plot.py",
        "test_properties.py",
        "test_readme.py",
        "test_robot_import.py",
        "test_saturation.py",
        "test_simulator.py",
        "test_teleop.py",
        "test_teleop_mapping.py",
        "test_wire.py",
        "test_wrench_frame.py",
        "test_wrench_map.py",
    }
)


# The only file with ``vcan`` tests: `tools/vcan-test` collects just this one in its guest,
# where importing every test module under QEMU's emulation took minutes.
VCAN_FILE = "test_vcan.py"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark the tests of :data:`COMPUTE_ONLY_FILES` ``compute`` (not the LOAD_SENSITIVE ones);
    a ``vcan`` test outside :data:`VCAN_FILE` is a collection error (the guest would miss it)."""
    strays = [item.nodeid for item in items if item.get_closest_marker("vcan") is not None and item.path.name != VCAN_FILE]
    if strays:
        raise pytest.UsageError(f"vcan tests outside tests/{VCAN_FILE} would not run in tools/vcan-test's guest: {strays}")
    for item in items:
        if item.path.name in COMPUTE_ONLY_FILES and item.get_closest_marker("flaky") is None and item.get_closest_marker("vcan") is None:
            item.add_marker(pytest.mark.compute)


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--vcan-soak-s",
        type=float,
        default=20.0,
        help="seconds of the soak over vcan (tests/test_vcan.py); CI runs 20, a longer run: tools/vcan-test -k soak --vcan-soak-s 900",
    )


def example_robot_urdf(relative: str) -> Path:
    """A URDF of the ``example-robot-data`` package (the test extra), e.g.
    ``ur_description/urdf/ur5_robot.urdf``: real arms' models nobody here wrote."""
    from importlib.metadata import PackageNotFoundError, distribution

    try:
        dist = distribution("example-robot-data")
    except PackageNotFoundError:
        raise AssertionError("example-robot-data is not installed: pip install -e '.[test]'") from None
    path = Path(str(dist.locate_file(f"cmeel.prefix/share/example-robot-data/robots/{relative}")))
    assert path.is_file(), path
    return path


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    node = data
    parts = dotted.split(".")
    for part in parts[:-1]:
        if part.isdigit():
            node = node[int(part)]
        else:
            node = node.setdefault(part, {})
    last = parts[-1]
    if value is DELETE:
        del node[int(last) if last.isdigit() else last]
    elif last.isdigit():
        node[int(last)] = value
    else:
        node[last] = value


DELETE = object()


def smooth_plant_overrides() -> dict[str, Any]:
    """Plant friction equal to the estimator's model, for model-exact closed tests."""
    from proprio.core.config import load_config

    cfg = load_config(DEFAULT_YAML)
    return {
        f"simulator.friction.{j.name}": {
            "kind": "smooth",
            "coulomb_nm": j.friction.coulomb_nm,
            "viscous_nm_s_per_rad": j.friction.viscous_nm_s_per_rad,
            "smooth_velocity_rad_s": j.friction.smooth_velocity_rad_s,
        }
        for j in cfg.joints
    }


# the embedded simulator's tests at half rate: on a slower host a 1 kHz daemon sharing its
# process with the simulator skipped most of its periods (docs/limits.md)
HALF_RATE: dict[str, Any] = {"gateway.rate_hz": 500.0, "simulator.frame_rate_hz": 500.0, "can.sensor_period_ms": 2.0, "can.stale_after_ms": 10.0}


@pytest.fixture
def write_config(tmp_path: Path) -> Callable[..., Path]:
    """Write a variant of the default config: ``write_config({"gateway.rate_hz": 500})``."""

    def _write(changes: dict[str, Any] | None = None, name: str = "cfg.yaml", raw: dict[str, Any] | None = None) -> Path:
        from proprio.core.config import read_yaml

        data = raw if raw is not None else read_yaml(DEFAULT_YAML)
        for sec, key in (("robot", "urdf"), ("can", "dbc")):
            v = data.get(sec, {}).get(key)
            if isinstance(v, str) and not Path(v).is_absolute():
                data[sec][key] = str(REPO / "configs" / v)
        for k, v in (changes or {}).items():
            set_dotted(data, k, v)
        p = tmp_path / name
        p.write_text(yaml.safe_dump(data, sort_keys=False))
        return p

    return _write


class Proc:
    """A subprocess this test started; stopped by PID at teardown."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None) -> None:
        self.args = args
        self.p = subprocess.Popen(
            [sys.executable, "-m", "proprio.cli", *args],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, **(env or {})},
        )

    def stop(self, sig: int, timeout_s: float) -> tuple[int | None, float, str]:
        t0 = time.monotonic()
        if self.p.poll() is None:
            self.p.send_signal(sig)
        try:
            out, _ = self.p.communicate(timeout=timeout_s)
            rc: int | None = self.p.returncode
        except subprocess.TimeoutExpired:
            rc = None
            self.p.kill()
            out, _ = self.p.communicate(timeout=5)
        return rc, time.monotonic() - t0, out

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.communicate(timeout=5)


def run_cycles(gw: Any, cycles: int, timeout_s: float = 60.0) -> dict[str, Any]:
    """Start an in-process ``gateway.daemon.Gateway``, run it for ``cycles`` cycles in a thread
    and return its status then; it is always stopped and closed."""
    import threading

    gw.start()
    th = threading.Thread(target=gw.run, args=(cycles,), daemon=True)
    th.start()
    try:
        th.join(timeout_s)
        assert not th.is_alive(), f"{cycles} cycles did not finish within {timeout_s} s"
        return gw.status()  # type: ignore[no-any-return]
    finally:
        gw.request_stop()
        th.join(5.0)
        gw.close()


def assert_invalid_only_after_stalls(samples: list[Any], warmup_cycles: float) -> list[Any]:
    """Wrench samples (in order) that are invalid must be so because the host stalled: each is
    flagged stale or warming up, and each warm-up after the data came back lasts at most
    ``warmup_cycles`` + 10 cycles (seq counts every publish, also ones a subscriber lost).
    How often this shared VM stalls is the host's, not the daemon's; returns the invalid ones."""
    from proprio.estimator.quality import Flags, describe

    invalid = [s for s in samples if not s.valid]
    assert all(s.flags & (Flags.STALE_JOINT | Flags.WARMING_UP) for s in invalid), [describe(s.flags) for s in invalid[:5]]
    run: list[Any] = []
    for s in [*samples, None]:  # maximal runs of consecutive invalid samples
        if s is not None and not s.valid:
            run.append(s)
            continue
        if run:
            stale = [k for k, x in enumerate(run) if x.flags & Flags.STALE_JOINT]
            tail = run[stale[-1] + 1 :] if stale else run  # the warm-up after the data came back
            if tail:
                span = tail[-1].seq - tail[0].seq + 1
                assert span <= warmup_cycles + 10, (
                    f"warm-up of {span} cycles after a stall (warmup_ms {warmup_cycles:g}): {[describe(x.flags) for x in run[:3]]}"
                )
            run = []
    return invalid


def wait_for(pred: Callable[[], Any], timeout_s: float, what: str, proc: Proc | None = None, poll_s: float = 0.05) -> Any:
    """Poll ``pred`` until it returns something truthy (returned), failing after ``timeout_s``
    or as soon as ``proc`` exits."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        if proc is not None and proc.p.poll() is not None:
            raise AssertionError(f"process exited early ({proc.p.returncode}) while waiting for {what}: {proc.p.stdout.read() if proc.p.stdout else ''}")
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture
def spawn() -> Iterator[Callable[..., Proc]]:
    procs: list[Proc] = []

    def _spawn(*args: str, env: dict[str, str] | None = None) -> Proc:
        pr = Proc(list(args), env)
        procs.append(pr)
        return pr

    yield _spawn
    for pr in procs:
        pr.kill()


VCAN = "vcan0"


@pytest.fixture
def vcan() -> str:
    """The SocketCAN test interface.  Skipped where it does not exist, unless
    PROPRIO_REQUIRE_VCAN=1 (set by tools/vcan-test), where its absence fails."""
    if not Path(f"/sys/class/net/{VCAN}").exists():
        if os.environ.get("PROPRIO_REQUIRE_VCAN") == "1":
            pytest.fail(f"{VCAN} does not exist but PROPRIO_REQUIRE_VCAN=1")
        pytest.skip(f"no {VCAN} here: run tools/vcan-test")
    return VCAN


def vcan_overrides(rate_hz: float = 50.0) -> dict[str, Any]:
    """The reference arm on vcan0 at a rate an emulated guest sustains (Python there is
    ~25x slower): 50 Hz frames, physics at 250 Hz, no wall, and a soft smooth plant
    friction that this coarse step integrates stably."""
    from proprio.core.config import load_config

    cfg = load_config(DEFAULT_YAML)
    return {
        "simulator.friction": {
            j.name: {
                "kind": "smooth",
                "coulomb_nm": j.friction.coulomb_nm,
                "viscous_nm_s_per_rad": j.friction.viscous_nm_s_per_rad,
                "smooth_velocity_rad_s": 0.5,
            }
            for j in cfg.joints
        },
        "can.interface": "socketcan",
        "can.channel": VCAN,
        "gateway.rate_hz": 100.0,  # the lowest the daemon allows; frames come at rate_hz
        "can.sensor_period_ms": 1000.0 / rate_hz,
        "can.stale_after_ms": 20000.0 / rate_hz,
        "simulator.frame_rate_hz": rate_hz,
        "simulator.physics_rate_hz": 5 * rate_hz,
        "simulator.wall.enabled": False,
        # the controller updates once per frame: at 50 Hz the default gains are unstable (measured), 0.3x are not
        "simulator.controller": {
            "stiffness_n_per_m": 3600.0,
            "damping_n_s_per_m": 150.0,
            "rot_stiffness_nm_per_rad": 90.0,
            "rot_damping_nm_s_per_rad": 4.5,
            "joint_damping_nm_s_per_rad": [6.0, 9.0, 6.0, 0.6, 0.3, 0.09],
        },
        "gateway.status_period_s": 0.5,
    }


def write_usrpwd(dirpath: Path, users: dict[str, str], daemon_user: tuple[str, str] = ("gateway", "gateway-secret")) -> Path:
    """A daemon's Zenoh config file with user-password authentication (its own user and
    password, and a dictionary of ``users`` who may connect), written into ``dirpath``."""
    (dirpath / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in users.items()))
    f = dirpath / "gateway-zenoh.json5"
    f.write_text('{ transport: { auth: { usrpwd: { user: "%s", password: "%s", dictionary_file: "users.txt" } } } }\n' % daemon_user)
    return f


def write_client_auth(dirpath: Path, user: str, password: str) -> Path:
    """A client's own Zenoh config file: its credentials (``--zenoh-config``)."""
    f = dirpath / f"{user}-zenoh.json5"
    f.write_text('{ transport: { auth: { usrpwd: { user: "%s", password: "%s" } } } }\n' % (user, password))
    return f
