"""PNG plots of a recording: the estimated wrench and the joint torques over time.

:func:`plot_recording` reads one or more MCAP files (a directory stands for its
rotated ``*.mcap`` files, in recording order; a file cut short is read up to its
last complete chunk) and writes:

``wrench.png``
    Two stacked panels against time: force x/y/z and |F| (N), torque x/y/z (N·m).
    The estimate (``/wrench``) is solid; the simulator's true wrench
    (``/truth/wrench``, simulated runs only) is dashed in the same colour.  In
    force-only mode (the recording's config has ``estimator.wrench.mode: force``, the
    default: a point contact, torque not estimated and published as 0) the estimate's
    torque is not drawn: with a true wrench the torque panel shows the true torque
    only and its title says the estimate has none; without one the panel is left out
    and the force panel's title says why.  Stretches
    where the estimate has ``valid = false`` are shaded grey and the estimate is not
    drawn there ("do not use the value": the gateway publishes zeros, and a stale
    joint freezes the stamps, which would draw a false ramp across the gap).
``joint_torques.png``
    One panel per joint (shared time axis): the estimated external torque τ̂ext
    (``/tau_ext``) and the measured actuator torque τm (``/joint_state`` effort), N·m.
    Stretches where ``/tau_ext`` (else ``/joint_state``) has ``valid = false`` are
    shaded; τ̂ext is not drawn there (the gateway publishes τ̂ext = 0), τm always is.

Time is in seconds from the first sample of the recording (over all plotted
topics, so both figures share one axis), taken from ``header.stamp`` (the bus time
of the newest joint frame the value was computed from).  When those stamps are
unusable as a time axis (they jump back by more than a second, as when the bus
clock is not the wall clock and the NO_DATA samples carry wall time), the MCAP log
time (the publish time, wall clock) is used instead and the axis label says so.

A curve with more than :data:`MAX_POINTS` samples is decimated for drawing: every
k-th sample is plotted, k = ceil(n / MAX_POINTS).  This can hide spikes shorter than
k samples; the invalid shading is always computed from every sample.  Matplotlib is
used through :class:`matplotlib.figure.Figure` (Agg canvas, no pyplot and no global
state), so this works headless and from threads.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprio.recording import schemas
from proprio.recording.reader import RecordingFile, recording_files

MAX_POINTS = 20_000
"""Most samples drawn per curve; longer curves are decimated (every k-th sample)."""
MAX_SPANS = 2_000
"""Most shaded invalid stretches per panel; stretches closer than duration / MAX_SPANS merge."""
BACKWARD_JUMP_S = 1.0
"""header.stamp going back by more than this (s) makes the log time the time axis."""

WRENCH_PNG = "wrench.png"
JOINT_PNG = "joint_torques.png"
_TOPICS = (schemas.WRENCH, schemas.TRUTH, schemas.JOINT_STATE, schemas.TAU_EXT)
_AXIS_COLOURS = ("tab:red", "tab:green", "tab:blue")
_NORM_COLOUR = "black"
_INVALID_COLOUR = "0.55"
_DPI = 100


# ---------------------------------------------------------------------------- reading
@dataclass
class _Series:
    """One topic's samples, in file order.  Times are int ns since the Unix epoch."""

    stamp_ns: list[int] = field(default_factory=list)
    log_ns: list[int] = field(default_factory=list)
    valid: list[bool] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)  # wrench: 6-tuple; joint topics: effort list
    std: list[tuple[float, ...]] = field(default_factory=list)  # wrench: σ per axis (NaN: unknown)
    names: list[str] = field(default_factory=list)
    reasons: set[str] = field(default_factory=set)  # flags_text of the invalid samples

    def __len__(self) -> int:
        return len(self.stamp_ns)


def _stamp_ns(msg: dict[str, Any]) -> int:
    st = msg["header"]["stamp"]
    return int(st["sec"]) * 1_000_000_000 + int(st["nsec"])


def _add(series: _Series, log_ns: int, msg: dict[str, Any], value: Any) -> None:
    series.stamp_ns.append(_stamp_ns(msg))
    series.log_ns.append(log_ns)
    ok = bool(msg.get("valid", True))
    series.valid.append(ok)
    if not ok:
        series.reasons.update(msg.get("flags_text", ()))
    series.values.append(value)


@dataclass
class _Recording:
    files: list[Path]
    series: dict[str, _Series]
    session: dict[str, str]
    truncated: list[Path]


def _read(paths: Sequence[str | Path]) -> _Recording:
    files = recording_files(paths)
    if not files:
        raise ValueError(f"{', '.join(map(str, paths)) or '(no path)'}: no MCAP files")
    series = {t: _Series() for t in _TOPICS}
    session: dict[str, str] = {}
    truncated: list[Path] = []
    for path in files:
        rf = RecordingFile(path)
        for m in rf.messages(_TOPICS):
            d = m.data
            s = series[m.topic]
            if m.topic in (schemas.WRENCH, schemas.TRUTH):
                f, t = d["wrench"]["force"], d["wrench"]["torque"]
                _add(s, m.log_time_ns, d, (f["x"], f["y"], f["z"], t["x"], t["y"], t["z"]))
                s.std.append(_sigma6(d.get("uncertainty")))
            else:
                eff = d.get("effort", [])
                if not s.names:
                    s.names = list(d.get("name", [])) or [f"joint {i + 1}" for i in range(len(eff))]
                if len(eff) != len(s.names):
                    continue  # a message of another joint count cannot share the arrays
                _add(s, m.log_time_ns, d, eff)
        if not session:
            session = rf.session
        if rf.truncated or not rf.complete:
            truncated.append(path)
    return _Recording(files, series, session, truncated)


def _sigma6(u: Any) -> tuple[float, ...]:
    """A wrench message's σ per axis (fx fy fz tx ty tz), NaN where unknown (null, absent: an
    older recording, layout 1)."""
    out = []
    for part in ("force", "torque"):
        vec = u.get(part) if isinstance(u, dict) else None
        for k in "xyz":
            v = vec.get(k) if isinstance(vec, dict) else None
            out.append(float(v) if isinstance(v, (int, float)) else float("nan"))
    return tuple(out)


# ---------------------------------------------------------------------------- helpers
def _time_base(rec: _Recording, topics: Iterable[str]) -> tuple[str, int]:
    """("stamp" or "log", t0 ns): which time the axis uses and its origin (the earliest sample)."""
    present = [rec.series[t] for t in topics if len(rec.series[t])]
    use = "stamp"
    for s in present:
        st = np.asarray(s.stamp_ns, dtype=np.int64)
        if st.min() <= 0 or (len(st) > 1 and np.diff(st).min() < -BACKWARD_JUMP_S * 1e9):
            use = "log"
            break
    t0 = min(min(s.stamp_ns if use == "stamp" else s.log_ns) for s in present)
    return use, int(t0)


def _times_s(s: _Series, base: str, t0_ns: int) -> NDArray[np.float64]:
    """Seconds since ``t0_ns`` (integer subtraction first: no loss of ns precision)."""
    ns = np.asarray(s.stamp_ns if base == "stamp" else s.log_ns, dtype=np.int64)
    return (ns - t0_ns).astype(np.float64) * 1e-9


def _step(n: int) -> int:
    """Decimation step: every k-th sample is drawn so that at most MAX_POINTS are."""
    return max(1, math.ceil(n / MAX_POINTS))


def invalid_spans(t_s: NDArray[np.float64], valid: NDArray[np.bool_], max_spans: int = MAX_SPANS) -> list[tuple[float, float]]:
    """(start, end) times (s) of the runs of invalid samples, vectorized.

    A run lasts from its first invalid sample to the next valid one (to the last
    sample at the end), so it covers the gap too when the stamps froze meanwhile (a
    stale joint).  Runs closer than 1/``max_spans`` of the duration are merged, so a
    flapping flag gives at most about ``max_spans`` rectangles."""
    bad = ~np.asarray(valid, dtype=bool)
    n = len(bad)
    if n == 0 or not bad.any():
        return []
    edges = np.diff(np.concatenate(([0], bad.view(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)  # index of the first valid sample after the run (n at the end)
    t = np.asarray(t_s, dtype=np.float64)
    x0 = t[starts]
    x1 = t[np.minimum(ends, n - 1)]
    if len(x0) > 1:
        gap = max((t[-1] - t[0]) / max_spans, 0.0)
        keep = np.concatenate(([True], x0[1:] - x1[:-1] > gap))  # a run starting a new span
        x0 = x0[keep]
        x1 = np.maximum.reduceat(x1, np.flatnonzero(keep))  # a merged span ends where its last run does
    return list(zip(x0.tolist(), x1.tolist()))


def _shade(ax: Any, spans: list[tuple[float, float]], width_s: float) -> None:
    """All invalid stretches of a panel as one artist: bands over the axes' full height
    (x in data, y in axes coordinates; left out of autoscaling)."""
    if not spans:
        return
    from matplotlib.collections import PolyCollection

    min_w = width_s * 1e-3  # a single invalid sample stays visible
    verts = [((a, 0.0), (a, 1.0), (a + max(b - a, min_w), 1.0), (a + max(b - a, min_w), 0.0)) for a, b in spans]
    col = PolyCollection(verts, transform=ax.get_xaxis_transform(), facecolor=_INVALID_COLOUR, alpha=0.3, linewidth=0, zorder=0)
    ax.add_collection(col, autolim=False)


def _invalid_label(s: _Series) -> str:
    reasons = sorted(r for r in s.reasons if r != "valid")
    return "valid = false" + (f" ({', '.join(reasons)})" if reasons else "")


def _title(rec: _Recording, title: str | None) -> str:
    if title is not None:
        return title
    ses = rec.session
    first = rec.files[0].name + (f" (+{len(rec.files) - 1} files)" if len(rec.files) > 1 else "")
    parts = [first]
    bits = [ses.get("robot", ""), ses.get("estimator", ""), ses.get("start_time", "")]
    if any(bits):
        parts.append(", ".join(b for b in bits if b))
    if rec.truncated:
        parts.append(f"{len(rec.truncated)} file(s) cut short: read to the last complete chunk")
    return " · ".join(parts)


def _xlabel(base: str) -> str:
    return "time since first sample (s), header.stamp" if base == "stamp" else "time since first sample (s), MCAP log time (header.stamp unusable)"


def _new_figure(width_in: float, height_in: float) -> Any:
    from matplotlib.figure import Figure  # imported here: `import recording.plot` stays cheap

    return Figure(figsize=(width_in, height_in), dpi=_DPI, layout="constrained")


# ---------------------------------------------------------------------------- figures
def _values(s: _Series, mask_invalid: bool) -> NDArray[np.float64]:
    """(n, m) float array of a series' values; NaN (not drawn) where invalid, if asked."""
    v = np.asarray(s.values, dtype=np.float64)
    if mask_invalid:
        v[~np.asarray(s.valid, dtype=bool)] = np.nan
    return v


def _invalid_patch(s: _Series) -> Any:
    from matplotlib.patches import Patch

    return Patch(facecolor=_INVALID_COLOUR, alpha=0.3, label=_invalid_label(s))


def _drawn(n: int) -> str:
    k = _step(n)
    return f"{n} samples" + (f", every {k}th drawn" if k > 1 else "")


FORCE_ONLY_NOTE = "torque not estimated (force-only mode: estimator.wrench.mode is force; published as 0)"
"""What the wrench figure says about the torque of a force-only recording."""


def wrench_mode(rec: _Recording) -> str | None:
    """``estimator.wrench.mode`` of the recording's config (``wrench`` or ``force``), or None
    when the session record does not say (no config stored, or an older layout)."""
    try:
        cfg = json.loads(rec.session.get("config_json", "{}"))
        mode = cfg["estimator"]["wrench"]["mode"]
    except (ValueError, KeyError, TypeError):
        return None
    return mode if isinstance(mode, str) else None


def torque_estimated(rec: _Recording) -> bool:
    """False for a force-only recording: the config says ``estimator.wrench.mode: force`` and
    every estimated torque is 0 (had the estimate any torque, it is drawn whatever the config)."""
    est = rec.series[schemas.WRENCH]
    if wrench_mode(rec) != "force" or not len(est):
        return True
    return bool(np.any(np.asarray(est.values, dtype=np.float64)[:, 3:]))


def _wrench_figure(rec: _Recording, base: str, t0: int, title: str) -> Any:
    """The ``wrench.png`` figure (:class:`matplotlib.figure.Figure`): force (N), and torque (N·m)
    unless the recording is force-only and has no true torque to show."""
    est, truth = rec.series[schemas.WRENCH], rec.series[schemas.TRUTH]
    torque_est = torque_estimated(rec)
    torque_panel = torque_est or len(truth) > 0
    fig = _new_figure(13.0, 7.5 if torque_panel else 4.5)
    if torque_panel:
        ax_f, ax_t = fig.subplots(2, 1, sharex=True)
        panels = [(ax_f, "force (N)"), (ax_t, "torque (N·m)")]
    else:
        ax_f, ax_t = fig.subplots(1, 1), None
        panels = [(ax_f, "force (N)")]
    t_end = 0.0
    for s, style, label, is_estimate in ((est, "-", "estimate", True), (truth, "--", "true", False)):
        if not len(s):
            continue
        t = _times_s(s, base, t0)
        w = _values(s, mask_invalid=is_estimate)  # (n, 6): fx fy fz N, tx ty tz N·m
        k = _step(len(t))
        td, wd = t[::k], w[::k]
        lw = 0.8 if is_estimate else 1.2
        band = None
        if is_estimate and len(s.std) == len(t):
            sd = np.asarray(s.std, dtype=np.float64)[::k]
            if np.isfinite(sd).any():
                band = 2.0 * sd  # ±2σ, where known (and where the estimate is valid: wd is NaN elsewhere)
        for i, c in enumerate(_AXIS_COLOURS):
            ax_f.plot(td, wd[:, i], style, color=c, lw=lw, label=f"F{'xyz'[i]} {label}")
            if band is not None:
                ax_f.fill_between(td, wd[:, i] - band[:, i], wd[:, i] + band[:, i], color=c, alpha=0.15, lw=0, label="±2σ" if i == 0 else None)
                if ax_t is not None and torque_est:
                    ax_t.fill_between(td, wd[:, 3 + i] - band[:, 3 + i], wd[:, 3 + i] + band[:, 3 + i], color=c, alpha=0.15, lw=0)
            if ax_t is not None and (torque_est or not is_estimate):
                ax_t.plot(td, wd[:, 3 + i], style, color=c, lw=lw, label=f"τ{'xyz'[i]} {label}")
        ax_f.plot(td, np.linalg.norm(wd[:, :3], axis=1), style, color=_NORM_COLOUR, lw=lw, label=f"|F| {label}")
        t_end = max(t_end, float(t[-1]))
    extra = []
    if len(est):
        spans = invalid_spans(_times_s(est, base, t0), np.asarray(est.valid))
        for ax, _ in panels:
            _shade(ax, spans, max(t_end, 1e-9))
        if spans:
            extra.append(_invalid_patch(est))
    for ax, unit in panels:
        handles = ax.get_legend_handles_labels()[0] + extra
        ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0.0)
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3)
        ax.margins(x=0)
    panels[-1][0].set_xlabel(_xlabel(base))
    what = "estimate (solid) vs true (dashed)" if len(est) and len(truth) else ("estimate" if len(est) else "true wrench only")
    heading = f"tip wrench: {what}, {_drawn(len(est) or len(truth))}"
    if not torque_est:
        if ax_t is not None:
            ax_t.set_title(f"{FORCE_ONLY_NOTE}: true torque only", fontsize=10)
        else:
            heading += f"; {FORCE_ONLY_NOTE}"
    ax_f.set_title(heading, fontsize=10)
    fig.suptitle(title, fontsize=10)
    return fig


def _plot_wrench(rec: _Recording, base: str, t0: int, out: Path, title: str) -> Path:
    path = out / WRENCH_PNG
    _wrench_figure(rec, base, t0, title).savefig(path)
    return path


def _plot_joints(rec: _Recording, base: str, t0: int, out: Path, title: str) -> Path:
    tau, js = rec.series[schemas.TAU_EXT], rec.series[schemas.JOINT_STATE]
    names = list(js.names or tau.names)
    for nm in tau.names:  # normally the same names; keep any the other topic lacks
        if nm not in names:
            names.append(nm)
    fig = _new_figure(13.0, 1.2 + 1.6 * len(names))
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    curves = []
    t_end = 0.0
    for s, colour, label, is_estimate in ((js, "tab:orange", "τm measured actuator torque", False), (tau, "tab:blue", "τ̂ext estimated external torque", True)):
        if len(s):
            t = _times_s(s, base, t0)
            k = _step(len(t))
            curves.append((s, t[::k], _values(s, mask_invalid=is_estimate)[::k], colour, label))
            t_end = max(t_end, float(t[-1]))
    shade_src = tau if len(tau) else js
    spans = invalid_spans(_times_s(shade_src, base, t0), np.asarray(shade_src.valid))
    for ax, nm in zip(axes, names):
        for s, td, v, colour, label in curves:
            if nm in s.names:
                ax.plot(td, v[:, s.names.index(nm)], color=colour, lw=0.8, label=label)
        _shade(ax, spans, max(t_end, 1e-9))
        ax.set_ylabel(f"{nm}\n(N·m)", fontsize=8)
        ax.grid(alpha=0.3)
        ax.margins(x=0)
    handles = [h for h in axes[0].get_legend_handles_labels()[0]] + ([_invalid_patch(shade_src)] if spans else [])
    fig.legend(handles=handles, fontsize=8, loc="outside lower center", ncol=len(handles))
    axes[0].set_title(f"joint torques, {len(names)} joints, {_drawn(max(len(tau), len(js)))}", fontsize=10)
    axes[-1].set_xlabel(_xlabel(base))
    fig.suptitle(title, fontsize=10)
    path = out / JOINT_PNG
    fig.savefig(path)
    return path


# ---------------------------------------------------------------------------- API
def plot_recording(paths: Sequence[str | Path], out_dir: Path, title: str | None = None) -> list[Path]:
    """Write ``wrench.png`` and ``joint_torques.png`` for a recording; return the paths written.

    :param paths: MCAP files and/or directories (each stands for its ``*.mcap``, in name
        order, which is recording order for rotated files); read as one recording.
    :param out_dir: where the PNGs go (created).
    :param title: figure title; default: first file name, robot, estimator, start time.
    :raises ValueError: no MCAP file named, or the recording holds none of /wrench,
        /truth/wrench, /joint_state, /tau_ext.  A figure whose topics are missing is
        skipped (``wrench.png`` without /wrench and /truth/wrench, ``joint_torques.png``
        without /joint_state and /tau_ext).
    """
    rec = _read(paths)
    have = {t for t, s in rec.series.items() if len(s)}
    wrench_topics = {schemas.WRENCH, schemas.TRUTH} & have
    joint_topics = {schemas.JOINT_STATE, schemas.TAU_EXT} & have
    if not wrench_topics and not joint_topics:
        names = ", ".join(str(p) for p in rec.files[:3]) + (f" (+{len(rec.files) - 3} more)" if len(rec.files) > 3 else "")
        raise ValueError(f"{names}: holds no /wrench or /joint_state messages")
    base, t0 = _time_base(rec, have)
    heading = _title(rec, title)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    if wrench_topics:
        written.append(_plot_wrench(rec, base, t0, out_dir, heading))
    if joint_topics:
        written.append(_plot_joints(rec, base, t0, out_dir, heading))
    return written


def main_plot(paths: Sequence[str | Path], out_dir: Path, say: Callable[[str], None] = print) -> int:
    """CLI body: plot, ``say`` each written path, return 0; on a recording that cannot be
    plotted (ValueError) or a file that cannot be read (OSError) ``say`` one line and return 1."""
    try:
        written = plot_recording(paths, Path(out_dir))
    except (ValueError, OSError) as e:
        say(str(e))
        return 1
    for p in written:
        say(str(p))
    return 0
