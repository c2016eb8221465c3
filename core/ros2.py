"""ROS 2 without a bridge: the gateway's topics as rmw_zenoh publishes them (docs/ros2.md).

rmw_zenoh (ROS 2's Zenoh RMW) puts a topic's messages on the key expression
``<domain_id>/<topic without its leading slash>/<DDS type name>/<type hash>``, CDR-encoded,
each with an attachment, and declares liveliness tokens for its nodes and publishers, which is
how ``ros2 topic list`` discovers them. This module does the same on the gateway's own Zenoh
session, so a ROS 2 machine running rmw_zenoh sees the topics with no bridge process.

The attachment is rmw_zenoh's since Jazzy 0.2.4, Kilted, Rolling 0.6.0 and Humble 0.1.2 (the
positional form; the keyed form of earlier 1.x releases is not written): int64 sequence number
(per publisher, from 1), int64 source timestamp (ns since the Unix epoch), the GID's length (one
byte, 16, the LEB128 varint zenoh-ext writes) and the 16-byte GID, all little-endian. The GID
is, as rmw_zenoh derives it, the XXH3-128 hash of the publisher's liveliness key expression
(low 64 bits first).

Liveliness tokens: the node
``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>`` and each publisher
``@ros2_lv/<domain>/<zid>/<nid>/<eid>/MP/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>``,
every name with ``/`` written ``%`` (``%`` alone: none), the QoS as rmw_zenoh encodes it.
Every publisher here is best effort, keep last 1, volatile (``2::,1:,:,:,,``): what a haptic
consumer wants, and what a plain Zenoh put serves (a transient-local one needs rmw_zenoh's
publication cache).
"""

from __future__ import annotations

import re
import struct
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import xxhash
import zenoh
from numpy.typing import NDArray

from proprio.core.config.schema import Config
from proprio.core.errors import ConfigError
from proprio.core.ros2_cdr import (
    BOOL,
    DIAGNOSTIC_ARRAY,
    JOINT_STATE,
    WRENCH_STAMPED,
    JointStateCdr,
    WrenchStampedCdr,
    bool_cdr,
    dds_type_name,
    serialize,
    type_hash,
    typestore,
)
from proprio.estimator.urdf import parse_urdf, urdf_joints

ADMIN_SPACE = "@ros2_lv"
QOS_BEST_EFFORT_KEEP_LAST_1 = "2::,1:,:,:,,"  # reliability 2 (best effort), depth 1; the rest rmw_zenoh's defaults
GID_SIZE = 16
ATTACHMENT = struct.Struct("<qqB")  # sequence number, source timestamp, GID length; then the GID

_NAME_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def mangle(name: str) -> str:
    """rmw_zenoh's name mangling in liveliness keys: every ``/`` becomes ``%`` (so ``/`` is ``%``)."""
    return name.replace("/", "%")


def _check_name(key: str, name: str, absolute: bool) -> None:
    """A ROS 2 name (REP 144 rules as rcl checks them): tokens of letters, digits and ``_`` not
    starting with a digit, separated by single ``/``."""
    body = name[1:] if name.startswith("/") else name
    if absolute and not name.startswith("/"):
        raise ConfigError(key, f"{name!r} must be absolute (start with '/')")
    if body == "" and absolute:
        return  # the root namespace
    tokens = body.split("/")
    if any(not _NAME_TOKEN.fullmatch(t) for t in tokens):
        raise ConfigError(key, f"{name!r} is not a ROS 2 name: tokens of letters, digits and '_', not starting with a digit, separated by single '/'")


def resolve_topic(namespace: str, name: str) -> str:
    """The fully qualified name of ``name`` in ``namespace``."""
    if name.startswith("/"):
        return name
    return ("" if namespace == "/" else namespace) + "/" + name


def ros_frame_id(cfg: Config) -> str:
    """``header.frame_id`` of the wrench: ``gateway.ros2.frame_id``, or the TF frame the wrench is
    expressed in (``estimator.wrench.frame``); ConfigError when that is no TF frame."""
    r = cfg.gateway.ros2
    if r.frame_id:
        return r.frame_id
    frame = cfg.estimator.wrench.frame
    if frame == "world_aligned":
        raise ConfigError(
            "gateway.ros2.frame_id",
            "the wrench is expressed at the tip origin in world axes (estimator.wrench.frame: world_aligned), which is no TF frame: set estimator.wrench.frame to tip, base or a URDF frame, or name the frame here",
        )
    if frame == "tip":
        return cfg.robot.tip_frame
    if frame == "base":
        return _root_link(cfg)
    return frame


def _root_link(cfg: Config) -> str:
    """The URDF's root link (the base frame's name as TF knows it): the parent of the first joint
    in kinematic order, or the only link of a URDF without joints."""
    root = parse_urdf(cfg.robot.urdf)
    joints = urdf_joints(root, str(cfg.robot.urdf))
    if joints:
        return joints[0].parent
    link = root.find("link")
    return link.get("name", "") if link is not None else ""


@dataclass(frozen=True)
class Ros2Names:
    """The resolved names of ``gateway.ros2`` (every one checked)."""

    namespace: str
    node: str
    wrench: str
    wrench_valid: str
    joint_states: str
    tau_ext: str
    diagnostics: str
    frame_id: str


def ros2_names(cfg: Config) -> Ros2Names:
    r = cfg.gateway.ros2
    _check_name("gateway.ros2.namespace", r.namespace, absolute=True)
    if "/" in r.node_name:
        raise ConfigError("gateway.ros2.node_name", f"{r.node_name!r}: a node name has no '/'")
    _check_name("gateway.ros2.node_name", r.node_name, absolute=False)
    topics = {}
    for field in ("wrench", "wrench_valid", "joint_states", "tau_ext", "diagnostics"):
        name = getattr(r.topics, field)
        _check_name(f"gateway.ros2.topics.{field}", name, absolute=False)
        topics[field] = resolve_topic(r.namespace, name)
    if len(set(topics.values())) != len(topics):
        raise ConfigError("gateway.ros2.topics", f"two topics share a name: {topics}")
    return Ros2Names(r.namespace, r.node_name, frame_id=ros_frame_id(cfg), **topics)


def data_key(domain_id: int, topic: str, msgtype: str) -> str:
    """rmw_zenoh's key expression of a topic's data."""
    return f"{domain_id}/{topic.strip('/')}/{dds_type_name(msgtype)}/{type_hash(msgtype)}"


def node_token(domain_id: int, zid: str, node_id: int, namespace: str, node: str, enclave: str = "/") -> str:
    return f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{node_id}/NN/{mangle(enclave)}/{mangle(namespace)}/{mangle(node)}"


def publisher_token(
    domain_id: int, zid: str, node_id: int, entity_id: int, namespace: str, node: str, topic: str, msgtype: str, qos: str, enclave: str = "/"
) -> str:
    return (
        f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{entity_id}/MP/{mangle(enclave)}/{mangle(namespace)}/{mangle(node)}"
        f"/{mangle(topic)}/{mangle(dds_type_name(msgtype))}/{mangle(type_hash(msgtype))}/{qos}"
    )


def gid_of(token: str) -> bytes:
    """A publisher's GID as rmw_zenoh derives it: XXH3-128 of its liveliness key, low half first."""
    return int(xxhash.xxh3_128(token.encode()).intdigest()).to_bytes(GID_SIZE, "little")


class Ros2Publisher:
    """One topic: its Zenoh publisher, liveliness token and attachment (one preallocated buffer)."""

    def __init__(self, session: zenoh.Session, domain_id: int, zid: str, node_id: int, entity_id: int, names: Ros2Names, topic: str, msgtype: str) -> None:
        self.topic = topic
        self.msgtype = msgtype
        self.key = data_key(domain_id, topic, msgtype)
        self.token_key = publisher_token(domain_id, zid, node_id, entity_id, names.namespace, names.node, topic, msgtype, QOS_BEST_EFFORT_KEEP_LAST_1)
        self.gid = gid_of(self.token_key)
        # batched (express=False): an express put costs the cycle ~24 µs here, a batched one ~5
        self.pub = session.declare_publisher(self.key, congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME, express=False)
        self.token = session.liveliness().declare_token(self.token_key)
        self.attachment = bytearray(ATTACHMENT.size + GID_SIZE)
        self.attachment[ATTACHMENT.size :] = self.gid
        self.seq = 0
        self.puts = 0

    def put(self, payload: bytes | bytearray, source_time_ns: int) -> None:
        self.seq += 1
        ATTACHMENT.pack_into(self.attachment, 0, self.seq, source_time_ns, GID_SIZE)
        self.pub.put(payload, attachment=self.attachment)  # zenoh copies a bytearray: no bytes() of our own
        self.puts += 1

    def undeclare(self) -> None:
        for obj in (self.token, self.pub):
            try:
                obj.undeclare()
            except Exception:  # the session may be closing: nothing is left to release
                pass


class Ros2Topics:
    """The gateway's ROS 2 node on its Zenoh session: the wrench, its validity, the joint state,
    τ̂ext and the diagnostics (``gateway.ros2``)."""

    NODE_ID = 0

    def __init__(self, cfg: Config, session: zenoh.Session, joint_names: list[str]) -> None:
        r = cfg.gateway.ros2
        self.names = names = ros2_names(cfg)
        self.domain_id = r.domain_id
        self.zid = str(session.info.zid())
        self.node_token_key = node_token(r.domain_id, self.zid, self.NODE_ID, names.namespace, names.node)
        self.node_token = session.liveliness().declare_token(self.node_token_key)
        ids = iter(range(1, 100))

        def pub(topic: str, msgtype: str) -> Ros2Publisher:
            return Ros2Publisher(session, r.domain_id, self.zid, self.NODE_ID, next(ids), names, topic, msgtype)

        self.wrench = pub(names.wrench, WRENCH_STAMPED)
        self.wrench_valid = pub(names.wrench_valid, BOOL)
        self.joint_states = pub(names.joint_states, JOINT_STATE)
        self.tau_ext = pub(names.tau_ext, JOINT_STATE)
        self.diagnostics = pub(names.diagnostics, DIAGNOSTIC_ARRAY)
        self.publishers = [self.wrench, self.wrench_valid, self.joint_states, self.tau_ext, self.diagnostics]
        self.wrench_cdr = WrenchStampedCdr(names.frame_id)
        self.joint_cdr = JointStateCdr(list(joint_names))
        self.tau_cdr = JointStateCdr(list(joint_names), fields=("effort",))
        self.joint_period_ns = int(1e9 / r.joint_rate_hz) if r.joint_rate_hz > 0 else 0
        self._next_joint_ns = 0
        self._valid: bool | None = None

    def cycle(
        self,
        valid: bool,
        sample_ns: int,
        publish_ns: int,
        wrench: NDArray[np.float64] | None,
        q: NDArray[np.float64],
        dq: NDArray[np.float64],
        tau_m: NDArray[np.float64],
        tau_ext: NDArray[np.float64] | None,
    ) -> None:
        """The cycle's messages, after the native ones are out. ``wrench`` None: this process
        does not estimate (split wiring); an invalid sample's wrench and τ̂ext are not published
        (a ROS consumer cannot take them for values), the validity topic says so on each change."""
        if wrench is not None:
            if valid:
                self.wrench.put(self.wrench_cdr.pack(sample_ns, wrench), publish_ns)
            if valid is not self._valid:
                self._valid = valid
                self.wrench_valid.put(bool_cdr(valid), publish_ns)
        if publish_ns >= self._next_joint_ns:
            self._next_joint_ns = publish_ns + self.joint_period_ns
            self.joint_states.put(self.joint_cdr.pack(sample_ns, q, dq, tau_m), publish_ns)
            if valid and tau_ext is not None:
                self.tau_ext.put(self.tau_cdr.pack(sample_ns, tau_ext), publish_ns)

    def status(self, status: dict[str, Any], publish_ns: int | None = None) -> None:
        """The status as a DiagnosticArray (once per status period), and the validity again."""
        now = time.time_ns() if publish_ns is None else publish_ns
        self.diagnostics.put(diagnostic_array(status, now, self.names.node), now)
        if self._valid is not None:
            self.wrench_valid.put(bool_cdr(self._valid), now)

    def close(self) -> None:
        for p in self.publishers:
            p.undeclare()
        try:
            self.node_token.undeclare()
        except Exception:  # the session may be closing
            pass


OK, WARN, ERROR, STALE = 0, 1, 2, 3  # diagnostic_msgs/DiagnosticStatus levels


def diagnostic_array(status: dict[str, Any], stamp_ns: int, node: str) -> bytes:
    """The gateway's status as ``diagnostic_msgs/msg/DiagnosticArray``: one DiagnosticStatus,
    level from the last sample's validity (OK valid, WARN invalid but data flowing, ERROR a bus
    fault or no data, STALE no cycle yet), and the figures a ROS dashboard shows as key/values."""
    ts = typestore()
    t = ts.types
    w = status.get("wrench") or {}
    flags = list(w.get("flags_text") or [])
    valid = "valid" in flags
    if not status.get("cycles"):
        level, message = STALE, "no cycle yet"
    elif valid:
        level, message = OK, "valid"
    elif {"bus_fault", "no_data"} & set(flags):
        level, message = ERROR, ", ".join(flags)
    else:
        level, message = WARN, ", ".join(flags) or "invalid"
    values = {
        "valid": str(valid).lower(),
        "flags": ",".join(flags),
        "cycle_rate_hz": f"{status.get('cycle_rate_hz', 0.0):.1f}",
        "overruns": str(status.get("overruns", 0)),
        "force_n": ",".join(f"{x:.3f}" for x in w.get("force_n", [])),
        "force_std_n": ",".join("" if x is None else f"{x:.3f}" for x in w.get("force_std_n", [])),
        "condition": f"{w.get('condition', float('nan')):.3g}",
    }
    kv = [t["diagnostic_msgs/msg/KeyValue"](key=k, value=v) for k, v in values.items()]
    st = t["diagnostic_msgs/msg/DiagnosticStatus"](level=level, name=f"{node}: wrench", message=message, hardware_id=str(status.get("robot", "")), values=kv)
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="")
    return serialize(DIAGNOSTIC_ARRAY, t[DIAGNOSTIC_ARRAY](header=header, status=[st]))
