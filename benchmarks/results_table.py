#!/usr/bin/env python3
"""Regenerate docs/results.md: every bundled scenario x both controllers, robustness rows,
the paper's own SMC gains, and the cycle-time study. Every row is a real run over the bus
(abs-ecu and abs-plant processes on a fresh udp_loopback channel).

    python benchmarks/results_table.py [--out docs/results.md]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from abs_common.codec import Codec, bus_load, dbc_with_cycle as codec_dbc_with_cycle  # noqa: E402
from abs_bench import scenario as scenario_mod  # noqa: E402
from abs_bench.runner import RunRequest, run_one  # noqa: E402

FIG8_FAULTS = """
[[fault]]
target = "hydraulic_actuator"
start_s = 0.3
value = -200.0

[[fault]]
target = "vehicle_speed_sensor"
start_s = 0.4
value = 2.0
"""


def variant(name: str, body: str = "", faults: str = FIG8_FAULTS, controller: str = "") -> str:
    return f'name = "{name}"\nduration_s = 8.0\n{body}\n[controller]\n{controller}\n{faults}'


ROBUSTNESS = [
    ("fig8, true mass 300 kg (m_min)", variant("mass-300", "[vehicle]\nmass_kg = 300.0")),
    ("fig8, true mass 400 kg (m_max)", variant("mass-400", "[vehicle]\nmass_kg = 400.0")),
    ("fig8, from 27.8 m/s (100 km/h)", variant("v0-27.8", "[vehicle]\ninitial_speed_mps = 27.8")),
    ("hydraulic -400 N m at 0.6 s, sensor -1.5 m/s at 0.15 s", variant("other-faults", faults="""
[[fault]]
target = "hydraulic_actuator"
start_s = 0.6
value = -400.0

[[fault]]
target = "vehicle_speed_sensor"
start_s = 0.15
value = -1.5
""")),
    ("hydraulic +150 N m (over-braking) at 0.5 s", variant("hyd-plus", faults="""
[[fault]]
target = "hydraulic_actuator"
start_s = 0.5
value = 150.0
""")),
    ("sensor +2 m/s from 0.3 s to 0.8 s (intermittent)", variant("sensor-window", faults="""
[[fault]]
target = "vehicle_speed_sensor"
start_s = 0.3
end_s = 0.8
value = 2.0
""")),
    ("speed sensor drifting +1 m/s per s from 0.3 s (limitation)", variant("sensor-drift", faults="""
[[fault]]
target = "vehicle_speed_sensor"
kind = "drift"
start_s = 0.3
value = 1.0
""")),
    ("wheel-speed sensor +2 rad/s at 0.3 s (not observed)", variant("wheel-sensor", faults="""
[[fault]]
target = "wheel_speed_sensor"
start_s = 0.3
value = 2.0
""")),
    ("motor actuator -150 N m at 0.3 s (not observed)", variant("motor-fault", faults="""
[[fault]]
target = "motor_actuator"
start_s = 0.3
value = -150.0
""")),
]


BUS_FAULTS = [
    ("10 % loss of each sensor frame from 0.2 s", [
        {"frame": n, "action": "drop", "start_s": 0.2, "probability": 0.1}
        for n in ("WheelSpeed", "VehicleSpeed", "BrakeFeedback")]),
    ("VehicleSpeed delayed 6 cycles, 0.6-0.8 s", [
        {"frame": "VehicleSpeed", "action": "delay", "delay_cycles": 6, "start_s": 0.6, "end_s": 0.8}]),
    ("VehicleSpeed frozen from 0.5 s, still signed (a stuck sensor)", [
        {"frame": "VehicleSpeed", "action": "freeze", "start_s": 0.5, "keep_e2e": True}]),
    ("WheelSpeed frozen from 0.5 s, still signed", [
        {"frame": "WheelSpeed", "action": "freeze", "start_s": 0.5, "keep_e2e": True}]),
    ("WheelSpeed frozen bytes 0.5-0.6 s (replayed)", [
        {"frame": "WheelSpeed", "action": "freeze", "start_s": 0.5, "end_s": 0.6, "keep_e2e": False}]),
    ("VehicleSpeed +2 m/s from 0.4 s, faulty sender (signed)", [
        {"frame": "VehicleSpeed", "action": "offset", "signal": "VehicleSpeed", "value": 2.0,
         "start_s": 0.4, "keep_e2e": True}]),
    ("VehicleSpeed +2 m/s from 0.4 s, corrupted line (old MAC)", [
        {"frame": "VehicleSpeed", "action": "offset", "signal": "VehicleSpeed", "value": 2.0,
         "start_s": 0.4, "keep_e2e": False}]),
    ("WheelSpeed 1-bit flips, 5 % of frames, 0.3-1.0 s", [
        {"frame": "WheelSpeed", "action": "corrupt", "probability": 0.05, "start_s": 0.3, "end_s": 1.0}]),
    ("TorqueCommand lost from 0.5 s to the stop", [
        {"frame": "TorqueCommand", "action": "drop", "start_s": 0.5}]),
    ("TorqueCommand hydraulic request set to 2500 N m, old MAC, 0.5-0.52 s", [
        {"frame": "TorqueCommand", "action": "set", "signal": "HydraulicTorqueRequest", "value": 2500.0,
         "start_s": 0.5, "end_s": 0.52, "keep_e2e": False}]),
    ("TorqueCommand spoofed (hydraulic 0 N m) by a foreign node, 0.3-0.6 s", [
        {"frame": "TorqueCommand", "action": "spoof", "signal": "HydraulicTorqueRequest", "value": 0.0,
         "start_s": 0.3, "end_s": 0.6}]),
    ("TorqueCommand replayed from 50 cycles back, 0.4-0.6 s", [
        {"frame": "TorqueCommand", "action": "replay", "delay_cycles": 50, "start_s": 0.4, "end_s": 0.6}]),
    ("WheelSpeed forged (0 rad/s) by a foreign node, 1 in 4 cycles from 0.05 s", [
        {"frame": "WheelSpeed", "action": "spoof", "signal": "WheelOmega", "value": 0.0, "keep_e2e": True,
         "probability": 0.25, "start_s": 0.05}]),
    ("babbling node at ID 0x000, 5000 frames/s towards the ECU, 0.3-0.8 s", [
        {"frame": "WheelSpeed", "action": "flood", "frame_id": 0, "rate_hz": 5000.0,
         "start_s": 0.3, "end_s": 0.8}]),
]


def bus_fault_row(label: str, r: dict, rules: list) -> str:
    def entered(node, mode):
        times = [m["t_s"] for m in r["modes"] if m["node"] == node and m["mode"] == mode]
        return f"{times[0]:.3f}" if times else "-"
    start = min(rule["start_s"] for rule in rules)
    reasons = {**{f"ecu {k}": v for k, v in r["nodes"]["ecu"]["rejected_by_reason"].items()},
               **{f"plant {k}": v for k, v in r["nodes"]["plant"]["rejected_by_reason"].items()}}
    for node in ("ecu", "plant"):
        if r["nodes"][node]["lost"]:
            reasons[f"{node} lost (counter gaps)"] = r["nodes"][node]["lost"]
    injected = r["nodes"]["injector"]["injected"]
    forged = "-"
    if any(rule["action"] in ("spoof", "replay") for rule in rules):
        node = "plant" if rules[0]["frame"] == "TorqueCommand" else "ecu"
        caught = sum(v for k, v in r["nodes"][node]["rejected_by_reason"].items()
                     if k in ("bad_mac", "replayed", "bad_crc", "repeated"))
        forged = f"{max(0, injected - caught)} of {injected}"
    return (f"| {label} | {fmt(r['stopping_distance_m'], '.2f')} | {fmt(r['distance_ratio'], '.3f')} | "
            f"{fmt(r['slip_mae'], '.4f')} | {entered('ecu', 'ObserverBridge')} | {entered('ecu', 'FailSafe')} | "
            f"{entered('plant', 'BaseBraking')} | {', '.join(f'{k} {v}' for k, v in sorted(reasons.items())) or '-'} | "
            f"{forged} |"), start


def dbc_with_cycle(ms: int, folder: Path) -> Path:
    path = folder / f"abs_ts{ms}.dbc"
    path.write_text(codec_dbc_with_cycle(ms))
    return path


class Args:
    pass


def run(path: str, kind: str, folder: Path, dbc: Path | None = None) -> dict:
    sc = scenario_mod.load(path)
    out = folder / f"{sc.name}-{kind}-{dbc.stem if dbc else 'ts2'}"
    result = run_one(RunRequest(sc, kind, out, scenario_path=path, dbc=str(dbc) if dbc else None))
    print(f"  {sc.name:14s} {kind:7s} stop {fmt(result['stopping_distance_m'], '.2f')} m  "
          f"MAE {fmt(result['slip_mae'], '.4f')}", file=sys.stderr, flush=True)
    return result


def fmt(value, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def recovery(result: dict) -> str:
    if not result["recovery_time_s"]:
        return "-"
    return ", ".join("never" if r is None else f"{r * 1e3:.0f}" for r in result["recovery_time_s"])


def injected(result: dict, target: str) -> str:
    """The injected offset still active at the end of the slip window."""
    t_end = result["estimates_at_window_end"]["t_s"] or 0.0
    total = 0.0
    for f in result["faults"]:
        if f["target"] != target or t_end < f["start_s"] or (f["end_s"] is not None and t_end >= f["end_s"]):
            continue
        total += f["value"] * (t_end - f["start_s"]) if f["kind"] == "drift" else f["value"]
    return f"{total:.3g}"


def row(label: str, r: dict) -> str:
    est = r["estimates_at_window_end"]
    return (f"| {label} | {r['controller']} | {fmt(r['stopping_distance_m'], '.2f')} | "
            f"{fmt(r['distance_ratio'], '.3f')} | {fmt(r['slip_mae'], '.4f')} | {recovery(r)} | "
            f"{r['regen_energy_j'] / 1e3:.1f} | {fmt(est['f_ah_hat_nm'], '.1f')} / "
            f"{injected(r, 'hydraulic_actuator')} | {fmt(est['f_sv_hat_mps'], '.3f')} / "
            f"{injected(r, 'vehicle_speed_sensor')} |")


HEADER = ("| case | controller | stop (m) | / limit | slip MAE | recovery (ms) | regen (kJ) | "
          "f_ah_hat / injected (N m) | f_sv_hat / injected (m/s) |\n"
          "|---|---|---|---|---|---|---|---|---|")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs" / "results.md"))
    ns = parser.parse_args()
    t0 = time.time()
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        limit = None
        lines += ["## Bundled scenarios", "", HEADER]
        for name in ("nominal", "paper-fig6", "paper-fig7", "paper-fig8"):
            path = str(scenario_mod.resolve_path(name))
            for kind in ("smc", "aftsmc"):
                r = run(path, kind, folder)
                limit = r["limit_distance_m"]
                lines.append(row(name, r))
        lines += ["", f"Physical limit for these: {limit:.2f} m (tyre at mu*(V) m g from 16.7 m/s "
                  "to 0.5 m/s).", ""]

        lines += ["## The paper's SMC gains (epsilon = 0.1, k = 20) against ours (k = 60)", "", HEADER]
        path = folder / "paper-gains.toml"
        path.write_text(variant("paper-gains", controller="k = 20.0\nepsilon = 0.1"))
        for kind in ("smc", "aftsmc"):
            lines.append(row("paper-fig8, k = 20", run(str(path), kind, folder)))
        lines += ["", "With k = 20 the reaching phase after brake onset takes about 150 ms "
                  "(S decays as exp(-k t)); the tyre is below its peak meanwhile.", ""]

        lines += ["## Robustness: same gains, other masses, speeds, faults", "", HEADER]
        for n, (label, text) in enumerate(ROBUSTNESS):
            path = folder / f"robust{n}.toml"
            path.write_text(text)
            for kind in ("smc", "aftsmc"):
                lines.append(row(label, run(str(path), kind, folder)))
        lines.append("")

        lines += ["## Bus faults: AFTSMC on paper-fig8, the fault-injecting gateway between the nodes", "",
                  "Times are when the mode was first entered (EcuStatus for the ECU, so up to one "
                  "10 ms status cycle late; the plant's own). Rejections are counted by reason. "
                  "Forged accepted: injected spoofed or replayed frames the receiver's gate did "
                  "not reject as bad_mac or replayed (authentication; docs/architecture.md, \"Authentication\").", "",
                  "| bus fault | stop (m) | / limit | slip MAE | ECU bridge at (s) | ECU fail-safe at (s) | "
                  "plant base braking at (s) | rejected by reason, lost | forged accepted |",
                  "|---|---|---|---|---|---|---|---|---|"]
        from abs_bench.pytest_plugin import AbsSim
        sim = AbsSim(folder)
        for label, rules in BUS_FAULTS:
            r = sim.run("paper-fig8", "aftsmc", rules, lockstep_timeout_s=0.02)
            print(f"  bus fault: {label}: stop {fmt(r['stopping_distance_m'], '.2f')}", file=sys.stderr, flush=True)
            lines.append(bus_fault_row(label, r, rules)[0])
        lines.append("")

        lines += ["## Cycle-time study: AFTSMC on paper-fig8, observers redesigned per Ts", "",
                  "| Ts (ms) | bus load at 500 kbit/s | at 1 Mbit/s | stop (m) | / limit | "
                  "slip MAE | recovery (ms) |", "|---|---|---|---|---|---|---|"]
        fig8 = str(scenario_mod.resolve_path("paper-fig8"))
        for ms in (1, 2, 5, 10):
            dbc = dbc_with_cycle(ms, folder)
            codec = Codec(dbc)
            r = run(fig8, "aftsmc", folder, dbc)
            lines.append(f"| {ms} | {bus_load(codec, 500_000):.1%} | {bus_load(codec, 1_000_000):.1%} | "
                         f"{fmt(r['stopping_distance_m'], '.2f')} | {fmt(r['distance_ratio'], '.3f')} | "
                         f"{fmt(r['slip_mae'], '.4f')} | {recovery(r)} |")
        lines.append("")
    head = ["# Results", "",
            "Generated by `python benchmarks/results_table.py` "
            f"on {time.strftime('%Y-%m-%d')} ({time.time() - t0:.0f} s). Every row is a lockstep "
            "run of the two node processes over udp_loopback; lockstep runs are deterministic, so "
            "the numbers repeat exactly. Stop: distance from brake onset until the true speed "
            "falls to 0.5 m/s (n/a: not stopped within the scenario's time). Slip MAE: mean "
            "|slip - reference| from 0.1 s until the speed falls below 2 m/s; the reference is "
            "the scenario's fixed set-point (0.2 in the paper's scenarios), or, for rows without "
            "one (adaptive set-point), the true peak slip of the road. Recovery: per fault, "
            "from onset until slip re-enters and stays within +-0.02 of that reference (0: it "
            "never left). "
            "Estimates: the EcuStatus on the bus when the speed first falls below 2 m/s (the end "
            "of the slip window; below that a speed sensor biased negative clips at 0 m/s and the "
            "final estimate follows the clipped reading).", ""]
    Path(ns.out).write_text("\n".join(head + lines) + "\n")
    print(f"wrote {ns.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
