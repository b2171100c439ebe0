"""The bus contract: strict load, round trips, the SecOC and E2E layouts, and the bus-load
budget."""

import cantools
import can
import pytest
from hypothesis import given, settings, strategies as st

from abs_common.codec import Codec, bus_load, frame_bits_worst_case, round_half_even
from abs_common.errors import ConfigError, FrameError
from dbc import DBC_PATH
from testkeys import TEST_KEY

CODEC = Codec(key=TEST_KEY)
AUTHENTICATED = ("TorqueCommand", "WheelSpeed", "VehicleSpeed", "BrakeFeedback", "VehicleStatus",
                 "EcuStatus", "FreshnessSync", "FreshnessRequest")
SYNC_FRAMES = ("FreshnessSync", "FreshnessRequest")
# UDS over ISO-TP, 11-bit normal addressing: functional and physical request, response
DIAGNOSTIC = {"DiagFunctionalRequest": 0x7DF, "DiagRequest": 0x7E0, "DiagResponse": 0x7E8}

SAMPLES = {
    "FreshnessSync": {"Reply": 1, "TripCounter": 4_000_000_123},
    "FreshnessRequest": {"Reason": 2, "Nonce": 3_999_999_999},
    "WheelSpeed": {"WheelOmega": 50.6060606},
    "VehicleSpeed": {"VehicleSpeed": 16.7},
    "BrakeFeedback": {"HydraulicTorque": 1234.56, "MotorTorque": 647.36, "CommandApplied": 1},
    "VehicleStatus": {"PlantMode": 1, "StateOfCharge": 0.5, "DriverBrakeDemand": 1500.0},
    "TorqueCommand": {"SyncCounter": 7, "MotorTorqueRequest": 321.23,
                      "HydraulicTorqueRequest": 987.65, "CommandMode": 2},
    "EcuStatus": {"EcuMode": 2, "SlipEstimate": 0.2013, "HydraulicFaultEstimate": -199.87,
                  "SpeedSensorFaultEstimate": 1.987, "WarningLamp": 1, "ControllerKind": 2},
}


def test_dbc_loads_strictly_and_every_frame_has_cycle_e2e_and_units():
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    assert {m.name for m in db.messages} == set(SAMPLES) | set(DIAGNOSTIC)
    for m in (m for m in db.messages if m.name not in DIAGNOSTIC):
        assert m.cycle_time, m.name
        assert m.get_signal_by_name("Counter").length == 4 and "E2EDataID" in m.dbc.attributes
        assert m.name in AUTHENTICATED  # every frame: SecOC, a 24-bit MAC last
        assert m.dbc.attributes["SecOCProfile"].value == ("CMAC24-SYNC" if m.name in SYNC_FRAMES
                                                           else "CMAC24-FV")
        mac = m.get_signal_by_name("MAC")
        assert (mac.length, mac.start, m.length) == (24, 47, 8)
    units = {s.name: s.unit for m in db.messages for s in m.signals}
    assert units["WheelOmega"] == "rad/s" and units["VehicleSpeed"] == "m/s"
    assert units["HydraulicTorqueRequest"] == "N.m"


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_round_trip_within_resolution(name):
    msg = CODEC.encode(name, SAMPLES[name], counter=5)
    decoded = CODEC.decode(msg)
    assert decoded.name == name and decoded.counter == (0 if name in SYNC_FRAMES else 5)
    message = CODEC.db.get_message_by_name(name)
    for signal, value in SAMPLES[name].items():
        resolution = message.get_signal_by_name(signal).scale
        assert decoded.values[signal] == pytest.approx(value, abs=resolution / 2 + 1e-9), signal


def test_encode_saturates_to_dbc_range_instead_of_wrapping():
    decoded = CODEC.decode(CODEC.encode("VehicleSpeed", {"VehicleSpeed": -3.0}, 0))
    assert decoded.values["VehicleSpeed"] == 0.0
    decoded = CODEC.decode(CODEC.encode("TorqueCommand", {"HydraulicTorqueRequest": 1e6}, 0))
    assert decoded.values["HydraulicTorqueRequest"] == 3000.0


def test_the_truncated_freshness_wraps_at_its_modulus():
    for name, modulus in (("WheelSpeed", 15 << 16), ("BrakeFeedback", 15 << 4), ("TorqueCommand", 15),
                          ("EcuStatus", 15)):
        assert CODEC.frames[name].fv_modulus == modulus
        msg = CODEC.encode(name, {}, 5 * modulus + 7)
        assert CODEC.decode(msg).counter == 7 and msg.data[0] & 0x0F == 7
        assert CODEC.authentic(CODEC.frames[name], bytes(msg.data), 5 * modulus + 7)
        assert not CODEC.authentic(CODEC.frames[name], bytes(msg.data), 4 * modulus + 7)


@pytest.mark.parametrize("mutate, reason", [
    (lambda m: can.Message(arbitration_id=0x7FF, data=m.data, is_extended_id=False), "unknown_id"),
    (lambda m: can.Message(arbitration_id=m.arbitration_id, data=m.data[:3], is_extended_id=False),
     "bad_dlc"),
])
def test_receive_checks_name_the_reason(mutate, reason):
    good = CODEC.encode("EcuStatus", {"EcuMode": 2}, 3)
    with pytest.raises(FrameError) as info:
        CODEC.decode(mutate(good))
    assert info.value.reason == reason


def test_out_of_range_value_with_valid_crc_is_rejected():
    # a raw value above the DBC maximum (130 rad/s), correctly protected: caught by the range check
    spec = CODEC.frames["WheelSpeed"]
    data = bytearray(CODEC.encode("WheelSpeed", {"WheelOmega": 1.0}, 3).data)
    data[1:3] = b"\xff\xff"                          # raw 65535 -> 131.07 rad/s
    data[5:] = CODEC.auth.mac(spec.data_id, data[:5], 3, 3)
    assert CODEC.authentic(spec, bytes(data), 3)
    with pytest.raises(FrameError) as info:
        CODEC.decode(can.Message(arbitration_id=spec.frame_id, data=data, is_extended_id=False))
    assert info.value.reason == "out_of_range"


def test_worst_case_frame_bits():
    assert frame_bits_worst_case(8) == 135
    assert frame_bits_worst_case(4) == 95
    assert frame_bits_worst_case(0) == 55
    # the brief's yardstick: three 8-byte frames every 1 ms are 81% of 500 kbit/s
    assert 3 * frame_bits_worst_case(8) / 1e-3 / 500e3 == pytest.approx(0.81)


def test_bus_load_at_nominal_bitrate_is_at_most_half():
    # authenticated, the four 2 ms frames are 8 bytes each: 54 % of 500 kbit/s before the
    # status frames, so the bus runs at 1 Mbit/s (README, "Authentication")
    assert CODEC.bitrate == 1_000_000
    assert CODEC.cycle_s("TorqueCommand") == 0.002 == CODEC.cycle_s("WheelSpeed")
    load = bus_load(CODEC)
    assert load <= 0.50
    # the 2 ms and 10 ms frames and the 100 ms FreshnessSync (the event-driven request not)
    assert load == pytest.approx(4 * 135 / 0.002 / 1e6 + 2 * 135 / 0.010 / 1e6
                                 + 135 / 0.100 / 1e6)   # 29.8 %
    assert 4 * 135 / 0.002 / 500e3 > 0.5


@settings(max_examples=300, deadline=None)
@given(raw=st.binary(min_size=8, max_size=8), fractions=st.lists(st.floats(0.0, 1.0), min_size=8, max_size=8))
def test_the_compiled_layout_codes_every_frame_exactly_as_cantools(raw, fractions):
    """The codec packs and unpacks bits itself (one integer per frame, read from the DBC);
    cantools stays the reference: the same values and types from any bytes, the same bytes
    from any values, rounding included."""
    for message in (m for m in CODEC.db.messages if m.name in CODEC.frames):
        layout = CODEC._layouts[message.name]
        assert layout is not None, message.name
        data = raw[:message.length]
        reference = message.decode(data, decode_choices=False, scaling=True)
        mine = layout.unpack(data)
        assert mine == {k: v for k, v in reference.items() if k != "MAC"}
        assert all(type(mine[k]) is type(reference[k]) for k in mine)
        signals, counter = layout.unpack_frame(data)        # the codec's pass: the same values
        assert counter == mine["Counter"] and type(counter) is type(mine["Counter"])
        assert signals == {k: v for k, v in mine.items() if k not in ("Counter", "CRC", "FreshnessHigh")}
        assert list(signals) == [k for k in mine if k not in ("Counter", "CRC", "FreshnessHigh")]
        # arbitrary physical values inside each signal's range, off its grid
        physical = {"MAC": reference.get("MAC", 0)}
        for sig, f in zip((s for s in message.signals if s.name != "MAC"), fractions):
            low, high = sig.minimum, sig.maximum
            physical[sig.name] = low + f * (high - low) if sig.scale != 1 else round(low + f * (high - low))
        expected = message.encode(physical, scaling=True, strict=False)
        word = layout.pack(physical)
        if "CRC" in physical:
            physical["CRC"] = 0
        assert layout.pack_frame(message.name, physical, physical["Counter"],
                                 physical.get("FreshnessHigh", 0)) == layout.pack(physical)
        if "MAC" in {s.name for s in message.signals}:
            m = CODEC.frames[message.name].mac_offset
            got = word.to_bytes(message.length, "little")[:m] + expected[m:]
        else:
            got = word.to_bytes(message.length, "little")
        assert got == expected, message.name


@settings(max_examples=500, deadline=None)
@given(x=st.one_of(st.floats(allow_nan=False, allow_infinity=False, min_value=-2.0 ** 60, max_value=2.0 ** 60),
                   st.integers(-2 ** 53, 2 ** 53).map(lambda k: k / 2)))      # the ties, exactly
def test_the_codecs_rounding_is_pythons_round_half_to_even(x):
    """Layout.pack_frame rounds a raw value as cantools does, by round(): ties to even, on
    both sides of 0 and of the shifter's bound (2**51)."""
    assert round_half_even(x) == round(x)
    for edge in (0.5, 1.5, 2.5, -0.5, -1.5, -2.5, 2.0 ** 51 - 0.5, -(2.0 ** 51) + 0.5, 2.0 ** 51,
                 2.0 ** 51 + 1.0, 2.0 ** 52 + 1.0, -0.0, 4503599627370495.5):
        assert round_half_even(edge) == round(edge), edge


def test_the_diagnostic_frames_are_uds_on_the_usual_ids_outside_e2e_and_secoc():
    """ISO-TP carries its own sequence: the diagnostic frames are raw 8-byte frames the codec
    leaves to the UDS stack, on the IDs a workshop tester expects."""
    assert CODEC.diagnostic == DIAGNOSTIC
    assert not set(DIAGNOSTIC) & set(CODEC.frames)
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    assert {m.name for m in db.messages if "ABS_ECU" in m.receivers and m.name in DIAGNOSTIC} \
        == {"DiagFunctionalRequest", "DiagRequest"}


def test_a_dbc_is_parsed_once_a_process_and_again_when_its_bytes_change(tmp_path, monkeypatch):
    """A campaign worker builds codecs for every run: the same contract is not parsed again
    (whatever path it is read from), a changed one is, and each codec keeps its own key."""
    parses = []
    real = cantools.database.load_string
    monkeypatch.setattr(cantools.database, "load_string",
                        lambda *a, **k: parses.append(1) or real(*a, **k))
    path = tmp_path / "copy.dbc"
    text = DBC_PATH.read_text()
    path.write_text(text.replace("BA_ \"GenMsgCycleTime\" BO_ 289 10;", "BA_ \"GenMsgCycleTime\" BO_ 289 20;"))
    first, again = Codec(path, key=TEST_KEY), Codec(path, key=bytes(16))
    assert len(parses) == 1 and again.auth is not first.auth and again.path == path
    assert first.encode("WheelSpeed", {"WheelOmega": 10.0}, 5).data != \
        again.encode("WheelSpeed", {"WheelOmega": 10.0}, 5).data      # not the same key
    path.write_text(text.replace("BA_ \"GenMsgCycleTime\" BO_ 289 10;", "BA_ \"GenMsgCycleTime\" BO_ 289 30;"))
    changed = Codec(path)
    assert len(parses) == 2 and changed.cycle_s("VehicleStatus") != first.cycle_s("VehicleStatus")


def test_a_dbc_without_a_signal_the_nodes_read_is_refused_with_one_line(tmp_path):
    # the ECU learns an actuator bias only from cycles the plant says ran on its command: a
    # contract that drops the signal must not load and leave the nodes reading nothing
    path = tmp_path / "old.dbc"
    path.write_text(DBC_PATH.read_text().replace(
        ' SG_ CommandApplied : 39|1@1+ (1,0) [0|1] "" ABS_ECU\n', ""))
    with pytest.raises(ConfigError, match=r"signal BrakeFeedback.CommandApplied is missing"):
        Codec(path)


@pytest.mark.parametrize("kind", [bytes, bytearray, memoryview])
def test_a_frames_bytes_are_taken_as_bytes_bytearray_or_memoryview(kind):
    """python-can hands a frame's data over as a bytearray; a test that forges one slices it.
    The codec and SecOC take every bytes-like kind, the compiled build as the interpreter
    (mypyc 2 checks a ``bytes`` argument for exactly bytes)."""
    spec = CODEC.frames["WheelSpeed"]
    msg = CODEC.encode("WheelSpeed", SAMPLES["WheelSpeed"], 3)
    data = bytes(msg.data)
    given = kind(bytearray(data)) if kind is memoryview else kind(data)
    m = spec.mac_offset
    assert CODEC.auth.mac(spec.data_id, given[:m], 3, spec.dlc - m) == data[m:]
    assert CODEC.auth.verify(spec.data_id, given[:m], 3, given[m:])
    assert CODEC.auth.cmac(given) == CODEC.auth.cmac(data)
    assert CODEC.authentic(spec, given, 3) and not CODEC.authentic(spec, given, 4)
    assert CODEC.truncated_fv(spec, given) == CODEC.truncated_fv(spec, data)
    assert CODEC.decode_data(spec, given) == CODEC.decode_data(spec, data)
    layout = CODEC._layouts["WheelSpeed"]
    assert layout.unpack_frame(given) == layout.unpack_frame(data)
    assert layout.unpack(given) == layout.unpack(data)
    assert Codec(key=kind(bytearray(TEST_KEY))).encode("WheelSpeed", SAMPLES["WheelSpeed"], 3).data == msg.data
