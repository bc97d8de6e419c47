"""Plots of a batch (matplotlib; imported only when plots are written, no backend selected here).

Every function takes an optional ``ax`` (one Axes) or ``axs`` (several), drawn into if given,
else created, and returns the figure.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def _plt():
    import matplotlib.pyplot as plt

    return plt


def gap_histogram(rows, ax=None):
    """Histogram of the quasi-optimality gaps [%] of the ``ok`` rows; returns the figure."""
    if ax is None:
        _, ax = _plt().subplots(figsize=(5, 3.2))
    gaps = [100 * r["gap"] for r in rows if r.get("status") == "ok" and isinstance(r.get("gap"), float) and math.isfinite(r["gap"])]
    ax.hist(gaps, bins=min(40, max(5, len(gaps) // 3)), color="tab:blue", alpha=0.8)
    ax.set_xlabel("quasi-optimality gap [%]")
    ax.set_ylabel("cases")
    ax.set_title("SQTOC time to band vs STPM optimum")
    return ax.figure


def gap_vs_step(rows, ax=None):
    """The gap [%] against the size of the step, from rest and with the shaft oscillating; returns the figure."""
    if ax is None:
        _, ax = _plt().subplots(figsize=(5, 3.2))
    ok = [r for r in rows if r.get("status") == "ok" and isinstance(r.get("gap"), float) and math.isfinite(r["gap"])]
    osc = np.array([bool(r["oscillating"]) for r in ok])
    step = np.array([r["step"] for r in ok])
    gap = np.array([100 * r["gap"] for r in ok])
    if ok:
        ax.scatter(step[~osc], gap[~osc], s=10, label="from rest")
        ax.scatter(step[osc], gap[osc], s=10, label="shaft oscillating")
        ax.legend(fontsize=8)
    ax.set_xlabel("torsional-torque step x3* - x3(0) [Nm]")
    ax.set_ylabel("gap [%]")
    return ax.figure


def worst_case(result, axs=None):
    """The worst case's closed-loop trajectory beside its STPM optimum (abstract model): the
    settle optimum (entry and the tail that stays in the band) unless the batch was run
    without it, then the band optimum.

    ``axs``: two Axes (T_s, T_e), optional.  Returns the figure, or ``None`` without a worst case.
    """
    from tscontrol.cases import make_case
    from tscontrol.params import DrivePars

    s = result.summary
    if not s["worst_cases"]:
        return None
    w = s["worst_cases"][0]
    pars = DrivePars.from_dict(s["params_controller"])
    case = make_case(pars, w["seed"], w["index"], result.config.mismatch)
    from tscontrol.optimal import AbstractSTPM
    from tscontrol.sim.abstract_loop import simulate_abstract

    target = "settle" if result.config.settle else "band"
    opt = AbstractSTPM(pars).solve(case.x_init, case.x3_ref, case.d, target=target)
    t_opt, x_opt = opt.trajectory(400)  # settle: the entry and the tail that stays in the band
    if result.config.plant == "abstract":
        run = simulate_abstract(pars, case, duration=result.config.duration, plant_pars=case.plant_pars(pars))
        t_run, x_run = run.t, run.x
    else:
        from tscontrol.sim.scenarios import run_drive_step

        drun = run_drive_step(pars, case.x3_ref, d=case.d, omega_l0=case.omega_l0, plant=result.config.plant,
                              duration=result.config.duration, plant_pars=case.plant_pars(pars),
                              x_init=case.x_init, seed=case.index)
        t_run, x_run = drun.t, drun.abstract_state()
    if axs is None:
        _, axs = _plt().subplots(2, 1, figsize=(6, 5), sharex=True)
    from tscontrol.targets import band_halfwidth

    t_end = 1e3 * min(result.config.duration, 3 * max(w["time_to_band"], w["T_opt"]))
    label = "SQTOC" if result.config.plant == "abstract" else f"SQTOC on {result.config.plant}"
    a = pars.abstract
    hw = band_halfwidth(pars)
    x_ss = np.asarray(opt.x_ss, float)
    t_opt_ms, x_opt = 1e3 * np.asarray(t_opt), np.asarray(x_opt)
    for ax, i, name in ((axs[0], 3, "T_s"), (axs[1], 0, "T_e")):
        ax.axhspan(x_ss[i] - hw[i], x_ss[i] + hw[i], color="tab:green", alpha=0.15, lw=0,
                   label=f"target band of {name}")
        ax.plot(1e3 * t_run, x_run[:, i], label=f"{label} {name}")
        ax.plot(t_opt_ms, x_opt[:, i], "--", color="tab:orange", label=f"STPM {target} optimum {name} (abstract model)")
        # mark where the optimum enters the band (and, for the band target, where it ends)
        x_T = np.asarray(opt.sample(np.array([opt.T])), float).reshape(-1, 4)[0]
        ax.plot(1e3 * opt.T, x_T[i], "o", color="tab:orange", ms=5)
        ax.axvline(1e3 * opt.T, color="tab:orange", lw=0.6, ls=":",
                   label=f"optimum enters the band{' for good' if target == 'settle' else ''}, T = {1e3 * opt.T:.2f} ms")
    axs[0].axhline(case.x3_ref, color="k", lw=0.7, label=f"reference x3* = {case.x3_ref:.2f} Nm")
    axs[0].set_ylabel("T_s [Nm]")
    axs[0].legend(fontsize=7, loc="best")
    axs[0].set_title(f"worst case: seed {w['seed']}, index {w['index']}, gap {100 * w['gap']:.2f} %")
    axs[1].axhline(x_ss[0], color="k", lw=0.7, label=f"steady state T_e = {x_ss[0]:.2f} Nm (eq. (15))")
    for sgn in (-1, 1):
        axs[1].axhline(sgn * a.x0_hat, color="r", lw=0.7,
                       label=f"torque limit +-x0_hat = {a.x0_hat:.2f} Nm" if sgn > 0 else None)
    axs[1].set_ylabel("T_e [Nm]")
    axs[1].set_xlabel("t [ms]")
    axs[1].set_xlim(0, t_end)
    axs[1].legend(fontsize=7, loc="best")
    return axs[0].figure


def write_plots(result, out: Path) -> list[Path]:
    plt = _plt()
    out = Path(out)
    paths = []
    for name, fn in (("gap_hist.png", lambda: gap_histogram(result.rows)), ("gap_vs_step.png", lambda: gap_vs_step(result.rows)),
                     ("worst_case.png", lambda: worst_case(result))):
        fig = fn()
        if fig is None:
            continue
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        paths.append(out / name)
    return paths
