"""``abs-ecu``: the ECU node on any python-can bus."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import can

from abs_common import diagnostics
from abs_common.busopen import add_bus_arguments, open_bus, spec_from_args
from abs_common.cli import (
    StopFlag,
    add_auth_arguments,
    auth_from_args,
    number,
    run_main,
)
from abs_common.cli import parser as make_parser
from abs_common.codec import Codec
from abs_common.errors import ConfigError
from abs_common.gate import freshness_slots

from . import steplog
from .controllers import available
from .core import MODE_NAMES
from .node import EcuNode
from .params import EcuParams, SmcParams, from_settings

log = logging.getLogger("abs-ecu")


def setpoint_arg(text: str) -> float | str:
    if text == "adaptive":
        return text
    return number(0.0, 0.9, open_low=True)(text)


def build_parser():
    parser = make_parser("abs-ecu", "Regenerative ABS ECU node. Runs until SIGINT/SIGTERM.")
    add_bus_arguments(parser)
    add_auth_arguments(parser)
    parser.add_argument("--controller", default="aftsmc", metavar="NAME",
                        help="aftsmc: the product, the paper's fault-tolerant SMC; smc: the "
                        "paper's baseline; a plug-in's registered name or package.module:Name "
                        f"(registered: {', '.join(sorted(available()))})")
    parser.add_argument("--slip-setpoint", type=setpoint_arg, default="adaptive",
                        help="adaptive: find and hold the road's friction peak; a number in "
                        "(0, 0.9): that fixed set-point (the paper's mode: 0.2)")
    parser.add_argument("--smc-k", type=number(0.0, 1000.0, open_low=True), default=SmcParams().k,
                        help="error gain k, eq (14)")
    parser.add_argument("--smc-epsilon", type=number(0.0, 10.0), default=SmcParams().eps,
                        help="sliding gain epsilon, eq (14)")
    parser.add_argument("--dbc", help="bus contract (default: the bundled dbc/abs.dbc)")
    parser.add_argument("--schedule", choices=("frame", "clock"), default="frame",
                        help="frame: a step per WheelSpeed frame (lockstep); clock: a "
                        "time-triggered step every Ts on the ECU's own clock (real time): frames "
                        "are taken only at each release")
    parser.add_argument("--clock-spin-us", type=number(0.0, 100_000.0), default=1000.0, metavar="US",
                        help="clock schedule: spin this long before each release instead of "
                        "sleeping (exact periods; costs that much CPU per period; the whole "
                        "period on a CPU of its own gives the steadiest periods)")
    parser.add_argument("--log", help="record every frame the ECU sends and hears (.asc, .blf, "
                        ".log, .csv ... as python-can's Logger writes them)")
    parser.add_argument("--step-log", metavar="FILE", help="keep every control step's inputs "
                        "here, to step the ECU again offline and see its set-point, road samples "
                        "and observers (python -m ecu.steplog FILE prints them as CSV)")
    parser.add_argument("--stats", help="write frame counts, timing and the DTCs as JSON here on exit")
    parser.add_argument("--diag-key-file", metavar="FILE", help="the UDS SecurityAccess key, 32 hex "
                        f"digits (not the SecOC key; default ${diagnostics.DIAG_KEY_ENV}, else the "
                        "catalogue's development key, dbc/dtcs.toml)")
    parser.add_argument("--quiet", action="store_true", help="no status lines")
    return parser


def settings_of(ns: argparse.Namespace) -> dict:
    """``ecu.params.from_settings``'s keywords from the flags (a step log's header keeps them)."""
    return {"controller": ns.controller, "slip_setpoint": ns.slip_setpoint, "k": ns.smc_k,
            "eps": ns.smc_epsilon, "schedule": ns.schedule}


def params_from_args(ns: argparse.Namespace, codec: Codec) -> EcuParams:
    return from_settings(codec, **settings_of(ns))


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)

    def body() -> int:
        key, store = auth_from_args(ns, "ecu", freshness_slots(Codec(ns.dbc), "ABS_ECU"))
        diag_key = diagnostics.diag_key(ns.diag_key_file)
        codec = Codec(ns.dbc, key=key)
        params = params_from_args(ns, codec)
        stop = StopFlag()
        spec = spec_from_args(ns)
        bus = open_bus(spec, spin_s=ns.spin_us * 1e-6, default_bitrate=codec.bitrate)
        node = EcuNode(bus, codec, params, store=store, diag_key=diag_key)
        if ns.log:
            try:
                node.bus_log = can.Logger(ns.log)
            except Exception as error:
                bus.shutdown()
                raise ConfigError(f"--log {ns.log}: {error}") from None
        if ns.step_log:
            try:
                node.step_log = steplog.StepLog(Path(ns.step_log), settings_of(ns))
            except OSError as error:
                bus.shutdown()
                raise ConfigError(f"--step-log {ns.step_log}: {error.strerror or error}") from None
        if not ns.quiet:
            node.status_printer = lambda line: print(line, file=sys.stderr, flush=True)
            auth = "UNAUTHENTICATED (--no-auth)" if codec.auth.public else f"key {codec.auth.fingerprint[:8]}"
            print(f"abs-ecu: {params.kind.upper()} at Ts {params.Ts_s * 1e3:g} ms, {ns.schedule} "
                  f"schedule, on {spec.describe(bus)}, SecOC {auth}; Ctrl-C stops", file=sys.stderr, flush=True)
        try:
            if ns.schedule == "clock":
                node.run_clock(stop, spin_s=ns.clock_spin_us * 1e-6)
            else:
                node.run(stop)
            node.shutdown_command()
        finally:
            bus.shutdown()
            if node.bus_log is not None:
                try:
                    node.bus_log.stop()
                except Exception as error:
                    log.warning("--log %s: %s", ns.log, error)
            if node.step_log is not None:
                node.step_log.close()
            if ns.stats:
                write_stats(Path(ns.stats), node, params, ns.schedule)
        if not ns.quiet:
            mode = MODE_NAMES[node.last_out.mode] if node.last_out else "Standby"
            print(f"abs-ecu: stopped ({mode}); sent {node.stats.sent}, received "
                  f"{node.stats.received}, rejected {node.stats.rejected}, lost {node.stats.lost}",
                  file=sys.stderr, flush=True)
        return 0

    return run_main("abs-ecu", body, ns)


def write_stats(path: Path, node: EcuNode, params: EcuParams, schedule: str) -> None:
    """The ECU's counts on exit; a failing path is reported, never fatal to the hand-back."""
    try:
        path.write_text(json.dumps(
            {"node": "ecu", "controller": params.kind, "schedule": schedule,
             "drives": node.drives, "heartbeats": node.heartbeats, "resumes": node.resumes,
             "resyncs": node.resyncs, "resets": node.resets, **node.stats.as_dict(),
             "freshness": node.fvm.stats.as_dict(), "diagnostics": node.diagnostics(),
             "timing": node.timing() if schedule == "clock" else None}, indent=2) + "\n")
    except OSError as error:
        log.warning("--stats %s: %s", path, error.strerror or error)
