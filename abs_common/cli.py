"""Command-line plumbing shared by the commands: one-line errors, exit codes, signals, the
common flags (``--version``, ``-v``/``--log-level``, ``--debug``) and number flags that refuse
nan, inf and out-of-range values with one line."""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

from . import secoc
from .errors import AbsError, BusOpenError, ConfigError, NodeError

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_NOT_STOPPED, EXIT_DEGRADED = 0, 1, 2, 3, 4
EXIT_INTERRUPTED = 130


def version() -> str:
    try:
        return metadata.version("abs-sim")
    except metadata.PackageNotFoundError:
        return "0+source"


class Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults shown in --help, once: not for an option without one (None) nor where the
    help text already says it."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        help_text = action.help or ""
        if action.default is None or action.default is argparse.SUPPRESS or "default" in help_text:
            return help_text
        return super()._get_help_string(action)


class OneLineParser(argparse.ArgumentParser):
    """Usage errors as one line and exit 2 (argparse prints the usage block first otherwise)."""

    def error(self, message: str):  # noqa: D401
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def parser(prog: str, description: str, common: bool = True) -> argparse.ArgumentParser:
    """``common=False``: only --version (a command whose subcommands take the common flags)."""
    p = OneLineParser(prog=prog, description=description, formatter_class=Formatter)
    if common:
        add_common_arguments(p, prog)
    else:
        p.add_argument("--version", action="version", version=f"{prog} {version()}")
    return p


def add_common_arguments(p: argparse.ArgumentParser, prog: str) -> None:
    p.add_argument("--version", action="version", version=f"{prog} {version()}")
    p.add_argument("-v", "--verbose", action="count", default=0,
                   help="more log output (-v info, -vv debug)")
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"),
                   help="log level (overrides -v)")
    p.add_argument("--debug", action="store_true",
                   help="a traceback on errors instead of one line (also ABS_DEBUG=1)")


def number(low: float = -math.inf, high: float = math.inf, *, open_low: bool = False,
           integer: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number in [low, high] ((low, high] with ``open_low``)."""
    def convert(text: str) -> float:
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a{'n integer' if integer else ' number'}") from None
        if not math.isfinite(value) or value > high or value < low or (open_low and value == low):
            bracket = "(" if open_low else "["
            raise argparse.ArgumentTypeError(f"{text} is outside {bracket}{low:g}, {high:g}]")
        return value
    return convert


def _debug(ns) -> bool:
    return bool(os.environ.get("ABS_DEBUG")) or bool(getattr(ns, "debug", False))


def configure_logging(prog: str, ns) -> None:
    level = getattr(ns, "log_level", None)
    if level:
        value = getattr(logging, level.upper())
    else:
        value = {0: logging.WARNING, 1: logging.INFO}.get(getattr(ns, "verbose", 0), logging.DEBUG)
    if _debug(ns):
        value = logging.DEBUG
    logging.basicConfig(level=value, format=f"{prog}: %(levelname)s: %(message)s", force=True)


def tool_main(prog: str, description: str, add_arguments: Callable[[argparse.ArgumentParser], None],
              body: Callable[[argparse.Namespace], int], argv: list[str] | None = None) -> int:
    """A standalone tool's entry point: the common flags and ``add_arguments``, then ``body``
    under :func:`run_main`."""
    p = parser(prog, description)
    add_arguments(p)
    ns = p.parse_args(argv)
    return run_main(prog, lambda: body(ns), ns)


def run_main(prog: str, main: Callable[[], int], ns=None) -> int:
    """Run ``main``; user errors become ``prog: error: ...`` and an exit code, no traceback
    (``--debug`` or ABS_DEBUG=1 for one)."""
    configure_logging(prog, ns)
    try:
        return main()
    except (ConfigError, BusOpenError) as error:
        if _debug(ns):
            raise
        print(f"{prog}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except (NodeError, AbsError) as error:
        if _debug(ns):
            raise
        print(f"{prog}: error: {error}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


class StopFlag:
    """Set by SIGINT/SIGTERM; the node loops poll it and shut down cleanly."""

    def __init__(self) -> None:
        self.stopped = False
        self.signal: int | None = None
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._set)

    def _set(self, signum, _frame) -> None:
        self.stopped = True
        self.signal = signum

    def __call__(self) -> bool:
        return self.stopped

    @property
    def exit_code(self) -> int:
        return 128 + (self.signal or signal.SIGINT)


# --- SecOC key and freshness flags (abs_common.secoc) -------------------------------------
def add_auth_arguments(parser) -> None:
    group = parser.add_argument_group("authentication (SecOC, on by default)")
    group.add_argument("--key-file", metavar="FILE", help=f"the bus's AES-128 key: 32 hex digits "
                       f"or 16 raw bytes (default: ${secoc.KEY_ENV}, or the file ${secoc.KEY_FILE_ENV} names)")
    group.add_argument("--no-auth", action="store_true", help="use the public all-zero key: "
                       "integrity checks only, anyone can forge frames (never on a vehicle)")
    group.add_argument("--secoc-state", metavar="FILE", help="where this node keeps its "
                       "freshness values across restarts (default: one file per key and node "
                       "under $XDG_STATE_HOME/abs-sim)")


def auth_from_args(ns, node: str, names: tuple[str, ...]) -> tuple[bytes, secoc.FreshnessStore]:
    """The key and this node's freshness store from its flags and environment."""
    key = secoc.load_key(ns.key_file, ns.no_auth)
    fingerprint = secoc.Authenticator(key).fingerprint
    path = Path(ns.secoc_state) if ns.secoc_state else secoc.default_state_path(fingerprint, node)
    return key, secoc.FreshnessStore(path, names, fingerprint)
