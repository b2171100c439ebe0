"""Frozen records: the dataclass every parameter and state of the pure cores is, built faster.

``@record`` is ``@dataclass(frozen=True, slots=True)``: the same fields, defaults, equality,
hash, repr, ``dataclasses.replace`` and pickling, and assigning to a field still raises
``FrozenInstanceError``. Only its ``__init__`` differs. The dataclass's own sets each field with
``object.__setattr__(self, name, value)``, which looks the name up through the class's MRO on
every call: a run builds about 27 records a control cycle (the ECU's state, inputs and outputs,
the plant's state and sensor samples, a decoded record per frame), and those lookups were a
tenth of an in-process run's time. This ``__init__`` stores each field through its slot's own
descriptor, found once when the class is made (``tests/test_records.py`` holds the two equal on
every record of the project, and ``benchmarks/count_instructions.py`` counts the gain).

A record whose fields need more than plain values and defaults (``InitVar``, ``init=False``
without a default) keeps the dataclass's ``__init__``; ``__post_init__`` is called as the
dataclass calls it.

**Compiled** (abs_common.compiled), a record of a compiled module is a native class: its fields
are C struct members, which compiled code reads without a dictionary lookup (an unboxed double
for a ``float``). mypyc makes a class native only under a decorator it knows, so type checkers
(and so mypyc) see ``record`` as ``dataclasses.dataclass`` itself; at run time mypyc hands the
native class to this ``record``, which makes it the same frozen dataclass, without slots (a
native class has no ``__dict__`` to save). Its ``__init__`` is compiled too: the build writes
each compiled module's records the ``__init__`` the dataclass would make, storing each field
straight into the C struct (abs_common.compiled.native_inits), and the dataclass keeps it; such
a record pickles by calling the class with its fields (``__reduce__``). A record the build
cannot write one for (a base class, a default factory, ``kw_only``) gets the same fast
``__init__`` as in pure Python, through the members' descriptors, made at the first call (when
mypyc has put them back on the class), and pickles field by field, since a native class's own
state setter would go through the frozen ``__setattr__`` (docs/benchmarks.md, "Native records"). Compiled, a field's type is enforced: a ``float`` field
holds a float made of what it is given (an ``int``, a numpy scalar), and a ``bool`` field given
an ``int``, or an ``int`` field given a float, is a ``TypeError``. The
types checkers see are those of a plain (mutable) dataclass: that a record is frozen is held
at run time, by ``FrozenInstanceError``, in both builds.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, TypeVar

T = TypeVar("T", bound=type)


if TYPE_CHECKING:                  # what mypyc must see to make a compiled module's record native
    from dataclasses import dataclass as record
else:
    def record(cls):
        """``@dataclass(frozen=True, slots=True)`` with a faster ``__init__``; a compiled
        module's native class, the same frozen dataclass without slots."""
        if "__mypyc_attrs__" in cls.__dict__:         # a native class, handed over by mypyc
            return _native(cls)
        return _python(cls)


def _native(cls: type) -> type:
    if "__init__" in cls.__dict__:        # compiled, written by the build: the dataclass keeps it
        dataclasses.dataclass(frozen=True)(cls)
        cls.__record_dataclass_init__ = _reference_init(cls)    # for tests/test_records.py
        cls.__record_native_init__ = True
        cls.__reduce__ = _reduce_by_init
        return cls
    dataclasses.dataclass(frozen=True)(cls)
    dataclass_init = cls.__init__
    cls.__record_dataclass_init__ = dataclass_init          # kept for tests/test_records.py

    def __init__(self, *args, **kwargs):
        # mypyc takes the fields' descriptors off the class while the dataclass decorator
        # runs (it would read them as defaults), and puts them back after: find them now
        init = _fast_init(cls) or dataclass_init
        cls.__init__ = init
        init(self, *args, **kwargs)

    cls.__init__ = __init__
    cls.__reduce__ = _reduce
    return cls


def _reference_init(cls: type):
    """What the dataclass's ``__init__`` does (the fast one through the members' descriptors,
    which tests/test_records.py holds to it in pure Python), to hold a compiled ``__init__`` to."""
    def __init__(self, *args, **kwargs):
        init = _fast_init(cls)
        if init is None:
            raise TypeError(f"{cls.__qualname__}: no reference __init__")
        init(self, *args, **kwargs)
    return __init__


def _reduce_by_init(self):
    # every field is a positional parameter of the written __init__ (abs_common.compiled)
    return type(self), tuple(getattr(self, f.name) for f in dataclasses.fields(self))


def _reduce(self):
    return _rebuild, (type(self), tuple(getattr(self, f.name) for f in dataclasses.fields(self)))


def _rebuild(cls: type, values: tuple):
    """A native record from its fields' values, as pickled (no ``__init__``, no
    ``__post_init__``: what was pickled was checked when it was made)."""
    obj = cls.__new__(cls)
    for f, value in zip(dataclasses.fields(cls), values):
        _slot(cls, f.name).__set__(obj, value)            # a base's field too
    return obj


def _python(cls: T) -> T:
    cls = dataclasses.dataclass(frozen=True, slots=True)(cls)
    init = _fast_init(cls)
    if init is not None:
        cls.__record_dataclass_init__ = cls.__init__        # kept for tests/test_records.py
        cls.__init__ = init
    return cls


def _slot(cls: type, name: str):
    """The member descriptor of the field's slot, or None (a field of a base without slots)."""
    found = next((k.__dict__[name] for k in cls.__mro__ if name in k.__dict__), None)
    return found if hasattr(found, "__set__") else None


def _fast_init(cls: type):
    """An ``__init__`` equal to the dataclass's, or None where this one would not be."""
    fields = dataclasses.fields(cls)
    annotations = {}
    for klass in reversed(cls.__mro__):
        annotations.update(getattr(klass, "__annotations__", {}))
    if any("InitVar" in str(kind) for kind in annotations.values()):
        return None
    if any(not f.init and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
           for f in fields):
        return None
    space: dict = {"_FACTORY": object()}
    positional, keyword, body = [], [], []
    for f in fields:
        slot = _slot(cls, f.name)
        if slot is None:
            return None
        space[f"_set_{f.name}"] = slot.__set__
        if f.default is not dataclasses.MISSING:
            space[f"_default_{f.name}"] = f.default
            value, param = f.name, f"{f.name}=_default_{f.name}"
        elif f.default_factory is not dataclasses.MISSING:
            space[f"_factory_{f.name}"] = f.default_factory
            value = f"_factory_{f.name}() if {f.name} is _FACTORY else {f.name}"
            param = f"{f.name}=_FACTORY"
        else:
            value, param = f.name, f.name
        if not f.init:                       # not a parameter: its default, or its factory's
            value = f"_default_{f.name}" if f.default is not dataclasses.MISSING else f"_factory_{f.name}()"
        else:
            (keyword if f.kw_only else positional).append(param)
        body.append(f"    _set_{f.name}(self, {value})\n")
    if hasattr(cls, "__post_init__"):
        body.append("    self.__post_init__()\n")
    params = ", ".join(["self", *positional, *(["*", *keyword] if keyword else [])])
    exec(f"def __init__({params}):\n{''.join(body) or '    pass'}\n", space)
    init = space["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__module__ = cls.__module__
    init.__doc__ = cls.__init__.__doc__
    return init
