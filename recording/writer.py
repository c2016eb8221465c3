"""The MCAP recorder: a bounded queue filled by the cycle, emptied by a writer thread.

The cycle side (:meth:`Recorder.cycle`, :meth:`wrench`, ...) only appends a tuple
holding objects the cycle made anyway (the python-can messages, the ``bytes`` it
published: kept by reference, so they must be immutable, never an encoder's
reused ``bytearray``); when the queue is full the item is counted in ``dropped``
and the cycle goes on.  Converting to JSON, chunking, compression and file I/O happen in
the writer thread.

Files: ``<prefix>-<UTC start>-<index>.mcap`` in the recording directory, rotated by
size and by age.  Each starts with the session metadata and the URDF/DBC
attachments.  The open chunk is closed at least every ``flush_s``, so a process
killed hard leaves a file readable up to its last closed chunk (see
:mod:`recording.reader`); a clean :meth:`close` writes the summary and index.
"""

from __future__ import annotations

import collections
import logging
import struct
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import can
from mcap.writer import CompressionType, Writer

from proprio.recording import schemas
from proprio.recording.session import DBC_ATTACHMENT, METADATA_NAME, URDF_ATTACHMENT, SessionInfo

log = logging.getLogger(__name__)

K_FRAME, K_WRENCH, K_TRUTH, K_JOINT, K_TAU, K_CYCLE, K_STATUS, K_SETPOINT, K_CONTACT = range(9)
_KIND_TOPIC = {
    K_FRAME: schemas.CAN_FRAMES,
    K_WRENCH: schemas.WRENCH,
    K_TRUTH: schemas.TRUTH,
    K_JOINT: schemas.JOINT_STATE,
    K_TAU: schemas.TAU_EXT,
    K_CYCLE: schemas.CYCLE,
    K_STATUS: schemas.STATUS,
    K_SETPOINT: schemas.SETPOINT,
    K_CONTACT: schemas.CONTACT,
}
_HEAD = struct.Struct("<8xQqq")  # seq, sample ns, publish ns of a wire-format header
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
WAIT_FOR_WINDOW_S = 100e-6
_ATTACHMENT_TYPES = {URDF_ATTACHMENT: "application/xml", DBC_ATTACHMENT: "text/plain"}


class Recorder:
    """:param directory: where the files go (created).
    :param joint_names: names for the joint-state and torque messages, in config order.
    :param queue_items: bound of the queue; beyond it items are dropped and counted.
    :param flush_s: the open chunk is written out at least this often (s).
    :param chunk_bytes: uncompressed chunk size that closes a chunk early.
    :param rotate_bytes, rotate_s: start a new file past this size (bytes) or age (s).
    :param may_work: asked before each message; while it says no, the writer sleeps
        (releasing the GIL).  The daemon passes its loop's idle window, so the writer
        works between cycles instead of holding the GIL when a cycle is due.
    :param file_path: write exactly this file (rotations add ``-001``, ...) instead of
        naming files by start time in ``directory``.
    :param block_when_full: offline producers (replay) wait for room instead of dropping."""

    def __init__(
        self,
        directory: str | Path,
        session: SessionInfo,
        joint_names: Sequence[str],
        queue_items: int = 200_000,
        flush_s: float = 0.5,
        chunk_bytes: int = 1 << 20,
        compression: str = "zstd",
        rotate_bytes: int = 1 << 30,
        rotate_s: float = 3600.0,
        prefix: str = "proprio",
        may_work: Callable[[], bool] | None = None,
        file_path: str | Path | None = None,
        block_when_full: bool = False,
    ) -> None:
        self.directory = Path(directory)
        self.session = session
        self.names = list(joint_names)
        self._names_json = schemas.names_json(self.names)
        self._last_flush = 0.0
        self.queue_items = int(queue_items)
        self.flush_s = float(flush_s)
        self.chunk_bytes = int(chunk_bytes)
        self.compression = _COMPRESSION[compression]
        self.rotate_bytes = int(rotate_bytes)
        self.rotate_s = float(rotate_s)
        self.prefix = prefix
        self.may_work = may_work
        self.file_path = Path(file_path) if file_path is not None else None
        self.block_when_full = block_when_full
        self._q: collections.deque[tuple[Any, ...]] = collections.deque()
        self._accepting = False
        self._stop = threading.Event()
        self._abandon_at = float("inf")
        self._thread: threading.Thread | None = None
        # counters (monotonic; written by the producers and the writer thread)
        self.enqueued = 0
        self.dropped = 0
        self.written = 0
        self.encode_errors = 0
        self.error: str | None = None
        self.files: list[Path] = []
        self.bytes_closed = 0
        self._file: BinaryIO | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._file_started = 0.0

    # ------------------------------------------------------------ producer side (cheap, never blocks)
    def offer(self, item: tuple[Any, ...]) -> None:
        """Queue one item ``(K_..., ...)`` as the typed methods below build them."""
        if self.block_when_full:
            while self._accepting and len(self._q) >= self.queue_items:
                time.sleep(0.001)
        if not self._accepting or len(self._q) >= self.queue_items:
            self.dropped += 1
            return
        self._q.append(item)
        self.enqueued += 1

    def wrench(self, payload: bytes) -> None:
        self.offer((K_WRENCH, payload))

    def truth(self, payload: bytes) -> None:
        self.offer((K_TRUTH, payload))

    def joint_state(self, payload: bytes) -> None:
        self.offer((K_JOINT, payload))

    def tau_ext(self, payload: bytes) -> None:
        self.offer((K_TAU, payload))

    def setpoint(self, payload: bytes) -> None:
        self.offer((K_SETPOINT, payload))

    def cycle(self, cycle: int, now_s: float, dt_s: float, late: bool, bus_fault: bool, tare: int, publish_ns: int, frames: list[can.Message] | None) -> None:
        """The cycle's inputs and, unless None, the frames it drained (their list is kept: pass a new one each cycle)."""
        if frames:
            self.offer((K_FRAME, cycle, frames))
        self.offer((K_CYCLE, cycle, now_s, dt_s, late, bus_fault, tare, publish_ns, len(frames) if frames is not None else -1, self.dropped))

    def status(self, status_json: str, time_ns: int) -> None:
        self.offer((K_STATUS, status_json, time_ns))

    def contact(self, event_json: str, time_ns: int) -> None:
        self.offer((K_CONTACT, event_json, time_ns))

    # ------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Open the first file (errors here are the caller's: bad directory, disk) and start writing."""
        self.open()
        self._accepting = True
        self._thread = threading.Thread(target=self._run, name="proprio-recorder", daemon=True)
        self._thread.start()

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop accepting, write what is queued (abandoning, and counting as dropped, whatever
        is left after ``timeout_s``), then finalize the file with its summary and index."""
        self._accepting = False
        self._abandon_at = time.monotonic() + timeout_s
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s + 5.0)
            self._thread = None

    def __enter__(self) -> Recorder:
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def current_file(self) -> Path | None:
        return self.files[-1] if self.files else None

    def stats(self) -> dict[str, Any]:
        size = self.bytes_closed
        f = self._file
        if f is not None:
            try:
                size += f.tell()
            except (ValueError, OSError):
                pass
        return {
            "file": str(self.current_file) if self.current_file else None,
            "files": len(self.files),
            "enqueued": self.enqueued,
            "written": self.written,
            "dropped": self.dropped,
            "queued": len(self._q),
            "encode_errors": self.encode_errors,
            "bytes": size,
            "error": self.error,
        }

    # ------------------------------------------------------------ writer thread
    def _open_file(self) -> None:
        index = len(self.files)
        if self.file_path is not None:
            fp = self.file_path
            path = fp if index == 0 else fp.with_name(f"{fp.stem}-{index:03d}{fp.suffix}")
        else:
            stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(self.session.start_time_ns / 1e9))
            path = self.directory / f"{self.prefix}-{stamp}-{index:03d}.mcap"
        self._file = open(path, "wb")
        w = Writer(self._file, chunk_size=self.chunk_bytes, compression=self.compression)
        w.start(profile="", library=f"proprio {self.session.metadata(index)['version']}")
        w.add_metadata(METADATA_NAME, self.session.metadata(index))
        now = time.time_ns()
        for name, data in self.session.attachments.items():
            w.add_attachment(create_time=now, log_time=now, name=name, media_type=_ATTACHMENT_TYPES.get(name, "application/octet-stream"), data=data)
        self._writer = w
        self._channels = {}
        self._file_started = time.monotonic()
        self.files.append(path)

    def _finish_file(self) -> None:
        w, f = self._writer, self._file
        self._writer, self._file = None, None
        if w is not None:
            w.finish()
        if f is not None:
            self.bytes_closed += f.tell()
            f.close()

    def _channel(self, topic: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            assert self._writer is not None
            name, data = schemas.schema_bytes(topic)
            sid = self._writer.register_schema(name=name, encoding="jsonschema", data=data)
            ch = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = ch
        return ch

    def _convert(self, item: tuple[Any, ...]) -> tuple[str, bytes, int, int, int]:
        """(topic, JSON message, log time ns, publish time ns, sequence) of a queued item.

        Log and publish time are both the gateway's publish time (the recorder runs in the
        publisher, or receives within microseconds); the data's own time is ``header.stamp``."""
        kind = item[0]
        if kind == K_FRAME:
            msgs = item[2]
            t = round(float(msgs[-1].timestamp) * 1e9)
            return schemas.CAN_FRAMES, schemas.frames_json(item[1], msgs), t, t, item[1] & 0xFFFFFFFF
        if kind == K_CYCLE:
            _, cyc, now_s, dt_s, late, bus_fault, tare, pub_ns, frames, dropped = item
            m = {
                "cycle": cyc,
                "now_s": now_s,
                "dt_s": dt_s,
                "late": late,
                "bus_fault": bus_fault,
                "tare": tare,
                "publish_ns": pub_ns,
                "frames": frames,
                "recorder_dropped": dropped,
            }
            return schemas.CYCLE, schemas.encode(m), pub_ns, pub_ns, cyc & 0xFFFFFFFF
        if kind in (K_STATUS, K_CONTACT):
            return _KIND_TOPIC[kind], item[1].encode(), item[2], item[2], 0
        payload = item[1]
        seq, _sample_ns, pub_ns = _HEAD.unpack_from(payload, 0)
        if kind in (K_WRENCH, K_TRUTH):
            data = schemas.wrench_json(payload)
        elif kind == K_JOINT:
            data = schemas.joint_json(payload, self._names_json, 3)
        elif kind == K_SETPOINT:
            data = schemas.joint_json(payload, self._names_json, 1, "position")
        else:
            data = schemas.joint_json(payload, self._names_json, 1)
        return _KIND_TOPIC[kind], data, pub_ns, pub_ns, seq & 0xFFFFFFFF

    # ------------------------------------------------------------ writing (the writer thread, or inline)
    def write(self, item: tuple[Any, ...]) -> None:
        """Convert and write one item now (a malformed one is counted in ``encode_errors``)."""
        try:
            topic, data, log_ns, pub_ns, seq = self._convert(item)
        except Exception:  # a malformed item must not stop the recording; count it
            self.encode_errors += 1
            return
        self.write_json(topic, data, log_ns, pub_ns, seq)

    def write_json(self, topic: str, data: bytes, log_ns: int, pub_ns: int, seq: int = 0) -> None:
        """Write one already-encoded JSON message on ``topic`` now."""
        assert self._writer is not None
        self._writer.add_message(channel_id=self._channel(topic), log_time=log_ns, data=data, publish_time=pub_ns, sequence=seq)
        self.written += 1

    def maintain(self, now: float | None = None) -> None:
        """Close the open chunk every ``flush_s`` and rotate the file when due (call often)."""
        now = time.monotonic() if now is None else now
        if now - self._last_flush < self.flush_s:
            return
        self._last_flush = now
        assert self._writer is not None
        self._writer.flush()
        f = self._file
        if f is not None and (f.tell() >= self.rotate_bytes or now - self._file_started >= self.rotate_s):
            self._finish_file()
            self._open_file()

    def open(self) -> None:
        """Open the first file, for writing inline with :meth:`write` (no thread)."""
        (self.file_path.parent if self.file_path is not None else self.directory).mkdir(parents=True, exist_ok=True)
        self._open_file()
        self._last_flush = time.monotonic()

    def finish(self) -> None:
        """Finalize the open file with its summary and index (inline use)."""
        self._finish_file()

    def fail(self, e: BaseException) -> None:
        """Stop recording after an I/O error; keep what is on disk."""
        self.error = f"{type(e).__name__}: {e}"
        log.error("recording stopped: %s", self.error)
        self._accepting = False
        self.dropped += len(self._q)
        self._q.clear()
        try:
            if self._file is not None:
                self._file.close()
        except OSError:
            pass
        self._writer, self._file = None, None

    def _run(self) -> None:
        q = self._q
        may_work = self.may_work
        try:
            while True:
                stopping = self._stop.is_set()
                n = 0
                while q and n < 5000:
                    if may_work is not None and not may_work() and not self._stop.is_set():
                        time.sleep(WAIT_FOR_WINDOW_S)
                        continue
                    self.write(q.popleft())
                    n += 1
                now = time.monotonic()
                if stopping and now > self._abandon_at:
                    self.dropped += len(q)
                    q.clear()
                if stopping and not q:
                    break
                self.maintain(now)
                if n == 0:
                    time.sleep(0.01)
            self._finish_file()
        except Exception as e:  # disk full, directory removed...: stop recording, keep the daemon
            self.fail(e)


def recorder_from_config(rec_cfg: Any, directory: str | Path, session: SessionInfo, joint_names: Sequence[str], prefix: str = "proprio") -> Recorder:
    """A :class:`Recorder` with the ``recording`` section's settings."""
    return Recorder(
        directory,
        session,
        joint_names,
        queue_items=rec_cfg.queue_items,
        flush_s=rec_cfg.flush_s,
        chunk_bytes=rec_cfg.chunk_kb * 1024,
        compression=rec_cfg.compression,
        rotate_bytes=int(rec_cfg.rotate_mb * 1024 * 1024),
        rotate_s=rec_cfg.rotate_s,
        prefix=prefix,
    )
