"""A python-can bus over a Unix datagram socket: frames that cross the kernel from another process.

For the latency benchmark only.  This host has no CAN in its kernel (no SocketCAN, no vcan)
and python-can's ``virtual`` bus is in-process: a sensor on it is a thread of the daemon's
process that competes with the cycle for the GIL, which a real CAN node never does.  Here
the sensor is its own process and each frame is one datagram through the kernel, received
the way the daemon receives from SocketCAN (a non-blocking ``recv`` per frame).

The receive timestamp is the sender's ``time.time()`` just before ``sendto`` (SocketCAN's
is the kernel's, taken when the frame arrives): a conservative stand-in, since the kernel
hop is then counted in the latency rather than excluded from it.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time
from typing import Any

import can

# timestamp (s), arbitration id, flags (bit 0 extended, bit 1 error frame), dlc, data
_FRAME = struct.Struct("<dIBB8s")
_EXTENDED = 1
_ERROR = 2


class DatagramBus(can.BusABC):
    """:param path: the socket's filesystem path; ``bind=True`` for the receiving side (the
    daemon), ``False`` for the sender (the sensor process), which sends to ``path``."""

    def __init__(self, channel: str, bind: bool = True, **kwargs: Any) -> None:
        self.channel_info = f"unix datagram {channel}"
        self._path = channel
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._bound = bind
        if bind:
            self._sock.bind(channel)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._sock.setblocking(False)
        super().__init__(channel, **kwargs)

    def fileno(self) -> int:
        return self._sock.fileno()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            raw = self._sock.recv(_FRAME.size)
        except BlockingIOError:
            if timeout == 0.0:
                return None, False
            ready, _, _ = select.select([self._sock], [], [], timeout)
            if not ready:
                return None, False
            raw = self._sock.recv(_FRAME.size)
        ts, fid, flags, dlc, data = _FRAME.unpack(raw)
        msg = can.Message(timestamp=ts, arbitration_id=fid, is_extended_id=bool(flags & _EXTENDED), is_error_frame=bool(flags & _ERROR), dlc=dlc, data=data[:dlc], channel=self._path)
        return msg, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        flags = (_EXTENDED if msg.is_extended_id else 0) | (_ERROR if msg.is_error_frame else 0)
        payload = _FRAME.pack(time.time(), msg.arbitration_id, flags, msg.dlc, bytes(msg.data))
        try:
            self._sock.sendto(payload, self._path)
        except OSError as e:  # the receiver is gone or its buffer is full: as a bus error
            raise can.CanOperationError(str(e)) from e

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()
        if self._bound:  # the path is free again (a reopened bus binds it anew)
            try:
                os.unlink(self._path)
            except FileNotFoundError:
                pass
