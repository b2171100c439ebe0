"""The ECU's clock schedule is time-triggered: it handles frames only at its releases, takes
everything that arrived, uses no wheel speed older than Ts, and locks its release phase to
the sensors' arrivals. Also the receive FIFO for interfaces that parse at read time."""

import time

import can
import pytest

from abs_common.codec import Codec
from abs_common.rxfifo import RxFifo
from ecu.node import EcuNode
from ecu.params import EcuParams
from testkeys import TEST_KEY as KEY, synchronise

TS = 0.002


class SimClock:
    """The ECU's clock as a number the test sets (EcuNode.clock: perf_counter, time,
    monotonic), so a release runs at exactly the time the schedule gave it, or later by a
    stall the test chooses: the schedule's logic, free of this machine's load."""

    def __init__(self) -> None:
        self.now = 0.0

    def perf_counter(self) -> float:
        return self.now

    time = monotonic = perf_counter


class ScriptedBus(can.BusABC):
    """A bus whose frames 'arrive' on a schedule: a cycle of sensor frames every Ts, stamped
    with their arrival, queued until read. It records every recv call (clock time, timeout)."""

    def __init__(self, codec: Codec, clock: SimClock, offset_s: float, late_every: int = 0) -> None:
        super().__init__(channel="scripted")
        self.channel_info = "scripted"
        self.queues_arrivals = True       # like a socket: queued, stamped with arrival
        self.codec, self.clock = codec, clock
        self.offset_s, self.late_every = offset_s, late_every
        self.k = 0
        self.queue: list[can.Message] = []
        self.calls: list[tuple[float, float | None]] = []
        self.sent: list[float] = []

    def _arrive(self) -> None:
        """Every cycle whose arrival time has passed joins the queue (one in ``late_every``
        comes 1.5 Ts late)."""
        now = self.clock.time()
        while True:
            due = self.offset_s + self.k * TS
            if self.late_every and self.k % self.late_every == 0:
                due += 1.5 * TS
            if due > now:
                return
            V = 20.0 - 0.01 * self.k
            for name, values in (("VehicleSpeed", {"VehicleSpeed": V}),
                                 ("BrakeFeedback", {"HydraulicTorque": 300.0, "MotorTorque": 100.0}),
                                 ("VehicleStatus", {"StateOfCharge": 0.5, "DriverBrakeDemand": 1500.0}),
                                 ("WheelSpeed", {"WheelOmega": V * 0.92 / 0.33})):
                msg = self.codec.encode(name, values, self.k)
                msg.timestamp = due
                self.queue.append(msg)
            self.k += 1

    def _recv_internal(self, timeout):
        self.calls.append((self.clock.now, timeout))
        self._arrive()
        return (self.queue.pop(0) if self.queue else None), False

    def send(self, msg, timeout=None):
        if msg.arbitration_id == self.codec.frames["TorqueCommand"].frame_id:
            self.sent.append(self.clock.now)


def run_releases(offset_s: float, seconds: float, late_every: int = 0,
                 stalls: dict[int, float] | None = None):
    """The clock schedule's releases (ecu.schedule.ClockSchedule.releases, the generator the
    wall-clock loop and virtual real time both run) for ``seconds``, each run at its release
    time or, for release i in ``stalls``, that many seconds late. Returns the node, the bus and
    the times the releases ran."""
    clock = SimClock()
    bus = ScriptedBus(Codec(key=KEY), clock, offset_s, late_every)
    node = EcuNode(bus, bus.codec, EcuParams(controller="aftsmc", Ts_s=TS))
    node.clock = clock
    synchronise(node)
    node.idle(clock.now)
    releases = node.start_clock_schedule().releases(lambda: False, first_release=TS)
    release, ran = next(releases), []
    for i in range(round(seconds / TS)):
        clock.now = release + (stalls or {}).get(i, 0.0)
        ran.append(clock.now)
        release = releases.send(None)
    bus.shutdown()
    return node, bus, ran


def test_frames_are_handled_only_at_the_releases_and_all_of_them():
    # release 150 runs 5 ms late (the ECU was preempted): its backlog is taken then, none lost
    node, bus, ran = run_releases(0.0013, 0.6, stalls={150: 0.005})
    timing = node.timing()
    # no read ever waits: the ECU waits for its release, not for frames
    assert bus.calls and all(timeout == 0.0 for _, timeout in bus.calls)
    # every read is at a release, and every release reads until it finds none
    assert {t for t, _ in bus.calls} == set(ran)
    assert timing["frames_per_release"]["n"] == len(ran)
    # every cycle's frames were taken, and used: one step (one command) per release
    assert node.stats.received == 4 * bus.k and node.stats.rejected == 0
    assert len(bus.sent) == timing["steps"] >= len(ran) - 3
    assert timing["frames_per_release"]["p50"] == 4
    assert timing["frames_per_release"]["max"] >= 8        # the stall's backlog, at once
    assert timing["deadline_misses"] >= 1                  # and the stall said so


@pytest.mark.parametrize("offset_s", [0.0001, 0.0009, 0.0017])
def test_the_release_locks_a_quarter_period_after_the_sensors_whatever_their_phase(offset_s):
    node, bus, ran = run_releases(offset_s, 0.5)
    timing = node.timing()
    age = timing["data_age_s"]
    assert timing["rephases"] >= 1 and timing["data_age_from"] == ""   # no wall-clock loop
    assert age["p50"] == pytest.approx(node.schedule.phase * TS, abs=0.05 * TS)
    assert timing["stale_steps"] <= 1 and age["max"] <= TS + 1e-9


def test_a_wheel_speed_older_than_one_period_is_not_used():
    # one cycle in 20 arrives 1.5 Ts late and holds the next behind it (a bus delivers in
    # order): two releases find only an older cycle's frame, older than Ts; those steps run
    # on prediction and are counted, and no other is
    node, bus, ran = run_releases(0.0005, 0.8, late_every=20)
    timing = node.timing()
    late_cycles = bus.k // 20
    assert late_cycles >= 10
    assert 2 * late_cycles - 2 <= timing["stale_steps"] <= 2 * late_cycles
    assert timing["data_age_s"]["max"] > TS          # reported as it was, not hidden


def test_the_receive_fifo_queues_frames_with_their_arrival_and_never_waits():
    channel = f"fifo-{time.monotonic_ns()}"
    bus, peer = (can.Bus(interface="virtual", channel=channel) for _ in range(2))
    fifo = RxFifo(bus)
    try:
        t0 = time.perf_counter()
        assert fifo.get() is None and time.perf_counter() - t0 < 0.01
        before = time.time()
        for i in range(50):
            peer.send(can.Message(arbitration_id=0x110, data=bytes([i]) * 8, is_extended_id=False))
        deadline = time.monotonic() + 5
        while len(fifo.frames) < 50 and time.monotonic() < deadline:
            time.sleep(0.01)
        got = [fifo.get() for _ in range(50)]
        assert [m.data[0] for m in got] == list(range(50))          # in arrival order
        assert all(before <= m.timestamp <= time.time() for m in got)
        assert fifo.get() is None
    finally:
        fifo.close()
        bus.shutdown()
        peer.shutdown()


def test_a_failing_interface_does_not_kill_the_fifo():
    class Broken(can.BusABC):
        def __init__(self):
            super().__init__(channel="broken")
            self.calls = 0

        def _recv_internal(self, timeout):
            self.calls += 1
            raise can.CanOperationError("adapter unplugged")

        def send(self, msg, timeout=None):
            pass

    bus = Broken()
    fifo = RxFifo(bus)
    time.sleep(0.1)
    assert fifo._thread.is_alive() and fifo.errors >= 2 and fifo.get() is None
    fifo.close()
    bus.shutdown()
    assert not fifo._thread.is_alive()
