"""Fault detection and isolation, scored against what the scenario injected.

From the DTCs the ECU set (result.json ``diagnostics``: its DTC memory, as a tester reads it
over UDS) and the scenario's faults, per injected fault:

* ``effective_s``: when the fault first changed what the ECU sees by the DTC's threshold, from
  the plant's trace: a sensor bias at its onset while the car moves (a drift once it has grown
  to the threshold; a bias under it never); an actuator fault once its effect on the
  torque exceeds the DTC's threshold (a -200 N m hydraulic bias does nothing while the request
  is 0, the motor carrying the stop on ice; a -100 N m motor bias nothing once regeneration
  has faded to 40 N m). None: it never did (``applicable`` false: nothing to detect);
* ``detected``: a primary DTC covering the fault's target (the catalogue's ``targets``) set
  testFailed at or after the onset; ``detection_ms`` from the effective time to that
  testFailed (``detection_from_onset_ms`` from the onset); a drift's ``size_at_detection``;
* ``dtcs``: every DTC set that covers the target; ``isolated``: detected, and every DTC set
  covers some injected fault (no DTC points elsewhere);
* ``heal_ms``: for a fault with ``end_s``, from the end to testFailed clearing (None if it
  did not clear before the stop).

Per run, ``false_alarms``: the DTCs set that cover no injected fault. A ``[[bus_fault]]`` on
a frame counts as the target ``bus:<Frame>``.
"""

from __future__ import annotations

import numpy as np

from abs_common.diagnostics import Catalogue, load

ONSET_TOLERANCE_S = 0.002       # a DTC set in the onset's own cycle counts as after it
MOVING_MPS = 0.5                # the ECU's standstill: its estimate tests run above it
ACTUATOR_TRACE = {"hydraulic_actuator": ("T_h_nm", "T_hf_cmd_nm"), "motor_actuator": ("T_m_nm", "T_mf_cmd_nm")}


def effective_s(f: dict, trace: dict | None, cat: Catalogue) -> float | None:
    """When fault ``f`` first changed what the ECU sees (see the module's docstring); its
    onset when no trace is given."""
    if trace is None or not len(trace.get("t_s", ())):
        return f["start_s"]
    t = np.asarray(trace["t_s"], dtype=float)
    active = t >= f["start_s"] - 1e-9
    if f["end_s"] is not None:
        active &= t < f["end_s"]
    active &= np.asarray(trace["V_mps"], dtype=float) > MOVING_MPS
    target = f["target"]
    threshold = min((d.threshold for d in cat.dtc if d.primary and d.monitor == "estimate"
                     and d.covers(target)), default=0.0)
    if f["value"] is not None and f["kind"] == "bias" and abs(f["value"]) <= threshold:
        return None                        # below what the DTC is set for: nothing to detect
    if f["value"] is not None and f["kind"] == "drift":
        if f["value"] == 0.0:
            return None
        active &= t >= f["start_s"] + threshold / abs(f["value"]) - 1e-9   # grown to the threshold
    if target in ACTUATOR_TRACE:
        actual, command = (np.asarray(trace[c], dtype=float) for c in ACTUATOR_TRACE[target])
        if target == "hydraulic_actuator" and "fault_ah_nm" in trace:
            fault = np.asarray(trace["fault_ah_nm"], dtype=float)   # the brake cannot push
            effect = np.maximum(command + fault, 0.0) - np.maximum(command, 0.0)
        else:
            effect = actual - command
        active &= np.abs(effect) > threshold
    hits = np.flatnonzero(active)
    return float(t[hits[0]]) if hits.size else None


def injected(sc) -> list[dict]:
    """The scenario's faults as targets with their onsets and ends."""
    found = [{"target": f.target, "kind": f.kind, "value": f.value, "start_s": f.start_s,
              "end_s": f.end_s, "intermittent": f.on_s is not None} for f in sc.faults]
    for rule in sc.bus_faults:
        found.append({"target": f"bus:{rule.frame}", "kind": rule.action, "value": None,
                      "start_s": rule.start_s, "end_s": rule.end_s, "intermittent": False})
    return found


def score(sc, diagnostics: dict | None, trace: dict | None = None,
          catalogue: Catalogue | None = None) -> dict | None:
    """``fault_detection`` of result.json; None when the ECU reported no diagnostics."""
    if diagnostics is None:
        return None
    cat = catalogue or load()
    dtcs = diagnostics.get("dtcs", [])
    specs = {d.code: d for d in cat.dtc}
    faults = injected(sc)
    targets = [f["target"] for f in faults]

    def covers_any(code: str) -> bool:
        spec = specs.get(code)
        return spec is not None and any(spec.covers(t) for t in targets)

    false_alarms = sorted(d["code"] for d in dtcs if not covers_any(d["code"]))
    per_fault = []
    for f in faults:
        mine = [d for d in dtcs if d["code"] in specs and specs[d["code"]].covers(f["target"])]
        primary = [d for d in mine if specs[d["code"]].primary and d["first_failed_s"] is not None
                   and d["first_failed_s"] >= f["start_s"] - ONSET_TOLERANCE_S]
        first = min(primary, key=lambda d: d["first_failed_s"]) if primary else None
        seen = effective_s(f, trace, cat) if not f["target"].startswith("bus:") else f["start_s"]
        detected_s = first["first_failed_s"] if first is not None else None
        heal = None
        if f["end_s"] is not None and first is not None and first["healed_s"] is not None \
                and first["healed_s"] >= f["end_s"] and not first["test_failed"]:
            heal = round((first["healed_s"] - f["end_s"]) * 1e3, 3)
        per_fault.append({
            "target": f["target"], "kind": f["kind"], "start_s": f["start_s"],
            "effective_s": seen, "applicable": seen is not None or first is not None,
            "detected": first is not None,
            "detection_ms": _ms(detected_s - (seen if seen is not None else f["start_s"]))
            if first is not None else None,
            "detection_from_onset_ms": _ms(detected_s - f["start_s"]) if first is not None else None,
            "size_at_detection": abs(f["value"]) * (detected_s - f["start_s"])
            if first is not None and f["kind"] == "drift" else None,
            "dtcs": sorted(d["code"] for d in mine),
            "isolated": first is not None and not false_alarms,
            "heal_ms": heal})
    return {"faults": per_fault, "false_alarms": false_alarms,
            "dtcs_set": sorted(d["code"] for d in dtcs)}


def _ms(seconds: float) -> float:
    return round(max(seconds, 0.0) * 1e3, 3)


def row_values(result: dict) -> dict:
    """runs.csv's columns: every fault detected, the slowest detection, isolation, false alarms."""
    fd = result.get("fault_detection")
    if not fd:
        return {"detected": None, "detection_ms": None, "isolated": None, "false_alarms": None,
                "dtcs": None}
    sensor = [f for f in fd["faults"] if not f["target"].startswith("bus:") and f["applicable"]]
    times = [f["detection_ms"] for f in sensor if f["detection_ms"] is not None]
    return {"detected": all(f["detected"] for f in sensor) if sensor else None,
            "detection_ms": max(times) if times else None,
            "isolated": all(f["isolated"] for f in sensor) if sensor else None,
            "false_alarms": len(fd["false_alarms"]), "dtcs": ";".join(fd["dtcs_set"])}
