"""What the plant needs to play one stop: its parameters, the road under the wheel, the faults.

The bench's scenario schema (abs_bench.scenario) builds a :class:`PlantConfig`; the plant
itself never reads a scenario file's structure.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Final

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
        return _with_tyre(self.params, tyre)


# (params, tyre, params with that tyre) by id(tyre): the plant asks every cycle, and a new
# PlantParams each time a road changed cost 7.7 us a cycle compiled; an equal tyre that is
# another object (the scenario builds the road's and the car's apart) cost a dataclass __eq__
_WITH_TYRE: Final[dict[int, tuple[PlantParams, TyreParams, PlantParams]]] = {}


def _with_tyre(p: PlantParams, tyre: TyreParams) -> PlantParams:
    """``p`` with ``tyre`` (``p`` itself if it has that tyre), made once per pair."""
    if tyre is p.tyre:
        return p
    hit = _WITH_TYRE.get(id(tyre))
    if hit is None or hit[0] is not p or hit[1] is not tyre:
        if len(_WITH_TYRE) > 16:
            _WITH_TYRE.clear()
        hit = _WITH_TYRE[id(tyre)] = (p, tyre, p if tyre == p.tyre else replace(p, tyre=tyre))
    return hit[2]
