"""The ``abs_sim`` pytest fixture: bus-level fault-injection tests in a few lines.

    def test_wheel_speed_loss_is_bridged(abs_sim):
        result = abs_sim.run("paper-fig8", controller="aftsmc", bus_faults=[
            {"frame": "WheelSpeed", "action": "drop", "start_s": 0.5, "probability": 0.1}])
        assert result["distance_ratio"] < 1.05
        assert abs_sim.first_mode(result, "ecu", "ObserverBridge") is None

Each ``run`` is a real lockstep run: the ECU and the plant as processes on their own bus
segments, this project's fault-injecting gateway between them. Installed with the package
(entry point ``pytest11``), so any project's tests can use it. ``run`` returns result.json
whatever happened: check ``result["status"]`` and ``result["verdict"]``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import tomli_w

from abs_common.busopen import BusSpec
from abs_common.loopback import fresh_channel
from abs_common.timing import LOCKSTEP_TIMEOUT_BUS_FAULTS_S

from . import scenario as scenario_mod
from .runner import run_one


class AbsSim:
    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.runs = 0

    def run(self, scenario: str = "paper-fig8", controller: str | None = None,
            bus_faults: list[dict] = (), lockstep_timeout_s: float = LOCKSTEP_TIMEOUT_BUS_FAULTS_S, seed: int = 0) -> dict:
        """Run ``scenario`` (a bundled name or a path) with extra ``[[bus_fault]]`` rules;
        returns result.json as a dict (its ``out`` key: where the run's files are)."""
        self.runs += 1
        doc, _ = scenario_mod.load_document(scenario)
        doc["bus_fault"] = list(doc.get("bus_fault", [])) + [dict(rule) for rule in bus_faults]
        path = self.folder / f"scenario-{self.runs}.toml"
        path.write_text(tomli_w.dumps(doc))
        sc = scenario_mod.load(str(path))
        out = self.folder / f"run-{self.runs}"
        result = run_one(str(path), sc, controller or sc.controller.kind, out,
                         BusSpec("udp_loopback", fresh_channel()), None, lockstep_timeout_s)
        result["out"] = str(out)
        return result

    @staticmethod
    def first_mode(result: dict, node: str, mode: str, after_s: float = 0.0) -> float | None:
        """When ``node`` first entered ``mode`` (at or after ``after_s``), or None."""
        for change in result["modes"]:
            if change["node"] == node and change["mode"] == mode and change["t_s"] >= after_s:
                return change["t_s"]
        return None


@pytest.fixture
def abs_sim(tmp_path) -> AbsSim:
    return AbsSim(tmp_path)
