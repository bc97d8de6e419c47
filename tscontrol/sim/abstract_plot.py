"""Plots of abstract closed-loop runs (matplotlib imported here only; the core never imports it)."""

from __future__ import annotations

import numpy as np

from tscontrol.control.sqtoc import MODES


def plot_run(run, axs=None, title: str | None = None):
    """Time plots of an :class:`~tscontrol.sim.abstract_loop.AbstractRun` and its x1x2 / x2x3 planes.

    Parameters
    ----------
    run : AbstractRun
    axs : four matplotlib Axes (torques, SQTOC mode, x1x2, x2x3), optional
        Drawn into if given, else created in a new figure.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure (the library never calls ``plt.show()``)
    """
    from tscontrol.models.gamma import gamma_curve

    a = run.pars.abstract
    if axs is None:
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=(10, 6.5))
        gs = fig.add_gridspec(3, 2, height_ratios=[1, 1, 1.3])
        ax0 = fig.add_subplot(gs[0, :])
        axs = (ax0, fig.add_subplot(gs[1, :], sharex=ax0), fig.add_subplot(gs[2, 0]), fig.add_subplot(gs[2, 1]))
    ax0, ax1, ax2, ax3 = axs
    fig = ax0.figure
    t_ms = run.t * 1e3
    ax0.plot(t_ms, run.x[:, 0], label="T_e = x0")
    ax0.step(t_ms[:-1], run.T_e_ref, where="post", lw=0.8, label="T_e*")
    ax0.plot(t_ms, run.x[:, 3], label="T_s = x3")
    ax0.axhline(run.x3_ref, color="k", ls=":", lw=0.8)
    for s in (1, -1):
        ax0.axhline(s * a.x0_hat, color="r", ls="--", lw=0.8)
    ax0.set_ylabel("Nm")
    ax0.legend(loc="best", fontsize=8)
    ax1.step(t_ms[:-1], run.mode, where="post")
    ax1.set_yticks(list(MODES.values()), list(MODES.keys()), fontsize=7)
    ax1.set_xlabel("t [ms]")
    ax2.plot(run.x[:, 1], run.x[:, 2])
    ax2.plot(run.x[0, 1], run.x[0, 2], "o", run.x_ss[1], run.x_ss[2], "x")
    ax2.set_xlabel("x1 [rad/s]")
    ax2.set_ylabel("x2 [rad/s]")
    ax3.plot(run.x[:, 2], run.x[:, 3], label="SQTOC")
    g = gamma_curve(run.pars)
    x2s = np.linspace(-1.2 * np.max(np.abs(run.x[:, 2])) - 1, 1.2 * np.max(np.abs(run.x[:, 2])) + 1, 400)
    ax3.plot(x2s, [float(g.Gamma23(v, run.x3_ref, run.d)) for v in x2s], "k--", lw=0.8, label="Gamma_23")
    ax3.plot(run.x[0, 2], run.x[0, 3], "o", run.x_ss[2], run.x_ss[3], "x")
    ax3.set_xlabel("x2 [rad/s]")
    ax3.set_ylabel("x3 [Nm]")
    ax3.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
