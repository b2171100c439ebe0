"""Virtual real time (abs_bench.virtual, a scenario's ``[timing]``): the clock schedule in
simulated time is deterministic, keeps every mechanism of the ECU on, and a stall behaves as
on the wall clock (the plant's deadline, base braking, the ECU's resume), all reported."""

import csv

import pytest

from abs_bench import campaign, inprocess
from abs_bench.scenario import from_dict
from abs_common.codec import Codec
from abs_common.errors import ConfigError

CODEC = Codec()
BASE = {"duration_s": 8.0, "vehicle": {"initial_speed_mps": 16.7}, "road": {"preset": "paper-dry"}}


def run(tmp_path, name, timing, **extra):
    sc = from_dict({**BASE, "name": name, "timing": timing, **extra}, name, CODEC)
    result = inprocess.run(sc, "aftsmc", tmp_path / name)
    with open(tmp_path / name / "trace.csv") as f:
        return result, list(csv.DictReader(f))


CLOCK = {"schedule": "clock", "sensor_jitter_us": 800.0, "ecu_drift_ppm": 200.0, "seed": 3}


def test_the_clock_schedule_in_simulated_time_is_the_same_bit_for_bit(tmp_path):
    fault = [{"target": "wheel_speed_sensor", "start_s": 0.2, "value": -3.0}]
    a, _ = run(tmp_path, "a", CLOCK, fault=fault)
    b, _ = run(tmp_path, "b", CLOCK, fault=fault)
    assert (tmp_path / "a" / "trace.csv").read_bytes() == (tmp_path / "b" / "trace.csv").read_bytes()
    assert a["mode"] == "virtual-clock" and a["ecu_params"]["command_delay_cycles"] == 0
    assert a["verdict"] == "stopped" and a["distance_ratio"] < 1.04
    # one algorithm: the wheel-speed step is found on the clock schedule too
    assert a["timing"]["ecu"]["steps"] > 900 and a["timing"]["ecu"]["stale_steps"] > 0
    other, _ = run(tmp_path, "c", {**CLOCK, "seed": 4}, fault=fault)
    assert other["distance_ratio"] != a["distance_ratio"]        # the seed is the jitter's


def test_an_ecu_stall_longer_than_the_deadline_is_the_drivers_brake_then_abs_again(tmp_path):
    timing = {**CLOCK, "stall": [{"node": "ecu", "at_s": 0.5, "duration_ms": 30.0}]}
    result, trace = run(tmp_path, "ecu-stall", timing)
    base = [float(r["t_s"]) for r in trace if r["plant_mode"] == "1" and float(r["t_s"]) > 0.01]
    assert base and 0.5 < base[0] < 0.52 and base[-1] < 0.56      # within the stall, and after it
    assert result["verdict"] == "stopped-degraded" and "BaseBraking" in result["degraded_modes"]
    assert trace[-2]["plant_mode"] == "0" and result["distance_ratio"] < 1.10
    short, _ = run(tmp_path, "short", {**CLOCK, "stall": [{"node": "ecu", "at_s": 0.5, "duration_ms": 4.0}]})
    assert short["verdict"] == "stopped"                             # inside the deadline: bridged


@pytest.mark.parametrize("jitter_us", [800.0, 3000.0])
def test_a_wheel_the_drivers_brake_locked_during_a_stall_leaves_no_phantom_fault(tmp_path, jitter_us):
    # the ECU stops for 420 ms: the plant's deadline hands the brake to the driver, whose
    # 1500 N m locks the wheel. A locked wheel says nothing of the tyre force, so the ECU back
    # learns no speed-sensor offset from it, reads the slip right once the wheel turns, and
    # the car stops (it once coasted to the end of the run on a phantom -10 m/s offset)
    stall = {"node": "ecu", "at_s": 0.32, "duration_ms": 420.0}
    result, trace = run(tmp_path, "lock", {**CLOCK, "sensor_jitter_us": jitter_us, "seed": 7, "stall": [stall]})
    assert any(r["plant_mode"] == "1" and float(r["slip"]) == 1.0 for r in trace)   # it locked
    assert result["verdict"] == "stopped-degraded" and result["distance_ratio"] < 1.25
    assert max(abs(float(r["f_sv_hat_mps"])) for r in trace) < 0.1
    rolling = [r for r in trace if float(r["t_s"]) > 1.0 and float(r["V_mps"]) > 1.0]
    assert max(abs(float(r["ecu_slip"]) - float(r["slip"])) for r in rolling) < 0.05


@pytest.mark.parametrize("road", ["paper-dry", "ice"])
@pytest.mark.parametrize("node", ["plant", "ecu"])
def test_a_takeover_the_ecu_did_not_see_is_not_learnt_as_an_actuator_fault(tmp_path, road, node):
    # an 8 ms stall: the plant takes the brake for 3-4 cycles. The ECU sees those cycles'
    # feedback late, unusable (the receive gate recovering) or not at all, and then the base
    # brake's torque decaying. It used to learn that as a hydraulic bias of +200 to +700 N m
    # (on the wall clock the slip then swung from 0.05 to 0.35 on ice); the feedback's
    # PlantMode, every cycle, and the cycles it did not see now say the torque was not its own
    stall = {"node": node, "at_s": 0.5, "duration_ms": 8.0}
    _, trace = run(tmp_path, "takeover", {**CLOCK, "seed": 7, "stall": [stall]},
                   road={"preset": road}, duration_s=1.0)
    assert any(r["plant_mode"] == "1" for r in trace if float(r["t_s"]) > 0.5)     # it took over
    after = [abs(float(r["f_ah_hat_nm"])) for r in trace if 0.5 < float(r["t_s"]) < 0.8]
    assert max(after) < 50.0            # EcuStatus's threshold of an actuator fault (the DBC)


def test_a_plant_stall_is_caught_up_and_the_ecu_resumes(tmp_path):
    timing = {**CLOCK, "stall": [{"node": "plant", "at_s": 0.6, "duration_ms": 20.0}]}
    result, _ = run(tmp_path, "plant-stall", timing)
    assert result["status"] == "completed" and result["stopped"] and result["distance_ratio"] < 1.10


@pytest.mark.parametrize("timing, problem", [
    ({"schedule": "frame", "sensor_jitter_us": 100.0}, "need schedule"),
    ({"schedule": "clock", "ecu_drift_ppm": 1e6}, "ecu_drift_ppm"),
    ({"schedule": "clock", "stall": [{"node": "gateway", "at_s": 0.1, "duration_ms": 5.0}]}, "node"),
    ({"schedule": "clock", "jitter": 5}, "unknown key"),
])
def test_a_bad_timing_table_is_one_line_naming_it(timing, problem):
    with pytest.raises(ConfigError, match=problem):
        from_dict({**BASE, "name": "bad", "timing": timing}, "bad.toml", CODEC)


def test_a_campaign_runs_both_schedules_side_by_side(tmp_path):
    (tmp_path / "both.toml").write_text('''
name = "both"
base = "nominal"
controllers = ["aftsmc"]
[axes]
"timing.schedule" = ["frame", "clock"]
"vehicle.initial_speed_mps" = [10.0, 16.7]
''')
    summary = campaign.run_campaign(str(tmp_path / "both.toml"), tmp_path / "out", workers=1,
                                    in_process=True, progress=False)
    assert summary.executed == 4 and summary.failed == 0
    rows = list(csv.DictReader(open(tmp_path / "out" / "runs.csv")))
    by = {(r["timing.schedule"], r["vehicle.initial_speed_mps"]): float(r["distance_ratio"]) for r in rows}
    for speed in ("10.0", "16.7"):    # the clock schedule's command acts a cycle later
        assert abs(by[("clock", speed)] - by[("frame", speed)]) <= 0.015



def test_fault_free_ice_stops_alike_on_both_schedules(tmp_path):
    """One ECU on both schedules, on the plainest case: ice without a fault, 14 m/s. The clock
    schedule's plant takes a request when it arrives, part of the way into its period, so the
    brake torque kinks between two samples; the trapezoid of the two read ice's tyre force a
    third of the truth over the brake's onset, the road's first fit on those samples held the
    set-point at 0.14 for the whole stop (1.031, against 1.0015 on the frame schedule). The
    road's sample now takes the torque's mean over the step from the actuators' lags
    (ecu.observers.lag_mean_excess)."""
    sc = {"duration_s": 60.0, "vehicle": {"initial_speed_mps": 14.0}, "road": {"preset": "ice"}}
    frame, _ = run(tmp_path, "frame", {"schedule": "frame"}, **sc)
    clock, trace = run(tmp_path, "clock", {"schedule": "clock"}, **sc)
    assert frame["verdict"] == clock["verdict"] == "stopped"
    assert abs(clock["distance_ratio"] - frame["distance_ratio"]) <= 0.005
    assert clock["distance_ratio"] < 1.01
    # ice peaks near 0.02 slip: past the onset the wheel should be held near it, not at 0.13
    held = [float(r["slip"]) for r in trace if 2.0 <= float(r["t_s"]) <= 4.0]
    assert sum(held) / len(held) < 0.06


def test_a_wheel_speed_a_cycle_late_stops_alike_on_both_schedules(tmp_path):
    """WheelSpeed one cycle late, the other frames on time (a bus fault of the injector): the
    torque feedback is a cycle newer than the wheel's speed. The road's samples pair the
    speed's change with the torque of its own cycle (``EcuInputs.brake_lead``); taken as the
    wheel's, the next cycle's torque read the road's first samples wrong, and the clock
    schedule held the paper's road 0.08 below its peak for 0.3 s (1.036 against 1.016)."""
    bus = [{"frame": "WheelSpeed", "action": "delay", "delay_cycles": 1}]
    frame, _ = run(tmp_path, "frame", {"schedule": "frame"}, bus_fault=bus, duration_s=6.0)
    clock, _ = run(tmp_path, "clock", {"schedule": "clock", "sensor_jitter_us": 500.0, "seed": 1},
                   bus_fault=bus, duration_s=6.0)
    assert frame["verdict"] == clock["verdict"] == "stopped"
    assert frame["distance_ratio"] < 1.02 and clock["distance_ratio"] < 1.02
    assert abs(clock["distance_ratio"] - frame["distance_ratio"]) <= 0.005


@pytest.mark.parametrize("stall_ms", [5.0, 7.0, 11.0])
def test_after_an_ecu_stall_its_steps_compute_for_the_plants_cycle_again(tmp_path, monkeypatch, stall_ms):
    # a late release and its catch-up in one plant period: counted in releases, the step's
    # instant ran 2-3 cycles ahead of the samples for good, each step moved its measurements
    # that far on by the model, and a wall-clock ice stop braked at 1.146 x the limit
    from ecu import core
    seen, step = [], core.step

    def recording(state, inputs, params, gains):
        seen.append(inputs.sample_lag)
        return step(state, inputs, params, gains)

    monkeypatch.setattr(core, "step", recording)
    timing = {"schedule": "clock", "sensor_jitter_us": 300.0, "seed": 2,
              "stall": [{"node": "ecu", "at_s": 0.5, "duration_ms": stall_ms}]}
    result, _ = run(tmp_path, "stall", timing)
    after = seen[round(0.6 / 0.002):]
    assert len(after) > 500 and max(after) == 0                 # every step on the newest cycle
    assert result["timing"]["ecu"]["skipped_releases"] >= 1
    assert result["timing"]["ecu"]["same_cycle_releases"] >= 1   # the catch-up: nothing to step


def test_an_ecu_stall_past_the_deadline_resynchronises_it_on_what_the_drivers_brake_did(tmp_path):
    # 20 ms without a step: the plant brakes on the driver's 1500 N m from the fourth cycle,
    # the wheel drops 6 rad/s. The ECU back used to take the 10 cycles as one and read the drop
    # as a wheel-speed sensor step and a speed-sensor offset (f_sv_hat 0.8 m/s, its slip 0.04
    # low for the rest of the stop, 1.049 x the limit against 1.005); beyond what prediction
    # bridges it now resynchronises, as a WheelSpeed counter's gap does on the frame schedule
    road = {"road": {"preset": "snow"}, "vehicle": {"initial_speed_mps": 15.0, "mass_kg": 350.0}}
    quiet, calm = run(tmp_path, "quiet", CLOCK, **road)
    stalled, trace = run(tmp_path, "stalled", {**CLOCK, "stall": [{"node": "ecu", "at_s": 0.4, "duration_ms": 20.0}]},
                         **road)
    assert any(r["plant_mode"] == "1" for r in trace)                       # the driver's brake
    assert stalled["distance_ratio"] - quiet["distance_ratio"] < 0.005
    assert max(abs(float(r["f_sv_hat_mps"])) for r in trace) < 0.1

    def slip_error(rows):      # the ECU's slip against the true one, once rolling again
        errors = [abs(float(r["ecu_slip"]) - float(r["slip"])) for r in rows
                  if float(r["t_s"]) > 0.6 and float(r["V_mps"]) > 1.0]
        return sum(errors) / len(errors)

    assert slip_error(trace) < slip_error(calm) + 0.005
