"""The target band around the steady state, defined once for the whole toolbox.

The band is a box around ``x_ss`` (eq. (14)) whose half-width in each abstract state is
1 % of that state's natural range:

=====  =================================================  ================================
state  natural range                                      half-width (Table 1)
=====  =================================================  ================================
x0     ``[-x0_hat, x0_hat]`` (torque limit)               0.01 * 2 x0_hat  = 0.310 Nm
x1     ``[-r, r]`` (max-actuation circle, eq. (34))       0.01 * 2 r       = 4.48 rad/s
x2     ``[-r, r]``                                        0.01 * 2 r       = 4.48 rad/s
x3     ``[-x0_hat/sigma, x0_hat/sigma]`` (reachable T_s)  0.01 * 2 x0_hat/sigma = 0.226 Nm
=====  =================================================  ================================

The STPM's target set (eq. (22)) for "reaching the band" is this box, and a closed loop's
*time to band* is the first time after which the state stays inside it.
"""

from __future__ import annotations

import math

import numpy as np

from tscontrol.errors import InputError
from tscontrol.params import DrivePars

BAND_FRACTION = 0.01


def check_band_fraction(fraction) -> float:
    """``fraction`` as a float; :class:`~tscontrol.errors.InputError` unless finite and > 0."""
    try:
        f = float(fraction)
    except (TypeError, ValueError):
        raise InputError(f"band fraction must be a number, got {fraction!r}") from None
    if not (math.isfinite(f) and f > 0.0):
        raise InputError(f"band fraction must be finite and > 0, got {fraction!r}")
    return f


def band_halfwidth(pars: DrivePars, fraction: float = BAND_FRACTION) -> np.ndarray:
    """Half-widths (4,) of the target box around ``x_ss``: ``fraction`` of each natural range.

    Raises :class:`~tscontrol.errors.InputError` for a fraction that is not finite and > 0.
    """
    fraction = check_band_fraction(fraction)
    a = pars.abstract
    ranges = np.array([2 * a.x0_hat, 2 * a.r, 2 * a.r, 2 * a.x0_hat / a.sigma])
    return fraction * ranges


def in_band(x, x_ss, halfwidth) -> np.ndarray:
    """Boolean array: which rows of ``x`` (N, 4) lie in the box."""
    x = np.atleast_2d(np.asarray(x, float))
    return np.all(np.abs(x - np.asarray(x_ss, float)) <= np.asarray(halfwidth), axis=1)


def time_to_band(t, x, x_ss, halfwidth) -> float:
    """First time after which the trajectory stays in the band (``inf`` if it ends outside).

    Parameters
    ----------
    t : array (N,)
    x : array (N, 4)
    """
    inside = in_band(x, x_ss, halfwidth)
    if not inside[-1]:
        return float("inf")
    outside = np.flatnonzero(~inside)
    if outside.size == 0:
        return float(t[0])
    return float(np.asarray(t)[outside[-1] + 1])
