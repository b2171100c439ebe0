"""Sensors: the true state plus the active sensor faults. Quantisation and saturation are
the DBC's (the codec rounds and clips), so the values here are the analogue readings."""

from __future__ import annotations

from abs_common.records import record

from .faults import FaultVector
from .physics import PlantParams, PlantState


@record
class Measurements:
    omega_radps: float
    V_mps: float
    T_h_nm: float
    T_m_nm: float
    soc: float


def measure(s: PlantState, f: FaultVector, p: PlantParams) -> Measurements:
    return Measurements(s.omega_radps + f.wheel_speed_sensor, s.V_mps + f.vehicle_speed_sensor,
                        s.T_h_nm, s.T_m_nm, p.soc)
