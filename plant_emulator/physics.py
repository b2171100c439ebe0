"""Quarter-car braking model, eqs (1)-(12) of the paper, as a pure step function.

State y = (x, V, omega, T_m, T_h, E_regen, E_hyd, E_loss). Inputs are held over one bus
cycle (zero-order hold). :func:`step` integrates:

* the actuator lags (11), (12) exactly: under a held request they are linear, so
  T(t) = u + (T0 - u) exp(-t / tau) at any instant, and they set no step size;
* the wheel and the vehicle (1), (4) with classical RK4 on (V, omega), the braking torque
  taken exactly at each stage's instant, x and the energies by the same stages' quadrature;
* on sub-steps from the wheel's stiffness where the slip can be during the cycle, not at its
  worst anywhere: L = |d mu / d lam|_max m g R^2 / (J V), with |d mu / d lam| bounded over
  the slips the wheel can reach within dt (its largest possible acceleration), so
  h L <= 0.5 holds throughout; RK4's error on the wheel mode is then (h L)^5 / 120 <= 3e-4
  of that mode's transient per sub-step.

Near the peak of the curve the slope is a few percent of its value at zero slip, so a cycle
usually needs one or two sub-steps where :func:`step_rk4` (the reference: all eight states
by RK4, sub-steps from the slope at zero slip and the actuator lags,
``n = max(2, ceil(dt * L / 0.5))``) takes two to thirty. ``benchmarks/check_integrator.py`` and
``tests/test_physics.py`` compare the two on the bundled scenarios (stopping distance,
slip).

Physics kept honest:
* brakes are friction: T_m, T_h >= 0, and a locked wheel (omega = 0) stays locked while the
  braking torque exceeds the tyre torque; omega never goes negative;
* slip (6) uses max(V, v_eps) in the denominator, so it stays defined near standstill;
* mu (5) is extended as an odd function for negative slip (wheel faster than the car);
* the motor never exceeds the available regenerative torque (8)-(10) at the true speed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import field

from abs_common.records import record
from abs_common.regen import MotorParams, available_regen_torque_nm

# exact tuple types: compiled (abs_common.compiled), the wheel's arithmetic is on C doubles
Constants = tuple[float, float, float, float, float, float, float, float, float, float]
WheelRates = tuple[float, float, float, float, float]      # V, omega, dV, domega, loss power


@record
class TyreParams:
    """Eq (5) coefficients. Defaults: the paper's dry asphalt (Table 1)."""
    C1: float = 1.029
    C2: float = 17.16
    C3: float = 0.523
    C4: float = 0.03


# Burckhardt's surfaces (Kiencke & Nielsen, Automotive Control Systems) with the paper's C4.
ROAD_PRESETS: dict[str, TyreParams] = {
    "paper-dry": TyreParams(),
    "dry-asphalt": TyreParams(1.2801, 23.99, 0.52, 0.03),
    "wet-asphalt": TyreParams(0.857, 33.822, 0.347, 0.03),
    "wet-cobblestone": TyreParams(0.4004, 33.708, 0.1204, 0.03),
    "snow": TyreParams(0.1946, 94.129, 0.0646, 0.03),
    "ice": TyreParams(0.05, 306.39, 0.0, 0.03),
}


@record
class PlantParams:
    m_kg: float = 342.5          # quarter-vehicle mass
    J_kgm2: float = 3.5          # wheel inertia
    R_m: float = 0.33            # wheel radius
    c_a: float = 0.2921 / 4      # aerodynamic constant, eq (2)
    g_mps2: float = 9.81
    tau_h_s: float = 0.01        # hydraulic lag, eq (12)
    tau_m_s: float = 0.005       # motor lag, eq (11)
    T_hmax_nm: float = 3000.0    # most the hydraulic unit can apply
    soc: float = 0.5             # battery state of charge (held constant over a stop)
    v_eps_mps: float = 0.1       # slip denominator floor near standstill
    tyre: TyreParams = field(default_factory=TyreParams)
    motor: MotorParams = field(default_factory=MotorParams)


@record
class PlantState:
    x_m: float
    V_mps: float
    omega_radps: float
    T_m_nm: float = 0.0
    T_h_nm: float = 0.0
    E_regen_j: float = 0.0       # energy absorbed by the motor, integral of T_m omega
    E_hyd_j: float = 0.0         # energy dissipated by the friction brake
    E_loss_j: float = 0.0        # tyre slip and aerodynamic losses

    @staticmethod
    def rolling(V0_mps: float, p: PlantParams) -> "PlantState":
        """Free-rolling start: zero slip, no torque."""
        return PlantState(0.0, V0_mps, V0_mps / p.R_m)


def mu(lam: float, V_mps: float, t: TyreParams) -> float:
    """Eq (5), odd in lam."""
    a = abs(lam)
    value = (t.C1 * (1.0 - math.exp(-t.C2 * a)) - t.C3 * a) * math.exp(-t.C4 * a * V_mps)
    return value if lam >= 0.0 else -value


def slip(V_mps: float, omega_radps: float, p: PlantParams) -> float:
    """Eq (6) with the standstill floor, clipped to [-1, 1]."""
    lam = (V_mps - omega_radps * p.R_m) / max(V_mps, p.v_eps_mps)
    return -1.0 if lam < -1.0 else 1.0 if lam > 1.0 else lam


def kinetic_energy_j(s: PlantState, p: PlantParams) -> float:
    return 0.5 * p.m_kg * s.V_mps ** 2 + 0.5 * p.J_kgm2 * s.omega_radps ** 2


def _derivatives(y: Sequence[float], u_m: float, u_h: float, p: PlantParams) -> tuple:
    _, V, omega, T_m, T_h, _, _, _ = y
    V, omega, dV, domega, loss = _wheel(V, omega, T_m + T_h, _constants(p))   # (1)-(7)
    dT_m = (u_m - T_m) / p.tau_m_s                          # eq (11)
    dT_h = (u_h - T_h) / p.tau_h_s                          # eq (12)
    return (V, dV, domega, dT_m, dT_h, T_m * omega, T_h * omega, loss)


def _constants(p: PlantParams) -> Constants:
    """What :func:`_wheel` needs of the parameters, unpacked once per bus cycle."""
    t = p.tyre
    return (t.C1, t.C2, t.C3, t.C4, p.m_kg, p.J_kgm2, p.R_m, p.c_a, p.v_eps_mps, p.m_kg * p.g_mps2)


def step(s: PlantState, T_mf_nm: float, T_hf_nm: float, p: PlantParams, dt_s: float,
         f_am_nm: float = 0.0, f_ah_nm: float = 0.0) -> PlantState:
    """Advance one bus cycle with the requests held; f_* are actuator biases (faults)."""
    T_mavail = available_regen_torque_nm(s.omega_radps, p.soc, p.motor)
    u_m = min(max(T_mf_nm + f_am_nm, 0.0), T_mavail)        # inverter limit, no motoring
    u_h = min(max(T_hf_nm + f_ah_nm, 0.0), p.T_hmax_nm)      # a brake cannot push
    t = p.tyre
    m, J, R = p.m_kg, p.J_kgm2, p.R_m
    mg = m * p.g_mps2
    V_floor = max(s.V_mps, p.v_eps_mps)
    # the most the slip can move this cycle: the wheel's largest acceleration over dt
    T_b_max = max(s.T_m_nm, u_m) + max(s.T_h_nm, u_h)
    reach = dt_s * (T_b_max + t.C1 * mg * R) / J * R / V_floor
    low = max(abs(slip(s.V_mps, s.omega_radps, p)) - reach, 0.0)
    # |d mu / d lam| for |lam| >= low: the rise term falls with slip; C3 and the speed term add
    slope = t.C1 * t.C2 * math.exp(-t.C2 * low) + t.C3 + t.C4 * s.V_mps * t.C1
    n = max(1, math.ceil(dt_s * slope * mg * R * R / (J * V_floor) / 0.5))
    h = dt_s / n
    k = _constants(p)
    d_m, d_m2 = math.exp(-h / p.tau_m_s), math.exp(-0.5 * h / p.tau_m_s)
    d_h, d_h2 = math.exp(-h / p.tau_h_s), math.exp(-0.5 * h / p.tau_h_s)
    x, V, w, T_m, T_h = s.x_m, s.V_mps, s.omega_radps, s.T_m_nm, s.T_h_nm
    E_regen, E_hyd, E_loss = s.E_regen_j, s.E_hyd_j, s.E_loss_j
    h2, h6 = 0.5 * h, h / 6.0
    for _ in range(n):
        T_m2, T_m1 = u_m + (T_m - u_m) * d_m2, u_m + (T_m - u_m) * d_m     # (11), exact
        T_h2, T_h1 = u_h + (T_h - u_h) * d_h2, u_h + (T_h - u_h) * d_h     # (12), exact
        V1, w1, a1, b1, l1 = _wheel(V, w, T_m + T_h, k)
        V2, w2, a2, b2, l2 = _wheel(V + h2 * a1, w + h2 * b1, T_m2 + T_h2, k)
        V3, w3, a3, b3, l3 = _wheel(V + h2 * a2, w + h2 * b2, T_m2 + T_h2, k)
        V4, w4, a4, b4, l4 = _wheel(V + h * a3, w + h * b3, T_m1 + T_h1, k)
        x += h6 * (V1 + 2.0 * (V2 + V3) + V4)
        E_regen += h6 * (T_m * w1 + 2.0 * T_m2 * (w2 + w3) + T_m1 * w4)
        E_hyd += h6 * (T_h * w1 + 2.0 * T_h2 * (w2 + w3) + T_h1 * w4)
        E_loss += h6 * (l1 + 2.0 * (l2 + l3) + l4)
        V = V + h6 * (a1 + 2.0 * (a2 + a3) + a4)
        w = w + h6 * (b1 + 2.0 * (b2 + b3) + b4)
        V, w, T_m, T_h = (V if V > 0.0 else 0.0), (w if w > 0.0 else 0.0), T_m1, T_h1
    T_m = min(T_m, available_regen_torque_nm(w, p.soc, p.motor))
    return PlantState(x_m=x, V_mps=V, omega_radps=w, T_m_nm=T_m, T_h_nm=T_h, E_regen_j=E_regen,
                      E_hyd_j=E_hyd, E_loss_j=E_loss)


def _wheel(V: float, omega: float, T_b: float, k: Constants) -> WheelRates:
    """(V, omega) clamped, their derivatives (1), (4), and the loss power, at braking torque
    T_b: the mechanical states of both integrators."""
    C1, C2, C3, C4, m, J, R, c_a, v_eps, mg = k
    V = V if V > 0.0 else 0.0
    omega = omega if omega > 0.0 else 0.0
    lam = (V - omega * R) / (V if V > v_eps else v_eps)                 # (6)
    lam = -1.0 if lam < -1.0 else 1.0 if lam > 1.0 else lam
    a = lam if lam >= 0.0 else -lam
    F_x = (C1 * (1.0 - math.exp(-C2 * a)) - C3 * a) * math.exp(-C4 * a * V) * mg   # (5), (3)
    F_x = F_x if lam >= 0.0 else -F_x
    F_a = c_a * V * V                                                   # (2)
    net = F_x * R - T_b
    return (V, omega, -(F_a + F_x) / m if V > 0.0 else 0.0,            # (1)
            net / J if (omega > 0.0 or net > 0.0) else 0.0,             # (4), lock holds
            F_x * (V - omega * R) + F_a * V)


def substeps(s: PlantState, p: PlantParams, dt_s: float) -> int:
    t = p.tyre
    wheel = t.C1 * t.C2 * p.m_kg * p.g_mps2 * p.R_m ** 2 / (p.J_kgm2 * max(s.V_mps, p.v_eps_mps))
    stiffness = max(wheel, 1.0 / p.tau_m_s, 1.0 / p.tau_h_s)
    return max(2, math.ceil(dt_s * stiffness / 0.5))


def step_rk4(s: PlantState, T_mf_nm: float, T_hf_nm: float, p: PlantParams, dt_s: float,
             f_am_nm: float = 0.0, f_ah_nm: float = 0.0) -> PlantState:
    """The reference integrator: all eight states by classical RK4 on the conservative
    sub-steps of :func:`substeps` (the plant's integrator until the exact-lag step)."""
    T_mavail = available_regen_torque_nm(s.omega_radps, p.soc, p.motor)
    u_m = min(max(T_mf_nm + f_am_nm, 0.0), T_mavail)        # inverter limit, no motoring
    u_h = min(max(T_hf_nm + f_ah_nm, 0.0), p.T_hmax_nm)      # a brake cannot push
    n = substeps(s, p, dt_s)
    h = dt_s / n
    y = (s.x_m, s.V_mps, s.omega_radps, s.T_m_nm, s.T_h_nm, s.E_regen_j, s.E_hyd_j, s.E_loss_j)
    for _ in range(n):
        y = _rk4(y, u_m, u_h, p, h)
    x, V, omega, T_m, T_h, E_regen, E_hyd, E_loss = y
    T_m = min(T_m, available_regen_torque_nm(omega, p.soc, p.motor))
    return PlantState(x_m=x, V_mps=V, omega_radps=omega, T_m_nm=T_m, T_h_nm=T_h, E_regen_j=E_regen,
                      E_hyd_j=E_hyd, E_loss_j=E_loss)


def _rk4(y: tuple, u_m: float, u_h: float, p: PlantParams, h: float) -> tuple:
    """One classical Runge-Kutta step, then the physical clamps (no reverse, no pushing)."""
    k1 = _derivatives(y, u_m, u_h, p)
    k2 = _derivatives([a + 0.5 * h * b for a, b in zip(y, k1)], u_m, u_h, p)
    k3 = _derivatives([a + 0.5 * h * b for a, b in zip(y, k2)], u_m, u_h, p)
    k4 = _derivatives([a + h * b for a, b in zip(y, k3)], u_m, u_h, p)
    h6 = h / 6.0
    x, V, omega, T_m, T_h, E1, E2, E3 = [a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
                                         for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4)]
    return (x, V if V > 0.0 else 0.0, omega if omega > 0.0 else 0.0,
            T_m if T_m > 0.0 else 0.0, T_h if T_h > 0.0 else 0.0, E1, E2, E3)
