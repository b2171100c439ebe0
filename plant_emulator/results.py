"""result.json: what a run achieved, computed from the trace the plant recorded."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from . import metrics
from .physics import PlantState
from .scenario import Scenario

WALL_CLOCK_KEYS = ("wall_time_s", "realtime_factor")
CONTROLLER_BY_MODE = {1: "smc", 2: "aftsmc"}


def summarise(scenario: Scenario, trace: dict, final: PlantState, controller: str | None,
              Ts_s: float, wall_time_s: float, nodes: dict) -> dict:
    t = np.asarray(trace["t_s"])
    v = np.asarray(trace["V_mps"])
    x = np.asarray(trace["x_m"])
    lam = np.asarray(trace["slip"])
    sp = scenario.slip_setpoint
    distance, stop_time = metrics.stopping(t, v, x)
    limit = metrics.limit_distance_m(scenario.initial_speed_mps, scenario.plant_params())
    mae = metrics.slip_mae(t, v, lam, sp)
    sim_time = float(t[-1]) if t.size else 0.0
    return {
        "scenario": scenario.name,
        "controller": controller,
        "stopping_distance_m": distance,
        "stopping_time_s": stop_time,
        "limit_distance_m": limit,
        "distance_ratio": None if distance is None else distance / limit,
        "slip_mae": mae,
        "recovery_time_s": [metrics.recovery_time(t, v, lam, sp, f.start_s) for f in scenario.faults],
        "faults": [asdict(f) for f in scenario.faults],
        "final_estimates": _estimates(trace, len(trace["t_s"]) - 1),
        "estimates_at_window_end": _estimates(trace, int(np.searchsorted(t, metrics.slip_window(t, v)[1]))),
        "regen_energy_j": final.E_regen_j,
        "hydraulic_energy_j": final.E_hyd_j,
        "modes": modes_timeline(trace),
        "slip_setpoint": sp,
        "Ts_s": Ts_s,
        "nodes": nodes,
        "sim_time_s": sim_time,
        "wall_time_s": wall_time_s,
        "realtime_factor": sim_time / wall_time_s if wall_time_s > 0 else None,
    }


ECU_MODES = ("Standby", "SMC", "AFTSMC", "ObserverBridge", "FailSafe")
PLANT_MODES = ("Normal", "BaseBraking")


def modes_timeline(trace: dict) -> list[dict]:
    """(time, node, mode) at every change: the ECU's as its EcuStatus said, the plant's own."""
    out = []
    for column, node, names in (("ecu_mode", "ecu", ECU_MODES), ("plant_mode", "plant", PLANT_MODES)):
        last = None
        for t, mode in zip(trace["t_s"], trace[column]):
            if mode != last and not (node == "ecu" and mode == 0 and last is None):
                out.append({"t_s": t, "node": node, "mode": names[int(mode)]})
                last = mode
    return sorted(out, key=lambda m: (m["t_s"], m["node"]))


def _estimates(trace: dict, i: int) -> dict:
    """What the ECU reported (EcuStatus) at trace row i."""
    if not trace["t_s"]:
        return {"t_s": None, "f_ah_hat_nm": None, "f_sv_hat_mps": None}
    i = min(max(i, 0), len(trace["t_s"]) - 1)
    return {"t_s": trace["t_s"][i], "f_ah_hat_nm": trace["f_ah_hat_nm"][i],
            "f_sv_hat_mps": trace["f_sv_hat_mps"][i]}


def write(path: Path, result: dict) -> None:
    path.write_text(json.dumps(result, indent=2) + "\n")


def deterministic_part(result: dict) -> dict:
    """result.json without the wall-clock figures: equal across repeated runs."""
    return {k: v for k, v in result.items() if k not in WALL_CLOCK_KEYS}


def one_line(result: dict) -> str:
    def f(value, fmt):
        return "n/a" if value is None else format(value, fmt)
    rec = ", ".join("never" if r is None else f"{r * 1e3:.0f} ms" for r in result["recovery_time_s"])
    degraded = {}
    for change in result.get("modes", []):
        if change["mode"] in ("ObserverBridge", "FailSafe", "BaseBraking") and change["t_s"] > 0.01:
            degraded.setdefault(f"{change['node']} {change['mode']}", change["t_s"])
    modes = "".join(f", {name} from {t:.3f} s" for name, t in degraded.items())
    return (f"{result['scenario']} [{result['controller']}]: stop {f(result['stopping_distance_m'], '.2f')} m "
            f"in {f(result['stopping_time_s'], '.3f')} s ({f(result['distance_ratio'], '.3f')} x limit "
            f"{result['limit_distance_m']:.2f} m), slip MAE {f(result['slip_mae'], '.4f')}, "
            f"recovery [{rec}], regen {result['regen_energy_j'] / 1e3:.1f} kJ, "
            f"{f(result['realtime_factor'], '.1f')}x real time{modes}")
