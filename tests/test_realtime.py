"""Real time: the plant on the wall clock, the ECU on its own; SIGTERM; jittery frames."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
import pytest

pytestmark = [pytest.mark.process, pytest.mark.timing]

from abs_common.loopback import UdpLoopbackBus
from dbc import DBC_PATH
from conftest import run_cli


def load(out: Path) -> dict:
    return json.loads((out / "result.json").read_text())


def check_timing(result: dict) -> None:
    ecu, plant = result["timing"]["ecu"], result["timing"]["plant"]
    assert ecu["Ts_s"] == 0.002 and ecu["steps"] > 500
    for key in ("compute_s", "period_s", "period_jitter_s", "data_age_s"):
        figures = ecu[key]
        assert figures["n"] > 500 and 0 < figures["p50"] <= figures["p99"] <= figures["max"], key
    assert ecu["period_s"]["p50"] == pytest.approx(0.002, abs=2e-4)
    assert ecu["compute_s"]["p50"] < 0.002                     # the step fits its period
    assert isinstance(ecu["deadline_misses"], int) and ecu["deadline_misses"] >= 0
    assert ecu["deadline_misses"] <= 0.25 * ecu["steps"]   # a loaded 2-core machine misses some
    latency = plant["command_latency_s"]
    assert latency["n"] > 500 and 0 < latency["p50"] < 0.01


# Real time on a shared 2-core machine: a stalled process can miss a command deadline for a
# cycle or two, which the plant honestly reports as BaseBraking (verdict stopped-degraded,
# exit 4). What must hold on a loaded machine: the car stops under control.
STOPPED = (0, 4)


def test_realtime_run_reports_plausible_timing(tmp_path):
    proc = run_cli("abs-sim", "run", "paper-fig8", "--controller", "aftsmc", "--realtime",
                   "--out", str(tmp_path))
    assert proc.returncode in STOPPED, proc.stderr
    result = load(tmp_path)
    assert result["mode"] == "realtime"
    assert result["realtime_factor"] == pytest.approx(1.0, abs=0.05)
    check_timing(result)
    # real time on a shared machine: bounds with room for a hypervisor stall (lockstep shows
    # 1.011 and 0.0011 for the same case; quiet real time 0.001-0.002; one 8 ms stall in a
    # full test run cost a BaseBraking blip and gave 0.034)
    assert result["distance_ratio"] < 1.1 and result["slip_mae"] < 0.05


def test_ecu_keeps_control_when_plant_frames_jitter(tmp_path):
    # frames leave up to 0.8 ms (40 % of Ts) late, at random: the ECU's clock does not care
    proc = run_cli("abs-sim", "run", "paper-fig8", "--controller", "aftsmc", "--realtime",
                   "--send-jitter-us", "800", "--out", str(tmp_path))
    assert proc.returncode in STOPPED, proc.stderr
    result = load(tmp_path)
    check_timing(result)
    assert result["timing"]["ecu"]["period_jitter_s"]["p50"] < 2e-4
    # quiet, 0.0005-0.001 (lockstep 0.0011); the same room as above for a stall on a loaded
    # machine (a fresh-clone CI run gave 1.041 and 0.043 through BaseBraking); a lost slip
    # loop is 0.1-0.25
    assert result["distance_ratio"] < 1.1 and result["slip_mae"] < 0.05
    assert result["estimates_at_window_end"]["f_ah_hat_nm"] == pytest.approx(-200.0, rel=0.1)


def test_sigterm_stops_the_ecu_cleanly_with_a_complete_log(tmp_path, channel):
    log, stats = tmp_path / "ecu.asc", tmp_path / "ecu.json"
    ecu = subprocess.Popen([sys.executable, "-m", "ecu", "--channel", channel, "--schedule",
                            "clock", "--controller", "aftsmc", "--log", str(log), "--stats",
                            str(stats)], stderr=subprocess.PIPE, text=True)
    plant = subprocess.Popen([sys.executable, "-m", "abs_bench.plant", "--channel", channel,
                              "--realtime", "--scenario", "paper-fig8", "--quiet"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    listener = UdpLoopbackBus(channel=channel)
    try:
        # mid-stop: wait (on a loaded machine, as long as it takes) until the ECU commands
        deadline = time.monotonic() + 60
        commands = 0
        while commands < 600 and time.monotonic() < deadline:   # > 1 s: a status line
            msg = listener.recv(0.5)
            commands += msg is not None and msg.arbitration_id == 0x100
        assert commands >= 600 and ecu.poll() is None
        listener.shutdown()
        t0 = time.monotonic()
        ecu.send_signal(signal.SIGTERM)
        _, err = ecu.communicate(timeout=5)
        elapsed = time.monotonic() - t0
    finally:
        listener.shutdown()
        plant.kill()
        plant.wait()
    assert ecu.returncode == 0, err
    assert elapsed < 3.0        # "within a second" on an idle machine; 3x slack for a loaded one
    assert "abs-ecu: stopped" in err and "drive 1" in err      # the readable status lines
    counts = json.loads(stats.read_text())
    frames = list(can.ASCReader(str(log)))
    sent = [m for m in frames if not m.is_rx]
    fvm = counts["freshness"]                                 # FreshnessRequest / FreshnessSync
    assert len(sent) == counts["sent"] + counts["heartbeats"] + fvm["requests"] + fvm["reports"]
    assert len(frames) - len(sent) == counts["received"] + counts["rejected"] + fvm["syncs_received"]
    db = cantools.database.load_file(str(DBC_PATH))
    last = [m for m in sent if m.arbitration_id == 0x100][-1]
    decoded = db.decode_message(0x100, bytes(last.data), decode_choices=False)
    assert decoded["MotorTorqueRequest"] == 0 and decoded["HydraulicTorqueRequest"] == 0
    assert decoded["CommandMode"] == 0                        # Standby: the base brake's turn
