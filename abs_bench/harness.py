"""``abs-sim``: runs whole scenarios as separate OS processes on a fresh bus.

``abs-sim run [SCENARIO]`` starts ``abs-ecu`` and ``abs-plant`` as child processes on a bus of
their own (a fresh udp_loopback group and port unless the interface resolved from flags,
``CAN_*`` variables or config files says otherwise), waits for the plant to finish the stop,
stops the ECU with SIGTERM, merges the ECU's frame counts into result.json and prints a
summary. Every input (scenario, ``--dbc``, flags) is checked before any child starts. A child
that dies is reported by name and its run's result.json says ``failed``; SIGINT or SIGTERM
stop the children cleanly (the plant writes an ``interrupted`` result); no child is left
behind (they get SIGKILL if the harness itself dies).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from abs_common import secoc
from abs_common.busopen import (
    BusSpec,
    add_bus_arguments,
    open_bus,
    resolved_interface,
    spec_from_args,
)
from abs_common.cli import (
    EXIT_DEGRADED,
    EXIT_NOT_STOPPED,
    add_common_arguments,
    number,
    run_main,
)
from abs_common.cli import parser as make_parser
from abs_common.codec import Codec
from abs_common.errors import ConfigError
from abs_common.files import out_folder
from abs_common.loopback import fresh_channel
from abs_common.timing import LOCKSTEP_TIMEOUT_BUS_FAULTS_S, LOCKSTEP_TIMEOUT_S
from ecu import controllers

from . import adapters, attack, campaign, diag, gateway, replay, storage, watch
from . import scenario as scenario_mod
from .report import results
from .runner import Interrupted, RunRequest, combined_exit, execute, install_interrupt_handlers


def run_set(sc_path: str, sc: scenario_mod.Scenario, kinds: list[str], out: Path, spec: BusSpec,
            ns: argparse.Namespace) -> dict[str, dict]:
    """Run one scenario for each controller kind; one subdirectory each when there are two."""
    done = {}
    for kind in kinds:
        target = out / re.sub(r"[^\w.-]", "_", kind) if len(kinds) > 1 else out
        # [timing] schedule = "clock" without --realtime: the clock schedule in simulated
        # time, in this process
        in_process = sc.timing.schedule == "clock" and not ns.realtime
        req = RunRequest(sc, kind, target, in_process=in_process, scenario_path=sc_path, spec=spec,
                         plant_spec=ns.plant_spec, dbc=ns.dbc, lockstep_timeout_s=ns.lockstep_timeout,
                         realtime=ns.realtime, pin=not ns.no_pin, key=ns.run_key,
                         plant_extra=("--send-jitter-us", repr(ns.send_jitter_us)) if ns.send_jitter_us else ())
        try:
            result = execute(req)
        except OSError as error:
            raise ConfigError(f"--out {target}: {error.strerror or error}") from None
        print(results.one_line(result), flush=True)
        if result["status"] == "failed":
            print(f"abs-sim: error: {result['reason']}", file=sys.stderr, flush=True)
        done[kind] = result
    return done


def write_figures(out: Path, sc: scenario_mod.Scenario, done: dict[str, dict], spec: BusSpec,
                  ns: argparse.Namespace) -> list[Path]:
    """The paper's Figs. 6-10 for the Fig. 8 case (running Figs. 6 and 7's scenarios too);
    slip, speed and torque comparisons for any other scenario."""
    try:
        from .report import figures  # the optional [plots] extra (matplotlib)
    except ImportError:
        print("  figures skipped: matplotlib is not installed (pip install 'abs-sim[plots]')")
        return []
    from plant_emulator.physics import PlantParams

    def traces(folder: Path) -> dict[str, dict]:
        return {kind: results.read_trace(folder / kind / "trace.csv") for kind in ("smc", "aftsmc")}

    faults = done["aftsmc"]["faults"]
    setpoint = sc.slip_setpoint if isinstance(sc.slip_setpoint, float) else None
    R_m = PlantParams().R_m
    made = []
    if sc.name == "paper-fig8":
        for number_, name in ((6, "paper-fig6"), (7, "paper-fig7")):
            path = str(scenario_mod.resolve_path(name))
            other = run_set(path, scenario_mod.load(path), ["smc", "aftsmc"], out / name, spec, ns)
            done.update({f"{name}/{k}": v for k, v in other.items()})
            made.append(figures.slip_figure(traces(out / name), other["aftsmc"]["faults"],
                                            setpoint, f"Fig. {number_}: slip ratio, {name}",
                                            out / f"fig{number_}_slip.png"))
        names = ("fig8_slip.png", "fig9_speeds.png", "fig10_torque.png")
        titles = ("Fig. 8: slip ratio, actuator and sensor faults",
                  "Fig. 9: wheel and vehicle speed", "Fig. 10: braking torque")
    else:
        names = ("slip.png", "speeds.png", "torque.png")
        titles = (f"slip ratio, {sc.name}", f"wheel and vehicle speed, {sc.name}",
                  f"braking torque, {sc.name}")
    tr = traces(out)
    made.append(figures.slip_figure(tr, faults, setpoint, titles[0], out / names[0]))
    made.append(figures.speed_figure(tr, faults, R_m, titles[1], out / names[1]))
    made.append(figures.torque_figure(tr, faults, titles[2], out / names[2]))
    return made


def check_inputs(ns: argparse.Namespace) -> tuple[str, scenario_mod.Scenario, Codec]:
    """Everything a run reads, checked once here before any child starts."""
    codec = Codec(ns.dbc)
    sc_path = str(scenario_mod.resolve_path(ns.scenario or "paper-fig8"))
    sc = scenario_mod.load(sc_path, codec)
    return sc_path, sc, codec


def cmd_run(ns: argparse.Namespace) -> int:
    sc_path, sc, _ = check_inputs(ns)
    controller = ns.controller or ("both" if ns.scenario is None else sc.controller.kind)
    kinds = ["smc", "aftsmc"] if controller == "both" else [controller]
    for kind in kinds:                       # a plug-in that cannot load: one line, exit 2
        controllers.load(kind)
    spec, ns.plant_spec = node_specs(ns)
    ns.run_key = secoc.load_key(ns.key_file) if ns.key_file else None
    for where in {spec, ns.plant_spec or spec}:   # fail here, with one line and exit 2, not in a child
        open_bus(where).shutdown()
    out = out_folder(ns.out, Path("abs-sim-out") / sc.name)
    done = run_set(sc_path, sc, kinds, out, spec, ns)
    if len(kinds) == 2 and all(r["status"] == "completed" for r in done.values()):
        made = write_figures(out, sc, done, spec, ns)
        if made:
            print(f"  figures: {', '.join(str(p) for p in made)}")
    # the paper's comparison (no SCENARIO): its SMC baseline not stopping on Figs. 7 and 8 is
    # the paper's point, an expected outcome; the exit code is the AFTSMC's runs'
    baseline = [k for k, r in done.items() if ns.scenario is None and len(kinds) == 2
                and k.split("/")[-1] == "smc" and r["status"] == "completed" and r.get("verdict") == "not-stopped"]
    if baseline:
        figs = " and ".join(f"Fig. {k.split('/')[0].removeprefix('paper-fig') if '/' in k else '8'}"
                            for k in sorted(baseline, key=lambda k: "/" not in k))
        print(f"  smc did not stop on {figs}, as the paper shows (its baseline without fault "
              "tolerance): expected, not a failure")
    code = combined_exit([r for k, r in done.items() if k not in baseline])
    print(f"  results in {out}/ (result.json, trace.csv, bus.asc per run); exit code {code}"
          + (" (a car did not stop)" if code == EXIT_NOT_STOPPED else
             " (stopped through a degraded mode)" if code == EXIT_DEGRADED else ""))
    return code


def node_specs(ns: argparse.Namespace) -> tuple[BusSpec, BusSpec | None]:
    """The ECU's bus and, when it is another one, the plant's: ``--ecu-*`` and ``--plant-*``
    flags over the common ones; udp_loopback without a channel gets a fresh one."""
    common = spec_from_args(ns)

    def merged(prefix: str) -> BusSpec:
        own = spec_from_args(ns, prefix)
        return BusSpec(own.interface or common.interface, own.channel or common.channel,
                       own.bitrate or common.bitrate, own.kwargs or common.kwargs)

    ecu, plant = merged("ecu"), merged("plant")
    for spec in (ecu, plant):
        if resolved_interface(spec) == "virtual":
            raise ConfigError("--interface virtual: python-can's virtual bus does not cross "
                              "processes; use udp_loopback (the default) or abs-sim campaign --in-process")
    if ecu == plant:
        if resolved_interface(ecu) == "udp_loopback" and not ecu.channel:
            ecu = BusSpec("udp_loopback", fresh_channel(), ecu.bitrate, ecu.kwargs)
        return ecu, None
    fresh = {}
    for name, spec in (("ecu", ecu), ("plant", plant)):
        if resolved_interface(spec) == "udp_loopback" and not spec.channel:
            spec = BusSpec("udp_loopback", fresh_channel(), spec.bitrate, spec.kwargs)
        fresh[name] = spec
    return fresh["ecu"], fresh["plant"]


def build_parser() -> argparse.ArgumentParser:
    parser = make_parser("abs-sim", "Run ABS scenarios: the plant emulator and the ECU as two "
                         "processes on a CAN bus.", common=False)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one scenario (default: paper-fig8)",
                         formatter_class=parser.formatter_class)
    add_common_arguments(run, "abs-sim run")
    run.add_argument("scenario", nargs="?",
                     help=f"bundled name ({', '.join(scenario_mod.bundled_names())}) or a TOML "
                     "path (default: paper-fig8, both controllers, with the paper's figures)")
    run.add_argument("--controller", metavar="NAME",
                     help="smc, aftsmc, both (the two), a plug-in's registered name or "
                     "package.module:Name (default: the scenario's [controller] kind; both with "
                     "no SCENARIO)")
    run.add_argument("--out", help="output directory (default: abs-sim-out/<scenario>)")
    run.add_argument("--dbc", help="bus contract (default: the bundled dbc/abs.dbc)")
    run.add_argument("--lockstep-timeout", type=number(0.0, 60.0, open_low=True), metavar="S",
                     help="wait this long for each TorqueCommand before counting a timeout "
                     f"(default {LOCKSTEP_TIMEOUT_S} s; {LOCKSTEP_TIMEOUT_BUS_FAULTS_S} s when the scenario has bus faults)")
    run.add_argument("--realtime", action="store_true",
                     help="no lockstep: the plant ticks on the wall clock, the ECU on its own "
                     "clock (result.json gains `timing`)")
    run.add_argument("--send-jitter-us", type=number(0.0, 100_000.0), default=0.0, metavar="US",
                     help="with --realtime: the plant's frames leave up to this much late")
    run.add_argument("--no-pin", action="store_true",
                     help="do not pin the ECU and the plant to a CPU each")
    run.add_argument("--key-file", metavar="FILE", help="the SecOC key for the nodes (default: a "
                     "fresh random key per run, never written down); with one, the run's bus log "
                     "can be replayed later (abs-sim replay)")
    add_bus_arguments(run)
    add_bus_arguments(run, "ecu")
    add_bus_arguments(run, "plant")
    run.set_defaults(func=cmd_run)
    camp = sub.add_parser("campaign", help="sweep a base scenario's axes: parallel, resumable, "
                          "with runs.csv and report.md", formatter_class=parser.formatter_class,
                          description=campaign.__doc__.split("\n\n")[0])
    add_common_arguments(camp, "abs-sim campaign")
    camp.add_argument("file", help="campaign TOML file, or a bundled campaign's name ("
                      + ", ".join(campaign.bundled_names()) + ")")
    camp.add_argument("--out", help="output directory (default: abs-sim-out/<file stem>)")
    camp.add_argument("--workers", type=number(1, 256, integer=True),
                      help="local worker processes (default: one per CPU in-process, one per two "
                      "CPUs with two processes per run)")
    camp.add_argument("--scheduler", metavar="ADDRESS",
                      help="a Dask scheduler (tcp://127.0.0.1:8786) instead of the local pool")
    camp.add_argument("--in-process", action="store_true",
                      help="plant and ECU in one process on an in-process bus")
    camp.add_argument("--dbc", help="bus contract (default: the bundled dbc/abs.dbc)")
    camp.add_argument("--no-progress", action="store_true", help="no progress bar")
    camp.add_argument("--keep", choices=storage.KEEP, help="each run's trace.csv and bus.asc "
                      "(gzip-compressed): all, worst (the --keep-worst highest ratios and every "
                      "run that failed or did not stop), failed, none; default all up to "
                      f"{storage.AUTO_ALL_UP_TO} runs, else worst. result.json and scenario.toml "
                      "are always kept")
    camp.add_argument("--keep-worst", type=number(1, 100_000, integer=True), default=storage.WORST,
                      metavar="N", help=f"--keep worst: how many (default {storage.WORST})")
    camp.add_argument("--trace-format", choices=storage.TRACE_FORMATS, default="csv",
                      help="a kept trace as csv (trace.csv.gz, the default), npz (trace.npz: "
                      "one float64 array per column, for numpy, pandas and MATLAB readers) or mf4 "
                      "(trace.mf4 and bus.mf4, ASAM MDF 4 for measurement and CAN tools; the mf4 extra)")
    camp.set_defaults(func=campaign.cmd_campaign)
    for name, help_text, module, add_arguments, func in (
            ("inject", "a fault-injecting gateway between two real buses", gateway,
             gateway.add_inject_arguments, gateway.inject_main),
            ("adapter", "emulate a CAN adapter (SLCAN on a pty, or a socketcand daemon) bridged "
             "to a bus", adapters, adapters.add_adapter_arguments, adapters.adapter_main),
            ("replay", "play a recorded run's plant frames into a standalone ECU and compare its "
             "commands", replay, replay.add_replay_arguments, replay.replay_main),
            ("watch", "a live view of a bus, decoded through the DBC", watch,
             watch.add_watch_arguments, watch.watch_main),
            ("attack", "a hostile node that knows only the DBC: replays, forges, floods, "
             "takes over", attack, attack.add_attack_arguments, attack.attack_main),
            ("diag", "a UDS tester: DTCs with status and snapshots, DIDs, clear, calibration",
             diag, diag.add_diag_arguments, diag.diag_main)):
        tool = sub.add_parser(name, help=help_text, description=module.DESCRIPTION,
                              formatter_class=parser.formatter_class)
        add_common_arguments(tool, f"abs-sim {name}")
        add_arguments(tool)
        tool.set_defaults(func=func)
    return parser


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    install_interrupt_handlers()

    def body() -> int:
        try:
            return ns.func(ns)
        except Interrupted as signalled:
            where = f"results in {signalled.written}" if signalled.written else "no result written"
            print(f"abs-sim: interrupted ({signalled}); children stopped, {where}", file=sys.stderr)
            return 128 + signalled.signum

    return run_main("abs-sim", body, ns)


if __name__ == "__main__":
    sys.exit(main())
