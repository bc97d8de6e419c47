"""Figures a new user reads first (issue 17): the compare worst case and the solve phase planes."""

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from tscontrol.params import DrivePars  # noqa: E402
from tscontrol.targets import band_halfwidth  # noqa: E402


def test_worst_case_draws_the_band_labelled_lines_and_the_end_of_the_optimum():
    from tscontrol.compare import CompareConfig, run_batch
    from tscontrol.compare.plots import worst_case

    res = run_batch(CompareConfig(n_cases=1, seed=3, workers=1, sampled=False))
    fig = worst_case(res)
    ax_ts, ax_te = fig.axes[:2]
    pars = DrivePars()
    hw = band_halfwidth(pars)
    w = res.summary["worst_cases"][0]
    for ax, i in ((ax_ts, 3), (ax_te, 0)):
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert any(lab.startswith("target band") for lab in labels), labels
        (band,) = [p for p in ax.patches if p.get_label().startswith("target band")]
        ys = band.get_path().transformed(band.get_patch_transform()).vertices[:, 1]
        assert ys.max() - ys.min() == pytest.approx(2 * hw[i])  # the box of tscontrol.targets
        opt = next(line for line in ax.lines if line.get_label().startswith("STPM") and line.get_linestyle() == "--")
        # the optimum (settle: entry and tail) is marked where it enters the band for good, on its curve
        entry = [line for line in ax.lines if line.get_marker() == "o"]
        assert entry
        t_e, y_e = entry[0].get_xydata()[-1]
        assert t_e == pytest.approx(1e3 * w["T_opt"], rel=1e-9)
        t_o, y_o = opt.get_xdata(), opt.get_ydata()
        assert t_o[0] <= t_e <= t_o[-1]
        assert y_e == pytest.approx(np.interp(t_e, t_o, y_o), abs=0.02 * hw[i])
    ts_labels = [t.get_text() for t in ax_ts.get_legend().get_texts()]
    te_labels = [t.get_text() for t in ax_te.get_legend().get_texts()]
    assert any(lab.startswith("reference x3*") for lab in ts_labels)
    assert any("torque limit" in lab for lab in te_labels) and any("steady state" in lab for lab in te_labels)


def test_solve_plot_phase_planes_have_units():
    from tscontrol.optimal import AbstractSTPM
    from tscontrol.optimal.plot import plot_stpm

    pars = DrivePars()
    res = AbstractSTPM(pars).solve(np.zeros(4), -2.0, 0.0)
    fig = plot_stpm(res, pars)
    _, ax12, ax23 = fig.axes[:3]
    for ax in (ax12, ax23):
        for label in (ax.get_xlabel(), ax.get_ylabel()):
            assert "[rad/s]" in label or "[Nm]" in label, label
    assert ax23.get_ylabel().endswith("T_s [Nm]") and "[rad/s]" in ax12.get_xlabel()
