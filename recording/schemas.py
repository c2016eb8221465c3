"""MCAP channels: topics, JSON schemas (which Foxglove decodes and plots directly), and
the conversions from what the gateway has (wire-format bytes, python-can messages,
status JSON) to the JSON messages.

The recorder, ``proprio replay --out`` and the live Foxglove bridge all use these,
so a recording and the live view have the same topics and fields.  Messages are
JSON (``message_encoding: json``, ``schema encoding: jsonschema``); floats are
written with Python's shortest round-trip repr, so a value read back is the same
double, bit for bit.

Topics:

    /wrench        proprio.WrenchStamped  the estimated tip wrench (geometry_msgs/WrenchStamped shape + quality)
    /truth/wrench  proprio.WrenchStamped  the simulator's true wrench (simulated runs only)
    /joint_state   proprio.JointState     q (rad), q̇ (rad/s), measured actuator torque τm (N·m) as `effort`
    /tau_ext       proprio.JointTorques   estimated external joint torques τ̂ext (N·m)
    /command/setpoint proprio.JointSetpoint the command path's joint set point sent on CAN (rad), each cycle once engaged
    /can/frames    proprio.CanFrames      every received CAN frame, batched by the cycle that drained them
    /cycle         proprio.Cycle          per-cycle inputs that replay needs to reproduce the cycle exactly
    /status        proprio.Status         the daemon's status JSON (once per status period)
    /contact       proprio.ContactEvent   each contact/collision level change (estimator.contact), as on P/contact
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Sequence
from typing import Any

import can

from proprio.core.wire import FRAME_NAMES, decode_joint, decode_wrench
from proprio.estimator.quality import describe

WRENCH = "/wrench"
TRUTH = "/truth/wrench"
JOINT_STATE = "/joint_state"
TAU_EXT = "/tau_ext"
CAN_FRAMES = "/can/frames"
CYCLE = "/cycle"
STATUS = "/status"
SETPOINT = "/command/setpoint"
CONTACT = "/contact"

_TIME = {
    "type": "object",
    "title": "time",
    "description": "nanosecond-resolution time since the Unix epoch",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
    "required": ["sec", "nsec"],
}
_HEADER = {
    "type": "object",
    "description": "stamp: bus time of the newest joint frame the value was computed from",
    "properties": {"stamp": _TIME, "frame_id": {"type": "string"}},
    "required": ["stamp", "frame_id"],
}
_VEC3 = {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}, "required": ["x", "y", "z"]}
_NUM_OR_NULL = {"type": ["number", "null"]}
_VEC3_OR_NULL = {"type": "object", "properties": {"x": _NUM_OR_NULL, "y": _NUM_OR_NULL, "z": _NUM_OR_NULL}, "required": ["x", "y", "z"]}
_QUALITY = {
    "seq": {"type": "integer", "description": "publisher sequence number (+1 per message)"},
    "valid": {"type": "boolean", "description": "false: do not use the value (see flags_text)"},
    "flags": {"type": "integer", "description": "estimator.quality.Flags bits"},
    "flags_text": {"type": "array", "items": {"type": "string"}},
    "joint_fault_mask": {"type": "integer", "description": "bit i: joint i stale, never seen or faulty"},
    "publish_time": _TIME,
}
_NUMBERS = {"type": "array", "items": {"type": "number"}}

SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    WRENCH: (
        "proprio.WrenchStamped",
        {
            "type": "object",
            "title": "proprio.WrenchStamped",
            "description": "The wrench the environment applies to the tool, at the tip frame origin; force N, torque N·m",
            "properties": {
                "header": _HEADER,
                "wrench": {"type": "object", "properties": {"force": _VEC3, "torque": _VEC3}, "required": ["force", "torque"]},
                **_QUALITY,
                "condition": {"type": "number", "description": "condition number of the wrench map"},
                "data_age_ms": {"type": "number", "description": "publish time minus the oldest joint frame used (ms)"},
                "uncertainty": {
                    "type": "object",
                    "description": "standard uncertainty σ per axis (1σ; force N, torque N·m; wire layout 2), null where unknown (an invalid sample, layout 1, not estimated)",
                    "properties": {"force": _VEC3_OR_NULL, "torque": _VEC3_OR_NULL},
                },
            },
            "required": ["header", "wrench", "seq", "valid", "flags"],
        },
    ),
    JOINT_STATE: (
        "proprio.JointState",
        {
            "type": "object",
            "title": "proprio.JointState",
            "description": "sensor_msgs/JointState shape: position rad, velocity rad/s, effort = measured actuator torque τm N·m",
            "properties": {
                "header": _HEADER,
                "name": {"type": "array", "items": {"type": "string"}},
                "position": _NUMBERS,
                "velocity": _NUMBERS,
                "effort": _NUMBERS,
                "dt_s": {"type": "number", "description": "cycle period the values belong to (s)"},
                **_QUALITY,
            },
            "required": ["header", "name", "position", "velocity", "effort"],
        },
    ),
    TAU_EXT: (
        "proprio.JointTorques",
        {
            "type": "object",
            "title": "proprio.JointTorques",
            "description": "estimated external joint torques τ̂ext (N·m), joint order of `name`",
            "properties": {
                "header": _HEADER,
                "name": {"type": "array", "items": {"type": "string"}},
                "effort": _NUMBERS,
                "dt_s": {"type": "number"},
                **_QUALITY,
            },
            "required": ["header", "name", "effort"],
        },
    ),
    SETPOINT: (
        "proprio.JointSetpoint",
        {
            "type": "object",
            "title": "proprio.JointSetpoint",
            "description": "the command path's joint set point (rad) sent on CAN this cycle (joint order of `name`); valid: tracking a fresh command, false: holding the last safe position",
            "properties": {
                "header": _HEADER,
                "name": {"type": "array", "items": {"type": "string"}},
                "position": _NUMBERS,
                "dt_s": {"type": "number"},
                **_QUALITY,
            },
            "required": ["header", "name", "position"],
        },
    ),
    CAN_FRAMES: (
        "proprio.CanFrames",
        {
            "type": "object",
            "title": "proprio.CanFrames",
            "description": "the CAN frames one daemon cycle drained from the bus, in receive order (plot one id with `.frames[:]{id==257}.data[0]`)",
            "properties": {
                "cycle": {"type": "integer", "description": "index of the daemon cycle that drained them"},
                "frames": {
                    "type": "array",
                    "items": {
                        "type": "object",
                        "properties": {
                            "timestamp": _TIME,
                            "t_s": {"type": "number", "description": "the bus timestamp exactly as python-can gave it (s)"},
                            "id": {"type": "integer"},
                            "extended": {"type": "boolean"},
                            "error": {"type": "boolean"},
                            "remote": {"type": "boolean"},
                            "dlc": {"type": "integer"},
                            "data": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}},
                        },
                        "required": ["t_s", "id", "data"],
                    },
                },
            },
            "required": ["cycle", "frames"],
        },
    ),
    CYCLE: (
        "proprio.Cycle",
        {
            "type": "object",
            "title": "proprio.Cycle",
            "description": "what one daemon cycle saw besides the frames: replay feeds the same to the same code",
            "properties": {
                "cycle": {"type": "integer"},
                "now_s": {"type": "number", "description": "wall time at the cycle's start (s since the epoch)"},
                "dt_s": {"type": "number", "description": "time since the previous cycle (s)"},
                "late": {"type": "boolean", "description": "the previous cycle overran"},
                "bus_fault": {"type": "boolean"},
                "tare": {"type": "integer", "description": "tare action applied in this cycle: 0 none, 1 tare, 2 clear"},
                "publish_ns": {"type": "integer", "description": "publish time stamped on this cycle's messages"},
                "frames": {"type": "integer", "description": "frames drained in this cycle (in /can/frames; -1: frames not recorded)"},
                "recorder_dropped": {"type": "integer", "description": "items the recorder had dropped so far"},
            },
            "required": ["cycle", "now_s", "dt_s", "late", "bus_fault", "tare", "publish_ns", "frames"],
        },
    ),
    STATUS: (
        "proprio.Status",
        {"type": "object", "title": "proprio.Status", "description": "the daemon's status (see docs/wire-format.md, P/status)", "additionalProperties": True},
    ),
    CONTACT: (
        "proprio.ContactEvent",
        {
            "type": "object",
            "title": "proprio.ContactEvent",
            "description": "a contact or collision level change of a joint or a tip axis (see docs/wire-format.md, P/contact)",
            "properties": {
                "time_s": {"type": "number", "description": "the sample's time (s since the Unix epoch: the newest joint frame used)"},
                "source": {"enum": ["joint", "axis"]},
                "index": {"type": "integer", "description": "the joint's index in config order, or the axis's (0-5: fx fy fz tx ty tz)"},
                "name": {"type": "string"},
                "level": {"enum": ["none", "contact", "collision"]},
                "previous": {"enum": ["none", "contact", "collision"]},
                "value": {"type": "number", "description": "the signal at the change: τ̂ext (N·m), a force (N) or a torque (N·m)"},
                "link": {"type": "string", "description": "the isolated link (a joint's first contact)"},
                "point_m": {"type": "array", "items": {"type": "number"}, "description": "the contact point, world (m)"},
                "force_n": {"type": "array", "items": {"type": "number"}, "description": "the fitted contact force, world (N)"},
                "publish_time_ns": {"type": "integer"},
            },
            "required": ["time_s", "source", "index", "name", "level", "previous", "value"],
        },
    ),
}
SCHEMAS[TRUTH] = SCHEMAS[WRENCH]


def schema_bytes(topic: str) -> tuple[str, bytes]:
    """(schema name, JSON-schema document) of a topic."""
    name, doc = SCHEMAS[topic]
    return name, json.dumps(doc).encode()


def stamp(ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _quality(seq: int, flags: int, mask: int, publish_ns: int) -> dict[str, Any]:
    return {"seq": seq, "valid": bool(flags & 1), "flags": flags, "flags_text": describe(flags), "joint_fault_mask": mask, "publish_time": stamp(publish_ns)}


def wrench_message(payload: bytes) -> dict[str, Any]:
    """A wire-format wrench (gateway.wire) as a WrenchStamped-shaped JSON message."""
    w = decode_wrench(payload)
    fx, fy, fz = w.force_n
    tx, ty, tz = w.torque_nm
    return {
        "header": {"stamp": stamp(w.sample_time_ns), "frame_id": FRAME_NAMES.get(w.frame_id, str(w.frame_id))},
        "wrench": {"force": {"x": fx, "y": fy, "z": fz}, "torque": {"x": tx, "y": ty, "z": tz}},
        **_quality(w.seq, w.flags, w.joint_fault_mask, w.publish_time_ns),
        "condition": w.condition,
        "data_age_ms": w.data_age_ms,
        "uncertainty": {"force": _sigma3(w.force_std_n), "torque": _sigma3(w.torque_std_nm)},
    }


def _sigma3(std: tuple[float, float, float] | None) -> dict[str, float | None]:
    """σ of three axes as JSON: a finite value, or null (unknown; JSON has no infinity)."""
    if std is None:
        return {"x": None, "y": None, "z": None}
    return {k: (v if math.isfinite(v) else None) for k, v in zip("xyz", std)}


def joint_state_message(payload: bytes, names: Sequence[str]) -> dict[str, Any]:
    js = decode_joint(payload, 3)
    q, dq, tau_m = js.arrays
    return {
        "header": {"stamp": stamp(js.sample_time_ns), "frame_id": ""},
        "name": list(names),
        "position": q.tolist(),
        "velocity": dq.tolist(),
        "effort": tau_m.tolist(),
        "dt_s": js.dt_s,
        **_quality(js.seq, js.flags, js.joint_fault_mask, js.publish_time_ns),
    }


def tau_message(payload: bytes, names: Sequence[str]) -> dict[str, Any]:
    js = decode_joint(payload, 1)
    return {
        "header": {"stamp": stamp(js.sample_time_ns), "frame_id": ""},
        "name": list(names),
        "effort": js.arrays[0].tolist(),
        "dt_s": js.dt_s,
        **_quality(js.seq, js.flags, js.joint_fault_mask, js.publish_time_ns),
    }


def frame_fields_json(t_s: float, frame_id: int, extended: bool, error: bool, remote: bool, dlc: int, data: bytes | bytearray) -> str:
    """One frame as a JSON object, formatted directly (it is the most frequent record)."""
    sec, nsec = divmod(round(t_s * 1e9), 1_000_000_000)
    return (
        f'{{"timestamp":{{"sec":{sec},"nsec":{nsec}}},"t_s":{t_s!r},"id":{frame_id},'
        f'"extended":{"true" if extended else "false"},"error":{"true" if error else "false"},'
        f'"remote":{"true" if remote else "false"},"dlc":{dlc},"data":[{",".join(map(str, data))}]}}'
    )


def frame_json(msg: can.Message) -> str:
    return frame_fields_json(float(msg.timestamp), int(msg.arbitration_id), msg.is_extended_id, msg.is_error_frame, msg.is_remote_frame, int(msg.dlc), msg.data)


def frames_json(cycle: int, msgs: Sequence[can.Message]) -> bytes:
    """A /can/frames message: the frames one cycle drained."""
    return f'{{"cycle":{int(cycle)},"frames":[{",".join(map(frame_json, msgs))}]}}'.encode()


def frame_from_json(m: dict[str, Any]) -> can.Message:
    """The python-can message a frame of /can/frames was made from (same timestamp double)."""
    return can.Message(
        timestamp=float(m["t_s"]),
        arbitration_id=int(m["id"]),
        is_extended_id=bool(m.get("extended", False)),
        is_error_frame=bool(m.get("error", False)),
        is_remote_frame=bool(m.get("remote", False)),
        dlc=int(m.get("dlc", len(m["data"]))),
        data=bytes(m["data"]),
        check=False,
    )


# ------------------------------------------------------------------ fast paths (the recorder)
# The same JSON as encode(*_message(...)), formatted directly: the writer does this
# thousands of times a second.  Floats use repr, the shortest round-trip form that
# json uses too; a non-finite value raises ValueError (the gateway never publishes one).
_WIRE_WRENCH = struct.Struct("<BBHIQqq6dff")
_WIRE_WRENCH_V2 = struct.Struct("<BBHIQqq6dff6f")
_WIRE_HEADER = struct.Struct("<BBHIQqq")
_DT = struct.Struct("<d")


_FLAGS_JSON: dict[int, str] = {}


def _flags_json(flags: int) -> str:
    t = _FLAGS_JSON.get(flags)
    if t is None:
        t = json.dumps(describe(flags), separators=(",", ":"))
        if len(_FLAGS_JSON) < 1 << 16:  # flags are a u16
            _FLAGS_JSON[flags] = t
    return t


def _check_finite(vals: Sequence[float]) -> None:
    # the sum of finite doubles is finite unless it overflows (then this errs on the safe side)
    if not math.isfinite(math.fsum(vals)):
        raise ValueError("non-finite value in a payload")


def _quality_json(seq: int, flags: int, mask: int, pub_ns: int) -> str:
    ps, pn = divmod(pub_ns, 1_000_000_000)
    return f'"seq":{seq},"valid":{"true" if flags & 1 else "false"},"flags":{flags},"flags_text":{_flags_json(flags)},"joint_fault_mask":{mask},"publish_time":{{"sec":{ps},"nsec":{pn}}}'


def wrench_json(payload: bytes) -> bytes:
    """``encode(wrench_message(payload))``, formatted directly (wrench layouts 1 and 2)."""
    size = len(payload)
    if size == _WIRE_WRENCH.size:
        ver, fid, flags, mask, seq, sample_ns, pub_ns, fx, fy, fz, tx, ty, tz, cond, age = _WIRE_WRENCH.unpack(payload)
        want, unc = 1, _UNKNOWN_SIGMA_JSON
    elif size == _WIRE_WRENCH_V2.size:
        ver, fid, flags, mask, seq, sample_ns, pub_ns, fx, fy, fz, tx, ty, tz, cond, age, *sd = _WIRE_WRENCH_V2.unpack(payload)
        want = 2
        j = [repr(v) if math.isfinite(v) else "null" for v in sd]
        unc = f'{{"force":{{"x":{j[0]},"y":{j[1]},"z":{j[2]}}},"torque":{{"x":{j[3]},"y":{j[4]},"z":{j[5]}}}}}'
    else:
        raise ValueError(f"wrench payload must be {_WIRE_WRENCH.size} or {_WIRE_WRENCH_V2.size} bytes")
    if ver != want:
        raise ValueError(f"unsupported wrench layout version {ver}")
    _check_finite((fx, fy, fz, tx, ty, tz, cond, age))
    ss, sn = divmod(sample_ns, 1_000_000_000)
    frame = _FRAME_JSON.get(fid) or json.dumps(str(fid))
    return (
        f'{{"header":{{"stamp":{{"sec":{ss},"nsec":{sn}}},"frame_id":{frame}}},'
        f'"wrench":{{"force":{{"x":{fx!r},"y":{fy!r},"z":{fz!r}}},"torque":{{"x":{tx!r},"y":{ty!r},"z":{tz!r}}}}},'
        f'{_quality_json(seq, flags, mask, pub_ns)},"condition":{cond!r},"data_age_ms":{age!r},"uncertainty":{unc}}}'
    ).encode()


_UNKNOWN_SIGMA_JSON = '{"force":{"x":null,"y":null,"z":null},"torque":{"x":null,"y":null,"z":null}}'


_FRAME_JSON = {k: json.dumps(v) for k, v in FRAME_NAMES.items()}


def names_json(names: Sequence[str]) -> str:
    """The joint-name list as :func:`joint_json` takes it."""
    return json.dumps(list(names), separators=(",", ":"))


def joint_json(payload: bytes, names_json: str, n_arrays: int, field: str = "effort") -> bytes:
    """``encode(joint_state_message(...))`` (3 arrays) or ``encode(tau_message(...))`` (1 array,
    named ``field``: "position" for a set point), formatted directly.  ``names_json``: from
    :func:`names_json`."""
    version, n, flags, mask, seq, sample_ns, pub_ns = _WIRE_HEADER.unpack_from(payload, 0)
    if version != 1 or len(payload) != _WIRE_HEADER.size + _DT.size + 8 * n * n_arrays:
        raise ValueError("malformed joint payload")
    vals = struct.unpack_from(f"<{1 + n * n_arrays}d", payload, _WIRE_HEADER.size)
    _check_finite(vals)
    r = list(map(repr, vals))
    ss, sn = divmod(sample_ns, 1_000_000_000)
    head = f'{{"header":{{"stamp":{{"sec":{ss},"nsec":{sn}}},"frame_id":""}},"name":{names_json},'
    if n_arrays == 3:
        body = f'"position":[{",".join(r[1 : n + 1])}],"velocity":[{",".join(r[n + 1 : 2 * n + 1])}],"effort":[{",".join(r[2 * n + 1 :])}],'
    else:
        body = f'"{field}":[{",".join(r[1:])}],'
    return (head + body + f'"dt_s":{r[0]},' + _quality_json(seq, flags, mask, pub_ns) + "}").encode()


def encode(msg: dict[str, Any]) -> bytes:
    """JSON bytes of a message (no NaN/inf: the gateway never publishes them; a bug fails loudly)."""
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()
