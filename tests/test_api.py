"""The Python API (abs_bench.run, build_scenario, run_campaign): one run in this process or
as processes gives the same trace, scenarios built in code validate as files do, and the
trace comes back as the numpy array of trace.csv."""

from __future__ import annotations

import csv

import numpy as np
import pytest

import abs_bench
from abs_common.errors import ConfigError


def test_a_run_carries_its_verdict_its_trace_and_its_folder(tmp_path):
    run = abs_bench.run("paper-fig8", "aftsmc", out=tmp_path / "r")
    assert (run.status, run.verdict, run.exit_code) == ("completed", "stopped", 0)
    assert 1.0 < run.ratio < 1.02 and run.stopping_distance_m == run.result["stopping_distance_m"]
    rows = list(csv.DictReader(open(tmp_path / "r" / "trace.csv")))
    assert len(run.trace) == len(rows) and run.trace.dtype.names == tuple(rows[0])
    assert np.allclose(run.trace["slip"], [float(r["slip"]) for r in rows])
    assert run["out"] == str(tmp_path / "r") and run["verdict"] == "stopped"


def test_a_scenario_built_in_code_changes_what_it_names_and_validates(tmp_path):
    sc = abs_bench.build_scenario("paper-fig8", vehicle={"mass_kg": 400.0}, fault=[])
    assert sc.vehicle.mass_kg == 400.0 and sc.vehicle.initial_speed_mps == 16.7 and sc.fault == []
    with pytest.raises(ConfigError, match=r"vehicle\.mass_kg: Expected float >= 50"):
        abs_bench.build_scenario("paper-fig8", vehicle={"mass_kg": 1.0})
    with pytest.raises(ConfigError, match="schedule 'fast'"):
        abs_bench.run(sc, schedule="fast", out=tmp_path / "x")
    clock = abs_bench.run(sc, schedule="clock", out=tmp_path / "clock")
    assert clock.verdict == "stopped"
    assert abs_bench.run(sc, schedule="clock", out=tmp_path / "clock2").trace.tobytes() == clock.trace.tobytes()


@pytest.mark.process
def test_in_process_and_as_processes_give_the_same_trace(tmp_path):
    faults = [{"frame": "WheelSpeed", "action": "drop", "probability": 0.05, "start_s": 0.3}]
    a = abs_bench.run("paper-fig8", bus_faults=faults, out=tmp_path / "a")
    b = abs_bench.run("paper-fig8", bus_faults=faults, in_process=False, out=tmp_path / "b")
    assert b.status == "completed"
    assert (a.out / "trace.csv").read_bytes() == (b.out / "trace.csv").read_bytes()


def test_a_campaign_returns_its_table(tmp_path):
    camp = tmp_path / "c.toml"
    camp.write_text('name = "c"\nbase = "nominal"\n[axes]\n"vehicle.mass_kg" = [300.0, 400.0]\n')
    table = abs_bench.run_campaign(camp, tmp_path / "out", workers=1)
    assert table.ok and len(table.rows) == 2 and (table.column("distance_ratio") < 1.05).all()
    again = abs_bench.run_campaign(camp, tmp_path / "out", workers=1)
    assert again.summary.reused == 2 and again.rows == table.rows
