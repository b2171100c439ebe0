"""The ECU node: bus I/O around the pure control step.

Execution model: the step is triggered by the arrival of a WheelSpeed frame (the plant sends
VehicleSpeed and BrakeFeedback first in each cycle), using the latest value of every other
frame. That makes the same ECU run in lockstep against the emulator and at the sensor's
rate against real hardware. Each step sends one TorqueCommand whose SyncCounter echoes the
WheelSpeed counter it answers, and every EcuStatus cycle (from the DBC) one EcuStatus.

A new drive begins when WheelSpeed frames resume after ``reset_gap_s`` of silence: the
control state restarts, so consecutive runs against one ECU process are identical.
Before the first drive and between drives it announces itself with EcuStatus frames every
``announce_period_s`` (counted as ``heartbeats``, apart from the drive's ``sent``).
"""

from __future__ import annotations

import logging
import time

import can

from abs_common.codec import Codec
from abs_common.errors import FrameError
from abs_common.stats import FrameStats, counter_gap

from . import core, observers
from .params import EcuParams

log = logging.getLogger(__name__)

SENSOR_FRAMES = ("WheelSpeed", "VehicleSpeed", "BrakeFeedback")


class EcuNode:
    def __init__(self, bus: can.BusABC, codec: Codec, params: EcuParams,
                 reset_gap_s: float = 1.0, announce_period_s: float = 0.1) -> None:
        self.bus, self.codec, self.params = bus, codec, params
        self.stats = FrameStats()
        self.reset_gap_s = reset_gap_s
        self.announce_period_s = announce_period_s
        self.status_every = max(1, round(codec.cycle_s("EcuStatus") / codec.cycle_s("TorqueCommand")))
        self.gains = observers.design(params.Ts_s, params.model)
        self.latest: dict[str, dict] = {}
        self.state: core.EcuState | None = None
        self.last_out: core.EcuOutputs | None = None
        self.drives = 0
        self.heartbeats = 0     # status frames sent between drives (not in stats.sent)
        self._tx_counter = {"TorqueCommand": 0, "EcuStatus": 0}
        self._last_ws_counter: int | None = None
        self._last_ws_wall = -1e9
        self._last_announce = -1e9

    # --- receive -------------------------------------------------------------------
    def handle(self, msg: can.Message, now: float) -> None:
        """Process one received frame. Never raises: a bad frame is counted and dropped."""
        try:
            decoded = self.codec.decode(msg)
        except FrameError as error:
            self.stats.reject(error.reason)
            return
        except Exception:  # a bug in a decoder must not stop the receive loop
            log.exception("ECU: unexpected error decoding a frame")
            self.stats.reject("internal")
            return
        if decoded.name not in SENSOR_FRAMES:
            self.stats.reject("not_for_us")
            return
        self.stats.received += 1
        self.latest[decoded.name] = decoded.values
        if decoded.name == "WheelSpeed":
            try:
                self._on_trigger(decoded.counter, now)
            except Exception:
                log.exception("ECU: control step failed")
                self.stats.reject("internal")

    def _on_trigger(self, counter: int, now: float) -> None:
        if now - self._last_ws_wall > self.reset_gap_s:
            self.state = None
            self._last_ws_counter = None
        self._last_ws_wall = now
        self.stats.lost += counter_gap(self._last_ws_counter, counter)
        self._last_ws_counter = counter
        if len(self.latest) < len(SENSOR_FRAMES):
            return  # not every sensor heard yet
        ws, vs, bf = (self.latest[n] for n in SENSOR_FRAMES)
        inputs = core.EcuInputs(ws["WheelOmega"], vs["VehicleSpeed"], bf["HydraulicTorque"],
                                bf["MotorTorque"], bf["StateOfCharge"])
        if self.state is None:
            self.state = core.initial_state(inputs, self.params)
            self.drives += 1
        self.state, out = core.step(self.state, inputs, self.params, self.gains)
        self.last_out = out
        self._send("TorqueCommand", {"SyncCounter": counter, "MotorTorqueRequest": out.T_mf_nm,
                                     "HydraulicTorqueRequest": out.T_hf_nm,
                                     "CommandMode": out.mode})
        if self.state.k % self.status_every == 1 or self.status_every == 1:
            self._send_status(out)

    # --- transmit ------------------------------------------------------------------
    def _send(self, name: str, values: dict, heartbeat: bool = False) -> None:
        msg = self.codec.encode(name, values, self._tx_counter[name])
        self._tx_counter[name] = (self._tx_counter[name] + 1) % 15
        try:
            self.bus.send(msg)
            if heartbeat:
                self.heartbeats += 1
            else:
                self.stats.sent += 1
        except can.CanError as error:
            self.stats.send_errors += 1
            if self.stats.send_errors in (1, 10, 100, 1000):
                log.warning("ECU: send %s failed (%d so far): %s", name, self.stats.send_errors, error)

    def _send_status(self, out: core.EcuOutputs | None, heartbeat: bool = False) -> None:
        values = {"EcuMode": core.MODE_STANDBY}
        if out is not None:
            values = {"EcuMode": out.mode, "SlipEstimate": out.lam,
                      "WarningLamp": int(out.mode == core.MODE_FAILSAFE),
                      "HydraulicFaultEstimate": out.f_ah_hat_nm,
                      "SpeedSensorFaultEstimate": out.f_sv_hat_mps,
                      "SensorFault": int(abs(out.f_sv_hat_mps) > 0.5),
                      "ActuatorFault": int(abs(out.f_ah_hat_nm) > 50.0)}
        self._send("EcuStatus", values, heartbeat)

    def idle(self, now: float) -> None:
        """Called when no frame came for a while: announce presence between drives."""
        if now - self._last_ws_wall > self.reset_gap_s and now - self._last_announce >= self.announce_period_s:
            self._last_announce = now
            self._send_status(None, heartbeat=True)

    # --- loop ----------------------------------------------------------------------
    def run(self, should_stop) -> None:
        """Receive loop until ``should_stop()``; a failing receive is counted, not fatal."""
        self.idle(time.monotonic())
        while not should_stop():
            try:
                msg = self.bus.recv(timeout=0.05)
            except can.CanError as error:
                self.stats.reject("recv_error")
                log.warning("ECU: receive failed: %s", error)
                time.sleep(0.01)
                continue
            now = time.monotonic()
            if msg is None:
                self.idle(now)
                continue
            self.handle(msg, now)
