"""One lockstep run with the plant and the ECU in one process, on an in-process bus.

The same nodes (:class:`ecu.node.EcuNode`, :class:`plant_emulator.node.PlantNode`), the same
codec, frames, receive gates and lockstep protocol as the two-process run: only the transport
and the scheduling differ. The plant's lockstep driver calls ``pump`` after sending each
cycle's sensor frames; the pump lets the ECU take every frame waiting on its bus (and, with
``[[bus_fault]]`` rules, moves frames through the fault-injecting gateway's rules engine in
arrival order, as the gateway node does). ``tests/test_campaign.py`` checks that trace.csv
and result.json are identical to the two-process run's. For sweeps where process start-up
dominates (a campaign's ``--in-process``).
"""

from __future__ import annotations

import collections
import itertools
import os
import time
from pathlib import Path

import can

from abs_common.codec import Codec
from abs_common.secoc import new_key
from ecu.node import EcuNode
from ecu.params import EcuParams, from_settings
from plant_emulator.node import Lockstep, PlantNode, Recording

from . import virtual
from .injector import Injector
from .plant import plant_result, prepare_out
from .report import fdi, results
from .scenario import Scenario

_channels = itertools.count()


_segments: dict[str, list] = {}


class LocalBus(can.BusABC):
    """python-can's ``virtual`` bus for one thread: every frame sent reaches the other buses
    of the segment stamped with the wall clock at sending, as ``virtual`` does, but without
    its deep copy and locked queues (a third of an in-process run's bus time). Where one other
    bus listens (a node's segment), it gets the very frame sent, stamped as received: no node
    here changes a frame after sending it or after receiving it (the codec builds a new one for
    each send, the bus logs and the fault injector copy what they keep or change), and
    building a copy was a twentieth of an in-process run. With more listeners, each gets a copy."""

    def __init__(self, segment: str) -> None:
        self.name = segment
        self.segment = _segments.setdefault(segment, [])
        self.queue: collections.deque = collections.deque()
        self.segment.append(self)
        super().__init__(channel=segment)
        self.channel_info = f"in-process segment {segment}"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        stamp = time.time()
        segment = self.segment
        if len(segment) == 2 and self in segment:      # one listener: the frame itself
            msg.timestamp, msg.channel, msg.is_rx = stamp, self.name, True
            (segment[1] if segment[0] is self else segment[0]).queue.append(msg)
            return
        for bus in segment:
            if bus is self:
                continue
            bus.queue.append(can.Message(
                timestamp=stamp, arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=bytes(msg.data),
                channel=self.name, is_rx=True, check=False))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # one thread: nothing can arrive while waiting, so never wait (no filters are set)
        return self.queue.popleft() if self.queue else None

    def _recv_internal(self, timeout):
        return (self.queue.popleft() if self.queue else None), False

    def shutdown(self) -> None:
        if self in self.segment:
            self.segment.remove(self)
            if not self.segment:
                _segments.pop(self.name, None)
        super().shutdown()


def _virtual(channel: str) -> can.BusABC:
    return LocalBus(channel)


def ecu_params(sc: Scenario, controller: str, codec: Codec, schedule: str = "frame") -> EcuParams:
    """What ``abs-ecu`` builds from the flags the harness passes (ecu.params.from_settings)."""
    return from_settings(codec, controller, sc.slip_setpoint, sc.controller.k, sc.controller.epsilon,
                         schedule)


def run(sc: Scenario, controller: str, out: Path, dbc: str | None = None, seed: int = 0,
        key: bytes | None = None, recording: Recording | None = None) -> dict:
    """One run in this process: lockstep, or with ``[timing] schedule = "clock"`` the clock
    schedule in simulated time (abs_bench.virtual). ``recording``: the trace and the bus log
    kept there instead of written to ``out`` (which gets result.json)."""
    if sc.timing.schedule == "clock":
        return run_virtual(sc, controller, out, dbc, key, recording)
    return run_lockstep(sc, controller, out, dbc, seed, key, recording)


def run_virtual(sc: Scenario, controller: str, out: Path, dbc: str | None = None,
                key: bytes | None = None, recording: Recording | None = None) -> dict:
    """The clock schedule in simulated time: deterministic, at lockstep speed."""
    codec = Codec(dbc, key=key or new_key())
    prepare_out(out)
    injector = Injector(sc.bus_faults, codec, sc.timing.seed) if sc.bus_faults else None
    wire = virtual.Wire(injector)
    ecu_bus, plant_bus = wire.ends
    ecu = EcuNode(ecu_bus, codec, ecu_params(sc, controller, codec, "clock"))
    driver = virtual.VirtualClock(sc.timing, ecu, wire, codec.cycle_s("WheelSpeed"))
    node = PlantNode(plant_bus, codec, sc.plant_config(), out, flood_bound_s=None,   # one thread
                     recording=recording)
    status, reason = "completed", None
    try:
        node.run(driver)
    except Exception as error:          # recorded, never lost: the campaign goes on
        status, reason = "failed", f"{type(error).__name__}: {error}"
    finally:
        for end in wire.ends:
            end.shutdown()
    result = plant_result(sc, node, codec, False, status, reason)
    result["mode"] = "virtual-clock"
    result["timing"] = {"schedule": "clock", **{k: getattr(sc.timing, k) for k in (
        "ecu_phase_us", "ecu_drift_ppm", "sensor_jitter_us", "bus_latency_us", "seed")},
        "stalls": len(sc.timing.stall), "ecu": ecu.timing()}
    result["nodes"]["ecu"] = {k: v for k, v in ecu.stats.as_dict().items()}
    result["diagnostics"] = ecu.diagnostics()
    result["fault_detection"] = fdi.score(sc, result["diagnostics"], node.trace.columns())
    if injector is not None:
        result["nodes"]["injector"] = injector.summary()
    result["ecu_params"] = {"command_delay_cycles": ecu.params.command_delay_cycles,
                            "command_timing": ecu.params.command_timing}
    results.name_controller(result, controller)
    results.write(out / "result.json", result)
    return result


def run_lockstep(sc: Scenario, controller: str, out: Path, dbc: str | None = None, seed: int = 0,
                 key: bytes | None = None, recording: Recording | None = None) -> dict:
    """Run ``sc`` with ``controller``; write result.json, trace.csv and bus.asc to ``out``.
    ``key``: the SecOC key (default a fresh one per run, as the harness gives its nodes)."""
    codec = Codec(dbc, key=key or new_key())
    prepare_out(out)
    tag = f"abs-inproc-{os.getpid()}-{next(_channels)}"
    ecu_bus = _virtual(f"{tag}-ecu")
    plant_bus = _virtual(f"{tag}-plant") if sc.bus_faults else None
    plant_side = plant_bus or _virtual(f"{tag}-ecu")
    gw_ecu = _virtual(f"{tag}-ecu") if sc.bus_faults else None
    injector = Injector(sc.bus_faults, codec, seed) if sc.bus_faults else None
    ecu = EcuNode(ecu_bus, codec, ecu_params(sc, controller, codec))
    ecu.idle(time.monotonic())

    def ecu_take() -> None:
        batch = []
        while (msg := ecu_bus.recv(0.0)) is not None:
            batch.append(msg)
        ecu.handle_batch(batch, time.monotonic())     # as the node's own receive loop does
        ecu.idle(time.monotonic())

    def forward(source: can.BusABC, direction: str) -> None:
        """The gateway's loop body: every frame waiting on one side, through the rules."""
        while (msg := source.recv(0.0)) is not None:
            for where, frame in injector.process(msg, direction):
                (gw_ecu if where == "to_ecu" else plant_gw).send(frame)
                injector.stats.forwarded[where] += 1

    if injector is not None:
        plant_gw = _virtual(f"{tag}-plant")

        def pump() -> None:
            forward(plant_gw, "to_ecu")
            ecu_take()
            forward(gw_ecu, "to_plant")
    else:
        pump = ecu_take

    node = PlantNode(plant_side, codec, sc.plant_config(), out, flood_bound_s=None,  # one thread
                     recording=recording)
    status, reason = "completed", None
    try:
        node.run(Lockstep(0.0, pump=pump))
    except Exception as error:          # recorded, never lost: the campaign goes on
        status, reason = "failed", f"{type(error).__name__}: {error}"
    finally:
        ecu.shutdown_command()
        if injector is not None:
            forward(gw_ecu, "to_plant")
        for bus in {id(b): b for b in (ecu_bus, plant_side, gw_ecu,
                                       plant_gw if injector is not None else None) if b}.values():
            bus.shutdown()
    result = plant_result(sc, node, codec, False, status, reason)
    result["nodes"]["ecu"] = {k: v for k, v in ecu.stats.as_dict().items()}
    result["diagnostics"] = ecu.diagnostics()
    result["fault_detection"] = fdi.score(sc, result["diagnostics"], node.trace.columns())
    if injector is not None:
        result["nodes"]["injector"] = injector.summary()
    results.name_controller(result, controller)
    results.write(out / "result.json", result)
    return result
