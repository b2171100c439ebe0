"""Names the bus contract defines once, read from the DBC's value tables through cantools:
the ECU's modes, the plant's modes and the controller kinds. Code refers to a mode by the
DBC's name; the number on the bus is the DBC's. A DBC given with ``--dbc`` must agree
(:func:`check_value_tables`, called by the codec)."""

from __future__ import annotations

import cantools

from dbc import DBC_PATH

from .errors import ConfigError

TABLES = (("EcuStatus", "EcuMode"), ("TorqueCommand", "CommandMode"),
          ("VehicleStatus", "PlantMode"), ("EcuStatus", "ControllerKind"))


def value_table(db, frame: str, signal: str) -> dict[int, str]:
    sig = db.get_message_by_name(frame).get_signal_by_name(signal)
    return {int(value): str(name) for value, name in (sig.choices or {}).items()}


_DB = cantools.database.load_file(str(DBC_PATH), strict=True)
ECU_MODES: dict[int, str] = value_table(_DB, "EcuStatus", "EcuMode")         # 0 Standby ...
COMMAND_MODES: dict[int, str] = value_table(_DB, "TorqueCommand", "CommandMode")  # the same names
PLANT_MODES: dict[int, str] = value_table(_DB, "VehicleStatus", "PlantMode")  # 0 Normal ...
CONTROLLER_KINDS: dict[int, str] = {v: n for v, n in value_table(_DB, "EcuStatus", "ControllerKind").items()
                                    if v != 0}                             # 1 smc, 2 aftsmc, 3 custom
CUSTOM_KIND = "custom"        # the ControllerKind of a plug-in controller (ecu.controllers)


def mode_number(name: str, table: dict[int, str] = ECU_MODES) -> int:
    for value, known in table.items():
        if known == name:
            return value
    raise KeyError(f"{name!r} is not in the DBC's value table {sorted(table.values())}")


def kind_number(kind: str) -> int:
    """ControllerKind on the bus: the DBC's number of a built-in's name, else custom's."""
    return mode_number(kind if kind in CONTROLLER_KINDS.values() else CUSTOM_KIND, CONTROLLER_KINDS)


def check_value_tables(db, path) -> None:
    for frame, signal in TABLES:
        try:
            theirs = value_table(db, frame, signal)
        except KeyError:
            raise ConfigError(f"{path}: {frame}.{signal} is missing (the bus contract needs it)") from None
        if theirs != value_table(_DB, frame, signal):
            raise ConfigError(f"{path}: the value table of {frame}.{signal} differs from the "
                              f"contract's {value_table(_DB, frame, signal)}")
