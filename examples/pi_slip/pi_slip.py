"""A textbook slip controller that is not sliding-mode: PI on the slip error with the
tyre-force feed-forward, as a plug-in of abs-sim (docs/controllers.md).

    T_breq = R F_x + (J V / R) (kp e + ki integral(e)),   e = lam_ref - lam

The feed-forward R F_x holds the wheel where it is (eq (4) with d(omega)/dt = 0); the PI term
moves its slip to the set-point. The integral is clamped (anti-windup) and decays while the
ECU feeds no controller (its FailSafe). With ``uses_estimates`` (the default) the ECU feeds it
the observers' speeds and tyre force and compensates the actuator faults it estimates, as it
does for the AFTSMC; ``PiSlip(uses_estimates=False)`` runs it on the raw measurements.

Run it (from the repository root):

    PYTHONPATH=examples/pi_slip abs-sim run paper-fig8 --controller pi_slip:PiSlip

or install it (``pip install ./examples/pi_slip``) and use its registered name ``pi-slip``.
"""

from __future__ import annotations

from dataclasses import dataclass

from ecu.controllers import ControlInputs, ControlOutputs


@dataclass(frozen=True, slots=True)
class PiState:
    integral: float = 0.0          # integral of the slip error, s


@dataclass(frozen=True, slots=True)
class PiSlip:
    name: str = "pi-slip"
    uses_estimates: bool = True
    kp: float = 40.0               # 1/s^2 per unit slip, scaled by J V / R below
    ki: float = 400.0              # 1/s^3 per unit slip
    integral_max: float = 0.05     # anti-windup: |integral(e)| at most this (s)

    def initial(self, params) -> PiState:
        return PiState()

    def step(self, state: PiState, u: ControlInputs, params) -> tuple[PiState, ControlOutputs]:
        m = params.model
        V = max(u.V_mps, params.smc.v_floor_mps)
        lam = (V - u.omega_radps * m.R_m) / V                       # slip, eq (6)
        e = u.lam_ref - lam
        integral = min(max(state.integral + e * params.Ts_s, -self.integral_max), self.integral_max)
        T_breq = m.R_m * u.F_x_n + m.J_kgm2 * V / m.R_m * (self.kp * e + self.ki * integral)
        return PiState(integral), ControlOutputs(T_breq_nm=max(T_breq, 0.0), lam=lam)
