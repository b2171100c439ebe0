"""The receive gate: E2E P01 against the published vectors, counter classification, the
state machine's recovery rule, deadlines, and >= 10,000 malformed frames at each node."""

import random

import can
from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_protect

from abs_common.codec import Codec
from abs_common.gate import (INVALID, NODATA, OK, REPEATED, VALID, WRONGSEQUENCE, FrameMonitor,
                             GateConfig, ReceiveGate)
from abs_common.stats import FrameStats
from ecu.node import EcuNode
from ecu.params import EcuParams

CODEC = Codec()


def test_p01_published_vectors():
    # AUTOSAR PRS E2E Protocol, Profile 1 example: Data ID 0x123, mode BOTH, 8 zero bytes:
    # counter 0 -> CRC 0xCC, counter 1 -> CRC 0x91. Called exactly as our codec calls it.
    for counter, crc in ((0, 0xCC), (1, 0x91)):
        data = bytearray(8)
        data[1] = counter
        e2e_p01_protect(data, 0x123, data_id_mode=E2E_P01_DATAID_BOTH, length=8,
                        increment_counter=False)
        assert data[0] == crc


def test_our_frames_carry_p01_protection():
    msg = CODEC.encode("TorqueCommand", {"MotorTorqueRequest": 0.0}, 1)
    data = bytearray(msg.data)
    data[0] = 0
    e2e_p01_protect(data, CODEC.frames["TorqueCommand"].data_id, data_id_mode=E2E_P01_DATAID_BOTH,
                    length=8, increment_counter=False)
    assert data == bytearray(msg.data) and data[1] & 0x0F == 1


def test_counter_classification_and_state_machine():
    m = FrameMonitor("X", 3, GateConfig())
    assert m.state == NODATA
    assert m.classify(4) == OK
    m.last_counter = 4
    assert m.update(OK) == VALID                      # min_ok_init = 1
    assert m.classify(4) == REPEATED
    assert m.classify(6) == OK and m.lost == 1        # one frame lost, still OK
    assert m.classify(12) == WRONGSEQUENCE
    assert m.jumped_forward(10) and not m.jumped_forward(1)   # 1 is behind 4: a replay
    m.update(REPEATED)
    assert m.update(WRONGSEQUENCE) == INVALID         # two errors in the window of 5
    for n in range(4):                                # recovery: five consecutive OKs
        assert m.update(OK) == INVALID, n
    assert m.update(OK) == VALID


def test_deadline_makes_a_frame_unusable_after_its_timeout():
    stats = FrameStats()
    gate = ReceiveGate(CODEC, "ABS_ECU", 0.002, stats)
    assert gate.receive(CODEC.encode("VehicleSpeed", {"VehicleSpeed": 10.0}, 0)) is not None
    assert gate.monitors["VehicleSpeed"].timeout_cycles == 3      # 3 x the 2 ms DBC cycle
    for _ in range(3):
        gate.tick()
        assert gate.usable("VehicleSpeed")
    gate.tick()
    assert not gate.usable("VehicleSpeed")


def malformed(rng: random.Random, codec: Codec, counters: dict) -> can.Message:
    """One bad frame of a random kind (each kind exercises one check)."""
    names = list(codec.frames)
    name = rng.choice(names)
    spec = codec.frames[name]
    kind = rng.randrange(6)
    if kind == 0:                                       # unknown ID
        fid = rng.choice([i for i in range(0x7FF) if i not in {s.frame_id for s in codec.frames.values()}])
        return can.Message(arbitration_id=fid, is_extended_id=False, data=bytes(rng.randrange(256) for _ in range(8)))
    if kind == 1:                                       # wrong DLC
        dlc = rng.choice([d for d in range(9) if d != spec.dlc])
        return can.Message(arbitration_id=spec.frame_id, is_extended_id=False,
                           data=bytes(rng.randrange(256) for _ in range(dlc)))
    if kind == 2:                                       # random payload (bad CRC)
        return can.Message(arbitration_id=spec.frame_id, is_extended_id=False,
                           data=bytes(rng.randrange(256) for _ in range(spec.dlc)))
    if kind == 3:                                       # good frame, one bit flipped
        msg = codec.encode(name, {}, counters.get(name, 0))
        data = bytearray(msg.data)
        bit = rng.randrange(8 * spec.dlc)
        data[bit // 8] ^= 1 << (bit % 8)
        return can.Message(arbitration_id=spec.frame_id, is_extended_id=False, data=data)
    if kind == 4:                                       # stale counter (valid CRC)
        return codec.encode(name, {}, counters.get(name, 0))
    # extreme raw values, correctly protected: the range check
    data = bytearray([0, counters.get(name, 0) % 15] + [0xFF] * (spec.dlc - 2))
    e2e_p01_protect(data, spec.data_id, data_id_mode=E2E_P01_DATAID_BOTH, length=spec.dlc,
                    increment_counter=False)
    return can.Message(arbitration_id=spec.frame_id, is_extended_id=False, data=data)


def good_cycle(codec, counter):
    """One plant cycle of a car decelerating (a constant speed would read as a stuck sensor)."""
    return [codec.encode("VehicleSpeed", {"VehicleSpeed": 15.0 - 0.016 * counter}, counter),
            codec.encode("BrakeFeedback", {"HydraulicTorque": 300.0, "MotorTorque": 600.0,
                                           "StateOfCharge": 0.5, "DriverBrakeDemand": 1500.0}, counter),
            codec.encode("WheelSpeed", {"WheelOmega": 36.0 - 0.05 * counter}, counter)]


class RecordingBus:
    def __init__(self):
        self.sent = []
        self.channel_info = "recording"

    def send(self, msg, timeout=None):
        self.sent.append(msg)


def test_ecu_gate_survives_10000_malformed_frames_and_still_serves():
    rng = random.Random(20261213)
    bus = RecordingBus()
    node = EcuNode(bus, CODEC, EcuParams(kind="aftsmc"))
    now = 100.0
    for c in range(5):                                   # a drive under way
        for msg in good_cycle(CODEC, c):
            node.handle(msg, now)
        now += 0.002
    base = node.stats.received + node.stats.rejected
    commands_before = len(bus.sent)
    counters = {"VehicleSpeed": 4, "BrakeFeedback": 4, "WheelSpeed": 4}
    n = 10_000
    for _ in range(n):
        node.handle(malformed(rng, CODEC, counters), now)   # never raises
    assert node.stats.received + node.stats.rejected - base == n    # every frame counted
    reasons = node.stats.rejected_by_reason
    for reason in ("not_accepted", "bad_dlc", "bad_crc", "repeated", "out_of_range"):
        assert reasons[reason] > 100, reasons
    # good frames again: after the recovery rule (5 consecutive good ones) it steps and commands
    # good frames again: within a counter wrap plus the recovery rules (5 good frames for the
    # E2E state machine, 0.1 s all-good to leave FAILSAFE) it is back to full ABS control
    for c in range(5, 5 + 15 + 60):
        for msg in good_cycle(CODEC, c):
            node.handle(msg, now)
        now += 0.002
    commands = [CODEC.decode(m) for m in bus.sent[commands_before:] if m.arbitration_id == 0x100]
    assert len(commands) >= 60
    assert node.degrade_state.mode == "normal"
    assert commands[-1].values["CommandMode"] == 2             # AFTSMC again


def test_plant_gate_survives_10000_malformed_frames_and_still_serves():
    rng = random.Random(7)
    stats = FrameStats()
    gate = ReceiveGate(CODEC, "PLANT", 0.002, stats)
    counters = {"TorqueCommand": 3, "EcuStatus": 3}
    gate.receive(CODEC.encode("TorqueCommand", {}, 3))
    gate.receive(CODEC.encode("EcuStatus", {}, 3))
    n = 10_000
    for _ in range(n):
        gate.receive(malformed(rng, CODEC, counters))
    assert stats.received + stats.rejected == n + 2
    # CRC-8 lets about 1 random payload in 256 through; the range and counter checks most of
    # the rest: what reached the application is a handful
    assert stats.received - 2 <= n // 1000
    # the real sender goes on: within one counter wrap plus the recovery rule it is served
    accepted = [gate.receive(CODEC.encode("TorqueCommand", {"HydraulicTorqueRequest": 100.0}, c))
                for c in range(4, 4 + 15 + 6)]
    assert accepted[-1] is not None and accepted[-1].values["HydraulicTorqueRequest"] == 100.0
    assert gate.usable("TorqueCommand")


def test_an_exception_inside_the_gate_is_counted_not_raised(monkeypatch):
    stats = FrameStats()
    gate = ReceiveGate(CODEC, "PLANT", 0.002, stats)
    monkeypatch.setattr(gate.codec, "decode", lambda msg: 1 / 0)
    assert gate.receive(CODEC.encode("TorqueCommand", {}, 0)) is None
    assert stats.rejected_by_reason["internal"] == 1
