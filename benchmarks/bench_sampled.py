"""Benchmark: the sampled limits, old construction against the kept HiGHS models, in one run.

"old" is ``tests/sampled_reference.py`` (every LP rebuilt per ``N``, ``scipy.optimize.linprog``),
"new" is :class:`tscontrol.optimal.SampledLimit` (one HiGHS model per horizon kept between the
bisection steps, only bounds changed).  Per case, alternating old and new on the same case so
that both see the same machine load:

* the band limit N* and the point limit N*, with the hint the comparison harness passes
  (``ceil(T_STPM / h)`` of the abstract STPM of that target; ``--no-hint``: the geometric start);
* the settle bracket (M = ``--M``, default 120; hint: the geometric start, as ``sampled_limit``
  without one).

Cases: ``--cases`` of ``generate_cases`` for every seed of ``--seeds``, ``--cases // 3`` small
steps and ``--cases // 3`` in-band swinging states (the settle sweep's sets of
``bench_stpm.py``), and ``--drive-cases`` cases of each of ``--drives`` drives drawn as in
``bench_drives.py`` (those ``DrivePars`` accepts).  Prints the time per case (median and p95
of old, new, and the ratio old/new per case), how many N* and brackets are identical (and the
largest difference), the SolverErrors of each side, and the load average.  The STPM solves
that make the hints are timed too (not compared: they are the same code).

    python benchmarks/bench_sampled.py [--cases 100] [--seeds 0,1,2] [--drives 4] [--drive-cases 10] [--M 120]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))

from sampled_reference import SampledLimit as OldSampledLimit  # noqa: E402

from tscontrol import DrivePars  # noqa: E402
from tscontrol.cases import generate_cases  # noqa: E402
from tscontrol.errors import ParameterError, SolverError  # noqa: E402
from tscontrol.optimal import AbstractSTPM, SampledLimit  # noqa: E402


def case_sets(pars, n: int, seeds) -> dict:
    from bench_stpm import swinging_states
    from bench_sqtoc_gap import small_steps

    sets = {f"generate_cases(seed={s})": generate_cases(pars, n, seed=s) for s in seeds}
    sets["small steps"] = small_steps(pars, n // 3)
    sets["in-band swinging"] = swinging_states(pars, n // 3)
    return sets


def drives(k: int, seed: int = 0) -> list:
    """The first ``k`` drives of ``bench_drives.py``'s sweep (seed ``seed``) that ``DrivePars`` accepts."""
    from bench_drives import draw_drive

    rng = np.random.default_rng(seed)
    out = []
    while len(out) < k:
        d = draw_drive(rng)
        d.pop("f_res")
        try:
            out.append(DrivePars(**d))
        except ParameterError:
            continue
    return out


def outcome(f):
    """(result or the SolverError's status, wall seconds)."""
    t0 = time.perf_counter()
    try:
        r = f()
    except SolverError as exc:
        r = f"SolverError {exc.status}"
    return r, time.perf_counter() - t0


def run_set(pars, cases, M, hint, rows, stpm_times):
    old, new, stpm = OldSampledLimit(pars), SampledLimit(pars), AbstractSTPM(pars)
    for c in cases:
        for tg in ("band", "point"):
            N_hint = None
            if hint:
                r, dt = outcome(lambda: stpm.solve(c.x_init, c.x3_ref, c.d, target=tg))
                stpm_times[tg].append(dt)
                N_hint = max(1, math.ceil(r.T / pars.h)) if not isinstance(r, str) else None
            a, ta = outcome(lambda: old.solve(c.x_init, c.x3_ref, c.d, target=tg, N_hint=N_hint))
            b, tb = outcome(lambda: new.solve(c.x_init, c.x3_ref, c.d, target=tg, N_hint=N_hint))
            rows[f"N* ({tg})"].append((a if isinstance(a, str) else a.N, b if isinstance(b, str) else b.N, ta, tb))
        a, ta = outcome(lambda: old.settle_bracket(c.x_init, c.x3_ref, c.d, M=M))
        b, tb = outcome(lambda: new.settle_bracket(c.x_init, c.x3_ref, c.d, M=M))
        key = (lambda r: r if isinstance(r, str) else (r.N_lower, r.N_upper))
        rows[f"settle bracket (M={M})"].append((key(a), key(b), ta, tb))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=100, help="cases of generate_cases per seed")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--drives", type=int, default=4, help="other drives of bench_drives.py's sweep")
    ap.add_argument("--drive-cases", type=int, default=10)
    ap.add_argument("--M", type=int, default=120)
    ap.add_argument("--no-hint", action="store_true", help="no STPM hint for N* (the geometric start)")
    args = ap.parse_args()
    pars = DrivePars()
    sets = [(pars, name, cs) for name, cs in case_sets(pars, args.cases, [int(s) for s in args.seeds.split(",")]).items()]
    for i, p in enumerate(drives(args.drives)):
        sets.append((p, f"drive {i} (h = {p.h * 1e6:.1f} us)", generate_cases(p, args.drive_cases, seed=0)))
    rows = {k: [] for k in ("N* (band)", "N* (point)", f"settle bracket (M={args.M})")}
    stpm_times = {"band": [], "point": []}
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    for p, name, cs in sets:
        print(f"{name}: {len(cs)} cases", flush=True)
        run_set(p, cs, args.M, not args.no_hint, rows, stpm_times)
    wall = time.perf_counter() - t0
    load1 = os.getloadavg()
    n = len(next(iter(rows.values())))
    print(f"\n{n} cases, {wall:.0f} s; load average (1, 5, 15 min) {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} at the "
          f"start, {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} at the end; N* hint: "
          f"{'geometric start' if args.no_hint else 'ceil(T_STPM / h)'}; settle hint: geometric start\n")
    print("| per case | old median ms | old p95 | new median ms | new p95 | old/new median | old/new 5th, 95th pct. "
          "| identical | largest difference | SolverError old / new |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, rs in rows.items():
        ta = 1e3 * np.array([r[2] for r in rs])
        tb = 1e3 * np.array([r[3] for r in rs])
        ratio = ta / tb
        same = sum(r[0] == r[1] for r in rs)
        diffs = [np.max(np.abs(np.subtract(r[0], r[1]))) for r in rs
                 if r[0] != r[1] and not isinstance(r[0], str) and not isinstance(r[1], str)]
        mixed = sum(r[0] != r[1] and (isinstance(r[0], str) or isinstance(r[1], str)) for r in rs)
        err = (sum(isinstance(r[0], str) for r in rs), sum(isinstance(r[1], str) for r in rs))
        largest = f"{max(diffs)} samples" if diffs else "0"
        if mixed:
            largest += f", {mixed} error on one side only"
        print(f"| {name} | {np.median(ta):.2f} | {np.percentile(ta, 95):.2f} | {np.median(tb):.2f} | "
              f"{np.percentile(tb, 95):.2f} | {np.median(ratio):.2f}x | {np.percentile(ratio, 5):.2f}x, {np.percentile(ratio, 95):.2f}x | "
              f"{same}/{len(rs)} | {largest} | {err[0]} / {err[1]} |")
    for tg, ts in stpm_times.items():
        if ts:
            ts = 1e3 * np.asarray(ts)
            print(f"(STPM {tg} for the hints: median {np.median(ts):.2f} ms, p95 {np.percentile(ts, 95):.2f} ms)")
    for name, rs in rows.items():
        for i, r in enumerate(rs):
            if r[0] != r[1]:
                print(f"differs: {name} case {i}: old {r[0]}, new {r[1]}")


if __name__ == "__main__":
    main()
