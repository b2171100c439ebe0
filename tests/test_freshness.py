"""Freshness management (abs_common.freshness): the trip counter from the master, the
nonce-bound answer, recovery without state, and, with real processes on a real bus, that a
recording from an earlier run under the same key is always a replay."""

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from abs_common.codec import Codec
from abs_common.errors import ConfigError
from abs_common.freshness import REASON_BEHIND, REASON_LOST, Master, Slave, join
from abs_common.gate import ReceiveGate, RxFreshness
from abs_common.loopback import UdpLoopbackBus, fresh_channel
from abs_common.secoc import FreshnessStore
from abs_common.stats import FrameStats
from testkeys import TEST_KEY

CODEC = Codec(key=TEST_KEY)
OTHER = Codec(key=bytes(range(16)))
HARNESS = "import sys; from abs_bench.harness import main; sys.exit(main())"


def store(path=None):
    return FreshnessStore(path, ("trip",), "f" * 16)


def slave(path=None, nonces=(11, 22, 33, 44, 55)):
    it = iter(nonces)
    return Slave(CODEC, store(path), nonce=lambda: next(it))


def handshake(master, node, now=0.0):
    """The slave's request, the master's answer: the frames in bus order."""
    for msg in node.poll(now):
        master.on_request(msg)
    _, syncs = master.poll(now)
    changed = [node.on_sync(m) for m in syncs]
    return syncs, changed


def test_a_slave_takes_only_the_answer_to_its_own_request():
    master = Master(CODEC, store())
    node = slave()
    assert node.trip is None
    _, first = master.poll(0.0)                      # the master's unsolicited sync
    assert not node.on_sync(first[0]) and node.trip is None     # not bound to our nonce
    syncs, changed = handshake(master, node, 0.05)
    assert changed == [True] and node.trip == master.trip == 1  # the answer: the current trip
    assert CODEC.decode(syncs[0]).values["Reply"] == 1
    restarted = slave(nonces=(99,))                   # a node that lost its state ...
    restarted.poll(0.0)
    assert not restarted.on_sync(syncs[0])            # ... is not fooled by an old answer
    assert restarted.stats.rejected == {"bad_mac": 1} and restarted.trip is None


def test_a_restarted_master_starts_a_newer_trip_from_its_file(tmp_path):
    first = Master(CODEC, store(tmp_path / "m.fv"))
    assert first.trip == 1
    first.resynchronise()
    assert first.poll(10.0)[0] and first.trip == 2
    first.store.close()
    again = Master(CODEC, store(tmp_path / "m.fv"))
    assert again.trip == 3                            # on file before its first use


def test_old_trips_are_replays_and_a_master_that_lost_its_file_catches_up(tmp_path):
    master = Master(CODEC, store(None))               # no file at all: trip 1
    node = slave(tmp_path / "ecu.fv")
    node.store.set("trip", 57)                        # the ECU knows an earlier trip 57
    node.store.created, node.known = False, 57
    syncs, changed = handshake(master, node)
    assert changed == [False, False] and node.stats.rejected["master_behind"] == 1
    report = node.poll(1.0)                           # it reports the trip it knows
    assert [CODEC.decode(m).values["Reason"] for m in report] == [REASON_BEHIND]
    master.on_request(report[0])
    assert master.poll(1.0)[0] and master.trip == 58  # past it
    handshake(master, node, 2.0)                       # its next request is answered: 58
    assert node.trip == master.trip == 58
    old = Master(CODEC, store(None))
    _, recorded = old.poll(0.0)                         # a sync recorded in trip 1
    assert not node.on_sync(recorded[0]) and node.stats.rejected["old_trip"] == 1
    master.on_request(node.poll(3.0)[0])               # the report it makes is harmless
    assert not master.poll(3.0)[0] and master.trip == 58


def test_replayed_requests_cost_nothing_or_one_new_trip_at_most():
    master = Master(CODEC, store())
    node = slave(nonces=range(10_000))
    handshake(master, node)
    start = master.trip
    recorded_starts = slave(nonces=range(100)).poll(0.0)
    for i in range(1000):                               # a start request, replayed: answered only
        master.on_request(recorded_starts[0])
        master.poll(i * 0.002)
    assert master.trip == start
    node.resynchronise()
    lost = node.poll(5.0)                               # a genuine lost-stream request ...
    for i in range(1000):                               # ... replayed for 2 s of cycles
        master.on_request(lost[0])
        master.poll(5.0 + i * 0.002)
    assert master.trip == start + 1                     # one new trip; then it no longer verifies
    assert master.stats.rejected["bad_mac"] >= 900
    forged = OTHER.encode("FreshnessRequest", {"Reason": REASON_BEHIND, "Nonce": 2**32 - 2}, 0)
    assert not master.on_request(forged)


def test_a_lost_stream_that_fails_asks_for_a_new_trip_once():
    node = slave()
    master = Master(CODEC, store())
    handshake(master, node)
    node.resynchronise()
    reasons = [CODEC.decode(m).values["Reason"] for m in node.poll(1.0)]
    assert reasons == [REASON_LOST] and node.poll(1.01) == []


def test_the_state_file_is_one_nodes_even_when_deleted_and_never_another_file(tmp_path):
    path = tmp_path / "ecu.fv"
    first = store(path)
    path.unlink()                                     # deleted while its node runs
    with pytest.raises(ConfigError, match="in use by another node"):
        store(path)
    first.close()
    store(path).close()                               # the node is gone: free again
    precious = tmp_path / "notes.txt"
    precious.write_bytes(b"x" * 588_895)
    for target in (precious, Path("/dev/null"), Path("/dev/zero")):
        with pytest.raises(ConfigError):
            store(target)
    assert precious.stat().st_size == 588_895         # never truncated


def test_a_gate_without_a_trip_accepts_nothing_and_one_mac_is_tried_per_frame():
    gate = ReceiveGate(CODEC, "PLANT", 0.002, FrameStats(), freshness=RxFreshness(CODEC, "PLANT", None))
    good = CODEC.encode("TorqueCommand", {"SyncCounter": 0}, join(0, 0))
    assert gate.receive(good) is None and gate.stats.rejected_by_reason == {"unsynchronised": 1}
    calls = []
    codec = Codec(key=TEST_KEY)
    real = codec.authentic
    codec.authentic = lambda *a: calls.append(1) or real(*a)
    gate = ReceiveGate(codec, "PLANT", 0.002, FrameStats(), freshness=RxFreshness(codec, "PLANT", 3))
    for n in range(200):                               # a stream not in use: random frames
        data = bytes((n * 37 + i) % 256 for i in range(8))
        gate.receive(can.Message(arbitration_id=0x100, data=data, is_extended_id=False))
    assert len(calls) <= 200                           # at most one MAC each: 2^-24 a try


# --- with processes, on a real bus --------------------------------------------------------
class Replayer(threading.Thread):
    """Plays every frame of a recorded bus log onto a channel, over and over, until stopped."""

    def __init__(self, log: Path, channel: str) -> None:
        super().__init__(daemon=True)
        self.frames = [m for m in can.LogReader(str(log)) if not m.is_error_frame]
        self.bus = UdpLoopbackBus(channel=channel)
        self.stop = threading.Event()
        self.sent = 0

    def run(self) -> None:
        while not self.stop.is_set():
            for msg in self.frames:
                if self.stop.is_set():
                    break
                self.bus.send(can.Message(arbitration_id=msg.arbitration_id, data=msg.data,
                                          is_extended_id=False))
                self.sent += 1
                if self.sent % 20 == 0:
                    time.sleep(0.001)

    def close(self) -> None:
        self.stop.set()
        self.join(5)
        self.bus.shutdown()


def harness(*args, env=None, timeout=240):
    return subprocess.run([sys.executable, "-c", HARNESS, *args], capture_output=True, text=True,
                          timeout=timeout, env=env)


@pytest.mark.process
def test_a_recording_of_an_earlier_run_under_the_same_key_is_always_a_replay(tmp_path):
    env = {**os.environ, "XDG_STATE_HOME": str(tmp_path / "state")}
    key = tmp_path / "key"
    key.write_text(TEST_KEY.hex())
    first = harness("run", "nominal", "--controller", "aftsmc", "--key-file", str(key),
                    "--out", str(tmp_path / "first"), env=env)
    assert first.returncode == 0, first.stderr
    channel = fresh_channel()
    evil = Replayer(tmp_path / "first" / "bus.asc", channel)
    evil.start()
    try:
        second = harness("run", "nominal", "--controller", "aftsmc", "--key-file", str(key),
                         "--channel", channel, "--out", str(tmp_path / "second"), env=env)
    finally:
        evil.close()
    assert second.returncode == 0, second.stderr
    assert evil.sent > 3000
    a, b = (json.loads((tmp_path / d / "result.json").read_text()) for d in ("first", "second"))
    # not one recorded frame was taken: the second run is the first one, bit for bit
    assert (tmp_path / "first" / "trace.csv").read_bytes() == (tmp_path / "second" / "trace.csv").read_bytes()
    assert a["distance_ratio"] == b["distance_ratio"] and b["verdict"] == "stopped"
    refused = sum(b["nodes"]["plant"]["rejected_by_reason"].values()) + \
        sum(b["nodes"]["ecu"]["rejected_by_reason"].values())
    assert refused > 1000
    assert (tmp_path / "state" / "abs-sim").is_dir()   # the key's shared freshness history


@pytest.mark.process
@pytest.mark.parametrize("keep_state", [True, False])
def test_an_ecu_restarted_mid_stop_in_lockstep_brakes_again_with_or_without_its_file(tmp_path, keep_state):
    channel = fresh_channel()
    out, state = tmp_path / "run", tmp_path / "ecu.fv"
    env = {**os.environ, "ABS_SECOC_KEY": TEST_KEY.hex()}
    plant = subprocess.Popen([sys.executable, "-m", "abs_bench.plant", "--channel", channel,
                              "--scenario", "nominal", "--out", str(out), "--quiet",
                              "--lockstep-timeout", "0.05"], env=env)
    argv = [sys.executable, "-m", "ecu", "--channel", channel, "--quiet", "--secoc-state", str(state)]
    ecu = subprocess.Popen(argv, env=env)
    try:
        deadline = time.monotonic() + 60
        while not (out / "trace.csv").exists() or len((out / "trace.csv").read_text().splitlines()) < 200:
            assert time.monotonic() < deadline and plant.poll() is None
            time.sleep(0.005)
        ecu.kill()
        ecu.wait(10)
        if not keep_state:
            state.unlink()
        ecu = subprocess.Popen(argv, env=env)
        plant.wait(120)
    finally:
        for proc in (plant, ecu):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    result = json.loads((out / "result.json").read_text())
    assert plant.returncode in (0, 4), result["reason"]
    assert result["status"] == "completed" and result["stopped"]
    # the outage is the driver's brake, reported; then ABS again to the end
    assert result["verdict"] == "stopped-degraded" and "BaseBraking" in result["degraded_modes"]
    modes = [m for m in result["modes"] if m["node"] == "plant"]
    assert modes[-1]["mode"] == "Normal"
    # a new ECU mid-stop learns the road again (a restart of a fault-learning ECU under the
    # paper's faults costs more: it cannot see a sensor bias that was there before it woke)
    assert result["distance_ratio"] < 1.10


@pytest.mark.process
def test_a_plant_that_lost_its_file_brakes_with_a_standalone_ecu_at_once(tmp_path):
    """The master restarted without its state reuses a trip the ECU is in: its start
    announcement makes the ECU report, and the master jumps past it before the run."""
    channel = fresh_channel()
    env = {**os.environ, "ABS_SECOC_KEY": TEST_KEY.hex()}
    ecu = subprocess.Popen([sys.executable, "-m", "ecu", "--channel", channel, "--quiet",
                            "--secoc-state", str(tmp_path / "ecu.fv")], env=env)
    plant = [sys.executable, "-m", "abs_bench.plant", "--channel", channel, "--scenario", "nominal",
             "--quiet", "--secoc-state", str(tmp_path / "plant.fv")]
    try:
        first = subprocess.run([*plant, "--out", str(tmp_path / "a")], env=env, timeout=120,
                               capture_output=True, text=True)
        (tmp_path / "plant.fv").unlink()              # the plant lost its state
        second = subprocess.run([*plant, "--out", str(tmp_path / "b")], env=env, timeout=120,
                                capture_output=True, text=True)
    finally:
        ecu.kill()
        ecu.wait()
    assert first.returncode == 0 and second.returncode == 0, second.stderr
    a, b = (json.loads((tmp_path / d / "result.json").read_text()) for d in ("a", "b"))
    assert b["verdict"] == "stopped" and b["distance_ratio"] == a["distance_ratio"]
    assert b["nodes"]["plant"]["rejected"] == 0
