"""Benchmark: identify the drive at commissioning, then run the default controller on it.

For every scenario of ``bench_robustness.py`` (the plant off by +-20 % in J_m, J_l, c, L_q,
+-10 % in psi_m, all five at once, a coarse encoder, 4x current noise, a 10 % dc-link sag,
a load impact), :func:`tscontrol.sim.commissioning.commission` identifies the scenario's
plant from the nominal parameters (a standstill current-noise measurement, then two
0.52 s sequences of torque steps under the adaptive controller: the electrical parameters
by least squares and the encoder's counts from the first, the mechanics by the adaptive
Kalman filter from the second).  The *default*
controller built on the identified parameters (and the observer gain for the measured
noise) then runs the same seeded cases as ``bench_robustness.py``, with the same figures.
The "all five at once" row draws its factors per case, so it commissions once per case.

    python benchmarks/bench_commissioning.py [--cases 20] [--seed 0] [--plant drive-avg]

First table: the identification errors; second: the robustness table after commissioning.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bench_robustness import add_case_options, evaluate_scenario, print_row, scenarios
from tscontrol import DrivePars
from tscontrol.cases import generate_cases
from tscontrol.sim.commissioning import CommissioningConfig, commission
from tscontrol.targets import band_halfwidth


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_case_options(ap)
    args = ap.parse_args()
    pars = DrivePars()
    cases = generate_cases(pars, args.cases, args.seed)
    cfg = CommissioningConfig(plant=args.plant)
    t0 = time.perf_counter()
    results = {}
    names = ("J_m", "J_l", "c", "L_d", "L_q", "r_s", "psi_m")
    print(f"Commissioning ({len(cfg.levels)} levels x {cfg.dwell * 1e3:.0f} ms, twice) on {args.plant}: "
          "identified / true - 1 [%], measured current noise, observer gain\n")
    head = f"{'scenario':<28}" + "".join(f"{n:>8}" for n in names) + f"{'noise [A]':>11}{'gain':>7}{'lines':>7}"
    print(head)
    print("-" * len(head))
    for name, plant_of, kw in scenarios(pars, args.seed):
        per_case = name == "all five at once"
        noise = kw.get("noise_std", 0.05)
        pc = kw.get("plant_config")
        keys = [c.index for c in cases] if per_case else [None]
        res = {k: commission(pars, plant_of(k if k is not None else 0), cfg, seed=args.seed, noise_std=noise,
                             plant_config=pc) for k in keys}
        results[name] = res
        errs = np.array([[r.errors(plant_of(k if k is not None else 0))[n] for n in names] for k, r in res.items()])
        worst = errs[np.argmax(np.abs(errs), axis=0), range(len(names))]
        r0 = next(iter(res.values()))
        print(f"{name:<28}" + "".join(f"{100 * e:>8.2f}" for e in worst) + f"{r0.current_noise:>11.3f}"
              f"{r0.controller_config.current_filter_gain:>7.2f}{r0.encoder_lines:>7d}"
              + ("  (worst of the cases)" if per_case else ""),
              flush=True)
    t1 = time.perf_counter()
    print(f"\n{t1 - t0:.1f} s. Then the default controller on the identified parameters, {args.cases} cases "
          f"(seed {args.seed}) per scenario, {args.duration * 1e3:.0f} ms each:\n")
    head = (f"{'scenario':<28}{'reach band':>11}{'settle t/T* median':>20}{'worst':>8}{'|T_s error| worst':>19}"
            f"{'max |i_s|/I_max':>17}{'within goal':>13}{'settled':>10}")
    print(head)
    print("-" * len(head))
    stpm = {}
    for name, plant_of, kw in scenarios(pars, args.seed):
        res = results[name]
        single = res.get(None)

        def pars_of(i, res=res, single=single):
            return (single or res[i]).pars

        cc_of = (single or next(iter(res.values()))).controller_config
        row = evaluate_scenario(pars, cases, plant_of, kw, cc_of, args.plant, args.duration, stpm, pars_of=pars_of)
        print_row(name, row)
    hw = band_halfwidth(pars)
    print(f"\n{time.perf_counter() - t1:.1f} s. t/T*: settling time over the plant's abstract STPM optimum to the band; "
          f"band half-widths {hw[0]:.3f} Nm (T_e), {hw[1]:.2f} rad/s, {hw[3]:.3f} Nm (T_s).")


if __name__ == "__main__":
    main()
