import json
import subprocess
import sys

import pytest

from tscontrol.cli import main


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "tscontrol", *args], capture_output=True, text=True)


def test_params_json_has_derived_keys(capsys):
    assert main(["params", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    for key in ("omega_c", "sigma", "k1", "tau0", "k_u", "tau3", "k_d", "u_hat", "x0_hat", "h"):
        assert key in data
    assert data["omega_c"] == pytest.approx(330.76, abs=0.01)


def test_params_table(capsys):
    assert main(["params"]) == 0
    out = capsys.readouterr().out
    assert "omega_c" in out and "x0_hat" in out and "v_dc" in out


def test_params_from_file_and_save(tmp_path, capsys):
    f = tmp_path / "p.toml"
    f.write_text("[drive]\nv_dc = 600.0\n")
    out = tmp_path / "saved.toml"
    assert main(["params", "--params", str(f), "--json", "--save", str(out)]) == 0
    assert json.loads(capsys.readouterr().out)["v_dc"] == 600.0
    assert "v_dc = 600.0" in out.read_text()


@pytest.mark.parametrize(
    "content, key",
    [("J_m = -1.0\n", "J_m"), ("bogus = 1.0\n", "bogus"), ("L_q = nan\n", "L_q"), ("J_m = = \n", "TOML")],
)
def test_bad_parameter_file_exits_2_with_one_line(tmp_path, content, key, run_main):
    f = tmp_path / "bad.toml"
    f.write_text(content)
    # the params command's real subprocess cases are those of test_missing_file_and_bad_command_exit_2
    r = run_main("params", "--params", str(f))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in r.stderr


def test_missing_file_and_bad_command_exit_2():
    r = run_cli("params", "--params", "/nonexistent/p.toml")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    r = run_cli("no-such-command")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
