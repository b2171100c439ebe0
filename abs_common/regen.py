"""Available regenerative braking torque, eqs (8)-(10), with docs/paper-notes.md item 1 applied.

The motor inverter (plant) enforces this limit and the ECU computes it for the torque
distribution of Fig. 2, each from its own measurements, so the rule lives here once.
"""

from __future__ import annotations

from .records import record


@record
class MotorParams:
    T_mmax_nm: float = 150.0   # maximum motor torque (Table 1)
    i: float = 4.1             # transmission ratio
    eta_t: float = 0.95        # transmission efficiency
    omega_m_low_radps: float = 50.0
    omega_m_full_radps: float = 100.0


def k_soc(soc: float) -> float:
    """Eq (9): no regeneration into a full battery."""
    if soc <= 0.8:
        return 1.0
    if soc <= 0.9:
        return 10.0 * (0.9 - soc)
    return 0.0


def k_omega_m(omega_m_radps: float, p: MotorParams) -> float:
    """Eq (10) with the last branch 1, not the printed 0 (docs/paper-notes.md item 1)."""
    if omega_m_radps <= p.omega_m_low_radps:
        return 0.0
    if omega_m_radps <= p.omega_m_full_radps:
        return (omega_m_radps - p.omega_m_low_radps) / (p.omega_m_full_radps - p.omega_m_low_radps)
    return 1.0


def available_regen_torque_nm(omega_wheel_radps: float, soc: float, p: MotorParams) -> float:
    """Eq (8): T_mavail = T_mmax i k_wm k_soc / eta_t, as a torque at the wheel."""
    omega_m = p.i * omega_wheel_radps
    return p.T_mmax_nm * p.i * k_omega_m(omega_m, p) * k_soc(soc) / p.eta_t
