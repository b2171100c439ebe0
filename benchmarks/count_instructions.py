#!/usr/bin/env python3
"""Instructions per in-process run, counted by valgrind: the same figure on a quiet machine and
on a loaded one, so a small speed-up can be told from the noise of wall-clock time.

    python benchmarks/count_instructions.py [--scenario paper-fig8] [--controller aftsmc]
                                            [--against OLD_CHECKOUT]

A child process runs the scenario in-process (the campaigns' ``--in-process``) once to warm up
and freezes the heap as a campaign worker does, then ``n`` more times; it is run under
``valgrind --tool=callgrind`` with n = 1 and n = 3, and half the difference of the two counts
is one run's instructions, without the imports and the warm-up. ``--against DIR``: the same
for another checkout (a ``git worktree`` of an older commit); ``--against installed``: for
the package ``pip install .`` put in this environment (compiled where it builds,
abs_common.compiled). valgrind is about 50 times slower
than the run: a few minutes in all. Instructions are not time (a cache miss costs many), but
the interpreter's work per cycle is what a change to pure Python moves. In a private network
namespace, as anything that opens a bus.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve()

CHILD = """
import sys, tempfile
from pathlib import Path
from abs_bench import inprocess, scenario
from abs_common.timing import freeze_process
from plant_emulator.node import Recording
sc = scenario.load(sys.argv[1])
with tempfile.TemporaryDirectory() as d:
    inprocess.run(sc, sys.argv[2], Path(d) / "warm", key=bytes(16), recording=Recording())
    freeze_process()
    for i in range(int(sys.argv[3])):
        inprocess.run(sc, sys.argv[2], Path(d) / str(i), key=bytes(16), recording=Recording())
"""


def count(checkout: str, scenario: str, controller: str, n: int) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        done = subprocess.run(
            ["valgrind", "--tool=callgrind", f"--callgrind-out-file={tmp}/out",
             sys.executable, "-c", CHILD, scenario, controller, str(n)],
            env={**{k: v for k, v in os.environ.items() if k != "PYTHONPATH"}, "PYTHONHASHSEED": "0",
                 **({} if checkout == "installed" else {"PYTHONPATH": checkout})},
            capture_output=True, text=True, cwd=tmp)
    found = re.search(r"Collected : (\d+)", done.stderr)
    if done.returncode != 0 or not found:
        tail = done.stderr.strip().splitlines()[-1:] or ["no output"]
        raise SystemExit(f"count_instructions: {checkout}: the run failed: {tail[0]}")
    return int(found.group(1))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="paper-fig8")
    parser.add_argument("--controller", default="aftsmc")
    parser.add_argument("--against", metavar="CHECKOUT")
    ns = parser.parse_args()
    if shutil.which("valgrind") is None:
        print("count_instructions: valgrind is not installed (Debian: apt install valgrind)",
              file=sys.stderr)
        return 2
    checkouts = {"this": str(HERE.parents[1])}
    if ns.against == "installed":
        checkouts = {"installed": "installed", **checkouts}
    elif ns.against:
        if not (Path(ns.against) / "abs_bench").is_dir():
            print(f"count_instructions: {ns.against}: not a checkout of this project", file=sys.stderr)
            return 2
        checkouts = {"against": str(Path(ns.against).resolve()), **checkouts}
    jobs = [(name, n) for name in checkouts for n in (1, 3)]
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        counts = dict(zip(jobs, pool.map(
            lambda job: count(checkouts[job[0]], ns.scenario, ns.controller, job[1]), jobs)))
    per_run = {name: (counts[name, 3] - counts[name, 1]) / 2 for name in checkouts}
    print(f"{ns.scenario}, {ns.controller}, in-process: instructions per run (valgrind)\n")
    print("| checkout | instructions per run | total, n = 1 | total, n = 3 |")
    print("|---|---|---|---|")
    for name, path in checkouts.items():
        print(f"| {name} ({path}) | {per_run[name] / 1e9:.3f} G | {counts[name, 1] / 1e9:.3f} G "
              f"| {counts[name, 3] / 1e9:.3f} G |")
    if ns.against:
        other = next(iter(checkouts))
        print(f"\nthis / {other}, per run: {per_run['this'] / per_run[other]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
