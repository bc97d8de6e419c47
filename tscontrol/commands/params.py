"""``tscontrol params``: print every drive parameter and derived quantity."""

from __future__ import annotations

import json

from tscontrol.commands import add_params_option, check_output_file, load_params

UNITS = {
    "p": "-", "r_s": "Ohm", "psi_m": "Wb", "L_d": "H", "L_q": "H", "J_m": "kg m^2",
    "J_l": "kg m^2", "c": "Nm/rad", "h": "s", "v_dc": "V", "modulation_margin": "-",
    "I_max": "A", "b_s": "Nm s/rad", "omega_c": "rad/s", "f_c": "Hz", "sigma": "-",
    "k1": "rad/(s Nm)", "tau0": "V s/Nm", "k_u": "rad/(V s^2)", "tau3": "rad/Nm",
    "k_d": "1/(kg m^2)", "u_hat": "V", "x0_hat": "Nm", "r": "rad/s", "i_d_max": "A",
    "i_q_max": "A",
}


def add_parser(sub):
    p = sub.add_parser("params", help="print the drive parameters and the derived abstract-model quantities")
    add_params_option(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--save", metavar="FILE", help="also write the parameters to a TOML file")
    return p


def run(args) -> int:
    pars = load_params(args)
    drive = pars.to_dict()
    derived = pars.abstract.to_dict()
    derived.pop("h")
    if args.save:
        check_output_file(args.save, "--save")
        pars.to_toml(args.save)
    if args.json:
        print(json.dumps({**drive, **derived}, indent=2))
        return 0
    print("Drive parameters (Table 1 + documented assumptions)")
    for k, v in drive.items():
        print(f"  {k:<18} {v:>14.6g}  {UNITS.get(k, '')}")
    print("Derived quantities of the abstract model (eqs. 4, 10, 12, 13, 34)")
    for k, v in derived.items():
        print(f"  {k:<18} {v:>14.6g}  {UNITS.get(k, '')}")
    return 0
