"""What a run achieved, from its trace: distances, slip tracking, recovery, energy, and the
physical limit no controller can beat on this model."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from plant_emulator.config import PlantConfig
from plant_emulator.physics import PlantParams, TyreParams

STOP_SPEED_MPS = 0.5        # "stopped" for distance and time
SLIP_WINDOW_END_MPS = 2.0   # slip is scored until the car first falls below this
SLIP_WINDOW_START_S = 0.1   # ... from this long after brake onset
RECOVERY_BAND = 0.02


def _first_below(t: np.ndarray, v: np.ndarray, level: float) -> float | None:
    """Time the speed first falls to ``level``, linearly interpolated between samples."""
    below = np.nonzero(v <= level)[0]
    if below.size == 0:
        return None
    i = int(below[0])
    if i == 0:
        return float(t[0])
    v0, v1 = v[i - 1], v[i]
    return float(t[i - 1] + (t[i] - t[i - 1]) * (v0 - level) / (v0 - v1))


def stopping(t: np.ndarray, v: np.ndarray, x: np.ndarray) -> tuple[float | None, float | None]:
    """(stopping_distance_m, stopping_time_s) from onset (t=0) to V = 0.5 m/s."""
    t_stop = _first_below(t, v, STOP_SPEED_MPS)
    if t_stop is None:
        return None, None
    return float(np.interp(t_stop, t, x)), t_stop


def slip_window(t: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    t_end = _first_below(t, v, SLIP_WINDOW_END_MPS)
    return SLIP_WINDOW_START_S, float(t[-1]) if t_end is None else t_end


def slip_mae(t: np.ndarray, v: np.ndarray, lam: np.ndarray, setpoint) -> float | None:
    """Mean |slip - set-point| over the slip window; ``setpoint`` a number or one per sample."""
    t0, t1 = slip_window(t, v)
    mask = (t >= t0) & (t < t1)
    ref = np.broadcast_to(np.asarray(setpoint, dtype=float), lam.shape)
    return float(np.mean(np.abs(lam[mask] - ref[mask]))) if mask.any() else None


def recovery_time(t: np.ndarray, v: np.ndarray, lam: np.ndarray, setpoint,
                  onset_s: float) -> float | None:
    """Onset to the moment slip re-enters, and then stays in, +-0.02 of the set-point until
    the slip window ends; 0 if it never left; None if it never came back."""
    _, t1 = slip_window(t, v)
    mask = (t >= onset_s) & (t < t1)
    idx = np.nonzero(mask)[0]
    if idx.size == 0:
        return 0.0
    ref = np.broadcast_to(np.asarray(setpoint, dtype=float), lam.shape)
    outside = np.nonzero(np.abs(lam[idx] - ref[idx]) > RECOVERY_BAND)[0]
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == idx.size - 1:
        return None
    return float(t[idx[last + 1]] - onset_s)


def peak_mu(V: np.ndarray, tyre: TyreParams) -> tuple[np.ndarray, np.ndarray]:
    """mu*(V) = max over slip of eq (5), and the slip where it peaks (golden section)."""
    def f(lam):
        return (tyre.C1 * (1 - np.exp(-tyre.C2 * lam)) - tyre.C3 * lam) * np.exp(-tyre.C4 * lam * V)
    a, b = np.zeros_like(V), np.ones_like(V)
    r = (math.sqrt(5) - 1) / 2
    for _ in range(80):
        c, d = b - r * (b - a), a + r * (b - a)
        left = f(c) > f(d)
        b = np.where(left, d, b)
        a = np.where(left, a, c)
    lam = 0.5 * (a + b)
    return f(lam), lam


def limit_distance_m(V0_mps: float, p: PlantParams, v_stop_mps: float = STOP_SPEED_MPS,
                     n: int = 4001) -> float:
    """Shortest distance from V0 to v_stop with the tyre at mu*(V) m g all the way:
    x = integral of V dV / (mu*(V) g + c_a V^2 / m), by Simpson's rule."""
    if V0_mps <= v_stop_mps:
        return 0.0
    V = np.linspace(v_stop_mps, V0_mps, n if n % 2 else n + 1)
    mu_star, _ = peak_mu(V, p.tyre)
    integrand = V / (mu_star * p.g_mps2 + p.c_a * V ** 2 / p.m_kg)
    h = V[1] - V[0]
    return float(h / 3 * (integrand[0] + integrand[-1] + 4 * integrand[1:-1:2].sum()
                          + 2 * integrand[2:-1:2].sum()))


def limit_distance_along_m(cfg: PlantConfig, v_stop_mps: float = STOP_SPEED_MPS,
                           dt_s: float = 1e-3) -> float:
    """The limit on a road that changes at a time or a distance: the ideal car (the tyre at
    mu*(V) of the road under it at every instant) integrated in time by RK4, so a change at
    ``at_s`` or ``at_m`` applies where the ideal car is then. Equal to
    :func:`limit_distance_m` on a road that does not change."""
    p = cfg.params
    if not cfg.road or len(cfg.road) == 1:
        return limit_distance_m(cfg.initial_speed_mps, replace(p, tyre=cfg.params_at(0.0, 0.0).tyre),
                                v_stop_mps)
    x, V, t = 0.0, cfg.initial_speed_mps, 0.0
    grid = np.linspace(0.0, V + 1.0, 801)
    tables = {}
    for segment in cfg.road:                     # mu*(V) of each surface, tabulated once
        if segment.tyre not in tables:
            tables[segment.tyre] = peak_mu(grid, segment.tyre)[0]

    def dV(t_s, x_m, V_mps):
        mu_star = float(np.interp(V_mps, grid, tables[cfg.params_at(t_s, x_m).tyre]))
        return -(p.c_a * V_mps * V_mps / p.m_kg + mu_star * p.g_mps2)

    while V > v_stop_mps:
        k1v, k1x = dV(t, x, V), V
        k2v, k2x = dV(t + dt_s / 2, x + dt_s / 2 * k1x, V + dt_s / 2 * k1v), V + dt_s / 2 * k1v
        k3v, k3x = dV(t + dt_s / 2, x + dt_s / 2 * k2x, V + dt_s / 2 * k2v), V + dt_s / 2 * k2v
        k4v, k4x = dV(t + dt_s, x + dt_s * k3x, V + dt_s * k3v), V + dt_s * k3v
        V_next = V + dt_s / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        x_next = x + dt_s / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        if V_next <= v_stop_mps:          # interpolate the last step to V = v_stop
            return float(x + (x_next - x) * (V - v_stop_mps) / (V - V_next))
        x, V, t = x_next, V_next, t + dt_s
    return float(x)


def peak_slip_series(t: np.ndarray, V: np.ndarray, x: np.ndarray, cfg: PlantConfig) -> np.ndarray:
    """The true peak slip lam*(V) of the road under the wheel at each sample: what an
    adaptive set-point should find (the reference its slip MAE is scored against)."""
    out = np.empty_like(np.asarray(V, dtype=float))
    tyres = [cfg.params_at(float(ti), float(xi)).tyre for ti, xi in zip(t, x)]
    for tyre in set(tyres):
        mask = np.array([ty == tyre for ty in tyres])
        out[mask] = peak_mu(np.asarray(V, dtype=float)[mask], tyre)[1]
    return out
