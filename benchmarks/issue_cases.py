#!/usr/bin/env python3
"""The worst cases the issue "One ECU on both schedules" lists from its hidden sample, rebuilt
from their descriptions (what the issue does not give is chosen here and named in each case),
on both schedules, in-process; and node stalls in virtual time.

    python benchmarks/issue_cases.py [--intermittent N] [--drift N] [--stalls] [--stall-trains N]
                                     [--ice-stalls] [--ice-trains N] [--stall-sizes]
                                     [--early-drift N]

Prints the distance ratio and verdict of each case, lockstep (frame schedule) and the clock
schedule in simulated time (600 us send jitter, -150 ppm ECU clock, as the `wide` campaign).
``--intermittent N`` adds N seeded random points of the intermittent vehicle-speed class (any
preset, 6-40 m/s, 250-450 kg, +-3 m/s, onset 0-1.5 s, on 20-200 ms, off 20-300 ms), both
schedules, and counts those beyond 1.05 and 1.10; ``--drift N`` the same for vehicle-speed
drifts (either sign, 0.1-1.5 m/s per s, onset 0-1.5 s; a third of them with a hydraulic bias
of -450..+150 N m and a third with a wheel-speed bias of +-4 rad/s, each from 0-1.5 s). ``--stalls`` adds an ECU or plant stall
of 10 or 20 ms at 0.3 or 1.1 s on four presets from
12 and 25 m/s (64 runs, clock schedule). ``--stall-trains N``: N seeded stops (any preset,
8-30 m/s) with a stall every 0.5-3 s for the whole stop (5-20 ms, either node, as the wall clock
of a busy VM stalls the two processes), clock schedule, against the same stop with none.
``--ice-stalls``: the issue's wall-clock ice case with one 5 or 7 ms stall of either node at
0.5, 1.2 or 2 s; ``--ice-trains N``: the same case under N seeded stall trains. ``--stall-sizes``:
one stall of the ECU or the plant, 2-20 ms at 0.4 or 0.9 s, 15 m/s on four presets, as its cost
against the same stop without it (clock schedule). ``--early-drift N``: N seeded negative
vehicle-speed drifts (-0.5..-1.5 m/s per s) from 0-0.4 s, while the mass is being learnt (any
preset, 6-40 m/s, 250-450 kg), both schedules: the class's open tail (docs/design.md, "A drift
the mass took in, before any anchor"). Run it inside a private network namespace like any
bench command (in-process runs open no socket, but the harness may).
"""

from __future__ import annotations

import argparse
import itertools
import random
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from abs_bench import api  # noqa: E402

CLOCK = {"schedule": "clock", "sensor_jitter_us": 600.0, "ecu_drift_ppm": -150.0, "seed": 7}


def fault(target: str, start_s: float, value: float, **kw) -> dict:
    return {"target": target, "start_s": start_s, "value": value, **kw}


def case(name: str, road: dict, speed_mps: float, mass_kg: float, faults: list[dict]) -> tuple[str, dict]:
    return name, {"name": name, "duration_s": 120.0, "road": road, "controller": {"kind": "aftsmc"},
                  "vehicle": {"initial_speed_mps": speed_mps, "mass_kg": mass_kg}, "fault": faults}


def cases() -> list[tuple[str, dict]]:
    out = []
    for off_s in (0.05, 0.15):              # the issue gives the on time only
        out.append(case(f"int-speed-p0.5-on37ms-off{round(off_s * 1000)}ms-hyd-171", {"preset": "dry-asphalt"}, 12.0, 270.0,
                        [fault("vehicle_speed_sensor", 0.016, 0.5, on_s=0.037, off_s=off_s),
                         fault("hydraulic_actuator", 0.0, -171.0)]))
    for speed in (15.0, 25.0):
        out.append(case(f"dry-to-cobble-2.1m-speed-m0.96-{speed:g}mps",
                        {"preset": "dry-asphalt", "change": [{"at_m": 2.1, "preset": "wet-cobblestone"}]},
                        speed, 350.0, [fault("vehicle_speed_sensor", 0.48, -0.96)]))
    for road in ("paper-dry", "wet-asphalt"):
        out.append(case(f"int-speed-m2.15-on65ms-28.5mps-{road}", {"preset": road}, 28.5, 350.0,
                        [fault("vehicle_speed_sensor", 0.02, -2.15, on_s=0.065, off_s=0.1)]))
    out.append(case("ice-drift-m1.0-bias-p2.3", {"preset": "ice"}, 15.0, 350.0,
                    [fault("vehicle_speed_sensor", 0.3, -1.0, kind="drift"), fault("vehicle_speed_sensor", 0.5, 2.3)]))
    out.append(case("ice-drift-m0.9-36mps", {"preset": "ice"}, 36.0, 350.0,
                    [fault("vehicle_speed_sensor", 0.3, -0.9, kind="drift")]))
    out.append(case("cobble-int-wheel-m3.6", {"preset": "wet-cobblestone"}, 20.0, 350.0,
                    [fault("wheel_speed_sensor", 0.3, -3.6, on_s=0.1, off_s=0.1)]))
    out.append(case("paper-dry-to-wet-int-speed-m0.8",
                    {"preset": "paper-dry", "change": [{"at_s": 0.6, "preset": "wet-asphalt"}]}, 20.0, 350.0,
                    [fault("vehicle_speed_sensor", 0.3, -0.8, on_s=0.1, off_s=0.1)]))
    return out


def stall_train(rng: random.Random, until_s: float) -> list[dict]:
    """A stall every 0.5-3 s from 0.2 s to ``until_s``: 5-20 ms, of either node (as the wall
    clock of a busy VM stalls the two processes)."""
    stalls, t = [], 0.2
    while t < until_s:
        t += rng.uniform(0.5, 3.0)
        stalls.append({"node": rng.choice(("ecu", "plant")), "at_s": round(t, 4),
                       "duration_ms": round(rng.uniform(5.0, 20.0), 2)})
    return stalls


def ratio(doc: dict) -> str:
    result = api.run(doc, out=tempfile.mkdtemp(prefix="issue-case-")).result
    if result.get("distance_ratio") is None:
        return f"- ({result.get('verdict') or result['status']})"
    return f"{result['distance_ratio']:.4f} ({result['verdict']})"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--stalls", action="store_true", help="also the 64 node-stall runs")
    parser.add_argument("--intermittent", type=int, default=0, metavar="N",
                        help="also N random intermittent vehicle-speed faults (seeded)")
    parser.add_argument("--stall-trains", type=int, default=0, metavar="N",
                        help="also N random stops with a stall every 0.5-3 s (seeded)")
    parser.add_argument("--ice-trains", type=int, default=0, metavar="N",
                        help="also the issue's wall-clock ice case under N stall trains (seeded)")
    parser.add_argument("--ice-stalls", action="store_true",
                        help="also the issue's wall-clock ice case with one 5 or 7 ms stall of either node")
    parser.add_argument("--stall-sizes", action="store_true",
                        help="also one stall of either node, 2-20 ms, against the same stop without it")
    parser.add_argument("--drift", type=int, default=0, metavar="N",
                        help="also N random vehicle-speed drifts, half with a second fault (seeded)")
    parser.add_argument("--early-drift", type=int, default=0, metavar="N",
                        help="also N random negative drifts from 0-0.4 s (seeded)")
    ns = parser.parse_args()
    print("| case | frame | clock |\n|---|---|---|")
    for name, doc in cases():
        print(f"| {name} | {ratio(dict(doc, timing={'schedule': 'frame'}))} | {ratio(dict(doc, timing=CLOCK))} |", flush=True)
    presets = ("paper-dry", "dry-asphalt", "wet-asphalt", "wet-cobblestone", "snow", "ice")

    def intermittent(rng: random.Random) -> tuple[list[str], list[dict]]:
        bias, onset = rng.uniform(-3.0, 3.0), rng.uniform(0.0, 1.5)
        on_s, off_s = rng.uniform(0.02, 0.2), rng.uniform(0.02, 0.3)
        return ([f"{bias:+.2f}", f"{onset:.2f}", f"{on_s * 1000:.0f}", f"{off_s * 1000:.0f}"],
                [fault("vehicle_speed_sensor", onset, bias, on_s=on_s, off_s=off_s)])

    def drift(rng: random.Random) -> tuple[list[str], list[dict]]:
        rate, onset = rng.choice((-1.0, 1.0)) * rng.uniform(0.1, 1.5), rng.uniform(0.0, 1.5)
        faults = [fault("vehicle_speed_sensor", onset, rate, kind="drift")]
        other = rng.choice(("none", "hydraulic_actuator", "wheel_speed_sensor"))
        if other == "hydraulic_actuator":
            faults.append(fault(other, rng.uniform(0.0, 1.5), rng.uniform(-450.0, 150.0)))
        elif other == "wheel_speed_sensor":
            faults.append(fault(other, rng.uniform(0.0, 1.5), rng.uniform(-4.0, 4.0)))
        second = "-" if other == "none" else f"{other} {faults[1]['value']:+.0f} from {faults[1]['start_s']:.2f}"
        return [f"{rate:+.2f}", f"{onset:.2f}", second], faults

    def early_drift(rng: random.Random) -> tuple[list[str], list[dict]]:
        # a drift that starts while the mass is learnt passes for a lighter car; below the
        # sensor's speed the wheel is never freed, so no anchor finds it (docs/design.md)
        rate, onset = -rng.uniform(0.5, 1.5), rng.uniform(0.0, 0.4)
        return [f"{rate:+.2f}", f"{onset:.2f}"], [fault("vehicle_speed_sensor", onset, rate, kind="drift")]

    for label, n, draw, heads in (("intermittent", ns.intermittent, intermittent, ("bias", "onset", "on ms", "off ms")),
                                  ("drift", ns.drift, drift, ("m/s per s", "onset", "second fault")),
                                  ("early-drift", ns.early_drift, early_drift, ("m/s per s", "onset"))):
        if not n:
            continue
        rng = random.Random(2026)
        ratios = []
        cols = ("road", "speed", "mass") + heads + ("frame", "clock")
        print("\n| " + " | ".join(cols) + " |\n|" + "---|" * len(cols))
        for _ in range(n):
            road, speed, mass = rng.choice(presets), rng.uniform(6.0, 40.0), rng.uniform(250.0, 450.0)
            cells, faults = draw(rng)
            _, doc = case(label, {"preset": road}, speed, mass, faults)
            row = []
            for timing in ({"schedule": "frame"}, CLOCK):
                result = api.run(dict(doc, timing=timing), out=tempfile.mkdtemp(prefix=f"issue-{label}-")).result
                ratios.append(result["distance_ratio"] or float("inf"))
                row.append(f"{ratios[-1]:.4f}")
            print(f"| {road} | {speed:.1f} | {mass:.0f} | " + " | ".join(cells + row) + " |", flush=True)
        print(f"\n{label}: {len(ratios)} runs, mean {statistics.fmean(ratios):.4f}, beyond 1.05 "
              f"{sum(r > 1.05 for r in ratios)}, beyond 1.10 {sum(r > 1.10 for r in ratios)}, max {max(ratios):.4f}")
    if ns.stalls:
        ratios = []
        print("\n| road | speed | stalled node | at | ms | clock |\n|---|---|---|---|---|---|")
        for road, speed, node, at_s, ms in itertools.product(("paper-dry", "wet-asphalt", "snow", "ice"), (12.0, 25.0),
                                                             ("ecu", "plant"), (0.3, 1.1), (10.0, 20.0)):
            _, doc = case("stall", {"preset": road}, speed, 350.0, [])
            doc["timing"] = dict(CLOCK, seed=3, stall=[{"node": node, "at_s": at_s, "duration_ms": ms}])
            result = api.run(doc, out=tempfile.mkdtemp(prefix="issue-stall-")).result
            ratios.append(result["distance_ratio"])
            print(f"| {road} | {speed:g} | {node} | {at_s} | {ms:g} | {result['distance_ratio']:.4f} ({result['verdict']}) |",
                  flush=True)
        print(f"\nstalls: mean {statistics.fmean(ratios):.4f}, max {max(ratios):.4f}")
    if ns.stall_sizes:
        # what one stall costs by its length: past the plant's command deadline (3 cycles) the
        # driver's brake acts until the ECU is back (docs/design.md, "State that survives")
        sizes = (2.0, 4.0, 6.0, 7.0, 8.0, 12.0, 20.0)
        print("\n| road | at (s) | none | node | " + " | ".join(f"{ms:g} ms" for ms in sizes) + " |\n|"
              + "---|" * (4 + len(sizes)))
        for at_s, road, node in itertools.product((0.4, 0.9), ("paper-dry", "wet-asphalt", "snow", "ice"),
                                                  ("ecu", "plant")):
            _, doc = case("stall-size", {"preset": road}, 15.0, 350.0, [])
            quiet = api.run(dict(doc, timing=CLOCK), out=tempfile.mkdtemp(prefix="issue-size-")).result["distance_ratio"]
            costs = [api.run(dict(doc, timing=dict(CLOCK, stall=[{"node": node, "at_s": at_s, "duration_ms": ms}])),
                             out=tempfile.mkdtemp(prefix="issue-size-")).result["distance_ratio"] - quiet
                     for ms in sizes]
            print(f"| {road} | {at_s:g} | {quiet:.4f} | {node} | " + " | ".join(f"{c:+.4f}" for c in costs) + " |",
                  flush=True)
    if ns.stall_trains:
        rng, costs = random.Random(2027), []
        print("\n| road | speed | stalls | none | stalled | cost |\n|---|---|---|---|---|---|")
        for _ in range(ns.stall_trains):
            road, speed = rng.choice(presets), rng.uniform(8.0, 30.0)
            stalls = stall_train(rng, 2.0 * speed / 1.0)   # past any stop of these speeds (>= 0.5 m/s/s)
            _, doc = case("stall-train", {"preset": road}, speed, 350.0, [])
            quiet, stalled = (api.run(dict(doc, timing=dict(CLOCK, **extra)),
                                      out=tempfile.mkdtemp(prefix="issue-train-")).result["distance_ratio"]
                              for extra in ({}, {"stall": stalls}))
            costs.append(stalled - quiet)
            print(f"| {road} | {speed:.1f} | {len(stalls)} | {quiet:.4f} | {stalled:.4f} | {stalled - quiet:+.4f} |",
                  flush=True)
        print(f"\nstall trains: mean cost {statistics.fmean(costs):+.4f}, max {max(costs):+.4f}")
    if ns.ice_stalls:
        # one stall: a late ECU release and its catch-up in one plant period (the wall clock's
        # outliers until the step's instant was anchored on the samples)
        from schedule_cases import TABLE
        ice = TABLE["three-in-turn-ice"]
        _, doc = case("three-in-turn-ice-stall", ice["road"], ice["vehicle"]["initial_speed_mps"],
                      ice["vehicle"]["mass_kg"], ice["fault"])
        print("\n| stall at (s) | node | ms | ratio | slip MAE |\n|---|---|---|---|---|")
        for at_s in (0.5, 1.2, 2.0):
            for node in ("ecu", "plant"):
                for ms in (5.0, 7.0):
                    stall = [{"node": node, "at_s": at_s, "duration_ms": ms}]
                    result = api.run(dict(doc, timing=dict(CLOCK, stall=stall)),
                                     out=tempfile.mkdtemp(prefix="issue-ice-")).result
                    print(f"| {at_s:g} | {node} | {ms:g} | {result['distance_ratio']:.4f} | {result['slip_mae']:.4f} |",
                          flush=True)
    if ns.ice_trains:
        # the wall-clock ice case (benchmarks/schedule_cases.py: hydraulic -100 N m,
        # speed +1 m/s, hydraulic again, 290 kg, 16.7 m/s), under seeded stall trains
        from schedule_cases import TABLE
        rng, ratios = random.Random(2028), []
        ice = TABLE["three-in-turn-ice"]
        _, doc = case("three-in-turn-ice-trains", ice["road"], ice["vehicle"]["initial_speed_mps"],
                      ice["vehicle"]["mass_kg"], ice["fault"])
        print("\n| train | stalls | ratio | slip MAE | base-braking cycles | phantom f_ah_hat from 3 s (N m) |\n|---|---|---|---|---|---|")
        for train in range(ns.ice_trains):
            stalls = stall_train(rng, 40.0)
            run = api.run(dict(doc, timing=dict(CLOCK, stall=stalls)), out=tempfile.mkdtemp(prefix="issue-ice-"))
            trace = run.trace
            base = int((trace["plant_mode"] != 0).sum())
            # a phantom: the estimate beyond what the true bias can be from 3 s (-100 N m, or 0
            # while a zero request hides it), above 1 m/s (the hold at standstill is a 3000 N m
            # step, whose lag the estimate reads as up to -380 N m)
            t = trace["t_s"]
            f = trace["f_ah_hat_nm"][(t > 3.0) & (trace["V_mps"] > 1.0)]
            learnt = max(float(f.max()), -100.0 - float(f.min()), 0.0)
            ratios.append(run.result["distance_ratio"])
            print(f"| {train} | {len(stalls)} | {ratios[-1]:.4f} | {run.result['slip_mae']:.4f} | {base} | {learnt:.0f} |",
                  flush=True)
        print(f"\nice case under stall trains: mean {statistics.fmean(ratios):.4f}, max {max(ratios):.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
