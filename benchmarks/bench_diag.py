"""A tester polling the ECU at its fastest does not delay a control step: the clock schedule on
the wall clock (``--realtime``), with and without a UDS tester reading three DIDs back to back
the whole stop. Prints a table of the ECU's step timing from result.json (ratios from one run).

    python benchmarks/bench_diag.py [--scenario paper-fig6] [--repeat 2]

Run it inside the network namespace (it opens buses) on a quiet machine.
"""

from __future__ import annotations

import argparse
import tempfile
import threading
from pathlib import Path

import udsoncan

import abs_bench
from abs_bench.diag import Tester
from abs_bench.runner import RunRequest, execute
from abs_common.busopen import BusSpec
from abs_common.loopback import UdpLoopbackBus, fresh_channel


def one(scenario: str, polled: bool, out: Path) -> tuple[dict, int]:
    channel = fresh_channel()
    stop, answered = threading.Event(), [0]

    def poll() -> None:
        with UdpLoopbackBus(channel=channel) as bus, Tester(bus, timeout_s=1.0) as tester:
            while not stop.is_set():
                try:
                    tester.read("V_hat_mps", "slip", "f_ah_hat_nm")
                    answered[0] += 1
                except udsoncan.exceptions.TimeoutException:
                    pass

    thread = threading.Thread(target=poll, daemon=True) if polled else None
    if thread:
        thread.start()
    sc = abs_bench.build_scenario(scenario, timing={"schedule": "clock"})
    result = execute(RunRequest(sc, "aftsmc", out, realtime=True, spec=BusSpec("udp_loopback", channel)))
    stop.set()
    if thread:
        thread.join(5)
    return result, answered[0]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="paper-fig6")
    parser.add_argument("--repeat", type=int, default=2)
    ns = parser.parse_args()
    print("| tester | answers | steps | compute median / p99 (us) | period jitter p99 (us) | deadline misses | ratio |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(ns.repeat):
            for polled in (False, True):
                result, answers = one(ns.scenario, polled, Path(tmp) / f"{k}-{polled}")
                t = (result.get("timing") or {}).get("ecu") or {}
                c, j = t.get("compute_s") or {}, t.get("period_jitter_s") or {}
                print(f"| {'polling' if polled else 'none'} | {answers} | {t.get('steps')} | "
                      f"{(c.get('p50') or 0) * 1e6:.0f} / {(c.get('p99') or 0) * 1e6:.0f} | "
                      f"{(j.get('p99') or 0) * 1e6:.0f} | {t.get('deadline_misses')} | "
                      f"{result.get('distance_ratio', float('nan')):.4f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
