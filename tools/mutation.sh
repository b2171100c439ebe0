#!/bin/sh
# Line coverage and mutation score of the safety-critical receive path: the gate, the SecOC
# checks, plausibility and the degradation rules (README, "Assurance of the receive path").
# Needs the `mutation` extra: pip install -e '.[mutation]'. About 2 minutes on 2 cores.
set -eu
cd "$(dirname "$0")/.."
FILES="abs_common/gate.py,abs_common/secoc.py,ecu/plausibility.py,ecu/degrade.py"
TESTS="tests/test_gate.py tests/test_secoc.py tests/test_receive_rules.py tests/test_dbc.py"
python -m coverage run --include="$FILES" -m pytest -q -p no:cacheprovider $TESTS
python -m coverage report --show-missing --fail-under=100
rm -rf mutants
python -m mutmut run --max-children 2
python -m mutmut results --all true > mutants/results.txt || true
python - <<'PY'
import re
text = open("mutants/results.txt").read()
states = re.findall(r":\s*(killed|survived|no tests|timeout|suspicious|skipped|caught by type check|segfault)\s*$", text, re.M)
killed = sum(s in ("killed", "timeout", "caught by type check", "segfault") for s in states)
total = len(states)
print(f"mutants: {total}, killed {killed}, survived {states.count('survived')}, "
      f"no tests {states.count('no tests')}: score {100 * killed / max(total, 1):.1f} %")
for line in text.splitlines():
    if line.rstrip().endswith(("survived", "no tests")):
        print("  ", line.strip())
PY
