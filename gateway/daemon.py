"""The gateway daemon: drain the bus → joint state → estimator → wrench → Zenoh, at a fixed rate;
with ``gateway.command`` also the master's set points → CAN (gateway.command).

Threads: the main thread runs the control cycle (and receives signals); a monitor
thread assembles status once per status period, prints it, publishes it and reopens
a faulty bus with backoff; with the embedded simulator, the arm plays in a child process
(simulator.process: frames over a Unix datagram socket pair, received as SocketCAN
frames are) and a link thread publishes the child's ground truth.  Nothing in the cycle logs, raises or
blocks; faults become flags and counters.
"""

from __future__ import annotations

import gc
import json
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import can
import numpy as np

from proprio.core import build
from proprio.core.config import network_write_key, to_plain
from proprio.core.config.schema import Config
from proprio.core.errors import ConfigError
from proprio.core.loop import CycleStats, FixedRateLoop, WallClock, set_process_affinity, set_thread_timer_slack
from proprio.core.status import Rates, flags_text, status_line, to_json
from proprio.core.tare import TareControl
from proprio.core.wire import wrench_frame_id
from proprio.core.zenoh_io import Keys, open_session, realtime_publisher
from proprio.drivers import kernel as ingest_kernel
from proprio.drivers.bus import interface_is_up, open_bus
from proprio.drivers.framelog import FrameLog
from proprio.estimator import kernels
from proprio.estimator.contact import AXIS_NAMES, LEVEL_NAMES
from proprio.estimator.quality import Flags
from proprio.gateway.command import CommandPath
from proprio.gateway.phase_lock import PhaseLock
from proprio.gateway.systemd import SystemdNotifier
from proprio.recording.pipe import PipeRecorder
from proprio.recording.session import SessionInfo

log = logging.getLogger(__name__)

BUS_REOPEN_BACKOFF_S = (0.1, 0.2, 0.5, 1.0, 2.0)
SIM_START_TIMEOUT_S = 60.0  # how long start() waits for the embedded simulator's process to play
_VALID = int(Flags.VALID)
_Q_INVALID = int(Flags.NO_DATA | Flags.STALE_JOINT | Flags.SENSOR_FAULT | Flags.BUS_FAULT)  # measured q not to engage from


class _Tee:
    """A publisher that also hands each payload to ``also``."""

    def __init__(self, pub: Any, also: Callable[[bytes], None]) -> None:
        self.pub, self.also = pub, also

    def put(self, payload: bytes) -> None:
        self.pub.put(payload)
        self.also(payload)


class Gateway:
    """:param listen, connect: override the config's Zenoh endpoints (tests use free ports).
    :param embed_sim: run the simulator as a child process on a socket pair (default:
        ``simulator.enabled`` and a virtual bus).
    :param status_sink: called with each one-line status (default: print to stdout).
    :param record_dir: record an MCAP session into this directory (default: ``recording.directory``).
    :param excite: an identification excitation (FourierTrajectory) for the embedded simulator to play.
    :param reload_config: re-reads the config (SIGHUP, :meth:`request_reload`); only ``estimator.*``
        is applied live, other changes are reported as needing a restart.
    :param notifier: systemd notification (default: from the environment; a no-op outside systemd).
    :param bus_factory: opens the CAN bus in place of the configured one (at start and at every
        reopen after a bus fault); benchmarks and tests hand in their own buses through it."""

    def __init__(
        self,
        cfg: Config,
        listen: list[str] | None = None,
        connect: list[str] | None = None,
        embed_sim: bool | None = None,
        estimator_in_process: bool | None = None,
        status_sink: Callable[[str], None] | None = None,
        record_dir: str | None = None,
        excite: Any = None,
        reload_config: Callable[[], Config] | None = None,
        notifier: SystemdNotifier | None = None,
        bus_factory: Callable[[], can.BusABC] | None = None,
    ) -> None:
        self.cfg = cfg
        self._bus_factory = bus_factory
        z = cfg.gateway.zenoh
        self.listen = list(z.listen) if listen is None else listen
        self.connect = list(z.connect) if connect is None else connect
        self.embed_sim = (cfg.simulator.enabled and cfg.can.interface == "virtual") if embed_sim is None else embed_sim
        self.in_process = cfg.gateway.estimator_in_process if estimator_in_process is None else estimator_in_process
        self.status_sink = status_sink or (lambda line: print(line, flush=True))
        self.keys = Keys(z.key_prefix)
        self.n = len(cfg.joints)
        self.joint_names = cfg.joint_names

        # models and pipeline, built once
        self.robot = build.build_robot(cfg)
        self.ingest = build.build_ingest(cfg)
        self.builder = build.build_joint_state_builder(cfg)
        self.stage = build.build_stage(cfg, self.robot) if self.in_process else None
        self.period_ns = int(round(1e9 / cfg.gateway.rate_hz))
        self.stats = CycleStats()
        self.stats.step_records_response = True  # deadline → the wrench put, recorded by _cycle
        pl = cfg.gateway.phase_lock
        self.loop = FixedRateLoop(self.period_ns, WallClock(int(cfg.gateway.spin_us * 1000)), self._cycle, self.stats)
        self.phase_lock = PhaseLock(self.period_ns, int(pl.margin_us * 1e3)) if pl.enabled else None
        self.loop.max_phase_step_ns = int(pl.max_step_us * 1e3)
        self._frames_at_cycle = np.zeros(len(cfg.joints), dtype=np.int64)  # store.frames when the last cycle ran
        self._frames_before = np.zeros(len(cfg.joints), dtype=np.int64)  # what the wait needs newer frames than
        self._landed_before = np.zeros(len(cfg.joints), dtype=bool)
        self._busy_wait = pl.busy_wait
        self._input_complete = False  # the phase lock's wait handled every joint's new frame: the cycle skips its drain
        if pl.enabled:
            # locked: from wait_us before each deadline the cycle waits on the bus and starts as
            # soon as every joint's new frame is in (the frames land around margin_us before it)
            self.loop.ready = self._input_ready
            self.loop.ready_window_ns = int(pl.wait_us * 1e3)
        self.tare = TareControl(self.stage, int(round(cfg.estimator.tare_ms * 1e-3 * cfg.gateway.rate_hz)), joint_names=tuple(cfg.joint_names))
        self.pipeline = build.build_pipeline(cfg, self.ingest, self.builder, self.stage, self.tare)
        self.record_dir = cfg.recording.directory if record_dir is None else record_dir
        self.recorder: PipeRecorder | None = None
        self.excite = excite
        # the command path (off by default): IK on Zenoh's thread, set point frames from the cycle
        self.command = CommandPath(cfg, self.robot, self.period_ns * 1e-9) if cfg.gateway.command.enabled else None
        self.q_cmd = None
        self.ros2: Any = None  # core.ros2.Ros2Topics with gateway.ros2.enabled
        if cfg.gateway.ros2.enabled:
            from proprio.core.ros2 import ros2_names

            ros2_names(cfg)  # a wrong name or frame is a config error before anything starts

        # state shared with the monitor (plain values, written by the cycle)
        self.bus_fault = False
        self.bus_reopens = 0
        self.bus_down_events = 0
        self.published = 0
        self.contact_events = 0  # published on P/contact since the start
        self._started_at = time.monotonic()

        self.session: Any = None
        self.bus: can.BusABC | None = None
        self.sim: Any = None  # simulator.process.SimProcess
        self._monitor: threading.Thread | None = None
        self._stop = threading.Event()
        self._status_json = "{}"
        self._rates = Rates()
        # live reload (SIGHUP): the monitor builds the new stage, the cycle swaps it in
        self.reload_config = reload_config
        self._reload_requested = False
        self._pending: tuple[Any, Config, str, Any] | None = None
        self.reloads = 0
        self.last_reload: dict[str, Any] = {}
        self.notifier = notifier if notifier is not None else SystemdNotifier()
        self.realtime: dict[str, Any] = {
            "priority": 0,
            "affinity": None,
            "timer_slack_us": None,
            "gil_switch_interval_s": None,
            "gc_frozen_objects": 0,
            "error": None,
        }

    @property
    def last_flags(self) -> int:
        """Flags of the last published cycle."""
        return self.pipeline.flags

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        kernels.announce()  # once per process: a missing or stale compiled module, loudly
        ingest_kernel.announce()
        cfg = self.cfg
        z = cfg.gateway.zenoh  # allow_tare and command are checked again here: --listen/--connect may add unauthenticated endpoints
        self.session = open_session(
            z.mode,
            self.listen,
            self.connect,
            z.config_file,
            "gateway.zenoh.config_file",
            network_write_key(cfg),
            "--listen/--connect (gateway.zenoh.listen/connect)",
        )
        s, k = self.session, self.keys
        self.pub_wrench = realtime_publisher(s, k.wrench) if self.in_process else None
        self.pub_tau = realtime_publisher(s, k.tau_ext, express=False) if self.in_process else None
        # joint state is latency-critical only when the estimator process consumes it
        self.pub_joint = realtime_publisher(s, k.joint_state, express=not self.in_process)
        self.pub_status = s.declare_publisher(k.status)
        self.pub_contact = s.declare_publisher(k.contact) if self.in_process else None  # rare: one message per level change
        self._config_json = json.dumps(to_plain(cfg))
        if self.record_dir:
            self._start_recorder(self.record_dir)
        if self.embed_sim:
            self._start_sim()  # waits for it to play: the first status and its rates start from there
        self._status_json = to_json(self.status())  # answer queries before the first monitor period
        self.q_status = s.declare_queryable(k.status, lambda q: q.reply(k.status, self._status_json))
        self.q_config = s.declare_queryable(k.config, lambda q: q.reply(k.config, self._config_json))
        self.q_tare = self.tare.declare(s, k.tare) if z.allow_tare else []  # a network write: off by default
        if self.command is not None:  # the second network write: moves the arm (needs authentication, checked above)
            self.q_cmd = s.declare_subscriber(k.sub(cfg.gateway.command.key), self.command.on_sample)
        self.token = s.liveliness().declare_token(k.alive)
        if cfg.gateway.ros2.enabled:  # the ROS 2 topics as rmw_zenoh publishes them (docs/ros2.md)
            from proprio.core.ros2 import Ros2Topics

            self.ros2 = Ros2Topics(cfg, s, list(cfg.joint_names))
        try:
            self.bus = self._open_bus()
        except Exception as e:  # python-can raises interface-specific errors; the monitor retries with backoff
            log.warning("CAN bus %s:%s could not be opened (%s); publishing invalid (bus fault) until it opens", cfg.can.interface, cfg.can.channel, e)
            self.bus = None
            self.bus_fault = True
        self._monitor = threading.Thread(target=self._monitor_loop, name="proprio-monitor", daemon=True)
        self._monitor.start()

    def _start_sim(self) -> None:
        """The simulated arm as a child process; its ground truth published (and recorded) here."""
        from proprio.simulator.process import SimProcess

        cfg, s, k = self.cfg, self.session, self.keys
        truth_pub: Any = realtime_publisher(s, k.sub(cfg.simulator.truth_key), express=False)
        if self.recorder is not None:
            truth_pub = _Tee(truth_pub, self.recorder.truth)  # simulated sessions record their ground truth
        truth_joint = realtime_publisher(s, k.sub("truth/joint_state"), express=False) if self.command is not None else None
        self.sim = SimProcess(cfg, truth_pub, truth_joint, follow_setpoints=self.command is not None, excite=self.excite)
        try:
            self.sim.start()
        except OSError as e:  # no process or socket pair to be had: the daemon runs on, bus fault, the error in status
            self.sim.error = f"the simulator process could not be started: {e}"
            log.error("%s", self.sim.error)
            return
        # the cycle starts with the plant playing, as it would on a live arm (the child imports
        # Pinocchio and builds the arm: 1-4 s here); one that fails or is slower is reported, and
        # the daemon runs on (no_data until its frames come)
        if not self.sim.wait_ready(SIM_START_TIMEOUT_S):
            log.error("the simulator process is not playing after %g s: %s", SIM_START_TIMEOUT_S, self.sim.error or "still starting")

    def _start_recorder(self, directory: str) -> None:
        """Record this session (raises OSError if the directory cannot be written: before the cycle starts)."""
        rc = self.cfg.recording
        info = SessionInfo.from_config(to_plain(self.cfg), "proprio run")
        rec = PipeRecorder(directory, info, self.joint_names, rc)
        rec.start()
        self.recorder = rec
        if rc.raw_frames:  # packed as received (by the compiled ingest where it reads the socket)
            self.ingest.log = FrameLog()

    def _open_bus(self) -> can.BusABC:
        if self._bus_factory is not None:
            return self._bus_factory()
        if self.sim is not None:
            return self.sim.open_bus()
        c = self.cfg.can
        return open_bus(c.interface, c.channel, c.bitrate, self.ingest.can_filters() if c.kernel_filters else None)

    def run(self, max_cycles: int | None = None) -> None:
        """Run the cycle in the calling thread until :meth:`request_stop` (or ``max_cycles``)."""
        # bound how long another thread can hold the GIL from the cycle (1 ms; Python's default is
        # 5 ms): the threads left in this process (Zenoh's, the monitor) hold it for µs at a time,
        # and 0.2 and 1 ms read the same in alternating runs (the simulator runs in its own process)
        interval_s = 0.001
        if sys.getswitchinterval() > interval_s:
            sys.setswitchinterval(interval_s)
        self.realtime["gil_switch_interval_s"] = sys.getswitchinterval()
        # start-up's objects (Pinocchio's model, numpy, zenoh, the config: ~90k tracked here) out
        # of every later collection: a full collection of them holds the GIL, and so the cycle,
        # 62-68 ms in this process, and 0.001 ms after the freeze.  Its garbage first, once,
        # before the cycle starts
        gc.collect()
        gc.freeze()
        self.realtime["gc_frozen_objects"] = gc.get_freeze_count()
        self._apply_realtime()
        self.loop.run(max_cycles)

    def _apply_realtime(self) -> None:
        """The calling (cycle) thread's timer slack and, if configured, SCHED_FIFO; and the CPU
        affinity of every thread of the daemon (:func:`gateway.loop.set_process_affinity`; the
        simulator's and the recorder's processes, started before, keep theirs).
        Denied (no CAP_SYS_NICE / LimitRTPRIO) is reported in status and logged, not fatal."""
        g = self.cfg.gateway
        if g.timer_slack_us > 0 and set_thread_timer_slack(int(round(g.timer_slack_us * 1e3))):
            self.realtime["timer_slack_us"] = g.timer_slack_us
        try:
            if g.cpu_affinity:
                self.realtime["affinity"] = set_process_affinity(set(g.cpu_affinity))
            if g.realtime_priority > 0:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(g.realtime_priority))
                self.realtime["priority"] = g.realtime_priority
        except (OSError, ValueError) as e:
            self.realtime["error"] = f"{type(e).__name__}: {e}"
            log.warning("real-time settings not applied (%s): running with normal scheduling", e)

    def request_reload(self) -> None:
        """Safe from a signal handler (SIGHUP): the monitor re-reads the config."""
        self._reload_requested = True

    def request_stop(self) -> None:
        """Safe from a signal handler: the cycle ends at its next iteration."""
        self._stop.set()
        self.loop.stop()

    def close(self) -> None:
        self.notifier.stopping()
        self._stop.set()
        self.loop.stop()
        if self.sim is not None:
            self.sim.stop()
        if self._monitor is not None:
            self._monitor.join(2.0)
        if self.recorder is not None:
            self.ingest.log = None
            self.recorder.close()
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception:  # shutting down: nothing more to do with a broken bus
                pass
        if self.session is not None:
            if self.ros2 is not None:
                self.ros2.close()
            try:
                self.token.undeclare()
            except Exception:
                pass
            self.session.close()
            self.session = None
        self.notifier.close()

    # ------------------------------------------------------------------ the cycle
    def _cycle(self, t_ns: int, dt_s: float, late: bool) -> None:
        """One cycle.  The wrench is the haptic loop's input: it is computed and put first, and
        everything it does not need (the other messages, the phase lock, the command path, the
        recorder) runs after it is on its way."""
        if self._pending is not None:
            self._swap_stage()
        now_s = time.time()
        bus = self.bus
        bus_fault = bus is None or self.bus_fault
        if self._input_complete:  # the wait just handled every joint's frame: nothing to drain first
            self._input_complete = False
        elif not bus_fault and self.ingest.drain(bus) < 0:  # type: ignore[arg-type]
            self.bus_fault = bus_fault = True
        p = self.pipeline
        p.step(now_s, dt_s, late, bus_fault)
        pub_ns = time.time_ns()
        wrench = p.pack_wrench(pub_ns)
        publishing = wrench is not None and self.pub_wrench is not None
        # publishing: the wrench was packed and the estimator runs here, so the τ̂ext publisher
        # exists and pack_rest packed τ̂ext too (the types cannot say so)
        if publishing:
            self.pub_wrench.put(wrench)  # type: ignore[union-attr]
            self.stats.record_response(time.monotonic_ns())  # the loop's clock (WallClock)
        joint, tau = p.pack_rest(pub_ns)
        p.detect_contact()  # after the wrench's put: isolating a new contact takes 1-2 ms
        rec = self.recorder
        if publishing:
            self.pub_tau.put(tau)  # type: ignore[union-attr]
            if rec is not None:
                rec.wrench(wrench)  # type: ignore[arg-type]
                rec.tau_ext(tau)  # type: ignore[arg-type]
        if joint is not None:
            self.pub_joint.put(joint)
            if not publishing:  # the estimator runs in its own process: the joint state is this cycle's output
                self.stats.record_response(time.monotonic_ns())
        r2 = self.ros2
        if r2 is not None and joint is not None:  # after the native topics: ROS consumers are not the haptic loop
            b = p.builder
            r2.cycle(
                bool(p.flags & _VALID),
                int(p.newest_s * 1e9),
                pub_ns,
                p.wrench if publishing else None,
                b.q_rad,
                b.dq_rad_s,
                b.tau_m_nm,
                p.stage.tau_ext_nm if publishing and p.stage is not None else None,
            )
        pl = self.phase_lock
        if pl is not None:
            store = self.ingest.store
            self._frames_at_cycle[:] = store.frames  # the frames this cycle used (none were received since)
            if not bus_fault:  # the phase is measured against the deadline (the cycle may have started early)
                deadline_s = now_s - (t_ns - self.stats.deadline_ns) * 1e-9
                self.loop.phase_adjust_ns = pl.update(deadline_s, float(store.rx_time_s.max()))
        cmd = self.command
        if cmd is not None:
            cmd.cycle(t_ns, dt_s, p.builder.q_rad, not p.flags & _Q_INVALID, None if bus_fault else bus)
        if rec is not None:
            if joint is not None:
                rec.joint_state(joint)
            if cmd is not None and (sp := cmd.pack_setpoint(pub_ns, pub_ns, dt_s)) is not None:
                rec.setpoint(bytes(sp))
            log = self.ingest.log  # the frames drained this cycle, packed, when recording them
            rec.cycle(self.stats.cycles, now_s, dt_s, late, bus_fault, p.tare_applied, pub_ns, log)
            if log is not None:
                log.clear()  # copied into the recorder's buffer
            rec.flush()
        contact = p.contact
        if contact is not None and contact.events:  # a level changed this cycle: rare, after everything else
            self._contact_out(contact.events, pub_ns)
        self.published += 1

    def _contact_out(self, events: list[Any], pub_ns: int) -> None:
        """Publish each contact event on P/contact and record it (JSON: docs/wire-format.md)."""
        for ev in events:
            msg = json.dumps({**ev.to_plain(), "publish_time_ns": pub_ns})
            self.contact_events += 1
            if self.pub_contact is not None:
                self.pub_contact.put(msg)
            if self.recorder is not None:
                self.recorder.contact(msg, pub_ns)

    def _input_ready(self, deadline_ns: int) -> bool:
        """Called ``phase_lock.wait_us`` before each deadline (phase lock on): take the frames
        already waiting, then wait on the bus, handling frames as they arrive, until every joint
        has a frame newer than the last cycle's that landed after the previous deadline (true:
        start now), or the deadline (false), or the bus fails (true: the cycle reports it).

        A frame that landed before the previous deadline, yet after the last cycle began, is
        this cycle's data if nothing newer comes, but no reason to start early: it belonged to
        the previous window (the lock puts each tick ``margin_us`` before a deadline) and came
        after that cycle had started.  Starting on it would have a
        second equilibrium the lock cannot see: each cycle starts at its window's opening on
        the tick that landed just after the previous cycle began, one period late, while the
        lock's error, taken modulo the period, reads as locked (frame → publish near a whole
        period instead of the margin).  Frames of a
        tick spread over the window's opening (a real bus takes ~0.1 ms per frame) still count.
        Frame times are compared with the wall clock, as the staleness test does."""
        bus = self.bus
        if bus is None or self.bus_fault:
            return False
        ingest = self.ingest
        if ingest.drain(bus) < 0:
            self.bus_fault = True
            return True
        store = ingest.store
        previous_deadline_s = time.time() - (time.monotonic_ns() - deadline_ns + self.period_ns) * 1e-9
        before = self._frames_before
        before[:] = self._frames_at_cycle
        landed_before = np.less_equal(store.rx_time_s, previous_deadline_s, out=self._landed_before)
        np.copyto(before, store.frames, where=landed_before)  # those joints need a newer frame
        got = ingest.wait_for(bus, deadline_ns, before, self._busy_wait)
        if got < 0:
            self.bus_fault = True
            return True
        self._input_complete = got > 0
        return self._input_complete

    # ------------------------------------------------------------------ monitor (off the RT path)
    def _monitor_loop(self) -> None:
        period = self.cfg.gateway.status_period_s
        next_t = time.monotonic() + period
        backoff_i = 0
        next_reopen = 0.0
        ready = False
        wd = self.notifier.watchdog_s
        wd_every = wd / 2.0 if wd else None
        next_wd = 0.0
        wd_cycles = -1
        while not self._stop.wait(max(0.0, min(next_t - time.monotonic(), 0.05, wd_every or 0.05))):
            now = time.monotonic()
            cycles = self.stats.cycles
            if not ready and cycles > 0:
                ready = True  # the cycle runs: systemd may consider the service started
                self.notifier.ready(f"{self.cfg.robot.name}: cycling at {self.cfg.gateway.rate_hz:g} Hz")
            if wd_every is not None and ready and now >= next_wd:
                if cycles != wd_cycles:  # keep-alive only while the cycle makes progress
                    self.notifier.watchdog()
                    wd_cycles = cycles
                next_wd = now + wd_every
            if self._reload_requested:
                self._reload_requested = False
                self._reload()
            if not self.bus_fault and interface_is_up(self.cfg.can.interface, self.cfg.can.channel) is False:
                self.bus_fault = True  # the interface went down (the socket may not report it)
                self.bus_down_events += 1
            if self.bus_fault and now >= next_reopen:
                if self._try_reopen():
                    backoff_i = 0
                else:
                    next_reopen = now + BUS_REOPEN_BACKOFF_S[min(backoff_i, len(BUS_REOPEN_BACKOFF_S) - 1)]
                    backoff_i += 1
            if now < next_t:
                continue
            next_t += period
            try:
                st = self.status()
                self._status_json = to_json(st)
                self.pub_status.put(self._status_json)
                if self.ros2 is not None:
                    self.ros2.status(st)
                if self.recorder is not None:
                    self.recorder.status(self._status_json, st["time_ns"])
                line = status_line(st)
                self.status_sink(line)
                self.notifier.status(line)
            except Exception:  # the monitor must never take the daemon down
                log.exception("status update failed")

    # ------------------------------------------------------------------ live reload (SIGHUP)
    LIVE_SECTIONS = ("estimator",)

    def _reload(self) -> None:
        """Re-read the config (monitor thread): apply ``estimator.*`` (a new stage, swapped in by
        the cycle and restarted with warm-up, tare offset kept); report other changes as needing a
        restart; on a config error keep running unchanged.  Never raises."""
        self.notifier.reloading()
        rep: dict[str, Any] = {"time_ns": time.time_ns(), "applied": [], "needs_restart": [], "error": None}
        try:
            if self.reload_config is None:
                raise ConfigError("-", "no config to reload (started without one)")
            new = self.reload_config()
            old_plain, new_plain = _flatten(to_plain(self.cfg)), _flatten(to_plain(new))
            changed = sorted(k for k in old_plain.keys() | new_plain.keys() if old_plain.get(k) != new_plain.get(k))
            live = [k for k in changed if k.split(".")[0] in self.LIVE_SECTIONS]
            rep["needs_restart"] = [k for k in changed if k not in live]
            if live and self.stage is None:
                rep["needs_restart"] += live  # the estimator runs in `proprio estimate`: reload that
                live = []
            if live:
                from dataclasses import replace

                cfg2 = replace(self.cfg, estimator=new.estimator)
                stage = build.build_stage(cfg2, self.robot)
                self._pending = (stage, cfg2, json.dumps(to_plain(cfg2)), build.build_contact_detector(cfg2, stage))
                rep["applied"] = live
        except ConfigError as e:
            rep["error"] = str(e)
        except Exception as e:  # a model that fails to build must not take the daemon down
            rep["error"] = f"{type(e).__name__}: {e}"
        self.reloads += 1
        self.last_reload = rep
        if rep["error"]:
            log.error("reload failed, configuration unchanged: %s", rep["error"])
        else:
            log.warning("reload: applied %s; needs a restart (ignored): %s", rep["applied"] or "nothing", rep["needs_restart"] or "nothing")
        self.notifier.ready()

    def _swap_stage(self) -> None:
        """In the cycle: take the stage built by :meth:`_reload`."""
        pending, self._pending = self._pending, None
        if pending is None:
            return
        stage, cfg2, config_json, contact = pending
        old = self.stage
        if old is not None:
            stage.tare_joint_nm[:] = old.tare_joint_nm
            stage.tare_wrench[:] = old.tare_wrench
            stage.tared = old.tared
        self.stage = stage
        self.cfg = cfg2
        self._config_json = config_json  # P/config answers the effective config
        self.pipeline.stage = stage
        self.pipeline.contact = contact  # new levels from the restart on (the estimator restarts below)
        self.pipeline.wrench_enc.frame_id = wrench_frame_id(cfg2.estimator.wrench.frame)  # the new stage's frame, from its first wrench
        self.pipeline.needs_reset = True  # restart with warm-up on the new gains
        self.tare.stage = stage
        self.tare.average_cycles = max(1, int(round(cfg2.estimator.tare_ms * 1e-3 * cfg2.gateway.rate_hz)))

    def _try_reopen(self) -> bool:
        c = self.cfg.can
        if interface_is_up(c.interface, c.channel) is False:
            return False  # a socket would bind to a down interface and then see nothing: wait
        old = self.bus
        self.bus = None
        if old is not None:
            try:
                old.shutdown()
            except Exception:
                pass
        try:
            self.bus = self._open_bus()
        except Exception as e:  # python-can raises interface-specific errors
            log.warning("CAN bus reopen failed: %s", e)
            return False
        self.bus_reopens += 1
        self.bus_fault = False
        log.info("CAN bus reopened")
        return True

    def status(self) -> dict[str, Any]:
        c = self.ingest.counters
        counters = c.as_dict()
        rates = self._rates.update({"cycles": self.stats.cycles, "frames_decoded": c.frames_decoded})
        p50, p99 = self.stats.lateness_percentiles()
        p = self.pipeline
        mask = p.mask
        st: dict[str, Any] = {
            "version": 1,
            "robot": self.cfg.robot.name,
            "time_ns": time.time_ns(),
            "uptime_s": time.monotonic() - self._started_at,
            "rate_hz_configured": self.cfg.gateway.rate_hz,
            "cycle_rate_hz": rates["cycles"],
            "cycles": self.stats.cycles,
            "overruns": self.stats.overruns,
            "missed_cycles": self.stats.missed_cycles,
            "lateness_us": {"p50": p50, "p99": p99, "max": self.stats.max_lateness_us, "samples": self.stats.lateness_samples},
            "deadline_to_put_us": self.stats.response.summary(),  # signed: a cycle started early may put before its deadline
            "work_us_max": self.stats.max_work_us,
            "frames": {**counters, "dropped": c.dropped()},
            "frames_decoded_per_s": rates["frames_decoded"],
            "published": self.published,
            "bus": {
                "interface": self.cfg.can.interface,
                "channel": self.cfg.can.channel,
                "fault": self.bus_fault or bool(p.flags & Flags.BUS_FAULT),
                "bus_off": self.ingest.bus_off,
                "reopens": self.bus_reopens,
                "down_events": self.bus_down_events,
            },
            "ingest": {"compiled": self.ingest.compiled, "reads_socket": self.ingest.reads_socket(self.bus)},
            "estimator": {"kind": self.cfg.estimator.kind, "in_process": self.in_process},
            "flags": p.flags,
            "flags_text": flags_text(p.flags),
            "faulty_joints": [n for i, n in enumerate(self.joint_names) if mask >> i & 1],
            "samples": p.counts.as_dict(),  # invalid output samples by reason, stale episodes, estimator restarts
        }
        st["kernels"] = {"estimator": kernels.status(), "ingest": ingest_kernel.status()}  # why an object above is not compiled
        st["reload"] = {"count": self.reloads, **self.last_reload}
        st["realtime"] = dict(self.realtime)
        st["phase_lock"] = (
            {"enabled": False}
            if self.phase_lock is None
            else {"enabled": True, **self.phase_lock.status(), "early_starts": self.stats.early_starts, "busy_wait": self.cfg.gateway.phase_lock.busy_wait}
        )
        st["systemd"] = {"notify": self.notifier.enabled, "watchdog_s": self.notifier.watchdog_s, "sent": self.notifier.sent, "errors": self.notifier.errors}
        if self.recorder is not None:
            st["recorder"] = self.recorder.stats()
            if (log := self.ingest.log) is not None:  # frames received but not packed (0 unless its buffer could not grow)
                st["recorder"]["raw_frames_not_logged"] = log.not_logged
        if self.stage is not None:
            st["estimator"]["compiled"] = {
                "joint_state": self.builder.compiled,
                "observer": bool(getattr(self.stage.estimator, "compiled", False)),
                "wrench_map": self.stage.wrench_map.compiled,
            }
            st["estimator"].update(
                {
                    "numeric_faults": self.stage.numeric_faults,
                    "divergences": self.stage.divergences,
                    "tared": self.stage.tared,
                    "tare_wrench": self.stage.tare_wrench.tolist(),
                    "tare_joint_nm": self.stage.tare_joint_nm.tolist(),
                    "tare_requests": self.tare.count,
                }
            )
            st["wrench"] = {
                "force_n": p.last_wrench[:3].tolist(),
                "torque_nm": p.last_wrench[3:].tolist(),
                "force_std_n": [x if math.isfinite(x) else None for x in p.last_wrench_std[:3].tolist()],  # 1σ; null: unknown
                "torque_std_nm": [x if math.isfinite(x) else None for x in p.last_wrench_std[3:].tolist()],
                "condition": p.last_condition,
                "flags": p.flags,
                "flags_text": flags_text(p.flags),
            }
            ct = p.contact
            st["contact"] = (
                {"enabled": False}
                if ct is None
                else {
                    "enabled": True,
                    "level": LEVEL_NAMES[ct.max_level()],
                    "joints": {n: LEVEL_NAMES[int(v)] for n, v in zip(self.joint_names, ct.joint_level.tolist())},
                    "axes": {n: LEVEL_NAMES[int(v)] for n, v in zip(AXIS_NAMES, ct.axis_level.tolist())},
                    "events": self.contact_events,
                    "last_isolation": None if ct.last_isolation is None else ct.last_isolation.to_plain(),
                }
            )
        st["command"] = self.command.status() if self.command is not None else {"enabled": False}
        if self.sim is not None:
            st["simulator"] = self.sim.status()
            st["bus"]["transport"] = "unix datagram socket pair to the simulator process"
        return st


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} → {"a.b": 1}; lists kept whole (a joint list changes as one key)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        out.update(_flatten(v, key + ".") if isinstance(v, dict) else {key: v})
    return out
