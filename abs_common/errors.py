"""One small error tree for the project; user errors print one line and exit 2."""


class AbsError(Exception):
    """Base of every error this project raises on purpose."""


class ConfigError(AbsError, ValueError):
    """Bad user input: a scenario file, a flag, a DBC. Exit code 2."""


class BusOpenError(AbsError, OSError):
    """A CAN interface could not be opened. Exit code 2."""


class FrameError(AbsError, ValueError):
    """A received frame failed a receive check; ``reason`` names which one."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


class NodeError(AbsError, RuntimeError):
    """A node could not go on (its peer went silent, a run broke). Exit code 1."""
