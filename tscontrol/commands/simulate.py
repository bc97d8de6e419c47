"""``tscontrol simulate``: closed-loop simulations.

``tscontrol simulate step --plant abstract --ref X3 [--from-ref X] [--load D]
[--duration S] [--delay] [--json] [--plot FILE] [--csv FILE] [--params FILE]``

Scenarios and plants are dispatched through :data:`PLANTS` (``scenario -> plant ->
runner``): a new plant (e.g. ``drive-avg``) or scenario (e.g. ``speed``) is one more
entry with a runner ``runner(args, pars) -> dict`` returning the JSON report and,
optionally, a ``"_run"`` object for ``--plot``/``--csv``.
"""

from __future__ import annotations

import csv
import json
import math

from tscontrol.commands import add_params_option, check_figure_path, check_output_file, load_params
from tscontrol.errors import InputError


def _optimal_time(pars, x_init, x3_ref, d, target="band"):
    """STPM optimum to the band or the point (lazy import); ``(T, status)``."""
    try:
        from tscontrol.optimal import AbstractSTPM
    except ImportError:  # pragma: no cover - only before the STPM exists
        return None, "unavailable"
    try:
        res = AbstractSTPM(pars).solve(x_init, x3_ref, d, target=target)
    except Exception as exc:  # a solver failure is reported, not hidden
        return None, f"failed: {exc}"
    return float(res.T), "ok"


def run_step_abstract(args, pars) -> dict:
    """Step on the sampled abstract model with the SQTOC (+ LQR)."""
    from tscontrol.cases import step_case
    from tscontrol.commands.simulate_drive import sqtoc_config_from_args
    from tscontrol.sim.abstract_loop import simulate_abstract

    case = step_case(pars, args.ref, args.from_ref, args.load)
    config = sqtoc_config_from_args(args)
    run = simulate_abstract(pars, case, duration=args.duration, delay=args.delay, config=config)
    T = run.time_to_band()
    T_opt, status = (None, "skipped") if args.no_optimal else _optimal_time(pars, case.x_init, case.x3_ref, case.d)
    gap = (T - T_opt) / T_opt if (T_opt and math.isfinite(T)) else None
    T_pt, _ = (None, "skipped") if args.no_optimal else _optimal_time(pars, case.x_init, case.x3_ref, case.d, "point")
    return {
        "scenario": "step",
        "plant": "abstract",
        "x3_ref": case.x3_ref,
        "x3_from": args.from_ref,
        "load": case.d,
        "duration": args.duration,
        "delay": bool(args.delay),
        "time_to_band": T if math.isfinite(T) else None,
        "optimal_time_to_band": T_opt,
        "optimal_status": status,
        "gap": gap,
        "optimal_time_to_point": T_pt,
        "gap_to_point": (T - T_pt) / T_pt if (T_pt and math.isfinite(T)) else None,
        "max_abs_x0": run.max_abs_x0(),
        "x0_hat": pars.abstract.x0_hat,
        "overshoot": run.overshoot(),
        "lqr_takeover": run.lqr_takeover_time() if math.isfinite(run.lqr_takeover_time()) else None,
        "modes": run.mode_times(),
        "_run": run,
    }


from tscontrol.commands import simulate_drive as _drive  # noqa: E402  (drive-avg / drive-pwm runners)

#: scenario -> plant -> runner(args, pars) -> report dict.  Add new plants/scenarios here.
PLANTS = {
    "step": {"abstract": run_step_abstract, "drive-avg": _drive.run_step_drive, "drive-pwm": _drive.run_step_drive},
    "speed": {"drive-avg": _drive.run_speed_drive, "drive-pwm": _drive.run_speed_drive},
}


def add_parser(sub):
    p = sub.add_parser("simulate", help="closed-loop simulation: SQTOC on the abstract model or the deployed controller on the drive")
    ssub = p.add_subparsers(dest="scenario", metavar="SCENARIO")
    ssub.required = True
    s = ssub.add_parser("step", help="torsional-torque reference step from rest")
    s.add_argument("--plant", choices=sorted(PLANTS["step"]), default="abstract", help="plant model (default: abstract)")
    s.add_argument("--ref", type=float, required=True, metavar="X3", help="T_s reference [Nm]")
    s.add_argument("--from-ref", type=float, default=0.0, metavar="X", help="initial T_s at rest [Nm] (default 0)")
    s.add_argument("--load", type=float, default=0.0, metavar="D", help="load torque [Nm] (default 0)")
    s.add_argument("--duration", type=float, default=0.03, metavar="S", help="simulated time [s] (default 0.03)")
    s.add_argument("--delay", action="store_true", help="one-sample computation delay")
    s.add_argument("--no-lqr", action="store_true", help="SQTOC alone, no LQR takeover")
    s.add_argument("--no-blending", action="store_true", help="plain bang-bang decisions (no linear combination)")
    s.add_argument("--no-optimal", action="store_true", help="skip the STPM optimum")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--plot", metavar="FILE", help="write a figure of the run (the suffix names the format: .png, .pdf, .svg, ...)")
    s.add_argument("--csv", metavar="FILE", help="write the trajectory as CSV")
    add_params_option(s)
    _drive.add_drive_options(s)
    _drive.add_speed_parser(ssub, add_params_option)
    return p


def _write_csv(run, path):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "x0_T_e", "x1", "x2_dw", "x3_T_s", "T_e_ref", "u", "mode", "lqr_active"])
        n = len(run.T_e_ref)
        for k in range(n + 1):
            j = min(k, n - 1)
            w.writerow([f"{run.t[k]:.9g}", *(f"{v:.9g}" for v in run.x[k]), f"{run.T_e_ref[j]:.9g}",
                        f"{run.u[j]:.9g}", int(run.mode[j]), int(run.lqr_active[j] > 0.5)])


def run(args) -> int:
    pars = load_params(args)
    if args.plot:
        check_figure_path(args.plot)
    if args.csv:
        check_output_file(args.csv, "--csv")
    if not (math.isfinite(args.duration) and 0 < args.duration <= 10.0):
        raise InputError(f"--duration must be in (0, 10] s, got {args.duration!r}")
    for name in ("ref", "from_ref", "load"):
        if not math.isfinite(getattr(args, name)):
            raise InputError(f"--{name.replace('_', '-')} must be finite, got {getattr(args, name)!r}")
    runner = PLANTS[args.scenario].get(args.plant)
    if runner is None:
        raise InputError(f"plant {args.plant!r} is not available for scenario {args.scenario!r}")
    report = runner(args, pars)
    run_obj = report.pop("_run", None)
    text = report.pop("_text", None)  # drive runners bring their own summary and files
    if args.csv and run_obj is not None:
        run_obj.to_csv(args.csv) if hasattr(run_obj, "to_csv") else _write_csv(run_obj, args.csv)
    if args.plot and run_obj is not None:
        if hasattr(run_obj, "plot"):
            run_obj.plot(args.plot)
        else:
            from tscontrol.sim.abstract_plot import plot_run

            fig = plot_run(run_obj)
            fig.savefig(args.plot, dpi=90)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    if text is not None:
        print(text)
        return 0
    T = report["time_to_band"]
    print(f"step {report['x3_from']:g} -> {report['x3_ref']:g} Nm, load {report['load']:g} Nm, plant {report['plant']}")
    print(f"  time to band      {T * 1e3:.4f} ms" if T is not None else "  time to band      not reached")
    if report.get("optimal_time_to_band") is not None:
        print(f"  STPM optimum      {report['optimal_time_to_band'] * 1e3:.4f} ms (gap {report['gap'] * 100:.2f} %)"
              if report["gap"] is not None else f"  STPM optimum      {report['optimal_time_to_band'] * 1e3:.4f} ms")
    print(f"  max |T_e|         {report['max_abs_x0']:.4f} Nm (limit {report['x0_hat']:.4f})")
    print(f"  overshoot of T_s  {report['overshoot']:.4g} Nm")
    print("  modes [ms]        " + ", ".join(f"{k} {v * 1e3:.3f}" for k, v in report["modes"].items() if v > 0))
    return 0
