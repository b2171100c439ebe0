"""The bench: the harness (``abs-sim``), the scenario schema, the fault-injecting gateway,
reports, campaigns, the pytest plugin, and the Python API every one of them uses:

    import abs_bench
    run = abs_bench.run("paper-fig8", controller="aftsmc")      # -> abs_bench.Run
    table = abs_bench.run_campaign("robustness", workers=2)          # -> abs_bench.Campaign

It drives the plant and the ECU; neither imports it.
"""

from .api import Campaign, Run, build_scenario, run, run_campaign
from .scenario import Scenario

__all__ = ["Campaign", "Run", "Scenario", "build_scenario", "run", "run_campaign"]
