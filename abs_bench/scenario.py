"""Scenario files (TOML) and bus-fault rules: one strict schema, checked before anything starts.

The schema is msgspec ``Struct`` types (docs/maintainers.md, "Dependencies"): unknown keys, wrong types,
non-finite numbers and values outside their range are rejected by the types themselves; the
physically meaningless combinations (a friction law negative somewhere in slip 0..1, a speed
the DBC's wheel-speed signal cannot carry, fault or rule times outside the run, a rule naming a
frame or signal the DBC does not have) by checks that name the key. Every failure is one
:class:`ConfigError` line ``FILE: KEY: problem``; the key is written the way a campaign axis
names it (``vehicle.mass_kg``, ``fault[0].value``, ``bus_fault[1].probability``).

A document is a plain dict until :func:`from_dict` converts it, so a campaign can set any key
of a base scenario (:func:`with_overrides`) and validate the result with the same rules.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from abs_common.codec import Codec
from abs_common.errors import ConfigError
from abs_common.plugins import controller_problem
from abs_common.files import read_limited
from plant_emulator.config import PlantConfig, RoadSegment
from plant_emulator.faults import FAULT_KINDS, FAULT_TARGETS, Fault
from plant_emulator.physics import ROAD_PRESETS, PlantParams, TyreParams

MAX_FILE_BYTES = 1 << 20          # a scenario or rules file; anything larger is not one
MAX_FAULTS = 64
MAX_RULES = 64
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")   # a folder name, never a path

ACTIONS = ("drop", "delay", "freeze", "offset", "set", "corrupt", "replay", "spoof", "flood")
DIRECTIONS = ("to_ecu", "to_plant")


def _num(low: float, high: float, *, open_low: bool = False):
    """A finite float in [low, high] (or (low, high]); nan and inf fail the bounds."""
    return Annotated[float, Meta(gt=low, le=high) if open_low else Meta(ge=low, le=high)]


Struct = msgspec.Struct


class Vehicle(Struct, forbid_unknown_fields=True, frozen=True):
    initial_speed_mps: _num(1.0, 60.0) = 16.7
    mass_kg: _num(50.0, 2000.0) = 342.5            # the true plant mass
    state_of_charge: _num(0.0, 1.0) = 0.5


def _tyre(preset: str, c1, c2, c3, c4) -> TyreParams:
    base = ROAD_PRESETS[preset]
    return TyreParams(base.C1 if c1 is None else c1, base.C2 if c2 is None else c2,
                      base.C3 if c3 is None else c3, base.C4 if c4 is None else c4)


def _check_friction(t: TyreParams) -> None:
    """Eq (5) must not be negative anywhere in slip 0..1 (its first factor is concave, so the
    ends decide); a surface with no grip at all is no road either."""
    at_one = t.C1 * (1.0 - math.exp(-t.C2)) - t.C3
    if at_one < 0.0:
        raise ValueError(f"friction law is negative at slip 1 (c1 (1 - exp(-c2)) - c3 = {at_one:.3g})")


Coefficient = Annotated[float, Meta(ge=0.0, le=500.0)] | None


class RoadChange(Struct, forbid_unknown_fields=True, frozen=True):
    """From ``at_s`` (time) or ``at_m`` (distance travelled) on, the road is this one."""
    preset: Literal[tuple(ROAD_PRESETS)] = "paper-dry"
    at_s: _num(0.0, 600.0) | None = None
    at_m: _num(0.0, 10000.0) | None = None
    c1: Coefficient = None
    c2: Coefficient = None
    c3: Coefficient = None
    c4: Coefficient = None

    def __post_init__(self) -> None:
        if (self.at_s is None) == (self.at_m is None):
            raise ValueError("give exactly one of at_s and at_m")
        _check_friction(self.tyre)

    @property
    def tyre(self) -> TyreParams:
        return _tyre(self.preset, self.c1, self.c2, self.c3, self.c4)


class Road(Struct, forbid_unknown_fields=True, frozen=True):
    preset: Literal[tuple(ROAD_PRESETS)] = "paper-dry"
    c1: Coefficient = None             # override any coefficient of eq (5)
    c2: Coefficient = None
    c3: Coefficient = None
    c4: Coefficient = None
    change: list[RoadChange] = []      # [[road.change]]: a road that changes mid-stop

    def __post_init__(self) -> None:
        _check_friction(self.tyre)
        if len(self.change) > 16:
            raise ValueError("at most 16 road changes")
        keys = [(c.at_s if c.at_s is not None else math.inf, c.at_m if c.at_m is not None else math.inf)
                for c in self.change]
        if any(c.at_s is not None for c in self.change) and any(c.at_m is not None for c in self.change):
            raise ValueError("road changes are all at_s or all at_m, not a mix")
        if keys != sorted(keys) or len(set(keys)) != len(keys):
            raise ValueError("road changes must be in increasing order of at_s / at_m")

    @property
    def tyre(self) -> TyreParams:
        return _tyre(self.preset, self.c1, self.c2, self.c3, self.c4)


# a controller (ecu.controllers): a registered name ("smc", "aftsmc", a plug-in's entry point)
# or "package.module:Name"; resolved when the run starts (the schema imports no ECU code)
CONTROLLER_SPEC = r"[A-Za-z_][\w.-]*(:[A-Za-z_][\w.]*)?"


class Controller(Struct, forbid_unknown_fields=True, frozen=True):
    kind: Annotated[str, Meta(pattern=f"^{CONTROLLER_SPEC}$", max_length=200)] = "aftsmc"
    # a number: that fixed set-point (the paper's mode, 0.2); "adaptive": the ECU finds the peak
    slip_setpoint: Annotated[float, Meta(gt=0.0, lt=0.9)] | Literal["adaptive"] = "adaptive"
    k: _num(0.0, 1000.0, open_low=True) | None = None       # SMC gains of eq (14)
    epsilon: _num(0.0, 10.0) | None = None


class Driver(Struct, forbid_unknown_fields=True, frozen=True):
    brake_demand_nm: _num(0.0, 3000.0) = 1500.0


class FaultSpec(Struct, forbid_unknown_fields=True, frozen=True):
    target: Literal[FAULT_TARGETS]
    start_s: _num(0.0, 600.0)
    value: _num(-1e4, 1e4)
    kind: Literal[FAULT_KINDS] = "bias"
    end_s: _num(0.0, 600.0) | None = None
    # intermittent: active for on_s, then off for off_s, repeating from start_s
    on_s: _num(0.0, 600.0, open_low=True) | None = None
    off_s: _num(0.0, 600.0, open_low=True) | None = None

    def __post_init__(self) -> None:
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"end_s {self.end_s} is not after start_s {self.start_s}")
        if (self.on_s is None) != (self.off_s is None):
            raise ValueError("an intermittent fault needs both on_s and off_s")

    def fault(self) -> Fault:
        return Fault(self.target, self.kind, self.start_s, self.end_s, self.value,
                     self.on_s, self.off_s)


class Rule(Struct, forbid_unknown_fields=True, frozen=True):
    """One ``[[bus_fault]]``: what the fault-injecting gateway does to which frames (see
    abs_bench.injector for the actions)."""
    frame: str
    action: Literal[ACTIONS]
    start_s: _num(0.0, 600.0) = 0.0
    end_s: _num(0.0, 600.0) | None = None
    probability: _num(0.0, 1.0) = 1.0
    direction: Literal[DIRECTIONS] | None = None
    signal: str | None = None
    value: _num(-1e6, 1e6) | None = None
    delay_s: _num(0.0, 10.0, open_low=True) | None = None
    delay_cycles: Annotated[int, Meta(ge=1, le=5000)] | None = None
    keep_e2e: bool | None = None
    bits: Annotated[int, Meta(ge=1, le=64)] = 1
    rate_hz: _num(0.0, 20000.0, open_low=True) = 1000.0   # 40 frames per 2 ms cycle at most
    frame_id: Annotated[int, Meta(ge=0, le=0x7FF)] | None = None

    def __post_init__(self) -> None:
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"the window {self.start_s}..{self.end_s} is empty")
        if self.action in ("offset", "set", "spoof") and (self.signal is None or self.value is None):
            raise ValueError(f"{self.action} needs signal and value")
        if self.action == "delay" and self.delay_s is None and self.delay_cycles is None:
            raise ValueError("delay needs delay_s or delay_cycles")

    def active(self, t_s: float) -> bool:
        return t_s >= self.start_s and (self.end_s is None or t_s < self.end_s)


class Stall(Struct, forbid_unknown_fields=True, frozen=True):
    """One ``[[timing.stall]]``: a node that stops for a while (preempted, a GC pause, a
    slow flash write); what was due meanwhile happens when it ends."""
    node: Literal["ecu", "plant"]
    at_s: _num(0.0, 600.0)
    duration_ms: _num(0.0, 10_000.0, open_low=True)


class Timing(Struct, forbid_unknown_fields=True, frozen=True):
    """``[timing]``: the schedule a run uses (abs_bench.virtual). ``frame`` (the default):
    lockstep, the plant waits for each answer. ``clock``: the ECU releases every Ts on its own
    simulated clock and takes only what has arrived; the plant ticks on its own."""
    schedule: Literal["frame", "clock"] = "frame"
    ecu_phase_us: _num(0.0, 1e6) = 500.0     # the ECU's first release after the plant's tick 0
    ecu_drift_ppm: _num(-2000.0, 2000.0) = 0.0   # its clock's rate error
    sensor_jitter_us: _num(0.0, 100_000.0) = 0.0  # each tick's frames leave up to this late
    bus_latency_us: _num(0.0, 100_000.0) = 100.0  # every frame's transit
    seed: Annotated[int, Meta(ge=0, le=2**63 - 1)] = 0
    stall: list[Stall] = []

    def __post_init__(self) -> None:
        if len(self.stall) > MAX_FAULTS:
            raise ValueError(f"at most {MAX_FAULTS} stalls")
        if self.schedule == "frame" and (self.stall or self.sensor_jitter_us):
            raise ValueError("stall and sensor_jitter_us need schedule = \"clock\"")


class Scenario(Struct, forbid_unknown_fields=True, frozen=True):
    name: str = ""
    description: Annotated[str, Meta(max_length=4096)] = ""
    duration_s: _num(0.0, 600.0, open_low=True) = 5.0      # simulated time limit
    end_speed_mps: _num(0.05, 5.0) = 0.3                   # the run ends at this true speed
    vehicle: Vehicle = Vehicle()
    road: Road = Road()
    controller: Controller = Controller()
    driver: Driver = Driver()
    fault: list[FaultSpec] = []
    bus_fault: list[Rule] = []
    timing: Timing = Timing()
    source: str = ""                  # set by the loader: the file it came from

    def __post_init__(self) -> None:
        if len(self.fault) > MAX_FAULTS or len(self.bus_fault) > MAX_RULES:
            raise ValueError(f"at most {MAX_FAULTS} faults and {MAX_RULES} bus faults")

    # --- convenience names used across the bench ---------------------------------------
    @property
    def faults(self) -> tuple[Fault, ...]:
        return tuple(f.fault() for f in self.fault)

    @property
    def bus_faults(self) -> tuple[Rule, ...]:
        return tuple(self.bus_fault)

    @property
    def slip_setpoint(self) -> float | str:
        return self.controller.slip_setpoint

    def plant_params(self) -> PlantParams:
        v = self.vehicle
        return PlantParams(m_kg=v.mass_kg, soc=v.state_of_charge, tyre=self.road.tyre)

    def road_segments(self) -> tuple[RoadSegment, ...]:
        segments = [RoadSegment(self.road.tyre)]
        for c in self.road.change:
            segments.append(RoadSegment(c.tyre, at_s=c.at_s, at_m=c.at_m))
        return tuple(segments)

    def plant_config(self) -> PlantConfig:
        return PlantConfig(params=self.plant_params(), initial_speed_mps=self.vehicle.initial_speed_mps,
                           duration_s=self.duration_s, end_speed_mps=self.end_speed_mps,
                           driver_demand_nm=self.driver.brake_demand_nm, faults=self.faults,
                           road=self.road_segments())


# --- reading files ------------------------------------------------------------------------
def bundled_names() -> list[str]:
    folder = resources.files("abs_bench") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def resolve_path(name_or_path: str) -> Path:
    """A bundled scenario name, or a path to a TOML file."""
    candidate = Path(name_or_path)
    if not name_or_path.strip() or "\0" in name_or_path:
        raise ConfigError(f"{name_or_path!r}: not a scenario name or path")
    try:
        exists = candidate.exists()
    except OSError as error:                   # a name too long for the file system
        raise ConfigError(f"{name_or_path[:60]}...: {error.strerror or error}") from None
    if candidate.suffix == ".toml" or exists or "/" in name_or_path:
        return candidate
    bundled = resources.files("abs_bench") / "scenarios" / f"{name_or_path}.toml"
    if not bundled.is_file():
        raise ConfigError(f"{name_or_path}: no such scenario (bundled: {', '.join(bundled_names())})")
    return Path(str(bundled))


def read_toml(path: Path, what: str = "scenario file") -> dict:
    data = read_limited(path, MAX_FILE_BYTES, what)
    if not data.strip():
        raise ConfigError(f"{path}: empty: not a {what}")
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as error:
        raise ConfigError(f"{path}: not UTF-8 text (byte {error.start})") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from None
    except RecursionError:
        raise ConfigError(f"{path}: nested too deeply") from None


_AT = re.compile(r"^(.*) - at `\$(.*)`$", re.S)
_UNKNOWN = re.compile(r"^Object contains unknown field `(.*)`$")


def readable_error(error: msgspec.ValidationError) -> tuple[str, str]:
    """(key, problem) from a msgspec error: "Expected `float` >= 50.0 - at `$.vehicle.m`"."""
    text = str(error)
    match = _AT.match(text)
    problem, key = (match.group(1), match.group(2).lstrip(".")) if match else (text, "")
    unknown = _UNKNOWN.match(problem)
    if unknown:
        key = f"{key}.{unknown.group(1)}" if key else unknown.group(1)
        problem = "unknown key"
    return key or "(top level)", problem.replace("`", "")


def from_dict(data: dict, source: str, codec: Codec | None = None, default_name: str = "") -> Scenario:
    """Validate a scenario document; ConfigError ``source: key: problem`` if it is bad."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a scenario is a TOML table")
    try:
        sc = msgspec.convert({**data, "source": source}, Scenario, strict=True)
    except msgspec.ValidationError as error:
        key, problem = readable_error(error)
        raise ConfigError(f"{source}: {key}: {problem}") from None
    except RecursionError:
        raise ConfigError(f"{source}: nested too deeply") from None
    if "source" in data:
        raise ConfigError(f"{source}: source: unknown key")
    name = sc.name or default_name
    if not NAME_PATTERN.fullmatch(name) or ".." in name:
        raise ConfigError(f"{source}: name: {name!r} must be 1-64 letters, digits, '.', '_' or "
                          "'-' (it names the output folder)")
    sc = msgspec.structs.replace(sc, name=name)
    check(sc, codec or Codec())
    return sc


def check(sc: Scenario, codec: Codec) -> None:
    """The checks that need the bus contract or span several tables."""
    src = sc.source
    problem = controller_problem(sc.controller.kind)
    if problem:
        raise ConfigError(f"{src}: controller.kind: {problem}")
    limit = codec.signal_range("WheelSpeed", "WheelOmega")[1] * PlantParams().R_m
    limit = min(limit, codec.signal_range("VehicleSpeed", "VehicleSpeed")[1])
    if sc.vehicle.initial_speed_mps > limit:
        raise ConfigError(f"{src}: vehicle.initial_speed_mps: {sc.vehicle.initial_speed_mps} m/s "
                          f"is beyond what the DBC's speed signals carry ({limit:.1f} m/s)")
    for n, f in enumerate(sc.fault):
        for key in ("start_s", "end_s"):
            value = getattr(f, key)
            if value is not None and value > sc.duration_s:
                raise ConfigError(f"{src}: fault[{n}].{key}: {value} s is after the run ends "
                                  f"(duration_s {sc.duration_s})")
    for n, c in enumerate(sc.road.change):
        if c.at_s is not None and c.at_s > sc.duration_s:
            raise ConfigError(f"{src}: road.change[{n}].at_s: {c.at_s} s is after the run ends")
    for n, rule in enumerate(sc.bus_fault):
        where = f"{src}: bus_fault[{n}]"
        if rule.frame not in codec.frames:
            raise ConfigError(f"{where}.frame: {rule.frame!r} is not a frame of {codec.path.name} "
                              f"({', '.join(codec.frames)})")
        if rule.signal is not None and rule.signal not in codec.signal_names(rule.frame):
            raise ConfigError(f"{where}.signal: {rule.signal!r} is not a signal of {rule.frame} "
                              f"({', '.join(codec.signal_names(rule.frame))})")
        for key in ("start_s", "end_s"):
            value = getattr(rule, key)
            if value is not None and value > sc.duration_s:
                raise ConfigError(f"{where}.{key}: {value} s is after the run ends "
                                  f"(duration_s {sc.duration_s})")


def _strip_none(value):
    if isinstance(value, dict):
        return {k: _strip_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_strip_none(v) for v in value]
    return value


def to_document(sc: Scenario) -> dict:
    """The scenario as a TOML document (what :func:`from_dict` reads back to the same)."""
    doc = _strip_none(msgspec.to_builtins(sc))
    doc.pop("source", None)
    return doc


def with_timing(sc: Scenario, **timing) -> Scenario:
    """``sc`` with keys of its ``[timing]`` table changed, validated."""
    doc = to_document(sc)
    doc["timing"] = {**doc.get("timing", {}), **timing}
    return from_dict(doc, sc.source, default_name=sc.name)


def load(name_or_path: str, codec: Codec | None = None) -> Scenario:
    path = resolve_path(name_or_path)
    return from_dict(read_toml(path), str(path), codec, default_name=path.stem)


def load_document(name_or_path: str) -> tuple[dict, str]:
    """The raw document of a scenario (for overrides) and its source name."""
    path = resolve_path(name_or_path)
    return read_toml(path), str(path)


def load_rules(path: str, codec: Codec | None = None) -> tuple[Rule, ...]:
    """Rules from a TOML file of ``[[bus_fault]]`` tables (a scenario file works too)."""
    data = read_toml(Path(path), what="rules file")
    doc = {"bus_fault": data.get("bus_fault", [])} if isinstance(data, dict) else data
    return from_dict(doc, path, codec, default_name="rules").bus_faults


# --- overrides (campaign axes) ---------------------------------------------------------------
_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?")


def with_overrides(data: dict, overrides: dict[str, object]) -> dict:
    """A copy of document ``data`` with ``{"vehicle.mass_kg": 300.0, "fault[1].start_s": 0.2}``
    set; a path through a missing table creates it, an index past a list's end is an error."""
    out = copy.deepcopy(data)
    for path, value in overrides.items():
        steps = path.split(".")
        node = out
        for n, step in enumerate(steps):
            match = _STEP.fullmatch(step)
            if match is None:
                raise KeyError(f"{path}: {step!r} is not a key")
            key, index = match.group(1), match.group(2)
            last = n == len(steps) - 1
            if index is None:
                if last:
                    node[key] = value
                else:
                    node = node.setdefault(key, {})
                    if not isinstance(node, dict):
                        raise KeyError(f"{path}: {key} is not a table")
            else:
                items = node.get(key)
                if not isinstance(items, list) or int(index) >= len(items):
                    raise KeyError(f"{path}: the base scenario has no {key}[{index}]")
                if last:
                    items[int(index)] = value
                else:
                    node = items[int(index)]
    return out
