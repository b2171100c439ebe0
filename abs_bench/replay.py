"""``abs-sim replay LOG``: open-loop HIL. A recorded run's plant frames, played into a
standalone ECU cycle by cycle, and its torque commands compared with the recorded ones.

The log is any python-can reads (the run's bus.asc, a .blf, candump .log). Its plant frames
are grouped into cycles, each ending with its WheelSpeed frame, as the plant sends them. An
``abs-ecu`` is started on a bus of its own (a fresh udp_loopback channel, or ``--interface``
and ``--channel`` with ``--no-ecu`` for an ECU already on an adapter); each cycle is sent and
the ECU's answer awaited (``--timeout``). The recorded run must have been authenticated with
a key you have (``abs-sim run --key-file``); give the same one here: a log whose frames do not
verify under it is refused at once. The replay is the ECU's freshness master for the recorded
trip (abs_common.freshness): it answers the ECU's FreshnessRequest with that trip, bound to the
request's nonce, so an ECU with no freshness history takes the recording as it was made.

Commands are compared frame by frame on their payload: every signal but the freshness
``Counter`` and the ``MAC`` (the replayed ECU signs with its own freshness, so those differ by
design). Exit 0 when every command matches, 1 with the first difference otherwise.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can

from abs_common.busopen import BusSpec, add_bus_arguments, open_bus, spec_from_args
from abs_common.cli import EXIT_FAILED, EXIT_OK
from abs_common.codec import Codec
from abs_common.errors import ConfigError, NodeError
from abs_common.loopback import fresh_channel
from abs_common import freshness, secoc

from .runner import _child_setup as child_setup, child_env, module_command

DESCRIPTION = __doc__.split("\n\n")[0]


def read_log(path: str, codec: Codec) -> tuple[list[list[can.Message]], list[can.Message]]:
    """(the plant's cycles, the recorded torque commands), in the log's order."""
    try:
        frames = list(can.LogReader(path))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such log") from None
    except Exception as error:
        raise ConfigError(f"{path}: not a CAN log python-can reads: {error}") from None
    ids = {spec.frame_id: spec for spec in codec.frames.values()}
    command_id = codec.frames["TorqueCommand"].frame_id
    wheel_id = codec.frames["WheelSpeed"].frame_id
    cycles, cycle, commands = [], [], []
    for msg in frames:
        spec = ids.get(msg.arbitration_id)
        if spec is None or msg.is_error_frame:
            continue
        if msg.arbitration_id == command_id:
            commands.append(msg)
        elif spec.sender == "PLANT":
            cycle.append(msg)
            if msg.arbitration_id == wheel_id:
                cycles.append(cycle)
                cycle = []
    if not cycles:
        raise ConfigError(f"{path}: no plant frames (WheelSpeed) in the log")
    return cycles, commands


def recorded_trip(codec: Codec, cycles: list, path: str) -> int:
    """The trip counter of the log's first FreshnessSync, checked against the key: a log
    recorded under another key is one line and exit 2, not a minute of unanswered cycles."""
    spec = codec.frames[freshness.SYNC]
    for msg in (m for cycle in cycles for m in cycle):
        if msg.arbitration_id != spec.frame_id or len(msg.data) != spec.dlc:
            continue
        values = codec.decode(msg).values
        trip = int(values["TripCounter"])
        if not values["Reply"] and codec.authentic(spec, bytes(msg.data), freshness.join(trip, 0)):
            return trip
        if not values["Reply"]:
            raise ConfigError(f"{path}: its frames do not verify under this key (recorded under "
                              "another one? give the run's --key-file)")
    raise ConfigError(f"{path}: no FreshnessSync frame: not a run recorded with this bus contract")


def payload(codec: Codec, msg: can.Message) -> dict:
    message = codec.db.get_message_by_frame_id(msg.arbitration_id)
    values = message.decode(bytes(msg.data), decode_choices=False)
    values.pop("Counter", None)
    values.pop("MAC", None)
    return values


def add_replay_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", help="a recorded run's bus log (bus.asc, .blf, .log ...)")
    parser.add_argument("--key-file", metavar="FILE", help=f"the run's SecOC key (default: ${secoc.KEY_ENV})")
    parser.add_argument("--controller", default="aftsmc", choices=("smc", "aftsmc"))
    parser.add_argument("--slip-setpoint", default="adaptive", help="as the run's ECU had it")
    parser.add_argument("--dbc", help="bus contract (default: the bundled dbc/abs.dbc)")
    parser.add_argument("--timeout", type=float, default=0.5, metavar="S",
                        help="wait this long for each answer")
    parser.add_argument("--no-ecu", action="store_true",
                        help="do not start abs-ecu: one is already on --interface/--channel")
    add_bus_arguments(parser)


def replay_main(ns: argparse.Namespace) -> int:
    key = secoc.load_key(ns.key_file)
    codec = Codec(ns.dbc, key=key)
    cycles, recorded = read_log(ns.log, codec)
    trip = recorded_trip(codec, cycles, ns.log)
    spec = spec_from_args(ns)
    if ns.no_ecu and not spec.channel:
        raise ConfigError("--no-ecu: name the ECU's bus with --interface/--channel")
    if not ns.no_ecu and not spec.channel:
        spec = BusSpec("udp_loopback", fresh_channel())
    bus = open_bus(spec, default_bitrate=codec.bitrate)
    ecu = None
    state = tempfile.TemporaryDirectory(prefix="abs-replay-")
    try:
        if not ns.no_ecu:
            env = {**os.environ, secoc.KEY_ENV: key.hex()}
            env.pop(secoc.KEY_FILE_ENV, None)
            ecu = subprocess.Popen(module_command("ecu", *spec.args(), "--controller", ns.controller,
                                                  "--slip-setpoint", ns.slip_setpoint, "--quiet",
                                                  "--secoc-state", str(Path(state.name) / "ecu.fv"),
                                                  *(["--dbc", ns.dbc] if ns.dbc else [])),
                                   env=child_env(env), stdin=subprocess.DEVNULL,
                                   preexec_fn=child_setup(None))   # never outlives us
        answers = play(bus, codec, cycles, ns.timeout, ecu, trip)
    finally:
        if ecu is not None:
            ecu.terminate()
            ecu.wait(10)
        bus.shutdown()
        state.cleanup()
    return compare(codec, recorded, answers, ns.log)


def play(bus: can.BusABC, codec: Codec, cycles: list, timeout_s: float, ecu, trip: int) -> list:
    """Each cycle sent, then the ECU's answer to it (None if none came in time). First the
    ECU is given the recorded trip: the answer to its FreshnessRequest."""
    status_id = codec.frames["EcuStatus"].frame_id
    command_id = codec.frames["TorqueCommand"].frame_id
    request = codec.frames[freshness.REQUEST]
    deadline = time.monotonic() + 30.0
    while True:                                        # the ECU announces itself
        if ecu is not None and ecu.poll() is not None:
            raise NodeError(f"abs-ecu exited with code {ecu.returncode} before the replay")
        msg = bus.recv(0.1)
        if msg is not None and msg.arbitration_id == request.frame_id and len(msg.data) == request.dlc \
                and codec.authentic(request, bytes(msg.data), 0):
            nonce = int(codec.decode(msg).values["Nonce"])
            bus.send(codec.encode(freshness.SYNC, {"Reply": 1, "TripCounter": trip},
                                  freshness.join(trip, nonce)))
        if msg is not None and msg.arbitration_id == status_id:
            break
        if time.monotonic() > deadline:
            raise NodeError("no ECU heard within 30 s")
    answers = []
    for cycle in cycles:
        for msg in cycle:
            bus.send(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                 data=bytes(msg.data)))
        answer, end = None, time.monotonic() + timeout_s
        while answer is None and time.monotonic() < end:
            msg = bus.recv(max(0.0, end - time.monotonic()))
            if msg is not None and msg.arbitration_id == command_id:
                answer = msg
        answers.append(answer)
    return answers


def compare(codec: Codec, recorded: list, answers: list, log: str) -> int:
    n = len(answers)
    same = sum(1 for rec, got in zip(recorded, answers) if got is not None and payload(codec, rec) == payload(codec, got))
    print(f"abs-sim replay: {same} of {n} torque commands identical to the recording "
          f"(payload; freshness and MAC are the replayed ECU's own) from {log}", flush=True)
    for i, (rec, got) in enumerate(zip(recorded, answers)):
        if got is None or payload(codec, rec) != payload(codec, got):
            print(f"  first difference at cycle {i}: recorded {payload(codec, rec)}, replayed "
                  f"{payload(codec, got) if got is not None else 'no answer'}", file=sys.stderr)
            break
    if len(recorded) < n:
        print(f"  the log holds {len(recorded)} commands for {n} cycles", file=sys.stderr)
    return EXIT_OK if same == n and len(recorded) >= n else EXIT_FAILED
