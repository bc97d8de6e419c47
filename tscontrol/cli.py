"""Command-line interface: ``tscontrol <command> ...``.

Each command lives in ``tscontrol/commands/<name>.py`` and exposes
``add_parser(subparsers)`` and ``run(args) -> int``.  Any documented tscontrol error
(:class:`~tscontrol.errors.TscontrolError`) or bad argument exits with code 2 and one
line on stderr, without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from tscontrol import __version__
from tscontrol.errors import TscontrolError

#: Command modules under ``tscontrol.commands``, in the order ``--help`` lists them.
COMMANDS = ["params", "codegen", "compare", "solve", "simulate", "commission"]


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line and exit code 2."""

    def error(self, message):
        self.exit(2, f"tscontrol: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="tscontrol",
        description="Time-optimal control of the torsional torque in a PMSM two-mass drive: "
        "STPM reference optima, the SQTOC controller, batch comparison, C code generation.",
    )
    parser.add_argument("--version", action="version", version=f"tscontrol {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMANDS:
        mod = importlib.import_module(f"tscontrol.commands.{name}")
        p = mod.add_parser(sub)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except TscontrolError as exc:
        print(f"tscontrol: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a path that cannot be read or written is bad input too
        where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"tscontrol: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tscontrol: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
