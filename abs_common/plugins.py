"""Where plug-in controllers are registered, read without importing any of them: the
entry-point group ``abs_sim.controllers`` (name -> ``package.module:Name``). The built-ins
are registered there by this project's pyproject.toml and known here too, so a source tree
that was never installed still finds them. ecu.controllers loads them; the scenario schema
checks a name against this list without importing ECU code."""

from __future__ import annotations

from importlib.metadata import entry_points

GROUP = "abs_sim.controllers"
BUILT_IN = {"smc": "ecu.controllers:SMC", "aftsmc": "ecu.controllers:AFTSMC"}


def registered_controllers() -> dict[str, str]:
    """Registered controller names -> their ``module:Name``."""
    found = dict(BUILT_IN)
    for ep in entry_points(group=GROUP):
        found[ep.name] = ep.value
    return found


def controller_problem(spec: str) -> str | None:
    """Why ``spec`` names no controller (None if it is registered or ``module:Name``)."""
    if ":" in spec or spec in registered_controllers():
        return None
    return (f"{spec!r} is neither a registered controller ({', '.join(sorted(registered_controllers()))}) "
            "nor package.module:Name")
