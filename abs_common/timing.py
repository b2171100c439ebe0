"""Real-time helpers: a sleep-then-spin wait and allocation-free timing recorders."""

from __future__ import annotations

import contextlib
import gc
import mmap
import time
from collections.abc import Callable

import numpy as np

# How long a lockstep plant waits for the command answering each tick before it applies the
# newest late one (or falls back to base braking); shorter when bus faults drop commands on
# purpose, so that a run with many of them does not crawl
LOCKSTEP_TIMEOUT_S = 0.25
LOCKSTEP_TIMEOUT_BUS_FAULTS_S = 0.05


def wait_until(deadline: float, spin_s: float, receive: Callable[[float], None]) -> None:
    """Return at ``deadline`` (time.perf_counter seconds), serving ``receive(timeout)``
    meanwhile: it may block up to ``timeout`` while the deadline is more than ``spin_s``
    away, then it is called with 0 (poll) in a spin until the deadline. Sleeping in the
    kernel is cheap but wakes late; the spin makes the last ``spin_s`` exact."""
    while True:
        remaining = deadline - time.perf_counter()
        if remaining <= 0.0:
            return
        receive(remaining - spin_s if remaining > spin_s else 0.0)


def sleep_until(deadline: float, spin_s: float, share: bool = False) -> None:
    """Return at ``deadline`` (time.perf_counter seconds) doing nothing else: sleep in the
    kernel until ``spin_s`` before it, then spin. The time-triggered ECU waits for its release
    with this, and the benchmark's bare loop is exactly this (benchmarks/bench_realtime.py).
    ``share``: another thread of this process must run meanwhile (a receive FIFO's reader):
    the spin gives up the interpreter lock each turn (a pure spin holds it for the whole
    switch interval, 5 ms, and the reader's frames came a cycle or more late)."""
    remaining = deadline - time.perf_counter()
    if remaining > spin_s:
        time.sleep(remaining - spin_s)
    if share:
        while time.perf_counter() < deadline:
            time.sleep(0)
    else:
        while time.perf_counter() < deadline:
            pass


@contextlib.contextmanager
def no_cyclic_gc():
    """Python's cyclic garbage collector off for a node's loop: its pauses grow with the heap
    (a plant holding thousands of trace rows stalled for milliseconds, so its real-time frames
    left late) and the loops make no reference cycles (reference counting still frees
    everything). What the heap holds is collected first (objects frozen by
    :func:`freeze_process` are not scanned again: a campaign worker's runs do not pay a
    full collection each); on exit the collector is back on. A caller that turned the
    collector off itself owns it: nothing is collected here (a campaign worker collects
    between its runs, when the last run's objects are garbage and the next one's not yet
    made, instead of scanning the nodes it has just built: abs_bench.campaign)."""
    enabled = gc.isenabled()
    if enabled:
        gc.collect()
        gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def freeze_process() -> None:
    """Collect, then move every object alive now (the imported modules, the parsed DBC) out of
    the cyclic collector's reach for good: a worker that runs many runs calls it once, so
    each run's collection scans only what that run made (about 25 ms a run saved here)."""
    gc.collect()
    gc.freeze()


class Recorder:
    """Fixed-capacity ring of float samples; appending allocates nothing. The ring is an
    anonymous memory map: the kernel gives its pages zeroed as they are first written, so a
    ring of 4 MB costs 35 us to make, not the 0.7 ms of zero-filling it (a campaign's short
    runs make two a run)."""

    def __init__(self, capacity: int = 1 << 19) -> None:
        self.values = memoryview(mmap.mmap(-1, 8 * capacity)).cast("d")
        self.capacity = capacity
        self.count = 0

    def add(self, value: float) -> None:
        self.values[self.count % self.capacity] = value
        self.count += 1

    def summary(self, center: float | None = None) -> dict:
        """n, p50, p99 and max of the samples, or of their distance from ``center``."""
        n = min(self.count, self.capacity)
        if n == 0:
            return {"n": 0, "p50": None, "p99": None, "max": None}
        data = np.frombuffer(self.values, dtype=float, count=n)
        if center is not None:
            data = np.abs(data - center)
        return {"n": self.count, "p50": float(np.median(data)), "p99": float(np.percentile(data, 99)),
                "max": float(data.max())}
