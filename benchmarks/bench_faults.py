"""Faults injected into the Fig. 4 step (run_drive_step(pars, -7.3), drive-avg, 0.05 A noise):
the periods in the safe state, the time to the band, the largest current, the torque lost;
and (second table) a NaN-current dropout at full speed in the Fig. 5 scenario (2 pi 50 rad/s
el., t = 0.3 s), where the zero vector is an active short circuit that drives current.

    python benchmarks/bench_faults.py [--plant drive-pwm] [--t-fault 0.002]

Prints markdown tables (docs/safety.md).
"""

import argparse
import math

import numpy as np

from tscontrol import DrivePars
from tscontrol.control.safety import fault_names
from tscontrol.sim.scenarios import Fault, run_drive_step, run_speed_scenario

NAN, INF = float("nan"), float("inf")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--plant", default="drive-avg")
    ap.add_argument("--t-fault", type=float, default=0.002)
    args = ap.parse_args(argv)
    pars = DrivePars()
    t0 = args.t_fault
    cases = [
        ("none", []),
        ("NaN i_a, 5 periods", [Fault("current", t0, 5, NAN)]),
        ("inf i_a, 1 period", [Fault("current", t0, 1, INF)]),
        ("inf theta_enc, 3 periods", [Fault("angle", t0, 3, INF)]),
        ("encoder glitch +0.2 rad (0.6 rad el.), 1 period", [Fault("angle", t0, 1, 0.2)]),
        ("encoder slip +0.5 rad from then on", [Fault("angle", t0, 10**6, 0.5)]),
        ("NaN v_dc, 4 periods", [Fault("v_dc", t0, 4, NAN)]),
        ("stale sample, 6 periods", [Fault("stale", t0, 6)]),
        ("stale sample, 60 periods", [Fault("stale", t0, 60)]),
        ("stale sample, 200 periods", [Fault("stale", t0, 200)]),
        ("1 missed period", [Fault("skip", t0, 1)]),
        ("overrun burst (every 2nd of 20)", [Fault("skip", t0, 20, every=2)]),
        ("NaN i_a, 5 periods at t = 0", [Fault("current", 0.0, 5, NAN)]),
    ]
    base = run_drive_step(pars, -7.3, plant=args.plant)
    print(f"| fault (at t = {1e3 * t0:g} ms) | first flag [period] | flags | safe periods | time to band [ms] "
          f"| max i_s/I_max | max abs(T_e - T_e fault-free) [Nm] |")
    print("|---|---|---|---|---|---|---|")
    for name, faults in cases:
        run = run_drive_step(pars, -7.3, plant=args.plant, faults=faults, counter_start=65500)
        m = run.metrics()
        fl = run["fault_flags"].astype(int)
        k = np.flatnonzero(fl)
        names = sorted({n for f in fl[k] for n in fault_names(f)} - {"recovering"}) if k.size else []
        ttb = m["time_to_band"]
        ttb_s = f"{1e3 * ttb:.2f}" if math.isfinite(ttb) else "not in band"
        print(f"| {name} | {k[0] if k.size else '-'} | {', '.join(names) or '-'} | {int(run['safe_state'].sum())} "
              f"| {ttb_s} | {m['max_i_s_ratio']:.3f} | {np.abs(run.T_e - base.T_e).max():.2f} |")
    print()
    t_f = 0.3
    k = int(round(t_f / pars.h))
    print(f"| NaN i_a at t = {t_f} s (speed mode, omega_l = 2 pi 50 rad/s el.) | safe periods | max i_s/I_max "
          f"in the safe state | latched over-current | abs(omega_l - fault-free) at 0.34 s [rad/s el.] |")
    print("|---|---|---|---|---|")
    base = run_speed_scenario(pars, plant=args.plant, duration=0.36)
    j = int(round(0.34 / pars.h))
    for n in (1, 5, 20, 100, 300):
        run = run_speed_scenario(pars, plant=args.plant, duration=0.36, faults=[Fault("current", t_f, n, NAN)])
        safe = run["safe_state"] > 0.5
        fl = run["fault_flags"].astype(int)
        print(f"| {n} periods ({1e3 * n * pars.h:.2f} ms) | {int(safe.sum())} | {run.i_s[safe].max() / pars.I_max:.3f} "
              f"| {'yes' if np.any(fl & 1) else 'no'} | {abs(run['omega_l'][j] - base['omega_l'][j]):.2f} |")


if __name__ == "__main__":
    main()
