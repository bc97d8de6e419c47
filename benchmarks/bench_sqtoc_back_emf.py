"""The back-EMF-aware SQTOC variant on the full drive (beyond the paper).

Section 5 of the paper suspects that the overshoot of Fig. 4 comes from neglecting the
back-EMF in the SQTOC's predictions. ``SQTOCConfig.back_emf`` (on in the default) makes the actuation
available for raising / lowering the torque asymmetric,
``u in [-u_hat - omega_m psi_m, u_hat - omega_m psi_m]``. This runs T_s steps on the
averaged drive plant (``tscontrol.sim.scenarios.run_drive_step``, Kalman filter + SQTOC +
modulated PTC, no measurement noise) at several load speeds, with and without it, and prints
time to band and overshoot, for the SQTOC preset ``--sqtoc`` (default ``settle``).

    python benchmarks/bench_sqtoc_back_emf.py [--sqtoc settle|equilibrium|paper]
"""

import argparse
import dataclasses
import math

import numpy as np

from tscontrol import DrivePars
from tscontrol.control.controller import ControllerConfig
from tscontrol.control.sqtoc import SQTOC_PRESETS, sqtoc_preset
from tscontrol.sim.scenarios import run_drive_step


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sqtoc", default="settle", choices=SQTOC_PRESETS)
    args = ap.parse_args(argv)
    pars = DrivePars()
    base = sqtoc_preset(args.sqtoc)
    cfgs = {be: ControllerConfig(sqtoc=dataclasses.replace(base, back_emf=be)) for be in (False, True)}
    print(f"SQTOC preset {args.sqtoc}\n")
    print("| step [Nm] | load speed [Hz el.] | time to band [ms] without / with back-EMF | overshoot [Nm] without / with back-EMF |")
    print("|---|---|---|---|")
    gains, ov = [], []
    for x3_from, x3_ref in ((0.0, -7.3), (0.0, 7.3), (-3.0, 3.0), (2.0, -2.0)):
        for f_l in (-100.0, -50.0, 0.0, 50.0, 100.0):
            res = {}
            for be, cfg in cfgs.items():
                run = run_drive_step(pars, x3_ref, x3_from, omega_l0=2 * math.pi * f_l, duration=0.03,
                                     noise_std=0.0, controller_config=cfg)
                m = run.metrics()
                res[be] = (m["time_to_band"], m["overshoot"])
            (t0, o0), (t1, o1) = res[False], res[True]
            gains.append((t1 - t0) / t0)
            ov.append((o0, o1))
            print(f"| {x3_from:+.1f} -> {x3_ref:+.1f} | {f_l:+.0f} | {t0 * 1e3:.3f} / {t1 * 1e3:.3f} | {o0:.3f} / {o1:.3f} |")
    ov = np.array(ov)
    print(f"\nmedian change of the time to band {100 * np.median(gains):+.2f} %, worst {100 * np.max(gains):+.2f} %;"
          f" median overshoot {np.median(ov[:, 0]):.3f} -> {np.median(ov[:, 1]):.3f} Nm,"
          f" worst {ov[:, 0].max():.3f} -> {ov[:, 1].max():.3f} Nm")


if __name__ == "__main__":
    main()
