"""What authentication costs: compute per frame, the lockstep cycle's critical path, bus load.

    python benchmarks/bench_secoc.py [--n 20000]

Per frame, medians of 7 repeats (the gate's two protections alternated): the bare E2E P01 CRC against the bare AES-CMAC (the
`autosar-e2e` and `cryptography` calls), then the codec's encode and the receive gate's whole
check of one good frame with each protection (E2E on a DBC variant whose status frame is P01).
The lockstep cycle's critical path carries 3 sensor frames (plus VehicleStatus every fifth) to
the ECU and 1 command back (plus EcuStatus every fifth): what authentication adds to it is that
many signs and verifies over the E2E ones. Bus load from the DBC at 500 kbit/s and 1 Mbit/s.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_check, e2e_p01_protect  # noqa: E402

from abs_common.codec import Codec, bus_load, dbc_with_p01_status, frame_bits_worst_case  # noqa: E402
from abs_common.gate import ReceiveGate  # noqa: E402
from abs_common.secoc import Authenticator, new_key  # noqa: E402
from abs_common.stats import FrameStats  # noqa: E402

def e2e_variant(key: bytes) -> Codec:
    path = Path(tempfile.mkdtemp()) / "e2e.dbc"
    path.write_text(dbc_with_p01_status())
    return Codec(path, key=key)


def per_call_us(fn, n: int) -> float:
    runs = []
    for _ in range(7):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        runs.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(runs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20000)
    n = parser.parse_args().n
    key = new_key()
    auth, codec, e2e = Authenticator(key), Codec(key=key), e2e_variant(key)
    data = bytearray(8)
    rows = []
    rows.append(("E2E P01 CRC, protect", per_call_us(
        lambda: e2e_p01_protect(data, 0x1110, data_id_mode=E2E_P01_DATAID_BOTH, length=8,
                                increment_counter=False), n)))
    rows.append(("E2E P01 CRC, check", per_call_us(
        lambda: e2e_p01_check(data, 0x1110, data_id_mode=E2E_P01_DATAID_BOTH, length=8), n)))
    rows.append(("AES-CMAC, sign (MAC of 15 bytes)", per_call_us(lambda: auth.mac(0x1110, b"12345", 99, 3), n)))
    tag = auth.mac(0x1110, b"12345", 99, 3)
    rows.append(("AES-CMAC, verify", per_call_us(lambda: auth.verify(0x1110, b"12345", 99, tag), n)))
    values = {"EcuMode": 2, "SlipEstimate": 0.2, "HydraulicFaultEstimate": -200.0}
    rows.append(("codec.encode, EcuStatus with E2E", per_call_us(lambda: e2e.encode("EcuStatus", values, 3), n)))
    rows.append(("codec.encode, EcuStatus with SecOC", per_call_us(lambda: codec.encode("EcuStatus", values, 3), n)))
    frames = {label: [c.encode("EcuStatus", values, k) for k in range(n)]
              for label, c in (("E2E", e2e), ("SecOC", codec))}
    runs: dict[str, list[float]] = {"E2E": [], "SecOC": []}
    for _ in range(7):                       # alternating, so a noisy moment hits both
        for label, c in (("E2E", e2e), ("SecOC", codec)):
            gate = ReceiveGate(c, "PLANT", 0.002, FrameStats())
            t0 = time.perf_counter()
            for msg in frames[label]:
                gate.receive(msg)
            runs[label].append((time.perf_counter() - t0) / n * 1e6)
    for label in ("E2E", "SecOC"):
        rows.append((f"gate.receive, a good EcuStatus with {label}", statistics.median(runs[label])))
    print("| per frame | us |\n|---|---|")
    for label, us in rows:
        print(f"| {label} | {us:.2f} |")
    cost = {label: us for label, us in rows}
    added_sign = cost["codec.encode, EcuStatus with SecOC"] - cost["codec.encode, EcuStatus with E2E"]
    added_check = cost["gate.receive, a good EcuStatus with SecOC"] - cost["gate.receive, a good EcuStatus with E2E"]
    to_ecu, to_plant = 3 + 1 / 5, 1 + 1 / 5
    path = (to_ecu + to_plant) * (added_sign + added_check)
    print(f"\nlockstep critical path per cycle: {to_ecu:.1f} frames to the ECU, {to_plant:.1f} back, "
          f"each signed and checked: +{path:.1f} us a cycle over E2E "
          f"(+{added_sign:.2f} us to sign, +{added_check:.2f} us to check a frame)")
    print("\n| bus load | 500 kbit/s | 1 Mbit/s |\n|---|---|---|")
    print(f"| this DBC (SecOC, 8-byte frames) | {bus_load(codec, 500_000):.1%} | {bus_load(codec, 1_000_000):.1%} |")
    unauth = (2 * frame_bits_worst_case(4) + 2 * frame_bits_worst_case(8)) / 0.002 \
        + frame_bits_worst_case(8) / 0.010
    print(f"| the E2E-only contract before (DLC 4 speeds, no VehicleStatus) | {unauth / 5e5:.1%} | {unauth / 1e6:.1%} |")


if __name__ == "__main__":
    main()
