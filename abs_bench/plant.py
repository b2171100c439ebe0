"""``abs-plant``: the plant-emulator node playing one scenario against an ECU on the bus.
The plant's command line is the bench's (it reads scenario files and writes result.json);
the plant itself (``plant_emulator``) imports nothing of the bench. ``python -m
abs_bench.plant`` is the same command.

Whatever ends the run (the stop, SIGINT/SIGTERM, the ECU going silent), the output folder
holds this run's trace.csv, bus log and result.json, the last with ``status`` saying which.
Exit code: 0 stopped, 3 did not stop, 4 stopped through a degraded mode, 1 failed, 2 bad
input, 130/143 interrupted (the README's exit codes).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from abs_common.busopen import add_bus_arguments, open_bus, spec_from_args
from abs_common.cli import (
    StopFlag,
    add_auth_arguments,
    auth_from_args,
    number,
    run_main,
)
from abs_common.cli import parser as make_parser
from abs_common.codec import Codec, bus_load
from abs_common.contract import CONTROLLER_KINDS
from abs_common.errors import ConfigError, NodeError
from abs_common.files import clear_folder, out_folder
from abs_common import peers
from abs_common.gate import freshness_slots
from abs_common.timing import LOCKSTEP_TIMEOUT_S
from plant_emulator.node import Lockstep, PlantNode, Realtime

from . import scenario as scenario_mod
from .report import results

OWN_FILES = ("result.json", "trace.csv", "bus.asc")   # cleared at start: never an old run's


def pid_list(text: str) -> tuple[int, ...]:
    try:
        return peers.parse_pids(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def build_parser():
    parser = make_parser("abs-plant", "Quarter-car plant emulator node: plays one scenario "
                         "against an ECU on the bus (lockstep by default).")
    add_bus_arguments(parser)
    add_auth_arguments(parser)
    parser.add_argument("--scenario", default="paper-fig8", help="bundled name or path to a TOML file")
    parser.add_argument("--out", help="write result.json, trace.csv and bus.asc here")
    parser.add_argument("--log", help="record the bus here instead of OUT/bus.asc (.asc, .blf, "
                        ".log, .csv ... as python-can's Logger writes them)")
    parser.add_argument("--dbc", help="bus contract (default: the bundled dbc/abs.dbc)")
    parser.add_argument("--lockstep-timeout", type=number(0.0, 60.0, open_low=True), default=LOCKSTEP_TIMEOUT_S,
                        metavar="S", help="wait this long for each TorqueCommand before counting it lost")
    parser.add_argument("--lockstep-peers", type=pid_list, default=(), metavar="PID,...",
                        help="lockstep: the processes answering (the ECU's, a gateway's); the "
                        "timeout then counts only while all of them sleep (Linux), so a loaded "
                        "machine cannot make a cycle time out (abs-sim run names them)")
    parser.add_argument("--startup-timeout", type=number(0.0, 3600.0, open_low=True), default=30.0,
                        metavar="S", help="wait this long for the ECU to appear")
    parser.add_argument("--realtime", action="store_true",
                        help="tick on the wall clock at the DBC cycle and send whether or not a "
                        "command came (default: lockstep with the ECU)")
    parser.add_argument("--send-jitter-us", type=number(0.0, 100_000.0), default=0.0, metavar="US",
                        help="real time: delay each tick's frames by up to this much (uniform)")
    parser.add_argument("--seed", type=number(0, 2**63, integer=True), default=0,
                        help="seed for --send-jitter-us")
    parser.add_argument("--clock-spin-us", type=number(0.0, 100_000.0), default=1000.0, metavar="US",
                        help="real time: spin this long before each tick instead of sleeping")
    parser.add_argument("--quiet", action="store_true")
    return parser


def prepare_out(out: Path) -> None:
    """Create the folder and remove what an earlier run left there."""
    clear_folder(out, OWN_FILES)


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)

    def body() -> int:
        key, store = auth_from_args(ns, "plant", freshness_slots(Codec(ns.dbc), "PLANT"))
        codec = Codec(ns.dbc, key=key)
        sc = scenario_mod.load(ns.scenario, codec)
        if ns.send_jitter_us and not ns.realtime:
            raise ConfigError(f"--send-jitter-us {ns.send_jitter_us:g}: needs --realtime")
        out = out_folder(ns.out, None)
        if out:
            prepare_out(out)
        stop = StopFlag()
        spec = spec_from_args(ns)
        bus = open_bus(spec, spin_s=ns.spin_us * 1e-6, default_bitrate=codec.bitrate)
        try:
            node = PlantNode(bus, codec, sc.plant_config(), out, startup_timeout_s=ns.startup_timeout,
                             log_path=Path(ns.log) if ns.log else None, store=store)
        except Exception as error:
            bus.shutdown()
            raise ConfigError(f"--log {ns.log or out}: {error}") from None
        if not ns.quiet:
            print(f"abs-plant: {sc.name} on {spec.describe(bus)}, waiting for the ECU",
                  file=sys.stderr, flush=True)
        driver = (Realtime(ns.send_jitter_us * 1e-6, ns.seed, ns.clock_spin_us * 1e-6) if ns.realtime
                  else Lockstep(ns.lockstep_timeout, peers=peers.watch(ns.lockstep_peers)))
        status, reason = "completed", None
        try:
            node.run(driver, stop)
            if stop():
                status, reason = "interrupted", f"signal {stop.signal}"
        except NodeError as error:
            status, reason = "failed", str(error)
        except KeyboardInterrupt:
            status, reason = "interrupted", "keyboard interrupt"
        finally:
            bus.shutdown()
        result = plant_result(sc, node, codec, ns.realtime, status, reason,
                              ns.send_jitter_us * 1e-6)
        if out:
            try:
                results.write(out / "result.json", result)
            except OSError as error:
                raise NodeError(f"--out {out}: result.json not written: "
                                f"{error.strerror or error}") from None
        if not ns.quiet:
            print(results.one_line(result), flush=True)
        if status == "failed":
            print(f"abs-plant: error: {reason}", file=sys.stderr)
        if status == "interrupted":
            return stop.exit_code if stop.signal else 130
        return results.exit_code(result)

    return run_main("abs-plant", body, ns)


def plant_result(sc, node: PlantNode, codec: Codec, realtime: bool, status: str,
                 reason: str | None, send_jitter_s: float = 0.0) -> dict:
    """result.json as the plant saw the run (the harness adds the ECU's counts)."""
    if node.sink_errors.count and status == "completed":
        # the verdict is computed from what the plant holds, but the files are not the run:
        # a run whose recording failed says so and exits 1
        status, reason = "failed", f"recording incomplete ({node.sink_errors.first})"
    kind = node.ecu_status.get("ControllerKind")
    result = results.summarise(sc, node.trace.columns(), node.state.E_regen_j, node.state.E_hyd_j,
                               CONTROLLER_KINDS.get(int(kind)) if kind is not None else None,
                               node.Ts, node.wall_time_s,
                               {"plant": {**node.stats.as_dict(), "freshness": node.fvm.stats.as_dict()}},
                               status, reason)
    result["bus"] = {"bitrate": codec.bitrate, "load": bus_load(codec)}
    result["mode"] = "realtime" if realtime else "lockstep"
    if node.sink_errors.count:
        result["nodes"]["plant"]["log_errors"] = node.sink_errors.count
    if realtime:
        result["timing"] = {"plant": {"command_latency_s": node.command_latency_s.summary(),
                                      "tick_late_s": node.tick_late_s.summary(),
                                      "send_jitter_s": send_jitter_s}}
    return result


if __name__ == "__main__":
    sys.exit(main())
