"""The control core: equivalent control (eq 17 corrected), SMC direction, distribution."""

import math

import numpy as np
import pytest

from abs_common.regen import available_regen_torque_nm
from ecu import core, observers
from ecu.distribution import distribute
from ecu.params import EcuParams, SmcParams, VehicleModel
from ecu.smc import smc_torque_nm
from plant_emulator.physics import PlantParams, mu, slip

P = PlantParams()


def hold_slip_with_equivalent_control(inertia_sign, seconds=0.5, lam0=0.2, dt=1e-4):
    """Exact model, torque applied directly: T_b = T_beq with the true F_x, m (eq 17)."""
    model = VehicleModel(m_min_kg=P.m_kg, m_max_kg=P.m_kg)   # exact mass
    V = 16.7
    omega = V * (1 - lam0) / P.R_m

    def f(V, omega):
        lam = slip(V, omega, P)
        F_x = mu(lam, V, P.tyre) * P.m_kg * P.g_mps2
        F_a = P.c_a * V * V
        T_b, _, _ = smc_torque_nm(omega, V, F_x, model, SmcParams(eps=0.0, k=0.0, v_floor_mps=0.0),
                                  inertia_sign=inertia_sign)
        return -(F_a + F_x) / P.m_kg, (F_x * P.R_m - T_b) / P.J_kgm2

    for _ in range(int(seconds / dt)):      # RK4
        a1, b1 = f(V, omega)
        a2, b2 = f(V + dt / 2 * a1, omega + dt / 2 * b1)
        a3, b3 = f(V + dt / 2 * a2, omega + dt / 2 * b2)
        a4, b4 = f(V + dt * a3, omega + dt * b3)
        V += dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        omega += dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
    return slip(V, omega, P)


def test_corrected_equivalent_control_holds_slip():
    # docs/paper-notes.md item 2: with the plus sign slip 0.2 stays 0.2000 over 0.5 s
    assert hold_slip_with_equivalent_control(+1.0) == pytest.approx(0.2, abs=1e-4)


def test_printed_equivalent_control_loses_slip():
    # the printed minus drives slip towards zero: this is why we depart from (17)
    assert hold_slip_with_equivalent_control(-1.0) < 0.15


def test_hitting_term_pushes_slip_towards_setpoint():
    model, p = VehicleModel(), SmcParams()
    V = 15.0
    low, _, _ = smc_torque_nm(V * 0.9 / model.R_m, V, 2800.0, model, p)    # slip 0.1 < 0.2
    high, _, _ = smc_torque_nm(V * 0.7 / model.R_m, V, 2800.0, model, p)   # slip 0.3 > 0.2
    at, S, lam = smc_torque_nm(V * 0.8 / model.R_m, V, 2800.0, model, p)
    assert low > at > high
    assert lam == pytest.approx(0.2) and abs(S) < 1e-12


@pytest.mark.parametrize("T_breq, T_mavail, expected", [
    (300.0, 647.0, (300.0, 0.0)),        # regen alone suffices
    (647.0, 647.0, (647.0, 0.0)),        # boundary: still regen alone
    (1000.0, 647.0, (647.0, 353.0)),     # motor full, hydraulic the rest
    (1000.0, 0.0, (0.0, 1000.0)),        # no regen (low speed / full battery)
    (-50.0, 647.0, (0.0, 0.0)),          # never a driving torque
    (9999.0, 647.0, (647.0, 3000.0)),    # capped at what the brakes can do
])
def test_distribution_fig2(T_breq, T_mavail, expected):
    assert distribute(T_breq, T_mavail, 3000.0) == pytest.approx(expected)


def test_core_step_is_pure_and_respects_limits():
    params = EcuParams()
    u = core.EcuInputs(omega_meas_radps=40.0, V_meas_mps=16.0, T_h_meas_nm=0.0,
                       T_m_meas_nm=0.0, soc=0.5)
    gains = observers.design(params.Ts_s, params.model, params.T_b_max_nm)
    s0 = core.initial_state(u, params)
    s1, out1 = core.step(s0, u, params, gains)
    s1b, out1b = core.step(s0, u, params, gains)
    assert out1 == out1b and s1 == s1b and s0.k == 0 and s1.k == 1
    assert 0 <= out1.T_mf_nm <= available_regen_torque_nm(40.0, 0.5, params.motor)
    assert out1.T_hf_nm >= 0 and out1.mode == core.MODE_SMC


def closed_loop(kind, k, faults=True, m_true=342.5):
    """The pure core against the plant's own pure tick (no bus), the Fig. 8 faults, the
    paper's fixed set-point; returns (ratio, mae)."""
    from abs_bench.closed_loop import drive
    from abs_bench.report import metrics
    from plant_emulator.faults import Fault
    params = EcuParams(controller=kind, smc=SmcParams(k=k), adaptive_setpoint=False)   # the paper's mode
    tr, _ = drive(m=m_true, params=params, quantise=False, duration_s=6.0, faults=(
        Fault("hydraulic_actuator", "bias", 0.3, None, -200.0),
        Fault("vehicle_speed_sensor", "bias", 0.4, None, 2.0)) if faults else ())
    return tr["ratio"], metrics.slip_mae(tr["t"], tr["V"], tr["lam"], 0.2)


def test_paper_gain_k20_reaches_too_slowly_for_the_distance_target():
    # README "Departures": with the paper's k = 20 the reaching phase costs > 2 % of distance
    ratio_20, _ = closed_loop("aftsmc", 20.0)
    ratio_60, mae_60 = closed_loop("aftsmc", 60.0)
    assert ratio_20 > 1.02 and ratio_60 < 1.02 and mae_60 < 0.01


def test_aftsmc_holds_slip_through_the_fig8_faults_where_smc_loses_it():
    _, mae_smc = closed_loop("smc", 60.0)
    ratio, mae = closed_loop("aftsmc", 60.0, m_true=300.0)   # and a mass at m_min
    assert mae_smc > 0.1 and mae < 0.01 and ratio < 1.02


def test_the_drivers_base_brake_is_not_learnt_as_an_actuator_fault():
    """While the plant reports base braking (its VehicleStatus PlantMode), the hydraulic unit
    follows the driver, not this ECU: a measured 500 N m against whatever the ECU requested is
    no evidence of a biased actuator. Seen in real time on ice: after an 8 ms stall of the
    ECU the plant took the brake, and the ECU learnt +1400 N m before it got it back."""
    params = EcuParams(controller="aftsmc")
    gains = observers.design(params.Ts_s, params.model, params.T_b_max_nm)

    def learnt(commanded: bool) -> float:
        u = core.EcuInputs(40.0, 16.0, 0.0, 0.0, 0.5)
        s = core.initial_state(u, params)
        for _ in range(20):
            s, out = core.step(s, core.EcuInputs(40.0, 16.0, 500.0, 0.0, 0.5, commanded=commanded),
                               params, gains)
        return out.f_ah_hat_nm

    assert abs(learnt(True)) > 100.0       # an ECU in command does learn such a mismatch
    assert learnt(False) == 0.0


def test_torques_are_evidence_of_a_bias_only_after_a_cycle_seen_to_run_on_this_ecus_command():
    """BrakeFeedback's CommandApplied says whether the cycle its torques close ran on a new
    command of the ECU; a cycle whose feedback never came (lost, or dropped after a stall)
    may have held an old command or the driver's brake."""
    from abs_common.freshness import join
    from ecu.frames import feedback_unknown
    ok, held = {"CommandApplied": 1}, {"CommandApplied": 0}
    assert not feedback_unknown(None, join(3, 10), ok, 1)          # a drive's first
    assert not feedback_unknown(join(3, 10), join(3, 11), ok, 1)   # the next cycle
    assert feedback_unknown(join(3, 10), join(3, 11), held, 1)     # a late command held
    assert feedback_unknown(join(3, 10), join(3, 12), ok, 1)       # one cycle unseen
    assert feedback_unknown(join(3, 10), join(4, 0), ok, 1)        # a new trip


@pytest.mark.parametrize("braked", [True, False])
def test_a_braked_wheel_reading_no_tyre_force_is_not_taken_for_a_free_rolling_one(braked):
    """A wheel sliding into lock on ice spends its brake torque decelerating the wheel: the
    tyre force read over each step is near zero, as on a free-rolling wheel. Re-anchoring
    V_hat on omega R there took the slip for a speed-sensor offset (a stop on ice from 27 m/s
    with an intermittent speed bias on the clock schedule: V_hat 6 m/s low, the wheel locked
    for 10 s, 1.11 x the limit). An unbraked wheel that reads no force is anchored: its omega R
    is the car's speed, and the sensor's reading 1 m/s above it is the sensor's offset."""
    params = EcuParams(controller="aftsmc")
    gains = observers.design(params.Ts_s, params.model, params.T_b_max_nm)
    R, J, Ts = params.model.R_m, params.model.J_kgm2, params.Ts_s
    V = 19.3
    omega, T_b = (0.8 * V / R, 150.0) if braked else ((V - 1.0) / R, 0.0)
    s = core.initial_state(core.EcuInputs(omega, V, 0.0, T_b, 0.5), params)
    for _ in range(40):
        omega -= T_b / J * Ts               # all of the brake torque decelerates the wheel
        s, out = core.step(s, core.EcuInputs(omega, V, 0.0, T_b, 0.5), params, gains)
    if braked:
        assert out.V_hat_mps == pytest.approx(V, abs=0.3)       # not omega R (about 12 m/s)
    else:
        assert out.V_hat_mps == pytest.approx(omega * R, abs=0.05)
        assert out.f_sv_hat_mps == pytest.approx(1.0, abs=0.05)


def _fit_as_arrays(s, p, C4V):
    """ecu.setpoint._fit as it was first written, on numpy arrays over the C2 grid: the
    reference the element-by-element form must give the bits of."""
    from ecu import setpoint
    if s.W < p.min_weight:
        return None
    mean = s.S_lam / s.W
    if s.S_lam2 / s.W - mean * mean < p.min_spread ** 2:
        return None
    aa, ab, ay = (np.asarray(row) for row in s.S)
    bb, by = s.S_bb, s.S_by
    det = aa * bb - ab * ab
    safe = np.where(np.abs(det) > 1e-12, det, np.inf)
    C1 = (bb * ay - ab * by) / safe
    C3 = (aa * by - ab * ay) / safe
    neg = C3 < 0.0
    C1 = np.where(neg, ay / np.maximum(aa, 1e-12), C1)
    C3 = np.where(neg, 0.0, C3)
    r = p.c3_max_ratio
    steep = C3 > r * C1
    C1 = np.where(steep, (ay + r * by) / np.maximum(aa + 2.0 * r * ab + r * r * bb, 1e-12), C1)
    C3 = np.where(steep, r * C1, C3)
    resid = s.Syy - 2.0 * (C1 * ay + C3 * by) + (C1 * C1 * aa + 2.0 * C1 * C3 * ab + C3 * C3 * bb)
    resid = np.where(C1 > 0.0, resid, np.inf)
    j = int(np.argmin(resid))
    if not math.isfinite(float(resid[j])):
        return None
    C = (float(C1[j]), p.C2_grid[j], float(C3[j]))
    tol = float(resid[j]) + p.flat_chi2 * max(float(resid[j]), 0.0) / max(s.W - 3.0, 1.0)
    near = np.flatnonzero(resid <= tol)
    if near.size < 2:
        return setpoint.peak_of(C[0], C[1], C[2], C4V), C
    grid = setpoint._LAM_GRID
    lam = grid[:, None]
    mu = (C1[near] * (1.0 - np.exp(np.multiply.outer(grid, -np.asarray(p.C2_grid)[near])))
          - C3[near] * lam) * np.exp(-C4V * lam)
    share = np.min(mu / np.maximum(mu.max(axis=0), 1e-12), axis=1)
    return float(grid[int(np.argmax(share))]), C


def test_the_set_points_curve_fit_gives_the_bits_of_its_array_form():
    """ecu.setpoint._fit runs element by element over the C2 grid (numpy's calls on 40-element
    arrays were a twentieth of a run); it must pick the same curve and the same set-point to
    the last bit, on roads from ice to dry, flat and peaked, across road changes, with noise."""
    from ecu import setpoint
    from ecu.params import EcuParams
    params = EcuParams(controller="aftsmc")
    p, C4, Ts = params.peak, params.model.C4_s_per_m, params.Ts_s
    rng = np.random.default_rng(7)
    fits = near_many = 0
    for road in range(12):
        s = setpoint.initial(p)
        C1, C2, C3 = rng.uniform(0.05, 1.3), rng.uniform(5.0, 120.0), rng.uniform(0.0, 0.5)
        V = rng.uniform(5.0, 33.0)
        noise = rng.uniform(0.0, 0.03)
        for k in range(1500):
            if k == 700:                                   # a new road halfway
                C1, C2, C3 = rng.uniform(0.05, 1.3), rng.uniform(5.0, 120.0), rng.uniform(0.0, 0.5)
            lam = 0.01 + 0.2 * (0.5 + 0.5 * math.sin(k * 0.013 * (1 + road % 3)))
            mu_obs = setpoint.curve(C1, C2, C3, C4 * V, lam) * (1.0 + noise * rng.standard_normal())
            refit = s.k % p.refit_every == 0
            s = setpoint.step(s, lam, mu_obs, V, True, p, C4, Ts)
            C4V = C4 * max(V, 0.0)                         # as the step had it
            V = max(V - 0.01, 2.0)
            if not refit:
                continue
            mine, theirs = setpoint._fit(s, p, C4V), _fit_as_arrays(s, p, C4V)
            assert mine == theirs, (road, k)
            if theirs is not None:
                fits += 1
                assert s.lam_fit == theirs[0]                # what the step itself used
                near_many += theirs[0] != setpoint.peak_of(*theirs[1], C4V)   # many near curves
    assert fits > 1000 and near_many > 50          # both branches: one curve, and many near


def test_the_set_points_batched_sums_are_the_step_by_step_forgetting_sums():
    """ecu.setpoint._absorb takes a fit's pending samples at once: it must give the sums that
    forgetting each sample as it came would (S <- beta S + [a a, a b, a y], b = -lam), to
    rounding, and the array form it replaced (numpy's exp and dot products) to rounding."""
    from ecu import setpoint
    rng = np.random.default_rng(7)
    grid = setpoint.C2_GRID
    beta = math.exp(-0.002 / 0.3)
    for trial in range(200):
        S = tuple(tuple(rng.uniform(0.0, 5.0, len(grid))) for _ in range(3))
        S_bb, S_by = rng.uniform(0.0, 1.0), rng.uniform(-1.0, 0.0)
        samples = tuple((float(rng.uniform(0.003, 0.3)), float(rng.uniform(0.0, 1.3)))
                        for _ in range(int(rng.integers(1, 9))))
        batch = setpoint._absorb(S, S_bb, S_by, samples, beta, grid)
        one = (S, S_bb, S_by)
        for sample in samples:
            one = setpoint._absorb(*one, (sample,), beta, grid)
        lam = np.array([x for x, _ in samples])
        y = np.array([v for _, v in samples])
        w = beta ** np.arange(len(samples) - 1, -1, -1, dtype=float)
        a = 1.0 - np.exp(np.multiply.outer(lam, -np.asarray(grid)))
        arrays = (beta ** len(samples) * np.asarray(S) + np.stack(((w[:, None] * a * a).sum(axis=0),
                                                                   (-w * lam) @ a, (w * y) @ a)),
                  beta ** len(samples) * S_bb + float((-w * lam) @ -lam),
                  beta ** len(samples) * S_by + float((-w * lam) @ y))
        for other in (one, arrays):
            assert np.allclose(np.asarray(batch[0]), np.asarray(other[0]), rtol=1e-12, atol=0.0), trial
            assert batch[1] == pytest.approx(other[1], rel=1e-12) and batch[2] == pytest.approx(other[2], rel=1e-12)
