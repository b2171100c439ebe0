"""Control laws as plug-ins: the :class:`Controller` protocol, the two built-in laws that
implement it (written in ecu.laws, which is compiled with the core: the same classes), and
the loader that finds one by name or by ``package.module:Name``.

A controller is a pure step: ``step(state, inputs, params) -> (state, outputs)``, on frozen
values, with time passed in (``inputs.t_s``). The ECU around it is the same for every law:
the receive gate and SecOC, the four observers, the slip set-point (fixed or the road's
peak), the regen-first torque split (Fig. 2) with the actuator lead, the degraded modes
(ObserverBridge, FailSafe) and the walking-pace finish. A controller decides one number, the
total braking torque ``T_breq_nm``; with ``uses_estimates`` it is also fed the observers'
speeds and tyre force instead of the measured ones, and the ECU subtracts the estimated
actuator faults from the requests it sends (the AFTSMC of the paper's Fig. 5).

Controllers are found through the entry-point group ``abs_sim.controllers`` (the built-ins
``smc`` and ``aftsmc`` are registered there too, in pyproject.toml) or as
``package.module:Name`` (a class, instantiated with no argument, or an instance). See
docs/controllers.md for writing one.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from abs_common.errors import ConfigError
from abs_common.plugins import controller_problem, registered_controllers

# the built-in laws and what a law sees and returns, compiled there (ecu.laws): the plug-in
# API names them here
from .laws import AFTSMC, SMC, ControlInputs, ControlOutputs

if TYPE_CHECKING:
    from .params import EcuParams

__all__ = ["AFTSMC", "SMC", "ControlInputs", "ControlOutputs", "Controller", "available", "load"]


@runtime_checkable
class Controller(Protocol):
    """The protocol every control law implements (a frozen dataclass holding its gains)."""
    name: str                  # shown in result.json and status lines
    uses_estimates: bool       # True: fed omega_hat, V_hat, F_x_hat; actuator faults compensated

    def initial(self, params: EcuParams) -> Any:
        """The state at the start of a drive (None for a memoryless law)."""

    def step(self, state: Any, u: ControlInputs, params: EcuParams) -> tuple[Any, ControlOutputs]:
        """One period ``params.Ts_s``: the next state and the torque wanted."""


def _check(obj: Any, spec: str) -> Controller:
    if isinstance(obj, type):
        try:
            obj = obj()
        except Exception as error:      # a user's class: say which, in one line
            raise ConfigError(f"controller {spec!r}: {obj.__name__}() failed: {error}") from None
    missing = [a for a in ("name", "uses_estimates", "initial", "step") if not hasattr(obj, a)]
    if missing:
        raise ConfigError(f"controller {spec!r} is not a Controller (missing {', '.join(missing)}; "
                          "see docs/controllers.md)")
    return obj


available = registered_controllers


def _import(module_name: str):
    """Import ``module_name``; a module that is nowhere on the path but in the current folder
    (a user's ``my_law.py`` beside their scenario) is found there, searched last, so it never
    shadows an installed package. The bench's nodes start in the same folder and find it the
    same way."""
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        top = module_name.split(".")[0]
        here = Path.cwd()
        if error.name != top or not ((here / f"{top}.py").is_file() or (here / top / "__init__.py").is_file()):
            raise
        if str(here) not in sys.path:
            sys.path.append(str(here))
        return importlib.import_module(module_name)


def load(spec: str | Controller) -> Controller:
    """A controller by registered name (``smc``, ``aftsmc``, a plug-in's entry point) or by
    ``package.module:Name``; an instance is returned as it is. ConfigError in one line if it
    cannot be found or is not a controller."""
    if not isinstance(spec, str):
        return _check(spec, getattr(spec, "name", type(spec).__name__))
    problem = controller_problem(spec)
    if problem:
        raise ConfigError(f"controller {problem}")
    target = spec if ":" in spec else available()[spec]
    module_name, _, attr = target.partition(":")
    try:
        module = _import(module_name)
    except ImportError as error:
        raise ConfigError(f"controller {spec!r}: cannot import {module_name!r} ({error}); put its "
                          "folder on PYTHONPATH or pip install it") from None
    obj: Any = module
    for part in attr.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            raise ConfigError(f"controller {spec!r}: {module_name!r} has no {attr!r}")
    return _check(obj, spec)
