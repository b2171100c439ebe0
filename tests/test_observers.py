"""The discrete PI observers: poles inside the unit circle for the shipped gains at every
sample time we support, and each observer alone converging on a step bias."""

import math
from dataclasses import replace

import numpy as np
import pytest

from ecu import observers as obs
from ecu.params import EcuParams, VehicleModel

MODEL = VehicleModel()
SAMPLE_TIMES = (0.001, 0.002, 0.005, 0.010)


def moduli(matrix):
    return np.abs(np.linalg.eigvals(matrix))


@pytest.mark.parametrize("Ts", SAMPLE_TIMES)
def test_error_dynamics_poles_inside_unit_circle(Ts):
    g = obs.design(Ts, MODEL)
    assert moduli(obs.wheel_error_matrix(g.wheel, MODEL)).max() < 1.0
    assert moduli(obs.hydraulic_error_matrix(g.hydraulic)).max() < 1.0
    for V in (0.5, 5.0, 16.7, 40.0):
        assert moduli(obs.vehicle_error_matrix(g.vehicle, MODEL, V)).max() < 1.0


def test_shipped_poles_are_the_designed_ones():
    Ts = EcuParams().Ts_s
    g = obs.design(Ts, MODEL)
    assert moduli(obs.wheel_error_matrix(g.wheel, MODEL)) == pytest.approx([math.exp(-Ts / 0.004)] * 2, rel=1e-6)
    assert moduli(obs.hydraulic_error_matrix(g.hydraulic)) == pytest.approx([math.exp(-Ts / 0.004)] * 2, rel=1e-6)
    v = sorted(moduli(obs.vehicle_error_matrix(g.vehicle, MODEL, 16.7)))
    assert v[:2] == pytest.approx([math.exp(-Ts / 0.008)] * 2, rel=1e-4)
    assert v[2] == pytest.approx(math.exp(-Ts / 0.03), rel=1e-9)     # mass estimator
    assert 0.9999 < v[3] < 1.0          # the V / f_sv ambiguity: only drag moves it off 1


def test_continuous_gains_sampled_by_euler_can_be_unstable():
    # docs/paper-notes.md item 5: a hydraulic observer that is fast in continuous time (double pole at
    # -2500 rad/s) becomes unstable when simply run by forward Euler at 1 ms
    Ts, s = 0.001, -2500.0
    K_ph = -2 * s - 1 / MODEL.tau_h_s                 # s^2 + (1/tau + K_ph) s + K_ih / tau
    K_ih = s * s * MODEL.tau_h_s
    A_c = np.array([[-1 / MODEL.tau_h_s - K_ph, 1 / MODEL.tau_h_s], [-K_ih, 0.0]])
    assert np.real(np.linalg.eigvals(A_c)).max() < 0                  # fine in continuous time
    assert moduli(np.eye(2) + Ts * A_c).max() >= 1.0                  # unstable when sampled
    # the discrete design for the same speed wants, and gets, exp(-Ts * 2500) < 1
    g = obs.hydraulic_design(Ts, MODEL, tau_s=1 / 2500)
    assert moduli(obs.hydraulic_error_matrix(g)).max() == pytest.approx(math.exp(-2.5), rel=1e-6)


def settle_time(errors, Ts, band):
    outside = [i for i, e in enumerate(errors) if abs(e) > band]
    return (outside[-1] + 1) * Ts if outside else 0.0


def test_hydraulic_observer_finds_a_step_actuator_bias_within_25_ms():
    Ts, tau = 0.002, MODEL.tau_h_s
    g = obs.hydraulic_design(Ts, MODEL)
    T_h, s, fault, cmd = 300.0, obs.HydraulicState(300.0, 0.0), -200.0, 300.0
    errors = []
    for _ in range(100):            # the true actuator: exact first-order lag, request + bias
        T_h = math.exp(-Ts / tau) * T_h + (1 - math.exp(-Ts / tau)) * (cmd + fault)
        s = obs.hydraulic_step(s, T_h, cmd, g, 3000.0)
        errors.append(s.f_ah_hat - fault)
    assert settle_time(errors, Ts, 0.05 * 200) <= 0.025
    assert errors[-1] == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("split", [0.0, 0.3, 0.8])
def test_the_brake_torque_over_a_step_is_its_mean_not_the_trapezoid_of_its_samples(split):
    """The road's sample takes the tyre force over a step from the torque's mean over it. The
    plant (its own step, in 200 slices) brakes towards one request, then from ``split`` of the
    period towards the next, as a plant that takes a command when it arrives does at brake
    onset: the trapezoid of the two samples misses the kink by tens of N m, the lag's
    mean excess puts it back."""
    from plant_emulator import physics
    Ts, p = 0.002, physics.PlantParams()
    s0 = physics.PlantState(0.0, 14.0, 14.0 / p.R_m, T_h_nm=755.0)
    before, after, n = 2911.0, 1729.0, 200
    s, torques = s0, [s0.T_h_nm]
    for i in range(n):
        request = before if i < round(split * n) else after
        s = physics.step(s, 0.0, request, p, Ts / n)
        torques.append(s.T_h_nm)
    mean = (sum(torques) - 0.5 * (torques[0] + torques[-1])) / n       # fine trapezoid
    trapezoid = 0.5 * (torques[0] + torques[-1])
    excess = obs.lag_mean_excess(755.0, before, after, split, Ts, p.tau_h_s)
    assert trapezoid + excess == pytest.approx(mean, abs=0.5)
    if split == 0.3:
        assert abs(mean - trapezoid) > 20.0


def test_wheel_observer_finds_the_tyre_force_within_25_ms():
    Ts = 0.002
    g = obs.wheel_design(Ts, MODEL)
    F_x, T_b, omega = 2700.0, 800.0, 40.0
    s = obs.WheelState(omega, 0.0)
    errors = []
    for _ in range(100):
        omega += Ts * (MODEL.R_m * F_x - T_b) / MODEL.J_kgm2
        s = obs.wheel_step(s, omega, T_b, g, MODEL)
        errors.append(s.F_x_hat - F_x)
    assert settle_time(errors, Ts, 0.05 * F_x) <= 0.025
    assert errors[-1] == pytest.approx(0.0, abs=1e-3)


def test_vehicle_observer_puts_a_sensor_step_on_f_sv_within_60_ms():
    Ts = 0.002
    g = obs.vehicle_design(Ts, MODEL)
    m_true = MODEL.m_hat_kg
    F_x, V = 2800.0, 16.7
    s = obs.initial(V / MODEL.R_m, V, 0.0, MODEL).vehicle
    f_err, V_err = [], []
    for k in range(400):
        V -= Ts * (F_x + MODEL.c_a * V * V) / m_true
        bias = 2.0 if k * Ts >= 0.3 else 0.0
        s = obs.vehicle_step(s, V + bias, F_x, g, MODEL)
        if k * Ts >= 0.3:
            f_err.append(s.f_sv_hat - bias)
            V_err.append(s.V_hat - V)
    assert settle_time(f_err, Ts, 0.1 * 2.0) <= 0.06
    assert abs(f_err[-1]) < 0.02 and max(abs(e) for e in V_err) < 0.02


def brake_vehicle(m_true, F_x, V, steps, measure, Ts=0.002, at=None):
    """The vehicle observer on a car of ``m_true`` braked by ``F_x`` from ``V`` (the ECU
    assumes 350 kg); ``measure(k, V)`` is the sample of step k (None: lost). Returns the
    final state, the true speed and the mass estimate after step ``at``."""
    g = obs.vehicle_design(Ts, MODEL)
    s, mass_at = obs.initial(V / MODEL.R_m, V, 0.0, MODEL).vehicle, None
    for k in range(steps):
        V -= Ts * (F_x + MODEL.c_a * V * V) / m_true
        s = obs.vehicle_step(s, measure(k, V), F_x, g, MODEL)
        if k == at:
            mass_at = 1 / s.theta_hat
    return s, V, mass_at


def test_mass_estimator_learns_the_true_mass_and_ignores_a_sensor_step():
    m_true = 300.0
    s, V, before = brake_vehicle(m_true, 2400.0, 20.0, 750, lambda k, V: V + (3.0 if k >= 300 else 0.0),
                                 at=299)
    assert before == pytest.approx(m_true, rel=0.01)
    assert 1 / s.theta_hat == pytest.approx(m_true, rel=0.01)
    assert s.f_sv_hat == pytest.approx(3.0, abs=0.05) and s.V_hat == pytest.approx(V, abs=0.05)


def test_the_mass_is_learnt_through_lost_frames():
    # one step in ten predicted blind (a lost WheelSpeed frame: the step waits for the next
    # one): the mass estimator skips those cycles, it does not start its holdoff again (it
    # used to, and never learnt at all: 350 kg held for a 444 kg car, V_hat 1.6 m/s low)
    m_true = 440.0
    s, V, _ = brake_vehicle(m_true, 4000.0, 16.0, 600, lambda k, V: None if k % 10 == 9 else V)
    assert 1 / s.theta_hat == pytest.approx(m_true, rel=0.02)
    assert s.V_hat == pytest.approx(V, abs=0.05) and abs(s.f_sv_hat) < 0.05


def test_paper_observer_without_mass_estimation_drifts():
    # docs/paper-notes.md: V_hat integrates the model; with a 14 % mass error it drifts, which is why
    # we estimate the mass
    Ts = 0.002
    plain = obs.vehicle_design(Ts, MODEL, tau_theta_s=None)
    ours = obs.vehicle_design(Ts, MODEL)
    F_x, m_true = 2400.0, 300.0
    drift = {}
    for name, g in (("plain", plain), ("ours", ours)):
        V = 20.0
        s = obs.initial(V / MODEL.R_m, V, 0.0, MODEL).vehicle
        for _ in range(750):
            V -= Ts * (F_x + MODEL.c_a * V * V) / m_true          # eq (1), drag included
            s = obs.vehicle_step(s, V, F_x, g, MODEL)
        drift[name] = abs(s.V_hat - V)
    assert drift["plain"] > 0.3 and drift["ours"] < 0.02


def test_a_locked_wheel_holds_the_tyre_force_estimate():
    # a static brake holds a locked wheel with whatever the tyre gives: its speed (0) is no
    # evidence of the force, so F_x_hat neither dives to stop the model's prediction nor
    # makes the release look like a sensor step
    Ts = 0.002
    g = obs.wheel_design(Ts, MODEL, T_b_max_nm=3650.0)
    s, omega = obs.WheelState(2.0, 2500.0), 2.0
    for _ in range(50):                                 # the driver's 1500 N m locks it
        omega = max(omega + Ts * (MODEL.R_m * 2500.0 - 1500.0) / MODEL.J_kgm2, 0.0)
        s = obs.wheel_step(s, omega, 1500.0, g, MODEL)
    assert s.omega_hat == 0.0 and s.F_x_hat == pytest.approx(2500.0, rel=0.01)
    assert s.f_sw_hat == 0.0
    omega, F_x = 0.0, 2300.0                            # released: the tyre spins it up
    for _ in range(40):
        omega += Ts * MODEL.R_m * F_x / MODEL.J_kgm2
        s = obs.wheel_step(s, omega, 0.0, g, MODEL)
        assert s.f_sw_hat == 0.0 and s.pending == 0.0
    assert s.F_x_hat == pytest.approx(F_x, rel=0.02)


@pytest.mark.parametrize("blind", [1, 2, 5])
def test_cycles_the_ecu_did_not_see_are_not_taken_for_a_wheel_speed_sensor_step(blind):
    # ``blind`` cycles predicted without a sample (a stall; meanwhile the plant's base brake
    # added 1500 N m the ECU did not see, and says so), with a force estimate 2 kN high: the innovations
    # that follow carry those cycles' error, which is motion, not a sensor step. A 3 rad/s
    # step on fresh data still is one.
    Ts = 0.002
    g = obs.wheel_design(Ts, MODEL, T_b_max_nm=3650.0)
    J, R = MODEL.J_kgm2, MODEL.R_m
    F_x, T_b, omega = 3000.0, 600.0, 40.0
    s = obs.WheelState(omega, F_x + 2000.0)
    for _ in range(blind):
        omega += Ts * (R * F_x - T_b - 1500.0) / J
        s = obs.wheel_step(s, None, T_b, g, MODEL)
    for _ in range(3):          # the plant reports its base brake: the torque was not ours
        omega += Ts * (R * F_x - T_b) / J
        s = obs.wheel_step(s, omega, T_b, g, MODEL, torque_known=False)
    assert s.f_sw_hat == 0.0
    fresh, omega = obs.WheelState(40.0, F_x), 40.0
    for _ in range(2):
        omega += Ts * (R * F_x - T_b) / J
        fresh = obs.wheel_step(fresh, omega + 3.0, T_b, g, MODEL)
    assert fresh.f_sw_hat == pytest.approx(3.0, abs=0.05)


def test_a_road_that_gains_grip_at_once_is_not_a_wheel_speed_sensor_step():
    # snow turning to dry asphalt under a heavy car: the tyre force jumps by 4.3 kN in one
    # cycle. The innovations grow sample by sample (a force the model missed), unlike a
    # sensor step's, which stay; a chain of suspicions once confirmed it as a 2.1 rad/s offset
    Ts = 0.002
    g = obs.wheel_design(Ts, MODEL, T_b_max_nm=3650.0)
    J, R = MODEL.J_kgm2, MODEL.R_m
    s, omega = obs.WheelState(50.0, 700.0), 50.0
    for k in range(60):
        F_x = 700.0 if k < 5 else 5000.0
        omega += Ts * R * F_x / J
        s = obs.wheel_step(s, omega, 0.0, g, MODEL)
        assert s.f_sw_hat == 0.0
    assert s.F_x_hat == pytest.approx(5000.0, rel=0.01)


def test_two_anchors_after_a_drift_give_the_mass_and_the_drift_rate():
    """Once the mass estimate has reached its bound (``drift``), an anchor compares the speed
    lost since the last one with the force integrated meanwhile (eq (3)) and the two sensor
    offsets: a 350 kg car that lost 2 m/s under 700 N s, a sensor whose offset went from 0 to
    -1.8 m/s in 2 s. Without a drift shown, the mass is left to its own estimator."""
    g = obs.vehicle_design(0.002, VehicleModel(), tau_theta_s=0.03)
    model = VehicleModel()
    s = obs.VehicleState(z=0.0, V_hat=18.0, f_sv_hat=-1.0, z_hat=0.0, theta_hat=1.0 / 240.0,
                         F_filt=0.0, holdoff=0, age=1000, I_F=700.0, anchored_at=0, drift=True,
                         V_anchor=20.0, f_anchor=0.0)
    a = obs.anchor(s, V_meas=18.0 - 1.8, V_true=18.0, g=g, model=model)
    assert 1.0 / a.theta_hat == pytest.approx(350.0, rel=1e-9)
    assert a.d_sv_hat == pytest.approx(-0.9, rel=1e-9)
    assert (a.V_hat, a.f_sv_hat, a.V_anchor, a.I_F) == (18.0, pytest.approx(-1.8), 18.0, 0.0)
    assert a.info >= g.info_max                              # held from now on
    plain = obs.anchor(replace(s, drift=False), V_meas=18.0 - 1.8, V_true=18.0, g=g, model=model)
    assert plain.theta_hat == s.theta_hat
    lost = obs.anchor(replace(s, V_anchor=math.nan), V_meas=18.0 - 1.8, V_true=18.0, g=g, model=model)
    assert lost.theta_hat == s.theta_hat                     # a lock re-based V_hat since: no mass
    clamped = obs.anchor(s, V_meas=0.0, V_true=18.0, g=g, model=model)
    assert (clamped.theta_hat, clamped.d_sv_hat) == (s.theta_hat, s.d_sv_hat)   # a reading of 0
