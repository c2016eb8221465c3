"""Field errors (``simulator.field_errors``): each source alone changes exactly what it should,
off changes nothing, bad sizes are ConfigErrors naming the key; the benchmark's ``field``
condition on both plants."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import DEFAULT_YAML, REPO
from proprio.core.build import build_plant_robot
from proprio.core.config import load_config
from proprio.core.errors import ConfigError
from proprio.simulator import field
from proprio.simulator.offline import Recording, record
from proprio.simulator.plants import make_arm

PALLET = REPO / "configs" / "pallet4.yaml"
ENC_COUNT = 5.992112452678286e-06  # the reference DBCs' encoder quantum (rad)


def _cfg(fe: dict[str, Any] | None = None, path: Any = DEFAULT_YAML, **more: Any) -> Any:
    ov: dict[str, Any] = dict(more)
    if fe is not None:
        ov["simulator.field_errors"] = fe
    return load_config(path, ov)


def _same(a: Recording, b: Recording, fields: tuple[str, ...]) -> None:
    for f in fields:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


ALL = ("t_s", "q_rad", "dq_rad_s", "tau_m_nm", "wrench_true", "tau_ext_true", "tau_friction_true", "q_true", "dq_true", "in_contact")
TRUTH = ("wrench_true", "tau_ext_true", "tau_friction_true", "q_true", "dq_true", "in_contact")


def test_defaults_are_off_and_draw_nothing() -> None:
    cfg = _cfg()
    fe = cfg.simulator.field_errors
    assert not field.active(fe) and not field.bus_active(fe)
    assert field.draw(cfg) is None and field.plant_config(cfg, None) is cfg


@pytest.mark.parametrize("plant", ["builtin", "mujoco"])
def test_off_is_bit_identical(plant: str) -> None:
    """Every size 0 written out, and a bus-only source at 0 probability: the same recording as
    without the section (the same seed), and the sensor noise stream untouched by a sensor-only
    source (the truth bit-identical with an encoder offset on)."""
    zeros = {k: 0.0 for k in ("inertia_rel", "friction_rel", "link_length_m", "encoder_offset_rad", "can_latency_ms", "frame_loss")}
    r0 = record(_cfg(None, **{"simulator.plant": plant}), 0.4)
    r1 = record(_cfg(zeros, **{"simulator.plant": plant}), 0.4)
    _same(r0, r1, ALL)
    r2 = record(_cfg({"encoder_offset_rad": 1e-3}, **{"simulator.plant": plant}), 0.4)
    _same(r0, r2, TRUTH)
    cfg = _cfg(None)
    vanes = [i for i, j in enumerate(cfg.joints) if j.actuator.kind == "rotary_vane"]  # τm independent of the decoded q
    np.testing.assert_array_equal(r0.tau_m_nm[:, vanes], r2.tau_m_nm[:, vanes])  # the same pressure noise draws


def test_encoder_offset_alone() -> None:
    cfg = _cfg({"encoder_offset_rad": 0.5e-3})
    arm = make_arm(cfg)
    rec = record(cfg, 0.3, arm)
    d = arm.field
    assert d is not None and np.all(np.abs(d.encoder_offset_rad) <= 0.5e-3) and np.any(d.encoder_offset_rad != 0.0)
    err = rec.q_rad - rec.q_true - d.encoder_offset_rad
    assert np.abs(err).max() <= ENC_COUNT  # within quantization
    ref = record(_cfg(), 0.3)
    _same(ref, rec, TRUTH)


@pytest.mark.parametrize("plant", ["builtin", "mujoco"])
def test_torque_constant_alone(plant: str) -> None:
    """pallet4's drives: the plant's Kt is the config's × (1 + δ), so the decoded τm is the true
    actuator torque / (1 + δ) (no current noise, to see the ratio)."""
    ov = {"simulator.plant": plant, "simulator.sensors.current_noise_a": 0.0}
    cfg = _cfg({"torque_constant_rel": 0.05}, PALLET, **ov)
    arm = make_arm(cfg)
    taus = []
    for _ in range(200):
        frames, truth = arm.tick()
        taus.append(truth.tau_act_nm)
    d = arm.field
    assert d is not None and np.all(np.abs(d.kt_scale - 1.0) <= 0.05)
    rec = record(cfg, 0.2)
    tau_act = np.array(taus)
    big = np.abs(tau_act) > 50.0
    ratio = rec.tau_m_nm / np.where(big, tau_act, 1.0)
    checked = 0
    for i in range(len(cfg.joints)):
        r = ratio[big[:, i], i]
        if len(r) < 10:  # a joint carrying little torque at this pose
            continue
        checked += 1
        # current quantization 1 mA × Kt·N·η ≈ 0.2 N·m against ≥ 50 N·m
        np.testing.assert_allclose(r, 1.0 / d.kt_scale[i], rtol=5e-3)
    assert checked >= 2


def test_current_offset_alone() -> None:
    ov = {"simulator.sensors.current_noise_a": 0.0}
    cfg = _cfg({"current_offset_rel": 0.01}, PALLET, **ov)
    d = field.draw(cfg)
    assert d is not None
    span = 32.767 + 32.768  # the DBC range of the current signals (A)
    assert np.all(np.abs(d.current_offset_a) <= 0.01 * span + 1e-12) and np.any(d.current_offset_a != 0.0)
    rec, ref = record(cfg, 0.2), record(_cfg(None, PALLET, **ov), 0.2)
    k = np.array([j.actuator.torque_constant_nm_per_a * j.actuator.gear_ratio * j.actuator.efficiency for j in cfg.joints])  # type: ignore[union-attr]
    np.testing.assert_allclose(rec.tau_m_nm - ref.tau_m_nm, np.broadcast_to(d.current_offset_a * k, rec.tau_m_nm.shape), atol=2e-3 * k.max())


def test_pressure_offset_and_gain_alone() -> None:
    """A vane joint (j1): Δτ = D·[(gA−1)p_a + oA − (gB−1)p_b − oB] from the true chamber pressures."""
    ov = {"simulator.sensors.pressure_noise_pa": 0.0}
    cfg = _cfg({"pressure_offset_rel": 0.005, "pressure_gain_rel": 0.01}, **ov)
    d = field.draw(cfg)
    assert d is not None
    assert np.all(np.abs(d.pressure_offset_pa) <= 0.005 * 32767500 + 1e-6) and np.all(np.abs(d.pressure_gain - 1.0) <= 0.01)
    rec, ref = record(cfg, 0.2), record(_cfg(None, **ov), 0.2)
    _same(rec, ref, TRUTH)
    D = 4.0e-5
    p_m = cfg.simulator.sensors.mean_pressure_pa
    dp = ref.tau_m_nm[:, 0] / D  # the true Δp (within quantization)
    p_a, p_b = p_m + 0.5 * dp, p_m - 0.5 * dp
    (ga, gb), (oa, ob) = d.pressure_gain[0], d.pressure_offset_pa[0]
    expect = D * ((ga - 1.0) * p_a + oa - (gb - 1.0) * p_b - ob)
    np.testing.assert_allclose(rec.tau_m_nm[:, 0] - ref.tau_m_nm[:, 0], expect, atol=D * 1000.0)  # 2 × 500 Pa quanta


def test_anchor_error_changes_only_the_cylinders() -> None:
    ov = {"simulator.sensors.pressure_noise_pa": 0.0}
    cfg = _cfg({"anchor_m": 0.001}, **ov)
    d = field.draw(cfg)
    assert d is not None
    cyl = [i for i, j in enumerate(cfg.joints) if j.actuator.kind == "linear_cylinder"]
    assert np.all(d.anchor_m[[i for i in range(len(cfg.joints)) if i not in cyl]] == 0.0)
    assert np.all(np.abs(d.anchor_m[cyl]) <= 0.001) and np.all(d.anchor_m[cyl] != 0.0)
    rec, ref = record(cfg, 0.2), record(_cfg(None, **ov), 0.2)
    _same(rec, ref, TRUTH)
    other = [i for i in range(len(cfg.joints)) if i not in cyl]
    np.testing.assert_array_equal(rec.tau_m_nm[:, other], ref.tau_m_nm[:, other])
    rel = np.abs(rec.tau_m_nm[:, cyl] - ref.tau_m_nm[:, cyl]) / np.maximum(np.abs(ref.tau_m_nm[:, cyl]), 1.0)
    assert rel.max() > 1e-4 and rel.max() < 0.05  # ~1 mm in 80..300 mm lever geometry


def test_link_length_alone_moves_the_tip_at_most_2_mm_per_link() -> None:
    cfg = _cfg({"link_length_m": 0.002})
    arm = make_arm(cfg)
    nominal = build_plant_robot(cfg)
    q = np.array([0.3, -0.4, 1.1, 0.2, -0.5, 0.7])
    tips = []
    for r in (arm.robot, nominal):
        data = r.new_data()
        r.forward_kinematics(data, q)
        tips.append(data.oMf[r.tip_frame_id].translation.copy())
    n_links = 7  # the 6 joints' origins and the tool's fixed joint
    dist = float(np.linalg.norm(tips[0] - tips[1]))
    assert 1e-5 < dist <= n_links * 0.002
    d = arm.field
    assert d is not None and all(float(np.linalg.norm(v)) <= 0.002 + 1e-12 for v in d.origin_shift_m.values())
    # the MuJoCo plant is built from the same altered URDF: its tip agrees with the builtin plant's
    m = make_arm(_cfg({"link_length_m": 0.002}, **{"simulator.plant": "mujoco"}))
    kin = m.controller.kin
    kin.at(q)
    np.testing.assert_allclose(kin.tip()[0], tips[0], atol=1e-9)


def test_joint_axis_tilt_and_inertia_alone() -> None:
    cfg = _cfg({"joint_axis_rad": float(np.deg2rad(0.2)), "inertia_rel": 0.15})
    d = field.draw(cfg)
    assert d is not None
    assert all(abs(t) <= np.deg2rad(0.2) for t in d.axis_tilt_rad.values()) and any(d.axis_tilt_rad.values())
    for name in d.axis_tilt_rad:
        assert abs(np.linalg.norm(d.axes[name]) - 1.0) < 1e-12
    assert set(np.round(d.inertia_scale, 12)) <= {0.85, 1.15}
    arm = make_arm(cfg)
    nominal = build_plant_robot(cfg)
    masses = [arm.robot.model.inertias[i].mass / nominal.model.inertias[i].mass for i in range(1, nominal.model.nbodies)]
    assert set(np.round(masses, 9)) <= {0.85, 1.15}


def test_friction_alone_scales_the_plant_friction() -> None:
    cfg = _cfg({"friction_rel": 0.3}, **{"simulator.plant": "mujoco"})
    arm = make_arm(cfg)
    d = arm.field
    assert d is not None
    from proprio.simulator.mujoco_arm import mujoco_joint_friction

    fc, fv = mujoco_joint_friction(cfg)  # the config's: the estimator's view
    act = arm.plant.coupling.act
    np.testing.assert_allclose(arm.plant.model.dof_frictionloss[act], fc * d.friction_scale[0])
    np.testing.assert_allclose(arm.plant.model.dof_damping[act], fv * d.friction_scale[1])


def test_frame_loss_is_what_the_decoder_counts() -> None:
    cfg = _cfg({"frame_loss": 0.01})
    rec = record(cfg, 1.0)
    assert rec.frames_dropped is not None and rec.ingest_counters is not None
    dropped = int(rec.frames_dropped.sum())
    lost = rec.ingest_counters["frames_lost"]
    assert dropped > 20
    # the decoder counts a loss when the joint's next frame comes: one lost in the last cycle is not seen yet
    assert dropped - len(cfg.joints) <= lost <= dropped
    assert rec.ingest_counters["duplicate"] == 0


def test_latency_and_jitter_delay_the_decoded_state() -> None:
    """Frames sampled at t reach the decoder at t + 0.2 ms + U(0, 1 ms): the cycle at t decodes the
    previous sample or the one before (some cycles get none, some two); none lost, none reordered."""
    cfg = _cfg({"can_latency_ms": 0.2, "can_jitter_ms": 1.0})
    rec = record(cfg, 0.5)
    assert rec.ingest_counters is not None
    assert rec.ingest_counters["frames_lost"] == 0 and rec.ingest_counters["duplicate"] == 0
    ref = record(_cfg(), 0.5)
    _same(rec, ref, TRUTH)
    # the decoded q at cycle k is the nominal recording's at k−1 or k−2 (the same sensors)
    k = np.arange(10, len(rec.t_s))
    one = np.all(rec.q_rad[k] == ref.q_rad[k - 1], axis=1)
    two = np.all(rec.q_rad[k] == ref.q_rad[k - 2], axis=1)
    per_joint_any = np.any(rec.q_rad[k] == ref.q_rad[k - 1], axis=1) | np.any(rec.q_rad[k] == ref.q_rad[k - 2], axis=1)
    assert per_joint_any.all()
    assert one.mean() > 0.01 and (one | two).mean() > 0.0


@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
def test_band_noise_is_low_passed() -> None:
    """Band-limited pressure noise only: its std is the configured one and it is correlated over
    the corner's time constant (white noise is not)."""
    ov = {"simulator.sensors.pressure_noise_pa": 0.0}
    cfg = _cfg({"band_pressure_noise_pa": 1e5, "band_corner_hz": 5.0}, **ov)
    rec, ref = record(cfg, 2.0), record(_cfg(None, **ov), 2.0)
    n = (rec.tau_m_nm[:, 0] - ref.tau_m_nm[:, 0]) / 4.0e-5  # Δp noise of j1 (Pa): √2 × 1e5 std
    assert 0.3e5 < np.std(n) < 3e5
    lag1 = np.corrcoef(n[:-1], n[1:])[0, 1]
    assert lag1 > 0.9


@pytest.mark.parametrize(
    "key",
    [
        "inertia_rel",
        "link_length_m",
        "joint_axis_rad",
        "encoder_offset_rad",
        "pressure_gain_rel",
        "anchor_m",
        "torque_constant_rel",
        "can_jitter_ms",
        "frame_loss",
    ],
)
def test_negative_sizes_are_config_errors(key: str) -> None:
    with pytest.raises(ConfigError) as e:
        _cfg({key: -0.001})
    assert f"simulator.field_errors.{key}" in str(e.value)


def test_the_draws_are_seeded_and_per_source() -> None:
    a = field.draw(_cfg({"encoder_offset_rad": 1e-3, "inertia_rel": 0.1}))
    b = field.draw(_cfg({"encoder_offset_rad": 1e-3}))
    c = field.draw(_cfg({"encoder_offset_rad": 1e-3}, **{"simulator.seed": 1}))
    assert a is not None and b is not None and c is not None
    np.testing.assert_array_equal(a.encoder_offset_rad, b.encoder_offset_rad)  # another source on: same draws
    assert not np.array_equal(b.encoder_offset_rad, c.encoder_offset_rad)


@pytest.mark.slow
@pytest.mark.parametrize("plant", ["builtin", "mujoco"])
def test_field_condition_in_a_quick_benchmark(plant: str) -> None:
    from proprio.bench.accuracy import run_benchmark

    res = run_benchmark(
        DEFAULT_YAML, quick=True, estimators=("momentum",), log=lambda s: None, overrides={"simulator.plant": plant}, conditions=("exact", "field"), seeds=2
    )
    assert set(res["conditions"]) == {"exact", "field"}
    f = res["conditions"]["field"]
    assert [s["seed"] for s in f["seeds"]] == [0, 1]
    assert "j1_azimuth" in f["seeds"][0]["errors"]["joints"]
    e, fm, w = res["conditions"]["exact"]["estimators"]["momentum"], f["estimators"]["momentum"], f["worst"]["momentum"]
    for m in ("steady_state_error_pct", "floor_pct", "rms_error_pct_of_peak"):
        assert isinstance(fm[m], float) and w[m] >= fm[m] - 1e-9
    runs = [s["estimators"]["momentum"]["steady_state_error_pct"] for s in f["seeds"]]
    assert fm["steady_state_error_pct"] == pytest.approx(np.mean(runs))
    # the field's errors add to the exact model's: its error is at least the exact condition's
    assert fm["rms_error_pct_of_peak"] >= e["rms_error_pct_of_peak"] - 0.5
    assert w["steady_state_error_pct"] >= e["steady_state_error_pct"] - 0.5


@pytest.mark.slow  # a subprocess or a long simulation: the full suite, not make check
def test_cli_validates_field_options() -> None:
    import subprocess
    import sys

    for bad, option in ((["--seeds", "0"], "--seeds"), (["--conditions", "field,field_psychic"], "--conditions")):
        r = subprocess.run([sys.executable, "-m", "proprio.cli", "bench", "accuracy", *bad], cwd=REPO, capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and option in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_the_bus_delivers_every_frame_in_the_cycle_it_arrives() -> None:
    from proprio.simulator.offline import SimulatedBus

    cfg = _cfg({"can_latency_ms": 0.2, "can_jitter_ms": 2.5})
    bus = SimulatedBus(cfg, 6)
    last = [-1.0] * 6
    seen = 0
    for k in range(500):
        t = k * 1e-3
        bus.send([(i, bytes([k % 256])) for i in range(6)], t)
        for i, _data, t_rx in bus.arrived(t):
            assert t - 1e-3 < t_rx <= t  # not held back behind a later frame
            assert t_rx >= last[i]  # a joint's frames in order
            last[i] = t_rx
            seen += 1
    assert seen > 6 * 495


@pytest.mark.slow
@pytest.mark.parametrize("robot, plant", [("pallet4", "builtin"), ("ur5", "mujoco")])
def test_identification_finds_the_current_offsets_the_field_plant_draws(robot: str, plant: str, tmp_path: Path) -> None:
    """The truth comes from the field module's draw, not from the identification: a drive whose
    current sensor reads i0 (A) too much reads k·i0 (N·m) too much (k the config's torque per
    ampere), at rest and in motion.  The fit's constant-torque column finds it on every joint
    (pallet4 on the builtin plant; UR5 brought by ``proprio init``, on MuJoCo), and the
    estimator built from the fit carries it.  (pallet4's MuJoCo plant identifies j2 and j3 badly
    with or without offsets: docs/accuracy.md.)"""
    from conftest import example_robot_urdf
    from proprio.bench.accuracy import identified_model
    from proprio.bringup.scaffold import init_robot
    from proprio.core.build import build_actuators
    from proprio.simulator.conditions import condition_models

    path = PALLET
    if robot == "ur5":
        path = Path(init_robot(example_robot_urdf("ur_description/urdf/ur5_robot.urdf"), tmp_path)["config"])
    cfg = _cfg({"current_offset_rel": 0.01}, path, **{"simulator.seed": 3, "simulator.plant": plant})
    draws = field.draw(cfg)
    assert draws is not None
    k = np.array([a.k for a in build_actuators(cfg)])  # type: ignore[attr-defined]
    expected_nm = k * draws.current_offset_a
    assert (np.abs(expected_nm) > 0.1).all(), expected_nm  # large enough to matter against each joint's friction
    plant_model = build_plant_robot(cfg)
    nominal = condition_models(cfg, plant_model, 0)["exact"]
    model, _ = identified_model(cfg, plant_model, nominal, 3, quick=True)
    err = model.friction.offset - expected_nm
    print(robot, plant, "identified", model.friction.offset.round(3).tolist(), "drawn", expected_nm.round(3).tolist())
    assert (np.abs(err) < 0.1 * np.abs(expected_nm) + 0.02 * np.abs(expected_nm).max()).all(), (model.friction.offset, expected_nm)
