"""The Fig. 2 example runs headless and writes its figure."""


def test_fig2_example_runs(tmp_path, load_example):
    mod = load_example("fig2_stpm")
    out = tmp_path / "fig2.png"
    res = mod.main(["--out", str(out)])
    assert res.success and res.structure.count("u") >= 3
    assert out.stat().st_size > 20_000
