"""Contact and collision events (``estimator.contact``): levels, hysteresis, isolation, and the
detector in the daemon's pipeline on the simulated arm.

The isolation's ground truth is a force the plant applies on a known link (the benchmark's
``forearm_contact`` and ``upper_arm_contact``), not the isolator's own Jacobians.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import REPO
from proprio.core import build
from proprio.core.config import load_config
from proprio.core.config.schema import Config
from proprio.core.errors import ConfigError
from proprio.estimator.contact import COLLISION, CONTACT, NONE, ContactDetector, ContactIsolator
from proprio.simulator.offline import record, replay
from proprio.simulator.plants import make_arm
from proprio.simulator.scenarios import Scenario, scenario_set


def detector(n: int = 2, debounce: int = 3) -> ContactDetector:
    return ContactDetector(
        tuple(f"j{i}" for i in range(n)), np.full(n, 10.0), np.full(n, 30.0), np.full(6, 5.0), np.full(6, 15.0), release_ratio=0.5, debounce_cycles=debounce
    )


def test_levels_need_the_debounce_and_leave_below_the_release() -> None:
    det = detector()
    w = np.zeros(6)
    tau = np.array([12.0, 0.0])  # above contact (10), below collision (30)
    assert [det.update(k * 1e-3, np.zeros(2), tau, w) for k in range(2)] == [0, 0]  # two cycles: not yet
    assert det.update(2e-3, np.zeros(2), tau, w) == 1
    (ev,) = det.events
    assert (ev.source, ev.name, ev.level, ev.previous, ev.value, ev.time_s) == ("joint", "j0", CONTACT, NONE, 12.0, 2e-3)
    det.events.clear()
    tau[0] = 6.0  # below the threshold, above its release (5): still in contact (no chatter)
    assert det.update(3e-3, np.zeros(2), tau, w) == 0 and det.joint_level[0] == CONTACT
    tau[0] = -40.0  # the sign does not matter; collision after its debounce
    assert [det.update(k * 1e-3, np.zeros(2), tau, w) for k in range(4, 7)] == [0, 0, 1]
    assert det.events[-1].level == COLLISION and det.events[-1].previous == CONTACT and det.max_level() == COLLISION
    tau[0] = 4.0  # below both releases (15 and 5): straight to none
    assert det.update(7e-3, np.zeros(2), tau, w) == 1 and det.events[-1].level == NONE and det.events[-1].previous == COLLISION


def test_a_short_spike_is_no_event_and_axes_have_their_own_levels() -> None:
    det = detector(debounce=3)
    tau = np.zeros(2)
    w = np.zeros(6)
    for k in range(20):  # a 2-cycle spike every 4 cycles never holds for 3
        w[2] = 50.0 if k % 4 < 2 else 0.0
        det.update(k * 1e-3, np.zeros(2), tau, w)
    assert det.events == [] and det.max_level() == NONE
    w[2] = -20.0
    for k in range(3):
        det.update(1.0 + k * 1e-3, np.zeros(2), tau, w)
    (ev,) = det.events
    assert (ev.source, ev.name, ev.level) == ("axis", "fz", COLLISION)  # straight to collision: both levels crossed
    assert det.release_all(2.0) == 1 and det.events[-1].level == NONE and det.max_level() == NONE


def test_isolation_finds_a_point_force_on_each_link_of_a_serial_arm() -> None:
    """τ = J_pᵀ f for a force at a known point of each link (Pinocchio's Jacobian at that point):
    the isolator names the link, at random poses and directions whose torques load every joint
    up to that link well above the friction band, and on a link that loads four joints or more
    finds the point and the force."""
    cfg = load_config(REPO / "configs" / "grips6.yaml")
    robot = build.build_robot(cfg)
    fc = np.maximum(build.build_friction(cfg).fc, 0.1)
    iso = ContactIsolator(robot, fc)
    model, data = robot.model, robot.new_data()
    rng = np.random.default_rng(3)
    q0 = np.array(cfg.simulator.initial_q_rad)
    tried = pointed = 0
    for body, j, segs in iso.links:
        a, b = segs[0]
        if np.linalg.norm(b - a) < 0.05:  # a short link: a point force there is a wrist's job
            continue
        for _ in range(30):
            q = q0 + rng.normal(0.0, 0.3, q0.size)
            p_local = a + rng.uniform(0.2, 0.8) * (b - a)
            f = rng.normal(0.0, 1.0, 3) * 400.0
            pin.computeJointJacobians(model, data, q)
            jac = pin.getFrameJacobian(model, data, j, pin.SE3(np.eye(3), p_local), pin.LOCAL_WORLD_ALIGNED)[:3]
            tau = jac.T @ f
            loaded = np.abs(jac).max(axis=0) > 1e-9
            if not loaded[j - 1] or not (np.abs(tau[loaded]) > 3.0 * fc[loaded]).all():
                # a joint the link loads barely feels it, or its own joint not at all (a force
                # through the tool's roll axis reads as one on the link before): ambiguous
                continue
            found = iso.isolate(q, tau, 3.0 * fc)
            assert found is not None
            link, p_world, f_fit = found
            assert link == body, (body, link, tau)
            if loaded.sum() >= 4:  # the point and the force are determined: the ones applied
                assert p_world is not None and f_fit is not None
                assert np.linalg.norm(p_world - data.oMi[j].act(p_local)) < 0.1 * np.linalg.norm(b - a) + 1e-3, (body, p_world)
                assert np.linalg.norm(f_fit - f) < 0.03 * np.linalg.norm(f), (body, f_fit, f)
                pointed += 1
            else:
                assert p_world is None and f_fit is None  # fewer equations than unknowns: not claimed
            tried += 1
    assert tried >= 20 and pointed >= 5, (tried, pointed)


@pytest.mark.parametrize(
    "overrides, key",
    [
        ({"estimator.contact.joint_contact_nm": [1.0, 2.0]}, "joint_contact_nm"),
        ({"estimator.contact.axis_contact": [1.0] * 5}, "axis_contact"),
        ({"estimator.contact.joint_contact_nm": [1.0] * 6, "estimator.contact.joint_collision_nm": [0.5] * 6}, "joint_collision_nm"),
        ({"estimator.contact.collision_friction_factor": 2.0}, "collision_friction_factor"),
    ],
)
def test_contact_config_errors_name_the_key(overrides: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as e:
        load_config(REPO / "configs" / "grips6.yaml", overrides)
    assert e.value.key == f"estimator.contact.{key}"


def _body_scenario(cfg: Config, name: str) -> Scenario:
    return next(s for s in scenario_set(cfg, hold_s=1.0, which="contacts") if s.name == name)


def _play(path: str, sc: Scenario, overrides: dict[str, object] | None = None) -> tuple[Config, object, object, object]:
    cfg = load_config(REPO / "configs" / path, {**(overrides or {}), **sc.overrides(), "simulator.seed": 0})

    def hook(k: int, t: float, a: object) -> None:
        bf = sc.body_force
        if bf is None:
            return
        if k == 0:
            a.body_force_at(bf.frame, np.array(bf.offset_m))  # type: ignore[attr-defined]
        a.body_force_n[:] = bf.at(t)  # type: ignore[attr-defined]

    arm = make_arm(cfg)
    rec = record(cfg, sc.duration_s, arm, hook)
    stage = build.build_stage(cfg)
    return cfg, rec, replay(stage, rec), stage


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["forearm_contact", "upper_arm_contact"])
def test_a_body_contact_is_detected_after_the_observers_lag_and_isolated_on_its_link(scenario: str) -> None:
    """grips6's plant pushed on its forearm (upper arm), the force ramped in over 0.3 s: no event
    before the force, then a joint contact, isolated on the pushed link.  On a ramp the
    momentum observer's first-order lag 1/K delays the crossing by about 1/K (17 ms at the
    shipped K = 60 /s) plus the debounce; at K = 150 /s the same contact is found within
    10 ms."""
    from proprio.bench.contact import score_contacts

    base = load_config(REPO / "configs" / "grips6.yaml")
    sc = _body_scenario(base, scenario)
    for gain, bound_ms in ((60.0, 1e3 / 60.0 + base.estimator.contact.debounce_ms + 3.0), (150.0, 10.0)):
        cfg, rec, run, stage = _play("grips6.yaml", sc, {"estimator.momentum.gain_per_s": gain})
        s = score_contacts(sc, cfg, rec, run, stage)  # type: ignore[arg-type]
        assert s is not None and s["onset_s"] is not None and s["onset_s"] >= sc.body_force.on_s  # type: ignore[union-attr]
        assert s["false_positives"] == 0 and s["detected"] and s["delay_ms"] <= bound_ms, (gain, s)
        assert s["link_correct"], (gain, s)


@pytest.mark.slow
def test_pallet4s_body_contacts_stay_below_what_its_friction_hides_and_raise_no_alarm() -> None:
    """pallet4's 800 N on the forearm (upper arm) loads its joints less than three times their
    Coulomb friction (150 N·m on the shoulder and the drive): below the default levels, which
    sit above what friction can hide at rest.  The detector stays silent (no false alarm),
    and the benchmark counts these as below the level, not as missed."""
    from proprio.bench.contact import score_contacts, summary

    base = load_config(REPO / "configs" / "pallet4.yaml")
    scores = []
    for name in ("forearm_contact", "upper_arm_contact"):
        sc = _body_scenario(base, name)
        cfg, rec, run, stage = _play("pallet4.yaml", sc)
        s = score_contacts(sc, cfg, rec, run, stage)  # type: ignore[arg-type]
        assert s is not None and s["loaded"] and s["onset_s"] is None and s["false_positives"] == 0 and not s["detected"], s
        levels = build.build_contact_detector(cfg, stage).joints.thresholds[CONTACT]  # type: ignore[union-attr]
        assert (np.abs(rec.tau_ext_true).max(axis=0) < levels).all()  # type: ignore[attr-defined]
        scores.append(s)
    assert summary(scores)["below_level"] == 2 and summary(scores)["missed"] == 0
