"""One DBC codec, derived from cantools' message database, for every path.

cantools is the reference (and reads the DBC); decoding a frame through it costs tens
of µs in Python, too much for several thousand frames a second, so each message is
compiled once into a plan: per signal, where its raw bits sit in the frame read as one
integer (a shift and a mask over the little-endian integer for Intel signals, over the
big-endian one for Motorola signals), how to read them (two's complement, or IEEE 754
float32/float64) and cantools' own conversion (``raw * scale + offset`` with the very
scale and offset objects cantools uses, so the arithmetic is the same).  The plan covers
frames of 0 to 64 bytes (classic CAN with any DLC, CAN FD) and signals of 1 to 64 bits
at any position (wider integer signals too, in Python).  One plan serves:

* :meth:`MessageCodec.decode`: the Python ingest and the simulator's set point reader;
* the compiled ingest (``drivers/_ingest.c``), which gets the same plans
  (:func:`drivers.ingest._kernel_spec`);
* :class:`FrameEncoder`: the set point frames the gateway sends, and
  :meth:`MessageCodec.encode` (the simulator's sensor frames).

Only multiplexed messages are left to cantools (decode and encode).  A layout no path
can handle (a signal outside its frame, a frame over 64 bytes, configured signals on
different multiplexer pages, a float of another width) raises :class:`SignalError` at
construction, naming the signal, so the config layer can name the key.
``tests/test_codec_property.py`` checks every path against cantools on random layouts.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
from cantools.database.conversion import BaseConversion, IdentityConversion

#: how a signal's raw bits are read
INT, FLOAT32, FLOAT64 = 0, 1, 2
#: the longest payload of any CAN frame (CAN FD), bytes
MAX_FRAME_BYTES = 64

_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
# from this magnitude on a double rounds to ±inf as a float32 (FLT_MAX plus half its ulp,
# the tie going to the even neighbour, inf); below it, to a finite float32
_F32_OVERFLOW = (2.0 - 2.0**-24) * 2.0**127
# a bound on |physical| below which no value of the signal can be non-finite
_FINITE_BOUND = 1e308


class SignalError(ValueError):
    """A layout no codec path can handle; ``signal`` names the signal (None: the message)."""

    def __init__(self, signal: str | None, message: str) -> None:
        super().__init__(message)
        self.signal = signal


@dataclass(frozen=True)
class SignalPlan:
    """Where one signal sits in its frame and how its raw bits become a physical value.

    The frame of ``n`` bytes is read as one unsigned integer: ``int.from_bytes(data,
    "little")`` for an Intel signal, ``"big"`` for a Motorola one (``big_endian``); the raw
    bits are ``(word >> shift) & mask``.  ``physical = raw * scale + offset`` with cantools'
    conversion objects (an int scale and offset compute exactly, as in cantools); for an
    identity conversion of a float signal ``offset`` is ``-0.0``, which leaves every value,
    -0.0 included, unchanged."""

    name: str
    shift: int  # bit position of the raw value's least significant bit in the word
    mask: int  # (1 << length) - 1
    sign_bit: int  # 1 << (length - 1) for a signed integer signal, 0 otherwise
    scale: int | float
    offset: int | float
    big_endian: bool
    length: int  # bits
    kind: int  # INT, FLOAT32 or FLOAT64
    identity: bool  # cantools' identity conversion (physical = raw)
    raw_min: int  # an integer signal's raw range (two's complement or unsigned); 0 for floats
    raw_max: int

    @property
    def value_bound(self) -> float:
        """An upper bound on |physical| over every raw value (inf for a float signal)."""
        if self.kind != INT:
            return math.inf
        try:
            return float(max(-self.raw_min, self.raw_max) * abs(self.scale) + abs(self.offset))
        except OverflowError:
            return math.inf


def signal_plan(sig: Any, frame_len: int) -> SignalPlan:
    """The plan of cantools signal ``sig`` in a frame of ``frame_len`` bytes; SignalError if it
    does not fit in the frame or is a float of another width than 32 or 64 bits."""
    n = int(sig.length)
    if n < 1:
        raise SignalError(sig.name, f"signal {sig.name}: length {n} bits")
    if sig.byte_order == "little_endian":
        shift = int(sig.start)
        big = False
    else:
        k, b = divmod(int(sig.start), 8)
        shift = 8 * frame_len - (8 * k + (7 - b)) - n  # the MSB is sig.start, counted from the top
        big = True
    if shift < 0 or shift + n > 8 * frame_len:
        raise SignalError(sig.name, f"signal {sig.name} ({n} bits from bit {sig.start}, {sig.byte_order}) does not fit in a {frame_len}-byte frame")
    conv = BaseConversion.factory(scale=sig.scale, offset=sig.offset, choices=None, is_float=bool(sig.is_float))
    identity = isinstance(conv, IdentityConversion)
    if sig.is_float:
        if n not in (32, 64):
            raise SignalError(sig.name, f"signal {sig.name}: a float signal is 32 or 64 bits, not {n}")
        kind = FLOAT32 if n == 32 else FLOAT64
        return SignalPlan(sig.name, shift, (1 << n) - 1, 0, 1 if identity else conv.scale, -0.0 if identity else conv.offset, big, n, kind, identity, 0, 0)
    if sig.is_signed:
        sign_bit = 1 << (n - 1)
        lo, hi = -sign_bit, sign_bit - 1
    else:
        sign_bit, lo, hi = 0, 0, (1 << n) - 1
    return SignalPlan(sig.name, shift, (1 << n) - 1, sign_bit, conv.scale, conv.offset, big, n, INT, identity, lo, hi)


def _all_finite(values: list[Any]) -> bool:
    """Every value finite as a double (an integer past a double's range is not)."""
    try:
        return all(map(math.isfinite, values))
    except OverflowError:  # an exact integer conversion (cantools' too) past 1.8e308
        return False


def _f32_bits(x: float) -> int:
    """The float32 nearest ``x`` (±inf past the float32 range, as a C cast), as its 32 bits."""
    if x >= _F32_OVERFLOW:
        x = math.inf
    elif x <= -_F32_OVERFLOW:
        x = -math.inf
    return int.from_bytes(_F32.pack(x), "little")


def _f64_bits(x: float) -> int:
    return int.from_bytes(_F64.pack(x), "little")


class MessageCodec:
    """Decode/encode selected signals of one DBC message, in a fixed order.

    :param message: the cantools message.  :param signal_names: the signals :meth:`decode`
    returns, in this order.  KeyError for a name the message does not have; SignalError for
    a layout no path can handle."""

    def __init__(self, message: Any, signal_names: Sequence[str]) -> None:
        self.message = message
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.is_extended: bool = message.is_extended_frame
        self.signal_names = tuple(signal_names)
        by_name = {s.name: s for s in message.signals}
        missing = [n for n in signal_names if n not in by_name]
        if missing:
            raise KeyError(f"signals {missing} not in message {message.name}")
        if self.length > MAX_FRAME_BYTES:
            raise SignalError(None, f"message {self.name}: {self.length} bytes, a CAN FD frame carries at most {MAX_FRAME_BYTES}")
        #: decoded and encoded by cantools: a multiplexed message (the plan has no pages)
        self.fallback: bool = bool(message.is_multiplexed())
        self.all_plans = tuple(signal_plan(s, self.length) for s in message.signals)
        by_plan = {p.name: p for p in self.all_plans}
        self.plans = tuple(by_plan[n] for n in signal_names)
        if self.fallback:
            _check_pages([by_name[n] for n in signal_names], self.name)
        self._needs_be = any(p.big_endian for p in self.plans)
        # per selected signal: (shift, mask, sign bit, scale, offset, big-endian[, kind])
        self._int_ops = tuple((p.shift, p.mask, p.sign_bit, p.scale, p.offset, p.big_endian) for p in self.plans)
        self._ops = tuple((p.shift, p.mask, p.sign_bit, p.scale, p.offset, p.big_endian, p.kind) for p in self.plans)
        #: a value of the selected signals may be NaN or ±inf (a float signal, or a conversion that overflows)
        self.may_be_non_finite: bool = any(p.value_bound >= _FINITE_BOUND for p in self.plans)
        self._encoder: FrameEncoder | None = None
        if not self.fallback and not self.may_be_non_finite:
            self.decode = self._decode_ints  # type: ignore[method-assign]  # the common case, one loop without branches on the kind

    def plan(self, name: str) -> SignalPlan:
        """The plan of any signal of the message."""
        for p in self.all_plans:
            if p.name == name:
                return p
        raise KeyError(f"signal {name} not in message {self.name}")

    def decode(self, data: bytes | bytearray) -> list[float]:
        """Physical values of the selected signals (cantools' conversion applied).

        Raises ValueError for a frame that is not the message's length and for a signal
        value that is NaN or ±inf (a value the store must never hold); a multiplexed
        (cantools) decode also raises for a frame it cannot decode."""
        if len(data) != self.length:
            raise ValueError(f"{self.name}: {len(data)} bytes, expected {self.length}")
        if self.fallback:
            d = self.message.decode(bytes(data), decode_choices=False, scaling=True)
            vals = [float(d[n]) for n in self.signal_names]  # OverflowError for an integer past a double
            if not all(map(math.isfinite, vals)):
                raise ValueError(f"{self.name}: non-finite signal value in {bytes(data).hex()}")
            return vals
        le = int.from_bytes(data, "little")
        be = int.from_bytes(data, "big") if self._needs_be else 0
        out = []
        for shift, mask, sign_bit, scale, offset, big, kind in self._ops:
            raw = ((be if big else le) >> shift) & mask
            if kind:
                raw = (_F32 if kind == FLOAT32 else _F64).unpack(raw.to_bytes(4 if kind == FLOAT32 else 8, "little"))[0]
            elif sign_bit and raw & sign_bit:
                raw -= sign_bit << 1
            out.append(raw * scale + offset)
        if self.may_be_non_finite and not _all_finite(out):
            raise ValueError(f"{self.name}: non-finite signal value in {bytes(data).hex()}")
        return out

    def _decode_ints(self, data: bytes | bytearray) -> list[float]:
        """:meth:`decode` of a message whose selected signals are integers that cannot overflow."""
        if len(data) != self.length:
            raise ValueError(f"{self.name}: {len(data)} bytes, expected {self.length}")
        le = int.from_bytes(data, "little")
        be = int.from_bytes(data, "big") if self._needs_be else 0
        out = []
        for shift, mask, sign_bit, scale, offset, big in self._int_ops:
            raw = ((be if big else le) >> shift) & mask
            if sign_bit and raw & sign_bit:
                raw -= sign_bit << 1
            out.append(raw * scale + offset)
        return out

    def encode(self, values: dict[str, float]) -> bytes:
        """Encode physical values (every signal of the message; missing ones are 0).

        An integer signal's raw value is rounded (half to even, as cantools) and saturated
        to its bit range, as a sensor would; a float signal takes the nearest float (±inf
        past a float32's range).  ValueError for NaN in an integer signal."""
        if self.fallback:
            full = {s.name: values.get(s.name, 0) for s in self.message.signals}
            return bytes(self.message.encode(full, scaling=True, strict=False))
        enc = self._encoder
        if enc is None:
            enc = self._encoder = FrameEncoder(self, [(p.name, i, 0, 1) for i, p in enumerate(self.all_plans)])
        get = values.get
        return enc.pack([get(p.name, 0.0) for p in self.all_plans])


def _check_pages(signals: list[Any], message: str) -> None:
    """The configured signals of a multiplexed message can be in one frame: per multiplexer,
    their pages (multiplexer ids) share at least one."""
    pages: dict[str, tuple[set[int], str]] = {}
    for s in signals:
        ids = s.multiplexer_ids
        if not ids:
            continue
        mux = s.multiplexer_signal or ""
        if mux not in pages:
            pages[mux] = (set(ids), s.name)
            continue
        common, first = pages[mux]
        common &= set(ids)
        if not common:
            raise SignalError(s.name, f"signal {s.name} of message {message} is never in the same frame as {first} (other multiplexer pages)")


class FrameEncoder:
    """Values → one frame's bytes by the message's plan; the other signals' bits are 0.

    :param codec: the message.  :param sources: per signal written, ``(name, index, a, b)``:
    its physical value is ``(x[index] - a) / b`` of the sequence given to :meth:`pack`.
    :param counter: a rolling counter signal: its raw bits count 0, 1, 2, … one per
    :meth:`pack`, modulo its width.

    An integer signal's raw value is ``round((physical - offset) / scale)`` (half to even,
    as cantools), saturated to the signal's raw range; a float signal's is ``(physical -
    offset) / scale`` as the nearest float32 (±inf past its range) or float64.  SignalError
    for a multiplexed message, a zero scale (a value it cannot encode), a zero ``b``, or a
    counter that is not an integer signal."""

    def __init__(self, codec: MessageCodec, sources: Sequence[tuple[str, int, float, float]], counter: str | None = None) -> None:
        if codec.fallback:
            raise SignalError(None, f"message {codec.name} is multiplexed: its frames are not encoded by the plan")
        self.length = codec.length
        ops = []
        for name, index, a, b in sources:
            p = codec.plan(name)
            if p.scale == 0:
                raise SignalError(name, f"signal {name} has scale 0: no value can be encoded into it")
            if b == 0:
                raise SignalError(name, f"signal {name}: a zero scale before the signal's own")
            ops.append(
                (
                    index,
                    a,
                    b,
                    p.offset if p.kind == INT else (0 if p.identity else p.offset),
                    p.scale,
                    p.kind,
                    p.raw_min,
                    p.raw_max,
                    p.mask,
                    p.shift,
                    p.big_endian,
                )
            )
        # per signal: (index, a, b, DBC offset, DBC scale, kind, lowest raw, highest raw, mask, shift, big-endian)
        self._ops = tuple(ops)
        self._counter: tuple[int, int, bool] | None = None
        if counter is not None:
            c = codec.plan(counter)
            if c.kind != INT:
                raise SignalError(counter, f"counter signal {counter} must be an integer signal")
            self._counter = (c.mask, c.shift, c.big_endian)
        #: the counter's raw value in the next frame packed
        self.count = 0

    def pack(self, x: Sequence[float]) -> bytes:
        """The frame for the values ``x`` (finite; a NaN in an integer signal raises ValueError)."""
        le = 0
        be = 0
        for i, a, b, off, sc, kind, lo, hi, mask, shift, big in self._ops:
            v = ((x[i] - a) / b - off) / sc
            if kind:
                raw = _f32_bits(v) if kind == FLOAT32 else _f64_bits(v)
            else:
                raw = (lo if v < lo else hi if v > hi else round(v)) & mask  # saturate like a sensor would
            if big:
                be |= raw << shift
            else:
                le |= raw << shift
        c = self._counter
        if c is not None:
            mask, shift, big = c
            raw = self.count
            self.count = (raw + 1) & mask
            if big:
                be |= raw << shift
            else:
                le |= raw << shift
        n = self.length
        if be:
            le |= int.from_bytes(be.to_bytes(n, "big"), "little")
        return le.to_bytes(n, "little")


def load_dbc(path: Path | str) -> Any:
    return cantools.database.load_file(str(path), strict=True)


def signal_range(sig: Any) -> tuple[float, float] | None:
    """The physical range of a DBC signal: its [minimum|maximum] where the DBC gives one, else
    the raw range × scale + offset; None for a float signal without one."""
    lo, hi = sig.minimum, sig.maximum
    if lo is not None and hi is not None and hi > lo:
        return float(lo), float(hi)
    if sig.is_float:
        return None
    n = int(sig.length)
    rlo, rhi = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if sig.is_signed else (0, (1 << n) - 1)
    a, b = rlo * float(sig.scale) + float(sig.offset), rhi * float(sig.scale) + float(sig.offset)
    return min(a, b), max(a, b)
