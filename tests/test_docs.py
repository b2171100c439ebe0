"""The docs run as written: every shell block of the README and of docs/ runs in a fresh
folder, every Python example runs (the pytest ones under pytest), the notebook's cells run,
the main command prints what the README shows, and the docs site builds with warnings as
errors. A block that cannot run on this machine says why, on the line before it
(``<!-- not run: ... -->``), and the list of those is checked here too."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from conftest import run_cli

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
DOCS = [ROOT / "README.md"] + sorted((ROOT / "docs").rglob("*.md"))
pytestmark = pytest.mark.process
MARK = re.compile(r"<!-- (not run[^:]*|fragment): (.*?) -->")


def _all_blocks() -> list[tuple[Path, int, str, str, str | None]]:
    """(file, line, language, text, marker) of every fenced block of the docs, dedented (a
    block inside a list item is indented); ``marker`` the ``<!-- ... -->`` line before it."""
    out = []
    for path in DOCS:
        lines = path.read_text().splitlines()
        current, lang, start = None, None, 0
        for n, line in enumerate(lines):
            fence = line.strip()
            if fence.startswith("```"):
                if current is None:
                    current, lang, start = [], fence[3:].strip(), n
                else:
                    before = lines[start - 1].strip() if start else ""
                    mark = MARK.fullmatch(before)
                    out.append((path, start + 1, lang, textwrap.dedent("\n".join(current)) + "\n",
                                mark.group(1) if mark else None))
                    current = None
            elif current is not None:
                current.append(line)
    return out


BLOCKS = _all_blocks()


def _blocks(language: str) -> list[str]:
    """The README's fenced blocks of ``language`` ("" for a plain fence)."""
    return [text for path, _, lang, text, _ in BLOCKS if path.name == "README.md" and lang == language]


def _where(path: Path, line: int) -> str:
    return f"{path.relative_to(ROOT)}:{line}"


def _env() -> dict:
    bin_dir = str(Path(sys.executable).parent)
    env = {**os.environ, "PATH": bin_dir + ":" + os.environ["PATH"], "MPLBACKEND": "Agg"}
    env.pop("ABS_SECOC_KEY", None)                 # a block brings its own key, or the run makes one
    return env


def _folder(tmp_path: Path) -> Path:
    """A fresh working folder that sees the repository's examples/ (the docs run from the root)."""
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    return tmp_path


def _run_script(argv: list[str], cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    """In a session of its own: whatever it left running in the background is stopped after."""
    proc = subprocess.Popen(argv, cwd=cwd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
    return subprocess.CompletedProcess(argv, proc.returncode, out, "")


SETUP = "pip install '.[test]'"       # the README's first block: .ci/run runs it, outside the namespace
SHELL = [b for b in BLOCKS if b[2] == "sh" and b[4] is None and SETUP not in b[3]]
PYTHON = [b for b in BLOCKS if b[2] == "python" and b[4] is None and "(abs_sim)" not in b[3]
          and b[0].name != "notebook.md"]


@pytest.mark.parametrize("block", SHELL, ids=[_where(b[0], b[1]) for b in SHELL])
def test_every_shell_block_runs_as_written(tmp_path, block):
    path, line, _, text, _ = block
    result = _run_script(["bash", "-e", "-c", text], _folder(tmp_path), timeout=600)
    assert result.returncode == 0, f"{_where(path, line)}:\n{text}\n{result.stdout[-3000:]}"


@pytest.mark.parametrize("block", PYTHON, ids=[_where(b[0], b[1]) for b in PYTHON])
def test_every_python_example_runs_as_written(tmp_path, block):
    path, line, _, text, _ = block
    result = _run_script([sys.executable, "-c", text], _folder(tmp_path), timeout=600)
    assert result.returncode == 0, f"{_where(path, line)}:\n{text}\n{result.stdout[-3000:]}"


def test_the_blocks_that_do_not_run_say_why_and_are_few():
    """Hardware, root and interactive terminals only; and each is named here, so a new one is
    a decision, not an accident."""
    skipped = {(b[0].relative_to(ROOT).as_posix(), b[4]) for b in BLOCKS if b[4] and b[4].startswith("not run")}
    assert skipped == {("docs/running.md", "not run"), ("docs/running.md", "not run as one script"),
                       ("docs/howto/hardware.md", "not run")}
    reasons = [m.group(2) for p in DOCS for m in MARK.finditer(p.read_text()) if m.group(1).startswith("not run")]
    assert reasons and all(re.search(r"needs|differs|runs these", r) for r in reasons), reasons


def test_the_notebook_runs_and_holds_the_pages_cells(tmp_path):
    page = ROOT / "docs" / "examples" / "notebook.md"
    cells = [b[3] for b in BLOCKS if b[0] == page and b[2] == "python"]
    notebook = json.loads((page.with_suffix(".ipynb")).read_text())
    code = ["".join(c["source"]) for c in notebook["cells"] if c["cell_type"] == "code"]
    assert [c.strip() for c in code] == [c.strip() for c in cells]
    result = _run_script([sys.executable, "-c", "\n".join(code)], _folder(tmp_path), timeout=600)
    assert result.returncode == 0, result.stdout[-3000:]
    assert (tmp_path / "paper-fig8-slip.png").stat().st_size > 10_000


def test_the_docs_site_builds_with_warnings_as_errors(tmp_path):
    result = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-f",
                             str(ROOT / "mkdocs.yml"), "-d", str(tmp_path / "site")],
                            capture_output=True, text=True, timeout=300,
                            env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert result.returncode == 0, result.stderr[-3000:]
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    assert "build_scenario" in api and "ControlInputs" in api     # the reference is generated


def test_the_home_page_is_the_readme():
    assert (ROOT / "docs" / "index.md").read_text() == README.replace("](docs/", "](").replace(
        "The docs site (`mkdocs serve`, or `mkdocs build` into `site/`; the sources are in `docs/`):",
        "This site is built from `docs/` (`mkdocs serve`, or `mkdocs build` into `site/`).")


def test_the_readme_is_short_and_points_nowhere_outside_the_repository():
    assert len(README.encode()) <= 10_000
    for path in DOCS:
        for target in re.findall(r"\]\(([^)#]+)", path.read_text()):
            if not target.startswith("http"):
                where = (path.parent / target).resolve()
                assert where.exists() and where.is_relative_to(ROOT), (path, target)


def _numbers(line: str) -> list[str]:
    """The figures a reader compares: distance, time, ratio, limit (not slip MAE or speed)."""
    return re.findall(r"stop ([\d.]+) m in ([\d.]+) s \(([\d.]+) x limit ([\d.]+) m\)", line)


def test_the_main_command_prints_what_the_readme_shows(tmp_path):
    shown = next(b for b in _blocks("") if "paper-fig8 [aftsmc]:" in b)
    result = run_cli("abs-sim", "run", cwd=tmp_path, timeout=300)
    assert result.returncode == 0, result.stderr        # the SMC baseline's no-stop is expected
    for controller in ("smc", "aftsmc"):
        want = next(line for line in shown.splitlines() if f"paper-fig8 [{controller}]:" in line)
        got = next(line for line in result.stdout.splitlines() if f"paper-fig8 [{controller}]:" in line)
        assert _numbers(got) == _numbers(want), got
        assert ("DID NOT STOP" in got) == ("DID NOT STOP" in want)
    assert "smc did not stop on Fig. 7 and Fig. 8, as the paper shows" in result.stdout
    assert "exit code 0" in result.stdout


def test_the_pytest_examples_pass_as_written(tmp_path):
    examples = [b[3] for b in BLOCKS if b[2] == "python" and "(abs_sim)" in b[3]]
    assert examples
    (tmp_path / "test_readme.py").write_text("\n\n".join(examples))
    result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                             str(tmp_path / "test_readme.py")], cwd=tmp_path, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:]


def test_the_two_terminal_recipe_runs_as_written(tmp_path):
    """Key, ECU in one terminal, plant in the other: the README's lines, in a shell each."""
    block = next(b[3] for b in BLOCKS if b[2] == "sh" and "terminal 1" in b[3] and "abs-plant --scenario" in b[3])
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
    for name, started in (("ecu", "__main__.py"), ("abs_bench", "plant.py")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text("")
        (tmp_path / name / started).write_text(
            f"open({str(tmp_path / (name + '.imported'))!r}, 'w').close()\nraise SystemExit(1)\n")
    # the console script, as a user starts it (``python -c`` would put the folder on sys.path
    # of the bench itself)
    abs_sim = str(Path(sys.executable).parent / "abs-sim")
    result = subprocess.run([abs_sim, "run", "nominal", "--controller", "aftsmc", "--out", str(tmp_path / "out")],
                            cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert not list(tmp_path.glob("*.imported"))
