#!/usr/bin/env python3
"""Benchmark against the transport's floor: bare python-can echo, lockstep, ECU step, real time.

    python benchmarks/bench_realtime.py [--write docs/bench-realtime.md] [--step]

``--step``: only the ECU step (3. below). ``ABS_CHECKOUT=installed``: the package ``pip install
.`` put in this environment (compiled where it builds, abs_common.compiled) instead of this
checkout's source; run it from outside the checkout.

Measured side by side in one run on the default transport (udp_loopback), nodes pinned to a
CPU each as the harness does:
1. the floor: a bare python-can echo between two processes (one frame each way, and the
   lockstep pattern of three frames out, one back), round trip median and p99, and the
   lockstep rate that allows;
2. our lockstep realtime factor on paper-fig8 with all frames, and its ratio to that floor
   (at the DBC's Ts = 2 ms, and at Ts = 1 ms with a DBC variant);
3. the ECU step's compute time alone (decode 3 frames, controller and observers, encode the
   command), median and p99;
4. real-time mode for 10 s at Ts = 2 ms: ECU period jitter, compute time, deadline misses,
   with the machine idle and with a busy loop on the other (the plant's) CPU;
5. bus load at the nominal bitrate from the DBC.
"""

from __future__ import annotations

import argparse
import json
import os
import platform

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if os.environ.get("ABS_CHECKOUT") != "installed":    # installed: the package pip put here
    sys.path.insert(0, str(ROOT))

import can  # noqa: E402
import numpy as np  # noqa: E402

from abs_common.codec import Codec, bus_load, dbc_with_cycle  # noqa: E402
from abs_common import freshness  # noqa: E402
from abs_common.secoc import new_key  # noqa: E402
from abs_common.loopback import UdpLoopbackBus, fresh_channel  # noqa: E402
from abs_bench import inprocess, replay, scenario as scenario_mod  # noqa: E402
from abs_bench.runner import SPIN_US, RunRequest, run_one  # noqa: E402
from ecu.node import EcuNode  # noqa: E402

ECHO = """
import os, sys, can
sys.path.insert(0, {root!r})
os.sched_setaffinity(0, {{0}})
from abs_common.loopback import UdpLoopbackBus
bus = UdpLoopbackBus(channel=sys.argv[1], spin_s=float(sys.argv[2]))
burst = int(sys.argv[3])
while True:
    for _ in range(burst):
        msg = bus.recv(timeout=5.0)
        if msg is None:
            sys.exit(0)
    bus.send(msg)
"""

FLOOR = """
import gc, json, os, sys, time
sys.path.insert(0, {root!r})
os.sched_setaffinity(0, {{0}})
from abs_common.timing import sleep_until
Ts, spin, duration = (float(a) for a in sys.argv[1:4])
n = int(duration / Ts)
starts, late = [0.0] * n, 0
gc.collect(); gc.freeze(); gc.disable()
release = time.perf_counter() + Ts
for i in range(n):
    sleep_until(release, spin)
    starts[i] = time.perf_counter()
    late += starts[i] > release + Ts
    release += Ts
print(json.dumps({{"starts": starts, "late": late}}))
"""

REALTIME_10S = """name = "realtime-10s"
duration_s = 10.0
[vehicle]
initial_speed_mps = 27.8
[road]
preset = "snow"
[controller]
slip_setpoint = 0.06
"""


def floor(burst: int, spin_s: float, n: int = 5000) -> np.ndarray:
    channel = fresh_channel()
    echo = subprocess.Popen([sys.executable, "-c", ECHO.format(root=str(ROOT)), channel,
                             repr(spin_s), str(burst)])
    os.sched_setaffinity(0, {1})
    bus = UdpLoopbackBus(channel=channel, spin_s=spin_s)
    time.sleep(0.5)
    frame = can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=False)
    rtt = np.empty(n)
    try:
        for i in range(n + 200):
            t0 = time.perf_counter()
            for _ in range(burst):
                bus.send(frame)
            if bus.recv(timeout=2.0) is None:
                raise SystemExit("bench: the echo process did not answer")
            if i >= 200:
                rtt[i - 200] = time.perf_counter() - t0
    finally:
        bus.shutdown()
        echo.wait(10)
        os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    return rtt


class NullBus(can.BusABC):
    """A bus that takes every frame and delivers none: the ECU step without I/O."""

    def __init__(self) -> None:
        super().__init__(channel="null")
        self.channel_info = "null"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def _recv_internal(self, timeout):
        return None, False


def recorded_cycles(folder: Path, name: str, key: bytes) -> tuple[list, "scenario_mod.Scenario", dict]:
    """The plant's frames of an in-process lockstep run of ``name``, cycle by cycle, its
    scenario and result."""
    sc = scenario_mod.load(str(scenario_mod.resolve_path(name)))
    out = folder / f"recorded-{name}"
    result = inprocess.run(sc, "aftsmc", out, key=key)
    cycles, _ = replay.read_log(str(out / "bus.asc"), Codec(key=key))
    return cycles, sc, result


def ecu_step_compute(folder: Path, repeats: int = 5) -> np.ndarray:
    """The ECU node's work per cycle, authentication on: every frame of the cycle through
    ``EcuNode.handle`` (receive gate, decode, plausibility, the step on WheelSpeed, the
    commands encoded and signed), on a recorded paper-fig8 run; a fresh node per repeat."""
    key = new_key()
    cycles, sc, recorded = recorded_cycles(folder, "paper-fig8", key)
    times = []
    for _ in range(repeats):
        codec = Codec(key=key)
        node = EcuNode(NullBus(), codec, inprocess.ecu_params(sc, "aftsmc", codec))
        now = 1000.0
        freshness.synchronise(node, replay.recorded_trip(codec, cycles, "the recorded run"), now)
        for cycle in cycles:
            now += node.params.Ts_s
            t0 = time.perf_counter()
            for msg in cycle:
                node.handle(msg, now)
            times.append(time.perf_counter() - t0)
        node.bus.shutdown()
        if node.stats.as_dict() != {**recorded["nodes"]["ecu"], "sent": node.stats.sent}:
            raise SystemExit(f"bench: the replayed ECU did not do what the recorded one did: "
                             f"{node.stats.as_dict()} against {recorded['nodes']['ecu']}")
    return np.array(times)


def lockstep(folder: Path, runs: int, dbc: Path | None = None) -> list[dict]:
    path = str(scenario_mod.resolve_path("paper-fig8"))
    sc = scenario_mod.load(path)
    out = []
    for n in range(runs):
        out.append(run_one(RunRequest(sc, "aftsmc", folder / f"lockstep-{n}-{dbc.stem if dbc else 'ts2'}",
                                      scenario_path=path, dbc=str(dbc) if dbc else None)))
    return out


def steal_s() -> float:
    """CPU time the hypervisor took from this VM so far (all CPUs), from /proc/stat."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def floor_clock(Ts: float, spin_s: float, duration_s: float) -> dict:
    """The bare clock loop on the ECU's CPU: period jitter and late releases."""
    before = steal_s()
    proc = subprocess.run([sys.executable, "-c", FLOOR.format(root=str(ROOT)), repr(Ts), repr(spin_s),
                           repr(duration_s)], capture_output=True, text=True, check=True)
    data = json.loads(proc.stdout)
    jitter = np.abs(np.diff(np.array(data["starts"])) - Ts)
    return {"jitter_s": {"p50": float(np.median(jitter)), "p99": float(np.percentile(jitter, 99)),
                         "max": float(jitter.max())}, "late": data["late"], "n": len(data["starts"]),
            "steal_s": steal_s() - before}


def realtime(folder: Path, n: int) -> dict:
    path = folder / "realtime-10s.toml"
    path.write_text(REALTIME_10S)
    before = steal_s()
    result = run_one(RunRequest(scenario_mod.load(str(path)), "aftsmc", folder / f"rt-{n}",
                                scenario_path=str(path), realtime=True))
    result["steal_s"] = steal_s() - before
    return result


def us(x: float | None) -> str:
    return "n/a" if x is None else f"{x * 1e6:.0f}"


def rt_table(rows: list[tuple[str, dict]], Ts: float) -> list[str]:
    out = ["| run | period jitter p50 / p99 / max (us) | p99 as % of Ts | late or missed | ECU drain / compute p50 / p99 (us) | data age p50 / p99 / max (us) | stale steps | plant ticks late p99 / max (us) | plant command latency p50 / p99 (us) | CPU steal |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for label, r in rows:
        if "jitter_s" in r:        # the floor
            j = r["jitter_s"]
            out.append(f"| {label} | {us(j['p50'])} / {us(j['p99'])} / {us(j['max'])} | {j['p99'] / Ts:.1%} | "
                       f"{r['late']} of {r['n']} ({r['late'] / r['n']:.3%}) | | | | | | {r['steal_s'] * 1e3:.0f} ms |")
            continue
        e, pl = r["timing"]["ecu"], r["timing"]["plant"]["command_latency_s"]
        tl = r["timing"]["plant"]["tick_late_s"]
        j, a = e["period_jitter_s"], e["data_age_s"]
        out.append(f"| {label} | {us(j['p50'])} / {us(j['p99'])} / {us(j['max'])} | {j['p99'] / Ts:.1%} | "
                   f"{e['deadline_misses']} of {e['steps']} ({e['deadline_misses'] / max(e['steps'], 1):.3%}) | "
                   f"{us(e['drain_s']['p50'])} / {us(e['compute_s']['p50'])} / {us(e['compute_s']['p99'])} | "
                   f"{us(a['p50'])} / {us(a['p99'])} / {us(a['max'])} | {e['stale_steps']} | "
                   f"{us(tl['p99'])} / {us(tl['max'])} | "
                   f"{us(pl['p50'])} / {us(pl['p99'])} | {r['steal_s'] * 1e3:.0f} ms |")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="lockstep runs per Ts")
    parser.add_argument("--rt-pairs", type=int, default=2,
                        help="real time: floor, then (ECU, floor) this many times")
    parser.add_argument("--write", help="write the tables to this Markdown file")
    parser.add_argument("--step", action="store_true",
                        help="only the ECU step alone (3.), of the modules this Python imports")
    ns = parser.parse_args()
    if ns.step:
        from abs_common import compiled
        with tempfile.TemporaryDirectory() as tmp:
            compute = ecu_step_compute(Path(tmp))
        print(f"ECU step alone, authentication on, {compiled.describe()}: median "
              f"{np.median(compute) * 1e6:.1f} us, p99 {np.percentile(compute, 99) * 1e6:.1f} us "
              f"over {compute.size} cycles")
        return 0
    lines = []
    Ts = 0.002
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        spin = SPIN_US * 1e-6
        f1_bare, f4_bare = floor(1, 0.0), floor(3, 0.0)
        f1_spin, f4_spin = floor(1, spin), floor(3, spin)
        dbc1 = folder / "abs_ts1.dbc"
        dbc1.write_text(dbc_with_cycle(1))
        ls2, ls1 = lockstep(folder, ns.runs), lockstep(folder, ns.runs, dbc1)
        compute = ecu_step_compute(folder)
        clock_spin = Ts             # what the harness gives an ECU pinned to its own CPU
        rt_rows = [("floor 1", floor_clock(Ts, clock_spin, 10.0))]
        for n in range(ns.rt_pairs):
            rt_rows.append((f"ECU {n + 1}", realtime(folder, n)))
            rt_rows.append((f"floor {n + 2}", floor_clock(Ts, clock_spin, 10.0)))

    lines += ["### Transport floor (bare python-can echo, udp_loopback, one CPU per process)", "",
              "| pattern | receive | round trip p50 (us) | p99 (us) | lockstep rate it allows | as realtime factor at Ts = 2 ms / 1 ms |",
              "|---|---|---|---|---|---|"]
    for label, data, mode in (("1 frame out, 1 back", f1_bare, "sleep"), ("1 frame out, 1 back", f1_spin, f"spin {SPIN_US} us"),
                              ("3 frames out, 1 back (a lockstep cycle)", f4_bare, "sleep"),
                              ("3 frames out, 1 back (a lockstep cycle)", f4_spin, f"spin {SPIN_US} us")):
        p50 = float(np.median(data))
        lines.append(f"| {label} | {mode} | {p50 * 1e6:.0f} | {np.percentile(data, 99) * 1e6:.0f} | "
                     f"{1 / p50:,.0f} cycles/s | {0.002 / p50:.1f}x / {0.001 / p50:.1f}x |")
    floor_cycle = float(np.median(f4_spin))
    lines += ["", "### Lockstep, paper-fig8 AFTSMC, all frames (5 per cycle incl. EcuStatus), bus log and trace written", "",
              "| Ts | realtime factor p50 | min | wall per cycle (us) | floor cycle (us) | rate / floor rate |",
              "|---|---|---|---|---|---|"]
    for label, runs_, Ts_ in (("2 ms", ls2, 0.002), ("1 ms", ls1, 0.001)):
        rtf = [r["realtime_factor"] for r in runs_]
        per_cycle = statistics.median(r["wall_time_s"] / round(r["sim_time_s"] / r["Ts_s"]) for r in runs_)
        lines.append(f"| {label} | {statistics.median(rtf):.2f}x | {min(rtf):.2f}x | {per_cycle * 1e6:.0f} | "
                     f"{floor_cycle * 1e6:.0f} | {floor_cycle / per_cycle:.2f} |")
    lines += ["", "### ECU step alone, authentication on", "",
              "Every frame of a cycle through `EcuNode.handle` (receive gate: freshness, MAC, decode, "
              "range, plausibility; the degradation rules; observers, set-point, SMC, distribution; "
              "TorqueCommand and every 5th cycle EcuStatus encoded and signed), on a recorded "
              "paper-fig8 run, no bus:", "",
              f"median {np.median(compute) * 1e6:.1f} us, p99 {np.percentile(compute, 99) * 1e6:.1f} us "
              f"over {compute.size} cycles", "",
              "### Real time at Ts = 2 ms: the clock floor and the ECU, alternately", "",
              "Floor: a bare loop that only waits for its release with the ECU's own wait "
              "(`abs_common.timing.sleep_until`, spinning the whole period as the harness has a pinned "
              "ECU do), 10 s on the ECU's CPU, the other CPU idle. ECU: "
              "`abs-sim run --realtime` of 10 s (AFTSMC, snow from 27.8 m/s), the ECU on its own clock "
              "with time-triggered receive, the plant on the other CPU.", ""]
    lines += rt_table(rt_rows, Ts)
    floor_p99 = statistics.median(r["jitter_s"]["p99"] for label, r in rt_rows if label.startswith("floor"))
    ecu_p99 = statistics.median(r["timing"]["ecu"]["period_jitter_s"]["p99"] for label, r in rt_rows
                                if label.startswith("ECU"))
    ecu_rows = [r["timing"]["ecu"] for label, r in rt_rows if label.startswith("ECU")]
    misses = sum(e["deadline_misses"] for e in ecu_rows) / max(sum(e["steps"] for e in ecu_rows), 1)
    age_p99 = statistics.median(e["data_age_s"]["p99"] for e in ecu_rows)
    lines += ["", f"Medians: period jitter p99 ECU {ecu_p99 * 1e6:.0f} us, floor {floor_p99 * 1e6:.0f} us: "
              f"**ratio {ecu_p99 / floor_p99:.2f}** (target <= 2), {ecu_p99 / Ts:.1%} of Ts (target <= 2 %); "
              f"deadline misses {misses:.3%} of steps (target <= 0.01 %); data age p99 {age_p99 * 1e6:.0f} us "
              f"(target <= Ts)."]
    codec = Codec()
    lines += ["", f"### Bus load: {bus_load(codec):.1%} of {codec.bitrate // 1000} kbit/s (worst-case stuffing, from the DBC)", ""]
    header = [f"## Real time and the machine's floor ({time.strftime('%Y-%m-%d %H:%M')}, Python "
              f"{platform.python_version()}, {os.cpu_count()} CPUs, load average before "
              f"{load_before:.2f})", "",
              "Command: `python benchmarks/bench_realtime.py --write docs/bench-realtime.md`", ""]
    text = "\n".join(header + lines)
    print(text)
    if ns.write:
        Path(ns.write).write_text("# Benchmarks: real time\n\n" + text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
