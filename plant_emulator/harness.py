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
from abs_common.cli import EXIT_FAILED, run_main
from abs_common.errors import ConfigError, NodeError
from abs_common.loopback import fresh_channel

from . import results, scenario as scenario_mod

AVAILABLE = ("smc",)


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
            spec: BusSpec, dbc: str | None, lockstep_timeout_s: float, pin: bool = True) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    bus_args = spec.args()
    dbc_args = ["--dbc", dbc] if dbc else []
    ecu_stats = out / "ecu_stats.json"
    ecu_stats.unlink(missing_ok=True)
    ecu_cpu, plant_cpu = node_cpus(pin)
    ecu = Child("abs-ecu", [sys.executable, "-m", "ecu", *bus_args, *dbc_args,
                            "--controller", controller, "--slip-setpoint", repr(sc.slip_setpoint),
                            "--stats", str(ecu_stats)], out / "ecu.log", ecu_cpu)
    plant = None
    try:
        plant = Child("abs-plant", [sys.executable, "-m", "plant_emulator", *bus_args, *dbc_args,
                                    "--scenario", sc_path, "--out", str(out), "--quiet",
                                    "--lockstep-timeout", repr(lockstep_timeout_s)],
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
            time.sleep(0.02)
        code = ecu.stop()
        if code not in (0, -signal.SIGTERM):
            raise NodeError(f"abs-ecu exited with code {code}: {ecu.last_line()}")
    finally:
        if plant is not None:
            plant.stop()
        ecu.stop()
    result_path = out / "result.json"
    result = json.loads(result_path.read_text())
    if ecu_stats.exists():
        stats = json.loads(ecu_stats.read_text())
        result["nodes"]["ecu"] = {k: stats[k] for k in ("sent", "received", "rejected", "lost",
                                                        "late", "send_errors", "rejected_by_reason")}
    result["controller"] = result["controller"] or controller
    results.write(result_path, result)
    return result


def cmd_run(ns: argparse.Namespace) -> int:
    sc_path = str(scenario_mod.resolve_path(ns.scenario))
    sc = scenario_mod.load(sc_path)
    kinds = {"both": ["smc", "aftsmc"], None: [sc.controller]}.get(ns.controller, [ns.controller])
    for kind in kinds:
        if kind not in AVAILABLE:
            raise ConfigError(f"--controller {kind}: not available yet (only {', '.join(AVAILABLE)})")
    spec = spec_from_args(ns)
    if resolve(spec)["interface"] == "udp_loopback" and not spec.channel:
        spec = BusSpec("udp_loopback", fresh_channel(), spec.bitrate)
    open_bus(spec).shutdown()          # fail here, with one line and exit 2, not in a child
    out = Path(ns.out) if ns.out else Path("abs-sim-out") / sc.name
    for kind in kinds:
        target = out / kind if len(kinds) > 1 else out
        try:
            result = run_one(sc_path, sc, kind, target, spec, ns.dbc, ns.lockstep_timeout,
                             pin=not ns.no_pin)
        except OSError as error:
            raise ConfigError(f"--out {target}: {error.strerror or error}") from None
        print(results.one_line(result))
        print(f"  wrote {target}/result.json, trace.csv, bus.asc")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="abs-sim", description="Run ABS scenarios: the plant "
                                     "emulator and the ECU as two processes on a CAN bus.")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one scenario (default: paper-fig8)")
    run.add_argument("scenario", nargs="?", default="paper-fig8",
                     help=f"bundled name ({', '.join(scenario_mod.bundled_names())}) or a TOML path")
    run.add_argument("--controller", choices=("smc", "aftsmc", "both"),
                     help="default: the scenario's [controller] kind")
    run.add_argument("--out", help="output directory (default: abs-sim-out/<scenario>)")
    run.add_argument("--dbc", help="bus contract (default: the bundled dbc/abs.dbc)")
    run.add_argument("--lockstep-timeout", type=float, default=0.25, metavar="S",
                     help="wait this long for each TorqueCommand before counting it lost")
    run.add_argument("--no-pin", action="store_true",
                     help="do not pin the ECU and the plant to a CPU each")
    add_bus_arguments(run)
    run.set_defaults(func=cmd_run)
    return parser


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    return run_main("abs-sim", lambda: ns.func(ns))
