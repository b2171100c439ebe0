"""The ECU's control step: pure (state, inputs, params) -> (state, outputs).

One call per sample time Ts. Both kinds run the three observers (so the status frame always
reports what they estimate); they differ in what the SMC is fed:

* ``smc``: the paper's plain sliding-mode controller on the measured speeds and the
  mean-parameter friction estimate (18); the hydraulic request is sent as computed.
* ``aftsmc``: the active fault-tolerant SMC (Fig. 5): omega_hat and V_hat replace the
  measured speeds, F_x_hat from the wheel observer replaces (18), and the hydraulic request
  sent is T_hf - f_ah_hat, clamped to what a brake can do.
"""

from __future__ import annotations

from dataclasses import dataclass

from abs_common.regen import available_regen_torque_nm

from . import observers as obs
from .distribution import distribute
from .params import EcuParams
from .smc import mean_friction_force_n, smc_torque_nm

MODE_STANDBY, MODE_SMC, MODE_AFTSMC, MODE_BRIDGE, MODE_FAILSAFE = range(5)
MODE_NAMES = ("Standby", "SMC", "AFTSMC", "ObserverBridge", "FailSafe")
KINDS = ("smc", "aftsmc")


@dataclass(frozen=True, slots=True)
class EcuInputs:
    omega_meas_radps: float
    V_meas_mps: float
    T_h_meas_nm: float
    T_m_meas_nm: float
    soc: float
    omega_ok: bool = True          # each measurement usable (receive gate, deadline, stuck)
    V_ok: bool = True
    brake_ok: bool = True
    degraded: str = "normal"       # ecu.degrade mode: normal | bridge | failsafe
    driver_demand_nm: float = 0.0  # the base-brake demand FAILSAFE hands the brake back to


@dataclass(frozen=True, slots=True)
class EcuOutputs:
    T_mf_nm: float             # motor request sent
    T_hf_nm: float             # hydraulic request sent (compensated under aftsmc)
    T_breq_nm: float           # the SMC's total braking torque, eq (16)
    mode: int
    lam: float                 # slip the controller used
    F_x_hat_n: float           # friction force the controller used
    f_ah_hat_nm: float = 0.0
    f_sv_hat_mps: float = 0.0
    omega_hat_radps: float = 0.0
    V_hat_mps: float = 0.0


@dataclass(frozen=True, slots=True)
class EcuState:
    k: int                     # steps since the drive began
    observers: obs.ObserverState
    T_b_meas_nm: float         # last measured braking torque (for the wheel observer)
    T_mf_nm: float = 0.0       # last requests sent
    T_hf_nm: float = 0.0


def initial_state(u: EcuInputs, p: EcuParams) -> EcuState:
    return EcuState(0, obs.initial(u.omega_meas_radps, u.V_meas_mps, u.T_h_meas_nm, p.model),
                    u.T_h_meas_nm + u.T_m_meas_nm)


def step(s: EcuState, u: EcuInputs, p: EcuParams, gains: obs.ObserverGains) -> tuple[EcuState, EcuOutputs]:
    """One control period. ``gains`` come from ``observers.design(p.Ts_s, p.model)``."""
    if p.kind not in KINDS:
        raise ValueError(f"controller kind {p.kind!r} is not one of {KINDS}")
    m, Ts = p.model, p.Ts_s
    if u.brake_ok:
        T_b_meas = u.T_h_meas_nm + u.T_m_meas_nm                 # (7), as measured
    else:                                                        # (7), as predicted
        T_b_meas = s.observers.hydraulic.T_h_hat + s.T_mf_nm
    wheel = obs.wheel_step(s.observers.wheel, u.omega_meas_radps if u.omega_ok else None,
                           0.5 * (s.T_b_meas_nm + T_b_meas), gains.wheel, m, Ts)
    vehicle = obs.vehicle_step(s.observers.vehicle, u.V_meas_mps if u.V_ok else None,
                               wheel.F_x_hat, gains.vehicle, m, Ts)
    hydraulic = obs.hydraulic_step(s.observers.hydraulic, u.T_h_meas_nm if u.brake_ok else None,
                                   s.T_hf_nm, gains.hydraulic, p.T_hmax_nm)
    V_hat_now = s.observers.vehicle.V_hat     # (23) predicted for this instant last step
    if u.degraded == "failsafe":              # ABS off: the driver's base brake, no regen
        out = EcuOutputs(0.0, min(max(u.driver_demand_nm, 0.0), p.T_hmax_nm), u.driver_demand_nm,
                         MODE_FAILSAFE, 0.0, wheel.F_x_hat, hydraulic.f_ah_hat, vehicle.f_sv_hat,
                         wheel.omega_hat, V_hat_now)
        state = EcuState(s.k + 1, obs.ObserverState(wheel, vehicle, hydraulic), T_b_meas,
                         out.T_mf_nm, out.T_hf_nm)
        return state, out
    if p.kind == "aftsmc" or u.degraded == "bridge":
        mode = MODE_AFTSMC if u.degraded == "normal" else MODE_BRIDGE
        omega, V, F_x = wheel.omega_hat, V_hat_now, wheel.F_x_hat
    else:
        omega, V, F_x, mode = u.omega_meas_radps, u.V_meas_mps, mean_friction_force_n(m), MODE_SMC
    T_breq, _, lam = smc_torque_nm(omega, V, F_x, m, p.smc)
    T_mavail = available_regen_torque_nm(omega, u.soc, p.motor)
    T_mf, T_hf = distribute(T_breq, T_mavail, p.T_hmax_nm)
    if mode != MODE_SMC:
        T_hf = min(max(T_hf - hydraulic.f_ah_hat, 0.0), p.T_hmax_nm)   # fault compensation
    out = EcuOutputs(T_mf, T_hf, T_breq, mode, lam, F_x, hydraulic.f_ah_hat, vehicle.f_sv_hat,
                     wheel.omega_hat, V_hat_now)
    state = EcuState(s.k + 1, obs.ObserverState(wheel, vehicle, hydraulic), T_b_meas, T_mf, T_hf)
    return state, out
