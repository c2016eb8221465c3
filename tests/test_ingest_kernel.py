"""The compiled ingest (drivers/_ingest.c) against the Python reference in drivers/ingest.py.

Frame by frame through ``handle`` the two are compared by the property tests
(``test_properties``: every ingest rig runs as built and as ``NAME:python``); here, what
only the kernel does: reading the socket itself (the datagram link of the embedded
simulator; SocketCAN in ``test_vcan``), its waits, its errors, and where it is not used.
"""

from __future__ import annotations

import math
import os
import threading
import time

import can
import numpy as np
import pytest

from conftest import DEFAULT_YAML
from proprio.core import build
from proprio.core.config import load_config
from proprio.drivers import kernel
from proprio.drivers.dgram_bus import _FRAME, DatagramBus, frame_socket_pair
from proprio.drivers.framelog import FRAME_RECORD, FrameLog
from proprio.drivers.ingest import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED, COUNTER_NAMES, FrameIngest
from proprio.simulator.arm import SimulatedArm

needs_kernel = pytest.mark.skipif(kernel.kernel_module is None, reason="drivers._ingest not built")
STORE_FIELDS = ("position_history", "p_a_pa", "p_b_pa", "current_a", "counter", "frames", "status_bits")


def test_the_ingest_kernel_is_built_by_the_install() -> None:
    """pip builds it wherever a C compiler is (as this project's own install does): a missing
    module here is a broken build, not an optional extra quietly gone."""
    assert kernel.kernel_module is not None or os.environ.get("PROPRIO_NO_KERNELS")


def ingest(compiled: bool) -> FrameIngest:
    base = build.build_ingest(load_config(DEFAULT_YAML))
    return FrameIngest(specs=base.specs, store=type(base.store)(base.store.n, base.store.position_history.shape[1]), compiled=compiled)


class Link:
    """A frame socket pair read by one ingest: ``rx`` the daemon's end, ``tx`` the sender's."""

    def __init__(self) -> None:
        a, b = frame_socket_pair()
        self.rx, self.tx = DatagramBus("rx", sock=a), DatagramBus("tx", sock=b)

    def close(self) -> None:
        self.rx.shutdown()
        self.tx.shutdown()


def mixed_frames(n_ticks: int, seed: int) -> list[can.Message]:
    """The simulated arm's frames with what a bus also carries: unknown ids, an id of the right
    number in 29 bits, wrong lengths, duplicates, lost frames, bus-off and restart error frames."""
    cfg = load_config(DEFAULT_YAML)
    arm = SimulatedArm(cfg)
    rng = np.random.default_rng(seed)
    out: list[can.Message] = []
    for _ in range(n_ticks):
        tick, _ = arm.tick()
        for fid, data in tick:
            r = rng.random()
            if r < 0.03:
                continue  # lost: a counter jump at the next
            m = can.Message(arbitration_id=fid, data=data, is_extended_id=False)
            out.append(m)
            if r < 0.06:
                out.append(m)  # the same counter again: a duplicate
            elif r < 0.08:
                out.append(can.Message(arbitration_id=fid, data=data[: int(rng.integers(0, 8))], is_extended_id=False))
            elif r < 0.10:
                out.append(can.Message(arbitration_id=fid, data=data, is_extended_id=True))
            elif r < 0.12:
                out.append(can.Message(arbitration_id=int(rng.integers(0x600, 0x7FF)), data=bytes(rng.bytes(8)), is_extended_id=False))
            elif r < 0.13:
                cls = CAN_ERR_BUSOFF if rng.random() < 0.5 else CAN_ERR_RESTARTED
                out.append(can.Message(arbitration_id=cls, is_error_frame=True, data=bytes(8), is_extended_id=False))
    return out


@needs_kernel
def test_reading_the_socket_stores_and_counts_what_the_python_reference_does() -> None:
    """The same frames sent to two ingests, one reading its socket in C, one through python-can
    in Python: after every drain the store, the counters and bus_off are equal; the receive time
    is the kernel's stamp of each datagram (between its send and its drain)."""
    frames = mixed_frames(400, seed=7)
    links = {True: Link(), False: Link()}
    ings = {c: ingest(c) for c in links}
    assert ings[True].compiled and not ings[False].compiled
    try:
        rng = np.random.default_rng(1)
        i = 0
        drains = stamped = 0
        while i < len(frames):
            batch = frames[i : i + int(rng.integers(1, 40))]
            i += len(batch)
            frames_before = ings[True].store.frames.copy()
            t_sent_s = time.time()
            for link in links.values():
                for m in batch:
                    link.tx.send(m)
            got = {c: ings[c].drain(links[c].rx) for c in links}
            t_read_s = time.time()
            assert got[True] == got[False] == len(batch)
            a, b = ings[True], ings[False]
            assert a.counters.as_dict() == b.counters.as_dict() and a.bus_off == b.bus_off
            for f in STORE_FIELDS:
                np.testing.assert_array_equal(getattr(a.store, f), getattr(b.store, f), err_msg=f)
            updated = a.store.frames > frames_before  # the joints this batch stored a frame of
            rx_s = a.store.rx_time_s[updated]
            assert np.all((rx_s >= t_sent_s - 1e-6) & (rx_s <= t_read_s + 1e-6)), (rx_s, t_sent_s, t_read_s)
            stamped += int(updated.sum())
            drains += 1
        c = ings[True].counters
        assert drains > 20 and c.frames_decoded > 1500 and stamped > 500
        assert min(c.duplicate, c.counter_jumps, c.wrong_length, c.unknown_id, c.error_frames, c.bus_off_events) > 0, c
    finally:
        for link in links.values():
            link.close()


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "python"])
def test_the_receive_time_is_the_kernels_stamp_not_the_senders(compiled: bool) -> None:
    """A datagram's own time field (the sender's clock) is only the fallback for a socket
    without stamps: here it says 1000 s, and the frame is stored with the kernel's time."""
    if compiled and kernel.kernel_module is None:
        pytest.skip("drivers._ingest not built")
    tick, _ = SimulatedArm(load_config(DEFAULT_YAML)).tick()
    link, ing = Link(), ingest(compiled)
    try:
        t0_s = time.time()
        for fid, data in tick:
            link.tx._sock.send(_FRAME.pack(1000.0, fid, 0, len(data), data))
        assert ing.drain(link.rx) == len(tick) and ing.counters.frames_decoded == len(tick)
        assert np.all((ing.store.rx_time_s >= t0_s - 1e-6) & (ing.store.rx_time_s <= time.time())), ing.store.rx_time_s
    finally:
        link.close()


@needs_kernel
@pytest.mark.parametrize("busy", [False, True], ids=["asleep", "busy"])
@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "python"])
def test_wait_for_returns_on_the_last_joints_frame_or_at_the_deadline(compiled: bool, busy: bool) -> None:
    """A tick whose frames come 30 ms into the wait: 1, once every joint has one (not at the
    deadline); a tick missing a joint: 0 at the deadline, the others stored; a flood of unknown
    ids longer than max_frames_per_drain: 0 without waiting for the deadline."""
    cfg = load_config(DEFAULT_YAML)
    arm = SimulatedArm(cfg)
    link, ing = Link(), ingest(compiled)
    try:
        tick, _ = arm.tick()
        for fid, data in tick:
            ing.handle(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        before = ing.store.frames.copy()
        tick, _ = arm.tick()

        def send_later(frames: list[tuple[int, bytes]]) -> None:
            time.sleep(0.03)
            for fid, data in frames:
                link.tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

        sender = threading.Thread(target=send_later, args=(tick,))
        sender.start()
        t0 = time.monotonic_ns()
        got = ing.wait_for(link.rx, t0 + 5_000_000_000, before, busy)
        waited_s = (time.monotonic_ns() - t0) * 1e-9
        sender.join(5.0)
        assert got == 1 and 0.02 < waited_s < 4.0, (got, waited_s)
        assert np.all(ing.store.frames == before + 1)

        before = ing.store.frames.copy()
        tick, _ = arm.tick()
        for fid, data in tick[1:]:  # joint 0 stays silent
            link.tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        t0 = time.monotonic_ns()
        got = ing.wait_for(link.rx, t0 + 50_000_000, before, busy)
        waited_s = (time.monotonic_ns() - t0) * 1e-9
        assert got == 0 and waited_s >= 0.049, (got, waited_s)
        assert ing.store.frames[0] == before[0] and np.all(ing.store.frames[1:] == before[1:] + 1)

        ing.max_frames_per_drain = 50
        for k in range(60):
            link.tx.send(can.Message(arbitration_id=0x700 + k, data=bytes(8), is_extended_id=False))
        t0 = time.monotonic_ns()
        got = ing.wait_for(link.rx, t0 + 5_000_000_000, ing.store.frames.copy(), busy)
        assert got == 0 and (time.monotonic_ns() - t0) * 1e-9 < 4.0
        assert ing.counters.unknown_id == 50
    finally:
        link.close()


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "python"])
def test_a_closed_socket_or_a_datagram_that_is_no_frame_is_a_bus_error(compiled: bool) -> None:
    """Both ends the same way: -1 and one bus error, nothing raised, nothing stored."""
    if compiled and kernel.kernel_module is None:
        pytest.skip("drivers._ingest not built")
    for bad in (b"\x00" * 5, b"\x01" * 40):
        link, ing = Link(), ingest(compiled)
        try:
            link.tx._sock.send(bad)  # the raw link: a peer that sends no frame
            assert ing.drain(link.rx) == -1
            assert ing.counters.bus_errors == 1 and ing.counters.frames_received == 0
        finally:
            link.close()
    link, ing = Link(), ingest(compiled)
    link.rx.shutdown()  # its socket closed: fileno -1
    assert ing.drain(link.rx) == -1
    assert ing.wait_for(link.rx, time.monotonic_ns() + 10_000_000, ing.store.frames.copy(), False) == -1
    assert ing.counters.bus_errors == 2 and ing.counters.frames_received == 0
    link.tx.shutdown()


@needs_kernel
def test_where_the_kernel_is_not_used() -> None:
    """A tap (the recorder wants each can.Message): frames go through python-can, each decoded
    by the kernel, and the tap sees every one; python-can's in-process virtual bus: the same;
    PROPRIO_NO_KERNELS and kernel.reference(): the Python implementation."""
    cfg = load_config(DEFAULT_YAML)
    arm = SimulatedArm(cfg)
    link, ing = Link(), ingest(True)
    seen: list[can.Message] = []
    ing.tap = seen.append
    try:
        tick, _ = arm.tick()
        for fid, data in tick:
            link.tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        assert ing.drain(link.rx) == len(tick) == len(seen) and ing.counters.frames_decoded == len(tick)
        assert [m.arbitration_id for m in seen] == [fid for fid, _ in tick]
    finally:
        link.close()
    channel = f"ingest-kernel-{os.getpid()}"
    rx, tx = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    try:
        ing = ingest(True)
        tick, _ = arm.tick()
        for fid, data in tick:
            tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        deadline = time.monotonic() + 5.0
        while ing.counters.frames_decoded < len(tick) and time.monotonic() < deadline:
            ing.drain(rx)
        assert ing.counters.frames_decoded == len(tick) and ing._socket_of(rx) is None
    finally:
        rx.shutdown()
        tx.shutdown()
    with kernel.reference():
        assert not build.build_ingest(cfg).compiled
    assert build.build_ingest(cfg).compiled


@needs_kernel
def test_the_kernel_checks_its_construction() -> None:
    """Wrong arrays or specs raise at construction (a programming error, never per frame), and
    an object that was never initialized refuses to run instead of touching unbound memory."""
    k = kernel.kernel_module
    assert k is not None
    good = ingest(True)
    st = good.store
    arrays = [
        st.position_history,
        st.p_a_pa,
        st.p_b_pa,
        st.current_a,
        st.rx_time_s,
        st.counter,
        st.frames,
        st.status_bits,
        good.counters.values,
        np.zeros(1, np.int64),
    ]
    from proprio.drivers.ingest import _kernel_spec

    specs = [_kernel_spec(s) for s in good.specs]
    k.IngestKernel(specs, *arrays)  # as FrameIngest builds it
    with pytest.raises(TypeError, match="int64"):
        k.IngestKernel(specs, *arrays[:5], st.counter.astype(float), *arrays[6:])
    with pytest.raises(ValueError, match="joint in range"):
        k.IngestKernel([(*specs[0][:3], 99, *specs[0][4:])], *arrays)
    with pytest.raises(ValueError, match="signal plans"):
        k.IngestKernel([(*specs[0][:9], specs[0][9][:1])], *arrays)
    with pytest.raises(ValueError, match="signal plans"):  # a Python decoder, and plans too
        k.IngestKernel([(*specs[0][:10], lambda d: [])], *arrays)
    with pytest.raises(TypeError, match="callable"):
        k.IngestKernel([(*specs[0][:9], (), 3)], *arrays)

    def with_plan(i: int, field: int, value: object) -> list[tuple[object, ...]]:
        plans = list(specs[0][9])
        p = list(plans[i])
        p[field] = value
        plans[i] = tuple(p)
        return [(*specs[0][:9], tuple(plans), None)]

    with pytest.raises(ValueError, match="outside the 8-byte frame"):
        k.IngestKernel(with_plan(0, 0, 41), *arrays)  # a 24-bit signal from bit 41
    with pytest.raises(ValueError, match="low bits"):
        k.IngestKernel(with_plan(0, 1, 0b1011), *arrays)
    with pytest.raises(ValueError, match="float signal"):
        k.IngestKernel(with_plan(0, 6, 1), *arrays)  # float32, but 24 bits
    with pytest.raises(ValueError, match="length 0..64"):
        k.IngestKernel([(specs[0][0], specs[0][1], 65, *specs[0][3:])], *arrays)
    with pytest.raises(TypeError, match="not initialized"):
        k.IngestKernel.__new__(k.IngestKernel).drain(0, int(k.FMT_DGRAM), 1)


@pytest.mark.slow
def test_proprio_no_kernels_selects_the_python_ingest() -> None:
    import subprocess
    import sys

    from conftest import REPO

    code = "from proprio.core import build; from proprio.core.config import load_config; print(build.build_ingest(load_config('configs/grips6.yaml')).compiled)"
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=dict(os.environ, PROPRIO_NO_KERNELS="1"), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False"]


@needs_kernel
def test_only_the_message_the_plan_lacks_leaves_the_compiled_path(caplog: pytest.LogCaptureFixture) -> None:
    """A float signal (the plan decodes it, in C too) and a multiplexed message (cantools) in
    one ingest: the ingest is compiled, the multiplexed message alone is decoded in Python,
    called from the kernel, and one warning at construction names it and says why; its frames
    land in the store as the Python reference's do, frame by frame, garbage included."""
    import logging

    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st
    from test_properties import Reference, any_frame, rig

    r = rig("fallback")
    with caplog.at_level(logging.WARNING, logger="proprio.drivers.ingest"):
        ing = r.make()
    assert ing.compiled and ing.off_compiled.keys() == {"M_State"} and "multiplexed" in ing.off_compiled["M_State"]
    lines = [rec.getMessage() for rec in caplog.records if rec.name == "proprio.drivers.ingest"]
    assert len(lines) == 1 and "M_State" in lines[0] and "multiplexed" in lines[0] and "F_State" not in lines[0], lines
    assert not rig("fallback:python").make().compiled

    @settings(max_examples=150, deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow])
    @given(frames=st.lists(any_frame(r), max_size=30))
    def agree(frames: list[can.Message]) -> None:
        a, b, ref = r.make(), rig("fallback:python").make(), Reference(r)
        for m in frames:
            assert a.handle(m) == b.handle(m)
            ref.feed(m)
        assert a.counters.as_dict() == b.counters.as_dict() and a.bus_off == b.bus_off
        for f in STORE_FIELDS:
            np.testing.assert_array_equal(getattr(a.store, f), getattr(b.store, f), err_msg=f)
        ref.assert_matches(a)

    agree()


@needs_kernel
def test_a_decoder_that_raises_is_a_decode_error_and_an_interrupt_propagates() -> None:
    """The kernel's call into a Python decoder: an Exception is counted as a decode error
    (nothing stored, nothing raised), as in the Python ingest; what is no Exception
    (KeyboardInterrupt) propagates out of handle() and drain(), as it would from Python."""
    from proprio.drivers.ingest import _kernel_spec

    base = ingest(True)
    spec = base.specs[0]
    calls: list[bytes] = []

    def decode(data: bytes) -> list[float]:
        calls.append(data)
        if data[0] == 1:
            raise ValueError("cannot")
        if data[0] == 2:
            raise KeyboardInterrupt
        if data[0] == 3:
            return [0.0]  # the wrong number of values: a decode error
        if data[0] == 4:
            return [math.nan, 1.0e5, 2.0e5, 1.0, 0.0]  # a decoder that lets NaN through: a decode error still
        return [0.25, 1.0e5, 2.0e5, float(data[7] & 0xF), 0.0]

    st = type(base.store)(base.store.n, 8)
    counts = np.zeros(len(base.counters.values), np.int64)
    k = kernel.kernel_module.IngestKernel(
        [_kernel_spec(spec, decode)],
        st.position_history,
        st.p_a_pa,
        st.p_b_pa,
        st.current_a,
        st.rx_time_s,
        st.counter,
        st.frames,
        st.status_bits,
        counts,
        np.zeros(1, np.int64),
    )
    fid = spec.codec.frame_id
    assert k.handle(1.0, fid, False, False, False, bytes([0, 0, 0, 0, 0, 0, 0, 5])) == 0
    assert st.position_history[0, -1] == 0.25 and st.p_b_pa[0] == 2.0e5 and st.counter[0] == 5
    assert k.handle(1.0, fid, False, False, False, bytes([1] + [0] * 7)) == -1
    assert k.handle(1.0, fid, False, False, False, bytes([3] + [0] * 7)) == -1
    assert k.handle(1.0, fid, False, False, False, bytes([4] + [0] * 7)) == -1
    assert k.handle(1.0, fid, False, False, False, bytes([0] * 3)) == -1  # wrong length: the decoder is not called
    with pytest.raises(KeyboardInterrupt):
        k.handle(1.0, fid, False, False, False, bytes([2] + [0] * 7))
    assert len(calls) == 5 and st.frames[0] == 1 and np.isfinite(st.position_history).all()
    c = dict(zip(COUNTER_NAMES, counts.tolist()))
    assert c["decode_errors"] == 3 and c["wrong_length"] == 1 and c["frames_decoded"] == 1 and c["frames_received"] == 6
    link = Link()
    try:
        link.tx.send(can.Message(arbitration_id=fid, data=bytes([2] + [0] * 7), is_extended_id=False))
        with pytest.raises(KeyboardInterrupt):
            k.drain(link.rx.fileno(), int(kernel.kernel_module.FMT_DGRAM), 10)
    finally:
        link.close()


def _records(log: FrameLog) -> list[tuple[float, int, int, int, bytes]]:
    view, out, k = bytes(log.view()), [], 0
    while k < len(view):
        ts, fid, flags, dlc, dl = FRAME_RECORD.unpack_from(view, k)
        k += FRAME_RECORD.size
        out.append((ts, fid, flags, dlc, view[k : k + dl]))
        k += dl
    assert k == len(view) and len(out) == log.frames
    return out


@needs_kernel
def test_the_frame_log_holds_every_frame_read_as_the_python_path_packs_it() -> None:
    """A recorder's raw frames: the kernel packs what it reads from the socket; the Python
    path packs each message; the records agree (id, flags, dlc, data; the time each socket's
    own kernel stamp), the log grows from a tiny start, and the tap is not needed for it."""
    frames = mixed_frames(200, seed=11)
    links = {True: Link(), False: Link()}
    ings = {c: ingest(c) for c in links}
    logs = {c: FrameLog(capacity_bytes=64) for c in links}
    for c in links:
        ings[c].log = logs[c]
    assert ings[True].reads_socket(links[True].rx) and not ings[False].reads_socket(links[False].rx)
    try:
        t0_s = time.time()
        for link in links.values():
            for m in frames:
                link.tx.send(m)
        for c in links:
            assert ings[c].drain(links[c].rx) == len(frames)
        t1_s = time.time()
        got = {c: _records(logs[c]) for c in links}
        assert len(got[True]) == len(frames) and [r[1:] for r in got[True]] == [r[1:] for r in got[False]]
        assert [(m.arbitration_id, (1 if m.is_extended_id else 0) | (2 if m.is_error_frame else 0), bytes(m.data)) for m in frames] == [
            (r[1], r[2], r[4]) for r in got[True]
        ]
        assert all(t0_s - 1e-6 <= r[0] <= t1_s for c in links for r in got[c])
        assert len(logs[True].buf) > 64 and logs[True].not_logged == 0
        logs[True] = ings[True].log = FrameLog(capacity_bytes=64)  # room for two records
        held = logs[True].view()  # a view held: the log cannot grow; the frames are counted, and stored
        for m in frames[:50]:
            links[True].tx.send(m)
        ings[True].drain(links[True].rx)
        held.release()
        assert logs[True].frames == 2 and logs[True].not_logged == 48 and ings[True].counters.frames_received == len(frames) + 50
    finally:
        for link in links.values():
            link.close()
