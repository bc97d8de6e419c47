"""Benchmark: throughput of the comparison harness on the abstract plant.

Runs ``--cases`` (default 1000) seeded abstract cases on ``--workers`` local processes and
prints the wall time of the batch, the load average of the machine, and the per-case split
between the STPM optima (settle, then band and point), the sampled-time limit N* h and the
closed-loop simulation (medians of the times each worker measured).  Only options that earlier
versions have, so the same script times an older checkout with ``PYTHONPATH=<old checkout>``.

    python benchmarks/bench_compare.py [--cases 1000] [--workers 2] [--no-sampled] [--no-settle] [--stpm-starts 1]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

from tscontrol.compare import CompareConfig, run_batch


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-sampled", action="store_true")
    ap.add_argument("--no-settle", action="store_true")
    ap.add_argument("--stpm-starts", type=int, default=2)
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = run_batch(CompareConfig(n_cases=args.cases, seed=args.seed, workers=args.workers,
                                      sampled=not args.no_sampled, settle=not args.no_settle,
                                      stpm_starts=args.stpm_starts), out_dir=tmp)
        wall = time.perf_counter() - t0
    ok = [r for r in res.rows if r["status"] == "ok"]

    def col(k):
        return np.array([r[k] for r in ok if isinstance(r.get(k), float)])

    print(f"{len(res.rows)} abstract cases on {args.workers} worker processes: {wall:.2f} s wall "
          f"({1e3 * wall / len(res.rows):.2f} ms per case), {len(ok)} ok; load average {load0:.2f} at the start, "
          f"{os.getloadavg()[0]:.2f} at the end")
    print(f"{'per-case stage':<28}{'median':>10}{'mean':>10}{'max':>10}  (ms, inside a worker)")
    for name, key in (("STPM settle (Ipopt)", "stpm_settle_time_s"), ("STPM band", "stpm_time_s"),
                      ("sampled limit N* (HiGHS)", "sampled_time_s"),
                      ("closed-loop simulation", "sim_time_s"), ("whole case", "wall_time_s")):
        a = col(key)
        if a.size:
            print(f"{name:<28}{1e3 * np.median(a):>10.2f}{1e3 * a.mean():>10.2f}{1e3 * a.max():>10.2f}")
    print(f"median gap {100 * res.summary['gap']['median']:.2f} %, worst {100 * res.summary['gap']['worst']:.2f} %")


if __name__ == "__main__":
    main()
