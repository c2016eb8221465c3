"""Actuator math against hand-computed cases, including the q-dependent lever arm."""

from __future__ import annotations

import math

import pytest

from proprio.estimator.actuators import Electric, LinearCylinder, RotaryVane, make_actuator


def test_rotary_vane_hand_case() -> None:
    a = RotaryVane(displacement_m3_per_rad=4.0e-5)
    # 12 MPa - 8 MPa = 4 MPa; 4e6 Pa * 4e-5 m^3/rad = 160 N·m
    assert a.torque_nm(0.3, 12.0e6, 8.0e6, 0.0) == pytest.approx(160.0)


def test_linear_cylinder_hand_case() -> None:
    # a = 0.30 m, b = 0.10 m, theta0 = 90°, at q = 0: L = sqrt(0.09 + 0.01) = 0.316228 m,
    # dL/dq = a b sin(90°) / L = 0.03 / 0.316228 = 0.0948683 m/rad.
    # F = 10 MPa * 1.963e-3 - 5 MPa * 1.473e-3 = 19630 - 7365 = 12265 N; tau = 12265 * 0.0948683 = 1163.56 N·m
    c = LinearCylinder(1.963e-3, 1.473e-3, 0.30, 0.10, math.pi / 2)
    assert c.length_m(0.0) == pytest.approx(0.316228, rel=1e-5)
    assert c.lever_arm_m(0.0) == pytest.approx(0.0948683, rel=1e-5)
    assert c.torque_nm(0.0, 10.0e6, 5.0e6, 0.0) == pytest.approx(1163.56, rel=1e-4)
    # at q = 0.5 rad: theta = 2.0708 rad, L = sqrt(0.1 - 0.06 cos 2.0708) = sqrt(0.1 + 0.028765) = 0.358838,
    # dL/dq = 0.03 * sin(2.0708) / L = 0.03 * 0.877583 / 0.358838 = 0.0733678
    assert c.lever_arm_m(0.5) == pytest.approx(0.0733678, rel=1e-5)
    assert c.torque_nm(0.5, 10.0e6, 5.0e6, 0.0) == pytest.approx(12265.0 * 0.0733678, rel=1e-5)


def test_lever_arm_is_the_derivative_of_length() -> None:
    c = LinearCylinder(1.257e-3, 9.42e-4, 0.25, 0.08, 1.2)
    for q in (-0.3, 0.0, 0.7, 1.3):
        h = 1e-6
        assert c.lever_arm_m(q) == pytest.approx((c.length_m(q + h) - c.length_m(q - h)) / (2 * h), rel=1e-6)


@pytest.mark.parametrize("act", [RotaryVane(1.5e-5), LinearCylinder(1.963e-3, 1.473e-3, 0.3, 0.1, 1.5708), Electric(0.12, 100.0, 0.9)])
def test_signals_for_torque_inverts_torque(act: object) -> None:
    for q, tau in ((0.0, 100.0), (0.6, -250.0), (-0.4, 3.0)):
        p_a, p_b, i = act.signals_for_torque(q, tau, 1.0e7)  # type: ignore[attr-defined]
        assert act.torque_nm(q, p_a, p_b, i) == pytest.approx(tau, rel=1e-9, abs=1e-9)  # type: ignore[attr-defined]


def test_electric_hand_case() -> None:
    # Kt 0.12 N·m/A * 10 A * N 100 * eta 0.9 = 108 N·m
    assert Electric(0.12, 100.0, 0.9).torque_nm(0.0, 0.0, 0.0, 10.0) == pytest.approx(108.0)


def test_unknown_actuator_kind_is_clear() -> None:
    with pytest.raises(ValueError, match="unknown actuator kind 'pneumatic'"):
        make_actuator("pneumatic")
