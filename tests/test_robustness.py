"""The car always stops: each mechanism beyond the paper, shown on the pure ECU core against the
plant's own pure tick (the same frames' quantisation), and the bus-side ones over the bus.

Tolerances are stated in each test; the campaign (`abs-sim campaign robustness`) measures the
whole class."""

import json

import numpy as np
import pytest

from abs_bench.closed_loop import drive, onset_lag_ms
from abs_bench.report import metrics
from ecu import core, degrade, setpoint
from plant_emulator import physics
from plant_emulator.config import RoadSegment
from plant_emulator.faults import Fault

def window(tr, t0, t1):
    return (tr["t"] >= t0) & (tr["t"] < t1) & (tr["V"] > 2.0)


@pytest.mark.parametrize("road, tol", [("paper-dry", 0.03), ("dry-asphalt", 0.04),
                                       ("wet-asphalt", 0.03), ("wet-cobblestone", 0.03),
                                       ("snow", 0.015), ("ice", 0.02)])
def test_the_set_point_finds_the_peak_of_every_road(road, tol):
    tr, final = drive(road, V0=16.7 if road != "ice" else 8.0)
    assert final.probes == 0                      # no drift: the brake is never let off to probe
    mask = window(tr, 0.3, 60.0)
    err = np.mean(np.abs(tr["lam_ref"][mask] - tr["lam_star"][mask]))
    assert err < tol, f"mean |lam_ref - lam*| {err:.4f}"
    assert tr["ratio"] is not None and tr["ratio"] < 1.025


@pytest.mark.parametrize("m", [260.0, 440.0])
def test_the_set_point_does_not_depend_on_the_cars_mass(m):
    """Wet asphalt from 10 m/s, a 260 kg and a 440 kg car on an ECU whose nominal mass (18) is
    350 kg. A mass error scales the friction samples and leaves the curve's peak where it
    is, so the road's samples are the tyre force over the nominal weight. Over the learnt
    mass, which settles in the 30 ms of the brake's onset, the first samples were bent up and
    the first fit put the light car's peak high: 0.048 off the true peak, 1.034 x the limit."""
    tr, _ = drive("wet-asphalt", V0=10.0, m=m)
    mask = window(tr, 0.3, 60.0)
    err = np.mean(np.abs(tr["lam_ref"][mask] - tr["lam_star"][mask]))
    assert err < 0.012, f"mean |lam_ref - lam*| {err:.4f}"
    assert tr["ratio"] is not None and tr["ratio"] < 1.02


def test_a_road_that_changes_is_followed_within_half_a_second():
    tr, _ = drive("dry-asphalt", V0=25.0, changes=[RoadSegment(physics.ROAD_PRESETS["snow"], at_m=8.0)])
    change_t = tr["t"][np.argmax(tr["x"] >= 8.0)]
    late = window(tr, change_t + 0.5, change_t + 3.0)
    assert np.mean(np.abs(tr["lam_ref"][late] - tr["lam_star"][late])) < 0.02
    assert tr["ratio"] is not None and tr["ratio"] < 1.05


@pytest.mark.parametrize("V0, m, at_m", [(8.0, 436.0, 2.58), (13.0, 300.0, 6.0)])
def test_a_road_that_gains_grip_is_climbed_at_once(V0, m, at_m):
    """Snow to dry asphalt mid-stop: the set-point (held at the snow's peak, 0.05) climbs the
    steep side of the new curve to its peak (0.15) within 0.25 s; it took 0.6 s when the old
    fit went on steering it while the new road's samples came in (1.19 x and 1.25 x the limit)."""
    tr, _ = drive("snow", V0=V0, m=m, changes=[RoadSegment(physics.ROAD_PRESETS["dry-asphalt"], at_m=at_m)])
    change_t = tr["t"][np.argmax(tr["x"] >= at_m)]
    late = window(tr, change_t + 0.25, change_t + 0.5)
    assert np.all(tr["lam_ref"][late] > 0.7 * tr["lam_star"][late])
    assert tr["ratio"] is not None and tr["ratio"] < 1.09


def test_an_intermittent_wheel_speed_fault_does_not_steer_the_set_point():
    """A +3.6 rad/s wheel-speed offset that comes and goes (on 136 ms, off 232 ms): each edge is
    a sensor step the wheel observer confirms one sample late, and the friction samples that
    span it read several g. Taken, they made the set-point restart its search at every edge
    (1.10 x; 1.03 x now)."""
    tr, _ = drive("dry-asphalt", V0=22.5, m=425.0,
                  changes=[RoadSegment(physics.ROAD_PRESETS["wet-cobblestone"], at_m=5.17)],
                  faults=[Fault("wheel_speed_sensor", "bias", 0.96, None, 3.58, on_s=0.136, off_s=0.232)])
    assert tr["ratio"] is not None and tr["ratio"] < 1.05


def test_a_fixed_set_point_is_the_papers_mode():
    tr, _ = drive("wet-asphalt", setpoint=0.2)
    assert np.all(tr["lam_ref"] == 0.2)
    adaptive, _ = drive("wet-asphalt")
    assert adaptive["ratio"] < tr["ratio"] - 0.02      # the peak is worth > 2 % on wet


@pytest.mark.parametrize("start_s", [0.0, 0.05])
def test_a_speed_sensor_bias_at_or_just_after_onset_is_estimated(start_s):
    tr, _ = drive(faults=[Fault("vehicle_speed_sensor", "bias", start_s, None, 3.0)])
    later = tr["t"] > 0.3
    assert np.all(np.abs(tr["f_sv"][later] - 3.0) < 0.05)
    assert tr["ratio"] is not None and tr["ratio"] < 1.02


def test_an_intermittent_speed_sensor_bias_is_followed_at_each_switch():
    """+0.5 m/s switching on for 37 ms and off for 50 ms from 0.016 s, with a -171 N m hydraulic
    bias, a 270 kg car on dry asphalt from 12 m/s (the worst case of a random sample: 1.47 x
    once, 1.19 x while only the innovation followed the switches, half a period late, so that
    V_hat read the bias as speed and the ECU released the brake). A one-cycle change no car
    can make goes to f_sv_hat at that cycle: the estimate is within 0.1 m/s of the bias at
    every sample but the switching ones, and the stop is the hydraulic fault's alone."""
    bias = Fault("vehicle_speed_sensor", "bias", 0.016, None, 0.5, on_s=0.037, off_s=0.05)
    hyd = Fault("hydraulic_actuator", "bias", 0.0, None, -171.0)
    tr, _ = drive("dry-asphalt", V0=12.0, m=270.0, faults=[bias, hyd])
    alone, _ = drive("dry-asphalt", V0=12.0, m=270.0, faults=[hyd])
    truth = np.array([bias.offset(t) for t in tr["t"]])
    settled = np.r_[False, truth[1:] == truth[:-1]] & np.r_[False, False, truth[2:] == truth[:-2]]
    assert np.max(np.abs(tr["f_sv"] - truth)[settled]) < 0.1
    assert tr["ratio"] is not None and tr["ratio"] < alone["ratio"] + 0.005


def test_a_wheel_speed_sensor_step_does_not_stop_the_stop():
    tr, es = drive(faults=[Fault("wheel_speed_sensor", "bias", 0.2, None, -3.0)])
    assert es.observers.wheel.f_sw_hat == pytest.approx(-3.0, abs=0.05)
    assert tr["ratio"] is not None and tr["ratio"] < 1.03


def test_a_motor_bias_is_compensated_like_the_hydraulic_one():
    tr, _ = drive(faults=[Fault("motor_actuator", "bias", 0.3, None, -100.0)])
    est = tr["f_am"][(tr["t"] >= 0.4) & (tr["V"] > 5.0)]           # while the motor regenerates
    assert np.all(np.abs(est + 100.0) < 10.0)                      # found within 0.1 s
    mask = window(tr, 0.3, 60.0)              # slip back on the ECU's own set-point
    rec = metrics.recovery_time(tr["t"][mask], tr["V"][mask], tr["lam"][mask], tr["lam_ref"][mask], 0.3)
    assert rec is not None and rec <= 0.1


def test_a_slow_speed_sensor_drift_goes_to_the_fault_estimate_not_the_speed():
    tr, _ = drive(faults=[Fault("vehicle_speed_sensor", "drift", 0.3, None, 1.0)])
    assert tr["ratio"] is not None and tr["ratio"] < 1.03
    end = tr["t"] > 1.0
    assert np.all(np.abs(tr["f_sv"][end] - (tr["t"][end] - 0.3)) < 0.25)


def test_ice_from_8_mps_stops_without_creeping():
    tr, _ = drive("ice", V0=8.0, m=290.0)
    assert tr["ratio"] is not None and tr["ratio"] < 1.02
    assert tr["t"][-1] < 20.0             # reached standstill (0.3 m/s) well inside the 40 s


def test_a_drift_the_mass_took_in_is_followed_from_the_free_rolling_anchors():
    """+1 m/s per s from 0.3 s on a 290 kg car on snow from 8 m/s: the mass is still being
    learnt when the drift starts, takes it in, and f_sv_hat lags the drift (the robustness
    grid's worst point, 1.12 x here). What each free-rolling anchor corrects, over the time
    since the last one, is a drift rate f_sv_hat then follows (VehicleState.d_sv_hat), and the
    mass estimator reads the deceleration less it."""
    tr, final = drive("snow", V0=8.0, m=290.0, faults=[Fault("vehicle_speed_sensor", "drift", 0.3, None, 1.0)])
    assert final.observers.vehicle.d_sv_hat > 0.5
    assert tr["ratio"] is not None and tr["ratio"] < 1.10


def test_a_drift_on_a_wheel_that_never_rolls_free_is_measured_by_reference_speed_probes():
    """-0.9 m/s per s on ice from 12 m/s, a 350 kg car: the sensor's deceleration reads as a
    240 kg car (the mass estimate at its bound), and the wheel, held near the peak slip, never
    rolls free for an anchor. Reference-speed probes (the brake released until the wheel rolls
    free, ecu.core._probe) give two anchors: the mass from the speed lost between them, the
    drift from the two offsets: 1.007 x the limit; without them 1.048, the mass held at 240 kg."""
    tr, final = drive("ice", V0=12.0, m=350.0, faults=[Fault("vehicle_speed_sensor", "drift", 0.3, None, -0.9)])
    v = final.observers.vehicle
    assert 1 <= final.probes <= 5
    assert 1.0 / v.theta_hat == pytest.approx(350.0, rel=0.03)
    assert v.d_sv_hat == pytest.approx(-0.9, abs=0.05)
    assert tr["ratio"] is not None and tr["ratio"] < 1.03


def test_no_probe_is_tried_on_a_brake_that_cannot_release():
    """The same drift on snow with the hydraulic unit braking 150 N m above every request: a
    zero request still brakes the wheel, it cannot roll free, and a probe would only cost the
    stop its modulation. The hydraulic observer knows the bias (f_ah_hat), so none starts."""
    _, final = drive("snow", V0=8.0, m=350.0, faults=[Fault("vehicle_speed_sensor", "drift", 0.3, None, -0.9),
                                                      Fault("hydraulic_actuator", "bias", 0.0, None, 150.0)])
    assert final.observers.vehicle.drift and final.observers.hydraulic.f_ah_hat > 100.0
    assert final.probes == 0


def test_failsafe_with_one_good_speed_signal_does_not_lock_the_wheel():
    tr, _ = drive(lose_wheel_from_s=0.5)
    assert tr["mode"][-1] == core.MODE_FAILSAFE
    braking = (tr["t"] > 0.6) & (tr["V"] > 2.0)
    assert np.max(tr["lam"][braking]) < 0.5                          # never locked
    assert tr["ratio"] is not None and tr["ratio"] < 1.3


def test_a_coasting_wheel_is_not_stuck_a_frozen_reading_while_slowing_is():
    p = degrade.DegradeParams()
    coast = degrade.StuckState()
    for n in range(50):                               # same quantised value, speed steady
        coast = degrade.stuck_step(coast, 40.0, 13.2 - 1e-4 * n, p)
    assert not coast.stuck
    frozen = degrade.StuckState()
    for n in range(50):                               # same value while the car slows
        frozen = degrade.stuck_step(frozen, 40.0, 13.2 - 0.02 * n, p)
    assert frozen.stuck


def test_brake_onset_loses_little():
    """Equivalent lag of the first 0.15 s: integral of (1 - a / a*) dt, a* the peak
    deceleration. The paper's SMC alone loses 11 ms; the actuator lead (pre-fill) 8-9 ms."""
    tr, _ = drive()
    assert onset_lag_ms(tr) < 9.5


def test_the_peak_search_finds_a_curve_it_is_shown():
    """The estimator alone, fed samples of a known road across slip: its peak within 10 %."""
    pp = setpoint.PeakParams()
    for road in ("paper-dry", "wet-asphalt", "snow", "ice"):
        t = physics.ROAD_PRESETS[road]
        s = setpoint.initial(pp)
        lam_true = float(metrics.peak_mu(np.array([10.0]), t)[1][0])
        for k in range(300):
            lam = 0.01 + 0.29 * (k % 60) / 59
            s = setpoint.step(s, lam, physics.mu(lam, 10.0, t), 10.0, True, pp, 0.03, 0.002)
        assert s.lam_fit == pytest.approx(lam_true, rel=0.1), road


def test_on_a_flat_road_the_peak_search_takes_the_slip_every_fitting_curve_allows():
    """Ice after the onset: the samples (0.2 down to 0.03, with force noise) lie where ice's
    curve is flat, and every C2 from about 30 up fits them within the noise, with peaks from
    0.01 to 0.13. Taking the best fit's peak picked one of those by the noise (0.012 on some
    seeds, on the steep side; the two schedules of one wide point settled at 0.025 and 0.087);
    the slip whose worst share of peak over all fitting curves is largest gives at least
    0.985 of the true peak's force on every seed."""
    pp = setpoint.PeakParams()
    t, V = physics.ROAD_PRESETS["ice"], 12.0
    lam_true = float(metrics.peak_mu(np.array([V]), t)[1][0])
    for seed in range(8):
        rng = np.random.default_rng(seed)
        s = setpoint.initial(pp)
        for k in range(100):
            lam = 0.2 - 0.17 * k / 99
            s = setpoint.step(s, lam, physics.mu(lam, V, t) + rng.normal(0.0, 0.002), V, True, pp,
                              0.03, 0.002)
        assert physics.mu(s.lam_fit, V, t) / physics.mu(lam_true, V, t) >= 0.985, seed


def _feed(s, pp, road, slips, V=8.0):
    t = physics.ROAD_PRESETS[road]
    bases = []
    for lam in slips:
        s = setpoint.step(s, lam, physics.mu(lam, V, t), V, True, pp, 0.03, 0.002)
        bases.append(s.lam_base)
    return s, bases


def _swept(lo, hi, n, period=60):
    return [lo + (hi - lo) * (k % period) / (period - 1) for k in range(n)]


@pytest.mark.parametrize("grips", [True, False])
def test_a_road_that_grips_far_more_starts_its_search_near_its_peak(grips):
    """Snow, then dry asphalt at the slip the snow's peak was held at (the same torque now
    slips far less): once the change is seen (20 ms of misses) the set-point's base is at
    least lam_grip at once, not a climb from 0.03. With the jump off it is still below 0.07
    30 ms after the change; a change to a road that grips less (snow to ice) never jumps."""
    pp = setpoint.PeakParams() if grips else setpoint.PeakParams(grip_ratio=float("inf"))
    s, _ = _feed(setpoint.initial(pp), pp, "snow", _swept(0.01, 0.2, 300))
    s, _ = _feed(s, pp, "snow", [0.05 * (1 + 0.03 * np.sin(k)) for k in range(150)])
    assert s.lam_base < 0.07
    _, bases_ice = _feed(s, pp, "ice", [0.05] * 15)
    assert max(bases_ice) < 0.07
    s, bases = _feed(s, pp, "dry-asphalt", [0.02] * 15)
    if grips:
        assert max(bases) >= pp.lam_grip
    else:
        assert max(bases) < 0.07


@pytest.mark.process
def test_an_outage_mid_stop_does_not_wipe_the_estimates(abs_sim):
    """Every sensor frame lost for 40 ms mid-stop (in lockstep with bus faults that is a
    second of wall time, which used to start a new drive): the ECU resumes with what it
    learnt, the hydraulic fault estimate stays, the car stops."""
    rules = [{"frame": f, "action": "drop", "start_s": 0.6, "end_s": 0.64}
             for f in ("WheelSpeed", "VehicleSpeed", "BrakeFeedback")]
    result = abs_sim.run("paper-fig8", "aftsmc", bus_faults=rules)
    assert result["status"] == "completed" and result["stopped"], result["reason"]
    assert result["estimates_at_window_end"]["f_ah_hat_nm"] == pytest.approx(-200.0, rel=0.1)
    assert result["distance_ratio"] < 1.05
    stats = json.loads((abs_sim.folder / f"run-{abs_sim.runs}" / "ecu_stats.json").read_text())
    assert stats["drives"] == 1


def test_a_brake_stuck_above_the_tyres_torque_reaches_the_locked_wheel_bound():
    """+400 N m of hydraulic bias on snow, where the tyre carries about 207 N m at its peak: no
    request can take braking below 400 N m and the motor only regenerates, so the wheel locks
    and the best any controller can do is the locked wheel's slide. The ECU finds the bias,
    asks for nothing, and the car stops (1.82 x the limit; sliding from the onset: 1.90 x)."""
    tr, _ = drive("snow", faults=[Fault("hydraulic_actuator", "bias", 0.3, None, 400.0)], duration_s=60.0)
    assert tr["f_ah"][-1] == pytest.approx(400.0, rel=0.1)
    assert tr["ratio"] is not None and tr["ratio"] < 1.9


def test_the_limits_peak_search_gives_the_bits_of_the_plain_golden_section():
    """metrics.peak_mu evaluates both inner points in one pass; every road's mu*(V) and slip
    are those of the two-pass golden section, bit for bit (runs.csv's distance ratios divide
    by the limit, and a campaign's numbers must not move with its speed)."""
    def plain(V, t):
        def f(lam):
            return (t.C1 * (1 - np.exp(-t.C2 * lam)) - t.C3 * lam) * np.exp(-t.C4 * lam * V)
        a, b = np.zeros_like(V), np.ones_like(V)
        r = (np.sqrt(5) - 1) / 2
        for _ in range(80):
            c, d = b - r * (b - a), a + r * (b - a)
            left = f(c) > f(d)
            b, a = np.where(left, d, b), np.where(left, a, c)
        lam = 0.5 * (a + b)
        return f(lam), lam
    rng = np.random.default_rng(7)
    for road, t in physics.ROAD_PRESETS.items():
        V = np.concatenate((rng.uniform(0.0, 45.0, 301), [0.5, 8.0, 33.0]))
        for got, want in zip(metrics.peak_mu(V, t), plain(V, t)):
            assert np.array_equal(got, want), road


def test_a_campaign_over_masses_shares_the_tyres_curve_and_keeps_each_cars_limit():
    """The limit's mu*(V) depends on the speed and the road, not on the car: a second mass at
    the same speed reuses it, and each car's limit is the one computed afresh."""
    from dataclasses import replace
    light, heavy = (replace(physics.PlantParams(), m_kg=m, tyre=physics.ROAD_PRESETS["snow"])
                    for m in (290.0, 410.0))
    V0 = 17.123
    metrics._mu_star.cache_clear()
    metrics.limit_distance_m.cache_clear()
    first = metrics.limit_distance_m(V0, light)
    second = metrics.limit_distance_m(V0, heavy)
    assert metrics._mu_star.cache_info().hits == 1 and metrics._mu_star.cache_info().misses == 1
    assert second > first          # the drag's share of the deceleration falls with the mass
    metrics._mu_star.cache_clear()
    metrics.limit_distance_m.cache_clear()
    assert metrics.limit_distance_m(V0, heavy) == second
    assert metrics.limit_distance_m(V0, light) == first
