"""``proprio replay``: recorded CAN frames back through the same drivers and estimator.

Sources:

* a proprio MCAP recording (``proprio run --record``): its ``/can/frames`` and
  ``/cycle`` channels give, per daemon cycle, the frames that cycle drained and
  what else it saw (wall time, period, overrun, bus fault, tare).  Replay hands
  exactly those to the same :class:`~drivers.ingest.FrameIngest` and
  :class:`~gateway.pipeline.Pipeline`, so with the recording's own config the
  wrench comes out the same, bit for bit, as the daemon published it;
* a python-can log (``.log``, ``.blf``, ``.asc``, ``.csv``, ... as written by
  ``can.logger``): frames are grouped into cycles on a grid at the configured
  rate starting at the first frame (deterministic: the same file gives the same
  wrench, run after run).

The config defaults to the one stored in the recording (its URDF and DBC are
taken from the file's attachments when the paths it names are missing or
differ); ``--config`` / ``--estimator`` / ``--set`` re-estimate with other
models or parameters.  Outputs go to Zenoh (the daemon's keys and wire format),
to a new MCAP (``--out``), or both; the pace is real time × ``speed`` or as fast
as possible.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from proprio.core import build
from proprio.core.config import parse_config, set_dotted, to_plain
from proprio.core.config.schema import Config
from proprio.core.errors import ConfigError, DataError
from proprio.core.tare import TareControl
from proprio.recording import schemas
from proprio.recording.reader import RecordingFile, recording_files
from proprio.recording.session import DBC_ATTACHMENT, URDF_ATTACHMENT, SessionInfo

CAN_LOG_SUFFIXES = (".log", ".blf", ".asc", ".csv", ".trc", ".mf4")


@dataclass(frozen=True)
class CycleInput:
    """What one cycle is given: frames to decode first, then the cycle's context."""

    cycle: int
    frames: list[can.Message]
    now_s: float
    dt_s: float
    late: bool
    bus_fault: bool
    tare: int
    publish_ns: int


@dataclass
class ReplayResult:
    cycles: int = 0
    frames: int = 0
    wrenches: list[bytes] = field(default_factory=list)  # wire-format wrench per cycle, in order
    valid: int = 0
    warnings: list[str] = field(default_factory=list)
    wall_s: float = 0.0


def is_can_log(path: Path) -> bool:
    return path.suffix.lower() in CAN_LOG_SUFFIXES


MCAP_MAGIC = b"\x89MCAP0\r\n"  # the first 8 bytes of every MCAP file (its specification)


def check_sources(files: Sequence[Path]) -> None:
    """:class:`DataError` for a file that cannot be replayed at all: unreadable, empty, or (not
    a python-can log by its suffix) not an MCAP file."""
    for path in files:
        try:
            with open(path, "rb") as f:
                head = f.read(len(MCAP_MAGIC))
        except OSError as e:
            raise DataError(f"{path}: cannot read it ({e.strerror or e})") from None
        if not head:
            raise DataError(f"{path}: empty file, nothing to replay")
        if not is_can_log(path) and head != MCAP_MAGIC:
            raise DataError(
                f"{path}: not an MCAP recording (it does not begin with MCAP's magic bytes) nor a python-can log ({', '.join(CAN_LOG_SUFFIXES)}): nothing to replay"
            )


# ----------------------------------------------------------------- config of a replay
def recorded_config(files: Sequence[Path], overrides: dict[str, Any] | None = None, workdir: Path | None = None) -> Config:
    """The config a recording was made with, rebuilt and validated like a config file.

    The URDF and DBC named in it are used when they exist with the recorded digest;
    otherwise the copies attached to the recording are written to ``workdir`` and used."""
    check_sources(files[:1])
    head = RecordingFile(files[0])
    for _ in head.messages(topics=()):  # metadata and attachments come first in the file
        if head.session:
            break
    session = head.session
    if not session.get("config_json"):
        raise ConfigError("--config", f"{files[0]} holds no proprio session config (not written by proprio?): pass --config")
    plain = json.loads(session["config_json"])
    workdir = workdir or Path(tempfile.mkdtemp(prefix="proprio-replay-"))
    workdir.mkdir(parents=True, exist_ok=True)
    for section, key, att, digest_key in (("robot", "urdf", URDF_ATTACHMENT, "urdf_sha256"), ("can", "dbc", DBC_ATTACHMENT, "dbc_sha256")):
        path = Path(plain[section][key])
        want = session.get(digest_key)
        if path.is_file() and (want is None or hashlib.sha256(path.read_bytes()).hexdigest() == want):
            continue
        data = head.attachments.get(att)
        if data is None:
            raise ConfigError(f"{section}.{key}", f"{path} is missing or differs from the recorded one, and the recording has no {att} attachment")
        out = workdir / att
        out.write_bytes(data)
        plain[section][key] = str(out)
    plain.pop("source", None)
    zenoh = plain.get("gateway", {}).get("zenoh", {})
    zenoh.pop("config_file", None)  # the daemon's Zenoh file and tare are not replay's (it takes --zenoh-config)
    zenoh.pop("allow_tare", None)
    for k, v in (overrides or {}).items():
        set_dotted(plain, k, v)
    return parse_config(plain, workdir)


# ----------------------------------------------------------------- cycle sources
def mcap_cycles(files: Sequence[Path], warnings: list[str]) -> Iterator[CycleInput]:
    """The recorded cycles, with the frames each one drained."""
    pending: dict[int, list[can.Message]] = {}
    seen_cycle = False
    dropped_warned = False
    for path in files:
        f = RecordingFile(path)
        for m in f.messages([schemas.CAN_FRAMES, schemas.CYCLE]):
            d = m.data
            if m.topic == schemas.CAN_FRAMES:
                pending[int(d["cycle"])] = [schemas.frame_from_json(x) for x in d["frames"]]
                continue
            seen_cycle = True
            k = int(d["cycle"])
            frames = pending.pop(k, [])
            if d.get("frames", 0) > len(frames) or (d.get("recorder_dropped", 0) and not dropped_warned):
                if not dropped_warned:
                    warnings.append(f"{path.name}: the recorder dropped data (from cycle {k}); the replay is not faithful from there")
                    dropped_warned = True
            yield CycleInput(k, frames, float(d["now_s"]), float(d["dt_s"]), bool(d["late"]), bool(d["bus_fault"]), int(d["tare"]), int(d["publish_ns"]))
        if f.truncated:
            warnings.append(f"{path.name}: cut short ({f.damage}); replayed up to its last complete chunk")
    if not seen_cycle:
        warnings.append("no /cycle channel: not a `proprio run --record` recording (a `proprio record` file holds no CAN frames)")


def grid_cycles(frames: Iterable[can.Message], rate_hz: float) -> Iterator[CycleInput]:
    """Cycles on a grid at ``rate_hz`` from the first frame: each takes the frames received up to its time.

    What a bus log without the recorder's cycle channel replays as: the frames' own receive
    timestamps (s) decide which cycle drains them."""
    period_s = 1.0 / rate_hz
    k = 0
    t0: float | None = None
    batch: list[can.Message] = []
    for msg in frames:
        if t0 is None:
            t0 = float(msg.timestamp)
        while float(msg.timestamp) > t0 + k * period_s:
            t = t0 + k * period_s
            yield CycleInput(k, batch, t, period_s, False, False, 0, round(t * 1e9))
            batch = []
            k += 1
        batch.append(msg)
    if t0 is not None:
        t = t0 + k * period_s
        yield CycleInput(k, batch, t, period_s, False, False, 0, round(t * 1e9))


def log_frames(path: Path, warnings: list[str]) -> Iterator[can.Message]:
    """The frames of a python-can log.  A log its reader cannot parse from the start is a
    :class:`DataError`; one damaged later is replayed up to there, with a warning."""
    n = 0
    try:
        with can.LogReader(str(path)) as reader:
            for msg in reader:
                n += 1
                yield msg
    except Exception as e:  # python-can's readers raise ValueError, struct.error, BLFParseError, ... on a damaged file
        if n == 0:
            raise DataError(f"{path}: not a readable python-can log ({type(e).__name__}: {e})") from None
        warnings.append(f"{path.name}: unreadable after frame {n} ({type(e).__name__}: {e}); replayed up to there")


def canlog_cycles(path: Path, rate_hz: float, warnings: list[str] | None = None) -> Iterator[CycleInput]:
    """The frames of a python-can log (.log, .asc, .blf, ...) on a grid at ``rate_hz`` (see :func:`grid_cycles`)."""
    yield from grid_cycles(log_frames(path, [] if warnings is None else warnings), rate_hz)


# ----------------------------------------------------------------- the engine
Sink = Callable[[bytes | None, bytes | None, bytes | None, CycleInput], None]


class ReplayEngine:
    """The daemon's per-cycle code, fed from a recording instead of a bus."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.ingest = build.build_ingest(cfg)
        self.builder = build.build_joint_state_builder(cfg)
        self.robot = build.build_robot(cfg)
        self.stage = build.build_stage(cfg, self.robot)
        self.tare = TareControl(self.stage, int(round(cfg.estimator.tare_ms * 1e-3 * cfg.gateway.rate_hz)), joint_names=tuple(cfg.joint_names))
        self.pipeline = build.build_pipeline(cfg, self.ingest, self.builder, self.stage, self.tare)

    def step(self, c: CycleInput) -> tuple[bytes | None, bytes | None, bytes | None]:
        handle = self.ingest.handle
        for msg in c.frames:
            handle(msg)
        if c.tare:
            self.tare.request_seq += 1
            self.tare.request = c.tare
        p = self.pipeline
        p.step(c.now_s, c.dt_s, c.late, c.bus_fault)
        return p.pack(c.publish_ns)

    def run(
        self, cycles: Iterator[CycleInput], sink: Sink | None = None, speed: float = 0.0, stop: Callable[[], bool] | None = None, keep_wrenches: bool = True
    ) -> ReplayResult:
        """Replay every cycle; ``speed`` 1.0 = the recorded pace, 0 = as fast as possible."""
        res = ReplayResult()
        t_wall0 = time.monotonic()
        t_rec0: float | None = None
        for c in cycles:
            if stop is not None and stop():
                break
            if speed > 0.0:
                if t_rec0 is None:
                    t_rec0 = c.now_s
                due = t_wall0 + (c.now_s - t_rec0) / speed
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            joint, wrench, tau = self.step(c)
            res.cycles += 1
            res.frames += len(c.frames)
            if wrench is not None:
                if keep_wrenches:
                    res.wrenches.append(wrench)
                res.valid += wrench[2] & 1
            if sink is not None:
                sink(joint, wrench, tau, c)
        res.wall_s = time.monotonic() - t_wall0
        return res


def session_for(cfg: Config, source: Sequence[Path]) -> SessionInfo:
    """Session metadata of a replay's output MCAP (the config it re-estimated with)."""
    info = SessionInfo.from_config(to_plain(cfg), "proprio replay " + " ".join(str(p) for p in source))
    return info


def expand_sources(paths: Sequence[str | Path]) -> list[Path]:
    files = recording_files(paths)
    if not files:
        raise ConfigError("FILE", f"no recording found in {[str(p) for p in paths]}")
    for f in files:
        if not f.is_file():
            raise ConfigError("FILE", f"recording not found: {f}")
    if any(is_can_log(f) for f in files) and len(files) > 1:
        raise ConfigError("FILE", "replay one python-can log at a time")
    return files


# ----------------------------------------------------------------- the command
@dataclass
class ReplayOptions:
    speed: float = 1.0  # 0 = as fast as possible
    out: Path | None = None
    publish: bool = True
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    verify: bool = False
    zenoh_config: Path | None = None  # the replay session's own Zenoh config file (--zenoh-config)


def recorded_wrenches(files: Sequence[Path]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for f in files:
        out.extend(m.data for m in RecordingFile(f).messages([schemas.WRENCH]))
    return out


def compare(replayed: Sequence[bytes], recorded: Sequence[dict[str, Any]]) -> tuple[int, int | None]:
    """(how many leading wrenches are identical, index of the first difference or None)."""
    n = min(len(replayed), len(recorded))
    for i in range(n):
        if schemas.wrench_message(replayed[i]) != recorded[i]:
            return i, i
    return n, (None if len(replayed) == len(recorded) else n)


def replay_command(files: Sequence[Path], cfg: Config, opts: ReplayOptions, same_config: bool, stop: Callable[[], bool], say: Callable[[str], None]) -> int:
    """Run one replay; returns the exit code (1: --verify found a difference)."""
    from proprio.core.status import to_json
    from proprio.core.zenoh_io import Keys, open_session, realtime_publisher
    from proprio.recording.writer import Recorder

    engine = ReplayEngine(cfg)
    warnings: list[str] = []
    check_sources(files)
    source = canlog_cycles(files[0], cfg.gateway.rate_hz, warnings) if is_can_log(files[0]) else mcap_cycles(files, warnings)
    session = pubs = token = None
    rec: Recorder | None = None
    keys = Keys(cfg.gateway.zenoh.key_prefix)
    try:
        if opts.publish:
            session = open_session(cfg.gateway.zenoh.mode, opts.listen, opts.connect, opts.zenoh_config)
            pubs = (
                realtime_publisher(session, keys.joint_state, express=False),
                realtime_publisher(session, keys.wrench),
                realtime_publisher(session, keys.tau_ext, express=False),
            )
            pub_status = session.declare_publisher(keys.status)
            token = session.liveliness().declare_token(keys.alive)
        if opts.out is not None:
            rec = Recorder(
                opts.out.parent, session_for(cfg, files), cfg.joint_names, file_path=opts.out, block_when_full=True, rotate_bytes=1 << 62, rotate_s=float("inf")
            )
            rec.start()
        last_status = [time.monotonic()]
        counts = [0]

        def sink(joint: bytes | None, wrench: bytes | None, tau: bytes | None, c: CycleInput) -> None:
            if pubs is not None:
                if joint is not None:
                    pubs[0].put(joint)
                if wrench is not None:
                    pubs[1].put(wrench)
                    pubs[2].put(tau)
                counts[0] += 1
                now = time.monotonic()
                if now - last_status[0] >= cfg.gateway.status_period_s:
                    last_status[0] = now
                    pub_status.put(
                        to_json(
                            {
                                "version": 1,
                                "robot": cfg.robot.name,
                                "replay": {"source": [str(f) for f in files], "cycle": c.cycle, "published": counts[0]},
                                "estimator": {"kind": cfg.estimator.kind},
                            }
                        )
                    )
            if rec is not None:
                rec.cycle(c.cycle, c.now_s, c.dt_s, c.late, c.bus_fault, c.tare, c.publish_ns, c.frames)
                if joint is not None:
                    rec.joint_state(joint)
                if wrench is not None:
                    rec.wrench(wrench)
                    rec.tau_ext(tau)  # type: ignore[arg-type]

        res = engine.run(source, sink, speed=opts.speed, stop=stop)
    finally:
        if rec is not None:
            rec.close(timeout_s=600.0)
        if token is not None:
            token.undeclare()
        if session is not None:
            session.close()
    for w in warnings:
        say(f"warning: {w}")
    if res.cycles == 0:
        if opts.out is not None and opts.out.exists() and rec is not None:
            opts.out.unlink()  # nothing was replayed into it
        why = next((w for w in warnings if "no /cycle channel" in w or "cut short" in w), "no frames")
        raise DataError(f"{', '.join(str(f) for f in files)}: nothing to replay ({why})")
    valid_pct = 100.0 * res.valid / max(1, len(res.wrenches))
    rate = res.cycles / res.wall_s if res.wall_s > 0 else float("inf")
    say(
        f"replayed {res.cycles} cycles, {res.frames} frames → {len(res.wrenches)} wrenches ({valid_pct:.1f} % valid), estimator {cfg.estimator.kind}, in {res.wall_s:.2f} s ({rate:.0f} cycles/s)"
    )
    if rec is not None:
        st = rec.stats()
        say(f"wrote {opts.out} ({st['written']} messages{', error: ' + st['error'] if st['error'] else ''})")
    code = 0
    if not is_can_log(files[0]) and same_config:
        recorded = recorded_wrenches(files)
        same, first_diff = compare(res.wrenches, recorded)
        cut = any("cut short" in w for w in warnings)
        if cut and first_diff == min(len(res.wrenches), len(recorded)) and abs(len(res.wrenches) - len(recorded)) <= 1:
            first_diff = None  # the last chunk ended between a cycle's wrench and its cycle record
        if first_diff is None:
            say(f"identical to the recording: {'all ' if not cut else ''}{same} wrenches{' (all the cut recording holds)' if cut else ''}, bit for bit")
        else:
            say(f"differs from the recording: first {same} of {len(recorded)} recorded wrenches identical, first difference at #{first_diff}")
            code = 1 if opts.verify else 0
    elif opts.verify:
        say("--verify: nothing to compare against (another config or estimator, or a python-can log): not verified")
        code = 1
    return code
