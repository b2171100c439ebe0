"""Fault detection and isolation over a campaign's runs, per fault target and schedule.

    abs-sim campaign robustness --in-process --out OUT
    python benchmarks/fdi_table.py OUT [--write docs/fdi-robustness.md]

Reads runs.csv and each run's result.json (``fault_detection``, abs_bench.report.fdi): how many
faulted runs set the DTC of their target, detection times (p50, p95, max) for the sizes the
targets hold (sensor biases >= 1 m/s or 2 rad/s, actuator biases >= 100 N m), isolation,
false alarms on fault-free runs, and each drift's size when it was detected.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

LARGE = {"vehicle_speed_sensor": 1.0, "wheel_speed_sensor": 2.0, "hydraulic_actuator": 100.0,
         "motor_actuator": 100.0}


def _schedule(row: dict) -> str:
    timing = row.get("timing") or ""
    return "clock" if "clock" in timing else "frame"


def collect(out: Path):
    rows = list(csv.DictReader(open(out / "runs.csv")))
    per = defaultdict(lambda: {"runs": 0, "detected": 0, "isolated": 0, "times": [], "large": [],
                               "drift_at": [], "latent": 0})
    free = defaultdict(lambda: [0, 0, set()])     # schedule -> [runs, with a false alarm, codes]
    bus = defaultdict(lambda: [0, 0])             # schedule -> [bus faults, a lost-frame DTC set]
    for row in rows:
        path = out / "runs" / row["key"] / "result.json"
        if not path.exists():
            continue
        result = json.loads(path.read_text())
        fd = result.get("fault_detection")
        if fd is None:
            continue
        schedule = _schedule(row)
        faults = json.loads(row.get("fault") or "[]")
        if not fd["faults"]:
            free[schedule][0] += 1
            if fd["false_alarms"]:
                free[schedule][1] += 1
                free[schedule][2].update(fd["false_alarms"])
        for f, spec in zip(fd["faults"], faults + [{}] * len(fd["faults"])):
            if f["target"].startswith("bus:"):      # bus faults: a line of their own
                bus[schedule][0] += 1
                bus[schedule][1] += f["detected"]
                continue
            cell = per[(f["target"], schedule)]
            if not f.get("applicable", True):       # it never acted: after the stop, or latent
                cell["latent"] += 1
                continue
            cell["runs"] += 1
            cell["detected"] += f["detected"]
            cell["isolated"] += f["isolated"]
            if f["detection_ms"] is not None:
                cell["times"].append(f["detection_ms"])
                if spec.get("kind", "bias") == "bias" and abs(spec.get("value", 0.0)) >= LARGE.get(f["target"], 0):
                    cell["large"].append(f["detection_ms"])
                if f.get("size_at_detection") is not None:
                    cell["drift_at"].append(f["size_at_detection"])
    return per, free, bus


def table(out: Path) -> str:
    per, free, bus = collect(out)
    lines = [f"# Fault detection: `{out.name}`", "",
             "| target | schedule | faulted runs | never acted | DTC set | isolated | detection p50 / p95 / max (ms) "
             "| large biases p95 (ms) | drifts: size at detection |",
             "|---|---|---|---|---|---|---|---|---|"]
    for (target, schedule), c in sorted(per.items()):
        t = np.array(c["times"]) if c["times"] else None
        times = (f"{np.percentile(t, 50):.0f} / {np.percentile(t, 95):.0f} / {t.max():.0f}"
                 if t is not None else "-")
        large = f"{np.percentile(c['large'], 95):.0f}" if c["large"] else "-"
        drift = f"max {max(c['drift_at']):.2f}" if c["drift_at"] else "-"
        runs = max(c["runs"], 1)
        lines.append(f"| {target} | {schedule} | {c['runs']} | {c['latent']} | {c['detected'] / runs:.1%} | "
                     f"{c['isolated'] / runs:.1%} | {times} | {large} | {drift} |")
    lines += ["", "Fault-free runs: " + "; ".join(
        f"{s} {n} runs, {bad} with a false alarm{' (' + ', '.join(sorted(codes)) + ')' if codes else ''}"
        for s, (n, bad, codes) in sorted(free.items()))]
    if bus:
        lines += ["", "Bus faults on sensor frames (random loss, one-cycle delays): a lost-frame DTC on " + "; ".join(
            f"{s} {d} of {n}" for s, (n, d) in sorted(bus.items())) + ". A loss the receive deadline "
            "absorbs is tolerated: the frame never becomes unusable for the DTC's 10 ms."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path, help="a campaign's --out folder")
    parser.add_argument("--write", type=Path, help="also write the table to this Markdown file")
    ns = parser.parse_args(argv)
    if not (ns.out / "runs.csv").exists():
        print(f"fdi_table: {ns.out}/runs.csv not found (run the campaign first)", file=sys.stderr)
        return 2
    text = table(ns.out)
    print(text, end="")
    if ns.write:
        # the campaign's own name (report.md's title), not the folder this machine wrote it to
        report = ns.out / "report.md"
        title = report.read_text().split("\n", 1)[0] if report.is_file() else ""
        name = title.split("`")[1] if title.count("`") >= 2 else ns.out.name
        ns.write.write_text(text.replace(f"`{ns.out.name}`", f"campaign `{name}`\n\n"
                                         f"`abs-sim campaign {name} --in-process --out OUT && "
                                         f"python benchmarks/fdi_table.py OUT`", 1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
