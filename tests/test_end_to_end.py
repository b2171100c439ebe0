"""Whole runs over the bus: separate processes, determinism, two terminals, failures."""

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
import cantools
import pytest

pytestmark = pytest.mark.process

from abs_common.codec import Codec
from abs_common.loopback import UdpLoopbackBus
from dbc import DBC_PATH
from ecu.node import EcuNode
from ecu.params import EcuParams
from abs_bench.report.results import deterministic_part
from conftest import run_cli

REPO = Path(__file__).resolve().parents[1]


def load(out: Path) -> dict:
    return json.loads((out / "result.json").read_text())


@pytest.fixture(scope="module")
def fig8_runs(tmp_path_factory):
    """Two `abs-sim run` of paper-fig8, the default scenario, from a fresh directory."""
    base = tmp_path_factory.mktemp("fig8")
    first = run_cli("abs-sim", "run", "paper-fig8", "--controller", "aftsmc", cwd=base)
    second = run_cli("abs-sim", "run", "paper-fig8", "--controller", "aftsmc", "--out",
                     str(base / "again"))
    return base, first, second


def test_run_writes_results_trace_and_bus_log(fig8_runs):
    base, first, _ = fig8_runs
    assert first.returncode == 0, first.stderr
    out = base / "abs-sim-out" / "paper-fig8"
    result = load(out)
    for key in ("scenario", "controller", "stopping_distance_m", "stopping_time_s", "slip_mae",
                "recovery_time_s", "regen_energy_j", "sim_time_s", "wall_time_s",
                "realtime_factor", "limit_distance_m", "distance_ratio"):
        assert key in result, key
    assert result["scenario"] == "paper-fig8" and result["controller"] == "aftsmc"
    assert len(result["recovery_time_s"]) == 2
    assert 16.9 < result["stopping_distance_m"] < 40 and result["regen_energy_j"] > 0
    assert result["limit_distance_m"] == pytest.approx(16.92, abs=0.01)
    for node in ("plant", "ecu"):
        counts = result["nodes"][node]
        assert counts["sent"] > 1000 and counts["received"] > 1000 and counts["lost"] == 0
    assert result["nodes"]["plant"]["rejected"] == 0
    # the one frame rejected: the vehicle-speed sensor's +2 m/s step at 0.4 s, physically
    # impossible in 2 ms (authentic, so a faulty sender: ecu/plausibility.py)
    assert result["nodes"]["ecu"]["rejected_by_reason"] == {"implausible": 1}
    # each cycle: three sensor frames out and VehicleStatus every fifth, one command back,
    # one status every fifth
    steps = round(result["sim_time_s"] / result["Ts_s"])
    assert result["nodes"]["plant"]["sent"] == 3 * steps + -(-steps // 5)
    assert result["nodes"]["ecu"]["received"] == 3 * steps + -(-steps // 5) - 1
    assert "paper-fig8 [aftsmc]: stop" in first.stdout

    with open(out / "trace.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == steps + 1
    assert float(rows[0]["V_mps"]) == 16.7 and float(rows[-1]["V_mps"]) <= 0.3

    db = cantools.database.load_file(str(DBC_PATH))
    frames = list(can.ASCReader(str(out / "bus.asc")))
    names = [db.get_message_by_frame_id(m.arbitration_id).name for m in frames]
    plant = result["nodes"]["plant"]
    assert names.count("WheelSpeed") == steps
    assert names.count("TorqueCommand") == steps
    assert len(frames) >= plant["sent"] + plant["received"]
    decoded = db.decode_message("TorqueCommand", bytes(frames[names.index("TorqueCommand")].data))
    assert decoded["HydraulicTorqueRequest"] >= 0


def test_runs_are_deterministic(fig8_runs):
    base, first, second = fig8_runs
    assert second.returncode == 0, second.stderr
    a = load(base / "abs-sim-out" / "paper-fig8")
    b = load(base / "again")
    assert deterministic_part(a) == deterministic_part(b)
    assert (base / "abs-sim-out" / "paper-fig8" / "trace.csv").read_bytes() == \
        (base / "again" / "trace.csv").read_bytes()


@pytest.mark.parametrize("plant_first", [False, True])
def test_two_terminals_give_the_same_run(fig8_runs, tmp_path, channel, plant_first):
    base, _, _ = fig8_runs
    ecu_cmd = [sys.executable, "-m", "ecu", "--channel", channel, "--controller", "aftsmc",
               "--slip-setpoint", "0.2"]          # what paper-fig8 names: the harness passes it
    plant_cmd = [sys.executable, "-m", "abs_bench.plant", "--channel", channel,
                 "--scenario", "paper-fig8", "--out", str(tmp_path)]
    first, then = (plant_cmd, ecu_cmd) if plant_first else (ecu_cmd, plant_cmd)
    a = subprocess.Popen(first, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(0.5)
    b = subprocess.Popen(then, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    plant, ecu = (a, b) if plant_first else (b, a)
    try:
        out, err = plant.communicate(timeout=60)
        assert plant.returncode == 0, err
        assert "paper-fig8 [aftsmc]: stop" in out
    finally:
        ecu.send_signal(signal.SIGINT)
        _, ecu_err = ecu.communicate(timeout=10)
    assert ecu.returncode == 0 and "abs-ecu: stopped" in ecu_err
    assert (tmp_path / "trace.csv").read_bytes() == \
        (base / "abs-sim-out" / "paper-fig8" / "trace.csv").read_bytes()


def _children(pid):
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(c) for c in path.read_text().split()] if path.exists() else []


def _cmdline(pid):
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except FileNotFoundError:
        return ""


LONG = ('name = "long"\nduration_s = 30.0\n[vehicle]\ninitial_speed_mps = 40.0\n'
        '[road]\npreset = "snow"\n[controller]\nslip_setpoint = 0.06\n')


def _start_long_run(tmp_path):
    long = tmp_path / "long.toml"
    long.write_text(LONG)
    out = tmp_path / "out"
    out.mkdir()
    (out / "result.json").write_text('{"scenario": "an earlier run"}')     # must not survive
    harness = subprocess.Popen([sys.executable, "-c", "import sys; from abs_bench.harness "
                                "import main; sys.exit(main())", "run", str(long), "--out",
                                str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return harness, out


def test_a_dead_node_is_named_and_nothing_is_left_behind(tmp_path):
    harness, out = _start_long_run(tmp_path)
    deadline = time.monotonic() + 20
    kids = []
    while time.monotonic() < deadline and len(kids) < 2:
        kids = _children(harness.pid)
        time.sleep(0.05)
    assert len(kids) == 2
    ecu = next(k for k in kids if " -m ecu " in _cmdline(k))
    trace = out / "trace.csv"
    # mid-run: some rows recorded (the nodes may take seconds to start on a loaded machine)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (trace.exists() and len(trace.read_text().splitlines()) > 20):
        time.sleep(0.05)
    os.kill(ecu, signal.SIGKILL)
    _, err = harness.communicate(timeout=30)
    assert harness.returncode == 1
    assert "abs-ecu died" in err
    for kid in kids:
        assert not Path(f"/proc/{kid}").exists() or "zombie" in Path(f"/proc/{kid}/status").read_text()
    result = load(out)        # the run says it failed, and keeps what was recorded
    assert result["status"] == "failed" and "abs-ecu died" in result["reason"]
    assert result["scenario"] == "long" and result["sim_time_s"] > 0.0


def test_sigterm_to_the_harness_stops_the_children_and_keeps_the_record(tmp_path):
    harness, out = _start_long_run(tmp_path)
    deadline = time.monotonic() + 60
    trace = out / "trace.csv"
    # mid-run: some rows recorded (the nodes may take seconds to start on a loaded machine)
    while time.monotonic() < deadline and not (trace.exists() and len(trace.read_text().splitlines()) > 20):
        time.sleep(0.05)
    kids = _children(harness.pid)
    harness.send_signal(signal.SIGTERM)
    _, err = harness.communicate(timeout=30)
    assert harness.returncode == 128 + signal.SIGTERM, err
    for kid in kids:
        assert not Path(f"/proc/{kid}").exists() or "zombie" in Path(f"/proc/{kid}/status").read_text()
    result = load(out)
    assert result["status"] == "interrupted" and result["scenario"] == "long"
    assert result["sim_time_s"] > 0.0 and result["verdict"] == "not-stopped"
    rows = (out / "trace.csv").read_text().splitlines()
    assert len(rows) > 10 and rows[-1].count(",") == rows[0].count(",")      # no torn row
    assert "End TriggerBlock" in (out / "bus.asc").read_text()              # the ASC footer


class FlakyBus:
    """The ECU's bus, with every ``every``-th TorqueCommand held back ``delay_s``."""

    def __init__(self, bus, every, delay_s):
        self.bus, self.every, self.delay_s, self.n = bus, every, delay_s, 0
        self.channel_info = bus.channel_info

    def recv(self, timeout=None):
        return self.bus.recv(timeout)

    def send(self, msg):
        if msg.arbitration_id == 0x100:
            self.n += 1
            if self.n % self.every == 0:
                if self.delay_s is None:
                    return                       # dropped
                time.sleep(self.delay_s)         # late
        self.bus.send(msg)


# late: held back 1.5 lockstep timeouts, so it misses its own step but not the next one
@pytest.mark.parametrize("delay_s", [None, 0.075])
def test_lost_or_late_commands_are_counted_and_the_run_recovers(tmp_path, channel, delay_s, secoc_key):
    bus = UdpLoopbackBus(channel=channel)
    stop = threading.Event()
    node = EcuNode(FlakyBus(bus, every=100, delay_s=delay_s), Codec(key=secoc_key), EcuParams())
    thread = threading.Thread(target=node.run, args=(stop.is_set,), daemon=True)
    thread.start()
    try:
        proc = subprocess.run([sys.executable, "-m", "abs_bench.plant", "--channel", channel,
                               "--scenario", "nominal", "--out", str(tmp_path),
                               "--lockstep-timeout", "0.05"], capture_output=True, text=True,
                              timeout=120)
    finally:
        stop.set()
        thread.join(5)
        bus.shutdown()
    assert proc.returncode == 0, proc.stderr
    result = load(tmp_path)
    steps = round(result["sim_time_s"] / result["Ts_s"])
    plant = result["nodes"]["plant"]
    events = steps // 100
    assert plant["timeouts"] == events
    assert plant["lost"] == (events if delay_s is None else 0)   # alive-counter gaps
    assert plant["late"] == (0 if delay_s is None else events)
    with open(tmp_path / "trace.csv") as f:
        ok = [int(r["cmd_ok"]) for r in csv.DictReader(f)][:-1]
    assert ok.count(0) == events                  # each loss is one held step, no drift after
    assert all(ok[i] for i in range(len(ok)) if (i + 1) % 100)
    assert result["stopping_distance_m"] < 20.0


@pytest.mark.parametrize("argv", [
    ("abs-ecu", "--interface", "socketcan", "--channel", "vcan7"),
    ("abs-plant", "--interface", "nosuchbus"),
    ("abs-sim", "run", "--interface", "socketcan", "--channel", "vcan7"),
])
def test_an_interface_that_cannot_open_is_one_line_and_exit_2(argv, tmp_path):
    proc = run_cli(*argv, cwd=tmp_path, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "cannot open CAN interface" in lines[0]


@pytest.fixture(scope="module")
def both_fig8(tmp_path_factory):
    """Plain `abs-sim run`: the Fig. 8 case with both controllers and the paper's figures."""
    base = tmp_path_factory.mktemp("both")
    proc = run_cli("abs-sim", "run", cwd=base, timeout=300)
    return base / "abs-sim-out" / "paper-fig8", proc


def test_aftsmc_beats_smc_over_the_bus_and_estimates_the_faults(both_fig8):
    out, proc = both_fig8
    # the paper's SMC does not stop on Fig. 8 (its point): the run says so, as expected, and
    # the comparison exits with the AFTSMC's code
    assert proc.returncode == 0, proc.stderr
    assert "paper-fig8 [smc]: DID NOT STOP" in proc.stdout
    assert "as the paper shows (its baseline without fault tolerance): expected" in proc.stdout
    smc, aft = load(out / "smc"), load(out / "aftsmc")
    assert smc["verdict"] == "not-stopped" and aft["verdict"] == "stopped"
    assert smc["controller"] == "smc" and aft["controller"] == "aftsmc"
    assert aft["slip_mae"] < smc["slip_mae"] / 10
    assert aft["stopping_distance_m"] is not None and aft["distance_ratio"] < 1.05
    est = aft["final_estimates"]          # what the ECU said on the bus (EcuStatus)
    assert est["f_ah_hat_nm"] == pytest.approx(-200.0, rel=0.10)
    assert est["f_sv_hat_mps"] == pytest.approx(2.0, rel=0.10)
    assert all(r is not None and r <= 0.1 for r in aft["recovery_time_s"])


def test_figures_are_written(both_fig8):
    out, proc = both_fig8
    for name in ("fig6_slip", "fig7_slip", "fig8_slip", "fig9_speeds", "fig10_torque"):
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000, name
    for name in ("paper-fig6", "paper-fig7"):
        assert load(out / name / "aftsmc")["scenario"] == name


def test_a_failing_log_sink_never_stops_control(tmp_path, channel):
    """A full disk under --log and an unwritable --stats: counted and reported once; the car
    still stops under control, the ECU exits normally and the plant reports the lost record."""
    full = tmp_path / "full.asc"
    full.symlink_to("/dev/full")
    ecu = subprocess.Popen([sys.executable, "-m", "ecu", "--channel", channel, "--quiet",
                            "--log", str(full), "--stats", "/proc/no/such/stats.json"],
                           stderr=subprocess.PIPE, text=True)
    try:
        plant = subprocess.run([sys.executable, "-m", "abs_bench.plant", "--channel", channel,
                                "--scenario", "nominal", "--out", str(tmp_path / "out"),
                                "--log", str(full)], capture_output=True, text=True, timeout=120)
    finally:
        ecu.send_signal(signal.SIGTERM)
        _, ecu_err = ecu.communicate(timeout=10)
    # control went on; the run says its record is incomplete, and exits 1 (never a silent 0)
    assert plant.returncode == 1, plant.stderr
    result = load(tmp_path / "out")
    assert result["status"] == "failed" and result["verdict"] == "stopped"
    assert result["reason"].startswith("recording incomplete (bus log: No space left on device")
    assert result["nodes"]["plant"]["log_errors"] > 0
    assert plant.stderr.count("bus log failed") == 1
    assert ecu.returncode == 0, ecu_err
    assert ecu_err.count("--log failed") == 1 and "stats.json" in ecu_err


def test_a_named_scenario_whose_car_does_not_stop_exits_3(tmp_path):
    """Only the paper's comparison (no SCENARIO) takes its SMC baseline's no-stop as expected."""
    from conftest import run_cli
    proc = run_cli("abs-sim", "run", "paper-fig7", "--controller", "smc", "--out", str(tmp_path / "o"))
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert "exit code 3 (a car did not stop)" in proc.stdout and "expected" not in proc.stdout
