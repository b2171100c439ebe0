"""``abs-plant``: the plant-emulator node for one scenario."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from abs_common.busopen import add_bus_arguments, open_bus, spec_from_args
from abs_common.cli import StopFlag, run_main
from abs_common.codec import Codec, bus_load
from abs_common.errors import ConfigError

from . import results, scenario as scenario_mod
from .node import PlantNode


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="abs-plant", description="Quarter-car plant emulator "
                                     "node: runs one scenario in lockstep with an ECU on the bus.")
    add_bus_arguments(parser)
    parser.add_argument("--scenario", default="paper-fig8",
                        help="bundled name or path to a TOML file (default: paper-fig8)")
    parser.add_argument("--out", help="write result.json, trace.csv and bus.asc here")
    parser.add_argument("--log", help="record the bus here instead of OUT/bus.asc (.asc, .blf, "
                        ".log, .csv ... as python-can's Logger writes them)")
    parser.add_argument("--dbc", help="bus contract (default: the bundled dbc/abs.dbc)")
    parser.add_argument("--lockstep-timeout", type=float, default=0.25, metavar="S",
                        help="wait this long for each TorqueCommand before counting it lost")
    parser.add_argument("--startup-timeout", type=float, default=30.0, metavar="S",
                        help="wait this long for the ECU to appear")
    parser.add_argument("--realtime", action="store_true",
                        help="tick on the wall clock at the DBC cycle and send whether or not a "
                        "command came (default: lockstep with the ECU)")
    parser.add_argument("--send-jitter-us", type=float, default=0.0, metavar="US",
                        help="real time: delay each tick's frames by up to this much (uniform)")
    parser.add_argument("--seed", type=int, default=0, help="seed for --send-jitter-us")
    parser.add_argument("--clock-spin-us", type=float, default=1000.0, metavar="US",
                        help="real time: spin this long before each tick instead of sleeping")
    parser.add_argument("--quiet", action="store_true")
    return parser


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)

    def body() -> int:
        sc = scenario_mod.load(ns.scenario)
        codec = Codec(ns.dbc)
        if ns.lockstep_timeout <= 0:
            raise ConfigError(f"--lockstep-timeout {ns.lockstep_timeout}: must be > 0")
        if ns.send_jitter_us < 0 or (ns.send_jitter_us and not ns.realtime):
            raise ConfigError(f"--send-jitter-us {ns.send_jitter_us}: needs --realtime and >= 0")
        out = Path(ns.out) if ns.out else None
        if out:
            try:
                out.mkdir(parents=True, exist_ok=True)
            except OSError as error:
                raise ConfigError(f"--out {out}: {error.strerror}") from None
        stop = StopFlag()
        bus = open_bus(spec_from_args(ns), spin_s=ns.spin_us * 1e-6)
        try:
            node = PlantNode(bus, codec, sc, out, lockstep_timeout_s=ns.lockstep_timeout,
                             startup_timeout_s=ns.startup_timeout,
                             log_path=Path(ns.log) if ns.log else None)
        except Exception as error:
            bus.shutdown()
            raise ConfigError(f"--log {ns.log}: {error}") from None
        if not ns.quiet:
            print(f"abs-plant: {sc.name} on {bus.channel_info}, waiting for the ECU",
                  file=sys.stderr, flush=True)
        try:
            trace = node.run(stop, realtime=ns.realtime, send_jitter_s=ns.send_jitter_us * 1e-6,
                             seed=ns.seed, spin_s=ns.clock_spin_us * 1e-6)
        finally:
            bus.shutdown()
        controller = results.CONTROLLER_BY_MODE.get(node.ecu_mode_seen)
        result = results.summarise(sc, trace, node.final_state, controller, node.Ts,
                                   node.wall_time_s, {"plant": node.stats.as_dict()})
        result["bus"] = {"bitrate": codec.bitrate, "load": bus_load(codec)}
        result["mode"] = "realtime" if ns.realtime else "lockstep"
        if ns.realtime:
            result["timing"] = {"plant": {"command_latency_s": node.command_latency_s.summary(),
                                          "send_jitter_s": ns.send_jitter_us * 1e-6}}
        if out:
            results.write(out / "result.json", result)
        if not ns.quiet:
            print(results.one_line(result), flush=True)
        return 130 if stop() else 0

    return run_main("abs-plant", body)
