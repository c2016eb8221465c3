"""The Zenoh wire format: compact little-endian binary layouts (version 1; the wrench also 2).

Documented in docs/wire-format.md so a C++ haptic client can
implement it.  Every message starts with the same 32-byte header:

    offset size type  field
    0      1    u8    version (= 1; the wrench: 1 or 2)
    1      1    u8    kind-specific byte: wrench → frame id; joint messages → number of joints n
    2      2    u16   flags (estimator.quality.Flags; bit 0 = VALID)
    4      4    u32   joint fault mask (bit i: joint i stale, never seen or sensor fault)
    8      8    u64   seq (per publisher, +1 per message, starts at 0)
    16     8    i64   sample time, ns since the Unix epoch: bus timestamp of the newest joint frame used
    24     8    i64   publish time, ns since the Unix epoch

Wrench (88 bytes): header, then fx fy fz (N), tx ty tz (N·m) as 6 × f64 — the wrench
applied by the environment to the tool, in the frame the frame id names
(estimator.wrench.frame: 0 = the tip origin in world axes, the default; 1 = the tip
origin and axes; 2 = the base origin and axes; 3 = the configured URDF frame's origin
and axes) — then f32 Jacobian condition number, f32 data age in
ms (publish time minus the oldest joint frame used).

Wrench version 2 (112 bytes, ``gateway.zenoh.wrench_layout: 2``, the default): version 1's
88 bytes with version byte 2, then at 88 six f32: the standard uncertainty σ of fx fy fz (N),
tx ty tz (N·m) in the same frame (estimator/uncertainty.py); +inf: not estimated, or an
invalid sample.  A version-1 reader rejects it (size and version byte), it cannot misread it.

Joint state (40 + 24n bytes): header, f64 cycle dt (s), then q (rad), q̇ (rad/s) and
measured τm (N·m), each n × f64.

Joint torques (40 + 8n bytes): header, f64 cycle dt (s), then τ̂ext (N·m), n × f64.

Command (master → gateway, ``P/command``; gateway.command), its own 32-byte header:

    0  u8 version (= 1) · 1 u8 mode (1 = pose, 2 = joint) · 2 u16 flags (bit 0: pose carries
    an orientation) · 4 u32 count of f64 values that follow · 8 u64 seq (must increase) ·
    16 i64 sample time (ns since the Unix epoch: when the master measured it) · 24 i64 publish time

then pose (count 7, 88 bytes): x y z (m, master base axes), qx qy qz qw (unit quaternion of
the master tool in master base axes, read only with flag bit 0); joint (count n, 32 + 8n
bytes): q (rad), n × f64, in config order.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from proprio.core.errors import WireFormatError

DASHBOARD_RATE_HZ = 50.0
"""A dashboard's rate (Hz): how often ``proprio watch`` and the Foxglove bridge take the
per-cycle topics by default (``--rate-hz``; 0: every sample).  A dashboard needs tens of
hertz, not every 1 kHz cycle; recorders keep every sample."""

VERSION = 1
WRENCH_VERSIONS = (1, 2)  # the wrench layouts this module writes and reads
HEADER = struct.Struct("<BBHIQqq")
WRENCH = struct.Struct("<BBHIQqq6dff")
WRENCH_V2 = struct.Struct("<BBHIQqq6dff6f")
DT = struct.Struct("<d")
FRAME_WORLD_ALIGNED = 0  # the wrench's frame byte (estimator.wrench.frame): the tip origin, world axes
FRAME_TIP = 1  # the tip origin and axes
FRAME_BASE = 2  # the base's origin and axes
FRAME_URDF = 3  # the origin and axes of the URDF frame that estimator.wrench.frame names
FRAME_NAMES = {
    FRAME_WORLD_ALIGNED: "tip (world-aligned axes)",
    FRAME_TIP: "tip",
    FRAME_BASE: "base",
    FRAME_URDF: "URDF frame (estimator.wrench.frame)",
}


def wrench_frame_id(frame: str) -> int:
    """The frame byte for ``estimator.wrench.frame`` = ``frame``."""
    return {"world_aligned": FRAME_WORLD_ALIGNED, "tip": FRAME_TIP, "base": FRAME_BASE}.get(frame, FRAME_URDF)


assert HEADER.size == 32 and WRENCH.size == 88 and WRENCH_V2.size == 112
F32_MAX = 3.4028234663852886e38

CMD_HEADER = struct.Struct("<BBHIQqq")
CMD_POSE = 1
CMD_JOINT = 2
CMD_HAS_ORIENTATION = 1
CMD_POSE_COUNT = 7
CMD_MAX_COUNT = 64


@dataclass(frozen=True)
class WrenchSample:
    """A decoded wrench message.  Forces in N, torques in N·m, times in ns since the Unix epoch."""

    seq: int
    sample_time_ns: int
    publish_time_ns: int
    frame_id: int
    flags: int
    joint_fault_mask: int
    force_n: tuple[float, float, float]
    torque_nm: tuple[float, float, float]
    condition: float
    data_age_ms: float
    version: int = 1
    force_std_n: tuple[float, float, float] | None = None  # σ per axis (layout 2; None in 1; +inf: unknown)
    torque_std_nm: tuple[float, float, float] | None = None

    @property
    def valid(self) -> bool:
        return bool(self.flags & 1)


@dataclass(frozen=True)
class JointSample:
    """A decoded joint-state or joint-torque message; arrays are per joint, in config order."""

    seq: int
    sample_time_ns: int
    publish_time_ns: int
    flags: int
    joint_fault_mask: int
    dt_s: float
    arrays: tuple[NDArray[np.float64], ...]


class WrenchEncoder:
    """Packs into one preallocated buffer (no allocation but the final ``bytes``).

    :param version: the wrench layout, 1 (88 bytes) or 2 (112 bytes, with σ per axis)."""

    def __init__(self, frame_id: int = FRAME_WORLD_ALIGNED, version: int = 2) -> None:
        if version not in WRENCH_VERSIONS:
            raise ValueError(f"wrench layout version {version} is not one of {WRENCH_VERSIONS}")
        self.version = version
        self.buf = bytearray(WRENCH_V2.size if version == 2 else WRENCH.size)
        self.frame_id = frame_id
        self.seq = 0

    def pack(
        self,
        flags: int,
        mask: int,
        sample_ns: int,
        publish_ns: int,
        w: NDArray[np.float64],
        condition: float,
        age_ms: float,
        std: NDArray[np.float64] | None = None,
    ) -> bytearray:
        """``std``: σ per axis (layout 2; None or a non-finite value: +inf, unknown)."""
        cond = condition if condition < 3.0e38 else 3.0e38
        if self.version == 1:
            WRENCH.pack_into(self.buf, 0, 1, self.frame_id, flags, mask, self.seq, sample_ns, publish_ns, w[0], w[1], w[2], w[3], w[4], w[5], cond, age_ms)
        else:
            s0 = s1 = s2 = s3 = s4 = s5 = float("inf")
            if std is not None:
                s0, s1, s2, s3, s4, s5 = std.tolist()
            WRENCH_V2.pack_into(
                self.buf,
                0,
                2,
                self.frame_id,
                flags,
                mask,
                self.seq,
                sample_ns,
                publish_ns,
                w[0],
                w[1],
                w[2],
                w[3],
                w[4],
                w[5],
                cond,
                age_ms,
                _sigma(s0),
                _sigma(s1),
                _sigma(s2),
                _sigma(s3),
                _sigma(s4),
                _sigma(s5),
            )
        self.seq += 1
        return self.buf


def _sigma(x: float) -> float:
    """σ for an f32 field: anything not in [0, f32 max] (NaN, inf, a negative) is +inf, unknown
    (f32 packing raises on a finite value beyond its range)."""
    return x if 0.0 <= x <= F32_MAX else float("inf")


class JointEncoder:
    """Joint state (3 arrays) or joint torques (1 array) for ``n`` joints."""

    def __init__(self, n: int, n_arrays: int) -> None:
        self.n = n
        self.n_arrays = n_arrays
        self.buf = bytearray(HEADER.size + DT.size + 8 * n * n_arrays)
        self._view = np.frombuffer(self.buf, dtype="<f8", offset=HEADER.size + DT.size)
        self.seq = 0

    def pack(self, flags: int, mask: int, sample_ns: int, publish_ns: int, dt_s: float, *arrays: NDArray[np.float64]) -> bytearray:
        HEADER.pack_into(self.buf, 0, VERSION, self.n, flags, mask, self.seq, sample_ns, publish_ns)
        DT.pack_into(self.buf, HEADER.size, dt_s)
        for k, a in enumerate(arrays):
            self._view[k * self.n : (k + 1) * self.n] = a
        self.seq += 1
        return self.buf


def decode_wrench(payload: bytes | bytearray | memoryview) -> WrenchSample:
    """A wrench message of layout 1 (88 bytes) or 2 (112 bytes, with σ per axis)."""
    size = len(payload)
    if size == WRENCH.size:
        v = WRENCH.unpack(payload)
        if v[0] != 1:
            raise WireFormatError(f"unsupported wrench layout version {v[0]} in an {size}-byte message (this client reads {WRENCH_VERSIONS})")
        std: tuple[float, ...] | None = None
    elif size == WRENCH_V2.size:
        v = WRENCH_V2.unpack(payload)
        if v[0] != 2:
            raise WireFormatError(f"unsupported wrench layout version {v[0]} in a {size}-byte message (this client reads {WRENCH_VERSIONS})")
        std = v[15:21]
    else:
        raise WireFormatError(f"wrench payload must be {WRENCH.size} (layout 1) or {WRENCH_V2.size} (layout 2) bytes, got {size}")
    return WrenchSample(
        seq=v[4],
        sample_time_ns=v[5],
        publish_time_ns=v[6],
        frame_id=v[1],
        flags=v[2],
        joint_fault_mask=v[3],
        force_n=(v[7], v[8], v[9]),
        torque_nm=(v[10], v[11], v[12]),
        condition=v[13],
        data_age_ms=v[14],
        version=v[0],
        force_std_n=None if std is None else (std[0], std[1], std[2]),
        torque_std_nm=None if std is None else (std[3], std[4], std[5]),
    )


def decode_joint(payload: bytes | bytearray | memoryview, n_arrays: int) -> JointSample:
    if len(payload) < HEADER.size + DT.size:
        raise WireFormatError(f"joint payload too short: {len(payload)} bytes")
    version, n, flags, mask, seq, sample, publish = HEADER.unpack_from(payload, 0)
    if version != VERSION:
        raise WireFormatError(f"unsupported joint layout version {version} (this client reads {VERSION})")
    expected = HEADER.size + DT.size + 8 * n * n_arrays
    if len(payload) != expected:
        raise WireFormatError(f"joint payload for n={n} and {n_arrays} arrays must be {expected} bytes, got {len(payload)}")
    (dt,) = DT.unpack_from(payload, HEADER.size)
    flat = np.frombuffer(bytes(payload), dtype="<f8", offset=HEADER.size + DT.size)
    arrays = tuple(flat[k * n : (k + 1) * n].copy() for k in range(n_arrays))
    return JointSample(seq=seq, sample_time_ns=sample, publish_time_ns=publish, flags=flags, joint_fault_mask=mask, dt_s=dt, arrays=arrays)


@dataclass(frozen=True)
class CommandSample:
    """A decoded command.  Pose: ``values`` = x y z (m, master axes), qx qy qz qw; joint: q (rad)."""

    mode: int
    flags: int
    seq: int
    sample_time_ns: int
    publish_time_ns: int
    values: tuple[float, ...]

    @property
    def has_orientation(self) -> bool:
        return bool(self.flags & CMD_HAS_ORIENTATION)


class CommandEncoder:
    """Packs commands (the master's side) into one buffer per layout; ``seq`` +1 per message."""

    def __init__(self, mode: int, n_joints: int = 0) -> None:
        if mode not in (CMD_POSE, CMD_JOINT):
            raise ValueError(f"unknown command mode {mode}")
        self.mode = mode
        self.count = CMD_POSE_COUNT if mode == CMD_POSE else int(n_joints)
        self.body = struct.Struct(f"<{self.count}d")
        self.buf = bytearray(CMD_HEADER.size + self.body.size)
        self.seq = 0

    def pack(self, values: NDArray[np.float64] | tuple[float, ...] | list[float], sample_ns: int, publish_ns: int, flags: int = 0) -> bytes:
        """:param values: pose: x y z (m) [+ qx qy qz qw, with ``flags`` bit 0]; joint: q (rad)."""
        v = list(values)
        if self.mode == CMD_POSE and len(v) == 3:
            v += [0.0, 0.0, 0.0, 1.0]
        CMD_HEADER.pack_into(self.buf, 0, VERSION, self.mode, flags, self.count, self.seq, sample_ns, publish_ns)
        self.body.pack_into(self.buf, CMD_HEADER.size, *v)
        self.seq += 1
        return bytes(self.buf)


def decode_command(payload: bytes | bytearray | memoryview) -> CommandSample:
    """Raises WireFormatError (its message starts with the reason: ``malformed``, ``version``)."""
    if len(payload) < CMD_HEADER.size:
        raise WireFormatError(f"malformed: command payload of {len(payload)} bytes is shorter than its {CMD_HEADER.size}-byte header")
    version, mode, flags, count, seq, sample, publish = CMD_HEADER.unpack_from(payload, 0)
    if version != VERSION:
        raise WireFormatError(f"version: unsupported command layout version {version} (this gateway reads {VERSION})")
    if count > CMD_MAX_COUNT or len(payload) != CMD_HEADER.size + 8 * count:
        raise WireFormatError(f"malformed: a command with {count} values must be {CMD_HEADER.size + 8 * min(count, CMD_MAX_COUNT)} bytes, got {len(payload)}")
    values = struct.unpack_from(f"<{count}d", payload, CMD_HEADER.size)
    return CommandSample(mode=mode, flags=flags, seq=seq, sample_time_ns=sample, publish_time_ns=publish, values=values)
