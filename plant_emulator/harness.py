"""``abs-sim``: runs a whole scenario as separate OS processes on a fresh bus.

``abs-sim run [SCENARIO] [--controller smc|aftsmc|both] [--out DIR]`` starts ``abs-ecu`` and
``abs-plant`` as child processes on a bus of their own (a fresh udp_loopback group and port
unless --interface/--channel say otherwise), waits for the plant to finish the scenario,
stops the ECU with SIGTERM, merges the ECU's frame counts into result.json and prints a
summary. A child that dies is reported by name, the run exits non-zero, and no child is
left behind: they are killed on any exit path and get SIGKILL if the harness itself dies.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from abs_common.busopen import BusSpec, add_bus_arguments, open_bus, resolve, spec_from_args
from abs_common.cli import run_main
from abs_common.errors import ConfigError, NodeError
from abs_common.loopback import fresh_channel

from . import results, scenario as scenario_mod



SPIN_US = 300  # busy-poll before sleeping, when the nodes are pinned to a CPU each


def _child_setup(cpu: int | None):
    def setup() -> None:  # runs in the child before exec
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except OSError:
            pass
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})
    return setup


def node_cpus(pin: bool) -> tuple[int | None, int | None]:
    """One CPU each for the ECU and the plant when there are two: the lockstep ping-pong is
    faster and steadier when the scheduler does not migrate the nodes (see README)."""
    cpus = sorted(os.sched_getaffinity(0)) if pin and hasattr(os, "sched_getaffinity") else []
    return (cpus[0], cpus[1]) if len(cpus) >= 2 else (None, None)


class Child:
    def __init__(self, name: str, argv: list[str], log_path: Path, cpu: int | None = None) -> None:
        self.name = name
        self.log_path = log_path
        self._log = open(log_path, "w")
        self.proc = subprocess.Popen(argv, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, preexec_fn=_child_setup(cpu))

    def poll(self) -> int | None:
        return self.proc.poll()

    def last_line(self) -> str:
        self._log.flush()
        lines = [ln for ln in self.log_path.read_text(errors="replace").splitlines() if ln.strip()]
        return lines[-1] if lines else "(no output)"

    def stop(self, grace_s: float = 5.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


def run_one(sc_path: str, sc: scenario_mod.Scenario, controller: str, out: Path,
            spec: BusSpec, dbc: str | None, lockstep_timeout_s: float, pin: bool = True,
            realtime: bool = False, plant_extra: tuple[str, ...] = ()) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    dbc_args = ["--dbc", dbc] if dbc else []
    injector = None
    plant_spec = spec
    if sc.bus_faults:       # two segments, the fault-injecting gateway between them
        if spec.interface != "udp_loopback":
            raise ConfigError(f"{sc.source}: [[bus_fault]] needs two bus segments; on "
                              f"{spec.interface} run `abs-sim inject` between two buses")
        plant_spec = BusSpec("udp_loopback", fresh_channel())
        injector_stats = out / "injector.json"
        injector_stats.unlink(missing_ok=True)
        injector = Child("abs-sim inject", [sys.executable, "-m", "plant_emulator.injector",
                                            sc_path, *dbc_args, "--ecu-interface", "udp_loopback",
                                            "--ecu-channel", spec.channel, "--plant-interface",
                                            "udp_loopback", "--plant-channel", plant_spec.channel,
                                            "--stats", str(injector_stats)], out / "injector.log")
    bus_args = spec.args()
    plant_bus_args = plant_spec.args()
    ecu_stats = out / "ecu_stats.json"
    ecu_stats.unlink(missing_ok=True)
    ecu_cpu, plant_cpu = node_cpus(pin)
    if ecu_cpu is not None and spec.interface == "udp_loopback" and injector is None:
        bus_args = bus_args + ["--spin-us", str(SPIN_US)]   # each node has a CPU to spin on
        plant_bus_args = plant_bus_args + ["--spin-us", str(SPIN_US)]
    gains = []
    if sc.smc_k is not None:
        gains += ["--smc-k", repr(sc.smc_k)]
    if sc.smc_epsilon is not None:
        gains += ["--smc-epsilon", repr(sc.smc_epsilon)]
    ecu = Child("abs-ecu", [sys.executable, "-m", "ecu", *bus_args, *dbc_args, *gains,
                            "--controller", controller, "--slip-setpoint", repr(sc.slip_setpoint),
                            "--schedule", "clock" if realtime else "frame",
                            "--stats", str(ecu_stats)], out / "ecu.log", ecu_cpu)
    plant = None
    try:
        plant = Child("abs-plant", [sys.executable, "-m", "plant_emulator", *plant_bus_args, *dbc_args,
                                    "--scenario", sc_path, "--out", str(out), "--quiet",
                                    "--lockstep-timeout", repr(lockstep_timeout_s),
                                    *(["--realtime"] if realtime else []), *plant_extra],
                      out / "plant.log", plant_cpu)
        while True:
            code = plant.poll()
            if code is not None:
                if code != 0:
                    raise NodeError(f"abs-plant exited with code {code}: {plant.last_line()}")
                break
            code = ecu.poll()
            if code is not None:
                raise NodeError(f"abs-ecu died (exit code {code}): {ecu.last_line()}")
            if injector is not None and injector.poll() is not None:
                raise NodeError(f"abs-sim inject died (exit code {injector.poll()}): "
                                f"{injector.last_line()}")
            time.sleep(0.02)
        code = ecu.stop()
        if code not in (0, -signal.SIGTERM):
            raise NodeError(f"abs-ecu exited with code {code}: {ecu.last_line()}")
    finally:
        if plant is not None:
            plant.stop()
        ecu.stop()
        if injector is not None:
            injector.stop()
    result_path = out / "result.json"
    result = json.loads(result_path.read_text())
    if injector is not None and (out / "injector.json").exists():
        result["nodes"]["injector"] = json.loads((out / "injector.json").read_text())
    if ecu_stats.exists():
        stats = json.loads(ecu_stats.read_text())
        result["nodes"]["ecu"] = {k: stats[k] for k in ("sent", "received", "rejected", "lost",
                                                        "late", "send_errors", "timeouts",
                                                        "rejected_by_reason")}
        if stats.get("timing"):
            result.setdefault("timing", {})["ecu"] = stats["timing"]
    result["controller"] = result["controller"] or controller
    results.write(result_path, result)
    return result


def run_set(sc_path: str, sc: scenario_mod.Scenario, kinds: list[str], out: Path, spec: BusSpec,
            ns: argparse.Namespace) -> dict[str, dict]:
    """Run one scenario for each controller kind; one subdirectory each when there are two."""
    done = {}
    for kind in kinds:
        target = out / kind if len(kinds) > 1 else out
        try:
            timeout = ns.lockstep_timeout or (0.05 if sc.bus_faults else 0.25)
            result = run_one(sc_path, sc, kind, target, spec, ns.dbc, timeout,
                             pin=not ns.no_pin, realtime=ns.realtime,
                             plant_extra=tuple(["--send-jitter-us", repr(ns.send_jitter_us)]
                                               if ns.send_jitter_us else []))
        except OSError as error:
            raise ConfigError(f"--out {target}: {error.strerror or error}") from None
        print(results.one_line(result), flush=True)
        done[kind] = result
    return done


def write_figures(out: Path, sc: scenario_mod.Scenario, done: dict[str, dict], spec: BusSpec,
                  ns: argparse.Namespace) -> list[Path]:
    """The paper's Figs. 6-10 for the Fig. 8 case (running Figs. 6 and 7's scenarios too);
    slip, speed and torque comparisons for any other scenario."""
    from . import figures
    from .physics import PlantParams

    def traces(folder: Path) -> dict[str, dict]:
        return {kind: figures.read_trace(folder / kind / "trace.csv") for kind in ("smc", "aftsmc")}

    faults = done["aftsmc"]["faults"]
    R_m = PlantParams().R_m
    made = []
    if sc.name == "paper-fig8":
        for number, name in ((6, "paper-fig6"), (7, "paper-fig7")):
            path = str(scenario_mod.resolve_path(name))
            other = run_set(path, scenario_mod.load(path), ["smc", "aftsmc"], out / name, spec, ns)
            made.append(figures.slip_figure(traces(out / name), other["aftsmc"]["faults"],
                                            sc.slip_setpoint, f"Fig. {number}: slip ratio, {name}",
                                            out / f"fig{number}_slip.png"))
        names = ("fig8_slip.png", "fig9_speeds.png", "fig10_torque.png")
        titles = ("Fig. 8: slip ratio, actuator and sensor faults",
                  "Fig. 9: wheel and vehicle speed", "Fig. 10: braking torque")
    else:
        names = ("slip.png", "speeds.png", "torque.png")
        titles = (f"slip ratio, {sc.name}", f"wheel and vehicle speed, {sc.name}",
                  f"braking torque, {sc.name}")
    tr = traces(out)
    made.append(figures.slip_figure(tr, faults, sc.slip_setpoint, titles[0], out / names[0]))
    made.append(figures.speed_figure(tr, faults, R_m, titles[1], out / names[1]))
    made.append(figures.torque_figure(tr, faults, titles[2], out / names[2]))
    return made


def cmd_run(ns: argparse.Namespace) -> int:
    sc_path = str(scenario_mod.resolve_path(ns.scenario or "paper-fig8"))
    sc = scenario_mod.load(sc_path)
    controller = ns.controller or ("both" if ns.scenario is None else sc.controller)
    kinds = ["smc", "aftsmc"] if controller == "both" else [controller]
    spec = spec_from_args(ns)
    if resolve(spec)["interface"] == "udp_loopback" and not spec.channel:
        spec = BusSpec("udp_loopback", fresh_channel(), spec.bitrate)
    open_bus(spec).shutdown()          # fail here, with one line and exit 2, not in a child
    out = Path(ns.out) if ns.out else Path("abs-sim-out") / sc.name
    done = run_set(sc_path, sc, kinds, out, spec, ns)
    if len(kinds) == 2:
        made = write_figures(out, sc, done, spec, ns)
        print(f"  figures: {', '.join(str(p) for p in made)}")
    print(f"  results in {out}/ (result.json, trace.csv, bus.asc per run)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="abs-sim", description="Run ABS scenarios: the plant "
                                     "emulator and the ECU as two processes on a CAN bus.")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one scenario (default: paper-fig8)")
    run.add_argument("scenario", nargs="?",
                     help=f"bundled name ({', '.join(scenario_mod.bundled_names())}) or a TOML "
                     "path (default: paper-fig8, both controllers, with the paper's figures)")
    run.add_argument("--controller", choices=("smc", "aftsmc", "both"),
                     help="default: the scenario's [controller] kind; both with no SCENARIO")
    run.add_argument("--out", help="output directory (default: abs-sim-out/<scenario>)")
    run.add_argument("--dbc", help="bus contract (default: the bundled dbc/abs.dbc)")
    run.add_argument("--lockstep-timeout", type=float, metavar="S",
                     help="wait this long for each TorqueCommand before counting a timeout "
                     "(default 0.25 s; 0.05 s when the scenario has bus faults)")
    run.add_argument("--realtime", action="store_true",
                     help="no lockstep: the plant ticks on the wall clock, the ECU on its own "
                     "clock (result.json gains `timing`)")
    run.add_argument("--send-jitter-us", type=float, default=0.0, metavar="US",
                     help="with --realtime: the plant's frames leave up to this much late")
    run.add_argument("--no-pin", action="store_true",
                     help="do not pin the ECU and the plant to a CPU each")
    add_bus_arguments(run)
    run.set_defaults(func=cmd_run)
    from .injector import add_inject_arguments, inject_main
    inject = sub.add_parser("inject", help="a fault-injecting gateway between two real buses")
    add_inject_arguments(inject)
    inject.set_defaults(func=inject_main)
    return parser


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    return run_main("abs-sim", lambda: ns.func(ns))
