#!/usr/bin/env python3
"""The plant's integrator against the RK4 reference, on every bundled scenario and controller.

    python benchmarks/check_integrator.py [--write docs/integrator.md]

For each bundled scenario and both controllers, two comparisons of ``physics.step`` (exact
actuator lags, RK4 on the wheel and vehicle on sub-steps from the reachable slip) with
``physics.step_rk4`` (the reference, all states by RK4 on the conservative sub-steps):

* open loop: the reference run's recorded applied torques (base braking included) replayed
  through both integrators: the largest slip difference over the run and the stopping
  distance difference. This is the integration error itself.
* closed loop: the whole in-process lockstep run (ECU and plant, the DBC's quantisation)
  with each integrator: stopping distance, slip MAE (the report's metric) and the largest
  per-step slip difference. A difference below one quantum of a sensor signal can flip the
  ECU's command by a step of its resolution; the closed loop then differs by that.

Targets (issue 13): stopping distance within 1 mm, slip within 1e-4 while the car moves at
1 m/s or more (below, slip is omega R over a vanishing V: as the finishing torque locks the
wheel at 0.4 m/s, 2e-4 rad/s of wheel speed is 1.7e-4 of slip). Exit 1 if an open-loop row
misses them. Also prints each integrator's cost per cycle on the recorded commands.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from abs_bench import inprocess, scenario as scenario_mod  # noqa: E402
from plant_emulator import node as plant_node, physics  # noqa: E402

DISTANCE_M, SLIP, SLIP_MIN_SPEED_MPS = 1e-3, 1e-4, 1.0


def slip_error(slips_ref: list[float], slips_new: list[float], V_mps: list[float]) -> float:
    """The largest slip difference at the steps where the car moves at SLIP_MIN_SPEED_MPS
    or more (``V_mps``: the recorded run's speed, row by row)."""
    return max(abs(a - b) for a, b, V in zip(slips_ref, slips_new, V_mps) if V >= SLIP_MIN_SPEED_MPS)


@contextlib.contextmanager
def integrator(step):
    """The plant node's ``physics.step`` replaced for the duration (closed-loop runs)."""
    saved = physics.step
    physics.step = step
    try:
        yield
    finally:
        physics.step = saved


def trace(out: Path) -> dict[str, list[float]]:
    with open(out / "trace.csv") as f:
        rows = list(csv.DictReader(f))
    return {k: [float(r[k]) for r in rows] for k in rows[0]}


def open_loop(sc, recorded: dict, step) -> tuple[list[float], float, float]:
    """Replay the recorded applied commands (row k: the torques applied from t_k on, base
    braking included) through ``step``: (slips, distance, s/cycle)."""
    cfg = sc.plant_config()
    Ts = recorded["t_s"][1] - recorded["t_s"][0]
    s = physics.PlantState.rolling(cfg.initial_speed_mps, cfg.params)
    slips, elapsed = [physics.slip(s.V_mps, s.omega_radps, cfg.params)], 0.0
    for i in range(len(recorded["t_s"]) - 1):
        t_s = recorded["t_s"][i]
        f = plant_node.active(cfg.faults, t_s)
        p = cfg.params_at(t_s, s.x_m)
        t0 = time.perf_counter()
        s = step(s, recorded["T_mf_cmd_nm"][i], recorded["T_hf_cmd_nm"][i], p, Ts,
                 f_am_nm=f.motor_actuator, f_ah_nm=f.hydraulic_actuator)
        elapsed += time.perf_counter() - t0
        slips.append(physics.slip(s.V_mps, s.omega_radps, cfg.params))
    return slips, s.x_m, elapsed / max(len(slips) - 1, 1)


def _distance(result: dict, rows: dict) -> float:
    return result["stopping_distance_m"] if result["stopped"] else rows["x_m"][-1]


def compare(folder: Path) -> list[dict]:
    rows = []
    for name in scenario_mod.bundled_names():
        sc = scenario_mod.load(str(scenario_mod.resolve_path(name)))
        for controller in ("smc", "aftsmc"):
            runs = {}
            for label, step in (("rk4", physics.step_rk4), ("new", physics.step)):
                with integrator(step):
                    out = folder / f"{name}-{controller}-{label}"
                    runs[label] = (inprocess.run(sc, controller, out), trace(out))
            (ref, ref_trace), (new, new_trace) = runs["rk4"], runs["new"]
            slips_ref, x_ref, cost_ref = open_loop(sc, ref_trace, physics.step_rk4)
            slips_new, x_new, cost_new = open_loop(sc, ref_trace, physics.step)
            n = min(len(ref_trace["slip"]), len(new_trace["slip"]))
            rows.append({
                "scenario": name, "controller": controller,
                "open_slip": slip_error(slips_ref, slips_new, ref_trace["V_mps"]),
                "open_distance": abs(x_ref - x_new),
                # a car that does not stop (the SMC on the paper's faults): where it ended
                "closed_distance": abs(_distance(ref, ref_trace) - _distance(new, new_trace)),
                "stops": ("yes" if ref["stopped"] else "no") + (" / yes" if new["stopped"] else " / no"),
                "closed_mae": abs(ref["slip_mae"] - new["slip_mae"]),
                "closed_slip": max(abs(a - b) for a, b in zip(ref_trace["slip"][:n], new_trace["slip"][:n])),
                "cost_ref_us": cost_ref * 1e6, "cost_new_us": cost_new * 1e6,
            })
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", help="write the table to this Markdown file")
    ns = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = compare(Path(tmp))
    lines = ["| scenario | controller | stops (RK4 / new) | open loop: max slip diff (1 m/s or more) | open loop: distance diff (mm) | "
             "closed loop: distance diff (mm) | closed loop: slip MAE diff | closed loop: max slip diff | "
             "plant step RK4 / new (us per cycle) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scenario']} | {r['controller']} | {r['stops']} | {r['open_slip']:.1e} | {r['open_distance'] * 1e3:.3f} | "
                     f"{r['closed_distance'] * 1e3:.3f} | {r['closed_mae']:.1e} | {r['closed_slip']:.1e} | "
                     f"{r['cost_ref_us']:.0f} / {r['cost_new_us']:.0f} |")
    ok = all(r["open_slip"] <= SLIP and r["open_distance"] <= DISTANCE_M for r in rows)
    ratio = sum(r["cost_ref_us"] for r in rows) / sum(r["cost_new_us"] for r in rows)
    lines += ["", f"Open loop within {DISTANCE_M * 1e3:g} mm, and {SLIP:g} slip at {SLIP_MIN_SPEED_MPS:g} m/s "
              f"or more, on every row: {'yes' if ok else 'NO'}. "
              f"The new step costs 1/{ratio:.1f} of the reference's (sum over the rows).", "",
              "Command: `python benchmarks/check_integrator.py --write docs/integrator.md`"]
    text = "\n".join(lines)
    print(text)
    if ns.write:
        Path(ns.write).write_text("# The plant's integrator against RK4\n\n" + (__doc__.split("\n\n", 2)[2].split("\n\nTargets")[0]) + "\n\n" + text + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
