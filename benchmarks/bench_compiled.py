#!/usr/bin/env python3
"""The compiled core against the pure-Python one, in wall-clock time, on this machine.

    python benchmarks/bench_compiled.py [--rounds 3] [--runs 4] [--steps 20000]

Run with the Python of an environment where ``pip install .`` built the compiled core
(abs_common.compiled): "installed" is that package, "source" this checkout's pure-Python
modules with the same packages. Each round times both, one after the other, in processes of
their own: the plant's physics step alone (``--steps`` steps of a braking wheel) and in-process
paper-fig8 AFTSMC stops (``--runs`` of them after a warm-up, as a campaign worker runs them).
The table gives the best round of each (the least disturbed) and the ratio. The VM's noise is
of the size of the gain: compare the ratio, and count instructions
(``count_instructions.py --against installed``) for a figure that holds. In a private network
namespace, as anything that opens a bus.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = """
import json, sys, tempfile, time
from pathlib import Path
from abs_bench import inprocess, scenario
from abs_common import compiled
from abs_common.timing import freeze_process
from plant_emulator import physics
from plant_emulator.node import Recording
steps, runs = int(sys.argv[1]), int(sys.argv[2])
p = physics.PlantParams()
s0 = s = physics.PlantState.rolling(27.0, p)
t0 = time.perf_counter()
for i in range(steps):
    s = physics.step(s, 50.0, 800.0 if i % 50 < 25 else 200.0, p, 0.002)
    if s.V_mps < 1.0:
        s = s0
step_us = (time.perf_counter() - t0) / steps * 1e6
sc = scenario.load("paper-fig8")
with tempfile.TemporaryDirectory() as d:
    inprocess.run(sc, "aftsmc", Path(d) / "warm", key=bytes(16), recording=Recording())
    freeze_process()
    t0 = time.perf_counter()
    for i in range(runs):
        inprocess.run(sc, "aftsmc", Path(d) / str(i), key=bytes(16), recording=Recording())
    run_ms = (time.perf_counter() - t0) / runs * 1e3
print(json.dumps({"core": compiled.describe(), "step_us": step_us, "run_ms": run_ms}))
"""


def measure(mode: str, steps: int, runs: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if mode == "source":
        env["PYTHONPATH"] = str(ROOT)
    with tempfile.TemporaryDirectory() as cwd:      # not the checkout: python -c puts cwd first
        done = subprocess.run([sys.executable, "-c", CHILD, str(steps), str(runs)], cwd=cwd,
                              env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"bench_compiled: {mode}: {(done.stderr.strip().splitlines() or ['failed'])[-1]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--runs", type=int, default=4)
    parser.add_argument("--steps", type=int, default=20_000)
    ns = parser.parse_args()
    found: dict[str, list[dict]] = {"source": [], "installed": []}
    for _ in range(ns.rounds):
        for mode in found:
            found[mode].append(measure(mode, ns.steps, ns.runs))
    if found["installed"][0]["core"].startswith("pure"):
        print("bench_compiled: the installed package is pure Python (pip install . in this "
              "environment builds the compiled one)", file=sys.stderr)
        return 2
    best = {mode: {k: min(r[k] for r in rows) for k in ("step_us", "run_ms")}
            for mode, rows in found.items()}
    print(f"best of {ns.rounds} rounds; installed: {found['installed'][0]['core']}\n")
    print("| | source (pure Python) | installed | installed / source |")
    print("|---|---|---|---|")
    for key, label in (("step_us", "physics step (us)"), ("run_ms", "in-process paper-fig8 AFTSMC run (ms)")):
        a, b = best["source"][key], best["installed"][key]
        print(f"| {label} | {a:.1f} | {b:.1f} | {b / a:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
