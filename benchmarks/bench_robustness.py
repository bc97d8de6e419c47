"""Benchmark: robustness of the deployed controller (SQTOC + Kalman filter + PTC) on the drive.

Seeded step cases from :func:`tscontrol.cases.generate_cases` run on the inverter-fed PMSM
model (average inverter by default) while the *plant* departs from the controller's model:

* each of J_m, J_l, c, L_q off by -20 % and +20 %, psi_m by -10 % and +10 %, one at a time;
* all five at once, drawn per case (J_m, J_l, c, L_q in [0.8, 1.2], psi_m in [0.9, 1.1]);
* a coarse encoder (1024 lines instead of 4096) and four times the current noise (0.2 A rms);
* a 10 % dc-link sag (the plant's v_dc is 504 V, the controller was designed for 560 V and
  measures the sagged value);
* a load-torque impact of 2 Nm, 2 ms into the step (the Kalman filter must find it).

For each scenario, measured on the plant's true state:

* *reach band*: the fraction of cases that enter the target band of :mod:`tscontrol.targets`
  around the plant's own equilibrium holding ``x3_ref`` (with the final load) and stay;
* *settle t/T\**: the time after which the state stays within the same band widths around
  its own final value (the mean of the last 5 ms), over the plant's optimum (the abstract
  STPM with the plant's parameters, to the band).  This is "converges": with a wrong model a
  controller that measures only currents and the encoder settles, but not exactly on the
  reference (see the next column);
* *|T_s error|*: the final torsional-torque error ``|mean T_s - x3_ref|`` [Nm] (worst case);
* the highest stator current over I_max (sampled and, for PWM, at the switching instants).

Goal (issue 8): every case converges within 3x the optimal time, no current above 1.05 I_max.

    python benchmarks/bench_robustness.py [--cases 20] [--plant drive-avg] [--seed 0] [--preset robust]
                                          [--set FIELD=VALUE ...]

``--preset robust`` / ``--preset adaptive`` run the opt-in :meth:`ControllerConfig.robust`
or :meth:`ControllerConfig.adaptive` preset instead of the default controller (the default
output is unchanged); ``--set`` changes fields of its ``SQTOCConfig`` (e.g. ``--set
capture_hold=3``, the opt-in capture hysteresis).  ``--nominal N`` prints instead what
the presets cost on the nominal plant, beside the defaults: the Fig. 4 step's time to band
(drive-avg and drive-pwm) and the gap of N seeded cases on ``--plant`` to the full-drive STPM
optimum to the band (as ``tscontrol compare --plant drive-avg`` measures it, 80 ms runs).

    python benchmarks/bench_robustness.py --nominal 50
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

from tscontrol import DrivePars
from tscontrol.cases import generate_cases
from tscontrol.errors import UnreachableReferenceError
from tscontrol.control.controller import ControllerConfig
from tscontrol.optimal import AbstractSTPM
from tscontrol.sim.plants import PlantConfig
from tscontrol.sim.scenarios import check_deployed_reachable, run_drive_step
from tscontrol.models import abstract_model
from tscontrol.targets import band_halfwidth, time_to_band


def scenarios(pars: DrivePars, rng_seed: int):
    """(name, plant-pars factory(case_index), run kwargs) of every scenario."""
    out = [("nominal", lambda i: pars, {})]
    for key, f in (("J_m", 0.2), ("J_l", 0.2), ("c", 0.2), ("L_q", 0.2), ("psi_m", 0.1)):
        for sgn in (-1, 1):
            fac = 1 + sgn * f
            out.append((f"{key} x{fac:.2f}", (lambda fac, key: lambda i: pars.scaled(**{key: fac}))(fac, key), {}))

    def combined(i):
        rng = np.random.default_rng([rng_seed, 7, i])
        return pars.scaled(J_m=rng.uniform(0.8, 1.2), J_l=rng.uniform(0.8, 1.2), c=rng.uniform(0.8, 1.2),
                           L_q=rng.uniform(0.8, 1.2), psi_m=rng.uniform(0.9, 1.1))

    out.append(("all five at once", combined, {}))
    out.append(("encoder 1024 lines", lambda i: pars, {"plant_config": PlantConfig(encoder_lines=1024)}))
    out.append(("current noise 0.2 A rms", lambda i: pars, {"noise_std": 0.2}))
    out.append(("dc-link sag 10 %", lambda i: pars.replace(v_dc=0.9 * pars.v_dc), {}))
    out.append(("load impact +2 Nm at 2 ms", lambda i: pars, {"impact": 2.0}))
    return out


def evaluate_scenario(pars, cases, plant_of, kw, cc, plant, duration, stpm, pars_of=None):
    """Run ``cases`` on the scenario's plant; the row's figures as a dict.

    ``pars_of(case_index)`` gives the controller's parameters (default ``pars``: the nominal
    model; the commissioning benchmark passes the identified ones).  Cases whose reference the
    controller refuses (beyond its deployed range, :func:`~tscontrol.sim.scenarios.check_deployed_reachable`:
    an identified drive may reach a little less than the nominal one) are skipped; cases whose
    reference the plant cannot reach (no optimum: psi_m x0.90 lowers its torque limit) count only for
    the highest current; ``n`` counts the rest.
    """
    hw = band_halfwidth(pars)
    ratios, currents, errors, reached = [], [], [], 0
    for c in cases:
        pp = plant_of(c.index)
        pc = pars_of(c.index) if pars_of is not None else pars
        if pp not in stpm:
            stpm[pp] = AbstractSTPM(pp)
        try:  # as tscontrol simulate does: the deployed cascade's own range (current and reference margins)
            check_deployed_reachable(pc, c.x3_ref, c.d, cc)
        except UnreachableReferenceError:
            continue  # the controller's model refuses the reference
        try:
            T_opt = stpm[pp].solve(c.x_init_for(pars, pp), c.x3_ref, c.d, target="band").T
        except Exception:
            T_opt = math.nan  # the plant cannot reach it: its current still counts
        kw2 = dict(kw)
        impact = kw2.pop("impact", 0.0)
        if impact:
            kw2["load_profile"] = (lambda d0, dd: lambda t: d0 + (dd if t >= 0.002 else 0.0))(c.d, impact)
        run = run_drive_step(pc, c.x3_ref, d=c.d, omega_l0=c.omega_l0, plant=plant, duration=duration,
                             plant_pars=pp, x_init=c.x_init, seed=c.index, controller_config=cc, **kw2)
        m = run.metrics()
        currents.append(max(m["max_i_s_ratio"], m.get("max_i_s_peak_ratio", 0.0)))
        if not math.isfinite(T_opt):
            continue
        x_ss = np.asarray(abstract_model(pp).steady_state(c.x3_ref, c.d + impact)).ravel()
        if math.isfinite(time_to_band(run.t, run.abstract_state(), x_ss, hw)):
            reached += 1
        errors.append(abs(run.final_state()[3] - c.x3_ref))
        ratios.append(run.settle_time(hw) / T_opt if T_opt > 0 else math.nan)
    r = np.array(ratios)
    fin = r[np.isfinite(r)]
    n = len(r)
    ok = n > 0 and fin.size == n and np.all(fin <= 3.0) and max(currents) <= 1.05
    return {"n": n, "reached": reached, "settled": int(fin.size),
            "median": float(np.median(fin)) if fin.size else math.nan,
            "worst": float(fin.max()) if fin.size else math.inf,
            "T_s_error": max(errors) if errors else math.nan, "current": max(currents) if currents else math.nan, "ok": ok}


def print_row(name, row, settled=True):
    print(f"{name:<28}{row['reached']:>6}/{row['n']:<4}{row['median']:>20.2f}{row['worst']:>8.2f}{row['T_s_error']:>19.3f}"
          f"{row['current']:>17.3f}{'yes' if row['ok'] else 'NO':>13}" + (f"{row['settled']:>5}/{row['n']:<4}" if settled else ""))


def nominal_cost(pars: DrivePars, n: int, seed: int, plant: str):
    """Fig. 4 time to band and the nominal gap of ``n`` cases, default vs robust preset."""
    from tscontrol.errors import SolverError
    from tscontrol.optimal.drive import DriveSTPM

    cases = generate_cases(pars, n, seed)
    dstpm, astpm = DriveSTPM(pars), AbstractSTPM(pars)
    T_opt = []
    for c in cases:
        try:
            T_opt.append(dstpm.solve_abstract_state(c.x_init, c.x3_ref, c.d, omega_l0=c.omega_l0, target="band").T)
        except SolverError:
            T_opt.append(astpm.solve(c.x_init, c.x3_ref, c.d, target="band").T)
    print(f"nominal plant: Fig. 4 step (0 -> -7.3 Nm) and {n} cases (seed {seed}) on {plant}, gap to the full-drive "
          "STPM optimum to the band\n")
    head = (f"{'preset':<10}{'Fig.4 drive-avg [ms]':>22}{'Fig.4 drive-pwm [ms]':>22}{'reach band':>12}"
            f"{'gap median':>12}{'p95':>9}{'worst':>9}{'ttb median [ms]':>17}")
    print(head)
    print("-" * len(head))
    for name, cc in (("default", None), ("robust", ControllerConfig.robust()), ("adaptive", ControllerConfig.adaptive())):
        fig4 = [run_drive_step(pars, -7.3, plant=pl, duration=0.025, controller_config=cc).metrics()["time_to_band"]
                for pl in ("drive-avg", "drive-pwm")]
        ttb = np.array([run_drive_step(pars, c.x3_ref, d=c.d, omega_l0=c.omega_l0, plant=plant, duration=0.08,
                                       x_init=c.x_init, seed=c.index, controller_config=cc).metrics()["time_to_band"]
                        for c in cases])
        ok = np.isfinite(ttb)
        gap = 100 * (ttb[ok] / np.array(T_opt)[ok] - 1)
        print(f"{name:<10}{fig4[0] * 1e3:>22.2f}{fig4[1] * 1e3:>22.2f}{int(ok.sum()):>7}/{n:<4}{np.median(gap):>11.2f}%"
              f"{np.percentile(gap, 95):>8.2f}%{gap.max():>8.2f}%{np.median(ttb[ok]) * 1e3:>17.2f}")


def add_case_options(ap):
    """The options every robustness-style benchmark shares: cases, seed, plant, duration."""
    ap.add_argument("--cases", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plant", default="drive-avg", choices=("drive-avg", "drive-pwm"))
    ap.add_argument("--duration", type=float, default=0.05)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_case_options(ap)
    ap.add_argument("--preset", default="default", choices=("default", "robust", "adaptive"),
                    help="controller configuration: the defaults, ControllerConfig.robust() or .adaptive()")
    ap.add_argument("--settled", action="store_true",
                    help="add a column: the cases that settle within the run (the medians are over those)")
    ap.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE",
                    help="change SQTOCConfig fields of the controller (e.g. capture_hold=3)")
    ap.add_argument("--nominal", type=int, default=0, metavar="N",
                    help="print the nominal cost of the robust preset on N cases instead")
    args = ap.parse_args()
    if args.nominal > 0:
        nominal_cost(DrivePars(), args.nominal, args.seed, args.plant)
        return
    cc = {"default": None, "robust": ControllerConfig.robust(), "adaptive": ControllerConfig.adaptive()}[args.preset]
    if args.set:
        from bench_sqtoc_gap import sqtoc_changes

        try:
            changes = sqtoc_changes(args.set)
        except ValueError as exc:
            ap.error(str(exc))
        base = cc or ControllerConfig()
        cc = dataclasses.replace(base, sqtoc=dataclasses.replace(base.sqtoc, **changes))
    pars = DrivePars()
    cases = generate_cases(pars, args.cases, args.seed)
    stpm = {}
    print(f"{args.cases} cases (seed {args.seed}) per scenario on {args.plant}, {args.duration * 1e3:.0f} ms each"
          + (f", controller preset ControllerConfig.{args.preset}()" if args.preset != "default" else "")
          + (f", SQTOCConfig changes {' '.join(args.set)}" if args.set else "") + "\n")
    hw = band_halfwidth(pars)
    head = (f"{'scenario':<28}{'reach band':>11}{'settle t/T* median':>20}{'worst':>8}{'|T_s error| worst':>19}"
            f"{'max |i_s|/I_max':>17}{'within goal':>13}" + (f"{'settled':>10}" if args.settled else ""))
    print(head)
    print("-" * len(head))
    t_start = time.perf_counter()
    for name, plant_of, kw in scenarios(pars, args.seed):
        row = evaluate_scenario(pars, cases, plant_of, kw, cc, args.plant, args.duration, stpm)
        print_row(name, row, args.settled)
    print(f"\n{time.perf_counter() - t_start:.1f} s in all. t/T*: time to band over the plant's abstract STPM optimum "
          "to the band (the load-impact row: over the optimum without the impact).\n"
          f"Band half-widths: {hw[0]:.3f} Nm (T_e), {hw[1]:.2f} rad/s (x1, x2), {hw[3]:.3f} Nm (T_s).")


if __name__ == "__main__":
    main()
