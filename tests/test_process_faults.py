"""The bench around faults of its own processes and files: a campaign whose folder cannot be
written, a store racing itself, a campaign stopped by SIGTERM to its process group or killed;
an ECU stopped (SIGSTOP) for a while mid-stop, in lockstep and in real time; the plant killed.
The car stops, the verdict matches the trace, and nothing recorded is lost."""

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from abs_bench import campaign
from abs_common.errors import ConfigError
from abs_common.loopback import fresh_channel
from testkeys import TEST_KEY

HARNESS = "import sys; from abs_bench.harness import main; sys.exit(main())"
TINY = """
name = "tiny"
base = "nominal"
controllers = ["aftsmc"]
[axes]
"vehicle.initial_speed_mps" = [6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0]
"""


def wait_for_rows(out: Path, plant: subprocess.Popen, rows: int) -> None:
    """Until the running plant's trace.csv has ``rows`` lines (a minute at most)."""
    deadline = time.monotonic() + 60
    while not (out / "trace.csv").exists() or len((out / "trace.csv").read_text().splitlines()) < rows:
        assert time.monotonic() < deadline and plant.poll() is None
        time.sleep(0.005)


def kill(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait()


def harness(*args, timeout=120, **kw):
    return subprocess.run([sys.executable, "-c", HARNESS, *args], capture_output=True, text=True,
                          timeout=timeout, **kw)


@pytest.mark.parametrize("where", ["file", "/dev/full", "/proc/version"])
def test_a_campaign_folder_that_cannot_be_written_is_one_line_and_exit_2(tmp_path, where):
    (tmp_path / "tiny.toml").write_text(TINY)
    if where == "file":
        where = str(tmp_path / "plain")
        Path(where).write_text("not a folder")
    proc = harness("campaign", str(tmp_path / "tiny.toml"), "--in-process", "--out", where)
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr


def test_a_read_only_folder_is_refused_before_any_run(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    (tmp_path / "ro").mkdir(mode=0o500)
    with pytest.raises(ConfigError, match="cannot write there"):
        campaign.writable(tmp_path / "ro" / "out")


def test_two_stores_of_one_run_at_once_never_raise_nor_leave_staging_folders(tmp_path):
    task = campaign.Task("abcdef0123456789", "aftsmc", {}, {"name": "x"}, "x")
    files = {"result.json": json.dumps({"status": "completed"}), "trace.csv": "t_s\n0\n" * 200}
    errors = []

    def worker():
        for _ in range(150):
            try:
                campaign.store(tmp_path, task, files)
            except Exception as error:           # noqa: BLE001 - counted, asserted below
                errors.append(error)

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert errors == []
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [task.key]
    assert json.loads((tmp_path / "runs" / task.key / "result.json").read_text())["status"] == "completed"


@pytest.mark.process
@pytest.mark.parametrize("how", ["group-sigterm", "kill-9"])
def test_a_campaign_stopped_by_its_group_or_killed_leaves_no_process_and_says_so(tmp_path, how):
    (tmp_path / "tiny.toml").write_text(TINY.replace("nominal", "paper-fig8"))
    out = tmp_path / "out"
    scratch = tmp_path / "tmp"              # the campaign's temporary folders (TMPDIR)
    scratch.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", HARNESS, "campaign", str(tmp_path / "tiny.toml"),
                             "--workers", "2", "--out", str(out), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env={**os.environ, "TMPDIR": str(scratch)})
    deadline = time.monotonic() + 60
    while not (out / "runs").is_dir() or not any(p.name[0] != "." for p in (out / "runs").iterdir()):
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGTERM if how == "group-sigterm" else signal.SIGKILL)
    try:
        _, err = proc.communicate(timeout=30)       # exits, promptly
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    if how == "group-sigterm":
        assert proc.returncode == 143, err           # 128 + SIGTERM
        assert "Traceback" not in err
        rows = list(csv.DictReader(open(out / "runs.csv")))
        assert rows and all(r["status"] in ("completed", "failed") for r in rows)
        # each worker stopped its run and removed the run's folders (its logs, the nodes'
        # freshness state) before it ended; kill -9 leaves them, as it leaves everything
        assert sorted(p.name for p in scratch.iterdir()) == []
    time.sleep(1.0)
    left = subprocess.run(["pgrep", "-f", str(tmp_path)], capture_output=True, text=True).stdout.split()
    assert left == [], f"processes left behind: {left}"


@pytest.mark.process
@pytest.mark.parametrize("realtime", [False, True])
# 1.5 s: longer than the ECU's reset_gap_s (1 s: it must resume, not start a new drive) and
# shorter than the rest of the stop on the driver's locked wheel (about 1.9 s from where the
# pause starts): 2 s let a loaded machine's car stop inside the pause, with nothing to take back
@pytest.mark.parametrize("pause_s", [0.02, 0.3, 1.5])
def test_an_ecu_stopped_for_a_while_mid_stop_hands_over_and_takes_back_the_brake(tmp_path, realtime, pause_s):
    channel = fresh_channel()
    out = tmp_path / "run"
    env = {**os.environ, "ABS_SECOC_KEY": TEST_KEY.hex()}
    plant = subprocess.Popen([sys.executable, "-m", "abs_bench.plant", "--channel", channel, "--scenario",
                              "nominal", "--out", str(out), "--quiet", "--lockstep-timeout", "0.05",
                              *(["--realtime"] if realtime else [])], env=env)
    ecu = subprocess.Popen([sys.executable, "-m", "ecu", "--channel", channel, "--quiet",
                            "--secoc-state", str(tmp_path / "ecu.fv"),
                            *(["--schedule", "clock"] if realtime else [])], env=env)
    try:
        wait_for_rows(out, plant, 150)
        ecu.send_signal(signal.SIGSTOP)
        time.sleep(pause_s)
        ecu.send_signal(signal.SIGCONT)
        plant.wait(120)
    finally:
        kill(plant, ecu)
    result = json.loads((out / "result.json").read_text())
    with open(out / "trace.csv") as f:
        trace = list(csv.DictReader(f))
    assert result["status"] == "completed" and result["stopped"], result["reason"]
    base = any(r["plant_mode"] == "1" for r in trace)
    # the verdict says what the trace shows: a pause long enough for the deadline is the
    # driver's brake, reported; then ABS again
    assert (result["verdict"] == "stopped-degraded") == (base or bool(result["degraded_modes"]))
    # after the longest hand-over (the pause's), the ECU took the brake back (a loaded machine
    # may add a short one of its own later, reported like any other)
    modes = "".join(r["plant_mode"] for r in trace[:-1])     # the last row is the stop's
    longest = max(modes.split("0"), key=len)
    assert "0" in modes[modes.index(longest) + len(longest):] if longest else modes[-1] == "0"
    # within 1.10 x the limit, or the driver's brake (which locks the wheel) for the time the
    # ECU was gone: in real time the pause itself, in lockstep a few cycles
    base_cycles = sum(r["plant_mode"] == "1" for r in trace)
    assert result["distance_ratio"] < 1.10 or (realtime and base_cycles >= 0.8 * pause_s / 0.002)
    assert plant.returncode == {"stopped": 0, "stopped-degraded": 4}[result["verdict"]]


@pytest.mark.process
def test_a_killed_plant_is_a_failed_run_with_the_trace_it_recorded(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", HARNESS, "run", "paper-fig8", "--controller", "aftsmc",
                             "--realtime", "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (out / "trace.csv").exists() or len((out / "trace.csv").read_text().splitlines()) < 200:
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.01)
    found = subprocess.run(["pgrep", "-f", f"abs_bench.plant.*{out}"], capture_output=True, text=True)
    os.kill(int(found.stdout.split()[0]), signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    result = json.loads((out / "result.json").read_text())
    assert proc.returncode == 1 and result["status"] == "failed" and "abs-plant" in result["reason"]
    assert result["sim_time_s"] > 0.3                # what it recorded is there, and said
    assert "Traceback" not in err


# --- availability around the bench -------------------------------------------------------
class Flooder(threading.Thread):
    """Other traffic on the bus at ``rate_hz``: frames of ``frame_id``, random bytes."""

    def __init__(self, channel: str, frame_id: int, rate_hz: float) -> None:
        super().__init__(daemon=True)
        from abs_common.loopback import UdpLoopbackBus
        self.bus = UdpLoopbackBus(channel=channel)
        self.frame_id, self.period = frame_id, 1.0 / rate_hz
        self.stop = threading.Event()
        self.sent = 0

    def run(self) -> None:
        import can
        rng = __import__("random").Random(5)
        burst = max(1, int(0.001 / self.period))          # frames per millisecond
        while not self.stop.is_set():
            for _ in range(burst):
                self.bus.send(can.Message(arbitration_id=self.frame_id, is_extended_id=False,
                                          data=bytes(rng.randrange(256) for _ in range(8))))
                self.sent += 1
            time.sleep(max(self.period * burst, 0.0005))

    def close(self) -> None:
        self.stop.set()
        self.join(5)
        self.bus.shutdown()


@pytest.mark.process
@pytest.mark.parametrize("frame_id, rate_hz", [(0x7FF, 30.0), (0x100, 20_000.0)])
def test_a_run_starts_and_completes_on_a_bus_with_other_traffic(tmp_path, frame_id, rate_hz):
    channel = fresh_channel()
    flood = Flooder(channel, frame_id, rate_hz)
    flood.start()
    time.sleep(0.3)                                         # traffic before the run starts
    try:
        proc = harness("run", "nominal", "--controller", "aftsmc", "--channel", channel,
                       "--out", str(tmp_path / "run"), timeout=180)
    finally:
        flood.close()
    assert proc.returncode == 0, proc.stderr
    result = json.loads((tmp_path / "run" / "result.json").read_text())
    assert result["verdict"] == "stopped" and result["distance_ratio"] < 1.05
    assert flood.sent > 5


@pytest.mark.process
def test_a_plant_that_never_gets_an_answer_in_time_brakes_with_the_driver_never_coasts(tmp_path):
    proc = harness("run", "nominal", "--controller", "aftsmc", "--lockstep-timeout", "1e-9",
                   "--out", str(tmp_path / "run"), timeout=180)
    result = json.loads((tmp_path / "run" / "result.json").read_text())
    with open(tmp_path / "run" / "trace.csv") as f:
        trace = list(csv.DictReader(f))
    # in Normal mode a fresh command was applied within the deadline (3 cycles): else the
    # driver's brake (a held command, or none, never lets the car coast)
    coasting = [r["t_s"] for i, r in enumerate(trace[:-1]) if i >= 4 and r["plant_mode"] == "0"
                and not any(trace[j]["cmd_ok"] == "1" for j in range(i - 3, i + 1))]
    assert coasting == []
    assert result["stopped"] and proc.returncode in (0, 4)
    assert proc.returncode == {"stopped": 0, "stopped-degraded": 4}[result["verdict"]]


@pytest.mark.process
def test_nodes_with_different_keys_say_what_was_heard_and_why_it_was_refused(tmp_path):
    channel = fresh_channel()
    ecu = subprocess.Popen([sys.executable, "-m", "ecu", "--channel", channel, "--quiet"],
                           env={**os.environ, "ABS_SECOC_KEY": "00112233445566778899aabbccddeeff"})
    try:
        plant = subprocess.run([sys.executable, "-m", "abs_bench.plant", "--channel", channel,
                                "--scenario", "nominal", "--startup-timeout", "3", "--quiet"],
                               capture_output=True, text=True, timeout=60,
                               env={**os.environ, "ABS_SECOC_KEY": TEST_KEY.hex()})
    finally:
        ecu.kill()
        ecu.wait()
    assert plant.returncode == 1
    line = plant.stderr.strip().splitlines()[-1]
    assert "no ECU heard" in line and "bad_mac" in line and "another key" in line, line
    assert "is abs-ecu running" not in line


@pytest.mark.process
def test_a_lockstep_peer_stopped_for_good_ends_the_run_as_a_silent_ecu(tmp_path):
    """--lockstep-peers holds the plant's timeout while the ECU is stopped (SIGSTOP: state T,
    not asleep), so a stop of a few seconds costs only time; but an ECU that never runs again
    must not hold the run for ever: after the plant's 10 s silence bound the run ends, failed,
    naming the silent ECU, with what it recorded."""
    channel = fresh_channel()
    out = tmp_path / "run"
    env = {**os.environ, "ABS_SECOC_KEY": TEST_KEY.hex()}
    ecu = subprocess.Popen([sys.executable, "-m", "ecu", "--channel", channel, "--quiet",
                            "--secoc-state", str(tmp_path / "ecu.fv")], env=env)
    plant = subprocess.Popen([sys.executable, "-m", "abs_bench.plant", "--channel", channel, "--scenario",
                              "nominal", "--out", str(out), "--quiet", "--lockstep-timeout", "0.05",
                              "--lockstep-peers", str(ecu.pid)], env=env, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_rows(out, plant, 150)
        ecu.send_signal(signal.SIGSTOP)
        stopped = time.monotonic()
        _, err = plant.communicate(timeout=60)
        waited = time.monotonic() - stopped
    finally:
        kill(plant, ecu)
    result = json.loads((out / "result.json").read_text())
    assert plant.returncode == 1 and result["status"] == "failed", err
    assert "ECU silent" in result["reason"] and "Traceback" not in err
    assert 10.0 <= waited < 30.0
    # the wait held the timeout while the ECU was stopped: one cycle timed out, at the bound
    assert result["nodes"]["plant"]["timeouts"] == 1, result["nodes"]["plant"]
