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


def out_folder(text: str | None, default: Path | None, what: str = "--out") -> Path | None:
    """The output folder a user named (``default`` if none), checked: not empty, not the
    file system's root (a run writes and clears its files there), not an existing file.
    It need not exist yet."""
    if text is None:
        return default
    if not text.strip():
        raise ConfigError(f"{what}: empty (name a folder, or leave the flag out for the default)")
    path = Path(text)
    try:
        if path.resolve() == Path(path.resolve().anchor):
            raise ConfigError(f"{what} {text}: the file system's root: name a folder of its own")
        if path.exists() and not path.is_dir():
            raise ConfigError(f"{what} {text}: exists and is not a folder")
    except OSError as error:
        raise ConfigError(f"{what} {text[:80]}: {error.strerror or error}") from None
    return path


def clear_folder(out: Path, names: tuple[str, ...]) -> None:
    """Create ``out`` and remove the files ``names`` an earlier run left there."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name in names:
            (out / name).unlink(missing_ok=True)
    except OSError as error:
        raise ConfigError(f"--out {out}: {error.strerror or error}") from None
