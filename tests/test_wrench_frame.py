"""``estimator.wrench.frame``: the published wrench in the frame the user chose.

Ground truth is Pinocchio's spatial algebra (``pin.Force`` moved by ``SE3.act`` /
``actInv``), not the cross products of ``estimator/wrench.py``; the wire's frame byte says
which frame the pipeline published in.
"""

from __future__ import annotations

from dataclasses import replace

import can
import numpy as np
import pinocchio as pin
import pytest

from conftest import REPO
from proprio.core import build
from proprio.core.config import load_config
from proprio.core.config.schema import Config
from proprio.core.errors import ConfigError
from proprio.core.wire import FRAME_BASE, FRAME_NAMES, FRAME_TIP, FRAME_URDF, FRAME_WORLD_ALIGNED, decode_wrench, wrench_frame_id
from proprio.estimator.wrench import WrenchFrame
from proprio.recording.replay import ReplayEngine
from proprio.simulator.arm import SimulatedArm


def with_frame(cfg: Config, frame: str) -> Config:
    return replace(cfg, estimator=replace(cfg.estimator, wrench=replace(cfg.estimator.wrench, frame=frame)))


def expected(robot: object, data: pin.Data, q_tree: np.ndarray, wrench: np.ndarray, target: str) -> np.ndarray:
    """Pinocchio's own transform of the tip wrench (tip origin, world axes) into ``target``."""
    model = robot.model  # type: ignore[attr-defined]
    pin.framesForwardKinematics(model, data, q_tree)
    tip = data.oMf[robot.tip_frame_id]  # type: ignore[attr-defined]
    at_world_origin = pin.SE3(np.eye(3), tip.translation).act(pin.Force(wrench[:3], wrench[3:]))
    if target == "world_aligned":
        frame = pin.SE3(np.eye(3), tip.translation)
    elif target == "tip":
        frame = tip
    elif target == "base":
        frame = data.oMf[0]
    else:
        frame = data.oMf[model.getFrameId(target)]
    return np.asarray(frame.actInv(at_world_origin).vector)


@pytest.mark.parametrize(
    "config, frames",
    [
        ("grips6.yaml", ["world_aligned", "tip", "base", "forearm", "j3_elbow", "base_link"]),
        ("pallet4.yaml", ["tip", "base", "forearm", "crank", "coupler_end"]),  # crank, coupler: off the tip's chain
    ],
)
def test_each_frame_is_pinocchios_transform_of_the_tip_wrench(config: str, frames: list[str]) -> None:
    cfg = load_config(REPO / "configs" / config)
    robot = build.build_robot(cfg)
    rng = np.random.default_rng(7)
    q0 = np.array(cfg.simulator.initial_q_rad)
    truth_data = robot.new_data()
    for target in frames:
        stage = build.build_stage(with_frame(cfg, target), robot=robot)
        wm = stage.wrench_map
        frame = WrenchFrame(robot, wm.data, target)
        out = np.zeros(6)
        for _ in range(20):
            q = q0 + rng.normal(0.0, 0.4, q0.size)
            w = rng.normal(0.0, 100.0, 6)
            wm.update(q, np.zeros(q.size))  # places the tip (and its chain) at q, as in the cycle
            frame.express(q, w, out)
            q_tree = q if robot.G is None else robot.G @ q
            assert np.allclose(out, expected(robot, truth_data, q_tree, w, target), rtol=1e-9, atol=1e-9), (config, target)


def test_a_point_force_has_no_moment_at_the_tip_and_r_cross_f_at_the_base() -> None:
    """The physics in plain terms: a force through the tip point has no moment about it in any
    axes, and about the base the moment of the force along its line, p_tip × f."""
    cfg = load_config(REPO / "configs" / "grips6.yaml")
    robot = build.build_robot(cfg)
    wm = build.build_wrench_map(cfg, robot)
    q = np.array(cfg.simulator.initial_q_rad) + 0.2
    wm.update(q, np.zeros(q.size))
    f = np.array([10.0, -20.0, 30.0])
    w = np.concatenate([f, np.zeros(3)])
    tip, base = np.zeros(6), np.zeros(6)
    WrenchFrame(robot, wm.data, "tip").express(q, w, tip)
    WrenchFrame(robot, wm.data, "base").express(q, w, base)
    p_tip = wm.data.oMf[robot.tip_frame_id].translation
    assert np.allclose(tip[3:], 0.0, atol=1e-12) and np.isclose(np.linalg.norm(tip[:3]), np.linalg.norm(f))
    assert np.allclose(base[:3], f) and np.allclose(base[3:], np.cross(p_tip, f))


def test_an_unknown_frame_is_a_config_error_naming_the_key() -> None:
    cfg = load_config(REPO / "configs" / "grips6.yaml")
    with pytest.raises(ConfigError) as e:
        build.build_stage(with_frame(cfg, "no_such_link"))
    assert e.value.key == "estimator.wrench.frame" and "no_such_link" in str(e.value)


@pytest.mark.parametrize("target, frame_id", [("world_aligned", FRAME_WORLD_ALIGNED), ("tip", FRAME_TIP), ("base", FRAME_BASE), ("forearm", FRAME_URDF)])
def test_the_pipeline_publishes_in_the_frame_its_byte_names(target: str, frame_id: int) -> None:
    """The daemon's cycle (the replay engine runs the same pipeline): the wire's frame byte is
    the configured frame's, and the published wrench is the world-aligned one moved there."""
    cfg = load_config(REPO / "configs" / "grips6.yaml")
    assert wrench_frame_id(target) == frame_id and frame_id in FRAME_NAMES
    arm = SimulatedArm(cfg)
    engines = {t: ReplayEngine(with_frame(cfg, t)) for t in ("world_aligned", target)}
    period = 1.0 / cfg.gateway.rate_hz
    last = {}
    for k in range(400):
        frames, _ = arm.tick()
        now = 1000.0 + k * period
        for eng in engines.values():
            for fid, data in frames:
                eng.ingest.handle(can.Message(arbitration_id=fid, data=data, timestamp=now, is_extended_id=False))
            eng.pipeline.step(now + 0.0003, period, False, False)
        for t, eng in engines.items():
            _, wire, _ = eng.pipeline.pack(int((now + 0.0003) * 1e9))
            assert wire is not None
            last[t] = (decode_wrench(wire), eng)
    sample, eng = last[target]
    world, _ = last["world_aligned"]
    assert sample.frame_id == frame_id and world.frame_id == FRAME_WORLD_ALIGNED and sample.valid and world.valid
    w_world = np.array([*world.force_n, *world.torque_nm])
    stage = eng.stage
    moved = np.zeros(6)
    WrenchFrame(stage.robot, stage.wrench_map.data, target).express(eng.builder.q_rad, w_world, moved)
    assert np.allclose([*sample.force_n, *sample.torque_nm], moved, rtol=1e-9, atol=1e-9)
    if target != "world_aligned":
        assert np.allclose(stage.wrench, w_world) and not np.allclose(stage.wrench_out, stage.wrench)  # internal: world-aligned
