"""Fail-operational, then fail-safe: the ECU's degradation modes as a pure step.

    NORMAL --(a sensor frame invalid, missing or stuck)--> BRIDGE
    BRIDGE --(all sensor frames usable again)--> NORMAL
    BRIDGE --(still missing after the bound of the missing signal)--> FAILSAFE
    FAILSAFE --(all sensor frames usable for recover_s in a row)--> NORMAL

BRIDGE runs the AFTSMC on the observers' estimates with the missing measurement replaced by
its prediction (the reconfiguration is the natural bridge). The bound is how long that
prediction can be trusted: the vehicle speed is dead-reckoned from the tyre force and the
estimated mass (good for a whole stop: 2 s), the brake torque feedback from the hydraulic
model (0.3 s), the wheel speed not at all without its sensor (20 ms). FAILSAFE is ABS off:
no motor torque, the hydraulic request handed back to the driver's base-brake demand, the
warning lamp on. A frame is usable when its E2E state machine is VALID (after an error it needs
five consecutive good frames) and its deadline is met; a speed frozen for ``stuck_frames``
while the car moves faster than ``stuck_min_speed_mps`` counts as unusable (a stuck sensor
that still signs its frames).
"""

from __future__ import annotations

from typing import Final

from abs_common.records import record

NORMAL: Final = "normal"
BRIDGE: Final = "bridge"
FAILSAFE: Final = "failsafe"


@record
class DegradeParams:
    wheel_speed_bridge_s: float = 0.02
    vehicle_speed_bridge_s: float = 2.0
    brake_feedback_bridge_s: float = 0.3
    recover_s: float = 0.1
    stuck_frames: int = 10
    stuck_min_speed_mps: float = 1.0
    stuck_min_change_mps: float = 0.05   # ... while the car's speed changed by at least this


@record
class Health:
    wheel_speed: bool = True
    vehicle_speed: bool = True
    brake_feedback: bool = True

    @property
    def all_ok(self) -> bool:
        return self.wheel_speed and self.vehicle_speed and self.brake_feedback


@record
class DegradeState:
    mode: str = NORMAL
    bridge_s: float = 0.0      # time in BRIDGE
    good_s: float = 0.0        # time all usable, in FAILSAFE


def bound_s(h: Health, p: DegradeParams) -> float:
    bounds = [p.wheel_speed_bridge_s if not h.wheel_speed else None,
              p.vehicle_speed_bridge_s if not h.vehicle_speed else None,
              p.brake_feedback_bridge_s if not h.brake_feedback else None]
    return min(b for b in bounds if b is not None)


def step(s: DegradeState, h: Health, Ts_s: float, p: DegradeParams) -> DegradeState:
    if s.mode == FAILSAFE:
        if not h.all_ok:
            return DegradeState(FAILSAFE)
        good = s.good_s + Ts_s
        return DegradeState(NORMAL) if good >= p.recover_s - 1e-12 else DegradeState(FAILSAFE, good_s=good)
    if h.all_ok:
        return DegradeState(NORMAL)
    bridge = s.bridge_s + Ts_s           # NORMAL holds bridge_s 0
    if bridge > bound_s(h, p) + 1e-12:
        return DegradeState(FAILSAFE)
    return DegradeState(BRIDGE, bridge)


@record
class StuckState:
    last: float | None = None
    repeats: int = 0
    stuck: bool = False
    speed_at_freeze: float = 0.0


def stuck_step(s: StuckState, value: float, speed_mps: float, p: DegradeParams) -> StuckState:
    """A new frame's value. Zero is not 'stuck': a locked wheel reads 0 rad/s, honestly. A
    value repeated while the car's estimated speed barely changed is not stuck either: a
    coasting wheel can read the same quantised value for many frames. Stuck is a frozen
    reading while the car demonstrably slowed (or sped up)."""
    if value == s.last and value > 0.0:
        repeats, start = s.repeats + 1, s.speed_at_freeze
    else:
        repeats, start = 0, speed_mps
    moved = abs(speed_mps - start) >= p.stuck_min_change_mps
    stuck = repeats >= p.stuck_frames and speed_mps > p.stuck_min_speed_mps and moved
    return StuckState(value, repeats, stuck, start)
