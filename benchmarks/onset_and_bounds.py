#!/usr/bin/env python3
"""The onset loss and the stuck-brake bound quoted in docs/design.md ("Departures", "Where the
limit cannot be reached"), from the pure ECU core against the plant's tick:

    python benchmarks/onset_and_bounds.py
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from abs_bench.closed_loop import CODEC, drive, onset_lag_ms  # noqa: E402
from abs_bench.report import metrics  # noqa: E402
from ecu.params import from_settings  # noqa: E402
from plant_emulator import physics  # noqa: E402
from plant_emulator.config import PlantConfig  # noqa: E402
from plant_emulator.faults import Fault  # noqa: E402


def main() -> int:
    print("| set-point | actuator lead | onset lag (ms) | V0 x lag (m) | distance ratio |")
    print("|---|---|---|---|---|")
    for setpoint in (0.2, "adaptive"):
        for lead in (1.0, 4.0):
            params = replace(from_settings(CODEC, "aftsmc", setpoint), lag_speedup=lead)
            tr, _ = drive(params=params)
            lag = onset_lag_ms(tr)
            print(f"| {setpoint} | {lead:g}x | {lag:.1f} | {16.7 * lag / 1e3:.3f} | {tr['ratio']:.4f} |")
    stuck = (Fault("hydraulic_actuator", "bias", 0.3, None, 400.0),)
    tr, es = drive("snow", faults=list(stuck), duration_s=60.0)
    cfg = PlantConfig(replace(physics.PlantParams(), tyre=physics.ROAD_PRESETS["snow"]), faults=stuck)
    bound, limit = metrics.stuck_brake_bound(cfg), metrics.limit_distance_along_m(cfg)
    print(f"\nsnow, hydraulic stuck +400 N m from 0.3 s: ratio {tr['ratio']:.3f}; physical bound "
          f"(result.json): locked wheel {bound['locked_distance_m'] / limit:.3f}, best "
          f"{bound['best_distance_m'] / limit:.3f}; f_ah_hat {es.observers.hydraulic.f_ah_hat:.0f} N m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
