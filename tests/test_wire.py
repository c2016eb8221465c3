"""Wire format: exact sizes and offsets (as docs/wire-format.md documents), round trips, rejections;
the wrench in layouts 1 and 2."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from proprio.core.errors import WireFormatError
from proprio.core.wire import WRENCH, WRENCH_V2, JointEncoder, WrenchEncoder, decode_joint, decode_wrench


def test_wrench_layout_matches_the_documented_offsets() -> None:
    enc = WrenchEncoder(version=1)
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
    assert s.version == 1 and s.force_std_n is None and s.torque_std_nm is None


def test_wrench_layout_2_adds_sigma_at_88() -> None:
    """Layout 2: the first 88 bytes as layout 1's but the version byte, then six f32 σ."""
    enc = WrenchEncoder(frame_id=1)
    assert enc.version == 2  # the default
    w = np.array([1.5, -2.0, 3.25, 0.1, -0.2, 0.3])
    std = np.array([0.5, 0.25, 2.0, 0.0, 1e-3, 7.0])
    buf = bytes(enc.pack(0x0001, 0b100, 111, 222, w, 12.5, 0.75, std))
    assert len(buf) == 112 == WRENCH_V2.size
    assert buf[0] == 2 and buf[1] == 1
    v1 = bytes(WrenchEncoder(frame_id=1, version=1).pack(0x0001, 0b100, 111, 222, w, 12.5, 0.75))
    assert buf[1:88] == v1[1:88]  # the same fields at the same offsets
    assert struct.unpack_from("<6f", buf, 88) == tuple(float(np.float32(x)) for x in std)
    s = decode_wrench(buf)
    assert s.version == 2 and s.force_n == (1.5, -2.0, 3.25) and s.frame_id == 1
    assert s.force_std_n == pytest.approx((0.5, 0.25, 2.0)) and s.torque_std_nm == pytest.approx((0.0, 1e-3, 7.0))


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -1.0, 1e300])
def test_a_sigma_that_is_not_a_finite_f32_goes_out_as_unknown(bad: float) -> None:
    """NaN is never published: anything outside [0, f32 max] is +inf, 'unknown'; None too."""
    enc = WrenchEncoder()
    std = np.array([bad, 1.0, 1.0, 1.0, 1.0, 1.0])
    s = decode_wrench(bytes(enc.pack(1, 0, 0, 0, np.zeros(6), 1.0, 0.0, std)))
    assert s.force_std_n is not None and s.force_std_n[0] == float("inf") and s.force_std_n[1] == 1.0
    s = decode_wrench(bytes(enc.pack(1, 0, 0, 0, np.zeros(6), 1.0, 0.0, None)))
    assert s.force_std_n == (float("inf"),) * 3 and s.torque_std_nm == (float("inf"),) * 3


def test_a_layout_1_reader_rejects_layout_2_loudly() -> None:
    """What a client that knows only layout 1 does with a 2 (the documented check: size 88 and
    version byte 1): it raises, it cannot take σ for anything else."""

    def v1_only(payload: bytes) -> tuple[float, ...]:
        if len(payload) != 88 or payload[0] != 1:
            raise WireFormatError("not layout 1")
        return WRENCH.unpack(payload)

    with pytest.raises(WireFormatError):
        v1_only(bytes(WrenchEncoder().pack(1, 0, 0, 0, np.zeros(6), 1.0, 0.0, np.ones(6))))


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


@pytest.mark.parametrize("payload", [b"", b"\x01" * 87, b"\x01" * 89, b"\x02" * 111, b"\x02" * 113])
def test_wrench_wrong_size_rejected(payload: bytes) -> None:
    with pytest.raises(WireFormatError, match="88 .*112"):
        decode_wrench(payload)


@pytest.mark.parametrize("size, version", [(88, 2), (88, 3), (112, 1), (112, 0)])
def test_wrench_version_must_match_its_size(size: int, version: int) -> None:
    buf = bytearray(size)
    buf[0] = version
    with pytest.raises(WireFormatError, match=f"version {version}"):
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
