"""What the ECU knows: its nominal model, the SMC gains, the actuator limits.

The ECU does not know the true mass or road. Eq (18) takes the mean of the ranges below:
m in [300, 400] kg (a quarter of a 1.2 t to 1.6 t car, the paper's 342.5 kg inside), mu in
[0.70, 0.95] (dry asphalt; the paper's road gives 0.81 to 0.89 at slip 0.2 over the stop).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from abs_common.regen import MotorParams


@dataclass(frozen=True, slots=True)
class VehicleModel:
    J_kgm2: float = 3.5
    R_m: float = 0.33
    c_a: float = 0.2921 / 4
    g_mps2: float = 9.81
    tau_h_s: float = 0.01
    tau_m_s: float = 0.005
    m_min_kg: float = 300.0
    m_max_kg: float = 400.0
    mu_min: float = 0.70
    mu_max: float = 0.95

    @property
    def m_hat_kg(self) -> float:
        return 0.5 * (self.m_max_kg + self.m_min_kg)      # eq (18)

    @property
    def mu_hat(self) -> float:
        return 0.5 * (self.mu_max + self.mu_min)          # eq (18)


@dataclass(frozen=True, slots=True)
class SmcParams:
    slip_setpoint: float = 0.2
    eps: float = 0.1              # sliding gain, eq (14), the paper's
    k: float = 60.0               # error gain, eq (14); the paper's 20 reaches too slowly (README)
    v_floor_mps: float = 0.5      # slip denominator floor for the controller


@dataclass(frozen=True, slots=True)
class EcuParams:
    Ts_s: float = 0.002
    kind: str = "smc"             # "smc" | "aftsmc"
    model: VehicleModel = field(default_factory=VehicleModel)
    smc: SmcParams = field(default_factory=SmcParams)
    motor: MotorParams = field(default_factory=MotorParams)
    T_hmax_nm: float = 3000.0
