"""``abs-ecu --step-log``: every control step's inputs on file, stepped again offline
(ecu.steplog) to the same outputs bit for bit, to see a set-point or an observer on the wall
clock or on hardware, where the bus does not show them."""

import subprocess
import sys

from abs_bench import inprocess
from abs_bench.scenario import from_dict
from abs_common.codec import Codec
from ecu import steplog
from ecu.node import EcuNode

CODEC = Codec()


def test_a_step_log_steps_the_ecu_again_to_the_same_outputs(tmp_path, monkeypatch):
    outs, logs = [], []

    class Logged(EcuNode):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.step_log = steplog.StepLog(tmp_path / "steps.bin", {"controller": "aftsmc",
                                                                     "schedule": "clock"})
            logs.append(self.step_log)

        def _diagnose(self, out):
            outs.append(out)
            super()._diagnose(out)

    monkeypatch.setattr(inprocess, "EcuNode", Logged)
    sc = from_dict({"name": "ice", "duration_s": 4.0, "vehicle": {"initial_speed_mps": 12.0},
                    "road": {"preset": "ice"}, "fault": [{"target": "vehicle_speed_sensor", "start_s": 0.3,
                                                          "value": 1.0}],
                    "timing": {"schedule": "clock", "sensor_jitter_us": 800.0, "seed": 5,
                               "stall": [{"node": "ecu", "at_s": 0.4, "duration_ms": 9.0}]}}, "ice", CODEC)
    inprocess.run(sc, "aftsmc", tmp_path / "run")
    logs[0].close()
    settings, records = steplog.read(tmp_path / "steps.bin")
    again = [out for _, _, out in steplog.replay(settings, records, CODEC)]
    assert len(again) == len(outs) > 1500 and again == outs
    assert {kind for kind, _, _ in records} >= {"init", "step"}
    # a file cut short (a run that died) gives the steps before the cut
    cut = tmp_path / "cut.bin"
    cut.write_bytes((tmp_path / "steps.bin").read_bytes()[:-7])
    assert len(steplog.read(cut)[1]) == len(records) - 1
    # and the CSV of every step, as a user reads it
    out = subprocess.run([sys.executable, "-m", "ecu.steplog", str(tmp_path / "steps.bin"), "--out",
                          str(tmp_path / "steps.csv")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = (tmp_path / "steps.csv").read_text().splitlines()
    assert lines[0].startswith("k,mode,lam,lam_ref") and len(lines) == len(outs) + 1


def test_a_file_that_is_not_a_step_log_is_one_line(tmp_path):
    bad = tmp_path / "trace.csv"
    bad.write_text("t_s,V_mps\n0,1\n")
    out = subprocess.run([sys.executable, "-m", "ecu.steplog", str(bad)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 1 and out.stderr.count("\n") == 1 and "trace.csv" in out.stderr
    assert "Traceback" not in out.stderr


def test_a_step_log_the_ecu_cannot_write_is_one_line_and_no_run(channel):
    from conftest import run_cli
    out = run_cli("abs-ecu", "--channel", channel, "--no-auth", "--step-log", "/proc/no/such/steps.bin", timeout=60)
    assert out.returncode != 0 and "--step-log /proc/no/such/steps.bin" in out.stderr
    assert "Traceback" not in out.stderr and out.stderr.strip().count("\n") == 0
