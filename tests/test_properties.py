"""Property-based tests and a seeded fuzz run for the gateway's three input decoders:

* the CAN frame ingest (``drivers.ingest.FrameIngest`` over the DBC codecs): any frame is
  either decoded or dropped for exactly one counted reason, the store matches an
  independent reference (cantools) model frame by frame, garbage never corrupts it;
* the config loader (``gateway.config.parse_config`` / ``load_config``): mutations of the
  shipped configs raise nothing but :class:`ConfigError`, and it names the mutated key;
* the Zenoh wire format (``gateway.wire``): arbitrary payloads raise nothing but
  :class:`WireFormatError`, exactly when the documented layout is violated, and
  encode → decode round-trips.

Everything is derandomized (hypothesis) or seeded (numpy), so CI runs the same cases.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import re
import shutil
import struct
import time
import types
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from conftest import REPO
from proprio.core import build
from proprio.core.config import Config, load_config, parse_config, read_yaml
from proprio.core.config import schema as config_schema
from proprio.core.errors import ConfigError, WireFormatError
from proprio.core.wire import DT, HEADER, WRENCH, WRENCH_V2, JointEncoder, WrenchEncoder, decode_joint, decode_wrench
from proprio.drivers.dbc import MessageCodec
from proprio.drivers.ingest import FrameIngest, JointFrameSpec
from proprio.drivers.store import JointSampleStore

CONFIGS = REPO / "configs"
PROJECT_CONFIGS = ("grips6", "pallet4")
# each ingest rig as built (compiled where it was built) and in its Python reference
INGEST_RIGS = (*PROJECT_CONFIGS, *(f"{c}:python" for c in PROJECT_CONFIGS))

# error classes in a Linux CAN error frame's id (linux/can/error.h): the reference model's own copy
ERR_BUSOFF = 0x40
ERR_RESTARTED = 0x100

DROP_REASONS = ("unknown_id", "wrong_length", "duplicate", "error_frames", "remote_frames", "decode_errors")
MODELLED_COUNTERS = ("frames_received", "frames_decoded", *DROP_REASONS, "counter_jumps", "frames_lost", "bus_off_events")


def fast(max_examples: int) -> Callable[[Any], Any]:
    """Bounded, reproducible hypothesis settings (no example database: CI sees the same cases)."""
    return settings(
        max_examples=max_examples, deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
    )


# ============================================================================ ingest rigs
ROLES = ("position", "pressure_a", "pressure_b", "current", "counter", "status")


@dataclass
class JointRef:
    """What the reference model knows of one joint: its cantools message and signal per role."""

    index: int
    message: Any
    signals: dict[str, str | None]
    modulo: int


@dataclass
class Rig:
    """One ingest under test (a factory: every example starts from an empty store) and its reference."""

    name: str
    make: Callable[[], FrameIngest]
    joints: list[JointRef]
    history_len: int

    @property
    def configured(self) -> list[tuple[int, bool]]:
        return [(j.message.frame_id, bool(j.message.is_extended_frame)) for j in self.joints]

    def by_key(self) -> dict[tuple[int, bool], JointRef]:
        return {(j.message.frame_id, bool(j.message.is_extended_frame)): j for j in self.joints}


def _project_rig(name: str) -> Rig:
    """A shipped config's ingest; ``NAME:python`` its Python implementation (the kernel's
    reference), ``NAME`` as the daemon builds it (the compiled ingest where it was built)."""
    name, _, impl = name.partition(":")
    cfg = load_config(CONFIGS / f"{name}.yaml")
    base = build.build_ingest(cfg)
    db = cantools.database.load_file(str(cfg.can.dbc), strict=True)
    joints = []
    for i, j in enumerate(cfg.joints):
        msg = db.get_message_by_name(j.frame)
        sig = {r: getattr(j.signals, r) for r in ROLES}
        modulo = 1 << msg.get_signal_by_name(sig["counter"]).length if sig["counter"] else 16
        joints.append(JointRef(i, msg, sig, modulo))
    n, h = base.store.n, base.store.position_history.shape[1]
    compiled = False if impl == "python" else None
    return Rig(name, lambda: FrameIngest(specs=base.specs, store=JointSampleStore(n, h), compiled=compiled), joints, h)


# A DBC the shipped configs do not use: a float32 signal (decoded by the DBC plan, in Python and
# in the compiled ingest) and a multiplexed (extended-id) message (cantools, which the compiled
# ingest calls for that message only).
FALLBACK_DBC = """VERSION ""
NS_ :
BS_:
BU_: ARM GATEWAY
BO_ 512 F_State: 8 ARM
 SG_ F_Position : 0|32@1- (1,0) [0|0] "rad" GATEWAY
 SG_ F_Counter : 32|4@1+ (1,0) [0|15] "" GATEWAY
 SG_ F_PressureA : 36|12@1+ (1000,0) [0|4095000] "Pa" GATEWAY
 SG_ F_PressureB : 48|12@1+ (1000,0) [0|4095000] "Pa" GATEWAY
 SG_ F_Status : 60|4@1+ (1,0) [0|15] "" GATEWAY
BO_ 2147484161 M_State: 8 ARM
 SG_ M_Mux M : 0|8@1+ (1,0) [0|0] "" GATEWAY
 SG_ M_Position m0 : 8|24@1- (1e-05,0) [0|0] "rad" GATEWAY
 SG_ M_Current m0 : 32|16@1- (0.001,0) [0|0] "A" GATEWAY
 SG_ M_Other m1 : 8|16@1+ (1,0) [0|0] "" GATEWAY
SIG_VALTYPE_ 512 F_Position : 1;
"""


def _fallback_rig(impl: str) -> Rig:
    """``fallback`` as built (compiled where it was built), ``fallback:python`` the Python reference."""
    db = cantools.database.load_string(FALLBACK_DBC, database_format="dbc", strict=True)
    f, m = db.get_message_by_name("F_State"), db.get_message_by_name("M_State")
    refs = [
        JointRef(
            0,
            f,
            {"position": "F_Position", "pressure_a": "F_PressureA", "pressure_b": "F_PressureB", "current": None, "counter": "F_Counter", "status": "F_Status"},
            16,
        ),
        JointRef(1, m, {"position": "M_Position", "pressure_a": None, "pressure_b": None, "current": "M_Current", "counter": None, "status": None}, 16),
    ]
    specs = []
    for r in refs:
        names = [r.signals[k] for k in ROLES if r.signals[k] is not None]
        codec = MessageCodec(r.message, names)  # role order == the order build.joint_signal_names uses
        assert codec.fallback == r.message.is_multiplexed()  # cantools only for the multiplexed one
        s = r.signals
        specs.append(JointFrameSpec(r.index, codec, bool(s["pressure_a"]), bool(s["current"]), bool(s["counter"]), bool(s["status"]), r.modulo))
    compiled = False if impl == "python" else None
    return Rig("fallback", lambda: FrameIngest(specs=specs, store=JointSampleStore(2, 16), compiled=compiled), refs, 16)


_RIGS: dict[str, Rig] = {}


def rig(name: str) -> Rig:
    if name not in _RIGS:
        if name.partition(":")[0] == "fallback":
            _RIGS[name] = _fallback_rig(name.partition(":")[2])
        else:
            _RIGS[name] = _project_rig(name)
    return _RIGS[name]


class Reference:
    """An independent model of the ingest, written from its documented behaviour: cantools
    decodes, one counter per drop reason, the rolling-counter rule, a flat-then-shifting
    position history, and the bus-off state."""

    def __init__(self, r: Rig) -> None:
        self.by_key = r.by_key()
        n, h = len(r.joints), r.history_len
        self.c = dict.fromkeys(MODELLED_COUNTERS, 0)
        self.history = np.zeros((n, h))
        self.p_a = np.zeros(n)
        self.p_b = np.zeros(n)
        self.current = np.zeros(n)
        self.status = np.zeros(n, dtype=np.int64)
        self.counter = np.full(n, -1, dtype=np.int64)
        self.frames = np.zeros(n, dtype=np.int64)
        self.rx = np.zeros(n)
        self.bus_off = False

    def feed(self, msg: can.Message) -> str:
        """Apply one frame; return the counter it lands in ('frames_decoded' or a drop reason)."""
        c = self.c
        c["frames_received"] += 1
        if msg.is_error_frame:
            if msg.arbitration_id & ERR_BUSOFF:
                self.bus_off = True
                c["bus_off_events"] += 1
            elif msg.arbitration_id & ERR_RESTARTED:
                self.bus_off = False
            return self._count("error_frames")
        if msg.is_remote_frame:
            return self._count("remote_frames")
        ref = self.by_key.get((msg.arbitration_id, bool(msg.is_extended_id)))
        if ref is None:
            return self._count("unknown_id")
        if len(msg.data) != ref.message.length:
            return self._count("wrong_length")
        try:
            d = ref.message.decode(bytes(msg.data), decode_choices=False, scaling=True)
            v = {role: float(d[name]) for role, name in ref.signals.items() if name is not None}
            if not all(math.isfinite(x) for x in v.values()):
                raise ValueError("non-finite")
        except Exception:
            return self._count("decode_errors")
        j = ref.index
        if "counter" in v:
            ctr = int(v["counter"])
            last = int(self.counter[j])
            if last >= 0:
                gap = (ctr - last) % ref.modulo
                if gap == 0:
                    return self._count("duplicate")
                if gap != 1:
                    c["counter_jumps"] += 1
                    c["frames_lost"] += gap - 1
            self.counter[j] = ctr
        if "status" in v:
            self.status[j] = int(v["status"])
        h = self.history[j]
        if self.frames[j] == 0:
            h[:] = v["position"]
        else:
            h[:-1] = h[1:].copy()
            h[-1] = v["position"]
        if "pressure_a" in v:
            self.p_a[j], self.p_b[j] = v["pressure_a"], v["pressure_b"]
        if "current" in v:
            self.current[j] = v["current"]
        self.rx[j] = msg.timestamp
        self.frames[j] += 1
        self.bus_off = False
        return self._count("frames_decoded")

    def _count(self, reason: str) -> str:
        self.c[reason] += 1
        return reason

    def assert_matches(self, ing: FrameIngest) -> None:
        got = ing.counters.as_dict()
        assert {k: got[k] for k in MODELLED_COUNTERS} == self.c
        s = ing.store
        # exact: the fast codec computes raw * scale + offset as cantools does
        assert np.array_equal(s.position_history, self.history)
        assert np.array_equal(s.p_a_pa, self.p_a) and np.array_equal(s.p_b_pa, self.p_b)
        assert np.array_equal(s.current_a, self.current)
        assert np.array_equal(s.status_bits, self.status)
        assert np.array_equal(s.counter, self.counter)
        assert np.array_equal(s.frames, self.frames)
        fin = np.isfinite(self.rx)
        assert np.array_equal(s.rx_time_s[fin], self.rx[fin])
        assert ing.bus_off == self.bus_off


def _set_bits(data: bytes, sig: Any, raw: int) -> bytes:
    """Overwrite a little-endian integer signal's bits in ``data``."""
    v = int.from_bytes(data, "little")
    mask = ((1 << sig.length) - 1) << sig.start
    return ((v & ~mask) | ((raw << sig.start) & mask)).to_bytes(len(data), "little")


timestamps = st.floats()  # any float: NaN, ±inf, negative, subnormal, huge
error_ids = st.one_of(st.integers(0, 0x1FFFFFFF), st.sampled_from([ERR_BUSOFF, ERR_RESTARTED, ERR_BUSOFF | ERR_RESTARTED, 0x4, 0x20000040 & 0x1FFFFFFF]))


@st.composite
def any_frame(draw: st.DrawFn, r: Rig) -> can.Message:
    """Any frame a bus can deliver: configured ids (either id width, random payloads with a
    small rolling counter so duplicates, gaps and in-sequence frames all occur), other ids,
    error and remote frames, every length 0..8 and CAN FD lengths, any timestamp."""
    ts = draw(timestamps)
    kind = draw(st.sampled_from(("configured",) * 4 + ("other", "error", "remote")))
    if kind == "error":
        return can.Message(timestamp=ts, arbitration_id=draw(error_ids), is_extended_id=True, is_error_frame=True, data=draw(st.binary(max_size=8)))
    if kind == "other":
        ext = draw(st.booleans())
        arb = draw(st.integers(0, 0x1FFFFFFF if ext else 0x7FF))
    else:
        arb, ext = draw(st.sampled_from(r.configured))
        ext = draw(st.sampled_from((ext, ext, ext, not ext)))
    if kind == "remote":
        return can.Message(timestamp=ts, arbitration_id=arb, is_extended_id=ext, is_remote_frame=True, dlc=draw(st.integers(0, 8)))
    data = draw(st.one_of(st.binary(min_size=8, max_size=8), st.binary(max_size=8), st.binary(min_size=9, max_size=64)))
    if len(data) >= 4 and draw(st.integers(0, 7)) == 0:  # NaN / inf bit patterns (a float32 position in the fallback DBC)
        data = struct.pack("<f", draw(st.sampled_from((math.nan, math.inf, -math.inf)))) + data[4:]
    ref = r.by_key().get((arb, ext))
    if ref is not None and len(data) == ref.message.length and ref.signals["counter"]:
        sig = ref.message.get_signal_by_name(ref.signals["counter"])
        data = _set_bits(data, sig, draw(st.integers(0, 3)))
    return can.Message(timestamp=ts, arbitration_id=arb, is_extended_id=ext, data=data, is_fd=len(data) > 8)


def _delta(before: dict[str, int], after: dict[str, int]) -> dict[str, int]:
    return {k: after[k] - before[k] for k in after if after[k] != before[k]}


@pytest.mark.slow
@pytest.mark.parametrize("rig_name", [*INGEST_RIGS, "fallback", "fallback:python"])
@fast(200)
@given(data=st.data())
def test_every_frame_is_decoded_or_dropped_for_exactly_one_reason(rig_name: str, data: st.DataObject) -> None:
    """For any sequence of frames: handle() never raises; each frame moves frames_received and
    exactly one of frames_decoded / the drop reasons by one (so decoded + dropped() == received);
    the counters, the store and bus_off equal the independent reference model after every frame."""
    r = rig(rig_name)
    ing, ref = r.make(), Reference(r)
    for msg in data.draw(st.lists(any_frame(r), max_size=30), label="frames"):
        before = ing.counters.as_dict()
        ing.handle(msg)
        reason = ref.feed(msg)
        d = _delta(before, ing.counters.as_dict())
        assert d.pop("frames_received") == 1
        landed = {k: v for k, v in d.items() if k in ("frames_decoded", *DROP_REASONS)}
        assert landed == {reason: 1}, (msg, d)
        c = ing.counters
        assert c.frames_decoded + c.dropped() == c.frames_received
        ref.assert_matches(ing)
        assert np.isfinite(ing.store.position_history).all() and np.isfinite(ing.store.p_a_pa).all()
        assert np.isfinite(ing.store.p_b_pa).all() and np.isfinite(ing.store.current_a).all()


def _raw_range(sig: Any) -> tuple[int, int]:
    """The raw values a sensor may send for ``sig``: its DBC min..max, within its bit width."""
    lo_bits = -(1 << (sig.length - 1)) if sig.is_signed else 0
    hi_bits = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    lo, hi = lo_bits, hi_bits
    if sig.minimum is not None and sig.maximum is not None and sig.maximum > sig.minimum:
        lo = max(lo, math.ceil((sig.minimum - sig.offset) / sig.scale))
        hi = min(hi, math.floor((sig.maximum - sig.offset) / sig.scale))
    return lo, hi


@st.composite
def good_or_garbage(draw: st.DrawFn, r: Rig) -> tuple[str, int, dict[str, int], float, int]:
    """(kind, joint, raw signal values, timestamp, garbage selector)."""
    kind = draw(st.sampled_from(("good", "good", "good", "error", "remote", "unknown", "flipped", "short", "long", "duplicate")))
    j = draw(st.integers(0, len(r.joints) - 1))
    msg = r.joints[j].message
    raws = {s.name: draw(st.integers(*_raw_range(s))) for s in msg.signals}
    ts = draw(st.floats(allow_nan=False, allow_infinity=False) if kind == "good" else timestamps)
    return kind, j, raws, ts, draw(st.integers(0, 2**32))


@pytest.mark.parametrize("rig_name", INGEST_RIGS)
@fast(200)
@given(data=st.data())
def test_good_frames_survive_interleaved_garbage(rig_name: str, data: st.DataObject) -> None:
    """Good frames (encoded by cantools from raw values in the DBC ranges, in-sequence counters)
    interleaved with garbage that must be dropped (error/remote frames, unknown ids, the same
    id with the other id width, truncated or CAN FD-length copies, re-sent counters with other
    payloads, NaN/inf timestamps) land in the store with exactly the values they encode: the
    garbage changes nothing, is counted as dropped, and no gap or duplicate is invented."""
    r = rig(rig_name)
    ing = r.make()
    n = len(r.joints)
    next_ctr = [data.draw(st.integers(0, j.modulo - 1), label=f"first counter {j.index}") for j in r.joints]
    goods: list[list[tuple[dict[str, float], float, bytes]]] = [[] for _ in range(n)]
    configured = set(r.configured)
    n_garbage = n_dup = 0
    for kind, j, raws, ts, pick in data.draw(st.lists(good_or_garbage(r), max_size=60), label="ops"):
        ref = r.joints[j]
        m = ref.message
        rng = np.random.default_rng(pick)
        if kind == "good":
            if ref.signals["counter"]:
                raws[ref.signals["counter"]] = next_ctr[j]
                next_ctr[j] = (next_ctr[j] + 1) % ref.modulo
            phys = {s.name: raws[s.name] * s.scale + s.offset for s in m.signals}
            payload = bytes(m.encode(phys, scaling=True, strict=True))
            ing.handle(can.Message(timestamp=ts, arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame, data=payload))
            goods[j].append((phys, ts, payload))
            continue
        if kind == "duplicate" and not goods[j]:
            kind = "error"  # nothing to duplicate yet: the frame would be fresh data
        if kind == "error":
            msg = can.Message(timestamp=ts, arbitration_id=pick & 0x1FFFFFFF, is_extended_id=True, is_error_frame=True)
        elif kind == "remote":
            msg = can.Message(timestamp=ts, arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame, is_remote_frame=True, dlc=m.length)
        elif kind == "unknown":
            ext = bool(pick & 1)
            arb = int(rng.integers(0, 0x1FFFFFFF if ext else 0x7FF, endpoint=True))
            if (arb, ext) in configured:
                arb ^= 0x400
            msg = can.Message(timestamp=ts, arbitration_id=arb, is_extended_id=ext, data=rng.bytes(8))
        else:
            payload = bytes(m.encode({s.name: raws[s.name] * s.scale + s.offset for s in m.signals}, scaling=True, strict=True))
            if kind == "flipped":
                msg = can.Message(timestamp=ts, arbitration_id=m.frame_id, is_extended_id=not m.is_extended_frame, data=payload)
            elif kind == "short":
                k = pick % m.length
                msg = can.Message(timestamp=ts, arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame, data=payload[:k], dlc=k)
            elif kind == "long":
                extra = rng.bytes(1 + pick % 56)
                msg = can.Message(timestamp=ts, arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame, data=payload + extra, is_fd=True)
            else:  # duplicate: the last accepted counter again, any other payload
                ctr_sig = m.get_signal_by_name(ref.signals["counter"])
                last_ctr = (next_ctr[j] - 1) % ref.modulo
                msg = can.Message(timestamp=ts, arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame, data=_set_bits(payload, ctr_sig, last_ctr))
                n_dup += 1
        ing.handle(msg)
        n_garbage += 1

    c, s = ing.counters, ing.store
    n_good = sum(len(g) for g in goods)
    assert c.frames_decoded == n_good and c.dropped() == n_garbage and c.duplicate == n_dup
    assert c.frames_received == n_good + n_garbage
    assert c.counter_jumps == 0 and c.frames_lost == 0
    for ref in r.joints:
        j, sig = ref.index, ref.signals
        g = goods[j]
        assert s.frames[j] == len(g)
        if not g:
            assert not s.position_history[j].any() and s.counter[j] == -1
            continue
        phys, ts, _ = g[-1]
        positions = [p[sig["position"]] for p, _, _ in g]
        expect = ([positions[0]] * r.history_len + positions[1:])[-r.history_len :]
        assert s.position_history[j].tolist() == expect  # exact: the raw values are on the DBC grid
        if sig["pressure_a"]:
            assert (s.p_a_pa[j], s.p_b_pa[j]) == (phys[sig["pressure_a"]], phys[sig["pressure_b"]])
        if sig["current"]:
            assert s.current_a[j] == phys[sig["current"]]
        if sig["status"]:
            assert s.status_bits[j] == int(phys[sig["status"]])
        if sig["counter"]:
            assert s.counter[j] == (next_ctr[j] - 1) % ref.modulo
        assert s.rx_time_s[j] == ts
    for a in (s.position_history, s.p_a_pa, s.p_b_pa, s.current_a):
        assert np.isfinite(a).all()


@pytest.mark.parametrize("rig_name", ["fallback", "fallback:python"])
@fast(400)
@given(payload=st.binary(min_size=8, max_size=8), ctr=st.integers(0, 15), ts=timestamps)
@example(payload=struct.pack("<f", math.nan) + bytes(4), ctr=0, ts=1.0)  # NaN position bits
@example(payload=struct.pack("<f", math.inf) + bytes(4), ctr=0, ts=1.0)
@example(payload=struct.pack("<f", -math.inf) + bytes(4), ctr=0, ts=1.0)
@example(payload=bytes([5]) + bytes(7), ctr=0, ts=1.0)  # multiplexer id not in the DBC
@example(payload=bytes([1]) + bytes(7), ctr=0, ts=1.0)  # a mux page without the position signal
def test_fallback_codec_never_stores_non_finite_values(rig_name: str, payload: bytes, ctr: int, ts: float) -> None:
    """With a DBC beyond the shipped ones (a float32 position, decoded by the plan; a
    multiplexed message, by cantools), compiled and in Python: a well-formed frame whose bits
    decode to NaN/inf, or a mux page without the configured signals, is counted as a decode
    error; nothing non-finite reaches the store."""
    r = rig(rig_name)
    ing = r.make()
    f, m = r.joints[0].message, r.joints[1].message
    for msg in (
        can.Message(timestamp=ts, arbitration_id=f.frame_id, is_extended_id=False, data=_set_bits(payload, f.get_signal_by_name("F_Counter"), ctr)),
        can.Message(timestamp=ts, arbitration_id=m.frame_id, is_extended_id=True, data=payload),
    ):
        ing.handle(msg)
    c, s = ing.counters, ing.store
    assert c.frames_decoded + c.decode_errors == 2 and c.frames_received == 2
    assert c.frames_decoded == int(s.frames.sum())
    for a in (s.position_history, s.p_a_pa, s.p_b_pa, s.current_a):
        assert np.isfinite(a).all()
    (pos,) = struct.unpack_from("<f", payload)
    assert (s.frames[0] == 1) == math.isfinite(pos)
    assert (s.frames[1] == 1) == (payload[0] == 0)


# ============================================================================ fuzz run
class ListBus:
    """A bus whose recv() hands out a prepared list (None when empty); an exception item is raised."""

    def __init__(self, items: Sequence[can.Message | Exception]) -> None:
        self._it: Iterator[can.Message | Exception] = iter(items)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        x = next(self._it, None)
        if isinstance(x, Exception):
            raise x
        return x


FUZZ_FRAMES = 200_000
NOMINAL_LOAD_FPS = 6 * 1000  # grips6: six joints at 1 kHz


def test_fuzz_drain_random_frames() -> None:
    """200k seeded random frames through drain() (in 10k-frame drains, with a few bus errors
    in between): nothing raises; drain() returns the frames it read; the tap sees every frame;
    every counter equals the count predicted from how each frame was built; the store holds the
    last accepted frame of each joint, finite; and it sustains well over the bus load."""
    r = rig("grips6")
    ing = r.make()
    seen: list[int] = [0]
    ing.tap = lambda msg: seen.__setitem__(0, seen[0] + 1)
    rng = np.random.default_rng(20240601)
    ids = [j.message.frame_id for j in r.joints]
    pos_sig = [j.message.get_signal_by_name(j.signals["position"]) for j in r.joints]
    scale = pos_sig[0].scale
    assert all(p.start == 0 and p.length == 24 and p.is_signed and p.scale == scale for p in pos_sig)  # grips6 layout
    ctr_start = r.joints[0].message.get_signal_by_name(r.joints[0].signals["counter"]).start
    assert ctr_start == 56

    kinds = rng.choice(10, size=FUZZ_FRAMES, p=[0.45, 0.05, 0.08, 0.05, 0.08, 0.05, 0.08, 0.06, 0.05, 0.05])
    joint = rng.integers(0, 6, size=FUZZ_FRAMES)
    seq = rng.random(FUZZ_FRAMES) < 0.5
    blob = rng.bytes(FUZZ_FRAMES * 8)
    lens = rng.integers(0, 8, size=FUZZ_FRAMES)  # 0..7: wrong for an 8-byte frame
    other = rng.integers(0x120, 0x800, size=FUZZ_FRAMES)
    ext_ids = rng.integers(0, 0x20000000, size=FUZZ_FRAMES)
    ts = rng.normal(1.7e9, 1e3, size=FUZZ_FRAMES)
    ts[rng.random(FUZZ_FRAMES) < 0.01] = np.nan
    ts[rng.random(FUZZ_FRAMES) < 0.01] = -np.inf
    ts[rng.random(FUZZ_FRAMES) < 0.01] = -5.0

    expect = dict.fromkeys(MODELLED_COUNTERS, 0)
    last_ctr = [-1] * 6
    sent_ctr = [0] * 6
    last_pos_raw: list[int | None] = [None] * 6
    bus_off = False
    items: list[can.Message | Exception] = []

    def expect_valid(j: int, c: int, d: bytes, bus_off: bool) -> bool:
        """What the ingest must do with a well-formed frame of joint j with counter c; the new bus_off."""
        if last_ctr[j] >= 0 and (c - last_ctr[j]) % 16 == 0:
            expect["duplicate"] += 1
            return bus_off
        if last_ctr[j] >= 0 and (c - last_ctr[j]) % 16 != 1:
            expect["counter_jumps"] += 1
            expect["frames_lost"] += (c - last_ctr[j]) % 16 - 1
        last_ctr[j] = c
        last_pos_raw[j] = int.from_bytes(d[:3], "little", signed=True)
        expect["frames_decoded"] += 1
        return False  # decoded data clears bus-off

    t_build = time.perf_counter()
    for i in range(FUZZ_FRAMES):
        k, j, t = int(kinds[i]), int(joint[i]), float(ts[i])
        d = blob[8 * i : 8 * i + 8]
        if k == 0:  # a valid frame (half in sequence, half with a random counter)
            c = (sent_ctr[j] + 1) % 16 if seq[i] else d[7] & 0x0F
            sent_ctr[j] = c
            d = d[:7] + bytes([(d[7] & 0xF0) | c])
            msg = can.Message(timestamp=t, arbitration_id=ids[j], is_extended_id=False, data=d)
            bus_off = expect_valid(j, c, d, bus_off)
        elif k == 1:  # FD-length payload on a valid id
            msg = can.Message(timestamp=t, arbitration_id=ids[j], is_extended_id=False, data=d * 8, is_fd=True)
            expect["wrong_length"] += 1
        elif k == 2:
            msg = can.Message(timestamp=t, arbitration_id=ids[j], is_extended_id=False, data=d[: lens[i]], dlc=int(lens[i]))
            expect["wrong_length"] += 1
        elif k == 3:  # the right number as a 29-bit id
            msg = can.Message(timestamp=t, arbitration_id=ids[j], is_extended_id=True, data=d)
            expect["unknown_id"] += 1
        elif k == 4:
            msg = can.Message(timestamp=t, arbitration_id=int(other[i]), is_extended_id=False, data=d[: lens[i] + 1])
            expect["unknown_id"] += 1
        elif k == 5:
            msg = can.Message(timestamp=t, arbitration_id=int(ext_ids[i]), is_extended_id=True, data=d)
            expect["unknown_id"] += 1
        elif k in (6, 7):  # error frames, some bus-off / restarted
            cls = int(ext_ids[i]) & ~(ERR_BUSOFF | ERR_RESTARTED)
            cls |= ERR_BUSOFF if k == 7 and d[0] & 1 else ERR_RESTARTED if k == 7 else 0
            msg = can.Message(timestamp=t, arbitration_id=cls, is_extended_id=True, is_error_frame=True, data=d)
            expect["error_frames"] += 1
            if cls & ERR_BUSOFF:
                bus_off = True
                expect["bus_off_events"] += 1
            elif cls & ERR_RESTARTED:
                bus_off = False
        elif k == 8:
            msg = can.Message(timestamp=t, arbitration_id=ids[j], is_extended_id=False, is_remote_frame=True, dlc=8)
            expect["remote_frames"] += 1
        else:  # a valid id carrying random bytes, counter and all
            msg = can.Message(timestamp=t, arbitration_id=ids[j], is_extended_id=False, data=d)
            c = d[7] & 0x0F
            sent_ctr[j] = c
            bus_off = expect_valid(j, c, d, bus_off)
        items.append(msg)
        if i % 50_000 == 49_999:
            items.append(OSError("interface went down"))
    expect["frames_received"] = FUZZ_FRAMES
    t_build = time.perf_counter() - t_build

    bus = ListBus(items)
    t0 = time.perf_counter()
    reads: list[int] = []
    while True:
        n = ing.drain(bus)  # type: ignore[arg-type]
        reads.append(n)
        if n == 0:
            break
    elapsed = time.perf_counter() - t0
    fps = FUZZ_FRAMES / elapsed
    print(f"\nfuzz: {FUZZ_FRAMES} frames drained in {elapsed:.2f} s = {fps:,.0f} frames/s (building them: {t_build:.2f} s)")

    c = ing.counters
    got = c.as_dict()
    assert {k: got[k] for k in MODELLED_COUNTERS} == expect
    assert c.frames_decoded + c.dropped() == c.frames_received == seen[0] == FUZZ_FRAMES
    assert c.bus_errors == reads.count(-1) == 4  # every one raised is counted; no frame read before it is lost
    assert max(reads) <= ing.max_frames_per_drain and sum(x for x in reads if x > 0) <= FUZZ_FRAMES
    assert ing.bus_off == bus_off
    assert all(p is not None for p in last_pos_raw)
    assert ing.store.position_history[:, -1].tolist() == [p * scale for p in last_pos_raw]  # type: ignore[operator]
    assert np.array_equal(ing.store.counter, last_ctr)
    for a in (ing.store.position_history, ing.store.p_a_pa, ing.store.p_b_pa):
        assert np.isfinite(a).all()
    assert fps > 2 * NOMINAL_LOAD_FPS, f"ingest too slow for the bus: {fps:.0f} frames/s"


@functools.cache
def _grips6_cfg() -> Config:
    return load_config(CONFIGS / "grips6.yaml")


def _cycle_after_frames(bad_ts: float) -> tuple[int, Exception | None]:
    """One pipeline cycle after a frame per joint, joint 2's stamped ``bad_ts``: (fault mask, what pack() raised)."""
    from proprio.core.pipeline import Pipeline
    from proprio.core.tare import TareControl

    cfg = _grips6_cfg()
    ing = build.build_ingest(cfg)
    stage = build.build_stage(cfg)
    pl = Pipeline(ing, build.build_joint_state_builder(cfg), stage, TareControl(stage, 10), cfg.can.stale_after_ms * 1e-3)
    now = 1.7e9
    for j, spec in enumerate(ing.specs):
        n = spec.codec.signal_names
        data = spec.codec.encode({n[0]: 0.1, n[1]: 1.0e7, n[2]: 1.0e7, n[3]: 1})
        ing.handle(can.Message(timestamp=bad_ts if j == 2 else now, arbitration_id=spec.codec.frame_id, is_extended_id=False, data=data))
    pl.step(now, 0.001, False, False)
    try:
        pl.pack(int(now * 1e9))
    except Exception as e:  # noqa: BLE001 - the property is that nothing escapes
        return pl.mask, e
    return pl.mask, None


@pytest.mark.parametrize("bad_ts", [-5.0, math.nan, math.inf, 1.0e10], ids=["negative", "nan", "inf", "year-2286"])
def test_garbage_timestamp_marks_the_joint_and_never_crashes_the_cycle(bad_ts: float) -> None:
    """Downstream of the ingest (which stores a frame's timestamp as given): a frame with a
    nonsensical bus timestamp makes its joint faulty (stale) and the cycle still packs its
    messages (a NaN/inf or far-future stamp crashed the cycle's pack until this was found here)."""
    mask, err = _cycle_after_frames(bad_ts)
    assert err is None, repr(err)
    assert mask & (1 << 2), f"joint 2 not flagged (mask {mask:#x})"


_TIMES = st.one_of(
    st.floats(-2.0, 2.0).map(lambda d: 1.7e9 + d),  # around the cycle's clock: fresh, stale, just ahead
    st.sampled_from((math.nan, math.inf, -math.inf, 1.7e308, -1.7e308, 1.7e9 + 1.0, 1.7e9 - 0.005, 1.7e9 + 1.0000001)),
)


@pytest.mark.slow
@fast(400)
@given(rx=st.lists(_TIMES, min_size=6, max_size=6), bits=st.lists(st.sampled_from((0, 0, 0, 1, 4)), min_size=6, max_size=6), now_d=st.floats(-1e-3, 1e-3))
def test_cycle_freshness_matches_the_joint_by_joint_reference(rx: list[float], bits: list[int], now_d: float) -> None:
    """The cycle's freshness verdict (a few scalar tests in the common case, joint by joint
    otherwise) against the elementwise definition: stale = not (0 ≤ age ≤ stale_after or age
    ≥ −1 s ahead), the mask names stale and sensor-faulty joints, newest/oldest are taken over
    trusted times (a broken one counts as now)."""
    from proprio.core.pipeline import FUTURE_TOLERANCE_S, Pipeline
    from proprio.core.tare import TareControl
    from proprio.estimator.quality import Flags

    cfg = _grips6_cfg()
    ing = build.build_ingest(cfg)
    stage = build.build_stage(cfg)
    pl = Pipeline(ing, build.build_joint_state_builder(cfg), stage, TareControl(stage, 10), cfg.can.stale_after_ms * 1e-3)
    store = ing.store
    store.frames[:] = 1
    store.rx_time_s[:] = rx
    store.status_bits[:] = bits
    now = 1.7e9 + now_d
    with np.errstate(invalid="ignore", over="ignore"):
        pl.step(now, 0.001, False, False)
        r = np.array(rx)
        age = now - r
        stale = ~((age <= pl.stale_after_s) & (age >= -FUTURE_TOLERANCE_S))
        sensor = np.array(bits) != 0
        want_mask = sum(1 << j for j in range(6) if stale[j] or sensor[j])
        trusted = np.where(np.isfinite(age) & (age >= -FUTURE_TOLERANCE_S), r, now) if stale.any() else r
    assert pl.mask == want_mask
    assert bool(pl.flags & Flags.STALE_JOINT) == bool(stale.any())
    assert bool(pl.flags & Flags.SENSOR_FAULT) == bool(sensor.any())
    assert pl.newest_s == float(trusted.max()) and pl.oldest_s == float(trusted.min())
    if stale.any() or sensor.any():
        assert not pl.flags & Flags.VALID


# ============================================================================ wire format
def _expect_joint_ok(b: bytes, n_arrays: int) -> bool:
    return len(b) >= HEADER.size + DT.size and b[0] == 1 and len(b) == HEADER.size + DT.size + 8 * b[1] * n_arrays


@st.composite
def near_valid_payload(draw: st.DrawFn) -> bytes:
    """Bytes shaped like a message: version 1 (mostly) or 2, a joint count, a length at or near a valid one."""
    version = draw(st.sampled_from((1, 1, 1, 0, 2, 255)))
    n = draw(st.integers(0, 40))
    target = draw(st.sampled_from((WRENCH.size, WRENCH_V2.size, HEADER.size + DT.size + 8 * n, HEADER.size + DT.size + 24 * n)))
    size = max(2, target + draw(st.sampled_from((0, 0, 0, -1, 1, -8, 8))))
    body = draw(st.binary(min_size=size - 2, max_size=size - 2))
    return bytes([version, n]) + body


as_buffer = st.sampled_from((bytes, bytearray, memoryview))


@fast(500)
@given(payload=st.one_of(st.binary(max_size=400), near_valid_payload()), wrap=as_buffer)
def test_wire_decoders_accept_exactly_the_documented_layouts(payload: bytes, wrap: Callable[[bytes], Any]) -> None:
    """Any payload (bytes, bytearray or memoryview) either decodes — exactly when its length and
    version match the documented layout — or raises WireFormatError and nothing else."""
    cases: list[tuple[Callable[[Any], Any], bool]] = [
        (decode_wrench, (len(payload) == WRENCH.size and payload[0] == 1) or (len(payload) == WRENCH_V2.size and payload[0] == 2)),
        (lambda p: decode_joint(p, 1), _expect_joint_ok(payload, 1)),
        (lambda p: decode_joint(p, 3), _expect_joint_ok(payload, 3)),
    ]
    for fn, ok in cases:
        try:
            out = fn(wrap(payload))
        except WireFormatError:
            assert not ok, payload.hex()
        else:
            assert ok, payload.hex()
            assert out.seq == struct.unpack_from("<Q", payload, 8)[0]


f32_finite = st.floats(width=32, allow_nan=False, allow_infinity=False)
i64 = st.integers(-(2**63), 2**63 - 1)


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


@fast(400)
@given(
    flags=st.integers(0, 2**16 - 1),
    mask=st.integers(0, 2**32 - 1),
    seq=st.integers(0, 2**64 - 2),
    frame_id=st.integers(0, 255),
    sample_ns=i64,
    publish_ns=i64,
    w=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=6, max_size=6),
    condition=st.one_of(st.floats(min_value=0.0, max_value=3.4e38), st.just(math.inf)),
    age_ms=f32_finite,
    wrap=as_buffer,
)
def test_wrench_round_trip(
    flags: int,
    mask: int,
    seq: int,
    frame_id: int,
    sample_ns: int,
    publish_ns: int,
    w: list[float],
    condition: float,
    age_ms: float,
    wrap: Callable[[bytes], Any],
) -> None:
    """decode_wrench(pack(...)) returns every field: flags, mask, seq (+1 per message), frame id,
    both times, the six f64 components bit for bit; condition and age as f32, the condition
    clamped to 3e38 (so inf stays representable)."""
    enc = WrenchEncoder(frame_id)
    enc.seq = seq
    s = decode_wrench(wrap(bytes(enc.pack(flags, mask, sample_ns, publish_ns, np.array(w), condition, age_ms))))
    assert (s.flags, s.joint_fault_mask, s.seq, s.frame_id, s.sample_time_ns, s.publish_time_ns) == (flags, mask, seq, frame_id, sample_ns, publish_ns)
    assert s.force_n + s.torque_nm == tuple(w)
    assert s.condition == _f32(min(condition, 3.0e38)) and s.data_age_ms == _f32(age_ms)
    assert s.valid == bool(flags & 1)
    s2 = decode_wrench(enc.pack(0, 0, 0, 0, np.zeros(6), 1.0, 0.0))
    assert s2.seq == seq + 1
    assert s.force_n + s.torque_nm == tuple(w), "a decoded sample must not alias the encoder's buffer"


@fast(400)
@given(
    n=st.integers(0, 40),
    n_arrays=st.sampled_from((1, 3)),
    flags=st.integers(0, 2**16 - 1),
    mask=st.integers(0, 2**32 - 1),
    seq=st.integers(0, 2**64 - 2),
    sample_ns=i64,
    publish_ns=i64,
    dt=st.floats(allow_nan=False, allow_infinity=False),
    data=st.data(),
)
def test_joint_round_trip(n: int, n_arrays: int, flags: int, mask: int, seq: int, sample_ns: int, publish_ns: int, dt: float, data: st.DataObject) -> None:
    """decode_joint(pack(...)) returns every header field and the arrays bit for bit (NaN and
    inf too); the decoded arrays are copies (re-packing the encoder's buffer does not change
    them); a joint-state message is never read as a torque message or the other way round."""
    arrays = [np.array(data.draw(st.lists(st.floats(), min_size=n, max_size=n)), dtype=float) for _ in range(n_arrays)]
    enc = JointEncoder(n, n_arrays)
    enc.seq = seq
    buf = enc.pack(flags, mask, sample_ns, publish_ns, dt, *arrays)
    s = decode_joint(buf, n_arrays)
    assert (s.flags, s.joint_fault_mask, s.seq, s.sample_time_ns, s.publish_time_ns, s.dt_s) == (flags, mask, seq, sample_ns, publish_ns, dt)
    assert len(s.arrays) == n_arrays
    for got, want in zip(s.arrays, arrays):
        assert got.dtype == np.float64 and got.shape == (n,)
        assert got.tobytes() == want.tobytes()
    enc.pack(0, 0, 0, 0, 0.0, *[np.full(n, 7.0)] * n_arrays)
    for got, want in zip(s.arrays, arrays):
        assert got.tobytes() == want.tobytes(), "a decoded sample must not alias the encoder's buffer"
    if n > 0:
        with pytest.raises(WireFormatError):
            decode_joint(bytes(buf), 4 - n_arrays)


# ============================================================================ config loader
def _load_plain(name: str) -> dict[str, Any]:
    """A shipped config as plain YAML data, with its two file paths made absolute."""
    d = read_yaml(CONFIGS / f"{name}.yaml")
    d["robot"]["urdf"] = str(CONFIGS / d["robot"]["urdf"])
    d["can"]["dbc"] = str(CONFIGS / d["can"]["dbc"])
    return d


_PLAIN: dict[str, dict[str, Any]] = {}

Tok = str | int
PathT = tuple[Tok, ...]


def plain(name: str) -> dict[str, Any]:
    if name not in _PLAIN:
        _PLAIN[name] = _load_plain(name)
    return copy.deepcopy(_PLAIN[name])


def dotted(path: PathT) -> str:
    """The key path as ConfigError spells it: ``joints[2].actuator.kind``."""
    out = ""
    for t in path:
        out = f"{out}[{t}]" if isinstance(t, int) else (f"{out}.{t}" if out else str(t))
    return out


def is_prefix(a: str, b: str) -> bool:
    """``a`` names ``b`` or one of its enclosing keys (on component boundaries)."""
    return b == a or b.startswith(a + ".") or b.startswith(a + "[")


def related(a: str, b: str) -> bool:
    return is_prefix(a, b) or is_prefix(b, a)


def node_paths(data: Any, path: PathT = ()) -> Iterator[PathT]:
    """Every key path below the root, containers and leaves."""
    items: Any = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else ()
    for k, v in items:
        p = (*path, k)
        yield p
        yield from node_paths(v, p)


def get_at(data: Any, path: PathT) -> Any:
    for t in path:
        data = data[t]
    return data


@functools.cache
def hints(cls: Any) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _strip_none(tp: Any) -> Any:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _tagged(tp: Any, node: Any) -> Any:
    """The dataclass a tagged-union value selects by its ``kind``."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType) and all(dataclasses.is_dataclass(a) for a in typing.get_args(tp)):
        for a in typing.get_args(tp):
            if isinstance(node, dict) and node.get("kind") in typing.get_args(hints(a)["kind"]):
                return a
    return tp


@dataclass(frozen=True)
class Slot:
    """What the schema says about one key path."""

    annotation: Any  # the field's type, Optional stripped
    meta: Mapping[str, Any]  # range limits (num())
    required: bool  # a dataclass field without a default
    in_dataclass: bool  # the parent is a dataclass (not a dict[str, X] or a list)
    optional: bool  # None is a valid value


def slot_at(data: Any, path: PathT) -> Slot:
    tp: Any = Config
    meta: Mapping[str, Any] = {}
    node = data
    required = in_dc = optional = False
    for t in path:
        tp = _tagged(_strip_none(tp), node)
        if dataclasses.is_dataclass(tp):
            f = {x.name: x for x in dataclasses.fields(tp)}[t]  # type: ignore[index]
            raw = hints(tp)[t]
            meta = f.metadata
            required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            in_dc = True
        elif typing.get_origin(tp) is tuple:
            args = typing.get_args(tp)
            raw = args[0] if len(args) == 2 and args[1] is Ellipsis else args[t]  # type: ignore[index]
            required = in_dc = False
        elif typing.get_origin(tp) is dict:
            raw = typing.get_args(tp)[1]
            meta, required, in_dc = {}, False, False
        else:
            raise KeyError(f"no schema below {dotted(path)}")
        optional = _strip_none(raw) is not raw
        tp = raw
        node = node[t] if isinstance(node, (dict, list)) and (isinstance(t, int) or t in node) else None
    return Slot(_tagged(_strip_none(tp), node), meta, required, in_dc, optional)


def category(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, (int, float)):
        return "number"
    return {str: "str", list: "list", dict: "dict"}.get(type(v), "other")


_SCALARS = st.one_of(
    st.booleans(),
    st.integers(-(10**30), 10**30),
    st.sampled_from((10**400, -(10**400), 2**63, -(2**64))),
    st.floats(),
    st.text(max_size=12),
    st.sampled_from(
        (
            "",
            "~",
            "~nosuchuser/arm.urdf",
            "x" * 300,
            "a\x00b",
            "..",
            "/",
            "grips6.urdf",
            "grips6.dbc",
            "pallet4.urdf",
            "pallet4.dbc",
            "grips6.yaml",
            "momentum",
            "lugre",
            "tcp/127.0.0.1:7447",
        )
    ),
)
GARBAGE = st.recursive(
    st.one_of(st.none(), _SCALARS),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.one_of(st.text(max_size=8), st.integers(-3, 3)), inner, max_size=4)),
    max_leaves=10,
)


def _of_category(cat: str) -> st.SearchStrategy[Any]:
    return GARBAGE.filter(lambda v: category(v) not in (cat, "null"))


def _parse(d: dict[str, Any]) -> Config:
    return parse_config(d, CONFIGS)


def _config_error(d: dict[str, Any]) -> ConfigError | None:
    """Parse; None if it loads, the ConfigError if not (anything else propagates and fails the test)."""
    try:
        _parse(d)
    except ConfigError as e:
        assert "\n" not in str(e), f"a config error is one line: {str(e)!r}"
        assert e.key, f"a mutation inside the config must name a key: {e}"
        return e
    return None


SECTIONS = {f.name for f in dataclasses.fields(Config)}


def is_real_key(key: str) -> bool:
    """``key`` lies in one of the config's sections (not a made-up or empty path)."""
    return re.split(r"[.\[]", key, maxsplit=1)[0] in SECTIONS


def cross_reference(path: PathT, key: str, slot: Slot) -> bool:
    """Errors legitimately reported where something is *used*: another file swapped in (URDF,
    DBC, parameters), the closed-chain map between the URDF joints and the configured ones, or
    joints sharing one set point frame that disagree about it (reported at the later joint)."""
    shared_frame = (
        len(path) >= 4
        and path[0] == "joints"
        and path[2] == "setpoint"
        and re.fullmatch(rf"joints\[\d+\]\.setpoint\.{re.escape(str(path[3]))}", key) is not None
    )
    return is_real_key(key) and (slot.annotation is Path or path[:2] == ("robot", "closed_chain") or key.startswith("robot.closed_chain") or shared_frame)


@functools.cache
def _paths(name: str) -> list[PathT]:
    return list(node_paths(plain(name)))


@pytest.mark.parametrize("name", PROJECT_CONFIGS)
def test_shipped_configs_parse_from_a_dict(name: str) -> None:
    """The baseline the mutations start from: each shipped config parses (from its dict, paths resolved)."""
    assert _parse(plain(name)).joints


@pytest.mark.slow
@pytest.mark.parametrize("name", PROJECT_CONFIGS)
@fast(250)
@given(data=st.data())
@example(data=None)  # the counterexamples found: unhashable tagged-union kinds (TypeError before the fix)
def test_wrong_type_is_config_error_at_that_key(name: str, data: st.DataObject | None) -> None:
    """Replacing any value (leaf, list, mapping, actuator) by one of another kind — a string for
    a number, a list for a mapping, a nested dict for a bool, '' for a string — raises
    ConfigError whose key is exactly that path (``.kind`` appended for a tagged union)."""
    cases: list[tuple[PathT, Any]] = []
    if data is None:
        cases = [(("joints", 0, "actuator", "kind"), [1]), (("joints", 1, "actuator", "kind"), {"a": 1}), (("estimator", "kind"), [])]
    else:
        d0 = plain(name)
        path = data.draw(st.sampled_from([p for p in _paths(name) if get_at(d0, p) is not None]), label="path")
        old = get_at(d0, path)
        new = data.draw(st.just("") if isinstance(old, str) and data.draw(st.booleans()) else _of_category(category(old)), label="new")
        cases = [(path, new)]
    for path, new in cases:
        d = plain(name)
        get_at(d, path[:-1])[path[-1]] = new
        e = _config_error(d)
        assert e is not None, f"{dotted(path)} = {new!r} was accepted"
        assert e.key in (dotted(path), dotted(path) + ".kind"), (dotted(path), str(e))


@functools.cache
def _range_candidates(name: str) -> list[tuple[PathT, Any, Mapping[str, Any]]]:
    """(path, annotation, limits) of every numeric field with range limits in a dataclass node
    of the config, whether or not the file sets it."""
    d = plain(name)
    out = []
    for path in [(), *node_paths(d)]:
        node = get_at(d, path)
        if not isinstance(node, dict):
            continue
        try:
            cls = slot_at(d, path).annotation if path else Config
        except KeyError:
            continue
        if not dataclasses.is_dataclass(cls):
            continue
        for f in dataclasses.fields(cls):
            tp = _strip_none(hints(cls)[f.name])
            if tp in (int, float) and any(f.metadata.get(b) is not None for b in ("ge", "gt", "le", "lt")):
                out.append(((*path, f.name), tp, f.metadata))
    return out


@st.composite
def out_of_range(draw: st.DrawFn, tp: Any, meta: Mapping[str, Any]) -> Any:
    """A number of the field's type that breaks one of its limits (or NaN/inf for a float)."""
    bounds = [b for b in ("ge", "gt", "le", "lt") if meta.get(b) is not None]
    b = draw(st.sampled_from(bounds))
    lim = meta[b]
    big = draw(st.integers(0, 4)) == 0  # an integer beyond the float range
    if tp is int:
        if b in ("ge", "gt"):
            top = math.ceil(lim) - 1 if b == "ge" else math.floor(lim)
            return -(10**400) if big else draw(st.integers(max_value=top))
        bottom = math.floor(lim) + 1 if b == "le" else math.ceil(lim)
        return 10**400 if big else draw(st.integers(min_value=bottom))
    if draw(st.integers(0, 5)) == 0:
        return draw(st.sampled_from((math.nan, math.inf, -math.inf)))
    finite = dict(allow_nan=False, allow_infinity=False)
    if b == "ge":
        return -(10**400) if big else draw(st.floats(max_value=lim, **finite).filter(lambda x: x < lim))
    if b == "gt":
        return -(10**400) if big else draw(st.floats(max_value=lim, **finite))
    if b == "le":
        return 10**400 if big else draw(st.floats(min_value=lim, **finite).filter(lambda x: x > lim))
    return 10**400 if big else draw(st.floats(min_value=lim, **finite))


@pytest.mark.slow
@pytest.mark.parametrize("name", PROJECT_CONFIGS)
@fast(250)
@given(data=st.data())
def test_out_of_range_number_is_config_error_at_that_key(name: str, data: st.DataObject) -> None:
    """A number beyond a field's documented limits (incl. NaN, ±inf and integers too large for
    a float), set in the file or added where the file leaves the default, raises ConfigError
    at exactly that key saying which limit (or 'finite')."""
    path, tp, meta = data.draw(st.sampled_from(_range_candidates(name)), label="field")
    value = data.draw(out_of_range(tp, meta), label="value")
    d = plain(name)
    get_at(d, path[:-1])[path[-1]] = value
    e = _config_error(d)
    assert e is not None, f"{dotted(path)} = {value!r} was accepted"
    assert e.key == dotted(path), str(e)
    assert re.search(r"must be [<>]=? |finite", e.message), e.message


_ALL_FIELD_NAMES = {f.name for c in vars(config_schema).values() if dataclasses.is_dataclass(c) for f in dataclasses.fields(c)}
new_keys = st.one_of(
    st.text(max_size=10), st.integers(-5, 5), st.sampled_from(("", "kind ", "Robot", "rate-hz", "a.b", "x[0]", "j7_extra", "two\nlines"))
).filter(lambda k: k not in _ALL_FIELD_NAMES)


@pytest.mark.slow
@pytest.mark.parametrize("name", PROJECT_CONFIGS)
@fast(150)
@given(data=st.data())
@example(data=None)
def test_unknown_key_is_named(name: str, data: st.DataObject | None) -> None:
    """Adding a key the schema does not know to any section, joint, actuator or the root raises
    ConfigError 'unknown key' at that key; added to a free mapping (plant friction, closed-chain
    tree) the error is at or below it (a non-string key: at the mapping)."""
    d = plain(name)
    if data is None:  # the root with an empty key was reported at key '' (naming nothing) before the fix
        path, k, value = (), "", 1
    else:
        maps = [p for p in [(), *node_paths(d)] if isinstance(get_at(d, p), dict)]
        path = data.draw(st.sampled_from(maps), label="mapping")
        k = data.draw(new_keys, label="key")
        if k in get_at(d, path):
            return
        value = data.draw(GARBAGE, label="value")
    get_at(d, path)[k] = value
    free = bool(path) and not dataclasses.is_dataclass(slot_at(plain(name), path).annotation)
    e = _config_error(d)
    if free:
        if e is not None:
            assert is_prefix(dotted(path), e.key), (dotted(path), str(e))
            if not isinstance(k, str):
                assert e.key == dotted(path) and "keys must be strings" in e.message
        return
    assert e is not None, f"unknown key {k!r} in {dotted(path)!r} was accepted"
    shown = str(k) or repr(k)
    assert e.key == (f"{dotted(path)}.{shown}" if path else shown) and "unknown key" in e.message, str(e)


@pytest.mark.slow
@pytest.mark.parametrize("name", PROJECT_CONFIGS)
@fast(250)
@given(data=st.data())
def test_deleting_a_key_names_it_or_is_harmless(name: str, data: st.DataObject) -> None:
    """Deleting a required key raises ConfigError 'required key is missing' at exactly that key;
    deleting an optional key or a list element either loads (the default applies) or raises
    ConfigError naming that key, an enclosing one, or (for a cross-reference such as the
    closed chain or a file) another real key."""
    d = plain(name)
    path = data.draw(st.sampled_from(_paths(name)), label="path")
    s = slot_at(d, path)
    parent = get_at(d, path[:-1])
    del parent[path[-1]]
    where = dotted(path) if isinstance(path[-1], str) else dotted(path[:-1])
    e = _config_error(d)
    if s.required and s.in_dataclass:
        assert e is not None and e.key == dotted(path) and "required" in e.message, (dotted(path), e)
    elif e is not None:
        assert related(where, e.key) or cross_reference(path, e.key, s), (where, str(e))


def _anchor(path: PathT) -> str:
    """The enclosing section of a leaf: cross-field checks report a sibling within it."""
    p = list(path[:-1])
    while p and isinstance(p[-1], int):
        p.pop()
    return dotted(tuple(p))


FOUND_BUGS: list[tuple[PathT, Any]] = [  # each raised something else than ConfigError before the fix
    (("joints", 0, "actuator", "kind"), [1]),  # TypeError: unhashable type: 'list'
    (("robot", "urdf"), "x" * 300),  # OSError: File name too long
    (("robot", "urdf"), "~nosuchuser/arm.urdf"),  # RuntimeError: Could not determine home directory
    (("can", "dbc"), "a\x00b"),  # ValueError: embedded null byte
    (("simulator", "seed"), 10**400),  # fine (no limits), but:
    (("estimator", "direct", "window"), 10**400),  # OverflowError: int too large to convert to float
    (("gateway", "rate_hz"), -(10**400)),  # OverflowError
    (("robot", "name"), 10**400),
]


@pytest.mark.slow
@pytest.mark.parametrize("name", PROJECT_CONFIGS)
@fast(250)
@given(data=st.data())
@example(data=None)
def test_arbitrary_garbage_raises_only_config_error(name: str, data: st.DataObject | None) -> None:
    """Any value anywhere — None, bools, huge or negative numbers, NaN, odd strings ('~user',
    NUL bytes, 300 characters, other files of configs/), nested lists and dicts — either loads
    or raises ConfigError (never TypeError/OSError/OverflowError…), naming the key, an
    enclosing or contained key, a sibling in the same section (cross-field checks), or, for a
    file path or the closed chain, the key that refers to it."""
    cases = FOUND_BUGS if data is None else [(data.draw(st.sampled_from(_paths(name)), label="path"), data.draw(GARBAGE, label="value"))]
    for path, value in cases:
        _check_garbage(name, path, value)


def _check_garbage(name: str, path: PathT, value: Any) -> None:
    d = plain(name)
    s = slot_at(d, path)
    get_at(d, path[:-1])[path[-1]] = value
    e = _config_error(d)
    if e is None or cross_reference(path, e.key, s):
        return
    assert related(dotted(path), e.key) or is_prefix(_anchor(path), e.key) or is_prefix(e.key, _anchor(path)), (dotted(path), value, str(e))


TRICKY_YAML = (
    "2001-13-45",
    "2024-02-30 25:61:00",
    "!!int abc",
    "!!float x",
    "!!timestamp x",
    "!!binary x",
    "!!python/object:os.system x",
    "0x_",
    "0o9",
    "1e400",
    "-.inf",
    ".nan",
    "9" * 5000,
    "~",
    "null",
    "[",
    "{a: 1",
    "*undefined",
    "&a",
    "'unterminated",
    '"\\x"',
    "12:30:00",
    "yes",
    "on",
    "0b102",
    "1_000",
    "@",
    "%",
    "!",
    "? x",
    "- - -",
    "{[1]: 2}",
    "!!map [1]",
    "!!seq {a: 1}",
    "|",
    ">-",
)
_VALUE = re.compile(r"(?<=: )[^\s,\]\}#][^,\]\}#\n]*")


@pytest.fixture(scope="module")
def yaml_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with copies of the grips6 files, so the config's relative paths resolve there."""
    d = tmp_path_factory.mktemp("yaml-mutations")
    for f in ("grips6.yaml", "grips6.urdf", "grips6.dbc"):
        shutil.copy(CONFIGS / f, d / f)
    return d


@pytest.mark.slow
@fast(120)
@given(data=st.data())
@example(data=None)
def test_yaml_text_mutation_raises_only_config_error(yaml_dir: Path, data: st.DataObject | None) -> None:
    """load_config on the grips6 file with one value's text replaced by a YAML oddity (bad
    dates, failing explicit tags, unterminated flow, a 5000-digit integer, …) or random text
    either loads or raises ConfigError — one line, as the CLI prints it — and nothing else."""
    text = (yaml_dir / "grips6.yaml").read_text()
    body = text.index("robot:")  # not inside the header comment
    spans = [m.span() for m in _VALUE.finditer(text, body)]
    if data is None:
        a = text.index("name: grips6") + len("name: ")
        subs = [((a, a + len("grips6")), t) for t in TRICKY_YAML]  # every oddity once, on robot.name
    else:
        span = data.draw(st.sampled_from(spans), label="value")
        subs = [
            (span, data.draw(st.one_of(st.sampled_from(TRICKY_YAML), st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=20)), label="text"))
        ]
    p = yaml_dir / "mutated.yaml"
    for (a, b), new in subs:
        p.write_text(text[:a] + new + text[b:])
        try:
            load_config(p)
        except ConfigError as e:
            assert "\n" not in str(e), f"{new!r}: a config error is one line: {str(e)!r}"
