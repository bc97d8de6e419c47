"""Every CLI command: bad input exits 2 with one line naming the problem; the API raises documented types."""

import math
import subprocess
import sys

import numpy as np
import pytest

from tscontrol import DrivePars, InputError, TscontrolError, UnreachableReferenceError
from tscontrol.errors import ParameterError


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "tscontrol", *args], capture_output=True, text=True, timeout=300)


CLI_CASES = [
    (["solve", "--ref", "20"], "largest magnitude 11.3"),
    (["solve", "--ref", "nan"], "finite"),
    (["solve", "--ref", "1", "--state", "30,0,0,0"], "x0_hat"),
    (["solve", "--ref", "1", "--state", "1,0,0,inf"], "--state"),
    (["solve", "--ref", "1", "--load", "50"], "unreachable"),
    (["solve", "--ref", "1", "--arcs", "0"], "--arcs"),
    (["solve", "--ref", "1", "--model", "moon"], "--model"),
    (["simulate", "step", "--plant", "abstract", "--ref", "20"], "unreachable"),
    (["simulate", "step", "--plant", "abstract", "--ref", "nan"], "finite"),
    (["simulate", "step", "--plant", "abstract", "--ref", "1", "--duration", "-1"], "duration"),
    (["simulate", "step", "--plant", "drive-avg", "--ref", "-20"], "unreachable"),
    (["simulate", "speed", "--plant", "drive-avg", "--duration", "0"], "duration"),
    (["codegen", "--out", "/proc/no/such/dir"], "No such file or directory: /proc/no"),
    (["compare", "--cases", "3", "--duration", "nan"], "duration"),
    (["params", "--params", "/nonexistent.toml"], "nonexistent.toml"),
]


#: The first case of each command runs as a real subprocess (``python -m tscontrol``), the
#: others through :func:`tscontrol.cli.main` in this process (the ``run_main`` fixture).
SUBPROCESS_CASES = {min(i for i, (a, _) in enumerate(CLI_CASES) if a[0] == cmd) for cmd in {a[0] for a, _ in CLI_CASES}}


@pytest.mark.parametrize("i", range(len(CLI_CASES)), ids=[" ".join(a) for a, _ in CLI_CASES])
def test_cli_bad_input_exits_2_with_one_line(i, tmp_path, run_main):
    args, words = CLI_CASES[i]
    if args[0] == "compare":
        args = args + ["--out", str(tmp_path / "o")]
    r = run_cli(*args) if i in SUBPROCESS_CASES else run_main(*args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert words in lines[0] and "Traceback" not in r.stderr


@pytest.mark.parametrize("cmd", ["solve", "simulate", "compare", "codegen"])
def test_bad_parameter_file_is_refused_by_every_command(cmd, tmp_path, run_main):
    f = tmp_path / "bad.toml"
    f.write_text("c = -5.0\n")
    extra = {"solve": ["--ref", "1"], "simulate": ["step", "--plant", "abstract", "--ref", "1"],
             "compare": ["--cases", "2", "--out", str(tmp_path / "o")], "codegen": ["--out", str(tmp_path / "c")]}[cmd]
    r = run_main(*([cmd] + extra + ["--params", str(f)]))  # each command's subprocess case is above
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "'c'" in r.stderr


def test_api_raises_documented_types(pars):
    from tscontrol.cases import step_case
    from tscontrol.optimal import AbstractSTPM, sampled_limit
    from tscontrol.sim.abstract_loop import simulate_abstract
    from tscontrol.sim.scenarios import run_drive_step

    a = pars.abstract
    with pytest.raises(UnreachableReferenceError) as exc:
        AbstractSTPM(pars).solve([0, 0, 0, 0], 20.0, 0.0)
    assert exc.value.x3_max == pytest.approx(a.x0_hat / a.sigma)
    with pytest.raises(InputError):
        AbstractSTPM(pars).solve([math.nan, 0, 0, 0], 1.0, 0.0)
    with pytest.raises(InputError):
        AbstractSTPM(pars).solve([1.2 * a.x0_hat, 0, 0, 0], 1.0, 0.0)  # initial state beyond the torque limit
    with pytest.raises(UnreachableReferenceError):
        sampled_limit(pars, [0, 0, 0, 0], -20.0, 0.0)
    with pytest.raises(UnreachableReferenceError):
        step_case(pars, 12.0)
    with pytest.raises(InputError):
        simulate_abstract(pars, np.zeros(4), x3_ref=math.inf, d=0.0, duration=0.01)
    with pytest.raises(UnreachableReferenceError):
        run_drive_step(pars, -20.0)
    with pytest.raises(InputError):
        run_drive_step(pars, -1.0, duration=math.nan)
    # every documented error is a TscontrolError and a ValueError (for the input ones)
    assert issubclass(ParameterError, InputError) and issubclass(InputError, ValueError)
    assert issubclass(UnreachableReferenceError, TscontrolError)


def test_parameters_that_contradict_each_other():
    # a sampling period of half the resonance period or more cannot control the shaft
    with pytest.raises(ParameterError, match="'h'"):
        DrivePars(h=0.0096)
    # a current limit that gives no torque
    with pytest.raises(ParameterError, match="'I_max'"):
        DrivePars(I_max=1e-9)
    # a plant whose period differs from the controller's
    from tscontrol.sim.scenarios import run_drive_step

    with pytest.raises(InputError, match="sampling period"):
        run_drive_step(DrivePars(), -1.0, plant_pars=DrivePars(h=50e-6))
