"""``abs-sim campaign FILE.toml``: the product of a base scenario's axes, run in parallel on the
local cores or on a Dask cluster, resumable, with runs.csv and a report a person reads in a
minute.

* **File**: ``name``, ``base`` (a bundled scenario or a path), ``controllers``, ``[axes]``
  (any scenario key, the way the schema's errors name it: ``"vehicle.mass_kg"``,
  ``"fault[1].start_s"``, ``"bus_fault[0].probability"``, or a whole table list such as
  ``"fault"``; values a list or ``{start, stop, num}``), optional ``heatmap = [AXIS, AXIS]``.
  Every run is validated before the first starts.
* **Hermetic runs**: each its own bus (a fresh udp_loopback group, or its own ``virtual``
  channel in-process), its own processes, its own folder. Local workers each own a slice of
  the CPUs; the two nodes of a run are pinned inside it, never onto another run's.
* **Resumable**: a run is stored under ``runs/<key>/``, the key a hash of the resolved
  scenario, the controller, the DBC and the project version. A stored run that completed is
  reused; one that failed is recorded with its error (and run again next time).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import ctypes
import gc
import hashlib
import json
import math
import multiprocessing
import os
import shutil
import signal
import sys
import tempfile
from dataclasses import dataclass
from importlib import resources
from itertools import product
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import numpy as np
import tomli_w
from msgspec import Meta
from tqdm import tqdm

from abs_common import compiled
from abs_common.cli import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_NOT_STOPPED, version
from abs_common.codec import Codec, load_dbc
from abs_common.files import out_folder
from abs_common.errors import ConfigError
from abs_common.timing import LOCKSTEP_TIMEOUT_S, freeze_process
from ecu import controllers
from plant_emulator.node import Recording

from . import scenario as scenario_mod
from . import storage as storage_mod
from .report import campaign_report, fdi, results
from .runner import (Interrupted, RunRequest, check_interrupted, execute as execute_run,
                     raise_once, shielded)

tqdm.monitor_interval = 0          # no monitor thread: worker processes are forked

MAX_RUNS = 100_000


class Linspace(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    start: float
    stop: float
    num: Annotated[int, Meta(ge=1, le=1000)]

    def values(self) -> list[float]:
        if self.num == 1:
            return [self.start]
        return [self.start + (self.stop - self.start) * i / (self.num - 1) for i in range(self.num)]


class Sample(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """``[sample]``: ``n`` points drawn instead of (or on top of) a grid. ``ranges``: a
    scenario key (dotted, as axes) to [low, high], drawn by a seeded Latin hypercube (``lhs``,
    each range cut into n strata, each stratum drawn once) or independently (``uniform``).
    ``choices``: a key to a list of values, one drawn per point (uniform); a value may hold
    ``{ uniform = [low, high] }`` tables anywhere (a fault's size and onset, drawn for that
    point). Ranges apply after choices; a range whose path the point's document lacks (a
    ``fault[0]`` of a point drawn without one) is left out for that point."""
    n: Annotated[int, Meta(ge=1, le=MAX_RUNS)]
    method: Literal["lhs", "uniform"] = "lhs"
    seed: Annotated[int, Meta(ge=0, le=2**63 - 1)] = 0
    ranges: dict[str, Annotated[list[float], Meta(min_length=2, max_length=2)]] = {}
    choices: dict[str, Annotated[list[Any], Meta(min_length=1)]] = {}


class CampaignFile(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    name: str
    base: str
    controllers: list[str] = msgspec.field(default_factory=lambda: ["aftsmc"])   # checked below
    axes: dict[str, list[Any] | Linspace] = {}
    sample: Sample | None = None
    heatmap: list[str] = []
    lockstep_timeout_s: Annotated[float, Meta(gt=0.0, le=60.0)] = LOCKSTEP_TIMEOUT_S


@dataclass(frozen=True)
class Task:
    key: str
    controller: str
    values: dict            # axis -> value of this run
    document: dict          # the resolved scenario document
    name: str


def _axis_values(axis: str, spec) -> list:
    values = spec.values() if isinstance(spec, Linspace) else list(spec)
    if not values:
        raise ConfigError(f"axis {axis!r} has no values")
    return values


def load(path: str, codec: Codec) -> tuple[CampaignFile, list[Task]]:
    """Read a campaign file and expand it into validated tasks; ConfigError naming the file,
    the axis and the value on any problem."""
    source = str(path)
    data = scenario_mod.read_toml(Path(path), what="campaign file")
    try:
        camp = msgspec.convert(data, CampaignFile, strict=True)
    except msgspec.ValidationError as error:
        key, problem = scenario_mod.readable_error(error)
        raise ConfigError(f"{source}: {key}: {problem}") from None
    if not scenario_mod.NAME_PATTERN.fullmatch(camp.name) or ".." in camp.name:
        raise ConfigError(f"{source}: name: {camp.name!r} must be 1-64 letters, digits, '.', '_' or '-'")
    for kind in camp.controllers:
        try:
            controllers.load(kind)
        except ConfigError as error:
            raise ConfigError(f"{source}: controllers: {error}") from None
    if not camp.controllers:
        raise ConfigError(f"{source}: controllers: empty")
    for axis in camp.heatmap:
        if axis not in camp.axes:
            raise ConfigError(f"{source}: heatmap: {axis!r} is not an axis")
    base_path = camp.base
    if not Path(base_path).is_absolute() and (Path(path).parent / base_path).is_file():
        base_path = str(Path(path).parent / base_path)
    try:
        base_doc, base_source = scenario_mod.load_document(base_path)
    except ConfigError as error:
        raise ConfigError(f"{source}: base: {error}") from None
    axes = {axis: _axis_values(axis, spec) for axis, spec in camp.axes.items()}
    points = sample_points(camp.sample) if camp.sample is not None else [{}]
    count = math.prod(len(v) for v in axes.values()) * len(camp.controllers) * len(points)
    if count > MAX_RUNS:
        raise ConfigError(f"{source}: axes: {count} runs is more than {MAX_RUNS}")
    dbc_hash = hashlib.sha256(codec.db.as_dbc_string().encode()).hexdigest()[:16]
    built_by = version()      # once: reading the package's metadata is a millisecond each
    tasks = []
    names = list(axes)
    for combo, point in product(product(*axes.values()), points):
        values = dict(zip(names, combo))
        try:
            doc = scenario_mod.with_overrides(base_doc, values)
            if point:
                doc, drawn = apply_point(doc, point)
                values = {**values, **drawn}
        except KeyError as error:
            raise ConfigError(f"{source}: axes: {error.args[0]}") from None
        doc.pop("name", None)
        try:
            sc = scenario_mod.from_dict(doc, base_source, codec, default_name="run")
        except ConfigError as error:
            shown = ", ".join(f"{a} = {_short(v)}" for a, v in values.items())
            problem = str(error).split(": ", 1)[1] if ": " in str(error) else str(error)
            raise ConfigError(f"{source}: axes {shown}: {problem}") from None
        for controller in camp.controllers:
            doc_c = {**doc, "controller": {**doc.get("controller", {}), "kind": controller}}
            canon = json.dumps({"scenario": doc_c, "version": built_by, "dbc": dbc_hash},
                               sort_keys=True, default=str)
            key = hashlib.sha256(canon.encode()).hexdigest()[:16]
            tasks.append(Task(key, controller, values, {**doc_c, "name": f"{camp.name}-{key}"},
                              sc.name))
    return camp, tasks


def sample_points(s: Sample) -> list[dict]:
    """The ``n`` points of a ``[sample]``, seeded: per point, the choice drawn for each key
    (its nested ``uniform`` tables drawn too) and a value for each range."""
    rng = np.random.default_rng(s.seed)
    n = s.n
    drawn: dict[str, np.ndarray] = {}
    for key, (low, high) in s.ranges.items():
        if s.method == "lhs":
            u = (rng.permutation(n) + rng.random(n)) / n
        else:
            u = rng.random(n)
        drawn[key] = low + (high - low) * u
    points = []
    for i in range(n):
        point = {"choices": {}, "ranges": {k: round(float(v[i]), 6) for k, v in drawn.items()}}
        for key, options in s.choices.items():
            index = int(rng.integers(len(options)))
            point["choices"][key] = (index, _draw(options[index], rng))
        points.append(point)
    return points


def _draw(value, rng):
    """``{ uniform = [low, high] }`` tables anywhere in ``value`` drawn; the rest as given."""
    if isinstance(value, dict):
        if set(value) == {"uniform"} and isinstance(value["uniform"], list) and len(value["uniform"]) == 2:
            low, high = value["uniform"]
            return round(float(low + (high - low) * rng.random()), 6)
        return {k: _draw(v, rng) for k, v in value.items()}
    if isinstance(value, list):
        return [_draw(v, rng) for v in value]
    return value


def apply_point(doc: dict, point: dict) -> tuple[dict, dict]:
    """The document with a sample point's choices, then its ranges (a range whose path the
    document lacks is left out); and the values to report for it."""
    reported = {}
    for key, (index, value) in point["choices"].items():
        doc = scenario_mod.with_overrides(doc, {key: value})
        reported[key] = value
    for key, value in point["ranges"].items():
        try:
            doc = scenario_mod.with_overrides(doc, {key: value})
            reported[key] = value
        except KeyError:
            reported[key] = None
    return doc, reported


def _short(value) -> str:
    text = json.dumps(value, default=str)
    return text if len(text) <= 60 else text[:57] + "..."


# --- running one task (in a worker) -------------------------------------------------------------
_SLOT: list[int] | None = None     # the CPUs of this worker process


_FROZEN = False
_POOL_WORKER = False               # a local campaign's worker process (_init_worker)
_FLOOR = None                      # ... the store's floor it reads (a shared double)
# an in-process run's scratch folder (its scenario.toml and result.json, read back and
# removed when it ends; its trace and bus log stay in memory): in memory where the system
# has a tmpfs for it, where the result's fsync costs nothing (half a millisecond a run on
# this VM's disk); else, for a run as processes (its logs), and where TMPDIR names one, the
# system's temporary folder
_SCRATCH = "/dev/shm" if not os.environ.get("TMPDIR") and os.path.isdir("/dev/shm") \
    and os.access("/dev/shm", os.W_OK | os.X_OK) else None


def _end_worker(signum, _frame) -> None:
    """SIGTERM to an idle worker (the campaign stopping): it ends, as by default."""
    os._exit(128 + signum)


def _init_worker(slots, floor=None) -> None:
    global _SLOT, _POOL_WORKER, _FLOOR
    _FLOOR = floor               # the store's floor, shared (storage.Storage.floor)
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # the parent handles Ctrl-C ...
    # ... and SIGTERM: a worker that gets one (a SIGTERM to the process group, what `timeout`
    # and schedulers send, or the parent stopping the pool) ends; the parent records what
    # finished. Idle, at once; in a run, once the run is stopped and its temporary folders
    # removed (execute)
    signal.signal(signal.SIGTERM, _end_worker)
    _POOL_WORKER = True
    try:                                             # never outlive the campaign (kill -9)
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    try:
        _SLOT = slots.get_nowait()
    except Exception:
        _SLOT = None


def execute(task: Task, in_process: bool, dbc_text: str | None, timeout_s: float,
            cpus: list[int] | None = None, prepare: storage_mod.Prepare | None = None) -> dict:
    """Run one task in a temporary folder; return its files (result.json, trace.csv, bus.asc,
    scenario.toml) as text, so a Dask worker elsewhere sends them back the same way. An
    in-process run's trace and bus log are as ``prepare`` says (Storage.in_worker): written
    as stored, left out, or the in-memory recording the store writes if it keeps the run."""
    prepare = prepare or storage_mod.Prepare("defer")
    cpus = cpus if cpus is not None else _SLOT
    global _FROZEN
    if not _FROZEN:                 # once a worker: its runs' collections skip the imports
        freeze_process()
        _FROZEN = True
    if not _POOL_WORKER:
        return _execute(task, in_process, dbc_text, timeout_s, cpus, prepare)
    # a pool worker's SIGTERM mid-run: Interrupted, as the harness's (abs_bench.runner), so the
    # run stops its nodes and the temporary folders go; then the worker ends, as it would have
    # by default (a default SIGTERM left them behind, with the run's logs in them)
    signal.signal(signal.SIGTERM, raise_once)
    try:
        return _execute(task, in_process, dbc_text, timeout_s, cpus, prepare)
    except Interrupted as stopped:
        os._exit(128 + stopped.signum)
    finally:
        signal.signal(signal.SIGTERM, _end_worker)
        try:
            check_interrupted()        # one whose exception was lost (raised in a finalizer)
        except Interrupted as stopped:
            os._exit(128 + stopped.signum)


def _execute(task: Task, in_process: bool, dbc_text: str | None, timeout_s: float,
             cpus: list[int] | None, prepare: storage_mod.Prepare) -> dict:
    # the last run's garbage, before this one builds anything: the young generations only,
    # where a run's cycles are (it ran with the collector off). A full collection would scan
    # every object made since the worker froze its heap (abs_common.timing.freeze_process):
    # in a one-worker campaign, the campaign's own results, a scan that grew with every run
    gc.collect(1)
    with tempfile.TemporaryDirectory(prefix="abs-campaign-", dir=_SCRATCH if in_process else None) as tmp:
        folder = Path(tmp)
        sc_path = folder / "scenario.toml"
        sc_path.write_text(tomli_w.dumps(task.document))
        dbc = None
        if dbc_text is not None:
            dbc = str(folder / "contract.dbc")
            Path(dbc).write_text(dbc_text)
        codec = Codec(dbc)
        sc = scenario_mod.load(str(sc_path), codec)
        out = folder / "run"
        error = None
        one = in_process or sc.timing.schedule == "clock"     # virtual time: one process
        # in one process the trace and the bus log stay in memory: the store writes them only
        # for the runs it keeps (abs_bench.storage)
        recording = Recording() if one else None
        if one:           # off for the run: its nodes' loop then collects nothing on entry, where
            gc.disable()  # it would scan everything this run has built (timing.no_cyclic_gc)
        try:
            if one and cpus and hasattr(os, "sched_setaffinity"):
                os.sched_setaffinity(0, set(cpus))
            execute_run(RunRequest(sc, task.controller, out, in_process=one, scenario_path=str(sc_path),
                                   dbc=dbc, lockstep_timeout_s=timeout_s, cpus=cpus,
                                   recording=recording))
        except Exception as exc:          # recorded with its error; the campaign goes on
            error = f"{type(exc).__name__}: {exc}"
        finally:
            if one:
                gc.enable()
        files: dict[str, Any] = {}
        for name in ("result.json", "trace.csv", "bus.asc"):
            if (out / name).exists():
                files[name] = (out / name).read_text(errors="replace")
        files["scenario.toml"] = sc_path.read_text()
        files = prepare.worker_files(files, recording, _FLOOR.value if _FLOOR is not None else -math.inf)
        if error is not None or "result.json" not in files:
            files["result.json"] = json.dumps({"scenario": task.name, "controller": task.controller,
                                               "status": "failed", "reason": error or "no result"})
        return files


# --- the store --------------------------------------------------------------------------------
def stored(out: Path, task: Task) -> dict | None:
    """The stored result of a task that completed, or None (absent, failed, torn)."""
    path = out / "runs" / task.key / "result.json"
    try:
        result = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return result if result.get("status") == "completed" else None


def store(out: Path, task: Task, files: dict) -> dict:
    """Write a finished task's files into a fresh folder, then rename it into place: a run is
    stored whole or not at all, also when two campaigns store the same run at once (an older
    copy is renamed aside first, then removed). A store that cannot be written is one
    ConfigError line naming the folder; no staging folder is left behind."""
    runs = out / "runs"
    staging = None
    try:
        runs.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{task.key}-", dir=runs))
        for name, content in files.items():
            if isinstance(content, bytes):
                (staging / name).write_bytes(content)
            else:
                (staging / name).write_text(content)
        final = runs / task.key
        for _ in range(100):
            try:
                os.rename(staging, final)              # into place, if nothing is there
                staging = None
                break
            except OSError:
                if not final.exists():
                    continue
            aside = runs / f".{task.key}-old-{os.getpid()}-{os.urandom(4).hex()}"
            try:
                os.rename(final, aside)                # atomic: another store may win the race
            except FileNotFoundError:
                continue
            shutil.rmtree(aside, ignore_errors=True)
        else:
            raise OSError(f"{final}: kept changing under us")
    except OSError as error:
        raise ConfigError(f"--out {out}: cannot store run {task.key}: "
                          f"{getattr(error, 'strerror', None) or error}") from None
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
    return json.loads(files["result.json"])


# --- outputs -----------------------------------------------------------------------------------
METRICS = ("status", "verdict", "stopping_distance_m", "limit_distance_m", "distance_ratio",
           "bound_ratio", "slip_mae", "recovery_time_s", "degraded_modes", "modes_entered", "rejected_frames",
           "reason")


def bound_ratio(result: dict) -> float | None:
    """runs.csv's ``bound_ratio``: the locked-wheel bound of a run at a named physical bound
    (results.at_physical_bound), empty for every other run."""
    return result["physical_bound"]["locked_ratio"] if results.at_physical_bound(result) else None


def row(task: Task, result: dict) -> dict:
    nodes = result.get("nodes", {})
    rejected = sum((nodes.get(n) or {}).get("rejected", 0) for n in ("ecu", "plant"))
    entered = sorted({m["mode"] for m in result.get("modes", [])})
    out = {"key": task.key, "controller": task.controller}
    out.update({axis: json.dumps(v) if isinstance(v, (list, dict)) else v for axis, v in task.values.items()})
    for metric in METRICS:
        value = {"modes_entered": entered, "rejected_frames": rejected,
                 "bound_ratio": bound_ratio(result)}.get(metric, result.get(metric))
        out[metric] = ";".join("" if v is None else f"{v:.4g}" if isinstance(v, float) else str(v)
                               for v in value) if isinstance(value, list) else value
    out.update(fdi.row_values(result))      # fault detection and isolation (abs_bench.report.fdi)
    return out


def write_runs_csv(out: Path, rows: list[dict]) -> Path:
    path = out / "runs.csv"
    fields = list(dict.fromkeys(k for r in rows for k in r))
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)
    return path


# --- running -----------------------------------------------------------------------------------
def cpu_slots(workers: int) -> list[list[int]]:
    """Each local worker its own slice of the CPUs (two per run where there are enough)."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else list(range(os.cpu_count() or 1))
    per = max(1, len(cpus) // workers)
    return [cpus[i * per:(i + 1) * per] or [cpus[i % len(cpus)]] for i in range(workers)]


@dataclass
class Summary:
    total: int = 0
    executed: int = 0
    reused: int = 0
    failed: int = 0
    not_stopped: int = 0
    interrupted: bool = False
    signum: int | None = None        # the signal that interrupted it (SIGTERM: exit 143)
    keep: str = "all"                # what was kept of each run (abs_bench.storage)
    size_bytes: int | None = None    # the campaign's folder
    core: str = ""                   # compiled or pure Python (abs_common.compiled.describe)

    def line(self) -> str:
        extra = f", {self.not_stopped} did not stop" if self.not_stopped else ""
        stop = " (interrupted: rerun to finish)" if self.interrupted else ""
        size = (f"; {storage_mod.human(self.size_bytes)} on disk (traces kept: {self.keep})"
                if self.size_bytes is not None else "")
        core = f"; core: {self.core}" if self.core else ""
        return (f"{self.total} runs: {self.executed} executed, {self.reused} reused, "
                f"{self.failed} failed{extra}{stop}{size}{core}")

    @property
    def exit_code(self) -> int:
        if self.interrupted:
            return 128 + self.signum if self.signum else EXIT_INTERRUPTED
        if self.failed:
            return EXIT_FAILED
        return EXIT_NOT_STOPPED if self.not_stopped else 0


def writable(out: Path) -> None:
    """The campaign's folder exists and takes a file, or one ConfigError line (read-only,
    a plain file, a device, a full disk), before any run starts."""
    probe = out / f".write-test-{os.getpid()}"
    try:
        out.mkdir(parents=True, exist_ok=True)
        with open(probe, "w") as f:
            f.write("x" * 4096)
            f.flush()
            os.fsync(f.fileno())
    except OSError as error:
        raise ConfigError(f"--out {out}: cannot write there: {error.strerror or error}") from None
    finally:
        try:
            probe.unlink(missing_ok=True)
        except OSError:
            pass


def run_campaign(path: str, out: Path, workers: int | None = None, scheduler: str | None = None,
                 in_process: bool = False, dbc: str | None = None, progress: bool = True,
                 report: bool = True, keep: str | None = None,
                 keep_worst: int = storage_mod.WORST, trace_format: str = "csv") -> Summary:
    """``keep``: what to keep of each run's trace and bus log (abs_bench.storage: all, worst,
    failed, none; default all up to 100 runs, else the ``keep_worst`` worst and the failed);
    ``trace_format``: a kept trace as ``csv`` (gzip), ``npz`` or ``mf4`` (columnar; mf4 also
    the bus log)."""
    codec = Codec(dbc)
    camp, tasks = load(path, codec)       # everything validated before the first run
    dbc_text = load_dbc(Path(dbc)).as_dbc_string() if dbc else None
    writable(out)
    if keep is not None and keep not in storage_mod.KEEP:
        raise ConfigError(f"--keep {keep}: one of {', '.join(storage_mod.KEEP)}")
    if trace_format not in storage_mod.TRACE_FORMATS:
        raise ConfigError(f"--trace-format {trace_format}: one of {', '.join(storage_mod.TRACE_FORMATS)}")
    storage_mod.require(trace_format)     # mf4 without asammdf: said before the first run
    kept = storage_mod.Storage(storage_mod.policy(keep, len(tasks)), keep_worst,
                               trace_format=trace_format)
    summary = Summary(total=len(tasks), keep=kept.keep if kept.keep != "worst" else f"worst {keep_worst} and failed",
                      core=compiled.describe() if scheduler is None else "")   # a cluster's: its workers'
    found: dict[str, dict] = {}
    todo = []
    for task in tasks:
        result = stored(out, task)
        if result is None:
            todo.append(task)
        else:
            found[task.key] = result
            summary.reused += 1
            kept.seen(task.key, result, out / "runs" / task.key)
    bar = None
    if progress:
        bar = tqdm(total=len(tasks), initial=summary.reused, unit="run", desc=camp.name,
                   file=sys.stderr, dynamic_ncols=True)

    def finished(task: Task, files: dict) -> None:
        # a signal while a run is stored waits until it is counted: a SIGTERM between the
        # store's rename and this record left a stored run out of runs.csv
        with shielded():
            files, evicted = kept.admit(task.key, json.loads(files["result.json"]), files)
            result = store(out, task, files)
            for key in evicted:                  # pushed out of the worst: its bulky files go
                storage_mod.drop(out / "runs", key)
            found[task.key] = result
            summary.executed += 1
            summary.failed += result.get("status") != "completed"
        check_interrupted()
        if bar is not None:
            bar.update(1)
            bar.set_postfix(failed=summary.failed, refresh=False)

    try:
        if scheduler:
            _run_dask(scheduler, todo, in_process, dbc_text, camp.lockstep_timeout_s, finished,
                      kept.in_worker())
        elif todo and workers == 1:          # one worker: this process, no pool to start
            for task in todo:
                check_interrupted()
                finished(task, execute(task, in_process, dbc_text, camp.lockstep_timeout_s, [],
                                       kept.in_worker()))
        elif todo:
            _run_local(workers or max(1, (os.cpu_count() or 2) // (1 if in_process else 2)),
                       todo, in_process, dbc_text, camp.lockstep_timeout_s, finished, kept.in_worker(),
                       kept.floor)
    except KeyboardInterrupt as error:
        summary.interrupted = True
        summary.signum = getattr(error, "signum", None)
    finally:
        if bar is not None:
            bar.close()
    rows = [row(t, found[t.key]) for t in tasks if t.key in found]
    summary.not_stopped = sum(1 for t in tasks if t.key in found
                              and found[t.key].get("status") == "completed"
                              and found[t.key].get("verdict") == "not-stopped")
    try:
        write_runs_csv(out, rows)
        if report:
            campaign_report.write(out, camp, tasks, found, path)
    except OSError as error:
        raise ConfigError(f"--out {out}: runs.csv or report.md not written: "
                          f"{error.strerror or error}") from None
    summary.size_bytes = storage_mod.folder_size(out)
    return summary


def _run_local(workers: int, todo: list[Task], in_process: bool, dbc_text, timeout_s, finished,
               prepare: storage_mod.Prepare, floor_of=None) -> None:
    # fork: a worker starts as a copy of this process, with numpy, cantools, python-can and the
    # nodes already imported (spawning re-imports them in every worker: about a second each,
    # which dominated short campaigns). tqdm's monitor thread is off, so no thread is forked
    # mid-lock; elsewhere than Linux, spawn.
    ctx = multiprocessing.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    slots = ctx.Queue()
    for slot in cpu_slots(workers):
        slots.put(slot)
    # the store's floor (storage.Storage.floor), which the workers read: one double, written
    # here only, after each run stored
    floor = ctx.Value("d", floor_of() if floor_of is not None else -math.inf, lock=False)
    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                  initargs=(slots, floor))
    futures = {pool.submit(execute, t, in_process, dbc_text, timeout_s, None, prepare): t for t in todo}
    try:
        for future in cf.as_completed(futures):
            check_interrupted()
            finished(futures[future], _files_of(futures[future], future))
            if floor_of is not None:
                floor.value = floor_of()
    except BaseException:
        # a signal, or a store that failed: stop the pool without waiting on a worker that
        # may be blocked writing to it, and never leave one behind
        for future in futures:
            future.cancel()
        processes = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()
        for process in processes:
            process.join(5)
        raise
    pool.shutdown(wait=True)


def _files_of(task: Task, future) -> dict:
    try:
        return future.result()
    except Exception as error:           # a worker that died: recorded, the campaign goes on
        return {"result.json": json.dumps({"scenario": task.name, "controller": task.controller,
                                           "status": "failed", "reason": f"worker: {error}"}),
                "scenario.toml": tomli_w.dumps(task.document)}


def _run_dask(address: str, todo: list[Task], in_process: bool, dbc_text, timeout_s, finished,
              prepare: storage_mod.Prepare) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ConfigError("--scheduler needs dask.distributed: pip install 'abs-sim[cluster]'") from None
    try:
        client = Client(address, timeout="10s")
    except Exception as error:
        raise ConfigError(f"--scheduler {address}: cannot connect: {error}") from None
    try:
        futures = {client.submit(execute, t, in_process, dbc_text, timeout_s, [], prepare, key=f"abs-{t.key}",
                                 pure=False): t for t in todo}
        for future in as_completed(futures):
            check_interrupted()
            finished(futures[future], _files_of(futures[future], future))
    except KeyboardInterrupt:
        client.cancel(list(futures))
        raise
    finally:
        client.close()


def cmd_campaign(ns: argparse.Namespace) -> int:
    out = out_folder(ns.out, Path("abs-sim-out") / Path(ns.file).stem)
    file = ns.file
    if not Path(file).exists() and (bundled := _bundled(file)) is not None:
        file = bundled
    summary = run_campaign(file, out, ns.workers, ns.scheduler, ns.in_process, ns.dbc,
                           progress=not ns.no_progress, keep=ns.keep, keep_worst=ns.keep_worst,
                           trace_format=ns.trace_format)
    print(summary.line())
    print(f"  {out}/runs.csv, {out}/report.md")
    return summary.exit_code


def bundled_names() -> list[str]:
    """The bundled campaigns a user runs by name (not the bases they build on)."""
    folder = resources.files("abs_bench") / "campaigns"
    return sorted(p.name[:-5] for p in folder.iterdir()
                  if p.name.endswith(".toml") and not p.name.endswith("-base.toml"))


def _bundled(name: str) -> str | None:
    path = resources.files("abs_bench") / "campaigns" / f"{name}.toml"
    return str(path) if path.is_file() else None
