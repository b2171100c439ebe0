"""The hardware path in CI: the ECU over an emulated SLCAN adapter (a pty) and an emulated
socketcand daemon (TCP on 127.0.0.1), against the plant on udp_loopback: the same trace.csv
and result.json as the default run. Plus the adapters' protocol, and the bus flags a user
moving to an adapter needs (the DBC's bitrate by default, --bus-kwargs, a readable banner)."""

import contextlib
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from abs_bench.adapters import SlcanAdapter, SocketcandAdapter, parse_slcan_transmit, slcan_frame
from abs_common.busopen import BusSpec, open_bus
from abs_common.loopback import fresh_channel

HARNESS = "import sys; from abs_bench.harness import main; sys.exit(main())"
WALL = ("wall_time_s", "realtime_factor", "out")


def run(out, *args):
    proc = subprocess.run([sys.executable, "-c", HARNESS, "run", "nominal", "--controller", "aftsmc",
                           "--out", str(out), *args], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr + proc.stdout
    return json.loads((Path(out) / "result.json").read_text())


class Adapter:
    """``abs-sim adapter KIND`` as a process: its first line says what to open."""

    def __init__(self, kind, channel):
        self.proc = subprocess.Popen([sys.executable, "-c", HARNESS, "adapter", kind, "--channel", channel],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.where = self.proc.stdout.readline().split()[1:]

    def stop(self):
        self.proc.terminate()
        _, err = self.proc.communicate(timeout=10)
        return err


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("default")
    return out, run(out)


def same_run(a_out, a, b_out, b):
    assert (Path(a_out) / "trace.csv").read_bytes() == (Path(b_out) / "trace.csv").read_bytes()
    assert {k: v for k, v in a.items() if k not in WALL} == {k: v for k, v in b.items() if k not in WALL}


@pytest.mark.process
def test_the_ecu_over_an_slcan_adapter_gives_the_default_run(tmp_path, default_run):
    channel = fresh_channel()
    adapter = Adapter("slcan", channel)
    try:
        out = tmp_path / "slcan"
        result = run(out, "--ecu-interface", "slcan", "--ecu-channel", adapter.where[0],
                     "--plant-channel", channel)
    finally:
        err = adapter.stop()
    same_run(*default_run, out, result)
    assert "0 bad commands" in err
    banner = (out / "ecu.log").read_text().splitlines()[0]
    assert f"on slcan {adapter.where[0]}," in banner          # channel_info is unset by slcan


@pytest.mark.process
def test_the_ecu_over_a_socketcand_daemon_gives_the_default_run(tmp_path, default_run):
    channel = fresh_channel()
    adapter = Adapter("socketcand", channel)
    host, port = adapter.where[0].split(":")
    try:
        out = tmp_path / "socketcand"
        result = run(out, "--ecu-interface", "socketcand", "--ecu-channel", adapter.where[1],
                     "--ecu-bus-kwargs", f"host={host}", f"port={port}", "--plant-channel", channel)
    finally:
        adapter.stop()
    same_run(*default_run, out, result)


@pytest.mark.process
def test_a_realtime_run_over_slcan_reports_its_timing(tmp_path):
    channel = fresh_channel()
    adapter = Adapter("slcan", channel)
    try:
        proc = subprocess.run([sys.executable, "-c", HARNESS, "run", "nominal", "--controller", "aftsmc",
                               "--realtime", "--ecu-interface", "slcan", "--ecu-channel", adapter.where[0],
                               "--plant-channel", channel, "--out", str(tmp_path)],
                              capture_output=True, text=True, timeout=240)
    finally:
        adapter.stop()
    assert proc.returncode in (0, 4), proc.stderr
    result = json.loads((tmp_path / "result.json").read_text())
    ecu = result["timing"]["ecu"]
    assert ecu["steps"] > 500 and ecu["period_s"]["p50"] == pytest.approx(0.002, abs=2e-4)
    assert result["verdict"] in ("stopped", "stopped-degraded")
    # the ECU keeps control over the serial adapter, or says why it did not: on a loaded
    # 2-core machine the adapter, both nodes and the pty share the CPU; a run that lost its
    # deadlines (base braking took the brake, 1.3 x seen at the start of a full suite) names
    # the misses and the degraded mode rather than passing for a good stop
    if result["distance_ratio"] >= 1.1:
        assert ecu["deadline_misses"] > 50 and result["verdict"] == "stopped-degraded", ecu


@contextlib.contextmanager
def bridged(make_adapter):
    """An adapter running in a thread, bridged to a virtual bus; yields (adapter, a peer on
    that bus)."""
    tag = fresh_channel()
    bus, peer = (can.Bus(interface="virtual", channel=tag) for _ in range(2))
    adapter = make_adapter(bus)
    stop = threading.Event()
    thread = threading.Thread(target=adapter.run, args=(stop.is_set,), daemon=True)
    thread.start()
    try:
        yield adapter, peer
    finally:
        stop.set()
        thread.join(5)
        adapter.close()
        bus.shutdown()
        peer.shutdown()


@pytest.fixture
def slcan():
    with bridged(SlcanAdapter) as pair:
        yield pair


def test_python_can_talks_to_the_slcan_adapter_at_the_dbcs_bitrate(slcan):
    adapter, peer = slcan
    host = open_bus(BusSpec("slcan", adapter.path), default_bitrate=1_000_000)
    try:
        assert host.get_version(1.0) == (10, 13)                     # a round trip: set up done
        assert adapter.bitrate == 1_000_000 and adapter.is_open      # S8, then O
        host.send(can.Message(arbitration_id=0x110, is_extended_id=False, data=bytes(range(8))))
        got = peer.recv(2.0)
        assert got.arbitration_id == 0x110 and bytes(got.data) == bytes(range(8))
        peer.send(can.Message(arbitration_id=0x1ABCDEF0 & 0x1FFFFFFF, is_extended_id=True, data=b"\x01\x02"))
        up = host.recv(2.0)
        assert up.is_extended_id and up.arbitration_id == 0x1ABCDEF0 and bytes(up.data) == b"\x01\x02"
    finally:
        host.shutdown()
    time.sleep(0.1)
    assert not adapter.is_open                                      # C on shutdown


def test_slcan_lines_round_trip_and_bad_ones_are_refused():
    for msg in (can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\xde\xad"),
                can.Message(arbitration_id=0x1FFFFFFF, is_extended_id=True, data=bytes(8)),
                can.Message(arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=4)):
        back = parse_slcan_transmit(slcan_frame(msg).decode().rstrip("\r"))
        assert back.equals(msg, timestamp_delta=None)
    for bad in ("t", "t1", "t12", "t1239", "t1232AA", "t800" "0", "tXYZ0", "T1FFFFFFF0" "1", "T2000000000"):
        assert parse_slcan_transmit(bad) is None, bad


def test_the_socketcand_adapter_speaks_rawmode_to_python_can():
    with bridged(SocketcandAdapter) as (adapter, peer):
        host = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=adapter.port)
        try:
            host.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=b"\x00\x0a\xff"))
            got = peer.recv(2.0)
            assert got.arbitration_id == 0x100 and bytes(got.data) == b"\x00\x0a\xff"
            peer.send(can.Message(arbitration_id=0x110, is_extended_id=False, data=bytes(range(8))))
            up = host.recv(2.0)
            assert up.arbitration_id == 0x110 and bytes(up.data) == bytes(range(8))
        finally:
            host.shutdown()


def test_the_virtual_bus_across_processes_is_refused_in_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-c", HARNESS, "run", "nominal", "--interface", "virtual",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "virtual" in lines[0] and "udp_loopback" in lines[0]
