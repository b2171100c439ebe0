#!/usr/bin/env python3
"""Lockstep benchmark: realtime factor of `abs-sim run paper-fig8` over the default transport.

    python benchmarks/bench_lockstep.py [--runs 5] [--scenario paper-fig8]

Prints a table (median and spread over the runs) and, with --write FILE, appends it there
with the command that made it. Target (issue 2): >= 3x real time at the DBC's Ts.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def one_run(scenario: str, out: Path, controller: str | None) -> dict:
    argv = [sys.executable, "-c", "import sys; from abs_bench.harness import main; "
            "sys.exit(main())", "run", scenario, "--out", str(out)]
    if controller:
        argv += ["--controller", controller]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True)
    total = time.perf_counter() - t0
    if proc.returncode:
        sys.exit(f"bench: run failed: {proc.stderr.strip()}")
    result = json.loads((out / "result.json").read_text())
    result["process_wall_s"] = total
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--scenario", default="paper-fig8")
    parser.add_argument("--controller")
    parser.add_argument("--write", help="append the table to this Markdown file")
    ns = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in range(ns.runs):
            rows.append(one_run(ns.scenario, Path(tmp) / str(n), ns.controller))
    rtf = [r["realtime_factor"] for r in rows]
    steps = [r["sim_time_s"] / r["Ts_s"] for r in rows]
    per_step_us = [r["wall_time_s"] / s * 1e6 for r, s in zip(rows, steps)]
    first = rows[0]
    table = [
        "| quantity | median | min | max |",
        "|---|---|---|---|",
        f"| realtime factor (sim time / lockstep wall time) | {statistics.median(rtf):.2f} | {min(rtf):.2f} | {max(rtf):.2f} |",
        f"| wall time per lockstep cycle (us) | {statistics.median(per_step_us):.0f} | {min(per_step_us):.0f} | {max(per_step_us):.0f} |",
        f"| whole `abs-sim run` incl. process start (s) | {statistics.median(r['process_wall_s'] for r in rows):.2f} | {min(r['process_wall_s'] for r in rows):.2f} | {max(r['process_wall_s'] for r in rows):.2f} |",
    ]
    header = (f"Lockstep benchmark: {ns.scenario} [{first['controller']}], Ts = "
              f"{first['Ts_s'] * 1e3:g} ms, {int(steps[0])} cycles, {ns.runs} runs, "
              f"Python {platform.python_version()} on {platform.machine()}, "
              f"{time.strftime('%Y-%m-%d')}")
    text = "\n".join([header, "", *table, "",
                      f"Command: `python benchmarks/bench_lockstep.py --runs {ns.runs} "
                      f"--scenario {ns.scenario}" + (f" --controller {ns.controller}`" if ns.controller else "`")])
    print(text)
    if ns.write:
        with open(ns.write, "a") as f:
            f.write("\n" + text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
