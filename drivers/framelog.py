"""The frames a cycle received, packed for the recorder (its raw ``/can/frames``).

One record per frame, :data:`FRAME_RECORD` then the data: what ``recording.pipe`` sends its
writer process.  The compiled ingest (``drivers/_ingest.c``) appends the frames it reads from
a socket; the paths through python-can append each message here.  A light module: the
recorder's writer process imports it.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import can

FRAME_RECORD = struct.Struct("<dIBBB")  # timestamp s, id, flags (1 extended, 2 error, 4 remote), dlc, data length; then the data


class FrameLog:
    """Every frame the ingest receives, packed as :data:`FRAME_RECORD` records (the recorder's
    raw frames, ``recording.pipe``): one preallocated buffer, grown once after a burst, cleared
    after each cycle's frames are handed on."""

    def __init__(self, capacity_bytes: int = 64 * 1024) -> None:
        self.buf = bytearray(capacity_bytes)
        self.meta = np.zeros(3, dtype=np.int64)  # bytes used, frames, frames not logged (no room: a view of buf was held)

    @property
    def frames(self) -> int:
        return int(self.meta[1])

    @property
    def not_logged(self) -> int:
        return int(self.meta[2])

    def view(self) -> memoryview:
        """The records since :meth:`clear` (release the view before frames are logged again)."""
        return memoryview(self.buf)[: int(self.meta[0])]

    def clear(self) -> None:
        self.meta[0] = 0
        self.meta[1] = 0

    def append(self, msg: can.Message) -> None:
        """One received message (the paths through python-can; the kernel logs what it reads)."""
        data = msg.data
        dl = len(data)
        k = int(self.meta[0])
        if k + FRAME_RECORD.size + dl > len(self.buf):
            self.buf.extend(bytes(max(len(self.buf), FRAME_RECORD.size + dl)))
        FRAME_RECORD.pack_into(
            self.buf,
            k,
            msg.timestamp,
            msg.arbitration_id,
            (1 if msg.is_extended_id else 0) | (2 if msg.is_error_frame else 0) | (4 if msg.is_remote_frame else 0),
            msg.dlc,
            dl,
        )
        k += FRAME_RECORD.size
        self.buf[k : k + dl] = data
        self.meta[0] = k + dl
        self.meta[1] += 1
