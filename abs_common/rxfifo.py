"""A receive FIFO for interfaces that parse their frames at read time (slcan, serial).

A time-triggered node reads what has arrived at its release. Over SocketCAN or udp_loopback
the kernel holds the frames, stamped with their arrival, and a non-blocking read is cheap.
python-can's slcan instead parses the serial stream byte by byte when ``recv`` is called
(about 0.1-0.2 ms a frame here), so a drain at the release would cost most of a period and
stamp every frame with the drain's time. This thread plays the CAN controller's receive FIFO
and interrupt: it only moves frames from the interface into a queue, stamped with the wall clock
as they are parsed (an adapter's own timestamps may count from its power-up); checking and decoding stay with the node at its release. Its cost is the
GIL: while it parses a frame the node's release can wait for it (the switch interval is set
to 100 us so that this wait stays short).
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections import deque

import can

log = logging.getLogger(__name__)
SWITCH_INTERVAL_S = 1e-4


class RxFifo:
    def __init__(self, bus: can.BusABC, capacity: int = 4096) -> None:
        self.bus = bus
        self.frames: deque[can.Message] = deque(maxlen=capacity)   # oldest dropped when full
        self.errors = 0
        self._stop = threading.Event()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self._thread = threading.Thread(target=self._run, name="rx-fifo", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.05)
            except Exception as error:   # counted; the node sees no frame, never a crash
                self.errors += 1
                if self.errors in (1, 100):
                    log.warning("receive FIFO: receive failed: %s", error)
                self._stop.wait(0.01)
                continue
            if msg is not None:
                msg.timestamp = time.time()   # an adapter's own clock may not be the wall's
                self.frames.append(msg)

    def get(self) -> can.Message | None:
        """The oldest queued frame, or None: never waits."""
        try:
            return self.frames.popleft()
        except IndexError:
            return None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
