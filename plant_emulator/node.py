"""The plant node: physics and sensors behind the DBC. A pure tick, and two drivers around it.

* :func:`observe` and :func:`tick` are pure: what the sensors show at t, and the plant one Ts
  on with a command applied (base braking when the command is not usable). Tests and the
  in-process bench drive them directly.
* :class:`Lockstep` (default): at step k the plant sends VehicleSpeed, BrakeFeedback, every
  fifth step VehicleStatus, and last WheelSpeed, all with the freshness value FV_k (one per
  step, persisted: abs_common.secoc) and counter c_k = FV_k mod 15, then waits for the
  TorqueCommand whose SyncCounter is c_k. Other TorqueCommands are stale answers (counted ``late``, dropped). No
  answer within ``timeout_s`` counts as a ``timeout``: the actuators hold the last accepted
  request and the plant advances, so a lost or late frame never hangs or shifts the run.
* :class:`Realtime`: a tick every Ts on the wall clock (sleep-then-spin); each tick applies the
  latest command received before it, then sends the sensors, whatever the ECU does.

Past the TorqueCommand deadline (3 cycles, from the receive gate) the plant brakes on its own:
base braking, PlantMode BaseBraking. No frame at all from the ECU for ``silent_abort_s`` of
wall time means it is gone: the run ends with an error (the trace so far is kept).

Every frame the plant sends or hears is written to the bus log, stamped with simulation time
in lockstep. A failing sink (full disk) is counted and reported once; control goes on.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final, Protocol, TextIO, cast

import can
from mypy_extensions import mypyc_attr

from abs_common.codec import COUNTER_MODULO, Codec, new_message
from abs_common.contract import COMMAND_MODES, ECU_MODES, PLANT_MODES, mode_number
from abs_common.errors import NodeError
from abs_common.freshness import FvmStats, Master, join
from abs_common.gate import ReceiveGate, RxFreshness, freshness_slots
from abs_common.peers import PEER_SLICE_S, Peers
from abs_common.records import record
from abs_common.secoc import FreshnessStore
from abs_common.stats import FrameStats
from abs_common.timing import LOCKSTEP_TIMEOUT_S, Recorder, no_cyclic_gc, wait_until

from . import physics
from .config import PlantConfig
from .faults import FaultVector, active
from .sensors import Measurements, measure

log: Final = logging.getLogger(__name__)

TRACE_COLUMNS: Final = ("t_s", "V_mps", "omega_radps", "slip", "x_m", "T_m_nm", "T_h_nm",
                        "V_meas_mps", "omega_meas_radps", "T_mf_cmd_nm", "T_hf_cmd_nm", "cmd_ok",
                        "ecu_mode", "ecu_slip", "f_ah_hat_nm", "f_sv_hat_mps",
                        "fault_ah_nm", "fault_sv_mps", "plant_mode")
PLANT_NORMAL: Final = mode_number("Normal", PLANT_MODES)
PLANT_BASE_BRAKING: Final = mode_number("BaseBraking", PLANT_MODES)
STANDBY: Final = mode_number("Standby", COMMAND_MODES)    # the ECU hands the brake back
ECU_STANDBY: Final = mode_number("Standby", ECU_MODES)    # an EcuStatus between drives (a heartbeat)


@record
class Command:
    T_mf_nm: float = 0.0
    T_hf_nm: float = 0.0
    mode: int = mode_number("SMC", COMMAND_MODES)    # the ECU's CommandMode; Standby hands the brake back


# --- the pure tick ---------------------------------------------------------------------------
def observe(s: physics.PlantState, cfg: PlantConfig, t_s: float) -> tuple[FaultVector, Measurements]:
    """The faults active at t and what the sensors read (before the DBC's quantisation)."""
    f = active(cfg.faults, t_s)
    return f, measure(s, f, cfg.params)


def tick(s: physics.PlantState, cmd: Command, base_braking: bool, cfg: PlantConfig, t_s: float,
         Ts_s: float) -> tuple[physics.PlantState, Command]:
    """One Ts of the plant with ``cmd`` held (or the driver's base brake): (next state, applied)."""
    applied = Command(0.0, cfg.driver_demand_nm, STANDBY) if base_braking else cmd
    f = active(cfg.faults, t_s)
    p = cfg.params_at(t_s, s.x_m)
    nxt = physics.step(s, applied.T_mf_nm, applied.T_hf_nm, p, Ts_s,
                       f_am_nm=f.motor_actuator, f_ah_nm=f.hydraulic_actuator)
    return nxt, applied


# --- sinks -----------------------------------------------------------------------------------
class SinkErrors:
    """A failing log sink is counted and reported once; it never stops control."""

    def __init__(self) -> None:
        self.count = 0
        self.first: str | None = None       # what failed first, for result.json

    def failed(self, what: str, error: Exception) -> None:
        self.count += 1
        if self.count == 1:
            self.first = f"{what}: {getattr(error, 'strerror', None) or error}"
            log.warning("plant: %s failed, recording goes on without it: %s", what, error)


def _logger(path: Path) -> can.io.generic.MessageWriter:
    """python-can's writer for ``path``'s suffix; an .asc directly (can.Logger reads the
    installed packages' entry points on every call: 13 ms, a campaign run's worth of steps)."""
    if Path(path).suffix.lower() == ".asc":
        return can.ASCWriter(str(path))
    return can.Logger(str(path))


class BusLog:
    """Every frame to a log file, by default ASC (CANoe and cantools read it; any format
    python-can's Logger writes, by suffix: .blf, .log candump text, .csv ...); nothing is
    dropped. A frame is stamped ``epoch + t_s``: the wall time the run started plus simulation
    time, so the header dates are the run's and the times in the file are simulation time in
    lockstep (wall time in real time, where the two are the same clock)."""

    def __init__(self, path: Path | None, errors: SinkErrors, frames: list[tuple] | None = None) -> None:
        # ``frames``: kept there, in memory (Recording.frames), instead of written to ``path``
        self.writer = _logger(path) if path and frames is None else None
        self.errors = errors
        self.epoch = time.time()
        self.frames = frames

    def record(self, msg: can.Message, t_s: float, is_rx: bool) -> None:
        if self.frames is not None:
            self.frames.append((self.epoch + t_s, msg.arbitration_id, msg.is_extended_id, msg.dlc,
                                bytes(msg.data), is_rx, msg.is_error_frame, msg.is_remote_frame))
            return
        if self.writer is None:
            return
        copy = new_message(msg.arbitration_id, msg.data, msg.dlc, self.epoch + t_s, msg.is_extended_id,
                           is_rx, 0, msg.is_error_frame, msg.is_remote_frame)
        try:
            self.writer.on_message_received(copy)
        except Exception as error:          # a full disk must not stop the plant
            self.errors.failed("bus log", error)

    def close(self) -> None:
        if self.writer is not None:
            try:
                self.writer.stop()
            except Exception as error:
                self.errors.failed("bus log", error)
            self.writer = None


class _Text:
    """The file a writer writes to and closes when it stops, its text still readable after
    (getvalue). Not an io.StringIO subclass: a compiled class cannot extend one
    (abs_common.compiled)."""

    def __init__(self) -> None:
        self.closed = False
        self._parts: list[str] = []

    def write(self, text: str) -> int:
        self._parts.append(text)
        return len(text)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass

    def getvalue(self) -> str:
        return "".join(self._parts)


def bus_log_text(frames: list[tuple]) -> str:
    """Recorded frames (BusLog.frames) as the ASC log BusLog writes during a run (the
    header's date is now)."""
    text = _Text()
    writer = can.ASCWriter(cast(TextIO, text))     # what the writer uses of a file: write, flush, close
    for stamp, arbitration_id, extended, dlc, data, is_rx, error, remote in frames:
        writer.on_message_received(new_message(arbitration_id, data, dlc, stamp, extended, is_rx, 0,
                                               error, remote))
    writer.stop()
    return text.getvalue()


def _cells(row: tuple) -> list[str]:
    """A trace row as trace.csv's cells: every value exactly (repr)."""
    return [repr(v) for v in row]


def trace_text(rows: list[tuple]) -> str:
    """Trace rows as the trace.csv Trace writes during a run."""
    text = io.StringIO(newline="")
    writer = csv.writer(text)
    writer.writerow(TRACE_COLUMNS)
    writer.writerows(map(_cells, rows))
    return text.getvalue()


@mypyc_attr(serializable=True)   # compiled (abs_common.compiled): it crosses to workers by pickle
@dataclass
class Recording:
    """A run's trace rows and bus frames held in memory instead of written as they come (a
    campaign's in-process runs: most are never kept, and formatting every frame's line was a
    tenth of a run). ``trace_text`` and ``bus_log_text`` give the files, byte for byte as
    the node writes them (but the ASC header's date)."""
    rows: list[tuple] = field(default_factory=list)
    frames: list[tuple] = field(default_factory=list)


class Trace:
    """trace.csv, one row per step, written as the run goes and flushed on every exit path."""

    def __init__(self, path: Path | None, errors: SinkErrors, rows: list[tuple] | None = None) -> None:
        self.rows: list[tuple] = rows if rows is not None else []
        self.errors = errors
        self.file = open(path, "w", newline="") if path else None
        self.writer = csv.writer(self.file) if self.file else None
        self._write(TRACE_COLUMNS)

    def _write(self, row) -> None:
        if self.writer is None:
            return
        try:
            self.writer.writerow(row)
        except Exception as error:
            self.errors.failed("trace.csv", error)

    def add(self, row: tuple) -> None:
        self.rows.append(row)
        if self.writer is not None:
            self._write(_cells(row))

    def close(self) -> None:
        if self.file is not None:
            try:
                self.file.close()
            except Exception as error:
                self.errors.failed("trace.csv", error)
            self.file = None

    def columns(self) -> dict[str, list]:
        return {name: [r[i] for r in self.rows] for i, name in enumerate(TRACE_COLUMNS)}


# --- drivers ---------------------------------------------------------------------------------
class Driver(Protocol):
    """What runs a plant's cycles (:meth:`PlantNode.run`): :class:`Lockstep`,
    :class:`Realtime`, or the bench's simulated clock (abs_bench.virtual). One with an
    ``arrivals(node, k)`` method hands the commands that came during a cycle to the actuators
    as they arrived."""

    def start(self, node: "PlantNode") -> None: ...

    def exchange(self, node: "PlantNode", k: int, counter: int, send: Callable[[], None]) -> dict | None: ...

    def after(self, node: "PlantNode", k: int) -> None: ...


class Lockstep:
    """Step k uses the command answering step k's sensor frames. ``pump`` (in-process bench):
    called after the sensors are sent, so an ECU in the same thread can answer. ``peers``
    (abs_common.peers): the ECU's and the gateway's processes; the timeout counts only while
    they all sleep, so a descheduled or stopped ECU cannot make a cycle time out."""

    def __init__(self, timeout_s: float = LOCKSTEP_TIMEOUT_S, pump: Callable[[], None] | None = None,
                 peers: Peers | None = None) -> None:
        self.timeout_s, self.pump, self.peers = timeout_s, pump, peers

    def start(self, node: "PlantNode") -> None:
        pass

    def exchange(self, node: "PlantNode", k: int, counter: int, send: Callable[[], None]) -> dict | None:
        send()
        if self.pump is not None:
            self.pump()
        values = node.await_command(counter, self.timeout_s, self.peers)
        if values is None:
            node.stats.timeouts += 1
        return values

    def after(self, node: "PlantNode", k: int) -> None:
        pass


class Realtime:
    """A tick every Ts on the wall clock; with ``send_jitter_s`` each tick's frames leave up to
    that much late (uniform, seeded)."""

    def __init__(self, send_jitter_s: float = 0.0, seed: int = 0, spin_s: float = 0.001) -> None:
        self.send_jitter_s, self.spin_s = send_jitter_s, spin_s
        self.rng = random.Random(seed)

    def start(self, node: "PlantNode") -> None:
        self.wall0 = time.perf_counter()
        self.latest: dict | None = None
        self.new = False
        self.sent_at: list[float | None] = [None] * COUNTER_MODULO
        self.interval_start = self.wall0
        self.arrived: list[tuple[float, dict]] = []

    def arrivals(self, node: "PlantNode", k: int) -> list[tuple[float, dict]]:
        """The commands received since tick k - 1 began, with when (s after it): the actuators
        take each when it arrives (PlantNode._advance)."""
        out, self.arrived = self.arrived, []
        return out

    def _receive(self, node: "PlantNode", timeout_s: float) -> None:
        decoded = node.receive(timeout_s)
        if decoded is None:
            return
        now = time.perf_counter()
        self.latest, self.new = decoded.values, True
        self.arrived.append((now - self.interval_start, decoded.values))
        sent = self.sent_at[decoded.values["SyncCounter"]]
        if sent is not None:
            node.command_latency_s.add(now - sent)
            self.sent_at[decoded.values["SyncCounter"]] = None

    def exchange(self, node: "PlantNode", k: int, counter: int, send: Callable[[], None]) -> dict | None:
        values, self.new = (self.latest if self.new else None), False
        self.interval_start = self.wall0 + k * node.Ts
        if self.send_jitter_s > 0.0:
            wait_until(time.perf_counter() + self.rng.uniform(0.0, self.send_jitter_s), self.spin_s,
                       lambda timeout: self._receive(node, timeout))
        now = time.perf_counter()
        node.tick_late_s.add(now - (self.wall0 + k * node.Ts))
        self.sent_at[counter] = now
        send()
        return values

    def after(self, node: "PlantNode", k: int) -> None:
        wait_until(self.wall0 + (k + 1) * node.Ts, self.spin_s, lambda timeout: self._receive(node, timeout))


# --- the node --------------------------------------------------------------------------------
@mypyc_attr(allow_interpreted_subclasses=True)   # compiled (abs_common.compiled): subclassable
class PlantNode:
    def __init__(self, bus: can.BusABC, codec: Codec, cfg: PlantConfig,
                 out_dir: Path | None = None, startup_timeout_s: float = 30.0,
                 silent_abort_s: float = 10.0, log_path: Path | None = None,
                 store: FreshnessStore | None = None, flood_bound_s: float | None = 0.01,
                 recording: Recording | None = None) -> None:
        self.bus, self.codec, self.cfg = bus, codec, cfg
        self.Ts = codec.cycle_s("WheelSpeed")
        self.store = store or FreshnessStore(None, freshness_slots(codec, "PLANT"), "")
        # the freshness master: a new trip counter at every start, on file before its use
        self.fvm = Master(codec, self.store, time.monotonic())
        self.rx_freshness = RxFreshness(codec, "PLANT", self.fvm.trip)
        self.tx_msg = 0                          # this cycle's message counter in the trip
        self.status_every = max(1, round(codec.cycle_s("VehicleStatus") / self.Ts))
        self.out_dir = out_dir
        self.startup_timeout_s = startup_timeout_s
        self.silent_abort_s = silent_abort_s
        # a read of what is queued stops after this much wall time, so a flood cannot hold the
        # loop; None in one thread with the ECU (abs_bench.inprocess), where nothing arrives
        # while the plant reads and a descheduled process must not cut a read short (it made
        # an in-process lockstep run differ: the command left queued, the plant base-braked)
        self.flood_bound_s = flood_bound_s
        self._last_heard = time.monotonic()
        self.stats = FrameStats()
        self.gate = ReceiveGate(codec, "PLANT", self.Ts, self.stats, freshness=self.rx_freshness)
        # no fresh valid command applied for this many cycles: the driver's brake (the
        # TorqueCommand deadline of the receive gate: 3 of its DBC cycles)
        self.command_deadline = self.gate.monitors["TorqueCommand"].timeout_cycles
        self.command_age = 0                 # cycles the applied command is behind the sensors
        self.ecu_status: dict = {}
        self._commanded = False         # a TorqueCommand of this drive heard
        self.sink_errors = SinkErrors()
        # ``recording``: the trace and the bus log kept there, in memory, instead of out_dir's files
        self.buslog = BusLog(log_path or (out_dir / "bus.asc" if out_dir else None), self.sink_errors,
                             recording.frames if recording is not None else None)
        self.trace = Trace(out_dir / "trace.csv" if out_dir and recording is None else None,
                           self.sink_errors, recording.rows if recording is not None else None)
        self._t_s = 0.0
        self._heard: list[tuple[can.Message, float]] = []   # received, not yet in the bus log
        self._row: tuple | None = None                      # a trace row not yet written
        self.command_latency_s = Recorder(1 << 16)   # real time: WheelSpeed sent -> its command
        self.tick_late_s = Recorder(1 << 16)         # real time: sensor frames sent after their tick
        self.state = physics.PlantState.rolling(cfg.initial_speed_mps, cfg.params)
        self.wall_time_s = 0.0

    # --- bus helpers -----------------------------------------------------------
    def _send(self, name: str, values: dict, counter: int) -> can.Message:
        msg = self.codec.encode(name, values, counter, timestamp=self._t_s)
        try:
            self.bus.send(msg)
            self.stats.sent += 1
        except can.CanError as error:
            self.stats.send_errors += 1
            if self.stats.send_errors == 1:
                log.warning("plant: send %s failed: %s", name, error)
        return msg

    def receive(self, timeout_s: float):
        """One decoded TorqueCommand, or None on timeout (0: only what is queued); EcuStatus
        frames are taken on the way; bad frames are counted and skipped."""
        deadline = time.monotonic() + timeout_s
        bound = self.flood_bound_s
        hard_deadline = deadline + bound if bound is not None else math.inf   # under a flood
        while True:
            remaining = max(0.0, deadline - time.monotonic())
            try:
                msg = self.bus.recv(timeout=remaining)
            except can.CanError as error:
                self.stats.reject("recv_error")
                log.warning("plant: receive failed: %s", error)
                if remaining <= 0.0:
                    return None
                continue
            if msg is None:
                return None
            self._heard.append((msg, self._t_s))
            if self.fvm.is_request(msg):          # freshness management
                if self.fvm.on_request(msg):
                    self._last_heard = time.monotonic()
            else:
                decoded = self.gate.receive(msg)  # every check; never raises
                if self.gate.resync_wanted:       # a lost stream whose frames now fail
                    self.gate.resync_wanted = False
                    self.fvm.resynchronise()
                if decoded is not None:
                    self._last_heard = time.monotonic()
                    if decoded.name != "EcuStatus":
                        self._commanded = True
                        return decoded
                    self.ecu_status = decoded.values
                    if not self._commanded and decoded.values.get("EcuMode") == ECU_STANDBY:
                        # a heartbeat the waiting ECU sent before it heard the drive's first
                        # frames: how many land here depends on the two processes' timing,
                        # and the ECU counts them apart from the drive's too (bus.asc has them)
                        self.stats.received -= 1
            if bound is not None and time.monotonic() > hard_deadline:   # a flood must not hold the loop
                return None

    def _flush_row(self) -> None:
        """The trace row of the step before, if not yet written."""
        if self._row is not None:
            self.trace.add(self._row)
            self._row = None

    def _flush_heard(self) -> None:
        for msg, t_s in self._heard:
            self.buslog.record(msg, t_s, is_rx=True)
        self._heard.clear()

    def wait_for_ecu(self, should_stop, pump: Callable[[], None] | None = None) -> None:
        deadline = time.monotonic() + self.startup_timeout_s
        while not should_stop():
            if time.monotonic() > deadline:
                heard = self.refusals()
                raise NodeError(f"no ECU heard on {self.bus.channel_info} within "
                                f"{self.startup_timeout_s:g} s" + (heard or " (is abs-ecu running "
                                "on the same interface and channel?)"))
            for msg in self.freshness_cycle(time.monotonic()):
                self.buslog.record(msg, self._t_s, is_rx=False)
            if pump is not None:
                pump()
            self.receive(0.0 if pump is not None else 0.05)
            if self.ecu_status:
                # from here ``received`` counts the drive's frames: how many of the ECU's
                # heartbeats came in while waiting depends on how fast this process answered
                # (bus.asc has them all)
                self.stats.received = 0
                return

    def refusals(self) -> str:
        """What was heard from the ECU's frames and why it was refused, for an error line
        ('' if nothing was refused)."""
        reasons = {**self.stats.rejected_by_reason}
        reasons.pop("not_accepted", None)
        for reason, n in self.fvm.stats.rejected.items():
            reasons[f"FreshnessRequest {reason}"] = n
        if not reasons:
            return ""
        listed = ", ".join(f"{reason} {n}" for reason, n in sorted(reasons.items(), key=lambda kv: -kv[1]))
        hint = ""
        if any("bad_mac" in r for r in reasons):
            hint = " (a MAC that never verifies: the ECU holds another key)"
        elif "unsynchronised" in reasons or "replayed" in reasons:
            hint = " (frames of another trip: the ECU has not synchronised its freshness)"
        return f"; its frames were heard and refused: {listed}{hint}"

    def _advance(self, state: physics.PlantState, cmd: Command, base: bool, t: float,
                 arrived) -> physics.PlantState:
        """One cycle on from ``state`` at ``t``: ``cmd`` (or base braking) from its start, and
        each command that arrived during it from when it arrived (``arrived``: (s after the
        cycle's start, values)), as real actuators take a command when it comes, not at the
        emulator's next tick. Lockstep has none: its command is there at the tick."""
        cfg, Ts = self.cfg, self.Ts
        if base or not arrived:
            return tick(state, cmd, base, cfg, t, Ts)[0]
        start, current = 0.0, cmd
        for offset, values in arrived:
            new = Command(values["MotorTorqueRequest"], values["HydraulicTorqueRequest"],
                          int(values["CommandMode"]))
            if new.mode == STANDBY:          # a hand-back takes effect at the tick (base braking)
                continue
            offset = min(max(offset, start), Ts)
            if offset > start:
                state = tick(state, current, False, cfg, t + start, offset - start)[0]
                start = offset
            current = new
        if Ts > start:
            state = tick(state, current, False, cfg, t + start, Ts - start)[0]
        return state

    def await_command(self, sync: int, timeout_s: float, peers: Peers | None = None) -> dict | None:
        """The command answering this cycle's sensors (SyncCounter ``sync``). If none comes
        within ``timeout_s``, the newest late one that answers one of the last
        ``command_deadline`` cycles (what a real plant applies: the latest valid command it
        has), counted ``late``; else None. ``peers`` (abs_common.peers): the timeout counts
        only time in which none of them works (waits checked every ``PEER_SLICE_S``), and all
        of it after ``silent_abort_s`` of waiting (a peer that never sleeps again: stopped for
        good, or in a loop), so the run still ends with the ECU silent."""
        left = timeout_s
        began = time.monotonic()
        late: dict | None = None
        late_age = COUNTER_MODULO
        while True:
            t0 = time.monotonic()
            decoded = self.receive(max(0.0, left if peers is None else min(left, PEER_SLICE_S)))
            now = time.monotonic()
            # a slice that ended on a frame counts (the peers need not be looked at: an answer
            # in time costs no /proc read); one that ended empty counts if they all sleep
            if decoded is not None or peers is None or now - began > self.silent_abort_s \
                    or not peers.busy():
                left -= now - t0
            if decoded is None:
                if left > 0.0:
                    continue
                if late is not None:                      # applied, and counted late
                    self.stats.late += 1
                    self.command_age = late_age
                return late
            age = (sync - decoded.values["SyncCounter"]) % COUNTER_MODULO
            if age == 0:
                self.command_age = 0
                self.stats.late += late is not None      # a late one it supersedes
                return decoded.values
            self.stats.late += 1                          # late: kept only if the newest
            if age <= self.command_deadline and age <= late_age:
                self.stats.late -= 1
                self.stats.late += late is not None
                late, late_age = decoded.values, age

    def freshness_cycle(self, now_s: float) -> list[can.Message]:
        """The freshness master's turn, first in a cycle: sync frames to send, and on a new
        trip every counter restarts."""
        changed, syncs = self.fvm.poll(now_s)
        if changed:
            self.rx_freshness.new_trip(self.fvm.trip)
            self.tx_msg = 0
        for msg in syncs:
            try:
                self.bus.send(msg)
            except can.CanError as error:
                self.stats.send_errors += 1
                log.warning("plant: send FreshnessSync failed: %s", error)
        return syncs

    def send_sensors(self, m: Measurements, plant_mode: int, k: int,
                     command_applied: bool) -> tuple[can.Message, ...]:
        """Step k's sensor frames, all with this cycle's FV. ``command_applied``: the cycle
        before ran on a new command of the ECU (BrakeFeedback CommandApplied)."""
        fv = join(self.fvm.trip, self.tx_msg)
        sent = [self._send("VehicleSpeed", {"VehicleSpeed": m.V_mps}, fv),
                self._send("BrakeFeedback", {"HydraulicTorque": m.T_h_nm, "MotorTorque": m.T_m_nm,
                                             "CommandApplied": int(command_applied)}, fv)]
        if k % self.status_every == 0:
            sent.append(self._send("VehicleStatus", {"StateOfCharge": m.soc, "PlantMode": plant_mode,
                                                     "DriverBrakeDemand": self.cfg.driver_demand_nm}, fv))
        sent.append(self._send("WheelSpeed", {"WheelOmega": m.omega_radps}, fv))
        return tuple(sent)

    # --- the run ---------------------------------------------------------------
    def run(self, driver: Driver, should_stop=lambda: False) -> dict:
        """Wait for the ECU, run the stop, return the trace columns. On any exit the trace and
        the bus log are flushed and closed, and ``self.trace.rows`` holds every step done."""
        cfg, Ts = self.cfg, self.Ts
        try:
            self.wait_for_ecu(should_stop, getattr(driver, "pump", None))
            self._last_heard = time.monotonic()
            self.stats = FrameStats()          # count the run itself, not the handshake
            self._commanded = False
            self.fvm.stats = FvmStats(new_trips=0)
            self.gate = ReceiveGate(self.codec, "PLANT", Ts, self.stats, freshness=self.rx_freshness)
            with no_cyclic_gc():
                self._loop(driver, should_stop, cfg, Ts)
        finally:
            self._flush_row()
            self._flush_heard()
            self.trace.close()
            self.buslog.close()
        return self.trace.columns()

    def _loop(self, driver, should_stop, cfg: PlantConfig, Ts: float) -> None:
        plant_mode = PLANT_NORMAL
        cmd = Command()
        since_applied = self.command_deadline + 1    # no command applied yet
        # the last cycle, integrated at this tick
        pending: tuple[physics.PlantState, Command, bool, float] | None = None
        cmd_ok = 0                                   # this cycle awaited a command and got it
        arrivals = getattr(driver, "arrivals", None)
        n_steps = int(round(cfg.duration_s / Ts))
        self._flush_heard()                   # the handshake's frames, at the old epoch
        self.buslog.epoch = time.time()       # t = 0: the run starts now
        driver.start(self)
        self.fvm.rebase(0.0)                  # the run's clock: simulation time
        wall0 = time.perf_counter()
        try:
            for k in range(n_steps + 1):
                applied = False                  # the cycle before ran on a new command
                if pending is not None:
                    # the cycle before, now that the commands that arrived during it are known
                    arrived = arrivals(self, k) if arrivals else ()
                    self.state = self._advance(*pending, arrived)
                    # a new command: one that arrived during the cycle (real time), or the one
                    # awaited at its tick (lockstep); never on the base brake
                    applied = not pending[2] and (any(v["CommandMode"] != STANDBY for _, v in arrived)
                                                  if arrivals else cmd_ok == 1)
                    pending = None
                state = self.state
                self._t_s = t = k * Ts
                f, m = observe(state, cfg, t)
                lam = physics.slip(state.V_mps, state.omega_radps, cfg.params)
                done = state.V_mps <= cfg.end_speed_mps or k == n_steps or should_stop()
                cmd_ok = 0
                if not done:
                    syncs = self.freshness_cycle(t)
                    counter = self.tx_msg % COUNTER_MODULO
                    mode_now = plant_mode

                    def send() -> None:
                        sent = (*syncs, *self.send_sensors(m, mode_now, k, applied))
                        self._flush_heard()  # book-keeping while the ECU computes
                        for msg in sent:
                            self.buslog.record(msg, t, is_rx=False)
                        self._flush_row()

                    values = driver.exchange(self, k, counter, send)
                    if values is None:
                        since_applied += 1
                        if time.monotonic() - self._last_heard > self.silent_abort_s:
                            raise NodeError(f"ECU silent: no frame from it for "
                                            f"{self.silent_abort_s:g} s at t = {t:.3f} s"
                                            f"{self.refusals()}")
                    else:
                        cmd_ok, since_applied = 1, 0
                        cmd = Command(values["MotorTorqueRequest"], values["HydraulicTorqueRequest"],
                                      int(values["CommandMode"]))
                    self.gate.tick()
                    # actuator side: no fresh valid command applied within its deadline
                    # (whatever the gate thinks of the frames: a command answering old sensor
                    # frames, or none at all), or the ECU handing back (Standby): base braking
                    # without modulation, never a held command that lets the car coast
                    usable = (self.gate.usable("TorqueCommand") and since_applied <= self.command_deadline
                              and cmd.mode != STANDBY)
                    plant_mode = PLANT_NORMAL if usable else PLANT_BASE_BRAKING
                base = plant_mode == PLANT_BASE_BRAKING
                acting = Command(0.0, cfg.driver_demand_nm, STANDBY) if base else cmd
                st = self.ecu_status
                self._flush_row()
                self._row = (t, state.V_mps, state.omega_radps, lam, state.x_m, state.T_m_nm,
                             state.T_h_nm, m.V_mps, m.omega_radps, acting.T_mf_nm, acting.T_hf_nm,
                             cmd_ok, st.get("EcuMode", 0), st.get("SlipEstimate", 0.0),
                             st.get("HydraulicFaultEstimate", 0.0),
                             st.get("SpeedSensorFaultEstimate", 0.0), f.hydraulic_actuator,
                             f.vehicle_speed_sensor, plant_mode)
                if done:
                    break
                self.tx_msg += 1
                # the row is written once the next cycle's frames have left: off the lockstep path
                pending = (state, cmd, base, t)
                driver.after(self, k)
        finally:
            self.wall_time_s = time.perf_counter() - wall0
