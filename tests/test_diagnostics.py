"""Diagnostics like a production ECU: DTCs from the monitors (ecu.dtc), UDS over ISO-TP
(ecu.diag) and the tester (abs_bench.diag), with real processes on a real bus where it is
about the bus."""

from __future__ import annotations

import dataclasses
import json
import os
import random
import subprocess
import sys
import time
from types import SimpleNamespace

import can
import isotp
import pytest
import udsoncan
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection

import abs_bench
from abs_bench.diag import Tester, expect_dtcs
from abs_common import diagnostics as dg
from abs_common.codec import Codec
from abs_common.loopback import UdpLoopbackBus
from ecu import dtc
from ecu.diag import Services

CAT = dg.load()
CODEC = Codec()
Ts = 0.002


# --- the catalogue ------------------------------------------------------------------------
def test_the_catalogue_covers_every_fault_target_and_its_codes_are_sae_j2012():
    from plant_emulator.faults import FAULT_TARGETS
    for target in FAULT_TARGETS:
        assert any(d.primary and d.covers(target) for d in CAT.dtc), target
    for frame in ("WheelSpeed", "VehicleSpeed", "BrakeFeedback", "VehicleStatus"):
        assert any(d.monitor == "lost" and d.frame == frame for d in CAT.dtc), frame
    assert dg.dtc_number("C1001-77") == 0x500177 and dg.dtc_code(0x500177) == "C1001-77"
    assert all(dg.dtc_code(d.number) == d.code for d in CAT.dtc)
    assert {m for d in CAT.dtc for m in [d.monitor]} == set(dg.MONITORS)


# --- the DTC memory, pure -----------------------------------------------------------------
def _observe(**kw):
    base = dict(estimates=SimpleNamespace(V_hat_mps=10.0, f_ah_hat_nm=0.0, f_am_hat_nm=0.0, f_sv_hat_mps=0.0,
                                          f_sw_hat_radps=0.0),
                usable={}, stuck={}, implausible={}, auth_failed=False, mode=2, moving=True,
                drive_s=1.0)
    base.update(kw)
    return dtc.Observations(**base)


def test_a_dtc_debounces_sets_iso_status_bits_heals_and_ages_over_operation_cycles():
    mon = dtc.compile_monitors(CAT, Ts)
    i = [d.name for d in CAT.dtc].index("hydraulic_actuator")
    fail_steps = mon.limits[i].fail
    mem = dtc.new_memory(mon)
    assert mem.records[i].status == dg.CLEARED
    fault = _observe(estimates=SimpleNamespace(V_hat_mps=10.0, f_ah_hat_nm=-150.0, f_am_hat_nm=0.0,
                                               f_sv_hat_mps=0.0, f_sw_hat_radps=0.0))
    for k in range(fail_steps - 1):                     # debouncing: not yet
        mem = dtc.step(mem, mon, fault, k * Ts, lambda: ())
    assert not mem.records[i].status & dg.TEST_FAILED
    mem = dtc.step(mem, mon, fault, 0.5, lambda: (1.0,))
    r = mem.records[i]
    assert r.status == (dg.TEST_FAILED | dg.TEST_FAILED_THIS_CYCLE | dg.PENDING | dg.CONFIRMED
                        | dg.FAILED_SINCE_CLEAR | dg.WARNING_INDICATOR)
    assert (r.first_failed_s, r.occurrences, r.snapshot) == (0.5, 1, (1.0,))
    # the fault goes: testFailed clears after pass_ms, the lamp after heal_ms
    quiet = _observe()
    for k in range(mon.limits[i].passing):
        mem = dtc.step(mem, mon, quiet, 1.0 + k * Ts, lambda: ())
    r = mem.records[i]
    assert not r.status & dg.TEST_FAILED and r.status & dg.WARNING_INDICATOR and r.healed_s is not None
    for k in range(mon.limits[i].heal):
        mem = dtc.step(mem, mon, quiet, 2.0 + k * Ts, lambda: ())
    assert not mem.records[i].status & dg.WARNING_INDICATOR
    # next drive: pending stays (this cycle failed); the one after that passes: pending clears
    mem = dtc.new_cycle(mem)
    assert mem.records[i].status & dg.PENDING and mem.records[i].status & dg.NOT_COMPLETED_THIS_CYCLE
    mem = dtc.step(mem, mon, quiet, 0.0, lambda: ())
    mem = dtc.new_cycle(mem)
    r = mem.records[i]
    assert not r.status & dg.PENDING and r.status & dg.CONFIRMED and r.cycles_since_failed == 1
    assert dtc.cleared(mem).records[i].status == dg.CLEARED


def test_a_flickering_monitor_does_not_set_the_dtc():
    mon = dtc.compile_monitors(CAT, Ts)
    mem = dtc.new_memory(mon)
    on = _observe(estimates=SimpleNamespace(V_hat_mps=10.0, f_ah_hat_nm=-150.0, f_am_hat_nm=0.0,
                                            f_sv_hat_mps=0.0, f_sw_hat_radps=0.0))
    for k in range(200):
        mem = dtc.step(mem, mon, on if k % 2 else _observe(), k * Ts, lambda: ())
    assert not any(r.status & dg.TEST_FAILED for r in mem.records)



def test_a_debounce_step_keeps_every_field_of_the_record_but_status_and_counter():
    # dtc.counted builds the record field by field (dataclasses.replace is a Python call): a
    # field added to Record and not carried over would be lost at the next debounce step
    full = {"status": dg.CONFIRMED, "counter": 3, "occurrences": 2, "cycles_since_failed": 4,
            "first_failed_s": 0.5, "last_failed_s": 0.7, "healed_s": 0.9, "snapshot": (1.0, 2.0)}
    assert {f.name for f in dataclasses.fields(dtc.Record)} == set(full)
    r = dtc.Record(**full)
    assert dtc.counted(r, dg.PENDING, -2) == dataclasses.replace(r, status=dg.PENDING, counter=-2)

# --- the services, pure -------------------------------------------------------------------
class FakeEcu:
    def __init__(self):
        self.monitors = dtc.compile_monitors(CAT, Ts)
        self.dtc_memory = dtc.new_memory(self.monitors)
        self.moving = False
        self.written = {}
        self.resets = 0

    def live_values(self):
        return {d.name: ("x" if d.codec == "ascii" else 1) for d in CAT.did}

    def braking(self):
        return self.moving

    def soft_reset(self):
        self.resets += 1

    def write_calibration(self, name, value):
        self.written[name] = value


KEY = bytes(range(16))


def _server():
    ecu = FakeEcu()
    return ecu, Services(ecu, CAT, KEY, random.Random(1))


def _nrc(response):
    assert response[0] == 0x7F, response.hex()
    return response[2]


def test_every_refusal_is_the_standard_negative_response_code():
    ecu, uds = _server()
    C = udsoncan.Response.Code
    k = struct_f(50.0)
    assert _nrc(uds.handle(bytes([0x2E, 0x02, 0x00]) + k, 0.0)) == C.ServiceNotSupportedInActiveSession
    assert _nrc(uds.handle(b"\x31\x01\x02\x03", 0.0)) == C.ServiceNotSupported
    assert _nrc(uds.handle(b"\x10\x03\x00", 0.0)) == C.IncorrectMessageLengthOrInvalidFormat
    assert _nrc(uds.handle(b"\x10\x02", 0.0)) == C.SubFunctionNotSupported
    assert _nrc(uds.handle(b"\x22\x12\x34", 0.0)) == C.RequestOutOfRange
    assert _nrc(uds.handle(b"\x27\x01", 0.0)) == C.ServiceNotSupportedInActiveSession
    assert uds.handle(b"\x10\x03", 0.0)[:2] == b"\x50\x03"
    assert _nrc(uds.handle(bytes([0x2E, 0x02, 0x00]) + k, 0.0)) == C.SecurityAccessDenied
    assert _nrc(uds.handle(b"\x27\x02\x00\x00\x00\x00", 0.0)) == C.RequestSequenceError
    seed = uds.handle(b"\x27\x01", 0.0)[2:]
    assert uds.handle(b"\x27\x02" + dg.security_key(KEY, seed), 0.0) == b"\x67\x02"
    assert _nrc(uds.handle(bytes([0x2E, 0x02, 0x00]) + struct_f(9999.0), 0.0)) == C.RequestOutOfRange
    assert _nrc(uds.handle(bytes([0x2E, 0x02, 0x00, 0x00]), 0.0)) == C.IncorrectMessageLengthOrInvalidFormat
    ecu.moving = True
    assert _nrc(uds.handle(bytes([0x2E, 0x02, 0x00]) + k, 0.0)) == C.ConditionsNotCorrect
    assert _nrc(uds.handle(b"\x11\x01", 0.0)) == C.ConditionsNotCorrect
    assert _nrc(uds.handle(b"\x14\xff\xff\xff", 0.0)) == C.ConditionsNotCorrect
    ecu.moving = False
    assert uds.handle(bytes([0x2E, 0x02, 0x00]) + k, 0.0) == b"\x6e\x02\x00"
    assert ecu.written == {"smc_k": 50.0}
    # a functional request gets no "not supported"; a suppressed positive response, nothing
    assert uds.handle(b"\x31\x01\x02\x03", 0.0, functional=True) is None
    assert uds.handle(b"\x3e\x80", 0.0) is None


def struct_f(value):
    import struct
    return struct.pack(">f", value)


def test_wrong_keys_lock_security_access_for_the_catalogue_delay_and_s3_ends_the_session():
    _, uds = _server()
    C = udsoncan.Response.Code
    uds.handle(b"\x10\x03", 0.0)
    for attempt in range(CAT.uds.security_attempts):
        uds.handle(b"\x27\x01", 0.1)
        code = _nrc(uds.handle(b"\x27\x02\xde\xad\xbe\xef", 0.1))
    assert code == C.ExceedNumberOfAttempts
    assert _nrc(uds.handle(b"\x27\x01", 1.0)) == C.RequiredTimeDelayNotExpired
    later = 0.2 + CAT.uds.security_delay_ms * 1e-3
    assert _nrc(uds.handle(b"\x27\x01", later)) == C.ServiceNotSupportedInActiveSession   # S3 ran out
    uds.handle(b"\x10\x03", later)
    assert uds.handle(b"\x27\x01", later)[:2] == b"\x67\x01"
    uds.expire(100.0)                      # S3: no request for s3_client_ms
    assert uds.session == 0x01 and not uds.unlocked


# --- on the bus ---------------------------------------------------------------------------
def _client(bus):
    """A tester written from the catalogue and the DBC with udsoncan alone."""
    ids = CODEC.diagnostic
    addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=ids["DiagRequest"], rxid=ids["DiagResponse"])
    stack = isotp.CanStack(bus, address=addr, params={"tx_padding": 0xCC, "blocking_send": False})
    config = dict(udsoncan.configs.default_client_config)
    config["data_identifiers"] = {d.id: (f"{d.length}s" if d.codec == "ascii" else d.codec) for d in CAT.did}
    config["request_timeout"] = 3
    return Client(PythonIsoTpConnection(stack), config=config)


@pytest.fixture
def ecu_process(channel, tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "ecu", "--channel", channel, "--quiet",
                             "--secoc-state", str(tmp_path / "ecu.fv"), "--stats", str(tmp_path / "ecu.json")],
                            stderr=subprocess.PIPE, text=True)
    yield proc
    proc.terminate()
    proc.wait(20)


def _drive(channel, tmp_path, scenario):
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "abs_bench.plant", "--channel", channel,
                           "--scenario", str(scenario), "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    return json.loads((out / "result.json").read_text())


def test_a_udsoncan_tester_reads_the_dtcs_of_a_faulted_drive_clears_them_and_may_not_calibrate(
        ecu_process, channel, tmp_path):
    result = _drive(channel, tmp_path, "paper-fig6")     # hydraulic -200 N m from 0.3 s
    assert result["verdict"] == "stopped"
    with can.Bus(interface="udp_loopback", channel=channel) as bus, _client(bus) as client:
        response = client.get_dtc_by_status_mask(0xFF)
        codes = {dg.dtc_code(d.id): d.status for d in response.service_data.dtcs}
        assert "C1001-77" in codes and codes["C1001-77"].confirmed, codes
        assert set(codes) <= {"C1001-77"}, codes            # nothing else: isolation
        snap = client.get_dtc_snapshot_by_dtc_number(dg.dtc_number("C1001-77"), record_number=1)
        values = {r.did: r.data for r in snap.service_data.dtcs[0].snapshots}
        f_ah = values[CAT.did_by_name("f_ah_hat_nm").id][0]
        assert f_ah < -CAT.dtc_by("C1001-77").threshold     # what the ECU saw: a negative bias
        assert values[CAT.did_by_name("time_s").id][0] >= 0.3   # the fault's onset in paper-fig6
        client.clear_dtc(0xFFFFFF)
        # ISO 14229-1: cleared, every DTC is "not completed since the clear" (0x50); none failed
        failed = dg.TEST_FAILED | dg.TEST_FAILED_THIS_CYCLE | dg.PENDING | dg.CONFIRMED | dg.FAILED_SINCE_CLEAR
        assert client.get_number_of_dtc_by_status_mask(failed).service_data.dtc_count == 0
        after = client.get_dtc_by_status_mask(0xFF).service_data.dtcs
        assert len(after) == len(CAT.dtc) and {d.status.get_byte_as_int() for d in after} == {dg.CLEARED}
        client.change_session(0x03)
        with pytest.raises(udsoncan.exceptions.NegativeResponseException) as refused:
            client.write_data_by_identifier(CAT.did_by_name("smc_k").id, (50.0,))
        assert refused.value.response.code == udsoncan.Response.Code.SecurityAccessDenied


def test_abs_sim_diag_reads_writes_a_calibration_after_security_access_and_resets(
        ecu_process, channel, tmp_path):
    from conftest import run_cli
    info = run_cli("abs-sim", "diag", "read", "controller_name", "smc_k", "--channel", channel, "--json")
    assert info.returncode == 0, info.stderr
    assert json.loads(info.stdout) == {"controller_name": "aftsmc", "smc_k": 60.0}
    wrote = run_cli("abs-sim", "diag", "write", "smc_k", "45", "--channel", channel, "--json")
    assert wrote.returncode == 0 and json.loads(wrote.stdout) == {"smc_k": 45.0}, wrote.stderr
    bad = run_cli("abs-sim", "diag", "write", "smc_k", "5000", "--channel", channel)
    assert bad.returncode == 2 and "RequestOutOfRange" in bad.stderr and "Traceback" not in bad.stderr
    wrong = run_cli("abs-sim", "diag", "write", "smc_k", "45", "--channel", channel,
                    env={**os.environ, dg.DIAG_KEY_ENV: "ff" * 16})
    assert wrong.returncode == 2 and "InvalidKey" in wrong.stderr
    dtcs = run_cli("abs-sim", "diag", "--channel", channel)
    assert dtcs.returncode == 0 and "no DTCs stored" in dtcs.stdout
    with can.Bus(interface="udp_loopback", channel=channel) as bus, Tester(bus) as tester:
        tester.client.ecu_reset(0x03)
        time.sleep(0.2)
        assert tester.read("smc_k") == {"smc_k": 45.0}     # a calibration survives a reset
    ecu_process.terminate()
    ecu_process.wait(20)
    stats = json.loads((tmp_path / "ecu.json").read_text())
    assert stats["resets"] == 1


def test_a_tester_polling_at_its_fastest_does_not_change_a_lockstep_run(channel, tmp_path):
    """Requests are served between control steps: a lockstep run with a tester hammering the
    ECU gives the same trace, bit for bit, as one without."""
    import threading
    from abs_bench.runner import RunRequest, execute
    from abs_common.busopen import BusSpec
    runs = {}
    for polled in (False, True):
        stop, answered = threading.Event(), [0]

        def poll(stop=stop, answered=answered):
            with UdpLoopbackBus(channel=channel) as bus, Tester(bus, timeout_s=0.2) as tester:
                while not stop.is_set():
                    try:
                        tester.read("V_hat_mps", "slip", "f_ah_hat_nm")
                        answered[0] += 1
                    except udsoncan.exceptions.TimeoutException:
                        pass
        thread = threading.Thread(target=poll) if polled else None
        if thread:
            thread.start()
        out = tmp_path / f"run-{polled}"
        result = execute(RunRequest(scenario=abs_bench.scenario.load("paper-fig6"), controller="aftsmc",
                                    out=out, spec=BusSpec("udp_loopback", channel)))
        stop.set()
        if thread:
            thread.join(10)
            # 180-230 answered; with a 1 s timeout a request sent before the ECU was up held
            # the tester a second of the run's two, and some runs answered none (CI: 22)
            assert answered[0] > 50
        runs[polled] = ((out / "trace.csv").read_bytes(), result)
    assert runs[True][0] == runs[False][0]
    assert runs[True][1]["diagnostics"]["uds"]["requests"] > 50


def test_expect_dtcs_asserts_on_a_faulted_run_in_three_lines(tmp_path):
    run = abs_bench.run("paper-fig6", "aftsmc", out=tmp_path / "r")
    expect_dtcs(run, ["hydraulic_actuator"], within_ms=100)
    assert run.verdict == "stopped"
    with pytest.raises(AssertionError, match="not set"):
        expect_dtcs(run, ["wheel_speed_bias"])
    clean = abs_bench.run("nominal", "aftsmc", out=tmp_path / "n")
    expect_dtcs(clean, [])
    assert clean.result["fault_detection"]["false_alarms"] == []


CLOCK = {"schedule": "clock", "sensor_jitter_us": 500.0, "ecu_drift_ppm": 100.0, "seed": 1}


@pytest.mark.parametrize("timing", [{}, CLOCK], ids=["frame", "clock"])
@pytest.mark.parametrize("road", [{"preset": "paper-dry"},
                                  {"preset": "dry-asphalt", "change": [{"at_m": 6.0, "preset": "snow"}]}],
                         ids=["dry", "dry-to-snow"])
@pytest.mark.parametrize("soc", [0.5, 0.824557], ids=["soc-0.5", "soc-0.82"])
def test_a_fault_free_stop_sets_no_dtc_on_either_schedule(tmp_path, timing, road, soc):
    """No false alarm: brake onset (thousands of N m in a few cycles), a road change, the end
    of the stop, on the frame and the clock schedule. The clock schedule's plant takes a
    command when it arrives (and its first cycle is base braking): before the actuator
    observers knew, a phantom -80 N m motor bias set C1002-77 on every such stop. Between 0.8
    and 0.9 state of charge the motor's limit falls steeply and the bus carries the charge to
    0.004: the limit the ECU computes is 13 N m off, which the motor observer ratcheted into a
    -160 N m bias before it knew the limit's uncertainty."""
    sc = abs_bench.build_scenario("nominal", road=road, timing=timing,
                                  vehicle={"initial_speed_mps": 12.0, "mass_kg": 290.0, "state_of_charge": soc})
    run = abs_bench.run(sc, "aftsmc", out=tmp_path / "r")
    assert run.verdict == "stopped"
    expect_dtcs(run, [])
