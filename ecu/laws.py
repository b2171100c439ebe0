"""The built-in control laws (the paper's SMC and AFTSMC) and what every law sees and returns
each step: compiled with the ECU's core (abs_common.compiled), so the step builds a law's
inputs and calls a built-in law without the interpreter. ``ecu.controllers``, the plug-in
API, is where users find these (it re-exports them) and the :class:`Controller` protocol
they implement; it stays Python, since a compiled protocol is no protocol class at run time.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mypy_extensions import mypyc_attr

from abs_common.records import record

from .smc import smc_torque_nm

if TYPE_CHECKING:
    from .params import EcuParams


@record
class ControlInputs:
    """What a controller sees each step (SI units; ``params.model`` holds R, J, m_hat ...)."""
    t_s: float                 # time since the drive began (k Ts)
    omega_radps: float         # the wheel speed to control on: omega_hat if the controller
    V_mps: float               # uses estimates or the ECU is in ObserverBridge, else measured
    F_x_n: float               # the tyre force to control on: F_x_hat, or the mean (18)
    lam_ref: float             # this step's slip set-point (fixed, or the road's peak)
    omega_meas_radps: float    # measured, less nothing (a lost signal holds its last value)
    V_meas_mps: float
    omega_hat_radps: float     # the observers' estimates, eqs (20)-(27)
    V_hat_mps: float
    F_x_hat_n: float
    f_ah_hat_nm: float         # estimated faults: hydraulic and motor actuator biases,
    f_am_hat_nm: float         # vehicle- and wheel-speed sensor offsets
    f_sv_hat_mps: float
    f_sw_hat_radps: float
    T_h_meas_nm: float         # measured actuator torques
    T_m_meas_nm: float
    T_mavail_nm: float         # regenerative torque the motor can give now
    omega_ok: bool             # each signal usable (receive gate, deadline, stuck detection)
    V_ok: bool
    brake_ok: bool
    degraded: str              # "normal" | "bridge" (ecu.degrade); FailSafe never calls a controller


@record
class ControlOutputs:
    T_breq_nm: float           # total braking torque wanted at the wheel (>= 0 brakes)
    lam: float                 # the slip this step controlled on (reported on the bus)


@mypyc_attr(allow_interpreted_subclasses=True)   # compiled: a user's law may subclass it
@record
class SMC:
    """The paper's sliding-mode slip controller, eqs (13)-(19), with the sign of (17)
    corrected (ecu.smc): on the measured speeds and the mean-parameter force (18). Its
    gains are the ECU's ``params.smc`` (abs-ecu --smc-k, --smc-epsilon)."""
    name: str = "smc"
    uses_estimates: bool = False

    def initial(self, params: EcuParams) -> None:
        return None

    def step(self, state: None, u: ControlInputs, params: EcuParams) -> tuple[None, ControlOutputs]:
        T_breq, _, lam = smc_torque_nm(u.omega_radps, u.V_mps, u.F_x_n, params.model, params.smc,
                                       setpoint=u.lam_ref)
        return None, ControlOutputs(T_breq, lam)


@mypyc_attr(allow_interpreted_subclasses=True)
@record
class AFTSMC(SMC):
    """The active fault-tolerant SMC (the paper's Fig. 5): the same law on the observers'
    omega_hat, V_hat and F_x_hat, with the estimated actuator faults compensated."""
    name: str = "aftsmc"
    uses_estimates: bool = True
