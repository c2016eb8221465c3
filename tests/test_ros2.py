"""ROS 2 without a bridge (core/ros2.py, core/ros2_cdr.py), checked against peers nobody here wrote.

- The CDR encoders against ``rosbags``' serializer, byte for byte, on random messages.
- A Zenoh subscriber on rmw_zenoh's exact key expressions (built here from the format in
  rmw_zenoh's design document, not by the module) decodes every sample with ``rosbags``'
  deserializer, and the attachment with the layout rmw_zenoh's ``attachment_helpers.cpp`` writes.
- The liveliness tokens parse field by field against the design document's format, and the GID
  is XXH3-128 of the token as rmw_zenoh computes it (checked against an independent reference
  value for a fixed token).
- (tests/test_e2e.py) The daemon with ``gateway.ros2.enabled`` publishes a wrench equal to its
  native ``P/wrench``.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import DEFAULT_YAML, free_port
from proprio.core.config import load_config
from proprio.core.config.schema import Config
from proprio.core.errors import ConfigError
from proprio.core.ros2 import Ros2Topics, gid_of, ros2_names
from proprio.core.ros2_cdr import JointStateCdr, WrenchStampedCdr, typestore
from proprio.core.zenoh_io import has_subscribers, open_session

WRENCH_TYPE = "geometry_msgs::msg::dds_::WrenchStamped_"
WRENCH_HASH = "RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77"  # rmw_zenoh's key for WrenchStamped (rosidl, Jazzy)
JOINT_STATE_HASH = "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
BOOL_HASH = "RIHS01_feb91e995ff9ebd09c0cb3d2aed18b11077585839fb5db80193b62d74528f6c9"


def _ros_cfg(**ros2: Any) -> Config:
    cfg = load_config(DEFAULT_YAML)
    cfg = replace(cfg, estimator=replace(cfg.estimator, wrench=replace(cfg.estimator.wrench, frame="tip")))
    return replace(cfg, gateway=replace(cfg.gateway, ros2=replace(cfg.gateway.ros2, enabled=True, **ros2)))


# ------------------------------------------------------------------------------ CDR
names = st.lists(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_0123456789", min_size=1, max_size=12), min_size=0, max_size=8)
f64 = st.floats(allow_nan=False, allow_infinity=False, width=64)


@pytest.mark.compute
@settings(max_examples=150, deadline=None)
@given(frame=st.text(alphabet="abcdefghij_/0123", max_size=20), stamp=st.integers(0, 2**62), w=st.lists(f64, min_size=6, max_size=6))
def test_the_wrench_encoder_is_rosbags_serializer(frame: str, stamp: int, w: list[float]) -> None:
    t = typestore().types
    sec, nsec = divmod(stamp, 1_000_000_000)
    sec = sec % 2**31
    msg = t["geometry_msgs/msg/WrenchStamped"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame),
        wrench=t["geometry_msgs/msg/Wrench"](
            force=t["geometry_msgs/msg/Vector3"](x=w[0], y=w[1], z=w[2]), torque=t["geometry_msgs/msg/Vector3"](x=w[3], y=w[4], z=w[5])
        ),
    )
    ours = bytes(WrenchStampedCdr(frame).pack(sec * 1_000_000_000 + nsec, np.array(w)))
    assert ours == bytes(typestore().serialize_cdr(msg, "geometry_msgs/msg/WrenchStamped"))


@pytest.mark.compute
@settings(max_examples=150, deadline=None)
@given(joint_names=names, data=st.data())
def test_the_joint_state_encoder_is_rosbags_serializer(joint_names: list[str], data: Any) -> None:
    n = len(joint_names)
    arrays = [np.array(data.draw(st.lists(f64, min_size=n, max_size=n))) for _ in range(3)]
    t = typestore().types
    msg = t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=12, nanosec=345), frame_id=""),
        name=joint_names,
        position=arrays[0],
        velocity=arrays[1],
        effort=arrays[2],
    )
    ours = bytes(JointStateCdr(joint_names).pack(12_000_000_345, *arrays))
    assert ours == bytes(typestore().serialize_cdr(msg, "sensor_msgs/msg/JointState"))
    # τ̂ext's message: effort only, position and velocity empty
    msg = t["sensor_msgs/msg/JointState"](header=msg.header, name=joint_names, position=np.zeros(0), velocity=np.zeros(0), effort=arrays[2])
    ours = bytes(JointStateCdr(joint_names, fields=("effort",)).pack(12_000_000_345, arrays[2]))
    assert ours == bytes(typestore().serialize_cdr(msg, "sensor_msgs/msg/JointState"))


# ------------------------------------------------------------------------------ names and tokens
@pytest.mark.compute
def test_a_second_reader_decodes_the_messages() -> None:
    """mcap-ros2-support's decoder, built from the ros2msg definition text (what a recording's
    schema carries), reads the per-cycle messages."""
    from mcap_ros2._dynamic import generate_dynamic

    from proprio.core.ros2_cdr import message_definition

    wd = generate_dynamic("geometry_msgs/msg/WrenchStamped", message_definition("geometry_msgs/msg/WrenchStamped"))["geometry_msgs/msg/WrenchStamped"]
    m = wd(bytes(WrenchStampedCdr("tool0").pack(3_000_000_007, np.arange(6.0) - 2.5)))
    assert m.header.frame_id == "tool0" and (m.header.stamp.sec, m.header.stamp.nanosec) == (3, 7)
    assert (m.wrench.force.x, m.wrench.torque.z) == (-2.5, 2.5)
    jd = generate_dynamic("sensor_msgs/msg/JointState", message_definition("sensor_msgs/msg/JointState"))["sensor_msgs/msg/JointState"]
    j = jd(bytes(JointStateCdr(["a", "bb"]).pack(1, np.array([1.0, 2.0]), np.array([3.0, 4.0]), np.array([5.0, 6.0]))))
    assert list(j.name) == ["a", "bb"] and list(j.effort) == [5.0, 6.0]


@pytest.mark.compute
def test_a_gid_is_xxh3_128_of_its_token() -> None:
    """rmw_zenoh: XXH3-128 (seed 0) of the liveliness key, low 64 bits first: a fixed value for a
    fixed token, so another hash variant or byte order fails."""
    tok = "@ros2_lv/0/2030f174df20ee4a033c21ec3749f31/0/1/MP/%/%/my_node/%proprio%wrench/geometry_msgs::msg::dds_::WrenchStamped_/RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77/::,10:,:,:,,"
    assert gid_of(tok).hex() == "c810abfe5e3d17ad6e65a45ba6829f26"


@pytest.mark.compute
@pytest.mark.parametrize(
    "key, value, match",
    [
        ("namespace", "proprio", "absolute"),
        ("namespace", "/pro prio", "not a ROS 2 name"),
        ("namespace", "/a//b", "not a ROS 2 name"),
        ("node_name", "a/b", "no '/'"),
        ("node_name", "9node", "not a ROS 2 name"),
    ],
)
def test_a_wrong_ros_name_is_a_config_error(key: str, value: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match) as e:
        ros2_names(_ros_cfg(**{key: value}))
    assert e.value.key == f"gateway.ros2.{key}"


@pytest.mark.compute
def test_the_world_aligned_frame_needs_a_frame_id() -> None:
    cfg = load_config(DEFAULT_YAML)
    cfg = replace(cfg, gateway=replace(cfg.gateway, ros2=replace(cfg.gateway.ros2, enabled=True)))
    with pytest.raises(ConfigError) as e:
        ros2_names(cfg)
    assert e.value.key == "gateway.ros2.frame_id"
    cfg = replace(cfg, gateway=replace(cfg.gateway, ros2=replace(cfg.gateway.ros2, frame_id="world")))
    assert ros2_names(cfg).frame_id == "world"


def _parse_token(key: str) -> dict[str, str]:
    """A liveliness key split as rmw_zenoh's design document lists its fields."""
    parts = key.split("/")
    fields = ["admin", "domain", "zid", "nid", "id", "kind", "enclave", "namespace", "node", "topic", "type", "hash", "qos"]
    return dict(zip(fields, parts))


def _qos(s: str) -> dict[str, str]:
    """rmw_zenoh's QoS key: reliability:durability:history,depth:deadline:lifespan:liveliness."""
    rel, dur, hist, deadline, lifespan, live = s.split(":")
    kind, depth = hist.split(",")
    return {"reliability": rel, "durability": dur, "history": kind, "depth": depth, "deadline": deadline, "lifespan": lifespan, "liveliness": live}


@pytest.fixture
def sessions() -> Any:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    pub = open_session("peer", [ep], [])
    sub = open_session("peer", [], [ep])
    try:
        yield pub, sub
    finally:
        sub.close()
        pub.close()


def _wait(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def test_topics_keys_attachments_and_tokens(sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    pub_s, sub_s = sessions
    cfg = _ros_cfg(domain_id=7, joint_rate_hz=0.0)
    n = len(cfg.joints)
    got: dict[str, list[tuple[bytes, bytes | None]]] = {"wrench": [], "valid": [], "joints": [], "tau": []}

    def keep(name: str) -> Callable[[zenoh.Sample], None]:
        def on(s: zenoh.Sample) -> None:
            att = s.attachment
            got[name].append((s.payload.to_bytes(), att.to_bytes() if att is not None else None))

        return on

    # the keys as rmw_zenoh's design document writes them: <domain>/<topic>/<DDS type>/<hash>
    subs = [
        sub_s.declare_subscriber(f"7/proprio/wrench/{WRENCH_TYPE}/{WRENCH_HASH}", keep("wrench")),
        sub_s.declare_subscriber(f"7/proprio/wrench_valid/std_msgs::msg::dds_::Bool_/{BOOL_HASH}", keep("valid")),
        sub_s.declare_subscriber(f"7/proprio/joint_states/sensor_msgs::msg::dds_::JointState_/{JOINT_STATE_HASH}", keep("joints")),
        sub_s.declare_subscriber(f"7/proprio/tau_ext/sensor_msgs::msg::dds_::JointState_/{JOINT_STATE_HASH}", keep("tau")),
    ]
    tokens: list[str] = []
    lv = sub_s.liveliness().declare_subscriber("@ros2_lv/7/**", lambda s: tokens.append(str(s.key_expr)), history=True)
    ros = Ros2Topics(cfg, pub_s, list(cfg.joint_names))
    try:
        _wait(lambda: len(tokens) >= 6, 5.0, "the node's and five publishers' liveliness tokens")
        watched = (ros.wrench, ros.wrench_valid, ros.joint_states, ros.tau_ext)
        _wait(lambda: all(has_subscribers(p.pub) for p in watched), 5.0, "the subscribers' declarations at the publishers")
        rng = np.random.default_rng(0)
        sent = []
        taus = []
        t0 = time.time_ns()
        for k in range(20):
            w = rng.normal(0.0, 50.0, 6)
            valid = k not in (5, 6)
            tau = rng.normal(size=n)
            ros.cycle(valid, t0 + k * 1_000_000, t0 + k * 1_000_000 + 500, w, rng.normal(size=n), rng.normal(size=n), rng.normal(size=n), tau)
            if valid:
                sent.append((t0 + k * 1_000_000, w))
                taus.append(tau)
        _wait(lambda: len(got["wrench"]) >= len(sent) and len(got["joints"]) >= 20 and len(got["tau"]) >= len(taus), 5.0, "every sample")
    finally:
        ros.close()
        lv.undeclare()
        for s in subs:
            s.undeclare()

    ts = typestore()
    # every valid wrench, in order, decoded by rosbags; the invalid ones not published
    assert len(got["wrench"]) == len(sent)
    for k, ((payload, att), (stamp, w)) in enumerate(zip(got["wrench"], sent)):
        m = ts.deserialize_cdr(payload, "geometry_msgs/msg/WrenchStamped")
        assert m.header.frame_id == cfg.robot.tip_frame
        assert m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec == stamp
        f, tq = m.wrench.force, m.wrench.torque
        assert (f.x, f.y, f.z, tq.x, tq.y, tq.z) == tuple(w)
        # the attachment: int64 seq (from 1), int64 source timestamp, LEB128 length 16, the GID
        assert att is not None and len(att) == 33
        seq, src_ns, gid_len = struct.unpack_from("<qqB", att, 0)
        assert seq == k + 1 and gid_len == 16 and src_ns == stamp + 500
        assert att[17:] == ros.wrench.gid
    # validity: true, false (sample 5), true again (sample 7): on each change only
    assert [ts.deserialize_cdr(p, "std_msgs/msg/Bool").data for p, _ in got["valid"]] == [True, False, True]
    js = ts.deserialize_cdr(got["joints"][0][0], "sensor_msgs/msg/JointState")
    assert list(js.name) == list(cfg.joint_names) and len(js.position) == n
    # τ̂ext: valid samples only, effort alone
    assert len(got["tau"]) == len(taus)
    for (p, _), tau in zip(got["tau"], taus):
        tm = ts.deserialize_cdr(p, "sensor_msgs/msg/JointState")
        assert list(tm.effort) == list(tau) and len(tm.position) == 0 and len(tm.velocity) == 0

    # the liveliness tokens, field by field (design document: @ros2_lv/<domain>/<zid>/<nid>/<id>/<kind>/...)
    zid = str(pub_s.info.zid())
    parsed = [_parse_token(t) for t in tokens]
    node = [p for p in parsed if p["kind"] == "NN"]
    assert len(node) == 1 and node[0] == {
        "admin": "@ros2_lv",
        "domain": "7",
        "zid": zid,
        "nid": "0",
        "id": "0",
        "kind": "NN",
        "enclave": "%",
        "namespace": "%proprio",
        "node": "proprio_gateway",
    }
    pubs = {p["topic"]: p for p in parsed if p["kind"] == "MP"}
    assert set(pubs) == {"%proprio%wrench", "%proprio%wrench_valid", "%proprio%joint_states", "%proprio%tau_ext", "%diagnostics"}
    w = pubs["%proprio%wrench"]
    assert (w["domain"], w["zid"], w["nid"], w["enclave"], w["namespace"], w["node"]) == ("7", zid, "0", "%", "%proprio", "proprio_gateway")
    assert (w["type"], w["hash"]) == (WRENCH_TYPE, WRENCH_HASH)
    assert _qos(w["qos"]) == {"reliability": "2", "durability": "", "history": "", "depth": "1", "deadline": ",", "lifespan": ",", "liveliness": ",,"}
    assert len({p["id"] for p in pubs.values()}) == 5 and "0" not in {p["id"] for p in pubs.values()}
    assert ros.wrench.gid == gid_of(next(t for t in tokens if "%proprio%wrench/" in t))
