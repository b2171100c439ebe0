"""The ``abs_sim`` pytest fixture: bus-level fault-injection tests in a few lines.

    def test_wheel_speed_loss_is_bridged(abs_sim):
        run = abs_sim.run("paper-fig8", controller="aftsmc", bus_faults=[
            {"frame": "WheelSpeed", "action": "drop", "start_s": 0.5, "probability": 0.1}])
        assert run.ratio < 1.05
        assert run.first_mode("ecu", "ObserverBridge") is None

Each ``run`` is a real lockstep run: the ECU and the plant as processes on their own bus
segments, this project's fault-injecting gateway between them (``abs_bench.run`` with
``in_process=False``, in a folder of the test's own). Installed with the package (entry
point ``pytest11``), so any project's tests can use it. ``run`` returns an
:class:`abs_bench.Run` whatever happened: check ``run.status`` and ``run.verdict``
(``run["key"]`` reads result.json).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from abs_common.timing import LOCKSTEP_TIMEOUT_BUS_FAULTS_S

from .api import Run, first_mode, run
from .diag import expect_dtcs


class AbsSim:
    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.runs = 0

    def run(self, scenario: str = "paper-fig8", controller: str | None = None,
            bus_faults: list[dict] = (), lockstep_timeout_s: float = LOCKSTEP_TIMEOUT_BUS_FAULTS_S,
            in_process: bool = False) -> Run:
        """Run ``scenario`` (a bundled name, a path, a document or a Scenario) with extra
        ``[[bus_fault]]`` rules, as processes on a bus (``in_process=True``: in this process)."""
        self.runs += 1
        return run(scenario, controller, bus_faults=bus_faults, in_process=in_process,
                   out=self.folder / f"run-{self.runs}", lockstep_timeout_s=lockstep_timeout_s)

    first_mode = staticmethod(first_mode)    # abs_bench.api.first_mode: a Run or its result.json
    expect_dtcs = staticmethod(expect_dtcs)  # abs_bench.diag.expect_dtcs: assert on the DTCs set


@pytest.fixture
def abs_sim(tmp_path) -> AbsSim:
    return AbsSim(tmp_path)
