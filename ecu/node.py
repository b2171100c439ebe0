"""The ECU node: bus I/O around the pure control step.

Two schedules, one control step:

* ``frame`` (default; what lockstep needs): a step per WheelSpeed frame (the plant sends
  VehicleSpeed and BrakeFeedback first in each cycle), with the latest value of every other
  frame. Against a real plant this runs at the sensor's rate.
* ``clock`` (``--schedule clock``, used by ``abs-sim run --realtime``): a time-triggered task
  at Ts on the ECU's own clock (ecu.schedule.ClockSchedule), taking only what has arrived.

The node is the life cycle and the I/O: drives, outages and resumes, the receive gate and
freshness management, logs and counters. What goes between frames and the control step is
pure and lives in ecu.frames; the control step itself in ecu.core.

Each step sends one TorqueCommand whose SyncCounter echoes the latest WheelSpeed counter, and
every EcuStatus cycle (from the DBC) one EcuStatus.

A new drive begins when WheelSpeed frames resume after ``reset_gap_s`` of silence: the
control state restarts, so consecutive runs against one ECU process are identical.
Before the first drive and between drives it announces itself with EcuStatus frames every
``announce_period_s`` (counted as ``heartbeats``, apart from the drive's ``sent``).
"""

from __future__ import annotations

import hashlib
import logging
import random
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any, Final

import can
from mypy_extensions import mypyc_attr

from abs_common import diagnostics
from abs_common.codec import Codec, new_message
from abs_common.contract import kind_number
from abs_common.freshness import Slave, join, msg_of, trip_of
from abs_common.gate import GateConfig, ReceiveGate, RxFreshness, freshness_slots
from abs_common.secoc import FreshnessStore
from abs_common.stats import FrameStats

from . import core, degrade, diag, dtc, frames, observers, plausibility
from .frames import SENSOR_FRAMES, SPEED_SIGNALS
from .params import EcuParams
from .schedule import ClockSchedule

log: Final = logging.getLogger(__name__)

MAX_BATCH: Final = 4096        # frames taken in one turn of the frame schedule's receive loop


def _version() -> str:
    try:
        from importlib.metadata import version
        return version("abs-sim")
    except Exception:              # not installed (a source tree on sys.path)
        return "unknown"


SOFTWARE_VERSION: Final = _version()
_DBC_HASHES: Final[dict[str, str]] = {}


def _dbc_hash(codec: Codec) -> str:
    key = str(codec.path)
    if key not in _DBC_HASHES:
        _DBC_HASHES[key] = hashlib.sha256(codec.path.read_bytes()).hexdigest()[:16]
    return _DBC_HASHES[key]



@mypyc_attr(allow_interpreted_subclasses=True)   # compiled (abs_common.compiled): subclassable
class EcuNode:
    def __init__(self, bus: can.BusABC, codec: Codec, params: EcuParams,
                 gate_config: GateConfig | None = None,
                 degrade_params: degrade.DegradeParams | None = None,
                 store: FreshnessStore | None = None, diag_key: bytes | None = None) -> None:
        self.bus, self.codec, self.params = bus, codec, params
        self.stats = FrameStats()
        self.gate_config = gate_config or GateConfig()
        self.store = store or FreshnessStore(None, freshness_slots(codec, "ABS_ECU"), "")
        self.fvm = Slave(codec, self.store)      # the trip counter, from the plant (the master)
        self.rx_freshness = RxFreshness(codec, "ABS_ECU", None)   # no trip until synchronised
        self._tx_msg = 0                         # the next message counter in this trip
        self.plausibility = plausibility.params_from(
            params.model, codec.signal_range("BrakeFeedback", "HydraulicTorque")[1]
            + codec.signal_range("BrakeFeedback", "MotorTorque")[1],
            codec.resolution("WheelSpeed", "WheelOmega"), codec.resolution("VehicleSpeed", "VehicleSpeed"))
        self._samples: dict[str, plausibility.Sample | None] = dict.fromkeys(SPEED_SIGNALS)
        self.gate = self._new_gate()
        self.degrade_params = degrade_params or degrade.DegradeParams()
        self.degrade_state = degrade.DegradeState()
        self._stuck = {"WheelSpeed": degrade.StuckState(), "VehicleSpeed": degrade.StuckState()}
        tune = params.node                 # the life cycle's tuning (ecu.params.NodeParams)
        self.reset_gap_s, self.standstill_mps = tune.reset_gap_s, tune.standstill_mps
        self.resync_gap_s, self.announce_period_s = tune.resync_gap_s, tune.announce_period_s
        self._last_step_wall: float | None = None
        self._resync = False
        self._ws_pending = False           # a wheel speed in the batch being handled
        self._instant = frames.Instant()   # the last step's instant, in plant cycles (ws msg counter)
        self.release_age_s = 0.0           # clock schedule: this release's age of the newest sample
        self._command_age_s = 0.0          # ... and the last step's (when its request acted)
        self.schedule: ClockSchedule | None = None   # the clock schedule, once started
        self._latest_fv: dict[str, int | None] = {}   # the FV of each frame's newest accepted sample
        self._feedback_fv: int | None = None   # this drive's newest accepted BrakeFeedback FV
        self._actuators_unknown = False        # since the last step's torques (frames.feedback_unknown)
        self.same_cycle_releases = 0      # clock schedule: releases with no plant cycle to step for
        self.resumes = 0                   # outages mid-stop the ECU came back from
        self._step_counter: int | None = None
        self._ws_accepted = 0              # WheelSpeed frames accepted, and used by a step
        self._ws_used = -1
        self.resyncs = 0
        self.status_every = max(1, round(codec.cycle_s("EcuStatus") / codec.cycle_s("TorqueCommand")))
        self.gains = observers.design(params.Ts_s, params.model, params.T_b_max_nm)
        self._kind = kind_number(params.kind)
        self.sensor_ids = {codec.frames[n].frame_id for n in SENSOR_FRAMES}
        self._last_sensor_wall = -1e9
        self.latest: dict[str, dict] = {}
        self.state: core.EcuState | None = None
        self.last_out: core.EcuOutputs | None = None
        self.drives = 0
        self.heartbeats = 0     # status frames sent between drives (not in stats.sent)
        self._last_ws_counter: int | None = None
        self.last_ws_wall = -1e9
        self._last_announce = -1e9
        self.bus_log: can.Listener | None = None   # a can.Listener that sees every frame, if logging
        self.step_log: Any = None        # an ecu.steplog.StepLog: every step's inputs, if kept
        self._ws_steps = 0               # plant cycles since the drive began (its log clock)
        self._drive_epoch: float | None = None   # the wall time the drive began
        self.log_errors = 0
        self.last_ws_stamp = -1e18      # arrival stamp (msg.timestamp) of the newest WheelSpeed
        self.ws_current = True          # the newest wheel speed is young enough to use
        self.clock: Any = time           # perf_counter, time, monotonic: the wall clock, or a
                                         # simulated one (abs_bench.virtual)
        self.status_printer: Callable[[str], None] | None = None   # called with a readable line about once a second
        self._last_status_line = time.monotonic()
        # diagnostics: DTCs from the monitors each step (ecu.dtc), UDS for a tester (ecu.diag)
        self.catalogue = diagnostics.load()
        self.monitors = dtc.compile_monitors(self.catalogue, params.Ts_s)
        self.dtc_memory = dtc.new_memory(self.monitors)
        self._implausible: dict[str, bool] = {}   # frames failing plausibility since the last step
        self._auth_failures = 0
        self.resets = 0
        self.diag: diag.DiagLink | None = None
        self._diag_ids: frozenset[int] = frozenset()    # the tester's requests' IDs (DiagLink.accepts)
        if all(n in codec.diagnostic for n in (self.catalogue.uds.physical_request,
                                               self.catalogue.uds.functional_request,
                                               self.catalogue.uds.response)):
            services = diag.Services(self, self.catalogue, diag_key or diagnostics.diag_key(),
                                     random.SystemRandom())
            self.diag = diag.DiagLink(services, codec.diagnostic, self._send_raw)
            self.diag.on_reset = self.soft_reset
            self._diag_ids = frozenset(self.diag.rx_ids)

    # --- receive -------------------------------------------------------------------
    def handle(self, msg: can.Message, now: float, trigger: bool = True) -> None:
        """Process one received frame. Never raises: a bad frame is counted and dropped.
        ``trigger``: a WheelSpeed frame runs a control step (the frame schedule)."""
        if msg.arbitration_id in self._diag_ids and self.diag is not None and self.diag.accepts(msg):
            # a tester's: served when idle
            self._log_frame(msg)
            self.stats.diagnostic += 1
            self.diag.on_frame(msg)
            return
        if self.fvm.is_sync(msg):            # freshness management (abs_common.freshness)
            self._log_frame(msg)
            if self.fvm.on_sync(msg):            # counted in fvm.stats (--stats "freshness")
                self.rx_freshness.new_trip(self.fvm.trip)
                self._tx_msg = 0
            self.service(now)
            return
        if now - self._last_sensor_wall > self.reset_gap_s and msg.arbitration_id in self.sensor_ids:
            if self._standstill():
                self._new_drive()            # sensor frames after a silence: a new drive
            else:
                self._resume()               # an outage mid-stop: keep what the ECU learnt
            self._last_sensor_wall = now
        decoded = self.gate.receive(msg)     # every check; never raises
        if self.gate.resync_wanted:          # a lost stream whose frames now fail
            self.gate.resync_wanted = False
            self.fvm.resynchronise()
        checked = self.gate.last_checked
        self._log_frame(msg, fv=checked[1] if checked is not None else None)
        if decoded is None:
            # an intact WheelSpeed frame the state machine will not let us use (repeated,
            # out of sequence, not yet recovered) still marks the plant's cycle: step without it
            if checked is not None and checked[0] == "WheelSpeed" and self.state is not None:
                self.last_ws_wall, self.last_ws_stamp = now, msg.timestamp
                self._set_ws_counter(checked[1])
                if trigger:
                    self.safe_step()
                else:
                    self._ws_pending = True
            return
        self.latest[decoded.name] = decoded.values
        self._latest_fv[decoded.name] = decoded.counter
        if decoded.name == "BrakeFeedback":
            self._actuators_unknown |= frames.feedback_unknown(
                self._feedback_fv, decoded.counter, decoded.values, self.gate.fv_step["BrakeFeedback"])
            self._feedback_fv = decoded.counter
        self._last_sensor_wall = now
        if decoded.name in self._stuck:
            signal = "WheelOmega" if decoded.name == "WheelSpeed" else "VehicleSpeed"
            speed = self.last_out.V_hat_mps if self.last_out else 0.0
            stuck = self._stuck[decoded.name] = degrade.stuck_step(
                self._stuck[decoded.name], decoded.values[signal], speed, self.degrade_params)
            if stuck.stuck:
                self.stats.reject("stuck")
        if decoded.name == "WheelSpeed":
            self._ws_accepted += 1
            self.last_ws_wall, self.last_ws_stamp = now, msg.timestamp
            self._set_ws_counter(decoded.counter)
            if trigger:
                self.safe_step()
            else:
                self._ws_pending = True

    def _set_ws_counter(self, fv: int) -> None:
        """The newest WheelSpeed FV; the drive's plant cycles advance by its message counter
        (one across a new trip, where the counter restarts)."""
        last = self._last_ws_counter
        if last is not None:
            self._ws_steps += msg_of(fv) - msg_of(last) if trip_of(fv) == trip_of(last) else 1
        self._last_ws_counter = fv

    def log_time(self, fv: int | None = None) -> float:
        """The ECU's clock for its --log: on the frame schedule (lockstep) the wall time the
        drive began plus its simulation time (the plant's cycles: a received frame's FV, else
        the latest WheelSpeed's), as the plant stamps its log; on the clock schedule, wall
        time."""
        ref = self._last_ws_counter
        if self.clock_schedule or self._drive_epoch is None or ref is None:
            return time.time()
        steps = self._ws_steps
        if fv is not None and trip_of(fv) == trip_of(ref):
            steps += msg_of(fv) - msg_of(ref)
        return self._drive_epoch + steps * self.params.Ts_s

    def _log_frame(self, msg: can.Message, is_rx: bool = True, fv: int | None = None) -> None:
        """A failing log sink (a full disk) is counted and reported once; control goes on."""
        if self.bus_log is None:
            return
        try:
            self.bus_log.on_message_received(new_message(
                msg.arbitration_id, msg.data, msg.dlc, self.log_time(fv), msg.is_extended_id, is_rx,
                0,            # CAN 1 in the file (the interface's channel is a multicast group
                              # or a device name, not a log channel)
                msg.is_error_frame, msg.is_remote_frame))
        except Exception as error:
            self.log_errors += 1
            if self.log_errors == 1:
                log.warning("ECU: --log failed, control goes on without it: %s", error)

    def _standstill(self) -> bool:
        """Only a car the ECU last saw (nearly) stopped may start a new drive: an outage of
        any length mid-stop must not wipe the fault estimates (docs/design.md, "State that survives")."""
        return self.state is None or self.last_out is None or self.last_out.V_hat_mps <= self.standstill_mps

    def _resume(self) -> None:
        """Frames back after an outage while the car moved: fresh receive sequences, and the
        next step re-synchronises the speed and torque states on the measurements, keeping
        the fault, force and mass estimates."""
        self.resumes += 1
        self.gate = self._new_gate()
        self._stuck = {n: degrade.StuckState() for n in self._stuck}
        self.latest.clear()
        self._resync = True

    def _new_gate(self) -> ReceiveGate:
        return ReceiveGate(self.codec, "ABS_ECU", self.params.Ts_s, self.stats, self.gate_config,
                           self.rx_freshness, self._plausible)

    def _plausible(self, name: str, values: dict, fv: int) -> bool:
        signal = SPEED_SIGNALS.get(name)
        if signal is None:
            return True
        self._samples[name], ok = plausibility.check(self._samples[name], name, values[signal], fv,
                                                     self.params.Ts_s, self.plausibility)
        if not ok:
            self._implausible[name] = True
        return ok

    def _gap(self) -> bool:
        """Cycles missed since the last step, beyond what the observers bridge by prediction:
        on the frame schedule a WheelSpeed counter that moved more than the gate's tolerated
        gap (counted, so lockstep runs stay deterministic); on the clock schedule the same
        count comes from the step's instant (ecu.frames.step_instant), and this is the
        backstop: no step for ``resync_gap_s``."""
        if self.clock_schedule:
            return self._last_step_wall is not None and self.clock.monotonic() - self._last_step_wall > self.resync_gap_s
        if self._step_counter is None or self._last_ws_counter is None \
                or trip_of(self._step_counter) != trip_of(self._last_ws_counter):
            return False
        return msg_of(self._last_ws_counter) - msg_of(self._step_counter) > self.gate_config.max_delta_counter

    def _new_drive(self) -> None:
        self.state = None
        self._drive_epoch = None
        self._ws_steps = 0
        self._last_ws_counter = None
        self._last_step_wall = None
        self._step_counter = None
        self._resync = False
        self.latest.clear()
        self._feedback_fv, self._actuators_unknown = None, False
        self._samples = dict.fromkeys(SPEED_SIGNALS)
        self.gate = self._new_gate()
        self.degrade_state = degrade.DegradeState()
        self._stuck = {n: degrade.StuckState() for n in self._stuck}
        self.dtc_memory = dtc.new_cycle(self.dtc_memory)     # an operation cycle is a drive

    def safe_step(self) -> bool:
        try:
            return self._control_step()
        except Exception as error:         # counted, one line; the traceback at debug level
            self.stats.reject("internal")
            if self.stats.rejected_by_reason["internal"] in (1, 10, 100, 1000):
                log.error("ECU: control step failed (%d so far): %s: %s",
                          self.stats.rejected_by_reason["internal"], type(error).__name__, error)
            log.debug("control step failed", exc_info=True)
            return False

    def _control_step(self) -> bool:
        """One control period on the latest data; False if there is none to act on."""
        if len(self.latest) < len(SENSOR_FRAMES) or self._last_ws_counter is None:
            return False  # a drive starts (or resumes) when every sensor has been heard
        restart = self.state is None or self._resync or self._gap()
        found = self._cycles(restart)
        if found is None:
            self.same_cycle_releases += 1
            return False  # this plant cycle has its command (a late release's catch-up)
        cycles, restart = found
        if self.state is not None:
            self.gate.tick()                 # deadline monitoring, in this node's cycles
        health = frames.health_of({n: self.gate.usable(n) and not (n in self._stuck and self._stuck[n].stuck)
                                   for n in SENSOR_FRAMES})
        self.degrade_state = degrade.step(self.degrade_state, health, self.params.Ts_s,
                                          self.degrade_params)
        fresh = self._ws_accepted != self._ws_used and self.ws_current
        self._ws_used = self._ws_accepted
        kind, start = "step", None
        if self.state is None or restart:
            start = frames.inputs_of(self.latest, health, self.degrade_state.mode, fresh)
            if self.state is None:
                self.state = core.initial_state(start, self.params)
                self.drives += 1
                self._ws_steps, self._drive_epoch = 0, time.time()
                kind = "init"
            else:
                self.state = core.resync(self.state, start, self.params, self.gains)
                self.resyncs += 1
                kind = "resync"
        self._resync = False
        self._last_step_wall = self.clock.monotonic()
        self._step_counter = self._last_ws_counter
        inputs = frames.inputs_of(self.latest, health, self.degrade_state.mode, fresh,
                                  {**cycles, "command_split": self._command_split(),
                                   "plant_waits": not self.clock_schedule})
        if health.brake_feedback:
            # the torques closed a cycle the actuators may not have run on this ECU's request in
            # (an old command held, the base brake, or cycles whose feedback was never seen):
            # no evidence of a bias
            if self._actuators_unknown:
                inputs = replace(inputs, requests_applied=False)
            self._actuators_unknown = False
        if self.step_log is not None:
            self.step_log.write(kind, start, inputs)
        self.state, out = core.step(self.state, inputs, self.params, self.gains)
        self.last_out = out
        fv = self._next_fv()                 # one freshness value per step, for both frames
        if fv is not None:                   # else not synchronised: nothing authentic to send
            self._send("TorqueCommand", frames.command_values(out, self._last_ws_counter), fv)
            if self.state.k % self.status_every == 1 or self.status_every == 1:
                self._send_status(out, fv)
        # then the DTC memory's bookkeeping, which neither frame reads: not in the command's
        # latency (the plant waits for it in lockstep; on a real bus it is the actuators')
        self._diagnose(out)
        return True

    def _command_split(self) -> float:
        """When the last request took effect, as a fraction of the plant's period after the
        sample this step reads: on the clock schedule the data's age at its release (the plant
        takes a command when it arrives); 0 in lockstep, where the plant waits for it."""
        age, self._command_age_s = self._command_age_s, self.release_age_s
        if not self.clock_schedule:
            return 0.0
        return min(max(age / self.params.Ts_s, 0.0), 1.0)

    def _diagnose(self, out: core.EcuOutputs) -> None:
        """This step's observations into the DTC memory (ecu.dtc)."""
        reasons = self.stats.rejected_by_reason          # a Counter: get, not its Python __missing__
        auth = 0
        for reason in dtc.AUTH_REASONS:
            auth += reasons.get(reason, 0)
        t = self.drive_time_s()
        state = self.state
        seen = dtc.Observations(
            out, {n: self.gate.usable(n) for n in SENSOR_FRAMES},
            {n: s.stuck for n, s in self._stuck.items()}, self._implausible,
            auth > self._auth_failures, out.mode, out.V_hat_mps > self.standstill_mps, t,
            state is not None and observers.drift_found(state.observers.vehicle, self.params.model))
        self._auth_failures = auth
        if self._implausible:
            self._implausible = {}
        self.dtc_memory = dtc.step(self.dtc_memory, self.monitors, seen, t, self._snapshot)

    def drive_time_s(self) -> float:
        """Time since the drive began, in plant cycles (the WheelSpeed counters)."""
        return self._ws_steps * self.params.Ts_s

    def _snapshot(self) -> tuple:
        values = self.live_values()
        return tuple(values[n] for n in self.catalogue.snapshot.dids)

    def live_values(self) -> dict:
        """Every DID's value now (the catalogue names them; ecu.diag encodes them)."""
        out, p = self.last_out, self.params
        theta = self.state.observers.vehicle.theta_hat if self.state is not None else 0.0
        st = self.stats
        values = {"software_version": SOFTWARE_VERSION, "dbc_hash": _dbc_hash(self.codec),
                  "controller_kind": self._kind, "controller_name": p.kind,
                  "time_s": self.drive_time_s(), "mode": out.mode if out else core.MODE_STANDBY,
                  "mass_kg": 1.0 / theta if theta > 0 else 0.0,
                  "frames_received": st.received, "frames_rejected": st.rejected,
                  "frames_lost": st.lost, "frames_sent": st.sent,
                  "smc_k": p.smc.k, "smc_epsilon": p.smc.eps,
                  "slip_setpoint_fixed": 0.0 if p.adaptive_setpoint else p.smc.slip_setpoint,
                  "tau_h_s": p.model.tau_h_s}
        for name, field in (("V_hat_mps", "V_hat_mps"), ("omega_hat_radps", "omega_hat_radps"),
                            ("slip", "lam"), ("slip_setpoint", "lam_ref"), ("f_ah_hat_nm", "f_ah_hat_nm"),
                            ("f_am_hat_nm", "f_am_hat_nm"), ("f_sv_hat_mps", "f_sv_hat_mps"),
                            ("f_sw_hat_radps", "f_sw_hat_radps")):
            values[name] = getattr(out, field) if out is not None else 0.0
        return values

    def braking(self) -> bool:
        """A stop under way: no reset, clear or calibration write now."""
        out = self.last_out
        return (self.state is not None and out is not None and out.V_hat_mps > self.standstill_mps
                and self.clock.monotonic() - self.last_ws_wall <= self.reset_gap_s)

    def write_calibration(self, name: str, value: float) -> None:
        """A tester's calibration write (ecu.diag checked session, security and range)."""
        p = self.params
        if name == "smc_k":
            p = replace(p, smc=replace(p.smc, k=float(value)))
        elif name == "smc_epsilon":
            p = replace(p, smc=replace(p.smc, eps=float(value)))
        elif name == "slip_setpoint_fixed":
            p = replace(p, adaptive_setpoint=value == 0.0,
                        smc=replace(p.smc, slip_setpoint=float(value) or p.smc.slip_setpoint))
        elif name == "tau_h_s":
            p = replace(p, model=replace(p.model, tau_h_s=float(value)))
            self.gains = observers.design(p.Ts_s, p.model, p.T_b_max_nm)
        else:
            raise KeyError(name)
        self.params = p
        log.info("ECU: calibration %s = %g", name, value)

    def soft_reset(self) -> None:
        """ECUReset: the node resumes as after a restart (the DTC memory, non-volatile, stays):
        no drive, a new freshness trip asked for."""
        self.resets += 1
        self._new_drive()
        self.last_out = None
        self.fvm.resynchronise()

    def serve_tester(self, now: float) -> None:
        """UDS requests that have arrived, between control steps."""
        if self.diag is not None:
            self.diag.poll(now)

    def diagnostics(self) -> dict:
        """What result.json and --stats report: the DTCs set since the last clear."""
        return {"dtcs": dtc.report(self.dtc_memory, self.monitors), "cycles": self.dtc_memory.cycle,
                "uds": dict(self.diag.services.counts) if self.diag is not None else None}

    def _cycles(self, restart: bool) -> tuple[dict, bool] | None:
        """This step's instant and the measurements' age (ecu.frames.step_instant); None: a
        release in a plant cycle already stepped for."""
        elapsed = (frames.release_cycles(self.release_age_s, self.params.Ts_s, self.params.node.release_phase)
                   if self.clock_schedule else None)
        ws_fv = self._last_ws_counter
        if ws_fv is None:                  # no WheelSpeed yet: nothing to step for
            return None
        found = frames.step_instant(self._instant, ws_fv, self._latest_fv, elapsed, restart,
                                    self.params.command_delay_cycles, self.gate_config.max_delta_counter)
        if found is None:
            return None
        self._instant, cycles, restart = found
        return cycles, restart

    # --- transmit ------------------------------------------------------------------
    def _next_fv(self) -> int | None:
        """A fresh freshness value in the current trip; None while not synchronised."""
        if self.fvm.trip is None:
            return None
        msg = self._tx_msg
        self._tx_msg += 1
        return join(self.fvm.trip, msg)

    def _send(self, name: str, values: dict, fv: int, heartbeat: bool = False) -> None:
        msg = self.codec.encode(name, values, fv)
        try:
            self.bus.send(msg)
            self._log_frame(msg, is_rx=False)
            if heartbeat:
                self.heartbeats += 1
            else:
                self.stats.sent += 1
        except can.CanError as error:
            self.stats.send_errors += 1
            if self.stats.send_errors in (1, 10, 100, 1000):
                log.warning("ECU: send %s failed (%d so far): %s", name, self.stats.send_errors, error)

    def _send_status(self, out: core.EcuOutputs | None, fv: int, heartbeat: bool = False) -> None:
        self._send("EcuStatus", frames.status_values(out, self._kind), fv, heartbeat)

    def idle(self, now: float) -> None:
        """Between drives, announce presence; and the freshness requests due. Called on every
        turn of a receive loop, whatever traffic there is."""
        self.service(now)
        self.serve_tester(now)
        if now - self.last_ws_wall > self.reset_gap_s and now - self._last_announce >= self.announce_period_s:
            fv = self._next_fv()
            if fv is not None:
                self._last_announce = now
                self._send_status(None, fv, heartbeat=True)

    def service(self, now: float) -> None:
        """Freshness requests due (abs_common.freshness.Slave)."""
        for msg in self.fvm.poll(now):
            self._send_raw(msg)

    def _send_raw(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
            self._log_frame(msg, is_rx=False)
        except can.CanError as error:
            self.stats.send_errors += 1
            if self.stats.send_errors in (1, 10, 100, 1000):
                log.warning("ECU: send %s failed (%d so far): %s", hex(msg.arbitration_id),
                            self.stats.send_errors, error)

    # --- loops ---------------------------------------------------------------------
    def handle_batch(self, msgs: list[can.Message], now: float) -> None:
        """Frames that arrived together, in arrival order; then one step if a wheel speed
        was among them, on the newest data. In lockstep a batch is one cycle's frames; after
        a stall (a stopped or descheduled process) it is the backlog, which is not stepped
        through: those commands would answer cycles the plant has long left behind."""
        self._ws_pending = False
        for msg in msgs:
            self.handle(msg, now, trigger=False)
        if self._ws_pending:
            self._ws_pending = False
            self.safe_step()

    def _receive_batch(self, timeout: float) -> None:
        """Wait for a frame, then take what else has arrived, without waiting (at most
        ``MAX_BATCH``: a flood cannot hold the loop)."""
        batch: list[can.Message] = []
        try:
            msg = self.bus.recv(timeout=timeout)
            while msg is not None:
                batch.append(msg)
                msg = self.bus.recv(timeout=0.0) if len(batch) < MAX_BATCH else None
        except can.CanError as error:      # counted, never fatal to the loop
            self.receive_failed(error)
            if not batch:
                time.sleep(min(timeout, 0.01))
        now = time.monotonic()
        if batch:
            self.handle_batch(batch, now)
        self.idle(now)                     # whatever the traffic: heartbeats, requests
        self.print_status(now)

    def receive_failed(self, error: can.CanError) -> None:
        self.stats.reject("recv_error")
        if self.stats.rejected_by_reason["recv_error"] in (1, 10, 100, 1000):
            log.warning("ECU: receive failed (%d so far): %s", self.stats.rejected_by_reason["recv_error"], error)

    def print_status(self, now: float) -> None:
        """A readable status line about once a second, if asked for."""
        if self.status_printer is not None and now - self._last_status_line >= 1.0:
            self._last_status_line = now
            self.status_printer(self.status_line())

    def status_line(self) -> str:
        st = self.stats
        counts = (f"rx {st.received} tx {st.sent} rejected {st.rejected} lost {st.lost}")
        out = self.last_out
        if out is None or self.state is None:
            return f"abs-ecu: {self.params.kind.upper()} standby, waiting for wheel speed; {counts}"
        return (f"abs-ecu: {core.MODE_NAMES[out.mode]} drive {self.drives}: slip {out.lam:.3f}, "
                f"V_hat {out.V_hat_mps:.2f} m/s, T_m {out.T_mf_nm:.0f} N m, T_h {out.T_hf_nm:.0f} N m, "
                f"f_ah_hat {out.f_ah_hat_nm:+.0f} N m, f_sv_hat {out.f_sv_hat_mps:+.2f} m/s; {counts}")

    def run(self, should_stop) -> None:
        """Frame schedule: receive loop until ``should_stop()``."""
        self.idle(time.monotonic())
        while not should_stop():
            self._receive_batch(0.05)

    @property
    def clock_schedule(self) -> bool:
        return self.schedule is not None

    def start_clock_schedule(self) -> ClockSchedule:
        """From now on this node runs on the clock schedule (ecu.schedule)."""
        if self.schedule is None:
            self.schedule = ClockSchedule(self)
        return self.schedule

    def run_clock(self, should_stop, spin_s: float = 0.0003) -> None:
        """Clock schedule: a step every Ts on this process's own clock, until ``should_stop()``.
        One algorithm on both schedules: every estimator and detector runs; what differs is
        the instant a step computes for and the measurements' age in plant cycles, from
        their freshness counters (ecu.frames.step_instant)."""
        self.start_clock_schedule().run(should_stop, spin_s)

    def timing(self) -> dict | None:
        """Clock-schedule timing figures, in seconds (None on the frame schedule)."""
        return self.schedule.timing() if self.schedule is not None else None

    def shutdown_command(self) -> None:
        """On SIGINT/SIGTERM: leave the brakes to the base system: zero torque, Standby."""
        if self._last_ws_counter is None:
            return
        fv = self._next_fv()
        if fv is None:
            return
        self._send("TorqueCommand", frames.command_values(None, self._last_ws_counter), fv)
        self._send_status(None, fv)
