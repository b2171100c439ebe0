"""Scenario files (TOML): load, validate, and turn into plant parameters.

Validation happens before anything starts: an unknown key, a wrong type or an impossible
value raises ConfigError with one line naming the file and the key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

from abs_common.errors import ConfigError

from .faults import FAULT_KINDS, FAULT_TARGETS, Fault
from .physics import ROAD_PRESETS, PlantParams, TyreParams

CONTROLLERS = ("smc", "aftsmc")


@dataclass(frozen=True)
class Scenario:
    name: str
    source: str
    duration_s: float = 5.0
    end_speed_mps: float = 0.3
    description: str = ""
    initial_speed_mps: float = 16.7
    mass_kg: float = 342.5
    state_of_charge: float = 0.5
    road_preset: str = "paper-dry"
    tyre: TyreParams = field(default_factory=TyreParams)
    controller: str = "smc"
    slip_setpoint: float = 0.2
    smc_k: float | None = None          # None: the ECU's default
    smc_epsilon: float | None = None
    driver_demand_nm: float = 1500.0    # base-brake demand from the pedal (emergency stop)
    faults: tuple[Fault, ...] = ()
    bus_faults: tuple = ()              # plant_emulator.injector.Rule

    def plant_params(self) -> PlantParams:
        return replace(PlantParams(), m_kg=self.mass_kg, soc=self.state_of_charge, tyre=self.tyre)


def bundled_names() -> list[str]:
    folder = resources.files("plant_emulator") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def resolve_path(name_or_path: str) -> Path:
    """A bundled scenario name, or a path to a TOML file."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        if not candidate.is_file():
            raise ConfigError(f"{name_or_path}: scenario file not found")
        return candidate
    bundled = resources.files("plant_emulator") / "scenarios" / f"{name_or_path}.toml"
    if not bundled.is_file():
        raise ConfigError(f"{name_or_path}: no such scenario (bundled: {', '.join(bundled_names())})")
    return Path(str(bundled))


class _Table:
    """Reads keys from one TOML table, checking types and ranges, and rejects leftovers."""

    def __init__(self, data: dict, where: str, source: str) -> None:
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: {where} must be a table")
        self.data, self.where, self.source, self.used = data, where, source, set()

    def _fail(self, key: str, problem: str) -> ConfigError:
        return ConfigError(f"{self.source}: {self.where}{key}: {problem}")

    def number(self, key: str, default: float | None, low: float = -math.inf,
               high: float = math.inf, low_open: bool = False,
               required: bool = False) -> float | None:
        self.used.add(key)
        if key not in self.data:
            if required:
                raise self._fail(key, "missing")
            return default
        value = self.data[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self._fail(key, f"expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value) or value < low or value > high or (low_open and value == low):
            bound = f"({low}, {high}]" if low_open else f"[{low}, {high}]"
            raise self._fail(key, f"{value} is outside {bound}")
        return value

    def string(self, key: str, default: str | None, choices: tuple[str, ...] | None = None) -> str:
        self.used.add(key)
        if key not in self.data:
            if default is None:
                raise self._fail(key, "missing")
            return default
        value = self.data[key]
        if not isinstance(value, str):
            raise self._fail(key, f"expected a string, got {value!r}")
        if choices is not None and value not in choices:
            raise self._fail(key, f"{value!r} is not one of {', '.join(choices)}")
        return value

    def table(self, key: str) -> "_Table":
        self.used.add(key)
        return _Table(self.data.get(key, {}), f"[{key}] ", self.source)

    def done(self) -> None:
        extra = sorted(set(self.data) - self.used)
        if extra:
            raise self._fail(extra[0], "unknown key")


def _bus_faults(data: dict, source: str, top: "_Table") -> tuple:
    from .injector import parse_rules    # the rules' own schema lives with the injector
    top.used.add("bus_fault")
    return parse_rules(data.get("bus_fault", []), source)


def load(name_or_path: str) -> Scenario:
    path = resolve_path(name_or_path)
    source = str(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{source}: not valid TOML: {error}") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"{source}: cannot read: {error}") from None
    top = _Table(data, "", source)
    name = top.string("name", path.stem)
    duration = top.number("duration_s", 5.0, 0.0, 600.0, low_open=True)
    end_speed = top.number("end_speed_mps", 0.3, 0.05, 5.0)
    description = top.string("description", "")

    vehicle = top.table("vehicle")
    v0 = vehicle.number("initial_speed_mps", 16.7, 1.0, 60.0)
    mass = vehicle.number("mass_kg", 342.5, 50.0, 2000.0)
    soc = vehicle.number("state_of_charge", 0.5, 0.0, 1.0)
    vehicle.done()

    road = top.table("road")
    preset = road.string("preset", "paper-dry", tuple(ROAD_PRESETS))
    base = ROAD_PRESETS[preset]
    tyre = TyreParams(road.number("c1", base.C1, 0.0, 3.0, low_open=True),
                      road.number("c2", base.C2, 0.0, 500.0, low_open=True),
                      road.number("c3", base.C3, 0.0, 3.0),
                      road.number("c4", base.C4, 0.0, 1.0))
    road.done()

    ctrl = top.table("controller")
    kind = ctrl.string("kind", "smc", CONTROLLERS)
    setpoint = ctrl.number("slip_setpoint", 0.2, 0.0, 0.9, low_open=True)
    smc_k = ctrl.number("k", None, 0.0, 1000.0, low_open=True)
    smc_eps = ctrl.number("epsilon", None, 0.0, 10.0)
    ctrl.done()

    driver = top.table("driver")
    demand = driver.number("brake_demand_nm", 1500.0, 0.0, 3000.0)
    driver.done()

    top.used.add("fault")
    raw_faults = data.get("fault", [])
    if not isinstance(raw_faults, list):
        raise ConfigError(f"{source}: fault: use [[fault]] tables")
    faults = []
    for n, raw in enumerate(raw_faults):
        t = _Table(raw, f"[[fault]] #{n + 1} ", source)
        target = t.string("target", None, FAULT_TARGETS)
        kind_ = t.string("kind", "bias", FAULT_KINDS)
        start = t.number("start_s", None, 0.0, duration, required=True)
        end = t.number("end_s", None, start, math.inf, low_open=True)
        value = t.number("value", None, -1e4, 1e4, required=True)
        t.done()
        faults.append(Fault(target, kind_, start, end, value))
    bus_faults = _bus_faults(data, source, top)
    top.done()
    return Scenario(name=name, source=source, duration_s=duration, end_speed_mps=end_speed,
                    description=description, initial_speed_mps=v0, mass_kg=mass,
                    state_of_charge=soc, road_preset=preset, tyre=tyre, controller=kind,
                    slip_setpoint=setpoint, smc_k=smc_k, smc_epsilon=smc_eps,
                    driver_demand_nm=demand, faults=tuple(faults),
                    bus_faults=bus_faults)
