"""Scenario files: the bundled ones load; bad and hostile ones stop before anything starts,
with one line naming the file and the key, never a traceback or a hang."""

import math
import os

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from abs_bench import scenario
from abs_common.errors import ConfigError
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
    assert fig8.vehicle.initial_speed_mps == 16.7 and fig8.vehicle.mass_kg == 342.5
    assert [(f.target, f.start_s, f.value) for f in fig8.faults] == [
        ("hydraulic_actuator", 0.3, -200.0), ("vehicle_speed_sensor", 0.4, 2.0)]


def test_a_path_with_every_key(tmp_path):
    path = tmp_path / "custom.toml"
    path.write_text(GOOD)
    sc = scenario.load(str(path))
    assert sc.name == "custom" and sc.road.tyre.C1 == pytest.approx(0.857) and sc.slip_setpoint == 0.13
    (fault,) = sc.faults
    assert fault.offset(0.4) == 0.0 and fault.offset(0.5) == 1.5 and fault.offset(0.9) == 0.0


@pytest.mark.parametrize("edit, fragment", [
    (("mass_kg = 380.0", "mass_kg = 380.0\nmas_kg = 1.0"), "vehicle.mas_kg: unknown key"),
    (("mass_kg = 380.0", 'mass_kg = "heavy"'), "vehicle.mass_kg: Expected float, got str"),
    (("mass_kg = 380.0", "mass_kg = -5.0"), "vehicle.mass_kg: Expected float >= 50.0"),
    (("mass_kg = 380.0", "mass_kg = nan"), "vehicle.mass_kg: Expected float >= 50.0"),
    (("mass_kg = 380.0", "mass_kg = inf"), "vehicle.mass_kg: Expected float <= 2000.0"),
    (("mass_kg = 380.0", "mass_kg = true"), "vehicle.mass_kg: Expected float, got bool"),
    (("mass_kg = 380.0", "mass_kg = 9223372036854775807"), "vehicle.mass_kg"),
    (('preset = "wet-asphalt"', 'preset = "gravel"'), "road.preset: Invalid enum value 'gravel'"),
    (('preset = "wet-asphalt"', 'preset = "snow"\nc3 = 0.5'), "road: friction law is negative"),
    (('kind = "smc"', 'kind = "pid"'), "controller.kind: 'pid' is neither a registered controller"),
    (('target = "wheel_speed_sensor"', 'target = "brake_pedal"'), "fault[0].target"),
    (("end_s = 0.9", "end_s = 0.2"), "fault[0]: end_s 0.2 is not after start_s 0.5"),
    (("start_s = 0.5\nend_s = 0.9", "start_s = 3.5"), "fault[0].start_s: 3.5 s is after the run ends"),
    (("value = 1.5\n", ""), "fault[0]: Object missing required field value"),
    (("duration_s = 2.0", "duration_s = 2.0\nspeed = 3"), "speed: unknown key"),
    (("duration_s = 2.0", "duration_s = 1e9"), "duration_s: Expected float <= 600.0"),
    (("initial_speed_mps = 20.0", "initial_speed_mps = 50.0"), "beyond what the DBC's speed signals carry"),
    (('name = "custom"', 'name = "../../etc"'), "name: '../../etc' must be"),
    (('name = "custom"', 'name = "a/b"'), "name: 'a/b' must be"),
    (("[vehicle]", "[vehicle"), "not valid TOML"),
    (("[[fault]]", '[[bus_fault]]\nframe = "WheelSpeed"\naction = "flood"\nrate_hz = 1e9\n[[fault]]'),
     "bus_fault[0].rate_hz: Expected float <= 20000.0"),
    (("[[fault]]", '[[bus_fault]]\nframe = "Brakes"\naction = "drop"\n[[fault]]'),
     "bus_fault[0].frame: 'Brakes' is not a frame"),
    (("[[fault]]", '[[bus_fault]]\nframe = "WheelSpeed"\naction = "offset"\nsignal = "X"\nvalue = 1.0\n[[fault]]'),
     "bus_fault[0].signal: 'X' is not a signal of WheelSpeed"),
])
def test_bad_scenario_names_key_and_file(tmp_path, edit, fragment):
    path = tmp_path / "bad.toml"
    assert edit[0] in GOOD
    path.write_text(GOOD.replace(*edit))
    with pytest.raises(ConfigError) as info:
        scenario.load(str(path))
    message = str(info.value)
    assert fragment in message and message.startswith(str(path)) and "\n" not in message


@pytest.mark.parametrize("content", [
    b"", b"\x00\x00\x00", os.urandom(4096), b"a = " + b"[" * 100_000, b"x" * (2 << 20),
    b"\xff\xfe\xfd", b"name = 'a\x00b'", "name = \"\u202e\"".encode(),
])
def test_hostile_files_get_one_line(tmp_path, content):
    path = tmp_path / "hostile.toml"
    path.write_bytes(content)
    with pytest.raises(ConfigError) as info:
        scenario.load(str(path))
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_a_directory_and_dev_null_are_not_scenarios(tmp_path):
    for target in (str(tmp_path), "/dev/null", str(tmp_path / "missing.toml")):
        with pytest.raises(ConfigError) as info:
            scenario.load(target)
        assert target in str(info.value)


def test_road_change_and_intermittent_fault_are_checked(tmp_path):
    doc = {"road": {"preset": "paper-dry", "change": [{"preset": "snow", "at_m": 5.0},
                                                      {"preset": "wet-asphalt", "at_m": 2.0}]}}
    with pytest.raises(ConfigError, match="increasing order"):
        scenario.from_dict(doc, "doc")
    doc = {"fault": [{"target": "vehicle_speed_sensor", "start_s": 0.1, "value": 1.0, "on_s": 0.1}]}
    with pytest.raises(ConfigError, match="both on_s and off_s"):
        scenario.from_dict(doc, "doc")


def test_overrides_reach_any_key_and_are_validated():
    doc, source = scenario.load_document("paper-fig8")
    sc = scenario.from_dict(scenario.with_overrides(doc, {"vehicle.mass_kg": 300.0,
                                                          "fault[1].start_s": 0.05}), source)
    assert sc.vehicle.mass_kg == 300.0 and sc.fault[1].start_s == 0.05
    with pytest.raises(KeyError, match="no fault.7."):
        scenario.with_overrides(doc, {"fault[7].value": 1.0})


@pytest.mark.process
def test_bad_scenario_from_the_command_line_exits_2_with_one_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace("mass_kg = 380.0", "mass_kg = 0"))
    proc = run_cli("abs-sim", "run", str(path), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "mass_kg" in lines[0] and str(path) in lines[0]
    assert not (tmp_path / "out").exists()     # nothing started


@pytest.mark.process
def test_unknown_scenario_name_exits_2():
    proc = run_cli("abs-sim", "run", "paper-fig99")
    assert proc.returncode == 2 and "paper-fig99" in proc.stderr and "paper-fig8" in proc.stderr


@pytest.mark.process
@pytest.mark.parametrize("flag", [["--lockstep-timeout", "nan"], ["--lockstep-timeout", "-1"],
                                  ["--send-jitter-us", "inf"], ["--spin-us", "-5"],
                                  ["--bitrate", "fast"]])
def test_bad_flags_get_one_line_and_exit_2(flag):
    proc = run_cli("abs-sim", "run", "nominal", *flag)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and flag[0] in lines[0]


@pytest.mark.process
@pytest.mark.parametrize("content", [b"not a dbc at all", os.urandom(2000), b"BO_ 1 X: 8 Y\n" * 3])
def test_a_dbc_that_is_not_one_stops_the_harness_before_any_child(tmp_path, content):
    dbc = tmp_path / "bad.dbc"
    dbc.write_bytes(content)
    proc = run_cli("abs-sim", "run", "nominal", "--dbc", str(dbc), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(dbc) in lines[0]
    assert not (tmp_path / "out").exists()


# --- property-based: hostile documents -------------------------------------------------------
KEYS = ["name", "duration_s", "end_speed_mps", "vehicle", "road", "controller", "driver",
        "fault", "bus_fault", "initial_speed_mps", "mass_kg", "preset", "kind", "slip_setpoint",
        "target", "start_s", "end_s", "value", "frame", "action", "rate_hz", "change", "at_m",
        "c1", "c2", "c3", "c4", "on_s", "off_s", "probability", "signal", "delay_cycles", ""]
SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
                    st.sampled_from(["paper-dry", "snow", "aftsmc", "WheelSpeed", "drop", "flood",
                                     "vehicle_speed_sensor", "adaptive", "..", "/tmp/x"]))
DOCS = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(KEYS), inner, max_size=6)),
    max_leaves=30)


@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(doc=st.dictionaries(st.sampled_from(KEYS), DOCS, max_size=8))
def test_hostile_documents_never_raise_anything_but_a_config_error(doc):
    try:
        sc = scenario.from_dict(doc, "hostile.toml")
    except ConfigError as error:
        text = str(error)
        assert text.startswith("hostile.toml: ") and "\n" not in text
        return
    # what passes is a scenario the nodes can run: finite, in range, a safe name
    assert math.isfinite(sc.duration_s) and 0 < sc.duration_s <= 600
    assert scenario.NAME_PATTERN.fullmatch(sc.name)
    sc.plant_config()
