"""Controllers as plug-ins (ecu.controllers): the built-ins are two implementations of the
protocol, a plug-in found by name or ``package.module:Name`` runs under abs-sim run, a
campaign and abs-ecu with the same ECU around it, and a controller that cannot load is one
line and exit 2 before anything starts."""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import abs_bench
from abs_common.codec import Codec
from abs_common.contract import kind_number
from abs_common.errors import ConfigError
from ecu import controllers
from ecu.controllers import AFTSMC, SMC, ControlOutputs
from ecu.params import EcuParams
from ecu.smc import smc_torque_nm

ROOT = Path(__file__).resolve().parents[1]
PI = str(ROOT / "examples" / "pi_slip")


@pytest.fixture
def pi_on_path(monkeypatch):
    monkeypatch.syspath_prepend(PI)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([PI, os.environ.get("PYTHONPATH", "")]))


def test_the_built_ins_are_registered_as_plug_ins_are():
    assert controllers.available()["smc"] == "ecu.controllers:SMC"
    assert controllers.load("aftsmc") == AFTSMC() and controllers.load("ecu.controllers:SMC") == SMC()
    assert EcuParams(controller="aftsmc").kind == "aftsmc"


@pytest.mark.parametrize("spec, says", [
    ("pid", "neither a registered controller"),
    ("no_such_module:X", "cannot import 'no_such_module'"),
    ("ecu.controllers:Nope", "has no 'Nope'"),
    ("ecu.params:VehicleModel", "is not a Controller (missing name, uses_estimates, initial, step"),
])
def test_a_controller_that_cannot_load_is_one_clear_line(spec, says):
    with pytest.raises(ConfigError, match="controller") as info:
        controllers.load(spec)
    assert says in str(info.value) and "\n" not in str(info.value)


@pytest.mark.process
def test_abs_sim_refuses_a_missing_controller_before_starting_anything(tmp_path):
    from conftest import run_cli
    result = run_cli("abs-sim", "run", "nominal", "--controller", "pid", "--out", str(tmp_path / "o"))
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "'pid' is neither a registered controller" in result.stderr
    assert not (tmp_path / "o").exists()


def test_a_plug_in_runs_with_the_same_ecu_around_it(tmp_path, pi_on_path):
    run = abs_bench.run("paper-fig8", controller="pi_slip:PiSlip", out=tmp_path / "pi")
    assert run.verdict == "stopped" and run.ratio < 1.05
    assert run.result["controller"] == "pi_slip:PiSlip"
    assert run.first_mode("ecu", "Custom") is not None          # its own EcuMode on the bus
    # the AFTSMC's observers ran under it: the faults it never sees were estimated
    assert abs(run.trace["f_ah_hat_nm"][-1] + 200.0) < 20.0
    assert abs(run.trace["f_sv_hat_mps"][-1] - 2.0) < 0.2
    assert kind_number("pi-slip") == kind_number("custom") != kind_number("aftsmc")


@dataclass(frozen=True)
class Broken:
    """Asks for NaN: the ECU must never pass that to the actuators."""
    name: str = "broken"
    uses_estimates: bool = False

    def initial(self, params):
        return 0

    def step(self, state, u, params):
        return state + 1, ControlOutputs(T_breq_nm=math.nan, lam=0.0)


def test_a_controller_object_runs_in_process_and_its_nan_never_reaches_a_brake(tmp_path):
    run = abs_bench.run("nominal", controller=Broken(), out=tmp_path / "b")
    assert run.result["controller"] == "broken"
    assert (run.trace["T_hf_cmd_nm"] == 0.0).all() and (run.trace["T_mf_cmd_nm"] == 0.0).all()
    with pytest.raises(ConfigError, match="in-process only"):
        abs_bench.run("nominal", controller=Broken(), in_process=False, out=tmp_path / "p")


@dataclass(frozen=True)
class NumpyLaw:
    """A law written with numpy: its torque and slip come back as numpy float32 scalars (not
    Python floats), as a user's array code gives them."""
    name: str = "numpy-law"
    uses_estimates: bool = True

    def initial(self, params):
        return None

    def step(self, state, u, params):
        lam = np.float32(u.lam_ref)
        T_breq, _, _ = smc_torque_nm(u.omega_radps, u.V_mps, u.F_x_n, params.model, params.smc,
                                     setpoint=float(lam))
        return None, ControlOutputs(T_breq_nm=np.float32(T_breq), lam=lam)


def test_a_law_returning_numpy_scalars_runs_as_a_python_float_law_does(tmp_path):
    """The ECU takes what a plug-in returns as floats: a compiled build (abs_common.compiled),
    whose records enforce their fields' types, must not count an internal error each step."""
    run = abs_bench.run("paper-fig8", controller=NumpyLaw(), out=tmp_path / "np")
    assert run.status == "completed" and run.verdict == "stopped", run.result.get("reason")
    assert run.result["nodes"]["ecu"]["rejected_by_reason"].get("internal", 0) == 0
    assert run.first_mode("ecu", "Custom") is not None
    assert run.ratio < 1.1


@pytest.mark.process
def test_a_plug_in_runs_as_processes_and_in_a_campaign(tmp_path, pi_on_path):
    procs = abs_bench.run("paper-fig8", controller="pi_slip:PiSlip", in_process=False, out=tmp_path / "procs")
    inproc = abs_bench.run("paper-fig8", controller="pi_slip:PiSlip", out=tmp_path / "inproc")
    assert procs.status == "completed" and procs.verdict == "stopped"
    assert (procs.out / "trace.csv").read_bytes() == (inproc.out / "trace.csv").read_bytes()
    camp = tmp_path / "c.toml"
    camp.write_text('name = "c"\nbase = "nominal"\ncontrollers = ["aftsmc", "pi_slip:PiSlip"]\n'
                    '[axes]\n"vehicle.mass_kg" = [300.0, 400.0]\n')
    result = subprocess.run([sys.executable, "-c", "import sys; from abs_bench.harness import main; sys.exit(main())",
                             "campaign", str(camp), "--in-process", "--workers", "2", "--no-progress",
                             "--out", str(tmp_path / "camp")], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    rows = list(csv.DictReader(open(tmp_path / "camp" / "runs.csv")))
    assert sorted(r["controller"] for r in rows) == ["aftsmc", "aftsmc", "pi_slip:PiSlip", "pi_slip:PiSlip"]
    assert all(r["verdict"] == "stopped" for r in rows)


def test_a_campaign_naming_a_missing_controller_says_which(tmp_path):
    camp = tmp_path / "c.toml"
    camp.write_text('name = "c"\nbase = "nominal"\ncontrollers = ["aftsmc", "nope:X"]\n')
    from abs_bench import campaign
    with pytest.raises(ConfigError, match=r"c.toml: controllers: controller 'nope:X': cannot import"):
        campaign.load(str(camp), Codec())


def test_a_controller_beside_the_user_is_found_from_their_folder(tmp_path, monkeypatch):
    """``my_law.py`` in the current folder, nowhere on the path: found there, searched last."""
    (tmp_path / "my_law.py").write_text(
        "from dataclasses import dataclass\nfrom ecu.controllers import ControlOutputs\n\n"
        "@dataclass(frozen=True)\nclass Hold:\n    name: str = 'hold'\n    uses_estimates: bool = True\n"
        "    def initial(self, params):\n        return None\n"
        "    def step(self, state, u, params):\n"
        "        return None, ControlOutputs(params.model.R_m * u.F_x_n, 0.0)\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", list(sys.path))
    assert controllers.load("my_law:Hold").name == "hold"
    assert sys.path[-1] == str(tmp_path)                # last: it shadows nothing installed
