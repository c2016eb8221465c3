"""Against the real kernel bus (SocketCAN vcan0), with real CAN tools as peers.

Run by ``tools/vcan-test`` (natively where vcan exists, otherwise in a Linux guest
under QEMU); deselected from the plain suite by the ``vcan`` marker.  Rates are
reduced: Python in the emulated guest is ~25x slower than on the host.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from conftest import DEFAULT_YAML, LOAD_SENSITIVE, REPO, Proc, free_port, vcan_overrides
from proprio.core import build
from proprio.core.config import load_config
from proprio.core.config.schema import Config
from proprio.drivers.bus import open_bus
from proprio.drivers.ingest import FrameIngest
from proprio.simulator.arm import SimulatedArm

pytestmark = pytest.mark.vcan


@pytest.fixture
def cfg(vcan: str) -> Config:
    return load_config(DEFAULT_YAML, vcan_overrides())


def drain_until(ingest: FrameIngest, bus: can.BusABC, n_frames: int, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while ingest.counters.frames_received < n_frames and time.monotonic() < deadline:
        if ingest.drain(bus) == 0:
            time.sleep(0.01)


def test_cansend_frames_decode_as_the_dbc_says(cfg: Config, vcan: str) -> None:
    ingest = build.build_ingest(cfg)
    rx = open_bus("socketcan", vcan, can_filters=ingest.can_filters())
    try:
        codec = ingest.specs[1].codec
        msg = codec.message  # cantools' own encoding of known physical values
        values = {s.name: 0 for s in msg.signals}
        values.update({"J2_Position": 0.75, "J2_PressureA": 1.25e7, "J2_PressureB": 3.0e6, "J2_Counter": 7, "J2_Status": 0})
        data = msg.encode(values, scaling=True)
        subprocess.run(["cansend", vcan, "7A0#0102030405060708"], check=True)  # not configured: filtered by the kernel
        subprocess.run(["cansend", vcan, f"{codec.frame_id:03X}#{data.hex().upper()}"], check=True)
        drain_until(ingest, rx, 1)
        time.sleep(0.2)
        ingest.drain(rx)
        c = ingest.counters
        assert c.frames_decoded == 1 and c.unknown_id == 0 and c.frames_received == 1, c
        st = ingest.store
        expect = msg.decode(data)
        assert st.position_history[1, -1] == pytest.approx(expect["J2_Position"], abs=1e-12)
        assert st.p_a_pa[1] == pytest.approx(expect["J2_PressureA"]) and st.p_b_pa[1] == pytest.approx(expect["J2_PressureB"])
        assert st.counter[1] == 7
    finally:
        rx.shutdown()


def test_candump_sees_the_simulator_frames_byte_identical(cfg: Config, vcan: str, tmp_path: Path) -> None:
    arm = SimulatedArm(cfg)
    dump = subprocess.Popen(["candump", "-L", vcan], stdout=subprocess.PIPE, text=True)
    tx = open_bus("socketcan", vcan)
    try:
        time.sleep(1.0)  # candump is listening
        sent: list[tuple[int, bytes]] = []
        for _ in range(5):
            frames, _truth = arm.tick()
            for fid, data in frames:
                tx.send(can.Message(arbitration_id=fid, is_extended_id=False, data=data))
                sent.append((fid, data))
        time.sleep(1.0)
    finally:
        tx.shutdown()
        dump.send_signal(signal.SIGINT)
        out, _ = dump.communicate(timeout=10)
    got = []
    for line in out.splitlines():  # "(1234.5678) vcan0 111#0011223344556677"
        fid, data = line.split()[2].split("#")
        got.append((int(fid, 16), bytes.fromhex(data)))
    assert got == sent
    # and each is exactly the DBC's encoding of the simulator's values (cantools decodes them back)
    for (fid, data), codec in zip(got[:6], arm.codecs):
        assert codec.message.frame_id == fid
        assert codec.message.encode(codec.message.decode(data), scaling=True) == data


def test_can_logger_recording_is_read_back(cfg: Config, vcan: str, tmp_path: Path) -> None:
    """python-can's own logger records the bus; the project's decoder reads the file."""
    log_file = tmp_path / "bus.log"
    logger = subprocess.Popen(
        [sys.executable, "-m", "can.logger", "-i", "socketcan", "-c", vcan, "-f", str(log_file)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    arm = SimulatedArm(cfg)
    tx = open_bus("socketcan", vcan)
    sent_q = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not log_file.exists():  # the logger opened its file
            time.sleep(0.2)
        time.sleep(1.0)
        for _ in range(10):
            frames, truth = arm.tick()
            sent_q.append(truth.q_rad.copy())
            for fid, data in frames:
                tx.send(can.Message(arbitration_id=fid, is_extended_id=False, data=data))
            time.sleep(0.01)
        time.sleep(1.0)
    finally:
        tx.shutdown()
        logger.send_signal(signal.SIGINT)
        logger.communicate(timeout=30)
    ingest = build.build_ingest(cfg)
    decoded_q = []
    for msg in can.LogReader(str(log_file)):
        ingest.handle(msg)
        if ingest.store.frames.min() > len(decoded_q):
            decoded_q.append(ingest.store.position_history[:, -1].copy())
    assert ingest.counters.frames_decoded == 60 and ingest.counters.dropped() == 0 and ingest.counters.frames_lost == 0
    assert len(decoded_q) == 10
    for q_dec, q_true in zip(decoded_q, sent_q):
        assert np.allclose(q_dec, q_true, atol=2 * np.pi / 2**20)


def test_kernel_filters_and_error_frames(cfg: Config, vcan: str) -> None:
    ingest = build.build_ingest(cfg)
    rx = open_bus("socketcan", vcan, can_filters=ingest.can_filters())
    tx = open_bus("socketcan", vcan)
    try:
        arm = SimulatedArm(cfg)
        frames, _ = arm.tick()
        for k in range(50):
            tx.send(can.Message(arbitration_id=0x600 + k, is_extended_id=False, data=bytes(8)))
        for fid, data in frames:
            tx.send(can.Message(arbitration_id=fid, is_extended_id=False, data=data))
        tx.send(can.Message(arbitration_id=0x20000004, is_extended_id=True, is_error_frame=True, data=bytes(8)))
        drain_until(ingest, rx, 7)
        time.sleep(0.2)
        ingest.drain(rx)
        c = ingest.counters
        assert c.unknown_id == 0, "ids outside the config must never reach Python"
        assert c.frames_decoded == 6 and c.error_frames == 1
    finally:
        rx.shutdown()
        tx.shutdown()


def test_flood_of_unrelated_ids_does_not_stall_decoding(cfg: Config, vcan: str) -> None:
    """cangen floods the bus at the highest rate it can while the joint frames flow."""
    ingest = build.build_ingest(cfg)
    rx = open_bus("socketcan", vcan, can_filters=ingest.can_filters())
    tx = open_bus("socketcan", vcan)
    flood = subprocess.Popen(["cangen", vcan, "-g", "0", "-I", "6A5", "-L", "8", "-D", "r", "-p", "1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    arm = SimulatedArm(cfg)
    try:
        time.sleep(0.5)
        for _ in range(50):
            frames, _ = arm.tick()
            for fid, data in frames:
                tx.send(can.Message(arbitration_id=fid, is_extended_id=False, data=data))
            ingest.drain(rx)
            time.sleep(0.005)
        deadline = time.monotonic() + 10
        while ingest.counters.frames_decoded < 300 and time.monotonic() < deadline:
            ingest.drain(rx)
            time.sleep(0.01)
    finally:
        flood.send_signal(signal.SIGINT)
        flood.communicate(timeout=10)
        rx.shutdown()
        tx.shutdown()
    c = ingest.counters
    assert c.frames_decoded == 300 and c.frames_lost == 0 and c.unknown_id == 0, c


def test_the_compiled_ingest_reads_socketcan_as_the_python_reference_does(cfg: Config, vcan: str) -> None:
    """Two ingests on their own sockets of vcan0 see the same frames: one reading its socket in
    C (drivers/_ingest.c: struct can_frame, the SO_TIMESTAMPNS stamp), one through python-can
    in Python.  Joint frames, lost and repeated counters, unknown, 29-bit, short, remote and
    error frames: the store, the counters and bus_off are equal (the receive stamps to 1 ms:
    each socket reads its own copy of the frame)."""
    from proprio.drivers import kernel
    from proprio.drivers.ingest import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED

    if kernel.kernel_module is None:
        pytest.skip("drivers._ingest not built")
    base = build.build_ingest(cfg)
    ings = {c: FrameIngest(specs=base.specs, store=type(base.store)(base.store.n, base.store.position_history.shape[1]), compiled=c) for c in (True, False)}
    buses = {c: open_bus("socketcan", vcan) for c in ings}  # no kernel filters: every frame reaches both
    tx = open_bus("socketcan", vcan)
    try:
        arm = SimulatedArm(cfg)
        rng = np.random.default_rng(3)
        sent = 0
        for k in range(60):
            tick, _ = arm.tick()
            for fid, data in tick:
                r = rng.random()
                if r < 0.05:
                    continue  # lost
                msgs = [can.Message(arbitration_id=fid, is_extended_id=False, data=data)]
                if r < 0.10:
                    msgs.append(msgs[0])  # duplicate
                elif r < 0.15:
                    msgs.append(can.Message(arbitration_id=fid, is_extended_id=False, data=data[:5]))
                elif r < 0.20:
                    msgs.append(can.Message(arbitration_id=fid, is_extended_id=True, data=data))
                elif r < 0.25:
                    msgs.append(can.Message(arbitration_id=fid, is_extended_id=False, is_remote_frame=True, dlc=8))
                elif r < 0.30:
                    msgs.append(can.Message(arbitration_id=0x6F0, is_extended_id=False, data=bytes(8)))
                for m in msgs:
                    tx.send(m)
                sent += len(msgs)
            if k in (20, 40):
                tx.send(can.Message(arbitration_id=CAN_ERR_BUSOFF if k == 20 else CAN_ERR_RESTARTED, is_error_frame=True, data=bytes(8)))
                sent += 1
            for c, ing in ings.items():
                drain_until(ing, buses[c], sent)
            a, b = ings[True], ings[False]
            assert a.counters.as_dict() == b.counters.as_dict() and a.bus_off == b.bus_off, (a.counters, b.counters)
            for f in ("position_history", "p_a_pa", "p_b_pa", "current_a", "counter", "frames", "status_bits"):
                np.testing.assert_array_equal(getattr(a.store, f), getattr(b.store, f), err_msg=f)
            np.testing.assert_allclose(a.store.rx_time_s, b.store.rx_time_s, rtol=0, atol=1e-3)
        c = ings[True].counters
        assert c.frames_received == sent and c.frames_decoded > 250
        assert min(c.duplicate, c.counter_jumps, c.wrong_length, c.unknown_id, c.remote_frames, c.error_frames, c.bus_off_events) > 0, c
    finally:
        for bus in (*buses.values(), tx):
            bus.shutdown()


def _ip(*args: str) -> None:
    subprocess.run(["ip", "link", "set", *args], check=True)


class DaemonOnVcan:
    """The daemon (in this process) reading vcan0 while a thread plays the arm on it;
    ``silent`` frame ids are not sent (a joint that stopped)."""

    def __init__(self, cfg: Config, vcan: str) -> None:
        from proprio.gateway.daemon import Gateway

        self.cfg = cfg
        self.lines: list[str] = []
        self.gw = Gateway(cfg, listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[], embed_sim=False, status_sink=self.lines.append)
        self.arm = SimulatedArm(cfg)
        self.tx = open_bus("socketcan", vcan)
        self.silent: set[int] = set()
        self.stop = threading.Event()
        self.player = threading.Thread(target=self._play, daemon=True)
        self.runner = threading.Thread(target=self.gw.run, daemon=True)

    def _play(self) -> None:
        while not self.stop.is_set():
            frames, _ = self.arm.tick()
            for fid, data in frames:
                if fid in self.silent:
                    continue
                try:
                    self.tx.send(can.Message(arbitration_id=fid, is_extended_id=False, data=data))
                except can.CanError:
                    pass
            time.sleep(1.0 / self.cfg.simulator.frame_rate_hz)

    def __enter__(self) -> DaemonOnVcan:
        self.gw.start()
        self.player.start()
        self.runner.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.gw.request_stop()
        self.runner.join(10)
        self.player.join(5)
        self.tx.shutdown()
        self.gw.close()

    def wait(self, pred: Callable[[], Any], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pred():
                return
            time.sleep(0.02)
        raise AssertionError(f"timed out waiting for {what}; flags {self.gw.last_flags}, status {self.lines[-1:]}")


def test_interface_down_is_a_bus_fault_and_recovers(cfg: Config, vcan: str) -> None:
    """`ip link set vcan0 down` → bus_fault and invalid outputs, the daemon keeps
    cycling and reporting; `up` → it reopens by itself and is valid again."""
    from proprio.estimator.quality import Flags

    try:
        with DaemonOnVcan(cfg, vcan) as d:
            gw = d.gw
            d.wait(lambda: bool(gw.last_flags & Flags.VALID), 60.0, "valid output")
            _ip(vcan, "down")
            t_down = time.monotonic()
            d.wait(lambda: bool(gw.last_flags & Flags.BUS_FAULT), 5.0, "bus fault")
            detect_s = time.monotonic() - t_down
            # the monitor checks the interface every 50 ms (docs/deployment.md: ≤ 50 ms); the
            # emulated guest runs Python ~25× slower, so the bound is 2 s, not the wait's 5 s
            assert detect_s < 2.0, f"bus fault detected {detect_s * 1e3:.0f} ms after the interface went down"
            assert not gw.last_flags & Flags.VALID
            n_status, cycles = len(d.lines), gw.stats.cycles
            time.sleep(1.5)
            assert gw.stats.cycles > cycles and len(d.lines) > n_status, "the daemon keeps cycling and reporting"
            assert gw.bus_fault
            _ip(vcan, "up")
            d.wait(lambda: bool(gw.last_flags & Flags.VALID), 30.0, "recovery")
            assert gw.bus_reopens >= 1
            print(f"bus fault detected {detect_s * 1e3:.0f} ms after the interface went down")
    finally:
        subprocess.run(["ip", "link", "set", vcan, "up"])


def test_bus_off_error_frame_and_a_silent_joint_over_vcan(cfg: Config, vcan: str) -> None:
    """A bus-off error frame from the kernel bus → bus_fault until a "restarted" error frame;
    a joint whose frames stop → stale_joint naming it; both recover by themselves."""
    from proprio.drivers.ingest import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED
    from proprio.estimator.quality import Flags

    err_flag = 0x20000000  # CAN_ERR_FLAG in the raw can_id

    def error_frame(cls: int) -> can.Message:
        return can.Message(arbitration_id=err_flag | cls, is_extended_id=True, is_error_frame=True, data=bytes(8))

    with DaemonOnVcan(cfg, vcan) as d:
        gw = d.gw
        d.wait(lambda: bool(gw.last_flags & Flags.VALID), 60.0, "valid output")
        ids = {s.codec.frame_id for s in gw.ingest.specs}
        d.silent |= ids  # a controller in bus-off receives nothing
        time.sleep(0.2)
        d.tx.send(error_frame(CAN_ERR_BUSOFF))
        d.wait(lambda: gw.ingest.bus_off and bool(gw.last_flags & Flags.BUS_FAULT), 5.0, "bus-off")
        assert gw.ingest.counters.bus_off_events == 1 and not gw.last_flags & Flags.VALID
        d.silent -= ids
        d.tx.send(error_frame(CAN_ERR_RESTARTED))
        d.wait(lambda: not gw.ingest.bus_off and bool(gw.last_flags & Flags.VALID), 30.0, "recovery after restart")
        j = 2
        d.silent.add(gw.ingest.specs[j].codec.frame_id)
        d.wait(lambda: bool(gw.last_flags & Flags.STALE_JOINT) and gw.pipeline.mask == 1 << j, 5.0, "the silent joint named")
        assert gw.status()["faulty_joints"] == [cfg.joints[j].name]
        d.silent.clear()
        d.wait(lambda: bool(gw.last_flags & Flags.VALID) and gw.pipeline.mask == 0, 30.0, "recovery when it speaks again")


@LOAD_SENSITIVE
def test_short_soak_over_vcan(vcan: str, tmp_path: Path, request: pytest.FixtureRequest) -> None:
    """`proprio sim` plays the arm on vcan0, `proprio run --no-sim` reads it over socketcan in
    another process, and the wrench arrives over Zenoh in the soak's: tools/soak with a
    separate simulator on vcan0, at the guest's reduced rate."""
    from conftest import vcan_overrides

    sets = [f"{k}={__import__('json').dumps(v)}" for k, v in vcan_overrides().items() if not k.startswith("can.")]
    sets += [f"can.{k.split('.', 1)[1]}={v}" for k, v in vcan_overrides().items() if k.startswith("can.") and k not in ("can.interface", "can.channel")]
    args = [
        sys.executable,
        str(REPO / "tools" / "soak"),
        "--bus",
        "socketcan",
        "--channel",
        vcan,
        "--duration",
        f"{request.config.getoption('--vcan-soak-s'):g}",
        "--start-timeout",
        "240",
        "--json",
        str(tmp_path / "soak.json"),
    ]
    for s in sets:
        args += ["--set", s]
    r = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=600 + 2 * request.config.getoption("--vcan-soak-s"))
    print(r.stdout[-3000:])  # the figures, in the log (-rA) of a long run
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    res = __import__("json").loads((tmp_path / "soak.json").read_text())
    assert res["ok"] and res["exceptions"] == 0
    assert res["frames"]["frames_decoded"] > 500 and res["frames"]["unknown_id"] == 0
    assert res["exit_codes"] == {"sim": 0, "gateway": 0}, res["exit_codes"]
    pub = res["published"]  # the subscriber saw the sequence advance over the run: 100 Hz configured, the emulated guest is slow
    assert pub["cycles"] > 500 and pub["received_seq_span"] > 0.2 * pub["cycles"], pub


def test_ingest_rate_over_vcan_is_reported(cfg: Config, vcan: str) -> None:
    """`proprio bench perf`'s ingest phase on the kernel bus (reported separately from the host's
    virtual bus): a sender thread and the drain at the guest daemon's 100 Hz, kernel filters on.  In the emulated guest
    the figure says little about a real PC (Python runs ~25x slower), so only correctness is
    asserted: the lowest rate decodes every frame with no loss; every rate's figures are
    printed (the CI log) for the README."""
    import json

    from proprio.bench.perf import ingest_rate

    rows = [ingest_rate(cfg, fps, 2.0, "socketcan", vcan, drain_hz=cfg.gateway.rate_hz) for fps in (250, 1000, 4000)]  # the guest's daemon rate (100 Hz)
    for r in rows:
        r["zero_loss"] = r["lost"] == 0 and r["frames_lost"] == 0 and r["dropped"] == 0
    print("vcan ingest (guest): " + json.dumps(rows))
    first = rows[0]
    assert first["sent"] > 0 and first["decoded"] == first["sent"] and first["frames_lost"] == 0 and first["dropped"] == 0, first


def test_command_path_closes_the_loop_over_vcan(vcan: str, spawn: Callable[..., Proc], write_config: Callable[..., Path], tmp_path: Path) -> None:
    """The command path over the kernel bus, in separate processes: a haptic master (this
    process, authenticated) commands the tip 2 cm sideways (+y: the scripted trajectory stays
    at y = 0, so only the commands can take it there); `proprio run --no-sim` validates it and
    sends set point frames on vcan0; `proprio sim` follows them; the daemon's measured joint
    state (decoded from vcan0) shows the tip there; when the master stops, the set point holds."""
    from conftest import write_client_auth, write_usrpwd
    from proprio.core.client import GatewayClient
    from proprio.core.wire import CMD_POSE, CommandEncoder
    from proprio.gateway.command import mapping_from_config

    daemon_auth = write_usrpwd(tmp_path, {"haptic": "haptic-secret"})
    haptic = write_client_auth(tmp_path, "haptic", "haptic-secret")
    path = write_config(
        {**vcan_overrides(), "gateway.command.enabled": True, "gateway.zenoh.config_file": str(daemon_auth), "gateway.command.limits.timeout_ms": 2000.0}
    )
    cfg = load_config(path)
    robot = build.build_plant_robot(cfg)
    mapping = mapping_from_config(cfg)
    ep = f"tcp/127.0.0.1:{free_port()}"
    gw = spawn("run", "--no-sim", "--config", str(path), "--listen", ep)
    sim = spawn("sim", "--config", str(path), "--listen", f"tcp/127.0.0.1:{free_port()}")
    c = GatewayClient([ep], "proprio/grips6", joints=True, connect_timeout_s=180.0, zenoh_config=haptic)
    data = robot.new_data()

    def tip() -> np.ndarray | None:
        with c._lock:
            js = c.joint_states[-1] if c.joint_states else None
        if js is None or not js.flags & 1:
            return None
        robot.forward_kinematics(data, js.arrays[0])
        return data.oMf[robot.tip_frame_id].translation.copy()

    try:
        deadline = time.monotonic() + 180.0
        while time.monotonic() < deadline and tip() is None:
            assert gw.p.poll() is None and sim.p.poll() is None, "a process died"
            time.sleep(0.2)
        x0 = tip()
        assert x0 is not None, "no valid joint state over Zenoh"
        target = x0 + np.array([0.0, 0.02, 0.0])
        pub = c.session.declare_publisher("proprio/grips6/command")
        enc = CommandEncoder(CMD_POSE)
        reached = None
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            now = time.time_ns()
            pub.put(enc.pack(mapping.master_position_m(target), now, now))
            x = tip()
            if x is not None and np.linalg.norm(x - target) < 0.005:
                reached = x
                break
            time.sleep(0.05)
        assert reached is not None, (tip(), target, c.status(10.0))

        def status_where(pred: Callable[[dict[str, Any]], bool], what: str) -> dict[str, Any]:
            """A status snapshot (the monitor's, once per status period) for which pred holds."""
            until = time.monotonic() + 60.0
            while time.monotonic() < until:
                s = c.status(10.0)
                if s is not None and pred(s):
                    return s
                time.sleep(0.2)
            raise AssertionError(f"no status with {what}: {c.status(10.0)}")

        st = status_where(lambda s: s["command"]["accepted"] > 0 and s["command"]["frames_sent"] > 0, "commands accepted and set points sent")
        assert st["command"]["rejected_total"] == 0, st["command"]
        # the master stops: the command goes stale, the set point holds, the tip stays
        status_where(lambda s: s["command"]["state"] == "holding", "the stale command held")
        time.sleep(1.0)
        x_held = tip()
        assert x_held is not None and np.linalg.norm(x_held - target) < 0.01, (x_held, target)
        pub.undeclare()
        # over the whole run, not only up to the first accepted command: every command the
        # master sent was accepted (the reasons counted, in the log, if one was not)
        final = c.status(10.0)
        assert final is not None
        print("vcan command path (guest): " + __import__("json").dumps(final["command"]))
        assert final["command"]["rejected_total"] == 0, final["command"]
    finally:
        c.close()
    for p in (sim, gw):
        rc, _, out = p.stop(signal.SIGTERM, timeout_s=30.0)
        assert rc == 0, out
