"""Diagnostic trouble codes, pure: what each monitor sees this step, and the DTC memory that
debounces it into ISO 14229-1 status bits (the catalogue, dbc/dtcs.toml, says which monitor,
threshold, debounce and healing each DTC has).

Debounce is counter-based, as AUTOSAR's Dem does it: a failing step counts up (from 0 if the
counter was passing), a passing step counts down (from 0 if it was failing); ``fail_ms`` of
failing sets testFailed, ``pass_ms`` of passing clears it, ``heal_ms`` of passing clears
warningIndicatorRequested. An operation cycle is a drive (:func:`new_cycle`); pending clears
after a cycle that completed the test without a failure. Clearing (:func:`cleared`) leaves
testNotCompletedSinceLastClear and testNotCompletedThisOperationCycle.

No bus and no clock: ecu.node gathers the observations and passes the time in.
"""

from __future__ import annotations

from dataclasses import field, replace
from typing import Any, Callable, Final

from abs_common.contract import ECU_MODES, mode_number
from abs_common.diagnostics import (CLEARED, CONFIRMED, FAILED_SINCE_CLEAR, NOT_COMPLETED_SINCE_CLEAR,
                                    NOT_COMPLETED_THIS_CYCLE, PENDING, TEST_FAILED,
                                    TEST_FAILED_THIS_CYCLE, WARNING_INDICATOR, Catalogue)
from abs_common.records import record

FAILED_BITS: Final = TEST_FAILED | TEST_FAILED_THIS_CYCLE | PENDING | CONFIRMED | FAILED_SINCE_CLEAR | WARNING_INDICATOR
COMPLETED: Final = ~(NOT_COMPLETED_SINCE_CLEAR | NOT_COMPLETED_THIS_CYCLE) & 0xFF
AUTH_REASONS: Final = ("bad_mac", "replayed", "unsynchronised")


@record
class Observations:
    """What the monitors look at in one control step."""
    estimates: Any                    # ecu.core.EcuOutputs: the fault estimates by field name
    usable: dict[str, bool]           # each sensor frame usable (receive gate)
    stuck: dict[str, bool]            # ... its value frozen (ecu.degrade)
    implausible: dict[str, bool]      # ... failed the plausibility check since the last step
    auth_failed: bool                 # a frame failed SecOC since the last step
    mode: int                         # EcuMode
    moving: bool                      # the car above standstill: the estimate tests run
    drive_s: float = 0.0              # time since the drive began (enable_after_ms)
    mass_at_bound: bool = False       # the mass estimate pinned at a bound of its range


@record
class Limits:
    """A DTC's debounce in control steps."""
    fail: int
    passing: int
    heal: int


@record
class Record:
    status: int = CLEARED
    counter: int = 0                   # > 0 failing steps, < 0 passing steps
    occurrences: int = 0               # times testFailed was set since the last clear
    cycles_since_failed: int = 0       # operation cycles since the last failed one (aging)
    first_failed_s: float | None = None   # drive time of the first testFailed since the clear
    last_failed_s: float | None = None
    healed_s: float | None = None      # drive time testFailed last cleared
    snapshot: tuple | None = None      # the snapshot DIDs' values at first detection


@record
class Memory:
    records: tuple[Record, ...]
    cycle: int = 0                     # operation cycles (drives) since the ECU started


# what a DTC's monitor looks at (abs_common.diagnostics.MONITORS)
_ESTIMATE: Final = 0
_MASS_BOUND: Final = 1
_STUCK: Final = 2
_IMPLAUSIBLE: Final = 3
_LOST: Final = 4
_AUTHENTICATION: Final = 5
_MODE: Final = 6
_KINDS: Final = {"estimate": _ESTIMATE, "mass_bound": _MASS_BOUND, "stuck": _STUCK,
                 "implausible": _IMPLAUSIBLE, "lost": _LOST, "authentication": _AUTHENTICATION,
                 "mode": _MODE}


@record
class Test:
    """One DTC's monitor, read from its catalogue entry (:func:`result` runs it)."""
    kind: int                       # _ESTIMATE ... _MODE
    signal: str = ""                # estimate: the EcuOutputs field it tests
    threshold: float = 0.0          # ... against |that| > this
    enable_s: float = 0.0           # estimate, mass_bound: run from this drive time on
    above_mps: float = 0.0          # ... and above this estimated speed
    frame: str = ""                 # stuck, implausible, lost: the sensor frame
    modes: frozenset[int] = frozenset()     # mode: the EcuModes that fail it


@record
class Monitors:
    """The catalogue, compiled for one Ts: what each DTC tests, and its debounce."""
    catalogue: Catalogue
    limits: tuple[Limits, ...]
    tests: tuple[Test, ...] = field(repr=False)


def compile_monitors(catalogue: Catalogue, Ts_s: float) -> Monitors:
    def steps(ms: int) -> int:
        return max(1, round(ms * 1e-3 / Ts_s))

    limits, tests = [], []
    for d in catalogue.dtc:
        limits.append(Limits(steps(d.fail_ms), steps(d.pass_ms), steps(max(d.heal_ms, d.pass_ms))))
        tests.append(_test(d))
    return Monitors(catalogue, tuple(limits), tuple(tests))


def _test(d) -> Test:
    kind = _KINDS[d.monitor]
    if kind == _ESTIMATE or kind == _MASS_BOUND:
        return Test(kind, d.signal or "", float(d.threshold or 0.0), d.enable_after_ms * 1e-3 - 1e-9,
                    d.enable_above_mps)
    if kind == _MODE:
        return Test(kind, modes=frozenset(mode_number(m, ECU_MODES) for m in d.modes))
    return Test(kind, frame=d.frame or "")     # a frame's three monitors name it


def result(t: Test, o: Observations) -> bool | None:
    """A monitor's test this step: failing, passing, or None (not run: not enabled)."""
    kind = t.kind
    if kind == _ESTIMATE or kind == _MASS_BOUND:
        if not (o.moving and o.drive_s >= t.enable_s and o.estimates.V_hat_mps > t.above_mps):
            return None
        if kind == _MASS_BOUND:
            return o.mass_at_bound
        return abs(getattr(o.estimates, t.signal)) > t.threshold
    if kind == _STUCK:
        return o.stuck.get(t.frame, False)
    if kind == _IMPLAUSIBLE:
        return o.implausible.get(t.frame, False)
    if kind == _LOST:
        return not o.usable.get(t.frame, True)
    if kind == _AUTHENTICATION:
        return o.auth_failed
    return o.mode in t.modes


def new_memory(monitors: Monitors) -> Memory:
    return Memory(tuple(Record() for _ in monitors.limits))


def step(memory: Memory, monitors: Monitors, o: Observations, t_s: float,
         snapshot: Callable[[], tuple]) -> Memory:
    """One control step's tests into the memory. ``snapshot()`` is called only when a DTC is
    first detected since its last clear."""
    records = memory.records
    changed: list[Record] | None = None
    tests = monitors.tests
    for i in range(len(tests)):
        failing = result(tests[i], o)
        if failing is None:
            continue
        record = records[i]
        if not failing and record.counter == -1 and not record.status:
            continue                                   # the steady state: passed, nothing to heal
        new = _debounce(record, monitors.limits[i], failing, t_s, snapshot)
        if new is not record:
            if changed is None:
                changed = list(records)
            changed[i] = new
    return memory if changed is None else Memory(tuple(changed), memory.cycle)


def _debounce(r: Record, lim: Limits, failing: bool, t_s: float, snapshot) -> Record:
    status = r.status & COMPLETED
    if failing:
        counter = min(max(r.counter, 0) + 1, lim.fail)
        if counter >= lim.fail:
            if not r.status & TEST_FAILED:          # testFailed set: one occurrence
                return replace(r, status=status | FAILED_BITS, counter=counter,
                               occurrences=min(r.occurrences + 1, 255),
                               first_failed_s=r.first_failed_s if r.first_failed_s is not None else t_s,
                               last_failed_s=t_s, cycles_since_failed=0,
                               snapshot=r.snapshot if r.snapshot is not None else snapshot())
            status |= FAILED_BITS
    elif not r.status & (TEST_FAILED | WARNING_INDICATOR):
        counter = -1                                # passing, nothing to heal: no count kept
    else:
        counter = max(min(r.counter, 0) - 1, -lim.heal)
        if r.status & TEST_FAILED and -counter >= lim.passing:
            return replace(r, status=status & ~TEST_FAILED, counter=counter, healed_s=t_s)
        if -counter >= lim.heal:
            status &= ~WARNING_INDICATOR
    if status == r.status and counter == r.counter:
        return r
    return counted(r, status, counter)


def counted(r: Record, status: int, counter: int) -> Record:
    """``replace(r, status=status, counter=counter)``, built directly: a debouncing DTC changes
    its record every step, and ``dataclasses.replace`` is a Python call (tests/test_diagnostics.py holds
    the two equal on a record with every field set)."""
    return Record(status, counter, r.occurrences, r.cycles_since_failed, r.first_failed_s,
                  r.last_failed_s, r.healed_s, r.snapshot)


def new_cycle(memory: Memory) -> Memory:
    """A new operation cycle (a drive): pending clears where the last cycle completed the test
    without a failure; testFailedThisOperationCycle clears; the test is not completed yet."""
    records = []
    for r in memory.records:
        status = r.status
        failed = status & TEST_FAILED_THIS_CYCLE
        completed = not status & NOT_COMPLETED_THIS_CYCLE
        if completed and not failed:
            status &= ~PENDING
        aging = 0 if failed else min(r.cycles_since_failed + 1, 255)
        records.append(replace(r, status=(status & ~TEST_FAILED_THIS_CYCLE) | NOT_COMPLETED_THIS_CYCLE,
                               counter=0, cycles_since_failed=aging))
    return Memory(tuple(records), memory.cycle + 1)


def cleared(memory: Memory) -> Memory:
    """ClearDiagnosticInformation: every DTC as never tested."""
    return Memory(tuple(Record() for _ in memory.records), memory.cycle)


def report(memory: Memory, monitors: Monitors) -> list[dict]:
    """The memory as result.json lists it: every DTC that failed since its last clear."""
    found = []
    for d, r in zip(monitors.catalogue.dtc, memory.records):
        if r.status & FAILED_SINCE_CLEAR:
            found.append({"code": d.code, "name": d.name, "status": r.status,
                          "occurrences": r.occurrences, "first_failed_s": r.first_failed_s,
                          "last_failed_s": r.last_failed_s, "healed_s": r.healed_s,
                          "test_failed": bool(r.status & TEST_FAILED),
                          "snapshot": dict(zip(monitors.catalogue.snapshot.dids, r.snapshot or ()))})
    return found
