"""The receive gate: every check a frame passes before anything touches its data.

Per received frame, in order: ID whitelist (the DBC frames this node receives), exact DLC,
then the frame's protection:

* authenticated (SecOC, abs_common.secoc): the full freshness value (FV) rebuilt from the
  truncated one, above the last one accepted for this frame (else ``replayed``), and the MAC
  (else ``bad_mac``); then guarded decode and range check;
* E2E Profile 01: the CRC (else ``bad_crc``), guarded decode, range check, the 4-bit counter.

Then an optional plausibility check of the values (the ECU's: physics bounds the change of
a speed, ecu.plausibility): a genuine frame that fails it is an ERROR. Then the E2E state
machine decides whether the data may be used. Every rejected frame is
counted by reason. The gate never raises on a frame.

Noise and errors. A frame that fails its CRC or MAC, has the wrong length, or repeats or
replays an old one did not come from the sender's stream: it is noise, counted and dropped,
and it does not count against a genuine stream that keeps arriving on time (a flood must not
deny the data). Only when the frame is due and no good one came in the receiver's cycle does
the noise count as one ERROR for the state machine. An authentic frame whose value is out of
range (a faulty sender) is an ERROR at once.

Sequence (AUTOSAR E2E_PCheckStatusType): delta = steps since the last accepted frame (FV
difference over the frame's FV step, or the P01 counter difference mod 15); 1..max_delta_counter
OK (delta > 1: frames lost, counted); beyond that WRONGSEQUENCE, and the sequence follows the
new value (for an E2E frame only forward: an old counter behind is a replay).

State machine (AUTOSAR E2E_SM, a window of the last ``window`` statuses): NODATA -> INIT on
the first frame; INIT -> VALID with >= min_ok_init OK and <= max_err_init errors; VALID ->
INVALID when errors exceed max_err_valid or OKs fall below min_ok_valid; INVALID -> VALID only
with min_ok_invalid OK and max_err_invalid errors in the window: with the defaults, five
consecutive good frames. Deadline monitoring feeds NONEWDATA once a frame is
``timeout_cycles`` of the receiver's cycles late (3 of its DBC cycles). Data is used only
while the state is VALID and in time.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Final

import can

from .codec import COUNTER_MODULO, Codec, Decoded, FrameSpec
from .errors import FrameError
from .freshness import join
from .records import record
from .secoc import nearest
from .stats import FrameStats

OK: Final = "OK"
REPEATED: Final = "REPEATED"
WRONGSEQUENCE: Final = "WRONGSEQUENCE"
ERROR: Final = "ERROR"
NONEWDATA: Final = "NONEWDATA"
NODATA: Final = "NODATA"
INIT: Final = "INIT"
VALID: Final = "VALID"
INVALID: Final = "INVALID"
NOISE: Final = ("bad_dlc", "bad_crc", "bad_mac", "replayed", "repeated", "decode", "unsynchronised")


@record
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
    """Sequence, state machine and deadline of one received frame."""

    def __init__(self, timeout_cycles: int, config: GateConfig, period_cycles: int) -> None:
        self.config, self.timeout_cycles, self.period_cycles = config, timeout_cycles, period_cycles
        self.state = NODATA
        self.last_counter: int | None = None
        self.window: deque[str] = deque(maxlen=config.window)
        self.cycles_since_new = 0
        self.lost = 0
        self.noise = 0                # noise frames since the last tick

    def classify(self, delta: int | None) -> str:
        """Status of a frame ``delta`` steps after the last accepted one (None: the first)."""
        if delta is None or self.cycles_since_new > self.timeout_cycles:
            return OK         # first data, or after a timeout: a new sequence starts here
        if delta <= 0:
            return REPEATED
        if delta > self.config.max_delta_counter:
            return WRONGSEQUENCE
        self.lost += delta - 1
        return OK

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
        """One of the receiver's cycles has passed. Noise in a cycle where a good frame was
        due and none came is one ERROR."""
        if self.noise and self.cycles_since_new >= self.period_cycles:
            self.update(ERROR)
        self.noise = 0
        self.cycles_since_new += 1
        if self.cycles_since_new > self.timeout_cycles:
            self.update(NONEWDATA)

    @property
    def usable(self) -> bool:
        return self.state == VALID and self.cycles_since_new <= self.timeout_cycles


class RxFreshness:
    """The freshness a receiver has accepted in the current trip (abs_common.freshness): the
    last message counter per authenticated frame and the newest per sender, -1 for none yet.
    It outlives the gate (a new drive keeps it); a new trip starts every counter again.
    ``trip`` None: not synchronised, no authenticated frame is accepted."""

    def __init__(self, codec: Codec, node: str, trip: int | None = 0) -> None:
        self.names = [m.name for m in codec.db.messages
                      if m.name in codec.frames and node in m.receivers and codec.frames[m.name].auth
                      and not codec.frames[m.name].sync]
        self.sender_of = {n: codec.frames[n].sender for n in self.names}
        self.new_trip(trip)

    def new_trip(self, trip: int | None) -> None:
        self.trip = trip
        self.last = dict.fromkeys(self.names, -1)
        self.newest = dict.fromkeys(set(self.sender_of.values()), -1)

    def reference(self, name: str) -> int:
        """The newest message counter accepted from the frame's sender; -1 for none yet."""
        return self.newest[self.sender_of[name]]

    def accept(self, name: str, msg: int) -> None:
        self.last[name] = msg
        sender = self.sender_of[name]
        if msg > self.newest[sender]:
            self.newest[sender] = msg


def freshness_slots(codec: Codec | None = None, node: str = "") -> tuple[str, ...]:
    """A node's freshness-file slots: the trip counter (the master's own; a slave's newest
    accepted)."""
    return ("trip",)


class ReceiveGate:
    """All the checks for one node: which frames it takes, and their health as data."""

    def __init__(self, codec: Codec, node: str, cycle_s: float, stats: FrameStats,
                 config: GateConfig | None = None, freshness: RxFreshness | None = None,
                 plausible: Callable[[str, dict, int], bool] | None = None) -> None:
        self.codec, self.stats = codec, stats
        self.plausible = plausible      # (name, values, counter) -> bool, for genuine frames
        self.config = config or GateConfig()
        names = [m.name for m in codec.db.messages
                 if m.name in codec.frames and node in m.receivers and not codec.frames[m.name].sync]
        self.accepts = {codec.frames[n].frame_id: n for n in names}
        self.specs = {n: codec.frames[n] for n in names}
        self.freshness = freshness or RxFreshness(codec, node)
        self.resync_wanted = False       # see _noise: the node asks for a new trip and clears it
        self.last_checked: tuple[str, int] | None = None   # see receive
        self.monitors = {n: FrameMonitor(
            math.ceil(self.config.timeout_factor * codec.cycle_s(n) / cycle_s - 1e-9), self.config,
            max(1, round(codec.cycle_s(n) / cycle_s))) for n in names}
        # an FV counts the sender's fastest cycle; this frame's FV advances this much per frame
        fastest: dict[str, float] = {}
        for spec in codec.frames.values():
            fastest[spec.sender] = min(fastest.get(spec.sender, math.inf), spec.cycle_s)
        self.fv_step = {n: max(1, round(codec.cycle_s(n) / fastest[codec.frames[n].sender]))
                        for n in names}

    def receive(self, msg: can.Message) -> Decoded | None:
        """The decoded frame if it passed every check and its state machine is VALID; else
        None, with the reason counted. Never raises. ``last_checked`` is then (name, counter)
        if the frame was genuine (authentic or CRC-intact, in range, not a repeat) whether or
        not its data may be used; its counter is the full FV of an authenticated frame."""
        self.last_checked = None
        try:
            return self._receive(msg)
        except Exception:  # a bug must not stop a receive loop: count it, drop the frame
            self.stats.reject("internal")
            return None

    def _noise(self, monitor: FrameMonitor, reason: str, name: str | None = None) -> None:
        self.stats.reject(reason)
        monitor.noise += 1
        if name is not None and monitor.state != NODATA and not monitor.usable \
                and self.freshness.last[name] >= 0:
            # a stream this gate used in this trip, now lost, and its frames fail: its
            # counter may have moved further than the truncated value tells (or its sender
            # restarted within the trip). A new trip restarts it. (Noise on a stream this
            # gate has not started asks nothing.)
            self.resync_wanted = True

    def _receive(self, msg: can.Message) -> Decoded | None:
        name = None if msg.is_extended_id else self.accepts.get(msg.arbitration_id)
        if name is None:
            self.stats.reject("not_accepted")
            return None
        monitor = self.monitors[name]
        spec = self.specs[name]
        raw = msg.data
        if msg.is_error_frame or msg.is_remote_frame or msg.dlc != spec.dlc or len(raw) != spec.dlc:
            self._noise(monitor, "bad_dlc")
            return None
        data = bytes(raw)
        fv = None
        if spec.auth:
            fv = self._authenticate(name, spec, monitor, data)
            if fv is None:
                return None
        try:
            values, counter = self.codec.decode_data(spec, data)
        except FrameError as error:
            if error.reason == "out_of_range" and spec.auth:   # authentic: the sender is faulty
                self.stats.reject(error.reason)
                monitor.update(ERROR)
            else:
                self._noise(monitor, error.reason)
            return None
        if fv is None:
            status = self._sequence_e2e(monitor, counter)
            if status is None:
                return None
        else:
            last = self.freshness.last[name]
            delta = None if last < 0 else -(-(fv - last) // self.fv_step[name])
            lost_before = monitor.lost
            status = monitor.classify(delta)
            self.stats.lost += monitor.lost - lost_before
            self.freshness.accept(name, fv)
            counter = join(self.freshness.trip, fv)  # type: ignore[arg-type]  # authentic: a trip
        self.last_checked = (name, counter)
        if self.plausible is not None and not self.plausible(name, values, counter):
            self.stats.reject("implausible")           # genuine but impossible: the sender is faulty
            monitor.update(ERROR)
            return None
        if status == WRONGSEQUENCE:                    # frames lost: the sequence follows
            self.stats.reject("wrongsequence")
            monitor.update(WRONGSEQUENCE)
            return None
        if monitor.update(OK) != VALID:
            self.stats.reject("e2e_not_valid")
            return None
        self.stats.received += 1
        return Decoded(name, values, counter)

    def _authenticate(self, name: str, spec: FrameSpec, monitor: FrameMonitor, data: bytes) -> int | None:
        """The full FV of an authentic, fresh frame; else None (noise, counted). One FV is
        tried, the message counter nearest the sender's newest in this trip: one MAC per
        frame (no look-ahead: a forgery's odds stay the MAC's 2^-24)."""
        trip = self.freshness.trip
        if trip is None:
            self._noise(monitor, "unsynchronised")
            return None
        msg = nearest(self.codec.truncated_fv(spec, data), spec.fv_modulus, self.freshness.reference(name))
        if msg <= self.freshness.last[name]:
            if not monitor.usable and msg >= 0 and self.codec.authentic(spec, data, join(trip, msg)):
                # authentic in this trip but behind what we took: its sender restarted within
                # the trip (a node that lost its state). Never used; a new trip restarts both
                self.resync_wanted = True
            self._noise(monitor, "replayed", name)
            return None
        if self.codec.authentic(spec, data, join(trip, msg)):
            return msg
        self._noise(monitor, "bad_mac", name)
        return None

    def _sequence_e2e(self, monitor: FrameMonitor, counter: int) -> str | None:
        """The P01 counter's status; None for a repeat or a replay (noise)."""
        delta = None if monitor.last_counter is None else (counter - monitor.last_counter) % COUNTER_MODULO
        lost_before = monitor.lost
        status = monitor.classify(delta)
        self.stats.lost += monitor.lost - lost_before
        if status == REPEATED or (status == WRONGSEQUENCE and delta is not None and delta >= 8):   # behind: a replay
            self._noise(monitor, "repeated" if status == REPEATED else "replayed")
            return None
        monitor.last_counter = counter
        return status

    def tick(self) -> None:
        for monitor in self.monitors.values():
            monitor.tick()

    def usable(self, name: str) -> bool:
        return self.monitors[name].usable
