"""The ECU's control step: pure (state, inputs, params) -> (state, outputs).

One call per sample time Ts. ``kind = "smc"`` is the paper's plain sliding-mode controller
fed by the measured speeds and the mean-parameter friction estimate (18).
"""

from __future__ import annotations

from dataclasses import dataclass

from abs_common.regen import available_regen_torque_nm

from .distribution import distribute
from .params import EcuParams
from .smc import mean_friction_force_n, smc_torque_nm

MODE_STANDBY, MODE_SMC, MODE_AFTSMC, MODE_BRIDGE, MODE_FAILSAFE = range(5)
MODE_NAMES = ("Standby", "SMC", "AFTSMC", "ObserverBridge", "FailSafe")


@dataclass(frozen=True)
class EcuInputs:
    omega_meas_radps: float
    V_meas_mps: float
    T_h_meas_nm: float
    T_m_meas_nm: float
    soc: float


@dataclass(frozen=True)
class EcuOutputs:
    T_mf_nm: float
    T_hf_nm: float
    T_breq_nm: float
    mode: int
    lam: float                 # slip the controller used
    F_x_hat_n: float
    f_ah_hat_nm: float = 0.0
    f_sv_hat_mps: float = 0.0


@dataclass(frozen=True)
class EcuState:
    k: int                     # steps since the drive began
    T_mf_nm: float = 0.0       # last requests sent
    T_hf_nm: float = 0.0


def initial_state(inputs: EcuInputs, p: EcuParams) -> EcuState:
    return EcuState(0)


def step(s: EcuState, u: EcuInputs, p: EcuParams) -> tuple[EcuState, EcuOutputs]:
    if p.kind != "smc":
        raise ValueError(f"controller kind {p.kind!r} is not available")
    F_x_hat = mean_friction_force_n(p.model)
    T_breq, _, lam = smc_torque_nm(u.omega_meas_radps, u.V_meas_mps, F_x_hat, p.model, p.smc)
    T_mavail = available_regen_torque_nm(u.omega_meas_radps, u.soc, p.motor)
    T_mf, T_hf = distribute(T_breq, T_mavail, p.T_hmax_nm)
    out = EcuOutputs(T_mf, T_hf, T_breq, MODE_SMC, lam, F_x_hat)
    return EcuState(s.k + 1, T_mf, T_hf), out
