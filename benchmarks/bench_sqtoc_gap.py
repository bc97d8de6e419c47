"""Quasi-optimality of the SQTOC (+ LQR) closed loop on the sampled abstract model.

For >= 200 seeded cases (``tscontrol.cases.generate_cases``) compares the time for the
closed loop to enter the target band and stay in it (``tscontrol.targets``) with

* the STPM optimum for *reaching* the band (``AbstractSTPM.solve(target="band")``),
* the sampled-time limit ``N* h`` for reaching the band (``sampled_limit(target="band")``),
* the sampled limit for reaching the band *and staying in it* for ``K_STAY`` samples (an LP
  on the exact ZOH model, bisection between the two sampled limits): a lower bound for any
  sampled loop that must stay in the band,
* and the same two optima for the exact steady state (``target="point"``).

Prints a table (median / p95 / worst gap), the safety counts (|x0| > x0_hat, cases leaving
the band within 50 ms of entering it, torque-reference sign reversals after the LQR takes
over) and the worst cases.  Usage::

    python benchmarks/bench_sqtoc_gap.py [--n 200] [--seed 0] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np
import scipy.optimize as so
import scipy.sparse as sp

from tscontrol import DrivePars
from tscontrol.cases import generate_cases
from tscontrol.models import abstract_model
from tscontrol.sim.abstract_loop import simulate_abstract
from tscontrol.targets import band_halfwidth

#: Samples the "reach and stay" reference must stay in the band (a lower bound for any loop
#: that stays in it at least this long, so for every loop that passes the 50 ms check).
K_STAY = 100
#: Wall-time limit of one "reach and stay" LP [s]; a case whose LP hits it is left out of that row.
LP_TIME_LIMIT = 5.0


def stay_feasible(pars, x_init, x3_ref, d, N, K):
    """Is there a ZOH control reaching the band at sample N and staying in it up to N+K?"""
    a = pars.abstract; am = abstract_model(pars)
    Ad, Bd, Ed = am.Ad, am.Bd, am.Ed
    xss = np.asarray(am.steady_state(x3_ref, d)).ravel(); hw = band_halfwidth(pars)
    T = N + K; nu = T; nx = 4 * T
    # equality: x_{k+1} - Ad x_k - Bd u_k = Ed d (+ Ad x_init for k = 0)
    I4 = sp.identity(4, format="csr")
    Sx = sp.kron(sp.identity(T), I4) - sp.kron(sp.eye(T, k=-1), sp.csr_matrix(Ad))
    Su = -sp.kron(sp.identity(T), sp.csr_matrix(Bd.reshape(4, 1)))
    Aeq = sp.hstack([Su, Sx]).tocsr()
    beq = np.tile(Ed * d, T); beq[:4] += Ad @ np.asarray(x_init, float)
    lb = np.full(nu + nx, -np.inf); ub = np.full(nu + nx, np.inf)
    lb[:nu] = -a.u_hat; ub[:nu] = a.u_hat
    X_lb = lb[nu:].reshape(T, 4); X_ub = ub[nu:].reshape(T, 4)
    X_lb[:, 0] = -a.x0_hat; X_ub[:, 0] = a.x0_hat
    X_lb[N - 1:, :] = np.maximum(X_lb[N - 1:, :], xss - hw); X_ub[N - 1:, :] = np.minimum(X_ub[N - 1:, :], xss + hw)
    lb[nu:] = X_lb.ravel(); ub[nu:] = X_ub.ravel()
    r = so.linprog(np.zeros(nu + nx), A_eq=Aeq, b_eq=beq, bounds=np.column_stack([lb, ub]), method="highs",
                   options={"time_limit": LP_TIME_LIMIT})
    if r.status not in (0, 2):  # neither feasible nor proven infeasible (time limit): unknown
        return None
    return r.status == 0

def stay_limit(pars, x_init, x3_ref, d, lo, hi, K):
    """Fewest samples N in (lo, hi] (lo infeasible, hi feasible assumed) to reach and stay K samples."""
    if not stay_feasible(pars, x_init, x3_ref, d, hi, K):
        return None
    while hi - lo > 1:
        m = (lo + hi) // 2
        ok = stay_feasible(pars, x_init, x3_ref, d, m, K)
        if ok is None:
            return None  # reported as unknown, never guessed
        if ok:
            hi = m
        else:
            lo = m
    return hi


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
        row["N_stay"] = stay_limit(pars, c.x_init, c.x3_ref, c.d, row["N_band"] - 1, row["N_point"], K_STAY)
        t_opt += time.perf_counter() - t0
        rows.append(row)
        if len(rows) % 20 == 0:
            print(f"  {len(rows)} cases done", file=sys.stderr, flush=True)

    T = np.array([r["T"] for r in rows])
    refs = {
        "STPM, band (reach)": np.array([r["stpm_band"] for r in rows]),
        "N* h, band (reach)": np.array([r["N_band"] * pars.h for r in rows]),
        f"N* h, reach band and stay {K_STAY} samples": np.array(
            [r["N_stay"] * pars.h if r["N_stay"] else math.nan for r in rows]),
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
    print(f"| torque-reference reversals after LQR takeover (increments < 1e-3 x0_hat ignored) | {revs} |")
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
