"""Fig. 3 of the paper: an SQTOC trajectory beside the STPM trajectory for the same case.

The x1x2 and x2x3 planes with the Gamma curve, the expansion predictions x_e (squares) and
the rollback predictions x_r (crosses) with u = u_e and u = 0 at a few samples, and the
rollback circle and contraction circle of eqs. (44)-(45) at the sample where the decision
turns to rollback.  Writes ``fig3_sqtoc.png`` (or the path given as first argument).

    MPLBACKEND=Agg python examples/fig3_sqtoc.py [out.png]
"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tscontrol import DrivePars  # noqa: E402
from tscontrol.cases import step_case  # noqa: E402
from tscontrol.control.sqtoc import MODES, sqtoc_numeric  # noqa: E402
from tscontrol.models import gamma_curve  # noqa: E402
from tscontrol.optimal import AbstractSTPM  # noqa: E402
from tscontrol.sim.abstract_loop import simulate_abstract  # noqa: E402


def main(out="fig3_sqtoc.png"):
    pars = DrivePars()
    a = pars.abstract
    case = step_case(pars, -7.3, 0.0)  # the Fig. 4 step
    run = simulate_abstract(pars, case, duration=0.008)
    opt = AbstractSTPM(pars).solve(case.x_init, case.x3_ref, case.d, target="point")
    t_o, x_o = opt.trajectory(600)
    g = gamma_curve(pars)
    x1_ss = run.x_ss[1]

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.2))
    ax1.plot(x_o[:, 1], x_o[:, 2], "0.6", lw=3, label="STPM")
    ax1.plot(run.x[:, 1], run.x[:, 2], "C0", lw=1.2, label="SQTOC")
    ax2.plot(x_o[:, 2], x_o[:, 3], "0.6", lw=3, label="STPM")
    ax2.plot(run.x[:, 2], run.x[:, 3], "C0", lw=1.2, label="SQTOC")
    info = g.info(case.x3_ref, case.d)
    r_p, r_m = float(info[4]), float(info[5])
    x2s = np.linspace(-r_p, r_m, 600)  # Gamma proper, without the tip extension
    gam = np.array([np.asarray(g.point(v, case.x3_ref, case.d)[0]).ravel() for v in x2s])
    ax1.plot(gam[:, 1], gam[:, 2], "k--", lw=0.8, label="Gamma")
    ax2.plot(x2s, gam[:, 3], "k--", lw=0.8, label="Gamma_23")
    # predictions at a few samples and at the first rollback decision
    k_roll = int(np.flatnonzero((run.mode == MODES["blended"]) | (run.mode == MODES["rollback"]))[0])
    for k in (k_roll - 25, k_roll - 10, k_roll):
        o = sqtoc_numeric(pars, run.x[k], case.d, case.x3_ref)
        for key, mk, col, ms in (("x_e", "s", "C1", 9), ("x_r", "x", "C1", 9), ("x_e0", "s", "C2", 5),
                                 ("x_r0", "x", "C2", 5)):
            p = o[key]
            ax1.plot(p[1], p[2], mk, color=col, ms=ms, mfc="none")
            ax2.plot(p[2], p[3], mk, color=col, ms=ms, mfc="none")
        ax1.plot([run.x[k, 1], o["x_r"][1]], [run.x[k, 2], o["x_r"][2]], ":", color="C1", lw=0.6)
    o = sqtoc_numeric(pars, run.x[k_roll], case.d, case.x3_ref)
    s = np.sign(o["u_e"])
    th = np.linspace(0, 2 * np.pi, 300)
    rr = np.hypot(o["x_e"][1] - x1_ss, o["x_e"][2] + s * a.r)
    ax1.plot(x1_ss + rr * np.cos(th), -s * a.r + rr * np.sin(th), color="C1", lw=0.5, alpha=0.6)
    ax1.plot(x1_ss + a.r * np.cos(th), s * a.r + a.r * np.sin(th), color="C3", lw=0.5, alpha=0.6)
    ax1.plot(case.x_init[1], case.x_init[2], "ko", mfc="none")
    ax1.plot(run.x_ss[1], run.x_ss[2], "kx")
    ax2.plot(case.x_init[2], case.x_init[3], "ko", mfc="none")
    ax2.plot(run.x_ss[2], run.x_ss[3], "kx")
    lim = 1.15 * np.abs(run.x[:, 1:3]).max()
    ax1.set_xlim(-lim, lim)
    ax1.set_ylim(-lim, lim)
    ax1.set_aspect("equal")
    ax1.set_xlabel("x1 [rad/s]")
    ax1.set_ylabel("x2 [rad/s]")
    ax2.set_xlabel("x2 [rad/s]")
    ax2.set_ylabel("x3 = T_s [Nm]")
    ax1.legend(fontsize=7, loc="upper right")
    ax2.legend(fontsize=7)
    fig.suptitle(
        f"SQTOC vs STPM, 0 -> -7.3 Nm: time to band {run.time_to_band() * 1e3:.3f} ms, "
        f"STPM to x_ss {opt.T * 1e3:.3f} ms  \n(squares x_e, crosses x_r; large orange: u = u_e, small green: u = 0)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    return fig


if __name__ == "__main__":
    main(*sys.argv[1:2])
