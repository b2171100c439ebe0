"""Scenario faults, applied in the plant where the physical fault is.

``bias``: a constant offset ``value`` from ``start_s`` (until ``end_s`` if given).
``drift``: an offset growing at ``value`` per second from ``start_s`` (a slowly failing
sensor; docs/paper-notes.md: it looks like a model error to the observers).
With ``on_s`` and ``off_s`` either kind is intermittent: on for ``on_s``, off for ``off_s``,
repeating from ``start_s`` (a loose connector).
Units are the target's: N m for actuators, m/s for the vehicle-speed sensor, rad/s for the
wheel-speed sensor.
"""

from __future__ import annotations

from typing import Final

from abs_common.records import record


FAULT_TARGETS: Final = ("hydraulic_actuator", "motor_actuator", "vehicle_speed_sensor", "wheel_speed_sensor")
FAULT_KINDS: Final = ("bias", "drift")


@record
class Fault:
    target: str
    kind: str
    start_s: float
    end_s: float | None
    value: float
    on_s: float | None = None
    off_s: float | None = None

    def offset(self, t_s: float) -> float:
        if t_s < self.start_s or (self.end_s is not None and t_s >= self.end_s):
            return 0.0
        if self.on_s is not None and self.off_s is not None \
                and (t_s - self.start_s) % (self.on_s + self.off_s) >= self.on_s:
            return 0.0
        if self.kind == "drift":
            return self.value * (t_s - self.start_s)
        return self.value


@record
class FaultVector:
    """The faults' combined offsets at one instant."""
    hydraulic_actuator: float = 0.0
    motor_actuator: float = 0.0
    vehicle_speed_sensor: float = 0.0
    wheel_speed_sensor: float = 0.0


NO_FAULTS: Final = FaultVector()


def active(faults: tuple[Fault, ...], t_s: float) -> FaultVector:
    """The offsets of ``faults`` at ``t_s``, each target's summed in the faults' order."""
    if not faults:
        return NO_FAULTS
    hydraulic = motor = vehicle_speed = wheel_speed = 0.0
    for fault in faults:
        offset, target = fault.offset(t_s), fault.target
        if target == "hydraulic_actuator":
            hydraulic += offset
        elif target == "motor_actuator":
            motor += offset
        elif target == "vehicle_speed_sensor":
            vehicle_speed += offset
        elif target == "wheel_speed_sensor":
            wheel_speed += offset
        else:
            raise ValueError(f"fault target {target!r}: not one of {', '.join(FAULT_TARGETS)}")
    return FaultVector(hydraulic_actuator=hydraulic, motor_actuator=motor,
                       vehicle_speed_sensor=vehicle_speed, wheel_speed_sensor=wheel_speed)
