"""The safety-critical receive rules as pure functions, each boundary pinned: plausibility of
a speed's change (ecu/plausibility.py) and the degradation modes (ecu/degrade.py). Held to
full line coverage and a mutation score (tools/mutation.sh): a changed comparison or a dropped
check must turn one of these red."""

import pytest

from ecu import degrade, plausibility
from ecu.degrade import BRIDGE, FAILSAFE, NORMAL, DegradeParams, DegradeState, Health, StuckState
from ecu.params import VehicleModel

TS = 0.002
P = plausibility.PlausibilityParams(wheel_accel_max_radps2=2000.0, vehicle_accel_max_mps2=10.0,
                                    omega_quantum_radps=0.002, speed_quantum_mps=0.001, margin=1.25)


def test_bounds_come_from_the_model_and_the_dbc():
    m = VehicleModel()
    p = plausibility.params_from(m, 3860.0, 0.002, 0.001)
    tyre = m.mu_peak_max * 2.0 * m.m_max_kg * m.g_mps2 * m.R_m
    assert p.wheel_accel_max_radps2 == pytest.approx((3860.0 + tyre) / m.J_kgm2)
    assert p.vehicle_accel_max_mps2 == pytest.approx(m.mu_peak_max * m.g_mps2)
    assert (p.omega_quantum_radps, p.speed_quantum_mps, p.margin) == (0.002, 0.001, 1.25)
    assert plausibility.params_from(m, 3860.0, 0.002, 0.001, mass_factor=1.0).wheel_accel_max_radps2 \
        == pytest.approx((3860.0 + tyre / 2) / m.J_kgm2)


def test_the_wheel_bound_is_exact_at_its_edge():
    edge = 2000.0 * TS * 1.25 + 2 * 0.002            # 5.004 rad/s in one cycle
    prev = plausibility.Sample(40.0, 10)
    assert plausibility.check(prev, "WheelSpeed", 40.0 - edge + 1e-9, 11, TS, P)[1]
    assert not plausibility.check(prev, "WheelSpeed", 40.0 - edge - 1e-6, 11, TS, P)[1]
    assert plausibility.check(prev, "WheelSpeed", 40.0 + edge - 1e-9, 11, TS, P)[1]
    assert not plausibility.check(prev, "WheelSpeed", 40.0 + edge + 1e-6, 11, TS, P)[1]


def test_the_vehicle_bound_is_exact_at_its_edge_and_grows_with_the_frames_between():
    edge = 10.0 * TS * 1.25 + 2 * 0.001              # 0.027 m/s in one cycle
    prev = plausibility.Sample(20.0, 100)
    assert plausibility.check(prev, "VehicleSpeed", 20.0 - edge + 1e-9, 101, TS, P)[1]
    assert not plausibility.check(prev, "VehicleSpeed", 20.0 - edge - 1e-6, 101, TS, P)[1]
    assert not plausibility.check(prev, "VehicleSpeed", 20.0 + 3.0, 101, TS, P)[1]   # a +3 m/s step
    three = 10.0 * 3 * TS * 1.25 + 2 * 0.001         # three cycles later: three times the change
    assert plausibility.check(prev, "VehicleSpeed", 20.0 - three + 1e-9, 103, TS, P)[1]
    assert not plausibility.check(prev, "VehicleSpeed", 20.0 - three - 1e-6, 103, TS, P)[1]


def test_the_bound_itself_is_plausible():
    bound = P.wheel_accel_max_radps2 * TS * P.margin + 2.0 * P.omega_quantum_radps
    assert plausibility.check(plausibility.Sample(0.0, 0), "WheelSpeed", bound, 1, TS, P)[1]


def test_the_wheel_and_vehicle_use_their_own_bounds():
    prev = plausibility.Sample(20.0, 0)
    assert plausibility.check(prev, "WheelSpeed", 21.0, 1, TS, P)[1]        # fine for a wheel
    assert not plausibility.check(prev, "VehicleSpeed", 21.0, 1, TS, P)[1]  # not for the car


def test_the_first_sample_and_a_non_increasing_freshness_pass_and_the_reference_moves():
    sample, ok = plausibility.check(None, "WheelSpeed", 99.0, 5, TS, P)
    assert ok and sample == plausibility.Sample(99.0, 5)
    assert plausibility.check(sample, "WheelSpeed", 0.0, 5, TS, P)[1]
    sample, ok = plausibility.check(sample, "WheelSpeed", 0.0, 6, TS, P)
    assert not ok and sample == plausibility.Sample(0.0, 6)          # a jump is one rejection
    assert plausibility.check(sample, "WheelSpeed", 0.0, 7, TS, P)[1]


D = DegradeParams()


@pytest.mark.parametrize("health, bound", [
    (Health(False, True, True), D.wheel_speed_bridge_s),
    (Health(True, False, True), D.vehicle_speed_bridge_s),
    (Health(True, True, False), D.brake_feedback_bridge_s),
    (Health(False, False, False), D.wheel_speed_bridge_s),
    (Health(True, False, False), D.brake_feedback_bridge_s),
])
def test_the_bridge_lasts_the_bound_of_the_missing_signal_then_fails_safe(health, bound):
    assert degrade.bound_s(health, D) == bound
    s = DegradeState()
    steps = round(bound / TS)
    for n in range(steps):
        s = degrade.step(s, health, TS, D)
        assert s.mode == BRIDGE, n
        assert s.bridge_s == pytest.approx((n + 1) * TS)
    assert degrade.step(s, health, TS, D).mode == FAILSAFE


def test_the_bound_is_the_shortest_of_the_missing_signals_whatever_the_parameters():
    p = DegradeParams(wheel_speed_bridge_s=0.5, vehicle_speed_bridge_s=0.001, brake_feedback_bridge_s=0.3)
    assert degrade.bound_s(Health(True, True, False), p) == 0.3
    assert degrade.bound_s(Health(False, True, True), p) == 0.5
    assert degrade.bound_s(Health(True, False, True), p) == 0.001


def test_the_bridge_ends_as_soon_as_everything_is_usable():
    s = degrade.step(DegradeState(), Health(True, False, True), TS, D)
    assert s.mode == BRIDGE
    assert degrade.step(s, Health(), TS, D) == DegradeState(NORMAL)
    assert Health().all_ok and not Health(True, True, False).all_ok and not Health(False).all_ok \
        and not Health(True, False).all_ok


def test_failsafe_needs_recover_s_all_good_in_a_row():
    s = DegradeState(FAILSAFE)
    steps = round(D.recover_s / TS)
    for n in range(steps - 1):
        s = degrade.step(s, Health(), TS, D)
        assert s.mode == FAILSAFE and s.good_s == pytest.approx((n + 1) * TS)
    bad = degrade.step(s, Health(True, True, False), TS, D)
    assert bad == DegradeState(FAILSAFE)                              # one bad step: start over
    assert degrade.step(s, Health(), TS, D) == DegradeState(NORMAL)


def test_a_frozen_speed_is_stuck_only_while_the_car_moved():
    s = StuckState()
    for n in range(D.stuck_frames):
        s = degrade.stuck_step(s, 12.0, 15.0 - 0.01 * n, D)
        assert not s.stuck, n
    s = degrade.stuck_step(s, 12.0, 15.0 - 0.01 * D.stuck_frames, D)
    assert s.repeats == D.stuck_frames and s.stuck                   # 10 repeats, car slowed 0.1
    assert not degrade.stuck_step(s, 12.5, 14.8, D).stuck             # a new value: not stuck
    coasting = StuckState()
    for _ in range(30):
        coasting = degrade.stuck_step(coasting, 12.0, 15.0, D)        # the car's speed unchanged
    assert not coasting.stuck and coasting.repeats == 29
    locked = StuckState()
    for n in range(30):
        locked = degrade.stuck_step(locked, 0.0, 15.0 - 0.1 * n, D)   # 0 rad/s is a locked wheel
    assert not locked.stuck and locked.repeats == 0
    slow = StuckState()
    for n in range(30):
        slow = degrade.stuck_step(slow, 0.5, 0.9 - 0.01 * n, D)       # below stuck_min_speed
    assert not slow.stuck
    small = StuckState()
    for n in range(D.stuck_frames + 1):
        small = degrade.stuck_step(small, 0.5, 15.0 - 0.01 * n, D)    # a slow wheel's reading frozen
    assert small.stuck


def test_stuck_thresholds_are_inclusive_where_documented():
    p = DegradeParams(stuck_frames=2, stuck_min_speed_mps=2.0, stuck_min_change_mps=0.25)
    s = degrade.stuck_step(StuckState(), 5.0, 10.0, p)
    s = degrade.stuck_step(s, 5.0, 9.875, p)
    s = degrade.stuck_step(s, 5.0, 9.75, p)                          # changed by exactly 0.25
    assert s.stuck
    s = degrade.stuck_step(StuckState(), 5.0, 2.5, p)
    s = degrade.stuck_step(s, 5.0, 2.25, p)
    s = degrade.stuck_step(s, 5.0, 2.0, p)                           # at exactly the minimum speed
    assert not s.stuck


def test_stuck_needs_the_change_of_speed_at_its_threshold():
    s = StuckState()
    for n in range(D.stuck_frames + 1):
        s = degrade.stuck_step(s, 12.0, 15.0 - (0.05 - 1e-9) * n / D.stuck_frames, D)
    assert not s.stuck
    s = StuckState()
    for n in range(D.stuck_frames + 1):
        s = degrade.stuck_step(s, 12.0, 15.0 - 0.05 * n / D.stuck_frames, D)
    assert s.stuck and s.speed_at_freeze == 15.0
    s = StuckState()
    for n in range(D.stuck_frames + 1):
        s = degrade.stuck_step(s, 12.0, 1.0 + 0.1 * n, D)             # at stuck_min_speed: moving up
    assert s.stuck == (1.0 + 0.1 * D.stuck_frames > D.stuck_min_speed_mps)
