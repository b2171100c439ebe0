"""The ECU's clock schedule: a time-triggered task at Ts on the node's own clock, like an
AUTOSAR OS task (``abs-ecu --schedule clock``; ``abs-sim run --realtime``; the virtual real
time of abs_bench.virtual runs the same generator on a simulated clock).

Between releases it waits (sleep, then spin) and handles no frame. At each release it
drains what has arrived (non-blocking, within ``drain_budget`` of a period: a flood cannot
take the step's time), runs every frame through the node's receive path in arrival order,
steps on the latest data and sends. Frames wait where the interface keeps them: in the
kernel, stamped with their arrival (udp_loopback, SocketCAN), or, for interfaces that parse
at read time (slcan, serial) or stamp on another host's clock (socketcand), in a receive
FIFO thread that only queues and stamps them (abs_common.rxfifo).

Data age is the release time less the arrival of the newest WheelSpeed frame; a wheel speed
older than one Ts is not used (that step the observers predict; counted as
``stale_steps``). The release phase follows the sensor frames: it locks once at ``phase`` x
Ts after their arrival, then tracks with corrections of at most ``phase_trim_s`` a period (a
clock-drift allowance, far below the jitter budget), so data age stays near ``phase`` x Ts
and away from the one-Ts limit. It measures compute time, period jitter, deadline misses
(the command left after the end of its period) and data age. It steps only while data is
younger than ``stale_s`` (10 Ts, at least 20 ms); older, it sends nothing (the plant's own
command timeout takes over).

The control step is the frame schedule's (ecu.core): what differs is only the instant a step
computes for and the measurements' age in plant cycles (ecu.frames.step_instant).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import can

from abs_common.busopen import socket_queued
from abs_common.rxfifo import RxFifo
from abs_common.timing import Recorder, no_cyclic_gc, sleep_until

if TYPE_CHECKING:
    from .node import EcuNode


class ClockSchedule:
    """The clock schedule of one node, and its timing figures (:meth:`timing`)."""

    def __init__(self, node: EcuNode) -> None:
        self.node = node
        Ts, tune = node.params.Ts_s, node.params.node      # ecu.params.NodeParams
        self.phase = tune.release_phase
        self.phase_trim_s = tune.phase_trim_s
        self.drain_budget = tune.drain_budget
        self.stale_s = max(tune.stale_cycles * Ts, tune.stale_min_s)
        self.compute_s = Recorder()      # release to command sent
        self.period_s = Recorder()       # release to release
        self.data_age_s = Recorder()     # WheelSpeed arrival to release
        self.drained = Recorder()        # frames taken per release
        self.drain_s = Recorder()        # release to every frame checked
        self.deadline_misses = 0
        self.skipped_releases = 0
        self.data_age_from = ""          # who stamped the arrivals
        self.stale_steps = 0             # steps on prediction, no wheel speed younger than Ts
        self.drain_overruns = 0          # releases whose drain hit its time budget
        self.rephases = 0                # release phase (re)locked to the sensors

    def run(self, should_stop, spin_s: float) -> None:
        """On the wall clock until ``should_stop()``."""
        node = self.node
        node.idle(node.clock.monotonic())
        # the cyclic collector's pauses are pure jitter here (abs_common.timing.no_cyclic_gc)
        with no_cyclic_gc():
            # frames stamped with their arrival: by the kernel, or by the receive FIFO's thread
            fifo = None if socket_queued(node.bus) else RxFifo(node.bus)
            self.data_age_from = "arrival" if fifo is None else "receive FIFO"
            # with a reader thread on this process's CPU the wait must leave it the CPU: spin
            # at most a tenth of a period (sleep the rest), giving up the lock each turn
            if fifo is not None:
                spin_s = min(spin_s, 0.1 * node.params.Ts_s)
            try:
                for release in self.releases(should_stop, fifo=fifo):
                    # no frame is handled while waiting; the FIFO's reader thread keeps reading
                    sleep_until(release, spin_s, share=fifo is not None)
            finally:
                if fifo is not None:
                    fifo.close()

    def _drain(self, now: float, budget_end: float, fifo: RxFifo | None, wall: float) -> int:
        """Take every frame the interface (or its receive FIFO) has queued, without waiting,
        until the queue is empty or the budget is spent (the rest waits for the next release).
        A sensor frame that arrived longer ago than ``stale_s`` (the backlog of a stall: the
        process was stopped or descheduled) is dropped unread, counted ``stale``: no step is
        computed on it, and the freshest data are reached at once."""
        node = self.node
        taken = 0
        while True:
            try:
                msg = fifo.get() if fifo is not None else node.bus.recv(timeout=0.0)
            except can.CanError as error:      # counted, never fatal to the loop
                node.receive_failed(error)
                return taken
            if msg is None:
                return taken
            if wall - msg.timestamp > self.stale_s and msg.arbitration_id in node.sensor_ids:
                node.stats.reject("stale")
            else:
                node.handle(msg, now, trigger=False)
            taken += 1
            if node.clock.perf_counter() > budget_end:
                self.drain_overruns += 1
                return taken

    def releases(self, should_stop, fifo: RxFifo | None = None, first_release: float | None = None):
        """The schedule as a generator on the node's clock: it yields each release time and
        is resumed once that time has come (:meth:`run` waits on the wall clock,
        abs_bench.virtual on a simulated one: the same schedule either way)."""
        node = self.node
        clock, Ts = node.clock, node.params.Ts_s
        release = clock.perf_counter() + Ts if first_release is None else first_release
        previous = None
        locked, off_phase = False, 0
        while not should_stop():
            yield release
            start = clock.perf_counter()
            wall, now = clock.time(), clock.monotonic()
            ws_before = node.last_ws_stamp
            self.drained.add(self._drain(now, start + self.drain_budget * Ts, fifo, wall))
            self.drain_s.add(clock.perf_counter() - start)
            age = wall - node.last_ws_stamp     # release to the newest wheel speed's arrival
            node.ws_current = age <= Ts
            node.release_age_s = age            # when this release's request will act
            active = now - node.last_ws_wall <= self.stale_s
            if active:
                node.service(now)
                if node.safe_step():
                    sent = clock.perf_counter()
                    self.compute_s.add(sent - start)
                    self.data_age_s.add(age)
                    self.stale_steps += not node.ws_current
                    if previous is not None:
                        self.period_s.add(start - previous)
                    if sent > release + Ts:
                        self.deadline_misses += 1
                    node.serve_tester(clock.monotonic())   # a tester's requests, after the step
                previous = start
            else:
                previous = None
                node.idle(now)
            node.print_status(now)
            release += Ts
            if node.last_ws_stamp != ws_before:
                # the release phase: lock at phase x Ts after the sensors' arrival, then trim
                error = age - self.phase * Ts
                off_phase = off_phase + 1 if abs(error) > 0.25 * Ts else 0
                if not locked or off_phase >= 5:
                    release = start - age + self.phase * Ts + Ts
                    locked, off_phase, previous = True, 0, None   # no period across a jump
                    self.rephases += 1
                else:
                    release -= min(max(0.02 * error, -self.phase_trim_s), self.phase_trim_s)
            behind = clock.perf_counter() - release
            if behind > Ts:                     # overran whole periods: skip, and say so
                missed = int(behind // Ts)
                self.skipped_releases += missed
                self.deadline_misses += missed if active else 0
                release += missed * Ts

    def timing(self) -> dict:
        """Timing figures, in seconds."""
        Ts = self.node.params.Ts_s
        return {"Ts_s": Ts, "steps": self.compute_s.count, "compute_s": self.compute_s.summary(),
                "drain_s": self.drain_s.summary(),
                "period_s": self.period_s.summary(), "period_jitter_s": self.period_s.summary(center=Ts),
                "data_age_s": self.data_age_s.summary(),
                "data_age_from": self.data_age_from,
                "stale_steps": self.stale_steps, "deadline_misses": self.deadline_misses,
                "skipped_releases": self.skipped_releases, "rephases": self.rephases,
                "same_cycle_releases": self.node.same_cycle_releases,
                "frames_per_release": self.drained.summary(), "drain_overruns": self.drain_overruns}
