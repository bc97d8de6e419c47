"""The plotting convention: ``ax=`` (one Axes) / ``axs=`` (several), drawn into if given, else
created; every function returns the figure; the library selects no backend."""

import matplotlib
import numpy as np
import pytest

from tscontrol.cases import step_case
from tscontrol.compare.plots import gap_histogram, gap_vs_step
from tscontrol.optimal import AbstractSTPM
from tscontrol.optimal.plot import plot_stpm
from tscontrol.sim.abstract_loop import simulate_abstract
from tscontrol.sim.abstract_plot import plot_run
from tscontrol.sim.drive_plots import plot_speed, plot_step
from tscontrol.sim.scenarios import run_drive_step


@pytest.fixture(scope="module")
def plt():
    import matplotlib.pyplot as plt

    yield plt
    plt.close("all")


def _check(plt, fn, n_axes, *args, kw="axs"):
    fig = fn(*args)
    assert isinstance(fig, matplotlib.figure.Figure)
    given, axs = plt.subplots(n_axes, 1, figsize=(6, 2.5 * n_axes), squeeze=False)
    axs = list(axs.ravel())
    out = fn(*args, **{kw: axs[0] if kw == "ax" else axs})
    assert out is given
    assert all(a.has_data() for a in axs)


def test_every_plot_function_takes_ax_or_axs_and_returns_the_figure(pars, plt):
    c = step_case(pars, -7.3)
    _check(plt, plot_stpm, 3, AbstractSTPM(pars).solve(c.x_init, c.x3_ref, c.d), pars)
    _check(plt, plot_run, 4, simulate_abstract(pars, c, duration=0.01))
    run = run_drive_step(pars, -7.3, duration=0.004, jit=False)
    _check(plt, plot_step, 4, run)
    _check(plt, plot_speed, 3, run)
    rows = [{"status": "ok", "gap": g, "step": s, "oscillating": o}
            for g, s, o in zip(np.linspace(0.0, 0.05, 12), np.linspace(-8, 8, 12), [True, False] * 6)]
    _check(plt, gap_histogram, 1, rows, kw="ax")
    _check(plt, gap_vs_step, 1, rows, kw="ax")


def test_the_library_selects_no_backend():
    from pathlib import Path

    import tscontrol

    root = Path(tscontrol.__file__).parent
    offenders = [p.relative_to(root) for p in root.rglob("*.py")
                 if "matplotlib.use(" in p.read_text() and "commands" not in p.parts]
    assert offenders == []
