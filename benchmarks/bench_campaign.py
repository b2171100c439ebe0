#!/usr/bin/env python3
"""Campaign throughput: runs per minute with 1 and 2 workers, two processes per run and in one
process, on this machine, in one invocation (compare the ratios, not the absolute figures).

    python benchmarks/bench_campaign.py [--runs 16] [--big 200] [--base paper-fig8]
                                        [--against OLD_CHECKOUT | --installed] [--repeat 2]

Each row is a campaign of ``--runs`` paper-fig8 stops (AFTSMC, 10-20 m/s, 1.2-2.0 s of
braking), and an in-process "overhead" row of as many 20 ms runs (what a run costs besides its
cycles: building the nodes, the limit, result.json). ``--big N`` also times an N-run campaign
(in-process, 2 workers, the default storage) on ``--base``, 10-20 m/s: issue 22's "10,000 runs
of the robustness base" is ``--big 10000 --base robustness-base``. ``--against DIR``: the same rows for another checkout's code (a
``git worktree`` of an older commit), interleaved with this one's ``--repeat`` times, so the
two are measured in the same minutes of the same machine. ``--against installed``: the package
``pip install .`` put in this environment (compiled where it builds, abs_common.compiled)
against this checkout's pure-Python source; ``--installed``: that package only. In a private
network namespace.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

HERE = Path(__file__).resolve()
if os.environ.get("ABS_CHECKOUT") != "installed":
    sys.path.insert(0, os.environ.get("ABS_CHECKOUT") or str(HERE.parents[1]))

from abs_bench import campaign  # noqa: E402

TEMPLATE = """
name = "bench"
base = "{base}"
controllers = ["aftsmc"]
[axes]
"vehicle.initial_speed_mps" = {{ start = 10.0, stop = 20.0, num = {n} }}
{extra}
"""
# an axis holds at most 1,000 points: a bigger campaign also spreads the car's mass
MASSES = '"vehicle.mass_kg" = {{ start = 290.0, stop = 410.0, num = {masses} }}\n'

OVERHEAD = '"duration_s" = [0.02]'      # the nominal stop cut at 10 cycles: a run's fixed cost


def timed(n: int, workers: int, in_process: bool, folder: Path, extra: str = "",
          base: str = "paper-fig8") -> float:
    path = folder / f"c{n}-{workers}-{in_process}-{bool(extra)}-{Path(base).stem}.toml"
    bundled = resources.files("abs_bench") / "campaigns" / f"{base}.toml"     # a campaign's base
    scenario = "nominal" if extra else str(bundled) if bundled.is_file() else base
    speeds = min(n, 1000)
    if n % speeds:
        raise SystemExit(f"bench_campaign: {n} runs: above 1,000, a multiple of 1,000")
    if n > speeds:
        extra += MASSES.format(masses=n // speeds)
    path.write_text(TEMPLATE.format(n=speeds, base=scenario, extra=extra))
    t0 = time.perf_counter()
    summary = campaign.run_campaign(str(path), folder / path.stem, workers=workers,
                                    in_process=in_process, progress=False, report=False)
    wall = time.perf_counter() - t0
    assert summary.executed == n and summary.failed == 0, summary.line()
    return wall


ROWS = (("two processes", False, 1, ""), ("two processes", False, 2, ""),
        ("in-process", True, 1, ""), ("in-process", True, 2, ""),
        ("in-process, 20 ms runs (overhead)", True, 1, OVERHEAD))


def measure(runs: int, big: int, base: str = "paper-fig8") -> dict:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, in_process, workers, extra in ROWS:
            out[f"{label}|{workers}"] = timed(runs, workers, in_process, Path(tmp), extra)
        if big:
            folder = Path(tmp) / "big"        # apart from the rows' campaigns (none is reused)
            folder.mkdir()
            out[f"{big}-run campaign on {Path(base).stem}, in-process|2"] = timed(big, 2, True, folder, base=base)
    return out


def table(walls: dict[str, list[dict]], runs: int, big: int) -> list[str]:
    names = list(walls)
    lines = ["| mode | workers | " + " | ".join(f"{n}: ms/run | {n}: runs/min" for n in names) + " |",
             "|---|---|" + "---|---|" * len(names)]
    for row in next(iter(walls.values()))[0]:
        label, workers = row.split("|")
        n = big if row.startswith(f"{big}-run") else runs
        cells = []
        for name in names:
            best = min(w[row] for w in walls[name])     # the least disturbed of the repeats
            cells += [f"{1e3 * best / n:.0f}", f"{n / best * 60:.0f}"]
        lines.append(f"| {label} | {workers} | " + " | ".join(cells) + " |")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=16)
    parser.add_argument("--big", type=int, default=0)
    parser.add_argument("--base", default="paper-fig8", help="the --big campaign's base scenario")
    parser.add_argument("--against", metavar="CHECKOUT")
    parser.add_argument("--installed", action="store_true", help="the installed package only")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)   # one measurement
    ns = parser.parse_args()
    if ns.json:
        print(json.dumps(measure(ns.runs, ns.big, ns.base)))
        return 0
    checkouts = {"this": str(HERE.parents[1])}
    if ns.installed:
        checkouts = {"installed": "installed"}
    elif ns.against == "installed":
        checkouts = {"installed": "installed", **checkouts}
    elif ns.against:
        checkouts = {"against": str(Path(ns.against).resolve()), **checkouts}
    walls: dict[str, list[dict]] = {name: [] for name in checkouts}
    for _ in range(ns.repeat):
        for name, path in checkouts.items():
            done = subprocess.run([sys.executable, str(HERE), "--json", "--runs", str(ns.runs),
                                   "--big", str(ns.big), "--base", ns.base], env={**os.environ, "ABS_CHECKOUT": path},
                                  capture_output=True, text=True)
            if done.returncode != 0:
                print(f"bench_campaign: {path}: {done.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
                return 1
            walls[name].append(json.loads(done.stdout.strip().splitlines()[-1]))
    print(f"machine: {platform.node()} {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; "
          f"{ns.runs} runs per row, best of {ns.repeat}; "
          + ", ".join(f"{n} = {p}" for n, p in checkouts.items()) + "\n")
    print("\n".join(table(walls, ns.runs, ns.big)))
    for name in checkouts:
        best = {row: min(w[row] for w in walls[name]) for row in walls[name][0]}
        rate = {row: ns.runs / wall * 60 for row, wall in best.items()}
        print(f"\n{name}: 2 workers / 1 worker: two processes "
              f"{rate['two processes|2'] / rate['two processes|1']:.2f}x, in-process "
              f"{rate['in-process|2'] / rate['in-process|1']:.2f}x; in-process / two processes, "
              f"per run (1 worker): {rate['in-process|1'] / rate['two processes|1']:.2f}x")
    if ns.against:
        a, b = ({row: min(w[row] for w in walls[n]) for row in walls[n][0]} for n in checkouts)
        print(f"\nthis / {next(iter(checkouts))}, time per run: " + ", ".join(
            f"{row.replace('|', ' x')}: {b[row] / a[row]:.2f}" for row in a))
    return 0


if __name__ == "__main__":
    sys.exit(main())
