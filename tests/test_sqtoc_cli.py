"""``tscontrol simulate step --plant abstract``."""

import json

import pytest

from tscontrol.cli import main


def test_simulate_step_json(capsys, tmp_path):
    csv = tmp_path / "run.csv"
    rc = main(["simulate", "step", "--plant", "abstract", "--ref", "-7.3", "--duration", "0.012",
               "--json", "--csv", str(csv)])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    for key in ("time_to_band", "optimal_time_to_band", "gap", "max_abs_x0", "overshoot", "modes"):
        assert key in rep
    assert rep["optimal_time_to_band"] <= rep["time_to_band"]
    assert rep["gap"] == pytest.approx((rep["time_to_band"] - rep["optimal_time_to_band"]) / rep["optimal_time_to_band"])
    assert rep["max_abs_x0"] <= rep["x0_hat"] * (1 + 1e-12)
    assert sum(rep["modes"].values()) == pytest.approx(0.012, abs=1e-4)
    lines = csv.read_text().splitlines()
    assert lines[0].startswith("t,") and len(lines) > 200


def test_simulate_step_text_and_plot(capsys, tmp_path):
    png = tmp_path / "a.png"
    assert main(["simulate", "step", "--ref", "2", "--from-ref", "-1", "--load", "0.5", "--duration", "0.01",
                 "--no-optimal", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "time to band" in out and png.stat().st_size > 1000


@pytest.mark.parametrize("argv", [
    ["simulate", "step", "--ref", "40"],
    ["simulate", "step", "--ref", "1", "--duration", "-1"],
    ["simulate", "step", "--ref", "nan"],
    ["simulate", "step", "--ref", "1", "--plant", "nope"],
])
def test_simulate_bad_input_exits_2_with_one_line(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        rc = main(argv)
        raise SystemExit(rc)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("tscontrol: error:")
