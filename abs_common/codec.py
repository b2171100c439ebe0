"""The DBC read once into a codec: nodes speak message and signal names, never bits.

Every frame has a data ID (``E2EDataID`` attribute) and a 4-bit alive ``Counter`` 0..14, and
one of two protections:

* authenticated (a ``MAC`` signal, ``SecOCProfile`` attribute): SecOC on classic CAN
  (abs_common.secoc). ``Counter`` and the optional ``FreshnessHigh`` carry the truncated
  freshness value; the ``MAC`` is the last 3 bytes. ``encode`` takes the full freshness value
  and signs with the codec's key; the receive gate rebuilds the FV and calls ``authentic``.
* E2E only (a ``CRC`` signal, ``E2EProfile`` ``"P01"``): AUTOSAR E2E Profile 01, CRC-8 SAE
  J1850 over the data ID (mode BOTH) and bytes 1..DLC-1 in byte 0, the counter in the low
  nibble of byte 1 (the ``autosar-e2e`` package). For frames nothing acts on (EcuStatus):
  any tool can check them without the key.

Bits: each frame's little-endian signals are compiled once from the DBC (start bit, length,
sign, scale, offset) into one integer pack and unpack per frame (:class:`Layout`), with
cantools' own rounding and types: ``tests/test_dbc.py`` checks them against cantools on
random values of every signal. A frame the layout cannot express (big-endian data signals,
floats, multiplexing) is coded by cantools. Nothing about the frames is written here: the
layout is read from the DBC.

Encoding saturates each physical value to the DBC's [min, max] (a sensor or an actuator
request clips, it does not wrap) and rounds to the signal's resolution. Decoding checks, in
order: known ID, exact DLC, CRC, then physical range; a failure raises :class:`FrameError`
whose ``reason`` is one of ``REASONS``.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Final

import can
import cantools
from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_check, e2e_p01_protect

from dbc import DBC_PATH

from .contract import check_value_tables
from .errors import ConfigError, FrameError
from .files import read_limited
from .records import record
from .secoc import FV_MODULO_LOW, Authenticator, BytesLike

MAX_DBC_BYTES: Final = 1 << 20


def load_dbc(path: Path):
    """A DBC file read with a size limit and strict checks, or one ConfigError line (a new
    database each call: the caller may change it)."""
    return _parse_dbc(path, read_limited(path, MAX_DBC_BYTES, "DBC file"))


def _parse_dbc(path: Path, raw: bytes):
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("cp1252", errors="replace")     # what CANdb++ writes
    if "\0" in text or "BO_ " not in text:
        raise ConfigError(f"{path}: not a DBC (no BO_ message definitions)")
    quiet = logging.getLogger("cantools")
    level, quiet.level = quiet.level, logging.ERROR     # its warnings become our one line
    try:
        db: Any = cantools.database.load_string(text, database_format="dbc", strict=True)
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


REASONS: Final = ("unknown_id", "bad_dlc", "bad_crc", "decode", "out_of_range")

# python-can's Message fields, which new_message sets (its __weakref__ slot is no field)
_MESSAGE_FIELDS: Final = frozenset(("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame",
                                    "is_error_frame", "channel", "is_fd", "is_rx", "bitrate_switch",
                                    "error_state_indicator", "data", "dlc"))
_DIRECT: Final = set(getattr(can.Message, "__slots__", ())) - {"__weakref__"} == _MESSAGE_FIELDS


def new_message(arbitration_id: int, data: BytesLike, dlc: int, timestamp: float = 0.0,
                is_extended_id: bool = False, is_rx: bool = True, channel: Any = None,
                is_error_frame: bool = False, is_remote_frame: bool = False) -> can.Message:
    """``can.Message(arbitration_id=..., data=..., dlc=..., ..., check=False)``, its fields set
    directly: every frame sent builds one, and the constructor's Python (its defaults, its
    checks of ``data``) cost about 1,700 instructions a frame more, compiled (a one-off
    differenced callgrind of paper-fig8, docs/benchmarks.md's table). ``data`` is
    copied (the constructor keeps a bytearray it is given: a log's copy shared the frame's).
    With a python-can whose Message has other fields than these, the constructor builds it
    (tests/test_transport.py holds the two equal, field by field)."""
    if not _DIRECT:
        return can.Message(timestamp=timestamp, arbitration_id=arbitration_id,
                           is_extended_id=is_extended_id, is_remote_frame=is_remote_frame,
                           is_error_frame=is_error_frame, channel=channel, dlc=dlc, data=data,
                           is_rx=is_rx, check=False)
    msg = can.Message.__new__(can.Message)
    msg.timestamp = timestamp
    msg.arbitration_id = arbitration_id
    msg.is_extended_id = is_extended_id
    msg.is_remote_frame = is_remote_frame
    msg.is_error_frame = is_error_frame
    msg.channel = channel
    msg.is_fd = False
    msg.is_rx = is_rx
    msg.bitrate_switch = False
    msg.error_state_indicator = False
    msg.data = bytearray() if is_remote_frame else bytearray(data)
    msg.dlc = dlc
    return msg
COUNTER_MODULO: Final = FV_MODULO_LOW  # P01 counter runs 0..14
SECOC_FIELDS: Final = ("Counter", "FreshnessHigh", "MAC")
SYNC_PROFILE: Final = "CMAC24-SYNC"    # freshness management frames (abs_common.freshness)
MSG_MASK: Final = (1 << 32) - 1        # an FV is trip counter << 32 | message counter


@record
class FrameSpec:
    name: str
    frame_id: int
    dlc: int
    cycle_s: float
    data_id: int
    sender: str
    auth: bool = False          # SecOC-authenticated (a MAC signal), else E2E P01
    fv_modulus: int = COUNTER_MODULO   # the frame carries FV mod this
    mac_offset: int = 0         # the MAC's first byte; the bytes before it are signed
    high_start: int = 0         # FreshnessHigh's start bit (little-endian), if any
    high_bits: int = 0
    sync: bool = False          # SecOCProfile CMAC24-SYNC: a freshness-management frame
    cyclic: bool = True         # GenMsgSendType Cyclic (else event-driven; cycle_s its minimum interval)


# a field's part in the codec's pass (Layout.plan)
_SIGNAL: Final = 0
_COUNTER: Final = 1
_HIGH: Final = 2
_ZERO: Final = 3
_PROTECTION: Final = {"Counter": _COUNTER, "FreshnessHigh": _HIGH, "CRC": _ZERO}


@record
class PlannedField:
    """One field of the codec's pass over a frame (:attr:`Layout.plan`), its numbers typed:
    where its bits are, what they mean, and where a signal's value comes from (``kind``: a
    signal from the caller, saturated to ``[low, high]``, the DBC's range; the Counter or
    FreshnessHigh from the FV; a CRC 0). ``integral``: an integer scale and offset, so that the
    physical value is an int, as cantools decodes it (``int_scale``, ``int_offset``)."""
    name: str
    start: int
    mask: int
    sign: int               # the sign bit's value; 0: unsigned
    scale: float
    offset: float
    integral: bool
    int_scale: int
    int_offset: int
    kind: int
    low: float
    high: float


class Layout:
    """A frame's signals as one little-endian integer: (name, start, mask, sign bit, scale,
    offset) per signal, read from the DBC. The MAC (big-endian, whole bytes ending the
    frame) is not a field: it is the frame's last bytes."""

    def __init__(self, message, ranges: dict[str, tuple[float, float]]) -> None:
        self.fields: list[tuple[str, int, int, int, Any, Any]] = []
        for sig in message.signals:
            if sig.name == "MAC":
                continue
            conversion = sig.conversion
            self.fields.append((sig.name, sig.start, (1 << sig.length) - 1,
                                1 << (sig.length - 1) if sig.is_signed else 0,
                                conversion.scale, conversion.offset))

        # the codec's own pass over the fields (Codec.encode, Codec.decode_data): a signal's
        # value from the caller, saturated to its DBC range (``ranges``, the codec's); the
        # protection fields from the FV. Arithmetic on the values is the same as on the
        # DBC's numbers (int and float scales alike: a signal's raw and physical values are
        # exact in a double), so the bits and the types are cantools' (tests/test_dbc.py)
        plan = []
        for name, start, mask, sign, scale, offset in self.fields:
            kind = _PROTECTION.get(name, _SIGNAL)
            low, high = ranges[name] if kind == _SIGNAL else (0.0, 0.0)
            integral = _is_int(scale) and _is_int(offset)
            plan.append(PlannedField(name, start, mask, sign, float(scale), float(offset), integral,
                                     int(scale) if integral else 0, int(offset) if integral else 0,
                                     kind, low, high))
        self.plan: tuple[PlannedField, ...] = tuple(plan)

    @staticmethod
    def expressible(message) -> bool:
        return not message.is_multiplexed() and all(
            (s.byte_order == "little_endian" or s.name == "MAC") and not s.is_float
            for s in message.signals)

    def pack(self, physical: dict) -> int:
        """The signals' raw values, rounded as cantools rounds (round((v - offset) / scale))."""
        word = 0
        for name, start, mask, _, scale, offset in self.fields:
            word |= (round((physical[name] - offset) / scale) & mask) << start
        return word

    def pack_frame(self, frame: str, values: dict, counter: int, high: int) -> int:
        """``pack`` of what Codec.encode sends: each signal from ``values`` (0 if absent; NaN
        refused) saturated to its DBC range, Counter ``counter``, FreshnessHigh ``high``, a
        CRC 0; the same integer, without building the dict of physical values first."""
        word = 0
        for f in self.plan:
            kind = f.kind
            if kind == _SIGNAL:
                value = float(values.get(f.name, 0.0))
                if value != value:  # NaN never goes on the bus
                    raise ValueError(f"{frame}.{f.name} is NaN")
                value = f.low if value < f.low else f.high if value > f.high else value
            elif kind == _COUNTER:
                value = float(counter)
            elif kind == _HIGH:
                value = float(high)
            else:
                value = 0.0
            word |= (round_half_even((value - f.offset) / f.scale) & f.mask) << f.start
        return word

    def unpack_frame(self, data: BytesLike) -> tuple[dict, int]:
        """``unpack`` without the protection fields: (the signals' physical values, Counter)."""
        word = int.from_bytes(data, "little")
        values: dict[str, Any] = {}
        counter = 0
        for f in self.plan:
            kind = f.kind
            if kind != _SIGNAL and kind != _COUNTER:
                continue
            raw = (word >> f.start) & f.mask
            if raw & f.sign:
                raw -= f.sign << 1
            if kind == _SIGNAL:
                if f.integral:
                    values[f.name] = raw * f.int_scale + f.int_offset
                else:
                    values[f.name] = raw * f.scale + f.offset
            elif f.integral:
                counter = raw * f.int_scale + f.int_offset
            else:
                counter = int(raw * f.scale + f.offset)
        return values, counter

    def unpack(self, data: BytesLike) -> dict:
        """Physical values, typed as cantools gives them (int for an integer conversion)."""
        word = int.from_bytes(data, "little")
        values = {}
        for name, start, mask, sign, scale, offset in self.fields:
            raw = (word >> start) & mask
            if raw & sign:
                raw -= sign << 1
            values[name] = raw * scale + offset
        return values


_SHIFTER: Final = 6755399441055744.0        # 1.5 * 2**52: adding it leaves no fraction bits
_EXACT: Final = 2251799813685248.0          # 2**51: below it in magnitude the sum rounds exactly


def round_half_even(x: float) -> int:
    """``round(x)``, which cantools packs with (half to even), without the call to Python's
    builtin (compiled, that call was 11 M instructions of a paper-fig8 run, a one-off
    differenced callgrind): below 2**51 in magnitude, ``x + 1.5 *
    2**52`` falls where a double has no fraction bits, so the sum is ``x`` rounded to the
    nearest integer, ties to even, and taking the shift back off is exact
    (tests/test_dbc.py holds it to ``round`` at ties, signs and the bound)."""
    if -_EXACT < x < _EXACT:
        return int((x + _SHIFTER) - _SHIFTER)
    return round(x)


def _is_int(number: Any) -> bool:
    return isinstance(number, int) and not isinstance(number, bool)


@record
class Decoded:
    name: str
    values: dict
    counter: int


def is_diagnostic(attrs: dict) -> bool:
    """A diagnostic frame (Vector's DiagRequest/DiagResponse message attributes)."""
    return any(getattr(attrs.get(a), "value", 0) in (1, "yes") for a in ("DiagRequest", "DiagResponse"))


class Codec:
    """Encode and decode this project's frames from a DBC file."""

    def __init__(self, dbc_path: str | Path | None = None, key: BytesLike | None = None) -> None:
        path = Path(dbc_path) if dbc_path else DBC_PATH
        raw = read_limited(path, MAX_DBC_BYTES, "DBC file")
        tables = _CONTRACTS.get(raw)
        if tables is None:                  # parsed once a process: a campaign worker's runs,
            tables = _contract(path, raw)   # the nodes and the scenario checks share it
            while len(_CONTRACTS) >= 8:
                _CONTRACTS.pop(next(iter(_CONTRACTS)))
            _CONTRACTS[raw] = tables
        # read-only tables, shared; only the key is ours
        self.db = tables["db"]
        self.frames: dict[str, FrameSpec] = tables["frames"]
        self.diagnostic: dict[str, int] = tables["diagnostic"]     # UDS frames' IDs by name
        self.bitrate: int = tables["bitrate"]
        self._by_id: dict[int, tuple[FrameSpec, Any, dict]] = tables["_by_id"]
        self._layouts: dict[str, Layout | None] = tables["_layouts"]
        self._messages: dict[str, Any] = tables["_messages"]
        self._ranges: dict[str, dict[str, tuple[float, float]]] = tables["_ranges"]
        self.path = path
        self.auth = Authenticator(key) if key is not None else None

    def cycle_s(self, name: str) -> float:
        return self.frames[name].cycle_s

    def signal_names(self, name: str) -> list[str]:
        return list(self._ranges[name])

    def resolution(self, name: str, signal: str) -> float:
        """The DBC's scale of a signal: one step of its raw value, physical units."""
        return float(self._messages[name].get_signal_by_name(signal).scale)

    def signal_range(self, name: str, signal: str) -> tuple[float, float]:
        """The DBC's [minimum, maximum] of a signal, physical units."""
        return self._ranges[name][signal]

    def _authenticator(self) -> Authenticator:
        if self.auth is None:
            raise ConfigError("no SecOC key given to the codec (authenticated frames need one)")
        return self.auth

    def encode(self, name: str, values: dict, counter: int, timestamp: float = 0.0) -> can.Message:
        """A protected frame: values saturated and scaled; ``counter``: the full freshness
        value of an authenticated frame (truncated into it, MAC computed with the codec's
        key), or the E2E counter of an E2E frame (mod 15, CRC computed)."""
        spec = self.frames[name]
        layout = self._layouts[name]
        msg_counter = counter & MSG_MASK            # the FV's message counter (auth frames)
        if layout is not None:
            high = (msg_counter // COUNTER_MODULO) % (1 << spec.high_bits) if spec.auth and spec.high_bits else 0
            data = layout.pack_frame(name, values, 0 if spec.sync else msg_counter % COUNTER_MODULO,
                                     high).to_bytes(spec.dlc, "little")
        else:
            data = self._encode_generic(spec, values, msg_counter)
        return self._protected(spec, data, counter, timestamp)

    def _encode_generic(self, spec: FrameSpec, values: dict, msg_counter: int) -> bytes:
        """A frame the compiled layout cannot express, by cantools."""
        name = spec.name
        ranges = self._ranges[name]
        physical: dict[str, Any] = {"Counter": 0 if spec.sync else msg_counter % COUNTER_MODULO}
        if spec.auth:
            physical["MAC"] = 0
            if spec.high_bits:
                physical["FreshnessHigh"] = (msg_counter // COUNTER_MODULO) % (1 << spec.high_bits)
        else:
            physical["CRC"] = 0
        for signal, (low, high) in ranges.items():
            value = values.get(signal, 0.0)
            if value != value:  # NaN never goes on the bus
                raise ValueError(f"{name}.{signal} is NaN")
            physical[signal] = low if value < low else high if value > high else value
        return bytes(self._messages[name].encode(physical, scaling=True, strict=False))

    def _protected(self, spec: FrameSpec, data: bytes, counter: int, timestamp: float) -> can.Message:
        """The frame with its MAC (authenticated) or its CRC (E2E P01)."""
        if spec.auth:
            m = spec.mac_offset
            pdu = data[:m]
            return new_message(spec.frame_id, pdu + self._authenticator().mac(spec.data_id, pdu, counter, spec.dlc - m),
                               spec.dlc, timestamp)
        protected = bytearray(data)
        e2e_p01_protect(protected, spec.data_id, data_id_mode=E2E_P01_DATAID_BOTH,
                        length=spec.dlc, increment_counter=False)
        return new_message(spec.frame_id, protected, spec.dlc, timestamp)

    def spec_of(self, msg: can.Message) -> FrameSpec | None:
        entry = self._by_id.get(msg.arbitration_id) if not msg.is_extended_id else None
        return entry[0] if entry is not None else None

    @staticmethod
    def truncated_fv(spec: FrameSpec, data: BytesLike) -> int:
        """FV mod ``spec.fv_modulus`` as an authenticated frame carries it."""
        value = data[0] & 0x0F
        if spec.high_bits:
            high = (int.from_bytes(data, "little") >> spec.high_start) & ((1 << spec.high_bits) - 1)
            value += COUNTER_MODULO * high
        return value

    def authentic(self, spec: FrameSpec, data: BytesLike, fv: int) -> bool:
        """The frame's MAC matches its bytes under data ID and the full freshness ``fv``."""
        m = spec.mac_offset
        return self._authenticator().verify(spec.data_id, data[:m], fv, data[m:])

    def decode(self, msg: can.Message) -> Decoded:
        """Check and decode a received frame; raise FrameError(reason) if it fails a check.
        An authenticated frame's MAC is not checked here (the gate does, with the freshness
        it rebuilt); its ``counter`` is then the truncated freshness value."""
        entry = self._by_id.get(msg.arbitration_id) if not msg.is_extended_id else None
        if entry is None or msg.is_error_frame or msg.is_remote_frame:
            raise FrameError("unknown_id", f"0x{msg.arbitration_id:X}")
        spec = entry[0]
        if msg.dlc != spec.dlc or len(msg.data) != spec.dlc:
            raise FrameError("bad_dlc", f"{spec.name} DLC {len(msg.data)} != {spec.dlc}")
        data = bytes(msg.data)
        values, counter = self.decode_data(spec, data)
        return Decoded(spec.name, values, self.truncated_fv(spec, data) if spec.auth else counter)

    def decode_data(self, spec: FrameSpec, data: BytesLike) -> tuple[dict, int]:
        """(values, E2E counter) of a frame's ``data`` already known to be ``spec``'s and of
        its length: CRC (E2E frames), guarded decode, range check; the receive gate's path
        (it has checked the ID, the DLC and, for an authenticated frame, the MAC)."""
        if not spec.auth and not e2e_p01_check(bytearray(data), spec.data_id,
                                               data_id_mode=E2E_P01_DATAID_BOTH, length=spec.dlc):
            raise FrameError("bad_crc", spec.name)
        layout = self._layouts[spec.name]
        try:
            if layout is not None:
                values, counter = layout.unpack_frame(data)
            else:
                values = self._messages[spec.name].decode(data, decode_choices=False, scaling=True)
                counter = values.pop("Counter")
                for field in ("CRC", "FreshnessHigh", "MAC"):
                    values.pop(field, None)
        except Exception as error:
            raise FrameError("decode", f"{spec.name}: {error}") from None
        for signal, (low, high) in self._ranges[spec.name].items():
            value = values[signal]
            if not (low <= value <= high):          # NaN fails it too
                raise FrameError("out_of_range", f"{spec.name}.{signal}={value}")
        return values, int(counter)


_CONTRACTS: Final[dict[bytes, dict]] = {}      # DBC bytes -> a Codec's tables (Codec.__init__)


def _contract(path: Path, raw: bytes) -> dict:
    """What a Codec reads from a DBC: the frames, layouts, ranges and checks (ConfigError)."""
    db = _parse_dbc(path, raw)
    frames: dict[str, FrameSpec] = {}
    by_id: dict[int, tuple[FrameSpec, Any, dict]] = {}
    layouts: dict[str, Layout | None] = {}
    messages: dict[str, Any] = {}
    all_ranges: dict[str, dict[str, tuple[float, float]]] = {}
    # UDS over ISO-TP (DiagRequest/DiagResponse "yes"): raw transport frames, no E2E or
    # SecOC, no cycle; their IDs by name (ecu.diag serves them, abs_bench.diag asks)
    diagnostic: dict[str, int] = {}
    for message in db.messages:
        attrs = message.dbc.attributes if message.dbc else {}
        if is_diagnostic(attrs):
            diagnostic[message.name] = message.frame_id
            continue
        cycle_ms = message.cycle_time
        if not cycle_ms:
            raise ConfigError(f"{path}: message {message.name} has no GenMsgCycleTime")
        spec = _frame_spec(path, message, attrs, cycle_ms)
        ranges = {}
        for sig in message.signals:
            if sig.name in ("CRC",) + SECOC_FIELDS:
                continue
            if sig.minimum is None or sig.maximum is None:
                raise ConfigError(f"{path}: signal {message.name}.{sig.name} has no [min|max] range")
            ranges[sig.name] = (float(sig.minimum), float(sig.maximum))
        frames[message.name] = spec
        messages[message.name] = message
        all_ranges[message.name] = ranges
        layouts[message.name] = Layout(message, ranges) if Layout.expressible(message) else None
        by_id[message.frame_id] = (spec, message, ranges)
    try:
        bitrate = int(db.dbc.attributes["Baudrate"].value)
    except (KeyError, AttributeError, TypeError, ValueError):
        raise ConfigError(f"{path}: no Baudrate attribute") from None
    check_value_tables(db, path)
    for name, needed in CONTRACT_SIGNALS.items():
        if name not in frames:
            raise ConfigError(f"{path}: frame {name} is missing (the bus contract needs it)")
        have = {sig.name for sig in messages[name].signals}
        for signal in needed:
            if signal not in have:
                raise ConfigError(f"{path}: signal {name}.{signal} is missing (the bus contract needs it)")
    return {"db": db, "frames": frames, "_by_id": by_id, "_layouts": layouts,
            "_messages": messages, "_ranges": all_ranges, "diagnostic": diagnostic,
            "bitrate": bitrate}


# the frames the nodes exchange and the signals they read (a --dbc may add, never drop them)
CONTRACT_SIGNALS: dict[str, tuple[str, ...]] = {
    "TorqueCommand": ("SyncCounter", "CommandMode", "HydraulicTorqueRequest", "MotorTorqueRequest"),
    "WheelSpeed": ("WheelOmega",),
    "VehicleSpeed": ("VehicleSpeed",),
    "BrakeFeedback": ("HydraulicTorque", "MotorTorque", "CommandApplied"),
    "VehicleStatus": ("PlantMode", "StateOfCharge", "DriverBrakeDemand"),
    "EcuStatus": ("EcuMode", "SlipEstimate", "HydraulicFaultEstimate", "SpeedSensorFaultEstimate"),
}


def _frame_spec(path: Path, message, attrs: dict, cycle_ms: int) -> FrameSpec:
    """The protection a frame's signals and attributes declare, checked for what the codec
    relies on: a 4-bit little-endian Counter at bit 0 (SecOC) or bit 8 (E2E P01, CRC byte 0),
    a byte-aligned MAC that ends the frame, a little-endian FreshnessHigh."""
    signals = {s.name: s for s in message.signals}
    if "E2EDataID" not in attrs or "Counter" not in signals:
        raise ConfigError(f"{path}: message {message.name} lacks a data ID (E2EDataID) or Counter")
    sender = message.senders[0] if message.senders else ""
    common = (message.name, message.frame_id, message.length, cycle_ms / 1000.0,
              int(attrs["E2EDataID"].value), sender)
    cyclic = message.send_type in (None, "Cyclic")
    counter = signals["Counter"]
    if "MAC" not in signals:
        if "CRC" not in signals or (signals["CRC"].start, signals["CRC"].length) != (0, 8) \
                or (counter.start, counter.length) != (8, 4):
            raise ConfigError(f"{path}: message {message.name}: an E2E P01 frame needs CRC at "
                              "bits 0..7 and Counter at 8..11 (or a SecOC MAC)")
        return FrameSpec(*common, cyclic=cyclic)
    mac = signals["MAC"]
    offset = message.length - mac.length // 8
    if mac.byte_order != "big_endian" or mac.length % 8 or mac.start != 8 * offset + 7 \
            or mac.length < 16 or (counter.start, counter.length) != (0, 4):
        raise ConfigError(f"{path}: message {message.name}: a SecOC frame needs Counter at bits "
                          "0..3 and a big-endian MAC of whole bytes (>= 16 bits) ending the frame")
    high = signals.get("FreshnessHigh")
    if high is not None and high.byte_order != "little_endian":
        raise ConfigError(f"{path}: message {message.name}: FreshnessHigh must be little-endian")
    bits = high.length if high is not None else 0
    profile = attrs.get("SecOCProfile")
    return FrameSpec(*common, auth=True, fv_modulus=COUNTER_MODULO << bits, mac_offset=offset,
                     high_start=high.start if high is not None else 0, high_bits=bits,
                     sync=profile is not None and profile.value == SYNC_PROFILE, cyclic=cyclic)


P01_ECU_STATUS = """BO_ 512 EcuStatus: 8 ABS_ECU
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" PLANT
 SG_ Counter : 8|4@1+ (1,0) [0|14] "" PLANT
 SG_ EcuMode : 12|4@1+ (1,0) [0|4] "" PLANT
 SG_ SlipEstimate : 16|12@1- (0.0005,0) [-1|1] "" PLANT
 SG_ HydraulicFaultEstimate : 28|16@1- (0.1,0) [-3000|3000] "N.m" PLANT
 SG_ SpeedSensorFaultEstimate : 44|12@1- (0.005,0) [-10|10] "m/s" PLANT
 SG_ WarningLamp : 56|1@1+ (1,0) [0|1] "" PLANT
 SG_ SensorFault : 57|1@1+ (1,0) [0|1] "" PLANT
 SG_ ActuatorFault : 58|1@1+ (1,0) [0|1] "" PLANT
 SG_ ControllerKind : 59|2@1+ (1,0) [0|2] "" PLANT

"""


def dbc_with_p01_status(path: Path | None = None) -> str:
    """The DBC text with EcuStatus in its layout before authentication, E2E P01 only: the
    codec's other protection, for its tests and the E2E-against-SecOC benchmark."""
    text = (path or DBC_PATH).read_text()
    start, end = text.index("BO_ 512 EcuStatus"), text.index("CM_ BU_ ABS_ECU")
    text = text[:start] + P01_ECU_STATUS + "\n" + text[end:]
    return text.replace('BA_ "SecOCProfile" BO_ 512 "CMAC24-FV";', 'BA_ "E2EProfile" BO_ 512 "P01";')


CONTROL_FRAMES: Final = ("TorqueCommand", "WheelSpeed", "VehicleSpeed", "BrakeFeedback")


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
    """Fraction of ``bitrate`` (default: the DBC's Baudrate) the DBC's cyclic frames use (the
    event-driven FreshnessRequest is not counted: it is sent at start and on a resync only)."""
    rate = bitrate or codec.bitrate
    bits_per_s = sum(frame_bits_worst_case(f.dlc) / f.cycle_s for f in codec.frames.values() if f.cyclic)
    return bits_per_s / rate
