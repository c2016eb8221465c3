"""recording.plot: PNGs of a recording made by the real Recorder from physically shaped data."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from proprio.core.wire import JointEncoder, WrenchEncoder
from proprio.estimator.quality import Flags
from proprio.recording.plot import JOINT_PNG, WRENCH_PNG, invalid_spans, main_plot, plot_recording
from proprio.recording.reader import RecordingFile
from proprio.recording.session import SessionInfo
from proprio.recording.writer import Recorder

JOINTS = ["j1_azimuth", "j2_shoulder", "j3_elbow", "j4_wrist_pitch", "j5_wrist_yaw", "j6_wrist_roll"]
RATE_HZ = 1000.0
VALID = int(Flags.VALID)
STALE = int(Flags.STALE_JOINT | Flags.WARMING_UP)


def make_recording(
    directory: Path,
    duration_s: float = 3.0,
    joints: bool = True,
    truth: bool = True,
    seed: int = 1,
    chunk_bytes: int = 256 * 1024,
    boot_clock: bool = False,
    wrench_mode: str | None = None,
) -> Path:
    """A recording at 1 kHz: contact force stepping to 150 N on z at t = 1 s (5 ms rise),
    estimate = truth + 2 N noise; a 100 ms stale-joint stretch at t = 2 s (invalid, stamps
    frozen, wrench and τ̂ext zeroed as the pipeline does); 6 joints with τ̂ext = Jᵀ F and
    τm = gravity − τ̂ext.  ``boot_clock``: the bus stamps frames with time since boot
    (1000 s + t) and the first 20 samples are NO_DATA, stamped with wall time as the
    pipeline does.  ``wrench_mode``: stored as the config's ``estimator.wrench.mode`` (None:
    not stored); ``force`` publishes the estimate's torque as 0, as the pipeline does.
    Returns the MCAP file."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * RATE_HZ)
    estimator: dict[str, object] = {"kind": "momentum", **({"wrench": {"mode": wrench_mode}} if wrench_mode else {})}
    session = SessionInfo({"robot": {"name": "grips6"}, "estimator": estimator}, "test_plot")
    rec = Recorder(directory, session, JOINTS, chunk_bytes=chunk_bytes, block_when_full=True)
    we, te = WrenchEncoder(), WrenchEncoder()
    je, tau_e = JointEncoder(6, 3), JointEncoder(6, 1)
    # a wrench → joint-torque map with lever arms of 0.1–0.6 m (translation) and 1 (rotation)
    jt = np.vstack([rng.uniform(-0.6, 0.6, (3, 6)), rng.uniform(-1.0, 1.0, (3, 6))]).T  # (6 joints, 6 wrench)
    g_amp = np.array([0.0, 38.0, 17.0, 4.0, 0.6, 0.1])  # gravity torque amplitudes, N·m
    t0_ns = session.start_time_ns
    dt = 1.0 / RATE_HZ
    frozen_ns = 0
    rec.start()
    try:
        for i in range(n):
            t = i * dt
            sample_ns = t0_ns + round(t * 1e9)
            f_true = np.zeros(6)
            f_true[2] = 150.0 * np.clip((t - 1.0) / 0.005, 0.0, 1.0)  # N
            f_true[3] = 0.04 * f_true[2]  # N·m: the contact is 4 cm off the tip axis
            q = np.array([0.3 * np.sin(0.5 * t), 0.6 + 0.2 * np.sin(0.8 * t), -1.1, 0.4, 0.0, 0.2 * t])
            dq = np.array([0.15 * np.cos(0.5 * t), 0.16 * np.cos(0.8 * t), 0.0, 0.0, 0.0, 0.2])
            tau_ext_true = jt @ f_true
            tau_m = g_amp * np.cos(q) - tau_ext_true + rng.normal(0.0, 0.05, 6)
            stale = 2.0 <= t < 2.1
            if boot_clock and i < 20:
                flags, mask, stamp_ns = int(Flags.NO_DATA), 0b111111, sample_ns
                w_est, tau_est = np.zeros(6), np.zeros(6)
            elif stale:
                frozen_ns = frozen_ns or sample_ns
                flags, mask, stamp_ns = STALE, 0b000100, frozen_ns
                w_est, tau_est = np.zeros(6), np.zeros(6)
            else:
                flags, mask, stamp_ns = VALID, 0, (1_000_000_000_000 + round(t * 1e9)) if boot_clock else sample_ns
                w_est = f_true + np.concatenate([rng.normal(0.0, 2.0, 3), rng.normal(0.0, 0.1, 3)])
                tau_est = tau_ext_true + rng.normal(0.0, 0.3, 6)
                if wrench_mode == "force":
                    w_est[3:] = 0.0  # a point contact: torque not estimated
            pub_ns = sample_ns + 150_000
            rec.wrench(bytes(we.pack(flags, mask, stamp_ns, pub_ns, w_est, 12.0, 0.4)))
            if truth:
                rec.truth(bytes(te.pack(VALID, 0, sample_ns, pub_ns, f_true, 12.0, 0.0)))
            if joints:
                rec.joint_state(bytes(je.pack(flags, mask, stamp_ns, pub_ns, dt, q, dq, tau_m)))
                rec.tau_ext(bytes(tau_e.pack(flags, mask, stamp_ns, pub_ns, dt, tau_est)))
    finally:
        rec.close(timeout_s=60.0)
    assert rec.dropped == 0 and rec.encode_errors == 0 and rec.error is None
    assert rec.current_file is not None
    return rec.current_file


def assert_not_blank(png: Path) -> None:
    """Larger than 10 kB and with real content: pixel spread, and a few % of pixels that
    are neither white nor the image's most common colour (the background)."""
    from matplotlib.image import imread

    assert png.stat().st_size > 10_000, f"{png}: {png.stat().st_size} bytes"
    img = imread(png)[..., :3]
    assert img.std() > 0.05
    rgb = (img.reshape(-1, 3) * 255).round().astype(np.int64)
    background = np.bincount(rgb[:, 0] << 16 | rgb[:, 1] << 8 | rgb[:, 2]).argmax()
    bg = np.array([background >> 16, (background >> 8) & 255, background & 255])
    ink = (np.abs(rgb - 255).max(axis=1) > 12) & (np.abs(rgb - bg).max(axis=1) > 12)
    assert ink.mean() > 0.02, f"{png}: only {ink.mean():.2%} drawn pixels"


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_recording(tmp_path_factory.mktemp("rec"))


@pytest.mark.slow
def test_plots_both_figures(recording: Path, tmp_path: Path) -> None:
    t = time.perf_counter()
    written = plot_recording([recording], tmp_path / "plots")
    assert time.perf_counter() - t < 10.0
    assert written == [tmp_path / "plots" / WRENCH_PNG, tmp_path / "plots" / JOINT_PNG]
    for p in written:
        assert_not_blank(p)


@pytest.mark.slow
def test_directory_and_main_plot(recording: Path, tmp_path: Path) -> None:
    lines: list[str] = []
    assert main_plot([recording.parent], tmp_path, lines.append) == 0
    assert lines == [str(tmp_path / WRENCH_PNG), str(tmp_path / JOINT_PNG)]


@pytest.mark.slow
def test_truncated_file_still_plots(recording: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    shutil.copy(recording, cut)
    size = cut.stat().st_size
    with open(cut, "r+b") as f:
        f.truncate(int(size * 0.6))
    rf = RecordingFile(cut)
    n = sum(1 for _ in rf.messages(["/wrench"]))
    assert rf.truncated and not rf.complete and 0 < n < 3000
    written = plot_recording([cut], tmp_path / "plots")
    assert [p.name for p in written] == [WRENCH_PNG, JOINT_PNG]
    for p in written:
        assert_not_blank(p)


def test_missing_topics_skip_their_figure(tmp_path: Path) -> None:
    f = make_recording(tmp_path / "rec", duration_s=1.5, joints=False, truth=False)
    assert plot_recording([f], tmp_path / "plots", title="wrench only") == [tmp_path / "plots" / WRENCH_PNG]
    assert_not_blank(tmp_path / "plots" / WRENCH_PNG)


def test_status_only_raises(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, SessionInfo({}, "test_plot"), JOINTS)
    rec.start()
    rec.status('{"version": 1}', time.time_ns())
    rec.close()
    assert rec.current_file is not None and rec.written == 1
    with pytest.raises(ValueError, match=r"holds no /wrench or /joint_state messages"):
        plot_recording([rec.current_file], tmp_path / "plots")
    lines: list[str] = []
    assert main_plot([rec.current_file], tmp_path / "plots", lines.append) == 1
    assert len(lines) == 1 and "holds no /wrench or /joint_state" in lines[0]
    assert not (tmp_path / "plots").exists() or not any((tmp_path / "plots").iterdir())


def test_empty_directory_raises(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no MCAP files"):
        plot_recording([tmp_path], tmp_path / "plots")


def test_time_axis_falls_back_to_log_time(tmp_path: Path) -> None:
    """Stamps that jump back (NO_DATA samples in wall time, then a since-boot bus clock)
    cannot be a time axis: the MCAP log time (publish time) is used and starts at 0."""
    from proprio.recording import plot

    f = make_recording(tmp_path, duration_s=0.3, truth=False, boot_clock=True)
    rec = plot._read([f])
    base, t0 = plot._time_base(rec, ["/wrench", "/joint_state", "/tau_ext"])
    assert base == "log"
    t = plot._times_s(rec.series["/wrench"], base, t0)
    assert t[0] == 0.0 and t[-1] == pytest.approx(0.299, abs=1e-6)
    # a normal recording keeps header.stamp
    g = make_recording(tmp_path / "normal", duration_s=0.3, truth=False)
    assert plot._time_base(plot._read([g]), ["/wrench"])[0] == "stamp"


def test_invalid_spans() -> None:
    t = np.arange(10, dtype=float)
    v = np.array([0, 0, 1, 1, 0, 1, 1, 1, 0, 0], dtype=bool)
    # a run ends at the next valid sample's time (covers frozen stamps), the last at the end
    assert invalid_spans(t, v) == [(0.0, 2.0), (4.0, 5.0), (8.0, 9.0)]
    assert invalid_spans(t, np.ones(10, dtype=bool)) == []
    # flapping: 50 000 one-sample runs merge into at most ~max_spans bands
    t = np.arange(100_000) * 1e-3
    v = np.arange(100_000) % 2 == 0
    spans = invalid_spans(t, v, max_spans=100)
    assert 1 <= len(spans) <= 101 and spans[0][0] == pytest.approx(1e-3) and spans[-1][1] == pytest.approx(t[-1])


def _wrench_titles(f: Path) -> tuple[list[str], list[str], list[int]]:
    """(axes titles, y labels, lines per axes) of the wrench figure of recording ``f``."""
    from proprio.recording import plot

    rec = plot._read([f])
    base, t0 = plot._time_base(rec, ["/wrench", "/truth/wrench"])
    fig = plot._wrench_figure(rec, base, t0, "t")
    return [ax.get_title() for ax in fig.axes], [ax.get_ylabel() for ax in fig.axes], [len(ax.get_lines()) for ax in fig.axes]


def test_force_only_recording_says_torque_is_not_estimated(tmp_path: Path) -> None:
    """estimator.wrench.mode: force publishes torque 0: no all-zero torque curves drawn without a
    word.  With a true wrench the torque panel shows the true torque only, titled so; without one
    it is left out and the force panel's title says why."""
    from proprio.recording.plot import FORCE_ONLY_NOTE

    with_truth = make_recording(tmp_path / "truth", duration_s=0.5, joints=False, wrench_mode="force")
    titles, ylabels, lines = _wrench_titles(with_truth)
    assert ylabels == ["force (N)", "torque (N·m)"]
    assert "not estimated" in titles[1] and "force-only" in titles[1] and "estimator.wrench.mode" in titles[1] and "true torque only" in titles[1]
    assert lines == [8, 3]  # F x/y/z and |F|, estimate and truth; τ x/y/z true only

    alone = make_recording(tmp_path / "alone", duration_s=0.5, joints=False, truth=False, wrench_mode="force")
    titles, ylabels, lines = _wrench_titles(alone)
    assert ylabels == ["force (N)"] and lines == [4]
    assert FORCE_ONLY_NOTE in titles[0]
    assert plot_recording([alone], tmp_path / "plots") == [tmp_path / "plots" / WRENCH_PNG]
    assert_not_blank(tmp_path / "plots" / WRENCH_PNG)


def test_full_wrench_recording_draws_the_estimated_torque(tmp_path: Path) -> None:
    for mode in ("wrench", None):  # the 6-D map, and a recording whose config does not say
        f = make_recording(tmp_path / str(mode), duration_s=0.5, joints=False, truth=False, wrench_mode=mode)
        titles, ylabels, lines = _wrench_titles(f)
        assert ylabels == ["force (N)", "torque (N·m)"] and lines == [4, 3], mode
        assert not any("not estimated" in t for t in titles), titles
