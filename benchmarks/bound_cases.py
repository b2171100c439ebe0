#!/usr/bin/env python3
"""The stuck-brake cases of docs/campaigns.md against their physical bounds, and the
fault-free ice band where the two schedules parted until 2026-12-20 (docs/campaigns.md):

    python benchmarks/bound_cases.py [--ice-band]

In-process, AFTSMC with the adaptive set-point, 342.5 kg, the frame schedule and the clock
schedule (simulated time, the `[timing]` defaults). Per stuck-brake case: the distance ratio on
each and result.json's ``physical_bound`` (locked and best ratio, the time the wheel was locked).
``--ice-band`` adds fault-free ice from 8 to 30 m/s on both schedules. Run it inside a private
network namespace like any bench command.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import abs_bench  # noqa: E402

H, M = "hydraulic_actuator", "motor_actuator"
STUCK = [   # (label, road, V0 m/s, faults, duration s)
    ("snow 16.7 m/s, hydraulic +400 N m from 0.3 s", "snow", 16.7, [dict(target=H, start_s=0.3, value=400.0)], 40),
    ("snow 30 m/s, hydraulic +150 N m and motor +100 N m", "snow", 30.0,
     [dict(target=H, start_s=0.3, value=150.0), dict(target=M, start_s=0.6, value=100.0)], 60),
    ("ice 30 m/s, hydraulic +60 N m from 0", "ice", 30.0, [dict(target=H, start_s=0.0, value=60.0)], 120),
    ("ice 12 m/s, hydraulic +80 N m from 0.5 s", "ice", 12.0, [dict(target=H, start_s=0.5, value=80.0)], 60),
    ("ice 20 m/s, motor +100 N m", "ice", 20.0, [dict(target=M, start_s=0.3, value=100.0)], 70),
    ("ice 15 m/s, motor +60 N m from 1 s", "ice", 15.0, [dict(target=M, start_s=1.0, value=60.0)], 60),
    ("ice 20 m/s, hydraulic +150 N m on 0.1 s, off 0.2 s", "ice", 20.0,
     [dict(target=H, start_s=0.3, value=150.0, on_s=0.1, off_s=0.2)], 70),
    ("snow 25 m/s, hydraulic +300 N m on 0.15 s, off 0.1 s", "snow", 25.0,
     [dict(target=H, start_s=0.2, value=300.0, on_s=0.15, off_s=0.1)], 60),
]


def scenario(road: str, speed_mps: float, faults: list[dict], duration_s: float):
    return abs_bench.build_scenario(None, name="bound-case", vehicle={"initial_speed_mps": speed_mps},
                                    road={"preset": road}, fault=faults, duration_s=duration_s)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ice-band", action="store_true", help="also fault-free ice, 8-30 m/s")
    ns = parser.parse_args()
    print("| case | frame | clock | locked | best | locked s (frame) |\n|---|---|---|---|---|---|")
    for label, road, speed, faults, duration in STUCK:
        sc = scenario(road, speed, faults, duration)
        frame, clock = (abs_bench.run(sc, controller="aftsmc", schedule=s) for s in ("frame", "clock"))
        b = frame.physical_bound
        print(f"| {label} | {frame.ratio:.4f} ({frame.verdict}) | {clock.ratio:.4f} ({clock.verdict}) | "
              f"{b['locked_ratio']:.3f} | {b['best_ratio']:.3f} | {b['run_locked_s']:.1f} |", flush=True)
    if ns.ice_band:
        print("\n| ice, no fault (m/s) | frame | clock | clock - frame |\n|---|---|---|---|")
        for speed in (8.0, 10.0, 12.0, 14.0, 16.0, 18.0, 22.0, 30.0):
            sc = scenario("ice", speed, [], 90)
            frame, clock = (abs_bench.run(sc, controller="aftsmc", schedule=s).ratio for s in ("frame", "clock"))
            print(f"| {speed:g} | {frame:.4f} | {clock:.4f} | {clock - frame:+.4f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
