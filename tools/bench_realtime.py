#!/usr/bin/env python3
"""Benchmark against the transport's floor: bare python-can echo, lockstep, ECU step, real time.

    ../shared/tools/isolated python tools/bench_realtime.py [--write docs/bench-realtime.md]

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
import os
import platform

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import can  # noqa: E402
import numpy as np  # noqa: E402

from abs_common.busopen import BusSpec  # noqa: E402
from abs_common.codec import Codec, bus_load, dbc_with_cycle  # noqa: E402
from abs_common.gate import ReceiveGate  # noqa: E402
from abs_common.secoc import new_key  # noqa: E402
from abs_common.stats import FrameStats  # noqa: E402
from abs_common.loopback import UdpLoopbackBus, fresh_channel  # noqa: E402
from ecu import core, observers  # noqa: E402
from ecu.params import EcuParams  # noqa: E402
from abs_bench import scenario as scenario_mod  # noqa: E402
from abs_bench.runner import SPIN_US, run_one  # noqa: E402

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


def ecu_step_compute(n: int = 20000) -> np.ndarray:
    """One ECU step with authentication on, as the node does it: three sensor frames through
    the receive gate (freshness, MAC, decode, range), controller and observers, the command
    encoded and signed."""
    codec = Codec(key=new_key())
    params = EcuParams(kind="aftsmc")
    gains = observers.design(params.Ts_s, params.model)
    gate = ReceiveGate(codec, "ABS_ECU", params.Ts_s, FrameStats())
    cycles = [[codec.encode("VehicleSpeed", {"VehicleSpeed": 16.0}, k),
               codec.encode("BrakeFeedback", {"HydraulicTorque": 300.0, "MotorTorque": 600.0}, k),
               codec.encode("WheelSpeed", {"WheelOmega": 40.0}, k)] for k in range(n + 1)]
    decoded = [gate.receive(m).values for m in cycles[0]]
    u = core.EcuInputs(decoded[2]["WheelOmega"], decoded[0]["VehicleSpeed"],
                       decoded[1]["HydraulicTorque"], decoded[1]["MotorTorque"], 0.5)
    state = core.initial_state(u, params)
    times = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        vs, bf, ws = (gate.receive(m) for m in cycles[i + 1])
        u = core.EcuInputs(ws.values["WheelOmega"], vs.values["VehicleSpeed"], bf.values["HydraulicTorque"],
                           bf.values["MotorTorque"], 0.5)
        state, out = core.step(state, u, params, gains)
        codec.encode("TorqueCommand", {"SyncCounter": i % 15, "MotorTorqueRequest": out.T_mf_nm,
                                       "HydraulicTorqueRequest": out.T_hf_nm,
                                       "CommandMode": out.mode}, i)
        gate.tick()
        times[i] = time.perf_counter() - t0
    return times


def lockstep(folder: Path, runs: int, dbc: Path | None = None) -> list[dict]:
    path = str(scenario_mod.resolve_path("paper-fig8"))
    sc = scenario_mod.load(path)
    out = []
    for n in range(runs):
        out.append(run_one(path, sc, "aftsmc", folder / f"lockstep-{n}-{dbc.stem if dbc else 'ts2'}",
                           BusSpec("udp_loopback", fresh_channel()), str(dbc) if dbc else None, 0.25))
    return out


def steal_s() -> float:
    """CPU time the hypervisor took from this VM so far (all CPUs), from /proc/stat."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def realtime(folder: Path, loaded: bool) -> dict:
    path = folder / "realtime-10s.toml"
    path.write_text(REALTIME_10S)
    hog = None
    if loaded:   # a busy loop on the plant's CPU (the ECU has CPU 0, the plant CPU 1)
        hog = subprocess.Popen([sys.executable, "-c", "import os\nos.sched_setaffinity(0, {1})\n"
                                "while True: pass"])
    try:
        before = steal_s()
        result = run_one(str(path), scenario_mod.load(str(path)), "aftsmc",
                         folder / f"rt-{'loaded' if loaded else 'idle'}",
                         BusSpec("udp_loopback", fresh_channel()), None, 0.25, realtime=True)
        result["steal_s"] = steal_s() - before
        return result
    finally:
        if hog:
            hog.kill()
            hog.wait()


def us(x: float | None) -> str:
    return "n/a" if x is None else f"{x * 1e6:.0f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--rt-runs", type=int, default=3, help="real-time runs per machine state")
    parser.add_argument("--write", help="write the tables to this Markdown file")
    ns = parser.parse_args()
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        spin = SPIN_US * 1e-6
        f1_bare, f4_bare = floor(1, 0.0), floor(3, 0.0)
        f1_spin, f4_spin = floor(1, spin), floor(3, spin)
        dbc1 = folder / "abs_ts1.dbc"
        dbc1.write_text(dbc_with_cycle(1))
        ls2, ls1 = lockstep(folder, ns.runs), lockstep(folder, ns.runs, dbc1)
        compute = ecu_step_compute()
        rt_runs = [(f"{'other CPU busy-looped' if loaded else 'idle'}, run {n + 1}", realtime(folder, loaded))
                   for loaded in (False, True) for n in range(ns.rt_runs)]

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
    for label, runs_, Ts in (("2 ms", ls2, 0.002), ("1 ms", ls1, 0.001)):
        rtf = [r["realtime_factor"] for r in runs_]
        per_cycle = statistics.median(r["wall_time_s"] / round(r["sim_time_s"] / r["Ts_s"]) for r in runs_)
        lines.append(f"| {label} | {statistics.median(rtf):.2f}x | {min(rtf):.2f}x | {per_cycle * 1e6:.0f} | "
                     f"{floor_cycle * 1e6:.0f} | {floor_cycle / per_cycle:.2f} |")
    lines += ["", "### ECU step alone, authentication on (3 sensor frames through the receive gate: freshness, MAC, decode; observers + SMC + distribution; the command encoded and signed)", "",
              f"median {np.median(compute) * 1e6:.1f} us, p99 {np.percentile(compute, 99) * 1e6:.1f} us "
              f"over {compute.size} steps (pure Python, no I/O)", "",
              "### Real time, 10 s at Ts = 2 ms (AFTSMC, snow from 27.8 m/s), ECU on its own clock", "",
              "| machine | ECU period jitter p50 / p99 / max (us) | p99 as % of Ts | ECU compute p50 / p99 (us) | deadline misses | data age p50 / p99 (us) | plant command latency p50 / p99 (us) | CPU steal during the run |",
              "|---|---|---|---|---|---|---|---|"]
    for label, r in rt_runs:
        e, pl = r["timing"]["ecu"], r["timing"]["plant"]["command_latency_s"]
        j = e["period_jitter_s"]
        lines.append(f"| {label} | {us(j['p50'])} / {us(j['p99'])} / {us(j['max'])} | "
                     f"{j['p99'] / e['Ts_s']:.1%} | {us(e['compute_s']['p50'])} / {us(e['compute_s']['p99'])} | "
                     f"{e['deadline_misses']} of {e['steps']} ({e['deadline_misses'] / max(e['steps'], 1):.2%}) | "
                     f"{us(e['data_age_s']['p50'])} / {us(e['data_age_s']['p99'])} | {us(pl['p50'])} / {us(pl['p99'])} | "
                     f"{r['steal_s'] * 1e3:.0f} ms |")
    codec = Codec()
    lines += ["", f"### Bus load: {bus_load(codec):.1%} of {codec.bitrate // 1000} kbit/s (worst-case stuffing, from the DBC)", ""]
    header = [f"## Real time and the transport floor ({time.strftime('%Y-%m-%d')}, Python "
              f"{platform.python_version()}, {os.cpu_count()} CPUs)", "",
              "Command: `../shared/tools/isolated python tools/bench_realtime.py --write docs/bench-realtime.md`", ""]
    text = "\n".join(header + lines)
    print(text)
    if ns.write:
        Path(ns.write).write_text("# Benchmarks: real time\n\n" + text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
