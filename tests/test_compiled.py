"""The compiled core computes what the pure-Python one does, bit for bit (abs_common.compiled).

``pip install .`` (the README's set-up, and .ci/run's) compiles the hot modules with mypyc
where it can; the tests themselves import this checkout's source, the pure-Python modules.
This test runs ``benchmarks/same_runs.py`` both ways, in processes of their own: every
bundled scenario with both controllers on both schedules, and a sample of the robustness
campaign, then compares the digests of every trace.csv and result.json.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from abs_common import compiled

ROOT = Path(__file__).resolve().parents[1]
SAME_RUNS = ROOT / "benchmarks" / "same_runs.py"


def _env() -> dict:
    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}


def _installed_compiled(tmp_path: Path) -> int:
    """How many of the modules the installed package (not this checkout) has compiled."""
    done = subprocess.run(
        [sys.executable, "-c", "from abs_common import compiled; print(sum(compiled.loaded().values()))"],
        cwd=tmp_path, env=_env(), capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"abs-sim is not installed in this environment: {done.stderr.strip()[-200:]}")
    return int(done.stdout)


def test_a_wheel_built_where_a_c_compiler_works_is_compiled(tmp_path):
    """The build falls back to pure Python on any type error a compiled module gains, saying so
    only in the build log: an installed wheel (not an editable install, not ABS_SIM_PURE=1)
    on a machine with a C compiler must hold every compiled module, or CI would pass on a
    build that compiled nothing."""
    done = subprocess.run([sys.executable, "-c", "import abs_common; print(abs_common.__file__)"],
                          cwd=tmp_path, env=_env(), capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip("abs-sim is not installed in this environment")
    if Path(done.stdout.strip()).resolve().is_relative_to(ROOT):
        pytest.skip("an editable install: pure Python by design")
    if os.environ.get("ABS_SIM_PURE") == "1":
        pytest.skip("ABS_SIM_PURE=1")
    cc = sysconfig.get_config_var("CC") or "cc"
    if subprocess.run(f"{cc} --version", shell=True, capture_output=True).returncode != 0:
        pytest.skip(f"no working C compiler ({cc})")
    assert _installed_compiled(tmp_path) == len(compiled.MODULES), (
        "the installed build is pure Python although a C compiler works: a compiled module "
        "no longer type-checks under mypyc (pip install -v . says which line)")


def test_the_checkout_runs_the_pure_python_modules():
    assert not any(compiled.loaded().values()), \
        "a compiled module in the source tree shadows its .py (remove the *.so files)"
    assert compiled.describe().startswith("pure Python")
    for module in compiled.MODULES:
        assert (ROOT / compiled.source_file(module)).is_file(), module


@pytest.mark.process
def test_the_compiled_core_gives_the_same_traces_and_results_as_pure_python(tmp_path):
    n = _installed_compiled(tmp_path)
    if n == 0:
        pytest.skip("the installed abs-sim is pure Python (an editable install, ABS_SIM_PURE=1 "
                    "or no C compiler): nothing compiled to compare")
    assert n == len(compiled.MODULES), "a build holds all the compiled modules or none"
    digests = {}
    for mode, flags in (("pure", []), ("compiled", ["--installed"])):
        out = tmp_path / f"{mode}.txt"
        done = subprocess.run([sys.executable, str(SAME_RUNS), "--every", "40", "--out", str(out),
                               *flags], cwd=tmp_path, env=_env(), capture_output=True, text=True)
        assert done.returncode == 0, done.stderr[-2000:]
        assert ("core compiled" in done.stderr) == (mode == "compiled"), done.stderr
        digests[mode] = out
    lines = digests["pure"].read_text().splitlines()
    assert len(lines) >= 16 + 9        # 4 scenarios x 2 schedules x 2 controllers; 396 / 40
    compare = subprocess.run([sys.executable, str(SAME_RUNS), "--compare", str(digests["pure"]),
                              str(digests["compiled"])], capture_output=True, text=True)
    assert compare.returncode == 0, compare.stdout[-3000:]
    assert compare.stdout.strip().endswith("0 differ")


MEMORY = """
import gc, sys, tempfile, tracemalloc
from pathlib import Path
from abs_bench import api
from abs_common import compiled
print(compiled.describe().split(" ")[0])
tmp = Path(tempfile.mkdtemp())
for schedule in ("frame", "clock"):
    api.run("paper-fig8", "aftsmc", schedule=schedule, out=tmp / (schedule + "0"))
    gc.collect()
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for i in range(1, 4):
        api.run("paper-fig8", "aftsmc", schedule=schedule, out=tmp / (schedule + str(i)))
    gc.collect()
    print(schedule, (tracemalloc.get_traced_memory()[0] - before) // 3)
    tracemalloc.stop()
"""


@pytest.mark.process
def test_a_processs_runs_give_back_the_memory_they_take_pure_and_compiled(tmp_path):
    """A campaign's worker runs thousands of stops in one process, each of them must give
    back what it allocated. The compiled build of mypy 1.13's mypyc kept the left operand of
    every ``bytes + bytes`` (mypyc/mypyc#1192): about 0.8 MB a paper-fig8 stop, 2.4 GB in a
    worker of the robustness campaign. Pure Python keeps about 2 kB a stop (caches)."""
    builds = [("pure", {**_env(), "PYTHONPATH": str(ROOT)})]
    if _installed_compiled(tmp_path):
        builds.append(("compiled", _env()))
    for mode, env in builds:
        done = subprocess.run([sys.executable, "-c", MEMORY], cwd=tmp_path, env=env,
                              capture_output=True, text=True)
        assert done.returncode == 0, done.stderr[-2000:]
        first, *rows = done.stdout.split("\n")
        assert first == mode, done.stdout
        for row in filter(None, rows):
            schedule, kept = row.split()
            assert int(kept) < 50_000, f"{mode}, {schedule} schedule: {kept} bytes kept a run"


# the unit tests of the compiled modules, run again on the compiled build (the nodes' too: the
# two-process runs start the installed package's nodes); but for those that monkeypatch what a
# compiled module calls: a method of an instance (a native class refuses it) or a function
# another compiled module calls (bound when it was compiled: the patch is never called)
UNIT_TESTS = ("test_gate.py", "test_receive_rules.py", "test_dbc.py", "test_ecu_core.py",
              "test_observers.py", "test_physics.py", "test_diagnostics.py", "test_verdicts.py",
              "test_freshness.py", "test_secoc.py", "test_records.py", "test_steplog.py",
              "test_time_triggered.py", "test_virtual_time.py", "test_end_to_end.py",
              "test_bus_faults.py", "test_controllers.py")
MONKEYPATCHED = {   # name: how many tests it is (parameters)
    "test_an_exception_inside_the_gate_is_counted_not_raised": 1,                # test_gate.py
    "test_a_gate_without_a_trip_accepts_nothing_and_one_mac_is_tried_per_frame": 1,  # test_freshness.py
    "test_the_plant_integrator_matches_rk4_on_every_bundled_scenario": 1,        # physics.step
    "test_after_an_ecu_stall_its_steps_compute_for_the_plants_cycle_again": 3,   # ecu.core.step
}

@pytest.mark.process
def test_the_compiled_modules_pass_their_unit_tests_compiled(tmp_path):
    """Their error paths too (bad frames, replays, DBC checks, DTC debouncing), which the
    bundled scenarios do not reach: the same tests, importing the installed package."""
    if _installed_compiled(tmp_path) == 0:
        pytest.skip("the installed abs-sim is pure Python: nothing compiled to test")
    here = Path(__file__).resolve().parent
    code = ("import sys, pytest\n"
            "from abs_common import compiled\n"
            "assert all(compiled.loaded().values()), compiled.describe()\n"
            "sys.exit(pytest.main(sys.argv[1:]))\n")
    done = subprocess.run(       # -P: no working folder on sys.path, as under python -m pytest
        [sys.executable, "-P", "-c", code, "-q", "-p", "no:cacheprovider", "-W", "ignore",
         f"--rootdir={tmp_path}", *(str(here / t) for t in UNIT_TESTS),
         "-k", " and ".join(f"not {name}" for name in MONKEYPATCHED)],
        cwd=tmp_path, env=_env(), capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert " passed" in done.stdout and " failed" not in done.stdout
    assert f"{sum(MONKEYPATCHED.values())} deselected" in done.stdout, done.stdout[-500:]   # just those


BUILTINS = {"float", "int", "str", "bool", "bytes", "tuple", "list", "dict", "set", "frozenset", "None"}


def _names_bound_before(tree, stop) -> set[str]:
    bound = set()
    for node in tree.body:
        if node is stop:
            break
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            bound |= {(a.asname or a.name).split(".")[0] for a in node.names}
        elif isinstance(node, (ast.ClassDef, ast.FunctionDef)):
            bound.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            bound |= {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
    return bound


def _compiled_module_aliases(tree, module: str) -> set[str]:
    """The names the module binds to compiled modules (``from . import observers as obs``)."""
    package = module.rsplit(".", 1)[0]
    found = set()
    for node in tree.body:
        if isinstance(node, ast.ImportFrom):
            base = package if node.level else ""
            base = ".".join(p for p in (base, node.module) if p)
            found |= {a.asname or a.name for a in node.names if f"{base}.{a.name}" in compiled.MODULES}
        elif isinstance(node, ast.Import):
            found |= {a.asname for a in node.names if a.asname and a.name in compiled.MODULES}
    return found


@pytest.mark.parametrize("module", compiled.MODULES)
def test_a_compiled_modules_records_name_their_field_types_as_mypyc_finds_them(module):
    """mypyc builds a record's ``__annotations__`` (which dataclasses reads) by looking each
    field's type up by its bare name in the module's globals, unless the type is a builtin it
    knows or a class of a compiled module: ``np.ndarray`` is looked up as ``ndarray``, and
    ``object`` is not found at all. The module then fails at import, compiled only. So a field
    of a compiled module's record is typed by a name the module binds before the class (or
    ``Any`` for anything)."""
    tree = ast.parse((ROOT / compiled.source_file(module)).read_text())
    compiled_names = _compiled_module_aliases(tree, module)
    wrong = []
    for cls in (n for n in tree.body if isinstance(n, ast.ClassDef)):
        bound = _names_bound_before(tree, cls) | BUILTINS
        for field in (s for s in cls.body if isinstance(s, ast.AnnAssign)):
            for node in ast.walk(field.annotation):
                if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                        and node.value.id not in compiled_names:
                    wrong.append(f"{cls.name}.{ast.unparse(field.target)}: {ast.unparse(node)}")
                elif isinstance(node, ast.Name) and node.id not in bound and not any(
                        isinstance(p, ast.Attribute) and p.value is node for p in ast.walk(field.annotation)):
                    wrong.append(f"{cls.name}.{ast.unparse(field.target)}: {node.id}")
    assert not wrong, wrong


HOT_RECORDS = {"ecu.core": {"EcuInputs", "EcuOutputs", "EcuState"}, "ecu.setpoint": {"PeakState"},
               "ecu.observers": {"ObserverState", "VehicleState", "WheelState", "HydraulicState"},
               "plant_emulator.physics": {"PlantState"}, "abs_common.codec": {"Decoded"},
               "ecu.laws": {"ControlInputs", "ControlOutputs"}, "plant_emulator.faults": {"FaultVector"},
               "plant_emulator.sensors": {"Measurements"}}


@pytest.mark.parametrize("module", compiled.MODULES)
def test_the_build_writes_each_compiled_record_the_dataclasss_init(module):
    """The build's copy of a compiled module gives its records an ``__init__`` of their own
    (abs_common.compiled.native_inits), which mypyc compiles into stores to the C struct. It
    must take what the dataclass's takes (the same parameters in the same order, the same
    defaults), store each into its field, and move no line of the module."""
    source = (ROOT / compiled.source_file(module)).read_text()
    written = compiled.native_inits(source)
    old, new = source.splitlines(), written.splitlines()
    # written on a blank line, or after the last line (a record that ends the module)
    assert len(new) >= len(old), "a record's __init__ moved the lines after it (no blank line?)"
    assert all(not old[i].strip() for i in range(len(old)) if old[i] != new[i]), \
        "a record's __init__ moved the lines after it (no blank line?)"
    namespace = vars(importlib.import_module(module))
    wrote = set()
    for node in (n for n in ast.parse(written).body if isinstance(n, ast.ClassDef)):
        init = next((f for f in node.body if isinstance(f, ast.FunctionDef) and f.name == "__init__"), None)
        cls = namespace[node.name]
        if init is None or "__record_dataclass_init__" not in cls.__dict__:
            continue
        wrote.add(node.name)
        reference = list(inspect.signature(cls.__record_dataclass_init__).parameters.values())
        assert [a.arg for a in init.args.args] == [p.name for p in reference], node.name
        assert all(p.kind is p.POSITIONAL_OR_KEYWORD for p in reference), node.name
        assert not init.args.kwonlyargs and not init.args.vararg and not init.args.kwarg
        defaults = [eval(ast.unparse(d), namespace) for d in init.args.defaults]   # noqa: S307
        assert defaults == [p.default for p in reference if p.default is not p.empty], node.name
        fields = [f.name for f in dataclasses.fields(cls)]
        stores = [(s.targets[0].attr, s.value.id) for s in init.body if isinstance(s, ast.Assign)]
        assert stores == [(f, f) for f in fields], node.name
        post_init = [s for s in init.body if isinstance(s, ast.Expr)]
        assert len(post_init) == hasattr(cls, "__post_init__"), node.name
    assert HOT_RECORDS.get(module, set()) <= wrote
