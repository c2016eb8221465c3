"""ROS 2 messages in CDR (XCDR1, little endian), for the per-cycle topics.

What ROS 2 puts on the wire (rmw_zenoh's payloads, and a ``ros2msg``/``cdr`` MCAP channel's
messages): a 4-byte encapsulation header ``00 01 00 00`` (CDR_LE), then the message's fields
in order, each aligned to its own size relative to the end of that header; strings as a u32
length counting the terminating NUL, the bytes, the NUL; sequences as a u32 count, then the
elements.

``rosbags``' type store is the reference: its ``serialize_cdr`` is what these encoders are
tested against byte for byte (tests/test_ros2.py), and it encodes the messages published
seldom (the diagnostics). For the 1 kHz topics it is too slow — building the message objects
and serializing them costs about 75 µs per wrench — so :class:`WrenchStampedCdr` and
:class:`JointStateCdr` lay out one preallocated buffer per topic (the strings are fixed: the
frame id, the joint names) and write only the numbers into it per cycle (about 1 µs).
"""

from __future__ import annotations

import struct
from functools import cache, lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"

WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
JOINT_STATE = "sensor_msgs/msg/JointState"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
BOOL = "std_msgs/msg/Bool"


def dds_type_name(msgtype: str) -> str:
    """The DDS type name ROS 2 gives a message type: ``pkg/msg/Name`` → ``pkg::msg::dds_::Name_``."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@lru_cache(maxsize=1)
def typestore() -> Any:
    """``rosbags``' type store of ROS 2 Jazzy's message definitions."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@cache
def type_hash(msgtype: str) -> str:
    """The type's RIHS01 hash (REP 2011, over its type description: what rmw_zenoh puts in keys),
    computed by rosbags from the Jazzy definitions."""
    return str(typestore().hash_rihs01(msgtype))


def message_definition(msgtype: str) -> str:
    """The ``ros2msg`` schema text of a type (the .msg text with its dependencies, as
    ``ros2 bag`` writes it into MCAP)."""
    text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    return str(text)


class _Layout:
    """Builds a CDR body field by field, recording where each number goes."""

    def __init__(self) -> None:
        self.body = bytearray()

    def _align(self, n: int) -> None:
        self.body += b"\x00" * ((-len(self.body)) % n)

    def offset(self, size: int) -> int:
        """Reserve an aligned primitive of ``size`` bytes; return its offset in the message
        (the encapsulation header included)."""
        self._align(size)
        at = len(self.body)
        self.body += b"\x00" * size
        return at + len(ENCAPSULATION_CDR_LE)

    def u32(self, v: int) -> None:
        self._align(4)
        self.body += struct.pack("<I", v)

    def string(self, s: str) -> None:
        raw = s.encode()
        self.u32(len(raw) + 1)
        self.body += raw + b"\x00"

    def message(self) -> bytearray:
        return bytearray(ENCAPSULATION_CDR_LE + bytes(self.body))


class WrenchStampedCdr:
    """``geometry_msgs/msg/WrenchStamped`` with a fixed ``header.frame_id``."""

    def __init__(self, frame_id: str) -> None:
        lay = _Layout()
        self._stamp = lay.offset(4)
        lay.offset(4)
        lay.string(frame_id)
        self._wrench = lay.offset(8)
        for _ in range(5):
            lay.offset(8)
        self.buf = lay.message()
        self._st = struct.Struct("<iI")
        self._w = np.frombuffer(self.buf, dtype="<f8", count=6, offset=self._wrench)

    def pack(self, stamp_ns: int, wrench: NDArray[np.float64]) -> bytearray:
        """The message of a wrench (fx fy fz N, tx ty tz N·m) stamped ``stamp_ns`` (ns since the
        Unix epoch): the same buffer, rewritten."""
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        self._st.pack_into(self.buf, self._stamp, sec, nsec)
        self._w[:] = wrench
        return self.buf


class JointStateCdr:
    """``sensor_msgs/msg/JointState`` with fixed joint names (n) and frame id "", its ``fields``
    (of position rad or m, velocity, effort N·m or N) each n doubles, the others empty (τ̂ext:
    ``fields=("effort",)``)."""

    FIELDS = ("position", "velocity", "effort")

    def __init__(self, names: list[str] | tuple[str, ...], fields: tuple[str, ...] = FIELDS) -> None:
        if any(f not in self.FIELDS for f in fields):
            raise ValueError(f"JointState has no field among {fields} (fields: {self.FIELDS})")
        n = len(names)
        lay = _Layout()
        self._stamp = lay.offset(4)
        lay.offset(4)
        lay.string("")
        lay.u32(n)
        for name in names:
            lay.string(name)
        offsets: dict[str, int] = {}
        for f in self.FIELDS:
            count = n if f in fields else 0
            lay.u32(count)
            if count:
                offsets[f] = lay.offset(8)
                for _ in range(count - 1):
                    lay.offset(8)
        self.n = n
        self.buf = lay.message()
        self._st = struct.Struct("<iI")
        self._views = [np.frombuffer(self.buf, dtype="<f8", count=n, offset=offsets[f]) for f in self.FIELDS if f in offsets]

    def pack(self, stamp_ns: int, *arrays: NDArray[np.float64]) -> bytearray:
        """The message stamped ``stamp_ns`` (ns since the Unix epoch) with ``arrays`` in the
        order of ``fields``: the same buffer, rewritten."""
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        self._st.pack_into(self.buf, self._stamp, sec, nsec)
        for view, a in zip(self._views, arrays):
            view[:] = a
        return self.buf


def bool_cdr(value: bool) -> bytes:
    """``std_msgs/msg/Bool``."""
    return ENCAPSULATION_CDR_LE + (b"\x01" if value else b"\x00")


def serialize(msgtype: str, msg: Any) -> bytes:
    """Any message through rosbags (for the topics published seldom)."""
    return bytes(typestore().serialize_cdr(msg, msgtype))
