"""Bus-level fault injection: a gateway between the ECU's bus segment and the plant's.

Every frame is forwarded both ways; rules disturb the ones they match. A rule names a DBC
frame, optionally a direction (``to_ecu`` / ``to_plant``; default: the frame's own, from its
sender in the DBC), a window ``start_s``..``end_s`` and a seeded ``probability``. Time is the
bus's own: WheelSpeed cycles since the first WheelSpeed frame, times the DBC cycle, so rules
fire on the same frames in every lockstep run (deterministic) and at the right moment in real
time and on hardware.

Actions:
  drop      the frame is not forwarded
  delay     forwarded ``delay_cycles`` (or ``delay_s``) WheelSpeed cycles later
  freeze    the last good payload (before the window) instead: with ``keep_e2e`` (default)
            re-encoded with the current counter and CRC (a stuck sensor that still signs),
            without it the old bytes as they were (REPEATED counter)
  offset    ``signal`` + ``value``; ``set``: ``signal`` = ``value``; re-encoded with a valid
            counter and CRC (``keep_e2e``, a faulty sender) or keeping the old CRC byte (a
            corrupted line)
  corrupt   ``bits`` random bit flips in the raw payload
  replay    forwarded, and the same frame from ``delay_cycles`` (default 50) cycles earlier
            sent again after it
  spoof     forwarded, and a foreign node's frame of that ID after it, with ``signal`` =
            ``value``: next counter, and a CRC over the wrong data ID unless ``keep_e2e``
  flood     a babbling node: ``rate_hz`` frames a second of random bytes at the frame's ID
            (or ``frame_id``), towards ``direction``. (udp_loopback has no arbitration: a flood
            loads the receivers' gates but cannot starve other frames; use drop for that.)

Three ways to use it, one implementation: ``[[bus_fault]]`` tables in a scenario (the harness
puts this gateway between the nodes), ``abs-sim inject`` between two real buses, and the
:class:`Injector` API (with the ``abs_sim`` pytest fixture, ``plant_emulator.pytest_plugin``).
"""

from __future__ import annotations

import argparse
import json
import random
import select
import sys
import tomllib
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path

import can
from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_protect

from abs_common.busopen import BusSpec, open_bus
from abs_common.cli import StopFlag, run_main
from abs_common.codec import COUNTER_MODULO, Codec
from abs_common.errors import ConfigError

ACTIONS = ("drop", "delay", "freeze", "offset", "set", "corrupt", "replay", "spoof", "flood")
DIRECTIONS = ("to_ecu", "to_plant")
KEYS = {"frame", "action", "start_s", "end_s", "probability", "direction", "signal", "value",
        "delay_s", "delay_cycles", "keep_e2e", "bits", "rate_hz", "frame_id"}


@dataclass(frozen=True)
class Rule:
    frame: str
    action: str
    start_s: float = 0.0
    end_s: float | None = None
    probability: float = 1.0
    direction: str | None = None
    signal: str | None = None
    value: float | None = None
    delay_s: float | None = None
    delay_cycles: int | None = None
    keep_e2e: bool | None = None
    bits: int = 1
    rate_hz: float = 1000.0
    frame_id: int | None = None

    def active(self, t_s: float) -> bool:
        return t_s >= self.start_s and (self.end_s is None or t_s < self.end_s)


def parse_rules(raw: list, source: str, codec: Codec | None = None) -> tuple[Rule, ...]:
    """Validate ``[[bus_fault]]`` tables; a bad one is a ConfigError naming file and key."""
    codec = codec or Codec()
    if not isinstance(raw, list):
        raise ConfigError(f"{source}: bus_fault: use [[bus_fault]] tables")
    rules = []
    for n, table in enumerate(raw):
        where = f"{source}: [[bus_fault]] #{n + 1}"
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: must be a table")
        unknown = sorted(set(table) - KEYS)
        if unknown:
            raise ConfigError(f"{where} {unknown[0]}: unknown key")
        frame = table.get("frame")
        if frame not in codec.frames:
            raise ConfigError(f"{where} frame: {frame!r} is not a frame of {codec.path.name} "
                              f"({', '.join(codec.frames)})")
        action = table.get("action")
        if action not in ACTIONS:
            raise ConfigError(f"{where} action: {action!r} is not one of {', '.join(ACTIONS)}")
        types = {"start_s": (int, float), "end_s": (int, float), "probability": (int, float),
                 "value": (int, float), "delay_s": (int, float), "delay_cycles": int,
                 "keep_e2e": bool, "bits": int, "rate_hz": (int, float), "frame_id": int,
                 "direction": str, "signal": str}
        for key, kinds in types.items():
            if key in table and (isinstance(table[key], bool) and kinds is not bool
                                 or not isinstance(table[key], kinds)):
                raise ConfigError(f"{where} {key}: wrong type {table[key]!r}")
        rule = Rule(**{k: (float(v) if isinstance(v, int) and not isinstance(v, bool)
                           and k in ("start_s", "end_s", "probability", "value", "delay_s", "rate_hz")
                           else v) for k, v in table.items()})
        if rule.direction is not None and rule.direction not in DIRECTIONS:
            raise ConfigError(f"{where} direction: {rule.direction!r} is not one of {', '.join(DIRECTIONS)}")
        if not 0.0 <= rule.probability <= 1.0:
            raise ConfigError(f"{where} probability: {rule.probability} is outside [0, 1]")
        if rule.start_s < 0 or (rule.end_s is not None and rule.end_s <= rule.start_s):
            raise ConfigError(f"{where} end_s: the window {rule.start_s}..{rule.end_s} is empty")
        if action in ("offset", "set", "spoof"):
            if rule.signal not in codec.signal_names(frame):
                raise ConfigError(f"{where} signal: {rule.signal!r} is not a signal of {frame} "
                                  f"({', '.join(codec.signal_names(frame))})")
            if rule.value is None:
                raise ConfigError(f"{where} value: missing (needed by {action})")
        if action == "delay" and rule.delay_s is None and rule.delay_cycles is None:
            raise ConfigError(f"{where} delay_s: missing (or delay_cycles)")
        if (rule.delay_cycles is not None and rule.delay_cycles < 1) or (rule.delay_s is not None and rule.delay_s <= 0):
            raise ConfigError(f"{where} delay: must be at least one cycle")
        if rule.bits < 1 or rule.rate_hz <= 0 or (rule.frame_id is not None and not 0 <= rule.frame_id <= 0x7FF):
            raise ConfigError(f"{where}: bits >= 1, rate_hz > 0 and frame_id in 0..0x7FF")
        rules.append(rule)
    return tuple(rules)


def load_rules(path: str, codec: Codec | None = None) -> tuple[Rule, ...]:
    """Rules from a TOML file of ``[[bus_fault]]`` tables (a scenario file works too)."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: rules file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from None
    return parse_rules(data.get("bus_fault", []), path, codec)


@dataclass
class InjectorStats:
    forwarded: dict = field(default_factory=lambda: {"to_ecu": 0, "to_plant": 0})
    injected: int = 0
    applied: list = field(default_factory=list)      # per rule: frames it acted on


class Injector:
    """The rules engine: ``process`` one frame from one side, get what to send where."""

    def __init__(self, rules: tuple[Rule, ...], codec: Codec, seed: int = 0) -> None:
        self.rules, self.codec = rules, codec
        self.Ts = codec.cycle_s("WheelSpeed")
        self.rngs = [random.Random(f"{seed}:{n}") for n in range(len(rules))]
        self.by_id = {spec.frame_id: name for name, spec in codec.frames.items()}
        self.natural = {name: ("to_plant" if spec.sender == "ABS_ECU" else "to_ecu")
                        for name, spec in codec.frames.items()}
        self.ws_id = codec.frames["WheelSpeed"].frame_id
        self.ws_count = 0
        self.last_good: dict[str, can.Message] = {}
        self.history: dict[str, deque] = {n: deque(maxlen=1024) for n in codec.frames}
        self.held: list[tuple[int, str, can.Message]] = []   # (release cycle, direction, frame)
        self.stats = InjectorStats(applied=[0] * len(rules))

    def time_s(self, name: str | None, direction: str) -> float:
        cycle = self.ws_count if direction == "to_ecu" else max(self.ws_count - 1, 0)
        return cycle * self.Ts

    def process(self, msg: can.Message, direction: str) -> list[tuple[str, can.Message]]:
        """One frame arriving for ``direction``: the (direction, frame) list to send now."""
        out: list[tuple[str, can.Message]] = []
        name = self.by_id.get(msg.arbitration_id) if not msg.is_extended_id else None
        t = self.time_s(name, direction)
        if name == "WheelSpeed" and direction == "to_ecu":
            out += self._release()
            out += self._flood(t)
        frames = [msg]
        if name is not None:
            for n, rule in enumerate(self.rules):
                if rule.frame != name or (rule.direction or self.natural[name]) != direction \
                        or not rule.active(t) or rule.action == "flood":
                    continue
                if rule.probability < 1.0 and self.rngs[n].random() >= rule.probability:
                    continue
                self.stats.applied[n] += 1
                frames = [f for frame in frames for f in self._apply(rule, n, name, frame, direction)]
            self.history[name].append(msg)
            if not any(r.frame == name and r.active(t) for r in self.rules):
                self.last_good[name] = msg
        out += [(direction, f) for f in frames]
        if name == "WheelSpeed" and direction == "to_ecu":
            self.ws_count += 1
        return out

    def _apply(self, rule: Rule, n: int, name: str, msg: can.Message, direction: str) -> list:
        action = rule.action
        if action == "drop":
            return []
        if action == "delay":
            cycles = rule.delay_cycles or max(1, round(rule.delay_s / self.Ts))
            self.held.append((self.ws_count + cycles, direction, msg))
            return []
        if action == "freeze":
            good = self.last_good.get(name)
            if good is None:
                return [msg]
            if rule.keep_e2e is False:
                return [self._copy(good)]
            values = self._decode(good)
            return [self.codec.encode(name, values, self._counter(msg))]
        if action in ("offset", "set"):
            values = self._decode(msg)
            values[rule.signal] = (values[rule.signal] + rule.value) if action == "offset" else rule.value
            fresh = self.codec.encode(name, values, self._counter(msg))
            if rule.keep_e2e is False:
                data = bytearray(fresh.data)
                data[0] = msg.data[0]                       # the old CRC: a corrupted line
                fresh = self._copy(fresh, data)
            return [fresh]
        if action == "corrupt":
            data = bytearray(msg.data)
            rng = self.rngs[n]
            for _ in range(rule.bits):
                bit = rng.randrange(8 * len(data))
                data[bit // 8] ^= 1 << (bit % 8)
            return [self._copy(msg, data)]
        if action == "replay":
            back = rule.delay_cycles or 50
            history = self.history[name]
            old = history[-back] if len(history) >= back else None
            if old is None:
                return [msg]
            self.stats.injected += 1
            return [msg, self._copy(old)]
        if action == "spoof":
            values = self._decode(msg)
            values[rule.signal] = rule.value
            counter = (self._counter(msg) + 1) % COUNTER_MODULO
            fake = self.codec.encode(name, values, counter)
            if not rule.keep_e2e:                      # a foreign node does not know the data ID
                data = bytearray(fake.data)
                e2e_p01_protect(data, self.codec.frames[name].data_id ^ 0x5A5A,
                                data_id_mode=E2E_P01_DATAID_BOTH, length=len(data),
                                increment_counter=False)
                fake = self._copy(fake, data)
            self.stats.injected += 1
            return [msg, fake]
        return [msg]

    def _flood(self, t: float) -> list:
        out = []
        for n, rule in enumerate(self.rules):
            if rule.action != "flood" or not rule.active(t):
                continue
            rng = self.rngs[n]
            frame_id = rule.frame_id if rule.frame_id is not None else self.codec.frames[rule.frame].frame_id
            count = rule.rate_hz * self.Ts
            count = int(count) + (1 if rng.random() < count - int(count) else 0)
            for _ in range(count):
                dlc = rng.randrange(9)
                out.append((rule.direction or self.natural[rule.frame],
                            can.Message(arbitration_id=frame_id, is_extended_id=False, dlc=dlc,
                                        data=bytes(rng.randrange(256) for _ in range(dlc)))))
            self.stats.applied[n] += count
            self.stats.injected += count
        return out

    def _release(self) -> list:
        due = [(d, m) for c, d, m in self.held if c <= self.ws_count]
        self.held = [h for h in self.held if h[0] > self.ws_count]
        return due

    def _decode(self, msg: can.Message) -> dict:
        message = self.codec.db.get_message_by_frame_id(msg.arbitration_id)
        values = message.decode(bytes(msg.data), decode_choices=False, scaling=True)
        values.pop("CRC", None)
        values.pop("Counter", None)
        return values

    def _counter(self, msg: can.Message) -> int:
        return msg.data[1] & 0x0F if len(msg.data) > 1 else 0

    @staticmethod
    def _copy(msg: can.Message, data: bytes | bytearray | None = None) -> can.Message:
        payload = bytes(msg.data if data is None else data)
        return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                           dlc=len(payload), data=payload)

    def summary(self) -> dict:
        return {"forwarded": self.stats.forwarded, "injected": self.stats.injected,
                "rules": [{**{k: v for k, v in asdict(r).items() if v is not None}, "applied": a}
                          for r, a in zip(self.rules, self.stats.applied)]}


class Gateway:
    """The injector as a node: two buses, one loop, frames in arrival order."""

    def __init__(self, ecu_bus: can.BusABC, plant_bus: can.BusABC, injector: Injector) -> None:
        self.buses = {"to_plant": ecu_bus, "to_ecu": plant_bus}      # where a frame comes from
        self.targets = {"to_plant": plant_bus, "to_ecu": ecu_bus}
        self.injector = injector
        self.send_errors = 0

    def run(self, should_stop) -> None:
        filenos = {}
        for direction, bus in self.buses.items():
            try:
                filenos[bus.fileno()] = direction
            except (NotImplementedError, AttributeError):
                filenos = {}
                break
        while not should_stop():
            if filenos:
                ready, _, _ = select.select(list(filenos), [], [], 0.05)
                directions = [filenos[fd] for fd in ready]
            else:
                directions = list(self.buses)
            for direction in directions:
                while True:
                    try:
                        msg = self.buses[direction].recv(timeout=0.0 if filenos else 0.001)
                    except can.CanError:
                        break
                    if msg is None:
                        break
                    for target, frame in self.injector.process(msg, direction):
                        try:
                            self.targets[target].send(frame)
                            self.injector.stats.forwarded[target] += 1
                        except can.CanError:
                            self.send_errors += 1


def build_parser(prog: str = "abs-sim inject") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description="Fault-injecting gateway between the "
                                     "ECU's bus and the plant's: forwards every frame both ways, "
                                     "applies [[bus_fault]] rules. Runs until SIGINT/SIGTERM.")
    add_inject_arguments(parser)
    return parser


def add_inject_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("rules", help="TOML file with [[bus_fault]] tables (a scenario works)")
    parser.add_argument("--ecu-interface", help="python-can interface of the ECU's segment "
                        "(default: udp_loopback, or CAN_INTERFACE / ~/.canrc)")
    parser.add_argument("--ecu-channel", help="its channel, e.g. vcan0")
    parser.add_argument("--plant-interface", help="python-can interface of the plant's segment")
    parser.add_argument("--plant-channel", help="its channel, e.g. vcan1")
    parser.add_argument("--bitrate", type=int, help="nominal bitrate of both, bit/s (hardware)")
    parser.add_argument("--seed", type=int, default=0, help="for rules with a probability")
    parser.add_argument("--dbc", help="bus contract (default: the bundled dbc/abs.dbc)")
    parser.add_argument("--stats", help="write what each rule did as JSON here on exit")


def inject_main(ns: argparse.Namespace) -> int:
    codec = Codec(ns.dbc)
    rules = load_rules(ns.rules, codec)
    if ns.ecu_channel == ns.plant_channel and ns.ecu_interface == ns.plant_interface:
        raise ConfigError("--ecu-channel and --plant-channel: the two segments must differ")
    stop = StopFlag()
    ecu_bus = open_bus(BusSpec(ns.ecu_interface, ns.ecu_channel, ns.bitrate))
    try:
        plant_bus = open_bus(BusSpec(ns.plant_interface, ns.plant_channel, ns.bitrate))
    except Exception:
        ecu_bus.shutdown()
        raise
    injector = Injector(rules, codec, ns.seed)
    print(f"abs-sim inject: {len(rules)} rule(s) between {ecu_bus.channel_info} (ECU) and "
          f"{plant_bus.channel_info} (plant)", file=sys.stderr, flush=True)
    try:
        Gateway(ecu_bus, plant_bus, injector).run(stop)
    finally:
        ecu_bus.shutdown()
        plant_bus.shutdown()
        if ns.stats:
            Path(ns.stats).write_text(json.dumps(injector.summary(), indent=2) + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    return run_main("abs-sim inject", lambda: inject_main(ns))


if __name__ == "__main__":
    sys.exit(main())
