"""Each estimator recovers a known constant external torque on a simple 3-joint arm.

The arm is simulated with Pinocchio (ABA) under a PD + gravity controller that
moves it along a slow sinusoid and then holds it; a constant external torque acts
throughout.  The estimators get the true q, q̇ and the commanded torque, and an
exact model without friction, so their theory says: the momentum observer is a
first-order lag of τext (error e^{-Kt}), the Luenberger and sliding observers have
τext as their exact fixed point, and the direct evaluation is exact up to its
Savitzky-Golay acceleration error (zero for motion within its polynomial order).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from proprio.estimator.direct import DirectEstimator
from proprio.estimator.friction import CoulombViscous
from proprio.estimator.luenberger import StateObserver
from proprio.estimator.model import RobotModel
from proprio.estimator.momentum import MomentumObserver

URDF = """<?xml version="1.0"?>
<robot name="planar3">
  <link name="base"/>
  {links}
</robot>"""


def planar_urdf(tmp_path: Path) -> Path:
    parts = []
    parent = "base"
    for i, (length, mass) in enumerate([(0.5, 4.0), (0.4, 2.5), (0.2, 1.0)], start=1):
        parts.append(f"""
  <joint name="j{i}" type="revolute"><parent link="{parent}"/><child link="l{i}"/>
    <origin xyz="{0.0 if i == 1 else [0.5, 0.4][i - 2]} 0 0"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="500" velocity="3"/></joint>
  <link name="l{i}"><inertial><origin xyz="{length / 2} 0 0"/><mass value="{mass}"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="{mass * length**2 / 12 + 0.001}" iyz="0" izz="{mass * length**2 / 12 + 0.001}"/></inertial></link>""")
        parent = f"l{i}"
    parts.append("""
  <joint name="tip_joint" type="fixed"><parent link="l3"/><child link="tip"/><origin xyz="0.2 0 0"/></joint>
  <link name="tip"/>""")
    p = tmp_path / "planar3.urdf"
    p.write_text(URDF.format(links="".join(parts)))
    return p


TAU_EXT = np.array([6.0, -4.0, 1.5])
DT = 1e-3


def simulate(robot: RobotModel, estimator: object, duration_s: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    model, data = robot.model, robot.new_data()
    q = np.array([0.3, -0.6, 0.4])
    v = np.zeros(3)
    q0 = q.copy()
    kp, kd = np.array([400.0, 300.0, 100.0]), np.array([40.0, 30.0, 10.0])
    steps = int(duration_s / DT)
    est_hist = np.zeros((steps, 3))
    estimator.reset(q, v)  # type: ignore[attr-defined]
    for k in range(steps):
        t = k * DT
        q_d = q0 + (0.3 * np.sin(2.0 * t) * np.array([1.0, -1.0, 0.5]) if t < 2.0 else 0.3 * np.sin(4.0) * np.array([1.0, -1.0, 0.5]))
        tau_m = kp * (q_d - q) - kd * v + pin.computeGeneralizedGravity(model, data, q)
        estimator.update(q, v, tau_m, DT)  # type: ignore[attr-defined]
        est_hist[k] = estimator.tau_ext_nm  # type: ignore[attr-defined]
        a = pin.aba(model, data, q, v, tau_m + TAU_EXT)
        v = v + a * DT
        q = q + v * DT
    return np.arange(steps) * DT, est_hist


@pytest.fixture
def robot(tmp_path: Path) -> RobotModel:
    return RobotModel.from_urdf(planar_urdf(tmp_path), "tip", ["j1", "j2", "j3"])


def no_friction() -> CoulombViscous:
    return CoulombViscous(np.zeros(3), np.zeros(3), np.full(3, 0.01))


def estimators(robot: RobotModel) -> dict[str, object]:
    f = no_friction()
    return {
        "momentum": MomentumObserver(robot, f, 50.0),
        "luenberger": StateObserver(robot, f, 25.0, 1.0),
        "sliding": StateObserver(robot, f, 25.0, 1.0, 0.0, 20.0, 1e-3),
        "direct": DirectEstimator(robot, f, 31, 3, DT, 0.0),
    }


@pytest.mark.parametrize("name", ["momentum", "luenberger", "sliding", "direct"])
def test_recovers_constant_external_torque(robot: RobotModel, name: str) -> None:
    t, est = simulate(robot, estimators(robot)[name])
    hold = t >= 3.0  # held still for 1 s: every estimator has converged (momentum: e^{-50} after 1 s)
    err_hold = np.abs(est[hold] - TAU_EXT).max()
    assert err_hold < 0.01 * np.abs(TAU_EXT).max(), f"{name}: {err_hold:.4f} N·m at rest"
    moving = (t >= 0.5) & (t < 2.0)  # along the sinusoid: observer lag and SG error only
    err_move = np.sqrt(np.mean((est[moving] - TAU_EXT) ** 2))
    assert err_move < 0.05 * np.abs(TAU_EXT).max(), f"{name}: RMS {err_move:.3f} N·m while moving"


def test_momentum_observer_is_a_first_order_lag(robot: RobotModel) -> None:
    """The momentum residual obeys ṙ = K(τext − r): 63 % after 1/K."""
    k = 20.0
    t, est = simulate(robot, MomentumObserver(robot, no_friction(), k), duration_s=0.3)
    i = int(round(1.0 / k / DT))
    frac = est[i] / TAU_EXT
    assert np.allclose(frac, 1.0 - np.exp(-1.0), atol=0.03), frac


def test_all_finite_is_exact_including_sums_that_overflow() -> None:
    from proprio.estimator.numeric import all_finite

    assert all_finite(np.zeros(6)) and all_finite(np.arange(6.0))
    big = np.full(6, 1.7e308)  # finite, but its sum overflows: the exact test decides
    assert all_finite(big) and all_finite(-big)
    for bad in (np.nan, np.inf, -np.inf):
        for j in range(6):
            x = np.arange(6.0)
            x[j] = bad
            assert not all_finite(x), (bad, j)
    x = big.copy()
    x[3] = -np.inf  # inf among huge finite values
    assert not all_finite(x)


def test_one_list_of_estimator_names() -> None:
    """The registry, the config's choices and the benchmarks name the same estimators."""
    import typing

    from proprio.bench import accuracy, perf
    from proprio.core.config.schema import EstimatorConfig
    from proprio.estimator.base import ESTIMATOR_NAMES, ESTIMATORS, estimator_class

    assert tuple(ESTIMATORS) == ESTIMATOR_NAMES
    assert typing.get_args(typing.get_type_hints(EstimatorConfig)["kind"]) == ESTIMATOR_NAMES
    assert accuracy.ESTIMATORS == ESTIMATOR_NAMES and perf.ESTIMATORS == ESTIMATOR_NAMES
    assert all(callable(estimator_class(n)) for n in ESTIMATOR_NAMES)
