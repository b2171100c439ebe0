# The docs site: `mkdocs serve` (live) or `mkdocs build --strict` (into site/; the test suite
# builds it so, warnings as errors). Install with pip install '.[docs]'.
site_name: abs-sim
site_description: A CAN-bus ECU emulator for regenerative anti-lock braking
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            members_order: source
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  links:
    not_found: warn
    anchors: warn
nav:
  - Home: index.md
  - How-tos:
      - Write a scenario: howto/scenario.md
      - Run your own ECU against the plant: howto/own-ecu.md
      - Write a fault-injection test: howto/fault-injection-test.md
      - Write a controller: controllers.md
      - Run a campaign, on Dask too: howto/campaign.md
      - Move to vcan and hardware: howto/hardware.md
      - Python API: api.md
      - A notebook: examples/notebook.md
  - Reference:
      - Running: running.md
      - Scenario files and result.json: scenarios.md
      - Bus-level fault injection: fault-injection.md
      - Campaigns: campaigns.md
      - Degradation: degradation.md
      - Architecture, frames and SecOC: architecture.md
      - Diagnostics, UDS and DTCs: diagnostics.md
  - Design:
      - Controllers, observers and models: design.md
      - Notes on the paper's equations: paper-notes.md
      - The robustness campaign: robustness.md
      - Controllers compared: controllers-compared.md
      - Schedules on the robustness map: schedules-robustness.md
      - Fault detection on the robustness map: fdi-robustness.md
      - Fault detection on the wide sample: fdi-wide.md
      - Schedules on the wide sample: schedules-wide.md
      - Schedules with node stalls: schedules-wide-stalls.md
      - Virtual time against the wall clock: virtual-time.md
      - Results and benchmarks: measurements.md
      - Results tables: results.md
      - Benchmarks, lockstep: benchmarks.md
      - Benchmarks, real time: bench-realtime.md
      - Real-time sweep: realtime-sweep.md
      - The integrator: integrator.md
      - Layout and dependencies: maintainers.md
