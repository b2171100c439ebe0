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
puts the gateway, abs_bench.gateway, between the nodes), ``abs-sim inject`` between two real
buses, and the :class:`Injector` API (with the ``abs_sim`` pytest fixture). The rules' schema
is the scenario's (abs_bench.scenario.Rule).
"""

from __future__ import annotations

import random
from collections import deque
from dataclasses import dataclass, field

import can
import msgspec
from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_protect

from abs_common.codec import COUNTER_MODULO, Codec

from .scenario import Rule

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
                "rules": [{**{k: v for k, v in msgspec.structs.asdict(r).items() if v is not None},
                           "applied": a}
                          for r, a in zip(self.rules, self.stats.applied)]}


