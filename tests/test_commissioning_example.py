import math


def test_commissioning_example_settles_after_identification(load_example, tmp_path, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    mod = load_example("commissioning")
    out = tmp_path / "c.png"
    rep = mod.main([str(out)])
    assert out.exists() and out.stat().st_size > 1000
    assert all(abs(v) < 1.0 for v in rep["identification_error_percent"].values())
    # the nominal model never settles in 50 ms on this drive; the identified one does, near the
    # Fig. 4 optimum (4.94 ms on the nominal drive)
    assert not math.isfinite(rep["nominal_model"]["settle_time_ms"])
    assert rep["identified_model"]["time_to_band_ms"] < 7.0
    assert rep["identified_model"]["final_T_s_error_Nm"] < 0.05
