"""Freshness management, the AUTOSAR way: a trip counter from one master, message counters per sender.

The freshness value (FV) of every authenticated frame is ``trip << 32 | message counter``
(AUTOSAR SecOC's freshness value manager with a trip counter):

* the **trip counter** belongs to the bus and its key. One node, the freshness **master** (the
  plant: the vehicle side, where a gateway would hold it on a car), increments it at its every
  start and at every resynchronisation, writes it to its state file *before* using it, and
  announces it in an authenticated ``FreshnessSync`` frame: at start, on every new trip and
  every ``GenMsgCycleTime`` of that frame;
* the **message counter** counts the sender's cycles since the trip began; frames carry it
  truncated (``Counter``, ``FreshnessHigh``), the receiver rebuilds it as the one value with
  that residue nearest the newest it accepted from the sender in this trip, and checks exactly
  that one FV: one MAC per frame, so a forgery succeeds with the MAC's 2^-24 and no more.

A receiver accepts a newer trip and rejects any older one, so runs that share a key share one
freshness history: a frame recorded in an earlier trip never verifies again.

Nodes other than the master (**slaves**: the ECU) keep no message counter on file. At start a
slave is unsynchronised: it sends nothing authenticated and asks for a trip with a
``FreshnessRequest`` carrying a fresh random nonce; the master answers with the current trip
in a sync whose MAC is bound to that nonce (``Reply`` = 1), which no recording can provide. A
slave that restarted within a trip starts its counters at 0 again: its receivers take those
as replays, its stream is lost and failing to them, and that starts a new trip (below).
So a slave that lost its file recovers within a few cycles, and a slave that kept it is just
as safe. A slave keeps the newest trip it has accepted (its state file): if the master's
answer is not newer (the master lost its own file), the slave reports that trip
(``Reason`` 2) and the master jumps past it. A start request or a report can only be
answered or move the trip forward, so a replayed one costs nothing; a lost-stream request is
bound to its trip (rate-limited to one new trip per ``GenMsgCycleTime`` of ``FreshnessRequest``).

A stream a receiver has lost and whose frames now fail (its message counter moved further
than the truncated value can tell) is recovered the same way: the master starts a new trip
(its own receive side asks directly, a slave sends ``Reason`` 1), every message counter
restarts at 0 and the nearest value is right again.

Residual risks (docs/security.md): a forged frame verifies with probability 2^-24 per try; a
stateless slave that meets a master that is stateless too (both files lost under one key)
cannot tell an old trip from a new one: rotate the key then. The trip counter has 32 bits: at
one resynchronisation per 50 ms, more than six years of continuous attack.

Pure bookkeeping: time (``now_s``) is passed in, the nonce comes from a generator passed in.
"""

from __future__ import annotations

import math
import secrets
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final

import can

from .codec import MSG_MASK, Codec
from .errors import FrameError
from .secoc import FreshnessStore

TRIP_SHIFT: Final = 32
REASON_START: Final = 0
REASON_LOST: Final = 1
REASON_BEHIND: Final = 2
SYNC: Final = "FreshnessSync"
REQUEST: Final = "FreshnessRequest"


def join(trip: int, msg: int) -> int:
    """The full FV of message counter ``msg`` in trip ``trip``."""
    return (trip << TRIP_SHIFT) | (msg & MSG_MASK)


def trip_of(fv: int) -> int:
    return fv >> TRIP_SHIFT


def msg_of(fv: int) -> int:
    return fv & MSG_MASK


@dataclass
class FvmStats:
    syncs_sent: int = 0
    syncs_accepted: int = 0
    syncs_received: int = 0      # slave: every FreshnessSync frame heard
    requests: int = 0            # sent (slave) or accepted (master)
    reports: int = 0
    new_trips: int = 0
    rejected: dict = field(default_factory=dict)

    def reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def as_dict(self) -> dict:
        return {"syncs_sent": self.syncs_sent, "syncs_accepted": self.syncs_accepted,
                "syncs_received": self.syncs_received,
                "requests": self.requests, "reports": self.reports, "new_trips": self.new_trips,
                "rejected": dict(self.rejected)}


def _decode(codec: Codec, msg: can.Message, name: str) -> dict | None:
    spec = codec.frames[name]
    if msg.is_error_frame or msg.is_remote_frame or msg.dlc != spec.dlc or len(msg.data) != spec.dlc:
        return None
    try:
        values, _ = codec.decode_data(spec, bytes(msg.data))
    except FrameError:
        return None
    return values


def synchronise(node, trip: int, now_s: float) -> None:
    """Take a node (its ``fvm`` a :class:`Slave`, its ``handle`` the receive path) through the
    handshake with a master at ``trip``: its FreshnessRequest, the master's answer bound to its
    nonce, as :class:`Master` gives it. For a bench that holds the key and plays the master
    (a replay of recorded frames into a fresh node, a test)."""
    node.fvm.poll(now_s)                       # the request, with a fresh nonce
    node.handle(node.codec.encode(SYNC, {"Reply": 1, "TripCounter": trip, "MasterStart": 0},
                                  join(trip, node.fvm.nonce)), now_s)


class Master:
    """The freshness master's trip counter (the plant). ``poll`` once per cycle gives the sync
    frames to send first in that cycle and whether the trip changed."""

    def __init__(self, codec: Codec, store: FreshnessStore, now_s: float = 0.0) -> None:
        self.codec, self.store = codec, store
        self.sync_id = codec.frames[SYNC].frame_id
        self.request_id = codec.frames[REQUEST].frame_id
        self.sync_period_s = codec.cycle_s(SYNC)
        self.min_interval_s = codec.cycle_s(REQUEST)
        self.stateless = store.created                     # no history: it may reuse a trip
        self.trip = store.get("trip") + 1                  # a new trip at every start ...
        store.set("trip", self.trip)                       # ... on file before its first use
        self.starting = True                               # MasterStart in its syncs
        self.stats = FvmStats(new_trips=1)
        self._reply: int | None = None                     # the nonce to answer
        self._floor = 0                                    # a slave knows this trip
        self._pending = False
        self.rebase(now_s)

    def rebase(self, now_s: float) -> None:
        """A new time base (the run's clock starts): sync at once, resync allowed at once."""
        self._last_sync = -math.inf
        self._last_new = now_s - self.min_interval_s

    def is_request(self, msg: can.Message) -> bool:
        return msg.arbitration_id == self.request_id and not msg.is_extended_id

    def on_request(self, msg: can.Message) -> bool:
        """An authenticated FreshnessRequest. Reason 0 (a node starting): answered with the
        current trip, bound to its nonce; no new trip: a restarted node's counters from 0
        are replays to its receivers, whose stream is then lost and failing, and that asks
        for one (so a replayed start request costs nothing). Reason 1 (a stream lost and
        failing), its MAC bound to the current trip (a recording of an earlier trip's does
        not verify): a new trip. Reason 2 (a node knows a newer trip): the trip jumps past
        it. False if the frame was not authentic (counted)."""
        values = _decode(self.codec, msg, REQUEST)
        if values is None:
            self.stats.reject("bad_dlc")
            return False
        nonce, reason = int(values["Nonce"]), int(values["Reason"])
        fv = join(self.trip, 0) if reason == REASON_LOST else 0
        if not self.codec.authentic(self.codec.frames[REQUEST], bytes(msg.data), fv):
            self.stats.reject("bad_mac")
            return False
        if reason == REASON_BEHIND:
            self.stats.reports += 1
            # the master is behind a trip a slave knows, or (having started without history)
            # reuses the one a slave is in
            if nonce > self.trip or (nonce == self.trip and self.stateless):
                self._floor, self._pending = max(self._floor, nonce), True
            return True
        self.stats.requests += 1
        self._reply = nonce
        self._pending = self._pending or reason == REASON_LOST
        return True

    def resynchronise(self) -> None:
        """Our own receive side lost a stream whose frames now fail: a new trip."""
        self._pending = True

    def poll(self, now_s: float) -> tuple[bool, list[can.Message]]:
        """(the trip changed, sync frames to send before this cycle's other frames)."""
        out: list[can.Message] = []
        changed = False
        if self._pending and now_s - self._last_new >= self.min_interval_s - 1e-9:
            self.trip = max(self.trip + 1, self._floor + 1)
            self.store.set("trip", self.trip)
            self.stateless = self.starting = False
            self.stats.new_trips += 1
            self._pending, self._last_new, changed = False, now_s, True
            if self._reply is not None:
                out.append(self._sync(self._reply))
                self._reply = None
            self._last_sync = -math.inf
        elif self._reply is not None:                        # answered in this trip
            out.append(self._sync(self._reply))
            self._reply = None
            self.starting = False         # a node is synchronised with this master's life
        if now_s - self._last_sync >= self.sync_period_s - 1e-9:
            out.append(self._sync(None))
            self._last_sync = now_s
        self.stats.syncs_sent += len(out)
        return changed, out

    def _sync(self, nonce: int | None) -> can.Message:
        return self.codec.encode(SYNC, {"Reply": int(nonce is not None), "TripCounter": self.trip,
                                        "MasterStart": int(self.starting)},
                                 join(self.trip, nonce or 0))


class Slave:
    """A node that takes its trip from the master (the ECU). ``trip`` None: not synchronised,
    send nothing authenticated. ``poll`` gives the requests to send; ``on_sync`` True when a
    new trip was adopted (every message counter restarts)."""

    def __init__(self, codec: Codec, store: FreshnessStore,
                 nonce: Callable[[], int] = lambda: secrets.randbits(32)) -> None:
        self.codec, self.store, self._new_nonce = codec, store, nonce
        self.sync_id = codec.frames[SYNC].frame_id
        self.min_interval_s = codec.cycle_s(REQUEST)
        # the newest trip accepted under this key (-1: no history, any answer is newer)
        self.known = -1 if store.created else store.get("trip")
        self.trip: int | None = None
        self.nonce: int | None = None
        self.stats = FvmStats()
        self._want: int | None = REASON_START      # a request to send
        self._last_request = -math.inf

    def is_sync(self, msg: can.Message) -> bool:
        return msg.arbitration_id == self.sync_id and not msg.is_extended_id

    def resynchronise(self) -> None:
        """A stream we receive is lost and its frames fail: ask for a new trip."""
        if self.trip is not None and self._want is None:
            self._want = REASON_LOST

    def poll(self, now_s: float) -> list[can.Message]:
        if self.trip is None and self._want is None:
            self._want = REASON_START                   # unanswered: ask again
        if self._want is None or now_s - self._last_request < self.min_interval_s - 1e-9:
            return []
        reason, self._want, self._last_request = self._want, None, now_s
        fv = 0
        if reason == REASON_BEHIND:
            value = max(self.known, 0)
            self.stats.reports += 1
        else:
            value = self.nonce = self._new_nonce() & MSG_MASK
            self.stats.requests += 1
            if reason == REASON_LOST and self.trip is not None:   # bound to the trip: a
                fv = join(self.trip, 0)                             # later one cannot replay it
        return [self.codec.encode(REQUEST, {"Reason": reason, "Nonce": value}, fv)]

    def on_sync(self, msg: can.Message) -> bool:
        self.stats.syncs_received += 1
        values = _decode(self.codec, msg, SYNC)
        if values is None:
            self.stats.reject("bad_dlc")
            return False
        trip, reply, nonce = int(values["TripCounter"]), int(values["Reply"]), self.nonce
        if reply and nonce is None:
            self.stats.reject("unsolicited")
            return False
        fv = join(trip, nonce if reply and nonce is not None else 0)
        if not self.codec.authentic(self.codec.frames[SYNC], bytes(msg.data), fv):
            self.stats.reject("bad_mac")
            return False
        if self.trip is None:
            if not reply:                   # unsynchronised: only the answer to our nonce
                self.stats.reject("unsynchronised")
                return False
            # a fresh answer (bound to our nonce) with a trip before the newest we know: the
            # master is behind. The newest itself is fine: the current trip, where frames of
            # ours from before a restart make our new ones replays, and a new trip follows
            if trip < self.known:
                self.stats.reject("master_behind")
                self._want = REASON_BEHIND
                return False
        elif trip <= self.trip:
            if trip < self.trip or values.get("MasterStart"):
                # a replay, or a master that lost its state (a starting master in our very
                # trip reuses it): report the newest trip we know; a master that is not
                # behind ignores it
                self.stats.reject("old_trip" if trip < self.trip else "master_restarted")
                if self._want is None:
                    self._want = REASON_BEHIND
            return False
        self.trip, self.nonce, self._want = trip, None, None   # a new trip answers every request
        self.known = max(self.known, trip)
        self.store.set("trip", self.known)
        self.store.created = False
        self.stats.syncs_accepted += 1
        self.stats.new_trips += 1
        return True


class Observer:
    """A node that only listens (the live view, a logger with the key): follows the trip of
    every authentic unsolicited FreshnessSync, newer or older (it holds no history to guard)."""

    def __init__(self, codec: Codec) -> None:
        self.codec, self.spec = codec, codec.frames[SYNC]
        self.trip: int | None = None

    def is_sync(self, msg: can.Message) -> bool:
        return msg.arbitration_id == self.spec.frame_id and not msg.is_extended_id

    def on_sync(self, msg: can.Message) -> bool:
        """True when the trip changed; False for a reply, a repeat or a frame that fails."""
        values = _decode(self.codec, msg, SYNC)
        if values is None or values["Reply"]:
            return False
        trip = int(values["TripCounter"])
        if trip == self.trip or not self.codec.authentic(self.spec, bytes(msg.data), join(trip, 0)):
            return False
        self.trip = trip
        return True
