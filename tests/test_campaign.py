"""Campaigns: the product of the axes runs, resumes, records failures, and gives the same
runs.csv on the local pool, in one process and on a Dask cluster; an in-process run is the
two-process lockstep run, byte for byte."""

import csv
import io
import json
import signal
import subprocess
import sys
import time

import pytest

from abs_bench import campaign, inprocess, scenario
from abs_bench.report.results import deterministic_part
from abs_bench.runner import RunRequest, run_one
from abs_common.codec import Codec
from abs_common.errors import ConfigError

pytestmark = pytest.mark.process

SMALL = """
name = "small"
base = "paper-fig8"
controllers = ["smc", "aftsmc"]
[axes]
"vehicle.initial_speed_mps" = [10.0, 14.0]
"fault[0].value" = { start = -100.0, stop = -300.0, num = 2 }
"""


def _rows(path):
    with open(path, newline="") as f:
        return sorted(csv.DictReader(f), key=lambda r: r["key"])


@pytest.fixture
def small(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


def test_small_campaign_completes_and_a_rerun_executes_nothing(tmp_path, small):
    out = tmp_path / "out"
    first = campaign.run_campaign(str(small), out, workers=2, in_process=True, progress=False)
    assert (first.total, first.executed, first.reused, first.failed) == (8, 8, 0, 0)
    assert first.line().startswith("8 runs: 8 executed, 0 reused, 0 failed")
    rows = _rows(out / "runs.csv")
    assert len(rows) == 8 and {r["controller"] for r in rows} == {"smc", "aftsmc"}
    assert all(r["verdict"] == "stopped" and float(r["distance_ratio"]) < 1.05
               for r in rows if r["controller"] == "aftsmc")
    assert all(r["verdict"] == "not-stopped" for r in rows if r["controller"] == "smc")
    assert first.not_stopped == 4 and first.exit_code == 3      # the SMC does not stop: said
    report = (out / "report.md").read_text()
    assert "## Worst runs" in report and "abs-sim run " in report and "did not stop" in report
    assert (out / "ratio_vehicle_initial_speed_mps.png").read_bytes()[:4] == b"\x89PNG"
    again = campaign.run_campaign(str(small), out, workers=2, in_process=True, progress=False)
    assert (again.executed, again.reused) == (0, 8)
    assert _rows(out / "runs.csv") == rows


def test_every_run_is_validated_before_the_first_starts(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.replace("[10.0, 14.0]", "[10.0, 99.0]"))
    with pytest.raises(ConfigError) as info:
        campaign.load(str(bad), Codec())
    text = str(info.value)
    assert str(bad) in text and "vehicle.initial_speed_mps = 99.0" in text
    bad.write_text(SMALL.replace('"fault[0].value"', '"fault[5].value"'))
    with pytest.raises(ConfigError, match="no fault.5."):
        campaign.load(str(bad), Codec())
    assert not (tmp_path / "out").exists()


def test_a_failing_run_is_recorded_and_the_campaign_goes_on(tmp_path, small, monkeypatch):
    real = inprocess.run

    def sometimes(sc, controller, out, dbc=None, **kw):
        if controller == "smc" and sc.vehicle.initial_speed_mps == 14.0:
            raise RuntimeError("injected failure")
        return real(sc, controller, out, dbc, **kw)

    monkeypatch.setattr(inprocess, "run", sometimes)
    out = tmp_path / "out"
    summary = campaign.run_campaign(str(small), out, workers=1, in_process=True, progress=False)
    assert (summary.executed, summary.failed) == (8, 2) and summary.exit_code == 1
    failed = [r for r in _rows(out / "runs.csv") if r["status"] == "failed"]
    assert len(failed) == 2 and all("injected failure" in r["reason"] for r in failed)
    assert "injected failure" in (out / "report.md").read_text()
    monkeypatch.setattr(inprocess, "run", real)          # fixed: the rerun does only those two
    again = campaign.run_campaign(str(small), out, workers=1, in_process=True, progress=False)
    assert (again.executed, again.reused, again.failed) == (2, 6, 0)


def test_killed_midway_a_rerun_completes_only_the_rest(tmp_path):
    path = tmp_path / "mid.toml"
    path.write_text(SMALL.replace("[10.0, 14.0]", "[10.0, 12.0, 14.0, 16.0]"))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from abs_bench.harness import main; "
                             "sys.exit(main())", "campaign", str(path), "--out", str(out),
                             "--workers", "1", "--in-process", "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list((out / "runs").glob("[0-9a-f]*"))) < 3:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    stdout, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, stdout
    done = len(list((out / "runs").glob("[0-9a-f]*")))
    assert 3 <= done < 16 and "interrupted" in stdout
    again = campaign.run_campaign(str(path), out, workers=2, in_process=True, progress=False)
    assert again.reused == done and again.executed == 16 - done and again.failed == 0


def test_in_process_equals_the_two_process_lockstep_run(tmp_path):
    for name in ("paper-fig8", "nominal"):
        sc = scenario.load(name)
        a, b = tmp_path / f"{name}-inproc", tmp_path / f"{name}-procs"
        inprocess.run(sc, "aftsmc", a)
        run_one(RunRequest(sc, "aftsmc", b, scenario_path=str(scenario.resolve_path(name))))
        assert (a / "trace.csv").read_bytes() == (b / "trace.csv").read_bytes()
        ra, rb = (deterministic_part(json.loads((d / "result.json").read_text())) for d in (a, b))
        assert ra == rb


def test_the_in_process_bus_hands_each_listener_the_frame_as_python_cans_virtual_bus_does():
    """abs_bench.inprocess.LocalBus: a frame reaches every other bus of its segment, stamped
    as received, never the sender; one listener gets the frame itself (no copy), several get
    a copy each, with the sender's data."""
    import can
    pair = [inprocess.LocalBus("test-pair") for _ in range(2)]
    trio = [inprocess.LocalBus("test-trio") for _ in range(3)]
    try:
        msg = can.Message(arbitration_id=0x100, data=b"\x01\x02", is_extended_id=False)
        pair[0].send(msg)
        got = pair[1].recv(0.0)
        assert got is msg and got.is_rx and got.channel == "test-pair" and got.timestamp > 0
        assert pair[0].recv(0.0) is None and pair[1].recv(0.0) is None
        other = can.Message(arbitration_id=0x101, data=b"\x03", is_extended_id=False)
        trio[1].send(other)
        copies = [trio[0].recv(0.0), trio[2].recv(0.0)]
        assert trio[1].recv(0.0) is None
        assert all(c is not None and c is not other and c.arbitration_id == 0x101
                   and bytes(c.data) == b"\x03" and c.is_rx for c in copies)
        assert copies[0] is not copies[1]
    finally:
        for bus in pair + trio:
            bus.shutdown()


@pytest.mark.parametrize("timing", [None, {"schedule": "clock", "sensor_jitter_us": 500.0, "seed": 3}],
                         ids=["lockstep", "virtual-time"])
def test_an_in_process_run_is_the_same_however_long_its_process_is_descheduled(tmp_path, monkeypatch, timing):
    """A campaign worker shares 2 CPUs with another and the parent: now and then the wall clock
    jumps while it reads the bus. Every 40th reading of the plant's clock here jumps 15 ms (more
    than its 10 ms flood bound): the in-process runs are bit for bit those of a quiet machine.
    (A CI run's in-process lockstep run once differed: a read cut short left the command
    queued, and the plant took the brake.)"""
    import plant_emulator.node as plant_node

    doc = {"name": "descheduled", "duration_s": 2.0, "vehicle": {"initial_speed_mps": 12.0},
           "fault": [{"target": "hydraulic_actuator", "start_s": 0.3, "value": -150.0}]}
    if timing:
        doc["timing"] = timing
    sc = scenario.from_dict(doc, "descheduled", Codec())
    quiet = inprocess.run(sc, "aftsmc", tmp_path / "quiet")

    class Descheduled:
        def __init__(self) -> None:
            self.calls, self.offset = 0, 0.0

        def monotonic(self) -> float:
            self.calls += 1
            if self.calls % 40 == 0:
                self.offset += 0.015
            return time.monotonic() + self.offset

        def __getattr__(self, name):
            return getattr(time, name)

    clock = Descheduled()
    monkeypatch.setattr(plant_node, "time", clock)
    loaded = inprocess.run(sc, "aftsmc", tmp_path / "loaded")
    assert clock.calls > 1000                                   # the plant did read its clock
    assert (tmp_path / "loaded" / "trace.csv").read_bytes() == (tmp_path / "quiet" / "trace.csv").read_bytes()
    assert quiet["status"] == loaded["status"] == "completed" and quiet["nodes"]["plant"]["timeouts"] == 0
    assert deterministic_part(loaded) == deterministic_part(quiet)


def test_a_dask_cluster_gives_the_same_runs_csv_and_kept_traces_as_the_local_pool(tmp_path, small):
    """Every run kept (the workers write and compress the files), and the worst only (the
    workers send their recordings back; the campaign writes the ones it keeps): the same
    runs.csv and the same stored traces as the local pool."""
    import gzip

    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None, processes=True) as cluster:
        on_dask = campaign.run_campaign(str(small), tmp_path / "dask", scheduler=cluster.scheduler_address,
                                        in_process=True, progress=False)
        worst_dask = campaign.run_campaign(str(small), tmp_path / "dask-worst", in_process=True,
                                           scheduler=cluster.scheduler_address, progress=False,
                                           keep="worst", keep_worst=1)
    local = campaign.run_campaign(str(small), tmp_path / "local", workers=2, in_process=True,
                                  progress=False)
    worst_local = campaign.run_campaign(str(small), tmp_path / "local-worst", workers=2, in_process=True,
                                        progress=False, keep="worst", keep_worst=1)
    assert on_dask.executed == local.executed == worst_dask.executed == worst_local.executed == 8
    assert _rows(tmp_path / "dask" / "runs.csv") == _rows(tmp_path / "local" / "runs.csv") \
        == _rows(tmp_path / "dask-worst" / "runs.csv")

    def stored(folder):
        return {p.relative_to(folder).as_posix(): gzip.decompress(p.read_bytes())
                for p in sorted((folder / "runs").glob("*/trace.csv.gz"))}

    for dask_run, local_run in (("dask", "local"), ("dask-worst", "local-worst")):
        assert stored(tmp_path / dask_run) == stored(tmp_path / local_run)
    kept = stored(tmp_path / "dask-worst")
    # the 4 SMC runs do not stop (each kept) and the worst stop of the AFTSMC's
    assert len(kept) == 5 and len(stored(tmp_path / "dask")) == 8
    assert {p.parent.name for p in (tmp_path / "dask-worst" / "runs").glob("*/bus.asc.gz")} == \
        {name.split("/")[1] for name in kept}


def test_a_campaign_keeps_the_worst_runs_traces_compressed_and_the_same_runs_csv(tmp_path, small):
    """Storage: result.json and scenario.toml always; the trace and bus log, gzip-compressed,
    of the N worst runs and of every run that failed or did not stop; runs.csv unchanged, and
    a rerun reuses every run and keeps the same files."""
    import gzip
    full = campaign.run_campaign(str(small), tmp_path / "all", workers=2, in_process=True, progress=False)
    lean = campaign.run_campaign(str(small), tmp_path / "lean", workers=2, in_process=True,
                                 progress=False, keep="worst", keep_worst=2)
    rows = _rows(tmp_path / "lean" / "runs.csv")
    assert rows == _rows(tmp_path / "all" / "runs.csv")
    stopped = sorted((r for r in rows if r["verdict"] == "stopped"), key=lambda r: -float(r["distance_ratio"]))
    expected = {r["key"] for r in rows if r["verdict"] != "stopped"} | {r["key"] for r in stopped[:2]}
    runs = tmp_path / "lean" / "runs"
    kept = {p.parent.name for p in runs.glob("*/trace.csv.gz")}
    assert kept == expected == {p.parent.name for p in runs.glob("*/bus.asc.gz")}
    assert all((d / "result.json").exists() and (d / "scenario.toml").exists() for d in runs.iterdir())
    key = stopped[0]["key"]
    assert gzip.decompress((runs / key / "trace.csv.gz").read_bytes()) == \
        gzip.decompress((tmp_path / "all" / "runs" / key / "trace.csv.gz").read_bytes())
    assert "traces kept: worst 2 and failed" in lean.line() and lean.size_bytes < full.size_bytes
    again = campaign.run_campaign(str(small), tmp_path / "lean", workers=2, in_process=True,
                                  progress=False, keep="worst", keep_worst=2)
    assert (again.executed, again.reused) == (0, 8)
    assert {p.parent.name for p in runs.glob("*/trace.csv.gz")} == expected
    with pytest.raises(ConfigError, match="--keep"):
        campaign.run_campaign(str(small), tmp_path / "x", keep="some", progress=False)


def test_a_signal_as_a_run_is_stored_leaves_it_in_runs_csv(tmp_path, small, monkeypatch):
    """SIGTERM right after a finished run's folder is renamed into place: the campaign stops
    (interrupted), and runs.csv lists that run, as it lists every run stored. The signal
    used to land before the run was counted, leaving it stored but out of runs.csv."""
    from abs_bench import runner

    real = campaign.store

    def store_then_signal(out, task, files):
        stored = real(out, task, files)
        signal.raise_signal(signal.SIGTERM)         # handled at the next bytecode, here
        return stored

    monkeypatch.setattr(campaign, "store", store_then_signal)
    previous = signal.signal(signal.SIGTERM, runner.raise_interrupted)
    runner._signalled.clear()
    try:
        summary = campaign.run_campaign(str(small), tmp_path / "out", workers=1, in_process=True,
                                        progress=False, report=False)
    finally:
        signal.signal(signal.SIGTERM, previous)
        runner._signalled.clear()
    assert summary.interrupted and summary.executed == 1
    stored = [p.name for p in (tmp_path / "out" / "runs").iterdir() if not p.name.startswith(".")]
    assert [r["key"] for r in _rows(tmp_path / "out" / "runs.csv")] == stored and len(stored) == 1


def test_a_pool_worker_keeps_back_only_the_recordings_the_store_will_never_keep():
    """A worker reads the store's floor (storage.Storage.floor) before it sends a recording
    back: a stopped run at or below the lowest of a full ``worst`` stays in the worker, as
    does every stopped run under ``failed``; a run that failed or did not stop, or one above
    the floor, is sent. The store refuses to lose one it keeps."""
    import math
    from abs_bench import storage

    def files(ratio, verdict="stopped", status="completed"):
        return {"result.json": json.dumps({"status": status, "verdict": verdict, "distance_ratio": ratio})}

    worst = storage.Storage("worst", worst=2)
    assert worst.floor() == -math.inf                          # not full: any run may be kept
    for key, ratio in (("a", 1.02), ("b", 1.05)):
        worst.admit(key, json.loads(files(ratio)["result.json"]), files(ratio))
    assert worst.floor() == 1.02
    defer = storage.Prepare("defer")
    rec = object()
    assert defer.worker_files(files(1.01), rec, worst.floor()) == {**files(1.01), "recording_left": True}
    assert defer.worker_files(files(1.02), rec, worst.floor())["recording_left"]      # a tie: not kept
    for sent in (files(1.03), files(1.01, "not-stopped"), files(None, None, "failed")):
        assert defer.worker_files(sent, rec, worst.floor())["recording"] is rec
    assert defer.worker_files(files(1.01), rec)["recording"] is rec      # no floor shared (Dask)
    with pytest.raises(RuntimeError, match="left in its worker"):
        worst.admit("c", json.loads(files(1.03)["result.json"]), {**files(1.03), "recording_left": True})
    assert storage.Storage("failed").floor() == math.inf and storage.Storage("all").floor() == -math.inf


def _frames(text):
    """(ID, DLC, direction, signal bytes) of an ASC log's frames, and their times from the
    drive's first WheelSpeed frame (the handshake before it runs on the wall clock); a MAC and
    the freshness frames differ by run (each signs with a key and a trip of its own)."""
    import can

    with can.ASCReader(io.StringIO(text)) as reader:
        return _frames_of(list(reader))


def _frames_of(frames):
    codec = Codec()
    wheel = codec.frames["WheelSpeed"].frame_id
    t0 = next(m.timestamp for m in frames if m.arbitration_id == wheel)
    out = []
    for m in frames:
        spec = codec.spec_of(m)
        data = b"" if spec is None or spec.sync else \
            bytes(m.data)[1:spec.mac_offset] if spec.auth else bytes(m.data)
        out.append((m.arbitration_id, m.dlc, m.is_rx, data,
                    round(m.timestamp - t0, 4) if m.timestamp >= t0 else None))
    return out


def test_a_campaign_run_stores_the_trace_and_bus_log_the_run_itself_writes(tmp_path, small):
    """An in-process campaign run keeps its trace and bus log in memory and writes only those
    it keeps: what it stores is what the same run writes on its own (``abs-sim run``)."""
    import gzip

    campaign.run_campaign(str(small), tmp_path / "c", workers=1, in_process=True, progress=False,
                          keep="all")
    stored = sorted((tmp_path / "c" / "runs").iterdir())
    for folder in (stored[0], stored[-1]):
        sc = scenario.load(str(folder / "scenario.toml"))
        controller = json.loads((folder / "result.json").read_text())["controller"]
        inprocess.run(sc, controller, tmp_path / folder.name)
        alone = tmp_path / folder.name
        assert gzip.decompress((folder / "trace.csv.gz").read_bytes()) == (alone / "trace.csv").read_bytes()
        kept = gzip.decompress((folder / "bus.asc.gz").read_bytes()).decode()
        written = (alone / "bus.asc").read_text()
        assert kept.splitlines()[1:3] == written.splitlines()[1:3]        # the header, but the date
        assert kept.splitlines()[-1] == written.splitlines()[-1] == "End TriggerBlock"
        frames = _frames(kept)
        assert len(frames) > 1000 and frames == _frames(written)


def test_a_campaign_keeps_traces_columnar_when_asked_and_reads_them_back(tmp_path, small):
    """--trace-format npz: each kept trace is trace.npz, one float64 array per trace.csv
    column with the same values; the report and runs.csv read it as they read the text."""
    import numpy as np

    from abs_bench.report import results
    csv_run = campaign.run_campaign(str(small), tmp_path / "csv", workers=2, in_process=True, progress=False)
    npz_run = campaign.run_campaign(str(small), tmp_path / "npz", workers=2, in_process=True,
                                    progress=False, trace_format="npz")
    assert _rows(tmp_path / "npz" / "runs.csv") == _rows(tmp_path / "csv" / "runs.csv")
    runs = sorted((tmp_path / "npz" / "runs").iterdir())
    assert runs and all((d / "trace.npz").exists() and not (d / "trace.csv.gz").exists() for d in runs)
    key = runs[0].name
    text = results.read_trace(tmp_path / "csv" / "runs" / key / "trace.csv")
    columnar = results.read_trace(tmp_path / "npz" / "runs" / key / "trace.csv")
    assert columnar == text and len(text["t_s"]) > 100
    with np.load(runs[0] / "trace.npz") as arrays:
        assert arrays["V_mps"].dtype == np.float64 and list(arrays.files) == list(text)
    assert npz_run.executed == csv_run.executed == 8
    with pytest.raises(ConfigError, match="--trace-format"):
        campaign.run_campaign(str(small), tmp_path / "x", trace_format="parquet", progress=False)


@pytest.mark.mf4
def test_a_campaign_keeps_mf4_traces_and_bus_logs_that_can_tools_read_back(tmp_path, small):
    """--trace-format mf4: each kept run has trace.mf4 (a channel per trace.csv column, with its
    unit) and bus.mf4 (CAN bus logging): asammdf reads the same trace values, python-can's
    reader the same frames, and the report reads the trace as it reads the text. (The mf4
    extra: .ci/run installs it after the suite, and runs this with -m mf4.)"""
    import gzip

    import can
    MDF = pytest.importorskip("asammdf").MDF

    from abs_bench.report import results
    csv_run = campaign.run_campaign(str(small), tmp_path / "csv", workers=2, in_process=True,
                                    progress=False, keep="failed")       # the 4 SMC runs
    mf4_run = campaign.run_campaign(str(small), tmp_path / "mf4", workers=2, in_process=True,
                                    progress=False, keep="failed", trace_format="mf4")
    assert _rows(tmp_path / "mf4" / "runs.csv") == _rows(tmp_path / "csv" / "runs.csv")
    assert mf4_run.executed == csv_run.executed == 8
    runs = tmp_path / "mf4" / "runs"
    kept = sorted(d.name for d in runs.iterdir() if (d / "trace.mf4").exists())
    assert len(kept) == 4 and kept == sorted(d.name for d in runs.iterdir() if (d / "bus.mf4").exists())
    assert not list(runs.glob("*/*.gz")) and not list(runs.glob("*/trace.csv"))
    key = kept[0]
    text = results.read_trace(tmp_path / "csv" / "runs" / key / "trace.csv")
    assert results.read_trace(runs / key / "trace.csv") == text and len(text["t_s"]) > 100
    with MDF(runs / key / "trace.mf4") as mdf:
        speed = mdf.get("V_mps")
        assert speed.unit == "m/s" and mdf.get("T_h_nm").unit == "N*m" and mdf.get("slip").unit == ""
        assert speed.samples.tolist() == text["V_mps"] and speed.timestamps.tolist() == text["t_s"]
    with can.LogReader(runs / key / "bus.mf4") as reader:
        logged = list(reader)
    asc = gzip.decompress((tmp_path / "csv" / "runs" / key / "bus.asc.gz").read_bytes()).decode()
    assert len(logged) > 1000 and _frames_of(logged) == _frames(asc)
    # a two-process run's bus.asc (a file, not a recording) is converted from its text
    from abs_bench import storage
    (tmp_path / "converted.mf4").write_bytes(storage.as_stored({"bus.asc": asc}, "mf4", True)["bus.mf4"])
    with can.LogReader(tmp_path / "converted.mf4") as reader:
        assert _frames_of(list(reader)) == _frames(asc)
    # a run that died before its first row or frame: stored, and read as empty
    empty = storage.as_stored({"trace.csv": "", "bus.asc": ""}, "mf4", True)
    (tmp_path / "empty").mkdir()
    for name, content in empty.items():
        (tmp_path / "empty" / name).write_bytes(content)
    assert results.read_trace(tmp_path / "empty" / "trace.csv")["V_mps"] == []
    with can.LogReader(tmp_path / "empty" / "bus.mf4") as reader:
        assert list(reader) == []


def test_a_campaign_asked_for_mf4_without_asammdf_says_so_before_its_first_run(tmp_path, small, monkeypatch):
    monkeypatch.setitem(sys.modules, "asammdf", None)         # not installed
    with pytest.raises(ConfigError, match=r"pip install 'abs-sim\[mf4\]'"):
        campaign.run_campaign(str(small), tmp_path / "y", trace_format="mf4", progress=False)
    assert not (tmp_path / "y" / "runs").exists()


def test_a_heartbeat_that_lands_before_the_drive_is_not_one_of_its_frames(tmp_path, monkeypatch):
    """The ECU sends EcuStatus heartbeats while it waits for a drive; one that lands after the
    plant heard the ECU and before the drive's first command (the two processes' timing
    decides: a loaded suite run counted 1195 frames received, its twin 1196) is not one of the
    drive's frames: the plant counts it apart, as the ECU does."""
    from ecu.node import EcuNode
    from plant_emulator.node import PlantNode

    sc = scenario.load("nominal")
    quiet = inprocess.run(sc, "aftsmc", tmp_path / "quiet")
    ecus = []
    real_init, real_loop = EcuNode.__init__, PlantNode._loop

    def init(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        ecus.append(self)

    def loop(self, *args, **kwargs):
        ecus[-1].idle(time.monotonic() + 100.0)     # still waiting: its next heartbeat, now
        return real_loop(self, *args, **kwargs)

    monkeypatch.setattr(EcuNode, "__init__", init)
    monkeypatch.setattr(PlantNode, "_loop", loop)
    late = inprocess.run(sc, "aftsmc", tmp_path / "late")
    assert ecus[-1].heartbeats >= 2                              # the extra one was sent
    assert (tmp_path / "late" / "trace.csv").read_bytes() == (tmp_path / "quiet" / "trace.csv").read_bytes()
    assert late["nodes"]["plant"]["received"] == quiet["nodes"]["plant"]["received"]
