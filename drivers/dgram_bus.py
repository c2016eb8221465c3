"""A python-can bus over a Unix datagram socket: frames that cross the kernel from another process.

Two users: the embedded simulator, which runs as a child process of ``proprio run`` and
talks to it over a socket pair (``sock=``; frames both ways: sensor frames to the daemon,
set point frames to the arm), and the latency benchmark's sensor process (a socket bound at
a path).  python-can's ``virtual`` bus is in-process only: a simulator or sensor on it is a
thread of the daemon's process that competes with the cycle for the GIL, which a real CAN
node never does.  Here each frame is one datagram through the kernel, received the way the
daemon receives from SocketCAN (python-can's ``select`` then ``recvmsg`` per frame).

The receive timestamp is the kernel's, as on SocketCAN (``SO_TIMESTAMPNS``: taken when
the datagram is queued on the daemon's socket, as SocketCAN stamps a frame when it is
received); the wake-up of the daemon and everything after it count in the latency.  Where
the kernel gives no stamp, the sender's ``time.time()`` just before ``sendto`` is used.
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
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # linux/asm-generic/socket.h
_TIMESPEC = struct.Struct("@qq")
_ANCILLARY_SIZE = socket.CMSG_SPACE(_TIMESPEC.size)
_EXTENDED = 1
_ERROR = 2


def frame_socket_pair() -> tuple[socket.socket, socket.socket]:
    """A connected pair for frames both ways, each end stamping what it receives from the start.

    The kernel stamps a datagram when it is queued only if the receiving socket asked for
    stamps by then; one queued before gets the time it is *read* (later), so a backlog read
    after the flag was set would carry later stamps than the frames sent after it (seen: a
    recording whose first frames were such a backlog; python-can's ASC writer, whose times
    are relative to the first frame, wrote the earlier-stamped frames as absolute times, and
    replaying that log ran through hours of empty cycles).  So both ends ask before either
    process sends anything."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    for s in (a, b):
        _configure(s)
    return a, b


def _configure(s: socket.socket) -> None:
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    s.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)


class DatagramBus(can.BusABC):
    """:param channel: the socket's filesystem path; ``bind=True`` for the receiving side (the
        daemon), ``False`` for the sender (the sensor process), which sends to ``channel``.
    :param sock: instead of a path, one end of a connected ``AF_UNIX``/``SOCK_DGRAM`` socket
        pair (from :func:`frame_socket_pair`), owned by the bus from here: it receives and
        sends (``channel`` is then only a name)."""

    def __init__(self, channel: str, bind: bool = True, sock: socket.socket | None = None, **kwargs: Any) -> None:
        self.channel_info = f"unix datagram {channel}"
        self._path = channel
        self._connected = sock is not None
        self._sock = sock if sock is not None else socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._bound = bind and sock is None
        if self._bound:
            self._sock.bind(channel)
        if self._bound or self._connected:
            _configure(self._sock)
        if self._connected:  # a pair's datagrams in flight are charged to the sender: ~2700 frames (~0.45 s at 6000/s), not ~280
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self._sock.setblocking(False)
        super().__init__(channel, **kwargs)

    def fileno(self) -> int:
        return self._sock.fileno()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # as python-can's SocketCAN bus: select (a poll for timeout 0), then one recvmsg
        ready, _, _ = select.select([self._sock], [], [], timeout)
        if not ready:
            return None, False
        try:
            raw, anc, msg_flags, _ = self._sock.recvmsg(_FRAME.size, _ANCILLARY_SIZE)
        except BlockingIOError:  # another reader took it (there is none here)
            return None, False
        if len(raw) != _FRAME.size or msg_flags & socket.MSG_TRUNC:  # not a frame (a broken peer): a receive error, as the compiled ingest counts it
            raise can.CanOperationError(f"{self.channel_info}: a datagram of {len(raw)} bytes, not a {_FRAME.size}-byte frame")
        ts, fid, flags, dlc, data = _FRAME.unpack(raw)
        for level, kind, value in anc:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(value) >= _TIMESPEC.size:
                sec, nsec = _TIMESPEC.unpack_from(value)
                ts = sec + nsec * 1e-9
        msg = can.Message(
            timestamp=ts,
            arbitration_id=fid,
            is_extended_id=bool(flags & _EXTENDED),
            is_error_frame=bool(flags & _ERROR),
            dlc=dlc,
            data=data[:dlc],
            channel=self._path,
        )
        return msg, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        flags = (_EXTENDED if msg.is_extended_id else 0) | (_ERROR if msg.is_error_frame else 0)
        payload = _FRAME.pack(time.time(), msg.arbitration_id, flags, msg.dlc, bytes(msg.data))
        try:
            if self._connected:
                self._sock.send(payload)
            else:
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
