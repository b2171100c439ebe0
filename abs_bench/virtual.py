"""Virtual real time: the clock schedule in simulated time, deterministic, in one process.

A scenario's ``[timing]`` table with ``schedule = "clock"`` runs the ECU as it runs against
real hardware (ecu.node, the clock schedule: a release every Ts on its own clock, the frames
that have arrived by then, one step, its command applied by the plant at its next tick) and
the plant as in real time (plant_emulator.node.Realtime: a tick every Ts, the latest command
received before it), on a simulated clock instead of the wall clock:

* the plant's frames of tick k leave at k Ts plus a seeded uniform jitter (``sensor_jitter_us``,
  one draw per tick, as ``abs-plant --send-jitter-us`` does) and arrive ``bus_latency_us``
  later; the ECU's frames arrive ``bus_latency_us`` after its release (its compute time is 0);
* the ECU's clock runs ``ecu_drift_ppm`` fast or slow and its first release is at
  ``ecu_phase_us``; its release phase then locks to the sensors as on the wall clock;
* ``[[bus_fault]]`` rules act between the two ends, in the same rules engine the gateway
  node runs (abs_bench.injector), on the frames in the order they leave;
* ``[[timing.stall]]`` stops a node for a while: an ECU release or a plant tick due inside
  it happens at its end (the ECU then skips the releases it missed, the plant catches up
  tick by tick), so the plant's command deadline, base braking and the ECU's resume behave
  as after a real stall.

Same nodes, codec, gates, freshness and control step as every other run: only time is
simulated, so a run is the same bit for bit whatever the machine is doing, at lockstep speed.
"""

from __future__ import annotations

import heapq
import itertools
import random
from collections.abc import Callable

import can

from plant_emulator.node import PlantNode

US = 1e-6


class Wire:
    """Both ends of one simulated bus segment: each frame is delivered at its arrival time,
    in arrival order, to the other end. ``ends[0]`` is the ECU's, ``ends[1]`` the plant's."""

    def __init__(self, injector=None) -> None:
        self.now = 0.0
        self.injector = injector              # abs_bench.injector.Injector, or None
        self.ends = (End(self, 0), End(self, 1))
        self._seq = itertools.count()

    def deliver(self, to: int, arrival: float, msg: can.Message) -> None:
        end = self.ends[to]
        heapq.heappush(end.queue, (arrival, next(self._seq), can.Message(
            arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
            data=bytes(msg.data), dlc=msg.dlc, timestamp=end.stamp(arrival))))


class End(can.BusABC):
    """One node's view of the wire: ``send`` puts a frame on it, arriving ``delay(now)``
    later at the other end; ``recv`` takes what has arrived by ``wire.now`` (never waits),
    stamped with its arrival on this node's clock (``stamp``)."""

    def __init__(self, wire: Wire, side: int) -> None:
        self.wire, self.side = wire, side
        self.queue: list[tuple[float, int, can.Message]] = []
        self.delay: Callable[[float], float] = lambda now: 0.0
        self.stamp: Callable[[float], float] = lambda t: t
        self.queues_arrivals = True           # stamped with arrival, like a socket
        super().__init__(channel=f"virtual-{side}")
        self.channel_info = f"virtual time, end {side}"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        arrival = self.wire.now + self.delay(self.wire.now)
        injector = self.wire.injector
        if injector is None:
            self.wire.deliver(1 - self.side, arrival, msg)
            return
        # the fault-injecting gateway between the segments, as abs_bench.gateway: its rules
        # engine on every frame, in order (a delayed frame leaves with a later one)
        for where, frame in injector.process(msg, "to_plant" if self.side == 0 else "to_ecu"):
            self.wire.deliver(1 if where == "to_plant" else 0, arrival, frame)
            injector.stats.forwarded[where] += 1

    def _recv_internal(self, timeout):
        if self.queue and self.queue[0][0] <= self.wire.now + 1e-12:
            return heapq.heappop(self.queue)[2], False
        return None, False


class EcuClock:
    """The ECU's own clock in simulated time: ``1 + drift`` seconds per simulated second."""

    def __init__(self, wire: Wire, drift_ppm: float) -> None:
        self.wire, self.rate = wire, 1.0 + drift_ppm * US

    def at(self, t: float) -> float:
        return t * self.rate

    def sim(self, ecu_t: float) -> float:
        return ecu_t / self.rate

    def perf_counter(self) -> float:
        return self.at(self.wire.now)

    time = monotonic = perf_counter


def stalled_until(stalls, node: str, t: float) -> float:
    """When a node due at ``t`` actually runs: the end of a stall covering ``t``, else ``t``."""
    for s in stalls:
        if s.node == node and s.at_s <= t < s.at_s + s.duration_ms * 1e-3:
            t = s.at_s + s.duration_ms * 1e-3
    return t


class VirtualClock:
    """The plant's driver (as plant_emulator.node's Lockstep and Realtime): ticks in
    simulated time, with the ECU's releases run in between, in time order."""

    def __init__(self, timing, ecu, wire: Wire, Ts_s: float) -> None:
        self.timing, self.ecu, self.wire, self.Ts = timing, ecu, wire, Ts_s
        self.rng = random.Random(f"timing:{timing.seed}")
        self.clock = EcuClock(wire, timing.ecu_drift_ppm)
        ecu.clock = self.clock                           # from the handshake on
        latency = timing.bus_latency_us * US
        ecu_end, plant_end = wire.ends
        ecu_end.stamp = self.clock.at                    # what the ECU reads: its own clock
        ecu_end.delay = lambda now: latency              # its command: compute time 0
        plant_end.delay = lambda now: self._jitter + latency
        self._jitter = 0.0
        self.releases = None
        self.next_release: float | None = None
        self.tick_t = 0.0
        self.latest, self.new = None, False

    # the freshness handshake before the run, in simulated time too (1 ms a turn)
    def pump(self) -> None:
        self.wire.now += 1e-3
        self._deliver_all()

    def _deliver_all(self) -> None:
        batch = []
        while (msg := self.wire.ends[0].recv(0.0)) is not None:
            batch.append(msg)
        now = self.clock.perf_counter()
        self.ecu.handle_batch(batch, now)
        self.ecu.idle(now)

    def start(self, node: PlantNode) -> None:
        # tick 0 comes after the handshake, on the same simulated clock (it never goes back)
        self.t0 = self.wire.now + 1e-3
        self.tick_t = self.t0
        first = self.t0 + self.timing.ecu_phase_us * US
        self.releases = self.ecu.start_clock_schedule().releases(lambda: False,
                                                                 first_release=self.clock.at(first))
        self.next_release = self.clock.sim(next(self.releases))

    def _run_ecu_until(self, t: float) -> None:
        """Every release that runs before ``t``, in order. A stalled one runs at its stall's end,
        once the plant's frames sent before then are on the wire: it takes the stall's backlog,
        as on the wall clock (run at the plant's next tick instead, it saw none of it, and the
        catch-up release after it the whole)."""
        while self.next_release is not None:
            when = self.t0 + stalled_until(self.timing.stall, "ecu", self.next_release - self.t0)
            if when >= t:
                break
            self.wire.now = max(when, self.wire.now)
            self.next_release = self.clock.sim(self.releases.send(None))

    def _tick_time(self, k: int) -> float:
        return max(self.t0 + stalled_until(self.timing.stall, "plant", k * self.Ts), self.tick_t)

    def arrivals(self, node: PlantNode, k: int) -> list[tuple[float, dict]]:
        """The commands that arrived at the plant since tick k - 1, with when (s after it):
        the ECU's releases before tick k run first (they need only frames already sent)."""
        t = self._tick_time(k)
        self._run_ecu_until(t)
        end, out = self.wire.ends[1], []
        while end.queue and end.queue[0][0] <= t + 1e-12:
            self.wire.now = end.queue[0][0]
            while (decoded := node.receive(0.0)) is not None:
                self.latest, self.new = decoded.values, True
                out.append((self.wire.now - self.tick_t, decoded.values))
        self.wire.now = t
        return out

    def exchange(self, node: PlantNode, k: int, counter: int, send) -> dict | None:
        t = self._tick_time(k)
        self._run_ecu_until(t)
        self.wire.now = self.tick_t = t
        while (decoded := node.receive(0.0)) is not None:
            self.latest, self.new = decoded.values, True
        values, self.new = (self.latest if self.new else None), False
        jitter = self.timing.sensor_jitter_us * US
        self._jitter = self.rng.uniform(0.0, jitter) if jitter > 0.0 else 0.0
        send()
        return values

    def after(self, node: PlantNode, k: int) -> None:
        pass
