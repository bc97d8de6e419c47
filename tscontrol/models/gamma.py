"""The Gamma curve of section 4.1 (eqs. (34)-(39)), derived from eq. (11).

Gamma is the *contraction* stage run backwards from the steady state eq. (14):
maximum actuation ``u = s u_hat`` until x0 reaches its limit ``-s x0_hat``, then
``u = 0`` (x0 held at the limit).  The branch sign ``s = sgn(x2)``: on the branch
with ``x2 > 0`` the final ramp is ``u = +u_hat`` and the hold sits at ``x0 = -x0_hat``.

Corrections to the printed formulas (each pinned by ``tests/test_gamma.py``):

* eq. (35): the arc angle swept while x0 ramps at ``u_hat/tau0`` is ``omega_c`` times
  the ramp time, so ``theta^{+-} = omega_c tau0 (x0_hat -+ x0_ss)/u_hat``; the printed
  factor ``2 pi`` does not follow from eq. (11).
* eqs. (35)-(38) write ``sigma x3*`` for the steady torque; with load it is
  ``x0_ss = sigma x3* - (sigma-1) d`` (eq. (14)), and the circles of eq. (37) are
  centred at ``x1_ss = -k_d d/omega_c``, not at the origin.
* eq. (38), third case: the condition reads ``x2 < x2^+ or x2 > x2^-``.
* Beyond the tip of the hold arc (``|x2| > r^{+-}``) eq. (38) is undefined; we extend
  Gamma_23 by its tip value (the largest kinetic energy Gamma can absorb), documented
  in ``docs/gamma.md``.
* If a branch angle exceeds ``pi`` (not for Table 1: about 0.2-0.4 rad) it is capped at
  ``pi``, where the final arc's x2 is extremal.

Branch naming follows the paper: ``+`` is the branch whose hold is at ``x0 = +x0_hat``
(``x2 <= 0``), ``-`` the one at ``x0 = -x0_hat`` (``x2 >= 0``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca

from tscontrol.models.abstract import steady_state
from tscontrol.params import AbstractPars, DrivePars


@dataclass(frozen=True, eq=False)
class GammaCurve:
    """Named CasADi Functions of the Gamma curve (build with :func:`gamma_curve`).

    Attributes
    ----------
    Gamma23 : casadi.Function
        ``Gamma23(x2, x3_ref, d) -> x3``: eq. (38), the projection on the x2x3 plane.
    point : casadi.Function
        ``point(x2, x3_ref, d) -> (x, t_go)``: the 4-state point of Gamma with that
        ``x2`` and the minimum time to go from it to ``x_ss`` along Gamma [s].
    info : casadi.Function
        ``info(x3_ref, d) -> (theta_p, theta_m, x_p, x_m, r_p, r_m)``: eqs. (35)-(37),
        corrected as described in the module docstring.
    contraction_circle : casadi.Function
        ``contraction_circle(u_c, d) -> (c1, c2, radius)``: the x1x2 projection of the
        final Gamma arc, eq. (45), for final actuation ``u_c = +-u_hat``.
    """

    ap: AbstractPars
    Gamma23: ca.Function
    point: ca.Function
    info: ca.Function
    contraction_circle: ca.Function


def _branch(ap: AbstractPars, s, x0_ss, delta=0.0):
    """Angle, junction point, hold radius of the branch with sign ``s``: ``(theta_b, x2_b, y1_b,
    r_b, ax2_b, rb2)`` with ``ax2_b = |x2_b|`` and ``rb2 = r_b^2``.

    The contraction ends on ``x0 = x0_ss - s delta`` (``delta = 0``: ``x_ss``) and turns on the
    circle of radius ``rho = r - k1 delta`` centred ``(x1_ss, s r)``; the branch angle is
    ``theta_b = omega_c tau0 (x0_hat + s x0_ss - delta)/u_hat`` (eq. (35), capped to ``[0, pi]``).
    Trig-light: one ``sin`` of the half angle, ``sh = sin(theta_b/2)``; then ``1 - cos theta_b =
    2 sh^2``, so ``|x2_b| = k1 delta + 2 rho sh^2`` and ``r_b^2 = (k1 delta)^2 + 4 r rho sh^2``
    (no cancellation for small angles).  ``y1_b`` (only for the time to go) also needs
    ``cos(theta_b/2)``.
    """
    r = ap.r
    x2_T = ap.k1 * delta
    rho = r - x2_T
    theta_b = ap.omega_c * ap.tau0 * (ap.x0_hat + s * x0_ss - delta) / ap.u_hat
    theta_b = ca.fmin(ca.fmax(theta_b, 0.0), ca.pi)
    sh = ca.sin(0.5 * theta_b)
    ax2_b = x2_T + 2.0 * rho * sh**2
    x2_b = s * ax2_b
    y1_b = -2.0 * s * rho * sh * ca.cos(0.5 * theta_b)
    if _is_zero(delta):
        r_b = 2.0 * r * sh
        rb2 = r_b**2
    else:
        rb2 = x2_T**2 + 4.0 * r * rho * sh**2
        r_b = ca.sqrt(rb2)
    return theta_b, x2_b, y1_b, r_b, ax2_b, rb2


def _is_zero(v) -> bool:
    return isinstance(v, (int, float)) and v == 0


def _hold_arc(ap: AbstractPars, s, ax2, x1_ss, theta_b, x2_b, y1_b, rb2):
    """The hold arc (``u = 0``, ``x0 = -s x0_hat``) at ``|x2| = ax2``, eq. (38) third case,
    extended by its tip value: ``(x0, x1, x3, t_go)`` with the junction ``(y1_b, x2_b)``
    reached after ``theta_b / omega_c`` of the final arc (``rb2``: the hold radius squared)."""
    w = ap.omega_c
    y1_h = -s * ca.sqrt(ca.fmax(rb2 - ax2**2, 0.0))  # ax2 beyond the tip r_b: the tip
    x0_h = -s * ap.x0_hat
    x1_h = x1_ss + y1_h
    x3_h = (x0_h - x1_h / ap.k1) / ap.sigma
    # forward rotation is counter-clockwise at omega_c: angle from (y1_h, x2) to the junction
    q2 = s * ca.fmin(ax2, ca.sqrt(rb2))
    cross = y1_h * x2_b - q2 * y1_b
    dot = y1_h * y1_b + q2 * x2_b
    ang = ca.atan2(cross, dot)
    ang = ca.if_else(ang < 0, ang + 2 * ca.pi, ang)
    return x0_h, x1_h, x3_h, theta_b / w + ang / w


def gamma_branches(ap: AbstractPars, x3_ref, d, delta=0.0, ap_neg=None):
    """``(branch(s=+1), branch(s=-1))`` of :func:`_branch` for both branch signs.

    They depend on the reference and the load only, so a caller that evaluates Gamma at
    several abscissae (the SQTOC: four per period) computes their trigonometry (one ``sin``
    per branch) once and passes the pair to :func:`gamma_expressions` or
    :func:`settle_gamma_expressions` (the same ``delta`` and ``ap_neg``).  ``ap_neg``: the
    parameters of the ``x2 < 0`` branch if they differ from ``ap`` (back-EMF variant).
    """
    x0_ss = steady_state(ap, x3_ref, d)[0]
    return _branch(ap, 1.0, x0_ss, delta), _branch(ap if ap_neg is None else ap_neg, -1.0, x0_ss, delta)


def _gamma_point(ap: AbstractPars, x2, x3_ref, d, delta, branches, ap_neg=None):
    """Gamma's point at abscissa ``x2`` ending on the swing entry of ``delta`` (0: ``x_ss``).

    ``ap_neg``: the parameters of the ``x2 < 0`` branch if they differ (the back-EMF variant:
    another ``u_hat``, so another ``r``); ``branches``: the pair of :func:`gamma_branches`
    (computed here if None).  Trig-light: the final arc's angle ``theta = acos(1 - a)``, ``a =
    (|x2| - k1 delta)/rho``, is the one inverse trigonometric call; ``sin theta =
    sqrt((1 - cos theta)(1 + cos theta))``.  Returns ``(x0, x1, x3, t_go)``.
    """
    w, k1, sigma = ap.omega_c, ap.k1, ap.sigma
    x0_ss, x1_ss, _, _ = steady_state(ap, x3_ref, d)
    pos = x2 >= 0
    s = ca.if_else(pos, 1.0, -1.0)
    if ap_neg is None or ap_neg is ap:
        r, u_hat = ap.r, ap.u_hat
    else:
        r, u_hat = ca.if_else(pos, ap.r, ap_neg.r), ca.if_else(pos, ap.u_hat, ap_neg.u_hat)
    if branches is None:
        branches = gamma_branches(ap, x3_ref, d, delta, ap_neg)
    up, dn = branches
    theta_b, x2_b, y1_b, r_b, ax2_b, rb2 = (ca.if_else(pos, p, q) for p, q in zip(up, dn))
    ax2 = ca.fabs(x2)
    x2_T = k1 * delta
    rho = r - x2_T
    x0_T = x0_ss - s * delta
    x3_T = x3_ref - s * delta / sigma

    # final arc (maximum actuation u = s u_hat), eq. (38) second case with (39)
    a = ca.fmin(ca.fmax((ax2 - x2_T) / rho, 0.0), 2.0) if not _is_zero(delta) else ca.fmin(ax2 / r, 2.0)
    cth = 1.0 - a
    theta = ca.acos(cth)
    sin_t = ca.sqrt((1.0 - cth) * (1.0 + cth))  # from the rounded cos: theta - sin_t stays consistent
    x0_f = x0_T - s * u_hat * theta / (w * ap.tau0)
    x1_f = x1_ss - s * rho * sin_t
    if _is_zero(delta):
        x3_f = x3_ref - s * r / (ap.tau3 * w) * (theta - sin_t)
    else:
        x3_f = x3_T - s / (ap.tau3 * w) * (r * theta - rho * sin_t)
    t_f = theta / w

    # hold arc (u = 0, x0 = -s x0_hat), eq. (38) third case, extended by its tip value
    x0_h, x1_h, x3_h, t_h = _hold_arc(ap, s, ax2, x1_ss, theta_b, x2_b, y1_b, rb2)

    on_final = ax2 <= ax2_b
    x0 = ca.if_else(on_final, x0_f, x0_h)
    x1 = ca.if_else(on_final, x1_f, x1_h)
    x3 = ca.if_else(on_final, x3_f, x3_h)
    t_go = ca.if_else(on_final, t_f, t_h)
    if not _is_zero(delta):
        # the swing (|x2| < k1 delta): x0 = x0_T, rises to x3_ref at x2 = 0
        c = ca.sqrt(ca.fmax(x2_T**2 - x2**2, 0.0))  # x2_T cos of the swing's angle
        on_swing = ax2 < x2_T
        x0 = ca.if_else(on_swing, x0_T, x0)
        x1 = ca.if_else(on_swing, x1_ss - s * c, x1)
        x3 = ca.if_else(on_swing, x3_T + s * c / (k1 * sigma), x3)
        t_go = ca.if_else(on_swing, -ca.asin(c / x2_T) / w, t_go)
    return x0, x1, x3, t_go


def gamma_expressions(ap: AbstractPars, x2, x3_ref, d, branches=None, ap_neg=None):
    """SX expressions of the Gamma point with abscissa ``x2`` (used by the SQTOC too).

    ``branches``: the pair of :func:`gamma_branches` for this ``x3_ref, d``, if the caller
    shares it between several abscissae (same values as without it).  ``ap_neg``: the
    parameters of the ``x2 < 0`` branch if they differ from ``ap`` (back-EMF variant).

    Returns ``(x0, x1, x3, t_go)``.
    """
    return _gamma_point(ap, x2, x3_ref, d, 0.0, branches, ap_neg)


def settle_gamma_expressions(ap: AbstractPars, x2, x3_ref, d, delta, branches=None, ap_neg=None):
    """Gamma ending on the *swing entry* ``x_T`` instead of ``x_ss`` (beyond the paper).

    The settle-aware SQTOC (``SQTOCConfig(settle_share > 0)``, ``docs/sqtoc.md``) steers to
    the state from which a free swing (``u = 0``, ``x0`` held at ``x0_ss - s delta``) rises
    to ``x3_ref`` exactly as ``x2`` reaches 0: on the branch ``s = sgn(x2)``

        ``x_T = (x0_ss - s delta, x1_ss, s k1 delta, x3_ref - s delta/sigma)``.

    The contraction (``u = s u_hat`` backwards from ``x_T`` until ``x0 = -s x0_hat``, then
    ``u = 0``) follows the circle centred ``(x1_ss, s r)`` of radius ``rho = r - k1 delta``;
    for ``|x2| < k1 delta`` the curve is the swing itself.  ``delta = 0`` is
    :func:`gamma_expressions`.  ``branches``: :func:`gamma_branches` with this ``delta``.
    Returns ``(x0, x1, x3, t_go)`` (``t_go``: time to ``x_T``).
    """
    return _gamma_point(ap, x2, x3_ref, d, delta, branches, ap_neg)


@lru_cache(maxsize=32)
def gamma_curve(pars: DrivePars) -> GammaCurve:
    """Build the Gamma curve Functions for ``pars`` (cached per parameter set)."""
    ap = pars.abstract
    x2 = ca.SX.sym("x2")
    x3_ref = ca.SX.sym("x3_ref")
    d = ca.SX.sym("d")
    u_c = ca.SX.sym("u_c")

    x0, x1, x3, t_go = gamma_expressions(ap, x2, x3_ref, d)
    Gamma23 = ca.Function("Gamma23", [x2, x3_ref, d], [x3], ["x2", "x3_ref", "d"], ["x3"])
    point = ca.Function(
        "gamma_point",
        [x2, x3_ref, d],
        [ca.vertcat(x0, x1, x2, x3), t_go],
        ["x2", "x3_ref", "d"],
        ["x", "t_go"],
    )

    w = ap.omega_c
    x0_ss, x1_ss, _, _ = steady_state(ap, x3_ref, d)
    outs = []
    pts = []
    for s in (-1.0, 1.0):  # '+' branch (hold at +x0_hat) has s = -1
        theta_b, x2_b, y1_b, r_b, _, _ = _branch(ap, s, x0_ss)
        x0_b = -s * ap.x0_hat
        x3_b = x3_ref - s * ap.r / (ap.tau3 * w) * (theta_b - ca.sin(theta_b))  # eq. (36)
        pts.append(ca.vertcat(x0_b, x1_ss + y1_b, x2_b, x3_b))
        outs.append((theta_b, r_b))
    info = ca.Function(
        "gamma_info",
        [x3_ref, d],
        [outs[0][0], outs[1][0], pts[0], pts[1], outs[0][1], outs[1][1]],
        ["x3_ref", "d"],
        ["theta_p", "theta_m", "x_p", "x_m", "r_p", "r_m"],
    )
    contraction_circle = ca.Function(
        "contraction_circle",
        [u_c, d],
        [x1_ss, ap.k_u / w * u_c, ca.DM(ap.r)],
        ["u_c", "d"],
        ["c1", "c2", "radius"],
    )
    return GammaCurve(
        ap=ap, Gamma23=Gamma23, point=point, info=info, contraction_circle=contraction_circle
    )
