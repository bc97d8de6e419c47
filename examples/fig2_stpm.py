"""Fig. 2 of the paper: a time-optimal trajectory of the abstract two-mass system (STPM on Ipopt).

From an arbitrary initial condition (here: the steady state of 3 Nm displaced by a 20 rad/s
shaft oscillation, 1 Nm of load) to the steady state of a -6 Nm reference.  Writes a PNG with x(t) and the
x0 limit, the x1x2 plane and the x2x3 plane, phases e / r / c / ss labelled.

    python examples/fig2_stpm.py [--out fig2_stpm.png]
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402

from tscontrol import DrivePars  # noqa: E402
from tscontrol.models.abstract import steady_state  # noqa: E402
from tscontrol.optimal import AbstractSTPM  # noqa: E402
from tscontrol.optimal.plot import plot_stpm  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="fig2_stpm.png")
    args = ap.parse_args(argv)
    pars = DrivePars()
    a = pars.abstract
    d, x3_from, x3_ref = 1.0, 3.0, -6.0
    # steady state at x3_from, then a shaft oscillation of 20 rad/s in the x1x2 plane
    x0, x1_ss, _, _ = steady_state(a, x3_from, d)
    x1 = x1_ss + 20.0 * np.cos(2.0)
    x2 = 20.0 * np.sin(2.0)
    x_init = np.array([x0, x1, x2, (x0 - x1 / a.k1) / a.sigma])
    res = AbstractSTPM(pars).solve(x_init, x3_ref, d, target="point")
    print(f"T = {res.T * 1e3:.4f} ms, structure {res.structure}, status {res.status}, "
          f"terminal error {res.terminal_error:.1e}, {res.solve_time * 1e3:.1f} ms")
    fig = plot_stpm(res, pars)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return res


if __name__ == "__main__":
    main()
