"""A fast DBC codec compiled from cantools' message definitions.

cantools is the reference (and reads the DBC); decoding a frame through it costs
tens of µs in Python, too much for several thousand frames a second, so each
message is compiled into a plan of (shift, mask, sign bit, scale, offset) per
signal over the frame read as one integer.  Both Intel (little-endian) and
Motorola (big-endian) signals are supported; messages with float signals or
multiplexing fall back to cantools.  ``tests/test_dbc.py`` checks equality with
cantools on random frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import cantools


@dataclass(frozen=True)
class _SignalPlan:
    name: str
    shift: int
    mask: int
    sign_bit: int  # 0 for unsigned
    scale: float
    offset: float
    big_endian: bool
    length: int


def _plan(sig: Any, frame_len: int) -> _SignalPlan:
    n = sig.length
    if sig.byte_order == "little_endian":
        shift = sig.start
        big = False
    else:
        k, b = divmod(sig.start, 8)
        msb_from_top = 8 * k + (7 - b)
        shift = 8 * frame_len - msb_from_top - n
        big = True
    return _SignalPlan(sig.name, shift, (1 << n) - 1, (1 << (n - 1)) if sig.is_signed else 0, sig.scale, sig.offset, big, n)


class MessageCodec:
    """Decode/encode selected signals of one DBC message, in a fixed order."""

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
        self.fallback = bool(message.is_multiplexed() or any(s.is_float for s in message.signals))
        self.plans = tuple(_plan(by_name[n], self.length) for n in signal_names)
        self._all_plans = tuple(_plan(s, self.length) for s in message.signals)
        self._needs_be = any(p.big_endian for p in self.plans)
        # encoding, per signal of the message: (name, offset, scale, lowest raw, highest raw, mask, shift, big-endian)
        self._encode_plan = tuple((p.name, p.offset, p.scale, -p.sign_bit if p.sign_bit else 0, p.sign_bit - 1 if p.sign_bit else p.mask, p.mask, p.shift, p.big_endian) for p in self._all_plans)

    def decode(self, data: bytes | bytearray) -> list[float]:
        """Physical values of the selected signals (scale and offset applied).

        A fallback (cantools) decode raises for a frame it cannot decode, and ValueError for a
        float signal carrying NaN or ±inf: a value the store must never hold."""
        if self.fallback:
            d = self.message.decode(bytes(data), decode_choices=False, scaling=True)
            vals = [float(d[n]) for n in self.signal_names]
            if not all(map(math.isfinite, vals)):
                raise ValueError(f"{self.name}: non-finite signal value in {bytes(data).hex()}")
            return vals
        le = int.from_bytes(data, "little")
        be = int.from_bytes(data, "big") if self._needs_be else 0
        out = []
        for p in self.plans:
            raw = ((be if p.big_endian else le) >> p.shift) & p.mask
            if p.sign_bit and raw & p.sign_bit:
                raw -= p.sign_bit << 1
            out.append(raw * p.scale + p.offset)
        return out

    def encode(self, values: dict[str, float]) -> bytes:
        """Encode physical values (every signal of the message; missing ones are 0)."""
        if self.fallback:
            full = {s.name: values.get(s.name, 0) for s in self.message.signals}
            return bytes(self.message.encode(full, scaling=True, strict=False))
        le = 0
        be = 0
        get = values.get
        for name, offset, scale, lo, hi, mask, shift, big_endian in self._encode_plan:
            raw = int(round((get(name, 0.0) - offset) / scale))
            raw = lo if raw < lo else hi if raw > hi else raw  # saturate like a sensor would
            raw &= mask
            if big_endian:
                be |= raw << shift
            else:
                le |= raw << shift
        data = le.to_bytes(self.length, "little")
        if be:
            data = bytes(x | y for x, y in zip(data, be.to_bytes(self.length, "big")))
        return data


def load_dbc(path: Path | str) -> Any:
    return cantools.database.load_file(str(path), strict=True)
