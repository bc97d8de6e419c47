"""Benchmark: the generated C of (a) the SQTOC + LQR decision and (b) the whole controller step.

Generates the controller's C (``tscontrol.codegen.generate_controller``, Table 1
parameters), compiles the library and a C harness with ``gcc -O2`` (plus the strict
warning flags), and times ``--calls`` (default 10^6) calls of each function in batches of
``--batch``: the median, min and max over the batches of the mean ns per call.  The
inputs cycle through 4096 recorded ones: SQTOC inputs from ``tests/sqtoc_inputs.py``
(every mode), controller-step inputs recorded in the closed loop of the Fig. 4 step
(``run_drive_step(pars, -7.3)``: 0 -> -7.3 Nm, average-inverter drive plant).  For comparison, the cost of one call of
the same functions from Python through ``casadi.Function`` (CasADi's virtual machine)
and through ``casadi.external`` on the compiled library.

    python benchmarks/bench_codegen.py [--calls 1000000] [--batch 1000] [--float] [--opt "-O2 -fno-math-errno"]
                                       [--preset adaptive]

``--preset robust|adaptive`` builds (b) with ``ControllerConfig.robust()`` or ``.adaptive()``
(the adaptive Kalman filter's 8x8 covariance step) and records its inputs in that
controller's own closed loop.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import tempfile
import timeit
from pathlib import Path

import casadi as ca
import numpy as np

from tscontrol import DrivePars, codegen
from tscontrol.sim.drive_loop import replay

K_INPUTS = 4096


def sqtoc_samples(pars, n, rng):
    """The tests' SQTOC inputs (``tests/sqtoc_inputs.py``, loaded by path: tests are no package)."""
    path = Path(__file__).resolve().parents[1] / "tests" / "sqtoc_inputs.py"
    spec = importlib.util.spec_from_file_location("sqtoc_inputs", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.sqtoc_samples(pars, n, rng)


def fig4_loop_inputs(pars, cc=None):
    """Controller inputs recorded along the Fig. 4 step (``run_drive_step(pars, -7.3)``),
    re-run period by period with the Python controller."""
    from tscontrol.control import controller as ctl
    from tscontrol.sim.scenarios import run_drive_step

    run = run_drive_step(pars, -7.3, controller_config=cc)
    res = replay(pars, ctl.controller_step_function(pars, cc), run.X0, run.U)
    return res["inputs"]


def python_cost(f, args, number=2000, repeat=7):
    t = timeit.repeat(lambda: f(*args), number=number, repeat=repeat)
    return 1e9 * np.median(t) / number


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=1_000_000)
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--float", action="store_true", help="single-precision build")
    ap.add_argument("--opt", default="-O2", help='optimisation flags of the harness build, e.g. "-O2 -fno-math-errno"')
    ap.add_argument("--preset", default="default", choices=("default", "robust", "adaptive"),
                    help="controller configuration of (b)")
    args = ap.parse_args()
    from tscontrol.control.controller import ControllerConfig

    cc = {"default": None, "robust": ControllerConfig.robust(), "adaptive": ControllerConfig.adaptive()}[args.preset]
    pars = DrivePars()
    rng = np.random.default_rng(2015)

    with tempfile.TemporaryDirectory() as tmp:
        gen = codegen.generate_controller(pars, tmp, float_type=args.float, controller_config=cc)
        samples = {}
        S = sqtoc_samples(pars, K_INPUTS, rng)
        samples["sqtoc"] = [tuple(x[:, k] for x in S) for k in range(K_INPUTS)]
        have_b = "controller_step" in gen.functions
        if have_b:
            rec = fig4_loop_inputs(pars, cc)
            samples["controller_step"] = [rec[k % len(rec)] for k in range(K_INPUTS)]
        exe = codegen.build_bench(gen, samples, opt=args.opt)
        c = codegen.run_bench(exe, args.calls, args.batch)

        py = {"sqtoc": codegen.sqtoc_decision_function(pars)}
        if have_b:
            from tscontrol.control.controller import controller_step_function

            py["controller_step"] = controller_step_function(pars, cc)
        so = codegen.compile_shared(gen) if not args.float else None
        rows = []
        for name, f in py.items():
            a0 = samples[name][0]
            t_vm = python_cost(f, a0)
            t_ext = python_cost(ca.external(name, str(so)), a0) if so else float("nan")
            rows.append((name, c[name], t_vm, t_ext))

    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"CasADi {ca.__version__}, gcc {args.opt}, {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {load}, real type {gen.real}, controller preset {args.preset}")
    print("C: ns per call over batches of --batch calls (median, best and worst batch); Python: one call")
    print(f"{'function':<18} {'C median ns':>12} {'C min':>8} {'C max':>8} {'calls':>9} "
          f"{'Python VM ns':>13} {'Python ext ns':>14} {'goal ns':>8}")
    goal = {"sqtoc": 300, "controller_step": 2000}
    for name, cr, t_vm, t_ext in rows:
        print(f"{name:<18} {cr['median_ns']:>12.1f} {cr['min_ns']:>8.1f} {cr['max_ns']:>8.1f} {cr['calls']:>9d} "
              f"{t_vm:>13.0f} {t_ext:>14.0f} {goal.get(name, float('nan')):>8.0f}")
    print("period h = 46 us: (b) uses", ", ".join(f"{100 * cr['median_ns'] / 46e3:.2f} %" for n, cr, _, _ in rows
                                                   if n == "controller_step") or "n/a", "of it")


if __name__ == "__main__":
    main()
