import subprocess
import sys

import pytest

from abs_common.loopback import fresh_channel
from abs_common.secoc import KEY_ENV, KEY_FILE_ENV, new_key


@pytest.fixture(autouse=True)
def secoc_key(monkeypatch, tmp_path_factory):
    """Every test's processes get a key of their own (as the harness gives each run) and a
    freshness-state folder of their own."""
    key = new_key()
    monkeypatch.setenv(KEY_ENV, key.hex())
    monkeypatch.delenv(KEY_FILE_ENV, raising=False)
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path_factory.mktemp("state")))
    return key


def run_cli(*args, timeout=120, **kwargs):
    """Run one of our commands as a real process; returns CompletedProcess (text)."""
    module = {"abs-sim": "abs_bench.harness", "abs-plant": "abs_bench.plant",
              "abs-ecu": "ecu"}[args[0]]
    code = "import sys; from abs_bench.harness import main; sys.exit(main())" \
        if args[0] == "abs-sim" else None
    argv = [sys.executable, "-c", code] if code else [sys.executable, "-m", module]
    return subprocess.run(argv + list(args[1:]), capture_output=True, text=True,
                          timeout=timeout, **kwargs)


@pytest.fixture
def channel():
    """A udp_loopback channel of this test's own."""
    return fresh_channel()
