"""A hostile node on the bus that knows only the DBC (abs-sim attack, abs_bench/attack.py) against a run:
forging and replaying sensor frames and torque commands changes nothing, a killed ECU cannot
be replaced, and a garbage flood in real time does not deny the ABS. Real processes on a real
(udp_loopback) bus; the harness gives its nodes a key of their own, the attacker has none."""

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from testkeys import TEST_KEY

from abs_bench.gateway import Gateway
from abs_bench.injector import Injector
from abs_common.codec import Codec
from abs_common.loopback import fresh_channel

pytestmark = pytest.mark.process
ROOT = Path(__file__).resolve().parent.parent
HARNESS = "import sys; from abs_bench.harness import main; sys.exit(main())"


def attacker(channel, stats, *args):
    """``abs-sim attack`` on the channel, returned once it listens (its first line)."""
    proc = subprocess.Popen([sys.executable, "-c", HARNESS, "attack", "--channel", channel,
                             "--stats", str(stats), *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    assert "listening" in proc.stderr.readline()
    return proc


def stop(proc):
    proc.send_signal(signal.SIGINT)
    proc.wait(10)


def run(scenario, out, *extra, timeout=180):
    return subprocess.run([sys.executable, "-c", HARNESS, "run", scenario, "--controller", "aftsmc",
                           "--out", str(out), *extra], capture_output=True, text=True, timeout=timeout)


def rows(out):
    with open(Path(out) / "trace.csv") as f:
        return list(csv.DictReader(f))


def test_an_attacker_with_the_dbc_changes_nothing_in_a_lockstep_run(tmp_path):
    clean = run("nominal", tmp_path / "clean")
    assert clean.returncode == 0, clean.stderr
    channel = fresh_channel()
    evil = attacker(channel, tmp_path / "attacker.json", "--frames", "WheelSpeed", "VehicleSpeed",
                    "BrakeFeedback", "VehicleStatus", "TorqueCommand", "EcuStatus", "--rate", "1e6")
    try:
        time.sleep(1.0)                                   # listening before the run starts
        attacked = run("nominal", tmp_path / "attacked", "--channel", channel)
    finally:
        stop(evil)
    assert attacked.returncode == 0, attacked.stderr
    sent = json.loads((tmp_path / "attacker.json").read_text())
    for frame in ("WheelSpeed", "TorqueCommand", "EcuStatus"):
        for kind in ("replay", "counter", "random"):
            assert sent.get(f"{frame}:{kind}", 0) > 20, sent
    result = json.loads((tmp_path / "attacked" / "result.json").read_text())
    ecu, plant = result["nodes"]["ecu"]["rejected_by_reason"], result["nodes"]["plant"]["rejected_by_reason"]
    assert ecu.get("bad_mac", 0) + ecu.get("replayed", 0) > 500
    assert plant.get("bad_mac", 0) + plant.get("replayed", 0) > 100
    # not one forged frame was acted on: the run is the clean run, bit for bit
    assert (tmp_path / "attacked" / "trace.csv").read_bytes() == (tmp_path / "clean" / "trace.csv").read_bytes()
    assert result["distance_ratio"] <= 1.05


def test_after_the_ecu_is_killed_no_other_node_commands_the_brakes(tmp_path, channel):
    out = tmp_path / "run"
    evil = attacker(channel, tmp_path / "attacker.json", "--frames", "TorqueCommand", "--takeover",
                    "--rate", "500")                      # listening before the run begins
    plant = subprocess.Popen([sys.executable, "-m", "abs_bench.plant", "--channel", channel,
                              "--scenario", "paper-fig8", "--realtime", "--out", str(out), "--quiet"],
                             stderr=subprocess.PIPE, text=True)
    ecu = subprocess.Popen([sys.executable, "-m", "ecu", "--channel", channel, "--controller",
                            "aftsmc", "--schedule", "clock", "--quiet"])
    try:
        deadline = time.monotonic() + 30
        while not (out / "trace.csv").exists() or len((out / "trace.csv").read_text().splitlines()) < 150:
            assert time.monotonic() < deadline and plant.poll() is None
            time.sleep(0.01)
        ecu.send_signal(signal.SIGKILL)                   # mid-stop, no hand-back
        ecu.wait(10)
        at_kill = len((out / "trace.csv").read_text().splitlines())
        plant.wait(60)
    finally:
        for proc in (plant, ecu):
            if proc.poll() is None:
                proc.kill()
        stop(evil)
    sent = json.loads((tmp_path / "attacker.json").read_text())
    assert sent.get("TorqueCommand:takeover", 0) > 200 and sent.get("TorqueCommand:replay", 0) > 0
    trace = rows(out)
    after = trace[at_kill + 10:]                          # its command deadline: 3 cycles
    assert len(after) > 100
    assert all(r["cmd_ok"] == "0" and r["plant_mode"] == "1" for r in after)   # base braking only
    assert not any(float(r["T_hf_cmd_nm"]) == 2999.0 for r in trace)
    result = json.loads((out / "result.json").read_text())
    rejected = result["nodes"]["plant"]["rejected_by_reason"]
    assert rejected.get("bad_mac", 0) + rejected.get("replayed", 0) > 200   # heard, and dropped


@pytest.mark.quiet       # wall clock under a flood: 1.06-1.27 beside one busy process (docs/maintainers.md)
def test_a_garbage_flood_in_real_time_does_not_deny_the_abs(tmp_path):
    channel = fresh_channel()
    evil = attacker(channel, tmp_path / "attacker.json", "--frames", "WheelSpeed", "--rate", "1",
                    "--flood", "1000")
    try:
        time.sleep(0.5)
        proc = run("nominal", tmp_path / "run", "--channel", channel, "--realtime")
    finally:
        stop(evil)
    sent = json.loads((tmp_path / "attacker.json").read_text())
    assert sent["WheelSpeed:flood"] > 1000
    result = json.loads((tmp_path / "run" / "result.json").read_text())
    assert proc.returncode in (0, 4), proc.stderr
    assert result["nodes"]["ecu"]["rejected_by_reason"]["bad_mac"] > 1000
    assert result["distance_ratio"] <= 1.05


def test_the_gateway_forwards_fairly_under_a_flood():
    codec = Codec(key=TEST_KEY)
    tag = fresh_channel()
    ecu_side, plant_side = (can.Bus(interface="virtual", channel=f"{tag}-{n}") for n in ("e", "p"))
    ecu_peer, plant_peer = (can.Bus(interface="virtual", channel=f"{tag}-{n}") for n in ("e", "p"))
    for n in range(5000):                                  # a babbler on the plant's segment
        plant_peer.send(can.Message(arbitration_id=0x110, is_extended_id=False, data=bytes(8)))
    command = codec.encode("TorqueCommand", {"HydraulicTorqueRequest": 100.0}, 1)
    ecu_peer.send(command)
    gateway = Gateway(ecu_side, plant_side, Injector((), codec))
    order = []
    gateway.forward = lambda msg, direction: order.append(direction)
    calls = iter(range(2))
    gateway.run(lambda: next(calls, 1) == 1)
    assert len(order) == 5001 and "to_plant" in order[:2]  # the command is not behind the flood
    for bus in (ecu_side, plant_side, ecu_peer, plant_peer):
        bus.shutdown()


def test_a_restarted_ecu_goes_on_from_its_freshness_file(tmp_path, channel):
    out, state = tmp_path / "run", tmp_path / "ecu.fv"
    plant = subprocess.Popen([sys.executable, "-m", "abs_bench.plant", "--channel", channel,
                              "--scenario", "paper-fig8", "--realtime", "--out", str(out), "--quiet"])
    ecu_argv = [sys.executable, "-m", "ecu", "--channel", channel, "--controller", "aftsmc",
                "--schedule", "clock", "--quiet", "--secoc-state", str(state)]
    ecu = subprocess.Popen(ecu_argv)
    try:
        deadline = time.monotonic() + 30
        while not (out / "trace.csv").exists() or len((out / "trace.csv").read_text().splitlines()) < 100:
            assert time.monotonic() < deadline and plant.poll() is None
            time.sleep(0.01)
        ecu.send_signal(signal.SIGKILL)
        ecu.wait(10)
        at_kill = len((out / "trace.csv").read_text().splitlines())
        ecu = subprocess.Popen(ecu_argv)                  # the same file: its FV goes on
        plant.wait(60)
    finally:
        for proc in (plant, ecu):
            if proc.poll() is None:
                proc.kill()
    trace = rows(out)
    base = [i for i, r in enumerate(trace) if i >= at_kill and r["plant_mode"] == "1"]
    assert base, "the kill was not seen"
    back = [i for i, r in enumerate(trace) if i > base[0] and r["plant_mode"] == "0"]
    assert back, "the restarted ECU never commanded again"
    window = trace[back[0] + 50:back[0] + 250]      # after a new process's first 100 ms (warm-up)
    # ABS again (a loaded machine may stall a cycle or two: the plant's honest BaseBraking blip)
    assert sum(r["plant_mode"] == "0" for r in window) >= 0.95 * len(window)
    result = json.loads((out / "result.json").read_text())
    # its first frames restart their counters within the trip: replays, until the plant's
    # lost stream asks for a new trip (abs_common.freshness); a few cycles, then ABS again
    assert result["nodes"]["plant"]["rejected_by_reason"].get("replayed", 0) <= 10
