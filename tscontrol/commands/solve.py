"""``tscontrol solve``: the reference time-optimal solution of one torsional-torque step."""

from __future__ import annotations

import json
import re

import numpy as np

from tscontrol.commands import add_params_option, check_drive_speed, check_figure_path, load_params
from tscontrol.errors import InputError, SolverError


def _state(text):
    try:
        v = [float(s) for s in text.split(",")]
    except ValueError:
        raise InputError(f"--state takes four comma-separated numbers x0,x1,x2,x3, got {text!r}") from None
    if len(v) != 4 or not np.all(np.isfinite(v)):
        raise InputError(f"--state takes four finite numbers x0,x1,x2,x3, got {text!r}")
    return v


def add_parser(sub):
    p = sub.add_parser(
        "solve",
        help="time-optimal reference solution (STPM on Ipopt) of one torsional-torque step",
        description="Minimum time from an initial state to the steady state of --ref (or its band), by the "
        "switching-time parametrization method on Ipopt, verified by an independent re-simulation.",
    )
    p.add_argument("--model", choices=("abstract", "drive"), default="abstract",
                   help="abstract two-mass model eq. (11) (exact) or the full dq drive (default abstract)")
    p.add_argument("--ref", type=float, required=True, metavar="X3", help="torsional-torque reference [Nm]")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--from-ref", type=float, default=0.0, metavar="X",
                   help="start at rest (steady state) at this torsional torque [Nm] (default 0)")
    g.add_argument("--state", type=str, default=None, metavar="a,b,c,d", help="initial abstract state x0,x1,x2,x3")
    p.add_argument("--load", type=float, default=0.0, metavar="D", help="load torque d [Nm] (default 0)")
    p.add_argument("--omega-l0", type=float, default=0.0, metavar="W",
                   help="drive only: initial load speed [rad/s electrical] (default 0)")
    p.add_argument("--target", choices=("band", "point"), default="band",
                   help="the box of tscontrol.targets.band_halfwidth around x_ss, or x_ss itself (default band)")
    p.add_argument("--arcs", type=int, default=None, metavar="M", help="number of arcs (default 7 abstract, 11 drive)")
    p.add_argument("--sampled", action="store_true", help="also the sampled-time limit N* (abstract model)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE", default=None,
                   help="write a Fig. 2 style figure; the suffix names the format (.png, .pdf, .svg, ...)")
    add_params_option(p)
    return p


def run(args) -> int:
    pars = load_params(args)
    a = pars.abstract
    if args.arcs is not None and args.arcs < 3:
        raise InputError(f"--arcs must be >= 3, got {args.arcs}")
    if args.plot:
        check_figure_path(args.plot)
    a.check_reachable(args.ref, args.load)
    if args.state is not None:
        x_init = np.array(_state(args.state))
    else:
        a.check_reachable(args.from_ref, args.load, name="--from-ref")
        x0 = a.sigma * args.from_ref - (a.sigma - 1.0) * args.load
        x_init = np.array([x0, -a.k_d / a.omega_c * args.load, 0.0, args.from_ref])
    if args.model == "abstract":
        from tscontrol.optimal import AbstractSTPM

        res = AbstractSTPM(pars, n_arcs=args.arcs or 7).solve(x_init, args.ref, args.load, target=args.target)
    else:
        if args.sampled:
            raise InputError("--sampled is the abstract model's sampled-time limit; use it with --model abstract")
        from tscontrol.optimal.drive import DriveSTPM

        x_ss0 = a.sigma * args.ref - (a.sigma - 1.0) * args.load
        check_drive_speed(pars, args.omega_l0 + x_init[2], (x_init[0], x_ss0))
        kw = {"n_arcs": args.arcs} if args.arcs else {}
        try:
            res = DriveSTPM(pars, **kw).solve_abstract_state(x_init, args.ref, args.load, omega_l0=args.omega_l0,
                                                             target=args.target)
        except RuntimeError as exc:
            if isinstance(exc, SolverError) or "CVode" not in str(exc):
                raise
            found = re.search(r'"(CV_[A-Z_]+)"', str(exc))
            flag = found.group(1) if found else "CVode error"
            raise SolverError("the drive's re-simulation (cvodes) failed; the likely cause is a state the inverter "
                              "cannot hold (speed or torque too high for u_hat)", status=flag) from None
    out = res.to_dict()
    sampled = None
    if args.sampled:
        import math

        from tscontrol.optimal import sampled_limit

        sampled = sampled_limit(pars, x_init, args.ref, args.load, target=args.target,
                                N_hint=max(1, math.ceil(res.T / pars.h)))
        out["N"] = sampled.N
        out["sampled"] = sampled.to_dict()
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        from tscontrol.optimal.plot import plot_stpm

        fig, _ = plot_stpm(res, pars)
        fig.savefig(args.plot, dpi=110)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"model {res.model}, target {res.target}: x3 {x_init[3]:g} -> {args.ref:g} Nm, load {args.load:g} Nm")
    if res.T == 0.0:
        print("T = 0 ms: the initial state is already at the target (no arc)")
    else:
        print(f"T = {res.T * 1e3:.6f} ms   structure: {res.structure}")
    print(f"status {res.status}; verified ({res.verification}): terminal error {res.terminal_error:.2e}, "
          f"max constraint violation {res.max_constraint_violation:.2e}; {res.n_starts_tried} starts, "
          f"{res.solve_time * 1e3:.1f} ms")
    if len(res.durations):
        print(f"{'arc':>4} {'start [ms]':>12} {'duration [ms]':>14}  control [V]")
        t0 = 0.0
        for i, (dt, u) in enumerate(zip(res.durations, np.asarray(res.controls).reshape(len(res.durations), -1))):
            print(f"{i + 1:>4} {t0 * 1e3:>12.6f} {dt * 1e3:>14.6f}  {', '.join(f'{v:.2f}' for v in u)}")
            t0 += dt
    if sampled is not None:
        print(f"sampled-time limit: N* = {sampled.N} samples of h = {sampled.h * 1e6:.3f} us, "
              f"N* h = {sampled.T * 1e3:.6f} ms ({(sampled.T - res.T) / sampled.h:.2f} samples above T)")
    if args.plot:
        print(f"wrote {args.plot}")
    return 0
