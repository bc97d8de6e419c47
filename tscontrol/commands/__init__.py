"""CLI commands; see :mod:`tscontrol.cli`."""

from __future__ import annotations

from tscontrol.params import DrivePars


def add_params_option(parser):
    """The shared ``--params FILE`` option."""
    parser.add_argument(
        "--params", metavar="FILE", default=None, help="TOML file of drive parameters (default: Table 1)"
    )


def load_params(args) -> DrivePars:
    """Drive parameters from ``--params`` or the built-in Table 1 defaults."""
    return DrivePars.from_toml(args.params) if getattr(args, "params", None) else DrivePars()
