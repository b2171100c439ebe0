"""The ECU's control steps on file, to be stepped again offline (``abs-ecu --step-log FILE``).

Against real hardware, or on the wall clock, the bus shows what the ECU sent but not why: its
set-point, its road samples and its observers' states never leave it. The control step is a
pure function (ecu.core), so its inputs are enough: each step's ``EcuInputs``, as the node
built them from the frames that had arrived by its release, and whether the step began a drive
or resynchronised one. ``replay`` runs ``ecu.core`` over them again and gives every step's
state and outputs, bit for bit those of the run (the same parameters: the settings are the
file's first record, the DBC the one given).

The file is a stream of msgpack records (msgspec; no pickle, so a file from elsewhere is
data, never code), each after its length (4 bytes, big-endian): a header ``{"format",
"settings"}``, then one ``[kind, start, inputs]``
per step, ``kind`` being ``step``, ``init`` (a drive's first: ``start`` are the inputs of
its initial state) or ``resync`` (``start`` those it resynchronised on).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import IO

import msgspec

from . import core, observers
from .params import from_settings

FORMAT = "abs-ecu-steps/1"
Record = tuple[str, core.EcuInputs | None, core.EcuInputs]


class StepLog:
    """Writes the records; ``settings`` are ``ecu.params.from_settings``'s keyword arguments."""

    def __init__(self, path: Path, settings: dict) -> None:
        self._file: IO[bytes] = open(path, "wb")
        self._encoder = msgspec.msgpack.Encoder()
        self._put({"format": FORMAT, "settings": settings})

    def write(self, kind: str, start: core.EcuInputs | None, inputs: core.EcuInputs) -> None:
        self._put((kind, start, inputs))

    def _put(self, record) -> None:
        payload = self._encoder.encode(record)
        self._file.write(len(payload).to_bytes(4, "big") + payload)

    def close(self) -> None:
        self._file.close()


def read(path: Path) -> tuple[dict, list[Record]]:
    """The header's settings and every record; ValueError names a file that is not a step log."""
    data = Path(path).read_bytes()
    header_decoder = msgspec.msgpack.Decoder(dict)
    record_decoder = msgspec.msgpack.Decoder(Record)
    chunks, pos = [], 0
    while pos + 4 <= len(data):
        end = pos + 4 + int.from_bytes(data[pos:pos + 4], "big")
        if end > len(data):
            break                           # the last record cut short: a run that died
        chunks.append(data[pos + 4:end])
        pos = end
    try:
        header = header_decoder.decode(chunks[0]) if chunks else {}
        if header.get("format") != FORMAT:
            raise ValueError(f"not an {FORMAT} file")
        records = [record_decoder.decode(c) for c in chunks[1:]]
    except (msgspec.DecodeError, msgspec.ValidationError) as error:
        raise ValueError(f"not an {FORMAT} file ({error})") from None
    return header["settings"], records


def replay(settings: dict, records: list[Record], codec) -> Iterator[tuple[core.EcuInputs, core.EcuState,
                                                                           core.EcuOutputs]]:
    """Each step again: its inputs, the state after it and its outputs."""
    params = from_settings(codec, **settings)
    gains = observers.design(params.Ts_s, params.model, params.T_b_max_nm)
    state = None
    for kind, start, inputs in records:
        if kind == "init" or state is None:
            state = core.initial_state(start or inputs, params)
        elif kind == "resync":
            state = core.resync(state, start, params, gains)
        state, out = core.step(state, inputs, params, gains)
        yield inputs, state, out


COLUMNS = ("k", "mode", "lam", "lam_ref", "lam_fit", "lam_base", "misses", "probe", "V_hat_mps",
           "omega_hat_radps", "T_mf_nm", "T_hf_nm", "f_ah_hat_nm", "f_am_hat_nm", "f_sv_hat_mps",
           "f_sw_hat_radps")
INPUT_COLUMNS = ("omega_meas_radps", "V_meas_mps", "T_h_meas_nm", "T_m_meas_nm", "omega_fresh",
                 "requests_applied", "advance", "sample_lag", "V_lag", "brake_lag", "brake_lead",
                 "command_split")


def rows(settings: dict, records: list[Record], codec) -> Iterator[dict]:
    """One flat row per step: the state and outputs that matter when a set-point goes wrong."""
    for inputs, state, out in replay(settings, records, codec):
        peak = state.peak
        row = {"k": state.k, "mode": out.mode, "lam": out.lam, "lam_ref": out.lam_ref,
               "lam_fit": peak.lam_fit if peak else 0.0, "lam_base": peak.lam_base if peak else 0.0,
               "misses": peak.misses if peak else 0, "probe": peak.probe if peak else 0,
               "V_hat_mps": out.V_hat_mps, "omega_hat_radps": out.omega_hat_radps,
               "T_mf_nm": out.T_mf_nm, "T_hf_nm": out.T_hf_nm, "f_ah_hat_nm": out.f_ah_hat_nm,
               "f_am_hat_nm": out.f_am_hat_nm, "f_sv_hat_mps": out.f_sv_hat_mps,
               "f_sw_hat_radps": out.f_sw_hat_radps}
        row.update({name: getattr(inputs, name) for name in INPUT_COLUMNS})
        yield row


def main(argv: list[str] | None = None) -> int:
    """``python -m ecu.steplog FILE [--dbc DBC] [--out CSV]``: every step of a step log again,
    as CSV (stdout unless --out)."""
    import argparse
    import csv
    import sys

    from abs_common.cli import EXIT_FAILED, EXIT_OK
    from abs_common.codec import Codec
    from abs_common.errors import ConfigError

    parser = argparse.ArgumentParser(prog="python -m ecu.steplog", description=main.__doc__.split("\n")[0])
    parser.add_argument("file", help="a step log (abs-ecu --step-log)")
    parser.add_argument("--dbc", help="the bus contract the ECU ran on (default: the bundled one)")
    parser.add_argument("--out", help="write the CSV here")
    ns = parser.parse_args(argv)
    try:
        settings, records = read(Path(ns.file))
        codec = Codec(ns.dbc)
        out = open(ns.out, "w", newline="") if ns.out else sys.stdout
    except (OSError, ValueError, ConfigError) as error:
        print(f"python -m ecu.steplog: {ns.file}: {getattr(error, 'strerror', None) or error}", file=sys.stderr)
        return EXIT_FAILED
    writer = csv.DictWriter(out, COLUMNS + INPUT_COLUMNS)
    writer.writeheader()
    for row in rows(settings, records, codec):
        writer.writerow(row)
    if out is not sys.stdout:
        out.close()
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
