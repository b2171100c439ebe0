"""SecOC-style authentication on classic CAN: AES-128-CMAC, truncated MAC and freshness.

A frame the DBC gives a ``MAC`` signal is an authentic PDU (AUTOSAR SecOC):

* the MAC is the first ``MAC``-length bits of AES-128-CMAC (``cryptography``) over
  data ID (2 bytes, big-endian) | the frame's bytes before the MAC | the full freshness value
  (8 bytes, big-endian): truncation keeps the most significant bits, as SecOC does;
* the freshness value (FV) is 64 bits: the bus's trip counter (from the freshness master's
  FreshnessSync frame) in the high 32, the sender's message counter in this trip in the low
  32, one step per cycle of its fastest frame, shared by all of its authentic frames
  (abs_common.freshness). The frame carries the message counter truncated: the E2E alive
  ``Counter`` is msg mod 15 and the optional ``FreshnessHigh`` signal (h bits) is
  (msg // 15) mod 2^h, so the frame carries msg mod 15 * 2^h.

The receiver rebuilds the message counter as the value with that residue nearest to the
newest it accepted from the sender in this trip, accepts only one above the last accepted
of that frame (replay protection) and only with a matching MAC: one FV, one MAC per frame.
The trip counter survives a restart in a :class:`FreshnessStore` file; it is kept per key
(a new key starts a new freshness space).

Keys: 16 bytes from ``--key-file FILE`` (32 hex digits, or 16 raw bytes) or the environment:
``ABS_SECOC_KEY`` (32 hex digits) or ``ABS_SECOC_KEY_FILE``. ``--no-auth`` uses the public
all-zero key: frames are still integrity-checked by the CMAC but anyone can forge them.
"""

from __future__ import annotations

import fcntl
import hashlib
import hmac
import mmap
import os
import socket
import stat
import struct
from pathlib import Path
from typing import Final, TypeAlias

from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

from .errors import ConfigError

KEY_ENV: Final = "ABS_SECOC_KEY"
KEY_FILE_ENV: Final = "ABS_SECOC_KEY_FILE"
KEY_BYTES: Final = 16
NO_AUTH_KEY: Final = bytes(KEY_BYTES)       # --no-auth: public, integrity only
FV_MODULO_LOW: Final = 15                   # the E2E P01 counter carries FV mod 15


# what a frame's bytes may come as: python-can's ``Message.data`` is a bytearray. mypyc (2.x,
# strict bytes) checks a ``bytes`` argument for exactly bytes, where the interpreter takes any
# of these: the public functions that take frame data say all three, so both builds do
BytesLike: TypeAlias = bytes | bytearray | memoryview

# the MAC's input around the PDU: data ID (2 bytes) and full freshness value (8), big-endian
# (int.to_bytes: compiled, about 50 ns a MAC less than struct's packs); the comparison in
# constant time, bound once (a module attribute looked up per frame cost about 120 ns)
_compare_digest: Final = hmac.compare_digest


class Authenticator:
    """AES-128-CMAC with one keyed context copied per frame (about 0.5 us)."""

    def __init__(self, key: BytesLike) -> None:
        if len(key) != KEY_BYTES:
            raise ConfigError(f"SecOC key: {len(key)} bytes, AES-128 needs {KEY_BYTES}")
        self._base = cmac.CMAC(algorithms.AES(key))
        self.fingerprint = hashlib.sha256(b"abs-secoc-key" + key).hexdigest()[:16]
        self.public = key == NO_AUTH_KEY

    def cmac(self, message: BytesLike) -> bytes:
        c = self._base.copy()
        c.update(message)          # type: ignore[arg-type]  # any buffer, as documented
        return c.finalize()

    def mac(self, data_id: int, pdu: BytesLike, fv: int, length: int) -> bytes:
        """The truncated MAC (``length`` bytes) of ``pdu`` under data ID and full FV."""
        return self.cmac(data_id.to_bytes(2, "big") + pdu + fv.to_bytes(8, "big"))[:length]

    def verify(self, data_id: int, pdu: BytesLike, fv: int, tag: BytesLike) -> bool:
        return _compare_digest(self.mac(data_id, pdu, fv, len(tag)), tag)


def parse_key(text: bytes, what: str) -> bytes:
    """16 raw bytes, or 32 hex digits (surrounding white space allowed)."""
    if len(text) == KEY_BYTES:
        return bytes(text)
    try:
        key = bytes.fromhex(text.strip().decode())
        if len(key) == KEY_BYTES:
            return key
    except (UnicodeDecodeError, ValueError):
        pass
    raise ConfigError(f"{what}: not an AES-128 key (32 hex digits or 16 raw bytes)")


def load_key(key_file: str | None, no_auth: bool = False, environ=os.environ) -> bytes:
    """The node's key: ``--key-file``, else ABS_SECOC_KEY, else ABS_SECOC_KEY_FILE; or one
    ConfigError line naming what is missing."""
    if no_auth:
        return NO_AUTH_KEY
    if key_file:
        return _read_key_file(key_file, "--key-file")
    if environ.get(KEY_ENV):
        return parse_key(environ[KEY_ENV].encode(), KEY_ENV)
    if environ.get(KEY_FILE_ENV):
        return _read_key_file(environ[KEY_FILE_ENV], KEY_FILE_ENV)
    raise ConfigError(f"no SecOC key: set {KEY_ENV} (32 hex digits) or {KEY_FILE_ENV}, pass "
                      "--key-file FILE, or run unauthenticated with --no-auth")


MAX_KEY_FILE_BYTES: Final = 256


def optional_key(key_file: str | None, environ=os.environ) -> bytes | None:
    """The key if one is configured (flag or environment), else None: for the tools that
    work without one (the gateway, the live view). A key given but unreadable is an error."""
    if key_file or environ.get(KEY_ENV) or environ.get(KEY_FILE_ENV):
        return load_key(key_file, environ=environ)
    return None


def _read_key_file(path: str, what: str) -> bytes:
    """The key in a file; only its first MAX_KEY_FILE_BYTES are read."""
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_KEY_FILE_BYTES)
    except OSError as error:
        raise ConfigError(f"{what} {path}: {error.strerror or error}") from None
    return parse_key(raw, f"{what} {path}")


def new_key() -> bytes:
    return os.urandom(KEY_BYTES)


# --- freshness -----------------------------------------------------------------------------
def nearest(truncated: int, modulus: int, reference: int) -> int:
    """The value congruent to ``truncated`` (mod ``modulus``) in (reference - m/2, reference + m/2]."""
    d = (truncated - reference) % modulus
    if 2 * d > modulus:
        d -= modulus
    return reference + d


class FreshnessStore:
    """Named 64-bit counters that survive a restart (abs_common.freshness: the trip counter):
    a small file mapped into memory, so a value is on the file as soon as it is stored, also
    if the process is killed. The file belongs to one key (its fingerprint is in the header:
    another key's file starts from 0) and to one process at a time: an exclusive lock on the
    file and, since a lock does not survive the file being deleted, a name in the abstract
    socket namespace derived from the path (a second node on the same path gets a ConfigError
    even then). Only a regular file that is empty or starts with this format's magic is ever
    written: anything else is a ConfigError, never truncated. ``created``: the store holds no
    history (new, another key's, or ``path`` None: in memory only, for tests and the
    in-process bench)."""

    MAGIC = b"ABSFV002"
    HEADER = 32                     # magic, fingerprint (16 hex bytes), 8 spare

    def __init__(self, path: Path | None, names: tuple[str, ...], fingerprint: str) -> None:
        self.names = {n: i for i, n in enumerate(names)}
        size = self.HEADER + 8 * len(names)
        self.path = path
        self._file: int | None = None
        self._lock: socket.socket | None = None
        self._map: bytearray | mmap.mmap
        self.created = True
        if path is None:
            self._map = bytearray(size)
            return
        what = f"--secoc-state {path}"
        self._lock = _path_lock(Path(path), what)
        try:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
        except OSError as error:
            self._release_lock()
            raise ConfigError(f"{what}: {error.strerror or error}") from None
        try:
            self._check(fd, what)
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ConfigError:
            os.close(fd)
            self._release_lock()
            raise
        except OSError:
            os.close(fd)
            self._release_lock()
            raise ConfigError(f"{what}: in use by another node (one file per node)") from None
        header = os.pread(fd, self.HEADER, 0)
        mine = self.MAGIC + fingerprint.encode()[:16].ljust(16, b"0")
        self.created = header[:24] != mine or os.fstat(fd).st_size != size
        try:
            if self.created:                       # another key's, an older format's, or new
                os.ftruncate(fd, size)
                os.pwrite(fd, mine.ljust(size, b"\0"), 0)
                os.fsync(fd)
            self._map = mmap.mmap(fd, size)
        except OSError as error:
            os.close(fd)
            self._release_lock()
            raise ConfigError(f"{what}: {error.strerror or error}") from None
        self._file = fd

    def _check(self, fd: int, what: str) -> None:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{what}: not a regular file (a freshness state file is one)")
        if st.st_size and not os.pread(fd, 8, 0).startswith(b"ABSFV"):
            raise ConfigError(f"{what}: not a freshness state file ({st.st_size} bytes, no "
                              "abs-sim header): refusing to overwrite it")

    def get(self, name: str) -> int:
        return struct.unpack_from("<Q", self._map, self.HEADER + 8 * self.names[name])[0]

    def set(self, name: str, value: int) -> None:
        struct.pack_into("<Q", self._map, self.HEADER + 8 * self.names[name], value)

    def _release_lock(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def close(self) -> None:
        if self._file is not None and isinstance(self._map, mmap.mmap):
            self._map.close()
            os.close(self._file)
            self._file = None
        self._release_lock()


def _path_lock(path: Path, what: str) -> socket.socket:
    """A name in the abstract socket namespace for this state file's absolute path: held
    while the node runs, gone when it dies, and unaffected by the file being deleted."""
    name = hashlib.sha256(str(path.absolute()).encode()).hexdigest()[:40]
    lock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        lock.bind(b"\0abs-sim-fv-" + name.encode())
    except OSError:
        lock.close()
        raise ConfigError(f"{what}: in use by another node (one file per node)") from None
    return lock


def default_state_path(fingerprint: str, node: str) -> Path:
    """Where a node keeps its freshness for a key when --secoc-state is not given."""
    base = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    return base / "abs-sim" / f"{fingerprint}.{node}.fv"
