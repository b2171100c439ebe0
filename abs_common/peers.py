"""The processes a lockstep wait is for, and whether any of them is still working.

A lockstep plant waits for the command answering each cycle and gives up after
``--lockstep-timeout``: a bus fault dropped the frame the ECU steps on, and no answer comes.
Measured on the wall clock, that timeout also fires when the answer is only slow: the ECU or
the gateway between them was descheduled on a loaded machine (or stopped, or swapped out), the
command arrives after the plant has moved on, and one run differs from the next.

With its peers named (``abs-plant --lockstep-peers PID,...``; the harness names the ECU and
the gateway it starts) the plant counts the timeout only over time in which every thread of
every peer sleeps (Linux states S and I, or gone). A peer that runs, waits for a CPU (R), is
in the kernel (D) or is stopped (T) holds the count: the answer may still come, however long
that takes, so whether a cycle times out depends on the frames alone. The nodes sleep only on
their sockets while they wait (the ECU's frame schedule, the gateway's select), and a frame
wakes its receiver before the sender's send returns, so "every peer asleep and no command
queued" means none is coming. The plant's ``silent_abort_s`` (an ECU that never answers)
bounds the wait on the wall clock: after it, the whole wait counts.

Where ``/proc`` has no task states (not Linux), :func:`watch` returns None and the timeout is
wall-clock time, as without peers.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Final

# /proc/PID/task/TID/stat's state: S asleep (interruptible), I an idle kernel thread; Z, X
# gone. Anything else (R running or runnable, D in the kernel, T/t stopped, W paging) may
# still send the answer
IDLE_STATES = frozenset(b"SIZX")
PROC = Path("/proc")
# how often a waiting plant looks at its peers (only while no command has come: an answer in
# time costs nothing)
PEER_SLICE_S: Final = 0.002


class Peers:
    """``busy()``: True while any thread of any of ``pids`` is not asleep."""

    def __init__(self, pids: tuple[int, ...]) -> None:
        self.pids = pids

    def busy(self) -> bool:
        for pid in self.pids:
            try:
                tids = os.listdir(f"/proc/{pid}/task")
            except OSError:            # gone: it sends nothing more
                continue
            for tid in tids:
                try:
                    with open(f"/proc/{pid}/task/{tid}/stat", "rb") as f:
                        stat = f.read()
                except OSError:
                    continue
                # "pid (comm) S ...": comm may hold spaces and parentheses, the state follows
                # the last ")"
                end = stat.rfind(b")")
                if end >= 0 and end + 2 < len(stat) and stat[end + 2] not in IDLE_STATES:
                    return True
        return False


def watch(pids: tuple[int, ...]) -> Peers | None:
    """A watch on ``pids``, or None where this system has no per-thread states to read."""
    if not pids or not (PROC / str(os.getpid()) / "task").is_dir():
        return None
    return Peers(pids)


def parse_pids(text: str) -> tuple[int, ...]:
    """``"123,456"`` -> (123, 456); ValueError naming the bad item."""
    pids = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        if not item.isdigit() or int(item) <= 0:
            raise ValueError(f"{item!r} is not a process id")
        pids.append(int(item))
    return tuple(pids)
