"""``abs-ecu``: the ECU node on any python-can bus."""

from __future__ import annotations

import argparse
import json

import can
import sys
from dataclasses import replace
from pathlib import Path

from abs_common.busopen import add_bus_arguments, open_bus, spec_from_args
from abs_common.cli import StopFlag, run_main
from abs_common.codec import Codec
from abs_common.errors import ConfigError

from .core import MODE_NAMES
from .node import EcuNode
from .params import EcuParams, SmcParams

AVAILABLE_CONTROLLERS = ("smc", "aftsmc")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="abs-ecu", description="Regenerative ABS ECU node. "
                                     "Runs until SIGINT/SIGTERM.")
    add_bus_arguments(parser)
    parser.add_argument("--controller", default="smc", choices=("smc", "aftsmc"))
    parser.add_argument("--slip-setpoint", type=float, default=0.2)
    parser.add_argument("--smc-k", type=float, default=SmcParams().k, help="error gain k, eq (14)")
    parser.add_argument("--smc-epsilon", type=float, default=SmcParams().eps,
                        help="sliding gain epsilon, eq (14)")
    parser.add_argument("--dbc", help="bus contract (default: the bundled dbc/abs.dbc)")
    parser.add_argument("--schedule", choices=("frame", "clock"), default="frame",
                        help="frame: a step per WheelSpeed frame (lockstep, default); clock: a "
                        "step every Ts on the ECU's own clock (real time)")
    parser.add_argument("--clock-spin-us", type=float, default=1000.0, metavar="US",
                        help="clock schedule: spin this long before each release instead of "
                        "sleeping (exact periods; costs that much CPU per period)")
    parser.add_argument("--log", help="record every frame the ECU sends and hears (.asc, .blf, "
                        ".log, .csv ... as python-can's Logger writes them)")
    parser.add_argument("--stats", help="write frame counts and timing as JSON here on exit")
    parser.add_argument("--quiet", action="store_true", help="no status lines")
    return parser


def params_from_args(ns: argparse.Namespace, codec: Codec) -> EcuParams:
    if ns.controller not in AVAILABLE_CONTROLLERS:
        raise ConfigError(f"--controller {ns.controller}: not available yet")
    if not 0.0 < ns.slip_setpoint < 0.9:
        raise ConfigError(f"--slip-setpoint {ns.slip_setpoint}: must be in (0, 0.9)")
    if not ns.smc_k > 0.0 or not ns.smc_epsilon >= 0.0:
        raise ConfigError(f"--smc-k {ns.smc_k} / --smc-epsilon {ns.smc_epsilon}: need k > 0, epsilon >= 0")
    Ts = codec.cycle_s("TorqueCommand")
    if abs(codec.cycle_s("WheelSpeed") - Ts) > 1e-12:
        raise ConfigError(f"{codec.path}: WheelSpeed and TorqueCommand cycle times differ")
    return EcuParams(Ts_s=Ts, kind=ns.controller,
                     smc=replace(SmcParams(), slip_setpoint=ns.slip_setpoint, k=ns.smc_k,
                                 eps=ns.smc_epsilon))


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)

    def body() -> int:
        codec = Codec(ns.dbc)
        params = params_from_args(ns, codec)
        stop = StopFlag()
        bus = open_bus(spec_from_args(ns), spin_s=ns.spin_us * 1e-6)
        node = EcuNode(bus, codec, params)
        if ns.log:
            try:
                node.bus_log = can.Logger(ns.log)
            except Exception as error:
                bus.shutdown()
                raise ConfigError(f"--log {ns.log}: {error}") from None
        if not ns.quiet:
            node.status_printer = lambda line: print(line, file=sys.stderr, flush=True)
            print(f"abs-ecu: {params.kind.upper()} at Ts {params.Ts_s * 1e3:g} ms, {ns.schedule} "
                  f"schedule, on {bus.channel_info}; Ctrl-C stops", file=sys.stderr, flush=True)
        try:
            if ns.schedule == "clock":
                node.run_clock(stop, spin_s=ns.clock_spin_us * 1e-6)
            else:
                node.run(stop)
            node.shutdown_command()
        finally:
            bus.shutdown()
            if node.bus_log is not None:
                node.bus_log.stop()
            if ns.stats:
                Path(ns.stats).write_text(json.dumps(
                    {"node": "ecu", "controller": params.kind, "schedule": ns.schedule,
                     "drives": node.drives, "heartbeats": node.heartbeats,
                     **node.stats.as_dict(),
                     "timing": node.timing() if ns.schedule == "clock" else None},
                    indent=2) + "\n")
        if not ns.quiet:
            mode = MODE_NAMES[node.last_out.mode] if node.last_out else "Standby"
            print(f"abs-ecu: stopped ({mode}); sent {node.stats.sent}, received "
                  f"{node.stats.received}, rejected {node.stats.rejected}, lost {node.stats.lost}",
                  file=sys.stderr, flush=True)
        return 0

    return run_main("abs-ecu", body)
