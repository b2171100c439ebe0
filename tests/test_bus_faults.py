"""One end-to-end run per injector rule kind, over the bus (ECU, gateway and plant as
processes; the ``abs_sim`` fixture), each asserting what a user would look for: detected
within a stated number of cycles, the mode entered, the stopping distance bounded."""

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

pytestmark = pytest.mark.process

from abs_common.loopback import fresh_channel

TS = 0.002


def trace(result):
    with open(Path(result["out"]) / "trace.csv") as f:
        return list(csv.DictReader(f))


def ecu_rejected(result, reason):
    return result["nodes"]["ecu"]["rejected_by_reason"].get(reason, 0)


def plant_rejected(result, reason):
    return result["nodes"]["plant"]["rejected_by_reason"].get(reason, 0)


def applied(result, n=0):
    return result["nodes"]["injector"]["rules"][n]["applied"]


def test_random_loss_of_every_sensor_frame_is_bridged(abs_sim):
    result = abs_sim.run("paper-fig8", "aftsmc", [
        {"frame": name, "action": "drop", "start_s": 0.2, "probability": 0.1}
        for name in ("WheelSpeed", "VehicleSpeed", "BrakeFeedback")])
    assert all(applied(result, n) > 50 for n in range(3))
    assert result["distance_ratio"] <= 1.05                     # target: 10 % loss
    assert result["nodes"]["ecu"]["lost"] >= applied(result, 0)  # counter gaps seen


def test_delayed_vehicle_speed_goes_stale_and_is_bridged(abs_sim):
    result = abs_sim.run("paper-fig8", "aftsmc", [
        {"frame": "VehicleSpeed", "action": "delay", "delay_cycles": 6, "start_s": 0.6, "end_s": 0.8}])
    t = abs_sim.first_mode(result, "ecu", "ObserverBridge", after_s=0.6)
    assert t is not None and t <= 0.6 + 10 * TS       # deadline 3 cycles + the status cycle
    assert abs_sim.first_mode(result, "ecu", "FailSafe") is None
    assert result["distance_ratio"] <= 1.05


def test_frozen_vehicle_speed_that_still_signs_is_detected(abs_sim):
    result = abs_sim.run("paper-fig8", "aftsmc", [
        {"frame": "VehicleSpeed", "action": "freeze", "start_s": 0.5, "keep_e2e": True}])
    assert ecu_rejected(result, "stuck") > 100
    t = abs_sim.first_mode(result, "ecu", "ObserverBridge", after_s=0.5)
    assert t is not None and t <= 0.5 + 16 * TS       # 10 identical frames + the status cycle
    assert result["distance_ratio"] <= 1.2                       # target


def test_frozen_wheel_speed_that_still_signs_fails_safe(abs_sim):
    result = abs_sim.run("paper-fig8", "aftsmc", [
        {"frame": "WheelSpeed", "action": "freeze", "start_s": 0.5, "keep_e2e": True}])
    t = abs_sim.first_mode(result, "ecu", "FailSafe", after_s=0.5)
    assert t is not None and t <= 0.5 + 30 * TS       # stuck after 10, bridge bound 10 more
    assert result["stopping_distance_m"] is not None             # the base brake stops it


def test_replayed_frames_fail_the_freshness_check(abs_sim):
    result = abs_sim.run("paper-fig8", "aftsmc", [
        {"frame": "WheelSpeed", "action": "freeze", "start_s": 0.5, "end_s": 0.6, "keep_e2e": False}])
    assert ecu_rejected(result, "replayed") >= applied(result) - 1 > 40
    assert result["stopping_distance_m"] is not None


@pytest.mark.parametrize("keep_e2e", [True, False])
def test_offset_speed_as_faulty_sender_or_corrupted_line(abs_sim, keep_e2e):
    result = abs_sim.run("nominal", "aftsmc", [
        {"frame": "VehicleSpeed", "action": "offset", "signal": "VehicleSpeed", "value": 2.0,
         "start_s": 0.4, "keep_e2e": keep_e2e}])
    if keep_e2e:      # signed by the sender: the frame is used; the observer takes it for a bias
        assert ecu_rejected(result, "bad_mac") == 0
        assert ecu_rejected(result, "implausible") == 1      # the 2 m/s jump, once
        assert result["estimates_at_window_end"]["f_sv_hat_mps"] == pytest.approx(2.0, abs=0.2)
        assert result["slip_mae"] < 0.01
    else:             # the old MAC: every offset frame rejected, the ECU bridges on V_hat
        assert ecu_rejected(result, "bad_mac") == applied(result)
        assert abs_sim.first_mode(result, "ecu", "ObserverBridge", after_s=0.4) <= 0.4 + 10 * TS
    assert result["distance_ratio"] <= 1.05


def test_corrupted_wheel_speed_bits_are_caught_by_the_mac(abs_sim):
    result = abs_sim.run("paper-fig8", "aftsmc", [
        {"frame": "WheelSpeed", "action": "corrupt", "bits": 1, "probability": 0.05,
         "start_s": 0.3, "end_s": 1.0}])
    # a flip in the freshness bits can rebuild an FV below the last: "replayed"
    assert ecu_rejected(result, "bad_mac") + ecu_rejected(result, "replayed") == applied(result) > 10
    assert result["distance_ratio"] <= 1.05


def test_torque_command_loss_puts_the_plant_in_base_braking(abs_sim):
    result = abs_sim.run("paper-fig8", "aftsmc", [
        {"frame": "TorqueCommand", "action": "drop", "start_s": 0.5, "end_s": 0.7}],
        lockstep_timeout_s=0.02)
    t = abs_sim.first_mode(result, "plant", "BaseBraking", after_s=0.5)
    assert t is not None and t <= 0.5 + 4 * TS        # its timeout: 3 cycles
    back = abs_sim.first_mode(result, "plant", "Normal", after_s=0.7)
    assert back is not None and back <= 0.7 + 8 * TS  # five good commands
    assert result["stopping_distance_m"] is not None


def test_spoofed_torque_commands_are_never_accepted(abs_sim):
    result = abs_sim.run("paper-fig8", "aftsmc", [
        {"frame": "TorqueCommand", "action": "spoof", "signal": "HydraulicTorqueRequest",
         "value": 0.0, "start_s": 0.3, "end_s": 0.6}])
    spoofed = result["nodes"]["injector"]["injected"]
    assert spoofed > 100 and plant_rejected(result, "bad_mac") == spoofed
    rows = trace(result)
    assert not any(float(r["T_hf_cmd_nm"]) == 0.0 and 0.3 <= float(r["t_s"]) < 0.6 for r in rows)
    assert abs_sim.first_mode(result, "plant", "BaseBraking", after_s=0.01) is None   # noise only
    assert result["distance_ratio"] <= 1.05


def test_replayed_torque_commands_are_never_accepted(abs_sim):
    result = abs_sim.run("paper-fig8", "aftsmc", [
        {"frame": "TorqueCommand", "action": "replay", "delay_cycles": 50, "start_s": 0.4,
         "end_s": 0.6}], lockstep_timeout_s=0.02)
    replayed = result["nodes"]["injector"]["injected"]
    rejects = plant_rejected(result, "replayed") + plant_rejected(result, "bad_mac")
    assert replayed > 50 and rejects == replayed
    # replays are noise against a genuine stream: no denial, no takeover
    assert abs_sim.first_mode(result, "plant", "BaseBraking", after_s=0.01) is None
    assert result["distance_ratio"] <= 1.05


@pytest.mark.parametrize("frame, signal, value", [("WheelSpeed", "WheelOmega", 0.0),
                                                  ("VehicleSpeed", "VehicleSpeed", 40.0)])
def test_forged_sensor_frames_are_never_accepted_and_never_step_the_ecu(abs_sim, frame, signal, value):
    result = abs_sim.run("paper-fig8", "aftsmc", [
        {"frame": frame, "action": "spoof", "signal": signal, "value": value, "keep_e2e": True,
         "probability": 0.25, "start_s": 0.05}])
    forged = result["nodes"]["injector"]["injected"]
    assert forged > 100 and ecu_rejected(result, "bad_mac") == forged
    assert result["nodes"]["plant"]["late"] == 0          # one command per step, never an extra
    steps = len(trace(result)) + 1                        # a command each, an EcuStatus every 5th
    assert result["nodes"]["ecu"]["sent"] <= steps + (steps + 4) // 5
    assert abs_sim.first_mode(result, "ecu", "ObserverBridge", after_s=0.01) is None
    assert result["distance_ratio"] <= 1.05


def test_set_torque_request_on_a_corrupted_line_is_rejected(abs_sim):
    result = abs_sim.run("paper-fig8", "aftsmc", [
        {"frame": "TorqueCommand", "action": "set", "signal": "HydraulicTorqueRequest",
         "value": 2500.0, "start_s": 0.5, "end_s": 0.52, "keep_e2e": False}], lockstep_timeout_s=0.02)
    assert plant_rejected(result, "bad_mac") == applied(result) > 0
    assert abs_sim.first_mode(result, "plant", "BaseBraking", after_s=0.5) <= 0.5 + 4 * TS
    assert not any(float(r["T_hf_cmd_nm"]) == 2500.0 for r in trace(result))   # never applied


def test_a_babbling_node_loads_the_gate_but_control_goes_on(abs_sim):
    result = abs_sim.run("paper-fig8", "aftsmc", [
        {"frame": "WheelSpeed", "action": "flood", "frame_id": 0, "rate_hz": 5000.0,
         "start_s": 0.3, "end_s": 0.8}])
    flooded = applied(result)
    assert flooded >= 2000 and ecu_rejected(result, "not_accepted") >= flooded
    assert result["distance_ratio"] <= 1.05 and result["slip_mae"] < 0.01


def test_lockstep_with_rules_is_deterministic(abs_sim):
    rules = [{"frame": "WheelSpeed", "action": "corrupt", "probability": 0.1, "start_s": 0.3},
             {"frame": "VehicleSpeed", "action": "drop", "probability": 0.1, "start_s": 0.3}]
    a, b = abs_sim.run("paper-fig8", "aftsmc", rules), abs_sim.run("paper-fig8", "aftsmc", rules)
    assert (Path(a["out"]) / "trace.csv").read_bytes() == (Path(b["out"]) / "trace.csv").read_bytes()
    assert a["nodes"]["ecu"] == b["nodes"]["ecu"] and a["modes"] == b["modes"]


def children(marker: bytes) -> list[int]:
    """This process's children whose command line holds ``marker``."""
    found = []
    for name in os.listdir("/proc"):
        try:
            stat = Path(f"/proc/{name}/stat").read_bytes()
            cmdline = Path(f"/proc/{name}/cmdline").read_bytes()
        except (OSError, ValueError):
            continue
        if int(stat[stat.rfind(b")") + 2:].split()[1]) == os.getpid() and marker in cmdline:
            found.append(int(name))
    return found


def test_lockstep_stays_deterministic_while_the_ecu_and_the_gateway_are_stalled(abs_sim):
    """A loaded machine descheduling the ECU or the gateway past the plant's 50 ms timeout
    (here: SIGSTOP for 150 ms, six times) changes no byte of the trace: the harness names
    them to the plant (--lockstep-peers), whose timeout counts only while they sleep."""
    rules = [{"frame": "WheelSpeed", "action": "corrupt", "probability": 0.1, "start_s": 0.3},
             {"frame": "VehicleSpeed", "action": "drop", "probability": 0.1, "start_s": 0.3}]
    quiet = abs_sim.run("paper-fig8", "aftsmc", rules)
    trace_csv = abs_sim.folder / "run-2" / "trace.csv"
    stalled = []

    def stall() -> None:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            ecu, gateway = children(b"-m\0ecu\0"), children(b"abs_bench.gateway")
            if ecu and gateway and trace_csv.exists() and len(trace_csv.read_bytes().splitlines()) > 100:
                break
            time.sleep(0.005)
        else:
            return
        for pid in (ecu[0], gateway[0]) * 3:
            rows = len(trace_csv.read_bytes().splitlines())
            os.kill(pid, signal.SIGSTOP)
            time.sleep(0.15)
            os.kill(pid, signal.SIGCONT)
            stalled.append(rows)
            time.sleep(0.1)

    staller = threading.Thread(target=stall)
    staller.start()
    loaded = abs_sim.run("paper-fig8", "aftsmc", rules)
    staller.join()
    # every stall fell inside the run (its trace still grew after the last)
    assert len(stalled) == 6 and stalled[-1] < len(trace_csv.read_bytes().splitlines()) - 1
    assert (Path(quiet["out"]) / "trace.csv").read_bytes() == trace_csv.read_bytes()
    assert quiet["nodes"]["plant"]["timeouts"] == loaded["nodes"]["plant"]["timeouts"] > 0
    assert loaded["nodes"]["plant"]["late"] == 0


RULES = """
[[bus_fault]]
frame = "VehicleSpeed"
action = "offset"
signal = "VehicleSpeed"
value = 2.0
start_s = 0.4
"""


def test_inject_command_between_two_buses(tmp_path):
    """`abs-sim inject` as a user runs it between two buses, with the ECU on one and the plant
    (logging BLF) on the other, each started by hand."""
    rules, stats = tmp_path / "rules.toml", tmp_path / "inject.json"
    rules.write_text(RULES)
    ecu_ch, plant_ch = fresh_channel(), fresh_channel()
    ecu = subprocess.Popen([sys.executable, "-m", "ecu", "--channel", ecu_ch, "--controller",
                            "aftsmc", "--quiet"])
    gateway = subprocess.Popen([sys.executable, "-c", "import sys; from abs_bench.harness "
                                "import main; sys.exit(main())", "inject", str(rules),
                                "--ecu-interface", "udp_loopback", "--ecu-channel", ecu_ch,
                                "--plant-interface", "udp_loopback", "--plant-channel", plant_ch,
                                "--stats", str(stats)], stderr=subprocess.PIPE, text=True)
    try:
        plant = subprocess.run([sys.executable, "-m", "abs_bench.plant", "--channel", plant_ch,
                                "--scenario", "nominal", "--out", str(tmp_path), "--log",
                                str(tmp_path / "bus.blf"), "--lockstep-timeout", "0.05"],
                               capture_output=True, text=True, timeout=120)
    finally:
        for proc in (gateway, ecu):
            proc.terminate()
        _, gateway_err = gateway.communicate(timeout=10)
        ecu.wait(10)
    assert plant.returncode == 0, plant.stderr
    assert gateway.returncode == 0 and "1 rule(s)" in gateway_err
    summary = json.loads(stats.read_text())
    assert summary["rules"][0]["applied"] > 500 and summary["forwarded"]["to_ecu"] > 2000
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["estimates_at_window_end"]["f_sv_hat_mps"] == pytest.approx(2.0, abs=0.2)
    assert len(list(can.BLFReader(str(tmp_path / "bus.blf")))) > 3000


def test_a_rule_naming_an_unknown_frame_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[[bus_fault]]\nframe = "WheelSpeeed"\naction = "drop"\n')
    proc = subprocess.run([sys.executable, "-c", "import sys; from abs_bench.harness import main; "
                           "sys.exit(main())", "run", str(bad), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=60)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1
    assert "'WheelSpeeed'" in lines[0] and str(bad) in lines[0] and "frame" in lines[0]


def test_the_injector_survives_any_frame_under_every_rule():
    """A DLC-0 (or any misshapen) frame under every action, 64 rules at once: forwarded or
    dropped, never an exception (the gateway survives any frame)."""
    import random as _random

    from abs_bench.injector import Injector
    from abs_bench.scenario import Rule
    from abs_common.codec import Codec
    from testkeys import TEST_KEY
    codec = Codec(key=TEST_KEY)
    actions = [("drop", {}), ("delay", {"delay_cycles": 1}), ("freeze", {}), ("corrupt", {"bits": 64}),
               ("replay", {"delay_cycles": 2}), ("offset", {"signal": "WheelOmega", "value": 1.0}),
               ("set", {"signal": "WheelOmega", "value": 1.0}), ("spoof", {"signal": "WheelOmega", "value": 3.0})]
    rng = _random.Random(1)
    for action, kw in actions:
        injector = Injector((Rule(frame="WheelSpeed", action=action, **kw),) * 64, codec)
        for n in range(300):
            dlc = rng.choice([0, 1, 7, 8, 8, 8])
            msg = can.Message(arbitration_id=0x110, is_extended_id=False, dlc=dlc,
                              data=bytes(rng.randrange(256) for _ in range(dlc)))
            out = injector.process(msg, "to_ecu")
            assert all(isinstance(m, can.Message) for _, m in out)
        if action in ("freeze", "offset", "set", "spoof"):
            assert injector.stats.unreadable > 0, action


def test_a_command_held_for_a_lost_wheel_speed_does_not_hide_a_wheel_speed_fault(tmp_path):
    # lockstep: each lost WheelSpeed (1.7 %) holds the command a cycle (BrakeFeedback
    # CommandApplied 0). That cycle's torques teach the actuator observers nothing, but the
    # torque is measured: the wheel's sensor-step test must not widen as for the driver's
    # brake. When it did, this intermittent -2.6 rad/s bias went unseen and the stop was 1.112
    from abs_bench import api
    doc = {"name": "held", "duration_s": 10.0, "controller": {"kind": "aftsmc"},
           "vehicle": {"initial_speed_mps": 8.025564, "mass_kg": 355.880031, "state_of_charge": 0.313066},
           "road": {"c1": 0.24022, "c2": 69.278813, "c3": 0.065989}, "timing": {"schedule": "frame"},
           "bus_fault": [{"frame": "WheelSpeed", "action": "drop", "probability": 0.016989}],
           "fault": [{"target": "wheel_speed_sensor", "start_s": 0.459062, "value": -2.568514,
                      "on_s": 0.028211, "off_s": 0.024707}]}
    result = api.run(doc, out=tmp_path / "held").result
    assert result["verdict"] == "stopped" and result["distance_ratio"] < 1.02
