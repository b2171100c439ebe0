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

**Native inits.** mypyc compiles a record (abs_common.records) into a native class, but leaves
its ``__init__`` to the dataclass decorator, which writes it in Python at import: building a
record from compiled code then runs that Python function and sets each field through its
member's descriptor, about 0.9 k instructions a field (a sixth of a run). So the build compiles
each compiled module's records with an ``__init__`` of its own, written by :func:`native_inits`
from the fields the class declares: the same parameters, defaults and ``__post_init__`` call as
the dataclass's, each field stored straight into the C struct. It is written into the build's
copy of the source, on the blank line after the class (no line moves, so a compiled module's
tracebacks name the lines of the checked-in file); the checked-in source has no second copy of
any field. A record the transform cannot write the same ``__init__`` for (a base class, a
default factory, ``kw_only``, ``InitVar``, an ``__init__`` of its own, a subclass of its
own in the module) keeps the dataclass's.
``tests/test_compiled.py`` holds the written ``__init__`` to the dataclass's signature on every
compiled record; the same-runs digests and ``tests/test_records.py`` on a compiled build hold
what it builds.

Only stdlib here: ``setup.py`` reads this file before anything is installed.
"""

from __future__ import annotations

import ast
import importlib.machinery
import importlib.util

# the hot modules of a cycle: the ECU's pure core and its helpers (its parameters and the
# built-in control laws among them: read every step), the plant's physics, faults, sensors
# and road (each step), SecOC's MAC and the freshness bookkeeping (two MACs a frame), the
# frame counts, the codec and the receive gate, and the two nodes around them. What is
# compiled must type-check under mypy (no errors), and its classes must keep to fixed
# attributes (docs/maintainers.md, "The compiled core")
MODULES = (
    "abs_common.regen",
    "plant_emulator.physics",
    "plant_emulator.faults",
    "plant_emulator.sensors",
    "plant_emulator.config",
    "ecu.smc",
    "ecu.laws",
    "ecu.observers",
    "ecu.setpoint",
    "ecu.distribution",
    "ecu.degrade",
    "ecu.plausibility",
    "ecu.frames",
    "ecu.dtc",
    "ecu.params",
    "ecu.core",
    "abs_common.secoc",
    "abs_common.stats",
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


def _is_record(node: ast.ClassDef) -> bool:
    return any(isinstance(d, ast.Name) and d.id == "record"
               or isinstance(d, ast.Attribute) and d.attr == "record" for d in node.decorator_list)


def _field_default(value: ast.expr | None) -> tuple[bool, str | None]:
    """(whether the transform can write this field, its default's source or None)."""
    if value is None:
        return True, None
    if isinstance(value, ast.Call) and getattr(value.func, "id", getattr(value.func, "attr", "")) == "field":
        names = {k.arg for k in value.keywords}
        if value.args or names - {"default", "repr", "compare", "hash", "metadata"}:
            return False, None               # default_factory, init=False, kw_only, ...
        default = next((k.value for k in value.keywords if k.arg == "default"), None)
        return True, None if default is None else ast.unparse(default)
    return True, ast.unparse(value)


def native_init(node: ast.ClassDef) -> str | None:
    """One line: the record's ``__init__`` as the dataclass decorator would make it, storing
    each field by assignment (compiled, a native attribute store); None where it cannot be the
    same (a base class, a default factory, ``kw_only``, ``InitVar``, an ``__init__`` of its own)."""
    if node.bases or node.keywords or not _is_record(node):
        return None
    params, stores = ["self"], []
    post_init = False
    for stmt in node.body:
        if isinstance(stmt, ast.FunctionDef):
            if stmt.name == "__init__":
                return None
            post_init |= stmt.name == "__post_init__"
        elif isinstance(stmt, ast.AnnAssign):
            if not isinstance(stmt.target, ast.Name):
                return None
            kind = ast.unparse(stmt.annotation)
            if "ClassVar" in kind:
                continue
            if "InitVar" in kind or "KW_ONLY" in kind:
                return None
            ok, default = _field_default(stmt.value)
            if not ok:
                return None
            name = stmt.target.id
            params.append(f"{name}: {kind}" + ("" if default is None else f" = {default}"))
            stores.append(f"self.{name} = {name}")
    if post_init:
        stores.append("self.__post_init__()")
    return f"    def __init__({', '.join(params)}) -> None: {'; '.join(stores) or 'pass'}"


def native_inits(source: str) -> str:
    """``source`` with an ``__init__`` written into every record :func:`native_init` can write
    one for, each on the first blank line after its class (only comments between), or after
    the last line for a record that ends the module, so that every other line keeps its
    number."""
    lines = source.splitlines(keepends=True)
    tree = ast.parse(source)
    classes = [n for n in tree.body if isinstance(n, ast.ClassDef)]
    # a base of another class keeps the dataclass's: mypyc's constructor of a subclass passes
    # a base's compiled __init__ the wrong arguments (its C does not compile)
    bases = {b.id for n in classes for b in n.bases if isinstance(b, ast.Name)}
    for node in sorted(classes, key=lambda n: n.lineno, reverse=True):
        init = native_init(node) if node.name not in bases else None
        if init is None:
            continue
        at = node.end_lineno or node.lineno      # 0-based index of the line after the class
        while at < len(lines) and lines[at].lstrip().startswith("#"):
            at += 1
        if at < len(lines) and not lines[at].strip():
            lines[at] = init + "\n"
        else:
            lines.insert(at, init + "\n")
    return "".join(lines)
