"""What a campaign keeps of each run (``abs-sim campaign --keep``).

result.json and scenario.toml are always kept: runs.csv, the report and resuming need nothing
else, and the scenario reproduces the run (``abs-sim run runs/<key>/scenario.toml``). The
trace and the bus log, about a megabyte a run, are kept

* ``all``: for every run;
* ``worst``: for the ``worst`` runs with the highest distance ratio, and every run that failed
  or did not stop (the default for campaigns of more than ``AUTO_ALL_UP_TO`` runs);
* ``failed``: only for the runs that failed or did not stop;
* ``none``: for no run.

Kept files are gzip-compressed (trace.csv.gz, bus.asc.gz): python-can reads a .asc.gz as it
is, and abs_bench.report.results.read_trace reads either. ``--trace-format npz`` keeps the
trace columnar instead: trace.npz, one float64 array per column, named as trace.csv's header
(``numpy.load(path)["V_mps"]``: about the size of trace.csv.gz, loaded without parsing text).
"""

from __future__ import annotations

import csv
import gzip
import heapq
import io
import os
from dataclasses import dataclass, field
from pathlib import Path

KEEP = ("all", "worst", "failed", "none")
AUTO_ALL_UP_TO = 100           # campaigns up to this many runs keep everything by default
WORST = 20
BULKY = ("trace.csv", "bus.asc")
TRACE_FORMATS = ("csv", "npz")
STORED_AS = (*BULKY, *(f"{name}.gz" for name in BULKY), "trace.npz")   # what a run may hold of them


def policy(keep: str | None, runs: int) -> str:
    return keep or ("all" if runs <= AUTO_ALL_UP_TO else "worst")


def _needs_keeping(result: dict) -> bool:
    return result.get("status") != "completed" or result.get("verdict") == "not-stopped" \
        or not isinstance(result.get("distance_ratio"), (int, float))


@dataclass
class Storage:
    keep: str
    worst: int = WORST
    compress: bool = True
    trace_format: str = "csv"
    _heap: list = field(default_factory=list)      # (ratio, key): the kept worst, lowest first

    def in_worker(self) -> "Prepare":
        """What a worker does with its run's trace and bus log before it sends them back:
        with ``all`` it knows they are kept, and writes them as stored (in parallel, not in
        the campaign's one process); with ``none`` it sends none; else it sends the
        in-memory recording, written here only if the run is kept."""
        return Prepare("write" if self.keep == "all" else "drop" if self.keep == "none" else "defer",
                       self.trace_format, self.compress)

    def admit(self, key: str, result: dict, files: dict) -> tuple[dict, list[str]]:
        """The files to store for this run, and the runs whose bulky files go now."""
        keep, evict = self._decide(key, result)
        files = dict(files)
        recording = files.pop("recording", None)       # an in-process run's, in memory
        if recording is not None and keep:
            files.update(written(recording))
        out = {name: content for name, content in files.items() if keep or name not in STORED_AS}
        return as_stored(out, self.trace_format, self.compress), evict

    def _decide(self, key: str, result: dict) -> tuple[bool, list[str]]:
        if self.keep == "none":
            return False, []
        if self.keep == "all" or _needs_keeping(result):
            return True, []
        if self.keep != "worst":
            return False, []
        ratio = float(result["distance_ratio"])
        if len(self._heap) < self.worst:
            heapq.heappush(self._heap, (ratio, key))
            return True, []
        if ratio <= self._heap[0][0]:
            return False, []
        _, out = heapq.heapreplace(self._heap, (ratio, key))
        return True, [out]

    def seen(self, key: str, result: dict, folder: Path) -> None:
        """A run reused from an earlier campaign: it takes its place among the worst if its
        files are there."""
        if self.keep == "worst" and not _needs_keeping(result) and \
                any((folder / n).exists() for n in STORED_AS):
            ratio = float(result["distance_ratio"])
            if len(self._heap) < self.worst:
                heapq.heappush(self._heap, (ratio, key))
            elif ratio > self._heap[0][0]:
                _, out = heapq.heapreplace(self._heap, (ratio, key))
                drop(folder.parent, out)
            else:
                drop(folder.parent, key)


@dataclass(frozen=True)
class Prepare:
    """How a run's trace and bus log are stored (Storage.in_worker)."""
    action: str              # write | drop | defer
    trace_format: str = "csv"
    compress: bool = True

    def worker_files(self, files: dict, recording) -> dict:
        """A worker's files to send back, its recording (if any) handled as ``action`` says."""
        if recording is None or self.action == "drop":
            return files
        if self.action == "defer":
            return {**files, "recording": recording}
        return as_stored({**files, **written(recording)}, self.trace_format, self.compress)


def as_stored(files: dict, trace_format: str, compress: bool) -> dict:
    """``files`` with trace.csv and bus.asc as stored: trace.npz or compressed."""
    out = {}
    for name, content in files.items():
        if name in BULKY:
            if name == "trace.csv" and trace_format == "npz":
                out["trace.npz"] = trace_npz(content)
                continue
            if compress:
                data = content.encode() if isinstance(content, str) else content
                out[name + ".gz"] = gzip.compress(data, compresslevel=6, mtime=0)
                continue
        out[name] = content
    return out


def written(recording) -> dict[str, str]:
    """trace.csv and bus.asc of a plant_emulator.node.Recording, as the plant writes them."""
    from plant_emulator.node import bus_log_text, trace_text

    return {"trace.csv": trace_text(recording.rows), "bus.asc": bus_log_text(recording.frames)}


def drop(runs: Path, key: str) -> None:
    """A run's trace and bus log go; its result.json and scenario stay."""
    for name in STORED_AS:
        try:
            (runs / key / name).unlink()
        except FileNotFoundError:
            pass


def trace_npz(text: str | bytes) -> bytes:
    """trace.csv's text as an .npz: one float64 array per column, in the header's order (a
    row cut short by a dying process ends it, as read_trace reads the text)."""
    import numpy as np

    if isinstance(text, bytes):
        text = text.decode()
    rows = list(csv.reader(io.StringIO(text)))
    header, body = (rows[0], rows[1:]) if rows else ([], [])
    whole = []
    for r in body:
        if len(r) != len(header):
            break
        whole.append(r)
    table = np.array(whole, dtype=np.float64).reshape(len(whole), len(header))
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **{name: table[:, i] for i, name in enumerate(header)})
    return buffer.getvalue()


def folder_size(path: Path) -> int:
    total = 0
    for root, _, names in os.walk(path):
        for name in names:
            try:
                total += os.lstat(os.path.join(root, name)).st_size
            except OSError:
                pass
    return total


def human(size: int) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if size < 1000 or unit == "GB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1000
    return f"{size:.1f} GB"
