"""The plant node: physics and sensors behind the DBC, in lockstep with the ECU.

Lockstep protocol (no extra frames: it rides on the E2E counters). At step k the plant
sends VehicleSpeed, BrakeFeedback and, last, WheelSpeed with counter c_k = k mod 15, then
waits for the TorqueCommand whose SyncCounter is c_k. Other TorqueCommands are stale
answers (counted ``late``, dropped). No answer within ``lockstep_timeout_s`` counts as a
``timeout``: the actuators hold the last accepted request and the plant advances, so a lost
or late frame never hangs or shifts the run. Past the TorqueCommand deadline (3 cycles, from
the receive gate) the plant brakes on its own: base braking, PlantMode 1. No frame at all
from the ECU for ``silent_abort_s`` of wall time means it is gone: the run ends with an error.

Every frame the plant sends or hears is written to the bus log, stamped with simulation
time, so the log of a lockstep run reads as the bus of a real-time one would.
"""

from __future__ import annotations

import csv
import logging
import random
import time
from dataclasses import dataclass
from pathlib import Path

import can

from abs_common.codec import Codec
from abs_common.errors import NodeError
from abs_common.gate import ReceiveGate
from abs_common.stats import FrameStats
from abs_common.timing import Recorder, wait_until

from . import physics
from .faults import active
from .scenario import Scenario
from .sensors import measure

log = logging.getLogger(__name__)

TRACE_COLUMNS = ("t_s", "V_mps", "omega_radps", "slip", "x_m", "T_m_nm", "T_h_nm",
                 "V_meas_mps", "omega_meas_radps", "T_mf_cmd_nm", "T_hf_cmd_nm", "cmd_ok",
                 "ecu_mode", "ecu_slip", "f_ah_hat_nm", "f_sv_hat_mps",
                 "fault_ah_nm", "fault_sv_mps", "plant_mode")
PLANT_NORMAL, PLANT_BASE_BRAKING = 0, 1


@dataclass
class Command:
    T_mf_nm: float = 0.0
    T_hf_nm: float = 0.0
    mode: int = 1          # the ECU's CommandMode; 0 (Standby) hands the brake back


class BusLog:
    """Every frame to a log file, by default ASC (CANoe and cantools read it; any format
    python-can's Logger writes, by suffix); nothing is dropped."""

    def __init__(self, path: Path | None) -> None:
        self.writer = can.Logger(str(path)) if path else None

    def record(self, msg: can.Message, t_s: float, is_rx: bool) -> None:
        if self.writer is None:
            return
        copy = can.Message(timestamp=t_s, arbitration_id=msg.arbitration_id,
                           is_extended_id=msg.is_extended_id, dlc=msg.dlc, data=msg.data,
                           is_rx=is_rx, channel=0, is_error_frame=msg.is_error_frame,
                           is_remote_frame=msg.is_remote_frame, check=False)
        self.writer.on_message_received(copy)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.stop()


class PlantNode:
    def __init__(self, bus: can.BusABC, codec: Codec, scenario: Scenario,
                 out_dir: Path | None = None, lockstep_timeout_s: float = 0.25,
                 startup_timeout_s: float = 30.0, silent_abort_s: float = 10.0,
                 log_path: Path | None = None) -> None:
        self.bus, self.codec, self.scenario = bus, codec, scenario
        self.params = scenario.plant_params()
        self.Ts = codec.cycle_s("WheelSpeed")
        self.out_dir = out_dir
        self.lockstep_timeout_s = lockstep_timeout_s
        self.startup_timeout_s = startup_timeout_s
        self.silent_abort_s = silent_abort_s
        self._last_heard = time.monotonic()
        self.stats = FrameStats()
        self.gate = ReceiveGate(codec, "PLANT", self.Ts, self.stats)
        self.ecu_status: dict = {}
        self.ecu_mode_seen: int | None = None
        self.buslog = BusLog(log_path or (out_dir / "bus.asc" if out_dir else None))
        self._t_s = 0.0
        self._heard: list[tuple[can.Message, float]] = []   # received, not yet in the bus log
        self.command_latency_s = Recorder(1 << 16)   # real time: WheelSpeed sent -> its command

    # --- bus helpers -----------------------------------------------------------
    def _send(self, name: str, values: dict, counter: int) -> can.Message:
        msg = self.codec.encode(name, values, counter, timestamp=self._t_s)
        self.bus.send(msg)
        self.stats.sent += 1
        return msg

    def _receive(self, timeout_s: float):
        """One decoded TorqueCommand, or None on timeout (0: only what is queued); EcuStatus
        frames are taken on the way; bad frames are counted and skipped."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = max(0.0, deadline - time.monotonic())
            try:
                msg = self.bus.recv(timeout=remaining)
            except can.CanError as error:
                self.stats.reject("recv_error")
                log.warning("plant: receive failed: %s", error)
                continue
            if msg is None:
                return None
            self._heard.append((msg, self._t_s))
            decoded = self.gate.receive(msg)      # every check; never raises
            if decoded is None:
                continue
            self._last_heard = time.monotonic()
            if decoded.name == "EcuStatus":
                self.ecu_status = decoded.values
                if self.ecu_mode_seen is None and decoded.values["EcuMode"]:
                    self.ecu_mode_seen = int(decoded.values["EcuMode"])
                continue
            return decoded

    def _flush_heard(self) -> None:
        for msg, t_s in self._heard:
            self.buslog.record(msg, t_s, is_rx=True)
        self._heard.clear()

    def wait_for_ecu(self, should_stop) -> None:
        deadline = time.monotonic() + self.startup_timeout_s
        while not should_stop():
            if time.monotonic() > deadline:
                raise NodeError(f"no ECU heard on {self.bus.channel_info} within "
                                f"{self.startup_timeout_s:g} s (is abs-ecu running on the "
                                "same interface and channel?)")
            self._receive(0.05)
            if self.ecu_status:
                return

    # --- the run ---------------------------------------------------------------
    def _await_command(self, sync: int) -> dict | None:
        deadline = time.monotonic() + self.lockstep_timeout_s
        while True:
            decoded = self._receive(max(0.0, deadline - time.monotonic()))
            if decoded is None:
                return None
            if decoded.values["SyncCounter"] == sync:
                return decoded.values
            self.stats.late += 1

    def _rt_receive(self, timeout_s: float) -> None:
        """Real time: take every command that comes while the plant waits for its next tick."""
        decoded = self._receive(timeout_s)
        if decoded is None:
            return
        now = time.perf_counter()
        self._latest_cmd, self._new_cmd = decoded.values, True
        sent = self._ws_sent[decoded.values["SyncCounter"]]
        if sent is not None:
            self.command_latency_s.add(now - sent)
            self._ws_sent[decoded.values["SyncCounter"]] = None

    def run(self, should_stop=lambda: False, realtime: bool = False, send_jitter_s: float = 0.0,
            seed: int = 0, spin_s: float = 0.0003) -> dict:
        """Wait for the ECU, run the scenario, return the trace columns.

        Lockstep (default): step k uses the command answering step k's sensor frames.
        Real time: a tick every Ts on the wall clock (sleep-then-spin); each tick applies the
        latest command received before it, then sends the sensors, whatever the ECU does; with
        ``send_jitter_s`` each tick's frames leave up to that much late (uniform, seeded)."""
        sc, p, Ts = self.scenario, self.params, self.Ts
        rng = random.Random(seed)
        self.wait_for_ecu(should_stop)
        self._last_heard = time.monotonic()
        self.stats = FrameStats()          # count the run itself, not the handshake
        self.gate = ReceiveGate(self.codec, "PLANT", Ts, self.stats)
        plant_mode = PLANT_NORMAL
        state = physics.PlantState.rolling(sc.initial_speed_mps, p)
        cmd = Command()
        rows: list[tuple] = []
        trace_file = open(self.out_dir / "trace.csv", "w", newline="") if self.out_dir else None
        writer = csv.writer(trace_file) if trace_file else None
        if writer:
            writer.writerow(TRACE_COLUMNS)
        n_steps = int(round(sc.duration_s / Ts))
        pending_row = None
        self._latest_cmd, self._new_cmd = None, False
        self._ws_sent: list[float | None] = [None] * 15
        wall0 = time.perf_counter()
        try:
            for k in range(n_steps + 1):
                self._t_s = t = k * Ts
                f = active(sc.faults, t)
                m = measure(state, f, p)
                lam = physics.slip(state.V_mps, state.omega_radps, p)
                done = state.V_mps <= sc.end_speed_mps or k == n_steps or should_stop()
                cmd_ok = 0
                if not done and realtime:
                    values, self._new_cmd = (self._latest_cmd if self._new_cmd else None), False
                    if send_jitter_s > 0.0:
                        wait_until(time.perf_counter() + rng.uniform(0.0, send_jitter_s),
                                   spin_s, self._rt_receive)
                if not done:
                    c = k % 15
                    self._ws_sent[c] = time.perf_counter()
                    sent = (self._send("VehicleSpeed", {"VehicleSpeed": m.V_mps}, c),
                            self._send("BrakeFeedback", {"HydraulicTorque": m.T_h_nm,
                                                         "MotorTorque": m.T_m_nm,
                                                         "StateOfCharge": m.soc,
                                                         "PlantMode": plant_mode,
                                                         "DriverBrakeDemand": sc.driver_demand_nm}, c),
                            self._send("WheelSpeed", {"WheelOmega": m.omega_radps}, c))
                    self._flush_heard()  # book-keeping while the ECU computes
                    for msg in sent:
                        self.buslog.record(msg, t, is_rx=False)
                    if pending_row is not None and writer:
                        writer.writerow([repr(v) for v in pending_row])
                        pending_row = None
                    if not realtime:
                        values = self._await_command(c)
                    if values is None:
                        if not realtime:
                            self.stats.timeouts += 1
                        if time.monotonic() - self._last_heard > self.silent_abort_s:
                            raise NodeError(f"ECU silent: no frame from it for "
                                            f"{self.silent_abort_s:g} s at t = {t:.3f} s")
                    else:
                        cmd_ok = 1
                        cmd = Command(values["MotorTorqueRequest"], values["HydraulicTorqueRequest"],
                                      int(values["CommandMode"]))
                    self.gate.tick()
                    # actuator side: no valid command within its deadline, or the ECU handing
                    # back (Standby): base braking without modulation
                    usable = self.gate.usable("TorqueCommand") and cmd.mode != 0
                    plant_mode = PLANT_NORMAL if usable else PLANT_BASE_BRAKING
                applied = cmd if plant_mode == PLANT_NORMAL else Command(0.0, sc.driver_demand_nm, 0)
                st = self.ecu_status
                row = (t, state.V_mps, state.omega_radps, lam, state.x_m, state.T_m_nm,
                       state.T_h_nm, m.V_mps, m.omega_radps, applied.T_mf_nm, applied.T_hf_nm, cmd_ok,
                       st.get("EcuMode", 0), st.get("SlipEstimate", 0.0),
                       st.get("HydraulicFaultEstimate", 0.0), st.get("SpeedSensorFaultEstimate", 0.0),
                       f.hydraulic_actuator, f.vehicle_speed_sensor, plant_mode)
                rows.append(row)
                if pending_row is not None and writer:
                    writer.writerow([repr(v) for v in pending_row])
                pending_row = row
                if done:
                    break
                state = physics.step(state, applied.T_mf_nm, applied.T_hf_nm, p, Ts,
                                     f_am_nm=f.motor_actuator, f_ah_nm=f.hydraulic_actuator)
                if realtime:
                    wait_until(wall0 + (k + 1) * Ts, spin_s, self._rt_receive)
        finally:
            self.wall_time_s = time.perf_counter() - wall0
            if pending_row is not None and writer:
                writer.writerow([repr(v) for v in pending_row])
            self._flush_heard()
            if trace_file:
                trace_file.close()
            self.buslog.close()
        self.final_state = state
        return {name: [r[i] for r in rows] for i, name in enumerate(TRACE_COLUMNS)}
