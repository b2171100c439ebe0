"""Command-line plumbing shared by the three commands: one-line errors, exit codes, signals."""

from __future__ import annotations

import logging
import os
import signal
import sys
from collections.abc import Callable

from .errors import AbsError, BusOpenError, ConfigError, NodeError

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def run_main(prog: str, main: Callable[[], int]) -> int:
    """Run ``main``; user errors become ``prog: error: ...`` and an exit code, no traceback
    (set ABS_DEBUG=1 for one)."""
    logging.basicConfig(level=logging.DEBUG if os.environ.get("ABS_DEBUG") else logging.WARNING,
                        format=f"{prog}: %(levelname)s: %(message)s")
    try:
        return main()
    except (ConfigError, BusOpenError) as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except (NodeError, AbsError) as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        return 130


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
