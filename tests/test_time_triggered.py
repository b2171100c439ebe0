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


class ScriptedBus(can.BusABC):
    """A bus whose frames 'arrive' on a schedule: a cycle of sensor frames every Ts, stamped
    with their arrival, queued until read. It records every recv call and its timeout."""

    def __init__(self, codec: Codec, offset_s: float, late_every: int = 0) -> None:
        super().__init__(channel="scripted")
        self.channel_info = "scripted"
        self.queues_arrivals = True       # like a socket: queued, stamped with arrival
        self.codec, self.offset_s, self.late_every = codec, offset_s, late_every
        self.t0 = None                    # the schedule starts at the first read
        self.k = 0
        self.queue: list[can.Message] = []
        self.calls: list[tuple[float, float | None]] = []   # (perf_counter, timeout)
        self.sent: list[float] = []

    def _arrive(self) -> None:
        """Every cycle whose arrival time has passed joins the queue (one in ``late_every``
        comes 1.5 Ts late)."""
        now = time.time()
        if self.t0 is None:
            self.t0 = now
        while True:
            due = self.t0 + self.offset_s + self.k * TS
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
        self.calls.append((time.perf_counter(), timeout))
        self._arrive()
        return (self.queue.pop(0) if self.queue else None), False

    def send(self, msg, timeout=None):
        if msg.arbitration_id == self.codec.frames["TorqueCommand"].frame_id:
            self.sent.append(time.perf_counter())

    def shutdown(self):
        super().shutdown()


def run_clock(bus: ScriptedBus, seconds: float) -> EcuNode:
    """The clock loop for ``seconds`` worth of releases (counted from its first: its start-up
    garbage collection can take a while in a big test process)."""
    node = EcuNode(bus, bus.codec, EcuParams(controller="aftsmc", Ts_s=TS))
    synchronise(node)
    releases = iter(range(round(seconds / TS)))
    node.run_clock(lambda: next(releases, None) is None, spin_s=0.0005)
    return node


@pytest.mark.timing
def test_frames_are_handled_only_at_the_releases_and_all_of_them():
    codec = Codec(key=KEY)
    bus = ScriptedBus(codec, offset_s=0.0013)
    node = run_clock(bus, 0.6)
    bus.shutdown()
    timing = node.timing()
    # no read ever waits: the ECU waits for its release, not for frames
    assert all(timeout == 0.0 for _, timeout in bus.calls)
    # reads come in bursts, one per release (the burst ends with the read that finds none); a
    # release late after a stall can run into the next one's burst on a loaded machine
    bursts = 1 + sum(1 for (a, _), (b, _) in zip(bus.calls, bus.calls[1:]) if b - a > 0.5 * TS)
    releases = timing["frames_per_release"]["n"]
    assert abs(bursts - releases) <= 0.05 * releases + 2
    # every cycle's frames were taken, and used: one step (one command) per release
    assert node.stats.received >= 4 * (bus.k - 2) and node.stats.rejected == 0
    assert timing["steps"] >= 0.9 * releases and len(bus.sent) == timing["steps"]
    assert timing["frames_per_release"]["p50"] == 4


@pytest.mark.timing
def test_the_release_locks_a_quarter_period_after_the_sensors_whatever_their_phase():
    for offset in (0.0001, 0.0009, 0.0017):
        bus = ScriptedBus(Codec(key=KEY), offset_s=offset)
        node = run_clock(bus, 0.5)
        bus.shutdown()
        timing = node.timing()
        age = timing["data_age_s"]
        assert timing["rephases"] >= 1 and timing["data_age_from"] == "arrival"
        assert age["p50"] == pytest.approx(node.schedule.phase * TS, abs=0.2 * TS), offset
        assert timing["stale_steps"] <= 0.05 * timing["steps"]    # a stall on a loaded machine


@pytest.mark.timing
def test_a_wheel_speed_older_than_one_period_is_not_used():
    # one cycle in 20 arrives 1.5 Ts late: its release finds only the previous cycle's frame,
    # now older than Ts; that step runs on prediction and is counted
    bus = ScriptedBus(Codec(key=KEY), offset_s=0.0005, late_every=20)
    node = run_clock(bus, 0.8)
    bus.shutdown()
    timing = node.timing()
    late_cycles = bus.k // 20
    assert late_cycles >= 10
    # at most twice the late cycles, and the 5 % of steps a stall on a loaded machine can add
    # (as above; a fresh-clone CI run counted 44 against 2 x 20 + 3)
    assert 0.5 * late_cycles <= timing["stale_steps"] <= 2 * late_cycles + 0.05 * timing["steps"] + 3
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
