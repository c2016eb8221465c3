"""Wire format v1: exact sizes and offsets (as the README documents), round trips, rejections."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from proprio.core.errors import WireFormatError
from proprio.core.wire import WRENCH, JointEncoder, WrenchEncoder, decode_joint, decode_wrench


def test_wrench_layout_matches_the_documented_offsets() -> None:
    enc = WrenchEncoder()
    w = np.array([1.5, -2.0, 3.25, 0.1, -0.2, 0.3])
    buf = bytes(enc.pack(0x0001, 0b100, 111, 222, w, 12.5, 0.75))
    assert len(buf) == 88
    assert buf[0] == 1  # version
    assert buf[1] == 0  # frame id
    assert struct.unpack_from("<H", buf, 2)[0] == 1
    assert struct.unpack_from("<I", buf, 4)[0] == 0b100
    assert struct.unpack_from("<Q", buf, 8)[0] == 0
    assert struct.unpack_from("<q", buf, 16)[0] == 111
    assert struct.unpack_from("<q", buf, 24)[0] == 222
    assert struct.unpack_from("<6d", buf, 32) == tuple(w)
    assert struct.unpack_from("<ff", buf, 80) == (12.5, 0.75)
    s = decode_wrench(buf)
    assert s.force_n == (1.5, -2.0, 3.25) and s.torque_nm == (0.1, -0.2, 0.3)
    assert s.valid and s.seq == 0 and s.joint_fault_mask == 4
    s2 = decode_wrench(enc.pack(0, 0, 1, 2, w, float("inf"), 0.0))
    assert s2.seq == 1 and not s2.valid
    assert s2.condition == pytest.approx(3.0e38)  # inf condition is clamped into f32 range


def test_joint_state_round_trip() -> None:
    n = 6
    enc = JointEncoder(n, 3)
    q, dq, tau = np.arange(n) * 0.1, -np.arange(n) * 1.0, np.arange(n) * 10.0
    buf = bytes(enc.pack(1, 0, 10, 20, 0.001, q, dq, tau))
    assert len(buf) == 40 + 24 * n
    s = decode_joint(buf, 3)
    assert s.dt_s == 0.001 and s.seq == 0
    for a, b in zip(s.arrays, (q, dq, tau)):
        assert np.array_equal(a, b)


@pytest.mark.parametrize("payload", [b"", b"\x01" * 87, b"\x01" * 89])
def test_wrench_wrong_size_rejected(payload: bytes) -> None:
    with pytest.raises(WireFormatError, match="88 bytes"):
        decode_wrench(payload)


def test_wrench_wrong_version_rejected() -> None:
    buf = bytearray(WRENCH.size)
    buf[0] = 2
    with pytest.raises(WireFormatError, match="version 2"):
        decode_wrench(bytes(buf))


def test_joint_size_must_match_n() -> None:
    buf = bytes(JointEncoder(6, 1).pack(1, 0, 0, 0, 0.001, np.zeros(6)))
    with pytest.raises(WireFormatError):
        decode_joint(buf, 3)
    with pytest.raises(WireFormatError):
        decode_joint(buf[:-1], 1)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_decoders_raise_only_wire_format_error(payload: bytes) -> None:
    for fn in (decode_wrench, lambda p: decode_joint(p, 1), lambda p: decode_joint(p, 3)):
        try:
            fn(payload)
        except WireFormatError:
            pass


def test_status_json_stays_valid_with_non_finite_values() -> None:
    """A singular pose's condition is inf and a broken counter may be NaN, as Python floats or
    numpy values: the status document becomes null there, and is strict JSON everywhere."""
    import json

    from proprio.core.status import to_json

    def strict(text: str) -> object:
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in the status JSON"))

    assert strict(to_json({"a": 1.5, "b": [np.float64(2.0), np.int32(3)], "c": np.arange(2.0)})) == {"a": 1.5, "b": [2.0, 3], "c": [0.0, 1.0]}
    doc = {
        "wrench": {"condition": float("inf"), "force_n": [1.0, float("nan"), 2.0]},
        "x": np.float32("nan"),
        "y": np.array([1.0, -np.inf]),
        "n": 4,
        "s": "ok",
        "t": (np.bool_(True), None),
    }
    assert strict(to_json(doc)) == {
        "wrench": {"condition": None, "force_n": [1.0, None, 2.0]},
        "x": None,
        "y": [1.0, None],
        "n": 4,
        "s": "ok",
        "t": [True, None],
    }
    with pytest.raises(TypeError, match="object is not JSON serializable"):
        to_json({"o": object()})
