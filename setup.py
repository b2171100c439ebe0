"""The build: the package pyproject.toml declares, with its hot modules compiled by mypyc where
that works (abs_common/compiled.py says which and why). Otherwise the same package in pure
Python, said once in the build log (``pip install -v`` shows it):

* ``ABS_SIM_PURE=1``, or an editable install (``pip install -e``): not compiled;
* no ``mypy`` to compile with, a type error in a compiled module, or no working C compiler:
  the build goes on without the extension modules.

A build that compiles some modules and not others is never installed: on any failure every
extension module already built is removed, so a wheel holds all of them or none.
"""

from __future__ import annotations

import os
import runpy
import shutil
import sys
import tomllib
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

HERE = Path(__file__).resolve().parent
COMPILED = runpy.run_path(str(HERE / "abs_common" / "compiled.py"))


def _say(message: str) -> None:
    print(f"abs-sim build: {message}"[:300], file=sys.stderr)


def _extensions() -> list:
    """mypyc's extension modules for a wheel's build; none for anything else or on failure."""
    if "editable_wheel" in sys.argv[1:] or "--inplace" in sys.argv[1:]:
        _say("editable install: pure Python, nothing compiled (pip install . compiles)")
        return []
    if not {"bdist_wheel", "build_ext", "build"} & set(sys.argv[1:]):
        return []                         # metadata, sdist: nothing to compile
    if os.environ.get("ABS_SIM_PURE") == "1":
        _say("ABS_SIM_PURE=1: pure Python, nothing compiled")
        return []
    try:
        from mypyc.build import mypycify
        source = _build_source()
        here = os.getcwd()
        os.chdir(source)            # mypy finds the modules in the copy, under the same names
        try:
            return mypycify(["--ignore-missing-imports", "--follow-imports=silent",
                             *(COMPILED["source_file"](m) for m in COMPILED["MODULES"])],
                            opt_level="3", target_dir=str(HERE / "build"))
        finally:
            os.chdir(here)
    except BaseException as error:       # no mypy, a type error (mypyc exits): pure Python
        if isinstance(error, KeyboardInterrupt):
            raise
        _say(f"mypyc failed, installing pure Python: {type(error).__name__}: {error}")
        return []


def _build_source() -> Path:
    """The build's copy of the packages: the compiled modules' records with the ``__init__``
    each would get from the dataclass decorator, written out so mypyc compiles it
    (abs_common.compiled.native_inits; every line keeps its number)."""
    copy = HERE / "build" / "mypyc-source"
    shutil.rmtree(copy, ignore_errors=True)
    packages = tomllib.loads((HERE / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    for package in sorted({name.split(".")[0] for name in packages}):     # the project's, whole
        shutil.copytree(HERE / package, copy / package,
                        ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.c"))
    for module in COMPILED["MODULES"]:
        path = copy / COMPILED["source_file"](module)
        path.write_text(COMPILED["native_inits"](path.read_text()))
    return copy


class OptionalBuildExt(build_ext):
    """build_ext all or none: without a working C compiler, the pure-Python package."""

    def run(self) -> None:
        try:
            super().run()
        except Exception as error:
            for ext in self.extensions:
                Path(self.get_ext_fullpath(ext.name)).unlink(missing_ok=True)
            self.extensions = []
            _say(f"compiling the core failed, installing pure Python: {type(error).__name__}: {error}")
            return
        if self.extensions:
            _say(f"compiled with mypyc: {', '.join(COMPILED['MODULES'])}")


setup(cmdclass={"build_ext": OptionalBuildExt}, ext_modules=_extensions())
