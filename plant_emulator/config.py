"""What the plant needs to play one stop: its parameters, the road under the wheel, the faults.

The bench's scenario schema (abs_bench.scenario) builds a :class:`PlantConfig`; the plant
itself never reads a scenario file's structure.
"""

from __future__ import annotations

from dataclasses import replace

from abs_common.records import record

from .faults import Fault
from .physics import PlantParams, TyreParams


@record
class RoadSegment:
    """The road from ``at_s`` (time) or ``at_m`` (distance) on; the first segment has neither."""
    tyre: TyreParams
    at_s: float | None = None
    at_m: float | None = None

    def begins_by(self, t_s: float, x_m: float) -> bool:
        if self.at_s is not None:
            return t_s >= self.at_s
        if self.at_m is not None:
            return x_m >= self.at_m
        return True


@record
class PlantConfig:
    params: PlantParams
    initial_speed_mps: float = 16.7
    duration_s: float = 5.0
    end_speed_mps: float = 0.3
    driver_demand_nm: float = 1500.0
    faults: tuple[Fault, ...] = ()
    road: tuple[RoadSegment, ...] = ()     # empty: params.tyre all the way

    def params_at(self, t_s: float, x_m: float) -> PlantParams:
        """The plant parameters with the tyre of the road under the wheel."""
        tyre = self.params.tyre
        for segment in self.road:
            if segment.begins_by(t_s, x_m):
                tyre = segment.tyre
        if tyre is self.params.tyre or tyre == self.params.tyre:
            return self.params
        return replace(self.params, tyre=tyre)
