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

Exit codes: 0 ok, 1 runtime failure, 2 configuration error (one line naming the key).
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from pathlib import Path
from typing import Any, Callable


from gateway.config import default_config_path, load_config, yaml_value
from gateway.errors import ConfigError, ModelError

EXIT_CONFIG = 2
ZENOH_CONFIG_HELP = (
    "Zenoh config file (JSON5) of this command's session: TLS, credentials (transport/auth/usrpwd user and password). "
    "`run`: replaces gateway.zenoh.config_file; every other command: its own file (a tool's own credentials; default none). "
    "Mode, scouting and endpoints are proprio's, applied on top"
)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", "-c", type=Path, default=None, help="installation config YAML (default: the embedded configs/grips6.yaml)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT", help="Zenoh listen endpoint, e.g. tcp/127.0.0.1:7447 (repeatable; replaces the config's)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", help="Zenoh connect endpoint (repeatable; replaces the config's)")
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE", help=ZENOH_CONFIG_HELP)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one config value, e.g. gateway.rate_hz=2000 (VALUE is YAML; repeatable)")
    p.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="proprio", description="Proprioceptive force-estimation gateway: CAN → estimator → Zenoh")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("run", help="run the gateway daemon")
    _common(p)
    p.add_argument("--no-sim", action="store_true", help="do not embed the simulator (read a real or separately simulated bus)")
    p.add_argument("--estimator-process", action="store_true", help="publish joint state only; the estimator runs in `proprio estimate`")
    p.add_argument("--record", metavar="DIR", default=None, help="record the session (CAN frames, joint state, torques, wrench, status) as MCAP into DIR")
    p.add_argument("--excite", nargs="?", const="", default=None, metavar="FILE", help="the embedded simulator plays an identification excitation (FILE: excitation.json from `proprio identify`; default: a new design), wall removed")
    p = sub.add_parser("sim", help="run the simulated arm alone on the configured bus")
    _common(p)
    p.add_argument("--excite", nargs="?", const="", default=None, metavar="FILE", help="play an identification excitation (FILE: excitation.json from `proprio identify`; default: a new design), wall removed")
    p = sub.add_parser("estimate", help="run the estimator stage alone, fed from Zenoh joint state")
    _common(p)
    p = sub.add_parser("watch", help="live view of the tip wrench, validity, rates and counters")
    _common(p)
    p.add_argument("--once", action="store_true", help="print one snapshot and exit")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for data with --once")
    p = sub.add_parser("tare", help="zero the estimated wrench at the current pose (as with a force sensor)")
    _common(p)
    p.add_argument("--clear", action="store_true", help="remove the tare offset instead")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the gateway")
    p = sub.add_parser("bench", help="benchmarks that print their figures and write JSON")
    bsub = p.add_subparsers(dest="bench", required=True)
    b = bsub.add_parser("accuracy", help="every estimator on the same simulated runs, against ground truth")
    rb = b.add_mutually_exclusive_group()
    rb.add_argument("--config", "-c", type=Path, default=None, help="config of the robot to benchmark (default: the embedded one)")
    rb.add_argument("--robot", default=None, help="a reference robot by name: grips6 (hydraulic, serial; the default) or pallet4 (electric parallelogram palletizer)")
    b.add_argument("--seed", type=int, default=0, help="seed of the sensor noise and the model perturbation")
    b.add_argument("--quick", action="store_true", help="shorter holds, for CI (under a minute)")
    b.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the results as JSON")
    b.add_argument("--plots", type=Path, default=None, metavar="DIR", help="write PNG plots of estimated vs true force per scenario")
    b.add_argument("--estimators", default=None, help="comma-separated subset (default: all)")
    b.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one config value (VALUE is YAML; repeatable)")
    b = bsub.add_parser("perf", help="latency, jitter, ingest, control rate and memory, each against a baseline measured in the same run")
    b.add_argument("--quick", action="store_true", help="short phases, for CI (~1.5 min; figures noisier)")
    b.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the results as JSON")
    p = sub.add_parser("foxglove", help="live Foxglove WebSocket bridge of the gateway's Zenoh topics (same schemas as recordings)")
    _common(p)
    p.add_argument("--host", default="127.0.0.1", help="address the WebSocket server binds (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765; 0 = any free port)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the gateway")
    p = sub.add_parser("plot", help="PNG plots of wrench and joint torques vs time from a recording")
    p.add_argument("files", nargs="+", type=Path, metavar="FILE", help="MCAP file(s) or a directory of rotated files")
    p.add_argument("--out", type=Path, default=Path("."), metavar="DIR", help="directory for the PNGs (default: .)")
    p = sub.add_parser("record", help="record a running gateway's Zenoh topics to MCAP (a separate subscriber process)")
    _common(p)
    p.add_argument("--out", metavar="DIR", default=None, help="directory for the files (default: recording.directory, else ./recordings)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the gateway")
    p = sub.add_parser("replay", help="feed a recording (MCAP or python-can log) through the drivers and estimator again")
    p.add_argument("files", nargs="+", type=Path, metavar="FILE", help="MCAP file(s) or a directory of rotated files from `proprio run --record`, or one python-can log (.log/.blf/.asc/...)")
    p.add_argument("--config", "-c", type=Path, default=None, help="re-estimate with this config (default: the one stored in the recording; for a python-can log: the embedded default)")
    p.add_argument("--estimator", default=None, help="re-estimate with this estimator (momentum, direct, luenberger, sliding)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one config value (VALUE is YAML; repeatable)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, help="pace as a multiple of real time (default 1)")
    pace.add_argument("--fast", action="store_true", help="as fast as possible")
    p.add_argument("--out", type=Path, default=None, metavar="FILE.mcap", help="write the replayed session (frames, joint state, torques, wrench) to a new MCAP")
    p.add_argument("--no-publish", action="store_true", help="do not publish on Zenoh")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT", help="Zenoh listen endpoint (default: the config's)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", help="Zenoh connect endpoint")
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE", help=ZENOH_CONFIG_HELP)
    p.add_argument("--verify", action="store_true", help="exit 1 unless the wrench equals the recorded one bit for bit (same config only)")
    p.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p = sub.add_parser("identify", help="identify the arm's dynamic parameters (excitation, base parameters, weighted LS, validation)")
    p.add_argument("--config", "-c", type=Path, default=None, help="the arm's config (default: the embedded one)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one config value (VALUE is YAML; repeatable)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--simulate", action="store_true", help="design an excitation, play it on the offline simulator, compare with its truth")
    src.add_argument("--data", nargs="+", type=Path, metavar="FILE", help="recorded data: MCAP (or a directory of it), a python-can log, or CSV")
    p.add_argument("--validate", nargs="+", type=Path, default=[], metavar="FILE", help="held-out data for validation (default: the last quarter of --data)")
    p.add_argument("--sweeps", nargs="+", type=Path, default=[], metavar="FILE", help="recorded constant-velocity friction sweeps (one joint at a time; detected in the data)")
    p.add_argument("--out", type=Path, default=Path("identification"), metavar="DIR", help="where parameters.yaml and the report go (default: ./identification)")
    p.add_argument("--periods", type=float, default=3.0, help="--simulate: excitation periods to play")
    p.add_argument("--harmonics", type=int, default=5, help="--simulate: Fourier harmonics per joint")
    p.add_argument("--f0", type=float, default=0.1, help="--simulate: base frequency (Hz)")
    p.add_argument("--accel", type=float, default=2.0, help="--simulate: joint acceleration limit of the excitation (rad/s²)")
    p.add_argument("--min-speed", type=float, default=0.1, metavar="RAD_S", help="leave out rows of joints slower than this (sticking: friction unmodelled there); 0 keeps every sample (default 0.1 rad/s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-sweeps", action="store_true", help="--simulate: skip the friction sweeps")
    p = sub.add_parser("teleop", help="closed-loop teleoperation simulation: position-position vs model-based force-position, against ground truth")
    p.add_argument("--config", "-c", type=Path, default=None, help="the slave's config (default: the embedded configs/grips6.yaml)")
    p.add_argument("--duration", type=float, default=10.0, metavar="S", help="simulated seconds per scheme (default 10; the operator's script is stretched by S/10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (and of the perturbed model)")
    p.add_argument("--estimator", default=None, help="FP's estimator (momentum, direct, luenberger, sliding; default: the config's)")
    p.add_argument("--model", default="config", choices=["config", "exact", "perturbed"], help="the estimator's model: as the gateway builds it from the config, or `bench accuracy`'s exact / perturbed (default config)")
    p.add_argument("--no-tare", action="store_true", help="FP: do not zero the estimate at rest before moving")
    p.add_argument("--rendered-stiffness", type=float, default=500.0, metavar="N_PER_M", help="the slave's controller stiffness as felt at the master (sets the force scale and PP's K; default 500)")
    p.add_argument("--pp-damping", type=float, default=10.0, metavar="N_S_PER_M", help="PP's master damping B (default 10)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the metrics as JSON")
    p.add_argument("--plot", type=Path, default=None, metavar="PNG", help="write the talk's plot: reaction torque on joint 2 in PP and FP vs the environmental torque")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one config value (VALUE is YAML; repeatable)")
    p = sub.add_parser("check-config", help="validate a config file and exit")
    p.add_argument("file", type=Path)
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


def _excitation(args: argparse.Namespace, cfg: Any) -> Any:
    if getattr(args, "excite", None) is None:
        return None
    from identification.simulate import excitation_for

    return excitation_for(cfg, Path(args.excite) if args.excite else None)


def cmd_run(args: argparse.Namespace) -> int:
    import zenoh

    from gateway.daemon import Gateway

    cfg = _load(args)
    listen, connect = _endpoints(args, cfg)
    excite = _excitation(args, cfg)
    gw = Gateway(cfg, listen=listen, connect=connect, embed_sim=False if args.no_sim else None, estimator_in_process=False if args.estimator_process else None, record_dir=args.record, excite=excite, reload_config=lambda: _load(args))
    _install_stop(gw.request_stop)
    signal.signal(signal.SIGHUP, lambda signum, frame: gw.request_reload())  # live: estimator.* (README)
    try:
        gw.start()
    except (OSError, zenoh.ZError) as e:  # e.g. the recording directory cannot be written; Zenoh cannot listen or read a certificate
        gw.close()
        print(f"proprio: cannot start: {e}", file=sys.stderr)
        return 1
    sim = "embedded simulator" if gw.embed_sim else "no simulator"
    est = "in-process estimator" if gw.in_process else "estimator in `proprio estimate`"
    print(f"proprio: {cfg.robot.name} at {cfg.gateway.rate_hz:g} Hz on {cfg.can.interface}:{cfg.can.channel} ({sim}, {est}); Zenoh listen {listen} connect {connect}; Ctrl-C to stop", flush=True)
    if gw.recorder is not None:
        print(f"proprio: recording to {gw.recorder.current_file}", flush=True)
    try:
        gw.run()
    finally:
        gw.close()
    if gw.recorder is not None:
        r = gw.recorder.stats()
        print(f"proprio: recorded {r['written']} messages in {r['files']} file(s), {r['dropped']} dropped{', error: ' + r['error'] if r['error'] else ''}: {gw.recorder.current_file}", flush=True)
    print("proprio: stopped", flush=True)
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    from drivers.bus import open_bus
    from gateway.zenoh_io import Keys, open_session, realtime_publisher
    from simulator.runner import SimRunner

    cfg = _load(args)
    if cfg.can.interface == "virtual":
        print("proprio sim: note: the 'virtual' interface is in-process only; a gateway in another process will not see these frames (use socketcan/vcan)", file=sys.stderr)
    listen, connect = (args.listen or []), (args.connect or list(cfg.gateway.zenoh.listen))
    session = open_session(cfg.gateway.zenoh.mode, listen, connect, args.zenoh_config)  # a peer: plays even before the gateway is up
    bus = open_bus(cfg.can.interface, cfg.can.channel, cfg.can.bitrate)
    runner = SimRunner(cfg, bus, realtime_publisher(session, Keys(cfg.gateway.zenoh.key_prefix).sub(cfg.simulator.truth_key), express=False))
    excite = _excitation(args, cfg)
    if excite is not None:
        from identification.simulate import excite as play_excitation

        play_excitation(runner.arm, excite)
        print(f"proprio sim: playing an excitation trajectory ({excite.period_s:g} s period, wall removed)", flush=True)
    _install_stop(runner.loop.stop)
    print(f"proprio sim: {cfg.robot.name} on {cfg.can.interface}:{cfg.can.channel} at {cfg.simulator.frame_rate_hz:g} frames/s per joint; Ctrl-C to stop", flush=True)
    runner.apply_realtime()
    try:
        runner.loop.run()
    finally:
        bus.shutdown()
        session.close()
    print(f"proprio sim: stopped after {runner.frames_sent} frames", flush=True)
    return 0


def cmd_estimate(args: argparse.Namespace) -> int:
    from gateway.estimate import EstimatorProcess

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
    from gateway.watch import watch

    cfg = _load(args)
    return watch(_client_endpoints(args, cfg), cfg.gateway.zenoh.key_prefix, once=args.once, timeout_s=args.timeout, zenoh_config=args.zenoh_config)


def cmd_tare(args: argparse.Namespace) -> int:
    from gateway.client import GatewayClient
    from gateway.zenoh_io import NotReachable

    cfg = _load(args)
    endpoints = _client_endpoints(args, cfg)
    try:
        with GatewayClient(endpoints, cfg.gateway.zenoh.key_prefix, connect_timeout_s=args.timeout, zenoh_config=args.zenoh_config) as c:
            reply = c.tare(clear=args.clear, timeout_s=args.timeout)
    except NotReachable as e:
        print(f"proprio tare: {e}", file=sys.stderr)
        return 1
    if reply is None:
        print(f"proprio tare: no gateway answered on {cfg.gateway.zenoh.key_prefix}/tare (the gateway declares it only with gateway.zenoh.allow_tare: true, which needs authentication: connect with --zenoh-config and credentials its access control allows)", file=sys.stderr)
        return 1
    print(json.dumps(reply))
    return 0 if reply.get("ok") else 1


def cmd_bench(args: argparse.Namespace) -> int:
    if args.bench == "perf":
        from bench import perf

        return perf.main(args.quick, args.json, lambda line: print(line, flush=True))
    from bench import accuracy

    est = tuple(args.estimators.split(",")) if args.estimators else accuracy.ESTIMATORS
    unknown = [e for e in est if e not in accuracy.ESTIMATORS]
    if unknown:
        raise ConfigError("--estimators", f"unknown estimator(s) {unknown} (known: {list(accuracy.ESTIMATORS)})")
    config = args.config or default_config_path()
    if args.robot:
        config = default_config_path().parent / f"{args.robot}.yaml"
        if not config.is_file():
            known = sorted(p.stem for p in default_config_path().parent.glob("*.yaml"))
            raise ConfigError("--robot", f"unknown reference robot {args.robot!r} (known: {known})")
    return accuracy.main(config, args.seed, args.quick, args.json, args.plots, est, _overrides(args))


def cmd_foxglove(args: argparse.Namespace) -> int:
    import threading

    from gateway.foxglove_bridge import run_bridge

    cfg = _load(args)
    stop = threading.Event()
    _install_stop(stop.set)
    say = lambda line: print(f"proprio foxglove: {line}", flush=True)  # noqa: E731
    return run_bridge(_client_endpoints(args, cfg), cfg.gateway.zenoh.key_prefix, list(cfg.joint_names), args.host, args.port, stop, say, args.timeout, args.zenoh_config)


def cmd_plot(args: argparse.Namespace) -> int:
    from recording.plot import main_plot

    return main_plot(args.files, args.out, lambda line: print(f"proprio plot: {line}", flush=True))


def cmd_record(args: argparse.Namespace) -> int:
    import threading

    from gateway.config import to_plain
    from recording.record import record_command

    cfg = _load(args)
    stop = threading.Event()
    _install_stop(stop.set)
    directory = args.out or cfg.recording.directory or "recordings"
    say = lambda line: print(f"proprio record: {line}", flush=True)  # noqa: E731
    return record_command(_client_endpoints(args, cfg), cfg.gateway.zenoh.key_prefix, directory, cfg.recording, to_plain(cfg), args.duration, stop, say, args.timeout, args.zenoh_config)


def cmd_replay(args: argparse.Namespace) -> int:
    import threading

    from recording.replay import ReplayOptions, expand_sources, is_can_log, recorded_config, replay_command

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
    opts = ReplayOptions(speed=0.0 if args.fast else args.speed, out=args.out, publish=not args.no_publish, listen=listen, connect=list(args.connect or cfg.gateway.zenoh.connect), verify=args.verify, zenoh_config=args.zenoh_config)
    stop = threading.Event()
    _install_stop(stop.set)
    same = args.config is None and not overrides
    return replay_command(files, cfg, opts, same, stop.is_set, lambda line: print(f"proprio replay: {line}", flush=True))


def cmd_identify(args: argparse.Namespace) -> int:
    from identification.run import identify_recorded, identify_simulated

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
    from bench.accuracy import ESTIMATORS
    from teleop.loop import TeleopOptions
    from teleop.report import main as teleop_main

    if args.estimator is not None and args.estimator not in ESTIMATORS:
        raise ConfigError("--estimator", f"unknown estimator {args.estimator!r} (known: {list(ESTIMATORS)})")
    if not args.duration > 0.0:
        raise ConfigError("--duration", f"expected a positive number of seconds, got {args.duration}")
    if not (args.rendered_stiffness > 0.0 and args.pp_damping >= 0.0):
        raise ConfigError("--rendered-stiffness", "expected a positive stiffness and a non-negative --pp-damping")
    opts = TeleopOptions(rendered_stiffness_n_per_m=args.rendered_stiffness, pp_damping_n_s_per_m=args.pp_damping, estimator=args.estimator, model=args.model, tare=not args.no_tare, time_scale=args.duration / 10.0)
    try:
        return teleop_main(args.config or default_config_path(), args.duration, args.seed, opts, args.json, args.plot, _overrides(args))
    except ValueError as e:
        print(f"proprio teleop: {e}", file=sys.stderr)
        return 1


def cmd_check_config(args: argparse.Namespace) -> int:
    cfg = load_config(args.file)
    from gateway.build import build_ingest, build_robot

    build_robot(cfg)
    build_ingest(cfg)
    print(f"ok: {args.file}: robot {cfg.robot.name}, {len(cfg.joints)} joints, {cfg.can.interface}:{cfg.can.channel}, estimator {cfg.estimator.kind} at {cfg.gateway.rate_hz:g} Hz")
    return 0


COMMANDS = {"identify": cmd_identify, "foxglove": cmd_foxglove, "plot": cmd_plot, "record": cmd_record, "replay": cmd_replay, "tare": cmd_tare, "bench": cmd_bench, "run": cmd_run, "sim": cmd_sim, "estimate": cmd_estimate, "watch": cmd_watch, "teleop": cmd_teleop, "check-config": cmd_check_config}


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    logging.basicConfig(level=getattr(args, "log_level", "WARNING"), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return COMMANDS[args.cmd](args)
    except ConfigError as e:
        print(f"proprio: {e}", file=sys.stderr)
        return EXIT_CONFIG
    except ModelError as e:
        print(f"proprio: config error at 'robot.urdf': {e}", file=sys.stderr)
        return EXIT_CONFIG


if __name__ == "__main__":
    raise SystemExit(main())
