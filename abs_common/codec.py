"""The DBC read once into a codec: nodes speak message and signal names, never bits.

Every frame carries AUTOSAR E2E Profile 01 protection (``E2EProfile`` attribute ``"P01"``):
CRC-8 SAE J1850 over the data ID (``E2EDataID`` attribute, mode BOTH) and bytes 1..DLC-1, in
byte 0; a 4-bit alive counter 0..14 in the low nibble of byte 1. The CRC itself comes from
the ``autosar-e2e`` package.

Encoding saturates each physical value to the DBC's [min, max] (a sensor or an actuator
request clips, it does not wrap) and rounds to the signal's resolution. Decoding checks, in
order: known ID, exact DLC, CRC, then physical range; a failure raises :class:`FrameError`
whose ``reason`` is one of ``REASONS``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_check, e2e_p01_protect

from dbc import DBC_PATH

from .contract import check_value_tables
from .errors import ConfigError, FrameError
from .files import read_limited

MAX_DBC_BYTES = 1 << 20


def load_dbc(path: Path):
    """A DBC file read with a size limit and strict checks, or one ConfigError line."""
    raw = read_limited(path, MAX_DBC_BYTES, "DBC file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("cp1252", errors="replace")     # what CANdb++ writes
    if "\0" in text or "BO_ " not in text:
        raise ConfigError(f"{path}: not a DBC (no BO_ message definitions)")
    quiet = logging.getLogger("cantools")
    level, quiet.level = quiet.level, logging.ERROR     # its warnings become our one line
    try:
        db = cantools.database.load_string(text, database_format="dbc", strict=True)
    except RecursionError:
        raise ConfigError(f"{path}: not a valid DBC: nested too deeply") from None
    except Exception as error:
        reason = " ".join(str(error).split())[:200] or type(error).__name__
        raise ConfigError(f"{path}: not a valid DBC: {reason}") from None
    finally:
        quiet.setLevel(level)
    names = [m.name for m in db.messages]
    ids = [m.frame_id for m in db.messages]
    if len(set(names)) != len(names) or len(set(ids)) != len(ids):
        raise ConfigError(f"{path}: not a valid DBC: a message name or frame ID appears twice")
    return db


REASONS = ("unknown_id", "bad_dlc", "bad_crc", "decode", "out_of_range")
COUNTER_MODULO = 15  # P01 counter runs 0..14


@dataclass(frozen=True)
class FrameSpec:
    name: str
    frame_id: int
    dlc: int
    cycle_s: float
    data_id: int
    sender: str


@dataclass(frozen=True)
class Decoded:
    name: str
    values: dict
    counter: int


class Codec:
    """Encode and decode this project's frames from a DBC file."""

    def __init__(self, dbc_path: str | Path | None = None) -> None:
        path = Path(dbc_path) if dbc_path else DBC_PATH
        self.db = load_dbc(path)
        self.path = path
        self.frames: dict[str, FrameSpec] = {}
        self._by_id: dict[int, tuple[FrameSpec, object, dict]] = {}
        self._messages: dict[str, object] = {}
        self._ranges: dict[str, dict[str, tuple[float, float]]] = {}
        for message in self.db.messages:
            attrs = message.dbc.attributes if message.dbc else {}
            cycle_ms = message.cycle_time
            if not cycle_ms:
                raise ConfigError(f"{path}: message {message.name} has no GenMsgCycleTime")
            if "E2EDataID" not in attrs or {"CRC", "Counter"} - {s.name for s in message.signals}:
                raise ConfigError(f"{path}: message {message.name} lacks E2E data ID, CRC or Counter")
            spec = FrameSpec(message.name, message.frame_id, message.length, cycle_ms / 1000.0,
                             int(attrs["E2EDataID"].value),
                             message.senders[0] if message.senders else "")
            ranges = {}
            for sig in message.signals:
                if sig.name in ("CRC", "Counter"):
                    continue
                if sig.minimum is None or sig.maximum is None:
                    raise ConfigError(f"{path}: signal {message.name}.{sig.name} has no [min|max] range")
                ranges[sig.name] = (float(sig.minimum), float(sig.maximum))
            self.frames[message.name] = spec
            self._messages[message.name] = message
            self._ranges[message.name] = ranges
            self._by_id[message.frame_id] = (spec, message, ranges)
        try:
            self.bitrate = int(self.db.dbc.attributes["Baudrate"].value)
        except (KeyError, AttributeError, TypeError, ValueError):
            raise ConfigError(f"{path}: no Baudrate attribute") from None
        check_value_tables(self.db, path)
        for name in ("TorqueCommand", "WheelSpeed", "VehicleSpeed", "BrakeFeedback", "EcuStatus"):
            if name not in self.frames:
                raise ConfigError(f"{path}: frame {name} is missing (the bus contract needs it)")

    def cycle_s(self, name: str) -> float:
        return self.frames[name].cycle_s

    def signal_names(self, name: str) -> list[str]:
        return list(self._ranges[name])

    def signal_range(self, name: str, signal: str) -> tuple[float, float]:
        """The DBC's [minimum, maximum] of a signal, physical units."""
        return self._ranges[name][signal]

    def encode(self, name: str, values: dict, counter: int, timestamp: float = 0.0) -> can.Message:
        """A protected frame: values saturated and scaled, counter set, CRC computed."""
        spec = self.frames[name]
        ranges = self._ranges[name]
        physical = {"CRC": 0, "Counter": counter % COUNTER_MODULO}
        for signal, (low, high) in ranges.items():
            value = values.get(signal, 0.0)
            if value != value:  # NaN never goes on the bus
                raise ValueError(f"{name}.{signal} is NaN")
            physical[signal] = low if value < low else high if value > high else value
        data = bytearray(self._messages[name].encode(physical, scaling=True, strict=False))
        e2e_p01_protect(data, spec.data_id, data_id_mode=E2E_P01_DATAID_BOTH,
                        length=spec.dlc, increment_counter=False)
        return can.Message(arbitration_id=spec.frame_id, is_extended_id=False, data=data,
                           dlc=spec.dlc, timestamp=timestamp)

    def decode(self, msg: can.Message) -> Decoded:
        """Check and decode a received frame; raise FrameError(reason) if it fails a check."""
        entry = self._by_id.get(msg.arbitration_id) if not msg.is_extended_id else None
        if entry is None or msg.is_error_frame or msg.is_remote_frame:
            raise FrameError("unknown_id", f"0x{msg.arbitration_id:X}")
        spec, message, ranges = entry
        if msg.dlc != spec.dlc or len(msg.data) != spec.dlc:
            raise FrameError("bad_dlc", f"{spec.name} DLC {len(msg.data)} != {spec.dlc}")
        data = bytearray(msg.data)
        if not e2e_p01_check(data, spec.data_id, data_id_mode=E2E_P01_DATAID_BOTH, length=spec.dlc):
            raise FrameError("bad_crc", spec.name)
        try:
            values = message.decode(bytes(data), decode_choices=False, scaling=True)
        except Exception as error:
            raise FrameError("decode", f"{spec.name}: {error}") from None
        values.pop("CRC")
        counter = int(values.pop("Counter"))
        for signal, (low, high) in ranges.items():
            value = values[signal]
            if not (low <= value <= high) or (isinstance(value, float) and math.isnan(value)):
                raise FrameError("out_of_range", f"{spec.name}.{signal}={value}")
        return Decoded(spec.name, values, counter)


CONTROL_FRAMES = ("TorqueCommand", "WheelSpeed", "VehicleSpeed", "BrakeFeedback")


def dbc_with_cycle(ms: int, path: Path | None = None) -> str:
    """The DBC text with the control loop's frames at ``ms`` (the sample time of a study) and
    EcuStatus at max(10, ms), written by cantools (``as_dbc_string``), never by text edits."""
    db = load_dbc(path or DBC_PATH)
    for message in db.messages:
        message.cycle_time = ms if message.name in CONTROL_FRAMES else max(10, ms)
    return db.as_dbc_string()


def frame_bits_worst_case(dlc: int, extended: bool = False) -> int:
    """Bits on the wire for one classic CAN data frame with worst-case bit stuffing.

    Davis, Burns, Bril, Lukkien (2007): standard frames have g = 34 stuffable control bits,
    extended g = 54; 13 bits are never stuffed (CRC delimiter, ACK, EOF, 3-bit intermission).
    """
    g = 54 if extended else 34
    return g + 8 * dlc + 13 + (g + 8 * dlc - 1) // 4


def bus_load(codec: Codec, bitrate: int | None = None) -> float:
    """Fraction of ``bitrate`` (default: the DBC's Baudrate) the DBC's periodic frames use."""
    rate = bitrate or codec.bitrate
    bits_per_s = sum(frame_bits_worst_case(f.dlc) / f.cycle_s for f in codec.frames.values())
    return bits_per_s / rate
