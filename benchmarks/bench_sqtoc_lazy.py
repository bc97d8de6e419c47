"""Benchmark: the lazy SQTOC decision against the whole SX SQTOC, per mode.

Executed instructions per call (x86-64, ``gcc -O2`` under callgrind, double, ``tscontrol.codegen.icount``)
of (a) the lazy decision ``tscontrol.control.sqtoc.sqtoc_lazy_function`` (what ``tscontrol codegen``
writes as ``sqtoc`` and what the controller step runs) and (b) the first three outputs of the
whole SX Function ``sqtoc_function`` after ``casadi.cse`` (the generated decision before), both
generated into one folder and called on the same inputs: ``--per-mode`` inputs of every mode of
the tests' mixture (``tests/sqtoc_inputs.py``), worst case and median per mode.  Beside them, the
cost of one evaluation from Python through CasADi's virtual machine (``Function.map`` over 20,000
inputs, best of 3), for the simulation.  ``--profile MODE ...`` adds the instructions per stage of
the lazy decision (``tscontrol.codegen.icount.profile_x86``, ``-fno-inline``) for those modes.

    python benchmarks/bench_sqtoc_lazy.py [--per-mode 12] [--sqtoc settle] [--profile blended lqr]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import timeit
from pathlib import Path

import casadi as ca
import numpy as np

from tscontrol import DrivePars
from tscontrol.codegen import icount
from tscontrol.codegen.generate import generate
from tscontrol.control import sqtoc as sq

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_codegen import sqtoc_samples  # noqa: E402 (the tests' SQTOC inputs, one loader)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--per-mode", type=int, default=12)
    ap.add_argument("--sqtoc", choices=sq.SQTOC_PRESETS, default=None,
                    help="preset (default: SQTOCConfig(), the settle-aware default on an exact state)")
    ap.add_argument("--profile", nargs="*", default=[], metavar="MODE")
    args = ap.parse_args(argv)
    pars = DrivePars()
    cfg = sq.SQTOCConfig() if args.sqtoc is None else sq.sqtoc_preset(args.sqtoc, pars)
    lazy = sq.sqtoc_lazy_function(pars, cfg)
    full = sq.sqtoc_function(pars, cfg)
    ins = [full.sx_in(i) for i in range(full.n_in())]
    whole = ca.Function("sqtoc_whole", ins, ca.cse(full.call(ins)[:3]), full.name_in(), full.name_out()[:3])

    S = sqtoc_samples(pars, 20000, np.random.default_rng(13))
    fl, fw = lazy.map(20000), whole.map(20000)
    t_lazy = min(timeit.repeat(lambda: fl(*S), number=1, repeat=3)) / 20000
    t_whole = min(timeit.repeat(lambda: fw(*S), number=1, repeat=3)) / 20000
    a, b = [np.asarray(v) for v in fl(*S)], [np.asarray(v) for v in fw(*S)]
    same = all(np.array_equal(x, y) for x, y in zip(a, b))
    print(f"Python (CasADi VM, map over 20,000 inputs): lazy {1e6 * t_lazy:.1f} us, whole SX {1e6 * t_whole:.1f} us "
          f"per evaluation; outputs identical: {same}")

    why = icount.tools()["x86"]
    if why is not None:
        print(f"instruction counts skipped: {why}")
        return
    modes = a[1].ravel().astype(int)
    names = {v: k for k, v in sq.MODES.items()}
    rng = np.random.default_rng(0)
    per = {}
    for m in np.unique(modes):
        idx = np.flatnonzero(modes == m)
        idx = rng.choice(idx, min(args.per_mode, idx.size), replace=False)
        per[names[m]] = [tuple(x[:, k] for x in S) for k in idx]
    with tempfile.TemporaryDirectory() as tmp:
        gen = generate([lazy, whole], tmp, pars, False)
        allin = [u for v in per.values() for u in v]
        cnt = icount.count_x86(gen, {"sqtoc": allin, "sqtoc_whole": allin})
        print(f"Executed instructions per call (x86-64 gcc -O2, double, callgrind), worst / median over up to "
              f"{args.per_mode} inputs per mode")
        print(f"{'mode':<11} {'inputs':>6} {'lazy':>13} {'whole SX':>13}")
        k = 0
        for m, v in per.items():
            x, y = cnt["sqtoc"][k:k + len(v)], cnt["sqtoc_whole"][k:k + len(v)]
            k += len(v)
            print(f"{m:<11} {len(v):>6} {x.max():>6d} / {np.median(x):<6.0f} {y.max():>6d} / {np.median(y):<6.0f}")
        x, y = cnt["sqtoc"], cnt["sqtoc_whole"]
        print(f"{'all':<11} {len(x):>6} {x.max():>6d} / {np.median(x):<6.0f} {y.max():>6d} / {np.median(y):<6.0f}")
        for m in args.profile:
            prof = icount.profile_x86(gen, {"sqtoc": per[m]}, "sqtoc")
            stages = {k: round(v) for k, v in sorted(prof.items(), key=lambda t: -t[1])
                      if k.startswith("sqtoc") or k == "total"}
            print(f"profile {m} (inclusive, -fno-inline): {stages}")


if __name__ == "__main__":
    main()
