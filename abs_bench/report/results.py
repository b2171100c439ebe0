"""result.json: what a run achieved, computed from the trace the plant recorded.

Every run leaves one, whatever happened: ``status`` is ``completed``, ``interrupted`` or
``failed`` (with ``reason`` and the metrics of what was recorded up to then), and ``verdict``
says what a user asks first: ``stopped``, ``stopped-degraded`` (the car stopped, but through a
degraded mode: a warning lamp on a real car) or ``not-stopped``. It is written atomically.
"""

from __future__ import annotations

import csv
import gzip
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from abs_common.contract import CUSTOM_KIND, ECU_MODES, PLANT_MODES
from plant_emulator.node import TRACE_COLUMNS

from ..scenario import Scenario
from . import metrics

WALL_CLOCK_KEYS = ("wall_time_s", "realtime_factor")
DEGRADED_MODES = ("ObserverBridge", "FailSafe", "BaseBraking")
VERDICT_EXIT = {"stopped": 0, "not-stopped": 3, "stopped-degraded": 4}
STATUS_EXIT = {"interrupted": 130, "failed": 1}


def summarise(scenario: Scenario, trace: dict, final_regen_j: float, final_hyd_j: float,
              controller: str | None, Ts_s: float, wall_time_s: float, nodes: dict,
              status: str = "completed", reason: str | None = None) -> dict:
    t = np.asarray(trace["t_s"], dtype=float)
    v = np.asarray(trace["V_mps"], dtype=float)
    x = np.asarray(trace["x_m"], dtype=float)
    lam = np.asarray(trace["slip"], dtype=float)
    sp = scenario.slip_setpoint
    distance, stop_time = metrics.stopping(t, v, x)
    cfg = scenario.plant_config()
    limit = metrics.limit_distance_along_m(cfg)
    target = sp if isinstance(sp, (int, float)) else metrics.peak_slip_series(t, v, x, cfg)
    mae = metrics.slip_mae(t, v, lam, target) if t.size else None
    sim_time = float(t[-1]) if t.size else 0.0
    modes = modes_timeline(trace)
    degraded = sorted({m["mode"] for m in degraded_changes(modes, Ts_s)})
    verdict = ("not-stopped" if distance is None else "stopped-degraded" if degraded else "stopped")
    end_speed = float(v[-1]) if v.size else None
    hint = None
    bound = physical_bound(scenario, cfg, limit, distance, t, v, np.asarray(trace["omega_radps"], dtype=float))
    ideal_s = 2.0 * limit / max(scenario.vehicle.initial_speed_mps, 1e-9)   # at the limit
    # a brake stuck above the tyre's torque: the stop takes as long as its locked-wheel bound
    needed_s, needed = (bound["locked_time_s"], "its physical bound (a locked wheel)") \
        if bound and bound["locked_time_s"] > ideal_s else (ideal_s, "the limit")
    if distance is None and status == "completed" and end_speed is not None \
            and sim_time >= scenario.duration_s - 2.0 * Ts_s and end_speed > scenario.end_speed_mps \
            and scenario.duration_s < 1.5 * needed_s:
        # ran out of time rather than failed to brake (a run as long as the stop needs and
        # half as long again that did not stop is the controller's): say so
        hint = (f"the run ended at duration_s = {scenario.duration_s:g} s with the car still at "
                f"{end_speed:.2f} m/s; a stop at {needed} takes about {needed_s:.1f} s on this road: "
                f"raise duration_s")
    return {
        "scenario": scenario.name,
        "controller": controller,
        "status": status,
        "reason": reason,
        "verdict": verdict,
        "hint": hint,
        "stopped": distance is not None,
        "end_speed_mps": end_speed,
        "degraded_modes": degraded,
        "stopping_distance_m": distance,
        "stopping_time_s": stop_time,
        "limit_distance_m": limit,
        "distance_ratio": None if distance is None else distance / limit,
        "physical_bound": bound,
        "slip_mae": mae,
        "recovery_time_s": [metrics.recovery_time(t, v, lam, target, f.start_s) if t.size else None
                            for f in scenario.faults],
        "faults": [{k: getattr(f, k) for k in ("target", "kind", "start_s", "end_s", "value")}
                   for f in scenario.faults],
        "final_estimates": _estimates(trace, len(trace["t_s"]) - 1),
        "estimates_at_window_end": _estimates(trace, int(np.searchsorted(t, metrics.slip_window(t, v)[1]))
                                              if t.size else 0),
        "regen_energy_j": final_regen_j,
        "hydraulic_energy_j": final_hyd_j,
        "modes": modes,
        "slip_setpoint": sp,
        "Ts_s": Ts_s,
        "nodes": nodes,
        "sim_time_s": sim_time,
        "wall_time_s": wall_time_s,
        "realtime_factor": sim_time / wall_time_s if wall_time_s > 0 else None,
    }


def physical_bound(scenario: Scenario, cfg, limit_m: float, distance_m: float | None,
                   t: np.ndarray, V: np.ndarray, omega: np.ndarray) -> dict | None:
    """A brake stuck above the tyre's torque, named with its bound (metrics.stuck_brake_bound),
    or None. ``locked_ratio`` is the stop with the wheel locked from the moment the floor
    exceeded the tyre's peak torque; ``best_ratio`` what a controller that knew the fault
    could do; ``run_locked_s`` how long this run's wheel was locked while the car moved."""
    bound = metrics.stuck_brake_bound(cfg)
    if bound is None:
        return None
    faults = [scenario.faults[i] for i in bound["faults"]]
    what = " and ".join(f"{f.target} {f.kind} {f.value:+g} N m{'/s' if f.kind == 'drift' else ''}"
                        f"{' (intermittent)' if f.on_s is not None else ''}" for f in faults)
    moving = V > metrics.STOP_SPEED_MPS
    return {
        "cause": (f"{what}: at zero requests the brake applies {bound['brake_floor_nm']:.1f} N m from "
                  f"{bound['from_s']:.3f} s, above the tyre's peak torque there ({bound['tyre_peak_nm']:.1f} N m "
                  f"at {bound['speed_mps']:.1f} m/s; locked, it carries {bound['tyre_locked_nm']:.1f} N m)"),
        **{k: bound[k] for k in ("from_s", "speed_mps", "brake_floor_nm", "tyre_peak_nm", "tyre_locked_nm")},
        "locked_ratio": bound["locked_distance_m"] / limit_m,
        "best_ratio": max(1.0, bound["best_distance_m"] / limit_m),   # its RK4 at 2 ms, the limit's at 1 ms
        "run_locked_s": float(np.sum(np.diff(t)[(omega[:-1] <= 0.0) & moving[:-1]])) if t.size > 1 else 0.0,
        "run_over_locked": None if distance_m is None else distance_m / bound["locked_distance_m"],
        "locked_time_s": bound["locked_time_s"],     # how long the locked-wheel stop takes
    }


BOUND_SLACK = 0.01       # the onset's lag on top of a locked-wheel bound (docs/robustness.md)


def at_physical_bound(result: dict) -> bool:
    """The run stopped no worse than the locked-wheel bound of a brake stuck above the tyre's
    torque (``physical_bound``): a campaign's worst leaves it out and lists it with its bound."""
    bound, ratio = result.get("physical_bound"), result.get("distance_ratio")
    return bool(bound) and isinstance(ratio, (int, float)) and ratio <= bound["locked_ratio"] + BOUND_SLACK


STARTUP_CYCLES = 4     # the plant's command deadline (3 cycles) and the cycle it is noticed in


def degraded_changes(modes: list[dict], Ts_s: float) -> list[dict]:
    """Every change into a degraded mode, at any time. One start-up transient is not one:
    base braking from t = 0 that ends within the plant's command deadline (real time: the
    first sensor frames are on their way while the first tick applies the driver's brake).
    Base braking from t = 0 that lasts longer (the ECU never took over) is degraded."""
    out = [m for m in modes if m["mode"] in DEGRADED_MODES]
    plant = [m for m in modes if m["node"] == "plant"]
    if plant and plant[0]["t_s"] == 0.0 and plant[0]["mode"] == "BaseBraking" and len(plant) > 1 \
            and plant[1]["t_s"] <= STARTUP_CYCLES * Ts_s + 1e-9:
        out = [m for m in out if m is not plant[0]]
    return out


def modes_timeline(trace: dict) -> list[dict]:
    """(time, node, mode) at every change: the ECU's as its EcuStatus said, the plant's own."""
    out = []
    for column, node, names in (("ecu_mode", "ecu", ECU_MODES), ("plant_mode", "plant", PLANT_MODES)):
        last = None
        for t, mode in zip(trace["t_s"], trace[column]):
            if mode != last and not (node == "ecu" and mode == 0 and last is None):
                out.append({"t_s": t, "node": node, "mode": names.get(int(mode), str(mode))})
                last = mode
    return sorted(out, key=lambda m: (m["t_s"], m["node"]))


def _estimates(trace: dict, i: int) -> dict:
    """What the ECU reported (EcuStatus) at trace row i."""
    if not trace["t_s"]:
        return {"t_s": None, "f_ah_hat_nm": None, "f_sv_hat_mps": None}
    i = min(max(i, 0), len(trace["t_s"]) - 1)
    return {"t_s": trace["t_s"][i], "f_ah_hat_nm": trace["f_ah_hat_nm"][i],
            "f_sv_hat_mps": trace["f_sv_hat_mps"][i]}


def read_trace(path: Path) -> dict[str, list[float]]:
    """trace.csv as columns; a missing or partial file gives what it holds. A campaign's
    kept trace is read where it is: trace.csv.gz, or trace.npz or trace.mf4 (``--trace-format``)."""
    columns = {name: [] for name in TRACE_COLUMNS}
    path = Path(path)
    mf4 = path.with_suffix(".mf4")
    if not path.exists() and mf4.exists():
        try:
            from asammdf import MDF
            with MDF(mf4) as mdf:
                names = [n for n in mdf.channels_db if n not in ("time", "t_s")]   # not the master
                out = {name: mdf.get(name).samples.tolist() for name in names}
                first = next(iter(out), None)
                t = mdf.get(first).timestamps.tolist() if first else []
            return {**columns, "t_s": t, **out}
        except Exception:            # unreadable or not installed: what a missing file gives
            return columns
    npz = path.with_suffix(".npz")
    if not path.exists() and npz.exists():
        import numpy as np
        try:
            with np.load(npz) as arrays:
                return {**columns, **{name: arrays[name].tolist() for name in arrays.files}}
        except (OSError, ValueError, KeyError):
            return columns
    if not path.exists() and path.with_name(path.name + ".gz").exists():
        path = path.with_name(path.name + ".gz")     # a campaign keeps its traces compressed
    try:
        with (gzip.open(path, "rt", newline="") if path.suffix == ".gz" else open(path, newline="")) as f:
            rows = list(csv.reader(f))
    except OSError:
        return columns
    if not rows:
        return columns
    header = rows[0]
    for r in rows[1:]:
        if len(r) != len(header):
            break                      # a row cut short by a dying process
        for name, value in zip(header, r):
            columns.setdefault(name, []).append(float(value))
    return columns


def write(path: Path, result: dict) -> None:
    """Atomically: a temporary file in the same folder, then rename."""
    text = json.dumps(result, indent=2) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=".result-", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def exit_code(result: dict) -> int:
    """0 stopped; 3 did not stop; 4 stopped through a degraded mode; 1 failed; 130 interrupted."""
    if result["status"] != "completed":
        return STATUS_EXIT[result["status"]]
    return VERDICT_EXIT[result["verdict"]]


def deterministic_part(result: dict) -> dict:
    """result.json without the wall-clock figures: equal across repeated runs."""
    return {k: v for k, v in result.items() if k not in WALL_CLOCK_KEYS}


def name_controller(result: dict, controller) -> None:
    """The run's controller as the user named it (a name, ``module:Name``, or a Controller
    object's ``name``): the bus says only "custom" for a plug-in (EcuStatus.ControllerKind),
    and nothing if the ECU never spoke."""
    if result.get("controller") in (None, CUSTOM_KIND):
        result["controller"] = controller if isinstance(controller, str) else \
            str(getattr(controller, "name", type(controller).__name__))


def one_line(result: dict) -> str:
    def f(value, fmt):
        return "n/a" if value is None else format(value, fmt)
    rec = ", ".join("never" if r is None else f"{r * 1e3:.0f} ms" for r in result["recovery_time_s"])
    degraded = {}
    for change in degraded_changes(result.get("modes", []), result.get("Ts_s") or 0.0):
        degraded.setdefault(f"{change['node']} {change['mode']}", change["t_s"])
    modes = "".join(f", {name} from {t:.3f} s" for name, t in degraded.items())
    if result["status"] != "completed":
        head = f"{result['status'].upper()} ({result['reason']}); "
    elif result["verdict"] == "not-stopped":
        head = f"DID NOT STOP ({result['hint']}); " if result.get("hint") else "DID NOT STOP; "
    else:
        head = ""
    rt = result.get("realtime_factor")
    bound = result.get("physical_bound")
    if bound:
        modes += (f"; physical bound: {bound['cause']}: locked wheel {bound['locked_ratio']:.3f} x, "
                  f"best {bound['best_ratio']:.3f} x")
    return (f"{result['scenario']} [{result['controller']}]: {head}stop "
            f"{f(result['stopping_distance_m'], '.2f')} m in {f(result['stopping_time_s'], '.3f')} s "
            f"({f(result['distance_ratio'], '.3f')} x limit {result['limit_distance_m']:.2f} m), "
            f"slip MAE {f(result['slip_mae'], '.4f')}, recovery [{rec}], "
            f"regen {result['regen_energy_j'] / 1e3:.1f} kJ, {f(rt, '.1f')}x real time{modes}")
