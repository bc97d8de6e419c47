"""A new user's first hour (issue 17): inputs that used to end in a traceback exit 2 with one line."""

import subprocess
import sys
from pathlib import Path

import pytest

from tscontrol.cli import main


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "tscontrol", *args], capture_output=True, text=True, timeout=300,
                          cwd=cwd)


def one_line_error(r, *words):
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def test_zero_step_is_solved_with_T_zero(capsys, tmp_path):
    png = tmp_path / "zero.png"
    assert main(["solve", "--ref", "-7.3", "--from-ref", "-7.3", "--sampled", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "T = 0 ms" in out and "already at the target" in out and "N* = 0" in out
    assert png.stat().st_size > 0


def test_zero_step_on_the_drive_is_solved_with_T_zero(capsys):
    assert main(["solve", "--model", "drive", "--ref", "-7.3", "--from-ref", "-7.3"]) == 0
    assert "T = 0 ms" in capsys.readouterr().out


@pytest.mark.parametrize("cmd", [["solve", "--model", "drive", "--ref", "-7.3"],
                                 ["simulate", "step", "--plant", "drive-avg", "--ref", "-7.3", "--no-optimal"]])
def test_speed_beyond_the_back_emf_limit_is_refused_up_front(cmd, run_main):
    line = one_line_error(run_main(*cmd, "--omega-l0", "10000"), "--omega-l0 10000", "u_hat", "back-EMF")
    assert "1288 rad/s" in line  # u_hat / psi_m = 291 V / 0.226 Wb for Table 1


def test_speed_check_names_the_voltage_needed_for_the_torque(capsys):
    from tscontrol import DrivePars, InputError
    from tscontrol.commands import check_drive_speed

    pars = DrivePars()
    check_drive_speed(pars, 1000.0, [0.0, -10.0, 10.0])  # within the inverter's reach
    with pytest.raises(InputError, match="T_e = 10 Nm"):
        check_drive_speed(pars, 1200.0, [0.0, 10.0])  # 0 Nm fits (271 V), 10 Nm needs 311 V > 291 V


@pytest.mark.parametrize("cmd", [["solve", "--ref", "1"], ["simulate", "step", "--plant", "abstract", "--ref", "1"],
                                 ["simulate", "speed", "--duration", "0.1"]])
@pytest.mark.parametrize("name, words", [("x.txt", ["format 'txt' is not supported", "png", "pdf", "svg"]),
                                         ("afile", ["needs a suffix", "afile.png"]),
                                         ("no/such/dir/a.png", ["does not exist"])])
def test_every_plot_option_refuses_a_bad_file_name_up_front(cmd, name, words, tmp_path, run_main):
    # the first file name of each command through a real subprocess, the others in this process
    run = run_cli if name == "x.txt" else run_main
    one_line_error(run(*cmd, "--plot", name, cwd=tmp_path), f"--plot {name}", *words)
    assert not any(tmp_path.iterdir())  # nothing written, not even afile.png


@pytest.mark.skipif(not Path("/sys").is_dir(), reason="needs a folder that even root cannot write (Linux /sys)")
@pytest.mark.parametrize("cmd", [["codegen"], ["compare", "--cases", "2"]])
def test_output_folder_that_cannot_be_written_is_named(cmd):
    one_line_error(run_cli(*cmd, "--out", "/sys"), "output folder /sys is not writable")


@pytest.mark.parametrize("cmd, opt", [(["params"], "--save"), (["simulate", "step", "--plant", "abstract", "--ref", "1"], "--csv")])
def test_output_file_in_a_missing_folder_is_refused(cmd, opt, tmp_path, run_main):
    one_line_error(run_main(*cmd, opt, str(tmp_path / "nope" / "f")), opt, "does not exist")


def test_a_cvodes_failure_of_the_drive_is_one_line_with_its_status(monkeypatch, capsys):
    from tscontrol.optimal.drive import DriveSTPM

    def fail(*args, **kwargs):  # what CasADi raises when the drive's right-hand side fails
        raise RuntimeError('Error in Function::call for \'arc_cvodes\' [CvodesInterface]:\n'
                           '.../cvodes_interface.cpp:403: CVode returned "CV_FIRST_RHSFUNC_ERR". Consult CVODES.')

    monkeypatch.setattr(DriveSTPM, "solve_abstract_state", fail)
    assert main(["solve", "--model", "drive", "--ref", "-7.3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "status=CV_FIRST_RHSFUNC_ERR" in err[0] and "likely cause" in err[0]
