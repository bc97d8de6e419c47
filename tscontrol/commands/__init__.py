"""CLI commands; see :mod:`tscontrol.cli`."""

from __future__ import annotations

import tempfile
from pathlib import Path

from tscontrol.errors import InputError
from tscontrol.params import DrivePars


def add_params_option(parser):
    """The shared ``--params FILE`` option."""
    parser.add_argument(
        "--params", metavar="FILE", default=None, help="TOML file of drive parameters (default: Table 1)"
    )


def add_encoder_option(parser):
    """The shared ``--encoder-lines N`` option (:func:`encoder_config`)."""
    parser.add_argument("--encoder-lines", type=int, default=None, metavar="N",
                        help="encoder counts per mechanical revolution (default 4096): the controller's filter's "
                             "and, in simulate, the simulated encoder's")


def encoder_config(args, base):
    """``base`` (a ``ControllerConfig``) with ``--encoder-lines`` in its filter (``base`` as it
    is without the option); the filter checks the value (``InputError``: exit 2)."""
    import dataclasses

    lines = getattr(args, "encoder_lines", None)
    if lines is None:
        return base
    return dataclasses.replace(base, kalman=dataclasses.replace(base.kalman, encoder_lines=lines))


def load_params(args) -> DrivePars:
    """Drive parameters from ``--params`` or the built-in Table 1 defaults."""
    return DrivePars.from_toml(args.params) if getattr(args, "params", None) else DrivePars()


def figure_formats() -> list[str]:
    """File suffixes matplotlib can write (``png``, ``pdf``, ``svg``, ...)."""
    from matplotlib.backend_bases import FigureCanvasBase

    return sorted(FigureCanvasBase.get_supported_filetypes())


def check_figure_path(path, option: str = "--plot") -> None:
    """Refuse a figure file name before any computation: it needs a supported suffix and an existing folder.

    A name without suffix is refused too (rather than silently written as ``.png``), so
    every figure option behaves the same way.

    Raises
    ------
    InputError
        No suffix, a suffix matplotlib cannot write, or a folder that does not exist.
    """
    suffix = Path(path).suffix.lower().lstrip(".")
    formats = figure_formats()
    if not suffix:
        raise InputError(f"{option} {path}: the file name needs a suffix naming the format, e.g. {path}.png "
                         f"(supported: {', '.join(formats)})")
    if suffix not in formats:
        raise InputError(f"{option} {path}: format {suffix!r} is not supported (supported: {', '.join(formats)})")
    check_output_file(path, option)


def check_output_file(path, option: str) -> None:
    """Refuse an output file whose folder does not exist, before any computation.

    Raises
    ------
    InputError
    """
    parent = Path(path).parent
    if not parent.is_dir():
        raise InputError(f"{option} {path}: the folder {str(parent)!r} does not exist")
    if Path(path).is_dir():
        raise InputError(f"{option} {path}: is a folder, not a file")


def check_output_folder(path, option: str = "--out") -> Path:
    """Create the output folder if missing and check that files can be written into it.

    Returns
    -------
    Path
        The folder.

    Raises
    ------
    InputError
        The folder cannot be created, is a file, or is not writable (checked by writing
        and removing a probe file, which is also right for root and read-only mounts).
    """
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise InputError(f"{option} {path}: exists and is not a folder") from None
    except OSError as exc:
        raise InputError(f"{option}: cannot create the output folder {path}: {exc.strerror}: {exc.filename}") from None
    try:
        with tempfile.NamedTemporaryFile(dir=out, prefix=".tscontrol-probe-"):
            pass
    except OSError as exc:
        raise InputError(f"{option}: the output folder {path} is not writable ({exc.strerror})") from None
    return out


def check_drive_speed(pars: DrivePars, omega: float, torques, option: str = "--omega-l0") -> None:
    """Refuse a speed at which the inverter cannot hold the drive's steady state.

    At electrical speed ``omega`` the dq stator equations of eq. (1) need, in steady state
    with the MTPA currents of torque ``T_e``, ``v_d = r_s i_d - omega L_q i_q`` and
    ``v_q = r_s i_q + omega (L_d i_d + psi_m)``; beyond ``|v| = u_hat`` (eq. (8) with the
    section 5 margin) neither the STPM nor the controller can keep the currents, and the
    back-EMF alone reaches it at ``omega = u_hat / psi_m``.

    Parameters
    ----------
    pars : DrivePars
    omega : float
        Motor speed [rad/s electrical].
    torques : iterable of float
        Torques ``T_e`` [Nm] that must be held at that speed (initial state and target).

    Raises
    ------
    InputError
    """
    import math

    from tscontrol.params import mtpa_currents_for_torque

    if not math.isfinite(omega):
        raise InputError(f"{option} must be finite, got {omega!r}")
    u_hat = pars.abstract.u_hat
    for T_e in torques:
        if not abs(T_e) <= pars.abstract.x0_hat:
            continue  # refused with its own message by the solver's state check
        i_d, i_q = mtpa_currents_for_torque(pars, float(T_e))
        v_d = pars.r_s * i_d - omega * pars.L_q * i_q
        v_q = pars.r_s * i_q + omega * (pars.L_d * i_d + pars.psi_m)
        v = math.hypot(v_d, v_q)
        if v > u_hat:
            raise InputError(
                f"{option} {omega:g} rad/s: holding T_e = {T_e:.4g} Nm at this speed needs {v:.4g} V, beyond the "
                f"inverter's u_hat = {u_hat:.4g} V (back-EMF psi_m*omega = {abs(omega) * pars.psi_m:.4g} V; the "
                f"back-EMF alone reaches u_hat at {u_hat / pars.psi_m:.4g} rad/s)"
            )
