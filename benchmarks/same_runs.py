#!/usr/bin/env python3
"""Digests of what runs compute, to show a change made nothing different: every bundled
scenario with every controller, on both schedules, and a sample of a bundled campaign's runs.

    python benchmarks/same_runs.py [--campaign robustness] [--every 10] [--out digests.txt]
                                   [--installed]
    python benchmarks/same_runs.py --compare old.txt new.txt

Each line: the run, then a SHA-256 of its trace.csv and of its result.json without the wall
clock's fields (``wall_time_s``, ``realtime_factor``), run in-process (the campaigns'
``--in-process``, which ``tests/test_campaign.py`` holds identical to the two-process run).
Run it before and after a change (``git stash``) and ``--compare`` the two files: a speed-up
that is only a speed-up gives no differing line. ``--every 0``: the bundled scenarios only.
``--installed``: run the installed package (``pip install .``, compiled where it builds:
abs_common.compiled) instead of this checkout's source; ``tests/test_compiled.py`` compares
the two. In a private network namespace, as anything that opens a bus.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

if "--installed" in sys.argv:          # not this checkout: what pip installed
    sys.path = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parents[1]]
else:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from abs_bench import campaign, inprocess, scenario as scenario_mod  # noqa: E402
from abs_common import compiled  # noqa: E402
from abs_common.codec import Codec  # noqa: E402

WALL_CLOCK = ("wall_time_s", "realtime_factor")
KEY = bytes(range(16))           # MACs differ by key: one fixed key for the digests


def digest(out: Path) -> tuple[str, str]:
    trace = hashlib.sha256((out / "trace.csv").read_bytes()).hexdigest()[:16]
    result = json.loads((out / "result.json").read_text())
    for name in WALL_CLOCK:
        result.pop(name, None)
    text = json.dumps(result, sort_keys=True).encode()
    return trace, hashlib.sha256(text).hexdigest()[:16]


def runs(name: str, every: int):
    """(label, scenario, controller): the bundled scenarios, then every ``every``-th run of
    campaign ``name``."""
    codec = Codec()
    for base in scenario_mod.bundled_names():
        sc = scenario_mod.load(base, codec)
        for schedule in ("frame", "clock"):
            for controller in ("smc", "aftsmc"):
                yield f"{base}/{schedule}/{controller}", \
                    scenario_mod.with_timing(sc, schedule=schedule), controller
    if every <= 0:
        return
    path = campaign._bundled(name) or name
    _, tasks = campaign.load(path, codec)
    for task in tasks[::every]:
        sc = scenario_mod.from_dict(task.document, task.name, codec)
        yield f"{name}/{task.key}", sc, task.controller


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--campaign", default="robustness")
    parser.add_argument("--every", type=int, default=10)
    parser.add_argument("--out")
    parser.add_argument("--compare", nargs=2, metavar=("OLD", "NEW"))
    parser.add_argument("--installed", action="store_true",
                        help="the installed package, not this checkout's source")
    ns = parser.parse_args()
    if ns.compare:
        try:
            old, new = (dict(line.split(" ", 1) for line in Path(f).read_text().splitlines())
                        for f in ns.compare)
        except (OSError, ValueError) as error:
            print(f"same_runs.py: --compare: {error}", file=sys.stderr)
            return 2
        differ = sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))
        for label in differ:
            print(f"{label}: {old.get(label, '(absent)')} -> {new.get(label, '(absent)')}")
        print(f"{len(old)} runs against {len(new)}: {len(differ)} differ")
        return 1 if differ else 0
    print(f"same_runs.py: {Path(inprocess.__file__).parents[1]}, core {compiled.describe()}",
          file=sys.stderr)
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        for n, (label, sc, controller) in enumerate(runs(ns.campaign, ns.every)):
            out = Path(tmp) / str(n)
            inprocess.run(sc, controller, out, key=KEY)
            lines.append(f"{label} {' '.join(digest(out))}")
            print(lines[-1], flush=True)
    if ns.out:
        Path(ns.out).write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
