"""What a run achieved, from its trace: distances, slip tracking, recovery, energy, and the
physical limit no controller can beat on this model."""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import numpy as np

from abs_common.regen import available_regen_torque_nm
from plant_emulator.config import PlantConfig
from plant_emulator.faults import FaultVector, active
from plant_emulator.physics import PlantParams, PlantState, TyreParams, mu, slip, step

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
    """mu*(V) = max over slip of eq (5), and the slip where it peaks (golden section).

    Each iteration evaluates eq (5) at both inner points of every speed's bracket in one
    pass over a buffer twice the grid's length (c in the first half, d in the second): the
    same arithmetic on each element as two passes, so the same bits, in fewer numpy calls."""
    n = V.shape[0]
    VV = np.concatenate((V, V))
    neg_C2, neg_C4 = -tyre.C2, -tyre.C4

    def f(lam, V_of):
        return (tyre.C1 * (1 - np.exp(neg_C2 * lam)) - tyre.C3 * lam) * np.exp(neg_C4 * lam * V_of)
    a, b = np.zeros_like(V), np.ones_like(V)
    r = (math.sqrt(5) - 1) / 2
    cd = np.empty(2 * n)
    c, d, step_ = cd[:n], cd[n:], np.empty(n)
    for _ in range(80):
        np.multiply(r, np.subtract(b, a, out=step_), out=step_)
        np.subtract(b, step_, out=c)               # c = b - r (b - a)
        np.add(a, step_, out=d)                    # d = a + r (b - a)
        y = f(cd, VV)
        left = y[:n] > y[n:]
        b = np.where(left, d, b)
        a = np.where(left, a, c)
    lam = 0.5 * (a + b)
    return f(lam, V), lam


@functools.lru_cache(maxsize=64)        # a campaign's runs share their speeds and roads: 5 ms each
def _mu_star(v_stop_mps: float, V0_mps: float, n: int, tyre: TyreParams) -> np.ndarray:
    """mu*(V) on the limit's speed grid. It does not depend on the car: a campaign over
    masses (or anything but the speed and the road) computes it once. Read-only."""
    mu_star = peak_mu(np.linspace(v_stop_mps, V0_mps, n), tyre)[0]
    mu_star.flags.writeable = False
    return mu_star


@functools.lru_cache(maxsize=1024)
def limit_distance_m(V0_mps: float, p: PlantParams, v_stop_mps: float = STOP_SPEED_MPS,
                     n: int = 4001) -> float:
    """Shortest distance from V0 to v_stop with the tyre at mu*(V) m g all the way:
    x = integral of V dV / (mu*(V) g + c_a V^2 / m), by Simpson's rule."""
    if V0_mps <= v_stop_mps:
        return 0.0
    n = n if n % 2 else n + 1
    V = np.linspace(v_stop_mps, V0_mps, n)
    mu_star = _mu_star(v_stop_mps, V0_mps, n, p.tyre)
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
        x_next, V_next = _rk4(dV, t, x, V, dt_s)
        if V_next <= v_stop_mps:          # interpolate the last step to V = v_stop
            return float(x + (x_next - x) * (V - v_stop_mps) / (V - V_next))
        x, V, t = x_next, V_next, t + dt_s
    return float(x)


def _rk4(dV, t: float, x: float, V: float, dt_s: float) -> tuple[float, float]:
    """One classical RK4 step of the car x' = V, V' = dV(t, x, V): (x, V) after dt_s."""
    k1v, k1x = dV(t, x, V), V
    k2v, k2x = dV(t + dt_s / 2, x + dt_s / 2 * k1x, V + dt_s / 2 * k1v), V + dt_s / 2 * k1v
    k3v, k3x = dV(t + dt_s / 2, x + dt_s / 2 * k2x, V + dt_s / 2 * k2v), V + dt_s / 2 * k2v
    k4v, k4x = dV(t + dt_s, x + dt_s * k3x, V + dt_s * k3v), V + dt_s * k3v
    return (x + dt_s / 6 * (k1x + 2 * k2x + 2 * k3x + k4x),
            V + dt_s / 6 * (k1v + 2 * k2v + 2 * k3v + k4v))


def peak_slip_series(t: np.ndarray, V: np.ndarray, x: np.ndarray, cfg: PlantConfig) -> np.ndarray:
    """The true peak slip lam*(V) of the road under the wheel at each sample: what an
    adaptive set-point should find (the reference its slip MAE is scored against)."""
    out = np.empty_like(np.asarray(V, dtype=float))
    tyres = [cfg.params_at(float(ti), float(xi)).tyre for ti, xi in zip(t, x)]
    for tyre in set(tyres):
        mask = np.array([ty == tyre for ty in tyres])
        out[mask] = peak_mu(np.asarray(V, dtype=float)[mask], tyre)[1]
    return out


ACTUATOR_TARGETS = ("hydraulic_actuator", "motor_actuator")


def _brake_floor_nm(f: FaultVector, omega_radps: float, p: PlantParams) -> float:
    """The brake torque the actuators apply at zero requests: a positive bias that no request
    can take back (the requests are unsigned; the saturations of physics.step)."""
    hydraulic = min(max(f.hydraulic_actuator, 0.0), p.T_hmax_nm)
    motor = min(max(f.motor_actuator, 0.0), available_regen_torque_nm(omega_radps, p.soc, p.motor))
    return hydraulic + motor


def stuck_brake_bound(cfg: PlantConfig, v_stop_mps: float = STOP_SPEED_MPS,
                      dt_s: float = 2e-3) -> dict | None:
    """A brake stuck above the tyre's torque: the stop's physical bound, or None where no
    actuator fault ever leaves more brake torque at zero requests (its *floor*) than the
    tyre carries at its peak, R mu*(V) m g (eqs (3), (5)).

    Two distances from brake onset to ``v_stop_mps``, each the tyre at its peak (the limit)
    except where the floor rules, where the requests are zero and the plant's own step
    (eqs (1)-(12)) moves the wheel until its slip is back at the peak and the floor below
    the torque that holds it there:

    - ``locked_distance_m``: the wheel locks the moment the floor exceeds the tyre's peak
      torque (a wheel whose brake exceeds what the tyre carries passes the peak and locks;
      a hydraulic floor above the locked tyre's torque, R mu(1, V) m g, keeps it locked);
      ``locked_time_s`` how long that stop takes.
    - ``best_distance_m``: what a controller that knew the fault from its onset could do:
      the floor rules only above the torque that holds the peak slip, the tyre's peak torque
      plus what the decelerating wheel's inertia carries (eq (4)). Ice's peak of about 54 N m
      holds a 60 N m floor at 0.012 slip, in principle: with 1-2 N m to spare.
    """
    if not any(f.target in ACTUATOR_TARGETS and f.value > 0 for f in cfg.faults):
        return None
    grid = np.linspace(0.0, cfg.initial_speed_mps + 1.0, 801)
    tables = {tyre: peak_mu(grid, tyre) for tyre in {s.tyre for s in cfg.road} | {cfg.params.tyre}}
    p = cfg.params
    most = sum(f.value for f in cfg.faults if f.target in ACTUATOR_TARGETS and f.value > 0)
    if all(f.kind == "bias" for f in cfg.faults if f.target in ACTUATOR_TARGETS) \
            and most <= p.m_kg * p.g_mps2 * p.R_m * min(float(mu_star.min()) for mu_star, _ in tables.values()):
        return None                      # every road carries every floor these biases can add
    first: dict = {}

    def peak(t_s, x_m, V_mps):
        mu_star, lam_star = tables[cfg.params_at(t_s, x_m).tyre]
        return float(np.interp(V_mps, grid, mu_star)), float(np.interp(V_mps, grid, lam_star))

    def at_peak(t_s, x_m, V_mps):
        p = cfg.params
        return -(p.c_a * V_mps * V_mps / p.m_kg + peak(t_s, x_m, V_mps)[0] * p.g_mps2)

    def distance(lock: bool) -> tuple[float, float, float]:     # (m, s locked, s to the stop)
        x, V, k, wheel, locked_s = 0.0, cfg.initial_speed_mps, 0, None, 0.0
        while True:
            t = k * dt_s
            p = cfg.params_at(t, x)
            mu_star, lam_star = peak(t, x, V)
            omega = V * (1.0 - lam_star) / p.R_m if wheel is None else wheel.omega_radps
            floor = _brake_floor_nm(active(cfg.faults, t), omega, p)
            peak_nm = p.m_kg * p.g_mps2 * p.R_m * mu_star
            hold_nm = peak_nm + p.J_kgm2 * (1.0 - lam_star) / p.R_m * -at_peak(t, x, V)   # (4)
            if wheel is None and floor > (peak_nm if lock else hold_nm):
                wheel = PlantState(x, V, 0.0 if lock else omega, T_h_nm=hold_nm)
                if not first:
                    first.update(from_s=t, speed_mps=V, brake_floor_nm=floor, tyre_peak_nm=peak_nm,
                                 tyre_locked_nm=p.m_kg * p.g_mps2 * p.R_m * mu(1.0, V, p.tyre),
                                 faults=[i for i, fault in enumerate(cfg.faults)
                                         if fault.target in ACTUATOR_TARGETS and fault.offset(t) > 0])
            elif wheel is not None and floor <= hold_nm and slip(V, wheel.omega_radps, p) <= lam_star:
                wheel = None
            if wheel is None:
                x_next, V_next = _rk4(at_peak, t, x, V, dt_s)
            else:
                f = active(cfg.faults, t)
                wheel = step(replace(wheel, x_m=x, V_mps=V), 0.0, 0.0, p, dt_s,
                             f_am_nm=f.motor_actuator, f_ah_nm=f.hydraulic_actuator)
                x_next, V_next = wheel.x_m, wheel.V_mps
                locked_s += dt_s if wheel.omega_radps <= 0.0 else 0.0
            if V_next <= v_stop_mps:
                share = (V - v_stop_mps) / (V - V_next)
                return float(x + (x_next - x) * share), locked_s, (k + share) * dt_s
            x, V, k = x_next, V_next, k + 1

    locked_distance, locked_s, locked_time = distance(lock=True)
    if not first:
        return None
    return {**first, "locked_distance_m": locked_distance, "locked_s": locked_s,
            "locked_time_s": locked_time, "best_distance_m": distance(lock=False)[0]}
