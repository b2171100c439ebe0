"""Sliding-mode slip control, eqs (13)-(19), with the sign of (17) corrected.

docs/paper-notes.md item 2: from (1), (4), (6), d(lam)/dt = -(R/V) d(omega)/dt + (R omega/V^2) dV/dt,
so holding slip needs T_beq = R F_x + (J omega / (m V)) (F_x + F_a); the printed minus drives
slip to zero (tests/test_ecu_core.py shows both).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .params import SmcParams, VehicleModel


def sgn(S: float) -> float:
    """Eq (15)."""
    return 1.0 if S > 0.0 else -1.0 if S < 0.0 else 0.0


def slip(V_mps: float, omega_radps: float, model: VehicleModel, p: SmcParams) -> float:
    """Eq (6), with the controller's speed floor."""
    V = max(V_mps, p.v_floor_mps)
    return (V - omega_radps * model.R_m) / V


def mean_friction_force_n(model: VehicleModel) -> float:
    """F_x_hat = mu_hat m_hat g, eqs (3) and (18)."""
    return model.mu_hat * model.m_hat_kg * model.g_mps2


def smc_torque_nm(omega_radps: float, V_mps: float, F_x_hat_n: float, model: VehicleModel,
                  p: SmcParams, inertia_sign: float = 1.0,
                  setpoint: float | None = None) -> tuple[float, float, float]:
    """Required braking torque T_breq; returns (T_breq, S, lam). ``setpoint``: this step's
    slip set-point (default ``p.slip_setpoint``).

    ``inertia_sign=-1`` gives the printed (17), kept only so a test can show why it is wrong.
    """
    V = max(V_mps, p.v_floor_mps)
    lam = (V - omega_radps * model.R_m) / V                                  # (6)
    S = (p.slip_setpoint if setpoint is None else setpoint) - lam           # (13)
    F_a_hat = model.c_a * V * V                                              # (2)
    T_beq = model.R_m * F_x_hat_n + inertia_sign * (
        model.J_kgm2 * omega_radps / (model.m_hat_kg * V)) * (F_x_hat_n + F_a_hat)   # (17)
    T_bhit = model.J_kgm2 * V / model.R_m * (p.eps * sgn(S) + p.k * S)       # (19)
    return T_beq + T_bhit, S, lam                                            # (16)
