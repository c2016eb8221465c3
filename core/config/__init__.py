"""Load and validate an installation config, strictly and once, at start-up.

:func:`load_config` returns a frozen :class:`Config` or raises one
:class:`~gateway.errors.ConfigError` naming the key path.  Beyond types and
ranges it checks the cross references: URDF joints and tip frame, DBC messages
and signals, the sensors each actuator kind needs, the Zenoh endpoints, the
Zenoh config file and the authentication that ``gateway.zenoh.allow_tare`` and
``gateway.command.enabled`` need, the set point frames and the command limits.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from proprio.core.config.schema import (
    Config,
    ElectricActuator,
    JointConfig,
    LinearCylinderActuator,
    RotaryVaneActuator,
)
from proprio.core.config.typed import Loader, to_plain
from proprio.core.errors import ConfigError

__all__ = ["Config", "load_config", "parse_config", "to_plain", "default_config_path", "ConfigError", "network_write_key", "set_dotted", "reference_config_dir"]

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-]+):(\d{1,5})$")


class _Yaml12Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e5`` and ``2.0e5`` as floats (YAML 1.2 rule; PyYAML's 1.1 would give a string)."""


_Yaml12Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def read_yaml(path: Path) -> Any:
    """Parse a YAML file with YAML 1.2 float rules; a syntax error is a ConfigError."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError("", f"{path}: cannot read it ({getattr(e, 'strerror', None) or e})") from None
    try:
        return yaml.load(text, Loader=_Yaml12Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.MarkedYAMLError as e:  # where: the file's line and column, not PyYAML's "<unicode string>"
        mark = e.problem_mark or e.context_mark
        where = f"{path}, line {mark.line + 1}, column {mark.column + 1}" if mark is not None else str(path)
        what = "; ".join(x for x in (e.context, e.problem) if x)
        raise ConfigError("", f"{where}: not valid YAML: {what}") from None
    except Exception as e:  # PyYAML's constructors' own: ValueError for "2001-13-45", "!!int x", ...
        raise ConfigError("", f"{path}: not valid YAML: {e}") from None


def yaml_value(text: str, key: str) -> Any:
    """One value given on the command line (``--set KEY=VALUE``), parsed as the file is."""
    try:
        return yaml.load(text, Loader=_Yaml12Loader)  # noqa: S506 - a SafeLoader subclass
    except Exception as e:  # as in read_yaml
        raise ConfigError(key, f"--set value is not valid YAML: {e}") from None


def reference_config_dir() -> Path:
    """The folder of the shipped reference installations (package data ``proprio.configs``)."""
    import proprio.configs

    return Path(proprio.configs.__file__).resolve().parent


def default_config_path() -> Path:
    """The embedded default: the simulated GRIPS-style arm on the in-process virtual bus."""
    return reference_config_dir() / "grips6.yaml"


def load_config(path: str | Path, overrides: dict[str, Any] | None = None) -> Config:
    """Read ``path`` (YAML), apply dotted-key ``overrides``, validate, return the frozen config."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError("", f"{p} is a directory, not a config file (e.g. {p / 'grips6.yaml'})")
    if not p.is_file():
        raise ConfigError("", f"config file not found: {p}")
    data = read_yaml(p)
    if data is None:
        raise ConfigError("", f"{p} is empty: a config is a YAML mapping (robot, joints, can, ...)")
    if not isinstance(data, dict):
        raise ConfigError("", f"{p} must be a YAML mapping (robot, joints, can, ...), not a {type(data).__name__}")
    for k, v in (overrides or {}).items():
        set_dotted(data, k, v)
    return parse_config(data, p.resolve().parent, source=p.resolve())


def parse_config(data: Any, base_dir: Path, source: Path | None = None) -> Config:
    if not isinstance(data, dict):
        raise ConfigError("", "the config file must be a YAML mapping")
    cfg = Loader(base_dir).load(Config, data)
    object.__setattr__(cfg, "source", source)
    _cross_check(cfg)
    return cfg


def set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``a.b.c`` (mapping keys) or ``joints.1.friction`` (a list index) to ``value``."""
    node: Any = data
    parts = dotted.split(".")
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        where = ".".join(parts[: i + 1])
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ConfigError(where, f"expected a list index below {len(node)}")
            if last:
                node[int(part)] = value
                return
            node = node[int(part)]
        elif isinstance(node, dict):
            if last:
                node[part] = value
                return
            node = node.setdefault(part, {})
        else:
            raise ConfigError(".".join(parts[:i]), "an override can only set keys inside mappings or lists")


def urdf_joint_names(urdf: Path) -> tuple[list[str], set[str]]:
    """(movable joint names in the model's order, all link and joint names) of a URDF, without
    building a model; ConfigError at ``robot.urdf`` names a joint of a type the project cannot
    handle (``proprio.estimator.urdf``: continuous joints are unbounded revolute ones)."""
    joints, frames = _urdf_joints(urdf)
    return [j.name for j in joints if j.movable], frames


def model_joint_names(cfg: Config) -> list[str]:
    """The joints of the robot's (tree) model: the movable URDF joints less ``robot.locked_joints``."""
    return [n for n in urdf_joint_names(cfg.robot.urdf)[0] if n not in cfg.robot.locked_joints]


def _urdf_joints(urdf: Path) -> tuple[list[Any], set[str]]:
    from proprio.estimator.errors import ModelError
    from proprio.estimator.urdf import frame_names, parse_urdf, urdf_joints

    try:
        root = parse_urdf(urdf)
        return urdf_joints(root, urdf.name), frame_names(root)
    except ModelError as e:
        raise ConfigError("robot.urdf", str(e)) from None


def _check_locked(cfg: Config, joints: list[Any], names: list[str]) -> list[str]:
    """``robot.locked_joints`` against the URDF; returns the model's movable joints (the rest)."""
    movable = [j.name for j in joints if j.movable]
    by_name = {j.name: j for j in joints}
    locked = cfg.robot.locked_joints
    for ln, pos in locked.items():
        key = f"robot.locked_joints.{ln}"
        if ln not in movable:
            raise ConfigError(key, f"{ln!r} is not a movable joint of {cfg.robot.urdf.name} (it has {movable})")
        if ln in names:
            raise ConfigError(key, f"{ln!r} is also configured (joints[{names.index(ln)}]): a joint is either estimated (in joints) or locked, not both")
        cc = cfg.robot.closed_chain
        if cc is not None and ln in cc.tree:
            raise ConfigError(key, f"{ln!r} is also in robot.closed_chain.tree: a locked joint is not in the model (lock only joints outside the linkage)")
        j = by_name[ln]
        if j.lower is not None and j.upper is not None and j.lower <= j.upper and not j.lower <= pos <= j.upper:
            raise ConfigError(key, f"{pos:g} is outside the joint's URDF limits [{j.lower:g}, {j.upper:g}]")
    return [m for m in movable if m not in locked]


def check_endpoint(endpoint: str, key: str, any_port: bool = False) -> None:
    """:class:`ConfigError` naming ``key`` unless ``endpoint`` is explicit: ``tcp|udp|tls|quic``,
    a host and a port 1–65535 (e.g. ``tcp/127.0.0.1:7447``); ``any_port``: port 0 too (a
    listen endpoint on the command line: the system picks a free port)."""
    found = _ENDPOINT.match(endpoint) if isinstance(endpoint, str) else None
    if not found or not ((0 if any_port else 1) <= int(found.group(3)) < 65536):
        raise ConfigError(key, f"expected an explicit endpoint like 'tcp/127.0.0.1:7447', got {endpoint!r}")


def _cross_check(cfg: Config) -> None:
    sim_prio, gw_prio = cfg.simulator.realtime_priority, cfg.gateway.realtime_priority
    if sim_prio > 0 and sim_prio >= gw_prio:
        raise ConfigError(
            "simulator.realtime_priority",
            f"{sim_prio} must be below gateway.realtime_priority ({gw_prio}): a plant that preempts the daemon's cycle would make the daemon late",
        )
    ujoints, frames = _urdf_joints(cfg.robot.urdf)
    if cfg.robot.tip_frame not in frames:
        raise ConfigError("robot.tip_frame", f"frame {cfg.robot.tip_frame!r} is not a link or joint of {cfg.robot.urdf.name}")
    names = [j.name for j in cfg.joints]
    if not names:
        raise ConfigError("joints", "at least one joint is required")
    movable = _check_locked(cfg, ujoints, names)  # the movable URDF joints less the locked ones
    less_locked = ", less those in robot.locked_joints" if cfg.robot.locked_joints else ""
    for i, n in enumerate(names):
        if n not in movable:
            raise ConfigError(f"joints[{i}].name", f"{n!r} is not a movable joint of {cfg.robot.urdf.name} (it has {movable}{less_locked})")
        if names.index(n) != i:
            raise ConfigError(f"joints[{i}].name", f"joint {n!r} is listed twice")
    cc = cfg.robot.closed_chain
    if cc is None:
        if names != movable:
            raise ConfigError(
                "joints",
                f"must list every movable URDF joint in URDF order{less_locked}: {movable} (or lock a joint the site never moves in robot.locked_joints, or describe the closed chain in robot.closed_chain)",
            )
    else:  # the configured joints are the actuated ones, in any order (G maps them)
        for m in movable:
            if m not in cc.tree:
                raise ConfigError(f"robot.closed_chain.tree.{m}", f"every movable URDF joint{less_locked} needs its map onto the configured joints {names}")
        for t, terms in cc.tree.items():
            if t not in movable:
                raise ConfigError(f"robot.closed_chain.tree.{t}", f"not a movable joint of {cfg.robot.urdf.name}")
            for a in terms:
                if a not in names:
                    raise ConfigError(f"robot.closed_chain.tree.{t}.{a}", f"not a configured joint {names}")
        for n in names:
            if cc.tree.get(n) != {n: 1.0}:
                raise ConfigError(f"robot.closed_chain.tree.{n}", f"a configured joint maps to itself: {{{n}: 1}}")
        for i, (a, b) in enumerate(cc.loops):
            for f in (a, b):
                if f not in frames:
                    raise ConfigError(f"robot.closed_chain.loops[{i}]", f"frame {f!r} is not a link or joint of {cfg.robot.urdf.name}")

    if cfg.robot.parameters is not None:
        from proprio.core import params

        params.load(cfg.robot.parameters, names, movable)  # a bad parameter file stops start-up, naming the key
    db = _load_dbc(cfg.can.dbc)
    frame_names = [j.frame for j in cfg.joints]
    for i, j in enumerate(cfg.joints):
        _check_joint_signals(db, i, j)
        if frame_names.index(j.frame) != i:
            raise ConfigError(f"joints[{i}].frame", f"frame {j.frame!r} is already used by joints[{frame_names.index(j.frame)}]")

    import can  # python-can's own list of interface names

    if cfg.can.interface not in can.VALID_INTERFACES:
        raise ConfigError("can.interface", f"unknown python-can interface {cfg.can.interface!r} (one of {sorted(can.VALID_INTERFACES)})")

    z = cfg.gateway.zenoh
    for key, eps in (("gateway.zenoh.listen", z.listen), ("gateway.zenoh.connect", z.connect)):
        for i, ep in enumerate(eps):
            check_endpoint(ep, f"{key}[{i}]")
    if not z.listen and not z.connect:
        raise ConfigError("gateway.zenoh", "give at least one listen or connect endpoint (scouting is disabled)")
    pl = cfg.gateway.phase_lock
    if pl.enabled and not pl.margin_us < pl.wait_us < 1e6 / cfg.gateway.rate_hz:
        raise ConfigError(
            "gateway.phase_lock.wait_us",
            f"must be above margin_us ({pl.margin_us:g}) and below the period ({1e6 / cfg.gateway.rate_hz:g} µs), got {pl.wait_us:g}",
        )
    if not re.fullmatch(r"[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*", z.key_prefix):
        raise ConfigError("gateway.zenoh.key_prefix", f"expected a plain key like 'proprio/grips6', got {z.key_prefix!r}")
    write_key = network_write_key(cfg)
    if z.config_file is not None or write_key is not None:  # the Zenoh file is checked as the daemon will open it
        from proprio.core.zenoh_io import make_config

        make_config(z.mode, z.listen, z.connect, z.config_file, "gateway.zenoh.config_file", write_key)
    _check_setpoints(cfg, db)

    n_joints = len(cfg.joints)
    std = cfg.estimator.wrench.joint_torque_std_nm
    if std and (len(std) != n_joints or min(std) <= 0.0):
        raise ConfigError("estimator.wrench.joint_torque_std_nm", f"expected {n_joints} positive values (one per joint), got {list(std)}")
    ct = cfg.estimator.contact
    for key, values in (("joint_contact_nm", ct.joint_contact_nm), ("joint_collision_nm", ct.joint_collision_nm)):
        if values and (len(values) != n_joints or min(values) <= 0.0):
            raise ConfigError(f"estimator.contact.{key}", f"expected {n_joints} positive values (one per joint), got {list(values)}")
    for key, values in (("axis_contact", ct.axis_contact), ("axis_collision", ct.axis_collision)):
        if values and (len(values) != 6 or min(values) <= 0.0):
            raise ConfigError(f"estimator.contact.{key}", f"expected 6 positive values (fx fy fz in N, tx ty tz in N·m), got {list(values)}")
    for lo, hi in (("joint_contact_nm", "joint_collision_nm"), ("axis_contact", "axis_collision")):
        a_, b_ = getattr(ct, lo), getattr(ct, hi)
        if a_ and b_ and any(x >= y for x, y in zip(a_, b_)):
            raise ConfigError(f"estimator.contact.{hi}", f"each collision level must be above its contact level ({lo}: {list(a_)}), got {list(b_)}")
    if ct.collision_friction_factor <= ct.contact_friction_factor:
        raise ConfigError("estimator.contact.collision_friction_factor", f"must be above contact_friction_factor ({ct.contact_friction_factor:g})")
    o = cfg.estimator.direct
    if o.polyorder >= o.window:
        raise ConfigError("estimator.direct.polyorder", f"must be smaller than estimator.direct.window ({o.window})")
    vf = cfg.estimator.velocity_filter
    if vf.polyorder >= vf.window:
        raise ConfigError("estimator.velocity_filter.polyorder", f"must be smaller than estimator.velocity_filter.window ({vf.window})")

    sim = cfg.simulator
    if sim.initial_q_rad and len(sim.initial_q_rad) != n_joints:
        raise ConfigError("simulator.initial_q_rad", f"expected {n_joints} values (one per joint), got {len(sim.initial_q_rad)}")
    jd = sim.controller.joint_damping_nm_s_per_rad
    if jd and len(jd) != n_joints:
        raise ConfigError("simulator.controller.joint_damping_nm_s_per_rad", f"expected {n_joints} values, got {len(jd)}")
    for jn, fr in sim.friction.items():
        if jn not in names:
            raise ConfigError(f"simulator.friction.{jn}", f"not a configured joint (joints are {names})")
        if fr.kind == "lugre" and fr.static_nm < fr.coulomb_nm:
            raise ConfigError(f"simulator.friction.{jn}.static_nm", "breakaway torque must be >= coulomb_nm")
    if sim.trajectory is not None:
        wps = sim.trajectory.waypoints
        if not wps:
            raise ConfigError("simulator.trajectory.waypoints", "at least one waypoint is required")
        for i in range(1, len(wps)):
            if wps[i].t_s <= wps[i - 1].t_s:
                raise ConfigError(f"simulator.trajectory.waypoints[{i}].t_s", "waypoint times must increase")
        if sim.trajectory.loop_from_index >= len(wps):
            raise ConfigError("simulator.trajectory.loop_from_index", f"must be < {len(wps)} (number of waypoints)")
        if sim.trajectory.loop:
            start, end = wps[sim.trajectory.loop_from_index].position_m, wps[-1].position_m
            if max(abs(x - y) for x, y in zip(start, end)) > 1e-3:
                raise ConfigError(
                    "simulator.trajectory.waypoints",
                    f"a looping trajectory must end where waypoint {sim.trajectory.loop_from_index} is ({list(start)}), got {list(end)}",
                )
    if sum(x * x for x in sim.wall.normal) < 1e-12:
        raise ConfigError("simulator.wall.normal", "must be a non-zero vector")


def network_write_key(cfg: Config) -> str | None:
    """The config key of a network write that is switched on (and so needs an authenticating
    Zenoh session), or None: ``gateway.zenoh.allow_tare``, ``gateway.command.enabled``."""
    if cfg.gateway.zenoh.allow_tare:
        return "gateway.zenoh.allow_tare"
    if cfg.gateway.command.enabled:
        return "gateway.command.enabled"
    return None


def _check_setpoints(cfg: Config, db: Any) -> None:
    """Set point signals in the DBC (frames sent to the arm), and the command section."""
    cmd = cfg.gateway.command
    state_frames = {j.frame for j in cfg.joints}
    counters: dict[str, tuple[int, str | None]] = {}
    for i, j in enumerate(cfg.joints):
        sp = j.setpoint
        if sp is None:
            if cmd.enabled:
                raise ConfigError(f"joints[{i}].setpoint", "required by gateway.command.enabled: the DBC frame and signals of the joint's set point")
            continue
        if sp.frame in state_frames:
            raise ConfigError(f"joints[{i}].setpoint.frame", f"{sp.frame!r} is a sensor frame (joints[].frame); set points need their own frame")
        try:
            msg = db.get_message_by_name(sp.frame)
        except KeyError:
            raise ConfigError(f"joints[{i}].setpoint.frame", f"message {sp.frame!r} is not in the DBC") from None
        have = {s.name for s in msg.signals}
        for role in ("position", "counter"):
            name = getattr(sp, role)
            if name is not None and name not in have:
                raise ConfigError(f"joints[{i}].setpoint.{role}", f"signal {name!r} is not in message {sp.frame!r} (it has {sorted(have)})")
        if j.position_scale == 0:
            raise ConfigError(f"joints[{i}].position_scale", "must be non-zero: the set point sent is (q - position_offset_rad) / position_scale")
        _check_setpoint_layout(msg, i, j)
        first = counters.setdefault(sp.frame, (i, sp.counter))
        if first[1] != sp.counter:
            raise ConfigError(f"joints[{i}].setpoint.counter", f"joints[{first[0]}] names counter {first[1]!r} for the same frame {sp.frame!r}")
    if not re.fullmatch(r"[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*", cmd.key):
        raise ConfigError("gateway.command.key", f"expected a plain key like 'command', got {cmd.key!r}")
    lim = cmd.limits
    for a, (lo, hi) in enumerate(zip(lim.workspace_min_m, lim.workspace_max_m)):
        if not lo < hi:
            raise ConfigError(
                "gateway.command.limits.workspace_min_m", f"must be below gateway.command.limits.workspace_max_m on every axis (axis {'xyz'[a]}: {lo} >= {hi})"
            )
    try:
        import numpy as np

        from proprio.core.mapping import WorkspaceMapping

        WorkspaceMapping(cmd.mapping.scale, np.array(cmd.mapping.offset_m, dtype=float), _rpy(cmd.mapping.rotation_rpy_rad), cmd.mapping.force_scale)
    except ValueError as e:  # unreachable through the schema's ranges; kept so the mapping's own checks name the key
        raise ConfigError("gateway.command.mapping", str(e)) from None


def _check_setpoint_layout(msg: Any, i: int, j: JointConfig) -> None:
    """The set point signals encode as the command path will encode them (the one DBC plan,
    ``drivers.dbc.FrameEncoder``): any byte order, integer or float; not a multiplexed frame,
    a zero DBC scale or a float counter."""
    from proprio.drivers.dbc import FrameEncoder, MessageCodec, SignalError

    sp = j.setpoint
    assert sp is not None
    try:
        FrameEncoder(MessageCodec(msg, [sp.position]), [(sp.position, 0, j.position_offset_rad, j.position_scale)], sp.counter)
    except SignalError as e:
        role = "position" if e.signal == sp.position else "counter" if e.signal is not None and e.signal == sp.counter else "frame"
        raise ConfigError(f"joints[{i}].setpoint.{role}", f"message {sp.frame!r}: {e}") from None


def _rpy(rpy: tuple[float, float, float]) -> Any:
    import numpy as np
    import pinocchio as pin

    return pin.rpy.rpyToMatrix(np.array(rpy, dtype=float))


def _load_dbc(path: Path) -> Any:
    import cantools

    try:
        return cantools.database.load_file(str(path), strict=True)
    except Exception as e:  # cantools raises several unrelated types for a bad file
        raise ConfigError("can.dbc", f"{path}: cannot be read as a DBC file: {e}") from None


def _check_joint_signals(db: Any, i: int, j: JointConfig) -> None:
    try:
        msg = db.get_message_by_name(j.frame)
    except KeyError:
        raise ConfigError(f"joints[{i}].frame", f"message {j.frame!r} is not in the DBC") from None
    have = {s.name for s in msg.signals}
    need: dict[str, str | None] = {"position": j.signals.position, "counter": j.signals.counter, "status": j.signals.status}
    if isinstance(j.actuator, (RotaryVaneActuator, LinearCylinderActuator)):
        for s in ("pressure_a", "pressure_b"):
            if getattr(j.signals, s) is None:
                raise ConfigError(f"joints[{i}].signals.{s}", f"required by actuator kind {j.actuator.kind!r}")
        need["pressure_a"], need["pressure_b"] = j.signals.pressure_a, j.signals.pressure_b
    elif isinstance(j.actuator, ElectricActuator):
        if j.signals.current is None:
            raise ConfigError(f"joints[{i}].signals.current", "required by actuator kind 'electric'")
        need["current"] = j.signals.current
    for role, name in need.items():
        if name is not None and name not in have:
            raise ConfigError(f"joints[{i}].signals.{role}", f"signal {name!r} is not in message {j.frame!r} (it has {sorted(have)})")
    from proprio.drivers.dbc import MessageCodec, SignalError

    try:  # the layout, as every codec path will read it (the one DBC plan)
        MessageCodec(msg, [n for n in need.values() if n is not None])
    except SignalError as e:
        which = next((r for r, n in need.items() if n is not None and n == e.signal), None)
        raise ConfigError(f"joints[{i}].signals.{which}" if which else f"joints[{i}].frame", str(e)) from None
