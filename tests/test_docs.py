"""The README's examples run as written: its main command prints what the README shows, and
its pytest examples pass as they stand."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from conftest import run_cli

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()
pytestmark = pytest.mark.process


def _blocks(language: str) -> list[str]:
    """The README's fenced blocks of ``language`` ("" for a plain fence), dedented (a block
    inside a list item is indented)."""
    out, current, lang = [], None, None
    for line in README.splitlines():
        fence = line.strip()
        if fence.startswith("```"):
            if current is None:
                current, lang = [], fence[3:].strip()
            else:
                if lang == language:
                    out.append(textwrap.dedent("\n".join(current)) + "\n")
                current = None
        elif current is not None:
            current.append(line)
    return out


def _numbers(line: str) -> list[str]:
    """The figures a reader compares: distance, time, ratio, limit (not slip MAE or speed)."""
    return re.findall(r"stop ([\d.]+) m in ([\d.]+) s \(([\d.]+) x limit ([\d.]+) m\)", line)


def test_the_main_command_prints_what_the_readme_shows(tmp_path):
    shown = next(b for b in _blocks("") if "paper-fig8 [aftsmc]:" in b)
    result = run_cli("abs-sim", "run", cwd=tmp_path, timeout=300)
    assert result.returncode == 3, result.stderr        # the SMC baseline does not stop
    for controller in ("smc", "aftsmc"):
        want = next(line for line in shown.splitlines() if f"paper-fig8 [{controller}]:" in line)
        got = next(line for line in result.stdout.splitlines() if f"paper-fig8 [{controller}]:" in line)
        assert _numbers(got) == _numbers(want), got
        assert ("DID NOT STOP" in got) == ("DID NOT STOP" in want)
    assert "exit code 3 (a car did not stop)" in result.stdout


def test_the_readme_pytest_examples_pass_as_written(tmp_path):
    examples = [b for b in _blocks("python") if "(abs_sim)" in b]
    assert examples
    (tmp_path / "test_readme.py").write_text("\n\n".join(examples))
    result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                             str(tmp_path / "test_readme.py")], cwd=tmp_path, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:]


def test_the_two_terminal_recipe_runs_as_written(tmp_path):
    """Key, ECU in one terminal, plant in the other: the README's lines, in a shell each."""
    block = next(b for b in _blocks("sh") if "abs-ecu --channel" in b and "abs-plant --scenario" in b)
    lines = [line for line in block.splitlines() if line.strip() and not line.startswith("#")]
    key, ecu_line, plant_line = lines
    bin_dir = str(Path(sys.executable).parent)
    env = {**os.environ, "PATH": bin_dir + ":" + os.environ["PATH"]}
    env.pop("ABS_SECOC_KEY", None)                 # the recipe brings its own key
    assert subprocess.run(key, shell=True, cwd=tmp_path, env=env, timeout=30).returncode == 0
    ecu = subprocess.Popen(ecu_line, shell=True, cwd=tmp_path, env=env, start_new_session=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        plant = subprocess.run(plant_line, shell=True, cwd=tmp_path, env=env, timeout=120,
                               capture_output=True, text=True)
        assert ecu.poll() is None, ecu.stderr.read()   # the ECU serves until Ctrl-C
    finally:
        os.killpg(ecu.pid, signal.SIGINT)
        ecu.wait(30)
    assert plant.returncode == 0, plant.stdout + plant.stderr
    assert "paper-fig8 [aftsmc]: stop" in plant.stdout
    assert (tmp_path / "run1" / "result.json").is_file()


def test_the_nodes_import_what_the_bench_imports_not_the_working_directory(tmp_path):
    """Started from a folder that holds packages of the same names (a source tree of another
    version, a user's own ``ecu``), the child nodes still import the copy the bench runs."""
    for name in ("ecu", "plant_emulator"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text("")
        (tmp_path / name / "__main__.py").write_text(
            f"open({str(tmp_path / (name + '.imported'))!r}, 'w').close()\nraise SystemExit(1)\n")
    # the console script, as a user starts it (``python -c`` would put the folder on sys.path
    # of the bench itself)
    abs_sim = str(Path(sys.executable).parent / "abs-sim")
    result = subprocess.run([abs_sim, "run", "nominal", "--controller", "aftsmc", "--out", str(tmp_path / "out")],
                            cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert not list(tmp_path.glob("*.imported"))
