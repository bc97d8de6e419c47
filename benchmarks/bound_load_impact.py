"""How soon can a load impact be seen at all with the motor encoder?  A Cramer-Rao bound.

The robustness benchmarks' load-impact row (a +2 Nm load step 2 ms into each case) is the
one the commissioned controller does not settle within 3x the optimum.  This script asks how
much of that is the sensor.  Suppose an estimator knows that a load step happens at 2 ms and
knows everything else exactly; only the step's size is unknown.  Its size enters the motor
angle linearly, as ``size * g(t)``, where ``g`` is the motor angle's response to a unit load
step: the drive's mechanics, eq. (1), at a fixed motor torque.  Four integrations separate the
load torque from the motor angle.  The encoder's quantisation is taken as white noise,
``q/sqrt(12)`` with ``q = 2 pi p/lines``.  This is optimistic: at low speed the error is
correlated.  No unbiased estimator then knows the size better than the Cramer-Rao standard
deviation ``sigma / sqrt(sum g(t_k)^2)`` from the samples up to ``t``.

The first table gives that bound against the time since the impact.  The second gives, for
each seeded case, the time left between the impact and the 3x deadline (``3 T*``), and the
bound at that deadline.  The step's size sets how far the drive's equilibrium moves (the motor
torque by ``(sigma-1)`` times it) and how large the shaft oscillation it starts is.  While the
bound is well above the T_s band half-width (0.226 Nm), no controller can have corrected that
response by the deadline.

    python benchmarks/bound_load_impact.py [--cases 20] [--lines 4096]
"""

from __future__ import annotations

import argparse

import numpy as np
import scipy.linalg

from tscontrol import DrivePars
from tscontrol.cases import generate_cases
from tscontrol.control.kalman import mechanics_matrices
from tscontrol.optimal import AbstractSTPM
from tscontrol.targets import band_halfwidth

T_IMPACT = 0.002


def unit_step_response(pars: DrivePars, duration: float) -> np.ndarray:
    """Motor angle [rad el.] at the samples after a 1 Nm load step, motor torque held."""
    A, _ = mechanics_matrices(pars)
    b_l = A[:, 4].copy()  # d/dT_l of the mechanics (load torque as an input)
    A = A.copy()
    A[:, 4] = 0.0
    M = np.zeros((6, 6))
    M[:5, :5] = A
    M[:5, 5] = b_l
    Md = scipy.linalg.expm(M * pars.h)
    Ad, Bd = Md[:5, :5], Md[:5, 5]
    x = np.zeros(5)
    out = []
    for _ in range(int(round(duration / pars.h))):
        x = Ad @ x + Bd
        out.append(x[1])
    return np.array(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lines", type=int, default=4096)
    args = ap.parse_args()
    pars = DrivePars()
    g = unit_step_response(pars, 0.05)
    sigma = 2 * np.pi * pars.p / args.lines / np.sqrt(12.0)
    info = np.cumsum(g**2) / sigma**2

    def bound(dt):
        n = int(dt / pars.h)
        return float(1.0 / np.sqrt(info[n - 1])) if n >= 1 else float("inf")

    hw = band_halfwidth(pars)[3]
    print(f"Load step of known timing, unknown size; {args.lines}-line encoder (white quantisation, "
          f"sigma {sigma * 1e3:.2f} mrad el.)\n")
    print(f"{'time since the step [ms]':>26}{'Cramer-Rao std of the size [Nm]':>34}")
    for dt in (0.002, 0.003, 0.004, 0.005, 0.006, 0.007, 0.008, 0.010, 0.012):
        print(f"{dt * 1e3:>26.0f}{bound(dt):>34.3f}")
    stpm = AbstractSTPM(pars)
    cases = generate_cases(pars, args.cases, args.seed)
    print(f"\nPer case (seed {args.seed}): the 3x deadline and the bound there (T_s band half-width {hw:.3f} Nm)\n")
    print(f"{'case':>5}{'T* [ms]':>9}{'3 T* [ms]':>11}{'left after the impact [ms]':>28}{'bound there [Nm]':>18}")
    above = 0
    for c in cases:
        T = stpm.solve(c.x_init, c.x3_ref, c.d, target="band").T
        left = 3 * T - T_IMPACT
        b = bound(left)
        above += b > hw
        print(f"{c.index:>5}{T * 1e3:>9.2f}{3 * T * 1e3:>11.2f}{left * 1e3:>28.2f}{b:>18.3f}")
    print(f"\n{above} of {len(cases)} cases: at the 3x deadline the impact's size is not known to the band "
          f"half-width of T_s, not even by an estimator that knows when it comes.")


if __name__ == "__main__":
    main()
