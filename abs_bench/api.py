"""The bench's Python API: one run, one campaign, and scenarios built in code.

    import abs_bench

    run = abs_bench.run("paper-fig8", controller="aftsmc")
    run.verdict, run.ratio            # ('stopped', 1.011)
    run.trace["slip"]                 # numpy structured array, one row per control step

    sc = abs_bench.build_scenario("paper-fig8", vehicle={"mass_kg": 400.0}, road={"preset": "wet-asphalt"})
    abs_bench.run(sc, controller="smc", schedule="clock")

    table = abs_bench.run_campaign("robustness", workers=2)
    table.rows[0]["distance_ratio"]

Every front end goes through the same two functions of the bench (``abs-sim run``'s runs,
campaigns, the pytest plugin): a run in this process (``in_process=True``, the default:
lockstep, or the clock schedule in simulated time) or as the ECU and plant processes on a
loopback bus (``in_process=False``: what ``abs-sim run`` does).
"""

from __future__ import annotations

import copy
import re
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from abs_common.cli import EXIT_OK
from abs_common.errors import ConfigError

from . import scenario as scenario_mod
from .report import results
from .runner import RunRequest, execute

SCHEDULES = ("frame", "clock")


@dataclass
class Run:
    """One run: its result.json (``result``), where its files are (``out``), and views."""
    result: dict
    out: Path

    @property
    def status(self) -> str:
        """completed | failed | interrupted"""
        return self.result["status"]

    @property
    def verdict(self) -> str | None:
        """stopped | stopped-degraded | not-stopped (None if the run did not complete)"""
        return self.result.get("verdict")

    @property
    def ratio(self) -> float | None:
        """Stopping distance over the physical limit (the ideal ABS on this road)."""
        return self.result.get("distance_ratio")

    @property
    def stopping_distance_m(self) -> float | None:
        """From brake onset until the true speed fell to the scenario's end speed."""
        return self.result.get("stopping_distance_m")

    @property
    def limit_distance_m(self) -> float | None:
        """What no controller can beat on this road and car (the ideal ABS)."""
        return self.result.get("limit_distance_m")

    @property
    def physical_bound(self) -> dict | None:
        """A brake stuck above the tyre's torque, named with its bounds (``locked_ratio``,
        ``best_ratio``, ``cause``; docs/robustness.md), or None: the limit is the bound."""
        return self.result.get("physical_bound")

    @property
    def modes(self) -> list[dict]:
        """Mode changes of both nodes: [{t_s, node, mode}, ...]."""
        return self.result.get("modes", [])

    @property
    def dtcs(self) -> dict[str, dict]:
        """The DTCs the ECU set, by code (dbc/dtcs.toml): status byte, first_failed_s,
        healed_s, occurrences, snapshot. ``result["fault_detection"]`` scores them."""
        return {d["code"]: d for d in (self.result.get("diagnostics") or {}).get("dtcs", [])}

    @property
    def exit_code(self) -> int:
        """What ``abs-sim run`` would exit with for this run."""
        return results.exit_code(self.result)

    @cached_property
    def trace(self) -> np.ndarray:
        """trace.csv as a numpy structured array (field names: the CSV's header)."""
        columns = results.read_trace(self.out / "trace.csv")
        names = [n for n, v in columns.items() if v]
        rows = len(columns[names[0]]) if names else 0
        table = np.zeros(rows, dtype=[(n, "f8") for n in names])
        for n in names:
            table[n] = columns[n][:rows]
        return table

    def first_mode(self, node: str, mode: str, after_s: float = 0.0) -> float | None:
        """When ``node`` ("ecu" or "plant") first entered ``mode`` at or after ``after_s``."""
        return first_mode(self.result, node, mode, after_s)

    def __getitem__(self, key: str):
        """result.json's ``key`` (``run["out"]``: the folder)."""
        return str(self.out) if key == "out" else self.result[key]

    def __repr__(self) -> str:
        return f"Run({results.one_line(self.result)!r}, out={str(self.out)!r})"


def first_mode(result: Run | dict, node: str, mode: str, after_s: float = 0.0) -> float | None:
    """When ``node`` first entered ``mode`` at or after ``after_s`` in a run (its result.json
    or its Run), or None."""
    for change in result["modes"]:
        if change["node"] == node and change["mode"] == mode and change["t_s"] >= after_s:
            return change["t_s"]
    return None


def _merge(base: dict, changes: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def build_scenario(base: str | Path | None = None, **tables: Any) -> scenario_mod.Scenario:
    """A scenario built in code: ``base`` (a bundled name or a TOML path; none: the schema's
    defaults) with ``tables`` merged over it, table by table (``vehicle={"mass_kg": 400}``
    changes one key; a list such as ``fault=[...]`` replaces the base's). Validated as a file
    is: ConfigError naming the key on a bad value."""
    doc, source = scenario_mod.load_document(str(base)) if base is not None else ({}, "<code>")
    doc = _merge(doc, tables)
    name = doc.get("name") or (Path(str(base)).stem if base is not None else "scenario")
    return scenario_mod.from_dict(doc, f"{source} (in code)" if base is not None else source,
                                  default_name=name)


def _as_scenario(sc) -> scenario_mod.Scenario:
    if isinstance(sc, scenario_mod.Scenario):
        return sc
    if isinstance(sc, dict):
        return build_scenario(None, **sc)
    return scenario_mod.load(str(sc))


def run(sc: str | Path | dict | scenario_mod.Scenario = "paper-fig8", controller: Any = None, *,
        schedule: str | None = None, in_process: bool = True, out: str | Path | None = None,
        bus_faults: Sequence[dict] = (), dbc: str | None = None, key: bytes | None = None,
        lockstep_timeout_s: float | None = None) -> Run:
    """Run one scenario and return its :class:`Run`.

    ``sc``: a bundled name, a TOML path, a document (dict) or a :class:`Scenario`.
    ``controller``: ``"smc"``, ``"aftsmc"``, a plug-in's name, ``"package.module:Name"`` or a
    Controller object (in-process only); default the scenario's ``[controller] kind``.
    ``schedule``: ``"frame"`` (lockstep) or ``"clock"`` (the ECU releases on its own clock;
    in-process in simulated time, as processes on the wall clock); default the scenario's
    ``[timing] schedule``. ``bus_faults``: extra ``[[bus_fault]]`` rules. ``out``: the run's
    folder (default: a new temporary folder, kept). ``key``: a SecOC key shared by runs
    (default: a fresh one per run)."""
    sc = _as_scenario(sc)
    if schedule is not None:
        if schedule not in SCHEDULES:
            raise ConfigError(f"schedule {schedule!r} is not one of {', '.join(SCHEDULES)}")
        sc = scenario_mod.with_timing(sc, schedule=schedule)
    if bus_faults:
        doc = scenario_mod.to_document(sc)
        doc["bus_fault"] = list(doc.get("bus_fault", [])) + [dict(r) for r in bus_faults]
        sc = scenario_mod.from_dict(doc, sc.source, default_name=sc.name)
    controller = sc.controller.kind if controller is None else controller
    folder = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix=f"abs-sim-{sc.name}-"))
    result = execute(RunRequest(sc, controller, folder, in_process=in_process, dbc=dbc, key=key,
                                lockstep_timeout_s=lockstep_timeout_s,
                                realtime=not in_process and sc.timing.schedule == "clock"))
    return Run(result, folder)


@dataclass
class Campaign:
    """A campaign's outcome: the runs.csv rows, the summary, and its folder."""
    rows: list[dict]
    out: Path
    summary: Any = field(repr=False)

    @property
    def exit_code(self) -> int:
        return self.summary.exit_code

    @property
    def ok(self) -> bool:
        return self.summary.exit_code == EXIT_OK

    def column(self, name: str) -> np.ndarray:
        """One metric over the runs, as floats (NaN where a run has none)."""
        def num(v):
            try:
                return float(v)
            except (TypeError, ValueError):
                return np.nan
        return np.array([num(r.get(name)) for r in self.rows])


def run_campaign(file: str | Path, out: str | Path | None = None, *, workers: int | None = None,
             in_process: bool = True, scheduler: str | None = None, dbc: str | None = None,
             progress: bool = False, keep: str | None = None,
             trace_format: str = "csv") -> Campaign:
    """Run a campaign (a bundled name such as ``"robustness"`` or a TOML path) and return its
    table. A folder that already holds some of its runs reuses them (resumable)."""
    import csv

    from . import campaign as campaign_mod
    path = str(file)
    if not Path(path).exists() and (bundled := campaign_mod._bundled(path)) is not None:
        path = bundled
    folder = Path(out) if out is not None else Path("abs-sim-out") / re.sub(r"\.toml$", "", Path(path).name)
    summary = campaign_mod.run_campaign(path, folder, workers, scheduler, in_process, dbc, progress=progress,
                                        keep=keep, trace_format=trace_format)
    with open(folder / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return Campaign(rows, folder, summary)
