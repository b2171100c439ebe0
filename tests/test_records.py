"""abs_common.records: a record's fast __init__ builds what the dataclass's own builds, on every
record of the project, and the record stays a frozen dataclass."""

from __future__ import annotations

import copy
import dataclasses
import importlib
import pickle
import pkgutil

import pytest

from abs_common.records import record

PACKAGES = ("abs_common", "ecu", "plant_emulator")


def project_records() -> list[type]:
    found = {}
    for package in PACKAGES:
        root = importlib.import_module(package)
        for info in pkgutil.iter_modules(root.__path__, f"{package}."):
            if info.name.endswith("__main__"):
                continue
            module = importlib.import_module(info.name)
            for value in vars(module).values():
                if isinstance(value, type) and "__record_dataclass_init__" in value.__dict__:
                    found[f"{value.__module__}.{value.__qualname__}"] = value
    return [found[name] for name in sorted(found)]


RECORDS = project_records()


def test_the_cores_records_are_built_fast():
    names = {cls.__name__ for cls in RECORDS}
    # the records a control cycle builds (ecu.core, the observers, the plant, the codec)
    assert {"EcuState", "EcuInputs", "EcuOutputs", "PeakState", "ObserverState", "PlantState",
            "Measurements", "Decoded", "FaultVector"} <= names
    assert len(RECORDS) >= 40


def native(cls: type) -> bool:
    """A compiled module's record (abs_common.records): its fields' types are enforced, and a
    float, int, bool or tuple-of-floats field holds C values, boxed anew on each read."""
    return "__mypyc_attrs__" in cls.__dict__


UNBOXED = {"float": lambda n: 0.25 + n, "int": lambda n: 7 + n, "bool": lambda n: n % 2 == 1}


def kind(f: dataclasses.Field) -> str | None:
    """The field's type by name (compiled, ``__annotations__`` holds the class itself)."""
    return f.type if isinstance(f.type, str) else getattr(f.type, "__name__", None)


def arguments(cls: type, with_defaults: bool) -> tuple[list, dict]:
    """A distinct object for every required field (and every defaulted one with_defaults); for
    a native record's float, int, bool and str fields, a distinct value of that type."""
    args, kwargs = [], {}
    for n, f in enumerate(dataclasses.fields(cls)):
        if not f.init:
            continue
        defaulted = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        if defaulted and not with_defaults:
            continue
        value = object() if not defaulted else ("given", f.name)
        if native(cls) and kind(f) in UNBOXED:
            value = UNBOXED[kind(f)](n)
        elif native(cls) and kind(f) == "str":
            value = f"given {f.name}"
        if f.kw_only:
            kwargs[f.name] = value
        else:
            args.append(value)
    return args, kwargs


def field_values(obj) -> list:
    return [getattr(obj, f.name) for f in dataclasses.fields(obj)]


def blank(cls: type):
    """An instance for the reference __init__ to set every field of. A compiled record whose
    __init__ the build wrote (abs_common.compiled.native_inits) runs it in ``__new__`` too, so
    its blank is a copy of one built from typed arguments (None: those do not build it)."""
    if not getattr(cls, "__record_native_init__", False):
        return cls.__new__(cls)          # a compiled (native) class refuses object's
    args, kwargs = arguments(cls, with_defaults=True)
    try:
        return copy.copy(cls(*args, **kwargs))
    except TypeError:
        return None


@pytest.mark.parametrize("cls", RECORDS, ids=lambda cls: cls.__qualname__)
def test_the_fast_init_builds_what_the_dataclass_builds(cls):
    """The fast __init__ (abs_common.records), and on a compiled build the one the build wrote
    for a compiled module's record, against the dataclass's own (a compiled record's: the
    dataclass's through its members' descriptors, held to the dataclass's in pure Python)."""
    for with_defaults in (False, True):
        args, kwargs = arguments(cls, with_defaults)
        expected = blank(cls)
        if expected is None:
            pytest.skip("typed arguments do not build this record")
        try:
            cls.__record_dataclass_init__(expected, *args, **kwargs)
        except Exception as error:         # a __post_init__ that checks its values: the same error
            with pytest.raises(type(error)):
                cls(*args, **kwargs)
            continue
        built = cls(*args, **kwargs)
        assert [type(v) for v in field_values(built)] == [type(v) for v in field_values(expected)]
        for mine, theirs, f in zip(field_values(built), field_values(expected), dataclasses.fields(cls)):
            made_anew = (f.default_factory is not dataclasses.MISSING and not with_defaults
                         or hasattr(cls, "__post_init__"))     # a factory's, or __post_init__'s
            if native(cls):            # a C value (a float, a tuple of floats) boxed anew
                assert mine == theirs or mine != mine and theirs != theirs, f.name   # NaN too
            elif made_anew:
                assert mine == theirs, f.name
            else:
                assert mine is theirs, f.name      # the very object passed, or the same default


@pytest.mark.parametrize("cls", RECORDS, ids=lambda cls: cls.__qualname__)
def test_a_record_rejects_what_the_dataclass_rejects(cls):
    args, kwargs = arguments(cls, with_defaults=True)
    with pytest.raises(TypeError):
        cls(*args, object(), **kwargs)                   # one positional too many
    with pytest.raises(TypeError):
        cls(*args, not_a_field=1, **kwargs)
    required = [f for f in dataclasses.fields(cls) if f.init and not f.kw_only
                and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if required:
        with pytest.raises(TypeError):
            cls(*args[:len(required) - 1])


@pytest.mark.parametrize("cls", RECORDS, ids=lambda cls: cls.__qualname__)
def test_a_record_pickles_and_copies_as_it_was_built(cls):
    """Campaign workers and Dask send records by pickle; a compiled (native) record pickles
    through its written __init__, or field by field where it has none (abs_common.records),
    a Python one as the dataclass does."""
    args, kwargs = arguments(cls, with_defaults=True)
    args = [("required", n) if type(a) is object else a for n, a in enumerate(args)]
    try:
        built = cls(*args, **kwargs)
    except Exception:                 # refused as the dataclass refuses it (the tests above)
        pytest.skip("these arguments do not build this record")
    for again in (pickle.loads(pickle.dumps(built)), copy.deepcopy(built), copy.copy(built)):
        assert type(again) is cls and again == built
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(again, dataclasses.fields(cls)[0].name, 1.0)


def test_a_record_is_a_frozen_dataclass():
    @record
    class Point:
        x_m: float
        y_m: float = 0.0
        tags: tuple = dataclasses.field(default_factory=tuple)
        z_m: float = dataclasses.field(default=1.0, kw_only=True)

        def __post_init__(self) -> None:
            if self.x_m < 0:
                raise ValueError("x_m < 0")

    p = Point(1.0, z_m=3.0)
    assert (p.x_m, p.y_m, p.tags, p.z_m) == (1.0, 0.0, (), 3.0)
    assert p == Point(1.0, 0.0, (), z_m=3.0) and hash(p) == hash(Point(1.0, z_m=3.0))
    assert repr(p) == "test_a_record_is_a_frozen_dataclass.<locals>.Point(x_m=1.0, y_m=0.0, tags=(), z_m=3.0)"
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.x_m = 2.0
    with pytest.raises((AttributeError, TypeError)):   # TypeError: Python 3.11's frozen slots
        p.other = 1                                      # no new attributes
    assert dataclasses.replace(p, y_m=5.0) == Point(1.0, 5.0, z_m=3.0)
    with pytest.raises(ValueError, match="x_m < 0"):
        Point(-1.0)
    with pytest.raises(TypeError):
        Point(1.0, 2.0, (), 3.0)                         # z_m is keyword-only


def test_a_record_pickles_as_a_dataclass_does():
    from ecu.params import EcuParams
    params = EcuParams()
    assert pickle.loads(pickle.dumps(params)) == params


def test_the_instruction_count_names_a_checkout_it_cannot_use(tmp_path):
    """benchmarks/count_instructions.py (the records' gain is measured with it): a folder
    that is not a checkout is named in one line, exit 2, before valgrind starts."""
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "count_instructions.py"
    done = subprocess.run([sys.executable, str(script), "--against", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.strip().splitlines() == [f"count_instructions: {tmp_path}: not a checkout of this project"] \
        or "valgrind is not installed" in done.stderr
