"""The fault-injecting gateway as a node: two buses, one loop, frames in arrival order, the
rules engine (abs_bench.injector) deciding what goes where. ``abs-sim inject`` runs it between
two real buses until SIGINT/SIGTERM; the harness starts it between the ECU's segment and the
plant's for a scenario with ``[[bus_fault]]`` tables."""

from __future__ import annotations

import argparse
import json
import select
import sys
from pathlib import Path

import can

from abs_common import secoc
from abs_common.busopen import add_bus_arguments, open_bus, spec_from_args
from abs_common.cli import EXIT_OK, StopFlag, number, tool_main
from abs_common.codec import Codec
from abs_common.errors import ConfigError

from .injector import Injector
from .scenario import load_rules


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
                select.select(list(filenos), [], [], 0.05)
            # one frame from each side in turn until neither has one: a flood on one side
            # delays the other by at most one frame per frame of its own, never starves it
            moved = True
            while moved:
                moved = False
                for direction in self.buses:
                    msg = self._take(direction, 0.0 if filenos else 0.001)
                    if msg is not None:
                        self.forward(msg, direction)
                        moved = True

    def _take(self, direction: str, timeout: float) -> can.Message | None:
        try:
            return self.buses[direction].recv(timeout=timeout)
        except can.CanError:
            return None

    def forward(self, msg: can.Message, direction: str) -> None:
        for target, frame in self.injector.process(msg, direction):
            try:
                self.targets[target].send(frame)
                self.injector.stats.forwarded[target] += 1
            except can.CanError:
                self.send_errors += 1


DESCRIPTION = ("Fault-injecting gateway between the ECU's bus and the plant's: forwards every "
               "frame both ways, applies [[bus_fault]] rules. Runs until SIGINT/SIGTERM.")


def add_inject_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("rules", help="TOML file with [[bus_fault]] tables (a scenario works)")
    add_bus_arguments(parser, "ecu")
    add_bus_arguments(parser, "plant")
    parser.add_argument("--seed", type=number(0, 2**63, integer=True), default=0,
                        help="for rules with a probability")
    parser.add_argument("--dbc", help="bus contract (default: the bundled dbc/abs.dbc)")
    parser.add_argument("--stats", help="write what each rule did as JSON here on exit")
    parser.add_argument("--key-file", metavar="FILE", help="the bus key, for rules that model a "
                        f"sender's own faults (default: ${secoc.KEY_ENV}; none: they cannot sign)")


def inject_main(ns: argparse.Namespace) -> int:
    # a key only models a faulty sender that still signs (freeze/offset/set with keep_e2e);
    # without one those rules forward frames that fail their MAC, like any foreign node's
    codec = Codec(ns.dbc, key=secoc.optional_key(ns.key_file))
    rules = load_rules(ns.rules, codec)
    ecu_spec, plant_spec = spec_from_args(ns, "ecu"), spec_from_args(ns, "plant")
    if ecu_spec.channel == plant_spec.channel and ecu_spec.interface == plant_spec.interface:
        raise ConfigError("--ecu-channel and --plant-channel: the two segments must differ")
    stop = StopFlag()
    ecu_bus = open_bus(ecu_spec, default_bitrate=codec.bitrate)
    try:
        plant_bus = open_bus(plant_spec, default_bitrate=codec.bitrate)
    except Exception:
        ecu_bus.shutdown()
        raise
    injector = Injector(rules, codec, ns.seed)
    print(f"abs-sim inject: {len(rules)} rule(s) between {ecu_spec.describe(ecu_bus)} (ECU) and "
          f"{plant_spec.describe(plant_bus)} (plant)", file=sys.stderr, flush=True)
    try:
        Gateway(ecu_bus, plant_bus, injector).run(stop)
    finally:
        ecu_bus.shutdown()
        plant_bus.shutdown()
        if ns.stats:
            try:
                Path(ns.stats).write_text(json.dumps(injector.summary(), indent=2) + "\n")
            except OSError as error:
                print(f"abs-sim inject: warning: --stats {ns.stats}: {error.strerror or error}",
                      file=sys.stderr)
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    return tool_main("abs-sim inject", DESCRIPTION, add_inject_arguments, inject_main, argv)


if __name__ == "__main__":
    sys.exit(main())
