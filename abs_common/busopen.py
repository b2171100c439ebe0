"""Open a python-can bus the way python-can users expect, defaulting to ``udp_loopback``.

Resolution order (python-can's own, ``can.util.load_config``): explicit flags, then the
``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` environment variables, then config files
(``~/.canrc``, ``~/.can``, ``/etc/can.conf``). If none names an interface we use
``udp_loopback``. Any failure becomes one :class:`BusOpenError` line naming the interface.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import can

from .cli import number
from .errors import BusOpenError
from .loopback import UdpLoopbackBus

DEFAULT_INTERFACE = "udp_loopback"


@dataclass(frozen=True)
class BusSpec:
    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None

    def args(self) -> list[str]:
        """The same bus as command-line flags for a child node."""
        out: list[str] = []
        if self.interface:
            out += ["--interface", self.interface]
        if self.channel:
            out += ["--channel", str(self.channel)]
        if self.bitrate:
            out += ["--bitrate", str(self.bitrate)]
        return out


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("CAN interface (python-can)")
    group.add_argument("-i", "--interface", help="python-can interface (default: udp_loopback, "
                       "or CAN_INTERFACE / ~/.canrc)")
    group.add_argument("-c", "--channel", help="channel, e.g. vcan0, PCAN_USBBUS1, or "
                       "239.74.163.3:43114 for udp_loopback")
    group.add_argument("-b", "--bitrate", type=number(1000, 10_000_000, integer=True),
                       help="nominal bitrate in bit/s (hardware)")
    group.add_argument("--spin-us", type=number(0.0, 100_000.0), default=0.0, metavar="US",
                       help="udp_loopback: busy-poll this long before sleeping on receive "
                       "(only for a node with a CPU of its own; default 0)")


def spec_from_args(ns: argparse.Namespace) -> BusSpec:
    return BusSpec(ns.interface, ns.channel, ns.bitrate)


def resolve(spec: BusSpec) -> dict:
    given = {k: v for k, v in (("interface", spec.interface), ("channel", spec.channel),
                               ("bitrate", spec.bitrate)) if v is not None}
    try:
        return can.util.load_config(config=dict(given))
    except can.CanInterfaceNotImplementedError as error:
        if spec.interface is None and "Unknown interface type \"None\"" in str(error):
            pass  # nothing named one anywhere: our default
        else:
            raise BusOpenError(f"cannot open CAN interface: {error}") from None
    except Exception as error:
        raise BusOpenError(f"cannot open CAN interface {spec.interface!r}: {error}") from None
    return {**given, "interface": DEFAULT_INTERFACE, "channel": given.get("channel")}


def resolved_interface(spec: BusSpec) -> str:
    """The interface a node given ``spec`` will open, after flags, CAN_* variables and
    config files are applied (what the harness decides by, not the --interface flag)."""
    return str(resolve(spec)["interface"])


def open_bus(spec: BusSpec, receive_own_messages: bool = False, spin_s: float = 0.0) -> can.BusABC:
    """Open the bus ``spec`` names; raise BusOpenError with one readable line on failure.
    ``spin_s``: busy-poll before sleeping in recv (udp_loopback only; for a pinned node)."""
    config = resolve(spec)
    interface = config.pop("interface")
    channel = config.pop("channel", None)
    try:
        if interface == DEFAULT_INTERFACE:
            # Direct construction: works without the entry point being installed (a source tree).
            config.pop("bitrate", None)
            return UdpLoopbackBus(channel=channel, receive_own_messages=receive_own_messages,
                                  spin_s=spin_s, **config)
        return can.Bus(interface=interface, channel=channel,
                       receive_own_messages=receive_own_messages, **config)
    except Exception as error:
        reason = str(error) or type(error).__name__
        raise BusOpenError(f"cannot open CAN interface {interface!r} channel {channel!r}: "
                           f"{reason}") from None
