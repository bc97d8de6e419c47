"""``tscontrol compare``: batch SQTOC vs STPM (the toolbox's main job)."""

from __future__ import annotations

import json
import socket
import sys
from urllib.parse import urlsplit

from tscontrol.commands import add_params_option, check_output_folder, load_params
from tscontrol.errors import InputError


def _indices(text):
    try:
        return tuple(int(v) for v in text.split(",") if v.strip() != "")
    except ValueError:
        raise InputError(f"--only takes comma-separated case indices, got {text!r}") from None


def check_scheduler(address: str, timeout: float = 2.0) -> None:
    """Refuse a ``tcp://`` Dask scheduler address at once when nothing listens there.

    The Dask client retries a refused connection until its own timeout (10 s), so without
    this check a mistyped port costs ten seconds before the same refusal.  Only a refused
    connection or an unknown host is refused here; any other outcome (a slow network, an
    address of another protocol) is left to the client.

    Raises
    ------
    InputError
        The host is unknown or refuses connections on that port.
    """
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    if parts.scheme != "tcp":
        return
    try:
        host, port = parts.hostname, parts.port
    except ValueError:  # a port that is not a number: the client reports it
        return
    if not host or port is None:
        return
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except (ConnectionRefusedError, socket.gaierror) as exc:
        raise InputError(f"cannot reach the Dask scheduler at {address!r}: {exc}") from None
    except OSError:
        return


def add_parser(sub):
    p = sub.add_parser(
        "compare",
        help="batch-compare the SQTOC closed loop against the STPM optimum",
        description="Run N seeded cases, write cases.csv, summary.json, report.md and plots into --out, "
        "and print the summary. Re-running with the same --out resumes; a second run on the same --out at "
        "the same time is refused; --only I,J writes into its own sub-folder --out/only-I-J.",
    )
    p.add_argument("--cases", type=int, default=50, metavar="N", help="number of cases (default 50)")
    p.add_argument("--seed", type=int, default=0, help="seed of the case generator (default 0)")
    p.add_argument("--plant", choices=("abstract", "drive-avg", "drive-pwm"), default="abstract",
                   help="where the SQTOC runs (default abstract)")
    p.add_argument("--mismatch", type=float, default=0.0, metavar="FRACTION",
                   help="plant-parameter mismatch on J_m, J_l, c, L_q, psi_m (e.g. 0.2)")
    p.add_argument("--workers", type=int, default=None, metavar="K", help="local worker processes (default: cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help="address of an existing Dask scheduler")
    p.add_argument("--case-timeout", type=float, default=300.0, metavar="S", help="seconds per case (default 300)")
    p.add_argument("--duration", type=float, default=0.08, metavar="S", help="simulated time per case (default 0.08 s)")
    p.add_argument("--only", type=_indices, default=None, metavar="I,J",
                   help="run only these case indices, into the sub-folder only-I-J of --out (never over the batch)")
    p.add_argument("--out", default="compare-out", metavar="DIR", help="output folder (default ./compare-out)")
    p.add_argument("--no-sampled", action="store_true", help="skip the sampled-time limit N* h")
    p.add_argument("--sqtoc", default="settle", metavar="PRESET",
                   help="the controller's SQTOC preset: settle (default, settle-aware, docs/sqtoc.md), "
                        "equilibrium (the previous default), paper (section 4 as printed)")
    p.add_argument("--no-settle", action="store_true",
                   help="skip the settle optimum; the headline gap is then against the band optimum")
    p.add_argument("--stpm-starts", type=int, default=2, metavar="K",
                   help="initial guesses the STPM solves at least (default 2; 1 halves its time)")
    p.add_argument("--commission", action="store_true",
                   help="drive plants: identify each case's plant first (tscontrol commission) and run the default "
                        "controller on the identified parameters")
    p.add_argument("--no-plots", action="store_true", help="do not write the PNG plots")
    p.add_argument("--json", action="store_true", help="print summary.json instead of the table")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_params_option(p)
    return p


def run(args) -> int:
    from tscontrol.compare import CompareConfig, run_batch
    from tscontrol.compare.harness import BatchLock, batch_folder
    from tscontrol.compare.report import format_table, write_report

    pars = load_params(args)
    config = CompareConfig(
        n_cases=args.cases, seed=args.seed, plant=args.plant, mismatch=args.mismatch, workers=args.workers,
        scheduler=args.scheduler, case_timeout=args.case_timeout, duration=args.duration, only=args.only,
        sampled=not args.no_sampled, settle=not args.no_settle, sqtoc=args.sqtoc, stpm_starts=args.stpm_starts,
        commission=args.commission,
    )
    config.validate()
    if config.scheduler:
        check_scheduler(config.scheduler)
    check_output_folder(args.out)
    quiet = args.quiet or args.json or not sys.stderr.isatty()
    folder = batch_folder(config, args.out)
    with BatchLock(folder):  # one writer over the run and its report
        result = run_batch(config, pars, out_dir=args.out, quiet=quiet)
        written = write_report(result, plots=not args.no_plots and not result.interrupted)
    if args.json:
        print(json.dumps(result.summary, indent=2))
    else:
        print(format_table(result.summary))
        names = [p.name for p in sorted(folder.iterdir()) if p.name in ("cases.csv", "run.json", "params.toml")]
        names += [p.name for p in written]
        print(f"\nwritten: {folder}/" + ", ".join(names))
    if result.interrupted:
        print("tscontrol: interrupted; finished cases are in cases.csv, re-run the same command to resume", file=sys.stderr)
        return 130
    return 0 if all(r.get("status") == "ok" for r in result.rows) else 1
