"""Quasi-optimality of the SQTOC (+ LQR) closed loop on the sampled abstract model.

For >= 200 seeded cases (``tscontrol.cases.generate_cases``) compares the time for the
closed loop to enter the target band and stay in it (``tscontrol.targets``) with

* the STPM optimum for *reaching* the band (``AbstractSTPM.solve(target="band")``),
* the sampled-time limit ``N* h`` for reaching the band (``sampled_limit(target="band")``),
* and, because a loop that must *stay* in the band cannot exploit a fly-through of its
  corner, the same two optima for the exact steady state (``target="point"``).

Prints a table (median / p95 / worst gap), the safety counts (|x0| > x0_hat, cases leaving
the band within 50 ms of entering it, torque-reference sign reversals after the LQR takes
over) and the worst cases.  Usage::

    python benchmarks/bench_sqtoc_gap.py [--n 200] [--seed 0] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from tscontrol import DrivePars
from tscontrol.cases import generate_cases
from tscontrol.sim.abstract_loop import simulate_abstract


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=0.06, help="simulated time per case [s]")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)

    from tscontrol.optimal import AbstractSTPM, sampled_limit

    pars = DrivePars()
    a = pars.abstract
    cases = generate_cases(pars, args.n, args.seed)
    stpm = AbstractSTPM(pars)
    rows = []
    t_sim = t_opt = 0.0
    for c in cases:
        t0 = time.perf_counter()
        run = simulate_abstract(pars, c, duration=args.duration)
        t_sim += time.perf_counter() - t0
        t0 = time.perf_counter()
        row = {
            "index": c.index, "step": c.step, "d": c.d, "oscillating": c.oscillating,
            "T": run.time_to_band(),
            "max_abs_x0": run.max_abs_x0(),
            "leaves": run.leaves_band_after_entry(0.05),
            "reversals": run.reversals_after_takeover(),
        }
        for target in ("band", "point"):
            try:
                row[f"stpm_{target}"] = float(stpm.solve(c.x_init, c.x3_ref, c.d, target=target).T)
            except Exception as exc:  # reported, never hidden
                row[f"stpm_{target}"] = math.nan
                row[f"stpm_{target}_error"] = str(exc)
            row[f"N_{target}"] = int(sampled_limit(pars, c.x_init, c.x3_ref, c.d, target=target).N)
        t_opt += time.perf_counter() - t0
        rows.append(row)

    T = np.array([r["T"] for r in rows])
    refs = {
        "STPM, band (reach)": np.array([r["stpm_band"] for r in rows]),
        "N* h, band (reach)": np.array([r["N_band"] * pars.h for r in rows]),
        "STPM, point": np.array([r["stpm_point"] for r in rows]),
        "N* h, point": np.array([r["N_point"] * pars.h for r in rows]),
    }
    print(f"SQTOC gap benchmark: {len(rows)} cases of seed {args.seed}, h = {pars.h * 1e6:.3f} us")
    print(f"(simulation {t_sim:.2f} s in total, optima {t_opt:.1f} s)\n")
    print("| SQTOC time to band vs | median gap | p95 gap | worst gap | cases |")
    print("|---|---|---|---|---|")
    summary = {}
    for name, ref in refs.items():
        ok = np.isfinite(ref) & np.isfinite(T)
        g = (T[ok] - ref[ok]) / ref[ok]
        summary[name] = {"median": float(np.median(g)), "p95": float(np.percentile(g, 95)),
                         "worst": float(np.max(g)), "n": int(ok.sum())}
        print(f"| {name} | {100 * np.median(g):.2f} % | {100 * np.percentile(g, 95):.2f} % | "
              f"{100 * np.max(g):.2f} % | {ok.sum()} |")
    n_inf = int(np.sum(~np.isfinite(T)))
    viol = sum(r["max_abs_x0"] > a.x0_hat * (1 + 1e-9) for r in rows)
    leaves = sum(bool(r["leaves"]) for r in rows)
    revs = sum(r["reversals"] > 0 for r in rows)
    print()
    print("| check | cases |")
    print("|---|---|")
    print(f"| never settles in the band within {args.duration * 1e3:.0f} ms | {n_inf} |")
    print(f"| max abs x0 > x0_hat | {viol} |")
    print(f"| leaves the band within 50 ms of entering | {leaves} |")
    print(f"| torque-reference reversals after LQR takeover | {revs} |")
    g_band = (T - refs["STPM, band (reach)"]) / refs["STPM, band (reach)"]
    g_pt = (T - refs["STPM, point"]) / refs["STPM, point"]
    print("\nworst cases (gap to the STPM band optimum):")
    print("| case | step [Nm] | d [Nm] | oscillating | T [ms] | STPM band [ms] | gap band | STPM point [ms] | gap point |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i in np.argsort(-np.nan_to_num(g_band, nan=-1))[:5]:
        r = rows[i]
        print(f"| {r['index']} | {r['step']:+.2f} | {r['d']:+.2f} | {r['oscillating']} | {T[i] * 1e3:.3f} | "
              f"{r['stpm_band'] * 1e3:.3f} | {100 * g_band[i]:.1f} % | {r['stpm_point'] * 1e3:.3f} | {100 * g_pt[i]:.1f} % |")
    print("\nworst cases (gap to the STPM point optimum):")
    for i in np.argsort(-np.nan_to_num(g_pt, nan=-1))[:5]:
        r = rows[i]
        print(f"  case {r['index']}: step {r['step']:+.2f} Nm, d {r['d']:+.2f} Nm, oscillating {r['oscillating']}: "
              f"T {T[i] * 1e3:.3f} ms vs {r['stpm_point'] * 1e3:.3f} ms ({100 * g_pt[i]:.2f} %)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"summary": summary, "rows": rows, "checks": {"never": n_inf, "x0_violations": viol,
                       "leaves": leaves, "reversals": revs}}, fh, indent=1)


if __name__ == "__main__":
    main()
