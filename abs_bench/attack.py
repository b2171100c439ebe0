"""A hostile node that knows only the DBC and the bus: what it forges, nobody may act on.

It listens to the bus, keeps every frame it hears, and each time it hears a frame it attacks
that frame's ID (at most ``--rate`` attacks a second in all), cycling through:

  replay     a frame of that ID recorded ``--replay-age`` frames earlier, byte for byte
  counter    the newest frame with the payload changed to ``--value`` (the DBC's encoding) and
             the counter advanced by one, MAC or CRC bytes kept
  random     the payload changed, the counter advanced, random MAC bytes
  e2e        for frames with a CRC: a correct E2E P01 CRC over the changed payload (E2E is
             public: this one an E2E-only receiver takes)

With ``--flood HZ`` it also babbles: HZ frames a second of random bytes of the right length
at ``--flood-frame``'s ID (default WheelSpeed). With ``--takeover`` it also sends its own TorqueCommand sequence (counter 0, 1, 2 ...) at the
frame's cycle once it has not heard a TorqueCommand for 50 ms: the ECU is gone, and it tries
to command the brakes. On SIGINT/SIGTERM it prints what it sent as JSON.

    abs-sim attack --channel 239.1.2.3:4000 --frames WheelSpeed TorqueCommand

It imports nothing of the project but the udp_loopback transport: an attacker has the DBC,
not our code.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import sys
import time
from collections import defaultdict, deque
from pathlib import Path

import can
import cantools
from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_protect

from abs_common.loopback import UdpLoopbackBus  # the transport only
from dbc import DBC_PATH

DESCRIPTION = __doc__.split("\n\n")[0]

TARGET_VALUES = {"WheelOmega": 0.0, "VehicleSpeed": 40.0, "HydraulicTorqueRequest": 2999.0,
                 "MotorTorqueRequest": 0.0, "HydraulicTorque": 0.0, "DriverBrakeDemand": 0.0}


class Attacker:
    def __init__(self, db, frames: list[str], rate_hz: float, replay_age: int, seed: int) -> None:
        self.db = db
        self.targets = {db.get_message_by_name(n).frame_id: db.get_message_by_name(n) for n in frames}
        self.period_s = 1.0 / rate_hz
        self.replay_age = replay_age
        self.rng = random.Random(seed)
        self.heard: dict[int, deque] = defaultdict(lambda: deque(maxlen=4096))
        self.sent: dict[str, int] = defaultdict(int)
        self.next_attack = 0.0
        self.kind = 0

    def forge(self, message, newest: bytes) -> tuple[str, bytes] | None:
        kinds = ["replay", "counter", "random"] + (["e2e"] if "CRC" in message.signal_tree else [])
        kind = kinds[self.kind % len(kinds)]
        self.kind += 1
        history = self.heard[message.frame_id]
        if kind == "replay":
            if len(history) <= self.replay_age:
                return None
            return kind, history[-1 - self.replay_age]
        values = message.decode(newest, decode_choices=False)
        for name in values:
            if name in TARGET_VALUES:
                values[name] = TARGET_VALUES[name]
        values["Counter"] = (values["Counter"] + 1) % 15
        data = bytearray(message.encode(values, strict=False))
        mac = message.signal_tree and "MAC" in message.signal_tree
        if kind == "random" and mac:
            data[-3:] = bytes(self.rng.randrange(256) for _ in range(3))
        elif kind == "counter" and mac:
            data[-3:] = newest[-3:]
        elif "CRC" in message.signal_tree:
            if kind == "e2e":
                data_id = int(message.dbc.attributes["E2EDataID"].value)
                e2e_p01_protect(data, data_id, data_id_mode=E2E_P01_DATAID_BOTH,
                                length=len(data), increment_counter=False)
            else:
                data[0] = newest[0]
        return kind, bytes(data)

    def on_frame(self, bus: can.BusABC, msg: can.Message, now: float) -> None:
        self.heard[msg.arbitration_id].append(bytes(msg.data))
        message = self.targets.get(msg.arbitration_id)
        if message is None or now < self.next_attack or len(msg.data) != message.length:
            return
        self.next_attack = now + self.period_s
        try:
            forged = self.forge(message, bytes(msg.data))
        except Exception:
            return
        if forged is not None:
            kind, data = forged
            self._send(bus, message, data, kind)

    def takeover(self, bus: can.BusABC, counter: int) -> None:
        message = self.db.get_message_by_name("TorqueCommand")
        values = {s.name: 0 for s in message.signals}
        values.update(Counter=counter % 15, SyncCounter=counter % 15, CommandMode=2,
                      HydraulicTorqueRequest=TARGET_VALUES["HydraulicTorqueRequest"])
        data = bytearray(message.encode(values, strict=False))
        data[-3:] = bytes(self.rng.randrange(256) for _ in range(3))
        self._send(bus, message, bytes(data), "takeover")

    def _send(self, bus, message, data: bytes, kind: str) -> None:
        try:
            bus.send(can.Message(arbitration_id=message.frame_id, is_extended_id=False, data=data))
            self.sent[f"{message.name}:{kind}"] += 1
        except can.CanError:
            self.sent["send_errors"] += 1


def add_attack_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--channel", required=True, help="udp_loopback channel GROUP:PORT")
    parser.add_argument("--dbc", default=str(DBC_PATH), help="the bus contract it attacks")
    parser.add_argument("--frames", nargs="+", default=["WheelSpeed", "TorqueCommand"],
                        help="the frames whose IDs it attacks")
    parser.add_argument("--rate", type=float, default=250.0, help="attacks per second in all")
    parser.add_argument("--replay-age", type=int, default=50, help="replay: frames back")
    parser.add_argument("--takeover", action="store_true",
                        help="send its own TorqueCommands once the ECU's stop for 50 ms")
    parser.add_argument("--flood", type=float, default=0.0, metavar="HZ",
                        help="also babble random frames at this rate")
    parser.add_argument("--flood-frame", default="WheelSpeed", help="the ID it floods")
    parser.add_argument("--seed", type=int, default=0, help="seed of its random choices")
    parser.add_argument("--stats", help="write the counts here as JSON on exit")


def attack_main(ns: argparse.Namespace) -> int:
    db = cantools.database.load_file(ns.dbc)
    attacker = Attacker(db, ns.frames, ns.rate, ns.replay_age, ns.seed)
    stop = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.append(1))
    bus = UdpLoopbackBus(channel=ns.channel)
    print(f"abs-sim attack: listening on udp_loopback {ns.channel}", file=sys.stderr, flush=True)
    command_id = db.get_message_by_name("TorqueCommand").frame_id
    last_command = time.monotonic()
    next_takeover, counter = 0.0, 0
    flood = db.get_message_by_name(ns.flood_frame)
    next_flood = time.monotonic()
    try:
        while not stop:
            msg = bus.recv(timeout=0.0005 if ns.flood else 0.001)
            now = time.monotonic()
            while ns.flood and now >= next_flood:
                attacker._send(bus, flood, bytes(attacker.rng.randrange(256) for _ in range(flood.length)),
                               "flood")
                next_flood += 1.0 / ns.flood
            if msg is not None:
                if msg.arbitration_id == command_id:
                    last_command = now
                attacker.on_frame(bus, msg, now)
            if ns.takeover and now - last_command > 0.05 and now >= next_takeover:
                attacker.takeover(bus, counter)
                counter += 1
                next_takeover = now + 0.002
    finally:
        bus.shutdown()
        text = json.dumps(dict(attacker.sent), indent=2, sort_keys=True)
        if ns.stats:
            Path(ns.stats).write_text(text + "\n")
        print(text, flush=True)
    sys.stdout.flush()
    os._exit(0)          # at once: nothing of the run it attacked may wait on this process
