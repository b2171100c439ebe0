"""Every verdict checked against the trace it came from, on the cases that used to lie: a
degraded mode from t = 0, a wheel speed one cycle late (the plant must not coast on a held
command), a command stream that never arrives. In-process lockstep runs: the same nodes,
gates and protocol as the two-process run (tests/test_campaign.py checks they agree)."""

import csv

import pytest

from abs_bench import inprocess
from abs_bench.report import results
from abs_bench.scenario import from_dict
from abs_common.codec import Codec

CODEC = Codec()
BASE = {"duration_s": 6.0, "vehicle": {"initial_speed_mps": 16.7}, "road": {"preset": "paper-dry"}}


def run(tmp_path, name, **extra):
    sc = from_dict({**BASE, "name": name, **extra}, name, CODEC)
    result = inprocess.run(sc, "aftsmc", tmp_path / name)
    with open(tmp_path / name / "trace.csv") as f:
        trace = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    check_against_trace(result, trace, sc.end_speed_mps)
    return result, trace


def check_against_trace(result, trace, end_speed):
    """What a verdict claims, recomputed from the trace alone."""
    stopped = trace[-1]["V_mps"] <= end_speed
    assert result["stopped"] == stopped
    base = [r["t_s"] for r in trace if r["plant_mode"] == 1]
    startup_only = bool(base) and base == [r["t_s"] for r in trace[:len(base)]] \
        and len(base) <= results.STARTUP_CYCLES
    ecu_degraded = any(r["ecu_mode"] in (3, 4) for r in trace)
    degraded = ecu_degraded or (bool(base) and not startup_only)
    expected = "not-stopped" if not stopped else "stopped-degraded" if degraded else "stopped"
    assert result["verdict"] == expected
    assert results.exit_code(result) == {"stopped": 0, "stopped-degraded": 4, "not-stopped": 3}[expected]
    # never a coasting plant: in Normal mode a fresh command was applied within the deadline
    for i, r in enumerate(trace[:-1]):
        if r["plant_mode"] == 0 and i >= 4:
            assert any(trace[j]["cmd_ok"] for j in range(i - 3, i + 1)), r["t_s"]


def test_a_command_stream_dropped_from_t0_is_a_degraded_stop_not_a_clean_one(tmp_path):
    result, trace = run(tmp_path, "no-command", bus_fault=[{"frame": "TorqueCommand", "action": "drop"}])
    assert result["verdict"] == "stopped-degraded" and result["degraded_modes"] == ["BaseBraking"]
    assert all(r["plant_mode"] == 1 for r in trace)          # the driver's brake, all along
    assert "plant BaseBraking from 0.000 s" in results.one_line(result)


def test_wheel_speed_garbled_from_t0_is_degraded(tmp_path):
    result, _ = run(tmp_path, "garbled", bus_fault=[{"frame": "WheelSpeed", "action": "corrupt", "bits": 64}])
    assert result["verdict"] == "stopped-degraded"


def test_a_wheel_speed_one_cycle_late_is_controlled_not_coasted(tmp_path):
    result, trace = run(tmp_path, "late", bus_fault=[{"frame": "WheelSpeed", "action": "delay",
                                                       "delay_cycles": 1}])
    assert result["stopped"] and result["distance_ratio"] < 1.10
    assert result["nodes"]["plant"]["late"] > 100             # late commands, applied
    applied = [r for r in trace if r["plant_mode"] == 0]
    assert len(applied) > 0.9 * len(trace)


@pytest.mark.parametrize("name", ["nominal", "paper-fig8"])
def test_clean_runs_start_without_a_degraded_mode(tmp_path, name):
    from abs_bench.scenario import load
    sc = load(name, CODEC)
    result = inprocess.run(sc, "aftsmc", tmp_path / name)
    with open(tmp_path / name / "trace.csv") as f:
        trace = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    check_against_trace(result, trace, sc.end_speed_mps)
    assert result["verdict"] == "stopped"


def test_a_run_too_short_for_its_road_says_so(tmp_path):
    """paper-fig8's 5 s on snow: not a failure to brake, a run that ended first; the verdict
    line names duration_s and how long the stop needs."""
    result, _ = run(tmp_path, "short", duration_s=3.0, road={"preset": "snow"})
    assert result["verdict"] == "not-stopped" and result["end_speed_mps"] > 5.0
    line = results.one_line(result)
    assert "duration_s = 3 s" in line and "raise duration_s" in line
    ideal = float(line.split("takes about ")[1].split(" s")[0])
    assert 7.0 < ideal < 12.0          # 16.7 m/s on snow (mu 0.19): about 9 s


def test_a_run_that_stops_has_no_hint(tmp_path):
    result, _ = run(tmp_path, "long-enough")
    assert result["stopped"] and result["hint"] is None


def test_a_controller_that_does_not_stop_in_time_enough_gets_no_hint(tmp_path):
    """The paper's SMC on Fig. 8 rolls on at 2 m/s after 5 s, 2.5 times the stop at the limit:
    its own failure, not a short run."""
    from abs_bench.scenario import load
    sc = load("paper-fig8", CODEC)
    result = inprocess.run(sc, "smc", tmp_path / "smc")
    assert result["verdict"] == "not-stopped" and result["hint"] is None
    assert "raise duration_s" not in results.one_line(result)
