"""Plausibility of what an authentic sensor frame says next: physics bounds the change.

Authentication shows who sent a frame, not that it is true: a faulty or compromised sender
signs what it likes. So each speed sample is checked against the previous authentic one,
over the sender's cycles between them (``dt_s`` = FV steps x Ts):

* the wheel cannot gain or lose more angular speed than its inertia allows under the largest
  brake torque plus the largest tyre torque:
  |d omega| <= (T_b,max + mu_peak,max m_max g R) / J * dt  (the wheel equation, eq (1));
* the vehicle cannot decelerate (or, braking, accelerate) faster than the best road allows:
  |d V| <= mu_peak,max g dt  (eq (2));

each with a ``margin`` and two quanta of the signal's DBC resolution. A sample outside is
rejected (counted ``implausible``, an ERROR for the frame's state machine) and becomes the
reference for the next: a one-off jump costs one frame, a sender whose every frame jumps goes
INVALID and the degradation rules take over (ecu.degrade). A slow lie within physics (a
drift) is the observers' to find (f_sv_hat).
"""

from __future__ import annotations

from abs_common.records import record


@record
class PlausibilityParams:
    wheel_accel_max_radps2: float
    vehicle_accel_max_mps2: float
    omega_quantum_radps: float
    speed_quantum_mps: float
    margin: float = 1.25


@record
class Sample:
    value: float
    fv: int


def params_from(model, T_b_max_nm: float, omega_quantum_radps: float, speed_quantum_mps: float,
                mass_factor: float = 2.0) -> PlausibilityParams:
    """Bounds from the ECU's model (``mass_factor`` x its heaviest car, the best road's peak)
    and the largest brake torque the DBC can carry."""
    tyre_nm = model.mu_peak_max * mass_factor * model.m_max_kg * model.g_mps2 * model.R_m
    return PlausibilityParams((T_b_max_nm + tyre_nm) / model.J_kgm2, model.mu_peak_max * model.g_mps2,
                              omega_quantum_radps, speed_quantum_mps)


def plausible(previous: Sample | None, value: float, fv: int, accel_max: float, quantum: float,
              Ts_s: float, p: PlausibilityParams) -> bool:
    """Whether ``value`` at freshness ``fv`` can follow ``previous`` (None: the first)."""
    if previous is None or fv <= previous.fv:
        return True
    dt_s = (fv - previous.fv) * Ts_s
    return abs(value - previous.value) <= accel_max * dt_s * p.margin + 2.0 * quantum


def check(previous: Sample | None, name: str, value: float, fv: int, Ts_s: float,
          p: PlausibilityParams) -> tuple[Sample, bool]:
    """(the new reference, whether the sample is plausible) for a WheelSpeed or
    VehicleSpeed sample."""
    if name == "WheelSpeed":
        ok = plausible(previous, value, fv, p.wheel_accel_max_radps2, p.omega_quantum_radps, Ts_s, p)
    else:
        ok = plausible(previous, value, fv, p.vehicle_accel_max_mps2, p.speed_quantum_mps, Ts_s, p)
    return Sample(value, fv), ok
