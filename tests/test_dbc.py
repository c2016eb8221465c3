"""The fast DBC codec equals cantools on random frames; the simulator's frames round-trip."""

from __future__ import annotations

import random
from pathlib import Path

import cantools
import numpy as np
import pytest

from proprio.core.build import build_codecs
from proprio.core.config import default_config_path, load_config
from proprio.drivers.dbc import MessageCodec, load_dbc

RANDOM_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 100 MixedLE: 8 A
 SG_ a : 0|12@1- (0.5,-3) [0|0] "" B
 SG_ b : 12|1@1+ (1,0) [0|1] "" B
 SG_ c : 13|19@1+ (0.001,10) [0|0] "" B
 SG_ d : 32|32@1- (1e-06,0) [0|0] "" B
BO_ 2147483848 BigEndianExt: 8 A
 SG_ e : 7|16@0- (0.01,0) [0|0] "" B
 SG_ f : 23|4@0+ (1,0) [0|0] "" B
 SG_ g : 19|12@0+ (2,1) [0|0] "" B
 SG_ h : 39|32@0- (1,0) [0|0] "" B
BO_ 300 Short: 3 A
 SG_ i : 0|7@1+ (1,0) [0|0] "" B
 SG_ j : 7|17@1- (0.25,0) [0|0] "" B
"""


def _check_equal(db: object, rng: random.Random, frames: int = 2000) -> None:
    for msg in db.messages:  # type: ignore[attr-defined]
        codec = MessageCodec(msg, [s.name for s in msg.signals])
        assert not codec.fallback
        for _ in range(frames):
            data = bytes(rng.getrandbits(8) for _ in range(msg.length))
            ref = msg.decode(data, decode_choices=False, scaling=True)
            got = codec.decode(data)
            for name, v in zip(codec.signal_names, got):
                assert v == pytest.approx(float(ref[name]), rel=1e-12, abs=1e-12), (msg.name, name, data.hex())


@pytest.mark.slow
def test_fast_decoder_equals_cantools_on_project_dbc() -> None:
    cfg = load_config(default_config_path())
    _check_equal(load_dbc(cfg.can.dbc), random.Random(1))


def test_fast_decoder_equals_cantools_on_mixed_endianness(tmp_path: Path) -> None:
    p = tmp_path / "mixed.dbc"
    p.write_text(RANDOM_DBC)
    _check_equal(cantools.database.load_file(str(p), strict=True), random.Random(2))


def test_fast_encoder_equals_cantools(tmp_path: Path) -> None:
    p = tmp_path / "mixed.dbc"
    p.write_text(RANDOM_DBC)
    db = cantools.database.load_file(str(p), strict=True)
    rng = random.Random(3)
    for msg in db.messages:
        codec = MessageCodec(msg, [s.name for s in msg.signals])
        for _ in range(500):
            data = bytes(rng.getrandbits(8) for _ in range(msg.length))
            phys = msg.decode(data, decode_choices=False, scaling=True)
            assert codec.encode(phys) == bytes(msg.encode(phys, scaling=True)) == data


def test_simulator_frames_round_trip() -> None:
    """Frames the simulator encodes decode (fast codec and cantools alike) to the sensor values, within one quantum."""
    from proprio.simulator.arm import SimulatedArm

    cfg = load_config(default_config_path())
    arm = SimulatedArm(cfg)
    codecs = build_codecs(cfg)
    db = load_dbc(cfg.can.dbc)
    for _ in range(50):
        frames, truth = arm.tick()
        for i, ((fid, data), codec, j) in enumerate(zip(frames, codecs, cfg.joints)):
            ref = db.get_message_by_frame_id(fid).decode(data, decode_choices=False)
            got = dict(zip(codec.signal_names, codec.decode(data)))
            for k, v in got.items():
                assert v == pytest.approx(float(ref[k]), abs=1e-9)
            quantum = codec.message.get_signal_by_name(j.signals.position).scale
            assert abs(got[j.signals.position] - truth.q_rad[i]) <= 0.5 * quantum + 1e-12
    # pressures encode the actuator torque: decoded Δp·D is the torque within noise + quantization
    d = cfg.joints[0].actuator.displacement_m3_per_rad  # type: ignore[union-attr]
    frames, truth = arm.tick()
    vals = dict(zip(codecs[0].signal_names, codecs[0].decode(frames[0][1])))
    tau = (vals["J1_PressureA"] - vals["J1_PressureB"]) * d
    assert abs(tau - truth.tau_act_nm[0]) < 6 * np.sqrt(2) * cfg.simulator.sensors.pressure_noise_pa * d + 2 * 500 * d


def test_a_layout_no_path_can_handle_is_a_signal_error_naming_the_signal() -> None:
    """Refused at construction, naming the signal (the config layer names its key): a signal
    outside its frame (a DBC cantools loaded without strict checks), a frame over 64 bytes,
    configured signals on two multiplexer pages; and for the encoder a zero scale and a
    float counter.  A Motorola, float or CAN FD layout is no error."""
    from cantools.database.can import Message, Signal
    from cantools.database.conversion import BaseConversion

    from proprio.drivers.dbc import FrameEncoder, SignalError

    def error(make: object) -> SignalError:
        with pytest.raises(SignalError) as ei:
            make()  # type: ignore[operator]
        return ei.value

    loose = Message(1, "Loose", 2, [Signal("a", 0, 8), Signal("b", 12, 8)], strict=False)
    assert error(lambda: MessageCodec(loose, ["a"])).signal == "b"
    assert error(lambda: MessageCodec(Message(2, "Long", 72, [Signal("a", 0, 8)], strict=False), ["a"])).signal is None
    mux = Message(
        3,
        "Mux",
        8,
        [
            Signal("m", 0, 8, is_multiplexer=True),
            Signal("p", 8, 16, multiplexer_ids=[0], multiplexer_signal="m"),
            Signal("q", 8, 16, multiplexer_ids=[1], multiplexer_signal="m"),
        ],
        strict=True,
    )
    assert error(lambda: MessageCodec(mux, ["p", "q"])).signal == "q"
    assert MessageCodec(mux, ["m", "p"]).fallback
    assert error(lambda: FrameEncoder(MessageCodec(mux, ["p"]), [("p", 0, 0.0, 1.0)])).signal is None
    sp = Message(
        4,
        "Set",
        12,
        [
            Signal("pos", 7, 24, byte_order="big_endian", conversion=BaseConversion.factory(0.0, 1.0)),
            Signal("f", 32, 32, conversion=BaseConversion.factory(is_float=True)),
            Signal("c", 64, 4),
        ],
        is_fd=True,
        strict=True,
    )
    codec = MessageCodec(sp, ["pos", "f"])
    assert error(lambda: FrameEncoder(codec, [("pos", 0, 0.0, 1.0)])).signal == "pos"
    assert error(lambda: FrameEncoder(codec, [("f", 0, 0.0, 1.0)], counter="f")).signal == "f"
    enc = FrameEncoder(codec, [("f", 0, 0.0, 1.0)], counter="c")
    assert [sp.decode(enc.pack([2.5]), decode_choices=False)["c"] for _ in range(3)] == [0, 1, 2]
    assert sp.decode(enc.pack([2.5]))["f"] == 2.5
