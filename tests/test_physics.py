"""The plant: signs, limits, energy, a closed-form case, integrator convergence."""

import math
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from abs_bench import inprocess, scenario as scenario_mod
from abs_common.regen import MotorParams, available_regen_torque_nm, k_omega_m
from plant_emulator import physics
from plant_emulator.physics import PlantParams, PlantState, TyreParams, mu, slip

P = PlantParams()
TS = 0.002


def run(state, T_mf, T_hf, p=P, seconds=1.0, dt=TS, **faults):
    for _ in range(int(round(seconds / dt))):
        state = physics.step(state, T_mf, T_hf, p, dt, **faults)
    return state


def test_braking_slows_the_car_and_the_tyre_force_opposes_motion():
    s = run(PlantState.rolling(16.7, P), 200.0, 500.0, seconds=0.5)
    assert s.V_mps < 16.7 and s.x_m > 0
    lam = slip(s.V_mps, s.omega_radps, P)
    assert 0 < lam < 1 and mu(lam, s.V_mps, P.tyre) > 0


def test_friction_law_matches_paper_peak():
    # docs/paper-notes.md: peak near lambda = 0.205, mu = 0.89 before the speed term
    best = max((mu(l / 1000, 0.0, P.tyre), l / 1000) for l in range(1, 1000))
    assert best[0] == pytest.approx(0.891, abs=0.002)
    assert best[1] == pytest.approx(0.205, abs=0.002)
    assert mu(-0.1, 10.0, P.tyre) == -mu(0.1, 10.0, P.tyre)


def test_brakes_never_drive_the_wheel():
    # a huge brake torque locks the wheel; it never turns backwards, and stays locked
    s = run(PlantState.rolling(16.7, P), 0.0, 3000.0, seconds=1.0)
    assert s.omega_radps == 0.0
    assert slip(s.V_mps, s.omega_radps, P) == 1.0
    # a negative (pushing) hydraulic request or fault does nothing: the torque stays >= 0
    s2 = run(PlantState.rolling(16.7, P), 0.0, -500.0, seconds=0.2)
    assert s2.T_h_nm == 0.0 and s2.T_m_nm == 0.0
    s3 = run(PlantState.rolling(16.7, P), 0.0, 100.0, seconds=0.2, f_ah_nm=-300.0)
    assert s3.T_h_nm == 0.0


def test_motor_torque_within_available_regen():
    s = run(PlantState.rolling(16.7, P), 5000.0, 0.0, seconds=0.05)
    limit = available_regen_torque_nm(s.omega_radps, P.soc, P.motor)
    assert 0 < s.T_m_nm <= limit + 1e-9
    full = run(PlantState.rolling(16.7, replace(P, soc=0.95)), 5000.0, 0.0,
               p=replace(P, soc=0.95), seconds=0.05)
    assert full.T_m_nm == 0.0   # eq (9): no regeneration into a full battery


def test_eq10_regenerates_at_the_papers_initial_speed():
    # docs/paper-notes.md item 1: with the printed 0, regen would be off at omega_m = 207 rad/s
    assert k_omega_m(4.1 * 50.6, MotorParams()) == 1.0
    assert k_omega_m(75.0, MotorParams()) == 0.5
    assert k_omega_m(40.0, MotorParams()) == 0.0


def test_energy_is_conserved():
    s0 = PlantState.rolling(16.7, P)
    s = s0
    for k in range(600):
        s = physics.step(s, 300.0 if k % 50 < 30 else 0.0, 400.0 + 2 * k, P, TS)
    before = physics.kinetic_energy_j(s0, P)
    after = physics.kinetic_energy_j(s, P) + s.E_regen_j + s.E_hyd_j + s.E_loss_j
    assert after == pytest.approx(before, rel=1e-6)
    assert s.E_regen_j > 0 and s.E_hyd_j > 0 and s.E_loss_j > 0


def test_locked_wheel_stop_matches_closed_form():
    # no drag and no speed term: a locked wheel decelerates at mu(1) g exactly
    p = replace(P, c_a=0.0, tyre=replace(TyreParams(), C4=0.0))
    s = PlantState(0.0, 10.0, 0.0)
    for _ in range(1000):
        s = physics.step(s, 0.0, 3000.0, p, TS)
        if s.V_mps <= 1.0:
            break
    mu_locked = mu(1.0, 0.0, p.tyre)
    expected = (10.0 ** 2 - s.V_mps ** 2) / (2 * mu_locked * p.g_mps2)
    # (the first few ms, before T_h exceeds the tyre torque, spin the wheel up slightly)
    assert s.V_mps <= 1.0 and s.x_m == pytest.approx(expected, rel=1e-4)


def test_step_size_converged():
    # the sub-stepping resolves the stiff wheel: a 4x finer bus cycle changes little
    def stop(dt):
        s = PlantState.rolling(16.7, P)
        while s.V_mps > 3.0:
            s = physics.step(s, 300.0, 500.0, P, dt)
        return s.x_m
    assert stop(0.0005) == pytest.approx(stop(0.002), abs=0.01)


def test_slip_defined_at_standstill():
    assert slip(0.0, 0.0, P) == 0.0
    assert math.isfinite(slip(1e-9, 0.0, P))
    assert -1.0 <= slip(0.01, 5.0, P) <= 1.0


def test_the_plant_integrator_matches_rk4_on_every_bundled_scenario(tmp_path):
    """Issue 13: the exact-lag step against the RK4 reference on the reference run's own
    commands (open loop: the integration error alone): stopping distance within 1 mm and
    slip within 1e-4 at every step at 1 m/s or more, on every bundled scenario, with both
    controllers. Below it slip is omega R / V over a vanishing V: at 0.42 m/s, as the
    finishing torque locks the wheel, 1.7e-4 of slip is 2e-4 rad/s of wheel speed."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import check_integrator as check
    for name in scenario_mod.bundled_names():
        sc = scenario_mod.load(str(scenario_mod.resolve_path(name)))
        for controller in ("smc", "aftsmc"):
            out = tmp_path / f"{name}-{controller}"
            with check.integrator(physics.step_rk4):
                inprocess.run(sc, controller, out)
            recorded = check.trace(out)
            slips_ref, x_ref, _ = check.open_loop(sc, recorded, physics.step_rk4)
            slips_new, x_new, _ = check.open_loop(sc, recorded, physics.step)
            assert x_ref == recorded["x_m"][-1]          # the replay is the reference run
            assert abs(x_ref - x_new) <= 1e-3, (name, controller)
            assert check.slip_error(slips_ref, slips_new, recorded["V_mps"]) <= check.SLIP, (name, controller)


@pytest.mark.parametrize("road", sorted(physics.ROAD_PRESETS))
def test_the_integrators_wheel_is_eqs_1_to_7(road):
    """Both integrators' mechanical derivatives inline eqs (5)-(6); they must be mu() and
    slip() exactly as the rest of the plant (and the metrics) compute them."""
    p = replace(P, tyre=physics.ROAD_PRESETS[road])
    for V, omega, T_b in ((16.0, 40.0, 800.0), (5.0, 16.0, 200.0), (0.05, 0.0, 900.0), (8.0, 30.0, 0.0)):
        V_, omega_, dV, domega, loss = physics._wheel(V, omega, T_b, physics._constants(p))
        lam = slip(V, omega, p)
        F_x = mu(lam, V, p.tyre) * p.m_kg * p.g_mps2
        F_a = p.c_a * V * V
        assert (V_, omega_) == (V, omega)
        assert dV == pytest.approx(-(F_a + F_x) / p.m_kg, rel=1e-12, abs=1e-12)
        net = F_x * p.R_m - T_b
        assert domega == pytest.approx(net / p.J_kgm2 if omega > 0 or net > 0 else 0.0, rel=1e-12, abs=1e-12)
        assert loss == pytest.approx(F_x * (V - omega * p.R_m) + F_a * V, rel=1e-12, abs=1e-9)
