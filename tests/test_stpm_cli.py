"""``tscontrol solve``: JSON fields, the sampled limit, exit code 2 with one line."""

import json

import pytest

from tscontrol.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_solve_json_abstract_with_sampled_limit(capsys, pars):
    code, out, err = run(capsys, "solve", "--ref", "-7.3", "--target", "point", "--sampled", "--json")
    assert code == 0
    d = json.loads(out)
    for k in ("T", "durations", "controls", "switch_times", "structure", "status", "terminal_error",
              "max_constraint_violation", "solve_time", "N"):
        assert k in d
    assert d["structure"] == "-u, 0, +u, 0, -u" and d["status"] == "Solve_Succeeded"
    assert d["T"] <= d["N"] * pars.h < d["T"] + 1.5 * pars.h


def test_solve_text_state_and_plot(capsys, tmp_path):
    png = tmp_path / "fig.png"
    code, out, _ = run(capsys, "solve", "--ref", "2", "--state", "0,0,30,0", "--plot", str(png))
    assert code == 0 and "T = " in out and png.stat().st_size > 10_000


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--ref", "12"], "unreachable reference"),
        (["--ref", "1", "--state", "0,40,0,0"], "invariant"),
        (["--ref", "1", "--state", "0,1,2"], "four"),
        (["--ref", "1", "--arcs", "2"], "--arcs"),
        (["--ref", "1", "--model", "drive", "--sampled"], "--sampled"),
    ],
)
def test_solve_bad_input_exits_2_with_one_line(capsys, argv, needle):
    code, out, err = run(capsys, "solve", *argv)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and needle in err
