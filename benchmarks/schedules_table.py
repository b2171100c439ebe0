#!/usr/bin/env python3
"""A campaign's runs on both schedules, side by side: the frame schedule (lockstep) and the
clock schedule (virtual real time), from the campaign's runs.csv.

    python benchmarks/schedules_table.py abs-sim-out/robustness [--write docs/schedules-robustness.md]

Per schedule: runs, did not stop, mean and median distance ratio of the runs that stopped,
share within 1.05, worst; then the pairs (the same point on both schedules): the share with
|clock - frame| <= 0.01 and the worst pairs. The worst leaves out the runs at a physical bound
(a brake stuck above the tyre's torque: runs.csv's ``bound_ratio``, result.json's
``physical_bound``), which are counted and listed apart with their bound.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
from pathlib import Path

from abs_bench.campaign import METRICS
from abs_bench.report import fdi


# runs.csv's result columns (every other column is the run's point)
RESULTS = (*METRICS, *fdi.row_values({}))


def schedule_of(row: dict) -> str:
    try:
        return json.loads(row.get("timing") or "{}").get("schedule", "frame")
    except ValueError:
        return row.get("timing.schedule") or "frame"


def point_of(row: dict) -> str:
    """The run's point without its schedule: what pairs a frame run with its clock twin (the
    timing keys drawn for the clock run alone, its stalls, left out too)."""
    return json.dumps({k: v for k, v in row.items() if k not in ("key", "timing")
                       and not k.startswith("timing.") and k.split(".")[0] not in RESULTS}, sort_keys=True)


def campaign_rows(doc: str, prog: str) -> tuple[argparse.Namespace, list[dict]] | None:
    """The command line of a table script (a campaign folder, ``--write``) and the folder's
    runs.csv rows; None after one error line if it cannot be read."""
    parser = argparse.ArgumentParser(prog=prog, description=doc.split("\n\n")[0])
    parser.add_argument("folder", help="a campaign's output folder (with runs.csv)")
    parser.add_argument("--write", help="also write the tables (markdown) here")
    ns = parser.parse_args()
    path = Path(ns.folder) / "runs.csv"
    try:
        with open(path, newline="") as f:
            return ns, list(csv.DictReader(f))
    except OSError as error:
        print(f"{prog}: error: {path}: {error.strerror or error}", file=sys.stderr)
        return None


def main() -> int:
    read = campaign_rows(__doc__, "schedules_table")
    if read is None:
        return 2
    ns, rows = read
    lines = ["| schedule | runs | did not stop | failed | mean ratio | median | within 1.05 | worst | at a physical bound |",
             "|---|---|---|---|---|---|---|---|---|"]
    by_schedule: dict[str, list[dict]] = {}
    bounded: list[tuple[str, dict]] = []
    for row in rows:
        by_schedule.setdefault(schedule_of(row), []).append(row)
    for schedule, group in sorted(by_schedule.items()):
        ratios = [float(r["distance_ratio"]) for r in group if r["distance_ratio"] and r["status"] == "completed"]
        not_stopped = sum(r["verdict"] == "not-stopped" for r in group)
        failed = sum(r["status"] != "completed" for r in group)
        within = sum(x <= 1.05 for x in ratios) / len(ratios) if ratios else 0.0
        free = [float(r["distance_ratio"]) for r in group if r["distance_ratio"] and r["status"] == "completed"
                and not r.get("bound_ratio")]
        bounded += [(schedule, r) for r in group if r.get("bound_ratio")]
        lines.append(f"| {schedule} | {len(group)} | {not_stopped} | {failed} | "
                     f"{statistics.fmean(ratios):.4f} | {statistics.median(ratios):.4f} | "
                     f"{within:.1%} | {max(free, default=float('nan')):.3f} | "
                     f"{sum(s == schedule for s, _ in bounded)} |" if ratios else f"| {schedule} | {len(group)} | - |")
    pairs = {}
    for row in rows:
        pairs.setdefault(point_of(row), {})[schedule_of(row)] = row
    diffs = []
    for point, twins in pairs.items():
        if "frame" in twins and "clock" in twins and twins["frame"]["distance_ratio"] and twins["clock"]["distance_ratio"]:
            diffs.append((float(twins["clock"]["distance_ratio"]) - float(twins["frame"]["distance_ratio"]),
                          twins["frame"]["key"], twins["clock"]["key"]))
    if bounded:
        lines += ["", "At a physical bound (left out of the worst; the locked-wheel bound of each):", ""]
        lines += [f"- {s}: {float(r['distance_ratio']):.3f} against {float(r['bound_ratio']):.3f}, "
                  f"runs/{r['key']}/" for s, r in sorted(bounded, key=lambda sr: -float(sr[1]["distance_ratio"]))]
    text = "\n".join(lines)
    if diffs:
        close = sum(abs(d) <= 0.01 for d, _, _ in diffs) / len(diffs)
        text += (f"\n\nPairs (one point on both schedules): {len(diffs)}; |clock - frame| <= 0.01 for "
                 f"{close:.1%}; mean clock - frame {statistics.fmean(d for d, _, _ in diffs):+.4f}.\n\n"
                 "Largest differences (clock - frame; runs/<key>/ of each):\n\n")
        for d, fk, ck in sorted(diffs, key=lambda x: -abs(x[0]))[:8]:
            text += f"- {d:+.4f}: frame {fk}, clock {ck}\n"
    print(text)
    if ns.write:
        # how to make these numbers again: the campaign's own name (report.md's title), not
        # the folder this machine wrote it to
        report = Path(ns.folder) / "report.md"
        title = report.read_text().split("\n", 1)[0] if report.is_file() else ""
        name = title.split("`")[1] if title.count("`") >= 2 else Path(ns.folder).name
        Path(ns.write).write_text(f"# Both schedules: campaign `{name}`\n\n`abs-sim campaign {name} "
                                  f"--in-process --out OUT && python benchmarks/schedules_table.py OUT`\n\n"
                                  f"{text}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
