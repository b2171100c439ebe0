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
            re-encoded with the current counter and freshness and signed (a stuck sensor that
            still signs: the gateway needs the bus key), without it the old bytes as they
            were (a replay)
  offset    ``signal`` + ``value``; ``set``: ``signal`` = ``value``; re-encoded with a valid
            counter and signature (``keep_e2e``, a faulty sender: needs the key) or keeping
            the old CRC or MAC bytes (a corrupted line)
  corrupt   ``bits`` random bit flips in the raw payload
  replay    forwarded, and the same frame from ``delay_cycles`` (default 50) cycles earlier
            sent again after it
  spoof     forwarded, and a foreign node's frame of that ID after it, with ``signal`` =
            ``value`` and the next counter and freshness: an authenticated frame signed with a
            key of the attacker's own (it never has the bus key); an E2E frame with a CRC over
            the wrong data ID unless ``keep_e2e`` (E2E is public: that one passes)

Without the bus key (``Injector(..., codec)`` whose codec has none) the rules that re-sign
sign with a foreign key: their frames fail the MAC like any forgery.
  flood     a babbling node: ``rate_hz`` frames a second of random bytes at the frame's ID
            (or ``frame_id``), towards ``direction``. (udp_loopback has no arbitration: a flood
            loads the receivers' gates but cannot starve other frames; use drop for that.)

Three ways to use it, one implementation: ``[[bus_fault]]`` tables in a scenario (the harness
puts the gateway, abs_bench.gateway, between the nodes), ``abs-sim inject`` between two real
buses, and the :class:`Injector` API (with the ``abs_sim`` pytest fixture). The rules' schema
is the scenario's (abs_bench.scenario.Rule).
"""

from __future__ import annotations

import copy
import os
import random
from collections import deque
from dataclasses import dataclass, field

import can
import msgspec
from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_protect

from abs_common.codec import Codec
from abs_common.freshness import join
from abs_common.secoc import Authenticator, nearest

from .scenario import Rule

@dataclass
class InjectorStats:
    forwarded: dict = field(default_factory=lambda: {"to_ecu": 0, "to_plant": 0})
    injected: int = 0
    unreadable: int = 0                              # frames a rule could not read: forwarded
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
        self.foreign = copy.copy(codec)              # what a node without the key signs with
        self.foreign.auth = Authenticator(os.urandom(16))
        self.signer = codec if codec.auth is not None else self.foreign
        self.fv_ref: dict[str, int] = {}              # newest message counter per sender
        self.trip = 0                                 # the newest trip counter seen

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
        frames, extra = [msg], []
        if name is not None:
            self._track(name, msg)
            for n, rule in enumerate(self.rules):
                if rule.frame != name or (rule.direction or self.natural[name]) != direction \
                        or not rule.active(t) or rule.action == "flood":
                    continue
                if rule.probability < 1.0 and self.rngs[n].random() >= rule.probability:
                    continue
                self.stats.applied[n] += 1
                # the next rule acts on the frame as this one forwards it; what a rule injects
                # besides (a replay's old frame, a spoof) goes out as it is: 64 replay rules
                # add 64 frames, not 2^64
                done = self._apply_safely(rule, n, name, frames[0], direction)
                frames, extra = done[:1], extra + done[1:]
                if not frames:
                    break
            self.history[name].append(msg)
            if not any(r.frame == name and r.active(t) for r in self.rules):
                self.last_good[name] = msg
        out += [(direction, f) for f in frames + extra]
        if name == "WheelSpeed" and direction == "to_ecu":
            self.ws_count += 1
        return out

    def _apply_safely(self, rule: Rule, n: int, name: str, msg: can.Message, direction: str) -> list:
        """The rule on one frame. A frame the rule cannot read (a wrong length, bytes that do
        not decode) is forwarded as it came, counted in ``unreadable``: the gateway survives
        any frame."""
        if rule.action not in ("drop", "delay", "corrupt", "replay") and \
                len(msg.data) != self.codec.frames[name].dlc:
            self.stats.unreadable += 1
            return [msg]
        try:
            return self._apply(rule, n, name, msg, direction)
        except Exception:
            self.stats.unreadable += 1
            return [msg]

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
            return [self.signer.encode(name, values, self._counter(msg))]
        if action in ("offset", "set"):
            values = self._decode(msg)
            values[rule.signal] = (values[rule.signal] + rule.value) if action == "offset" else rule.value
            fresh = self.signer.encode(name, values, self._counter(msg))
            if rule.keep_e2e is False:                      # the old CRC or MAC: a corrupted line
                spec = self.codec.frames[name]
                data = bytearray(fresh.data)
                if spec.auth:
                    data[spec.mac_offset:] = msg.data[spec.mac_offset:]
                else:
                    data[0] = msg.data[0]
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
            fake = self.foreign.encode(name, values, self._counter(msg) + 1)
            if not rule.keep_e2e and not self.codec.frames[name].auth:   # nor the data ID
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
        for field_name in ("CRC", "Counter", "FreshnessHigh", "MAC"):
            values.pop(field_name, None)
        return values

    def _track(self, name: str, msg: can.Message) -> None:
        """The bus's freshness as far as a gateway sees it: the trip counter of the newest
        FreshnessSync, the newest message counter per sender in it."""
        spec = self.codec.frames[name]
        if not spec.auth or len(msg.data) != spec.dlc:
            return
        if spec.sync:
            if name == "FreshnessSync":
                trip = int.from_bytes(bytes(msg.data[1:5]), "little")
                if trip > self.trip:
                    self.trip, self.fv_ref = trip, {}
            return
        truncated = self.codec.truncated_fv(spec, bytes(msg.data))
        ref = self.fv_ref.get(spec.sender, -1)
        self.fv_ref[spec.sender] = max(ref, nearest(truncated, spec.fv_modulus, ref))

    def _counter(self, msg: can.Message) -> int:
        """The frame's full freshness value (authenticated) or its E2E counter."""
        spec = self.codec.frames[self.by_id[msg.arbitration_id]]
        if len(msg.data) != spec.dlc:
            return 0
        truncated = self.codec.truncated_fv(spec, bytes(msg.data)) if spec.auth else msg.data[1] & 0x0F
        if not spec.auth:
            return truncated
        return join(self.trip, nearest(truncated, spec.fv_modulus, self.fv_ref.get(spec.sender, -1)))

    @staticmethod
    def _copy(msg: can.Message, data: bytes | bytearray | None = None) -> can.Message:
        payload = bytes(msg.data if data is None else data)
        return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                           dlc=len(payload), data=payload)

    def summary(self) -> dict:
        return {"forwarded": self.stats.forwarded, "injected": self.stats.injected,
                "unreadable": self.stats.unreadable,
                "rules": [{**{k: v for k, v in msgspec.structs.asdict(r).items() if v is not None},
                           "applied": a}
                          for r, a in zip(self.rules, self.stats.applied)]}


