"""The ECU's control step: pure (state, inputs, params) -> (state, outputs).

One call per sample time Ts. Every controller (ecu.controllers) runs inside the same step:
the four observers run whatever the law (so the status frame always reports what they
estimate); the law decides the total braking torque from what it is fed:

* ``smc``: the paper's plain sliding-mode controller on the measured speeds and the
  mean-parameter friction estimate (18); the hydraulic request is sent as computed.
* ``aftsmc`` (and any law with ``uses_estimates``): the active fault-tolerant SMC (Fig. 5):
  omega_hat and V_hat replace the measured speeds, F_x_hat from the wheel observer replaces
  (18), and the hydraulic request sent is T_hf - f_ah_hat, clamped to what a brake can do.
  Beyond the paper: the motor request is compensated the same way (f_am_hat from the
  motor's own lag observer).

The slip set-point is the paper's fixed one (``EcuParams.adaptive_setpoint`` False) or the
peak of the road found on line (ecu.setpoint, the default). FailSafe (ABS off) keeps
braking at a torque the identified road can carry while one speed signal remains, and hands
the brake to the driver's demand only when both are gone.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, Final

from abs_common.contract import ECU_MODES, mode_number
from abs_common.records import record
from abs_common.regen import available_regen_torque_nm

from . import observers as obs, setpoint
from .degrade import BRIDGE, FAILSAFE, NORMAL
from .laws import ControlInputs
from .distribution import distribute
from .params import EcuParams
from .smc import mean_friction_force_n

# the DBC's value tables number the modes and name the kinds (abs_common.contract)
MODE_STANDBY: Final = mode_number("Standby")
MODE_SMC: Final = mode_number("SMC")
MODE_AFTSMC: Final = mode_number("AFTSMC")
MODE_BRIDGE: Final = mode_number("ObserverBridge")
MODE_FAILSAFE: Final = mode_number("FailSafe")
MODE_CUSTOM: Final = mode_number("Custom")
MODE_NAMES: Final = ECU_MODES
_NORMAL_MODE: Final = {"smc": MODE_SMC, "aftsmc": MODE_AFTSMC}     # a plug-in's: Custom
_T_B_CYCLES: Final = 6       # plant cycles of brake torque kept for the road's samples (EcuState.T_b_cycles)


def normal_mode(p: EcuParams) -> int:
    """EcuMode while the controller runs undegraded."""
    return _NORMAL_MODE.get(p.kind, MODE_CUSTOM)


@record
class EcuInputs:
    omega_meas_radps: float
    V_meas_mps: float
    T_h_meas_nm: float
    T_m_meas_nm: float
    soc: float
    omega_ok: bool = True          # each measurement usable (receive gate, deadline, stuck)
    V_ok: bool = True
    brake_ok: bool = True
    degraded: str = NORMAL         # ecu.degrade mode: NORMAL | BRIDGE | FAILSAFE
    driver_demand_nm: float = 0.0  # the base-brake demand FAILSAFE hands the brake back to
    omega_fresh: bool = True       # the wheel speed is new since the last step (the clock
                                   # schedule can step on a frame it already used)
    commanded: bool = True         # the plant applies this ECU's requests (VehicleStatus
                                   # PlantMode Normal), not the driver's base brake
    requests_applied: bool = True  # the torque feedback closes cycles seen to run on a new
                                   # request of this ECU (BrakeFeedback CommandApplied; none
                                   # unseen): else no evidence of an actuator bias
    advance: int = 1               # plant cycles since the last step (> 1: cycles to predict)
    command_split: float = 0.0     # the last request took effect this fraction of a period
                                   # after the sample (clock schedule: its release's data age)
    plant_waits: bool = True       # the plant waits for each command (lockstep); False: it
                                   # takes one when it arrives (real time, the clock schedule)
    sample_lag: int = 0            # plant cycles the wheel speed is older than this step's
                                   # instant (the one its command is applied from)
    V_lag: int = 0                 # ... the vehicle speed
    brake_lag: int = 0             # ... the torque feedback
    brake_lead: int = 0            # plant cycles the torque feedback is newer than the step's
                                   # instant (a wheel speed late, the others not): it is taken
                                   # as at the instant, but the road's samples pair the wheel's
                                   # speed with the torque of its own cycles


@record
class EcuOutputs:
    T_mf_nm: float             # motor request sent (compensated under aftsmc)
    T_hf_nm: float             # hydraulic request sent (compensated under aftsmc)
    T_breq_nm: float           # the SMC's total braking torque, eq (16)
    mode: int
    lam: float                 # slip the controller used
    F_x_hat_n: float           # friction force the controller used
    f_ah_hat_nm: float = 0.0
    f_sv_hat_mps: float = 0.0
    omega_hat_radps: float = 0.0
    V_hat_mps: float = 0.0
    lam_ref: float = 0.0       # the set-point this step
    f_am_hat_nm: float = 0.0
    f_sw_hat_radps: float = 0.0


@record
class EcuState:
    k: int                     # steps since the drive began
    observers: obs.ObserverState
    T_b_meas_nm: float         # last measured braking torque (for the wheel observer)
    T_mf_nm: float = 0.0       # last requests sent
    T_hf_nm: float = 0.0
    T_mf_before_nm: float = 0.0   # ... and the ones before them
    T_hf_before_nm: float = 0.0
    peak: setpoint.PeakState | None = None
    control: Any = None        # the controller's own state (Controller.initial, .step)
    T_mavail_nm: float = 0.0   # last available regenerative torque (motor observer's limit)
    omega_prev: float | None = None   # last measured wheel speed, less its offset
    V_prev: float = 0.0
    free_steps: int = 0        # consecutive steps with no tyre force (a free-rolling wheel)
    prev_ticks: int = 0        # plant cycles from omega_prev's sample to this state's instant
    sw_quiet: int = 0          # steps since the wheel observer last saw a sensor step (suspected
                               # or confirmed): the road's samples skip the steps around one
    unlocked: int = 1 << 30    # steps since the wheel last read locked (EcuParams.lock_*)
    probe_steps: int = 0       # steps into a reference-speed probe (0: none running)
    probes: int = 0            # probes this stop
    T_b_cycles: tuple[float, ...] = ()   # the brake torque's mean over each of the last plant
                               # cycles, newest last (the road's samples: a late wheel speed
                               # spans older cycles than this step's)


def initial_state(u: EcuInputs, p: EcuParams) -> EcuState:
    return EcuState(k=0, observers=obs.initial(u.omega_meas_radps, u.V_meas_mps, u.T_h_meas_nm,
                                               p.model, u.T_m_meas_nm),
                    T_b_meas_nm=u.T_h_meas_nm + u.T_m_meas_nm, peak=setpoint.initial(p.peak),
                    control=p.controller.initial(p))


def resync(s: EcuState, u: EcuInputs, p: EcuParams, gains: obs.ObserverGains) -> EcuState:
    """After an outage or a stall: the speed and torque states start again from the
    measurements (less the sensor offsets already found); the tyre force, the fault
    estimates, the mass and the road stay what the ECU had learnt."""
    o = s.observers
    wheel, vehicle, hydraulic, motor = o.wheel, o.vehicle, o.hydraulic, o.motor
    if u.omega_ok:
        wheel = obs.WheelState(omega_hat=max(u.omega_meas_radps - wheel.f_sw_hat, 0.0),
                               F_x_hat=wheel.F_x_hat, f_sw_hat=wheel.f_sw_hat)
    if u.V_ok:
        vehicle = replace(vehicle, z=u.V_meas_mps, V_hat=max(u.V_meas_mps - vehicle.f_sv_hat, 0.0),
                          z_hat=u.V_meas_mps, holdoff=gains.vehicle.holdoff_steps,
                          age=max(vehicle.age, gains.vehicle.align_steps),
                          V_meas_prev=u.V_meas_mps, I_F=0.0, V_anchor=math.nan)
    if u.brake_ok:
        hydraulic = obs.HydraulicState(u.T_h_meas_nm, hydraulic.f_ah_hat)
        motor = obs.HydraulicState(u.T_m_meas_nm, motor.f_ah_hat)
    T_b = u.T_h_meas_nm + u.T_m_meas_nm if u.brake_ok else s.T_b_meas_nm
    V_ref = u.V_meas_mps - vehicle.f_sv_hat if u.V_ok else vehicle.V_hat
    locked = u.omega_ok and _locked(u.omega_meas_radps - wheel.f_sw_hat, V_ref, T_b, wheel.F_x_hat, p)
    return replace(s, observers=obs.ObserverState(wheel, vehicle, hydraulic, motor), T_b_meas_nm=T_b,
                   omega_prev=None, V_prev=vehicle.V_hat, free_steps=0, prev_ticks=0, sw_quiet=0,
                   unlocked=0 if locked else s.unlocked, T_b_cycles=())


def _locked(omega_radps: float, V_mps: float, T_b_nm: float, F_x_n: float, p: EcuParams) -> bool:
    """The wheel reads locked (omega R within ``lock_slip_margin`` of V) under a brake that
    can hold it (at least the tyre's torque): its speed is no evidence of the tyre force."""
    return omega_radps * p.model.R_m <= p.lock_slip_margin * V_mps and T_b_nm >= p.model.R_m * F_x_n


def _predict(s: EcuState, u: EcuInputs, p: EcuParams, gains: obs.ObserverGains, ticks: int) -> EcuState:
    """``ticks`` plant cycles with no measurement (a wheel-speed frame lost, a release
    skipped): every observer predicts, the requests held as sent."""
    m = p.model
    o = s.observers
    wheel, vehicle, hydraulic, motor = o.wheel, o.vehicle, o.hydraulic, o.motor
    for _ in range(ticks):
        T_b = hydraulic.T_h_hat + motor.T_h_hat
        wheel = obs.wheel_step(wheel, None, T_b, gains.wheel, m)
        vehicle = obs.vehicle_step(vehicle, None, wheel.F_x_hat, gains.vehicle, m)
        hydraulic = obs.hydraulic_step(hydraulic, None, s.T_hf_nm, gains.hydraulic, p.T_hmax_nm,
                                       commanded=u.commanded)
        motor = obs.hydraulic_step(motor, None, s.T_mf_nm, gains.motor, s.T_mavail_nm,
                                   s.T_mavail_nm, u.commanded)
    return replace(s, observers=obs.ObserverState(wheel, vehicle, hydraulic, motor),
                   V_prev=vehicle.V_hat, prev_ticks=s.prev_ticks + ticks, unlocked=s.unlocked + ticks,
                   T_b_cycles=())      # the cycles between were not measured: no road sample spans them


def _limit_tolerance(omega_radps: float, soc: float, T_mavail_nm: float, p: EcuParams) -> float:
    """How far the motor's true limit may be from the one computed: the state of charge on
    the bus is quantised (``p.soc_resolution``), and where k_soc falls (0.8 to 0.9) half a step
    of it moves the limit by up to 13 N m. 0 where the limit does not depend on it."""
    if not p.soc_resolution or soc < 0.8 - p.soc_resolution:
        return 0.0
    h = 0.5 * p.soc_resolution
    return max(abs(available_regen_torque_nm(omega_radps, soc - h, p.motor) - T_mavail_nm),
               abs(available_regen_torque_nm(omega_radps, soc + h, p.motor) - T_mavail_nm))


def _bring_forward(s: EcuState, u: EcuInputs, p: EcuParams) -> EcuInputs:
    """Measurements ``u.sample_lag`` cycles old, moved to this step's instant by the model the
    observers run: the wheel by eq (4) under the measured torque and the estimated tyre force,
    the vehicle by (2)-(3), each actuator through its lag (11), (12) towards the request that
    was applied meanwhile (exact discretisation). What the measurement adds (its innovation)
    is the same as for a fresh one; only its instant is right."""
    m, Ts = p.model, p.Ts_s
    L, L_V, L_b = u.sample_lag * Ts, u.V_lag * Ts, u.brake_lag * Ts
    o = s.observers
    T_b = u.T_h_meas_nm + u.T_m_meas_nm if u.brake_ok else o.hydraulic.T_h_hat + o.motor.T_h_hat
    omega = max(u.omega_meas_radps + L * (m.R_m * o.wheel.F_x_hat - T_b) / m.J_kgm2, 0.0) \
        if u.omega_meas_radps > 0.0 else 0.0           # a locked wheel stays locked
    V = max(u.V_meas_mps - L_V * o.vehicle.theta_hat * (m.c_a * u.V_meas_mps ** 2 + o.wheel.F_x_hat), 0.0)
    a_h, a_m = math.exp(-L_b / m.tau_h_s), math.exp(-L_b / m.tau_m_s)
    T_h_to = max(s.T_hf_nm + o.hydraulic.f_ah_hat, 0.0)
    T_m_to = obs.actuator_input(s.T_mf_nm, o.motor.f_ah_hat, s.T_mavail_nm)
    T_h = T_h_to + (u.T_h_meas_nm - T_h_to) * a_h
    T_m = T_m_to + (u.T_m_meas_nm - T_m_to) * a_m
    return replace(u, omega_meas_radps=omega, V_meas_mps=V, T_h_meas_nm=T_h, T_m_meas_nm=T_m)


def step(s: EcuState, u: EcuInputs, p: EcuParams, gains: obs.ObserverGains) -> tuple[EcuState, EcuOutputs]:
    """One control period. ``gains`` come from ``observers.design(p.Ts_s, p.model, p.T_b_max_nm)``.
    ``u.advance`` > 1: the cycles between are predicted first; ``u.sample_lag`` > 0: the
    measurements are moved to this step's instant (:func:`_bring_forward`). Both 0 and 1 on
    the frame schedule, where the plant waits for each answer; the clock schedule and lost
    frames set them from the sensors' freshness counters (ecu.node)."""
    m, Ts = p.model, p.Ts_s
    est = p.controller.uses_estimates
    if u.advance > 1:
        s = _predict(s, u, p, gains, u.advance - 1)
    raw = u                                   # the samples as taken, for the road's samples
    if u.sample_lag > 0 or u.V_lag > 0 or u.brake_lag > 0:
        u = _bring_forward(s, u, p)
    o = s.observers
    if u.brake_ok:
        T_b_meas = u.T_h_meas_nm + u.T_m_meas_nm                 # (7), as measured
    else:                                                        # (7), as predicted
        T_b_meas = o.hydraulic.T_h_hat + o.motor.T_h_hat
    wheel = obs.wheel_step(o.wheel, u.omega_meas_radps if u.omega_ok and u.omega_fresh else None,
                           0.5 * (s.T_b_meas_nm + T_b_meas), gains.wheel, m, u.sample_lag,
                           u.commanded)
    # a locked wheel: its speed is no evidence of the tyre force (and the road's sample,
    # eq (4) solved for F_x, reads the brake's torque instead of the tyre's)
    fresh = u.omega_ok and u.omega_fresh
    # the sensor's offset with this sample's step in it (an intermittent bias switching off
    # must not read as a locked wheel for the one sample before f_sv_hat has it)
    V_ref = u.V_meas_mps - o.vehicle.f_sv_hat - obs.speed_sensor_step(
        o.vehicle, u.V_meas_mps, wheel.F_x_hat, gains.vehicle, m) if u.V_ok else o.vehicle.V_hat
    locked = fresh and _locked(raw.omega_meas_radps - wheel.f_sw_hat, V_ref, T_b_meas, wheel.F_x_hat, p)
    unlocked = 0 if locked else s.unlocked + 1
    track = unlocked * Ts < p.lock_settle_s - 1e-12
    vehicle = obs.vehicle_step(o.vehicle, u.V_meas_mps if u.V_ok else None,
                               wheel.F_x_hat, gains.vehicle, m, track=track)
    # a plant that does not wait for the command (it takes one when it arrives) brakes its
    # first cycle on the base brake: the drive's first request has not acted on this sample,
    # and the actuator observers follow the measurement and learn no bias from it
    applied = u.commanded and u.requests_applied and not (s.k == 1 and not u.plant_waits)
    split_obs = u.command_split if p.command_timing else 0.0
    hydraulic = obs.hydraulic_step(o.hydraulic, u.T_h_meas_nm if u.brake_ok else None,
                                   s.T_hf_nm, gains.hydraulic, p.T_hmax_nm, commanded=applied,
                                   T_hf_before=s.T_hf_before_nm, split=split_obs)
    omega_avail = max(u.omega_meas_radps - wheel.f_sw_hat, 0.0) if u.omega_ok else wheel.omega_hat
    T_mavail_now = available_regen_torque_nm(omega_avail, u.soc, p.motor)
    motor = obs.hydraulic_step(o.motor, u.T_m_meas_nm if u.brake_ok else None,       # (11)
                               s.T_mf_nm, gains.motor, s.T_mavail_nm, T_mavail_now, applied,
                               s.T_mf_before_nm, split_obs,
                               _limit_tolerance(omega_avail, u.soc, T_mavail_now, p))
    observers = obs.ObserverState(wheel, vehicle, hydraulic, motor)
    V_hat_now = o.vehicle.V_hat     # (23) predicted for this instant last step
    f_am = motor.f_ah_hat if est else 0.0
    f_ah = hydraulic.f_ah_hat if est or u.degraded == BRIDGE else 0.0

    # the road: a sample of the friction curve, then the set-point. The sample is the wheel
    # equation (4) solved for the tyre force over the last step, F_x = (T_b + J domega/dt) / R,
    # from the measured speed difference (a constant sensor offset cancels) and the measured
    # torque: unlike F_x_hat it does not lag a fast transient; its slip is the step's midpoint
    lam_hat = (V_hat_now - wheel.omega_hat * m.R_m) / max(V_hat_now, p.smc.v_floor_mps)
    omega_now = raw.omega_meas_radps - wheel.f_sw_hat
    # cycles between this sample and the previous one (1, unless frames were lost or late)
    gap = s.prev_ticks + 1 - raw.sample_lag
    # the brake torque over the last cycle: the trapezoid of its two samples, and what the
    # actuators' lags (11), (12) put between them (their curvature, and on the clock schedule
    # the kink where the request took effect part of the way into the period): at brake
    # onset, where the torque moves by 500 N m a step, the trapezoid alone read ice's tyre
    # force a third of the truth on the clock schedule, and the road's first fit went wrong
    T_b_cycle = 0.5 * (s.T_b_meas_nm + T_b_meas)
    if applied and s.k > 1:
        oh, om = o.hydraulic, o.motor
        T_b_cycle += obs.lag_mean_excess(
            oh.T_h_hat, obs.actuator_input(s.T_hf_before_nm, oh.f_ah_hat, p.T_hmax_nm),
            obs.actuator_input(s.T_hf_nm, oh.f_ah_hat, p.T_hmax_nm), u.command_split, Ts, m.tau_h_s)
        T_b_cycle += obs.lag_mean_excess(
            om.T_h_hat, obs.actuator_input(s.T_mf_before_nm, om.f_ah_hat, s.T_mavail_nm),
            obs.actuator_input(s.T_mf_nm, om.f_ah_hat, s.T_mavail_nm), u.command_split, Ts, m.tau_m_s)
    T_b_cycles = (*s.T_b_cycles[1 - _T_B_CYCLES:], T_b_cycle)
    # the cycles the wheel's two samples span: ``sample_lag`` cycles before this step's
    # instant, whose torque is ``brake_lead`` cycles on from it
    span = len(T_b_cycles) - raw.sample_lag - u.brake_lead
    # a wheel-speed sensor step is confirmed one sample late (obs.wheel_step): the samples
    # whose speed difference spans it would read as a tyre force of several g
    step_seen = wheel.pending != 0.0 or wheel.f_sw_hat != o.wheel.f_sw_hat
    sw_quiet = 0 if step_seen else s.sw_quiet + 1
    omega_prev = s.omega_prev
    sample_ok = (u.omega_ok and u.omega_fresh and u.V_ok and u.brake_ok and s.k > 2
                 and omega_prev is not None and gap >= 1 and sw_quiet >= 2 and not track
                 and span - gap >= 0)
    mu_obs, lam_mid = 0.0, lam_hat
    # the brake torque over the cycles the sample spans (this one's, where nothing is missing)
    T_b_mid = sum(T_b_cycles[span - gap:span]) / gap if sample_ok else T_b_cycle
    mu_road = 0.0
    if sample_ok and omega_prev is not None:
        F_direct = (T_b_mid + m.J_kgm2 * (omega_now - omega_prev) / (gap * Ts)) / m.R_m
        mu_obs = F_direct * vehicle.theta_hat / m.g_mps2
        # the road's sample over the nominal weight (18), not the learnt one: a mass error
        # scales the curve and leaves its peak's slip alone, but a mass being learnt over the
        # onset (30 ms) bends the first samples up, and the first fit put a wet road's peak
        # at 0.2 (a 261 kg car on 350 kg)
        mu_road = F_direct / (m.m_hat_kg * m.g_mps2)
        omega_mid = 0.5 * (omega_now + omega_prev)
        V_mid = 0.5 * (V_hat_now + s.V_prev)
        lam_mid = (V_mid - omega_mid * m.R_m) / max(V_mid, p.smc.v_floor_mps)
    peak = s.peak or setpoint.initial(p.peak)
    if not s.probe_steps:
        # a reference-speed probe (the brake let off until the wheel rolls free) holds the
        # road where it was: its samples are of the slip it is there to correct (a drifting
        # speed sensor put a free-rolling wheel at 0.04 slip on snow, the local slope climbed
        # the set-point to 0.25 in the 40 ms of the release, and it held 0.19 for a second)
        peak = setpoint.step(peak, lam_mid, mu_road, V_hat_now, sample_ok, p.peak, m.C4_s_per_m, Ts)
    # a free-rolling wheel (no tyre force for a while) has no slip: omega R is the vehicle's
    # speed, and a V_hat that disagrees carries a sensor offset (as at onset). Without this a
    # V_hat a little high near standstill makes the ECU hold a slip on a rolling wheel.
    # A step with no new wheel-speed sample (the clock schedule, data late) is no evidence
    # either way: the count holds (reset, a loaded machine's late samples kept it from ever
    # reaching free_steps, and a car crawled at 0.6 m/s on a V_hat 0.2 m/s high)
    # Free means no brake torque as well: a wheel sliding into lock on ice also reads no tyre
    # force for a while (its brake torque spent on decelerating the wheel), and anchoring
    # there took the slip for the sensor's offset (V_hat 6 m/s low, a wheel locked for 10 s)
    free_nm = p.free_mu * m.g_mps2 * m.R_m / vehicle.theta_hat   # brake torque of a free wheel
    unbraked = abs(T_b_mid) < free_nm
    if sample_ok:
        free = s.free_steps + 1 if abs(mu_obs) < p.free_mu and unbraked and V_hat_now > p.smc.v_floor_mps else 0
    else:
        free = s.free_steps if not fresh else 0
    anchored = free >= p.free_steps and est
    if anchored:
        vehicle = obs.anchor(vehicle, u.V_meas_mps, omega_now * m.R_m, gains.vehicle, m)
        observers = obs.ObserverState(wheel, vehicle, hydraulic, motor)
        free = 0
    probe_steps, probes = _probe(s, observers, u, p, V_hat_now, anchored, track, unbraked, free_nm)
    lam_ref = setpoint.command(peak, p.peak, Ts) if p.adaptive_setpoint else p.smc.slip_setpoint

    T_mavail = available_regen_torque_nm(wheel.omega_hat if est else u.omega_meas_radps,
                                         u.soc, p.motor)
    if u.degraded == FAILSAFE:
        T_mavail = 0.0                       # no regeneration on a speed the ECU cannot trust
        mode = MODE_FAILSAFE
        if u.omega_ok or u.V_ok:
            # ABS off, but one speed signal remains: brake at what the identified road carries
            # (the wheel settles on the stable side of the curve), never locking it
            F_peak = _peak_force_n(peak, V_hat_now, p)
            T_breq = p.failsafe_fraction * m.R_m * F_peak
        else:
            T_breq = min(max(u.driver_demand_nm, 0.0), p.T_hmax_nm)   # the driver's base brake
        lam, F_x = lam_hat, wheel.F_x_hat
        control = s.control
    else:
        mode = normal_mode(p) if u.degraded == NORMAL else MODE_BRIDGE
        if est or u.degraded == BRIDGE:
            omega, V, F_x = wheel.omega_hat, V_hat_now, wheel.F_x_hat
        else:
            omega, V, F_x = u.omega_meas_radps, u.V_meas_mps, mean_friction_force_n(m)
        control, c_out = p.controller.step(s.control, ControlInputs(
            t_s=s.k * Ts, omega_radps=omega, V_mps=V, F_x_n=F_x, lam_ref=lam_ref,
            omega_meas_radps=u.omega_meas_radps, V_meas_mps=u.V_meas_mps,
            omega_hat_radps=wheel.omega_hat, V_hat_mps=V_hat_now, F_x_hat_n=wheel.F_x_hat,
            f_ah_hat_nm=hydraulic.f_ah_hat, f_am_hat_nm=motor.f_ah_hat, f_sv_hat_mps=vehicle.f_sv_hat,
            f_sw_hat_radps=wheel.f_sw_hat, T_h_meas_nm=u.T_h_meas_nm, T_m_meas_nm=u.T_m_meas_nm,
            T_mavail_nm=T_mavail, omega_ok=u.omega_ok, V_ok=u.V_ok, brake_ok=u.brake_ok,
            degraded=u.degraded), p)
        # ControlOutputs; a plug-in that returns the torque alone reports the ECU's own slip
        T_breq = float(getattr(c_out, "T_breq_nm", c_out))
        lam = float(getattr(c_out, "lam", lam_hat))     # a numpy scalar, an int: a float
        if not math.isfinite(T_breq):          # a plug-in's NaN never reaches the actuators
            T_breq = 0.0
        if V < p.smc.v_floor_mps:              # walking pace: slip is undefined, finish the stop
            T_breq = max(T_breq, p.stop_torque_nm, min(max(u.driver_demand_nm, 0.0), p.T_hmax_nm))
    if probe_steps:
        T_breq = 0.0                           # the wheel is let roll free (_probe)
    T_mf, T_hf = _actuate(T_breq, T_mavail, f_am, f_ah, p, motor.T_h_hat, hydraulic.T_h_hat)
    out = EcuOutputs(T_mf_nm=T_mf, T_hf_nm=T_hf, T_breq_nm=T_breq, mode=mode, lam=lam, F_x_hat_n=F_x,
                     f_ah_hat_nm=hydraulic.f_ah_hat, f_sv_hat_mps=vehicle.f_sv_hat,
                     omega_hat_radps=wheel.omega_hat, V_hat_mps=V_hat_now, lam_ref=lam_ref,
                     f_am_hat_nm=motor.f_ah_hat, f_sw_hat_radps=wheel.f_sw_hat)
    state = EcuState(k=s.k + 1, observers=observers, T_b_meas_nm=T_b_meas, T_mf_nm=T_mf,
                     T_hf_nm=T_hf, T_mf_before_nm=s.T_mf_nm, T_hf_before_nm=s.T_hf_nm,
                     peak=peak, control=control, T_mavail_nm=T_mavail,
                     # a step with no new sample keeps the last one (and counts the cycles
                     # since): dropping it cost the next sample too, and on a loaded clock
                     # schedule, alternating, every road sample and the free-roll re-anchor
                     omega_prev=omega_now if fresh else s.omega_prev,
                     V_prev=V_hat_now if fresh else s.V_prev,
                     free_steps=free, prev_ticks=raw.sample_lag if fresh else s.prev_ticks + 1,
                     sw_quiet=sw_quiet, unlocked=unlocked, probe_steps=probe_steps, probes=probes,
                     T_b_cycles=T_b_cycles)
    return state, out


def _probe(s: EcuState, o: obs.ObserverState, u: EcuInputs, p: EcuParams, V_hat_mps: float,
           anchored: bool, track: bool, unbraked: bool, free_nm: float) -> tuple[int, int]:
    """A reference-speed probe: the brake released until the wheel rolls freely and is
    anchored (its omega R is the vehicle's speed), as an ABS without a vehicle-speed sensor
    finds its reference speed. Run only once a drift has shown (the mass estimate at a bound:
    the sensor's deceleration cannot be told from the car's), first ``probe_after_s`` after
    the last anchor (brake onset), then at twice the interval each time; two anchors give the
    mass and the drift rate (obs.anchor). Not started while an actuator is estimated to brake
    at a zero request (a positive bias: the wheel could not roll free); given up when the
    brake is still on ``probe_release_s`` into it, or no free-rolling wheel is found in
    ``probe_max_s``. Returns (probe_steps, probes)."""
    if s.probe_steps:
        t_s = s.probe_steps * p.Ts_s
        if anchored or t_s >= p.probe_max_s or (t_s >= p.probe_release_s and not unbraked):
            return 0, s.probes + 1
        return s.probe_steps + 1, s.probes
    v = o.vehicle
    if (p.controller.uses_estimates and v.drift and u.degraded == NORMAL and u.V_ok and not track
            and V_hat_mps > p.probe_min_mps
            and max(o.hydraulic.f_ah_hat, 0.0) + max(o.motor.f_ah_hat, 0.0) < free_nm
            and (v.age - v.anchored_at) * p.Ts_s >= p.probe_after_s * 2.0 ** s.probes):
        return 1, s.probes
    return 0, s.probes


def _peak_force_n(peak: setpoint.PeakState, V_mps: float, p: EcuParams) -> float:
    """The tyre force at the identified road's peak (the mean-parameter (18) before the road
    is known). The road's curve is of the force over the nominal weight m_hat g."""
    C1, C2, C3 = peak.C
    if C1 <= 0.0:
        return mean_friction_force_n(p.model)
    C4V = p.model.C4_s_per_m * V_mps
    mu = setpoint.curve(C1, C2, C3, C4V, setpoint.peak_of(C1, C2, C3, C4V))
    return max(mu, 0.0) * p.model.g_mps2 * p.model.m_hat_kg


def _lead(T_des: float, T_hat: float, tau_lag_s: float, p: EcuParams) -> float:
    """The request that makes a first-order actuator lag (11), (12) reach ``T_des`` with the
    time constant tau_lag / speedup instead of tau_lag, from its estimated torque ``T_hat``
    (exact discretisation). At brake onset this saturates: a pre-fill at the actuator's
    limit until its torque is there, then the plain request."""
    if p.lag_speedup <= 1.0:
        return T_des
    phi = math.exp(-p.Ts_s / tau_lag_s)
    phi_d = math.exp(-p.Ts_s * p.lag_speedup / tau_lag_s)
    return (T_des * (1.0 - phi_d) + (phi_d - phi) * T_hat) / (1.0 - phi)


def _actuate(T_breq: float, T_mavail: float, f_am: float, f_ah: float, p: EcuParams,
             T_m_hat: float = 0.0, T_h_hat: float = 0.0) -> tuple[float, float]:
    """Fig. 2's regen-first split of the torque the actuators must *deliver*, then the
    requests that deliver it given the estimated actuator biases: the motor gives
    request + f_am (at most T_mavail, never below 0), the hydraulic unit request + f_ah;
    each request led past its actuator's lag (:func:`_lead`)."""
    # the motor can deliver between max(f_am, 0) (request 0) and min(T_mavail, T_mcmd_max + f_am)
    m_low = min(max(f_am, 0.0), T_mavail)
    m_high = max(min(T_mavail, p.T_mcmd_max_nm + f_am), 0.0)
    T_m, T_h = distribute(T_breq, m_high, p.T_hmax_nm)
    if T_m < m_low:                  # the motor over-brakes even at zero request: less hydraulic
        T_h = max(T_h - (m_low - T_m), 0.0)
        T_m = m_low
    T_mf = min(max(_lead(T_m, T_m_hat, p.model.tau_m_s, p) - f_am, 0.0), max(m_high - f_am, 0.0))
    T_hf = min(max(_lead(T_h, T_h_hat, p.model.tau_h_s, p) - f_ah, 0.0), p.T_hmax_nm)
    return T_mf, T_hf
