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
is, and abs_bench.report.results.read_trace reads either. Columnar instead, where asked
(``--trace-format``):

* ``npz``: trace.npz, one float64 array per column, named as trace.csv's header
  (``numpy.load(path)["V_mps"]``: about the size of trace.csv.gz, loaded without parsing text);
* ``mf4``: ASAM MDF 4.10, which measurement and CAN tools open (asammdf, CANape, vSignalyzer):
  trace.mf4, one channel per trace.csv column against t_s, with the unit its name ends in, and
  bus.mf4, the bus log as ASAM CAN bus logging in python-can's MF4Writer layout (its MF4Reader,
  ``can.LogReader``, reads it back). Both by asammdf, the ``mf4`` extra
  (``pip install 'abs-sim[mf4]'``).
"""

from __future__ import annotations

import csv
import gzip
import heapq
import io
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from abs_common.errors import ConfigError

KEEP = ("all", "worst", "failed", "none")
AUTO_ALL_UP_TO = 100           # campaigns up to this many runs keep everything by default
WORST = 20
BULKY = ("trace.csv", "bus.asc")
TRACE_FORMATS = ("csv", "npz", "mf4")
STORED_AS = (*BULKY, *(f"{name}.gz" for name in BULKY), "trace.npz", "trace.mf4", "bus.mf4")   # what a run may hold of them
# a trace column's unit, by how its name ends (the names carry SI units: V_mps, T_m_nm)
UNITS = (("_mps", "m/s"), ("_radps", "rad/s"), ("_nm", "N*m"), ("_m", "m"), ("_s", "s"))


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

    def floor(self) -> float:
        """The distance ratio at or below which a run that needs no keeping (completed and
        stopped) is not kept, from now to the campaign's end: the lowest of a full ``worst``
        (it only rises), +inf where only such runs are never kept (``failed``), -inf while
        any may be. A pool's workers read it before they send a recording back
        (Prepare.worker_files): one the store would not keep stays in the worker."""
        if self.keep == "failed" or self.keep == "none":
            return math.inf
        if self.keep == "worst" and len(self._heap) >= self.worst:
            return self._heap[0][0]
        return -math.inf

    def admit(self, key: str, result: dict, files: dict) -> tuple[dict, list[str]]:
        """The files to store for this run, and the runs whose bulky files go now."""
        keep, evict = self._decide(key, result)
        files = dict(files)
        recording = files.pop("recording", None)       # an in-process run's, in memory
        if files.pop("recording_left", False) and keep:
            raise RuntimeError(f"campaign: run {key}'s recording was left in its worker, "
                               "below the floor, yet the store keeps it")
        if recording is not None and keep:
            files.update(written(recording, self.trace_format))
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

    def worker_files(self, files: dict, recording, floor: float = -math.inf) -> dict:
        """A worker's files to send back, its recording (if any) handled as ``action`` says.
        ``floor`` (Storage.floor, as the campaign last shared it): a deferred recording of a
        run at or below it is not sent (``recording_left``), since the store would not keep
        it; pickling it here and unpickling it in the campaign cost about 3 ms a 2 s run."""
        if recording is None or self.action == "drop":
            return files
        if self.action == "defer":
            if floor > -math.inf:
                result = json.loads(files["result.json"])
                if not _needs_keeping(result) and float(result["distance_ratio"]) <= floor:
                    return {**files, "recording_left": True}
            return {**files, "recording": recording}
        return as_stored({**files, **written(recording, self.trace_format)}, self.trace_format,
                         self.compress)


def as_stored(files: dict, trace_format: str, compress: bool) -> dict:
    """``files`` with trace.csv and bus.asc as stored: trace.npz or compressed."""
    out = {}
    for name, content in files.items():
        if name in BULKY:
            if name == "trace.csv" and trace_format == "npz":
                out["trace.npz"] = trace_npz(content)
                continue
            if trace_format == "mf4":
                out["trace.mf4" if name == "trace.csv" else "bus.mf4"] = \
                    trace_mf4(content) if name == "trace.csv" else bus_log_mf4(asc_frames(content))
                continue
            if compress:
                data = content.encode() if isinstance(content, str) else content
                out[name + ".gz"] = gzip.compress(data, compresslevel=6, mtime=0)
                continue
        out[name] = content
    return out


def written(recording, trace_format: str = "csv") -> dict:
    """trace.csv and bus.asc of a plant_emulator.node.Recording, as the plant writes them; for
    ``mf4``, bus.mf4 from the frames themselves instead of the ASC text."""
    from plant_emulator.node import bus_log_text, trace_text

    bus = {"bus.mf4": bus_log_mf4(recording.frames)} if trace_format == "mf4" else \
        {"bus.asc": bus_log_text(recording.frames)}
    return {"trace.csv": trace_text(recording.rows), **bus}


def drop(runs: Path, key: str) -> None:
    """A run's trace and bus log go; its result.json and scenario stay."""
    for name in STORED_AS:
        try:
            (runs / key / name).unlink()
        except FileNotFoundError:
            pass


def trace_table(text: str | bytes):
    """trace.csv's text as (header, float64 array of its rows); a row cut short by a dying
    process ends it, as read_trace reads the text."""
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
    return header, np.array(whole, dtype=np.float64).reshape(len(whole), len(header))


def trace_npz(text: str | bytes) -> bytes:
    """trace.csv's text as an .npz: one float64 array per column, in the header's order."""
    import numpy as np

    header, table = trace_table(text)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **{name: table[:, i] for i, name in enumerate(header)})
    return buffer.getvalue()


def unit_of(column: str) -> str:
    return next((unit for suffix, unit in UNITS if column.endswith(suffix)), "")


def require(trace_format: str) -> None:
    """ConfigError if this format's writer is not installed."""
    if trace_format == "mf4":
        _asammdf()


def _asammdf():
    try:
        import asammdf
    except ImportError:
        raise ConfigError("--trace-format mf4 needs asammdf: pip install 'abs-sim[mf4]'") from None
    return asammdf


def trace_mf4(text: str | bytes) -> bytes:
    """trace.csv's text as MDF 4.10: one channel per column against t_s (the master), with
    its unit; deflate-compressed."""
    import numpy as np

    asammdf = _asammdf()
    header, table = trace_table(text)
    t = table[:, header.index("t_s")] if "t_s" in header else np.arange(len(table), dtype=float)
    signals = [asammdf.Signal(table[:, i], t, name=name, unit=unit_of(name))
               for i, name in enumerate(header) if name != "t_s"]
    mdf = asammdf.MDF(version="4.10")
    if signals:                     # an empty trace.csv (a run that died at once): no channel
        mdf.append(signals, comment="abs-sim trace (trace.csv's columns)")
    buffer = io.BytesIO()
    mdf.save(buffer, compression=2)
    mdf.close()
    return buffer.getvalue()


def asc_frames(text: str | bytes) -> list[tuple]:
    """bus.asc's frames as plant_emulator.node.Recording holds them: (timestamp, ID, extended,
    DLC, data, is_rx, error, remote), the timestamps absolute (the header's date on)."""
    import can

    if isinstance(text, bytes):
        text = text.decode()
    with can.ASCReader(io.StringIO(text), relative_timestamp=False) as reader:
        return [(m.timestamp, m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data), m.is_rx,
                 m.is_error_frame, m.is_remote_frame) for m in reader]


def bus_log_mf4(frames: list[tuple]) -> bytes:
    """Frames (as Recording holds them) as MDF 4.10 CAN bus logging, the layout python-can's
    MF4Writer writes and its MF4Reader reads (its record types, its three channel groups),
    with the measurement's start at the first frame. Written at once: MF4Writer appends a data
    block per frame, 0.15 ms each, 0.7 s for a 2 s stop's 4,400 frames."""
    import datetime

    import numpy as np
    from asammdf.blocks.v4_blocks import SourceInformation
    from asammdf.blocks.v4_constants import BUS_TYPE_CAN, SOURCE_BUS
    from can.io.mf4 import ERR_DTYPE, RTR_DTYPE, STD_DTYPE

    asammdf = _asammdf()
    start = min((f[0] for f in frames), default=0.0)
    mdf = asammdf.MDF(version="4.10")
    mdf.header.start_time = datetime.datetime.fromtimestamp(start, datetime.timezone.utc)
    source = SourceInformation(source_type=SOURCE_BUS, bus_type=BUS_TYPE_CAN)
    for group, dtype, wanted in (("CAN_DataFrame", STD_DTYPE, lambda f: not f[6] and not f[7]),
                                 ("CAN_ErrorFrame", ERR_DTYPE, lambda f: f[6]),
                                 ("CAN_RemoteFrame", RTR_DTYPE, lambda f: f[7] and not f[6])):
        chosen = [f for f in frames if wanted(f)]
        records = np.zeros(len(chosen), dtype=dtype)
        columns = list(zip(*chosen)) or [()] * 8
        records[f"{group}.ID"] = columns[1]
        records[f"{group}.IDE"] = columns[2]
        records[f"{group}.DLC"] = columns[3]
        records[f"{group}.DataLength"] = [len(data) for data in columns[4]]
        records[f"{group}.Dir"] = [0 if is_rx else 1 for is_rx in columns[5]]
        if f"{group}.DataBytes" in dtype.names and chosen:
            padded = b"".join(bytes(data).ljust(64, b"\0")[:64] for data in columns[4])
            records[f"{group}.DataBytes"] = np.frombuffer(padded, dtype=np.uint8).reshape(len(chosen), 64)
        stamps = np.array(columns[0], dtype="<f8") - start
        mdf.append(asammdf.Signal(name=group, samples=records, timestamps=stamps, source=source))
    buffer = io.BytesIO()
    mdf.save(buffer, compression=2)
    mdf.close()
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
