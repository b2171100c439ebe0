"""The bench: quarter-car physics, actuators, sensors, faults, and the scenario harness."""
