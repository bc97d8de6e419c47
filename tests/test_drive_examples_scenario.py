"""The deployment examples run headless and write their figures."""

import runpy
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.mark.parametrize("name", ["fig4_step.py", "fig5_speed.py"])
def test_figure_examples(tmp_path, monkeypatch, capsys, name):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    out = tmp_path / (name[:-3] + ".png")
    monkeypatch.setattr(sys, "argv", [name, str(out), "--plant", "drive-avg"])
    runpy.run_path(str(EXAMPLES / name), run_name="__main__")
    assert out.stat().st_size > 10_000
    assert "wrote" in capsys.readouterr().out


def test_external_plant_loop_example(capsys):
    runpy.run_path(str(EXAMPLES / "external_plant_loop.py"), run_name="__main__")
    text = capsys.readouterr().out
    mean = float(text.split("mean ")[1].split(" Nm")[0])
    assert abs(mean + 7.3) < 0.15
