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

import numpy as np  # noqa: E402

from abs_bench.closed_loop import CODEC, drive, onset_lag_ms  # noqa: E402
from ecu.params import from_settings  # noqa: E402
from plant_emulator import physics  # noqa: E402
from plant_emulator.faults import Fault  # noqa: E402


def locked_bound_ratio(trace: dict, road: str, onset_s: float) -> float:
    """The car sliding on a locked wheel from ``onset_s`` on (Euler, 1 ms), over the limit."""
    p = replace(physics.PlantParams(), tyre=physics.ROAD_PRESETS[road])
    i = int(np.argmax(trace["t"] >= onset_s))
    x, V, dt = float(trace["x"][i]), float(trace["V"][i]), 1e-3
    while V > 0.5:
        a = p.c_a * V * V / p.m_kg + physics.mu(1.0, V, p.tyre) * p.g_mps2
        x, V = x + V * dt - 0.5 * a * dt * dt, V - a * dt
    d_stop = float(np.interp(0.5, trace["V"][::-1], trace["x"][::-1]))
    return x / (d_stop / trace["ratio"])


def main() -> int:
    print("| set-point | actuator lead | onset lag (ms) | V0 x lag (m) | distance ratio |")
    print("|---|---|---|---|---|")
    for setpoint in (0.2, "adaptive"):
        for lead in (1.0, 4.0):
            params = replace(from_settings(CODEC, "aftsmc", setpoint), lag_speedup=lead)
            tr, _ = drive(params=params)
            lag = onset_lag_ms(tr)
            print(f"| {setpoint} | {lead:g}x | {lag:.1f} | {16.7 * lag / 1e3:.3f} | {tr['ratio']:.4f} |")
    tr, es = drive("snow", faults=[Fault("hydraulic_actuator", "bias", 0.3, None, 400.0)], duration_s=60.0)
    print(f"\nsnow, hydraulic stuck +400 N m from 0.3 s: ratio {tr['ratio']:.3f}, "
          f"locked wheel from the onset {locked_bound_ratio(tr, 'snow', 0.3):.3f}, "
          f"f_ah_hat {es.observers.hydraulic.f_ah_hat:.0f} N m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
