"""Fixed-step discrete PI observers, eqs (21)-(27), designed for the ECU's sample time.

Each observer is a current estimator: predict with the model over one Ts from the previous
estimate and input, then correct with this step's measurement,
    x_bar = f(x_hat[k-1], u[k-1]);   x_hat[k] = x_bar + L_c (y[k] - C x_bar),
and its estimation error obeys e[k] = (I - L_c C) A_d e[k-1]. The gains are placed in discrete
time: we choose the poles of the predictor form A_d - L C and take L_c = A_d^-1 L (same poles).
``error_matrix`` returns (I - L_c C) A_d for the shipped gains; a test checks its eigenvalues.

Discretisation, per observer:
* wheel (21)-(22): the wheel is an integrator chain under a torque held over Ts, so forward
  Euler is exact: omega+ = omega + Ts (R F_x - T_b) / J, F_x+ = F_x.
* vehicle (23)-(25): forward Euler, as printed, drag linearised at the current speed for the
  design (its pole is the only speed-dependent one).
* hydraulic (26)-(27) with the first-order lag of (12) restored (docs/paper-notes.md item 3): exact
  zero-order-hold discretisation, phi = exp(-Ts/tau_h); Euler would err by 2 % per step at
  Ts/tau_h = 0.2 and bias f_ah_hat in every transient.

Poles: each observer's poles are exp(-Ts/tau) for a design time constant tau (so the same
method serves any Ts). Wheel and hydraulic: a double pole at tau = 4 ms: fast against the
slip dynamics and the 10 ms hydraulic lag, so a -200 N m actuator fault is estimated within
about 25 ms. Vehicle: a double pole at tau = 8 ms for the pair (z, f_sv), and the split
rho = K_pv / (m K_iv + K_pv) = 2 %: a step in the measured speed goes 98 % to f_sv_hat and 2 %
to V_hat (docs/paper-notes.md: V and f_sv separate only through the model). The third vehicle pole is
the V / f_sv ambiguity itself: only drag moves it off 1 (modulus 1 - O(Ts c_a V / m)).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Final

import numpy as np

from abs_common.records import record

from .params import VehicleModel


# --- wheel observer, eqs (21)-(22) -----------------------------------------------------------
@record
class WheelGains:
    Ts_s: float          # the period these gains are designed for (the steps use it)
    l_omega: float       # correction of omega_hat per rad/s of innovation
    l_F: float           # correction of F_x_hat (N) per rad/s of innovation
    jump_radps: float = math.inf   # an innovation beyond this is a sensor step, not motion
    blind_radps: float = 0.0       # ... plus this per cycle predicted without a measurement
                                   # while the brake was not this ECU's (the plant's base
                                   # brake takes over when commands stop coming)


@record
class WheelState:
    omega_hat: float
    F_x_hat: float
    f_sw_hat: float = 0.0    # wheel-speed sensor offset (steps), our extension
    pending: float = 0.0     # an unexplained innovation waiting for its confirmation
    blind: int = 0           # cycles predicted since the last sample that corrected the state
    span: int = 1            # cycles of model error the innovation may carry (decays by one a
                             # sample: an estimate corrupted by old data takes a while to heal)


def wheel_predictor_gains(Ts_s: float, model: VehicleModel, tau_s: float = 0.004) -> tuple[float, float]:
    """Predictor gains (l1, l2) placing a double pole at exp(-Ts/tau)."""
    z = math.exp(-Ts_s / tau_s)
    b = Ts_s * model.R_m / model.J_kgm2
    l1 = 2.0 - 2.0 * z                  # trace(A_d - L C) = 2 - l1 = 2 z
    l2 = (z * z - 1.0 + l1) / b         # det = 1 - l1 + l2 b = z^2
    return l1, l2


def wheel_design(Ts_s: float, model: VehicleModel, tau_s: float = 0.004,
                 T_b_max_nm: float = 0.0) -> WheelGains:
    """Gains for a double pole at exp(-Ts/tau), and the sensor-step threshold: a one-step
    innovation that would need a tyre-force error above ``mu_max_peak m_max g`` (more than any
    road gives) is a step in the sensor, not in the wheel (our extension). For each cycle
    predicted without a measurement the brake torque was not seen either: up to
    ``T_b_max_nm`` more may explain the innovation."""
    l1, l2 = wheel_predictor_gains(Ts_s, model, tau_s)
    b = Ts_s * model.R_m / model.J_kgm2
    jump = b * model.mu_peak_max * model.m_max_kg * model.g_mps2
    # L_c = A_d^-1 L with A_d = [[1, b], [0, 1]]
    return WheelGains(Ts_s=Ts_s, l_omega=l1 - b * l2, l_F=l2, jump_radps=jump,
                      blind_radps=Ts_s * T_b_max_nm / model.J_kgm2)


def wheel_step(s: WheelState, omega_meas: float | None, T_b_prev: float, g: WheelGains,
               model: VehicleModel, lag_cycles: int = 0, torque_known: bool = True) -> WheelState:
    """``omega_meas`` None (no usable frame): prediction only. A step in the sensor (an
    innovation no tyre force explains) goes to ``f_sw_hat``; omega_hat keeps the wheel's.
    What a tyre-force error can explain grows with the cycles the innovation spans: those
    predicted since the last correction (``blind``: lost or late frames, a stall; the brake
    was not seen either) and those the sample was brought forward (``lag_cycles``, the data's
    age on the clock schedule): the threshold is one cycle's worth per cycle (and, when the
    brake was not this ECU's, ``torque_known`` False, what the brake may have added in each
    cycle predicted blind), and stays raised
    for as many samples after old data as the data were old (``span``: the estimates they
    corrupted take that long to heal)."""
    Ts_s = g.Ts_s
    # prediction, eq (21) without correction, and F_x constant (22); a wheel does not reverse
    omega_bar = max(s.omega_hat + Ts_s * (model.R_m * s.F_x_hat - T_b_prev) / model.J_kgm2, 0.0)
    if omega_meas is None:
        return WheelState(omega_bar, s.F_x_hat, s.f_sw_hat, 0.0, s.blind + 1, s.span)
    f_sw = s.f_sw_hat
    if omega_meas - f_sw <= 0.0 and omega_bar == 0.0:
        # a locked wheel (read at 0, and the model's prediction clamped at 0: the brake holds
        # it): a static brake holds it with whatever torque the tyre gives, so its speed says
        # nothing of the tyre force (a correction would drive F_x_hat to whatever stops the
        # prediction, thousands of N off): hold it. A wheel the model sees turning but the
        # sensor reads at 0 (a negative sensor offset at walking pace) is corrected as usual
        return WheelState(0.0, s.F_x_hat, f_sw, 0.0, 0, s.span)
    # correction: the PI observer's K_pw and K_iw terms
    e = omega_meas - f_sw - omega_bar
    span = max(1 + s.blind + lag_cycles, s.span - 1)
    unseen = 0.0 if torque_known else s.blind * g.blind_radps
    if abs(e) > span * g.jump_radps + unseen:
        # a step is confirmed by the next sample (a stale or late frame is not): until then
        # this sample is not used, and the next is held to the same threshold. A reading of
        # 0 is a step too when no brake could have stopped the wheel that fast (a negative
        # offset clipped at walking pace): a wheel locks over cycles the model follows
        # a step stays: from one sample to the next its innovation grows only by what the
        # (so far right) force estimate misses, a small share of one cycle's worth
        growth = abs(e - s.pending)
        if s.pending and growth < 0.3 * abs(e) and growth < 0.25 * span * g.jump_radps:
            return WheelState(omega_bar, s.F_x_hat, f_sw + e, 0.0, 0, span)
        if not s.pending:
            return WheelState(omega_bar, s.F_x_hat, f_sw, e, s.blind, span)
        # not confirmed: an innovation that grew from one sample to the next is a force the
        # model missed (a road that gained grip), not a step; taken as motion, or a chain of
        # suspicions would confirm it once the growth is small against the total
    return WheelState(omega_bar + g.l_omega * e, s.F_x_hat + g.l_F * e, f_sw, 0.0, 0, span)


def wheel_error_matrix(g: WheelGains, model: VehicleModel) -> np.ndarray:
    A = np.array([[1.0, g.Ts_s * model.R_m / model.J_kgm2], [0.0, 1.0]])
    L = np.array([[g.l_omega], [g.l_F]])
    C = np.array([[1.0, 0.0]])
    return (np.eye(2) - L @ C) @ A


# --- vehicle-speed observer on the augmented state, eqs (23)-(25) ---------------------------
@record
class VehicleGains:
    Ts_s: float          # the period these gains are designed for (the steps use it)
    alpha: float         # Ts A_z: the augmented state's filter gain per step
    l_V: float           # Ts K_pv / m
    l_f: float           # Ts K_iv
    gamma_theta: float = 0.0   # inverse-mass estimator gain per step (our extension; 0 = paper)
    gate_mps2: float = 2.0     # deceleration residual beyond which a sample is not used
    gate_rel: float = 0.0      # ... plus this share of the predicted deceleration: the mass
                               # range is +-28 % of its mean, so before the mass is learnt a
                               # heavy car's residual is that share (a sensor step is 10x more)
    F_min_n: float = 1000.0    # below this tyre force the mass is not estimated
    holdoff_steps: int = 0     # after a rejected sample, this many more are not used either
    align_steps: int = 0       # after brake onset, V_hat follows the sensor this long
    jump_mps: float = math.inf  # a one-step change beyond the car's own and this is a sensor step
    step_holdoff_steps: int = 3  # after a sensor step, the mass estimator sits out this many samples
    drift_min_s: float = 0.2     # anchors this far apart give a drift rate
    drift_max_mps2: float = 2.0  # |d_sv_hat| at most
    anchor_dv_mps: float = 0.3   # a drift's anchors give the mass when the speed fell this much between them
    F_ref_n: float = 1.0       # mass estimation gain scales with (F / F_ref)^2 below F_ref
    info_max: float = math.inf  # the mass is learnt for this many time constants, then held
    steady: float = math.inf   # after onset, a force this share (of at least F_ref) off its
                               # filtered value is a transient (a road change, where the force
                               # estimate lags the deceleration): not a sample of 1/m


@record
class VehicleState:
    z: float             # augmented state, dz/dt = A_z (V_meas - z), computed from the sensor
    V_hat: float
    f_sv_hat: float
    z_hat: float
    theta_hat: float     # 1 / m_hat in 1/kg, used by (23)
    F_filt: float        # F_x_hat + F_a_hat through the same filter as z
    holdoff: int         # steps until the mass estimator listens again
    age: int = 0         # steps since brake onset
    V_meas_prev: float = 0.0   # last measurement, carried by the estimate over lost ones (sensor steps)
    I_F: float = 0.0           # integral of (F_a_hat + F_x_hat) dt since V_hat was anchored
    info: float = 0.0          # what the mass estimator has learnt, in its time constants
    d_sv_hat: float = 0.0      # the sensor's drift rate (m/s per s), from successive anchors
    anchored_at: int = 0       # age at the last anchor (0: brake onset)
    drift: bool = False        # the mass estimate reached a bound this stop: the sensor's
                               # deceleration is off, and the anchors give mass and drift
    V_anchor: float = math.nan  # the speed at the last anchor (or onset), NaN once a lock or a
                               # resync has re-based V_hat on the sensor since; I_F runs from it
    f_anchor: float = 0.0      # the sensor's offset found there


def vehicle_design(Ts_s: float, model: VehicleModel, tau_s: float = 0.008, rho: float = 0.002,
                   tau_theta_s: float | None = 0.03, align_s: float = 0.1) -> VehicleGains:
    """Place the (z, f_sv) pair at a double pole exp(-Ts/tau), with the fraction rho of a
    step in V_meas going to V_hat instead of f_sv_hat. In mu = lambda - 1 the error dynamics
    of (e_V, e_f, e_z), drag neglected, have the polynomial
    mu [mu^2 + l_f mu + alpha (l_f + l_V)]; the factor mu is the V / f_sv ambiguity that only
    drag moves off the unit circle.

    Mass (our extension, ``tau_theta_s``; None gives the paper's observer): V_hat integrates
    the model, so a mass error makes it drift (docs/paper-notes.md; a true 300 kg against the mean
    350 kg: 1.5 m/s off after 1.5 s, tests/test_observers.py). The augmented state already differentiates the sensor:
    A_z (V_meas - z) is the deceleration through a first-order filter. Compared with the
    tyre force through the same filter it gives 1/m; theta_hat follows it with time constant
    tau_theta. A sensor step beyond ``jump_mps`` goes to f_sv_hat at once (vehicle_step); a
    smaller one makes that deceleration spike beyond what a tyre can do, and samples whose
    residual exceeds ``gate_mps2`` are ignored, with the 5 filter time constants after them
    (the spike's tail), so steps stay with f_sv_hat.
    A slowly growing sensor error passes the gate and looks like a mass error: see docs/design.md, "Observers".

    Alignment: for ``align_s`` after brake onset V_hat follows the sensor. The wheel
    observer's F_x_hat lags the tyre force while it builds up (about 8 ms behind a force that
    rises to 2.7 kN in some 50 ms); integrated by (23) that lag alone would leave V_hat
    a few cm/s off for the rest of the stop. The sensor is trusted at onset anyway (the observers
    start from it); a sensor fault inside the first ``align_s`` is not told from motion.
    """
    m1 = math.exp(-Ts_s / tau_s) - 1.0
    l_f = -2.0 * m1                                   # l_f = -(mu1 + mu2)
    l_V = rho / (1.0 - rho) * l_f
    alpha = m1 * m1 / (l_f + l_V)                     # alpha (l_f + l_V) = mu1 mu2
    gamma = 0.0 if tau_theta_s is None else 1.0 - math.exp(-Ts_s / tau_theta_s)
    holdoff = math.ceil(5.0 / (-math.log(1.0 - alpha)))      # 5 time constants of the z filter
    # alignment: the vehicle cannot change speed by more than (mu_peak_max g + margin) Ts
    jump = 2.0 * model.mu_peak_max * model.g_mps2 * Ts_s + 0.05
    return VehicleGains(Ts_s=Ts_s, alpha=alpha, l_V=l_V, l_f=l_f, gamma_theta=gamma, F_min_n=0.005 * model.m_min_kg * model.g_mps2,
                        holdoff_steps=holdoff, align_steps=math.ceil(align_s / Ts_s),
                        jump_mps=jump, F_ref_n=0.3 * model.m_min_kg * model.g_mps2,
                        info_max=8.0, gate_rel=0.35, steady=0.3)


def speed_sensor_step(s: VehicleState, V_meas: float, F_x_hat: float, g: VehicleGains,
                      model: VehicleModel) -> float:
    """The sensor step in this sample, 0 if none: the change of the reading since the last
    sample beyond the car's own by (23), when it is more than ``g.jump_mps`` (no car changes
    speed that fast)."""
    step = V_meas - s.V_meas_prev + g.Ts_s * s.theta_hat * (model.c_a * s.V_hat * s.V_hat + F_x_hat)
    return step if abs(step) > g.jump_mps else 0.0


def vehicle_step(s: VehicleState, V_meas: float | None, F_x_hat: float, g: VehicleGains,
                 model: VehicleModel, track: bool = False) -> VehicleState:
    """``V_meas`` None (no usable frame): dead reckoning, z held on z_hat so that the
    innovation starts from zero when the sensor returns. ``track``: ``F_x_hat`` is no
    evidence this step (a locked wheel, or one just released from a lock): V_hat follows the
    sensor as in the onset alignment (a sensor step still goes to ``f_sv_hat``), and the mass
    is not learnt."""
    Ts_s = g.Ts_s
    if V_meas is None:
        V_hat = s.V_hat - Ts_s * s.theta_hat * (model.c_a * s.V_hat * s.V_hat + F_x_hat)
        z_hat = s.z_hat + g.alpha * (s.V_hat + s.f_sv_hat - s.z_hat)
        # the mass estimator takes no sample this cycle; its holdoff stands (reset, a lost
        # WheelSpeed frame in ten kept it from ever learning: 350 kg held for a 444 kg car)
        # the last measurement moves on with the estimate, so that the sensor-step test
        # compares the next sample with where the sensor would read now
        return VehicleState(z_hat, max(V_hat, 0.0), s.f_sv_hat + Ts_s * s.d_sv_hat, z_hat, s.theta_hat,
                            s.F_filt, s.holdoff, s.age + 1,
                            s.V_meas_prev + max(V_hat, 0.0) - s.V_hat + Ts_s * s.d_sv_hat,
                            s.I_F + Ts_s * (model.c_a * s.V_hat * s.V_hat + F_x_hat), s.info,
                            s.d_sv_hat, s.anchored_at, s.drift, s.V_anchor, s.f_anchor)
    step = speed_sensor_step(s, V_meas, F_x_hat, g, model)
    if step:
        # a sensor step (an intermittent bias switching on or off) goes to f_sv_hat at once,
        # with the sensor's filter states, instead of through the innovation, which follows
        # it a time constant late. The mass estimator sits out this sample and the next ones
        # (a switch usually costs a frame rejected as implausible, and the sample after a
        # lost one reads the innovation the prediction dropped as deceleration)
        s = replace(s, z=s.z + step, z_hat=s.z_hat + step, f_sv_hat=s.f_sv_hat + step,
                    holdoff=max(s.holdoff, g.step_holdoff_steps))
    e = s.z - s.z_hat                                                    # innovation
    F_a_hat = model.c_a * s.V_hat * s.V_hat                              # (2)
    V_hat = s.V_hat - Ts_s * s.theta_hat * (F_a_hat + F_x_hat) + g.l_V * e   # (23)
    f_sv_hat = s.f_sv_hat + g.l_f * e + Ts_s * s.d_sv_hat                # (24), plus the drift
    z_hat = s.z_hat + g.alpha * (s.V_hat + s.f_sv_hat - s.z) + g.l_f * e  # (25) as printed
    z = s.z + g.alpha * (V_meas - s.z)                                   # augmented state
    F_filt = s.F_filt + g.alpha * (F_a_hat + F_x_hat - s.F_filt)
    theta, holdoff, info = s.theta_hat, max(s.holdoff - 1, 0), s.info
    if track:
        holdoff = g.holdoff_steps
    elif g.gamma_theta and info < g.info_max:
        # the mass does not change during a stop: once learnt (info_max time constants of
        # excitation) it is held, so that a slowly drifting sensor cannot pass for a mass
        # change and must show in f_sv_hat
        decel = g.alpha / Ts_s * (s.z - V_meas) + s.d_sv_hat   # -dV_meas/dt less the drift, filtered like z
        if (abs(decel - theta * F_filt) > g.gate_mps2 + g.gate_rel * abs(theta * F_filt)
                or (s.age >= g.align_steps
                    and abs(F_a_hat + F_x_hat - F_filt) > g.steady * max(F_filt, g.F_ref_n))):
            holdoff = g.holdoff_steps
        elif holdoff == 0 and F_filt > g.F_min_n:
            # the tyre force is the signal: on snow and ice it is small, so the gain is
            # scaled down with it rather than gated off (a noisy ratio, weighted less)
            weight = min(1.0, (F_filt / g.F_ref_n) ** 2)
            theta += g.gamma_theta * weight * (decel / F_filt - theta)
            info += g.gamma_theta * weight
            theta = _clip_theta(theta, model)
    # (23) integrated the force with the old 1/m since V_hat was anchored: a new mass
    # estimate applies to all of it, or the transient of the mass estimate stays in V_hat
    # (and, through the innovation, in f_sv_hat) for the rest of the stop
    I_F = s.I_F + Ts_s * (F_a_hat + F_x_hat)
    V_hat -= (theta - s.theta_hat) * I_F
    V_anchor, f_anchor = s.V_anchor, s.f_anchor
    if s.age < g.align_steps or track:                   # onset alignment: V_hat[k+1] from
        f_sv_hat = s.f_sv_hat + Ts_s * s.d_sv_hat        # V_meas[k], less any sensor step
        V_clean = V_meas - f_sv_hat
        V_hat = V_clean - Ts_s * s.theta_hat * (model.c_a * V_clean * V_clean + F_x_hat)
        z_hat = z
        I_F = Ts_s * (model.c_a * V_clean * V_clean + F_x_hat)
        # onset is an anchor (the wheel rolled freely); a lock re-bases V_hat on the sensor
        V_anchor, f_anchor = (math.nan, f_anchor) if track else (V_clean, f_sv_hat)
    drift = s.drift or (s.age >= g.align_steps and mass_at_bound(theta, model))
    return VehicleState(z, max(V_hat, 0.0), f_sv_hat, z_hat, theta, F_filt, holdoff, s.age + 1,
                        V_meas, I_F, info, s.d_sv_hat, s.anchored_at, drift, V_anchor, f_anchor)


def anchor(s: VehicleState, V_meas: float, V_true: float, g: VehicleGains,
           model: VehicleModel) -> VehicleState:
    """Re-anchor on a speed known to be the vehicle's (a free-rolling wheel's omega R): the
    disagreement with the sensor is its offset; the integral restarts there. What the offset
    estimate had missed since the last anchor, over the time between them, is a drift rate the
    estimate did not follow (a drifting sensor, or a mass the drift made it learn wrong): from
    now on f_sv_hat follows it.

    Once a drift has shown (``s.drift``: the mass estimate reached a bound, so the sensor's
    deceleration cannot give the mass), two anchors give both unknowns the sensor cannot
    separate: the mass from the speed lost between them against the force integrated over
    that time, eq (3) (theta = (V_anchor - V_true) / I_F, then held), and the drift rate from
    the two offsets (replacing the estimate: the mass error no longer hides in it). A reading
    of 0 (a drift run down to the bottom of the sensor's range) gives neither."""
    f_sv = V_meas - V_true
    d_sv, theta, info = s.d_sv_hat, s.theta_hat, s.info
    dt_s = (s.age - s.anchored_at) * g.Ts_s
    if V_meas <= 0.0:
        pass                # the sensor at the bottom of its range: its offset is not seen
    elif (s.drift and dt_s >= g.drift_min_s and math.isfinite(s.V_anchor)
            and s.theta_hat * s.I_F >= g.anchor_dv_mps and s.V_anchor > V_true):
        theta = _clip_theta((s.V_anchor - V_true) / s.I_F, model)
        d_sv = min(max((f_sv - s.f_anchor) / dt_s, -g.drift_max_mps2), g.drift_max_mps2)
        info = g.info_max
    elif dt_s >= g.drift_min_s:
        d_sv = min(max(d_sv + (f_sv - s.f_sv_hat) / dt_s, -g.drift_max_mps2), g.drift_max_mps2)
    return replace(s, z=V_meas, V_hat=V_true, f_sv_hat=f_sv, z_hat=V_meas, V_meas_prev=V_meas, I_F=0.0,
                   d_sv_hat=d_sv, anchored_at=s.age, theta_hat=theta, info=info, V_anchor=V_true,
                   f_anchor=f_sv)


DRIFT_FOUND_MPS2: Final = 0.05    # a drift rate the anchors measured that the monitor reports


def drift_found(s: VehicleState, model: VehicleModel) -> bool:
    """The vehicle-speed drift monitor (C1003-29): the mass estimate pinned at a bound, or,
    once the anchors have given the mass, a drift rate they measured."""
    return mass_at_bound(s.theta_hat, model) or (s.drift and abs(s.d_sv_hat) >= DRIFT_FOUND_MPS2)


def vehicle_error_matrix(g: VehicleGains, model: VehicleModel, V_mps: float) -> np.ndarray:
    """Error dynamics of (e_V, e_f, e_z, e_theta_filter), drag linearised at V. The mass
    estimator's own pole, 1 - gamma, is decoupled from the speed errors to first order."""
    a = 2.0 * model.c_a * V_mps / model.m_hat_kg
    return np.array([[1.0 - g.Ts_s * a, 0.0, -g.l_V, 0.0],
                     [0.0, 1.0, -g.l_f, 0.0],
                     [g.alpha, g.alpha, 1.0 - g.l_f, 0.0],
                     [0.0, 0.0, 0.0, 1.0 - g.gamma_theta]])


# --- hydraulic observer, eqs (26)-(27) with the lag of (12) restored ------------------------
@record
class HydraulicGains:
    phi: float           # exp(-Ts / tau_h)
    l_T: float
    l_f: float
    Ts_s: float = 0.0    # the period and the lag they are designed for (the split prediction)
    tau_lag_s: float = 0.0


@record
class HydraulicState:
    T_h_hat: float
    f_ah_hat: float


def hydraulic_design(Ts_s: float, model: VehicleModel, tau_s: float = 0.004) -> HydraulicGains:
    return lag_design(Ts_s, model.tau_h_s, tau_s)


def lag_design(Ts_s: float, tau_lag_s: float, tau_s: float = 0.004) -> HydraulicGains:
    """A first-order actuator lag with an additive bias, (12) or (11): the same observer for
    the hydraulic unit and the motor (our extension for the motor: recovery from a motor bias
    like the hydraulic one)."""
    phi = math.exp(-Ts_s / tau_lag_s)
    z = math.exp(-Ts_s / tau_s)
    # predictor: A_d = [[phi, 1 - phi], [0, 1]], C = [1, 0]
    l1 = 1.0 + phi - 2.0 * z                        # trace = phi - l1 + 1 = 2 z
    l2 = (z * z - phi + l1) / (1.0 - phi)           # det = phi - l1 + l2 (1 - phi) = z^2
    # L_c = A_d^-1 L; A_d^-1 = [[1/phi, -(1 - phi)/phi], [0, 1]]
    return HydraulicGains(phi, (l1 - (1.0 - phi) * l2) / phi, l2, Ts_s, tau_lag_s)


def hydraulic_step(s: HydraulicState, T_h_meas: float | None, T_hf_sent_prev: float,
                   g: HydraulicGains, T_hmax_nm: float, limit_now: float | None = None,
                   commanded: bool = True, T_hf_before: float | None = None,
                   split: float = 0.0, limit_tolerance: float = 0.0) -> HydraulicState:
    """``T_h_meas`` None (no usable frame): prediction only. ``commanded`` False: the actuator
    is not following this ECU's requests (the plant reports base braking): the estimate
    follows the measurement and the bias is held, since the driver's brake is no evidence of
    one. ``limit_now``: the actuator's
    limit at this instant (the motor's available torque moves with the wheel speed and clips
    the torque itself)."""
    if not commanded:
        return HydraulicState(s.T_h_hat if T_h_meas is None else T_h_meas, s.f_ah_hat)
    # prediction: the actuator follows request + fault through its lag; a brake cannot push
    raw = T_hf_sent_prev + s.f_ah_hat
    u = actuator_input(T_hf_sent_prev, s.f_ah_hat, T_hmax_nm)
    if split > 0.0 and T_hf_before is not None:
        # the request took effect ``split`` of the period in (a plant that takes a command
        # when it arrives, not at its tick): the one before held until then. Exact ZOH of
        # (12) with the switch: phi T + (a - phi) u_before + (1 - a) u, a = exp(-(1-split) Ts/tau)
        u_before = actuator_input(T_hf_before, s.f_ah_hat, T_hmax_nm)
        a = math.exp(-(1.0 - split) * g.Ts_s / g.tau_lag_s)
        T_bar = g.phi * s.T_h_hat + (a - g.phi) * u_before + (1.0 - a) * u
    else:
        T_bar = g.phi * s.T_h_hat + (1.0 - g.phi) * u                # (12), exact ZOH
    clipped = limit_now is not None and T_bar > limit_now
    if clipped and limit_now is not None:
        T_bar = limit_now
    e = 0.0 if T_h_meas is None else T_h_meas - T_bar
    # a saturated actuator (at 0 or its limit) hides its bias on the saturated side only: no
    # learning towards it. A measurement off the limit on the free side says the actuator is
    # not saturated (request + true bias is inside), so the bias is learnt: a zero request
    # with a bias estimate of -1e-13 must not hide a +400 N m stuck brake for ever
    if raw < u:                                   # predicted at 0
        learn = g.l_f if e > 0.0 else 0.0
    elif raw > u or clipped:                      # predicted at the limit
        # below it by more than the limit's own uncertainty (``limit_tolerance``: the motor's
        # limit from a quantised state of charge): the actuator is short of it, a bias
        learn = g.l_f if e < -limit_tolerance else 0.0
    else:
        learn = g.l_f
    return HydraulicState(T_bar + g.l_T * e, s.f_ah_hat + learn * e)  # (26), (27)


def actuator_input(T_sent_nm: float, f_ah_hat_nm: float, T_max_nm: float) -> float:
    """What the actuator's lag (11) or (12) is driven towards: the request plus the bias
    estimate, within 0 (a brake cannot push) and the actuator's limit."""
    return min(max(T_sent_nm + f_ah_hat_nm, 0.0), T_max_nm)


def lag_mean_excess(T0_nm: float, u_before_nm: float, u_nm: float, split: float, Ts_s: float,
                    tau_lag_s: float) -> float:
    """The mean torque of lag (12) (or (11)) over one period less the trapezoid of its two
    ends: from ``T0_nm`` towards ``u_before_nm`` until ``split`` x Ts, then towards ``u_nm``.
    What a torque integrated from its two samples misses: the curvature of the lag, and the
    kink where a request took effect part of the way into the period (a plant that takes a
    command when it arrives). Exact for the model; 0 for a torque at rest."""
    def leg(T: float, u: float, d: float) -> tuple[float, float]:     # (integral, end)
        e = math.exp(-d / tau_lag_s)
        return u * d + (T - u) * tau_lag_s * (1.0 - e), u + (T - u) * e
    d1 = min(max(split, 0.0), 1.0) * Ts_s
    I1, T_mid = leg(T0_nm, u_before_nm, d1) if d1 > 0.0 else (0.0, T0_nm)
    I2, T1 = leg(T_mid, u_nm, Ts_s - d1)
    return (I1 + I2) / Ts_s - 0.5 * (T0_nm + T1)


def hydraulic_error_matrix(g: HydraulicGains) -> np.ndarray:
    A = np.array([[g.phi, 1.0 - g.phi], [0.0, 1.0]])
    L = np.array([[g.l_T], [g.l_f]])
    C = np.array([[1.0, 0.0]])
    return (np.eye(2) - L @ C) @ A


# --- all three, designed together for one Ts -------------------------------------------------
@record
class ObserverGains:
    wheel: WheelGains
    vehicle: VehicleGains
    hydraulic: HydraulicGains
    motor: HydraulicGains        # the same first-order-lag observer on (11), tau_m


@record
class ObserverState:
    wheel: WheelState
    vehicle: VehicleState
    hydraulic: HydraulicState
    motor: HydraulicState        # T_m_hat, f_am_hat


def design(Ts_s: float, model: VehicleModel, T_b_max_nm: float = 0.0) -> ObserverGains:
    """``T_b_max_nm``: the most brake torque the actuators give (EcuParams.T_b_max_nm)."""
    return ObserverGains(wheel_design(Ts_s, model, T_b_max_nm=T_b_max_nm), vehicle_design(Ts_s, model),
                         hydraulic_design(Ts_s, model), lag_design(Ts_s, model.tau_m_s))


def _theta_range(model: VehicleModel) -> tuple[float, float]:
    """The inverse masses an estimate may take: m_max / 0.8 to m_min / 1.25, 500 to 240 kg."""
    return 0.8 / model.m_max_kg, 1.25 / model.m_min_kg


def _clip_theta(theta: float, model: VehicleModel) -> float:
    lo, hi = _theta_range(model)
    return min(max(theta, lo), hi)


def mass_at_bound(theta_hat: float, model: VehicleModel) -> bool:
    """The mass estimate pinned at a bound of what vehicle_step lets it take (m_min / 1.25 to
    m_max / 0.8, 240 to 500 kg): no car of the class is there, the speed signal's deceleration is off (a
    drift the estimator tried to take for mass)."""
    lo, hi = _theta_range(model)
    return theta_hat <= lo * 1.0001 or theta_hat >= hi * 0.9999


def onset_offset_mps(omega_meas: float, V_meas: float, model: VehicleModel) -> float:
    """Before and at brake onset the wheel rolls freely, so omega R = V to within the rolling
    slip: a vehicle-speed reading that disagrees by more than that carries a sensor offset
    (the wheel-speed sensor, the ABS's own, is taken as the reference at onset)."""
    offset = V_meas - omega_meas * model.R_m
    return offset if abs(offset) > model.onset_tolerance * max(V_meas, 1.0) + 0.05 else 0.0


def initial(omega_meas: float, V_meas: float, T_h_meas: float, model: VehicleModel,
            T_m_meas: float = 0.0) -> ObserverState:
    """At brake onset: the wheel free-rolling (a vehicle-speed offset is seen directly), the
    tyre force not yet known, the mass the mean of its range (18). Only a wheel with no brake
    torque on it is known to roll freely: an ECU that joins a stop already braking (real
    time, a late start) takes the sensors as they are."""
    free = T_h_meas + T_m_meas < model.free_torque_nm
    f_sv = onset_offset_mps(omega_meas, V_meas, model) if free else 0.0
    V = V_meas - f_sv
    return ObserverState(WheelState(omega_meas, 0.0),
                         VehicleState(z=V_meas, V_hat=V, f_sv_hat=f_sv, z_hat=V_meas,
                                      theta_hat=1.0 / model.m_hat_kg, F_filt=0.0, holdoff=0, age=0,
                                      V_meas_prev=V_meas),
                         HydraulicState(T_h_meas, 0.0), HydraulicState(T_m_meas, 0.0))
