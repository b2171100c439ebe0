"""The ECU's pure core against the plant's own pure tick, with no bus: the same step functions
the nodes wrap, the DBC's quantisation of the speed signals, the ECU's degradation step. For
mechanism tests and for the figures of benchmarks/onset_and_bounds.py (fast and deterministic; the
bus-level behaviour is the campaigns' and the process tests')."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from abs_common.codec import Codec
from ecu import core, degrade, observers
from ecu.params import EcuParams, from_settings
from plant_emulator import physics
from plant_emulator.config import PlantConfig, RoadSegment
from plant_emulator.node import Command, observe, tick

from .report import metrics

CODEC = Codec()
NAMES = ("t", "V", "x", "lam", "lam_ref", "lam_star", "f_sv", "f_ah", "f_am", "mode")


def _quantised(value: float, frame: str, signal: str) -> float:
    """What the DBC lets through: rounded to the signal's resolution, clipped to its range."""
    scale = CODEC.db.get_message_by_name(frame).get_signal_by_name(signal).scale
    low, high = CODEC.signal_range(frame, signal)
    return min(max(round(value / scale) * scale, low), high)


def drive(road: str = "paper-dry", V0: float = 16.7, m: float = 342.5, faults=(),
          setpoint: float | str = "adaptive", changes=(), lose_wheel_from_s: float | None = None,
          duration_s: float = 40.0, params: EcuParams | None = None,
          quantise: bool = True) -> tuple[dict, core.EcuState]:
    """One stop; returns (trace columns as arrays with ``ratio`` to the limit, final ECU state)."""
    p = replace(physics.PlantParams(), m_kg=m, tyre=physics.ROAD_PRESETS[road])
    cfg = PlantConfig(p, initial_speed_mps=V0, faults=tuple(faults),
                      road=(RoadSegment(p.tyre),) + tuple(changes) if changes else ())
    params = params or from_settings(CODEC, "aftsmc", setpoint)
    gains = observers.design(params.Ts_s, params.model, params.T_b_max_nm)
    Ts = params.Ts_s
    s, es, ds = physics.PlantState.rolling(V0, p), None, degrade.DegradeState()
    rows = []
    for n in range(int(duration_s / Ts)):
        t = n * Ts
        if s.V_mps <= 0.3:
            break
        _, meas = observe(s, cfg, t)
        omega, V = meas.omega_radps, meas.V_mps
        if quantise:
            omega = _quantised(omega, "WheelSpeed", "WheelOmega")
            V = _quantised(V, "VehicleSpeed", "VehicleSpeed")
        omega_ok = lose_wheel_from_s is None or t < lose_wheel_from_s
        ds = degrade.step(ds, degrade.Health(omega_ok, True, True), Ts, degrade.DegradeParams())
        u = core.EcuInputs(omega, V, meas.T_h_nm, meas.T_m_nm, meas.soc, omega_ok=omega_ok,
                           degraded=ds.mode, driver_demand_nm=1500.0)
        es = es or core.initial_state(u, params)
        es, out = core.step(es, u, params, gains)
        here = cfg.params_at(t, s.x_m)
        rows.append((t, s.V_mps, s.x_m, physics.slip(s.V_mps, s.omega_radps, p), out.lam_ref,
                     float(metrics.peak_mu(np.array([s.V_mps]), here.tyre)[1][0]),
                     out.f_sv_hat_mps, out.f_ah_hat_nm, out.f_am_hat_nm, out.mode))
        s, _ = tick(s, Command(out.T_mf_nm, out.T_hf_nm, out.mode), False, cfg, t, Ts)
    trace = {k: np.array(v) for k, v in zip(NAMES, zip(*rows))}
    d, _ = metrics.stopping(trace["t"], trace["V"], trace["x"])
    trace["ratio"] = None if d is None else d / metrics.limit_distance_along_m(cfg)
    return trace, es


def onset_lag_ms(trace: dict, p: physics.PlantParams | None = None, window_s: float = 0.15) -> float:
    """Equivalent lag of the first ``window_s``: integral of (1 - a / a*) dt, a* the peak
    deceleration at that speed; times V0 it is the distance the onset loses."""
    p = p or physics.PlantParams()
    t, V = trace["t"], trace["V"]
    V = V[t <= window_s]
    dt = float(t[1] - t[0])
    a = -np.diff(V) / dt
    a_star = metrics.peak_mu(V[:-1], p.tyre)[0] * p.g_mps2 + p.c_a * V[:-1] ** 2 / p.m_kg
    return 1e3 * float(np.sum(1.0 - a / a_star) * dt)
