"""The bus contract: strict load, round trips, E2E protection, and the bus-load budget."""

import cantools
import can
import pytest

from abs_common.codec import Codec, bus_load, frame_bits_worst_case
from abs_common.errors import FrameError
from dbc import DBC_PATH

CODEC = Codec()

SAMPLES = {
    "WheelSpeed": {"WheelOmega": 50.6060606},
    "VehicleSpeed": {"VehicleSpeed": 16.7},
    "BrakeFeedback": {"PlantMode": 0, "HydraulicTorque": 1234.56, "MotorTorque": 647.36,
                      "StateOfCharge": 0.5},
    "TorqueCommand": {"SyncCounter": 7, "MotorTorqueRequest": 321.23,
                      "HydraulicTorqueRequest": 987.65, "CommandMode": 2},
    "EcuStatus": {"EcuMode": 2, "SlipEstimate": 0.2013, "HydraulicFaultEstimate": -199.87,
                  "SpeedSensorFaultEstimate": 1.987, "WarningLamp": 0, "SensorFault": 1,
                  "ActuatorFault": 1},
}


def test_dbc_loads_strictly_and_every_frame_has_cycle_e2e_and_units():
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    assert {m.name for m in db.messages} == set(SAMPLES)
    for m in db.messages:
        assert m.cycle_time, m.name
        assert m.dbc.attributes["E2EProfile"].value == "P01"
        assert m.get_signal_by_name("CRC").start == 0 and m.get_signal_by_name("Counter").length == 4
    units = {s.name: s.unit for m in db.messages for s in m.signals}
    assert units["WheelOmega"] == "rad/s" and units["VehicleSpeed"] == "m/s"
    assert units["HydraulicTorqueRequest"] == "N.m"


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_round_trip_within_resolution(name):
    msg = CODEC.encode(name, SAMPLES[name], counter=5)
    decoded = CODEC.decode(msg)
    assert decoded.name == name and decoded.counter == 5
    message = CODEC.db.get_message_by_name(name)
    for signal, value in SAMPLES[name].items():
        resolution = message.get_signal_by_name(signal).scale
        assert decoded.values[signal] == pytest.approx(value, abs=resolution / 2 + 1e-9), signal


def test_encode_saturates_to_dbc_range_instead_of_wrapping():
    decoded = CODEC.decode(CODEC.encode("VehicleSpeed", {"VehicleSpeed": -3.0}, 0))
    assert decoded.values["VehicleSpeed"] == 0.0
    decoded = CODEC.decode(CODEC.encode("TorqueCommand", {"HydraulicTorqueRequest": 1e6}, 0))
    assert decoded.values["HydraulicTorqueRequest"] == 3000.0


def test_counter_wraps_at_15():
    assert CODEC.decode(CODEC.encode("WheelSpeed", {"WheelOmega": 1.0}, 15)).counter == 0
    assert CODEC.decode(CODEC.encode("WheelSpeed", {"WheelOmega": 1.0}, 14)).counter == 14


@pytest.mark.parametrize("mutate, reason", [
    (lambda m: can.Message(arbitration_id=0x7FF, data=m.data, is_extended_id=False), "unknown_id"),
    (lambda m: can.Message(arbitration_id=m.arbitration_id, data=m.data[:3], is_extended_id=False),
     "bad_dlc"),
    (lambda m: can.Message(arbitration_id=m.arbitration_id, is_extended_id=False,
                           data=bytes([m.data[0], m.data[1], m.data[2] ^ 0x01, m.data[3]])), "bad_crc"),
])
def test_receive_checks_name_the_reason(mutate, reason):
    good = CODEC.encode("WheelSpeed", {"WheelOmega": 12.0}, 3)
    with pytest.raises(FrameError) as info:
        CODEC.decode(mutate(good))
    assert info.value.reason == reason


def test_out_of_range_value_with_valid_crc_is_rejected():
    # a raw value above the DBC maximum (130 rad/s), correctly protected: caught by the range check
    from e2e.p01 import e2e_p01_protect
    spec = CODEC.frames["WheelSpeed"]
    data = bytearray([0, 3, 0xFF, 0xFF])             # raw 65535 -> 131.07 rad/s
    e2e_p01_protect(data, spec.data_id, length=4, increment_counter=False)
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
    assert CODEC.bitrate == 500_000
    assert CODEC.cycle_s("TorqueCommand") == 0.002 == CODEC.cycle_s("WheelSpeed")
    load = bus_load(CODEC)
    assert load <= 0.50
    assert load == pytest.approx((95 + 95 + 135 + 135) / 0.002 / 500e3 + 135 / 0.010 / 500e3)
