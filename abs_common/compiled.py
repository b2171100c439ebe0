"""The compiled core: which modules the build compiles with mypyc, and which this process runs.

One source, two ways to run it. ``setup.py`` compiles :data:`MODULES` with mypyc (a compiler
from the mypy project that turns type-annotated Python into a C extension module of the same
name) when it can: a C compiler, and the ``mypy`` the build system pins. It falls back to the
pure-Python modules, saying so in the build log, when it cannot, when ``ABS_SIM_PURE=1`` is set,
and for an editable install (``pip install -e``): a module built in place would shadow the
``.py`` beside it after an edit. The pure-Python modules are always installed; an extension
module is imported before a ``.py`` of the same name, so a compiled build runs compiled.

Both ways compute the same bits: mypyc's floats are C doubles, the interpreter's are too, and
the same libm ``exp`` is called. ``tests/test_compiled.py`` runs every bundled scenario with
every controller on both schedules both ways and compares the digests of trace.csv and
result.json; ``benchmarks/bench_compiled.py`` times the two, ``benchmarks/count_instructions.py
--against installed`` counts their instructions.

Only stdlib here: ``setup.py`` reads :data:`MODULES` from this file before anything is installed.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util

# the hot modules of a cycle: the ECU's pure core and its helpers, the plant's physics, SecOC's
# MAC and the freshness bookkeeping (two MACs a frame), the codec and the receive gate, and the
# two nodes around them. What is compiled must type-check
# under mypy (no errors), and its classes must keep to fixed attributes (docs/maintainers.md,
# "The compiled core")
MODULES = (
    "abs_common.regen",
    "plant_emulator.physics",
    "ecu.smc",
    "ecu.observers",
    "ecu.setpoint",
    "ecu.distribution",
    "ecu.degrade",
    "ecu.plausibility",
    "ecu.frames",
    "ecu.dtc",
    "ecu.core",
    "abs_common.secoc",
    "abs_common.freshness",
    "abs_common.codec",
    "abs_common.gate",
    "ecu.node",
    "plant_emulator.node",
)


def source_file(module: str) -> str:
    """The module's ``.py`` path relative to the project's root (what mypyc is given)."""
    return module.replace(".", "/") + ".py"


def loaded() -> dict[str, bool]:
    """For each of :data:`MODULES`: is it a compiled extension module in this environment?"""
    suffixes = tuple(importlib.machinery.EXTENSION_SUFFIXES)
    found = {}
    for module in MODULES:
        spec = importlib.util.find_spec(module)
        found[module] = bool(spec and spec.origin and spec.origin.endswith(suffixes))
    return found


def describe() -> str:
    """One line for a summary: ``compiled (mypyc, N of N modules)`` or ``pure Python (...)``."""
    compiled = sum(loaded().values())
    if not compiled:
        return "pure Python (no compiled build installed: see abs_common.compiled)"
    return f"compiled (mypyc, {compiled} of {len(MODULES)} modules)"
