"""Benchmark: reference time-optimal solutions on seeded abstract cases (not a timed test).

Methods, all on the same cases of ``tscontrol.cases.generate_cases`` and the same target:

(a) Ipopt STPM (``AbstractSTPM``, exact closed-form flows, geometric multi-start),
(b) the paper's approach: scipy COBYLA on the same durations formulation (same first start),
(c) the free-final-time direct multiple-shooting OCP (CasADi Opti, exact flows, N intervals),

plus the sampled-time limit N* h (HiGHS) against T_STPM, and the full-drive STPM against the
drive multiple-shooting OCP on a few cases.  Every solution is verified by re-simulation;
"success" counts verified solutions only.

Settle rows (``--settle-cases``, default all cases): the STPM ``target="settle"`` (entry into
the band for good, docs/references.md) against the band optimum and against the sampled
settle bracket of two HiGHS LPs (``--settle-M`` samples in the band, default 120), and the
drive's settle optimum on the drive cases.

Settle sweep (``--settle-sweep N``): the settle STPM alone on N seeded cases of
``generate_cases``, N // 3 small steps (0.2-2 Nm, loads within +-3 Nm, as in
``bench_sqtoc_gap.py``) and N // 3 in-band swinging states (on x_ss but for x2, inside the
band, that swing out of it); SolverError counted per status, solve time median and p95.
``--settle-sweep-out FILE`` writes T per case as JSON; ``--settle-sweep-against FILE`` compares
with such a file (cases whose T changed, and by how much).

Speed (``--speed N``): every reference of the comparison harness on N cases of
``generate_cases``, each solved from scratch (the per-process memo of ``AbstractSTPM`` is
cleared before every call, so no result is reused): STPM band, point and settle, the sampled
band limit N* (hint ``ceil(T_band/h)``) and the sampled settle bracket (M = 120, hint
``ceil(T_settle/h)``); median / p95 / max wall and CPU ms.  ``--speed-out FILE`` writes T, N*
and the inputs per case; ``--speed-against FILE`` compares with such a file (T to 1e-9
relative, N* and inputs bit for bit).  Only public calls that earlier versions have, so the
same script times an older checkout (``PYTHONPATH=<old checkout> python benchmarks/bench_stpm.py --speed N``).

    python benchmarks/bench_stpm.py [--cases 60] [--cobyla-cases 10] [--drive-cases 5] [--target band]
    python benchmarks/bench_stpm.py --settle-sweep 300 [--settle-sweep-out before.json]
    python benchmarks/bench_stpm.py --settle-starts 200
    python benchmarks/bench_stpm.py --speed 100 [--speed-out new.json] [--speed-against old.json] [--speed-only band,point] [--speed-nlp sqp]
    python benchmarks/bench_stpm.py --ipopt-sweep 40 [--ipopt-targets band,point,settle] [--ipopt-variants default,jit...]

Ipopt sweep (``--ipopt-sweep N``): Ipopt's iterations per STPM solve (all its NLP solves summed),
CPU time and the largest relative change of T under each option set of ``IPOPT_VARIANTS``
against the defaults, on N cases of ``generate_cases``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from tscontrol import DrivePars
from tscontrol.cases import Case, generate_cases
from tscontrol.errors import SolverError
from tscontrol.optimal import AbstractSTPM, DirectOCP, DriveSTPM, SampledLimit, drive_state


def stats_row(name, times, ok, ratios, n):
    if not len(times):
        return
    times = np.asarray(times) * 1e3
    ratios = np.asarray([r for r in ratios if np.isfinite(r)])
    rat = f"{np.median(ratios):>10.6f}{np.max(ratios):>10.6f}" if ratios.size else f"{'-':>10}{'-':>10}"
    print(f"{name:<34}{n:>6}{np.median(times):>10.2f}{np.max(times):>10.2f}{100 * np.mean(ok):>9.1f}%{rat}")


def swinging_states(pars, n: int, seed: int = 2) -> list:
    """``n`` in-band states that cannot stay: on ``x_ss`` but for ``x2``.  The first is the state of
    ``tests/test_settle.py::test_in_the_band_but_unable_to_stay_is_not_zero`` (x3_ref = 1 Nm, no
    load, ``x2`` 90 % of the half-width off); the others are seeded, ``x2`` 30-95 % of the
    half-width off, every other one without load, the others with loads within +-3 Nm."""
    from tscontrol.models import abstract_model
    from tscontrol.targets import band_halfwidth

    rng = np.random.default_rng(seed)
    a, am, hw = pars.abstract, abstract_model(pars), band_halfwidth(pars)
    out = []
    for i in range(n):
        d = rng.uniform(-3, 3) if i % 2 else 0.0
        lo, hi = a.reachable_range(d)
        x3_ref = rng.uniform(0.8 * lo, 0.8 * hi) if i else 1.0
        x = am.x_ss(x3_ref, d).copy()
        x[2] += (rng.uniform(0.3, 0.95) * rng.choice([-1, 1]) if i else 0.9) * hw[2]
        x[3] = (x[0] - x[1] / a.k1) / a.sigma
        out.append(Case(seed=seed, index=i, x_init=tuple(x), x3_ref=x3_ref, d=d))
    return out


def settle_sweep_cases(pars, n: int, seed: int = 0) -> dict:
    """The sweep's case sets: ``n`` of ``generate_cases``, ``n // 3`` small steps, ``n // 3`` swinging states."""
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_sqtoc_gap import small_steps

    return {"generate_cases": generate_cases(pars, n, seed=seed), "small steps": small_steps(pars, n // 3),
            "in-band swinging": swinging_states(pars, n // 3)}


def settle_starts(pars, n: int, seed: int = 0):
    """The settle NLP's local optima (``--settle-starts``): on ``n`` cases of ``generate_cases``, T of
    the default settle solve (the best verified of its two starts, the point optimum cut at its last
    band entry and the band optimum) against T from the first start alone (``max_starts=1``)."""
    both, first = AbstractSTPM(pars), AbstractSTPM(pars, max_starts=1)
    rel = []
    for c in generate_cases(pars, n, seed=seed):
        try:
            rel.append(first.solve(c.x_init, c.x3_ref, c.d, target="settle").T
                       / both.solve(c.x_init, c.x3_ref, c.d, target="settle").T - 1.0)
        except SolverError:
            rel.append(math.nan)
    rel = np.asarray(rel)
    ok = rel[np.isfinite(rel)]
    q = np.percentile(ok, [50, 75, 90, 95, 100]) * 100
    print(f"\nSettle NLP, first start alone vs the best of two, {n} cases of generate_cases(seed={seed}): "
          f"{len(ok)} solved by both; the second start lower by more than 1e-9 relative on "
          f"{int(np.sum(ok > 1e-9))}; first / best - 1 at the median, p75, p90, p95, max: "
          + ", ".join(f"{v:.3f} %" for v in q))


def settle_sweep(pars, n: int, seed: int = 0, out: str | None = None, against: str | None = None):
    """Print the settle STPM's failures per status and its solve times on the sweep's cases."""
    stpm = AbstractSTPM(pars)
    sets = settle_sweep_cases(pars, n, seed)
    c0 = sets["generate_cases"][0]
    stpm.solve(c0.x_init, c0.x3_ref, c0.d, target="settle")  # warm-up (builds the NLPs)
    records = {}
    print(f"\nSettle sweep: {n} cases of generate_cases(seed={seed}), {n // 3} small steps, {n // 3} in-band swinging")
    print(f"{'set':<18}{'cases':>6}{'failed':>8}{'med s':>8}{'p95 s':>8}{'max s':>8}  failures by status")
    all_t, all_fail = [], Counter()
    for name, cases in sets.items():
        times, fails = [], Counter()
        for i, c in enumerate(cases):
            t0 = time.perf_counter()
            try:
                r = stpm.solve(c.x_init, c.x3_ref, c.d, target="settle")
                T, status = r.T, r.status
            except SolverError as exc:
                T, status = None, exc.status
                fails[exc.status] += 1
            times.append(time.perf_counter() - t0)
            records[f"{name}/{i}"] = {"T": T, "status": status, "time": times[-1]}
        all_t += times
        all_fail += fails
        tt = np.asarray(times)
        print(f"{name:<18}{len(cases):>6}{sum(fails.values()):>8}{np.median(tt):>8.2f}{np.percentile(tt, 95):>8.2f}"
              f"{tt.max():>8.2f}  {dict(fails) or '-'}")
    tt = np.asarray(all_t)
    print(f"{'all':<18}{tt.size:>6}{sum(all_fail.values()):>8}{np.median(tt):>8.2f}{np.percentile(tt, 95):>8.2f}"
          f"{tt.max():>8.2f}  {dict(all_fail) or '-'}")
    if out:
        Path(out).write_text(json.dumps(records, indent=1))
    if against:
        compare_sweeps(pars, records, json.loads(Path(against).read_text()), against)


def compare_sweeps(pars, records: dict, old: dict, name: str = "the saved run"):
    """Print how a sweep's T per case compares with a saved one (``--settle-sweep-out``)."""
    both = [k for k in records if k in old and records[k]["T"] is not None and old[k]["T"] is not None]
    dT = np.array([(records[k]["T"] - old[k]["T"]) / pars.h for k in both])
    fixed = [k for k in records if k in old and old[k]["T"] is None and records[k]["T"] is not None]
    lost = [k for k in records if k in old and old[k]["T"] is not None and records[k]["T"] is None]
    ot = np.array([old[k]["time"] for k in records if k in old])
    nt = np.array([records[k]["time"] for k in records if k in old])
    print(f"against {name}: verified in both {len(both)}; T equal (rel 1e-9) in "
          f"{int(np.sum(np.abs(dT) * pars.h <= 1e-9 * np.array([old[k]['T'] for k in both]) + 1e-15))}; "
          f"lower in {int(np.sum(dT < -1e-6))} (by up to {max(0.0, -dT.min(initial=0)):.4f} h), "
          f"higher in {int(np.sum(dT > 1e-6))} (by up to {max(0.0, dT.max(initial=0)):.4f} h); "
          f"newly verified {len(fixed)}, newly failed {len(lost)} {lost or ''}; "
          f"solve time median {np.median(ot):.2f} -> {np.median(nt):.2f} s, "
          f"p95 {np.percentile(ot, 95):.2f} -> {np.percentile(nt, 95):.2f} s")
    if fixed:
        print(f"newly verified: {', '.join(fixed)}")


def speed(pars, n: int, seed: int = 0, out: str | None = None, against: str | None = None,
          only: tuple = ("band", "point", "settle", "sampled", "bracket"), nlp: str = "ipopt"):
    """Print the cost of every reference per case (module docstring, ``--speed``); ``only`` names the
    references to solve (``--speed-only``); ``nlp``: the band and point NLP's solver
    (``AbstractSTPM(nlp_method=...)``, passed only where it is not the default, so an older checkout
    still runs the default)."""
    import os

    import tscontrol.optimal.stpm as stpm_mod

    def fresh():
        memo = getattr(stpm_mod, "_MEMO", None)
        if memo is not None:
            memo.clear()

    cases = generate_cases(pars, n + 1, seed=seed)
    stpm = AbstractSTPM(pars) if nlp == "ipopt" else AbstractSTPM(pars, nlp_method=nlp)
    sampled = SampledLimit(pars)
    c0 = cases[0]
    for tg in ("band", "point", "settle"):  # warm-up: builds the NLPs
        if tg in only:
            stpm.solve(c0.x_init, c0.x3_ref, c0.d, target=tg)
    fresh()
    names = {"band": "STPM band", "point": "STPM point", "settle": "STPM settle", "sampled": "sampled N* (band)",
             "bracket": "sampled settle bracket"}
    rows = {names[k]: ([], [], []) for k in names if k in only}
    records = {}

    def timed(name, f):
        fresh()
        w0, c0_ = time.perf_counter(), time.process_time()
        try:
            r, ok = f(), True
        except SolverError:
            r, ok = None, False
        rows[name][0].append(time.perf_counter() - w0)
        rows[name][1].append(time.process_time() - c0_)
        rows[name][2].append(ok)
        return r

    load0 = os.getloadavg()[0]
    t_all = time.perf_counter()
    for c in cases[1:]:
        rec = dict.fromkeys(("band", "point", "settle", "N_star", "u_star", "bracket"))
        for tg in ("band", "point", "settle"):
            if tg in only:
                r = timed(f"STPM {tg}", lambda: stpm.solve(c.x_init, c.x3_ref, c.d, target=tg))
                rec[tg] = None if r is None else r.T
        if "sampled" in only:
            hint = math.ceil(rec["band"] / pars.h) if rec["band"] else None
            s = timed("sampled N* (band)", lambda: sampled.solve(c.x_init, c.x3_ref, c.d, target="band", N_hint=hint))
            rec["N_star"], rec["u_star"] = (None, None) if s is None else (int(s.N), s.u.tolist())
        if "bracket" in only:
            hint = math.ceil(rec["settle"] / pars.h) if rec["settle"] else None
            b = timed("sampled settle bracket",
                      lambda: sampled.settle_bracket(c.x_init, c.x3_ref, c.d, M=120, N_hint=hint))
            rec["bracket"] = None if b is None else [int(b.N_lower), int(b.N_upper), b.u_lower.tolist(),
                                                     b.u_upper.tolist()]
        records[str(c.index)] = rec
    wall = time.perf_counter() - t_all
    print(f"\nSpeed: {n} cases of generate_cases(seed={seed}), each reference from scratch; "
          f"load average {load0:.2f} at the start, {os.getloadavg()[0]:.2f} at the end; {wall:.1f} s")
    print(f"{'reference':<26}{'wall med':>10}{'p95':>9}{'max':>9}{'cpu med':>10}{'p95':>9}{'verified':>10}  (ms)")
    for name, (w, cpu, ok) in rows.items():
        w, cpu = 1e3 * np.asarray(w), 1e3 * np.asarray(cpu)
        print(f"{name:<26}{np.median(w):>10.2f}{np.percentile(w, 95):>9.2f}{w.max():>9.2f}"
              f"{np.median(cpu):>10.2f}{np.percentile(cpu, 95):>9.2f}{100 * np.mean(ok):>9.1f}%")
    tot = sum(np.asarray(v[1]) for v in rows.values())
    print(f"{'all of these, per case':<26}{'':>10}{'':>9}{'':>9}{1e3 * np.median(tot):>10.2f}{1e3 * np.percentile(tot, 95):>9.2f}")
    if out:
        Path(out).write_text(json.dumps({"rows": {k: [list(map(float, v[0])), list(map(float, v[1]))] for k, v in rows.items()},
                                         "records": records}))
    if against:
        old = json.loads(Path(against).read_text())
        o = old["records"]
        keys = [k for k in records if k in o]
        for tg in [t for t in ("band", "point", "settle") if t in only]:
            pairs = [(o[k][tg], records[k][tg]) for k in keys if o[k][tg] is not None and records[k][tg] is not None]
            rel = np.array([abs(b - a) / a if a else abs(b) for a, b in pairs])
            lost = sum(1 for k in keys if o[k][tg] is not None and records[k][tg] is None)
            print(f"against {against}, {tg}: {len(pairs)} verified in both, T equal to 1e-9 relative in "
                  f"{int(np.sum(rel <= 1e-9))}, worst {rel.max(initial=0):.2e}; newly failed {lost}")
        same_n = sum(1 for k in keys if o[k]["N_star"] == records[k]["N_star"] and o[k]["u_star"] == records[k]["u_star"])
        same_b = sum(1 for k in keys if o[k]["bracket"] == records[k]["bracket"])
        if "sampled" in only or "bracket" in only:
            print(f"sampled N* and inputs bit for bit equal in {same_n}/{len(keys)}, settle bracket (N and inputs) "
                  f"in {same_b}/{len(keys)}")
        for name in rows:
            if name in old["rows"]:
                ow, oc = np.median(old["rows"][name][0]), np.median(old["rows"][name][1])
                nw, nc = np.median(rows[name][0]), np.median(rows[name][1])
                print(f"{name:<26} median wall {1e3 * ow:.2f} -> {1e3 * nw:.2f} ms ({ow / nw:.2f}x), "
                      f"cpu {1e3 * oc:.2f} -> {1e3 * nc:.2f} ms ({oc / nc:.2f}x)")


#: Ipopt option sets of ``--ipopt-sweep`` (each merged over the defaults of ``switching.DEFAULT_IPOPT``).
IPOPT_VARIANTS = {
    "default": {},
    "adaptive": {"ipopt.mu_strategy": "adaptive"},
    "warm": {"ipopt.warm_start_init_point": "yes"},
    "push": {"ipopt.bound_push": 1e-8, "ipopt.bound_frac": 1e-8},
    "noscale": {"ipopt.nlp_scaling_method": "none"},
    "mu1e-5": {"ipopt.mu_init": 1e-5},
    "jit": {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"]}},  # compiled NLP (gcc)
}


def ipopt_sweep(pars, n: int, seed: int, targets, variants):
    """Ipopt iterations per STPM solve (all its NLP solves summed) and CPU time under each option
    set of ``IPOPT_VARIANTS``, with the largest relative change of T against the defaults
    (``--ipopt-sweep``); the per-process memo is cleared before every solve."""
    import tscontrol.optimal.settle as settle_mod
    import tscontrol.optimal.stpm as stpm_mod
    import tscontrol.optimal.switching as switching_mod

    iters = []
    for cls in (switching_mod.SwitchingTimeProblem, settle_mod.SettleProblem):
        def counted(self, *a, _solve=cls.solve, **k):
            r = _solve(self, *a, **k)
            iters.append(r.iterations)
            return r
        cls.solve = counted
    cases = generate_cases(pars, n + 1, seed=seed)
    base = {}
    print(f"\nIpopt sweep: {n} cases of generate_cases(seed={seed}); iterations per STPM solve (all its NLP solves)")
    print(f"{'options':<10}{'target':<8}{'cpu med ms':>11}{'p95':>9}{'iter med':>10}{'p95':>6}{'failed':>8}"
          f"{'max rel dT':>12}")
    for v in variants:
        opts = IPOPT_VARIANTS[v]
        s = AbstractSTPM(pars, solver_options=opts or None)
        for tg in targets:
            c0 = cases[0]
            s.solve(c0.x_init, c0.x3_ref, c0.d, target=tg)  # builds (and for jit compiles) the NLPs
            Ts, ts, its = [], [], []
            for c in cases[1:]:
                memo = getattr(stpm_mod, "_MEMO", None)
                if memo is not None:
                    memo.clear()
                iters.clear()
                t0 = time.process_time()
                try:
                    Ts.append(s.solve(c.x_init, c.x3_ref, c.d, target=tg).T)
                except SolverError:
                    Ts.append(None)
                ts.append(time.process_time() - t0)
                its.append(sum(iters))
            if v == "default":
                base[tg] = Ts
            ref = base.get(tg)
            rel = max((abs(a - b) / b for a, b in zip(Ts, ref) if a and b), default=float("nan")) if ref else float("nan")
            ts = 1e3 * np.asarray(ts)
            print(f"{v:<10}{tg:<8}{np.median(ts):>11.2f}{np.percentile(ts, 95):>9.2f}{np.median(its):>10.0f}"
                  f"{np.percentile(its, 95):>6.0f}{sum(T is None for T in Ts):>8}{rel:>12.1e}", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--target", choices=("band", "point"), default="band")
    ap.add_argument("--cobyla-cases", type=int, default=10, help="COBYLA runs on the first K cases (slow)")
    ap.add_argument("--ocp-N", type=int, default=100)
    ap.add_argument("--drive-cases", type=int, default=5)
    ap.add_argument("--drive-N", type=int, default=60)
    ap.add_argument("--sweep-cases", type=int, default=0,
                    help="also: STPM against N* h on this many cases of --sweep-seed, both targets")
    ap.add_argument("--sweep-seed", type=int, default=7)
    ap.add_argument("--settle-cases", type=int, default=None, help="settle rows on the first K cases (default all)")
    ap.add_argument("--settle-M", type=int, default=120, help="samples the settle bracket stays in the band")
    ap.add_argument("--settle-sweep", type=int, default=0, metavar="N",
                    help="only the settle sweep: N cases of generate_cases, N//3 small steps, N//3 swinging states")
    ap.add_argument("--settle-sweep-out", help="write the sweep's T per case to this JSON file")
    ap.add_argument("--settle-sweep-against", help="compare the sweep with such a JSON file")
    ap.add_argument("--speed", type=int, default=0, metavar="N",
                    help="only the speed table: every reference of the harness on N cases, from scratch")
    ap.add_argument("--speed-out", help="write the speed run's T, N* and inputs per case to this JSON file")
    ap.add_argument("--speed-against", help="compare the speed run with such a JSON file")
    ap.add_argument("--settle-starts", type=int, default=0, metavar="N",
                    help="the settle NLP's local optima: T from its first start alone against the best of two")
    ap.add_argument("--speed-nlp", choices=("ipopt", "sqp"), default="ipopt",
                    help="the band and point NLP's solver of the speed run (AbstractSTPM(nlp_method=...))")
    ap.add_argument("--speed-only", default="band,point,settle,sampled,bracket",
                    help="references of the speed run, comma-separated (default all five)")
    ap.add_argument("--ipopt-sweep", type=int, default=0, metavar="N",
                    help="only Ipopt's iterations and time per STPM solve under IPOPT_VARIANTS on N cases")
    ap.add_argument("--ipopt-targets", default="band,point", help="targets of the Ipopt sweep (band,point,settle)")
    ap.add_argument("--ipopt-variants", default=",".join(IPOPT_VARIANTS),
                    help="option sets of the Ipopt sweep, comma-separated (default all)")
    args = ap.parse_args()
    pars = DrivePars()
    if args.ipopt_sweep:
        ipopt_sweep(pars, args.ipopt_sweep, args.seed, args.ipopt_targets.split(","), args.ipopt_variants.split(","))
        return
    if args.speed:
        speed(pars, args.speed, args.seed, args.speed_out, args.speed_against, tuple(args.speed_only.split(",")),
              args.speed_nlp)
        return
    if args.settle_starts:
        settle_starts(pars, args.settle_starts, args.seed)
        return
    if args.settle_sweep:
        settle_sweep(pars, args.settle_sweep, args.seed, args.settle_sweep_out, args.settle_sweep_against)
        return
    cases = generate_cases(pars, args.cases, seed=args.seed)
    tg = args.target
    stpm = AbstractSTPM(pars)
    single = AbstractSTPM(pars, min_starts=1)
    ocp = DirectOCP(pars, model="abstract", N=args.ocp_N, target=tg)
    sampled = SampledLimit(pars)
    stpm.solve(cases[0].x_init, cases[0].x3_ref, cases[0].d, target=tg)  # warm-up

    T_ref, t_a, ok_a, starts = [], [], [], []
    t_1, ok_1, r_1 = [], [], []
    for c in cases:
        t0 = time.perf_counter()
        try:
            r = stpm.solve(c.x_init, c.x3_ref, c.d, target=tg)
            T_ref.append(r.T)
            ok_a.append(r.success)
            starts.append(r.n_starts_tried)
        except SolverError:
            T_ref.append(np.nan)
            ok_a.append(False)
        t_a.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        try:
            r1 = single.solve(c.x_init, c.x3_ref, c.d, target=tg)
            ok_1.append(r1.success)
            r_1.append(r1.T / T_ref[-1])
        except SolverError:
            ok_1.append(False)
        t_1.append(time.perf_counter() - t0)

    cob = {}
    for start in ("geometric", "generic"):
        t_c, ok_c, r_c, rep_c = cob.setdefault(start, ([], [], [], []))
        for c, T in list(zip(cases, T_ref))[: args.cobyla_cases]:
            t0 = time.perf_counter()
            rc, reported = stpm.solve_cobyla(c.x_init, c.x3_ref, c.d, target=tg, start=start)
            t_c.append(time.perf_counter() - t0)
            ok_c.append(rc.success)
            rep_c.append(reported)
            r_c.append(rc.T / T)

    t_o, ok_o, r_o = [], [], []
    for c, T in zip(cases, T_ref):
        o = ocp.solve(c.x_init, c.x3_ref, c.d)
        t_o.append(o.solve_time)
        ok_o.append(o.success)
        r_o.append(o.T / T if o.success else np.nan)

    t_s, gap_s, ok_s = [], [], []
    for c, T in zip(cases, T_ref):
        t0 = time.perf_counter()
        s = sampled.solve(c.x_init, c.x3_ref, c.d, target=tg)
        t_s.append(time.perf_counter() - t0)
        gap_s.append((s.T - T) / pars.h)
        ok_s.append(s.T >= T - 1e-12)
    t_sh = []
    for c, T in zip(cases, T_ref):
        t0 = time.perf_counter()
        sampled.solve(c.x_init, c.x3_ref, c.d, target=tg, N_hint=math.ceil(T / pars.h))
        t_sh.append(time.perf_counter() - t0)

    n = len(cases)
    print(f"\nAbstract model, {n} cases of generate_cases(seed={args.seed}), target {tg!r}")
    print(f"{'method':<34}{'cases':>6}{'med ms':>10}{'max ms':>10}{'success':>10}{'T/T_STPM':>10}{'worst':>10}")
    stats_row("(a) Ipopt STPM (min 2 starts)", t_a, ok_a, [1.0] * n, n)
    stats_row("    Ipopt STPM, 1 start", t_1, ok_1, r_1, n)
    for start, (t_c, ok_c, r_c, rep_c) in cob.items():
        stats_row(f"(b) COBYLA, {start} start", t_c, ok_c, r_c, len(t_c))
    stats_row(f"(c) multiple-shooting OCP N={args.ocp_N}", t_o, ok_o, r_o, n)
    stats_row("sampled limit N* h (HiGHS)", t_s, ok_s, [1 + g * pars.h / T for g, T in zip(gap_s, T_ref)], n)
    stats_row("    with N_hint = ceil(T_STPM/h)", t_sh, ok_s, [1 + g * pars.h / T for g, T in zip(gap_s, T_ref)], n)
    print(f"STPM starts per case: {dict((int(k), int(v)) for k, v in zip(*np.unique(starts, return_counts=True)))}")
    for start, (t_c, ok_c, r_c, rep_c) in ((k, v) for k, v in cob.items() if v[0]):
        print(f"COBYLA ({start} start, first {len(t_c)} cases): reported success {sum(rep_c)}/{len(rep_c)}, "
              f"verified {sum(ok_c)}/{len(ok_c)}, T/T_STPM up to {max(r_c):.6f}; "
              f"(a) is {np.median(t_c) / np.median(t_a):.0f}x faster (medians)")
    gs = np.asarray(gap_s)
    print(f"N* h - T_STPM in samples h: min {gs.min():.3f}, median {np.median(gs):.3f}, max {gs.max():.3f} "
          f"(T_STPM <= N* h in {sum(ok_s)}/{n})")

    n_settle = n if args.settle_cases is None else min(args.settle_cases, n)
    if n_settle:
        t_st, ok_st, r_band, lo_h, up_h, t_br, inside, T_st, widths = [], [], [], [], [], [], [], [], []
        for c, T in list(zip(cases, T_ref))[:n_settle]:
            T_band = T if tg == "band" else stpm.solve(c.x_init, c.x3_ref, c.d, target="band").T
            t0 = time.perf_counter()
            try:
                r = stpm.solve(c.x_init, c.x3_ref, c.d, target="settle")
                ok_st.append(r.success)
                T_s = r.T
            except SolverError:
                ok_st.append(False)
                T_s = np.nan
            t_st.append(time.perf_counter() - t0)
            T_st.append(T_s)
            r_band.append(T_s / T_band if T_band > 0 else np.nan)
            t0 = time.perf_counter()
            b = sampled.settle_bracket(c.x_init, c.x3_ref, c.d, M=args.settle_M,
                                       N_hint=math.ceil(T_s / pars.h) if np.isfinite(T_s) else None)
            t_br.append(time.perf_counter() - t0)
            widths.append(b.N_upper - b.N_lower)
            lo_h.append((T_s - b.T_lower) / pars.h)
            up_h.append((b.T_upper - T_s) / pars.h)
            inside.append(b.T_lower - pars.h <= T_s <= b.T_upper + pars.h)
        print(f"\nSettle target (enter the band for good), first {n_settle} cases; bracket M = {args.settle_M}")
        print(f"{'method':<34}{'cases':>6}{'med ms':>10}{'max ms':>10}{'success':>10}{'T/T_band':>10}{'worst':>10}")
        stats_row("STPM settle (point + band starts)", t_st, ok_st, r_band, n_settle)
        stats_row("sampled settle bracket (2 LPs)", t_br, [True] * n_settle, [np.nan], n_settle)
        lo, up = np.asarray(lo_h), np.asarray(up_h)
        print(f"(T_settle - T_lower)/h: median {np.nanmedian(lo):.3f}, min {np.nanmin(lo):.3f}, max {np.nanmax(lo):.3f}; "
              f"(T_upper - T_settle)/h: median {np.nanmedian(up):.3f}, min {np.nanmin(up):.3f}, "
              f"max {np.nanmax(up):.3f}; within [lower - h, upper + h] in {sum(inside)}/{n_settle}")
        print(f"T_settle/T_band: min {np.nanmin(r_band):.4f}, median {np.nanmedian(r_band):.4f}, "
              f"max {np.nanmax(r_band):.4f}; bracket width N_upper - N_lower: median {np.median(widths):g}, "
              f"max {np.max(widths):g} samples")

    if args.drive_cases:
        drive = DriveSTPM(pars)
        docp = DirectOCP(pars, model="drive", N=args.drive_N, target=tg)
        print(f"\nFull dq drive: DriveSTPM ({drive.n_arcs} voltage-vector arcs) vs multiple-shooting OCP N={args.drive_N}")
        print(f"{'case':>5}{'T_abstract ms':>15}{'T_drive ms':>12}{'T_OCP ms':>11}{'OCP/STPM-1':>12}{'STPM s':>8}{'OCP s':>8}")
        devs = []
        settle_rows = []
        for c, T in list(zip(cases, T_ref))[: args.drive_cases]:
            x5 = drive_state(pars, c.x_init, c.omega_l0)
            r = drive.solve(x5, c.x3_ref, c.d, target=tg)
            o = docp.solve(x5, c.x3_ref, c.d)
            dev = o.T / r.T - 1
            devs.append(dev if o.success else np.nan)
            print(f"{c.index:>5}{T * 1e3:>15.4f}{r.T * 1e3:>12.4f}{o.T * 1e3:>11.4f}{dev:>+12.2e}"
                  f"{r.solve_time:>8.2f}{o.solve_time:>8.2f}{'' if o.success else '  OCP not verified'}")
            if n_settle:
                t0 = time.perf_counter()
                try:
                    rs = drive.solve(x5, c.x3_ref, c.d, target="settle")
                    settle_rows.append((c.index, rs.T, rs.band_excess, rs.success, time.perf_counter() - t0))
                except SolverError as exc:
                    settle_rows.append((c.index, np.nan, np.nan, False, time.perf_counter() - t0))
                    print(f"      drive settle failed: {exc}")
        print(f"max |T_OCP/T_STPM - 1| = {np.nanmax(np.abs(devs)):.2e}")
        if settle_rows:
            T_abs = dict(zip([c.index for c in cases[:n_settle]], T_st))
            print(f"\nDrive settle target (cvodes-verified tail):")
            print(f"{'case':>5}{'T_settle ms':>13}{'abstract ms':>13}{'band excess':>13}{'verified':>10}{'s':>8}")
            for idx, Ts, ex, ok, el in settle_rows:
                print(f"{idx:>5}{Ts * 1e3:>13.4f}{T_abs.get(idx, np.nan) * 1e3:>13.4f}{ex:>13.1e}{str(ok):>10}{el:>8.2f}")

    if args.sweep_cases:
        print(f"\nSweep: STPM vs N* h on {args.sweep_cases} cases of seed {args.sweep_seed}")
        for target in ("band", "point"):
            fails, gaps, ns = 0, [], []
            for c in generate_cases(pars, args.sweep_cases, seed=args.sweep_seed):
                try:
                    r = stpm.solve(c.x_init, c.x3_ref, c.d, target=target)
                except SolverError:
                    fails += 1
                    continue
                ns.append(r.n_starts_tried)
                s = sampled.solve(c.x_init, c.x3_ref, c.d, target=target, N_hint=math.ceil(r.T / pars.h))
                gaps.append((s.T - r.T) / pars.h)
            g = np.asarray(gaps)
            print(f"{target:>5}: {len(g)}/{args.sweep_cases} verified, (N* h - T_STPM)/h min {g.min():.3f} "
                  f"median {np.median(g):.3f} max {g.max():.3f}, T_STPM > N* h in {int(np.sum(g < 0))}; "
                  f"starts {dict((int(k), int(v)) for k, v in zip(*np.unique(ns, return_counts=True)))}")


if __name__ == "__main__":
    main()
