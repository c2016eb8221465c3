"""The one DBC codec (``drivers.dbc``) on random layouts, every path against cantools.

Random messages are built as cantools ``Message``/``Signal`` objects: 1..64-byte frames
(classic CAN with a DLC below 8, CAN FD up to 64 bytes), Intel and Motorola signals of
1..64 bits at any position, signed and unsigned, IEEE float32/float64, cantools' three
conversions (identity, integer, float: scale and offset), multiplexed messages.  The
generator places each signal by its own arithmetic (a shift in the frame read as one
integer) and checks that cantools reads the bits it put there, so the layouts are known
independently of the plan under test.  Then, on random payloads and on edge values (zero,
the raw extremes, NaN and ±inf bit patterns, the largest and the subnormal floats):

* the Python plan's decode (``MessageCodec.decode``) equals cantools' decode bit for bit,
  and refuses (ValueError) exactly the frames where cantools gives a NaN or ±inf;
* the plan's encode (``MessageCodec.encode``) gives cantools' encode where cantools can
  encode the value, and the raw extreme where the value lies beyond it (saturation);
* the compiled ingest and the Python ingest store and count what the independent reference
  model of ``test_properties`` (cantools) does, frame by frame: a non-finite value is
  counted as a decode error and never stored; a message a fast path lacks runs on the path
  that has it, the others stay compiled;
* the set point encoder (``gateway.command._SetpointFrame``) packs what cantools packs for
  the same physical values, saturates beyond them, and counts its rolling counter.
"""

from __future__ import annotations

import math
import random
import struct
from dataclasses import dataclass
from typing import Any

import can
import numpy as np
import pytest
from cantools.database.can import Message, Signal
from cantools.database.conversion import BaseConversion, IdentityConversion
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_properties import ROLES, JointRef, Reference, Rig

from proprio.drivers import kernel
from proprio.drivers.dbc import MessageCodec, SignalError
from proprio.drivers.ingest import FrameIngest, JointFrameSpec
from proprio.drivers.store import JointSampleStore
from proprio.gateway.command import _SetpointFrame

FRAME_LENGTHS = (1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
F32_MAX = struct.unpack("<f", struct.pack("<I", 0x7F7FFFFF))[0]
F64_MAX = 1.7976931348623157e308
F32_TINY = struct.unpack("<f", struct.pack("<I", 1))[0]  # the smallest subnormal float32
F64_TINY = 5e-324
EXACT = 2**53

SCALES = st.one_of(
    st.sampled_from([1, 2, -1, 3, 1000, 2**40, 0.5, 0.001, 1e-6, 5.992112452678286e-06, 0.1, -0.25, 1.5, 1e300, 1e-300, 0]),
    st.floats(min_value=1e-9, max_value=1e9, allow_nan=False, allow_infinity=False),
    st.integers(-(2**20), 2**20).filter(bool),
)
OFFSETS = st.one_of(
    st.sampled_from([0, 1, -1, 0.5, -3, 1e6, -(2**60), 2**53 + 1, 1e300, -0.125]),
    st.floats(min_value=-1e9, max_value=1e9, allow_nan=False, allow_infinity=False),
    st.integers(-(2**40), 2**40),
)
SETTINGS = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example],
)


@dataclass(frozen=True)
class Placed:
    """Where the generator put a signal: ``shift`` and ``length`` in the frame read as one
    integer (little-endian for Intel, big-endian for Motorola), and what kind it is."""

    name: str
    shift: int
    length: int
    big_endian: bool
    kind: str  # "int", "f32", "f64"
    signed: bool
    page: int | None  # multiplexer id, None: in every frame


@dataclass
class Layout:
    message: Any
    placed: dict[str, Placed]


def _occupied(shift: int, n: int, big: bool, frame_len: int) -> set[int]:
    """The bits (cantools' numbering: 8 × byte + bit) a signal covers."""
    out = set()
    for p in range(shift, shift + n):
        byte = (frame_len - 1 - (p >> 3)) if big else p >> 3
        out.add(8 * byte + (p & 7))
    return out


def set_raw(data: bytes, pl: Placed, bits: int) -> bytes:
    """``data`` with ``pl``'s raw bits replaced by ``bits`` (its two's complement or IEEE bits)."""
    order = "big" if pl.big_endian else "little"
    w = int.from_bytes(data, order)
    mask = ((1 << pl.length) - 1) << pl.shift
    w = (w & ~mask) | ((bits << pl.shift) & mask)
    return w.to_bytes(len(data), order)


def _raw_range(pl: Placed) -> tuple[int, int]:
    if pl.signed:
        return -(1 << (pl.length - 1)), (1 << (pl.length - 1)) - 1
    return 0, (1 << pl.length) - 1


def place(name: str, kind: str, n: int, big: bool, shift: int, signed: bool, conv: Any, length: int, page: int | None = None) -> tuple[Signal, Placed]:
    """A cantools signal whose raw bits are bits shift..shift+n-1 of the frame read as one
    integer (big-endian for a Motorola signal), and the generator's record of it."""
    if big:
        p = shift + n - 1  # the MSB, in cantools' numbering
        start = 8 * (length - 1 - (p >> 3)) + (p & 7)
    else:
        start = shift
    extra: dict[str, Any] = {} if page is None else {"multiplexer_ids": [page], "multiplexer_signal": "MUX"}
    sig = Signal(name, start, n, byte_order="big_endian" if big else "little_endian", is_signed=signed, conversion=conv, **extra)
    return sig, Placed(name, shift, n, big, kind, signed, page)


def message(frame_id: int, length: int, signals: list[Signal], placed: dict[str, Placed], ext: bool) -> Layout:
    """The cantools message (strict: no overlap, every signal in the frame), checked to read
    each signal where the generator put it."""
    msg = Message(frame_id | (0x10000 if ext else 0), f"M{frame_id:X}", length, signals, is_extended_frame=ext, is_fd=length > 8, strict=True)
    mux = "MUX" in placed
    pages = sorted({pl.page for pl in placed.values()} - {None})
    for pl in placed.values():
        if pl.name == "MUX":
            continue
        probe = set_raw(bytes(length), pl, 1)
        if mux:
            probe = set_raw(probe, placed["MUX"], pl.page if pl.page is not None else (pages[0] if pages else 0))
        raw = msg.decode(probe, decode_choices=False, scaling=False)[pl.name]
        assert raw == (F32_TINY if pl.kind == "f32" else F64_TINY if pl.kind == "f64" else (-1 if pl.signed and pl.length == 1 else 1)), (pl, raw)
    return Layout(msg, placed)


@st.composite
def layouts(draw: st.DrawFn, frame_id: int = 0x100, multiplexed: bool | None = None) -> Layout:
    """One random message (see the module docstring)."""
    length = draw(st.sampled_from(FRAME_LENGTHS))
    mux = (draw(st.booleans()) if multiplexed is None else multiplexed) and length >= 2
    used: set[int] = set()
    signals: list[Signal] = []
    placed: dict[str, Placed] = {}
    if mux:
        signals.append(Signal("MUX", 0, 8, is_multiplexer=True))
        used |= set(range(8))
        placed["MUX"] = Placed("MUX", 0, 8, False, "int", False, None)
    for k in range(draw(st.integers(1, 6))):
        name = f"S{k}"
        kind = draw(st.sampled_from(("int", "int", "int", "f32", "f64")))
        if kind == "f32" and 8 * length < 32 or kind == "f64" and 8 * length < 64:
            kind = "int"
        n = 32 if kind == "f32" else 64 if kind == "f64" else draw(st.integers(1, min(64, 8 * length)))
        big = draw(st.booleans())
        shift = draw(st.integers(0, 8 * length - n))
        occ = _occupied(shift, n, big, length)
        if occ & used:
            continue
        used |= occ
        signed = kind == "int" and draw(st.booleans())
        identity = draw(st.integers(0, 3)) == 0  # cantools' identity conversion, a quarter of the signals
        conv = BaseConversion.factory(scale=1 if identity else draw(SCALES), offset=0 if identity else draw(OFFSETS), is_float=kind != "int")
        page = draw(st.sampled_from((None, 0, 1))) if mux else None
        sig, pl = place(name, kind, n, big, shift, signed, conv, length, page)
        signals.append(sig)
        placed[name] = pl
    if all(n == "MUX" for n in placed):  # nothing placed beside the multiplexer: bit 8 is free (2 bytes at least)
        sig, pl = place("S9", "int", 1, False, 8 if mux else 0, False, None, length)
        signals.append(sig)
        placed["S9"] = pl
    return message(frame_id, length, signals, placed, draw(st.booleans()))


# Layouts a random draw reaches rarely, by hand: a float64 filling a classic frame (either
# byte order), a float32 at odd bits in a short frame, and in a 64-byte CAN FD frame a
# Motorola float64 at an odd bit, a 64-bit integer spanning 9 bytes and the frame's last bit.
FIXED_LAYOUTS: dict[str, tuple[int, list[tuple[str, str, int, bool, int, bool, tuple[float, float]]]]] = {
    "f64 Intel, 8 bytes": (8, [("P", "f64", 64, False, 0, False, (1, 0))]),
    "f64 Motorola, 8 bytes, scaled": (8, [("P", "f64", 64, True, 0, False, (2.5, -1))]),
    "f32 Motorola and an int, 6 bytes": (
        6,
        [("P", "f32", 32, True, 9, False, (1, 0)), ("C", "int", 7, False, 41, True, (0.5, 3)), ("D", "int", 1, True, 8, False, (1, 0))],
    ),
    "f32 Intel at bit 5, 5 bytes": (
        5,
        [("P", "f32", 32, False, 5, False, (1e-3, 7)), ("C", "int", 3, False, 37, True, (1, 0)), ("D", "int", 5, True, 32, True, (2, -1))],
    ),
    "CAN FD 64 bytes": (
        64,
        [
            ("P", "f64", 64, True, 131, False, (1, 0)),
            ("Q", "int", 64, False, 100, True, (1, 0)),
            ("R", "int", 1, True, 511, False, (1, 0)),
            ("S", "f32", 32, False, 9, False, (-4, 0.25)),
        ],
    ),
}


def fixed_layout(name: str, frame_id: int = 0x200) -> Layout:
    length, specs = FIXED_LAYOUTS[name]
    signals, placed, used = [], {}, set()
    for sig_name, kind, n, big, shift, signed, (scale, offset) in specs:
        occ = _occupied(shift, n, big, length)
        assert not occ & used, sig_name
        used |= occ
        sig, pl = place(sig_name, kind, n, big, shift, signed, BaseConversion.factory(scale=scale, offset=offset, is_float=kind != "int"), length)
        signals.append(sig)
        placed[sig_name] = pl
    return message(frame_id, length, signals, placed, ext=False)


def edge_bits(pl: Placed) -> list[int]:
    """Raw bit patterns at the edges: zero, one, the raw extremes, and for a float NaN, ±inf,
    ±the largest finite, the smallest subnormal, -0.0."""
    mask = (1 << pl.length) - 1
    if pl.kind == "f32":
        return [0, 0x7FC00000, 0x7F800000, 0xFF800000, 0x7F7FFFFF, 0xFF7FFFFF, 1, 0x80000000, 0x3F800000, 0x7FA00001]
    if pl.kind == "f64":
        return [0, 0x7FF8000000000000, 0x7FF0000000000000, 0xFFF0000000000000, 0x7FEFFFFFFFFFFFFF, 0xFFEFFFFFFFFFFFFF, 1, 1 << 63, 0x3FF0000000000000]
    lo, hi = _raw_range(pl)
    return sorted({0, 1 & mask, lo & mask, hi & mask, (lo + 1) & mask, (hi - 1) & mask, mask})


def payloads(lay: Layout, data: st.DataObject, n_random: int = 12) -> list[bytes]:
    """Random payloads, then each signal at each of its edges (the other bits from a seeded
    generator: a 64-byte frame's edges would overflow hypothesis' buffer as drawn bytes)."""
    L = lay.message.length
    out = [bytes(L), b"\xff" * L]
    out += [data.draw(st.binary(min_size=L, max_size=L), label="payload") for _ in range(n_random)]
    rng = random.Random(data.draw(st.integers(0, 2**32 - 1), label="seed"))
    mux = lay.placed.get("MUX")
    pages = sorted({pl.page for pl in lay.placed.values()} - {None}) or [0]
    for pl in lay.placed.values():
        if pl.name == "MUX":
            continue
        for bits in edge_bits(pl):
            d = set_raw(rng.randbytes(L), pl, bits)
            if mux is not None:  # a page that exists (random bits would mostly name none)
                d = set_raw(d, mux, pl.page if pl.page is not None else rng.choice(pages))
            out.append(d)
    return out


def _bits(x: float) -> bytes:
    return struct.pack("<d", float(x))


def _cantools_values(msg: Any, data: bytes, names: list[str]) -> list[float] | None:
    """cantools' physical values of ``names`` (as the store would hold them), or None if
    cantools cannot decode the frame or a value is not finite (a frame to refuse)."""
    try:
        d = msg.decode(data, decode_choices=False, scaling=True)
        vals = [float(d[n]) for n in names]
    except Exception:  # DecodeError (a multiplexer id not in the DBC), KeyError (not on this page), OverflowError
        return None
    return vals if all(map(math.isfinite, vals)) else None


# ============================================================================ the Python plan
@SETTINGS
@given(lay=layouts(), data=st.data())
def test_the_plans_decode_is_cantools_decode_bit_for_bit(lay: Layout, data: st.DataObject) -> None:
    check_decode(lay, data)


def check_decode(lay: Layout, data: st.DataObject) -> None:
    msg = lay.message
    names = [n for n in lay.placed if n != "MUX"]
    pages = sorted({lay.placed[n].page for n in names} - {None})
    if pages:  # the signals of one page (no frame carries two: MessageCodec refuses that, below)
        page = data.draw(st.sampled_from(pages), label="page")
        names = [n for n in names if lay.placed[n].page in (None, page)]
    codec = MessageCodec(msg, names)
    assert codec.fallback == msg.is_multiplexed()
    for d in payloads(lay, data):
        ref = _cantools_values(msg, d, names)
        if ref is None:
            # a non-finite value (ValueError); cantools' own error for a multiplexed frame it cannot read
            with pytest.raises(ValueError if not codec.fallback else Exception):  # noqa: B017
                codec.decode(d)
            continue
        got = codec.decode(d)
        assert [_bits(v) for v in got] == [_bits(v) for v in ref], (d.hex(), got, ref)
    with pytest.raises(ValueError):
        codec.decode(bytes(msg.length + 1))  # not the message's length


@SETTINGS
@given(lay=layouts(multiplexed=True), data=st.data())
def test_signals_on_different_multiplexer_pages_are_refused(lay: Layout, data: st.DataObject) -> None:
    """No frame carries signals of two pages together: a SignalError naming one, at
    construction (the config error naming its key), not a decode error in every frame."""
    pages = {n: pl.page for n, pl in lay.placed.items() if n != "MUX"}
    on = [n for n, p in pages.items() if p is not None]
    if len({pages[n] for n in on}) < 2:
        MessageCodec(lay.message, list(pages))  # one page (or none): fine
        return
    with pytest.raises(SignalError) as ei:
        MessageCodec(lay.message, on)
    assert ei.value.signal in on


def _encode_check(msg: Any, ours: bytes, phys: dict[str, float], placed: dict[str, Placed], skip: set[str] = frozenset()) -> None:  # type: ignore[assignment]
    """``ours`` (the frame the plan encoded for ``phys``) against cantools: per signal, the raw
    value cantools encodes for the same physical value; where cantools cannot (beyond the raw
    range), the extreme on that side."""
    got = msg.decode(ours, decode_choices=False, scaling=False)
    for name, x in phys.items():
        if name in skip:
            continue
        pl = placed[name]
        sig = msg.get_signal_by_name(name)
        try:
            others = {s.name: s.offset for s in msg.signals}  # raw 0 each
            want = msg.decode(bytes(msg.encode({**others, name: x}, scaling=True, strict=False)), decode_choices=False, scaling=False)[name]
        except (OverflowError, ValueError) as e:  # beyond the raw range (or NaN, which an integer signal refuses)
            assert pl.kind == "int" and not math.isnan(x), (name, x, e)
            lo, hi = _raw_range(pl)
            assert got[name] == (hi if (x - sig.offset) / sig.scale > 0 else lo), (name, x, got[name])
            continue
        if pl.kind == "int":
            assert got[name] == want, (name, x, got[name], want)
        else:
            assert _bits(got[name]) == _bits(want) or (math.isnan(got[name]) and math.isnan(want)), (name, x, got[name], want)


def physical_values(lay: Layout, data: st.DataObject, names: list[str]) -> list[dict[str, float]]:
    """Per payload, the physical values cantools decodes (as floats); then edge values: zero,
    huge and tiny, ±inf (and NaN for floats)."""
    msg = lay.message
    out = []
    for d in payloads(lay, data, n_random=6):
        try:
            dec = msg.decode(d, decode_choices=False, scaling=True)
        except Exception:
            continue
        out.append({n: float(dec[n]) for n in names if n in dec})
    f32_tie = (2.0 - 2.0**-24) * 2.0**127  # FLT_MAX plus half its ulp: a float32 rounds it to inf (the even neighbour)
    for x in (
        0.0,
        -0.0,
        1e300,
        -1e300,
        1e-300,
        -1e-300,
        F32_MAX,
        math.nextafter(F32_MAX, math.inf),
        math.nextafter(f32_tie, 0.0),
        f32_tie,
        -f32_tie,
        F64_MAX,
        F32_TINY,
        F32_TINY / 2,
        F64_TINY,
        math.inf,
        -math.inf,
    ):
        out.append({n: x for n in names})
    out.append({n: math.nan for n in names if lay.placed[n].kind != "int"})
    return out


@SETTINGS
@given(lay=layouts(multiplexed=False), data=st.data())
def test_the_plans_encode_is_cantools_encode_and_saturates_beyond_it(lay: Layout, data: st.DataObject) -> None:
    check_encode(lay, data)


def check_encode(lay: Layout, data: st.DataObject) -> None:
    msg = lay.message
    names = list(lay.placed)
    if any(s.scale == 0 for s in msg.signals):
        return  # no value encodes into a zero scale (the set point encoder refuses it, below)
    codec = MessageCodec(msg, names)
    for phys in physical_values(lay, data, names):
        if any(math.isnan(phys[n]) for n in phys if lay.placed[n].kind == "int"):
            continue
        ours = codec.encode(phys)
        assert len(ours) == msg.length
        _encode_check(msg, ours, phys, lay.placed)


# ============================================================================ the ingests
def _roles(lay: Layout, data: st.DataObject) -> dict[str, str | None] | None:
    """Random roles for the message's signals: position, [pressure_a, pressure_b], [current],
    [counter], [status] — the counter and status integer signals whose values a double and
    an int64 hold exactly (the ingest's rule); signals of one multiplexer page."""
    names = [n for n in lay.placed if n != "MUX"]
    pages = {lay.placed[n].page for n in names} - {None}
    if pages:
        page = data.draw(st.sampled_from(sorted(pages)), label="page")
        names = [n for n in names if lay.placed[n].page in (None, page)]
    names = data.draw(st.permutations(names), label="order")
    roles: dict[str, str | None] = dict.fromkeys(ROLES)
    sigs = {n: lay.message.get_signal_by_name(n) for n in names}

    def exact_int(n: str) -> bool:
        pl, s = lay.placed[n], sigs[n]
        lo, hi = _raw_range(pl)
        return pl.kind == "int" and float(max(-lo, hi) * abs(s.scale) + abs(s.offset)) < EXACT and pl.length <= 53

    rest = list(names)
    for role in ("counter", "status"):
        pick = next((n for n in rest if exact_int(n)), None)
        if pick is not None and data.draw(st.booleans(), label=role):
            roles[role] = pick
            rest.remove(pick)
    if not rest:
        return None
    roles["position"] = rest.pop(0)
    if len(rest) >= 2 and data.draw(st.booleans(), label="pressures"):
        roles["pressure_a"], roles["pressure_b"] = rest.pop(0), rest.pop(0)
    if rest and data.draw(st.booleans(), label="current"):
        roles["current"] = rest.pop(0)
    return roles


def _python_only(lay: Layout, roles: dict[str, str | None]) -> bool:
    """The compiled plan lacks the message: multiplexed, or an integer conversion past 2**53
    that only Python's integers compute exactly (cantools does)."""
    if lay.message.is_multiplexed():
        return True
    for n in filter(None, roles.values()):
        s = lay.message.get_signal_by_name(n)
        conv = BaseConversion.factory(scale=s.scale, offset=s.offset, is_float=s.is_float)
        if s.is_float or isinstance(conv, IdentityConversion) or isinstance(conv.scale, float):
            continue
        lo, hi = _raw_range(lay.placed[n])
        m = max(-lo, hi)
        if (m > EXACT) if isinstance(conv.offset, float) else (m * abs(conv.scale) + abs(conv.offset) > EXACT):
            return True
    return False


@st.composite
def ingest_rigs(draw: st.DrawFn) -> tuple[list[Layout], list[dict[str, str | None]]]:
    lays, roles = [], []
    for k in range(draw(st.integers(1, 3))):
        lay = draw(layouts(frame_id=0x100 + k))
        r = _roles(lay, _Draw(draw))  # type: ignore[arg-type]
        if r is not None:
            lays.append(lay)
            roles.append(r)
    return lays, roles


class _Draw:
    """``st.data()``'s draw, inside a composite strategy."""

    def __init__(self, draw: st.DrawFn) -> None:
        self._draw = draw

    def draw(self, strategy: st.SearchStrategy[Any], label: str | None = None) -> Any:
        return self._draw(strategy)


def _specs(lays: list[Layout], roles: list[dict[str, str | None]]) -> tuple[list[JointFrameSpec], list[JointRef]]:
    specs, refs = [], []
    for j, (lay, r) in enumerate(zip(lays, roles)):
        names = [r[k] for k in ROLES if r[k] is not None]
        codec = MessageCodec(lay.message, names)
        modulo = 1 << lay.placed[r["counter"]].length if r["counter"] else 16
        specs.append(JointFrameSpec(j, codec, bool(r["pressure_a"]), bool(r["current"]), bool(r["counter"]), bool(r["status"]), modulo))
        refs.append(JointRef(j, lay.message, r, modulo))
    return specs, refs


@pytest.mark.slow
@SETTINGS
@given(rig=ingest_rigs(), data=st.data())
def test_both_ingests_store_and_count_what_cantools_decodes(rig: tuple[list[Layout], list[dict[str, str | None]]], data: st.DataObject) -> None:
    """Frame by frame, the compiled ingest (where built) and the Python one equal the
    cantools reference model: values bit for bit, every drop counted for its reason, a
    NaN/±inf value a decode error and never stored; only a message the compiled plan lacks
    leaves the compiled path."""
    check_ingests(*rig, data)


def check_ingests(lays: list[Layout], roles: list[dict[str, str | None]], data: st.DataObject) -> None:
    if not lays:
        return
    specs, refs = _specs(lays, roles)
    impls = [False] + ([True] if kernel.kernel_module is not None else [])
    ings = {c: FrameIngest(specs=specs, store=JointSampleStore(len(specs), 4), compiled=c) for c in impls}
    if True in ings:
        assert set(ings[True].off_compiled) == {lay.message.name for lay, r in zip(lays, roles) if _python_only(lay, r)}
    r = Rig("random", lambda: ings[False], refs, 4)
    model = Reference(r)
    frames: list[can.Message] = []
    for lay in lays:
        m = lay.message
        for d in payloads(lay, data, n_random=6):
            frames.append(can.Message(timestamp=1.0, arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame, data=d, is_fd=len(d) > 8))
        frames.append(can.Message(timestamp=1.0, arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame, data=bytes(m.length - 1)))  # short
    frames = data.draw(st.permutations(frames), label="frame order")
    for msg in frames:
        model.feed(msg)
        for ing in ings.values():
            ing.handle(msg)
            model.assert_matches(ing)
            for a in (ing.store.position_history, ing.store.p_a_pa, ing.store.p_b_pa, ing.store.current_a):
                assert np.isfinite(a).all()
    if True in ings:
        a, b = ings[True].store, ings[False].store
        for f in ("position_history", "p_a_pa", "p_b_pa", "current_a", "counter", "status_bits"):
            assert [_bits(v) for v in getattr(a, f).ravel()] == [_bits(v) for v in getattr(b, f).ravel()], f  # -0.0 too


# ============================================================================ the set point encoder
@SETTINGS
@given(lay=layouts(multiplexed=False), data=st.data())
def test_the_setpoint_encoder_packs_what_cantools_encodes(lay: Layout, data: st.DataObject) -> None:
    """``_SetpointFrame`` (the command path's packer, on the shared plan): per joint the
    signal's physical value is (q − position_offset_rad) / position_scale; the frame decodes
    (cantools) to the raw values cantools encodes for those values, or the raw extreme past
    them; the counter's raw bits count 0, 1, 2, … modulo its width; a zero DBC scale or a
    float counter is refused at construction (a config error at check-config)."""
    check_setpoint(lay, data)


def check_setpoint(lay: Layout, data: st.DataObject) -> None:
    msg = lay.message
    names = list(lay.placed)
    counter = data.draw(st.sampled_from([None, *[n for n in names if lay.placed[n].kind == "int"]]), label="counter")
    positions = [n for n in names if n != counter]
    if not positions:
        return
    positions = positions[: data.draw(st.integers(1, len(positions)), label="joints")]
    joints = [
        (i, n, data.draw(st.sampled_from([0.0, 0.25, -1.5]), label="offset"), data.draw(st.sampled_from([1.0, -1.0, 0.5, 3.0]), label="scale"))
        for i, n in enumerate(positions)
    ]
    if any(msg.get_signal_by_name(n).scale == 0 for n in positions):
        with pytest.raises(SignalError) as ei:
            _SetpointFrame(msg, joints, counter)
        assert ei.value.signal in positions
        return
    frame = _SetpointFrame(msg, joints, counter)
    if any(s.scale == 0 for s in msg.signals):
        return  # cantools cannot encode the frame it is compared with (a zero scale elsewhere in it)
    qs = [np.zeros(len(joints))]
    for phys in physical_values(lay, data, positions):
        if any(math.isnan(v) for v in phys.values()):
            continue
        qs.append(np.array([phys.get(n, 0.0) * sc + off if math.isfinite(phys.get(n, 0.0) * sc + off) else phys.get(n, 0.0) for _, n, off, sc in joints]))
    for k, q in enumerate(qs):
        frame.pack(q)
        ours = bytes(frame.msg.data)
        assert len(ours) == msg.length and frame.msg.arbitration_id == msg.frame_id
        sent = {n: (float(q[i]) - off) / sc for i, n, off, sc in joints}
        _encode_check(msg, ours, sent, lay.placed)
        if counter is not None:
            raw = msg.decode(ours, decode_choices=False, scaling=False)[counter]
            width = lay.placed[counter].length
            assert raw & ((1 << width) - 1) == k % (1 << width)
    # a float counter cannot count
    floats = [n for n in names if lay.placed[n].kind != "int" and n not in positions]
    if floats:
        with pytest.raises(SignalError) as ei:
            _SetpointFrame(msg, joints, floats[0])
        assert ei.value.signal == floats[0]


@pytest.mark.parametrize("name", list(FIXED_LAYOUTS))
@settings(SETTINGS, max_examples=25)
@given(data=st.data())
def test_the_hand_made_layouts_on_every_path(name: str, data: st.DataObject) -> None:
    """The layouts of ``FIXED_LAYOUTS`` through every check above: the Python plan's decode and
    encode, both ingests (roles at random), the set point encoder."""
    lay = fixed_layout(name)
    check_decode(lay, data)
    check_encode(lay, data)
    check_setpoint(lay, data)
    roles = _roles(lay, data)
    assert roles is not None
    check_ingests([lay], [roles], data)


# ============================================================================ fault paths, by hand
@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "python"])
def test_a_value_past_a_double_or_a_nan_is_a_decode_error_never_stored(compiled: bool) -> None:
    """A conversion that overflows or a NaN/±inf float: the frame is counted as a decode error
    and the store keeps the last good values; a frame whose values are finite, however huge or
    tiny, is stored exactly.  Three messages: ``Huge``, a 64-bit integer times 1e300 (cantools
    computes that in Python's integers, exactly: the compiled ingest leaves this message to
    Python), ``Wide``, float64 signals times 1e10, and ``Linear``, integers only, a 64-bit
    one times 1e300 plus 0.5 (a float conversion in cantools): both compiled, the kernel's
    own check."""
    if compiled and kernel.kernel_module is None:
        pytest.skip("drivers._ingest not built")
    huge = Message(
        0x321,
        "Huge",
        20,
        [
            Signal("Pos", 0, 64, conversion=BaseConversion.factory(scale=1e300, offset=0)),
            Signal("Cur", 64, 64, conversion=BaseConversion.factory(scale=1e10, offset=0, is_float=True)),
            Signal("Ctr", 128, 4),
        ],
        is_fd=True,
        strict=True,
    )
    wide = Message(
        0x322,
        "Wide",
        20,
        [
            Signal("Pos", 0, 64, conversion=BaseConversion.factory(scale=1e10, offset=0.5, is_float=True)),
            Signal("Cur", 64, 64, conversion=BaseConversion.factory(scale=1e10, offset=0, is_float=True)),
            Signal("Ctr", 128, 4),
        ],
        is_fd=True,
        strict=True,
    )
    linear = Message(
        0x323,
        "Linear",
        20,
        [
            Signal("Pos", 0, 64, is_signed=True, conversion=BaseConversion.factory(scale=1e300, offset=0.5)),
            Signal("Cur", 64, 16, is_signed=True, conversion=BaseConversion.factory(scale=0.001, offset=0)),
            Signal("Ctr", 128, 4),
        ],
        is_fd=True,
        strict=True,
    )
    specs = [JointFrameSpec(j, MessageCodec(m, ["Pos", "Cur", "Ctr"]), False, True, True, False, 16) for j, m in enumerate((huge, wide, linear))]
    assert all(s.codec.may_be_non_finite for s in specs)
    ing = FrameIngest(specs, JointSampleStore(3, 2), compiled=compiled)
    assert ing.compiled == compiled and set(ing.off_compiled) == ({"Huge"} if compiled else set())

    def frame(m: Any, pos: int | float, cur: float, ctr: int) -> can.Message:
        head = pos.to_bytes(8, "little") if isinstance(pos, int) else struct.pack("<d", pos)
        return can.Message(
            timestamp=2.0, arbitration_id=m.frame_id, is_extended_id=False, data=head + struct.pack("<d", cur) + bytes([ctr]) + bytes(3), is_fd=True
        )

    cases = {
        huge: ([(1, F64_TINY), (2**20, 1e-300), (0, -0.0)], [(2**64 - 1, 1.0), (1, F64_MAX), (1, math.nan), (1, math.inf), (2**63, -math.inf)]),
        wide: ([(1.0, F64_TINY), (-1e290, 1e-300), (-0.0, -0.0)], [(F64_MAX, 1.0), (1.0, -F64_MAX), (math.nan, 0.0), (1.0, math.inf), (-math.inf, 1.0)]),
        linear: ([(1, 0.0), ((-4) % 2**64, 2.0), (0, -0.0)], [(2**63 - 1, 1.0), (2**63, 1.0), (2**40, 1.0)]),  # Cur: the double's low 16 bits
    }
    for j, (m, (good, bad)) in enumerate(cases.items()):
        before = ing.counters.as_dict()
        for k, (pos, cur) in enumerate(good[:1] + bad + good[1:]):
            ing.handle(frame(m, pos, cur, k))
            assert np.isfinite(ing.store.position_history).all() and np.isfinite(ing.store.current_a).all()
        c = {n: v - before[n] for n, v in ing.counters.as_dict().items()}
        assert c["frames_decoded"] == 3 and c["decode_errors"] == len(bad) and c["counter_jumps"] == 1 and c["frames_lost"] == len(bad), c
        for (pos, cur), stored in zip(good[1:], ing.store.position_history[j]):  # the last two good frames, exactly cantools' values
            ref = m.decode(frame(m, pos, cur, 0).data, decode_choices=False)
            assert _bits(stored) == _bits(ref["Pos"])
        ref = m.decode(frame(m, *good[-1], 0).data, decode_choices=False)
        assert _bits(ing.store.current_a[j]) == _bits(ref["Cur"]) == _bits(0.0)  # -0.0 × 1e10 + 0; -0.0's low 16 bits: 0
