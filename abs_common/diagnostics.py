"""The diagnostic catalogue (dbc/dtcs.toml): DTCs, DIDs and the UDS settings, read once, for
the ECU that serves them (ecu.diag), the tester that asks (abs_bench.diag) and the bench that
scores fault detection (abs_bench.report.fdi).

UDS is ISO 14229-1 over ISO 15765-2 (can-isotp); the service definitions, response codes and
DID codecs are udsoncan's.
"""

from __future__ import annotations

import os
import struct
import tomllib
from functools import lru_cache
from pathlib import Path
from typing import Final, Literal

import msgspec
from msgspec import Struct

from dbc import DBC_PATH

from .errors import ConfigError

CATALOGUE_PATH = DBC_PATH.with_name("dtcs.toml")
DIAG_KEY_ENV = "ABS_DIAG_KEY"

# DTC status bits, ISO 14229-1 D.2 (udsoncan.Dtc.Status names them the same)
TEST_FAILED: Final = 0x01
TEST_FAILED_THIS_CYCLE: Final = 0x02
PENDING: Final = 0x04
CONFIRMED: Final = 0x08
NOT_COMPLETED_SINCE_CLEAR: Final = 0x10
FAILED_SINCE_CLEAR: Final = 0x20
NOT_COMPLETED_THIS_CYCLE: Final = 0x40
WARNING_INDICATOR: Final = 0x80
STATUS_AVAILABILITY: Final = 0xFF          # every bit is supported
CLEARED = NOT_COMPLETED_SINCE_CLEAR | NOT_COMPLETED_THIS_CYCLE   # after ClearDiagnosticInformation
MONITORS = ("estimate", "mass_bound", "stuck", "implausible", "lost", "authentication", "mode")


class Uds(Struct, forbid_unknown_fields=True, frozen=True):
    physical_request: str
    functional_request: str
    response: str
    s3_client_ms: int
    p2_server_ms: int
    p2_star_server_ms: int
    security_level: int
    security_seed_bytes: int
    security_attempts: int
    security_delay_ms: int
    development_key: str
    snapshot_record: int
    occurrence_record: int
    aging_record: int


class Did(Struct, forbid_unknown_fields=True, frozen=True):
    id: int
    name: str
    codec: str
    length: int | None = None
    write: bool = False
    min: float | None = None
    max: float | None = None

    @property
    def size(self) -> int:
        return self.length if self.codec == "ascii" else struct.calcsize(self.codec)

    def encode(self, value) -> bytes:
        if self.codec == "ascii":
            return str(value).encode("ascii", "replace")[:self.length].ljust(self.length, b" ")
        if self.codec.endswith("f"):
            return struct.pack(self.codec, float(value))
        return struct.pack(self.codec, max(0, min(int(value), (1 << (8 * self.size)) - 1)))

    def decode(self, data: bytes):
        if self.codec == "ascii":
            return bytes(data).decode("ascii", "replace").rstrip()
        return struct.unpack(self.codec, bytes(data))[0]


class Dtc(Struct, forbid_unknown_fields=True, frozen=True):
    code: str
    name: str
    description: str
    monitor: Literal[MONITORS]
    targets: list[str]
    fail_ms: int
    pass_ms: int
    heal_ms: int
    signal: str | None = None
    threshold: float | None = None
    frame: str | None = None
    modes: list[str] = []
    primary: bool = True
    enable_after_ms: int = 0          # the test runs from this long after the drive began
    enable_above_mps: float = 0.0     # ... and while V_hat is above this (and standstill)

    @property
    def number(self) -> int:
        return dtc_number(self.code)

    def covers(self, target: str) -> bool:
        return target in self.targets or (target.startswith("bus:") and "bus:*" in self.targets)


class Snapshot(Struct, forbid_unknown_fields=True, frozen=True):
    dids: list[str]


class Catalogue(Struct, forbid_unknown_fields=True, frozen=True):
    uds: Uds
    did: list[Did]
    snapshot: Snapshot
    dtc: list[Dtc]

    def __post_init__(self) -> None:
        names = [d.name for d in self.dtc]
        if len(set(names)) != len(names) or len({d.number for d in self.dtc}) != len(names):
            raise ValueError("DTC names and codes must be unique")
        if len({d.id for d in self.did}) != len(self.did):
            raise ValueError("DID identifiers must be unique")
        known = {d.name for d in self.did}
        for name in self.snapshot.dids:
            if name not in known:
                raise ValueError(f"snapshot DID {name!r} is not a [[did]]")
        for d in self.dtc:
            if d.monitor == "estimate" and (d.signal is None or d.threshold is None):
                raise ValueError(f"DTC {d.code}: an estimate monitor needs signal and threshold")
            if d.monitor in ("stuck", "implausible", "lost") and d.frame is None:
                raise ValueError(f"DTC {d.code}: a {d.monitor} monitor needs frame")

    def did_by_name(self, name: str) -> Did:
        return next(d for d in self.did if d.name == name)

    def did_by_id(self, did: int) -> Did | None:
        return next((d for d in self.did if d.id == did), None)

    def dtc_by(self, code_or_name: str) -> Dtc:
        for d in self.dtc:
            if code_or_name in (d.code, d.name):
                return d
        raise KeyError(f"no DTC {code_or_name!r} in the catalogue (known: {', '.join(d.code for d in self.dtc)})")

    def dtc_by_number(self, number: int) -> Dtc | None:
        return next((d for d in self.dtc if d.number == number), None)

    def snapshot_dids(self) -> list[Did]:
        return [self.did_by_name(n) for n in self.snapshot.dids]


def dtc_number(code: str) -> int:
    """SAE J2012 display form to the 3-byte DTC: "C1001-77" -> 0x500177."""
    try:
        letter, digits = code[0], code[1:5]
        ftb = int(code.split("-")[1], 16)
        high = "PCBU".index(letter) << 14 | int(digits[0], 4) << 12 | int(digits[1:], 16)
    except (IndexError, ValueError) as error:
        raise ValueError(f"DTC code {code!r} is not like C1001-77: {error}") from None
    return high << 8 | ftb


def dtc_code(number: int) -> str:
    """The display form of a 3-byte DTC: 0x500177 -> "C1001-77"."""
    high, ftb = number >> 8, number & 0xFF
    return f"{'PCBU'[high >> 14]}{(high >> 12) & 3}{high & 0xFFF:03X}-{ftb:02X}"


@lru_cache(maxsize=4)
def load(path: str | None = None) -> Catalogue:
    """The catalogue (the bundled dbc/dtcs.toml by default); one clear line if it is wrong."""
    source = Path(path) if path else CATALOGUE_PATH
    try:
        return msgspec.convert(tomllib.loads(source.read_text()), Catalogue)
    except (OSError, tomllib.TOMLDecodeError, msgspec.ValidationError, ValueError) as error:
        raise ConfigError(f"{source}: {error}") from None


def diag_key(key_file: str | None = None) -> bytes:
    """The diagnostic key (not the SecOC bus key): a file of 32 hex digits, $ABS_DIAG_KEY, or
    the catalogue's development key."""
    text, where = None, None
    if key_file:
        try:
            text, where = Path(key_file).read_text().strip(), key_file
        except OSError as error:
            raise ConfigError(f"--diag-key-file {key_file}: {error.strerror or error}") from None
    elif os.environ.get(DIAG_KEY_ENV):
        text, where = os.environ[DIAG_KEY_ENV].strip(), f"${DIAG_KEY_ENV}"
    else:
        text, where = load().uds.development_key, "the catalogue's development_key"
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 16:
        raise ConfigError(f"{where}: a diagnostic key is 32 hex digits (AES-128)")
    return key


def security_key(key: bytes, seed: bytes) -> bytes:
    """SecurityAccess sendKey: the first 4 bytes of AES-128-CMAC(diagnostic key, seed)."""
    from cryptography.hazmat.primitives.ciphers import algorithms
    from cryptography.hazmat.primitives.cmac import CMAC
    mac = CMAC(algorithms.AES(key))
    mac.update(bytes(seed))
    return mac.finalize()[:4]


def client_config(catalogue: Catalogue | None = None) -> dict:
    """A udsoncan client configuration for this ECU: every DID's codec, the snapshot's DID
    size, the extended data records' size, and the security algorithm with the key."""
    import udsoncan
    cat = catalogue or load()

    class Codec(udsoncan.DidCodec):
        def __init__(self, did: Did) -> None:
            self.did = did

        def encode(self, *values):
            return self.did.encode(values[0])

        def decode(self, data: bytes):
            return self.did.decode(data)

        def __len__(self) -> int:
            return self.did.size

    return {"data_identifiers": {d.id: Codec(d) for d in cat.did}, "dtc_snapshot_did_size": 2,
            "extended_data_size": 1, "standard_version": 2020}
