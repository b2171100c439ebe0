"""Every verdict checked against the trace it came from, on the cases that used to lie: a
degraded mode from t = 0, a wheel speed one cycle late (the plant must not coast on a held
command), a command stream that never arrives. In-process lockstep runs: the same nodes,
gates and protocol as the two-process run (tests/test_campaign.py checks they agree)."""

import csv
from dataclasses import replace

import pytest

from abs_bench import inprocess
from abs_bench.report import campaign_report, metrics, results
from abs_bench.scenario import from_dict
from abs_common.codec import Codec
from plant_emulator import physics
from plant_emulator.config import PlantConfig
from plant_emulator.faults import Fault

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
    assert result["physical_bound"] is None      # paper-fig8's -200 N m: a brake that releases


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


def test_a_brake_stuck_above_the_tyres_torque_is_named_with_its_bound(tmp_path):
    """+400 N m of hydraulic bias on snow (the tyre's peak about 205 N m): result.json names
    the physical bound, with the locked wheel's stop (1.90 x, as a slide from the onset gives)
    and the best any controller could do; the run is within the locked bound, and a campaign
    leaves it out of its worst. Every claim checked against the trace."""
    result, trace = run(tmp_path, "stuck", duration_s=40.0, road={"preset": "snow"},
                        fault=[{"target": "hydraulic_actuator", "kind": "bias", "start_s": 0.3, "value": 400.0}])
    bound = result["physical_bound"]
    assert bound is not None and bound["cause"].startswith("hydraulic_actuator bias +400 N m")
    assert bound["from_s"] == pytest.approx(0.3) and bound["brake_floor_nm"] == pytest.approx(400.0)
    assert 190.0 < bound["tyre_peak_nm"] < 215.0 and bound["tyre_locked_nm"] < bound["tyre_peak_nm"]
    assert bound["locked_ratio"] == pytest.approx(1.90, abs=0.02)
    assert 1.0 < bound["best_ratio"] <= bound["locked_ratio"]
    assert result["verdict"] == "stopped" and result["distance_ratio"] > 1.10
    assert result["distance_ratio"] <= bound["locked_ratio"] and results.at_physical_bound(result)
    # the trace: the brake never went below its floor, and the wheel slid locked as claimed
    after = [r for r in trace if r["t_s"] >= 0.35 and r["V_mps"] > 0.5]
    assert min(r["T_h_nm"] for r in after) > 395.0
    dt = trace[1]["t_s"] - trace[0]["t_s"]
    locked = dt * sum(r["omega_radps"] <= 0.0 for r in after)
    assert bound["run_locked_s"] == pytest.approx(locked, abs=2 * dt) and locked > 10.0
    assert "physical bound: hydraulic_actuator" in results.one_line(result)
    s = campaign_report.stats([1.02, result["distance_ratio"]], [False, results.at_physical_bound(result)])
    assert s["max"] == 1.02 and s["at_bound"] == 1


def test_a_run_too_short_for_its_stuck_brakes_bound_says_so(tmp_path):
    """+400 N m stuck on snow needs about 17 s to stop on its locked wheel, twice the 9 s at
    the limit: a 15 s run is half as long again as the limit's stop, yet too short for the
    bound. The verdict stays not-stopped (the car still moves), and the line says why and
    how long the bound's stop takes, not that the controller failed."""
    result, trace = run(tmp_path, "stuck-short", duration_s=15.0, road={"preset": "snow"},
                        fault=[{"target": "hydraulic_actuator", "kind": "bias", "start_s": 0.3, "value": 400.0}])
    bound = result["physical_bound"]
    ideal_s = 2.0 * result["limit_distance_m"] / 16.7
    assert 15.0 > 1.5 * ideal_s and bound["locked_time_s"] > 15.0
    assert result["verdict"] == "not-stopped" and trace[-1]["V_mps"] > 0.5
    line = results.one_line(result)
    assert "physical bound (a locked wheel)" in line and "raise duration_s" in line
    assert float(line.split("takes about ")[1].split(" s")[0]) == pytest.approx(bound["locked_time_s"], abs=0.05)


def cfg(road, *faults, V0=20.0):
    return PlantConfig(replace(physics.PlantParams(), tyre=physics.ROAD_PRESETS[road]),
                       initial_speed_mps=V0, faults=faults)


def test_a_bound_is_named_only_above_the_tyres_torque_and_a_pulse_costs_a_knowing_controller_little():
    # +150 N m on dry asphalt: the tyre carries 1,400; -450 N m anywhere: a request makes it up
    assert metrics.stuck_brake_bound(cfg("dry-asphalt", Fault("hydraulic_actuator", "bias", 0.3, None, 150.0))) is None
    assert metrics.stuck_brake_bound(cfg("ice", Fault("hydraulic_actuator", "bias", 0.3, None, -450.0))) is None
    # +150 N m on ice in 0.1 s pulses: above ice's 55 N m, so named, but the wheel needs
    # seconds to lock and rolls back between pulses: a controller that knows can stay near
    # the limit, while a wheel locked at each pulse barely spins up on ice
    c = cfg("ice", Fault("hydraulic_actuator", "bias", 0.3, None, 150.0, on_s=0.1, off_s=0.2))
    bound, limit = metrics.stuck_brake_bound(c), metrics.limit_distance_along_m(c)
    assert bound["brake_floor_nm"] == 150.0 and 50.0 < bound["tyre_peak_nm"] < 60.0
    assert bound["best_distance_m"] / limit < 1.02 < 1.3 < bound["locked_distance_m"] / limit
