"""``abs-sim diag``: a UDS tester for the ABS ECU on any python-can bus (ISO 14229-1 over
ISO 15765-2, udsoncan's client on can-isotp), and helpers for tests that assert on DTCs.

Reads DTCs with their status, snapshot and extended data, reads DIDs, clears the DTC memory,
reads and writes a calibration value (extended session, SecurityAccess with the diagnostic
key). Everything it knows comes from the DBC's diagnostic frames and the catalogue
(dbc/dtcs.toml).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass

from abs_common import diagnostics
from abs_common.busopen import add_bus_arguments, open_bus, spec_from_args
from abs_common.codec import Codec
from abs_common.diagnostics import Catalogue, dtc_code
from abs_common.errors import ConfigError

DESCRIPTION = __doc__.split("\n\n")[0]
STORED = 0x2F        # the failure bits: testFailed ... confirmed, testFailedSinceLastClear
STATUS_BITS = ("test_failed", "test_failed_this_operation_cycle", "pending", "confirmed",
               "test_not_completed_since_last_clear", "test_failed_since_last_clear",
               "test_not_completed_this_operation_cycle", "warning_indicator_requested")


@dataclass
class DtcReading:
    code: str
    name: str
    status: int
    snapshot: dict
    occurrences: int | None

    @property
    def bits(self) -> list[str]:
        return [b for i, b in enumerate(STATUS_BITS) if self.status >> i & 1]


class Tester:
    """A udsoncan client to the ECU over ISO-TP on ``bus``. Use as a context manager."""
    __test__ = False           # not a pytest test class, whatever its name

    def __init__(self, bus, codec: Codec | None = None, catalogue: Catalogue | None = None,
                 key: bytes | None = None, timeout_s: float = 2.0) -> None:
        import isotp
        import udsoncan
        from udsoncan.client import Client
        from udsoncan.connections import PythonIsoTpConnection
        self.cat = catalogue or diagnostics.load()
        ids = (codec or Codec()).diagnostic
        uds = self.cat.uds
        address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=ids[uds.physical_request],
                                rxid=ids[uds.response])
        self.stack = isotp.CanStack(bus, address=address, params={
            "tx_padding": 0xCC, "tx_data_min_length": 8, "blocking_send": False})
        config = dict(udsoncan.configs.default_client_config)
        config.update(diagnostics.client_config(self.cat))
        config["request_timeout"] = timeout_s
        self.key = key if key is not None else diagnostics.diag_key()
        config["security_algo"] = lambda level, seed, params=None: diagnostics.security_key(self.key, seed)
        self.client = Client(PythonIsoTpConnection(self.stack), config=config)

    def __enter__(self) -> Tester:
        self.client.open()
        return self

    def __exit__(self, *exc) -> None:
        self.client.close()

    def read(self, *names: str) -> dict:
        dids = [self.cat.did_by_name(n) for n in names]
        response = self.client.read_data_by_identifier([d.id for d in dids])
        return {d.name: response.service_data.values[d.id] for d in dids}

    def dtcs(self, mask: int = STORED, details: bool = True) -> list[DtcReading]:
        from udsoncan import Dtc
        response = self.client.get_dtc_by_status_mask(mask)
        found = []
        for item in response.service_data.dtcs:
            spec = self.cat.dtc_by_number(item.id)
            snapshot, occurrences = {}, None
            if details:
                snap = self.client.get_dtc_snapshot_by_dtc_number(item.id, record_number=self.cat.uds.snapshot_record)
                for record in snap.service_data.dtcs[0].snapshots:
                    did = self.cat.did_by_id(record.did)
                    snapshot[did.name if did else hex(record.did)] = record.data
                ext = self.client.get_dtc_extended_data_by_dtc_number(
                    item.id, record_number=self.cat.uds.occurrence_record, data_size=1)
                data = ext.service_data.dtcs[0].extended_data
                occurrences = data[0].raw_data[0] if data else 0
            found.append(DtcReading(dtc_code(item.id), spec.name if spec else "?",
                                    item.status.get_byte_as_int() if isinstance(item.status, Dtc.Status)
                                    else int(item.status), snapshot, occurrences))
        return found

    def clear(self) -> None:
        self.client.clear_dtc(0xFFFFFF)

    def unlock(self) -> None:
        self.client.change_session(0x03)
        self.client.unlock_security_access(self.cat.uds.security_level)

    def write(self, name: str, value: float) -> None:
        did = self.cat.did_by_name(name)
        if not did.write:
            raise ConfigError(f"{name}: not a calibration value (writable: "
                              f"{', '.join(d.name for d in self.cat.did if d.write)})")
        self.unlock()
        self.client.write_data_by_identifier(did.id, value)


# --- the command ----------------------------------------------------------------------------
def add_diag_arguments(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    parser.add_argument("action", nargs="?", default="dtcs", choices=("dtcs", "read", "clear", "write", "info"),
                        help="dtcs: the DTCs with status, snapshot and occurrences (default); read "
                        "NAME...: DIDs; clear: the DTC memory; write NAME VALUE: a calibration "
                        "value; info: identification and live values")
    parser.add_argument("args", nargs="*", help="DID names (read), or NAME VALUE (write)")
    parser.add_argument("--dbc", help="bus contract (default: the bundled dbc/abs.dbc)")
    parser.add_argument("--diag-key-file", help="the diagnostic key, 32 hex digits (default "
                        f"${diagnostics.DIAG_KEY_ENV}, else the catalogue's development key)")
    parser.add_argument("--mask", type=lambda t: int(t, 0), default=STORED,
                        help=f"dtcs: status mask (default 0x{STORED:02X}: failed now, this cycle or "
                        "since the clear, pending or confirmed; 0xFF also lists the DTCs not yet tested)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.add_argument("--timeout", type=float, default=2.0, help="seconds per request")


def diag_main(ns: argparse.Namespace) -> int:
    import udsoncan.exceptions as ux
    codec = Codec(ns.dbc)
    cat = diagnostics.load()
    key = diagnostics.diag_key(ns.diag_key_file)
    for name in ns.args[:1] if ns.action == "write" else ns.args if ns.action == "read" else ():
        if name not in {d.name for d in cat.did}:
            raise ConfigError(f"{name}: no such DID (known: {', '.join(d.name for d in cat.did)})")
    bus = open_bus(spec_from_args(ns), default_bitrate=codec.bitrate)
    try:
        with Tester(bus, codec, cat, key, ns.timeout) as tester:
            out = _act(tester, ns, cat)
    except ux.NegativeResponseException as error:
        code = error.response.code
        print(f"abs-sim diag: the ECU refused: {error.response.code_name} (NRC 0x{code:02X})", file=sys.stderr)
        return 2
    except ux.TimeoutException:
        print("abs-sim diag: no answer from the ECU (is abs-ecu on this bus?)", file=sys.stderr)
        return 2
    finally:
        bus.shutdown()
    print(json.dumps(out, indent=2) if ns.json else _text(out, ns.action))
    return 0


def _act(tester: Tester, ns, cat: Catalogue):
    if ns.action == "dtcs":
        return [{"code": d.code, "name": d.name, "status": f"0x{d.status:02X}", "bits": d.bits,
                 "occurrences": d.occurrences, "snapshot": d.snapshot} for d in tester.dtcs(ns.mask)]
    if ns.action == "read":
        return tester.read(*ns.args)
    if ns.action == "info":
        return tester.read(*(d.name for d in cat.did))
    if ns.action == "clear":
        tester.clear()
        return {"cleared": True}
    if len(ns.args) != 2:
        raise ConfigError("write: give NAME VALUE")
    name, text = ns.args
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"write {name}: {text!r} is not a number") from None
    tester.write(name, value)
    return {name: tester.read(name)[name]}


def _text(out, action: str) -> str:
    if action == "dtcs":
        if not out:
            return "no DTCs stored"
        lines = []
        for d in out:
            lines.append(f"{d['code']}  {d['name']:<26} status {d['status']}  {', '.join(d['bits'])}"
                         f"  occurrences {d['occurrences']}")
            if d["snapshot"]:
                lines.append("    snapshot: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                                          for k, v in d["snapshot"].items()))
        return "\n".join(lines)
    return "\n".join(f"{k}: {v:.6g}" if isinstance(v, float) else f"{k}: {v}" for k, v in out.items())


# --- for tests ------------------------------------------------------------------------------
def expect_dtcs(run, codes, within_ms: float | None = None, only: bool = True) -> None:
    """Assert on a run's DTCs (abs_bench.Run, or its result.json as a dict): each of ``codes``
    (catalogue codes or names) set, within ``within_ms`` of its fault's onset if given, and,
    with ``only``, nothing else set. Raises AssertionError with what was found."""
    result = getattr(run, "result", run)
    cat = diagnostics.load()
    wanted = {cat.dtc_by(c).code for c in ([codes] if isinstance(codes, str) else codes)}
    found = {d["code"]: d for d in (result.get("diagnostics") or {}).get("dtcs", [])}
    seen = ", ".join(f"{c} at {d['first_failed_s']:.3f} s" for c, d in sorted(found.items())) or "none"
    missing = wanted - set(found)
    assert not missing, f"DTC {', '.join(sorted(missing))} not set (set: {seen})"
    if only:
        extra = set(found) - wanted
        assert not extra, f"DTC {', '.join(sorted(extra))} set as well (set: {seen})"
    if within_ms is not None:
        for f in (result.get("fault_detection") or {}).get("faults", []):
            mine = [c for c in wanted if cat.dtc_by(c).covers(f["target"])]
            if not mine:
                continue
            first = min(found[c]["first_failed_s"] for c in mine)
            late = (first - f["start_s"]) * 1e3
            assert late <= within_ms, (f"{f['target']} from {f['start_s']} s: DTC set after "
                                       f"{late:.0f} ms, more than {within_ms:g} ms (set: {seen})")
