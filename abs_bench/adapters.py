"""CAN adapter emulators: the hardware path without the hardware, for CI and the bench.

* :class:`SlcanAdapter`: a Lawicel SLCAN adapter (CANable, USBtin, CANUSB and their kin) on
  a pseudo-terminal. A program opens the pty's path with python-can's ``slcan`` interface as it
  would ``/dev/ttyACM0``; the adapter answers the Lawicel commands (``S0``..``S8`` bitrate,
  ``O``/``L`` open, ``C`` close, ``V`` version, ``N`` serial number, ``F`` status, ``Z``
  timestamps; ``t``/``T``/``r``/``R`` transmit) and, while open, passes every frame of the
  bus behind it up as ``tIIILDD..``.
* :class:`SocketcandAdapter`: a socketcand daemon on 127.0.0.1 (TCP, the protocol of
  linux-can's socketcand in rawmode: ``< hi >``, ``< open CH >``, ``< rawmode >``, then
  ``< send ID LEN DATA.. >`` up and ``< frame ID SECS.USECS DATA >`` down).

Each bridges to a python-can bus (``udp_loopback`` by default). ``abs-sim adapter slcan|socketcand
--channel GROUP:PORT`` runs one until SIGINT/SIGTERM and prints, on its first line, what to
open: ``slcan /dev/pts/7`` or ``socketcand 127.0.0.1:41234 can0``.
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import sys
import termios
import time
import tty

import can

from abs_common.busopen import add_bus_arguments, open_bus, spec_from_args
from abs_common.cli import EXIT_OK, StopFlag, number, tool_main

SLCAN_BITRATES = {"S0": 10_000, "S1": 20_000, "S2": 50_000, "S3": 100_000, "S4": 125_000,
                  "S5": 250_000, "S6": 500_000, "S7": 800_000, "S8": 1_000_000}


def bus_fileno(bus: can.BusABC) -> tuple[int | None, float]:
    """The bus's file descriptor to wait on, and how long to wait; a bus without one (python-can's
    virtual) is polled every millisecond."""
    try:
        return bus.fileno(), 0.05
    except (NotImplementedError, AttributeError):
        return None, 0.001


def slcan_frame(msg: can.Message) -> bytes:
    """A received frame as an SLCAN adapter sends it up."""
    if msg.is_remote_frame:
        head = f"R{msg.arbitration_id:08X}" if msg.is_extended_id else f"r{msg.arbitration_id:03X}"
        return f"{head}{msg.dlc:d}\r".encode()
    head = f"T{msg.arbitration_id:08X}" if msg.is_extended_id else f"t{msg.arbitration_id:03X}"
    return f"{head}{msg.dlc:d}{bytes(msg.data).hex().upper()}\r".encode()


def parse_slcan_transmit(line: str) -> can.Message | None:
    """``tIIILDD..`` (``T`` extended, ``r``/``R`` remote) as a frame, or None if malformed."""
    try:
        extended = line[0] in "TR"
        width = 8 if extended else 3
        arbitration_id = int(line[1:1 + width], 16)
        dlc = int(line[1 + width])
        remote = line[0] in "rR"
        data = b"" if remote else bytes.fromhex(line[2 + width:2 + width + 2 * dlc])
        length = 2 + width + (0 if remote else 2 * dlc)
        if dlc > 8 or len(line) != length or arbitration_id >= (1 << (29 if extended else 11)):
            return None
        return can.Message(arbitration_id=arbitration_id, is_extended_id=extended,
                           is_remote_frame=remote, dlc=dlc, data=data)
    except (ValueError, IndexError):
        return None


class SlcanAdapter:
    """An SLCAN adapter on a pty, bridged to ``bus``."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.master, slave = os.openpty()
        tty.setraw(slave, termios.TCSANOW)
        self.path = os.ttyname(slave)
        self._slave = slave                  # kept open: the pty lives while the adapter does
        self.is_open = False
        self.bitrate: int | None = None
        self.counts = {"up": 0, "down": 0, "bad": 0}
        self._line = bytearray()

    def _answer(self, text: bytes) -> None:
        os.write(self.master, text)

    def _command(self, line: str) -> None:
        if not line:
            return
        kind = line[0]
        if kind in "tTrR":
            if not self.is_open:
                self._answer(b"\a")
                return
            msg = parse_slcan_transmit(line)
            if msg is None:
                self.counts["bad"] += 1
                self._answer(b"\a")
                return
            try:
                self.bus.send(msg)
                self.counts["down"] += 1
                self._answer(b"z\r" if kind in "tr" else b"Z\r")
            except can.CanError:
                self._answer(b"\a")
        elif kind == "S" and line[:2] in SLCAN_BITRATES and not self.is_open:
            self.bitrate = SLCAN_BITRATES[line[:2]]
            self._answer(b"\r")
        elif kind in "OL":
            self.is_open = True
            self._answer(b"\r")
        elif kind == "C":
            self.is_open = False
            self._answer(b"\r")
        elif kind == "V":
            self._answer(b"V1013\r")
        elif kind == "N":
            self._answer(b"NABS1\r")
        elif kind == "F":
            self._answer(b"F00\r")
        elif kind in "Zsm":
            self._answer(b"\r")
        else:
            self.counts["bad"] += 1
            self._answer(b"\a")

    def _from_host(self) -> None:
        try:
            chunk = os.read(self.master, 4096)
        except OSError:                      # the host closed the tty
            return
        for byte in chunk:
            if byte == 0x0D:
                self._command(self._line.decode(errors="replace"))
                self._line.clear()
            elif len(self._line) < 64:
                self._line.append(byte)

    def _from_bus(self) -> None:
        while (msg := self.bus.recv(0.0)) is not None:
            if self.is_open and not msg.is_error_frame:
                self._answer(slcan_frame(msg))
                self.counts["up"] += 1

    def run(self, should_stop) -> None:
        bus_fd, wait_s = bus_fileno(self.bus)
        while not should_stop():
            ready, _, _ = select.select([self.master] + ([bus_fd] if bus_fd is not None else []), [], [], wait_s)
            if self.master in ready:
                self._from_host()
            if bus_fd is None or bus_fd in ready:
                self._from_bus()

    def close(self) -> None:
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


class SocketcandAdapter:
    """A socketcand daemon (rawmode) on 127.0.0.1, one client at a time, bridged to ``bus``."""

    def __init__(self, bus: can.BusABC, port: int = 0, channel: str = "can0") -> None:
        self.bus, self.channel = bus, channel
        self.server = socket.create_server(("127.0.0.1", port))
        self.port = self.server.getsockname()[1]
        self.client: socket.socket | None = None
        self.raw = False
        self.counts = {"up": 0, "down": 0, "bad": 0}
        self._buffer = b""

    def _send(self, text: str) -> None:
        if self.client is not None:
            self.client.sendall(text.encode("ascii"))

    def _accept(self) -> None:
        client, _ = self.server.accept()
        if self.client is not None:
            client.close()                   # one client at a time, as socketcand per bus
            return
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.client, self.raw, self._buffer = client, False, b""
        self._send("< hi >")

    def _drop(self) -> None:
        if self.client is not None:
            self.client.close()
        self.client, self.raw = None, False

    def _command(self, text: str) -> None:
        words = text.split()
        if not words:
            return
        if words[0] == "open" and len(words) == 2:
            self._send("< ok >" if words[1] == self.channel else "< error could not open bus >")
        elif words[0] == "rawmode":
            self.raw = True
            self._send("< ok >")
        elif words[0] == "send" and self.raw and len(words) >= 3:
            try:
                arbitration_id, length = int(words[1], 16), int(words[2])
                data = bytes(int(b, 16) for b in words[3:3 + length])
                if len(data) != length or length > 8:
                    raise ValueError
                self.bus.send(can.Message(arbitration_id=arbitration_id, data=data,
                                          is_extended_id=len(words[1]) > 3))
                self.counts["down"] += 1
            except (ValueError, can.CanError):
                self.counts["bad"] += 1
        else:
            self.counts["bad"] += 1

    def _from_client(self) -> None:
        try:
            chunk = self.client.recv(65536)
        except OSError:
            chunk = b""
        if not chunk:
            self._drop()
            return
        self._buffer += chunk
        while b">" in self._buffer:
            head, _, self._buffer = self._buffer.partition(b">")
            start = head.rfind(b"<")
            if start >= 0:
                self._command(head[start + 1:].decode("ascii", errors="replace"))
        if len(self._buffer) > 4096:
            self._buffer = b""

    def _from_bus(self) -> None:
        while (msg := self.bus.recv(0.0)) is not None:
            if not self.raw or msg.is_error_frame or msg.is_remote_frame:
                continue
            ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
            now = time.time()
            try:
                self._send(f"< frame {ident} {int(now)}.{int(now % 1 * 1e6):06d} {bytes(msg.data).hex().upper()} >")
                self.counts["up"] += 1
            except OSError:
                self._drop()

    def run(self, should_stop) -> None:
        bus_fd, wait_s = bus_fileno(self.bus)
        while not should_stop():
            watch = [self.server] + ([bus_fd] if bus_fd is not None else []) \
                + ([self.client] if self.client is not None else [])
            ready, _, _ = select.select(watch, [], [], wait_s)
            if self.server in ready:
                self._accept()
            if self.client is not None and self.client in ready:
                self._from_client()
            if bus_fd is None or bus_fd in ready:
                self._from_bus()

    def close(self) -> None:
        self._drop()
        self.server.close()


DESCRIPTION = ("Emulate a CAN adapter bridged to a bus: an SLCAN adapter on a pty, or a "
               "socketcand daemon on 127.0.0.1. Prints what to open, runs until SIGINT/SIGTERM.")


def add_adapter_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("kind", choices=("slcan", "socketcand"))
    parser.add_argument("--port", type=number(0, 65535, integer=True), default=0,
                        help="socketcand: TCP port on 127.0.0.1 (default: a free one)")
    parser.add_argument("--can-channel", default="can0", help="socketcand: the bus name it offers")
    add_bus_arguments(parser)


def adapter_main(ns: argparse.Namespace) -> int:
    stop = StopFlag()
    spec = spec_from_args(ns)
    bus = open_bus(spec)
    adapter = SlcanAdapter(bus) if ns.kind == "slcan" else SocketcandAdapter(bus, ns.port, ns.can_channel)
    where = adapter.path if ns.kind == "slcan" else f"127.0.0.1:{adapter.port} {ns.can_channel}"
    print(f"{ns.kind} {where}", flush=True)
    print(f"abs-sim adapter: {ns.kind} on {where}, bridged to {spec.describe(bus)}; Ctrl-C stops",
          file=sys.stderr, flush=True)
    try:
        adapter.run(stop)
    finally:
        adapter.close()
        bus.shutdown()
    print(f"abs-sim adapter: {adapter.counts['up']} frames up, {adapter.counts['down']} down, "
          f"{adapter.counts['bad']} bad commands", file=sys.stderr, flush=True)
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    return tool_main("abs-sim adapter", DESCRIPTION, add_adapter_arguments, adapter_main, argv)


if __name__ == "__main__":
    sys.exit(main())
