"""The compiled kernels (estimator/_kernels.c) against the Python reference implementations,
and the loaders' check of the compiled modules (estimator/kernels.py, drivers/kernel.py).

Each kernel is fed the same inputs as its Python counterpart: random ones (seeded), edge
cases (singular Jacobians, all three actuator kinds), the special values NaN, ±inf, ±0,
±1e300, ±1e-300 and subnormals in every input of every kernel, and the simulated arm's
frames through the whole pipeline on both reference robots.  Where the two do the same
scalar operations in the same order (built with -ffp-contract=off: no fused multiply-add)
they are compared bit for bit; where the Python side calls BLAS (numpy's dot and matrix
products: another summation order, fused multiply-adds) within the rounding bound of the
sum, or to 1e-9 relative where a 3×3 eigenvalue amplifies it.  The estimate against the
simulator's true force is the accuracy tests' subject (tests/test_bench_accuracy.py,
test_e2e.py): they run on the kernels, as every estimator object built by default does.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import can
import numpy as np
import pytest

from proprio.core import build
from proprio.core.config import load_config
from proprio.core.pipeline import Pipeline
from proprio.core.status import status_line
from proprio.core.tare import TareControl
from proprio.drivers import kernel as ingest_kernel
from proprio.estimator import kernels
from proprio.estimator.actuators import Electric, LinearCylinder, RotaryVane
from proprio.estimator.friction import CoulombViscous
from proprio.estimator.joint_state import JointStateBuilder
from proprio.estimator.momentum import MomentumObserver
from proprio.estimator.wrench import WrenchMap

REPO = Path(__file__).resolve().parents[1]
needs_kernels = pytest.mark.skipif(kernels.kernels is None, reason=f"estimator._kernels not usable: {kernels.REASON}")
EPS = float(np.finfo(float).eps)
TINY = 5e-324  # the smallest subnormal
# every kernel input gets each of these (NaN, ±inf, ±0, huge, tiny, subnormals)
SPECIAL = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e300, -1e300, 1e-300, -1e-300, 2.2250738585072014e-309, TINY, -TINY]
SPECIAL_IDS = ["nan", "inf", "-inf", "0", "-0", "1e300", "-1e300", "1e-300", "-1e-300", "subnormal", "min_subnormal", "-min_subnormal"]


def assert_same_bits(a: Any, b: Any, what: str = "") -> None:
    """Equal bit for bit (0.0 is not -0.0); NaN where the other is NaN (any payload)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, what
    nan = np.isnan(a)
    assert (nan == np.isnan(b)).all(), (what, a, b)
    assert (a.view(np.uint64)[~nan] == b.view(np.uint64)[~nan]).all(), (what, a, b)


def assert_same_class(a: Any, b: Any, what: str = "") -> None:
    """NaN where the other is NaN, the same infinity where it is infinite."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert (np.isnan(a) == np.isnan(b)).all(), (what, a, b)
    inf = np.isinf(a)
    assert (inf == np.isinf(b)).all() and (a[inf] == b[inf]).all(), (what, a, b)


def assert_close_finite(a: Any, b: Any, rtol: float, what: str = "") -> None:
    """The same class (:func:`assert_same_class`) and the finite ones within ``rtol`` of the
    larger magnitude of the finite ones (the terms' cancellation is not the kernel's error)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert_same_class(a, b, what)
    fin = np.isfinite(b)
    if fin.any():
        scale = float(np.abs(b[fin]).max())
        assert (np.abs(a[fin] - b[fin]) <= rtol * scale + 1e-300).all(), (what, a, b)


# ------------------------------------------------------------------ the compiled modules and their check
def test_the_kernels_are_built() -> None:
    """The install compiles them (optional in pyproject so that a machine without a C compiler
    still installs; CI has one, and a silent fallback would only show as a slower cycle), from
    the source beside the loader: the digest the build compiled in is that source's."""
    assert kernels.kernels is not None, kernels.REASON
    assert kernels.enabled() or os.environ.get("PROPRIO_NO_KERNELS")
    assert kernels.kernels.SOURCE_SHA256 == hashlib.sha256(kernels.SOURCE.read_bytes()).hexdigest()
    assert kernels.STATE == ("disabled" if os.environ.get("PROPRIO_NO_KERNELS") else "compiled"), kernels.REASON


LOADERS = [kernels, ingest_kernel]
LOADER_IDS = ["estimator", "ingest"]


def _fake_module(name: str, binary: Path, digest: str | None) -> ModuleType:
    """A compiled module as the loader sees it: its file, and its source digest if the build compiled one in."""
    m = ModuleType(name)
    m.__file__ = str(binary)
    if digest is not None:
        m.SOURCE_SHA256 = digest  # type: ignore[attr-defined]
    return m


def _fails(exc: ImportError) -> Any:
    def load() -> ModuleType:
        raise exc

    return load


def _assert_names_module_and_fix(loader: Any, reason: str) -> None:
    assert loader.NAME in reason and "make venv" in reason and "pip install -e ." in reason, reason


@pytest.mark.parametrize("loader", LOADERS, ids=LOADER_IDS)
def test_a_module_built_from_another_source_is_stale_and_not_used(loader: Any, tmp_path: Path) -> None:
    """The digest compiled in against a temporary copy of the source: equal, the module is used;
    one byte changed (a rebuild that failed left the old binary), stale, not used."""
    src = tmp_path / loader.SOURCE.name
    shutil.copyfile(loader.SOURCE, src)
    fake = _fake_module(loader.NAME, tmp_path / "m.so", hashlib.sha256(src.read_bytes()).hexdigest())
    (tmp_path / "m.so").write_bytes(b"")
    assert loader.check_build(lambda: fake, src) == (fake, "compiled", "")
    src.write_bytes(src.read_bytes() + b"\n")
    mod, state, reason = loader.check_build(lambda: fake, src)
    assert mod is None and state == "stale" and "another" in reason, reason
    _assert_names_module_and_fix(loader, reason)
    # no source beside the loader: nothing to compare with, the module is used
    assert loader.check_build(lambda: fake, tmp_path / "absent.c") == (fake, "compiled", "")


@pytest.mark.parametrize("loader", LOADERS, ids=LOADER_IDS)
def test_the_loader_beside_an_edited_source_refuses_the_built_module_and_says_so_once(
    loader: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """The loader's own code, run from a temporary copy next to an edited copy of its C source
    (an edit not rebuilt), against the module this install built: stale, not used, one warning."""
    import runpy

    if loader.STATE != "compiled":
        pytest.skip(f"needs the module built and current: {loader.REASON}")
    monkeypatch.delenv("PROPRIO_NO_KERNELS", raising=False)
    copy = tmp_path / Path(loader.__file__).name
    shutil.copyfile(loader.__file__, copy)
    (tmp_path / loader.SOURCE.name).write_bytes(loader.SOURCE.read_bytes() + b"/* an edit */\n")
    ns = runpy.run_path(str(copy), run_name=loader.__name__)
    assert ns["STATE"] == "stale" and ns["status"]()["state"] == "stale"
    assert ns["kernels" if loader is kernels else "kernel_module"] is None  # so every object built uses the Python reference
    _assert_names_module_and_fix(loader, ns["REASON"])
    with caplog.at_level(logging.DEBUG, logger=loader.__name__):
        ns["announce"]()
        ns["announce"]()
    assert [(r.levelno, r.getMessage()) for r in caplog.records if r.name == loader.__name__] == [(logging.WARNING, ns["REASON"])]


@pytest.mark.parametrize("loader", LOADERS, ids=LOADER_IDS)
def test_a_module_without_a_digest_older_than_its_source_is_stale(loader: Any, tmp_path: Path) -> None:
    src, binary = tmp_path / "src.c", tmp_path / "m.so"
    src.write_text("/* c */")
    binary.write_bytes(b"")
    fake = _fake_module(loader.NAME, binary, None)
    os.utime(binary, (1_000_000, 1_000_000))
    os.utime(src, (2_000_000, 2_000_000))
    mod, state, reason = loader.check_build(lambda: fake, src)
    assert mod is None and state == "stale" and "older" in reason and str(binary) in reason, reason
    _assert_names_module_and_fix(loader, reason)
    os.utime(binary, (3_000_000, 3_000_000))
    assert loader.check_build(lambda: fake, src) == (fake, "compiled", "")


@pytest.mark.parametrize("loader", LOADERS, ids=LOADER_IDS)
def test_a_module_not_built_or_not_loading_is_missing(loader: Any) -> None:
    mod, state, reason = loader.check_build(_fails(ModuleNotFoundError(f"No module named {loader.NAME!r}", name=loader.NAME)), loader.SOURCE)
    assert mod is None and state == "missing" and "not built" in reason, reason
    _assert_names_module_and_fix(loader, reason)
    mod, state, reason = loader.check_build(_fails(ImportError("undefined symbol: PyFoo")), loader.SOURCE)
    assert mod is None and state == "missing" and "undefined symbol: PyFoo" in reason, reason
    _assert_names_module_and_fix(loader, reason)


@pytest.mark.parametrize("loader", LOADERS, ids=LOADER_IDS)
@pytest.mark.parametrize("state", ["stale", "missing"])
def test_a_missing_or_stale_module_is_said_once_as_a_warning(
    loader: Any, state: str, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    reason = (
        loader.check_build(_fails(ImportError("x")), loader.SOURCE)[2]
        if state == "missing"
        else f"{loader.NAME} was built from another source: not used; {loader.FIX}"
    )
    monkeypatch.setattr(loader, "STATE", state)
    monkeypatch.setattr(loader, "REASON", reason)
    monkeypatch.setattr(loader, "_announced", False)
    with caplog.at_level(logging.DEBUG, logger=loader.__name__):
        loader.announce()
        loader.announce()
    records = [r for r in caplog.records if r.name == loader.__name__]
    assert [r.levelno for r in records] == [logging.WARNING], records
    _assert_names_module_and_fix(loader, records[0].getMessage())
    assert loader.status() == {"state": state, "reason": reason}


@pytest.mark.parametrize("loader", LOADERS, ids=LOADER_IDS)
def test_disabled_kernels_are_said_at_info_and_current_ones_not_at_all(loader: Any, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    for state, reason, levels in (("disabled", "PROPRIO_NO_KERNELS is set: the Python reference runs", [logging.INFO]), ("compiled", "", [])):
        monkeypatch.setattr(loader, "STATE", state)
        monkeypatch.setattr(loader, "REASON", reason)
        monkeypatch.setattr(loader, "_announced", False)
        caplog.clear()
        with caplog.at_level(logging.DEBUG, logger=loader.__name__):
            loader.announce()
            loader.announce()
        assert [r.levelno for r in caplog.records if r.name == loader.__name__] == levels, state


def test_the_status_line_names_a_missing_or_stale_module_but_not_a_disabled_one() -> None:
    base = {"cycle_rate_hz": 1000.0, "frames": {}, "wrench": {"force_n": [0.0, 0.0, 0.0], "flags_text": ["valid"]}}
    ok = {"state": "compiled", "reason": ""}
    assert "compiled" not in status_line({**base, "kernels": {"estimator": ok, "ingest": ok}})
    assert "compiled" not in status_line({**base, "kernels": {"estimator": {"state": "disabled", "reason": "r"}, "ingest": ok}})
    line = status_line({**base, "kernels": {"estimator": {"state": "stale", "reason": "r"}, "ingest": {"state": "missing", "reason": "r"}}})
    assert line.endswith(" | compiled estimator stale, ingest missing: Python reference"), line


def test_the_daemon_says_a_stale_module_once_at_start_up_and_in_its_status(monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    """The loaders' view made stale: Gateway.start warns once, the status carries the state
    and the reason, the status line names it."""
    from conftest import DEFAULT_YAML, free_port
    from proprio.gateway.daemon import Gateway

    reason = f"{kernels.NAME} was built from another _kernels.c: not used; {kernels.FIX}"
    monkeypatch.setattr(kernels, "STATE", "stale")
    monkeypatch.setattr(kernels, "REASON", reason)
    monkeypatch.setattr(kernels, "_announced", False)
    monkeypatch.setattr(ingest_kernel, "_announced", False)
    gw = Gateway(load_config(DEFAULT_YAML), listen=[f"tcp/127.0.0.1:{free_port()}"], embed_sim=False, status_sink=lambda line: None)
    try:
        with caplog.at_level(logging.INFO):
            gw.start()
            kernels.announce()  # a second start-up path in the same process: not said again
        st = gw.status()
    finally:
        gw.close()
    said = [r for r in caplog.records if r.name == kernels.__name__]
    assert [(r.levelno, r.getMessage()) for r in said] == [(logging.WARNING, reason)]
    assert st["kernels"]["estimator"] == {"state": "stale", "reason": reason}
    assert st["kernels"]["ingest"] == ingest_kernel.status()
    line = status_line(st)
    assert "compiled estimator stale" in line and line.endswith(": Python reference"), line


# ------------------------------------------------------------------ each kernel against its Python reference
@needs_kernels
def test_joint_state_kernel_equals_python_for_every_actuator_kind() -> None:
    rng = np.random.default_rng(7)
    acts = [
        RotaryVane(4.0e-5),
        LinearCylinder(1.963e-3, 1.473e-3, 0.30, 0.10, math.pi / 2),
        Electric(0.12, 100.0, 0.9),
        LinearCylinder(2e-3, 1e-3, 0.4, 0.12, 1.2),
        RotaryVane(2.0e-5),
    ]
    n = len(acts)
    args = (acts, rng.uniform(0.5, 2.0, n), rng.uniform(-0.1, 0.1, n), 7, 2, 1e-3)
    ref, fast = JointStateBuilder(*args, use_kernels=False), JointStateBuilder(*args, use_kernels=True)
    assert ref._kernel is None and fast._kernel is not None
    for _ in range(200):
        hist = np.cumsum(rng.normal(0.0, 1e-3, (n, 10)), axis=1) + rng.uniform(-1.0, 1.0, (n, 1))
        p_a, p_b, cur = rng.uniform(1e5, 2e7, n), rng.uniform(1e5, 2e7, n), rng.uniform(-20.0, 20.0, n)
        ref.update(hist, p_a, p_b, cur)
        fast.update(hist, p_a, p_b, cur)
        _assert_joint_states_agree(ref, fast, hist, "random")
    # a Fortran-ordered, strided history view gives the same as a contiguous copy
    h = np.asfortranarray(hist)
    dq = fast.dq_rad_s.copy()
    fast.update(h, p_a[::1], p_b, cur)
    assert_same_bits(fast.dq_rad_s, dq)


def _joint_state_pair() -> tuple[JointStateBuilder, JointStateBuilder]:
    acts = [
        RotaryVane(4.0e-5),
        LinearCylinder(1.963e-3, 1.473e-3, 0.30, 0.10, math.pi / 2),
        Electric(0.12, 100.0, 0.9),
        LinearCylinder(2e-3, 1e-3, 0.4, 0.12, 1.2),
        RotaryVane(2.0e-5),
    ]
    n = len(acts)
    args = (acts, np.linspace(0.5, 2.0, n), np.linspace(-0.1, 0.1, n), 7, 2, 1e-3)
    return JointStateBuilder(*args, use_kernels=False), JointStateBuilder(*args, use_kernels=True)


def _assert_joint_states_agree(ref: JointStateBuilder, fast: JointStateBuilder, hist: np.ndarray, what: str) -> None:
    """q and τm bit for bit (the same scalar operations, the same libm); q̇ = scale·(history ·
    coefficients) within the rounding bound of that sum (numpy's dot is BLAS: another order,
    fused multiply-adds), and the same NaN / ±inf."""
    assert_same_bits(fast.q_rad, ref.q_rad, f"q {what}")
    assert_same_bits(fast.tau_m_nm, ref.tau_m_nm, f"tau_m {what}")
    assert_same_class(fast.dq_rad_s, ref.dq_rad_s, f"dq {what}")
    with np.errstate(all="ignore"):
        terms = np.abs(hist[:, -ref.window :] * ref.coeffs).sum(axis=1) * np.abs(ref.scale)
    bound = ref.window * (EPS * terms + TINY) * 2.0
    fin = np.isfinite(ref.dq_rad_s)
    assert (np.abs(fast.dq_rad_s[fin] - ref.dq_rad_s[fin]) <= bound[fin]).all(), (what, fast.dq_rad_s, ref.dq_rad_s)


@needs_kernels
@pytest.mark.parametrize("value", SPECIAL, ids=SPECIAL_IDS)
def test_joint_state_kernel_equals_python_on_special_values_in_every_input(value: float) -> None:
    """Each special value as the newest position, an older one in the velocity window, every
    position, each pressure and the current, of one joint and of all: the same result, no
    exception (a non-finite angle gives NaN torque in both: math.cos raised on ±inf); a joint's
    fault stays in that joint's outputs."""
    ref, fast = _joint_state_pair()
    n = len(ref.actuators)
    rng = np.random.default_rng(5)
    hist0 = np.cumsum(rng.normal(0.0, 1e-3, (n, 10)), axis=1) + rng.uniform(-1.0, 1.0, (n, 1))
    p_a0, p_b0, cur0 = rng.uniform(1e5, 2e7, n), rng.uniform(1e5, 2e7, n), rng.uniform(-20.0, 20.0, n)
    clean = {}
    for b in (ref, fast):
        b.update(hist0, p_a0, p_b0, cur0)
        clean[id(b)] = (b.q_rad.copy(), b.dq_rad_s.copy(), b.tau_m_nm.copy())
    for joints in ([1], [2], list(range(n))):
        for where in ("newest", "older", "window", "p_a", "p_b", "current"):
            hist, p_a, p_b, cur = hist0.copy(), p_a0.copy(), p_b0.copy(), cur0.copy()
            target = {
                "newest": (hist, (joints, -1)),
                "older": (hist, (joints, -4)),
                "window": (hist, (joints, slice(None))),
                "p_a": (p_a, joints),
                "p_b": (p_b, joints),
                "current": (cur, joints),
            }
            arr, idx = target[where]
            arr[idx] = value
            with np.errstate(all="ignore"):  # numpy's warnings on inf − inf and overflow: the values are the subject
                ref.update(hist, p_a, p_b, cur)
            fast.update(hist, p_a, p_b, cur)
            _assert_joint_states_agree(ref, fast, hist, f"{where} of joints {joints} = {value!r}")
            others = [j for j in range(n) if j not in joints]
            for b in (ref, fast):
                for out, before in zip((b.q_rad, b.dq_rad_s, b.tau_m_nm), clean[id(b)]):
                    assert_same_bits(out[others], before[others], f"the other joints, {where}")


def test_a_linear_cylinder_at_a_non_finite_angle_gives_nan_torque_without_raising() -> None:
    """The Python reference's fault path (a float position signal carrying ±inf or NaN): NaN, as
    the compiled kernel's arithmetic gives; and a degenerate linkage (no length) NaN too."""
    cyl = LinearCylinder(2e-3, 1e-3, 0.3, 0.1, 0.5)
    for q in (math.inf, -math.inf, math.nan):
        assert math.isnan(cyl.torque_nm(q, 1e6, 1e6, 0.0)) and math.isnan(cyl.length_m(q))
    assert math.isnan(LinearCylinder(2e-3, 1e-3, 0.3, 0.3, 0.0).lever_arm_m(0.0))  # a = b at θ = 0: length 0
    assert math.isfinite(cyl.torque_nm(0.2, 1e6, 1e6, 0.0))


@needs_kernels
def test_a_degenerate_linkage_gives_nan_torque_in_both() -> None:
    """Anchors at equal distances and θ ≈ 0: the cylinder's length is 0 (cos θ rounds to 1) while
    sin θ is not: NaN in both, not ±inf (the kernel) nor ZeroDivisionError (Python)."""
    args = ([LinearCylinder(2e-3, 1e-3, 0.3, 0.3, 0.0), RotaryVane(1e-5)], [1.0, 1.0], [0.0, 0.0], 5, 2, 1e-3)
    ref, fast = JointStateBuilder(*args, use_kernels=False), JointStateBuilder(*args, use_kernels=True)
    for theta in (1e-9, 0.0, -1e-9):
        hist = np.full((2, 6), theta)
        for b in (ref, fast):
            b.update(hist, np.array([2e6, 2e6]), np.array([1e6, 1e6]), np.zeros(2))
        assert_same_bits(fast.tau_m_nm, ref.tau_m_nm, f"theta {theta}")
        assert math.isnan(fast.tau_m_nm[0]) and fast.tau_m_nm[1] == 10.0


def test_an_actuator_the_kernel_does_not_know_keeps_python() -> None:
    class Custom(RotaryVane):
        pass

    b = JointStateBuilder([Custom(1e-5), RotaryVane(1e-5)], [1.0, 1.0], [0.0, 0.0], 5, 2, 1e-3, use_kernels=True)
    assert b._kernel is None
    b.update(np.ones((2, 6)), np.array([2e6, 1e6]), np.zeros(2), np.zeros(2))
    np.testing.assert_allclose(b.tau_m_nm, [20.0, 10.0])


def _observers(seed: int, with_offsets: bool = True) -> tuple[MomentumObserver, MomentumObserver]:
    cfg = load_config(REPO / "configs" / "grips6.yaml")
    robot = build.build_robot(cfg)
    n = robot.nv
    rng = np.random.default_rng(seed)
    offsets = rng.uniform(-5.0, 5.0, n) if with_offsets else None
    fr = CoulombViscous(rng.uniform(0.0, 20.0, n), rng.uniform(0.0, 5.0, n), rng.uniform(0.01, 0.1, n), offsets)
    k = rng.uniform(10.0, 100.0, n)
    return MomentumObserver(robot, fr, k, use_kernels=False), MomentumObserver(robot, fr, k, use_kernels=True)


@needs_kernels
@pytest.mark.parametrize("with_offsets", [True, False], ids=["torque_offsets", "no_offsets"])
def test_momentum_kernel_equals_python_over_a_trajectory(with_offsets: bool) -> None:
    ref, fast = _observers(3, with_offsets)
    assert ref._kernel is None and fast._kernel is not None
    n = ref.robot.nv
    rng = np.random.default_rng(4)
    q, dq = rng.uniform(-1.0, 1.0, n), rng.uniform(-0.5, 0.5, n)
    ref.reset(q, dq)
    fast.reset(q, dq)
    for _ in range(500):
        dq = dq + rng.normal(0.0, 0.05, n)
        q = q + dq * 1e-3
        tau = rng.uniform(-50.0, 50.0, n)
        assert ref.update(q, dq, tau, 1e-3) and fast.update(q, dq, tau, 1e-3)
        np.testing.assert_allclose(fast.tau_ext_nm, ref.tau_ext_nm, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fast._integral, ref._integral, rtol=1e-9, atol=1e-9)
    # non-finite input: both report it
    tau[2] = np.nan
    assert not ref.update(q, dq, tau, 1e-3)
    assert not fast.update(q, dq, tau, 1e-3)


MOMENTUM_INPUTS = ["q", "dq", "tau_m", "dt", "integral", "tau_ext"]


@needs_kernels
@pytest.mark.parametrize("value", SPECIAL, ids=SPECIAL_IDS)
@pytest.mark.parametrize("where", MOMENTUM_INPUTS)
def test_momentum_kernel_equals_python_on_special_values(where: str, value: float) -> None:
    """A special value in one joint's position, velocity or measured torque, as the step, or in
    the observer's state (its integral, its last output): the same step and the same flag, the
    documented one: False exactly when some τ̂ext is not finite.  Not bit for bit: Cᵀq̇ is
    numpy's dot (BLAS) and np.tanh is numpy's own; to 1e-9 of the largest finite output."""
    ref, fast = _observers(8)
    n = ref.robot.nv
    rng = np.random.default_rng(9)
    q, dq, tau = rng.uniform(-1.0, 1.0, n), rng.uniform(-0.5, 0.5, n), rng.uniform(-50.0, 50.0, n)
    for o in (ref, fast):
        o.reset(q, dq)
        assert o.update(q + 1e-4, dq, tau, 1e-3)
    assert_close_finite(fast.tau_ext_nm, ref.tau_ext_nm, 1e-9, "the finite step")
    q, dq, tau, dt = q + 2e-4, dq.copy(), tau.copy(), 1e-3
    if where in ("q", "dq", "tau_m"):
        {"q": q, "dq": dq, "tau_m": tau}[where][2] = value
    elif where == "dt":
        dt = value
    for o in (ref, fast):
        if where == "integral":
            o._integral[2] = value
        elif where == "tau_ext":
            o.tau_ext_nm[2] = value
    with np.errstate(all="ignore"):  # numpy's warnings on inf − inf and overflow: the values are the subject
        ok_ref = ref.update(q, dq, tau, dt)
    ok_fast = fast.update(q, dq, tau, dt)
    assert ok_fast == ok_ref == bool(np.isfinite(ref.tau_ext_nm).all()) == bool(np.isfinite(fast.tau_ext_nm).all())
    assert_close_finite(fast.tau_ext_nm, ref.tau_ext_nm, 1e-9, "tau_ext")
    assert_close_finite(fast._integral, ref._integral, 1e-9, "integral")


@needs_kernels
def test_force_map_kernel_equals_python_including_singular_and_nan() -> None:
    cfg = load_config(REPO / "configs" / "grips6.yaml")
    robot = build.build_robot(cfg)
    n = robot.nv
    std = np.linspace(0.5, 3.0, n)
    ref = WrenchMap(robot, 0.05, 0.05, "force", std, use_kernels=False)
    fast = WrenchMap(robot, 0.05, 0.05, "force", std, use_kernels=True)
    assert ref._kernel is None and fast._kernel is not None
    rng = np.random.default_rng(11)
    lo, hi, _ = robot.limits()
    for _ in range(300):
        q = rng.uniform(lo, hi)
        tau = rng.normal(0.0, 30.0, n)
        assert ref.update(q, tau) == fast.update(q, tau)
        np.testing.assert_allclose(fast.wrench, ref.wrench, rtol=1e-9, atol=1e-9)
        assert fast.condition == pytest.approx(ref.condition, rel=1e-9)
        assert fast.sigma_min == pytest.approx(ref.sigma_min, rel=1e-9, abs=1e-12)
    # on Jacobians given directly: zero (singular: no force), rank 1 (σmin = 0 < ε: the damped branch), NaN
    k = fast._kernel
    for jac in (np.zeros((6, n)), np.outer([1.0, 2.0, 0.5, 0, 0, 0], np.ones(n)), np.full((6, n), np.nan)):
        ok = k.update(jac, np.ones(n))
        ref_ok = ref._update_force(jac[:3], np.ones(n))
        assert ok == ref_ok
        np.testing.assert_allclose(fast.wrench, ref.wrench, rtol=1e-9, atol=1e-12)
        assert (
            (k.condition == ref.condition) or (math.isnan(k.condition) and math.isnan(ref.condition)) or k.condition == pytest.approx(ref.condition, rel=1e-9)
        )
    assert not k.update(np.full((6, n), np.nan), np.ones(n)) and not fast.wrench.any()


def _force_maps() -> tuple[WrenchMap, WrenchMap, np.ndarray, np.ndarray]:
    """The two maps of grips6, and a well-conditioned tip Jacobian (6 × n) and τ̂ext of it."""
    cfg = load_config(REPO / "configs" / "grips6.yaml")
    robot = build.build_robot(cfg)
    std = np.linspace(0.5, 3.0, robot.nv)
    ref = WrenchMap(robot, 0.05, 0.05, "force", std, use_kernels=False)
    fast = WrenchMap(robot, 0.05, 0.05, "force", std, use_kernels=True)
    q = np.array([0.1, 0.6, -0.9, 0.3, 0.2, 0.1])
    return ref, fast, robot.frame_jacobian(ref.data, q, robot.tip_frame_id).copy(), np.random.default_rng(12).normal(0.0, 30.0, robot.nv)


def _force_maps_agree(ref: WrenchMap, fast: WrenchMap, jac: np.ndarray, tau: np.ndarray, what: str) -> None:
    """The same flag; the documented fault result (False: the wrench all +0.0, bit for bit, the
    condition inf or NaN alike); else within 1e-9 (J Jᵀ is numpy's matrix product, BLAS, and
    the 3×3 eigenvalues amplify its rounding by the condition number)."""
    k = fast._kernel
    with np.errstate(all="ignore"):  # numpy's warnings on inf − inf and overflow: the values are the subject
        ok_ref = ref._update_force(jac[:3], tau)
    ok_fast = k.update(jac, tau)
    assert ok_fast == ok_ref, what
    if not ok_ref:
        assert_same_bits(fast.wrench, np.zeros(6), what)
        assert_same_bits(ref.wrench, np.zeros(6), what)
    else:
        assert np.isfinite(fast.wrench).all() and not fast.wrench[3:].any(), what
        assert_close_finite(fast.wrench, ref.wrench, 1e-9, what)
    assert_close_finite([k.condition], [ref.condition], 1e-9, f"condition {what}")
    assert_close_finite([k.sigma_min], [ref.sigma_min], 1e-9, f"sigma_min {what}")
    assert k.sigma_min >= 0.0 and not math.isnan(k.condition), what


@needs_kernels
@pytest.mark.parametrize("value", SPECIAL, ids=SPECIAL_IDS)
def test_force_map_kernel_equals_python_on_special_values(value: float) -> None:
    """A special value in one element, one linear row, one joint's column or the whole of the
    Jacobian, in its angular rows (unused), and in one or all joint torques."""
    ref, fast, jac0, tau0 = _force_maps()
    n = jac0.shape[1]
    _force_maps_agree(ref, fast, jac0, tau0, "finite")
    cases = {"element": (1, 2), "row": (0, slice(None)), "column": (slice(None), 3), "all": (slice(None), slice(None)), "angular": (slice(3, 6), slice(None))}
    for name, idx in cases.items():
        jac = jac0.copy()
        jac[idx] = value
        _force_maps_agree(ref, fast, jac, tau0, f"jac {name} = {value!r}")
    for joints in ([4], list(range(n))):
        tau = tau0.copy()
        tau[joints] = value
        _force_maps_agree(ref, fast, jac0, tau, f"tau {joints} = {value!r}")


@needs_kernels
def test_kernel_arguments_of_the_wrong_shape_or_type_raise() -> None:
    b = JointStateBuilder([RotaryVane(1e-5)] * 3, [1.0] * 3, [0.0] * 3, 5, 2, 1e-3, use_kernels=True)
    with pytest.raises(ValueError):
        b.update(np.ones((2, 6)), np.zeros(3), np.zeros(3), np.zeros(3))  # 2 joints, not 3
    with pytest.raises(ValueError):
        b.update(np.ones((3, 4)), np.zeros(3), np.zeros(3), np.zeros(3))  # shorter than the window
    with pytest.raises(TypeError):
        b.update(np.ones((3, 6), dtype=np.float32), np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError):
        kernels.kernels.JointStateKernel([1.0], [1.0], [0.0], [7], [[0.0] * 5], np.zeros(1), np.zeros(1), np.zeros(1))  # unknown kind
    with pytest.raises(TypeError):  # a kernel binds its arrays once
        b._kernel.__init__([1.0] * 5, [1.0] * 3, [0.0] * 3, [0] * 3, [[1e-5] * 5] * 3, np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError):  # outputs must be writable (numpy refuses a writable buffer)
        ro = np.zeros(1)
        ro.flags.writeable = False
        kernels.kernels.JointStateKernel([1.0], [1.0], [0.0], [0], [[1.0] * 5], ro, np.zeros(1), np.zeros(1))


def _run_pipeline(robot: str, cycles: int) -> tuple[np.ndarray, np.ndarray]:
    """The simulated arm's frames through a pipeline built as the daemon builds it: per cycle
    (wrench, τ̂ext, q, q̇, τm) and the flags."""
    from proprio.simulator.arm import SimulatedArm

    cfg = load_config(REPO / "configs" / f"{robot}.yaml")
    arm = SimulatedArm(cfg)
    stage = build.build_stage(cfg)
    pipe = Pipeline(build.build_ingest(cfg), build.build_joint_state_builder(cfg), stage, TareControl(stage, 1), 1e9, 0.0)
    out, flags = [], []
    for k in range(cycles):
        frames, _ = arm.tick()
        for fid, data in frames:
            pipe.ingest.handle(can.Message(arbitration_id=fid, data=data, timestamp=1.8e9 + k * 1e-3, is_extended_id=False))
        pipe.step(1.8e9 + k * 1e-3 + 3e-4, 1e-3, False, False)
        out.append(np.r_[pipe.wrench, stage.tau_ext_nm, pipe.builder.q_rad, pipe.builder.dq_rad_s, pipe.builder.tau_m_nm])
        flags.append(pipe.flags)
    return np.array(out), np.array(flags)


@pytest.mark.slow
@needs_kernels
@pytest.mark.parametrize("robot", ["grips6", "pallet4"])
def test_the_pipeline_with_kernels_equals_the_python_reference_on_the_simulated_arm(robot: str) -> None:
    if not kernels.enabled():
        pytest.skip(f"the pipeline as built by default is the Python reference here: {kernels.REASON}")
    with kernels.reference():
        ref, ref_flags = _run_pipeline(robot, 2500)
    fast, fast_flags = _run_pipeline(robot, 2500)
    np.testing.assert_array_equal(fast_flags, ref_flags)
    assert (fast_flags & 1).sum() > 2000  # valid after the warm-up: the comparison covers the estimate
    scale = np.abs(ref).max(axis=0) + 1e-9
    assert float((np.abs(fast - ref) / scale).max()) < 1e-9


@pytest.mark.slow
def test_proprio_no_kernels_selects_the_python_reference() -> None:
    """And the loaders say so (state disabled, at info level: deliberate, not a fault)."""
    code = (
        "import logging; logging.basicConfig(level=logging.INFO, format='%(levelname)s %(name)s: %(message)s')\n"
        "from proprio.core import build; from proprio.core.config import load_config; from proprio.estimator import kernels; from proprio.drivers import kernel\n"
        "c = load_config('configs/grips6.yaml'); s = build.build_stage(c); b = build.build_joint_state_builder(c); i = build.build_ingest(c)\n"
        "kernels.announce(); kernel.announce()\n"
        "print(b.compiled, s.estimator.compiled, s.wrench_map.compiled, i.compiled, kernels.STATE, kernel.STATE)"
    )
    env = dict(os.environ, PROPRIO_NO_KERNELS="1")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False"] * 4 + ["disabled"] * 2
    said = [line for line in r.stderr.splitlines() if "PROPRIO_NO_KERNELS" in line]
    assert len(said) == 2 and all(line.startswith("INFO ") for line in said), r.stderr
