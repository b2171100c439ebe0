#!/usr/bin/env python3
"""Campaign throughput: runs per minute with 1 and 2 workers, two processes per run and in one
process, on this machine, in one invocation (compare the ratios, not the absolute figures).

    python benchmarks/bench_campaign.py [--runs 16] [--big 200]

``--big N`` also times an N-run campaign (in-process, 2 workers).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from abs_bench import campaign  # noqa: E402

TEMPLATE = """
name = "bench"
base = "paper-fig8"
controllers = ["aftsmc"]
[axes]
"vehicle.initial_speed_mps" = {{ start = 10.0, stop = 20.0, num = {n} }}
"""


def timed(n: int, workers: int, in_process: bool, folder: Path) -> float:
    path = folder / f"c{n}-{workers}-{in_process}.toml"
    path.write_text(TEMPLATE.format(n=n))
    t0 = time.perf_counter()
    summary = campaign.run_campaign(str(path), folder / path.stem, workers=workers,
                                    in_process=in_process, progress=False, report=False)
    wall = time.perf_counter() - t0
    assert summary.executed == n and summary.failed == 0, summary.line()
    return wall


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=16)
    parser.add_argument("--big", type=int, default=0)
    ns = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for in_process in (False, True):
            for workers in (1, 2):
                wall = timed(ns.runs, workers, in_process, folder)
                rows.append((in_process, workers, wall, ns.runs / wall * 60))
        big = timed(ns.big, 2, True, folder) if ns.big else None
    print(f"machine: {platform.node()} {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    print(f"{ns.runs} runs of paper-fig8 (AFTSMC, 10-20 m/s) per row\n")
    print("| mode | workers | wall (s) | runs/min |")
    print("|---|---|---|---|")
    for in_process, workers, wall, rate in rows:
        print(f"| {'in-process' if in_process else 'two processes'} | {workers} | {wall:.1f} | {rate:.0f} |")
    rate = {(r[0], r[1]): r[3] for r in rows}
    print(f"\n2 workers / 1 worker: two processes {rate[(False, 2)] / rate[(False, 1)]:.2f}x, "
          f"in-process {rate[(True, 2)] / rate[(True, 1)]:.2f}x")
    print(f"in-process / two processes, per run (1 worker): {rate[(True, 1)] / rate[(False, 1)]:.2f}x")
    if big is not None:
        print(f"{ns.big}-run campaign, in-process, 2 workers: {big:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
