"""Scenario files: the bundled ones load; bad ones stop before anything starts."""

import pytest

from abs_common.errors import ConfigError
from plant_emulator import scenario
from conftest import run_cli

GOOD = """
name = "custom"
duration_s = 2.0
[vehicle]
initial_speed_mps = 20.0
mass_kg = 380.0
[road]
preset = "wet-asphalt"
[controller]
kind = "smc"
slip_setpoint = 0.13
[[fault]]
target = "wheel_speed_sensor"
kind = "bias"
start_s = 0.5
end_s = 0.9
value = 1.5
"""


def test_bundled_scenarios():
    assert {"nominal", "paper-fig6", "paper-fig7", "paper-fig8"} <= set(scenario.bundled_names())
    fig8 = scenario.load("paper-fig8")
    assert fig8.initial_speed_mps == 16.7 and fig8.mass_kg == 342.5
    assert [(f.target, f.start_s, f.value) for f in fig8.faults] == [
        ("hydraulic_actuator", 0.3, -200.0), ("vehicle_speed_sensor", 0.4, 2.0)]


def test_a_path_with_every_key(tmp_path):
    path = tmp_path / "custom.toml"
    path.write_text(GOOD)
    sc = scenario.load(str(path))
    assert sc.name == "custom" and sc.tyre.C1 == pytest.approx(0.857) and sc.slip_setpoint == 0.13
    (fault,) = sc.faults
    assert fault.offset(0.4) == 0.0 and fault.offset(0.5) == 1.5 and fault.offset(0.9) == 0.0


@pytest.mark.parametrize("edit, fragment", [
    (("mass_kg = 380.0", "mass_kg = 380.0\nmas_kg = 1.0"), "[vehicle] mas_kg: unknown key"),
    (("mass_kg = 380.0", 'mass_kg = "heavy"'), "[vehicle] mass_kg: expected a number"),
    (("mass_kg = 380.0", "mass_kg = -5.0"), "[vehicle] mass_kg: -5.0 is outside"),
    (('preset = "wet-asphalt"', 'preset = "ice"'), "[road] preset: 'ice' is not one of"),
    (('kind = "smc"', 'kind = "pid"'), "[controller] kind: 'pid' is not one of"),
    (('target = "wheel_speed_sensor"', 'target = "brake_pedal"'), "[[fault]] #1 target"),
    (("end_s = 0.9", "end_s = 0.2"), "[[fault]] #1 end_s"),
    (("value = 1.5\n", ""), "[[fault]] #1 value: missing"),
    (("duration_s = 2.0", "duration_s = 2.0\nspeed = 3"), "speed: unknown key"),
    (("[vehicle]", "[vehicle"), "not valid TOML"),
])
def test_bad_scenario_names_key_and_file(tmp_path, edit, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace(*edit))
    with pytest.raises(ConfigError) as info:
        scenario.load(str(path))
    assert fragment in str(info.value) and str(path) in str(info.value)


def test_bad_scenario_from_the_command_line_exits_2_with_one_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace("mass_kg = 380.0", "mass_kg = 0"))
    proc = run_cli("abs-sim", "run", str(path), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "mass_kg" in lines[0] and str(path) in lines[0]
    assert not (tmp_path / "out").exists()     # nothing started


def test_unknown_scenario_name_exits_2():
    proc = run_cli("abs-sim", "run", "paper-fig99")
    assert proc.returncode == 2 and "paper-fig99" in proc.stderr and "paper-fig8" in proc.stderr
