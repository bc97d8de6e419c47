"""Simulation speed of the full drive with the full controller, beside motulator 0.5.0.

Runs one simulated second (21,698 periods of h = 46.088 us) of the Fig. 5 speed scenario
(SQTOC + LQR, PTC with MTPA, Kalman filter, speed PI, on the dq drive with the two-mass
shaft) on the average-inverter plant and on the switched centre-aligned-PWM plant, and
prints seconds of wall time per simulated second (best of ``--repeat``; the one-off build
and gcc compile time is printed apart).

For scale it runs motulator 0.5.0 (an independent drive simulator: a PMSM with its own
two-mass mechanics and its own current-vector control with a speed PI, sampled at the
same period) on the same scenario (speed reference 0 -> 2 pi 50 rad/s el. at 0.05 s,
reversal at 0.35 s, -4 Nm load at 0.7 s) with its zero-order-hold PWM model and with its
carrier comparison, for ``--motulator-time`` simulated seconds (default the whole second).
motulator 0.5.0's ``TwoMassMechanicalSystem`` starts with ``exp_j_theta_M = 0``, a rotor
angle that never turns, so its own controller would read a rotor angle of 0 for ever and
its motor would not follow the reference; the snippet sets ``exp_j_theta_M = complex(1)``.
A second table prints the load speed both simulators reach (mean over the last 50 ms
before the reversal, before the load impact and at the end) against the reference, so a
simulator that does not track is seen at once.  motulator is *not* a dependency of
tscontrol; to include it::

    python -m pip install motulator==0.5.0
    python benchmarks/bench_drive_sim.py

or, to keep it out of this environment, install it in another interpreter (a venv made with
``--system-site-packages`` works) and pass ``--motulator-python PATH/TO/python``.  When it
cannot be imported or run, the table says so.

    python benchmarks/bench_drive_sim.py [--repeat 3] [--motulator-time 1.0] [--json]

``--back-emf`` prints instead the table of item 7 (beyond the paper): time to band and
overshoot of T_s steps of +-7.3 Nm at 0 and 1000 rpm with the SQTOC preset ``--sqtoc``
(default ``settle``, the default controller; ``equilibrium``, the previous default) without and
with its back-EMF-aware predictions (``back_emf``), median over ``--seeds`` noise seeds,
beside the full-drive STPM optimum of the same step.  ``--gap N`` prints the time to
band over ``N`` cases of the shared case generator against the abstract STPM optimum, for
a few controller variants (the comparison harness does this at scale).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time

MOTULATOR_SNIPPET = r"""
import json, sys, time
import numpy as np
import motulator
from motulator.drive import model
import motulator.drive.control.sm as control
from motulator.drive.utils import SynchronousMachinePars, TwoMassMechanicalSystemPars
t_stop, use_pwm, h = float(sys.argv[1]), sys.argv[2] == "pwm", float(sys.argv[3])
par = SynchronousMachinePars(n_p=3, R_s=2.2, L_d=8.4e-3, L_q=11.1e-3, psi_f=0.226)
machine = model.SynchronousMachine(par)
mech = model.TwoMassMechanicalSystem(
    TwoMassMechanicalSystemPars(J_M=3.265e-3, J_L=8.815e-3, K_S=260.657, C_S=0.0),
    tau_L=lambda t: (t > 0.7) * -4.0)
mech.state.exp_j_theta_M = complex(1)  # 0.5.0 starts it at 0: the rotor angle would never turn
converter = model.VoltageSourceConverter(u_dc=560.0)
mdl = model.Drive(converter, machine, mech)
if use_pwm:
    mdl.pwm = model.CarrierComparison()
cfg = control.CurrentReferenceCfg(par, nom_w_m=2 * np.pi * 50, max_i_s=15.0)
ctrl = control.CurrentVectorControl(par, cfg, T_s=h, J=3.265e-3 + 8.815e-3, sensorless=False)
ctrl.ref.w_m = lambda t: (t > 0.05) * 2 * np.pi * 50 * (1 - 2 * (t > 0.35))
sim = model.Simulation(mdl, ctrl)
t0 = time.perf_counter()
sim.simulate(t_stop=t_stop)
wall = time.perf_counter() - t0
from importlib.metadata import version
d = mdl.mechanics.data
speeds = {}
for a, b in WINDOWS:
    m = (d.t >= a) & (d.t < b)
    if m.any():
        speeds[f"{a:g}-{b:g}"] = float(np.mean(d.w_L[m]))  # mechanical rad/s
print(json.dumps({"wall": wall, "t_stop": t_stop, "version": version("motulator"), "speeds": speeds}))
"""

#: Windows [s] over which the achieved load speed is averaged: before the reversal, before
#: the load impact, at the end of the second.
WINDOWS = ((0.30, 0.35), (0.65, 0.70), (0.95, 1.0))
MOTULATOR_SNIPPET = f"WINDOWS = {WINDOWS!r}\n" + MOTULATOR_SNIPPET


def speed_reference(t: float, omega_ref: float) -> float:
    """The scenario's load-speed reference [same unit as ``omega_ref``] at time ``t`` [s]."""
    return 0.0 if t < 0.05 else (omega_ref if t < 0.35 else -omega_ref)


def bench_tscontrol(repeat: int):
    from tscontrol import DrivePars
    from tscontrol.sim.scenarios import get_loop, run_speed_scenario

    pars = DrivePars()
    rows = []
    for plant in ("drive-avg", "drive-pwm"):
        t0 = time.perf_counter()
        loop = get_loop(pars, plant)
        build = time.perf_counter() - t0
        run_speed_scenario(pars, plant=plant, duration=0.01)  # warm-up
        best = math.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            run = run_speed_scenario(pars, plant=plant, duration=1.0)
            best = min(best, time.perf_counter() - t0)
        n = len(run.t)
        speeds = {}
        for a, b in WINDOWS:
            m = (run.t >= a) & (run.t < b)
            speeds[f"{a:g}-{b:g}"] = float(run["omega_l"][m].mean() / pars.p)  # mechanical rad/s
        rows.append(dict(simulator="tscontrol", model=plant, wall_per_sim_s=best, periods=n,
                         us_per_period=best / n * 1e6, build_s=build, speeds=speeds,
                         compiled=loop._chunk_fn.class_name() == "External",
                         instructions=loop.step_function.n_instructions()))
    return rows


def bench_motulator(sim_time: float, python: str | None, h: float):
    rows = []
    exe = python or sys.executable
    for mode, label in (("zoh", "motulator ZOH PWM"), ("pwm", "motulator carrier comparison")):
        try:
            proc = subprocess.run([exe, "-c", MOTULATOR_SNIPPET, str(sim_time), mode, str(h)],
                                  capture_output=True, text=True, timeout=3600)
        except (OSError, subprocess.TimeoutExpired) as exc:
            rows.append(dict(simulator="motulator 0.5.0", model=label, error=str(exc)))
            continue
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["failed"])[-1]
            rows.append(dict(simulator="motulator 0.5.0", model=label, error=last))
            continue
        out = json.loads(proc.stdout.strip().splitlines()[-1])
        rows.append(dict(simulator=f"motulator {out['version']}", model=label,
                         wall_per_sim_s=out["wall"] / out["t_stop"], simulated=out["t_stop"], speeds=out["speeds"]))
    return rows


def back_emf_table(seeds: int, plant: str, preset: str = "settle"):
    import dataclasses

    import numpy as np

    from tscontrol import DrivePars
    from tscontrol.control.controller import ControllerConfig
    from tscontrol.control.sqtoc import sqtoc_preset
    from tscontrol.sim.scenarios import run_drive_step

    pars = DrivePars()
    base = sqtoc_preset(preset)
    try:
        from tscontrol.optimal.drive import solve_drive_step
    except ImportError:  # pragma: no cover
        solve_drive_step = None
    print(f"T_s steps on {plant} (4096-line encoder, 0.05 A current noise), median of {seeds} seeds; "
          f"SQTOC preset {preset}")
    print("| speed | step [Nm] | without back-EMF: time to band [ms] | without: overshoot [Nm] | with back-EMF: time to band [ms] "
          "| with: overshoot [Nm] | full-drive STPM optimum [ms] |")
    print("|---|---|---|---|---|---|---|")
    for rpm in (0.0, 1000.0):
        w = rpm / 60 * 2 * math.pi * pars.p
        for ref in (-7.3, 7.3):
            cells = []
            for be in (False, True):
                cc = ControllerConfig(sqtoc=dataclasses.replace(base, back_emf=be))
                ms = [run_drive_step(pars, ref, omega_l0=w, plant=plant, duration=0.05, seed=s,
                                     controller_config=cc).metrics() for s in range(seeds)]
                cells += [f"{np.median([m['time_to_band'] for m in ms]) * 1e3:.2f}",
                          f"{np.median([m['overshoot'] for m in ms]):.3f}"]
            T_opt = "n/a"
            if solve_drive_step is not None:
                try:
                    T_opt = f"{solve_drive_step(pars, ref, omega_l0=w).T * 1e3:.2f}"
                except Exception as exc:  # reported, not hidden
                    T_opt = f"failed ({type(exc).__name__})"
            print(f"| {rpm:.0f} rpm | 0 -> {ref:+g} | " + " | ".join(cells) + f" | {T_opt} |")
    return 0


def gap_table(n_cases: int, plant: str):
    """Time to band on the drive against the abstract STPM optimum, over the shared seeded cases."""
    import numpy as np

    from tscontrol import DrivePars
    from tscontrol.cases import generate_cases
    from tscontrol.control.controller import ControllerConfig
    from tscontrol.control.ptc import PTCConfig
    from tscontrol.control.sqtoc import SQTOCConfig
    from tscontrol.optimal import AbstractSTPM
    from tscontrol.sim.scenarios import run_drive_step

    pars = DrivePars()
    cases = generate_cases(pars, n_cases, seed=0)
    stpm = AbstractSTPM(pars)
    T_opt = np.array([stpm.solve(np.asarray(c.x_init), c.x3_ref, c.d, target="band").T for c in cases])
    variants = [
        ("default (settle-aware SQTOC, hexagon 0.9, 0.05 A noise)", ControllerConfig(), {}),
        ("no measurement noise", ControllerConfig(), {"noise_std": 0.0}),
        ("SQTOC without the back-EMF", ControllerConfig(sqtoc=SQTOCConfig(back_emf=False)), {}),
        ("equilibrium SQTOC (the previous default)", ControllerConfig(sqtoc=SQTOCConfig.equilibrium()), {}),
        ("full hexagon (hexagon_scale 1.0)", ControllerConfig(ptc=PTCConfig(hexagon_scale=1.0)), {}),
        ("SQTOC plans with 85 % of v_dc/sqrt(3)", ControllerConfig(planning_modulation_margin=0.85), {}),
    ]
    print(f"{n_cases} cases of tscontrol.cases (seed 0) on {plant}, gap = T_band / T_STPM(abstract) - 1")
    print("| variant | reached | median gap | p90 gap | worst gap | max abs(i_s)/I_max |")
    print("|---|---|---|---|---|---|")
    try:  # the same cases on the sampled abstract model, for reference
        from tscontrol.sim.abstract_loop import simulate_abstract

        gap = np.array([simulate_abstract(pars, c, duration=0.08).time_to_band() for c in cases]) / T_opt - 1
        ok = np.isfinite(gap)
        print(f"| (SQTOC on the sampled abstract model, ideal inner loop, no delay) | {ok.sum()}/{len(gap)} | "
              f"{np.median(gap[ok]) * 100:.1f} % | {np.percentile(gap[ok], 90) * 100:.1f} % | "
              f"{gap[ok].max() * 100:.1f} % | - |")
    except ImportError:  # pragma: no cover
        pass
    for name, cc, kw in variants:
        T, imax = [], 0.0
        for c in cases:
            m = run_drive_step(pars, c.x3_ref, d=c.d, omega_l0=c.omega_l0, plant=plant, duration=0.08,
                               x_init=c.x_init, seed=c.index, controller_config=cc, **kw).metrics()
            T.append(m["time_to_band"])
            imax = max(imax, m["max_i_s_ratio"])
        gap = np.array(T) / T_opt - 1
        ok = np.isfinite(gap)
        print(f"| {name} | {ok.sum()}/{len(gap)} | {np.median(gap[ok]) * 100:.1f} % | "
              f"{np.percentile(gap[ok], 90) * 100:.1f} % | {gap[ok].max() * 100:.1f} % | {imax:.3f} |")
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--motulator-time", type=float, default=1.0,
                    help="simulated seconds per motulator run (default 1.0, the whole scenario)")
    ap.add_argument("--motulator-python", default=None, help="interpreter that has motulator 0.5.0")
    ap.add_argument("--no-motulator", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--back-emf", action="store_true", help="print the back-EMF table instead")
    ap.add_argument("--sqtoc", default="settle", choices=("settle", "equilibrium", "paper"),
                    help="the SQTOC preset of the back-EMF table (default settle)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--plant", default="drive-avg", choices=["drive-avg", "drive-pwm"])
    ap.add_argument("--gap", type=int, metavar="N", default=0, help="print the gap table over N seeded cases instead")
    args = ap.parse_args(argv)
    if args.gap:
        return gap_table(args.gap, args.plant)
    if args.back_emf:
        return back_emf_table(args.seeds, args.plant, args.sqtoc)
    from tscontrol import DrivePars

    h = DrivePars().h
    rows = bench_tscontrol(args.repeat)
    if not args.no_motulator:
        rows += bench_motulator(args.motulator_time, args.motulator_python, h)
    ref = {r["model"]: r["wall_per_sim_s"] for r in rows if r["simulator"] == "tscontrol"}
    for r in rows:
        if r["simulator"] != "tscontrol" and "wall_per_sim_s" in r:
            key = "drive-pwm" if "carrier" in r["model"] else "drive-avg"
            r["ratio_vs_tscontrol"] = r["wall_per_sim_s"] / ref[key]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"One simulated second = {round(1 / h)} periods of h = {h * 1e6:.3f} us, full controller in the loop")
    print("| simulator | model | wall time per simulated second [s] | us per period | note |")
    print("|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['simulator']} | {r['model']} | not run | | {r['error'][:90]} |")
        elif r["simulator"] == "tscontrol":
            note = (f"{'gcc-compiled' if r['compiled'] else 'CasADi VM'} loop of {r['instructions']} SX "
                    f"instructions; build + compile once {r['build_s']:.1f} s")
            print(f"| {r['simulator']} | {r['model']} | {r['wall_per_sim_s']:.3f} | {r['us_per_period']:.2f} | {note} |")
        else:
            note = f"measured over {r['simulated']:g} s simulated; {r['ratio_vs_tscontrol']:.0f}x the tscontrol time"
            print(f"| {r['simulator']} | {r['model']} | {r['wall_per_sim_s']:.2f} | "
                  f"{r['wall_per_sim_s'] / round(1 / h) * 1e6:.0f} | {note} |")
    w_ref = 2 * math.pi * 50 / DrivePars().p
    print(f"\nLoad speed reached [rad/s mechanical], mean over each window; reference +-{w_ref:.2f} rad/s "
          "(tscontrol's PI controls the load speed, motulator's the motor speed)")
    print("| simulator | model | " + " | ".join(f"{a:g}-{b:g} s (ref {speed_reference(a, w_ref):+.2f})"
                                             for a, b in WINDOWS) + " |")
    print("|---|---|" + "---|" * len(WINDOWS))
    for r in rows:
        if "speeds" in r:
            cells = [f"{r['speeds'][f'{a:g}-{b:g}']:+.2f}" if f"{a:g}-{b:g}" in r["speeds"] else "not simulated"
                     for a, b in WINDOWS]
            print(f"| {r['simulator']} | {r['model']} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
