"""Logs every CAN tool reads (ASC and BLF for CANoe/CANalyzer, candump text for cantools),
stamped consistently across nodes; `abs-sim replay` of a recorded run into a standalone ECU;
and `abs-sim watch` on a live run, read off a tmux screen."""

import datetime
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from abs_common.loopback import fresh_channel
from abs_common.secoc import KEY_ENV, new_key

pytestmark = pytest.mark.process
HARNESS = "import sys; from abs_bench.harness import main; sys.exit(main())"
DBC = str(Path(__file__).resolve().parent.parent / "dbc" / "abs.dbc")


def harness(*args, timeout=240, **kwargs):
    return subprocess.run([sys.executable, "-c", HARNESS, *args], capture_output=True, text=True,
                          timeout=timeout, **kwargs)


@pytest.fixture(scope="module")
def logged_run(tmp_path_factory):
    """A lockstep run with the ECU's and the plant's logs, by hand as a user starts them."""
    base = tmp_path_factory.mktemp("logs")
    channel = fresh_channel()
    env = {**os.environ, KEY_ENV: new_key().hex(), "XDG_STATE_HOME": str(base / "state")}
    ecu = subprocess.Popen([sys.executable, "-m", "ecu", "--channel", channel, "--quiet",
                            "--log", str(base / "ecu.asc")], env=env)
    plant = subprocess.run([sys.executable, "-m", "abs_bench.plant", "--channel", channel,
                            "--scenario", "nominal", "--out", str(base), "--log", str(base / "plant.log"),
                            "--quiet"], capture_output=True, text=True, timeout=120, env=env)
    ecu.send_signal(2)
    ecu.wait(10)
    assert plant.returncode == 0, plant.stderr
    return base


def test_the_asc_header_dates_are_the_runs_and_times_are_simulation_time(logged_run):
    text = (logged_run / "ecu.asc").read_text().splitlines()
    assert text[0].startswith("date ") and "1970" not in text[3] and text[3].startswith("Begin Triggerblock")
    year = str(datetime.date.today().year)
    assert year in text[0] and year in text[3]
    frames = list(can.ASCReader(str(logged_run / "ecu.asc")))
    commands = [m for m in frames if m.arbitration_id == 0x100]
    steps = [round((b.timestamp - a.timestamp) / 0.002) for a, b in zip(commands, commands[1:-1])]
    assert set(steps) == {1}                        # one command per 2 ms of simulation time


def test_the_ecu_and_plant_logs_agree_on_every_command_time(logged_run):
    ecu = [m for m in can.ASCReader(str(logged_run / "ecu.asc")) if m.arbitration_id == 0x100]
    plant = [m for m in can.LogReader(str(logged_run / "plant.log")) if m.arbitration_id == 0x100]
    assert len(plant) >= 900 and len(ecu) == len(plant) + 1      # + the hand-back after the stop
    ecu = ecu[:len(plant)]
    ecu_t = [m.timestamp - ecu[0].timestamp for m in ecu]
    plant_t = [m.timestamp - plant[0].timestamp for m in plant]
    assert max(abs(a - b) for a, b in zip(ecu_t, plant_t)) < 1e-5     # the logs keep 1 us
    assert [bytes(m.data) for m in ecu] == [bytes(m.data) for m in plant]


def test_cantools_decodes_the_candump_log(logged_run):
    with open(logged_run / "plant.log") as log:
        proc = subprocess.run([sys.executable, "-m", "cantools", "decode", DBC], stdin=log,
                              capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "WheelSpeed(" in proc.stdout and "HydraulicTorqueRequest:" in proc.stdout
    assert "EcuMode: AFTSMC" in proc.stdout


def test_blf_and_asc_round_trip_through_python_can(tmp_path, logged_run):
    frames = list(can.LogReader(str(logged_run / "plant.log")))
    with can.Logger(str(tmp_path / "copy.blf")) as blf:
        for m in frames:
            blf.on_message_received(m)
    back = list(can.BLFReader(str(tmp_path / "copy.blf")))
    assert [bytes(m.data) for m in back] == [bytes(m.data) for m in frames]
    assert back[0].timestamp == pytest.approx(frames[0].timestamp, abs=1e-5)
    assert datetime.datetime.fromtimestamp(back[0].timestamp).year >= 2024


def test_replay_of_a_recorded_run_gives_the_same_commands(tmp_path):
    key = tmp_path / "key"
    key.write_text("000102030405060708090a0b0c0d0e0f\n")
    run = harness("run", "nominal", "--controller", "aftsmc", "--key-file", str(key), "--out", str(tmp_path / "run"))
    assert run.returncode == 0, run.stderr
    rep = harness("replay", str(tmp_path / "run" / "bus.asc"), "--key-file", str(key))
    assert rep.returncode == 0, rep.stderr + rep.stdout
    n = int(rep.stdout.split(" of ")[1].split()[0])
    assert f"{n} of {n} torque commands identical" in rep.stdout and n > 900
    # another controller answers differently, and replay says where
    other = harness("replay", str(tmp_path / "run" / "bus.asc"), "--key-file", str(key), "--controller", "smc")
    assert other.returncode == 1 and "first difference at cycle" in other.stderr


def test_replay_of_something_that_is_not_a_log_is_one_line(tmp_path):
    bad = tmp_path / "x.asc"
    bad.write_text("hello\n")
    rep = harness("replay", str(bad))
    assert rep.returncode == 2 and len(rep.stderr.strip().splitlines()) == 1 and str(bad) in rep.stderr


@pytest.mark.skipif(shutil.which("tmux") is None, reason="needs tmux")
def test_watch_shows_a_live_run_and_exits_cleanly(tmp_path, secoc_key):
    channel = fresh_channel()
    session = f"watch{time.monotonic_ns()}"
    key = tmp_path / "key"
    key.write_text(secoc_key.hex())
    watch = f"{sys.executable} -c '{HARNESS}' watch --channel {channel} --key-file {key}"
    subprocess.run(["tmux", "new-session", "-d", "-s", session, "-x", "110", "-y", "45",
                    f"{watch}; echo WATCH-EXIT-$?; sleep 30"], check=True)
    try:
        time.sleep(1.0)
        run = subprocess.Popen([sys.executable, "-c", HARNESS, "run", "paper-fig8", "--controller", "aftsmc",
                                "--realtime", "--key-file", str(key), "--channel", channel,
                                "--out", str(tmp_path / "run")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        screen = ""
        deadline = time.monotonic() + 30
        while "AFTSMC" not in screen and time.monotonic() < deadline:
            time.sleep(0.5)
            screen = subprocess.run(["tmux", "capture-pane", "-p", "-t", session], capture_output=True,
                                    text=True).stdout
        run.wait(60)
        for expected in ("vehicle speed (m/s)", "ECU mode", "AFTSMC", "WheelSpeed", "TorqueCommand",
                         "frames/s", "bus load", "checked (key given)"):
            assert expected in screen, screen
        subprocess.run(["tmux", "send-keys", "-t", session, "C-c"], check=True)
        time.sleep(1.0)
        after = subprocess.run(["tmux", "capture-pane", "-p", "-t", session], capture_output=True, text=True).stdout
        assert "WATCH-EXIT-0" in after or "WATCH-EXIT-130" in after, after
        assert "Traceback" not in after
    finally:
        subprocess.run(["tmux", "kill-session", "-t", session], capture_output=True)


def test_recorded_frames_into_a_fresh_node_do_what_the_recorded_ecu_did(tmp_path):
    """benchmarks/bench_realtime.py's ECU step on recorded data: a fresh node, synchronised
    with the recorded trip as the plant would (abs_common.freshness.synchronise), accepts and
    rejects every frame as the run's ECU did and answers every cycle (it raised SystemExit
    while the fresh node was left unsynchronised: every frame 'unsynchronised')."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_realtime
    times = bench_realtime.ecu_step_compute(tmp_path, repeats=1)
    assert times.size > 900 and (times > 0).all()
