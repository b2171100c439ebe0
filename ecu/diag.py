"""The ECU's diagnostic server: UDS (ISO 14229-1) over ISO-TP (ISO 15765-2, can-isotp), on the
DBC's diagnostic frames, 11-bit normal addressing (physical 0x7E0 -> 0x7E8, functional 0x7DF).

:class:`Services` answers one request payload with one response payload: no bus, the time
passed in, randomness from a generator it is given. :class:`DiagLink` is the I/O: ISO-TP
reassembly and flow control for the node, polled between control steps (ecu.node), so a
tester polling at its fastest never delays a step.

The services, DIDs and DTCs are the catalogue's (dbc/dtcs.toml, abs_common.diagnostics); the
service identifiers and negative response codes are udsoncan's.
"""

from __future__ import annotations

import logging
import math
import random
import struct
from collections import deque
from collections.abc import Callable
from typing import Protocol

import can
import isotp
from udsoncan import Response, services as sv

from abs_common.diagnostics import (FAILED_SINCE_CLEAR, STATUS_AVAILABILITY, Catalogue, Did,
                                    security_key)

from . import dtc

log = logging.getLogger(__name__)
Code = Response.Code
DEFAULT, EXTENDED = 0x01, 0x03
ALL_DTCS = 0xFFFFFF
FORMAT_ISO14229 = 0x01       # DTCFormatIdentifier of ReadDTCInformation 0x01
_SUPPRESSIBLE = (Code.ServiceNotSupported, Code.SubFunctionNotSupported, Code.RequestOutOfRange)


class Ecu(Protocol):
    """What the services need of the node (ecu.node.EcuNode implements it)."""
    def live_values(self) -> dict: ...
    def braking(self) -> bool: ...
    def soft_reset(self) -> None: ...
    def write_calibration(self, name: str, value: float) -> None: ...
    dtc_memory: dtc.Memory
    monitors: dtc.Monitors


class UdsError(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(Code.get_name(code))
        self.code = code


class Services:
    """One request payload in, one response payload out (None: no response)."""

    def __init__(self, ecu: Ecu, catalogue: Catalogue, key: bytes, rng: random.Random) -> None:
        self.ecu, self.cat, self.key, self.rng = ecu, catalogue, key, rng
        self.uds = catalogue.uds
        self.session = DEFAULT
        self.unlocked = False
        self.seed: bytes | None = None
        self.failed_attempts = 0
        self.locked_until = -1e18
        self.last_request = -1e18
        self.pending_reset = False
        self.counts = {"requests": 0, "negative": 0}
        self._handlers = {
            sv.DiagnosticSessionControl._sid: self._session_control,
            sv.TesterPresent._sid: self._tester_present,
            sv.ECUReset._sid: self._ecu_reset,
            sv.ReadDataByIdentifier._sid: self._read_data,
            sv.ReadDTCInformation._sid: self._read_dtc,
            sv.ClearDiagnosticInformation._sid: self._clear,
            sv.SecurityAccess._sid: self._security_access,
            sv.WriteDataByIdentifier._sid: self._write_data,
        }
        self._with_subfunction = {sv.DiagnosticSessionControl._sid, sv.TesterPresent._sid,
                                  sv.ECUReset._sid, sv.ReadDTCInformation._sid, sv.SecurityAccess._sid}

    # --- dispatch ------------------------------------------------------------------
    def expire(self, now: float) -> None:
        """S3: a non-default session with no request for s3_client_ms falls back to default."""
        if self.session != DEFAULT and now - self.last_request > self.uds.s3_client_ms * 1e-3:
            self._enter(DEFAULT)

    def handle(self, request: bytes, now: float, functional: bool = False) -> bytes | None:
        self.expire(now)
        self.last_request = now
        self.counts["requests"] += 1
        if not request:
            return None
        sid = request[0]
        handler = self._handlers.get(sid)
        suppress = sid in self._with_subfunction and len(request) > 1 and bool(request[1] & 0x80)
        try:
            if handler is None:
                raise UdsError(Code.ServiceNotSupported)
            if sid in self._with_subfunction and len(request) < 2:
                raise UdsError(Code.IncorrectMessageLengthOrInvalidFormat)
            data = handler(request, now)
        except UdsError as error:
            self.counts["negative"] += 1
            if functional and error.code in _SUPPRESSIBLE:
                return None                    # ISO 14229-1: no such NRC to a functional request
            return bytes([0x7F, sid, error.code])
        if suppress:
            return None
        return bytes([sid + 0x40]) + data

    def _enter(self, session: int) -> None:
        self.session = session
        self.unlocked, self.seed = False, None   # a session change locks security again

    # --- services ------------------------------------------------------------------
    def _session_control(self, req: bytes, now: float) -> bytes:
        if len(req) != 2:
            raise UdsError(Code.IncorrectMessageLengthOrInvalidFormat)
        sub = req[1] & 0x7F
        if sub not in (DEFAULT, EXTENDED):
            raise UdsError(Code.SubFunctionNotSupported)
        self._enter(sub)
        return struct.pack(">BHH", sub, self.uds.p2_server_ms, self.uds.p2_star_server_ms // 10)

    def _tester_present(self, req: bytes, now: float) -> bytes:
        if len(req) != 2:
            raise UdsError(Code.IncorrectMessageLengthOrInvalidFormat)
        if req[1] & 0x7F != 0:
            raise UdsError(Code.SubFunctionNotSupported)
        return b"\x00"

    def _ecu_reset(self, req: bytes, now: float) -> bytes:
        if len(req) != 2:
            raise UdsError(Code.IncorrectMessageLengthOrInvalidFormat)
        sub = req[1] & 0x7F
        if sub not in (0x01, 0x03):             # hardReset, softReset: both restart the node
            raise UdsError(Code.SubFunctionNotSupported)
        if self.ecu.braking():
            raise UdsError(Code.ConditionsNotCorrect)
        self.pending_reset = True               # after the response has gone (DiagLink)
        return bytes([sub])

    def reset(self) -> None:
        """The server's state after an ECU reset: default session, locked."""
        self._enter(DEFAULT)
        self.pending_reset = False

    def _read_data(self, req: bytes, now: float) -> bytes:
        ids = req[1:]
        if not ids or len(ids) % 2:
            raise UdsError(Code.IncorrectMessageLengthOrInvalidFormat)
        values = self.ecu.live_values()
        out = bytearray()
        for (did_id,) in struct.iter_unpack(">H", ids):
            did = self.cat.did_by_id(did_id)
            if did is None or did.name not in values:
                raise UdsError(Code.RequestOutOfRange)
            out += struct.pack(">H", did_id) + did.encode(values[did.name])
        return bytes(out)

    def _write_data(self, req: bytes, now: float) -> bytes:
        if len(req) < 4:
            raise UdsError(Code.IncorrectMessageLengthOrInvalidFormat)
        did_id = struct.unpack(">H", req[1:3])[0]
        did = self.cat.did_by_id(did_id)
        if did is None or not did.write:
            raise UdsError(Code.RequestOutOfRange)
        if self.session != EXTENDED:
            raise UdsError(Code.ServiceNotSupportedInActiveSession)
        if len(req) - 3 != did.size:
            raise UdsError(Code.IncorrectMessageLengthOrInvalidFormat)
        if not self.unlocked:
            raise UdsError(Code.SecurityAccessDenied)
        value = did.decode(req[3:])
        if not _in_range(did, value):
            raise UdsError(Code.RequestOutOfRange)
        if self.ecu.braking():
            raise UdsError(Code.ConditionsNotCorrect)
        self.ecu.write_calibration(did.name, value)
        return req[1:3]

    def _security_access(self, req: bytes, now: float) -> bytes:
        sub = req[1] & 0x7F
        level = self.uds.security_level
        if sub not in (level, level + 1):
            raise UdsError(Code.SubFunctionNotSupported)
        if self.session != EXTENDED:
            raise UdsError(Code.ServiceNotSupportedInActiveSession)
        if sub == level:                        # requestSeed
            if len(req) != 2:
                raise UdsError(Code.IncorrectMessageLengthOrInvalidFormat)
            if now < self.locked_until:
                raise UdsError(Code.RequiredTimeDelayNotExpired)
            if self.unlocked:
                return bytes([sub]) + bytes(self.uds.security_seed_bytes)   # already unlocked: zeros
            self.seed = bytes(self.rng.getrandbits(8) for _ in range(self.uds.security_seed_bytes))
            return bytes([sub]) + self.seed
        if self.seed is None:                   # sendKey without a seed
            raise UdsError(Code.RequestSequenceError)
        if len(req) != 2 + 4:
            raise UdsError(Code.IncorrectMessageLengthOrInvalidFormat)
        expected, self.seed = security_key(self.key, self.seed), None
        if req[2:] != expected:
            self.failed_attempts += 1
            if self.failed_attempts >= self.uds.security_attempts:
                self.failed_attempts = 0
                self.locked_until = now + self.uds.security_delay_ms * 1e-3
                raise UdsError(Code.ExceedNumberOfAttempts)
            raise UdsError(Code.InvalidKey)
        self.failed_attempts, self.unlocked = 0, True
        return bytes([sub])

    def _clear(self, req: bytes, now: float) -> bytes:
        if len(req) != 4:
            raise UdsError(Code.IncorrectMessageLengthOrInvalidFormat)
        group = int.from_bytes(req[1:4], "big")
        if group != ALL_DTCS and self.cat.dtc_by_number(group) is None:
            raise UdsError(Code.RequestOutOfRange)
        if self.ecu.braking():
            raise UdsError(Code.ConditionsNotCorrect)
        memory = self.ecu.dtc_memory
        if group == ALL_DTCS:
            self.ecu.dtc_memory = dtc.cleared(memory)
        else:
            i = next(i for i, d in enumerate(self.cat.dtc) if d.number == group)
            records = list(memory.records)
            records[i] = dtc.Record()
            self.ecu.dtc_memory = dtc.Memory(tuple(records), memory.cycle)
        return b""

    def _read_dtc(self, req: bytes, now: float) -> bytes:
        sub = req[1] & 0x7F
        records = self.ecu.dtc_memory.records
        pairs = list(zip(self.cat.dtc, records))
        if sub in (0x01, 0x02):                 # number of / DTCs by status mask
            if len(req) != 3:
                raise UdsError(Code.IncorrectMessageLengthOrInvalidFormat)
            mask = req[2]
            found = [(d, r) for d, r in pairs if r.status & mask]
            if sub == 0x01:
                return struct.pack(">BBBH", sub, STATUS_AVAILABILITY, FORMAT_ISO14229, len(found))
            return bytes([sub, STATUS_AVAILABILITY]) + b"".join(
                d.number.to_bytes(3, "big") + bytes([r.status]) for d, r in found)
        if sub == 0x0A:                          # every supported DTC
            if len(req) != 2:
                raise UdsError(Code.IncorrectMessageLengthOrInvalidFormat)
            return bytes([sub, STATUS_AVAILABILITY]) + b"".join(
                d.number.to_bytes(3, "big") + bytes([r.status]) for d, r in pairs)
        if sub == 0x03:                          # snapshot identification
            if len(req) != 2:
                raise UdsError(Code.IncorrectMessageLengthOrInvalidFormat)
            return bytes([sub]) + b"".join(d.number.to_bytes(3, "big") + bytes([self.uds.snapshot_record])
                                           for d, r in pairs if r.snapshot is not None)
        if sub in (0x04, 0x06):                  # snapshot / extended data by DTC number
            if len(req) != 6:
                raise UdsError(Code.IncorrectMessageLengthOrInvalidFormat)
            number, record_no = int.from_bytes(req[2:5], "big"), req[5]
            i = next((i for i, d in enumerate(self.cat.dtc) if d.number == number), None)
            if i is None:
                raise UdsError(Code.RequestOutOfRange)
            d, r = pairs[i]
            head = bytes([sub]) + number.to_bytes(3, "big") + bytes([r.status])
            if sub == 0x04:
                if record_no not in (self.uds.snapshot_record, 0xFF):
                    raise UdsError(Code.RequestOutOfRange)
                if r.snapshot is None:
                    return head
                dids = self.cat.snapshot_dids()
                body = b"".join(struct.pack(">H", did.id) + did.encode(v) for did, v in zip(dids, r.snapshot))
                return head + bytes([self.uds.snapshot_record, len(dids)]) + body
            extended = {self.uds.occurrence_record: r.occurrences,
                        self.uds.aging_record: r.cycles_since_failed}
            if record_no != 0xFF and record_no not in extended:
                raise UdsError(Code.RequestOutOfRange)
            if not r.status & FAILED_SINCE_CLEAR:
                return head
            chosen = sorted(extended) if record_no == 0xFF else [record_no]
            return head + b"".join(bytes([n, min(extended[n], 255)]) for n in chosen)
        raise UdsError(Code.SubFunctionNotSupported)


def _in_range(did: Did, value) -> bool:
    if not isinstance(value, (int, float)) or math.isnan(value):
        return False
    return (did.min is None or value >= did.min) and (did.max is None or value <= did.max)


def _no_wait(_seconds: float) -> None:
    pass


class DiagLink:
    """ISO-TP for the node: frames in from the receive loop, requests served when polled."""

    def __init__(self, services: Services, ids: dict[str, int], send) -> None:
        uds = services.uds
        self.services, self.send = services, send
        self.rx_ids = {ids[uds.physical_request]: False, ids[uds.functional_request]: True}
        params = {"tx_padding": 0xCC, "tx_data_min_length": 8, "blocking_send": False,
                  "rx_flowcontrol_timeout": 1000, "rx_consecutive_frame_timeout": 1000,
                  # only the threaded TransportLayer waits; validating the parameters calls
                  # the function once, and time.sleep cost each node 4 ms to start
                  "wait_func": _no_wait}
        self.queues = {False: deque(maxlen=256), True: deque(maxlen=64)}
        self.stacks = {
            functional: isotp.TransportLayerLogic(
                rxfn=lambda timeout, q=self.queues[functional]: q.popleft() if q else None,
                txfn=self._tx, error_handler=self._error, params=params,
                address=isotp.Address(isotp.AddressingMode.Normal_11bits, rxid=rxid,
                                      txid=ids[uds.response]))
            for rxid, functional in self.rx_ids.items()}
        self.errors = 0
        self.on_reset: Callable[[], None] | None = None   # called after an ECUReset's response has gone
        # a stack holds work (frames queued, a response going out, a request to take): poll
        # has something to do even without a new frame. Without it, and in the default
        # session with no reset pending, a poll (once a receive turn, every control cycle) is
        # a no-op and returns at once
        self._busy = False

    def accepts(self, msg: can.Message) -> bool:
        return not msg.is_extended_id and msg.arbitration_id in self.rx_ids \
            and not msg.is_remote_frame and not msg.is_error_frame

    def on_frame(self, msg: can.Message) -> None:
        self.queues[self.rx_ids[msg.arbitration_id]].append(isotp.CanMessage(
            arbitration_id=msg.arbitration_id, dlc=msg.dlc, data=bytes(msg.data)))
        self._busy = True

    def poll(self, now: float) -> None:
        services = self.services
        if not self._busy and services.session == DEFAULT and not services.pending_reset:
            return
        services.expire(now)
        busy = False
        for functional, stack in self.stacks.items():
            if not self.queues[functional] and not stack.transmitting() and not stack.available():
                continue
            stack.process()
            while stack.available():
                response = services.handle(stack.recv(), now, functional)
                if response is not None:
                    stack.send(response)
                    stack.process()
            busy = busy or bool(self.queues[functional]) or stack.transmitting() or stack.available()
        self._busy = busy
        if services.pending_reset and not any(s.transmitting() for s in self.stacks.values()):
            services.reset()
            if self.on_reset is not None:
                self.on_reset()

    def _tx(self, m: isotp.CanMessage) -> None:
        self.send(can.Message(arbitration_id=m.arbitration_id, data=m.data, is_extended_id=False,
                              dlc=m.dlc))

    def _error(self, error: Exception) -> None:
        self.errors += 1
        log.debug("ISO-TP: %s", error)
