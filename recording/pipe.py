"""The daemon's recorder: a writer *process* fed through a pipe.

Measured on a 2-core VM (python -m proprio.bench.recording_overhead): a writer *thread* in the
daemon, even one that only works between cycles, took the cycle from 0.1 % to
10-17 % overruns, because JSON encoding and mcap's pure-Python chunking hold the
GIL.  So the daemon only packs compact binary records into a preallocated buffer
(a few µs per cycle) and hands them to a child process with one non-blocking
``os.write`` per cycle; the child (``python -m proprio.recording.pipe``) decodes them and
writes the MCAP with :class:`proprio.recording.writer.Recorder`.

Bounded and never blocking: records wait in a buffer of ``buffer_bytes`` when the
pipe is full; beyond that they are dropped and counted.  If the child dies the
recorder reports the error and drops everything from then on; the daemon runs on.

The child ignores SIGINT and SIGTERM (Ctrl-C and ``systemctl stop`` signal the
whole process group): it finishes when the pipe closes, so the file is finalized
with its summary and index even when the daemon itself was killed hard.  If the
child is killed too, the file is readable up to its last flushed chunk.

Record layout (little-endian): u8 kind, u32 body length, body.  Payload kinds carry
the wire-format bytes as published; CYCLE carries the cycle's inputs followed by
its frames; STATUS and CONTACT carry u64 time ns + the status (contact event) JSON.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import can

from proprio.drivers.framelog import FRAME_RECORD, FrameLog
from proprio.recording.schemas import CAN_FRAMES, frame_fields_json
from proprio.recording.session import SessionInfo
from proprio.recording.writer import K_CONTACT, K_CYCLE, K_JOINT, K_SETPOINT, K_STATUS, K_TAU, K_TRUTH, K_WRENCH, Recorder

REC = struct.Struct("<BI")
CYCLE = struct.Struct("<qddBBBqiq")  # cycle, now_s, dt_s, late, bus_fault, tare, publish_ns, frames (-1: not recorded), dropped
FRAME = FRAME_RECORD  # timestamp s, id, flags (1 extended, 2 error, 4 remote), dlc, data length; then the data (the ingest's FrameLog packs it)
STATUS_T = struct.Struct("<Q")
PIPE_BYTES = 1 << 20  # asked of the kernel (the default max of /proc/sys/fs/pipe-max-size)
HAND_OVER_BYTES = 32 * 1024
WRITER_NICE = 10  # the writer yields the CPU to the cycle: a niced process does not preempt it


class PipeRecorder:
    """Daemon side.  Same producer methods as :class:`proprio.recording.writer.Recorder`.

    :param settings: the ``recording`` config section (queue bound → ``buffer_bytes``).
    :param buffer_bytes: records waiting for room in the pipe, at most (bytes).
    :param hand_over_s: how often buffered records are written to the pipe (s)."""

    def __init__(
        self, directory: str | Path, session: SessionInfo, joint_names: Sequence[str], settings: Any, buffer_bytes: int = 8 << 20, hand_over_s: float = 0.02
    ) -> None:
        self.directory = Path(directory)
        self.session = session
        self.names = list(joint_names)
        self.settings = settings
        self.buffer_bytes = int(buffer_bytes)
        self._out = bytearray()
        self._lock = threading.Lock()  # the cycle, the simulator thread (truth) and the monitor (status) produce
        self._fd = -1
        self._proc: subprocess.Popen[str] | None = None
        self._reader: threading.Thread | None = None
        self._accepting = False
        self.enqueued = 0
        self.dropped = 0
        self.error: str | None = None
        self._child: dict[str, Any] = {}
        self._pack = bytearray(4096)
        self.hand_over_ns = int(hand_over_s * 1e9)
        self._next_hand_over_ns = 0

    # ------------------------------------------------------------ lifecycle
    def start(self, timeout_s: float = 30.0) -> None:
        """Start the writer process and wait until its first file is open (raises OSError otherwise)."""
        r, w = os.pipe()
        try:
            fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        except OSError:
            pass  # the default 64 KiB pipe still works, with less slack
        header = {
            "directory": str(self.directory),
            "joint_names": self.names,
            "settings": {k: getattr(self.settings, k) for k in ("queue_items", "flush_s", "chunk_kb", "compression", "rotate_mb", "rotate_s")},
            "session": {
                "config_plain": self.session.config_plain,
                "recorder": self.session.recorder,
                "start_time_ns": self.session.start_time_ns,
                "digests": self.session.digests,
            },
            "attachments": {k: base64.b64encode(v).decode() for k, v in self.session.attachments.items()},
        }
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]), os.environ.get("PYTHONPATH", "")])}
        self._proc = subprocess.Popen([sys.executable, "-m", "proprio.recording.pipe"], stdin=r, stdout=subprocess.PIPE, text=True, env=env)
        os.close(r)
        self._fd = w
        blob = json.dumps(header).encode()
        self._write_all(REC.pack(0, len(blob)) + blob)
        assert self._proc.stdout is not None
        first = self._read_line(self._proc.stdout, timeout_s)
        if first is None or "file" not in first:
            err = (first or {}).get("error", "the writer process did not start")
            self._close_pipe()
            self._proc.wait(5)
            raise OSError(f"recording: {err}")
        self._child = first
        os.set_blocking(w, False)
        self._accepting = True
        self._reader = threading.Thread(target=self._read_stats, name="proprio-recorder-stats", daemon=True)
        self._reader.start()

    def _write_all(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]

    @staticmethod
    def _read_line(f: IO[str], timeout_s: float) -> dict[str, Any] | None:
        box: list[str] = []
        t = threading.Thread(target=lambda: box.append(f.readline()), daemon=True)
        t.start()
        t.join(timeout_s)
        if not box or not box[0]:
            return None
        try:
            return json.loads(box[0])
        except ValueError:
            return None

    def _read_stats(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        for line in self._proc.stdout:
            try:
                self._child = json.loads(line)
            except ValueError:
                continue

    def close(self, timeout_s: float = 10.0) -> None:
        """Hand over what is buffered, close the pipe, wait for the child to finalize the file."""
        with self._lock:
            self._accepting = False
            if self._fd >= 0 and self.error is None:
                try:
                    os.set_blocking(self._fd, True)
                    self._write_all(bytes(self._out))
                except OSError as e:
                    self.error = f"writer process: {e}"
                self._out.clear()
            self._close_pipe()
        if self._proc is not None:
            self._unnice()
            try:
                self._proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.error = "the writer process did not finish in time; killed (the file is readable up to its last chunk)"
                self._proc.kill()
                self._proc.wait(5)
            if self._reader is not None:
                self._reader.join(2.0)

    def _unnice(self) -> None:
        """The cycle has stopped: let the writer finish at the daemon's own priority.  Niced, it
        was measured taking 2.5–2.9 s to finalize under a 2-core CPU hog (the stop must take < 1 s).
        Lowering a niceness needs CAP_SYS_NICE (root, or the systemd unit's ambient capability);
        without it the writer finishes niced."""
        try:
            os.setpriority(os.PRIO_PROCESS, self._proc.pid, os.getpriority(os.PRIO_PROCESS, 0))  # type: ignore[union-attr]
        except OSError:
            pass

    def _close_pipe(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    @property
    def current_file(self) -> Path | None:
        f = self._child.get("file")
        return Path(f) if f else None

    def stats(self) -> dict[str, Any]:
        c = self._child
        return {
            "file": c.get("file"),
            "files": c.get("files", 0),
            "enqueued": self.enqueued,
            "written": c.get("written", 0),
            "dropped": self.dropped + c.get("dropped", 0),
            "queued": len(self._out),
            "encode_errors": c.get("encode_errors", 0),
            "bytes": c.get("bytes", 0),
            "error": self.error or c.get("error"),
            "writer_pid": self.pid,
        }

    # ------------------------------------------------------------ producer side
    def _emit(self, kind: int, body: bytes | bytearray | memoryview, extra: bytes | memoryview | None = None) -> None:
        n = len(body) + (len(extra) if extra else 0)
        with self._lock:
            out = self._out
            if not self._accepting or len(out) + n + REC.size > self.buffer_bytes:
                self.dropped += 1
                return
            out += REC.pack(kind, n)
            out += body
            if extra:
                out += extra
            self.enqueued += 1

    def flush(self) -> None:
        """Call once per cycle: every ``hand_over_s`` (or when 32 KiB are waiting) hand what is
        buffered to the pipe without waiting.  Not every cycle: each write wakes the writer
        process, and a wake-up per millisecond measurably delays the cycle."""
        now = time.monotonic_ns()
        if now < self._next_hand_over_ns and len(self._out) < HAND_OVER_BYTES:
            return
        self._next_hand_over_ns = now + self.hand_over_ns
        with self._lock:
            out = self._out
            if not out or self._fd < 0:
                return
            try:
                n = os.write(self._fd, out)
            except BlockingIOError:
                return
            except OSError as e:  # the child is gone: record nothing more, keep the daemon
                self.error = f"writer process: {e}"
                self._accepting = False
                self.dropped += 1
                out.clear()
                return
            del out[:n]

    def wrench(self, payload: bytes) -> None:
        self._emit(K_WRENCH, payload)

    def truth(self, payload: bytes) -> None:
        self._emit(K_TRUTH, payload)

    def joint_state(self, payload: bytes) -> None:
        self._emit(K_JOINT, payload)

    def tau_ext(self, payload: bytes) -> None:
        self._emit(K_TAU, payload)

    def setpoint(self, payload: bytes) -> None:
        self._emit(K_SETPOINT, payload)

    def status(self, status_json: str, time_ns: int) -> None:
        self._emit(K_STATUS, STATUS_T.pack(time_ns), status_json.encode())

    def contact(self, event_json: str, time_ns: int) -> None:
        self._emit(K_CONTACT, STATUS_T.pack(time_ns), event_json.encode())

    def cycle(
        self, cycle: int, now_s: float, dt_s: float, late: bool, bus_fault: bool, tare: int, publish_ns: int, frames: list[can.Message] | FrameLog | None
    ) -> None:
        """One cycle's inputs; ``frames``: the frames it drained (None: not recorded), as messages
        or as the ingest's :class:`~drivers.framelog.FrameLog` (already packed: copied as they are)."""
        buf = self._pack
        if isinstance(frames, FrameLog):
            packed = frames.view()
            try:
                CYCLE.pack_into(buf, 0, cycle, now_s, dt_s, late, bus_fault, tare, publish_ns, frames.frames, self.dropped)
                self._emit(K_CYCLE, memoryview(buf)[: CYCLE.size], packed)
            finally:
                packed.release()  # the log may grow again
            return
        nf = len(frames) if frames is not None else -1
        CYCLE.pack_into(buf, 0, cycle, now_s, dt_s, late, bus_fault, tare, publish_ns, nf, self.dropped)
        k = CYCLE.size
        for m in frames or ():
            data = m.data
            dl = len(data)
            if k + FRAME.size + dl > len(buf):
                buf.extend(bytes(len(buf)))  # a burst after a stall: grow once, keep it
            FRAME.pack_into(
                buf,
                k,
                m.timestamp,
                m.arbitration_id,
                (1 if m.is_extended_id else 0) | (2 if m.is_error_frame else 0) | (4 if m.is_remote_frame else 0),
                m.dlc,
                dl,
            )
            k += FRAME.size
            buf[k : k + dl] = data
            k += dl
        self._emit(K_CYCLE, memoryview(buf)[:k])


# ------------------------------------------------------------------ the child process
def _read_exact(f: IO[bytes], n: int) -> bytes | None:
    data = f.read(n)
    return data if data is not None and len(data) == n else None


def _frames_json(cycle: int, body: bytes, k: int, nf: int) -> tuple[bytes, int]:
    """The /can/frames JSON of a CYCLE record's frames (as schemas.frames_json makes it), and
    the log time (ns) of the newest frame; formatted straight from the binary record."""
    parts = []
    t = 0.0
    for _ in range(nf):
        t, fid, flags, dlc, dl = FRAME.unpack_from(body, k)
        k += FRAME.size
        parts.append(frame_fields_json(t, fid, bool(flags & 1), bool(flags & 2), bool(flags & 4), dlc, body[k : k + dl]))
        k += dl
    return f'{{"cycle":{cycle},"frames":[{",".join(parts)}]}}'.encode(), round(t * 1e9)


def writer_main() -> int:
    """``python -m recording.pipe``: read records on stdin, write MCAP, report stats on stdout."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        os.nice(WRITER_NICE)
    except OSError:
        pass
    inp = sys.stdin.buffer
    head = _read_exact(inp, REC.size)
    if head is None:
        return 1
    _, n = REC.unpack(head)
    hdr = json.loads(_read_exact(inp, n) or b"{}")
    s = hdr["settings"]
    sess = hdr["session"]
    info = SessionInfo(
        sess["config_plain"], sess["recorder"], sess["start_time_ns"], {k: base64.b64decode(v) for k, v in hdr["attachments"].items()}, sess["digests"]
    )
    rec = Recorder(
        hdr["directory"],
        info,
        hdr["joint_names"],
        queue_items=s["queue_items"],
        flush_s=s["flush_s"],
        chunk_bytes=s["chunk_kb"] * 1024,
        compression=s["compression"],
        rotate_bytes=int(s["rotate_mb"] * 1024 * 1024),
        rotate_s=s["rotate_s"],
    )

    def report(final: bool = False) -> None:
        if sys.stdout is None:  # the daemon is gone (below): the file is still written to its end
            return
        st = rec.stats()
        st["final"] = final
        try:
            print(json.dumps(st), flush=True)
        except OSError:  # BrokenPipeError: the daemon was killed; nobody reads the stats any more
            devnull = open(os.devnull, "w")  # noqa: SIM115 - replaces stdout for the rest of the process (its exit flush too)
            os.dup2(devnull.fileno(), sys.stdout.fileno())
            sys.stdout = None

    try:
        rec.open()
    except OSError as e:
        print(json.dumps({"error": f"{type(e).__name__}: {e}"}), flush=True)
        return 1
    report()
    last = time.monotonic()
    payload_kinds = (K_WRENCH, K_TRUTH, K_JOINT, K_TAU, K_SETPOINT)
    try:
        while True:
            head = _read_exact(inp, REC.size)
            if head is None:
                break
            kind, n = REC.unpack(head)
            body = _read_exact(inp, n)
            if body is None:
                break
            if kind in payload_kinds:
                rec.write((kind, body))
            elif kind == K_CYCLE:
                cyc, now_s, dt_s, late, bus_fault, tare, pub_ns, nf, dropped = CYCLE.unpack_from(body, 0)
                if nf > 0:
                    data, t_ns = _frames_json(cyc, body, CYCLE.size, nf)
                    rec.write_json(CAN_FRAMES, data, t_ns, t_ns, cyc & 0xFFFFFFFF)
                rec.write((K_CYCLE, cyc, now_s, dt_s, bool(late), bool(bus_fault), tare, pub_ns, nf, dropped))
            elif kind in (K_STATUS, K_CONTACT):
                (t_ns,) = STATUS_T.unpack_from(body, 0)
                rec.write((kind, body[STATUS_T.size :].decode(), t_ns))
            now = time.monotonic()
            rec.maintain(now)
            if now - last >= 1.0:
                last = now
                report()
        rec.finish()
    except Exception as e:  # disk full...: report, and keep reading so the daemon's writes do not fail
        rec.fail(e)
        report()
        while inp.read(1 << 16):
            pass
    report(final=True)
    return 0 if rec.error is None else 1


if __name__ == "__main__":
    raise SystemExit(writer_main())
