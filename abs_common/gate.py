"""The receive gate: every check a frame passes before anything touches its data.

Per received frame, in order: ID whitelist (the DBC frames this node receives), exact DLC,
AUTOSAR E2E Profile 01 CRC, counter classification, guarded decode, physical range check;
then the E2E state machine decides whether the data may be used. Deadline monitoring feeds
NONEWDATA into the state machine once a frame is ``timeout_cycles`` of the receiver's own
cycles late (derived from the DBC cycle time, 3 cycles by default). Every rejected frame is
counted by reason. The gate never raises on a frame.

Counter classification (AUTOSAR E2E_PCheckStatusType, P01's counter 0..14):
delta = (counter - last) mod 15: 0 REPEATED; 1..max_delta_counter OK (delta > 1: frames
lost, counted); beyond that WRONGSEQUENCE. A bad CRC or an out-of-range value is ERROR.

State machine (AUTOSAR E2E_SM, a window of the last ``window`` statuses):
NODATA -> INIT on the first frame; INIT -> VALID with >= min_ok_init OK and <= max_err_init
errors; VALID -> INVALID when errors exceed max_err_valid or OKs fall below min_ok_valid;
INVALID -> VALID only with min_ok_invalid OK and max_err_invalid errors in the window: with
the defaults, five consecutive good frames. Data is used only while the state is VALID.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import can

from .codec import COUNTER_MODULO, Codec, Decoded
from .errors import FrameError
from .stats import FrameStats

OK, REPEATED, WRONGSEQUENCE, ERROR, NONEWDATA = "OK", "REPEATED", "WRONGSEQUENCE", "ERROR", "NONEWDATA"
NODATA, INIT, VALID, INVALID = "NODATA", "INIT", "VALID", "INVALID"


@dataclass(frozen=True)
class GateConfig:
    max_delta_counter: int = 3       # up to 2 lost frames in a row still count as OK
    window: int = 5
    min_ok_init: int = 1
    max_err_init: int = 1
    min_ok_valid: int = 3
    max_err_valid: int = 1
    min_ok_invalid: int = 5
    max_err_invalid: int = 0
    timeout_factor: float = 3.0      # deadline: this many of the frame's DBC cycles


class FrameMonitor:
    """Counter, state machine and deadline of one received frame."""

    def __init__(self, name: str, timeout_cycles: int, config: GateConfig) -> None:
        self.name, self.config, self.timeout_cycles = name, config, timeout_cycles
        self.state = NODATA
        self.last_counter: int | None = None
        self.window: deque[str] = deque(maxlen=config.window)
        self.cycles_since_new = 0
        self.lost = 0

    def classify(self, counter: int) -> str:
        if self.last_counter is None or self.cycles_since_new > self.timeout_cycles:
            return OK         # first data, or after a timeout: a new sequence starts here
        delta = (counter - self.last_counter) % COUNTER_MODULO
        if delta == 0:
            return REPEATED
        if delta > self.config.max_delta_counter:
            return WRONGSEQUENCE
        self.lost += delta - 1
        return OK

    def jumped_forward(self, counter: int) -> bool:
        """A WRONGSEQUENCE ahead of the last counter (frames lost: follow it), not behind it
        (an old frame replayed or delayed: keep the sequence we have)."""
        return self.last_counter is None or (counter - self.last_counter) % COUNTER_MODULO < 8

    def update(self, status: str) -> str:
        c = self.config
        if status != NONEWDATA:
            self.cycles_since_new = 0
        if self.state == NODATA:
            if status in (NONEWDATA, ERROR):
                return self.state
            self.state = INIT
        self.window.append(status)
        oks = self.window.count(OK)
        errors = len(self.window) - oks
        if self.state == INIT:
            if errors <= c.max_err_init and oks >= c.min_ok_init:
                self.state = VALID
            elif errors > c.max_err_init:
                self.state = INVALID
        elif self.state == VALID:
            if errors > c.max_err_valid or oks < c.min_ok_valid and len(self.window) >= c.min_ok_valid:
                self.state = INVALID
        elif self.state == INVALID:
            if errors <= c.max_err_invalid and oks >= c.min_ok_invalid:
                self.state = VALID
        return self.state

    def tick(self) -> None:
        """One of the receiver's cycles has passed."""
        self.cycles_since_new += 1
        if self.cycles_since_new > self.timeout_cycles:
            self.update(NONEWDATA)

    @property
    def usable(self) -> bool:
        return self.state == VALID and self.cycles_since_new <= self.timeout_cycles


class ReceiveGate:
    """All the checks for one node: which frames it takes, and their health as data."""

    def __init__(self, codec: Codec, node: str, cycle_s: float, stats: FrameStats,
                 config: GateConfig | None = None) -> None:
        self.codec, self.stats = codec, stats
        self.config = config or GateConfig()
        names = [m.name for m in codec.db.messages if node in m.receivers]
        self.accepts = {codec.frames[n].frame_id: n for n in names}
        self.last_checked: tuple[str, int] | None = None
        self.monitors = {n: FrameMonitor(n, max(1, math.ceil(
            self.config.timeout_factor * codec.cycle_s(n) / cycle_s - 1e-9)), self.config)
            for n in names}

    def receive(self, msg: can.Message) -> Decoded | None:
        """The decoded frame if it passed every check and its state machine is VALID; else
        None, with the reason counted. Never raises. ``last_checked`` is then (name, counter)
        if the frame was at least intact (CRC and range), else None."""
        self.last_checked = None
        try:
            return self._receive(msg)
        except Exception:  # a bug must not stop a receive loop: count it, drop the frame
            self.stats.reject("internal")
            return None

    def _receive(self, msg: can.Message) -> Decoded | None:
        name = None if msg.is_extended_id else self.accepts.get(msg.arbitration_id)
        if name is None:
            self.stats.reject("not_accepted")
            return None
        monitor = self.monitors[name]
        try:
            decoded = self.codec.decode(msg)
        except FrameError as error:
            self.stats.reject(error.reason)
            if error.reason in ("bad_crc", "out_of_range", "decode"):
                monitor.update(ERROR)
            return None
        lost_before = monitor.lost
        status = monitor.classify(decoded.counter)
        self.stats.lost += monitor.lost - lost_before
        self.last_checked = (name, decoded.counter)   # passed CRC and range, used or not
        if status != OK:
            self.stats.reject(status.lower())
            monitor.update(status)
            if status == WRONGSEQUENCE and monitor.jumped_forward(decoded.counter):
                monitor.last_counter = decoded.counter   # resynchronise on the new sequence
            return None
        monitor.last_counter = decoded.counter
        if monitor.update(OK) != VALID:
            self.stats.reject("e2e_not_valid")
            return None
        self.stats.received += 1
        return decoded

    def tick(self) -> None:
        for monitor in self.monitors.values():
            monitor.tick()

    def usable(self, name: str) -> bool:
        return self.monitors[name].usable
