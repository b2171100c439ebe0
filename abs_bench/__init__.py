"""The bench: the harness (``abs-sim``), the scenario schema, the fault-injecting gateway,
reports, campaigns and the pytest plugin. It drives the plant and the ECU; neither imports it
(the plant's command-line shell reads scenarios through it)."""
