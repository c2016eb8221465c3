"""The embedded simulator as a child process of ``proprio run``: the HIL plant with its own GIL.

In one process the daemon's cycle, the simulator's physics thread and Zenoh's threads
handed one GIL back and forth, and on a shared 2-vCPU host every hand-over waited for a
thread to wake: a quarter to a third of the cycles at 1 kHz overran.  A real arm's CAN
nodes never share the daemon's interpreter, so the plant runs here, in its own process:

* **frames** cross the kernel on a ``socketpair(AF_UNIX, SOCK_DGRAM)``, one datagram per
  frame, stamped by the kernel when queued (:class:`drivers.dgram_bus.DatagramBus`, received
  as SocketCAN is): sensor frames to the daemon, set point frames (``gateway.command``) to
  the arm;
* **the link**, a second socket pair, carries the child's messages to the daemon: each
  tick's true wrench and (with the command path) true joint state, already packed in the
  wire format, which the daemon publishes on Zenoh and records, and the child's status
  every ``status_period_s``.  The child opens no network socket of its own.

:class:`SimProcess` is the daemon's side; ``python -m simulator.process CAN_FD LINK_FD``
(the spec pickled on stdin) is the child's.  The child ends when the daemon stops it
(SIGTERM), and by itself when the daemon is gone (its next send fails).
"""

from __future__ import annotations

import json
import logging
import pickle
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from proprio.drivers.dgram_bus import DatagramBus, frame_socket_pair

log = logging.getLogger(__name__)

# link message kinds: the first byte of each datagram from the child
TRUTH = b"T"  # the true tip wrench of one tick (wrench wire format)
TRUTH_JOINT = b"J"  # the true joint state of one tick (joint-state wire format)
STATUS = b"S"  # the child's counters (JSON)
READY = b"R"  # the child built the arm and starts its loop
ERROR = b"E"  # the child failed (text), then exits
LINK_MAX_BYTES = 65536
STOP_TIMEOUT_S = 3.0


@dataclass(frozen=True)
class SimSpec:
    """What the child needs: the config, whether to follow set point frames and publish the
    true joint state, an identification excitation to play (or None), and how often (s) it
    reports its counters."""

    cfg: Any
    follow_setpoints: bool
    truth_joint: bool
    excite: Any = None
    status_period_s: float = 0.1


class SimProcess:
    """The daemon's side of the simulator process.

    :param truth_publisher: gets each tick's true wrench payload (``put``), or None.
    :param truth_joint_publisher: gets each tick's true joint-state payload, or None (then the
        child does not send it).
    The attributes read by the daemon's status (``frames_sent``, ``send_errors``, ``t_s``,
    ``following_setpoints``, ``setpoint_frames``, ``error``) are the child's last report."""

    def __init__(
        self,
        cfg: Any,
        truth_publisher: Any | None = None,
        truth_joint_publisher: Any | None = None,
        follow_setpoints: bool = True,
        excite: Any = None,
        status_period_s: float = 0.1,
    ) -> None:
        self.spec = SimSpec(cfg, follow_setpoints, truth_joint_publisher is not None, excite, status_period_s)
        self.truth_pub = truth_publisher
        self.truth_joint_pub = truth_joint_publisher
        self.proc: subprocess.Popen[bytes] | None = None
        self.report: dict[str, Any] = {}
        self.error: str | None = None
        self.ready = threading.Event()
        self.link_messages = 0
        self.link_errors = 0  # truth payloads the daemon's publisher refused (counted, never raised)
        self._can: socket.socket | None = None
        self._link: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stopping = False

    # ------------------------------------------------------------------ the daemon's side
    def start(self) -> None:
        """Start the child (returns at once; frames flow once it has built the arm)."""
        can_mine, can_child = frame_socket_pair()
        link_mine, link_child = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._can, self._link = can_mine, link_mine  # closed by stop(), whatever happens below
        for s in (link_mine, link_child):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "proprio.simulator.process", str(can_child.fileno()), str(link_child.fileno())],
                stdin=subprocess.PIPE,
                pass_fds=(can_child.fileno(), link_child.fileno()),
                start_new_session=True,  # a Ctrl-C at the terminal stops the daemon, which then stops the child
            )
            assert self.proc.stdin is not None
            self.proc.stdin.write(pickle.dumps(self.spec))
            self.proc.stdin.close()
        finally:
            can_child.close()
            link_child.close()
        link_mine.settimeout(0.2)
        self._thread = threading.Thread(target=self._link_loop, name="proprio-sim-link", daemon=True)
        self._thread.start()

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait until the child has built the arm and starts playing (True), has failed or
        exited (False, ``error`` says why), or ``timeout_s`` has passed (False)."""
        deadline = time.monotonic() + timeout_s
        while not self.ready.wait(0.05):
            if self.error is not None or self.proc is None or self.proc.poll() is not None or time.monotonic() > deadline:
                return self.ready.is_set()
        return True

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def open_bus(self) -> DatagramBus:
        """A bus on the daemon's end of the frame socket pair (a duplicate descriptor: a bus
        shut down and reopened by the daemon's monitor leaves the pair intact)."""
        if self._can is None:
            raise OSError("the simulator process is not started")
        return DatagramBus(f"simulator process {self.pid}", sock=self._can.dup())

    def _link_loop(self) -> None:
        """Receive the child's messages until it exits: publish truth, keep its last status."""
        link = self._link
        assert link is not None and self.proc is not None
        truth_pub, joint_pub = self.truth_pub, self.truth_joint_pub
        while True:
            try:
                msg = link.recv(LINK_MAX_BYTES)
            except TimeoutError:
                if self.proc.poll() is not None:
                    break
                continue
            except OSError:
                break
            if not msg:
                continue
            kind, payload = msg[:1], msg[1:]
            self.link_messages += 1
            try:
                if kind == TRUTH:
                    if truth_pub is not None:
                        truth_pub.put(payload)
                elif kind == TRUTH_JOINT:
                    if joint_pub is not None:
                        joint_pub.put(payload)
                elif kind == STATUS:
                    self.report = json.loads(payload)
                elif kind == READY:
                    self.ready.set()
                elif kind == ERROR:
                    self.error = payload.decode("utf-8", "replace")
            except Exception:  # a publisher that failed (a session closing): counted, the link goes on
                self.link_errors += 1
        rc = self.proc.wait()
        if not self._stopping and self.error is None:
            self.error = f"the simulator process exited with code {rc}"
        if self.error is not None and not self._stopping:
            log.error("simulator: %s", self.error)

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int | None:
        """SIGTERM the child (by its PID), wait for it (then SIGKILL), close the sockets; its exit code."""
        self._stopping = True
        rc = None
        p = self.proc
        if p is not None:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
            try:
                rc = p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                rc = p.wait(timeout_s)
        if self._thread is not None:
            self._thread.join(timeout_s)
        for s in (self._can, self._link):
            if s is not None:
                s.close()
        return rc

    # the child's last report, as the in-process runner exposed it
    @property
    def frames_sent(self) -> int:
        return int(self.report.get("frames_sent", 0))

    @property
    def send_errors(self) -> int:
        return int(self.report.get("send_errors", 0))

    @property
    def t_s(self) -> float:
        return float(self.report.get("t_s", 0.0))

    @property
    def following_setpoints(self) -> bool:
        return bool(self.report.get("following_setpoints", False))

    @property
    def setpoint_frames(self) -> int:
        return int(self.report.get("setpoint_frames", 0))

    def status(self) -> dict[str, Any]:
        """The daemon's ``status.simulator``."""
        r = self.report
        return {
            "process": {"pid": self.pid, "running": self.proc is not None and self.proc.poll() is None, "ready": self.ready.is_set()},
            "frames_sent": self.frames_sent,
            "send_errors": self.send_errors,
            "t_s": self.t_s,
            "error": self.error,
            "following_setpoints": self.following_setpoints,
            "setpoint_frames": self.setpoint_frames,
            "setpoint_errors": int(r.get("setpoint_errors", 0)),
            "cycles": int(r.get("cycles", 0)),
            "overruns": int(r.get("overruns", 0)),
            "missed_cycles": int(r.get("missed_cycles", 0)),
            "truth_dropped": int(r.get("truth_dropped", 0)),
            "realtime": r.get("realtime", {"priority": 0, "error": None}),
        }


# ---------------------------------------------------------------------- the child's side
class _LinkPublisher:
    """A publisher (``put``) whose payloads go to the daemon over the link, prefixed by ``kind``.
    A full link (the daemon not reading) drops the payload and counts it; a link whose other
    end is closed (the daemon is gone) raises, which ends the child."""

    def __init__(self, sock: socket.socket, kind: bytes) -> None:
        self.sock, self.kind = sock, kind
        self.dropped = 0

    def put(self, payload: bytes) -> None:
        try:
            self.sock.sendmsg((self.kind, payload))
        except BlockingIOError:
            self.dropped += 1


def _report(runner: Any, truth: list[_LinkPublisher]) -> bytes:
    st = runner.stats
    return (
        STATUS
        + json.dumps(
            {
                "frames_sent": runner.frames_sent,
                "send_errors": runner.send_errors,
                "t_s": runner.arm.t_s,
                "following_setpoints": runner.arm.following,
                "setpoint_frames": runner.setpoint_frames,
                "setpoint_errors": runner.setpoint_errors,
                "cycles": st.cycles,
                "overruns": st.overruns,
                "missed_cycles": st.missed_cycles,
                "truth_dropped": sum(p.dropped for p in truth),
                "realtime": runner.realtime,
            }
        ).encode()
    )


def child_main(can_fd: int, link_fd: int, spec_source: Callable[[], SimSpec]) -> int:
    """Build the arm from the spec, report ready, run the plant until SIGTERM; the exit code."""
    link = socket.socket(fileno=link_fd)
    link.setblocking(False)
    try:
        from proprio.simulator.runner import SimRunner

        spec = spec_source()
        bus = DatagramBus("proprio-sim", sock=socket.socket(fileno=can_fd))
        truth = [_LinkPublisher(link, TRUTH)]
        if spec.truth_joint:
            truth.append(_LinkPublisher(link, TRUTH_JOINT))
        runner = SimRunner(spec.cfg, bus, truth[0], truth_joint_publisher=truth[1] if spec.truth_joint else None, follow_setpoints=spec.follow_setpoints)
        if spec.excite is not None:
            runner.arm.excite(spec.excite)
    except Exception as e:
        _send_error(link, f"the simulator could not start: {type(e).__name__}: {e}")
        return 1
    signal.signal(signal.SIGTERM, lambda *_: runner.loop.stop())
    signal.signal(signal.SIGINT, lambda *_: runner.loop.stop())
    every = max(1, int(round(spec.status_period_s * spec.cfg.simulator.frame_rate_hz)))
    step = runner.step
    ticks = 0

    def tick(t_ns: int, dt_s: float, late: bool) -> None:
        nonlocal ticks
        step(t_ns, dt_s, late)
        ticks += 1
        if ticks % every == 0:
            _send(link, _report(runner, truth))

    runner.loop.step = tick
    runner.apply_realtime()
    try:
        link.send(READY)
        _send(link, _report(runner, truth))
        runner.loop.run()
    except (ConnectionError, OSError):  # the daemon is gone: nothing to report to
        return 0 if runner.loop.stop_event.is_set() else 1
    except Exception as e:  # a crashed plant must be visible in the daemon's status
        _send_error(link, f"the simulator stopped: {type(e).__name__}: {e}")
        log.exception("simulator stopped by an error")
        return 1
    try:
        link.send(_report(runner, truth))
    except OSError:
        pass
    bus.shutdown()
    return 0


def _send(link: socket.socket, message: bytes) -> None:
    """A status report: dropped if the link is full (the next one follows), raises if the daemon is gone."""
    try:
        link.send(message)
    except BlockingIOError:
        pass


def _send_error(link: socket.socket, text: str) -> None:
    try:
        link.send(ERROR + text.encode("utf-8", "replace")[: LINK_MAX_BYTES - 1])
    except OSError:
        pass


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING, format="proprio sim: %(levelname)s %(message)s")
    sys.exit(child_main(int(sys.argv[1]), int(sys.argv[2]), lambda: pickle.load(sys.stdin.buffer)))
