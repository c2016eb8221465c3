"""The ingest: decodes configured frames into the store; counts and drops the rest, never raises."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import DEFAULT_YAML
from proprio.core import build
from proprio.core.config import load_config
from proprio.drivers.bus import open_bus
from proprio.drivers.ingest import FrameIngest

TWO_PI_OVER_2_20 = 2 * math.pi / 2**20


@pytest.fixture
def ingest() -> FrameIngest:
    return build.build_ingest(load_config(DEFAULT_YAML))


def frame(
    ingest: FrameIngest, joint: int, counter: int, position_rad: float = 0.5, p_a_pa: float = 1.0e7, p_b_pa: float = 2.0e6, t: float = 1.0
) -> can.Message:
    codec = ingest.specs[joint].codec
    n = codec.signal_names
    data = codec.encode({n[0]: position_rad, n[1]: p_a_pa, n[2]: p_b_pa, n[3]: counter})
    return can.Message(arbitration_id=codec.frame_id, is_extended_id=False, data=data, timestamp=t)


def test_good_frame_lands_in_the_store(ingest: FrameIngest) -> None:
    ingest.handle(frame(ingest, 1, 3, position_rad=0.5, p_a_pa=1.0e7, p_b_pa=2.0e6, t=12.5))
    st_ = ingest.store
    assert st_.position_history[1, -1] == pytest.approx(0.5, abs=TWO_PI_OVER_2_20)
    assert st_.p_a_pa[1] == pytest.approx(1.0e7, abs=500) and st_.p_b_pa[1] == pytest.approx(2.0e6, abs=500)
    assert st_.counter[1] == 3 and st_.rx_time_s[1] == 12.5 and st_.frames[1] == 1
    assert ingest.counters.frames_decoded == 1 and ingest.counters.dropped() == 0


def test_unknown_id_counted_and_dropped(ingest: FrameIngest) -> None:
    ingest.handle(can.Message(arbitration_id=0x7A0, is_extended_id=False, data=bytes(8)))
    good = frame(ingest, 0, 0)
    ingest.handle(can.Message(arbitration_id=good.arbitration_id, is_extended_id=True, data=good.data))  # same number, 29-bit
    assert ingest.counters.unknown_id == 2
    assert ingest.store.frames.sum() == 0


def test_wrong_length_counted_and_dropped(ingest: FrameIngest) -> None:
    good = frame(ingest, 0, 0)
    for n in (0, 7):
        ingest.handle(can.Message(arbitration_id=good.arbitration_id, is_extended_id=False, data=bytes(good.data[:n]), dlc=n))
    assert ingest.counters.wrong_length == 2
    assert ingest.store.frames[0] == 0


def test_error_and_remote_frames_counted(ingest: FrameIngest) -> None:
    ingest.handle(can.Message(is_error_frame=True, arbitration_id=0x20000004, is_extended_id=True))
    ingest.handle(can.Message(arbitration_id=0x111, is_remote_frame=True, dlc=8, is_extended_id=False))
    assert ingest.counters.error_frames == 1 and ingest.counters.remote_frames == 1
    assert ingest.store.frames.sum() == 0


def test_duplicate_dropped_and_counter_jump_counted(ingest: FrameIngest) -> None:
    ingest.handle(frame(ingest, 2, 5, position_rad=0.1))
    ingest.handle(frame(ingest, 2, 5, position_rad=0.9))  # same counter again: a duplicate
    assert ingest.counters.duplicate == 1
    assert ingest.store.position_history[2, -1] == pytest.approx(0.1, abs=1e-5)
    ingest.handle(frame(ingest, 2, 9, position_rad=0.2))  # 6, 7, 8 lost
    assert ingest.counters.counter_jumps == 1 and ingest.counters.frames_lost == 3
    assert ingest.store.position_history[2, -1] == pytest.approx(0.2, abs=1e-5)  # fresh data is kept
    ingest.handle(frame(ingest, 2, 10))
    ingest.handle(frame(ingest, 2, 15))
    ingest.handle(frame(ingest, 2, 0))  # wrap-around 15 → 0 is in sequence
    assert ingest.counters.counter_jumps == 2 and ingest.counters.frames_lost == 7


def test_virtual_bus_drain_under_unrelated_traffic(ingest: FrameIngest) -> None:
    """Unrelated ids interleaved with the joint frames must not stall one cycle's drain."""
    channel = "proprio-test-ingest"
    rx = open_bus("virtual", channel, can_filters=ingest.can_filters())
    tx = open_bus("virtual", channel)
    try:
        for k in range(5):
            for j in range(6):
                tx.send(frame(ingest, j, k, position_rad=0.01 * k))
            tx.send(can.Message(arbitration_id=0x500 + k, is_extended_id=False, data=bytes(8)))  # unrelated traffic
        n = ingest.drain(rx)
        assert n == 35, "one drain reads everything waiting"
        assert ingest.counters.frames_decoded == 30 and ingest.counters.unknown_id == 5
        assert np.allclose(ingest.store.position_history[:, -1], 0.04, atol=1e-5)
        assert ingest.drain(rx) == 0
    finally:
        rx.shutdown()
        tx.shutdown()


class BrokenBus(can.BusABC):
    """A python-can bus whose every receive raises (an interface gone down)."""

    def __init__(self) -> None:
        super().__init__(channel="x")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise can.CanOperationError("interface went down")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass


def test_bus_that_raises_is_counted(ingest: FrameIngest) -> None:
    bus = BrokenBus()
    assert ingest.drain(bus) == -1
    assert ingest.counters.bus_errors == 1
    bus.shutdown()


@pytest.mark.parametrize("busy", [False, True], ids=["asleep", "busy"])
def test_wait_for_returns_when_every_joint_has_a_new_frame(ingest: FrameIngest, busy: bool) -> None:
    """`wait_for` (the phase-locked cycle's wait): asleep in the bus's receive, or polling it
    (yielding the GIL: the sender here is a thread), handling frames as they arrive; returns 1
    the moment the last joint's new frame is in, 0 at its deadline when one joint stays silent
    (not before), -1 when the bus raises; a flood is bounded."""
    import threading
    import time

    channel = f"proprio-test-wait-for-{busy}"
    rx = open_bus("virtual", channel)
    tx = open_bus("virtual", channel)
    try:
        before = ingest.store.frames.copy()

        def send_late(joints: range, delay_s: float, counter: int) -> None:
            time.sleep(delay_s)
            for j in joints:
                tx.send(frame(ingest, j, counter))
            tx.send(can.Message(arbitration_id=0x500, is_extended_id=False, data=bytes(8)))  # after the set: not waited for

        th = threading.Thread(target=send_late, args=(range(6), 0.05, 1))
        t0 = time.monotonic()
        cpu0 = time.thread_time()
        th.start()
        assert ingest.wait_for(rx, time.monotonic_ns() + 2_000_000_000, before, busy) == 1
        waited_s, cpu_s = time.monotonic() - t0, time.thread_time() - cpu0
        th.join()
        assert 0.045 < waited_s < 1.0, waited_s  # woken by the frames, long before the deadline
        if not busy:
            assert cpu_s < 0.5 * waited_s, (cpu_s, waited_s)  # asleep while waiting, not spinning
        assert (ingest.store.frames == before + 1).all() and ingest.counters.unknown_id == 0
        assert rx.recv(1.0) is not None, "the frame after the complete set stays for the cycle's drain"
        # one joint silent: 0 at the deadline, having taken the others
        before = ingest.store.frames.copy()
        th = threading.Thread(target=send_late, args=(range(5), 0.0, 2))
        th.start()
        t0 = time.monotonic()
        assert ingest.wait_for(rx, time.monotonic_ns() + 100_000_000, before, busy) == 0
        assert time.monotonic() - t0 >= 0.099
        th.join()
        assert list(ingest.store.frames - before) == [1, 1, 1, 1, 1, 0]
        # a flood of unrelated frames: bounded, the cycle runs
        ingest.max_frames_per_drain = 50
        for _ in range(60):
            tx.send(can.Message(arbitration_id=0x600, is_extended_id=False, data=bytes(8)))
        assert ingest.wait_for(rx, time.monotonic_ns() + 2_000_000_000, ingest.store.frames.copy(), busy) == 0
    finally:
        rx.shutdown()
        tx.shutdown()

    bus = BrokenBus()
    errors = ingest.counters.bus_errors
    assert ingest.wait_for(bus, time.monotonic_ns() + 1_000_000_000, ingest.store.frames.copy(), busy) == -1
    assert ingest.counters.bus_errors == errors + 1
    bus.shutdown()


@pytest.mark.slow
@pytest.mark.compute  # no process, no clock: with the compute tier, two at a time
@settings(max_examples=400, deadline=None)
@given(arb=st.sampled_from([0x111, 0x112, 0x116, 0x000, 0x7FF, 0x1FFFFFFF]), ext=st.booleans(), data=st.binary(max_size=8), remote=st.booleans())
def test_hostile_frames_never_raise(arb: int, ext: bool, data: bytes, remote: bool) -> None:
    ing = build.build_ingest(load_config(DEFAULT_YAML))
    if not ext:
        arb &= 0x7FF
    ing.handle(can.Message(arbitration_id=arb, is_extended_id=ext, data=data, is_remote_frame=remote, dlc=len(data)))
    c = ing.counters
    assert c.frames_received == 1
    assert c.frames_decoded + c.dropped() == 1
    assert np.isfinite(ing.store.position_history).all()
