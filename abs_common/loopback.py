"""``udp_loopback``: python-can's udp_multicast wire format, pinned to 127.0.0.1.

Stock ``udp_multicast`` sends on the default (LAN) interface and joins its group on every
interface, so two runs on one network hear each other. This bus

* joins the IPv4 group only on the loopback interface (``IP_ADD_MEMBERSHIP`` on 127.0.0.1),
* sends only through it (``IP_MULTICAST_IF`` 127.0.0.1) with TTL 0, so no datagram can be
  routed off the host even by a misconfigured machine,
* binds the group address, so a socket hears only its own group,
* like a CAN controller, does not hand a node its own frames unless asked
  (``receive_own_messages=True``): frames from this bus's send socket are recognised by its
  source port and skipped;
* stamps each frame with its arrival time in the kernel (``SO_TIMESTAMPING``, software
  receive stamps, wall-clock seconds, as SocketCAN does), not with the time the node got
  round to reading it: a time-triggered ECU that drains the socket at its release measures
  true data age;
* with ``spin_s > 0``, ``recv`` busy-polls that long before it sleeps in ``select``: a node
  on a core of its own takes a frame that is due within microseconds without paying the
  scheduler's wake-up latency (the lockstep nodes use it; docs/running.md).

The datagrams are python-can's msgpack encoding (``can.interfaces.udp_multicast.utils``), so
the payload format is the stock one. The channel is ``"GROUP"`` or ``"GROUP:PORT"`` with GROUP
in 239.0.0.0/8 (administratively scoped). It is registered through the ``can.interface``
entry point, so ``python -m can.viewer -i udp_loopback -c 239.74.163.3:43114`` attaches to a
live run.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import select
import socket
import struct
import time
from typing import Any

import can
from can import BusABC, CanProtocol, Message
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"
DEFAULT_GROUP = "239.74.163.3"
DEFAULT_PORT = 43114
_RCVBUF_BYTES = 4 * 1024 * 1024
# Linux <asm-generic/socket.h>, <linux/net_tstamp.h>; the socket module does not export
# them. SO_TIMESTAMPNS stamps a multicast datagram looped back locally at read time, not at
# arrival; SO_TIMESTAMPING's software receive stamp is the arrival. Its ancillary data is
# three struct timespec, the first the software stamp.
SO_TIMESTAMPING = SCM_TIMESTAMPING = 37
SOF_TIMESTAMPING_RX_SOFTWARE, SOF_TIMESTAMPING_SOFTWARE = 1 << 3, 1 << 4
_TIMESPEC = struct.Struct("@qq")
_ANCILLARY_BYTES = socket.CMSG_SPACE(3 * _TIMESPEC.size)


def parse_channel(channel: str | None, port: int | None = None) -> tuple[str, int]:
    """``"239.1.2.3:4000"`` -> ("239.1.2.3", 4000); raises CanInitializationError if not ours."""
    text = DEFAULT_GROUP if channel in (None, "") else str(channel)
    group, sep, port_text = text.partition(":")
    if sep:
        try:
            port = int(port_text)
        except ValueError:
            raise can.CanInitializationError(f"udp_loopback: bad port in channel {text!r}") from None
    port = DEFAULT_PORT if port is None else int(port)
    try:
        address = ipaddress.IPv4Address(group)
    except ValueError:
        raise can.CanInitializationError(
            f"udp_loopback: channel {text!r} is not an IPv4 multicast group like 239.74.163.3[:PORT]"
        ) from None
    if address not in ipaddress.IPv4Network("239.0.0.0/8"):
        raise can.CanInitializationError(
            f"udp_loopback: group {group} is outside 239.0.0.0/8 (administratively scoped multicast)"
        )
    if not 1024 <= port <= 65535:
        raise can.CanInitializationError(f"udp_loopback: port {port} is outside 1024..65535")
    return group, port


def fresh_channel() -> str:
    """A random group and port for one run, so parallel runs never hear each other."""
    raw = os.urandom(5)
    group = f"239.{192 + raw[0] % 4}.{raw[1]}.{1 + raw[2] % 254}"
    port = 20000 + int.from_bytes(raw[3:5], "big") % 40000
    return f"{group}:{port}"


class UdpLoopbackBus(BusABC):
    """python-can bus on IPv4 multicast that never leaves the loopback interface."""

    def __init__(
        self,
        channel: str | None = None,
        port: int | None = None,
        receive_own_messages: bool = False,
        fd: bool = False,
        spin_s: float = 0.0,
        **kwargs: Any,
    ) -> None:
        self.group, self.port = parse_channel(channel, port)
        self.spin_s = float(spin_s)
        self.kernel_stamps = False     # arrival stamped by the kernel
        self.receive_own_messages = bool(receive_own_messages)
        self.malformed_datagrams = 0
        self._rx = self._tx = None
        try:
            self._rx = self._open_rx()
            self._tx = self._open_tx()
        except OSError as error:
            self._close_sockets()
            raise can.CanInitializationError(
                f"udp_loopback: cannot join {self.group}:{self.port} on {LOOPBACK}: {error}"
            ) from error
        self._own_address = self._tx.getsockname()
        self._destination = (self.group, self.port)
        self.channel_info = f"udp_loopback {self.group}:{self.port}"
        super().__init__(channel=f"{self.group}:{self.port}", **kwargs)
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20

    def _open_rx(self) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
            self.kernel_stamps = _try_setsockopt(
                sock, socket.SOL_SOCKET, SO_TIMESTAMPING, SOF_TIMESTAMPING_RX_SOFTWARE | SOF_TIMESTAMPING_SOFTWARE)
            sock.bind((self.group, self.port))
            sock.setblocking(False)
            membership = socket.inet_aton(self.group) + socket.inet_aton(LOOPBACK)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
        except OSError:
            sock.close()
            raise
        return sock

    def _open_tx(self) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(LOOPBACK))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            sock.bind((LOOPBACK, 0))
        except OSError:
            sock.close()
            raise
        return sock

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        spin_until = time.perf_counter() + min(self.spin_s, timeout if timeout is not None else self.spin_s)
        while True:
            try:  # a datagram already queued needs no select()
                data, ancillary, _, sender = self._rx.recvmsg(4096, _ANCILLARY_BYTES)
            except BlockingIOError:
                if time.perf_counter() < spin_until:
                    continue  # busy-poll: a frame due within spin_s is taken without a wake-up
                remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
                try:
                    ready, _, _ = select.select([self._rx], [], [], remaining)
                except (OSError, ValueError) as error:
                    raise can.CanOperationError(f"udp_loopback: wait failed: {error}") from error
                if not ready:
                    return None, False
                continue
            except OSError as error:
                raise can.CanOperationError(f"udp_loopback: receive failed: {error}") from error
            if sender == self._own_address and not self.receive_own_messages:
                continue
            stamp = _arrival(ancillary)
            try:
                msg = unpack_message(data, replace={"timestamp": stamp}, check=True)
            except Exception:  # a datagram that is not a CAN frame: count it, drop it
                self.malformed_datagrams += 1
                log.debug("udp_loopback: dropped a malformed datagram from %s", sender)
                continue
            if msg.is_fd and self._can_protocol is not CanProtocol.CAN_FD:
                continue
            msg.channel = self.channel_info
            return msg, False

    def send(self, msg: Message, timeout: float | None = None) -> None:
        if msg.is_fd and self._can_protocol is not CanProtocol.CAN_FD:
            raise can.CanOperationError("udp_loopback: CAN FD frame on a classic CAN bus")
        try:
            self._tx.sendto(pack_message(msg), self._destination)
        except OSError as error:
            raise can.CanOperationError(f"udp_loopback: send failed: {error}") from error

    @property
    def queues_arrivals(self) -> bool:
        """Frames wait in the kernel, stamped with their arrival (abs_common.busopen)."""
        return self.kernel_stamps

    def fileno(self) -> int:
        return self._rx.fileno()

    def _close_sockets(self) -> None:
        for sock in (self._rx, self._tx):
            if sock is not None:
                try:
                    sock.close()
                except OSError:
                    pass

    def shutdown(self) -> None:
        super().shutdown()
        self._close_sockets()

    @staticmethod
    def _detect_available_configs() -> list[dict[str, Any]]:
        return [{"interface": "udp_loopback", "channel": f"{DEFAULT_GROUP}:{DEFAULT_PORT}"}]


def _try_setsockopt(sock: socket.socket, level: int, option: int, value: int) -> bool:
    try:
        sock.setsockopt(level, option, value)
        return True
    except OSError:
        return False


def _arrival(ancillary: list) -> float:
    """The kernel's arrival stamp of a datagram, else now (a kernel without SO_TIMESTAMPING)."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SCM_TIMESTAMPING and len(data) >= _TIMESPEC.size:
            seconds, nanoseconds = _TIMESPEC.unpack_from(data)
            return seconds + nanoseconds * 1e-9
    return time.time()
