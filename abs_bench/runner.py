"""Running one scenario as processes: the ECU and the plant (and, with bus faults, the
gateway) as children on a bus of their own, and a result.json whatever happened.

A child that dies is reported by name and the run's result.json says ``failed``; an
:class:`Interrupted` (SIGINT/SIGTERM reached the caller) stops the children cleanly (the plant
writes an ``interrupted`` result); no child is left behind: they get SIGKILL if the caller dies.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import tomli_w

from abs_common import secoc
from abs_common.busopen import BusSpec, resolved_interface
from abs_common.cli import EXIT_DEGRADED, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_NOT_STOPPED, EXIT_OK
from abs_common.codec import Codec
from abs_common.errors import ConfigError
from abs_common.files import clear_folder
from abs_common.loopback import fresh_channel
from abs_common.timing import LOCKSTEP_TIMEOUT_BUS_FAULTS_S, LOCKSTEP_TIMEOUT_S

from . import scenario as scenario_mod
from .report import fdi, results

SPIN_US = 300  # busy-poll before sleeping, when the nodes are pinned to a CPU each
RUN_FILES = ("result.json", "trace.csv", "bus.asc", "ecu_stats.json", "injector.json",
             "ecu.log", "plant.log", "injector.log")


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM reached the harness."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.written: Path | None = None     # the interrupted run's result.json, once written


_signalled: list[int] = []     # signals received: kept, in case the raise below is lost


def raise_interrupted(signum, _frame) -> None:
    """SIGINT/SIGTERM: raise Interrupted where the main thread is. Python drops an exception
    raised inside a finalizer (a ``__del__`` that the garbage collector runs: a signal landing
    there was ignored, and a campaign ran on), so the signal is also kept:
    :func:`check_interrupted` raises it again at the next safe point."""
    _signalled.append(signum)
    raise Interrupted(signum)


def raise_once(signum, frame) -> None:
    """:func:`raise_interrupted` for the first signal; later ones are kept, as
    :class:`shielded` keeps them (a campaign worker gets its group's SIGTERM and then its
    parent's: the second must not cut short the cleanup the first started)."""
    if _signalled:
        _signalled.append(signum)
        return
    raise_interrupted(signum, frame)


def install_interrupt_handlers() -> None:
    """SIGINT and SIGTERM raise Interrupted from now on (none received yet)."""
    _signalled.clear()
    signal.signal(signal.SIGTERM, raise_interrupted)
    signal.signal(signal.SIGINT, raise_interrupted)


def _keep(signum, _frame) -> None:
    _signalled.append(signum)


class shielded:
    """While cleaning up after a signal (stopping children, writing result.json), further
    SIGINT/SIGTERM are kept, not raised: a second signal (``timeout`` sends one, a user may
    press Ctrl-C twice) must not cut the cleanup short. They are raised after, at the next
    :func:`check_interrupted`."""

    def __init__(self, only_raising: bool = False) -> None:
        # only_raising: keep only the signals that would raise Interrupted here; one this
        # process leaves to another handler (a campaign worker's SIGINT, ignored) stays so
        self.only_raising = only_raising

    def __enter__(self):
        self.saved = [(s, signal.signal(s, _keep)) for s in (signal.SIGTERM, signal.SIGINT)
                      if not self.only_raising or signal.getsignal(s) in (raise_interrupted, raise_once)]
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self.saved:
            signal.signal(s, handler)


def check_interrupted() -> None:
    """Raise Interrupted if a signal came whose exception may have been lost."""
    if _signalled:
        raise Interrupted(_signalled[-1])


def _child_setup(cpus: set[int] | None):
    def setup() -> None:  # runs in the child before exec
        os.setpgrp()     # the terminal's Ctrl-C reaches the harness only; it stops the children
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except OSError:
            pass
        if cpus:
            os.sched_setaffinity(0, cpus)
    return setup


def node_cpus(pin: bool, cpus: list[int] | None = None) -> tuple[int | None, int | None]:
    """One CPU each for the ECU and the plant when there are two: the lockstep ping-pong is
    faster and steadier when the scheduler does not migrate the nodes (docs/running.md).
    ``cpus``: the CPUs this run may use (a campaign gives each parallel run its own)."""
    if cpus is None:
        cpus = sorted(os.sched_getaffinity(0)) if pin and hasattr(os, "sched_getaffinity") else []
    if not pin or len(cpus) < 2:
        # one CPU for the run (a campaign worker's slice): pinning both nodes onto it would
        # serialise their start-up; the scheduler spreads them, and no run is pinned onto
        # another's CPUs
        return None, None
    return cpus[0], cpus[1]


# where this process imports our packages from: the installed copy, or the source tree a
# developer runs from. Children import from the same place (not from their working directory)
PACKAGE_ROOT = str(Path(__file__).resolve().parents[1])


def module_command(module: str, *args: str) -> list[str]:
    """``python -P -m module args``: -P keeps the working directory off sys.path, so a child
    started from a source tree does not import it while this process runs an installed copy
    (or the other way round); :func:`child_env` points it at ours."""
    return [sys.executable, "-P", "-m", module, *args]


def child_env(env: dict | None = None) -> dict:
    """``env`` (default: ours) with PACKAGE_ROOT first on PYTHONPATH."""
    env = dict(os.environ if env is None else env)
    env["PYTHONPATH"] = os.pathsep.join([PACKAGE_ROOT] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


class Child:
    def __init__(self, name: str, argv: list[str], log_path: Path, cpu: int | None = None,
                 env: dict | None = None) -> None:
        self.name = name
        self.log_path = log_path
        self._log = open(log_path, "w")
        self.proc = subprocess.Popen(argv, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=child_env(env),
                                     preexec_fn=_child_setup({cpu} if cpu is not None else None))

    def poll(self) -> int | None:
        return self.proc.poll()

    def last_line(self) -> str:
        if not self._log.closed:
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


def prepare_run_folder(out: Path) -> None:
    """Create ``out`` and remove every file an earlier run left there."""
    clear_folder(out, RUN_FILES)


def ecu_args(sc: scenario_mod.Scenario, controller: str) -> list[str]:
    args = ["--controller", controller]
    if isinstance(sc.slip_setpoint, float):
        args += ["--slip-setpoint", repr(sc.slip_setpoint)]
    else:
        args += ["--slip-setpoint", str(sc.slip_setpoint)]
    if sc.controller.k is not None:
        args += ["--smc-k", repr(sc.controller.k)]
    if sc.controller.epsilon is not None:
        args += ["--smc-epsilon", repr(sc.controller.epsilon)]
    return args


@dataclass(frozen=True)
class RunRequest:
    """One run, whatever runs it: the scenario, the controller, where the files go, and how.

    ``in_process``: the ECU and the plant in this process (abs_bench.inprocess: lockstep, or
    the clock schedule in simulated time); else as processes on ``spec`` (the ECU's bus) and
    ``plant_spec`` (the plant's, when it is another), the nodes reading ``scenario_path``.
    ``lockstep_timeout_s`` None: the harness's default for the scenario (longer with bus
    faults). ``key``: a SecOC key whose freshness history runs share (default a fresh one)."""
    scenario: scenario_mod.Scenario
    controller: Any
    out: Path
    in_process: bool = False
    scenario_path: str | None = None
    spec: BusSpec | None = None
    plant_spec: BusSpec | None = None
    dbc: str | None = None
    lockstep_timeout_s: float | None = None
    realtime: bool = False
    pin: bool = True
    plant_extra: tuple[str, ...] = ()
    cpus: list[int] | None = None
    key: bytes | None = None
    recording: Any = None          # in-process: a plant_emulator.node.Recording to keep the
                                   # trace and the bus log in, instead of files in ``out``

    @property
    def timeout_s(self) -> float:
        if self.lockstep_timeout_s is not None:
            return self.lockstep_timeout_s
        return LOCKSTEP_TIMEOUT_BUS_FAULTS_S if self.scenario.bus_faults else LOCKSTEP_TIMEOUT_S


def execute(req: RunRequest) -> dict:
    """Run ``req``; result.json as a dict, whatever happened (in-process or as processes)."""
    if req.in_process:
        from . import inprocess           # the ECU node, in this process: imported when asked for
        return inprocess.run(req.scenario, req.controller, req.out, req.dbc, key=req.key,
                             recording=req.recording)
    if not isinstance(req.controller, str):
        raise ConfigError("a Controller object runs in-process only; as processes, name it "
                          "(a registered name or package.module:Name)")
    if req.scenario_path is not None:
        return run_one(req)
    req.out.mkdir(parents=True, exist_ok=True)
    path = req.out.parent / f".{req.out.name}.scenario.toml"     # what the nodes read
    path.write_text(tomli_w.dumps(scenario_mod.to_document(req.scenario)))
    try:
        return run_one(replace(req, scenario_path=str(path)))
    finally:
        path.unlink(missing_ok=True)


def run_one(req: RunRequest) -> dict:
    """One scenario with one controller as processes; result.json, whatever happened. The
    nodes share a SecOC key, in their environment, never in a file: a fresh one per run, whose
    freshness state lives in a folder of the run's own, removed afterwards; or ``key``, whose
    freshness history every run under it shares (the nodes' default state files for that key:
    abs_common.freshness), so a frame recorded in an earlier run is always a replay."""
    out, key = req.out, req.key
    spec = req.spec or BusSpec("udp_loopback", fresh_channel())
    prepare_run_folder(out)
    with tempfile.TemporaryDirectory(prefix="abs-secoc-") as temporary:
        env = {**os.environ, secoc.KEY_ENV: (key or secoc.new_key()).hex()}
        env.pop(secoc.KEY_FILE_ENV, None)
        if key is None:
            state = {"ecu": Path(temporary) / "ecu.fv", "plant": Path(temporary) / "plant.fv"}
        else:
            fingerprint = secoc.Authenticator(key).fingerprint
            state = {n: secoc.default_state_path(fingerprint, n) for n in ("ecu", "plant")}
        return _run_nodes(req.scenario_path, req.scenario, req.controller, out, spec, req.dbc,
                          req.timeout_s, req.pin, req.realtime, req.plant_extra, req.cpus, env,
                          state, req.plant_spec)


def _run_nodes(sc_path, sc, controller, out, spec, dbc, lockstep_timeout_s, pin, realtime,
               plant_extra, cpus, env: dict, state: dict[str, Path], plant_spec: BusSpec | None) -> dict:
    dbc_args = ["--dbc", dbc] if dbc else []
    interface = resolved_interface(spec)
    injector = None
    if sc.bus_faults and plant_spec is None:   # two segments, the gateway between them
        if interface != "udp_loopback":
            raise ConfigError(f"{sc.source}: [[bus_fault]] needs two bus segments: give the "
                              "plant its own with --plant-interface/--plant-channel")
        plant_spec = BusSpec("udp_loopback", fresh_channel())
    gw_args = None
    if sc.bus_faults:
        gw_args = [*(f"--ecu-{a[2:]}" if a.startswith("--") else a for a in spec.args()),
                   *(f"--plant-{a[2:]}" if a.startswith("--") else a for a in plant_spec.args())]
    plant_spec = plant_spec or spec
    bus_args = spec.args()
    plant_bus_args = plant_spec.args()
    ecu_stats = out / "ecu_stats.json"
    ecu_cpu, plant_cpu = node_cpus(pin, cpus)
    # lockstep ping-pong: each node has a CPU to spin on while it waits for the other. Not in
    # real time, where each node spins only before its own release: a plant busy-polling its
    # socket as well made the ECU's period jitter p99 ~0.5 ms instead of ~40 us on a 2-CPU
    # VM (benchmarks/bench_realtime.py)
    if ecu_cpu is not None and ecu_cpu != plant_cpu and interface == "udp_loopback" \
            and resolved_interface(plant_spec) == "udp_loopback" and gw_args is None and not realtime:
        bus_args = bus_args + ["--spin-us", str(SPIN_US)]   # each node has a CPU to spin on
        plant_bus_args = plant_bus_args + ["--spin-us", str(SPIN_US)]
    clock_args = []
    if realtime and ecu_cpu is not None and ecu_cpu != plant_cpu:
        # the ECU has a CPU of its own: it spins the whole period instead of sleeping part of
        # it. A process that sleeps between releases computes about twice as slowly on this
        # VM (cold caches) and wakes with the hypervisor's jitter: period jitter p99 ~5 us
        # instead of 30-700 us. Not the plant as well: with both vCPUs busy all the time the
        # hypervisor preempted the ECU (p99 0.1-0.7 ms, 0.3-0.5 % deadline misses)
        clock_args = ["--clock-spin-us", repr(Codec(dbc).cycle_s("TorqueCommand") * 1e6)]
    ecu = plant = None
    failure: str | None = None
    interrupted: Interrupted | None = None
    try:
        # signals are kept here and raised at the loop's check, never inside subprocess: an
        # exception raised in Popen.poll between taking its wait lock and its ``try`` leaves
        # the lock held, and stopping that child then waits for ever (a harness that did not
        # exit on SIGTERM). A campaign worker's SIGTERM is kept the same way (raise_once)
        with shielded(only_raising=True):
            if gw_args is not None:
                injector = Child("abs-sim inject", module_command("abs_bench.gateway",
                                                    sc_path, *dbc_args, *gw_args,
                                                    "--stats", str(out / "injector.json")),
                                 out / "injector.log", env=env)
            ecu = Child("abs-ecu", module_command("ecu", *bus_args, *dbc_args, *ecu_args(sc, controller),
                                    "--schedule", "clock" if realtime else "frame", *clock_args,
                                    "--stats", str(ecu_stats), "--secoc-state", str(state["ecu"])),
                        out / "ecu.log", ecu_cpu, env)
            plant = Child("abs-plant", module_command("abs_bench.plant", *plant_bus_args, *dbc_args,
                                        "--scenario", sc_path, "--out", str(out), "--quiet",
                                        "--lockstep-timeout", repr(lockstep_timeout_s),
                                        "--lockstep-peers", ",".join(str(c.proc.pid) for c in (ecu, injector) if c),
                                        "--secoc-state", str(state["plant"]),
                                        *(["--realtime"] if realtime else []), *plant_extra),
                          out / "plant.log", plant_cpu, env)
            while True:
                check_interrupted()
                code = plant.poll()
                if code is not None:
                    if code not in results.VERDICT_EXIT.values():
                        failure = f"abs-plant exited with code {code}: {plant.last_line()}"
                    break
                code = ecu.poll()
                if code is not None:
                    failure = f"abs-ecu died (exit code {code}): {ecu.last_line()}"
                    break
                if injector is not None and injector.poll() is not None:
                    failure = f"abs-sim inject died (exit code {injector.poll()}): {injector.last_line()}"
                    break
                time.sleep(0.02)
    except Interrupted as signalled:
        interrupted = signalled
    with shielded():
        if plant is not None:
            plant.stop()       # SIGTERM: the plant writes its interrupted result and closes its logs
        code = ecu.stop() if ecu is not None else 0
        if failure is None and interrupted is None and code not in (0, -signal.SIGTERM):
            failure = f"abs-ecu exited with code {code}: {ecu.last_line()}"
        if injector is not None:
            injector.stop()
        result = _merge(out, sc, controller, ecu_stats, failure, interrupted, Codec(dbc).cycle_s("WheelSpeed"))
        try:
            results.write(out / "result.json", result)
        except OSError as error:
            raise ConfigError(f"--out {out}: result.json not written: {error.strerror or error}") from None
    if interrupted is None and _signalled:        # a signal during the cleanup, kept
        interrupted = Interrupted(_signalled[-1])
    if interrupted is not None:
        interrupted.written = out / "result.json"
        raise interrupted
    return result


def _merge(out: Path, sc, controller: str, ecu_stats: Path, failure: str | None,
           interrupted: Interrupted | None, Ts_s: float) -> dict:
    """The plant's result.json with the ECU's and the gateway's counts; if the plant left none
    (it died), one built from the trace it recorded."""
    path = out / "result.json"
    try:
        result = json.loads(path.read_text())
    except (OSError, ValueError):
        trace = results.read_trace(out / "trace.csv")
        result = results.summarise(sc, trace, 0.0, 0.0, controller, Ts_s, 0.0, {"plant": {}},
                                   "failed", failure or "no result from abs-plant")
    if failure is not None and result["status"] != "failed":
        result["status"], result["reason"] = "failed", failure
    if interrupted is not None and result["status"] == "completed":
        result["status"], result["reason"] = "interrupted", f"harness got {interrupted}"
    if (out / "injector.json").exists():
        try:
            result["nodes"]["injector"] = json.loads((out / "injector.json").read_text())
        except ValueError:
            pass
    if ecu_stats.exists():
        try:
            stats = json.loads(ecu_stats.read_text())
            result["nodes"]["ecu"] = {k: stats[k] for k in ("sent", "received", "rejected", "lost",
                                                            "late", "send_errors", "timeouts", "diagnostic",
                                                            "rejected_by_reason") if k in stats}
            if stats.get("timing"):
                result.setdefault("timing", {})["ecu"] = stats["timing"]
            if stats.get("diagnostics") is not None:
                result["diagnostics"] = stats["diagnostics"]
                result["fault_detection"] = fdi.score(sc, stats["diagnostics"],
                                                      results.read_trace(out / "trace.csv"))
        except ValueError:
            pass
    results.name_controller(result, controller)
    return result


def combined_exit(found: list[dict]) -> int:
    """The worst of several runs: interrupted, failed, not stopped, degraded, fine."""
    codes = [results.exit_code(r) for r in found]
    for code in (EXIT_INTERRUPTED, EXIT_FAILED, EXIT_NOT_STOPPED, EXIT_DEGRADED):
        if code in codes:
            return code
    return EXIT_OK


