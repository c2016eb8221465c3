"""``proprio``: the command line.

    proprio run            the gateway daemon (embedded default: simulated arm on a virtual bus)
    proprio sim            the simulated arm alone, on the configured bus
    proprio estimate       the estimator stage as its own process, fed from Zenoh
    proprio watch          live terminal view of the wrench and counters
    proprio record         record a running gateway's Zenoh topics to MCAP
    proprio replay         a recording back through the drivers and estimator
    proprio plot           PNGs of wrench and joint torques from a recording
    proprio foxglove       live Foxglove WebSocket bridge of the Zenoh topics
    proprio identify       identify the arm's dynamic parameters
    proprio teleop         closed-loop teleoperation simulation: position-position vs force-position
    proprio check-config   validate a config file
    proprio init           a first config and DBC for a new arm from its URDF

Exit codes: 0 ok, 1 runtime failure or an input file with nothing usable (one line), 2 a
configuration or option error (one line naming the key or option).
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from proprio import __version__
from proprio.core.config import check_endpoint, default_config_path, load_config, yaml_value
from proprio.core.errors import ConfigError, DataError, ModelError
from proprio.core.wire import DASHBOARD_RATE_HZ  # no zenoh import at start-up

EXIT_CONFIG = 2
ZENOH_CONFIG_HELP = (
    "Zenoh config file (JSON5) of this command's session: TLS, credentials (transport/auth/usrpwd user and password). "
    "`run`: replaces gateway.zenoh.config_file; every other command: its own file (a tool's own credentials; default none). "
    "Mode, scouting and endpoints are proprio's, applied on top"
)
LOG_LEVEL_HELP = "what is logged to stderr (default: %(default)s)"


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """``--help`` shows every option's default: a help text that does not say it already gets
    "(default: X)" appended, for options whose default means something (not None, False or
    an empty list: "not given", a flag, a repeatable option)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help
        if not text or "default" in text or not action.option_strings:
            return text
        d = action.default
        if d is None or d is argparse.SUPPRESS or isinstance(d, bool) or d == []:
            return text
        return f"{text} (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose help shows the defaults (:class:`DefaultsHelpFormatter`); its
    subparsers are of this class too."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", DefaultsHelpFormatter)
        super().__init__(*args, **kwargs)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", "-c", type=Path, default=None, help="installation config YAML (default: the embedded configs/grips6.yaml)")
    p.add_argument(
        "--listen", action="append", default=None, metavar="ENDPOINT", help="Zenoh listen endpoint, e.g. tcp/127.0.0.1:7447 (repeatable; replaces the config's)"
    )
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", help="Zenoh connect endpoint (repeatable; replaces the config's)")
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE", help=ZENOH_CONFIG_HELP)
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override one config value, e.g. gateway.rate_hz=2000 (VALUE is YAML; repeatable)"
    )
    p.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"], help=LOG_LEVEL_HELP)


def _rate_hz_option(p: argparse.ArgumentParser, what: str, after: str = "") -> None:
    """A dashboard's ``--rate-hz`` (``watch``, ``foxglove``): ``what`` it limits, then the default."""
    p.add_argument(
        "--rate-hz", type=float, default=DASHBOARD_RATE_HZ, metavar="HZ", help=f"{what} (default: %(default)g Hz, a dashboard's; 0 = every sample){after}"
    )


PLANT_HELP = "the simulated plant: builtin (Pinocchio, fast) or mujoco (MuJoCo: shares no code with the estimator); overrides simulator.plant"


def _excite_option(p: argparse.ArgumentParser, lead: str) -> None:
    """``--excite [FILE]`` of ``run`` and ``sim``; ``lead`` starts the help ("play", ...)."""
    p.add_argument(
        "--excite",
        nargs="?",
        const="",
        default=None,
        metavar="FILE",
        help=f"{lead} an identification excitation (FILE: excitation.json from `proprio identify`; default: a new design), wall removed",
    )


def _plant_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plant", choices=["builtin", "mujoco"], default=None, help=PLANT_HELP)


def parser() -> argparse.ArgumentParser:
    ap = Parser(prog="proprio", description="Proprioceptive force-estimation gateway: CAN → estimator → Zenoh")
    ap.add_argument("--version", action="version", version=f"proprio {__version__}")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("run", help="run the gateway daemon")
    _common(p)
    p.add_argument("--no-sim", action="store_true", help="do not embed the simulator (read a real or separately simulated bus)")
    _plant_option(p)
    p.add_argument("--estimator-process", action="store_true", help="publish joint state only; the estimator runs in `proprio estimate`")
    p.add_argument("--record", metavar="DIR", default=None, help="record the session (CAN frames, joint state, torques, wrench, status) as MCAP into DIR")
    _excite_option(p, "the embedded simulator plays")
    p = sub.add_parser("sim", help="run the simulated arm alone on the configured bus")
    _common(p)
    _plant_option(p)
    _excite_option(p, "play")
    p.add_argument(
        "--wait-for-gateway",
        type=float,
        default=None,
        metavar="S",
        help="send no frame before a gateway's status says it cycles (at most S seconds, then exit 1): every frame sent is received",
    )
    p = sub.add_parser("estimate", help="run the estimator stage alone, fed from Zenoh joint state")
    _common(p)
    p = sub.add_parser("watch", help="live view of the tip wrench, validity, rates and counters")
    _common(p)
    p.add_argument("--once", action="store_true", help="print one snapshot and exit")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S", help="seconds to wait for the gateway and a wrench with --once (default: %(default)g s)")
    _rate_hz_option(
        p, "take the per-cycle topics (wrench, joints) at most this often, dropping the rest on receipt", "; the gateway's cycle rate is shown from its status"
    )
    p = sub.add_parser("tare", help="zero the estimated wrench at the current pose (as with a force sensor)")
    _common(p)
    p.add_argument("--clear", action="store_true", help="remove the tare offset instead")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S", help="seconds to wait for the gateway (default: %(default)g s)")
    p = sub.add_parser("bench", help="benchmarks that print their figures and write JSON")
    bsub = p.add_subparsers(dest="bench", required=True)
    b = bsub.add_parser("accuracy", help="every estimator on the same simulated runs, against ground truth")
    rb = b.add_mutually_exclusive_group()
    rb.add_argument("--config", "-c", type=Path, default=None, help="config of the robot to benchmark (default: the embedded one)")
    rb.add_argument(
        "--robot", default=None, help="a reference robot by name: grips6 (hydraulic, serial; the default) or pallet4 (electric parallelogram palletizer)"
    )
    b.add_argument("--seed", type=int, default=0, help="seed of the sensor noise and the model perturbation")
    b.add_argument(
        "--quick",
        action="store_true",
        help="shorter holds, for CI (about 3 min for the default conditions on a 2-core machine; field seeds and identification add to it)",
    )
    _plant_option(b)
    b.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the results as JSON")
    b.add_argument("--plots", type=Path, default=None, metavar="DIR", help="write PNG plots of estimated vs true force per scenario")
    b.add_argument("--estimators", default=None, help="comma-separated subset (default: all)")
    b.add_argument(
        "--conditions",
        default=None,
        help="comma-separated model conditions: exact, perturbed, tared, identified (the default: these four), and field, field_tared, field_identified (the field plant's errors, docs/accuracy.md)",
    )
    b.add_argument(
        "--seeds", type=int, default=1, help="the field conditions run their draws for seeds SEED .. SEED+N-1 and report the mean and the worst (default 1)"
    )
    b.add_argument(
        "--scenarios",
        default="default",
        help="scenario set: default (free space, contact step, sustained push, sliding, payload), contacts (a side wall, an inclined wall, a tangential push, a forearm contact; docs/accuracy.md), poses (the sustained push at four other hover points) or all",
    )
    b.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one config value (VALUE is YAML; repeatable)")
    b = bsub.add_parser("perf", help="latency, jitter, ingest, control rate, memory and the dashboards' cost, each against a baseline measured in the same run")
    b.add_argument("--quick", action="store_true", help="short phases, for CI (5–8 min on a 2-core machine; figures noisier)")
    b.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the results as JSON")
    p = sub.add_parser("foxglove", help="live Foxglove WebSocket bridge of the gateway's Zenoh topics (same schemas as recordings)")
    _common(p)
    p.add_argument("--host", default="127.0.0.1", help="address the WebSocket server binds (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765; 0 = any free port)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S", help="seconds to wait for the gateway (default: %(default)g s)")
    _rate_hz_option(p, "forward the per-cycle topics at most this often")
    p = sub.add_parser("plot", help="PNG plots of wrench and joint torques vs time from a recording")
    p.add_argument("files", nargs="+", type=Path, metavar="FILE", help="MCAP file(s) or a directory of rotated files")
    p.add_argument("--out", type=Path, default=Path("."), metavar="DIR", help="directory for the PNGs (default: .)")
    p = sub.add_parser("record", help="record a running gateway's Zenoh topics to MCAP (a separate subscriber process)")
    _common(p)
    p.add_argument("--out", metavar="DIR", default=None, help="directory for the files (default: recording.directory, else ./recordings)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S", help="seconds to wait for the gateway (default: %(default)g s)")
    p = sub.add_parser("replay", help="feed a recording (MCAP or python-can log) through the drivers and estimator again")
    p.add_argument(
        "files",
        nargs="+",
        type=Path,
        metavar="FILE",
        help="MCAP file(s) or a directory of rotated files from `proprio run --record`, or one python-can log (.log/.blf/.asc/...)",
    )
    p.add_argument(
        "--config",
        "-c",
        type=Path,
        default=None,
        help="re-estimate with this config (default: the one stored in the recording; for a python-can log: the embedded default)",
    )
    p.add_argument("--estimator", default=None, help="re-estimate with this estimator (momentum, direct, luenberger, sliding)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one config value (VALUE is YAML; repeatable)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, help="pace as a multiple of real time (default 1)")
    pace.add_argument("--fast", action="store_true", help="as fast as possible")
    p.add_argument(
        "--out", type=Path, default=None, metavar="FILE.mcap", help="write the replayed session (frames, joint state, torques, wrench) to a new MCAP"
    )
    p.add_argument("--no-publish", action="store_true", help="do not publish on Zenoh")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT", help="Zenoh listen endpoint (default: the config's)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", help="Zenoh connect endpoint")
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE", help=ZENOH_CONFIG_HELP)
    p.add_argument("--verify", action="store_true", help="exit 1 unless the wrench equals the recorded one bit for bit (same config only)")
    p.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"], help=LOG_LEVEL_HELP)
    p = sub.add_parser("identify", help="identify the arm's dynamic parameters (excitation, base parameters, weighted LS, validation)")
    p.add_argument("--config", "-c", type=Path, default=None, help="the arm's config (default: the embedded one)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one config value (VALUE is YAML; repeatable)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--simulate", action="store_true", help="design an excitation, play it on the offline simulator, compare with its truth")
    src.add_argument("--data", nargs="+", type=Path, metavar="FILE", help="recorded data: MCAP (or a directory of it), a python-can log, or CSV")
    p.add_argument("--validate", nargs="+", type=Path, default=[], metavar="FILE", help="held-out data for validation (default: the last quarter of --data)")
    p.add_argument(
        "--sweeps",
        nargs="+",
        type=Path,
        default=[],
        metavar="FILE",
        help="recorded constant-velocity friction sweeps (one joint at a time; detected in the data)",
    )
    p.add_argument(
        "--out", type=Path, default=Path("identification"), metavar="DIR", help="where parameters.yaml and the report go (default: ./identification)"
    )
    p.add_argument("--periods", type=float, default=3.0, help="--simulate: excitation periods to play")
    p.add_argument("--harmonics", type=int, default=5, help="--simulate: Fourier harmonics per joint")
    p.add_argument("--f0", type=float, default=0.1, help="--simulate: base frequency (Hz)")
    p.add_argument("--accel", type=float, default=2.0, help="--simulate: joint acceleration limit of the excitation (rad/s²)")
    p.add_argument(
        "--min-speed",
        type=float,
        default=0.1,
        metavar="RAD_S",
        help="leave out rows of joints slower than this (sticking: friction unmodelled there); 0 keeps every sample (default 0.1 rad/s)",
    )
    p.add_argument("--seed", type=int, default=0, help="--simulate: seed of the excitation design and the simulated runs")
    p.add_argument("--no-sweeps", action="store_true", help="--simulate: skip the friction sweeps")
    p = sub.add_parser("teleop", help="closed-loop teleoperation simulation: position-position vs model-based force-position, against ground truth")
    p.add_argument("--config", "-c", type=Path, default=None, help="the slave's config (default: the embedded configs/grips6.yaml)")
    p.add_argument(
        "--duration", type=float, default=10.0, metavar="S", help="simulated seconds per scheme (default 10; the operator's script is stretched by S/10)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (and of the perturbed model)")
    _plant_option(p)
    p.add_argument("--estimator", default=None, help="FP's estimator (momentum, direct, luenberger, sliding; default: the config's)")
    p.add_argument(
        "--model",
        default="config",
        choices=["config", "exact", "perturbed"],
        help="the estimator's model: as the gateway builds it from the config, or `bench accuracy`'s exact / perturbed (default config)",
    )
    p.add_argument("--no-tare", action="store_true", help="FP: do not zero the estimate at rest before moving")
    p.add_argument(
        "--rendered-stiffness",
        type=float,
        default=500.0,
        metavar="N_PER_M",
        help="the slave's controller stiffness as felt at the master (sets the force scale and PP's K; default 500)",
    )
    p.add_argument("--pp-damping", type=float, default=10.0, metavar="N_S_PER_M", help="PP's master damping B (default 10)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the metrics as JSON")
    p.add_argument(
        "--plot", type=Path, default=None, metavar="PNG", help="write the talk's plot: reaction torque on joint 2 in PP and FP vs the environmental torque"
    )
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one config value (VALUE is YAML; repeatable)")
    p = sub.add_parser("init", help="write a first config, DBC and simulator block for a serial arm from its URDF")
    p.add_argument("--urdf", type=Path, required=True, help="the arm's URDF")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="where to write <name>.yaml and <name>.dbc")
    p.add_argument(
        "--actuators", choices=["electric", "hydraulic"], default="electric", help="drive currents (electric) or chamber pressures (hydraulic rotary vanes)"
    )
    p.add_argument(
        "--tip", default=None, metavar="FRAME", help="URDF link or joint where the wrench is estimated (default: the end of the longest revolute chain)"
    )
    p.add_argument("--name", default=None, help="installation name (default: the URDF's robot name)")
    p.add_argument("--payload-kg", type=float, default=None, help="the arm's rated payload (default: a fifth of what it holds at the hover pose)")
    p.add_argument("--port", type=int, default=7447, help="the gateway's Zenoh listen port on 127.0.0.1")
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    p = sub.add_parser("check-config", help="validate a config file and exit")
    p.add_argument("file", type=Path, nargs="?", default=None, help="the config (default: the embedded default, configs/grips6.yaml)")
    p.add_argument("--config", "-c", type=Path, default=None, dest="config_option", help="the config, as the other commands take it (instead of FILE)")
    return ap


def _load(args: argparse.Namespace) -> Any:
    overrides = _overrides(args)
    if args.cmd == "run" and args.zenoh_config is not None:  # the daemon's file; a command-line path, relative to the working directory
        overrides["gateway.zenoh.config_file"] = str(args.zenoh_config.expanduser().resolve())
    return load_config(args.config or default_config_path(), overrides)


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    overrides: dict[str, Any] = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(key or item, "--set needs KEY=VALUE")
        overrides[key] = yaml_value(value, key)
    if getattr(args, "plant", None) is not None:
        overrides["simulator.plant"] = args.plant
    return overrides


def _install_stop(stop: Callable[[], None]) -> None:
    def handler(signum: int, frame: Any) -> None:
        stop()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def _endpoints(args: argparse.Namespace, cfg: Any) -> tuple[list[str], list[str]]:
    z = cfg.gateway.zenoh
    listen = args.listen if args.listen is not None else list(z.listen)
    connect = args.connect if args.connect is not None else list(z.connect)
    return listen, connect


def _client_endpoints(args: argparse.Namespace, cfg: Any) -> list[str]:
    """A client connects to what the gateway listens on unless told otherwise."""
    if args.connect:
        return list(args.connect)
    z = cfg.gateway.zenoh
    return list(args.listen or z.listen) + list(z.connect)


def _check_rate_hz(rate_hz: float) -> None:
    """A dashboard's ``--rate-hz`` (Hz): >= 0 (0 = every sample), else a ConfigError naming it (exit 2)."""
    if not rate_hz >= 0.0:  # NaN too
        raise ConfigError("--rate-hz", f"must be >= 0 (0 = every sample), got {rate_hz}")


def _excitation(args: argparse.Namespace, cfg: Any) -> Any:
    if getattr(args, "excite", None) is None:
        return None
    from proprio.identification.simulate import excitation_for

    return excitation_for(cfg, Path(args.excite) if args.excite else None)


def cmd_run(args: argparse.Namespace) -> int:
    import zenoh

    from proprio.core.plausibility import check_plausibility
    from proprio.core.zenoh_io import zenoh_error_text
    from proprio.gateway.daemon import Gateway

    cfg = _load(args)
    for w in check_plausibility(cfg):  # as check-config: a factor of 10 off is a ConfigError (exit 2), a factor of 3 logged once
        logging.getLogger("proprio.cli").warning("config: %s", w)
    listen, connect = _endpoints(args, cfg)
    excite = _excitation(args, cfg)
    gw = Gateway(
        cfg,
        listen=listen,
        connect=connect,
        embed_sim=False if args.no_sim else None,
        estimator_in_process=False if args.estimator_process else None,
        record_dir=args.record,
        excite=excite,
        reload_config=lambda: _load(args),
    )
    _install_stop(gw.request_stop)
    signal.signal(signal.SIGHUP, lambda signum, frame: gw.request_reload())  # live: estimator.* (docs/deployment.md)
    try:
        gw.start()
    except ConfigError:  # e.g. Zenoh cannot listen on an endpoint given (exit 2, as main prints it)
        gw.close()
        raise
    except (OSError, zenoh.ZError) as e:  # e.g. the recording directory cannot be written; Zenoh cannot read a certificate
        gw.close()
        print(f"proprio: cannot start: {zenoh_error_text(e) if isinstance(e, zenoh.ZError) else e}", file=sys.stderr)
        return 1
    sim = "embedded simulator" if gw.embed_sim else "no simulator"
    est = "in-process estimator" if gw.in_process else "estimator in `proprio estimate`"
    print(
        f"proprio: {cfg.robot.name} at {cfg.gateway.rate_hz:g} Hz on {cfg.can.interface}:{cfg.can.channel} ({sim}, {est}); Zenoh listen {listen} connect {connect}; Ctrl-C to stop",
        flush=True,
    )
    if gw.recorder is not None:
        print(f"proprio: recording to {gw.recorder.current_file}", flush=True)
    try:
        gw.run()
    finally:
        gw.close()
    if gw.recorder is not None:
        r = gw.recorder.stats()
        print(
            f"proprio: recorded {r['written']} messages in {r['files']} file(s), {r['dropped']} dropped{', error: ' + r['error'] if r['error'] else ''}: {gw.recorder.current_file}",
            flush=True,
        )
    print("proprio: stopped", flush=True)
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    from proprio.core.zenoh_io import Keys, open_session, realtime_publisher
    from proprio.drivers.bus import open_bus
    from proprio.simulator.runner import SimRunner

    if args.wait_for_gateway is not None and not args.wait_for_gateway > 0.0:
        raise ConfigError("--wait-for-gateway", f"must be > 0 s, got {args.wait_for_gateway}")
    cfg = _load(args)
    if cfg.can.interface == "virtual":
        print(
            "proprio sim: note: the 'virtual' interface is in-process only; a gateway in another process will not see these frames (use socketcan/vcan)",
            file=sys.stderr,
        )
    listen, connect = (args.listen or []), (args.connect or list(cfg.gateway.zenoh.listen))
    session = open_session(cfg.gateway.zenoh.mode, listen, connect, args.zenoh_config)  # a peer: plays even before the gateway is up
    bus = open_bus(cfg.can.interface, cfg.can.channel, cfg.can.bitrate)
    runner = SimRunner(cfg, bus, realtime_publisher(session, Keys(cfg.gateway.zenoh.key_prefix).sub(cfg.simulator.truth_key), express=False))
    excite = _excitation(args, cfg)
    if excite is not None:
        runner.arm.excite(excite)
        print(f"proprio sim: playing an excitation trajectory ({excite.period_s:g} s period, wall removed)", flush=True)
    _install_stop(runner.loop.stop)
    print(
        f"proprio sim: {cfg.robot.name} on {cfg.can.interface}:{cfg.can.channel} at {cfg.simulator.frame_rate_hz:g} frames/s per joint; Ctrl-C to stop",
        flush=True,
    )
    status_key = Keys(cfg.gateway.zenoh.key_prefix).status
    if args.wait_for_gateway is not None:
        print(f"proprio sim: no frame before a gateway's status on {status_key} says it cycles (at most {args.wait_for_gateway:g} s)", flush=True)
    try:
        waited = args.wait_for_gateway is None or _wait_for_gateway(session, status_key, args.wait_for_gateway, runner.loop.stop_event)
        if not waited and not runner.loop.stop_event.is_set():
            print(f"proprio sim: no gateway status on {status_key} within {args.wait_for_gateway:g} s (--wait-for-gateway)", file=sys.stderr)
            return 1
        if waited:
            runner.apply_realtime()
            runner.loop.run()
    finally:
        bus.shutdown()
        session.close()
    print(f"proprio sim: stopped after {runner.frames_sent} frames", flush=True)
    return 0


def _wait_for_gateway(session: Any, status_key: str, timeout_s: float, stop: threading.Event) -> bool:
    """Whether a gateway answered a query on ``status_key`` (its status is a queryable) saying
    it cycles within ``timeout_s`` (asked every 0.2 s; False at once when ``stop`` is set: a
    signal while waiting)."""
    deadline = time.monotonic() + timeout_s
    while not stop.is_set() and time.monotonic() < deadline:
        for reply in session.get(status_key, timeout=1.0):
            try:
                if reply.ok is not None and json.loads(reply.ok.payload.to_bytes()).get("cycles", 0) > 0:
                    return True
            except (ValueError, AttributeError):  # not a status: keep asking
                pass
        stop.wait(0.2)
    return False


def cmd_estimate(args: argparse.Namespace) -> int:
    from proprio.gateway.estimate import EstimatorProcess

    cfg = _load(args)
    listen = args.listen or []
    connect = args.connect or list(cfg.gateway.zenoh.listen)
    proc = EstimatorProcess(cfg, listen, connect, args.zenoh_config)
    _install_stop(proc.stop_event.set)
    proc.start()
    print(f"proprio estimate: {cfg.estimator.kind} on {proc.keys.joint_state} → {proc.keys.wrench}; Ctrl-C to stop", flush=True)
    try:
        proc.run()
    finally:
        proc.close()
    return 0


def cmd_watch(args: argparse.Namespace) -> int:
    from proprio.gateway.watch import watch

    _check_rate_hz(args.rate_hz)
    cfg = _load(args)
    return watch(
        _client_endpoints(args, cfg), cfg.gateway.zenoh.key_prefix, once=args.once, timeout_s=args.timeout, zenoh_config=args.zenoh_config, rate_hz=args.rate_hz
    )


def cmd_tare(args: argparse.Namespace) -> int:
    from proprio.core.client import GatewayClient
    from proprio.core.zenoh_io import NotReachable

    cfg = _load(args)
    endpoints = _client_endpoints(args, cfg)
    try:
        with GatewayClient(endpoints, cfg.gateway.zenoh.key_prefix, connect_timeout_s=args.timeout, zenoh_config=args.zenoh_config) as c:
            reply = c.tare(clear=args.clear, timeout_s=args.timeout)
    except NotReachable as e:
        print(f"proprio tare: {e}", file=sys.stderr)
        return 1
    if reply is None:
        print(
            f"proprio tare: no gateway answered on {cfg.gateway.zenoh.key_prefix}/tare (the gateway declares it only with gateway.zenoh.allow_tare: true, which needs authentication: connect with --zenoh-config and credentials its access control allows)",
            file=sys.stderr,
        )
        return 1
    print(json.dumps(reply))
    return 0 if reply.get("ok") else 1


def cmd_bench(args: argparse.Namespace) -> int:
    if args.bench == "perf":
        from proprio.bench import perf

        return perf.main(args.quick, args.json, lambda line: print(line, flush=True))
    from proprio.bench import accuracy

    est = tuple(args.estimators.split(",")) if args.estimators else accuracy.ESTIMATORS
    unknown = [e for e in est if e not in accuracy.ESTIMATORS]
    if unknown:
        raise ConfigError("--estimators", f"unknown estimator(s) {unknown} (known: {list(accuracy.ESTIMATORS)})")
    conds = tuple(args.conditions.split(",")) if args.conditions else accuracy.DEFAULT_CONDITIONS
    unknown = [c for c in conds if c not in accuracy.CONDITIONS]
    if unknown or not conds:
        raise ConfigError("--conditions", f"unknown condition(s) {unknown} (known: {list(accuracy.CONDITIONS)})")
    if args.seeds < 1:
        raise ConfigError("--seeds", f"expected at least 1 seed, got {args.seeds}")
    if args.scenarios not in accuracy.SCENARIO_SETS:
        raise ConfigError("--scenarios", f"unknown scenario set {args.scenarios!r} (known: {list(accuracy.SCENARIO_SETS)})")
    config = args.config or default_config_path()
    if args.robot:
        config = default_config_path().parent / f"{args.robot}.yaml"
        if not config.is_file():
            known = sorted(p.stem for p in default_config_path().parent.glob("*.yaml"))
            raise ConfigError("--robot", f"unknown reference robot {args.robot!r} (known: {known})")
    return accuracy.main(config, args.seed, args.quick, args.json, args.plots, est, _overrides(args), conds, args.seeds, args.scenarios)


def cmd_foxglove(args: argparse.Namespace) -> int:

    from proprio.gateway.foxglove_bridge import run_bridge

    cfg = _load(args)
    stop = threading.Event()
    _install_stop(stop.set)
    say = lambda line: print(f"proprio foxglove: {line}", flush=True)  # noqa: E731
    _check_rate_hz(args.rate_hz)
    return run_bridge(
        _client_endpoints(args, cfg),
        cfg.gateway.zenoh.key_prefix,
        list(cfg.joint_names),
        args.host,
        args.port,
        stop,
        say,
        args.timeout,
        args.zenoh_config,
        args.rate_hz,
    )


def cmd_plot(args: argparse.Namespace) -> int:
    from proprio.recording.plot import main_plot

    return main_plot(args.files, args.out, lambda line: print(f"proprio plot: {line}", flush=True))


def cmd_record(args: argparse.Namespace) -> int:

    from proprio.core.config import to_plain
    from proprio.recording.record import record_command

    cfg = _load(args)
    stop = threading.Event()
    _install_stop(stop.set)
    directory = args.out or cfg.recording.directory or "recordings"
    say = lambda line: print(f"proprio record: {line}", flush=True)  # noqa: E731
    return record_command(
        _client_endpoints(args, cfg),
        cfg.gateway.zenoh.key_prefix,
        directory,
        cfg.recording,
        to_plain(cfg),
        args.duration,
        stop,
        say,
        args.timeout,
        args.zenoh_config,
    )


def cmd_replay(args: argparse.Namespace) -> int:

    from proprio.recording.replay import ReplayOptions, expand_sources, is_can_log, recorded_config, replay_command

    files = expand_sources(args.files)
    overrides = _overrides(args)
    if args.estimator:
        overrides["estimator.kind"] = args.estimator
    if args.config is not None:
        cfg = load_config(args.config, overrides)
    elif is_can_log(files[0]):
        cfg = load_config(default_config_path(), overrides)
    else:
        cfg = recorded_config(files, overrides)
    if args.speed <= 0.0:
        raise ConfigError("--speed", f"expected a positive multiple of real time, got {args.speed} (use --fast for as fast as possible)")
    listen = args.listen if args.listen is not None else list(cfg.gateway.zenoh.listen)
    opts = ReplayOptions(
        speed=0.0 if args.fast else args.speed,
        out=args.out,
        publish=not args.no_publish,
        listen=listen,
        connect=list(args.connect or cfg.gateway.zenoh.connect),
        verify=args.verify,
        zenoh_config=args.zenoh_config,
    )
    stop = threading.Event()
    _install_stop(stop.set)
    same = args.config is None and not overrides
    return replay_command(files, cfg, opts, same, stop.is_set, lambda line: print(f"proprio replay: {line}", flush=True))


def cmd_identify(args: argparse.Namespace) -> int:
    from proprio.identification.run import identify_recorded, identify_simulated

    cfg = load_config(args.config or default_config_path(), _overrides(args))
    say = lambda line: print(f"proprio identify: {line}", flush=True)  # noqa: E731
    try:
        if args.min_speed < 0.0:
            raise ConfigError("--min-speed", f"expected a speed >= 0 rad/s, got {args.min_speed}")
        if args.simulate:
            if args.accel <= 0.0:
                raise ConfigError("--accel", f"expected a positive acceleration limit, got {args.accel}")
            identify_simulated(cfg, args.out, args.periods, args.harmonics, args.f0, args.seed, not args.no_sweeps, say, args.accel, args.min_speed)
        else:
            identify_recorded(cfg, args.data, args.validate, args.out, say, args.sweeps, args.min_speed)
    except (ValueError, OSError) as e:
        print(f"proprio identify: {e}", file=sys.stderr)
        return 1
    return 0


def cmd_teleop(args: argparse.Namespace) -> int:
    from proprio.bench.accuracy import ESTIMATORS
    from proprio.teleop.loop import TeleopOptions
    from proprio.teleop.report import main as teleop_main

    if args.estimator is not None and args.estimator not in ESTIMATORS:
        raise ConfigError("--estimator", f"unknown estimator {args.estimator!r} (known: {list(ESTIMATORS)})")
    if not args.duration > 0.0:
        raise ConfigError("--duration", f"expected a positive number of seconds, got {args.duration}")
    if not (args.rendered_stiffness > 0.0 and args.pp_damping >= 0.0):
        raise ConfigError("--rendered-stiffness", "expected a positive stiffness and a non-negative --pp-damping")
    opts = TeleopOptions(
        rendered_stiffness_n_per_m=args.rendered_stiffness,
        pp_damping_n_s_per_m=args.pp_damping,
        estimator=args.estimator,
        model=args.model,
        tare=not args.no_tare,
        time_scale=args.duration / 10.0,
    )
    try:
        return teleop_main(args.config or default_config_path(), args.duration, args.seed, opts, args.json, args.plot, _overrides(args))
    except ValueError as e:
        print(f"proprio teleop: {e}", file=sys.stderr)
        return 1


def cmd_check_config(args: argparse.Namespace) -> int:
    if args.file is not None and args.config_option is not None and args.file != args.config_option:
        raise ConfigError("--config", f"give the config once: FILE {args.file} or --config {args.config_option}")
    args.file = args.file or args.config_option or default_config_path()
    cfg = load_config(args.file)
    from proprio.core.build import build_ingest, build_robot
    from proprio.core.plausibility import check_plausibility

    robot = build_robot(cfg)
    build_ingest(cfg)
    if cfg.gateway.ros2.enabled:
        from proprio.core.ros2 import ros2_names

        ros2_names(cfg)
    for w in check_plausibility(cfg, robot):  # a factor of 10 off raised a ConfigError (exit 2)
        print(f"warning: {w}", file=sys.stderr)
    print(
        f"ok: {args.file}: robot {cfg.robot.name}, {len(cfg.joints)} joints, {cfg.can.interface}:{cfg.can.channel}, estimator {cfg.estimator.kind} at {cfg.gateway.rate_hz:g} Hz"
    )
    return 0


def cmd_init(args: argparse.Namespace) -> int:
    from proprio.bringup.scaffold import init_robot

    r = init_robot(args.urdf, args.out, args.actuators, args.tip, args.name, args.payload_kg, args.port, args.force)
    print(f"wrote {r['config']} and {r['dbc']}: {len(r['joints'])} joints to {r['tip']!r}" + (f", locked {', '.join(r['locked'])}" if r["locked"] else ""))
    print(
        f"  start pose: tool down at {[round(x, 3) for x in r['hover_m']]} m; the arm pushes down up to {r['push_capacity_n']:.0f} N there; controller {r['stiffness_n_per_m']:g} N/m; payload {r['payload_kg']:g} kg"
    )
    print(f"  next: replace every VENDOR value, then `proprio check-config {r['config']}` and `proprio bench accuracy --config {r['config']} --quick`")
    return 0


COMMANDS = {
    "identify": cmd_identify,
    "foxglove": cmd_foxglove,
    "plot": cmd_plot,
    "record": cmd_record,
    "replay": cmd_replay,
    "tare": cmd_tare,
    "bench": cmd_bench,
    "run": cmd_run,
    "sim": cmd_sim,
    "estimate": cmd_estimate,
    "watch": cmd_watch,
    "teleop": cmd_teleop,
    "check-config": cmd_check_config,
    "init": cmd_init,
}


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    logging.basicConfig(level=getattr(args, "log_level", "WARNING"), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        for option in ("listen", "connect"):
            for endpoint in getattr(args, option, None) or ():
                check_endpoint(endpoint, f"--{option}", any_port=option == "listen")
        return COMMANDS[args.cmd](args)
    except ConfigError as e:
        print(f"proprio: {e}", file=sys.stderr)
        return EXIT_CONFIG
    except ModelError as e:
        print(f"proprio: config error at 'robot.urdf': {e}", file=sys.stderr)
        return EXIT_CONFIG
    except DataError as e:
        print(f"proprio: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
