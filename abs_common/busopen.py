"""Open a python-can bus the way python-can users expect, defaulting to ``udp_loopback``.

Resolution order (python-can's own, ``can.util.load_config``): explicit flags, then the
``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` environment variables, then config files
(``~/.canrc``, ``~/.can``, ``/etc/can.conf``). If none names an interface we use
``udp_loopback``. Any failure becomes one :class:`BusOpenError` line naming the interface.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass

import can
from can.util import cast_from_string

from .cli import number
from .errors import BusOpenError
from .loopback import UdpLoopbackBus

DEFAULT_INTERFACE = "udp_loopback"
# interfaces whose bitrate is not theirs to set: SocketCAN's is `ip link`'s, socketcand's the
# daemon's, the software buses have none. Every other interface opens at the DBC's Baudrate
# unless told otherwise.
NO_BITRATE = {"udp_loopback", "udp_multicast", "virtual", "socketcan", "socketcand"}
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BusSpec:
    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    kwargs: tuple[tuple[str, str], ...] = ()     # --bus-kwargs NAME=VALUE, as given

    def args(self) -> list[str]:
        """The same bus as command-line flags for a child node."""
        out: list[str] = []
        if self.interface:
            out += ["--interface", self.interface]
        if self.channel:
            out += ["--channel", str(self.channel)]
        if self.bitrate:
            out += ["--bitrate", str(self.bitrate)]
        if self.kwargs:
            out += ["--bus-kwargs", *(f"{k}={v}" for k, v in self.kwargs)]
        return out

    def describe(self, bus: can.BusABC | None = None) -> str:
        """A readable name for the bus: its channel_info, or interface and channel when the
        interface leaves that unset."""
        info = getattr(bus, "channel_info", None) if bus is not None else None
        if info and info != "unknown":
            return str(info)
        return f"{self.interface or DEFAULT_INTERFACE} {self.channel or '(default channel)'}"


def bus_kwarg(text: str) -> tuple[str, str]:
    name, sep, value = text.partition("=")
    if not sep or not name.isidentifier():
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=VALUE")
    return name, value


def add_bus_arguments(parser: argparse.ArgumentParser, prefix: str = "") -> None:
    """python-can's bus flags (as in ``can.cli``), optionally prefixed (``--ecu-channel``)."""
    p, d = (f"{prefix}-", f"{prefix}_") if prefix else ("", "")

    def flags(short: str, name: str) -> list[str]:
        return [f"--{p}{name}"] if prefix else [short, f"--{name}"]

    group = parser.add_argument_group(f"CAN interface{' of the ' + prefix if prefix else ''} (python-can)")
    group.add_argument(*flags("-i", "interface"), dest=f"{d}interface",
                       help="python-can interface (default: udp_loopback, or CAN_INTERFACE / ~/.canrc)")
    group.add_argument(*flags("-c", "channel"), dest=f"{d}channel",
                       help="channel, e.g. vcan0, /dev/ttyACM0 (slcan), PCAN_USBBUS1, or "
                       "239.74.163.3:43114 for udp_loopback")
    group.add_argument(*flags("-b", "bitrate"), dest=f"{d}bitrate", type=number(1000, 10_000_000, integer=True),
                       help="nominal bitrate in bit/s (default: the DBC's Baudrate on interfaces "
                       "that set one; not socketcan: `ip link` sets it)")
    group.add_argument(f"--{p}bus-kwargs", dest=f"{d}bus_kwargs", nargs="+", type=bus_kwarg,
                       metavar="NAME=VALUE", default=[],
                       help="keyword arguments for the python-can bus, as python-can's own "
                       "--bus-kwargs (e.g. tty_baudrate=115200; host=127.0.0.1 port=29536)")
    if not prefix:
        group.add_argument("--spin-us", type=number(0.0, 100_000.0), default=0.0, metavar="US",
                           help="udp_loopback: busy-poll this long before sleeping on receive "
                           "(only for a node with a CPU of its own; default 0; other "
                           "interfaces wait in their own driver)")


def spec_from_args(ns: argparse.Namespace, prefix: str = "") -> BusSpec:
    p = f"{prefix}_" if prefix else ""
    return BusSpec(getattr(ns, f"{p}interface"), getattr(ns, f"{p}channel"),
                   getattr(ns, f"{p}bitrate"), tuple(getattr(ns, f"{p}bus_kwargs") or ()))


def resolve(spec: BusSpec) -> dict:
    given = {k: v for k, v in (("interface", spec.interface), ("channel", spec.channel),
                               ("bitrate", spec.bitrate)) if v is not None}
    given.update((k, cast_from_string(v)) for k, v in spec.kwargs)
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


# interfaces whose frames wait in this machine's kernel, stamped with their arrival on this
# machine's clock, so that a non-blocking read at a time of the node's choosing is cheap and
# loses nothing. The others (slcan, serial adapters, socketcand, whose stamps are the daemon
# host's clock) a time-triggered node reads through a receive FIFO thread that stamps them
# here (abs_common.rxfifo).
SOCKET_QUEUED = {"udp_loopback", "socketcan"}


def socket_queued(bus: can.BusABC) -> bool:
    """Do ``bus``'s frames queue in this machine's kernel with their arrival stamps? A bus
    says so with a true ``queues_arrivals`` attribute (udp_loopback with kernel stamps; a
    python-can bus opened here on one of SOCKET_QUEUED)."""
    return bool(getattr(bus, "queues_arrivals", False))


UDP_LOOPBACK_KWARGS = frozenset({"port", "fd", "spin_s"})


def open_bus(spec: BusSpec, receive_own_messages: bool = False, spin_s: float = 0.0,
             default_bitrate: int | None = None) -> can.BusABC:
    """Open the bus ``spec`` names; raise BusOpenError with one readable line on failure.
    ``spin_s``: busy-poll before sleeping in recv (udp_loopback only; for a pinned node).
    ``default_bitrate`` (the DBC's): used when no bitrate is given, on interfaces that take one."""
    config = resolve(spec)
    interface = config.pop("interface")
    channel = config.pop("channel", None)
    if channel is not None and not str(channel).strip():
        raise BusOpenError("--channel: empty (name a channel, or leave the flag out for the default)")
    if interface == DEFAULT_INTERFACE:
        unknown = sorted(set(k for k, _ in spec.kwargs) - UDP_LOOPBACK_KWARGS)
        if unknown:
            raise BusOpenError(f"--bus-kwargs {unknown[0]}: not an option of udp_loopback "
                               f"(it takes {', '.join(sorted(UDP_LOOPBACK_KWARGS))})")
    if config.get("bitrate") is None and default_bitrate and interface not in NO_BITRATE:
        config["bitrate"] = default_bitrate
    if spin_s > 0 and interface != DEFAULT_INTERFACE:
        log.info("--spin-us applies to udp_loopback; %s waits for frames in its own driver", interface)
    try:
        if interface == DEFAULT_INTERFACE:
            # Direct construction: works without the entry point being installed (a source tree).
            config.pop("bitrate", None)
            return UdpLoopbackBus(channel=channel, receive_own_messages=receive_own_messages,
                                  spin_s=spin_s, **config)
        bus = can.Bus(interface=interface, channel=channel,
                      receive_own_messages=receive_own_messages, **config)
        bus.queues_arrivals = interface in SOCKET_QUEUED
        return bus
    except Exception as error:
        reason = str(error) or type(error).__name__
        raise BusOpenError(f"cannot open CAN interface {interface!r} channel {channel!r}: "
                           f"{reason}") from None
