"""``tscontrol solve``: the reference time-optimal solution of one torsional-torque step."""

from __future__ import annotations

import json
import re

import numpy as np

from tscontrol.commands import add_params_option, check_drive_speed, check_figure_path, load_params
from tscontrol.errors import InputError, SolverError
from tscontrol.models.abstract import x_ss
from tscontrol.targets import BAND_FRACTION, check_band_fraction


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
        description="Minimum time from an initial state to the steady state of --ref (or its band, or into the "
        "band for good: settle), by the switching-time parametrization method on Ipopt, verified by an "
        "independent re-simulation.",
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
    p.add_argument("--target", choices=("band", "point", "settle"), default="band",
                   help="band: reach the box of tscontrol.targets.band_halfwidth around x_ss; point: reach x_ss; "
                   "settle: enter the band and stay in it for good (default band)")
    p.add_argument("--band", type=float, default=BAND_FRACTION, metavar="FRACTION",
                   help=f"band half-width as a fraction of each state's natural range (default {BAND_FRACTION})")
    p.add_argument("--stay-samples", type=int, default=120, metavar="M",
                   help="--target settle --sampled: samples the bracket holds the state in the band (default 120)")
    p.add_argument("--arcs", type=int, default=None, metavar="M", help="number of arcs (default 7 abstract, 11 drive)")
    p.add_argument("--nlp", choices=("ipopt", "sqp"), default="ipopt",
                   help="band and point NLP on the abstract model: Ipopt (default) or SQP with qpOASES, "
                        "Ipopt from the same start where it fails (about 2x faster)")
    p.add_argument("--sampled", action="store_true",
                   help="also the sampled-time limit N* (abstract model; for settle the bracket of two LPs)")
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
    try:
        band = check_band_fraction(args.band)
    except InputError:
        raise InputError(f"--band must be a finite fraction > 0, got {args.band!r}") from None
    if args.stay_samples < 1:
        raise InputError(f"--stay-samples must be >= 1, got {args.stay_samples}")
    if args.plot:
        check_figure_path(args.plot)
    a.check_reachable(args.ref, args.load)
    if args.state is not None:
        x_init = np.array(_state(args.state))
    else:
        a.check_reachable(args.from_ref, args.load, name="--from-ref")
        x_init = x_ss(a, args.from_ref, args.load)
    if args.model == "abstract":
        from tscontrol.optimal import AbstractSTPM

        res = AbstractSTPM(pars, n_arcs=args.arcs or 7, band=band, nlp_method=args.nlp).solve(
            x_init, args.ref, args.load, target=args.target)
    else:
        if args.sampled:
            raise InputError("--sampled is the abstract model's sampled-time limit; use it with --model abstract")
        if args.nlp != "ipopt":
            raise InputError("--nlp sqp is for the abstract model's band and point NLP; the drive's runs on Ipopt")
        from tscontrol.optimal.drive import DriveSTPM

        x_ss0 = a.sigma * args.ref - (a.sigma - 1.0) * args.load
        check_drive_speed(pars, args.omega_l0 + x_init[2], (x_init[0], x_ss0))
        kw = {"n_arcs": args.arcs} if args.arcs else {}
        kw["band"] = band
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
                                N_hint=max(1, math.ceil(res.T / pars.h)), band=band, M=args.stay_samples)
        out["N"] = sampled.N
        out["sampled"] = sampled.to_dict()
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        from tscontrol.optimal.plot import plot_stpm

        fig = plot_stpm(res, pars)
        fig.savefig(args.plot, dpi=110)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"model {res.model}, target {res.target}: x3 {x_init[3]:g} -> {args.ref:g} Nm, load {args.load:g} Nm"
          + (f", band {band:g}" if band != BAND_FRACTION else ""))
    if res.T == 0.0:
        print("T = 0 ms: the initial state is already at the target (no arc)")
    elif res.target == "settle":
        print(f"T = {res.T * 1e3:.6f} ms (entry into the band for good)   structure: {res.structure}")
    else:
        print(f"T = {res.T * 1e3:.6f} ms   structure: {res.structure}")
    print(f"status {res.status}; verified ({res.verification}): terminal error {res.terminal_error:.2e}, "
          f"max constraint violation {res.max_constraint_violation:.2e}; {res.n_starts_tried} starts, "
          f"{res.solve_time * 1e3:.1f} ms")
    t0 = 0.0
    if len(res.durations):
        print(f"{'arc':>4} {'start [ms]':>12} {'duration [ms]':>14}  control [V]")
        for i, (dt, u) in enumerate(zip(res.durations, np.asarray(res.controls).reshape(len(res.durations), -1))):
            print(f"{i + 1:>4} {t0 * 1e3:>12.6f} {dt * 1e3:>14.6f}  {', '.join(f'{v:.2f}' for v in u)}")
            t0 += dt
    if res.target == "settle" and len(res.tail_durations):
        tail_u = np.asarray(res.tail_controls).reshape(len(res.tail_durations), -1)
        print(f"tail: {len(res.tail_durations)} arcs, {(res.T_total - res.T) * 1e3:.6f} ms in the band "
              f"(worst excess {res.band_excess:.1e} of the half-width), ending on x_ss at {res.T_total * 1e3:.6f} ms")
        for i, (dt, u) in enumerate(zip(res.tail_durations, tail_u)):
            print(f"{'t' + str(i + 1):>4} {t0 * 1e3:>12.6f} {dt * 1e3:>14.6f}  {', '.join(f'{v:.2f}' for v in u)}")
            t0 += dt
    if sampled is not None and sampled.target == "settle":
        print(f"sampled settle bracket (M = {sampled.M} samples of h = {sampled.h * 1e6:.3f} us): "
              f"lower {sampled.N_lower} samples = {sampled.T_lower * 1e3:.6f} ms .. admissible {sampled.N} samples = "
              f"{sampled.T * 1e3:.6f} ms")
    elif sampled is not None:
        print(f"sampled-time limit: N* = {sampled.N} samples of h = {sampled.h * 1e6:.3f} us, "
              f"N* h = {sampled.T * 1e3:.6f} ms ({(sampled.T - res.T) / sampled.h:.2f} samples above T)")
    if args.plot:
        print(f"wrote {args.plot}")
    return 0
