#!/usr/bin/env python3
"""Does virtual real time reproduce real time on the wall clock?

    python benchmarks/check_virtual_time.py [--jitter-us 800] [--write docs/virtual-time.md]

For each case (every fault target, a drift, an intermittent fault, a road change), the same
scenario three ways, AFTSMC, adaptive set-point: lockstep (the frame schedule), `abs-sim run
--realtime --send-jitter-us J` (two processes on the wall clock) and the same scenario with
`[timing] schedule = "clock"`, `sensor_jitter_us = J` in simulated time (abs_bench.virtual).
Prints the distance ratio and slip MAE of each, and the differences virtual - wall clock.
The wall-clock run is one sample of a random process (its jitter and the machine's stalls are
not the virtual run's seeded ones): compare on a quiet machine, and expect the differences to
scatter around 0. Exit 1 if a case differs by more than 0.005 in ratio or slip MAE.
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
from abs_common.cli import number  # noqa: E402
from abs_common.codec import Codec  # noqa: E402

BASE = {"duration_s": 12.0, "vehicle": {"initial_speed_mps": 16.7}, "road": {"preset": "paper-dry"}}
CASES = {
    "nominal": {},
    "hydraulic-minus200": {"fault": [{"target": "hydraulic_actuator", "start_s": 0.3, "value": -200.0}]},
    "motor-minus100": {"fault": [{"target": "motor_actuator", "start_s": 0.3, "value": -100.0}]},
    "speed-plus2": {"fault": [{"target": "vehicle_speed_sensor", "start_s": 0.4, "value": 2.0}]},
    "wheel-minus3": {"fault": [{"target": "wheel_speed_sensor", "start_s": 0.2, "value": -3.0}]},
    "wheel-plus3-snow": {"road": {"preset": "snow"}, "duration_s": 25.0,
                     "fault": [{"target": "wheel_speed_sensor", "start_s": 0.2, "value": 3.0}]},
    "drift-plus1": {"fault": [{"target": "vehicle_speed_sensor", "kind": "drift", "start_s": 0.3, "value": 1.0}]},
    "intermittent-speed": {"fault": [{"target": "vehicle_speed_sensor", "start_s": 0.2, "value": 2.0,
                                      "on_s": 0.05, "off_s": 0.1}]},
    "dry-to-wet": {"road": {"preset": "dry-asphalt",
                            "change": [{"at_m": 6.0, "preset": "wet-asphalt"}]}},
}


def scenario(name: str, extra: dict, timing: dict | None, codec: Codec):
    doc = {**BASE, **extra, "name": name}
    if timing:
        doc["timing"] = timing
    return scenario_mod.from_dict(doc, name, codec)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jitter-us", type=number(0.0, 1900.0), default=800.0)
    parser.add_argument("--latency-us", type=number(0.0, 1900.0), default=60.0,
                        help="the virtual bus's latency (udp_loopback's is tens of us)")
    parser.add_argument("--write", help="also write the table (markdown) here")
    ns = parser.parse_args()
    codec = Codec()
    rows, worst = [], 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for name, extra in CASES.items():
            sc = scenario(name, extra, None, codec)
            path = Path(tmp) / f"{name}.toml"
            path.write_text(tomli_w.dumps({**BASE, **extra, "name": name}))
            lock = inprocess.run(sc, "aftsmc", Path(tmp) / "lock" / name)
            wall = run_one(RunRequest(sc, "aftsmc", Path(tmp) / "wall" / name, scenario_path=str(path),
                                      realtime=True, plant_extra=("--send-jitter-us", repr(ns.jitter_us))))
            virt = inprocess.run(scenario(name, extra, {"schedule": "clock", "sensor_jitter_us": ns.jitter_us,
                                                        "bus_latency_us": ns.latency_us, "seed": 1}, codec),
                                 "aftsmc", Path(tmp) / "virt" / name)
            d_ratio = (virt["distance_ratio"] or 9.0) - (wall["distance_ratio"] or 9.0)
            d_mae = (virt["slip_mae"] or 0.0) - (wall["slip_mae"] or 0.0)
            worst = max(worst, abs(d_ratio), abs(d_mae))
            rows.append((name, lock, wall, virt, d_ratio, d_mae))
    head = ("| case | lockstep ratio | wall clock ratio | virtual ratio | d ratio | "
            "lockstep MAE | wall MAE | virtual MAE | d MAE |")
    lines = [head, "|---" * 9 + "|"]
    f = lambda v, fmt=".4f": "n/a" if v is None else format(v, fmt)  # noqa: E731
    for name, lock, wall, virt, d_ratio, d_mae in rows:
        lines.append(f"| {name} | {f(lock['distance_ratio'])} | {f(wall['distance_ratio'])} | "
                     f"{f(virt['distance_ratio'])} | {d_ratio:+.4f} | {f(lock['slip_mae'])} | "
                     f"{f(wall['slip_mae'])} | {f(virt['slip_mae'])} | {d_mae:+.4f} |")
    text = "\n".join(lines)
    print(text)
    print(f"worst |difference|: {worst:.4f} (target <= 0.005)")
    if ns.write:
        Path(ns.write).write_text(
            f"# Virtual real time against the wall clock\n\n`python benchmarks/check_virtual_time.py "
            f"--jitter-us {ns.jitter_us:g}` (AFTSMC, adaptive set-point, jitter {ns.jitter_us:g} us, "
            f"virtual bus latency {ns.latency_us:g} us).\n\n{text}\n\nworst |difference|: {worst:.4f}\n")
    return 0 if worst <= 0.005 else 1


if __name__ == "__main__":
    sys.exit(main())
