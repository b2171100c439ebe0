"""Between frames and the control step, pure: the step's inputs from the latest decoded
frames, the instant a step computes for (from the sensors' freshness counters), and the
values of the frames the ECU sends. No bus, no clock: ecu.node does the I/O around these.

Signal names are the DBC's (dbc/abs.dbc); values are in the DBC's units, which are SI.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Final

from abs_common.codec import COUNTER_MODULO
from abs_common.contract import PLANT_MODES, mode_number
from abs_common.freshness import msg_of, trip_of
from abs_common.records import record

from . import core, degrade

SENSOR_FRAMES: Final = ("WheelSpeed", "VehicleSpeed", "BrakeFeedback", "VehicleStatus")
SPEED_SIGNALS: Final = {"WheelSpeed": "WheelOmega", "VehicleSpeed": "VehicleSpeed"}
PLANT_NORMAL: Final = mode_number("Normal", PLANT_MODES)      # the DBC's value table
MAX_SAMPLE_LAG: Final = 4      # plant cycles a measurement may be older than the step's instant


def health_of(usable: dict[str, bool]) -> degrade.Health:
    """Which measurements the step may use, from each sensor frame's usability (the receive
    gate's deadlines and sequence, stuck detection)."""
    return degrade.Health(usable["WheelSpeed"], usable["VehicleSpeed"],
                          usable["BrakeFeedback"] and usable["VehicleStatus"])


# the step's timing among its inputs (step_instant's cycles, and the node's schedule), and
# their values for a step that starts or resynchronises a drive: EcuInputs' defaults
TIMING: Final = ("advance", "sample_lag", "V_lag", "brake_lag", "brake_lead", "command_split", "plant_waits")
AT_REST: Final[dict[str, Any]] = {f.name: f.default for f in dataclasses.fields(core.EcuInputs) if f.name in TIMING}


def inputs_of(latest: dict[str, dict], health: degrade.Health, degraded: str,
              omega_fresh: bool, timing: dict[str, Any] | None = None) -> core.EcuInputs:
    """The control step's inputs from the latest value of every sensor frame; ``timing``: the
    step's other EcuInputs, every one of :data:`TIMING` (its cycles, ``command_split``,
    ``plant_waits``), or None for :data:`AT_REST`. Each is passed by name (not ``**``), so a
    compiled build calls the record's compiled ``__init__`` straight (abs_common.compiled)."""
    ws, vs, bf, vst = (latest[n] for n in SENSOR_FRAMES)
    t = AT_REST if timing is None else timing
    return core.EcuInputs(
        omega_meas_radps=ws["WheelOmega"], V_meas_mps=vs["VehicleSpeed"],
        T_h_meas_nm=bf["HydraulicTorque"], T_m_meas_nm=bf["MotorTorque"], soc=vst["StateOfCharge"],
        omega_ok=health.wheel_speed, V_ok=health.vehicle_speed, brake_ok=health.brake_feedback,
        degraded=degraded, driver_demand_nm=vst["DriverBrakeDemand"], omega_fresh=omega_fresh,
        commanded=vst["PlantMode"] == PLANT_NORMAL, advance=t["advance"],
        sample_lag=t["sample_lag"], V_lag=t["V_lag"], brake_lag=t["brake_lag"],
        brake_lead=t["brake_lead"], command_split=t["command_split"], plant_waits=t["plant_waits"])


def feedback_unknown(previous_fv: int | None, fv: int, values: dict, fv_step: int) -> bool:
    """True when a BrakeFeedback closes a cycle the actuators may not have followed this ECU's
    requests in: the plant says the cycle ran on no new command (``CommandApplied`` 0: the
    command came late or not at all, or the base brake), or cycles went unseen since this
    drive's frame before (lost, or dropped unread after a stall: the plant may have held a
    command or taken the brake in them). Its torques are then no evidence of a bias."""
    if not values["CommandApplied"]:
        return True
    return previous_fv is not None and (trip_of(fv) != trip_of(previous_fv)
                                        or msg_of(fv) - msg_of(previous_fv) != fv_step)


def command_values(out: core.EcuOutputs | None, ws_counter: int) -> dict:
    """TorqueCommand: the requests, echoing the WheelSpeed counter they answer; with no
    output, zero torque and Standby (the brakes back to the base system)."""
    sync = msg_of(ws_counter) % COUNTER_MODULO
    if out is None:
        return {"SyncCounter": sync, "MotorTorqueRequest": 0.0, "HydraulicTorqueRequest": 0.0,
                "CommandMode": core.MODE_STANDBY}
    return {"SyncCounter": sync, "MotorTorqueRequest": out.T_mf_nm,
            "HydraulicTorqueRequest": out.T_hf_nm, "CommandMode": out.mode}


def status_values(out: core.EcuOutputs | None, kind: int) -> dict:
    """EcuStatus: the mode, the slip and the two fault estimates the paper's Fig. 5 shows,
    the warning lamp in a degraded mode; with no output (between drives), Standby."""
    if out is None:
        return {"EcuMode": core.MODE_STANDBY, "ControllerKind": kind}
    return {"EcuMode": out.mode, "SlipEstimate": out.lam, "ControllerKind": kind,
            "WarningLamp": int(out.mode in (core.MODE_FAILSAFE, core.MODE_BRIDGE)),
            "HydraulicFaultEstimate": out.f_ah_hat_nm, "SpeedSensorFaultEstimate": out.f_sv_hat_mps}


@record
class Instant:
    """The plant cycle the last step computed for, and its freshness trip."""
    cycle: int | None = None
    trip: int = -1


def release_cycles(age_s: float, Ts_s: float, phase: float) -> int:
    """Plant cycles since the newest wheel speed, from its age at a release: the clock
    schedule holds that age near ``phase`` x Ts (ecu.schedule), so a cycle counts from half a
    period beyond it (a sample held back a period by jitter reads as one cycle old, an early
    one as current). Anchored on the samples, a stall can never leave the instant ahead of
    them: counted in releases, one late release and its catch-up put it 3 cycles ahead for
    good (a wall-clock ice stop at 1.146 x the limit)."""
    return max(0, math.floor(age_s / Ts_s - phase + 0.5))


def step_instant(last: Instant, ws_fv: int, latest_fv: dict[str, int | None], elapsed: int | None,
                 restart: bool, command_delay_cycles: int,
                 max_delta_counter: int) -> tuple[Instant, dict, bool] | None:
    """This step's instant in plant cycles, and what it asks of the control step: the cycles
    to ``advance`` since the last step and each measurement's lag (``sample_lag``, ``V_lag``,
    ``brake_lag``). The instant is the newest wheel speed's message counter plus
    ``command_delay_cycles`` (when the plant will apply this step's command), plus, on the
    clock schedule, the plant cycles ``elapsed`` since that sample arrived (``release_cycles``:
    from its age, never from a count of releases). The last item: whether the step
    resynchronises (``restart``, or an instant more than ``max_delta_counter`` cycles on from
    the last step's, beyond what prediction bridges: the plant's command deadline has passed
    and the driver's brake acted meanwhile). None: a release in a plant cycle already stepped
    for (a late release and its catch-up in one period), nothing to compute."""
    sample = msg_of(ws_fv)
    target = sample + command_delay_cycles + (elapsed or 0)
    if restart or last.cycle is None or trip_of(ws_fv) != last.trip:
        instant, advance = target, 1
    else:
        instant = target
        advance = instant - last.cycle
        if advance < 1:
            if elapsed is not None:
                return None
            advance = 1
        if advance > max_delta_counter:
            # beyond what the observers bridge (as a WheelSpeed counter's gap on the frame
            # schedule): the node resynchronises on the measurements
            restart, advance = True, 1
    lag = instant - sample
    if lag > MAX_SAMPLE_LAG:       # no sample for longer than the observers bridge
        instant, lag = sample + command_delay_cycles, command_delay_cycles

    def lag_of(name: str) -> int:  # each frame's own sample (a lost one: the one before);
        other = latest_fv.get(name)  # negative: newer than the instant (the wheel speed late)
        if other is None or trip_of(other) != trip_of(ws_fv):
            return lag
        return min(max(instant - msg_of(other), -MAX_SAMPLE_LAG), MAX_SAMPLE_LAG)

    brake_lag = lag_of("BrakeFeedback")
    return Instant(instant, trip_of(ws_fv)), {
        "advance": max(advance, 1), "sample_lag": lag,
        "V_lag": max(lag_of("VehicleSpeed"), 0), "brake_lag": max(brake_lag, 0),
        "brake_lead": max(-brake_lag, 0)}, restart
