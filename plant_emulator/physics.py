"""Quarter-car braking model, eqs (1)-(12) of the paper, as a pure step function.

State y = (x, V, omega, T_m, T_h, E_regen, E_hyd, E_loss). Inputs are held over one bus
cycle (zero-order hold) and integrated with classical RK4 on sub-steps chosen from the
wheel's local stiffness, so the stiff wheel mode near lock stays resolved:
``n = max(2, ceil(dt * L / 0.5))`` with L = max(C1 C2 m g R^2 / (J V), 1/tau_m).

Physics kept honest:
* brakes are friction: T_m, T_h >= 0, and a locked wheel (omega = 0) stays locked while the
  braking torque exceeds the tyre torque; omega never goes negative;
* slip (6) uses max(V, v_eps) in the denominator, so it stays defined near standstill;
* mu (5) is extended as an odd function for negative slip (wheel faster than the car);
* the motor never exceeds the available regenerative torque (8)-(10) at the true speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from abs_common.regen import MotorParams, available_regen_torque_nm


@dataclass(frozen=True)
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


@dataclass(frozen=True)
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


@dataclass(frozen=True)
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


def _derivatives(y: tuple, u_m: float, u_h: float, p: PlantParams) -> tuple:
    _, V, omega, T_m, T_h, _, _, _ = y
    V = V if V > 0.0 else 0.0
    omega = omega if omega > 0.0 else 0.0
    lam = slip(V, omega, p)
    F_x = mu(lam, V, p.tyre) * p.m_kg * p.g_mps2             # eq (3)
    F_a = p.c_a * V * V                                     # eq (2)
    T_b = T_m + T_h                                         # eq (7)
    dV = -(F_a + F_x) / p.m_kg if V > 0.0 else 0.0          # eq (1)
    net = F_x * p.R_m - T_b
    domega = net / p.J_kgm2 if (omega > 0.0 or net > 0.0) else 0.0   # eq (4), lock holds
    dT_m = (u_m - T_m) / p.tau_m_s                          # eq (11)
    dT_h = (u_h - T_h) / p.tau_h_s                          # eq (12)
    return (V, dV, domega, dT_m, dT_h, T_m * omega, T_h * omega,
            F_x * (V - omega * p.R_m) + F_a * V)


def substeps(s: PlantState, p: PlantParams, dt_s: float) -> int:
    t = p.tyre
    wheel = t.C1 * t.C2 * p.m_kg * p.g_mps2 * p.R_m ** 2 / (p.J_kgm2 * max(s.V_mps, p.v_eps_mps))
    stiffness = max(wheel, 1.0 / p.tau_m_s, 1.0 / p.tau_h_s)
    return max(2, math.ceil(dt_s * stiffness / 0.5))


def step(s: PlantState, T_mf_nm: float, T_hf_nm: float, p: PlantParams, dt_s: float,
         f_am_nm: float = 0.0, f_ah_nm: float = 0.0) -> PlantState:
    """Advance one bus cycle with the requests held; f_* are actuator biases (faults)."""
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
    return PlantState(x, V, omega, T_m, T_h, E_regen, E_hyd, E_loss)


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
