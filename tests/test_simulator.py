"""The simulator's parts against their defining formulas and closed-form limits.

The simulator is the ground truth of every accuracy test, so its pieces are checked here
against what they are meant to be, computed independently (numpy, Pinocchio directly):
the friction models, the wall, the impedance controller, the sensor noise stream and the
frames it sends on python-can's virtual bus.
"""

from __future__ import annotations

import copy

import can
import numpy as np
import pinocchio as pin
import pytest

from proprio.core.build import build_actuators, build_codecs
from proprio.core.config import default_config_path, load_config
from proprio.drivers.dbc import load_dbc
from proprio.simulator.arm import SimulatedArm
from proprio.simulator.contact import FlatWall
from proprio.simulator.friction import LuGreFriction, MixedFriction, SmoothFriction
from proprio.simulator.runner import SentFrame

N = 4
FC = np.array([2.0, 5.0, 1.0, 8.0])  # N·m
FS = np.array([3.0, 6.0, 1.5, 9.0])
FV = np.array([0.5, 1.0, 0.2, 2.0])  # N·m·s/rad
VS = np.array([0.02, 0.05, 0.01, 0.03])  # rad/s
S0 = np.array([1e4, 2e4, 5e3, 1e4])  # N·m/rad
S1 = np.array([10.0, 20.0, 5.0, 10.0])


def test_lugre_slides_on_its_stribeck_curve_and_holds_at_rest() -> None:
    """At a constant velocity the bristles settle at z = g(v)/σ0·sign(v): τ = g(v)·sign(v) + Fv·v,
    with g(v) = Fc + (Fs − Fc)·exp(−(v/vs)²).  Stopped, the torque the history left stays."""
    f = LuGreFriction(FC, FS, FV, VS, S0, S1)
    v = np.array([0.01, -0.2, 0.005, -1.0])
    for _ in range(20000):  # 2 s at 0.1 ms: many bristle time constants
        tau = f.step(v.tolist(), 1e-4)
    g = FC + (FS - FC) * np.exp(-((v / VS) ** 2))
    np.testing.assert_allclose(tau, g * np.sign(v) + FV * v, rtol=1e-9)
    np.testing.assert_allclose(f.torque, tau)
    np.testing.assert_allclose(f.z, g * np.sign(v) / S0, rtol=1e-9)
    held = f.torque
    zero = [0.0] * N
    for _ in range(1000):
        tau = f.step(zero, 1e-4)
    # stopped: z stays, ż = 0, and the bristles hold σ0·z = g(v)·sign(v), the sliding torque without its viscous part
    np.testing.assert_allclose(tau, held - FV * v, rtol=1e-9)
    f.reset()
    assert f.step(zero, 1e-4) == [0.0] * N


def test_smooth_and_mixed_friction_pick_each_joints_model() -> None:
    v = np.array([0.3, -0.01, 0.0, 2.0])
    smooth = SmoothFriction(FC, FV, VS)
    np.testing.assert_allclose(smooth.step(v.tolist(), 1e-4), FC * np.tanh(v / VS) + FV * v, rtol=1e-12)
    use = np.array([True, False, True, False])
    mixed = MixedFriction(LuGreFriction(FC, FS, FV, VS, S0, S1), SmoothFriction(FC, FV, VS), use)
    alone = LuGreFriction(FC, FS, FV, VS, S0, S1)
    for k in range(50):
        vk = (v * np.sin(0.1 * k)).tolist()
        got = np.array(mixed.step(vk, 1e-4))
        want = np.where(use, alone.step(vk, 1e-4), FC * np.tanh(np.array(vk) / VS) + FV * np.array(vk))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(mixed.torque, got)


@pytest.mark.parametrize("normal", [(0.0, 0.0, 1.0), (0.3, -0.2, 0.9)])
def test_the_wall_pushes_along_its_normal_and_rubs_against_the_slip(normal: tuple[float, float, float]) -> None:
    """F = max(0, k·δ − c·v_n)·n − μ·F_n·v_t/√(|v_t|² + ε²) for a penetration δ > 0; none outside."""
    n = np.array(normal) / np.linalg.norm(normal)
    point = np.array([0.1, -0.2, 0.3])
    k, c, mu, eps = 2e5, 300.0, 0.4, 1e-3
    wall = FlatWall(point, np.array(normal), k, c, mu, eps)
    rng = np.random.default_rng(5)
    for _ in range(200):
        pos = point + rng.normal(0.0, 0.01, 3)
        vel = rng.normal(0.0, 0.05, 3)
        got = wall.force(pos, vel).copy()
        depth = -np.dot(pos - point, n)
        if depth <= 0:
            assert (got == 0).all()
            continue
        vn = np.dot(vel, n)
        fn = max(0.0, k * depth - c * vn)
        vt = vel - vn * n
        want = fn * n - mu * fn * vt / np.sqrt(vt @ vt + eps**2)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert wall.force(point + 0.001 * n, np.zeros(3)).tolist() == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(wall.force(point - 0.001 * n, np.zeros(3)), k * 0.001 * n, rtol=1e-12)


def test_the_impedance_controller_is_its_formula() -> None:
    """τ = g(q) + Jᵀ[Kp(x_d − x) + Kd(ẋ_d − ẋ); Kr·log(R_d Rᵀ) − Dr·ω] − D_j·q̇ (J local-world-aligned)."""
    cfg = load_config(default_config_path())
    arm = SimulatedArm(cfg)
    ctl = arm.controller
    model = arm.robot.model
    data = model.createData()
    rng = np.random.default_rng(2)
    for _ in range(20):
        q = arm.robot.neutral() + rng.normal(0.0, 0.3, arm.robot.nv)
        v = rng.normal(0.0, 0.5, arm.robot.nv)
        x_d, xd_d = rng.normal(0.0, 0.5, 3), rng.normal(0.0, 0.2, 3)
        got = ctl.torque(q, v, x_d, xd_d)
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacements(model, data)
        jac = pin.computeFrameJacobian(model, data, q, arm.robot.tip_frame_id, pin.LOCAL_WORLD_ALIGNED)
        m = data.oMf[arm.robot.tip_frame_id]
        twist = jac @ v
        task = np.concatenate(
            [ctl.kp * (x_d - m.translation) + ctl.kd * (xd_d - twist[:3]), ctl.kr * pin.log3(ctl.rotation_target @ m.rotation.T) - ctl.dr * twist[3:]]
        )
        want = pin.computeGeneralizedGravity(model, data, q) + jac.T @ task - ctl.joint_damping * v
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-9)


def test_sensor_noise_is_one_normal_draw_per_signal_in_joint_order() -> None:
    """The frames carry the actuator's pressures (current) for the acting torque plus the noise of
    ``rng.normal(0, σ)`` drawn signal by signal, joint by joint (chamber A, chamber B, current),
    from ``default_rng(simulator.seed)``: the stream that the documented accuracy figures used."""
    cfg = load_config(default_config_path(), {"simulator.sensors.current_noise_a": 0.05})
    arm = SimulatedArm(cfg)
    codecs = build_codecs(cfg)
    acts = build_actuators(cfg)
    sens = cfg.simulator.sensors
    ref = np.random.default_rng(cfg.simulator.seed)
    checked = 0
    for _ in range(30):
        frames, truth = arm.tick()
        for i, ((_, data), codec, act, j) in enumerate(zip(frames, codecs, acts, cfg.joints)):
            s = j.signals
            vals = dict(zip(codec.signal_names, codec.decode(data)))
            p_a, p_b, cur = act.signals_for_torque(float(truth.q_rad[i]), float(truth.tau_act_nm[i]), sens.mean_pressure_pa)
            if s.pressure_a and s.pressure_b:
                noise = ref.normal(0.0, sens.pressure_noise_pa, 2)
                quantum = codec.message.get_signal_by_name(s.pressure_a).scale
                assert abs(vals[s.pressure_a] - (p_a + noise[0])) <= 0.5 * quantum + 1e-6
                assert abs(vals[s.pressure_b] - (p_b + noise[1])) <= 0.5 * quantum + 1e-6
                checked += 2
            if s.current:
                noise_a = ref.normal(0.0, sens.current_noise_a)
                quantum = codec.message.get_signal_by_name(s.current).scale
                assert abs(vals[s.current] - (cur + noise_a)) <= 0.5 * quantum + 1e-9
                checked += 1
    assert checked >= 30 * 2 * len(cfg.joints) // 2  # most of grips6's joints are hydraulic


def test_a_sent_frame_reaches_a_virtual_bus_receiver_as_an_independent_equal_copy() -> None:
    db = load_dbc(load_config(default_config_path()).can.dbc)
    msg_def = db.messages[0]
    frame = SentFrame(arbitration_id=msg_def.frame_id, is_extended_id=msg_def.is_extended_frame, data=bytes(range(msg_def.length)))
    twin = copy.deepcopy(frame)
    assert type(twin) is can.Message and twin.equals(frame) and twin.data is not frame.data
    with can.Bus(interface="virtual", channel="test-sent-frame") as tx, can.Bus(interface="virtual", channel="test-sent-frame") as rx:
        tx.send(frame)
        frame.data[0] ^= 0xFF  # the simulator reuses its message objects for the next tick
        got = rx.recv(1.0)
    assert got is not None and got.arbitration_id == msg_def.frame_id and got.dlc == msg_def.length
    assert bytes(got.data) == bytes(range(msg_def.length)) and got.is_rx
