#!/usr/bin/env python3
"""Real time against lockstep across roads and speeds: does the time-triggered ECU stop the
car in real time wherever it does in lockstep, and what does its schedule look like?

    python benchmarks/realtime_sweep.py [--write docs/realtime-sweep.md]

Runs, for each road preset and initial speed (390 kg, a -150 N m hydraulic bias from 0.7 s),
for other masses and faults (290 and 410 kg; +200 N m from 0.3 s, -300 N m from 1.2 s) on
wet asphalt and snow at 20 m/s, and for each bundled scenario, `abs-sim run --realtime` and the lockstep run of the same
scenario, AFTSMC, and prints a row each: both distance ratios and verdicts, and the real-time
run's period jitter p99, deadline misses, stale steps and data age p99. Short runs have few
steps, so their data-age p99 includes the 20 ms the ECU bridges after the plant's last frame.
Exit 1 if a run that stops in lockstep does not stop in real time.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from abs_bench import scenario as scenario_mod  # noqa: E402
from abs_bench.runner import RunRequest, run_one  # noqa: E402

ROADS = ("dry-asphalt", "wet-asphalt", "snow", "ice")
SPEEDS = (10.0, 25.0)
VARIANTS = [(road, 20.0, mass, fault) for road in ("wet-asphalt", "snow") for mass in (290.0, 410.0)
            for fault in ((0.3, 200.0), (1.2, -300.0))]
SCENARIO = """name = "rt-{road}-{speed:g}-{mass:g}kg-{value:g}Nm-at-{start:g}s"
duration_s = 60.0
[vehicle]
initial_speed_mps = {speed!r}
mass_kg = {mass!r}
[road]
preset = "{road}"
[[fault]]
target = "hydraulic_actuator"
kind = "bias"
start_s = {start!r}
value = {value!r}
"""


def run(path: str, folder: Path, realtime: bool) -> dict:
    sc = scenario_mod.load(path)
    out = folder / f"{Path(path).stem}-{'rt' if realtime else 'ls'}"
    return run_one(RunRequest(sc, "aftsmc", out, scenario_path=path, realtime=realtime))


def ratio(result: dict) -> str:
    value = result.get("distance_ratio")
    return "n/a" if value is None else f"{value:.3f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", help="write the table to this Markdown file")
    ns = parser.parse_args()
    lines = ["| scenario | real time: ratio (verdict) | lockstep: ratio (verdict) | period jitter p99 (us) | "
             "deadline misses | stale steps | data age p99 (us) |", "|---|---|---|---|---|---|---|"]
    failed = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        paths = []
        cases = [(road, speed, 390.0, (0.7, -150.0)) for road in ROADS for speed in SPEEDS] + VARIANTS
        for road, speed, mass, (start, value) in cases:
            text = SCENARIO.format(road=road, speed=speed, mass=mass, start=start, value=value)
            path = folder / f"{text.split(chr(34))[1]}.toml"
            path.write_text(text)
            paths.append(str(path))
        paths += [str(scenario_mod.resolve_path(n)) for n in scenario_mod.bundled_names()]
        for path in paths:
            rt, ls = run(path, folder, True), run(path, folder, False)
            e = rt["timing"]["ecu"]
            name = Path(path).stem
            lines.append(f"| {name} | {ratio(rt)} ({rt['verdict']}) | {ratio(ls)} ({ls['verdict']}) | "
                         f"{e['period_jitter_s']['p99'] * 1e6:.0f} | {e['deadline_misses']} of {e['steps']} | "
                         f"{e['stale_steps']} | {e['data_age_s']['p99'] * 1e6:.0f} |")
            print(lines[-1], flush=True)
            if ls["stopped"] and not rt["stopped"]:
                failed.append(name)
    lines += ["", f"Every run that stops in lockstep stops in real time: {'yes' if not failed else 'NO: ' + ', '.join(failed)}.",
              "", f"Command: `python benchmarks/realtime_sweep.py` ({time.strftime('%Y-%m-%d')})"]
    text = "\n".join(lines)
    print(text)
    if ns.write:
        Path(ns.write).write_text("# Real time against lockstep\n\n" + __doc__.split("\n\n")[2] + "\n\n" + text + "\n")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
