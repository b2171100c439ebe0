"""What a run achieved, from its trace: distances, slip tracking, recovery, energy, and the
physical limit no controller can beat on this model."""

from __future__ import annotations

import math

import numpy as np

from .physics import PlantParams, TyreParams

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


def slip_mae(t: np.ndarray, v: np.ndarray, lam: np.ndarray, setpoint: float) -> float | None:
    t0, t1 = slip_window(t, v)
    mask = (t >= t0) & (t < t1)
    return float(np.mean(np.abs(lam[mask] - setpoint))) if mask.any() else None


def recovery_time(t: np.ndarray, v: np.ndarray, lam: np.ndarray, setpoint: float,
                  onset_s: float) -> float | None:
    """Onset to the moment slip re-enters, and then stays in, +-0.02 of the set-point until
    the slip window ends; 0 if it never left; None if it never came back."""
    _, t1 = slip_window(t, v)
    mask = (t >= onset_s) & (t < t1)
    idx = np.nonzero(mask)[0]
    if idx.size == 0:
        return 0.0
    outside = np.nonzero(np.abs(lam[idx] - setpoint) > RECOVERY_BAND)[0]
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
