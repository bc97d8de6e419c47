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

``--kalman steady`` builds (b) with the steady-state Kalman gain (``KalmanConfig(steady_state=True)``,
opt-in: no covariance in the step) and records its inputs in that controller's own loops.

``--preset robust|adaptive`` builds (b) with ``ControllerConfig.robust()`` or ``.adaptive()``
(the adaptive Kalman filter's 8x8 covariance step) and records its inputs in that
controller's own closed loop.  ``--sqtoc settle|equilibrium|paper`` builds (a) and the SQTOC inside
(b) with ``tscontrol.control.sqtoc.sqtoc_preset(name, pars)`` (``settle``, the default SQTOC: with
the Kalman filter's estimate margin, as deployed; ``equilibrium``: the previous default),
replacing the controller preset's own SQTOC tuning; without it, (a) is ``SQTOCConfig()`` (the
settle-aware default on an exact state) and (b) the controller preset's SQTOC as the controller
runs it.

Deterministic figures beside the timings (``tscontrol.codegen.icount``; ``--icount-only``
skips the timings): executed instructions per call of (a) and (b), worst case and median over
recorded inputs, for the double and the float build, on x86-64 (``gcc -O2`` under
``valgrind --tool=callgrind``) and on ARMv7 Thumb-2 (``arm-linux-gnueabihf-gcc -O2 -mthumb
-mcpu=cortex-a7 -mfpu=vfpv4 -mfloat-abi=hard -static`` under ``qemu-arm -singlestep -d
exec,nochain``), and the ``size`` of the Thumb-2 library objects.  The inputs: (a) up to
``--per-mode`` SQTOC inputs of every mode the decision reaches (from the tests' mixture);
(b) periods of the Fig. 4 step, of the Fig. 5 speed run (start-up, reversal, load impact)
and of the Fig. 4 step with injected faults (the safe state), spread over every SQTOC mode
and the safe state.  Each column that lacks its tool is skipped with the ``apt-get install``
line that provides it (valgrind; gcc-arm-linux-gnueabihf qemu-user).

    python benchmarks/bench_codegen.py --icount-only [--per-mode 12] [--sqtoc settle]

``--profile`` prints where the controller step's instructions go (x86-64, double, callgrind,
``tscontrol.codegen.icount.profile_x86``): the mean per call of each SX stage and switch case
of the MX step, libm inclusive, for the time-optimal, the LQR and the safe-state periods of
the same inputs.

    python benchmarks/bench_codegen.py --profile
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import os
import platform
import tempfile
import timeit
from pathlib import Path

import casadi as ca
import numpy as np

from tscontrol import DrivePars, codegen
from tscontrol.control.sqtoc import SQTOC_PRESETS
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


def fig5_loop_inputs(pars, cc=None):
    """Controller inputs recorded along the Fig. 5 speed run (``run_speed_scenario(pars)``)."""
    from tscontrol.control import controller as ctl
    from tscontrol.sim.scenarios import run_speed_scenario

    run = run_speed_scenario(pars, controller_config=cc)
    res = replay(pars, ctl.controller_step_function(pars, cc), run.X0, run.U)
    return res["inputs"], res["diag"]


def fault_loop_inputs(pars, cc=None):
    """Controller inputs of the Fig. 4 step with injected faults (NaN currents, an inf angle, a NaN
    dc link, a frozen sample, missed periods; counters wrapping): the safe state and its recovery."""
    from tscontrol.control import controller as ctl
    from tscontrol.sim.scenarios import Fault, run_drive_step

    nan, inf = float("nan"), float("inf")
    faults = [Fault("current", 0.001, 4, nan), Fault("angle", 0.003, 2, inf), Fault("v_dc", 0.005, 3, nan),
              Fault("stale", 0.007, 5), Fault("skip", 0.009, 8, every=2)]
    run = run_drive_step(pars, -7.3, duration=0.015, faults=faults, counter_start=65530, controller_config=cc)
    res = replay(pars, ctl.controller_step_function(pars, cc), run.X0, run.U)
    return res["inputs"], res["diag"]


def _spread(keys, per_key, rng):
    """Indices: up to ``per_key`` of each distinct key, drawn at random (sorted)."""
    keys = np.asarray(keys)
    idx = []
    for k in np.unique(keys, axis=0):
        hit = np.flatnonzero(np.all(keys.reshape(len(keys), -1) == np.reshape(k, (1, -1)), axis=1))
        idx.extend(rng.choice(hit, min(per_key, hit.size), replace=False).tolist())
    return sorted(idx)


def icount_samples(pars, cc, per_mode, rng, sqtoc_config=None):
    """The recorded inputs of the instruction counts: ``({"sqtoc": [...], "controller_step": [...]},
    {name: [label per input]})``; the SQTOC inputs spread over the modes of ``sqtoc_config``."""
    from tscontrol.control import controller as ctl
    from tscontrol.control import sqtoc as sq

    names = {v: k for k, v in sq.MODES.items()}
    S = sqtoc_samples(pars, K_INPUTS, rng)
    f = codegen.sqtoc_decision_function(pars, sqtoc_config)
    modes = np.asarray(f(*S)[1]).ravel().astype(int)
    ia = _spread(modes, per_mode, rng)
    samples = {"sqtoc": [tuple(x[:, k] for x in S) for k in ia]}
    labels = {"sqtoc": [names[modes[k]] for k in ia]}
    i_m, i_s = ctl.DIAG_LABELS.index("sqtoc_mode"), ctl.DIAG_LABELS.index("safe_state")
    rec4 = fig4_loop_inputs(pars, cc)
    d4 = np.array([np.asarray(ctl.controller_step_function(pars, cc)(*u)[2]).ravel() for u in rec4])
    sources = [("fig4", rec4, d4), ("fig5", *fig5_loop_inputs(pars, cc)), ("faults", *fault_loop_inputs(pars, cc))]
    samples["controller_step"], labels["controller_step"] = [], []
    for src, rec, diag in sources:
        key = np.c_[np.round(diag[:, i_m]), diag[:, i_s] > 0.5]
        for k in _spread(key, per_mode, rng):
            samples["controller_step"].append(rec[k])
            safe = "safe" if diag[k, i_s] > 0.5 else names.get(int(round(diag[k, i_m])), "?")
            labels["controller_step"].append(f"{src}:{safe}")
    return samples, labels


def icount_report(pars, cc, per_mode, opt, sqtoc_config=None, sqtoc_name="settle (default)"):
    """Print the instruction-count and code-size tables (both real types, x86 and ARM)."""
    from tscontrol.codegen import icount

    have = icount.tools()
    samples, labels = icount_samples(pars, cc, per_mode, np.random.default_rng(13), sqtoc_config)
    n = {k: len(v) for k, v in samples.items()}
    print(f"Executed instructions per call (worst case / median over {n['sqtoc']} SQTOC inputs of every mode and "
          f"{n['controller_step']} controller periods of the Fig. 4, Fig. 5 and fault loops; "
          f"SQTOC preset {sqtoc_name})")
    goal = {("sqtoc", "x86"): 800, ("sqtoc", "arm"): 800, ("controller_step", "x86", "double"): 3500,
            ("controller_step", "arm", "float"): 2500}
    rows, sizes = [], {}
    for fl in (False, True):
        real = "float" if fl else "double"
        with tempfile.TemporaryDirectory() as tmp:
            gen = codegen.generate_controller(pars, tmp, float_type=fl, controller_config=cc,
                                              sqtoc_config=sqtoc_config)
            counts = {}
            for col, fn in (("x86", lambda: icount.count_x86(gen, samples, opt=opt)),
                            ("arm", lambda: icount.count_arm(gen, samples))):
                counts[col] = fn() if have[col] is None else None
            sizes[real] = icount.arm_code_size(gen) if have["arm_size"] is None else None
        for name in samples:
            for col in ("x86", "arm"):
                c = counts[col]
                g = goal.get((name, col), goal.get((name, col, real)))
                if c is None:
                    rows.append((name, real, col, None, None, "", g, f"skipped: {have[col]}"))
                    continue
                sm = icount.summary(c[name])
                worst = labels[name][int(np.argmax(c[name]))]
                rows.append((name, real, col, sm["worst"], sm["median"], worst, g, ""))
                if name == "controller_step":  # the periods that skip the SQTOC (and the PTC)
                    kind = np.array([x.split(":")[1] for x in labels[name]])
                    for k, what in (("lqr", "  LQR periods"), ("safe", "  safe state")):
                        if np.any(kind == k):
                            sk = icount.summary(c[name][kind == k])
                            n_k = int(np.sum(kind == k))
                            rows.append((what, real, col, sk["worst"], sk["median"], f"{n_k} periods", None, ""))
    print(f"{'function':<16} {'real':<7} {'target':<7} {'worst':>8} {'median':>8} {'goal':>6}  worst input / note")
    for name, real, col, w, m, wl, g, note in rows:
        gs = f"{g:>6d}" if g else f"{'':>6}"
        if w is None:
            print(f"{name:<16} {real:<7} {col:<7} {'':>8} {'':>8} {gs}  {note}")
        else:
            print(f"{name:<16} {real:<7} {col:<7} {w:>8d} {m:>8.0f} {gs}  {wl}")
    print("x86: gcc " + opt + " under valgrind --tool=callgrind; arm: arm-linux-gnueabihf-gcc "
          + " ".join(icount.ARM_FLAGS) + " under qemu-arm -singlestep -d exec,nochain")
    print("Code size of the ARMv7 Thumb-2 library objects (arm-linux-gnueabihf-size, bytes text/data/bss)")
    for real, sz in sizes.items():
        if sz is None:
            print(f"  {real}: skipped: {have['arm_size']}")
        else:
            print(f"  {real}: " + "; ".join(f"{k}.o {t}/{d}/{b}" for k, (t, d, b) in sz.items()))


def profile_report(pars, cc, per_mode, sqtoc_config=None):
    """Print the controller step's instructions per stage (x86-64, double, callgrind)."""
    from tscontrol.codegen import icount

    why = icount.tools()["x86"]
    if why is not None:
        print(f"profile skipped: {why}")
        return
    samples, labels = icount_samples(pars, cc, per_mode, np.random.default_rng(13), sqtoc_config)
    lab = [x.split(":")[1] for x in labels["controller_step"]]
    groups = {"time-optimal": lambda m: m not in ("lqr", "safe"), "LQR": lambda m: m == "lqr",
              "safe state": lambda m: m == "safe"}
    prof = {}
    with tempfile.TemporaryDirectory() as tmp:
        gen = codegen.generate_controller(pars, tmp, controller_config=cc, sqtoc_config=sqtoc_config)
        stages = [n for n in icount.casadi_function_names(gen).values() if n != "sqtoc"]
        for g, sel in groups.items():
            s = [x for x, m in zip(samples["controller_step"], lab) if sel(m)]
            if s:
                prof[g] = (len(s), icount.profile_x86(gen, {"controller_step": s}, "controller_step"))
    libm = sorted({k for _, p in prof.values() for k in p
                   if k not in stages and k != "total" and "@" not in k
                   and not k.startswith(("casadi_", "tsc_", "_dl", "__ieee754", "main", "(", "0x"))})
    print("Instructions per controller step by stage (x86-64, double, gcc -O2 -fno-inline under callgrind; mean per "
          "call, inclusive of the libm calls; a switch's line includes its case)")
    print(f"{'stage':<28}" + "".join(f"{g + f' ({n})':>20}" for g, (n, _) in prof.items()))
    for k in [*stages, "casadi_copy", "casadi_fmin", "casadi_fmax", *libm]:
        vals = [p.get(k, 0.0) for _, p in prof.values()]
        if max(vals) >= 1:
            print(f"{k:<28}" + "".join(f"{v:>20.0f}" for v in vals))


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
    ap.add_argument("--sqtoc", default=None, choices=SQTOC_PRESETS,
                    help="SQTOC preset of (a) and inside (b) (sqtoc_preset(name, pars)); default: SQTOCConfig() "
                         "for (a), the controller preset's for (b)")
    ap.add_argument("--kalman", default="full", choices=("full", "steady"),
                    help="Kalman filter of (b): the full covariance filter (default) or the steady-state gain "
                         "(KalmanConfig(steady_state=True), opt-in)")
    ap.add_argument("--icount-only", action="store_true", help="only the instruction counts and code sizes")
    ap.add_argument("--no-icount", action="store_true", help="only the timings")
    ap.add_argument("--profile", action="store_true", help="only the controller step's instructions per stage")
    ap.add_argument("--per-mode", type=int, default=12,
                    help="instruction counts: inputs per SQTOC mode (and per loop, mode and safe state for (b))")
    args = ap.parse_args()
    from tscontrol.control.controller import ControllerConfig

    cc = {"default": None, "robust": ControllerConfig.robust(), "adaptive": ControllerConfig.adaptive()}[args.preset]
    pars = DrivePars()
    sqc = None
    if args.sqtoc is not None:
        from tscontrol.control.sqtoc import sqtoc_preset

        sqc = sqtoc_preset(args.sqtoc, pars)
        cc = dataclasses.replace(cc or ControllerConfig(), sqtoc=sqc)
    if args.kalman == "steady":
        cc = cc or ControllerConfig()
        cc = dataclasses.replace(cc, kalman=dataclasses.replace(cc.kalman, steady_state=True))
    rng = np.random.default_rng(2015)
    if args.profile:
        profile_report(pars, cc, args.per_mode, sqc)
        return
    if not args.no_icount:
        icount_report(pars, cc, args.per_mode, args.opt, sqc, args.sqtoc or "settle (default)")
        if args.icount_only:
            return

    with tempfile.TemporaryDirectory() as tmp:
        gen = codegen.generate_controller(pars, tmp, float_type=args.float, controller_config=cc, sqtoc_config=sqc)
        samples = {}
        S = sqtoc_samples(pars, K_INPUTS, rng)
        samples["sqtoc"] = [tuple(x[:, k] for x in S) for k in range(K_INPUTS)]
        have_b = "controller_step" in gen.functions
        if have_b:
            rec = fig4_loop_inputs(pars, cc)
            samples["controller_step"] = [rec[k % len(rec)] for k in range(K_INPUTS)]
        exe = codegen.build_bench(gen, samples, opt=args.opt)
        c = codegen.run_bench(exe, args.calls, args.batch)

        py = {"sqtoc": codegen.sqtoc_decision_function(pars, sqc)}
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
          f"load average {load}, real type {gen.real}, controller preset {args.preset}, "
          f"SQTOC preset {args.sqtoc or 'settle (default)'}")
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
