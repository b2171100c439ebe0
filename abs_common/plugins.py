"""Where plug-in controllers are registered, read without importing any of them: the
entry-point group ``abs_sim.controllers`` (name -> ``package.module:Name``). The built-ins
are registered there by this project's pyproject.toml and known here too, so a source tree
that was never installed still finds them. ecu.controllers loads them; the scenario schema
checks a name against this list without importing ECU code."""

from __future__ import annotations

import functools
from importlib.metadata import entry_points

GROUP = "abs_sim.controllers"
BUILT_IN = {"smc": "ecu.controllers:SMC", "aftsmc": "ecu.controllers:AFTSMC"}


def registered_controllers() -> dict[str, str]:
    """Registered controller names -> their ``module:Name``."""
    return dict(_registered())


@functools.cache
def _registered() -> tuple[tuple[str, str], ...]:
    """Read once a process (the scan of the installed packages takes about 8 ms, and a
    campaign worker asks for every run); a package installed later needs a new process."""
    found = dict(BUILT_IN)
    for ep in entry_points(group=GROUP):
        found[ep.name] = ep.value
    return tuple(found.items())


def controller_problem(spec: str) -> str | None:
    """Why ``spec`` names no controller (None if it is registered or ``module:Name``)."""
    if ":" in spec or spec in registered_controllers():
        return None
    return (f"{spec!r} is neither a registered controller ({', '.join(sorted(registered_controllers()))}) "
            "nor package.module:Name")
