"""``tscontrol commission``: identify a (simulated) drive and print the parameters to deploy."""

from __future__ import annotations

import json
import math

from tscontrol.commands import add_params_option, check_output_file, load_params
from tscontrol.errors import InputError
from tscontrol.params import DrivePars

NAMES = ("J_m", "J_l", "c", "L_d", "L_q", "r_s", "psi_m")


def add_parser(sub):
    p = sub.add_parser(
        "commission",
        help="identify a simulated drive (J_m, J_l, c, L_d, L_q, r_s, psi_m, encoder, current noise) from the "
             "model in --params and print the parameters to deploy",
    )
    add_params_option(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--plant-params", metavar="FILE", help="TOML file of the simulated drive's true parameters")
    g.add_argument("--plant-scale", metavar="K=F,...", default="",
                   help="the simulated drive is --params with these factors, e.g. J_m=0.8,c=1.2,psi_m=0.9")
    p.add_argument("--noise", type=float, default=0.05, metavar="A",
                   help="rms noise on each measured phase current of the simulated drive [A] (default 0.05)")
    p.add_argument("--encoder-lines", type=int, default=4096, metavar="N",
                   help="counts per revolution of the simulated drive's encoder (default 4096)")
    p.add_argument("--plant", default="drive-avg", choices=("drive-avg", "drive-pwm"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--save", metavar="FILE", help="write the identified parameters to a TOML file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def parse_scale(text: str) -> dict:
    """``"J_m=0.8,c=1.2"`` -> ``{"J_m": 0.8, "c": 1.2}`` (positive finite factors of known fields)."""
    out = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, val = item.partition("=")
        key = key.strip()
        if not sep or key not in DrivePars.__dataclass_fields__ or key in ("p", "h"):
            raise InputError(f"--plant-scale: expected NAME=FACTOR with a drive parameter name (not p or h), "
                             f"got {item!r}")
        try:
            f = float(val)
        except ValueError:
            raise InputError(f"--plant-scale: {key} needs a number, got {val!r}") from None
        if not (math.isfinite(f) and f > 0):
            raise InputError(f"--plant-scale: {key} must be a positive finite factor, got {val!r}")
        out[key] = f
    return out


def run(args) -> int:
    from tscontrol.sim.commissioning import CommissioningConfig, commission
    from tscontrol.sim.plants import PlantConfig

    pars = load_params(args)
    if args.save:
        check_output_file(args.save, "--save")
    if not (math.isfinite(args.noise) and args.noise >= 0):
        raise InputError(f"--noise must be a finite value >= 0, got {args.noise!r}")
    if args.plant_params:
        plant = DrivePars.from_toml(args.plant_params)
    else:
        plant = pars.scaled(**parse_scale(args.plant_scale)) if args.plant_scale else pars
    if plant.h != pars.h:
        raise InputError("the simulated drive must have the controller's sampling period h")
    res = commission(pars, plant, CommissioningConfig(plant=args.plant), seed=args.seed, noise_std=args.noise,
                     plant_config=PlantConfig(encoder_lines=args.encoder_lines))
    if args.save:
        res.pars.to_toml(args.save)
    err = res.errors(plant)
    cc = res.controller_config
    if args.json:
        print(json.dumps({
            "identified": {n: getattr(res.pars, n) for n in NAMES}, "model": {n: getattr(pars, n) for n in NAMES},
            "true": {n: getattr(plant, n) for n in NAMES}, "relative_error": err,
            "current_noise": res.current_noise, "encoder_lines": res.encoder_lines,
            "current_filter_gain": cc.current_filter_gain, "adaptive_estimates": [float(v) for v in res.a],
            "electrical_fit": {"residual_rms": res.electrical.residual_rms, "condition": res.electrical.condition,
                               "n": res.electrical.n},
        }, indent=2))
        return 0
    seq = CommissioningConfig()
    print(f"Commissioning of the simulated drive ({args.plant}): {len(seq.levels)} T_s levels x "
          f"{seq.dwell * 1e3:.0f} ms, twice")
    print(f"  {'parameter':<10}{'model':>13}{'identified':>13}{'true':>13}{'error':>9}")
    for n in NAMES:
        print(f"  {n:<10}{getattr(pars, n):>13.6g}{getattr(res.pars, n):>13.6g}{getattr(plant, n):>13.6g}"
              f"{100 * err[n]:>8.2f}%")
    print(f"  current noise {res.current_noise:.3f} A rms -> current_filter_gain {cc.current_filter_gain:.3f}; "
          f"encoder {res.encoder_lines} lines")
    print(f"  electrical fit: {res.electrical.n} periods, residual {res.electrical.residual_rms:.2f} V rms, "
          f"condition {res.electrical.condition:.1f}")
    if args.save:
        print(f"  identified parameters written to {args.save}")
    return 0
