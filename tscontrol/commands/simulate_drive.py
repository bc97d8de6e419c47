"""The drive plants of ``tscontrol simulate``: ``step --plant drive-avg|drive-pwm`` and ``speed``.

Runners for :data:`tscontrol.commands.simulate.PLANTS` (``runner(args, pars) -> report``);
the report is the ``--json`` object, ``"_run"`` the :class:`~tscontrol.sim.scenarios.DriveRun`
for ``--plot``/``--csv`` and ``"_text"`` the human-readable summary.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from tscontrol.commands import add_encoder_option, check_drive_speed, encoder_config
from tscontrol.errors import InputError
from tscontrol.models.abstract import x_ss

DRIVE_PLANTS = ("drive-avg", "drive-pwm")


def add_drive_options(p, speed: bool = False):
    """Options of the drive plants (added to the ``step`` parser and the ``speed`` parser), and
    ``--sqtoc`` (every plant)."""
    from tscontrol.control.sqtoc import SQTOC_PRESETS

    p.add_argument("--sqtoc", choices=SQTOC_PRESETS, default=SQTOC_PRESETS[0], metavar="PRESET",
                   help="the SQTOC preset: settle (default, settle-aware, docs/sqtoc.md), equilibrium (the "
                        "previous default), paper (section 4 as printed)")
    g = p.add_argument_group("drive plants (drive-avg, drive-pwm)")
    g.add_argument("--noise", type=float, default=0.05, metavar="A",
                   help="rms noise on each measured phase current [A] (default 0.05)")
    g.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    add_encoder_option(g)
    g.add_argument("--no-back-emf", action="store_true",
                   help="SQTOC predictions without the back-EMF (the settle preset has it by default)")
    if not speed:
        g.add_argument("--omega-l0", type=float, default=0.0, metavar="W",
                       help="initial load speed [rad/s el.] (default 0; 1000 rpm = 314.16)")
        g.add_argument("--t-pre", type=float, default=0.002, metavar="S",
                       help="time at the initial reference before the step, for the plot [s]")


def _plant_config(args):
    from tscontrol.sim.plants import PlantConfig

    lines = getattr(args, "encoder_lines", None)
    return None if lines is None else PlantConfig(encoder_lines=lines)


def _base_config(args):
    from tscontrol.control.controller import ControllerConfig
    from tscontrol.control.sqtoc import SQTOCConfig

    sq = sqtoc_config_from_args(args)
    if getattr(args, "no_back_emf", False):
        sq = dataclasses.replace(sq, back_emf=False)
    return encoder_config(args, ControllerConfig(sqtoc=sq))


def sqtoc_config_from_args(args):
    """The ``--sqtoc`` preset with the ``--no-lqr`` / ``--no-blending`` changes."""
    from tscontrol.control.sqtoc import sqtoc_preset

    sq = sqtoc_preset(getattr(args, "sqtoc", "settle"))
    return dataclasses.replace(sq, use_lqr=not getattr(args, "no_lqr", False),
                               blending=not getattr(args, "no_blending", False))


def _controller_config(args, pars):
    """The options' SQTOC on Table 1's defaults, or on the tuning derived for ``pars``
    (:func:`tscontrol.control.tuning.default_controller_config`)."""
    from tscontrol.control.tuning import default_controller_config

    return default_controller_config(pars, _base_config(args))


def _check(args):
    if not (math.isfinite(args.noise) and args.noise >= 0):
        raise InputError(f"--noise must be a finite value >= 0, got {args.noise!r}")
    if hasattr(args, "omega_l0") and not math.isfinite(args.omega_l0):
        raise InputError(f"--omega-l0 must be finite, got {args.omega_l0!r}")


def _optimum(fn):
    try:
        res = fn()
    except ImportError:  # pragma: no cover - before the STPM exists
        return None, "unavailable"
    except Exception as exc:  # a solver failure is reported, not hidden
        return None, f"failed: {exc}".splitlines()[0]
    return float(res.T), str(getattr(res, "status", "ok"))


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (np.floating, np.integer)):
        return _clean(float(v))
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    return v


def run_step_drive(args, pars) -> dict:
    """T_s step (Fig. 4) on the full drive with the whole cascade."""
    from tscontrol.sim.scenarios import run_drive_step

    _check(args)
    pars.abstract.check_reachable(args.ref, args.load)
    pars.abstract.check_reachable(args.from_ref, args.load, name="--from-ref")
    a = pars.abstract
    check_drive_speed(pars, args.omega_l0, [a.sigma * x - (a.sigma - 1) * args.load for x in (args.from_ref, args.ref)])
    cc = _controller_config(args, pars)
    run = run_drive_step(pars, args.ref, x3_from=args.from_ref, d=args.load, omega_l0=args.omega_l0,
                         plant=args.plant, duration=args.duration, t_pre=max(0.0, args.t_pre),
                         noise_std=args.noise, seed=args.seed, controller_config=cc, plant_config=_plant_config(args))
    m = run.metrics()
    a = pars.abstract
    x_init = x_ss(a, args.from_ref, args.load)
    if args.no_optimal:
        (T_abs, st_abs), (T_drv, st_drv) = (None, "skipped"), (None, "skipped")
    else:
        from tscontrol.optimal import AbstractSTPM

        T_abs, st_abs = _optimum(lambda: AbstractSTPM(pars).solve(x_init, args.ref, args.load, target="band"))
        try:
            from tscontrol.optimal.drive import solve_drive_step
        except ImportError:  # pragma: no cover
            T_drv, st_drv = None, "unavailable"
        else:
            T_drv, st_drv = _optimum(lambda: solve_drive_step(pars, args.ref, x3_from=args.from_ref, d=args.load,
                                                              omega_l0=args.omega_l0, target="band"))
    T = m["time_to_band"]
    report = {
        "scenario": "step",
        "plant": args.plant,
        "x3_ref": args.ref,
        "x3_from": args.from_ref,
        "load": args.load,
        "omega_l0": args.omega_l0,
        "duration": args.duration,
        "noise": args.noise,
        "seed": args.seed,
        "sqtoc": args.sqtoc, "back_emf": cc.sqtoc.back_emf, "encoder_lines": cc.kalman.encoder_lines,
        "time_to_band": T if math.isfinite(T) else None,
        "optimal_time_abstract": T_abs,
        "optimal_status_abstract": st_abs,
        "optimal_time_drive": T_drv,
        "optimal_status_drive": st_drv,
        "gap_to_drive_optimum": (T - T_drv) / T_drv if (T_drv and math.isfinite(T)) else None,
    }
    for k in ("overshoot", "overshoot_fraction", "max_i_s_ratio", "max_i_s_peak_ratio", "max_duty", "min_duty",
              "hexagon_violation", "max_T_s_estimation_error", "rms_T_s_estimation_error", "max_abs_T_e",
              "final_T_s_error", "lqr_time", "current_limited_periods", "modes"):
        report[k] = m[k]
    report = _clean(report)
    lines = [f"step {args.from_ref:g} -> {args.ref:g} Nm, load {args.load:g} Nm, omega_l0 {args.omega_l0:g} rad/s, "
             f"plant {args.plant} (SQTOC {args.sqtoc}" + (", back-EMF)" if cc.sqtoc.back_emf else ")")]
    lines.append(f"  time to band        {T * 1e3:.3f} ms" if math.isfinite(T) else "  time to band        not reached")
    if T_abs is not None:
        lines.append(f"  STPM optimum        abstract {T_abs * 1e3:.3f} ms" +
                     (f", full drive {T_drv * 1e3:.3f} ms" if T_drv is not None else f", full drive: {st_drv}"))
    lines.append(f"  overshoot of T_s    {m['overshoot']:.3f} Nm ({m['overshoot_fraction'] * 100:.1f} % of the step)")
    lines.append(f"  max |i_s|/I_max     {m['max_i_s_ratio']:.4f} (with PWM ripple {m['max_i_s_peak_ratio']:.4f})")
    lines.append(f"  duty cycles         [{m['min_duty']:.3f}, {m['max_duty']:.3f}], hexagon violation "
                 f"{m['hexagon_violation']:.3g} V")
    lines.append(f"  T_s estimation      max error {m['max_T_s_estimation_error']:.3f} Nm, rms "
                 f"{m['rms_T_s_estimation_error']:.3f} Nm")
    report["_run"] = run
    report["_text"] = "\n".join(lines)
    return report


def run_speed_drive(args, pars) -> dict:
    """Fig. 5: speed start-up, reversal and load impact with the speed PI."""
    from tscontrol.sim.scenarios import run_speed_scenario

    _check(args)
    if not math.isfinite(args.speed) or not math.isfinite(args.load_impact):
        raise InputError("--speed and --load-impact must be finite")
    t_rev, t_load = 0.35 * args.duration, 0.7 * args.duration
    from tscontrol.control.tuning import check_speed_mode

    check_speed_mode(pars, _base_config(args))  # no speed PI meets the derived tuning's conditions
    cc = _controller_config(args, pars)
    run = run_speed_scenario(pars, plant=args.plant, duration=args.duration, omega_ref=args.speed,
                             t_start=0.05 * args.duration, t_reverse=t_rev, t_load=t_load, T_load=args.load_impact,
                             noise_std=args.noise, seed=args.seed, controller_config=cc,
                             plant_config=_plant_config(args))
    m = run.metrics()
    report = {"scenario": "speed", "plant": args.plant, "duration": args.duration, "omega_ref": args.speed,
              "load_impact": args.load_impact, "noise": args.noise, "seed": args.seed,
              "sqtoc": args.sqtoc, "back_emf": cc.sqtoc.back_emf, "encoder_lines": cc.kalman.encoder_lines}
    report.update({k: v for k, v in m.items() if k not in ("plant", "duration")})
    report = _clean(report)
    lines = [f"speed scenario on {args.plant}: 0 -> {args.speed:g} rad/s el. at {0.05 * args.duration:g} s, "
             f"reversal at {t_rev:g} s, load {args.load_impact:g} Nm at {t_load:g} s"]
    for ph in ("startup", "reversal", "load"):
        st = m.get(f"{ph}_settling_time")
        lines.append(f"  {ph:<9} settling into +-2 % of the reference: " +
                     (f"{st * 1e3:.1f} ms" if st is not None and math.isfinite(st) else "not reached"))
    lines.append(f"  speed dip after the load impact {m.get('load_max_speed_deviation', float('nan')):.2f} rad/s")
    lines.append(f"  max |i_s|/I_max {m['max_i_s_ratio']:.4f}, hexagon violation {m['hexagon_violation']:.3g} V, "
                 f"max T_s estimation error {m['max_T_s_estimation_error']:.3f} Nm")
    report["_run"] = run
    report["_text"] = "\n".join(lines)
    return report


def add_speed_parser(ssub, add_params_option):
    s = ssub.add_parser("speed", help="speed start-up, reversal and load impact with the speed PI (Fig. 5)")
    s.add_argument("--plant", choices=DRIVE_PLANTS, default="drive-avg", help="plant model (default: drive-avg)")
    s.add_argument("--duration", type=float, default=1.0, metavar="S", help="simulated time [s] (default 1.0)")
    s.add_argument("--speed", type=float, default=2 * math.pi * 50, metavar="W",
                   help="load-speed reference [rad/s el.] (default 2 pi 50 = 1000 rpm)")
    s.add_argument("--load-impact", type=float, default=-4.0, metavar="T",
                   help="load torque applied at 70 %% of the run [Nm] (default -4)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--plot", metavar="FILE", help="write a figure like Fig. 5 (the suffix names the format: .png, .pdf, ...)")
    s.add_argument("--csv", metavar="FILE", help="write the trajectory as CSV")
    add_drive_options(s, speed=True)
    add_params_option(s)
    s.set_defaults(ref=0.0, from_ref=0.0, load=0.0)
    return s
