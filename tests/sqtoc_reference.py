"""The SQTOC as it was before the trig-light geometry (frozen copy for the equivalence test).

``reference_function(pars, config)`` builds the same ``"sqtoc"`` Function (inputs, outputs) from
the expressions of ``tscontrol/control/sqtoc.py`` and ``tscontrol/models/gamma.py`` before the
trig-light rewrite (atan2/asin landing angles, a rotation by ``omega_c t_r`` per plan, the Gamma
branch trigonometry per branch, ``sin(acos c)``).  ``tests/test_sqtoc_trig.py`` checks that the
current SQTOC equals it to rounding.  Only the geometry is frozen here: the input sanitising,
the LQR law, the presets and the settle margin are imported from the package (unchanged by that
rewrite).  Do not edit to follow later changes of the law: a deliberate change of the SQTOC's
behaviour replaces this reference, with the reason, in the same commit.
"""

from __future__ import annotations

import math
from functools import lru_cache
from types import SimpleNamespace

import casadi as ca

from tscontrol.control.lqr import lqr_design
from tscontrol.control.sqtoc import (
    MODES, PREDICTION_OUTPUTS, TOP_SHARE, SQTOCConfig, _clip, _sanitise, lqr_law, sanitised_inputs,
    settle_margin,
)
from tscontrol.models.abstract import closed_form_response, steady_state
from tscontrol.params import AbstractPars, DrivePars
from tscontrol.targets import band_halfwidth

_BIG = 1e6
#: see :func:`reference_function` (set only while it builds)
_EXACT_TIP = False


def _branch(ap: AbstractPars, s, x0_ss):
    """Angle, junction point and hold radius of the branch with sign ``s``."""
    theta_b = ap.omega_c * ap.tau0 * (ap.x0_hat + s * x0_ss) / ap.u_hat
    theta_b = ca.fmin(ca.fmax(theta_b, 0.0), ca.pi)
    x2_b = s * ap.r * (1.0 - ca.cos(theta_b))
    y1_b = -s * ap.r * ca.sin(theta_b)
    r_b = 2.0 * ap.r * ca.sin(theta_b / 2.0)  # = sqrt(y1_b^2 + x2_b^2)
    return theta_b, x2_b, y1_b, r_b


def _hold_arc(ap: AbstractPars, s, ax2, x1_ss, theta_b, x2_b, y1_b, r_b):
    """The hold arc (``u = 0``, ``x0 = -s x0_hat``) at ``|x2| = ax2``, eq. (38) third case,
    extended by its tip value: ``(x0, x1, x3, t_go)`` with the junction ``(y1_b, x2_b)``
    reached after ``theta_b / omega_c`` of the final arc."""
    w = ap.omega_c
    ax2c = ca.fmin(ax2, r_b)
    y1_h = -s * ca.sqrt(ca.fmax(r_b**2 - ax2c**2, 0.0))
    if _EXACT_TIP:
        y1_h = ca.if_else(ax2 >= r_b, 0.0, y1_h)
    x0_h = -s * ap.x0_hat
    x1_h = x1_ss + y1_h
    x3_h = (x0_h - x1_h / ap.k1) / ap.sigma
    # forward rotation is counter-clockwise at omega_c: angle from (y1_h, x2) to the junction
    q2 = s * ax2c
    cross = y1_h * x2_b - q2 * y1_b
    dot = y1_h * y1_b + q2 * x2_b
    ang = ca.atan2(cross, dot)
    ang = ca.if_else(ang < 0, ang + 2 * ca.pi, ang)
    return x0_h, x1_h, x3_h, theta_b / w + ang / w


def gamma_branches(ap: AbstractPars, x3_ref, d):
    """``(branch(s=+1), branch(s=-1))``: angle, junction point and hold radius of both branches.

    They depend on the reference and the load only, so a caller that evaluates Gamma at
    several abscissae (the SQTOC: four per period) computes their trigonometry once and
    passes the pair to :func:`gamma_expressions`.  The values are those of the branch sign
    used inline (a factor ``+-1`` is exact).
    """
    x0_ss = steady_state(ap, x3_ref, d)[0]
    return _branch(ap, 1.0, x0_ss), _branch(ap, -1.0, x0_ss)


def gamma_expressions(ap: AbstractPars, x2, x3_ref, d, branches=None):
    """SX expressions of the Gamma point with abscissa ``x2`` (used by the SQTOC too).

    ``branches``: the pair of :func:`gamma_branches` for this ``x3_ref, d``, if the caller
    shares it between several abscissae (same values as without it).

    Returns ``(x0, x1, x3, t_go)``.
    """
    w, k1, sigma = ap.omega_c, ap.k1, ap.sigma
    x0_ss, x1_ss, _, _ = steady_state(ap, x3_ref, d)
    s = ca.if_else(x2 >= 0, 1.0, -1.0)
    if branches is None:
        theta_b, x2_b, y1_b, r_b = _branch(ap, s, x0_ss)
    else:
        up, dn = branches
        theta_b, x2_b, y1_b, r_b = (ca.if_else(x2 >= 0, a, b) for a, b in zip(up, dn))
    ax2 = ca.fabs(x2)

    # Final arc (maximum actuation u = s u_hat), eq. (38) second case with (39).
    theta = ca.acos(ca.fmin(ca.fmax(1.0 - ax2 / ap.r, -1.0), 1.0))
    x0_f = x0_ss - s * ap.u_hat * theta / (w * ap.tau0)
    x1_f = x1_ss - s * ap.r * ca.sin(theta)
    x3_f = x3_ref - s * ap.r / (ap.tau3 * w) * (theta - ca.sin(theta))
    t_f = theta / w

    # Hold arc (u = 0, x0 = -s x0_hat), eq. (38) third case, extended by its tip value.
    x0_h, x1_h, x3_h, t_h = _hold_arc(ap, s, ax2, x1_ss, theta_b, x2_b, y1_b, r_b)

    on_final = ax2 <= ca.fabs(x2_b)
    x0 = ca.if_else(on_final, x0_f, x0_h)
    x1 = ca.if_else(on_final, x1_f, x1_h)
    x3 = ca.if_else(on_final, x3_f, x3_h)
    t_go = ca.if_else(on_final, t_f, t_h)
    return x0, x1, x3, t_go


def settle_gamma_expressions(ap: AbstractPars, x2, x3_ref, d, delta):
    """Gamma ending on the *swing entry* ``x_T`` instead of ``x_ss`` (beyond the paper).

    The settle-aware SQTOC (``SQTOCConfig(settle_share > 0)``, ``docs/sqtoc.md``) steers to
    the state from which a free swing (``u = 0``, ``x0`` held at ``x0_ss - s delta``) rises
    to ``x3_ref`` exactly as ``x2`` reaches 0: on the branch ``s = sgn(x2)``

        ``x_T = (x0_ss - s delta, x1_ss, s k1 delta, x3_ref - s delta/sigma)``.

    The contraction (``u = s u_hat`` backwards from ``x_T`` until ``x0 = -s x0_hat``, then
    ``u = 0``) follows the circle centred ``(x1_ss, s r)`` of radius ``rho = r - k1 delta``;
    for ``|x2| < k1 delta`` the curve is the swing itself.  ``delta = 0`` is
    :func:`gamma_expressions`.  Returns ``(x0, x1, x3, t_go)`` (``t_go``: time to ``x_T``).
    """
    w, k1, sigma = ap.omega_c, ap.k1, ap.sigma
    x0_ss, x1_ss, _, _ = steady_state(ap, x3_ref, d)
    s = ca.if_else(x2 >= 0, 1.0, -1.0)
    ax2 = ca.fabs(x2)
    r = ap.r
    x2_T = k1 * delta
    rho = r - x2_T
    x0_T = x0_ss - s * delta
    x3_T = x3_ref - s * delta / sigma
    # junction with the hold at x0 = -s x0_hat
    theta_b = ap.omega_c * ap.tau0 * (ap.x0_hat + s * x0_T) / ap.u_hat
    theta_b = ca.fmin(ca.fmax(theta_b, 0.0), ca.pi)
    x2_b = s * (r - rho * ca.cos(theta_b))
    y1_b = -s * rho * ca.sin(theta_b)
    r_b = ca.sqrt(y1_b**2 + x2_b**2)
    # final arc
    cth = ca.fmin(ca.fmax((r - ax2) / rho, -1.0), 1.0)
    theta = ca.acos(cth)
    x0_f = x0_T - s * ap.u_hat * theta / (w * ap.tau0)
    x1_f = x1_ss - s * rho * ca.sin(theta)
    x3_f = x3_T - s / (ap.tau3 * w) * (r * theta - rho * ca.sin(theta))
    t_f = theta / w
    # the swing (|x2| < k1 delta): x0 = x0_T, rises to x3_ref at x2 = 0
    q = ca.fmin(ax2 / ca.fmax(x2_T, 1e-12 * r), 1.0)
    x3_w = x3_T + s * delta / sigma * ca.sqrt(ca.fmax(1.0 - q**2, 0.0))
    x1_w = x1_ss - s * x2_T * ca.sqrt(ca.fmax(1.0 - q**2, 0.0))
    t_w = -ca.asin(ca.sqrt(ca.fmax(1.0 - q**2, 0.0))) / w
    # hold arc, extended by its tip value
    x0_h, x1_h, x3_h, t_h = _hold_arc(ap, s, ax2, x1_ss, theta_b, x2_b, y1_b, r_b)
    on_swing = ax2 < x2_T
    on_final = ax2 <= ca.fabs(x2_b)
    x0 = ca.if_else(on_swing, x0_T, ca.if_else(on_final, x0_f, x0_h))
    x1 = ca.if_else(on_swing, x1_w, ca.if_else(on_final, x1_f, x1_h))
    x3 = ca.if_else(on_swing, x3_w, ca.if_else(on_final, x3_f, x3_h))
    t_go = ca.if_else(on_swing, t_w, ca.if_else(on_final, t_f, t_h))
    return x0, x1, x3, t_go


class _Geometry:
    """SX building blocks of the closed-form predictions (eqs. (17)-(20), (43)-(46))."""

    def __init__(self, ap, d, x3_ref, u_up=None, u_dn=None, delta=None):
        self.ap = ap
        self.delta = delta
        self.d = d
        self.x3_ref = x3_ref
        self.x1_ss = steady_state(ap, x3_ref, d)[1]
        self._branches = {}
        # back-EMF variant: Gamma's x2 >= 0 branch ends with u = +u_up, the other with -u_dn
        self.asym = u_up is not None
        if self.asym:
            def with_u(u):
                ns = SimpleNamespace(**ap.to_dict())
                ns.u_hat = u
                ns.r = ap.k_u * u / ap.omega_c
                return ns

            self.ap_up, self.ap_dn = with_u(u_up), with_u(u_dn)

    def S(self, t, x, u):
        """Closed-form response eq. (18) for constant ``u`` over ``t`` (keeps the invariant)."""
        return ca.vertcat(*closed_form_response(self.ap, t, x, self.d, u))

    def _gamma(self, ap, x2):
        if self.delta is None:
            # the branch trigonometry depends on (x3_ref, d) only: once per parameter set
            key = id(ap)
            if key not in self._branches:
                self._branches[key] = gamma_branches(ap, self.x3_ref, self.d)
            return gamma_expressions(ap, x2, self.x3_ref, self.d, self._branches[key])[2]
        return settle_gamma_expressions(ap, x2, self.x3_ref, self.d, self.delta)[2]

    def gamma23(self, x2):
        if self.asym:
            g_up = self._gamma(self.ap_up, x2)
            g_dn = self._gamma(self.ap_dn, x2)
            return ca.if_else(x2 >= 0, g_up, g_dn)
        return self._gamma(self.ap, x2)

    def landing_angle(self, x_e, s, rho_r=None, rho_c=None):
        """Rollback angle from ``x_e`` (u = -s u_hat) to the final-arc circle, eqs. (43)-(45).

        The rollback circle is centred ``c_r = (x1_ss, -s r)``, the contraction circle
        ``c_f = (x1_ss, s r)`` (radius r).  With ``v = x_e - c_r`` and ``beta = atan2(v)``
        the intersections satisfy ``s sin(phi + beta) = (|v|^2 + 3 r^2)/(4 r |v|)``.  The
        first non-negative angle whose landing point lies on Gamma's half of the circle
        (``s (x1 - x1_ss) <= 0``) is returned, or ``_BIG`` if the circles do not meet.
        With different radii (back-EMF variant: rollback circle centred ``(x1_ss, -s rho_r)``,
        contraction circle ``(x1_ss, s rho_c)`` of radius ``rho_c``) the right-hand side is
        ``(|v|^2 + (rho_r + rho_c)^2 - rho_c^2) / (2 (rho_r + rho_c) |v|)``.
        """
        r = self.ap.r
        v1 = x_e[1] - self.x1_ss
        if self.delta is not None:
            # settle-aware: the contraction circle centred (x1_ss, s rho_c) has radius
            # rho_c - k1 delta (it ends on the swing entry x_T); where it cannot be reached
            # (the last samples before x_T), the circle through x_ss decides, as without
            rho_r = r if rho_r is None else rho_r
            rho_c = r if rho_c is None else rho_c
            rho_f = rho_c - self.ap.k1 * self.delta
            v2 = x_e[2] + s * rho_r
            nv = ca.sqrt(v1**2 + v2**2)
            sr = rho_r + rho_c
            K = (nv**2 + sr**2 - rho_f**2) / (2 * sr * ca.fmax(nv, 1e-12 * r))
            K0 = (nv**2 + sr**2 - rho_c**2) / (2 * sr * ca.fmax(nv, 1e-12 * r))
            best = self._first_landing(v1, v2, nv, K, s)
            return ca.if_else(best < _BIG, best, self._first_landing(v1, v2, nv, K0, s))
        elif rho_r is None:
            v2 = x_e[2] + s * r
            nv = ca.sqrt(v1**2 + v2**2)
            K = (nv**2 + 3 * r**2) / (4 * r * ca.fmax(nv, 1e-12 * r))
        else:
            v2 = x_e[2] + s * rho_r
            nv = ca.sqrt(v1**2 + v2**2)
            sr = rho_r + rho_c
            K = (nv**2 + sr**2 - rho_c**2) / (2 * sr * ca.fmax(nv, 1e-12 * r))
        return self._first_landing(v1, v2, nv, K, s)

    def _first_landing(self, v1, v2, nv, K, s):
        """First non-negative rollback angle landing on Gamma's half (``_BIG``: none).

        The two solutions of ``s sin(psi) = K`` are ``psi = s asin K`` and ``pi - s asin K``,
        ``phi = psi - beta`` wrapped to ``[0, 2 pi)``.  The landing point ``c_r + R(phi) v``
        has the first coordinate ``x1_ss + |v| cos(phi + beta) = x1_ss + |v| cos(psi)``, and
        ``cos(psi) = +-sqrt(1 - K^2)``: the half-circle test needs no trigonometry.  The wrap
        uses ``floor((phi + tol)/(2 pi))``, which is -1, 0 or 1 here (``|psi - beta| < 5 pi/2``).
        """
        r = self.ap.r
        meet = K <= 1.0 + 1e-12
        Kc = ca.fmin(K, 1.0)
        asK = ca.asin(Kc)
        c = ca.sqrt(ca.fmax(1.0 - Kc * Kc, 0.0))  # cos(asin K)
        beta = ca.atan2(v2, v1)
        two_pi = 2 * math.pi
        tol = 1e-9
        best = _BIG
        for psi, cos_psi in ((s * asK, c), (math.pi - s * asK, -c)):
            phi = psi - beta
            q = (phi + tol) / two_pi
            phi = phi - two_pi * ca.if_else(q < 0, -1.0, ca.if_else(q >= 1, 1.0, 0.0))  # floor(q)
            phi = ca.fmax(phi, 0.0)
            # landing point relative to the rollback centre: first coordinate |v| cos(psi)
            y1 = nv * cos_psi
            ok = ca.logic_and(meet, s * y1 <= 1e-9 * r)
            best = ca.if_else(ok, ca.fmin(best, phi), best)
        return best

    def rollback(self, x_e, s, u_hat_dir):
        """``x_r`` and ``t_r``: rollback with ``u = -s u_hat`` cut at the torque limit, eq. (46)."""
        ap = self.ap
        u_r = -s * u_hat_dir
        if self.asym:
            rho_r = ap.k_u * u_hat_dir / ap.omega_c
            u_c = ca.if_else(s > 0, self.ap_up.u_hat, self.ap_dn.u_hat)
            phi_land = self.landing_angle(x_e, s, rho_r, ap.k_u * u_c / ap.omega_c)
        else:
            phi_land = self.landing_angle(x_e, s)
        # eq. (46): time until x0 reaches -s x0_hat at rate |u_r|/tau0
        t_c = ap.tau0 * ca.fmax(s * x_e[0] + ap.x0_hat, 0.0) / ca.fmax(ca.fabs(u_r), 1e-9)
        t_r = ca.fmin(phi_land / ap.omega_c, t_c)
        t_r = ca.fmin(t_r, 2 * math.pi / ap.omega_c)
        return self.S(t_r, x_e, u_r), t_r


def _corner_capture(ap, config, hw3, x, x0_ss, x3_ref, d, capture_share):
    """Band-corner swing capture (beyond the paper, ``docs/sqtoc.md``): ``(applies, T_sw)``.

    With ``x0`` held at ``x0_ss + sigma (x3_c - x3_ref)`` (``u = 0``) the point
    ``(x3, q = x2/(k1 sigma))`` turns at ``omega_c`` about ``(x3_c, 0)`` (eq. (11)).  ``m`` is
    the direction of motion (``sgn x2``; at rest the direction of ``x3_ref``),
    ``A = (Delta^2 + q^2)/(2 |Delta|)`` with ``Delta = x3_ref - x3`` the radius of the swing
    that peaks exactly at ``x3_ref``, ``W = capture_share hw3`` (the share after :func:`settle_margin`):

    * approaching (``m Delta > 0``) with ``A <= W``: ``x3_c = x3_ref - m A`` (peaks at
      ``x3_ref`` with ``x2 = 0``: ``x_ss``);
    * otherwise ``x3_c = x3_ref - m W`` (the brake at the edge of the ``x0`` band): the swing
      of radius ``R`` peaks at ``x3_c + m R``, beyond ``x3_ref``, and comes back with
      ``A = |Delta|/2 <= W`` (the first case).

    The torque gets there by a ramp at full actuation (the dead-beat inner loop), so the swing
    is evaluated where the ramp ends: the state after ``t_ramp = tau0 |T_sw - x0|/u_hat``
    (eq. (18), exact), twice (the centre from the ramp's end, the ramp to that centre).  It
    applies where that swing's peak lies within ``W`` of ``x3_ref``, the ramp's end is in the
    ``x3`` band or its swing reaches it within ``capture_periods`` periods, the ramp takes at
    most ``capture_slew_periods`` periods and ``|T_sw| <= x0_hat``.  The centre is a continuous
    function of the state while ``m`` is constant, and along the swing its peak stays put, so
    the region is invariant (``tests/test_sqtoc_settle.py``).
    """
    h = ap.h
    W = capture_share * hw3
    tiny = 1e-9 * hw3

    def centre(xs):
        dlt = x3_ref - xs[3]
        q = xs[2] / (ap.k1 * ap.sigma)
        s_m = ca.if_else(dlt >= 0, 1.0, -1.0)
        m = ca.if_else(q > tiny, 1.0, ca.if_else(q < -tiny, -1.0, s_m))
        approach = m * dlt > 0
        A = (dlt**2 + q**2) / (2.0 * ca.fmax(ca.fabs(dlt), tiny))
        off = m * ca.if_else(ca.logic_and(approach, A <= W), A, W)  # x3_ref - x3_c
        return off, dlt, q, m, approach

    def ramp_end(off):
        dT = x0_ss - ap.sigma * off - x[0]
        t_ramp = ap.tau0 * ca.fabs(dT) / ap.u_hat
        u_r = ca.if_else(dT >= 0, ap.u_hat, -ap.u_hat)
        return ca.vertcat(*closed_form_response(ap, t_ramp, x, d, u_r)), t_ramp

    xs = x
    for _ in range(2):
        xs, t_ramp = ramp_end(centre(xs)[0])
    off, dlt, q, m, approach = centre(xs)
    x3_c = x3_ref - off
    R = ca.sqrt((xs[3] - x3_c) ** 2 + q**2)
    peak = x3_c + m * R - x3_ref  # beyond x3_ref (m peak >= 0)
    # enters the x3 band within capture_periods: sin(psi) = m (x3 - x3_c)/R now, at the band
    # edge sin(psi_b) = m (x3_ref - m hw3 - x3_c)/R; rising, sin(psi + omega_c n h) >= sin(psi_b)
    a_now = ca.fmin(ca.fmax(m * (xs[3] - x3_c) / ca.fmax(R, tiny), -1.0), 1.0)
    a_edge = m * (x3_ref - m * hw3 - x3_c) / ca.fmax(R, tiny)
    wt = ap.omega_c * config.capture_periods * h
    ahead = a_now * math.cos(wt) + ca.sqrt(ca.fmax(1.0 - a_now**2, 0.0)) * math.sin(wt)
    ahead = ca.if_else(ca.asin(a_now) + wt >= math.pi / 2, 1.0, ahead)
    enters = ca.logic_or(ca.fabs(dlt) <= hw3, ca.logic_and(approach, ahead >= a_edge))
    T_sw = x0_ss - ap.sigma * off
    ok = ca.logic_and(enters, m * peak <= W)
    ok = ca.logic_and(ok, t_ramp <= config.capture_slew_periods * h)
    ok = ca.logic_and(ok, ca.fabs(T_sw) <= ap.x0_hat)
    # at the top of the last swing (within TOP_SHARE of the band in x3 and q) the LQR finishes
    ok = ca.logic_and(ok, ca.logic_or(ca.fabs(dlt) > TOP_SHARE * hw3, ca.fabs(q) > TOP_SHARE * hw3))
    return ok, T_sw


def sqtoc_expressions(pars: DrivePars, config: SQTOCConfig, x, d, x3_ref, lqr_prev, omega_m):
    """SX expressions of the SQTOC; returns a dict (see :func:`sqtoc_function`)."""
    ap = pars.abstract
    h = ap.h
    # references beyond the holdable range are clipped to it (eq. (14))
    x, d, x3_ref, x3_lo, x3_hi = sanitised_inputs(ap, x, d, x3_ref)
    lqr_prev = ca.if_else(lqr_prev > 0.5, 1.0, 0.0)
    omega_m = _sanitise(omega_m, 1e5)

    x0_ss = steady_state(ap, x3_ref, d)[0]
    level, c_safe, T_lqr = lqr_law(pars, config.lqr, x, x3_ref, x0_ss)
    lq = lqr_design(pars, config.lqr)
    c_in = config.lqr.enter_fraction * c_safe
    c_out = config.lqr.leave_fraction * c_safe
    delta = None
    if config.settle_share > 0:
        # settle-aware: Gamma ends on the in-band swing entry x_T(delta) (docs/sqtoc.md)
        hw3 = float(band_halfwidth(pars)[3])
        settle_share, capture_share = settle_margin(pars, config)
        delta = settle_share * hw3 * ap.sigma
    # aim point of the time-optimal part: the reference itself, or (band_aim > 0) the
    # nearest point of the ball |x3 - x3_ref| <= band_aim
    if config.band_aim > 0 and delta is None:
        x3_aim = x3_ref - _clip(x3_ref - x[3], -config.band_aim, config.band_aim)
        x3_aim = _clip(x3_aim, x3_lo, x3_hi)
    else:
        x3_aim = x3_ref
    # available actuation (symmetric by default; back-EMF variant: the q-voltage left)
    if config.back_emf:
        v_emf = omega_m * pars.psi_m
        u_up = ca.fmax(ap.u_hat - v_emf, 0.05 * ap.u_hat)
        u_dn = ca.fmax(ap.u_hat + v_emf, 0.05 * ap.u_hat)
        geo = _Geometry(ap, d, x3_aim, u_up, u_dn, delta)
    else:
        u_up = ap.u_hat
        u_dn = ap.u_hat
        geo = _Geometry(ap, d, x3_aim, delta=delta)

    # 1. expansion sign, eq. (33) (sign corrected: below Gamma -> expand upwards)
    g_now = geo.gamma23(x[2])
    s = ca.if_else(g_now - x[3] > 0, 1.0, ca.if_else(g_now - x[3] < 0, -1.0, ca.if_else(x3_aim >= x[3], 1.0, -1.0)))
    u_e = ca.if_else(s > 0, u_up, -u_dn)
    u_r_mag = ca.if_else(s > 0, u_dn, u_up)  # magnitude of the rollback actuation -u_e

    # 2. expansion predictions, cut at the torque limit
    a_lo = ca.fmax(ap.tau0 * (-ap.x0_hat - x[0]) / h, -u_dn)
    a_hi = ca.fmin(ap.tau0 * (ap.x0_hat - x[0]) / h, u_up)
    a_lo = ca.fmin(a_lo, a_hi)

    def plan(alpha):
        a_eff = _clip(alpha, a_lo, a_hi)
        x_e = geo.S(h, x, a_eff)
        x_r, t_r = geo.rollback(x_e, s, u_r_mag)
        m = s * (x_r[3] - geo.gamma23(x_r[2]))
        return a_eff, x_e, x_r, t_r, m

    ae, x_e, x_r, t_r, m_e = plan(u_e)
    a0, x_e0, x_r0, _, m_0 = plan(0.0 * u_e)
    am_, x_em, x_rm, _, m_m = plan(-s * u_r_mag)

    # 4. decision and blending
    def lerp(a1, m1, a2, m2):
        """Actuation between a1 (m1 > 0, crossed) and a2 (m2 <= 0) where the miss is 0."""
        lam = m1 / ca.fmax(m1 - m2, 1e-300)
        lam = _clip(lam, 0.0, 1.0)
        return a1 + (a2 - a1) * lam

    if config.blending:
        alpha = ca.if_else(
            m_e <= 0,
            ae,
            ca.if_else(m_0 <= 0, lerp(ae, m_e, a0, m_0), ca.if_else(m_m <= 0, lerp(a0, m_0, am_, m_m), am_)),
        )
        mode_sq = ca.if_else(
            m_e <= 0,
            ca.if_else(ae * s < ca.fabs(u_e) - 1e-9 * ap.u_hat, MODES["saturation"], MODES["expansion"]),
            ca.if_else(m_m <= 0, MODES["blended"], MODES["rollback"]),
        )
    else:
        alpha = ca.if_else(m_e <= 0, ae, am_)
        mode_sq = ca.if_else(
            m_e <= 0,
            ca.if_else(ae * s < ca.fabs(u_e) - 1e-9 * ap.u_hat, MODES["saturation"], MODES["expansion"]),
            MODES["rollback"],
        )
    T_sq = x[0] + alpha * h / ap.tau0

    # 5. reversal: x2 drives x3 away from its reference (u_e = u_r)
    if config.reversal:
        # only where the predictions decide to expand anyway: there the rule is the
        # paper's reference sgn(u_e) x0_hat (same slew for the dead-beat inner loop)
        away = ca.logic_and(ca.logic_and(s * x[2] < 0, s * (x3_aim - x[3]) > 0), m_e <= 0)
        T_sq = ca.if_else(away, s * ap.x0_hat, T_sq)
        mode_sq = ca.if_else(away, MODES["reversal"], mode_sq)
        alpha = ca.if_else(away, ae, alpha)

    # 6. settle-aware swing capture (beyond the paper, docs/sqtoc.md): inside the band and
    # moving towards x3_ref, hold the torque whose free swing (u = 0) peaks exactly at
    # x3_ref as x2 reaches 0; the swing stays in the band by construction
    if delta is not None and not config.corner_capture:
        dlt = x3_ref - x[3]
        s_m = ca.if_else(dlt >= 0, 1.0, -1.0)
        q = x[2] / (ap.k1 * ap.sigma)
        A = (dlt**2 + q**2) / (2.0 * ca.fmax(ca.fabs(dlt), 1e-9 * hw3))
        T_sw = x0_ss - ap.sigma * s_m * A
        # the swing enters the band within capture_periods periods: with sin(psi) = 1 - |dlt|/A now
        # and 1 - hw3/A at the band edge, sin(psi + omega_c n h) >= 1 - hw3/A
        a_now = ca.fmin(ca.fmax(1.0 - ca.fabs(dlt) / A, -1.0), 1.0)
        wt = ap.omega_c * config.capture_periods * h
        ahead = a_now * math.cos(wt) + ca.sqrt(ca.fmax(1.0 - a_now**2, 0.0)) * math.sin(wt)
        ahead = ca.if_else(ca.asin(a_now) + wt >= math.pi / 2, 1.0, ahead)
        enters = ca.logic_or(ca.fabs(dlt) <= hw3, ahead >= 1.0 - hw3 / A)
        rest = config.capture_rest * ap.k1 * ap.sigma * hw3  # |x2| of "at rest" [rad/s]
        swing = ca.logic_and(s_m * x[2] >= -rest, enters)
        swing = ca.logic_and(swing, A <= capture_share * hw3)
        swing = ca.logic_and(swing, ca.fabs(T_sw - x[0]) <= config.capture_slew_periods * lq.slew_bound)
        swing = ca.logic_and(swing, ca.fabs(dlt) > 1e-3 * hw3)
        T_sq = ca.if_else(swing, T_sw, T_sq)
        mode_sq = ca.if_else(swing, MODES["capture"], mode_sq)
    elif delta is not None:
        # band-corner capture: the swing's centre x3_c = x3_ref - m min(A, W) (x0 = x0_ss +
        # sigma (x3_c - x3_ref), inside the x0 band); m is the direction of motion.  Approaching
        # x3_ref with A <= W it is the swing that peaks exactly at x3_ref (then x_ss); otherwise
        # the brake at the band edge W, whose swing peaks beyond x3_ref and comes back with A <= W
        swing, T_sw = _corner_capture(ap, config, hw3, x, x0_ss, x3_ref, d, capture_share)
        T_sq = ca.if_else(swing, T_sw, T_sq)
        mode_sq = ca.if_else(swing, MODES["capture"], mode_sq)

    # 7. LQR takeover with hysteresis (level, T_lqr: lqr_law above)
    enter = level <= c_in
    if delta is not None and not config.lqr_in_capture:
        enter = ca.logic_and(enter, ca.logic_not(swing))
    if config.use_lqr:
        active = ca.if_else(lqr_prev > 0.5, level <= c_out, enter)
    else:
        active = ca.SX(0.0)

    T_ref = ca.if_else(active, T_lqr, T_sq)
    T_ref = _clip(T_ref, -ap.x0_hat, ap.x0_hat)
    mode = ca.if_else(active, MODES["lqr"], mode_sq)
    return {
        "T_e_ref": T_ref,
        "mode": mode,
        "lqr_active": ca.if_else(active, 1.0, 0.0),
        "u_e": u_e,
        "alpha": alpha,
        "x_e": x_e,
        "x_r": x_r,
        "x_e0": x_e0,
        "x_r0": x_r0,
        "x_em": x_em,
        "x_rm": x_rm,
        "miss": ca.vertcat(m_e, m_0, m_m),
        "gamma_x3": g_now,
        "t_r": t_r,
        "lqr_level": level,
        "lqr_c_in": c_in,
        "lqr_c_out": c_out,
    }


@lru_cache(maxsize=32)
def reference_function(pars: DrivePars, config: SQTOCConfig | None = None, exact_tip: bool = False) -> ca.Function:
    """The pre-rewrite SQTOC as a Function with the inputs and outputs of ``sqtoc_function``.

    ``exact_tip``: the one deliberate difference of the rewrite.  Beyond the tip of the hold arc
    (``|x2| >= r_b``) the settle-aware Gamma's ``x1`` offset is ``sqrt(max(r_b^2 - min(|x2|,
    r_b)^2, 0))`` with ``r_b = sqrt(...)``: ``r_b^2`` and ``min(|x2|, r_b)^2`` differ by a rounding
    error of ``r_b^2`` (about 1e-12 rad^2/s^2), whose square root (about 1e-6 rad/s) was the old
    tip value instead of 0.  With ``exact_tip`` it is 0 there, as in the rewrite.
    """
    global _EXACT_TIP
    config = config or SQTOCConfig()
    _EXACT_TIP = exact_tip
    try:
        return _build(pars, config)
    finally:
        _EXACT_TIP = False


def _build(pars, config):
    x = ca.SX.sym("x", 4)
    d = ca.SX.sym("d")
    x3_ref = ca.SX.sym("x3_ref")
    lqr_prev = ca.SX.sym("lqr_prev")
    omega_m = ca.SX.sym("omega_m")
    ex = sqtoc_expressions(pars, config, x, d, x3_ref, lqr_prev, omega_m)
    names = ["T_e_ref", "mode", "lqr_active", *PREDICTION_OUTPUTS]
    return ca.Function(
        "sqtoc_reference", [x, d, x3_ref, lqr_prev, omega_m], [ex[n] for n in names],
        ["x", "d", "x3_ref", "lqr_prev", "omega_m"], names,
    )
