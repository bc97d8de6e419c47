"""``tscontrol codegen``: write the controller as dependency-free C (CasADi codegen)."""

from __future__ import annotations

from tscontrol.commands import add_encoder_option, add_params_option, check_output_folder, encoder_config, load_params


def add_parser(sub):
    p = sub.add_parser(
        "codegen",
        help="write the controller (SQTOC + LQR decision, whole controller step) as dependency-free C",
        description=(
            "Write C source, headers, a typed wrapper (tscontrol_controller.h/.c), an example "
            "main.c and a Makefile into DIR. Parameters are baked in; every file records the "
            "tscontrol and CasADi versions and the parameters' SHA-256."
        ),
    )
    p.add_argument("--out", metavar="DIR", required=True, help="output folder (created if missing)")
    add_params_option(p)
    p.add_argument("--float", action="store_true", help="single precision (casadi_real = float)")
    add_encoder_option(p)
    p.add_argument(
        "--sqtoc-diagnostics",
        action="store_true",
        help="(a) also outputs the SQTOC's predictions and diagnostics (default: T_e_ref, mode, lqr_active)",
    )
    p.add_argument(
        "--check",
        action="store_true",
        help="also compile with the strict flags ($CC, else gcc, else cc) and check that no heap/stdio/file "
        "symbol is referenced",
    )
    return p


def run(args) -> int:
    from tscontrol import codegen
    from tscontrol.control.tuning import default_controller_config
    from tscontrol.sim.scenarios import check_deployable

    pars = load_params(args)
    check_output_folder(args.out)
    # the tuning the simulators use for this drive (Table 1's own, else derived from the parameters)
    from tscontrol.control.controller import ControllerConfig

    cc = default_controller_config(pars, encoder_config(args, ControllerConfig()))
    check_deployable(pars, cc)  # the drives the simulators refuse get no C either (ParameterError: exit 2)
    gen = codegen.generate_controller(
        pars, args.out, float_type=args.float, sqtoc_all_outputs=args.sqtoc_diagnostics,
        controller_config=cc,
    )
    print(f"wrote {len(gen.files)} files to {gen.out_dir} (real type {gen.real}, parameters sha256 {gen.params_hash[:16]}...)")
    for info in gen.functions.values():
        print(
            f"  {info.wrapper:<22} {info.signature()}\n"
            f"  {'':<22} work: sz_arg={info.sz_arg} sz_res={info.sz_res} sz_iw={info.sz_iw} sz_w={info.sz_w}"
        )
    for note in gen.notes:
        print(f"  note: {note}")
    if args.check:
        objs = codegen.compile_objects(gen)
        bad = set()
        for o in objs:
            if o.stem != "main":
                bad |= codegen.undefined_symbols(o) & codegen.FORBIDDEN_SYMBOLS
        if bad:
            from tscontrol.errors import TscontrolError

            raise TscontrolError(f"generated objects reference {', '.join(sorted(bad))}")
        print(f"check: compiled warning-free with {' '.join(gen.cflags)}; no heap, stdio or file symbols")
    print(f"build: make -C {gen.out_dir}   (then ./example)")
    return 0
