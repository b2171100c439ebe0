"""``abs-sim watch``: a live view of a bus, decoded through the DBC, refreshed 4 times a second.

Attach it to any bus (``--channel GROUP:PORT`` for a udp_loopback run, or ``--interface`` and
``--channel`` for an adapter or vcan): it shows the vehicle and wheel speed, the ECU's slip and
fault estimates and mode, the torque requests, frames per second and rejected frames per ID,
and the bus load. Every frame goes through the receive gate of the node that would receive
it, so "rejected" is what that node would drop; with the bus key (``--key-file`` or
``ABS_SECOC_KEY``) that includes MAC and freshness failures, without one the MACs are not
checked (SecOC does not encrypt: everything still decodes). Ctrl-C or ``--duration`` ends it;
without a terminal it prints the last screen as text.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter, deque

import can
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table

from abs_common import freshness, secoc
from abs_common.busopen import add_bus_arguments, open_bus, spec_from_args
from abs_common.cli import EXIT_OK, number, StopFlag, tool_main
from abs_common.codec import Codec, frame_bits_worst_case
from abs_common.contract import ECU_MODES
from abs_common.errors import ConfigError, FrameError
from abs_common.gate import ReceiveGate
from abs_common.stats import FrameStats

DESCRIPTION = __doc__.split("\n\n")[0]


class Watch:
    """What the screen shows, from the frames seen (pure of the terminal: tests feed it)."""

    def __init__(self, codec: Codec, bitrate: int, window_s: float = 1.0) -> None:
        self.codec, self.bitrate, self.window_s = codec, bitrate, window_s
        self.names = {spec.frame_id: name for name, spec in codec.frames.items()}
        self.authenticated = codec.auth is not None
        self.stats = {"ABS_ECU": FrameStats(), "PLANT": FrameStats()}
        self.gates = {node: ReceiveGate(codec, node, codec.cycle_s("WheelSpeed"), st)
                      for node, st in self.stats.items()} if self.authenticated else {}
        self.trips = freshness.Observer(codec)
        self.receiver = {name: next(iter(m.receivers), "") for name, m in
                         ((m.name, m) for m in codec.db.messages)}
        self.latest: dict[str, dict] = {}
        self.seen: deque[tuple[float, str, int]] = deque()
        self.rejected: Counter = Counter()
        self.total = 0

    def frame(self, msg: can.Message, now: float) -> None:
        name = self.names.get(msg.arbitration_id) if not msg.is_extended_id else None
        label = name or f"0x{msg.arbitration_id:X}"
        self.total += 1
        self.seen.append((now, label, frame_bits_worst_case(min(len(msg.data), 8), msg.is_extended_id)))
        while self.seen and self.seen[0][0] < now - self.window_s:
            self.seen.popleft()
        if name is None:
            self.rejected[label] += 1
            return
        if self.authenticated and self.codec.frames[name].sync:   # freshness management
            if self.trips.is_sync(msg):                            # follow the trip
                if self.trips.on_sync(msg):
                    for gate in self.gates.values():
                        gate.freshness.new_trip(self.trips.trip)
            elif len(msg.data) != 8 or not self.codec.authentic(self.codec.frames[name], bytes(msg.data), 0):
                self.rejected[label] += 1                          # a request that fails
            return
        if self.authenticated:
            gate = self.gates.get(self.receiver[name])
            before = gate.stats.rejected if gate else 0
            decoded = gate.receive(msg) if gate else None
            if gate is not None and gate.stats.rejected > before:
                self.rejected[label] += 1
            if decoded is not None:
                self.latest[name] = decoded.values
            return
        try:
            self.latest[name] = self.codec.decode(msg).values
        except FrameError:
            self.rejected[label] += 1

    def rates(self) -> Counter:
        return Counter(label for _, label, _ in self.seen)

    def load(self) -> float:
        return sum(bits for _, _, bits in self.seen) / self.window_s / self.bitrate

    def value(self, frame: str, signal: str, fmt: str = ".2f") -> str:
        v = self.latest.get(frame, {}).get(signal)
        return "-" if v is None else format(v, fmt)

    def render(self) -> Group:
        state = Table(title="abs-sim watch", show_header=False, expand=False)
        state.add_column("quantity")
        state.add_column("value", justify="right")
        mode = self.latest.get("EcuStatus", {}).get("EcuMode")
        rows = [("vehicle speed (m/s)", self.value("VehicleSpeed", "VehicleSpeed")),
                ("wheel speed (rad/s)", self.value("WheelSpeed", "WheelOmega")),
                ("slip (ECU)", self.value("EcuStatus", "SlipEstimate", ".3f")),
                ("ECU mode", ECU_MODES.get(int(mode), "?") if mode is not None else "-"),
                ("hydraulic request (N m)", self.value("TorqueCommand", "HydraulicTorqueRequest", ".0f")),
                ("motor request (N m)", self.value("TorqueCommand", "MotorTorqueRequest", ".0f")),
                ("f_ah_hat (N m)", self.value("EcuStatus", "HydraulicFaultEstimate", "+.0f")),
                ("f_sv_hat (m/s)", self.value("EcuStatus", "SpeedSensorFaultEstimate", "+.2f")),
                ("bus load", f"{self.load():.1%} of {self.bitrate / 1e3:g} kbit/s"),
                ("MACs", "checked (key given)" if self.authenticated else "not checked (no key)")]
        for row in rows:
            state.add_row(*row)
        frames = Table(title=f"frames ({self.total} seen)")
        for column in ("frame", "frames/s", "rejected"):
            frames.add_column(column, justify="right" if column != "frame" else "left")
        rates = self.rates()
        def order(label: str) -> tuple:          # the control loop's frames first
            spec = self.codec.frames.get(label)
            return (spec is None, spec is not None and spec.sync, label)

        for label in sorted(set(rates) | set(self.rejected), key=order):
            frames.add_row(label, f"{rates[label] / self.window_s:.0f}", str(self.rejected[label]))
        return Group(state, frames)


def add_watch_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--key-file", metavar="FILE",
                        help=f"the bus key, to check MACs (default: ${secoc.KEY_ENV}; none: decode only)")
    parser.add_argument("--dbc", help="bus contract (default: the bundled dbc/abs.dbc)")
    parser.add_argument("--duration", type=number(0.0, 1e7, open_low=True), metavar="S",
                        help="stop after S seconds")
    add_bus_arguments(parser)


def watch_main(ns: argparse.Namespace) -> int:
    codec = Codec(ns.dbc, key=secoc.optional_key(ns.key_file))
    spec = spec_from_args(ns)
    if not spec.channel and not spec.interface:
        raise ConfigError("--channel: name the bus to watch (GROUP:PORT for udp_loopback)")
    bus = open_bus(spec, default_bitrate=codec.bitrate)
    view = Watch(codec, spec.bitrate or codec.bitrate)
    stop = StopFlag()
    console = Console()
    end = time.monotonic() + ns.duration if ns.duration else None
    try:
        with Live(view.render(), console=console, refresh_per_second=4, transient=False,
                  auto_refresh=console.is_terminal) as live:
            next_draw = 0.0
            while not stop() and (end is None or time.monotonic() < end):
                msg = bus.recv(0.05)
                now = time.monotonic()
                if msg is not None:
                    view.frame(msg, now)
                if now >= next_draw:
                    live.update(view.render())
                    next_draw = now + 0.25
            live.update(view.render())
    finally:
        bus.shutdown()
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    return tool_main("abs-sim watch", DESCRIPTION, add_watch_arguments, watch_main, argv)


if __name__ == "__main__":
    sys.exit(main())
