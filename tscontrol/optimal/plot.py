"""Figures of time-optimal solutions (Fig. 2 of the paper).  Imports matplotlib: import lazily."""

from __future__ import annotations

import numpy as np


def _phase_labels(res):
    """Phase of each effective arc: e(xpansion) / r(ollback) / c(ontraction), holds joined to the ramp before."""
    if len(res.durations) == 0:  # already at the target: no arc
        return []
    ctrl = np.asarray(res.controls, float).reshape(len(res.durations), -1)
    if ctrl.shape[1] != 1:  # drive: voltage vectors, no e / r / c reading
        return [""] * len(ctrl)
    ctrl = ctrl[:, 0]
    ramps = [i for i, u in enumerate(ctrl) if u != 0.0]
    labels = [""] * len(ctrl)
    for k, i in enumerate(ramps):
        name = "e" if k == 0 else ("c" if k == len(ramps) - 1 else "r")
        labels[i] = name
        j = i + 1
        while j < len(ctrl) and ctrl[j] == 0.0:
            labels[j] = name + " (hold)"
            j += 1
    return labels


#: Axis labels of the abstract state eq. (9) with units (x1, x2 in electrical rad/s).
AXIS_LABELS = ("x0 = T_e [Nm]", "x1 = k1 (T_e - sigma T_s) [rad/s]", "x2 = omega_m - omega_l [rad/s]", "x3 = T_s [Nm]")


def plot_stpm(res, pars, axs=None, n: int = 600, title: str | None = None):
    """Fig. 2: x(t) with the x0 limit, the x1x2 plane and the x2x3 plane, phases e / r / c / ss.

    Parameters
    ----------
    res : STPMResult
    pars : DrivePars
    axs : three matplotlib Axes (time, x1x2, x2x3), optional
        Drawn into if given, else created in a new figure.
    n : int
        Samples of the trajectory.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    a = pars.abstract
    if axs is None:
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=(10, 8), constrained_layout=True)
        gs = fig.add_gridspec(2, 2)
        axs = (fig.add_subplot(gs[0, :]), fig.add_subplot(gs[1, 0]), fig.add_subplot(gs[1, 1]))
    ax_t, ax12, ax23 = axs
    fig = ax_t.figure
    t, X = res.trajectory(n)
    t_ss = max(res.T * 0.25, 1e-3)
    t_tail = np.linspace(res.T, res.T + t_ss, 50)
    X_tail = np.repeat(res.x_ss[None, :], t_tail.size, axis=0)
    ms = 1e3
    scale = [1.0, 1.0 / 10, 1.0 / 10, 1.0]
    names = ["x0 = T_e [Nm]", "x1 / 10 [rad/s]", "x2 / 10 [rad/s]", "x3 = T_s [Nm]"]
    for i in range(4):
        (line,) = ax_t.plot(t * ms, X[:, i] * scale[i], label=names[i])
        ax_t.plot(t_tail * ms, X_tail[:, i] * scale[i], color=line.get_color(), ls=":")
    ax_t.axhline(a.x0_hat, color="k", ls="--", lw=0.8)
    ax_t.axhline(-a.x0_hat, color="k", ls="--", lw=0.8)
    ax_t.text(0, a.x0_hat, r" $\hat{x}_0$", va="bottom")
    ends = np.concatenate([[0.0], np.cumsum(res.durations)])
    for lab, t0, t1 in zip(_phase_labels(res), ends[:-1], ends[1:]):
        ax_t.axvline(t1 * ms, color="0.7", lw=0.6)
        ax_t.text(0.5 * (t0 + t1) * ms, -a.x0_hat * 1.12, lab.split()[0] if lab else "", ha="center", va="top")
    ax_t.text((res.T + 0.5 * t_ss) * ms, -a.x0_hat * 1.12, "ss", ha="center", va="top")
    ax_t.set_ylim(-a.x0_hat * 1.3, a.x0_hat * 1.2)
    ax_t.set_xlabel("t [ms]")
    ax_t.legend(loc="upper right", fontsize=8, ncol=2)
    ax_t.set_title(title or f"time-optimal transfer (STPM): T = {res.T * ms:.4f} ms, {res.structure}")
    for ax, (i, j) in ((ax12, (1, 2)), (ax23, (2, 3))):
        ax.plot(X[:, i], X[:, j], color="C0")
        sw = res.sample(res.switch_times) if len(res.switch_times) else np.zeros((0, 4))
        ax.plot(sw[:, i], sw[:, j], "k.", ms=5)
        ax.plot(X[0, i], X[0, j], "o", mfc="none", color="k")
        ax.plot(res.x_ss[i], res.x_ss[j], "x", color="k")
        ax.set_xlabel(AXIS_LABELS[i])
        ax.set_ylabel(AXIS_LABELS[j])
        ax.grid(alpha=0.3)
    ax12.set_title("x1 x2 plane")
    ax23.set_title("x2 x3 plane")
    return fig
