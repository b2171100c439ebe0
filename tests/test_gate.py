"""The receive gate: E2E P01 against the published vectors, SecOC freshness and MACs, counter
classification, the state machine's recovery rule, deadlines, noise that must not deny a
genuine stream, and >= 10,000 malformed frames at each node."""

import random
import tempfile
from pathlib import Path

import can
import pytest
from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_protect

from abs_common.codec import Codec, dbc_with_p01_status
from abs_common.gate import (ERROR, INIT, INVALID, NODATA, NONEWDATA, OK, REPEATED, VALID,
                             WRONGSEQUENCE, FrameMonitor, GateConfig, ReceiveGate, RxFreshness)
from abs_common.freshness import join
from abs_common.stats import FrameStats
from ecu.node import EcuNode
from ecu.params import EcuParams
from testkeys import TEST_KEY, synchronise

CODEC = Codec(key=TEST_KEY)
OTHER = Codec(key=bytes(range(16)))          # a node that does not hold the bus key


def e2e_codec() -> Codec:
    """The contract with EcuStatus protected by E2E P01 only (the codec's other profile, for
    a DBC that has frames nothing acts on)."""
    path = Path(tempfile.mkdtemp()) / "e2e.dbc"
    path.write_text(dbc_with_p01_status())
    return Codec(path, key=TEST_KEY)


E2E = e2e_codec()


def test_p01_published_vectors():
    # AUTOSAR PRS E2E Protocol, Profile 1 example: Data ID 0x123, mode BOTH, 8 zero bytes:
    # counter 0 -> CRC 0xCC, counter 1 -> CRC 0x91. Called exactly as our codec calls it.
    for counter, crc in ((0, 0xCC), (1, 0x91)):
        data = bytearray(8)
        data[1] = counter
        e2e_p01_protect(data, 0x123, data_id_mode=E2E_P01_DATAID_BOTH, length=8,
                        increment_counter=False)
        assert data[0] == crc


def test_a_p01_frame_carries_p01_protection():
    assert not E2E.frames["EcuStatus"].auth and CODEC.frames["EcuStatus"].auth
    msg = E2E.encode("EcuStatus", {"EcuMode": 2}, 1)
    data = bytearray(msg.data)
    data[0] = 0
    e2e_p01_protect(data, E2E.frames["EcuStatus"].data_id, data_id_mode=E2E_P01_DATAID_BOTH,
                    length=8, increment_counter=False)
    assert data == bytearray(msg.data) and data[1] & 0x0F == 1


def test_counter_classification_and_state_machine():
    m = FrameMonitor(3, GateConfig(), 1)
    assert m.state == NODATA
    assert m.update(ERROR) == NODATA and m.update(NONEWDATA) == NODATA
    assert m.classify(None) == OK                     # the first frame starts the sequence
    m.last_counter = 4
    assert m.update(OK) == VALID                      # min_ok_init = 1
    assert m.classify(0) == REPEATED and m.classify(-3) == REPEATED
    assert m.classify(1) == OK and m.lost == 0
    assert m.classify(3) == OK and m.lost == 2        # two frames lost, still OK
    assert m.classify(2) == OK and m.lost == 3        # and they add up
    assert m.classify(4) == WRONGSEQUENCE
    m.update(REPEATED)
    assert m.update(WRONGSEQUENCE) == INVALID         # two errors in the window of 5
    for n in range(4):                                # recovery: five consecutive OKs
        assert m.update(OK) == INVALID, n
    assert m.update(OK) == VALID
    assert m.update(ERROR) == VALID                   # one error in the window is tolerated
    assert m.update(ERROR) == INVALID


def test_init_goes_invalid_on_errors_and_valid_needs_min_oks():
    m = FrameMonitor(3, GateConfig(min_ok_init=2), 1)
    assert m.update(OK) == INIT
    assert m.update(OK) == VALID
    m = FrameMonitor(3, GateConfig(min_ok_init=2), 1)
    m.update(OK)
    m.update(WRONGSEQUENCE)
    assert m.state == INIT                            # one error tolerated in INIT
    assert m.update(OK) == VALID                      # 2 OK with 1 error: valid
    m = FrameMonitor(3, GateConfig(min_ok_init=2), 1)
    m.update(OK)
    m.update(WRONGSEQUENCE)
    assert m.update(WRONGSEQUENCE) == INVALID
    m = FrameMonitor(3, GateConfig(max_err_invalid=1), 1)
    m.update(OK)
    m.update(ERROR)
    assert m.update(ERROR) == INVALID
    for _ in range(3):
        assert m.update(OK) == INVALID                # [E, E, OK, OK, OK]: 2 errors
    assert m.update(OK) == INVALID                    # [E, OK, OK, OK, OK]: 1 error but 4 OK
    assert m.update(OK) == VALID                      # 5 OK
    m = FrameMonitor(3, GateConfig(min_ok_valid=3, max_err_valid=5), 1)
    m.update(OK)
    assert m.state == VALID
    m.update(NONEWDATA)
    assert m.state == VALID                           # fewer than min_ok_valid statuses yet
    m.update(NONEWDATA)
    assert m.state == INVALID                         # 1 OK of 3: below min_ok_valid


def test_a_timeout_restarts_the_sequence():
    m = FrameMonitor(3, GateConfig(), 1)
    m.last_counter = 1
    m.update(OK)
    for _ in range(3):
        m.tick()
    assert m.usable and m.classify(40) == WRONGSEQUENCE   # at the deadline: still the sequence
    assert list(m.window) == [OK]                     # silence is no error, and not yet late
    m.tick()
    assert not m.usable and m.classify(40) == OK      # after the deadline: a new sequence
    assert list(m.window) == [OK, NONEWDATA]


def test_deadline_makes_a_frame_unusable_after_its_timeout():
    gate = ReceiveGate(CODEC, "ABS_ECU", 0.002, FrameStats())
    assert gate.receive(CODEC.encode("VehicleSpeed", {"VehicleSpeed": 10.0}, 0)) is not None
    assert gate.monitors["VehicleSpeed"].timeout_cycles == 3      # 3 x the 2 ms DBC cycle
    assert gate.monitors["VehicleStatus"].timeout_cycles == 15    # 3 x its 10 ms
    assert gate.monitors["VehicleStatus"].period_cycles == 5
    for _ in range(3):
        gate.tick()
        assert gate.usable("VehicleSpeed")
    gate.tick()
    assert not gate.usable("VehicleSpeed")


# --- SecOC ---------------------------------------------------------------------------------
def plant_gate(freshness=None, config=None):
    stats = FrameStats()
    return ReceiveGate(CODEC, "PLANT", 0.002, stats, config, freshness), stats


def command(fv, codec=CODEC, torque=100.0):
    return codec.encode("TorqueCommand", {"HydraulicTorqueRequest": torque, "SyncCounter": fv % 15,
                                          "CommandMode": 2}, fv)


def test_authentic_frames_are_accepted_with_their_full_freshness():
    gate, stats = plant_gate()
    for fv in range(40):                              # across two counter wraps
        decoded = gate.receive(command(fv))
        assert decoded is not None and decoded.counter == fv
        gate.tick()
    assert stats.received == 40 and stats.rejected == 0


def test_a_forged_mac_a_changed_byte_or_another_key_is_rejected_as_bad_mac():
    gate, stats = plant_gate()
    assert gate.receive(command(0)) is not None
    good = command(1)
    for n in range(8):                                # every byte: payload, counter, MAC
        data = bytearray(good.data)
        data[n] ^= 0x10
        assert gate.receive(can.Message(arbitration_id=0x100, data=data, is_extended_id=False)) is None
    assert gate.receive(command(1, OTHER)) is None
    assert stats.rejected_by_reason == {"bad_mac": 9}
    assert gate.receive(good) is not None             # the genuine one still goes through


def test_a_replayed_or_repeated_frame_is_never_accepted():
    gate, stats = plant_gate()
    old = [command(fv) for fv in range(60)]
    for msg in old:
        assert gate.receive(msg) is not None
        gate.tick()
    for msg in old:                                   # every recorded frame, played again
        assert gate.receive(msg) is None
        assert gate.last_checked is None              # not even a step trigger
    assert stats.received == 60
    assert stats.rejected_by_reason["bad_mac"] + stats.rejected_by_reason["replayed"] == 60
    assert gate.usable("TorqueCommand")               # noise: the stream is still usable


def test_a_long_fv_replay_is_named_replayed():
    gate = ReceiveGate(CODEC, "ABS_ECU", 0.002, FrameStats())
    first = CODEC.encode("WheelSpeed", {"WheelOmega": 30.0}, 1000)
    assert gate.receive(first) is not None
    assert gate.receive(CODEC.encode("WheelSpeed", {"WheelOmega": 30.0}, 1001)) is not None
    assert gate.receive(first) is None
    assert gate.stats.rejected_by_reason == {"replayed": 1}


def test_after_fv_0_the_nearest_window_is_around_0():
    gate, stats = plant_gate()
    assert gate.receive(command(0)) is not None
    assert gate.receive(command(9)) is None and stats.rejected_by_reason == {"replayed": 1}


def test_a_usable_stream_tries_only_the_nearest_freshness():
    gate, stats = plant_gate()
    for fv in range(3):
        assert gate.receive(command(fv)) is not None
    assert gate.usable("TorqueCommand")
    assert gate.receive(command(2 + 9)) is None       # 9 ahead: nearest is 2 - 6, no scan
    assert stats.rejected_by_reason["replayed"] == 1
    gate.receive(command(2 + 7))                      # 7 ahead: within the nearest window
    assert gate.freshness.last["TorqueCommand"] == 9


def test_noise_does_not_count_against_a_genuine_stream():
    rng = random.Random(3)
    gate, stats = plant_gate()
    for fv in range(200):
        for _ in range(10):                           # 10 forgeries and garbage per cycle
            kind = rng.randrange(3)
            if kind == 0:
                msg = command(fv + 1, OTHER, 3000.0)
            elif kind == 1:
                msg = can.Message(arbitration_id=0x100, is_extended_id=False,
                                  data=bytes(rng.randrange(256) for _ in range(8)))
            else:
                msg = can.Message(arbitration_id=0x100, is_extended_id=False, data=b"\x00" * 3)
            assert gate.receive(msg) is None
        decoded = gate.receive(command(fv))
        assert decoded is not None and decoded.values["HydraulicTorqueRequest"] == 100.0
        gate.tick()
        assert gate.usable("TorqueCommand")
    assert stats.received == 200 and stats.rejected == 2000


def test_noise_alone_in_a_cycle_is_an_error():
    gate, stats = plant_gate()
    for fv in range(5):
        gate.receive(command(fv))
        gate.tick()
    monitor = gate.monitors["TorqueCommand"]
    gate.receive(command(5, OTHER))                    # only a forgery this cycle
    gate.tick()
    assert monitor.window[-1] == ERROR and monitor.state == VALID
    gate.receive(command(6, OTHER))
    gate.tick()
    assert monitor.state == INVALID                   # two in the window: invalid
    for fv in range(7, 11):
        assert gate.receive(command(fv)) is None      # recovering: 5 good frames needed
        gate.tick()
    assert stats.rejected_by_reason == {"bad_mac": 2, "e2e_not_valid": 4}
    assert gate.receive(command(11)) is not None


def test_noise_before_a_slow_frame_is_due_is_no_error():
    gate = ReceiveGate(CODEC, "ABS_ECU", 0.002, FrameStats())
    status = lambda fv: CODEC.encode("VehicleStatus", {"DriverBrakeDemand": 1500.0}, fv)  # noqa: E731
    for cycle in range(30):                           # one frame per 5 cycles, noise every cycle
        gate.receive(OTHER.encode("VehicleStatus", {}, cycle))
        if cycle % 5 == 0:
            assert gate.receive(status(cycle)) is not None
        gate.tick()
    assert ERROR not in gate.monitors["VehicleStatus"].window


def test_an_authentic_out_of_range_value_is_an_error_at_once():
    gate, stats = plant_gate()
    spec = CODEC.frames["TorqueCommand"]
    for fv in range(3):
        gate.receive(command(fv))
    data = bytearray(command(3).data)
    data[4] = 0xFF                                    # motor request raw above 650 N m
    data[5:] = CODEC.auth.mac(spec.data_id, data[:5], 3, 3)
    assert gate.receive(can.Message(arbitration_id=0x100, data=data, is_extended_id=False)) is None
    assert stats.rejected_by_reason["out_of_range"] == 1
    assert gate.monitors["TorqueCommand"].window[-1] == ERROR


def test_an_e2e_frame_out_of_range_is_noise():
    stats = FrameStats()
    gate = ReceiveGate(E2E, "PLANT", 0.002, stats)
    assert gate.receive(E2E.encode("EcuStatus", {}, 0)) is not None
    data = bytearray(E2E.encode("EcuStatus", {}, 1).data)
    data[2] = 0x00
    data[3] = 0x08                                    # SlipEstimate raw +2048 x 0.0005 = 1.024 > 1
    e2e_p01_protect(data, E2E.frames["EcuStatus"].data_id, data_id_mode=E2E_P01_DATAID_BOTH,
                    length=8, increment_counter=False)
    assert gate.receive(can.Message(arbitration_id=0x200, data=data, is_extended_id=False)) is None
    assert stats.rejected_by_reason == {"out_of_range": 1}
    assert list(gate.monitors["EcuStatus"].window) == [OK] and gate.monitors["EcuStatus"].noise == 1


def test_a_lost_short_freshness_stream_is_not_guessed_but_resynchronised():
    gate, stats = plant_gate()
    for fv in range(5):
        assert gate.receive(command(fv)) is not None
        gate.tick()
    for _ in range(300):                              # 300 commands lost: 20 counter wraps
        gate.tick()
    assert not gate.usable("TorqueCommand")
    # one FV per frame, the nearest: the sender's counter 305.. is not found (no look-ahead)
    assert all(gate.receive(command(fv)) is None for fv in range(305, 311))
    assert gate.freshness.last["TorqueCommand"] == 4 and stats.received == 5
    assert gate.resync_wanted                         # the node asks for a new trip
    gate.freshness.new_trip(1)                        # ... every counter restarts at 0
    accepted = [gate.receive(command(join(1, fv))) for fv in range(6)]
    assert accepted[-1] is not None and accepted[-1].counter == join(1, 5)


def test_a_frame_of_an_earlier_trip_is_never_accepted_again():
    gate, stats = plant_gate()
    recorded = [command(fv) for fv in range(20)]      # trip 0
    for msg in recorded:
        assert gate.receive(msg) is not None
    gate.freshness.new_trip(1)                        # the master started a new trip
    assert all(gate.receive(msg) is None for msg in recorded)
    fresh, stale = RxFreshness(CODEC, "PLANT", 2), RxFreshness(CODEC, "PLANT", None)
    for freshness in (fresh, stale):                  # a restarted node: newer trip, or none yet
        other, _ = plant_gate(freshness)
        assert all(other.receive(msg) is None for msg in recorded)
    assert other.stats.rejected_by_reason["unsynchronised"] == 20
    assert gate.receive(command(join(1, 0))) is not None


def test_a_trip_starts_its_message_counters_at_0():
    gate = ReceiveGate(CODEC, "ABS_ECU", 0.002, FrameStats(), freshness=RxFreshness(CODEC, "ABS_ECU", 7))
    assert gate.freshness.reference("WheelSpeed") == -1
    assert gate.receive(CODEC.encode("WheelSpeed", {}, join(7, 0))) is not None
    assert gate.freshness.reference("BrakeFeedback") == 0
    assert gate.receive(CODEC.encode("BrakeFeedback", {}, join(7, 1))) is not None   # mod 240 only
    assert gate.freshness.last["BrakeFeedback"] == 1
    # far from 0 at a trip's start: not this trip's (a recording of an old one, or a forgery)
    assert gate.receive(CODEC.encode("VehicleSpeed", {}, join(7, 500_000))) is None


def test_a_failed_plausibility_check_is_an_error_but_still_a_genuine_frame():
    seen = []
    gate = ReceiveGate(CODEC, "ABS_ECU", 0.002, FrameStats(),
                       plausible=lambda name, values, fv: seen.append((name, fv)) or name != "WheelSpeed")
    assert gate.receive(CODEC.encode("VehicleSpeed", {"VehicleSpeed": 9.0}, 0)) is not None
    assert gate.receive(CODEC.encode("WheelSpeed", {"WheelOmega": 9.0}, 0)) is None
    assert gate.last_checked == ("WheelSpeed", 0)
    assert gate.stats.rejected_by_reason == {"implausible": 1}
    assert seen == [("VehicleSpeed", 0), ("WheelSpeed", 0)]
    assert gate.monitors["WheelSpeed"].state == NODATA     # an error does not start a stream
    gate.plausible = lambda name, values, fv: fv != 2
    assert gate.receive(CODEC.encode("WheelSpeed", {"WheelOmega": 9.0}, 1)) is not None
    assert gate.receive(CODEC.encode("WheelSpeed", {"WheelOmega": 9.0}, 2)) is None
    assert gate.monitors["WheelSpeed"].window[-1] == ERROR


def test_frames_lost_are_counted_and_a_jump_is_followed():
    gate, stats = plant_gate()
    gate.receive(command(0))
    assert gate.receive(command(3)) is not None and stats.lost == 2
    assert gate.receive(command(10)) is None           # 7 ahead: wrong sequence, followed
    assert stats.rejected_by_reason["wrongsequence"] == 1
    assert gate.monitors["TorqueCommand"].window[-1] == WRONGSEQUENCE
    assert gate.last_checked == ("TorqueCommand", 10)
    assert gate.freshness.last["TorqueCommand"] == 10


def test_the_slow_frame_advances_five_freshness_steps_per_frame():
    gate = ReceiveGate(CODEC, "ABS_ECU", 0.002, FrameStats())
    assert gate.fv_step["VehicleStatus"] == 5 and gate.fv_step["WheelSpeed"] == 1
    for fv in range(0, 50, 5):
        assert gate.receive(CODEC.encode("VehicleStatus", {}, fv)) is not None
    assert gate.stats.lost == 0
    assert gate.receive(CODEC.encode("VehicleStatus", {}, 56)) is not None   # 11 steps: 2 lost
    assert gate.stats.lost == 2
    assert gate.receive(CODEC.encode("VehicleStatus", {}, 71)) is not None   # 15 steps: 2 more
    assert gate.stats.lost == 4


def test_an_e2e_frame_with_a_bad_crc_is_noise():
    stats = FrameStats()
    gate = ReceiveGate(E2E, "PLANT", 0.002, stats)
    assert gate.receive(E2E.encode("EcuStatus", {"EcuMode": 2}, 0)) is not None
    data = bytearray(E2E.encode("EcuStatus", {"EcuMode": 2}, 1).data)
    data[3] ^= 0x04
    assert gate.receive(can.Message(arbitration_id=0x200, data=data, is_extended_id=False)) is None
    assert stats.rejected_by_reason == {"bad_crc": 1} and gate.monitors["EcuStatus"].noise


def test_e2e_repeats_and_replays_are_noise():
    stats = FrameStats()
    gate = ReceiveGate(E2E, "PLANT", 0.002, stats)
    status = [E2E.encode("EcuStatus", {"EcuMode": 2}, c) for c in range(12)]
    for c in range(4):
        assert gate.receive(status[c]) is not None
    assert gate.receive(status[3]) is None and stats.rejected_by_reason == {"repeated": 1}
    assert gate.receive(status[0]) is None and stats.rejected_by_reason["replayed"] == 1
    assert gate.receive(status[10]) is None and stats.rejected_by_reason["wrongsequence"] == 1
    assert gate.monitors["EcuStatus"].last_counter == 10  # 7 ahead: frames lost, followed
    assert gate.receive(status[3]) is None and stats.rejected_by_reason["replayed"] == 2  # 8 behind
    assert gate.receive(status[11]) is not None           # in sequence: one error is tolerated
    assert stats.rejected_by_reason == {"repeated": 1, "replayed": 2, "wrongsequence": 1}
    assert stats.lost == 0                               # a jump is not counted as losses
    assert gate.receive(E2E.encode("EcuStatus", {}, 13)) is not None and stats.lost == 1
    assert gate.receive(E2E.encode("EcuStatus", {}, 1)) is not None and stats.lost == 3   # wraps


# --- hostile volume ------------------------------------------------------------------------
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
    if kind == 2:                                       # random payload (bad CRC or MAC)
        return can.Message(arbitration_id=spec.frame_id, is_extended_id=False,
                           data=bytes(rng.randrange(256) for _ in range(spec.dlc)))
    if kind == 3:                                       # good frame, one bit flipped
        msg = codec.encode(name, {}, counters.get(name, 0))
        data = bytearray(msg.data)
        bit = rng.randrange(8 * spec.dlc)
        data[bit // 8] ^= 1 << (bit % 8)
        return can.Message(arbitration_id=spec.frame_id, is_extended_id=False, data=data)
    if kind == 4:                                       # a stale frame, validly protected
        if spec.sync:                                   # (a repeated sync is news to nobody)
            name = "WheelSpeed"
        return codec.encode(name, {}, counters.get(name, 0))
    return OTHER.encode(name, {}, counters.get(name, 0) + 1)   # forged with another key


def good_cycle(codec, fv):
    """One plant cycle of a car decelerating (a constant speed would read as a stuck sensor)."""
    frames = [codec.encode("VehicleSpeed", {"VehicleSpeed": 15.0 - 0.016 * fv}, fv),
              codec.encode("BrakeFeedback", {"HydraulicTorque": 300.0, "MotorTorque": 600.0}, fv)]
    if fv % 5 == 0:
        frames.append(codec.encode("VehicleStatus", {"StateOfCharge": 0.5, "DriverBrakeDemand": 1500.0}, fv))
    return frames + [codec.encode("WheelSpeed", {"WheelOmega": 36.0 - 0.05 * fv}, fv)]


class RecordingBus:
    def __init__(self):
        self.sent = []
        self.channel_info = "recording"

    def send(self, msg, timeout=None):
        self.sent.append(msg)


def test_ecu_gate_survives_10000_malformed_frames_and_still_serves():
    rng = random.Random(20261213)
    bus = RecordingBus()
    node = EcuNode(bus, CODEC, EcuParams(controller="aftsmc"))
    synchronise(node)
    now = 100.0
    for fv in range(5):                                  # a drive under way
        for msg in good_cycle(CODEC, fv):
            node.handle(msg, now)
        now += 0.002
    base = node.stats.received + node.stats.rejected
    commands_before = len(bus.sent)
    counters = {"VehicleSpeed": 4, "BrakeFeedback": 4, "WheelSpeed": 4, "VehicleStatus": 0}
    n = 10_000
    for _ in range(n):
        node.handle(malformed(rng, CODEC, counters), now)   # never raises
    assert len(bus.sent) == commands_before              # and never triggers a step
    fvm = node.fvm.stats                                 # sync frames: counted there
    diag = node.stats.diagnostic                         # 0x7DF/0x7E0: the UDS stack's
    assert node.stats.received + node.stats.rejected + sum(fvm.rejected.values()) + diag - base == n
    reasons = node.stats.rejected_by_reason
    for reason in ("not_accepted", "bad_dlc", "bad_mac", "replayed"):
        assert reasons[reason] > 100, reasons
    assert node.stats.received == 5 * 3 + 1              # not one of them reached the data
    # the genuine stream goes on and is served at once: the noise was no error against it
    for fv in range(5, 25):
        for msg in good_cycle(CODEC, fv):
            node.handle(msg, now)
        now += 0.002
    commands = [CODEC.decode(m) for m in bus.sent[commands_before:] if m.arbitration_id == 0x100]
    assert len(commands) == 20
    assert node.degrade_state.mode == "normal"
    assert all(c.values["CommandMode"] == 2 for c in commands)   # AFTSMC throughout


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
    assert stats.received == 2                       # not one of them got through
    assert gate.freshness.last == {"TorqueCommand": 3, "EcuStatus": 3}
    accepted = [gate.receive(CODEC.encode("TorqueCommand", {"HydraulicTorqueRequest": 100.0}, c))
                for c in range(4, 10)]
    assert accepted[-1] is not None and accepted[-1].values["HydraulicTorqueRequest"] == 100.0
    assert gate.usable("TorqueCommand")


def test_an_exception_inside_the_gate_is_counted_not_raised(monkeypatch):
    stats = FrameStats()
    gate = ReceiveGate(CODEC, "PLANT", 0.002, stats)
    monkeypatch.setattr(gate.codec, "decode_data", lambda spec, data: 1 / 0)
    assert gate.receive(CODEC.encode("TorqueCommand", {}, 0)) is None
    assert stats.rejected_by_reason["internal"] == 1


GOOD = CODEC.encode("TorqueCommand", {"HydraulicTorqueRequest": 100.0}, 0)


@pytest.mark.parametrize("msg, reason", [
    (can.Message(arbitration_id=0x100, is_extended_id=True, data=GOOD.data), "not_accepted"),
    (can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True, dlc=8), "bad_dlc"),
    (can.Message(arbitration_id=0x100, is_extended_id=False, is_error_frame=True, data=GOOD.data), "bad_dlc"),
    (can.Message(arbitration_id=0x100, is_extended_id=False, dlc=8, data=GOOD.data[:7], check=False), "bad_dlc"),
    (can.Message(arbitration_id=0x100, is_extended_id=False, dlc=7, data=GOOD.data, check=False), "bad_dlc"),
])
def test_extended_remote_error_and_misshapen_frames_are_dropped(msg, reason):
    gate, stats = plant_gate()
    assert gate.receive(msg) is None and stats.rejected_by_reason == {reason: 1}
    assert gate.receive(GOOD) is not None             # the same bytes, well formed: genuine


def ecu_gate() -> tuple[ReceiveGate, FrameStats]:
    stats = FrameStats()
    return ReceiveGate(CODEC, "ABS_ECU", 0.002, stats), stats


def wheel(fv: int) -> can.Message:
    return CODEC.encode("WheelSpeed", {"WheelOmega": 40.0}, fv)


def test_a_replay_on_a_stream_not_in_use_is_a_replay_not_a_bad_mac():
    # a lost stream takes the scanning path; a 16-bit-FreshnessHigh frame scans nothing ahead,
    # so an old FV finds no candidate at all: that is a replay, counted as one
    gate, stats = ecu_gate()
    for fv in (5, 6, 7):
        assert gate.receive(wheel(fv)) is not None
    for _ in range(10):
        gate.tick()                                   # timed out: not in use any more
    assert not gate.usable("WheelSpeed")
    assert gate.receive(wheel(6)) is None
    assert stats.rejected_by_reason == {"replayed": 1}


def test_a_sender_further_ahead_than_half_the_window_is_not_taken_for_fresh():
    # the newest FV accepted is 0; a genuine frame 600,000 FVs on (more than half the
    # WheelSpeed frame's 983,040 window) cannot be told from one 383,040 behind: refused
    gate, stats = ecu_gate()
    assert gate.receive(wheel(0)) is not None
    for _ in range(10):
        gate.tick()
    window = CODEC.frames["WheelSpeed"].fv_modulus
    assert gate.receive(wheel(window // 2 + 100_000)) is None
    assert stats.rejected_by_reason == {"replayed": 1}
    gate.receive(wheel(window // 2 - 100_000))                        # within half: genuine
    assert gate.last_checked == ("WheelSpeed", window // 2 - 100_000)
