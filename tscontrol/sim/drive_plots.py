"""Figures of drive runs like the paper's Fig. 4 (T_s step) and Fig. 5 (speed test).

Imported lazily by the CLI and the examples (matplotlib is not imported by the core, and
no backend is selected here).  Every function takes optional ``axs`` (drawn into if given,
else created) and returns the figure.
"""

from __future__ import annotations

import math


def _plt():
    import matplotlib.pyplot as plt

    return plt


def plot_step(run, axs=None, title=None):
    """Fig. 4: torques (T_e, T_e*, T_s, T_s*, estimate), speeds, currents and duty cycles.

    ``axs``: four matplotlib Axes (torques, T_s, speeds, currents), optional.  Returns the figure.
    """
    if axs is None:
        fig, axs = _plt().subplots(4, 1, figsize=(7.5, 8.0), sharex=True)
    axes = axs
    fig = axes[0].figure
    t = (run.t - run.t_step) * 1e3
    ax = axes[0]
    ax.plot(t, run.T_e, label="$T_e$", lw=1.0)
    ax.plot(t, run["T_e_ref"], label="$T_e^*$ (SQTOC)", lw=0.8, alpha=0.7)
    ax.axhline(run.pars.abstract.x0_hat, color="k", lw=0.6, ls=":")
    ax.axhline(-run.pars.abstract.x0_hat, color="k", lw=0.6, ls=":")
    ax.set_ylabel("torque [Nm]")
    ax.legend(loc="best", fontsize=8, ncol=2)
    ax = axes[1]
    ax.plot(t, run["T_s"], label="$T_s$", lw=1.2)
    ax.plot(t, run["T_s_hat"], label=r"$\hat T_s$ (Kalman)", lw=0.8, alpha=0.8)
    ax.plot(t, run["T_s_ref"], "k--", label="$T_s^*$", lw=0.8)
    ax.set_ylabel("torque [Nm]")
    ax.legend(loc="best", fontsize=8, ncol=3)
    ax = axes[2]
    ax.plot(t, run["omega_m"], label=r"$\omega_m$", lw=1.0)
    ax.plot(t, run["omega_l"], label=r"$\omega_l$", lw=1.0)
    ax.set_ylabel("speed [rad/s el.]")
    ax2 = ax.twinx()
    ax2.plot(t, run["omega_m"] - run["omega_l"], color="C3", lw=0.8, label=r"$\omega_m-\omega_l$")
    ax2.set_ylabel(r"$\omega_m-\omega_l$", color="C3")
    ax.legend(loc="upper left", fontsize=8)
    ax = axes[3]
    ax.plot(t, run["i_d"], label="$i_d$", lw=1.0)
    ax.plot(t, run["i_q"], label="$i_q$", lw=1.0)
    ax.plot(t, run.i_s, label=r"$|i_s|$", lw=0.8)
    ax.axhline(run.plant_pars.I_max, color="k", lw=0.6, ls=":")
    ax.set_ylabel("current [A]")
    ax.set_xlabel("time after the step [ms]")
    ax.legend(loc="best", fontsize=8, ncol=3)
    for a in axes:
        a.grid(alpha=0.3)
    m = run.metrics()
    fig.suptitle(title or (f"T_s* {run.x3_from:g} -> {run.x3_ref:g} Nm on {run.plant}: time to band "
                           f"{m['time_to_band'] * 1e3:.2f} ms, overshoot {m['overshoot']:.2f} Nm"), fontsize=10)
    fig.tight_layout()
    return fig


def plot_speed(run, axs=None, title=None):
    """Fig. 5: load speed and reference, torques, current.

    ``axs``: three matplotlib Axes (speeds, torques, current), optional.  Returns the figure.
    """
    if axs is None:
        fig, axs = _plt().subplots(3, 1, figsize=(7.5, 7.0), sharex=True)
    axes = axs
    fig = axes[0].figure
    t = run.t
    ax = axes[0]
    ax.plot(t, run["ref"], "k--", lw=0.8, label=r"$\omega_l^*$")
    ax.plot(t, run["omega_l"], lw=1.0, label=r"$\omega_l$")
    ax.plot(t, run["omega_m"], lw=0.8, alpha=0.7, label=r"$\omega_m$")
    ax.set_ylabel("speed [rad/s el.]")
    ax.legend(loc="best", fontsize=8, ncol=3)
    ax = axes[1]
    ax.plot(t, run.T_e, lw=0.6, label="$T_e$")
    ax.plot(t, run["T_s"], lw=1.0, label="$T_s$")
    ax.plot(t, run["T_s_ref"], "k--", lw=0.8, label="$T_s^*$ (PI)")
    ax.plot(t, run["T_l"], lw=0.8, label="$T_l$")
    ax.set_ylabel("torque [Nm]")
    ax.legend(loc="best", fontsize=8, ncol=4)
    ax = axes[2]
    ax.plot(t, run.i_s, lw=0.6, label=r"$|i_s|$")
    ax.plot(t, 5 * run["lqr_active"], lw=0.6, label="LQR active (x5)")
    ax.axhline(run.plant_pars.I_max, color="k", lw=0.6, ls=":")
    ax.set_ylabel("current [A]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="best", fontsize=8)
    for a in axes:
        a.grid(alpha=0.3)
    fig.suptitle(title or f"speed start-up to {run.info.get('omega_ref', 2 * math.pi * 50):.1f} rad/s el., "
                          f"reversal, load impact ({run.plant})", fontsize=10)
    fig.tight_layout()
    return fig


def save(fig, path, dpi=90):
    fig.savefig(path, dpi=dpi)
    _plt().close(fig)
