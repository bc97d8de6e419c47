"""The Fig. 2 example runs headless and writes its figure."""

import importlib.util
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "fig2_stpm.py"


def test_fig2_example_runs(tmp_path):
    spec = importlib.util.spec_from_file_location("fig2_stpm", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "fig2.png"
    res = mod.main(["--out", str(out)])
    assert res.success and res.structure.count("u") >= 3
    assert out.stat().st_size > 20_000
