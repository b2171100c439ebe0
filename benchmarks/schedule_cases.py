#!/usr/bin/env python3
"""The cases of the issue "One ECU on both schedules", as numbers: lockstep against wall-clock
real time on its table, and lost or late sensor frames on both schedules.

    python benchmarks/schedule_cases.py [--no-realtime] [--out DIR] [--case NAME --repeat N]

Part 1 (skipped with --no-realtime): each case of the issue's table, AFTSMC, adaptive
set-point, as `abs-sim run FILE` (lockstep) and `abs-sim run FILE --realtime` (two processes on
the wall clock; one sample each: run it on a quiet machine, inside a private network
namespace). Part 2: bus faults on the paper's road (10 % loss of each sensor frame, a
WheelSpeed one cycle late, a 20 ms WheelSpeed burst), in-process, lockstep and the clock
schedule in simulated time (500 us jitter). Prints distance ratio and slip MAE per run.
``--out DIR`` keeps every run's folder (trace.csv, result.json, bus.asc, the nodes' logs):
a wall-clock outlier is one sample, gone unless kept. ``--case NAME`` (repeatable) runs only
that case of part 1, ``--repeat N`` times on the wall clock.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import tomli_w

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from abs_bench import inprocess, scenario as scenario_mod  # noqa: E402
from abs_bench.runner import RunRequest, run_one  # noqa: E402
from abs_common.codec import Codec  # noqa: E402

ROAD = {"vehicle": {"initial_speed_mps": 16.7}, "road": {"preset": "paper-dry"}}
TABLE = {
    "wheel-minus3": {**ROAD, "duration_s": 8.0,
                     "fault": [{"target": "wheel_speed_sensor", "start_s": 0.2, "value": -3.0}]},
    "wheel-plus3": {**ROAD, "duration_s": 8.0,
                    "fault": [{"target": "wheel_speed_sensor", "start_s": 0.2, "value": 3.0}]},
    "wheel-plus3-snow": {"vehicle": {"initial_speed_mps": 16.7}, "road": {"preset": "snow"},
                         "duration_s": 20.0,
                         "fault": [{"target": "wheel_speed_sensor", "start_s": 0.2, "value": 3.0}]},
    "three-in-turn-ice": {"vehicle": {"initial_speed_mps": 16.7, "mass_kg": 290.0},
                          "road": {"preset": "ice"}, "duration_s": 60.0,
                          "fault": [{"target": "hydraulic_actuator", "start_s": 0.3, "end_s": 1.5, "value": -100.0},
                                    {"target": "vehicle_speed_sensor", "start_s": 1.5, "end_s": 3.0, "value": 1.0},
                                    {"target": "hydraulic_actuator", "start_s": 3.0, "value": -100.0}]},
    "speed-drift": {**ROAD, "duration_s": 8.0, "fault": [{"target": "vehicle_speed_sensor", "kind": "drift",
                                                          "start_s": 0.3, "value": 1.0}]},
    "speed-plus3-early": {**ROAD, "duration_s": 8.0,
                          "fault": [{"target": "vehicle_speed_sensor", "start_s": 0.05, "value": 3.0}]},
}
BUS = {
    "wheel-loss-10": [{"frame": "WheelSpeed", "action": "drop", "probability": 0.1}],
    "speed-loss-10": [{"frame": "VehicleSpeed", "action": "drop", "probability": 0.1}],
    "feedback-loss-10": [{"frame": "BrakeFeedback", "action": "drop", "probability": 0.1}],
    "wheel-late-1": [{"frame": "WheelSpeed", "action": "delay", "delay_cycles": 1}],
    "wheel-burst-20ms": [{"frame": "WheelSpeed", "action": "drop", "start_s": 0.5, "end_s": 0.52}],
}


def fmt(result: dict) -> str:
    ratio, mae = result["distance_ratio"], result["slip_mae"]
    return (f"{'n/a' if ratio is None else format(ratio, '.4f')} (MAE {'n/a' if mae is None else format(mae, '.4f')}"
            f"{', ' + ','.join(result['degraded_modes']) if result['degraded_modes'] else ''})")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--no-realtime", action="store_true", help="part 2 only (no wall clock)")
    parser.add_argument("--out", help="keep every run's folder here (default: a temporary one)")
    parser.add_argument("--case", choices=sorted(TABLE), action="append",
                        help="part 1 only, this case of the table (repeatable)")
    parser.add_argument("--repeat", type=int, default=1, metavar="N",
                        help="N wall-clock samples of each case of part 1 (one lockstep run)")
    ns = parser.parse_args()
    codec = Codec()
    with tempfile.TemporaryDirectory() as scratch:
        tmp = ns.out or scratch
        Path(tmp).mkdir(parents=True, exist_ok=True)
        if not ns.no_realtime:
            print("| case | lockstep | --realtime |\n|---|---|---|")
            for name, doc in TABLE.items():
                if ns.case and name not in ns.case:
                    continue
                path = Path(tmp) / f"{name}.toml"
                path.write_text(tomli_w.dumps({**doc, "name": name}))
                sc = scenario_mod.load(str(path), codec)
                lock = run_one(RunRequest(sc, "aftsmc", Path(tmp) / "lock" / name, scenario_path=str(path)))
                walls = [fmt(run_one(RunRequest(sc, "aftsmc", Path(tmp) / "wall" / name / str(i),
                                                scenario_path=str(path), realtime=True)))
                         for i in range(ns.repeat)]
                print(f"| {name} | {fmt(lock)} | {', '.join(walls)} |", flush=True)
            print()
            if ns.case:
                return 0
        print("| bus fault | lockstep | clock (virtual, 500 us jitter) |\n|---|---|---|")
        for name, rules in BUS.items():
            out = []
            for timing in ({}, {"schedule": "clock", "sensor_jitter_us": 500.0, "seed": 1}):
                sc = scenario_mod.from_dict({**ROAD, "name": name, "duration_s": 6.0, "bus_fault": rules,
                                             "timing": timing}, name, codec)
                out.append(fmt(inprocess.run(sc, "aftsmc", Path(tmp) / "bus" / name / (timing.get("schedule") or "frame"))))
            print(f"| {name} | {out[0]} | {out[1]} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
