"""The Fig. 3 example runs headless and writes its figure."""

import importlib.util
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "fig3_sqtoc.py"


def test_fig3_example_runs(tmp_path):
    spec = importlib.util.spec_from_file_location("fig3_sqtoc", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "fig3.png"
    fig = mod.main(str(out))
    assert len(fig.axes) == 2
    assert out.stat().st_size > 20_000
