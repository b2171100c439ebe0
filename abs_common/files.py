"""Reading user files with a size limit, and output folders that never mix two runs."""

from __future__ import annotations

from pathlib import Path

from .errors import ConfigError


def read_limited(path: Path, limit: int, what: str = "file") -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes, or one ConfigError line
    (missing, a directory or a device such as /dev/null, unreadable, too large)."""
    try:
        if not path.exists():
            raise ConfigError(f"{path}: {what} not found")
        if not path.is_file():
            raise ConfigError(f"{path}: not a regular file")
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except OSError as error:
        raise ConfigError(f"{path}: cannot read: {error.strerror or error}") from None
    if len(data) > limit:
        raise ConfigError(f"{path}: larger than {limit} bytes: not a {what}")
    return data


def clear_folder(out: Path, names: tuple[str, ...]) -> None:
    """Create ``out`` and remove the files ``names`` an earlier run left there."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name in names:
            (out / name).unlink(missing_ok=True)
    except OSError as error:
        raise ConfigError(f"--out {out}: {error.strerror or error}") from None
