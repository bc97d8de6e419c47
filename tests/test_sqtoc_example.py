"""The Fig. 3 example runs headless and writes its figure."""


def test_fig3_example_runs(tmp_path, load_example):
    mod = load_example("fig3_sqtoc")
    out = tmp_path / "fig3.png"
    fig = mod.main(str(out))
    assert len(fig.axes) == 2
    assert out.stat().st_size > 20_000
