"""The LQR of section 4.3 and its provably safe, invariant takeover region.

Design model
------------
The sampled abstract model (exact ZOH at ``h``) with the inner torque loop the paper
assumes (section 4.4): dead-beat with a slew limit, ``u = clip(tau0 (T_e* - x0)/h,
-u_hat, u_hat)``.  While the clip is inactive, ``x0[k+1] = T_e*[k]`` and the loop is the
linear system ``x[k+1] = (Ad - Bd tau0/h e0') x[k] + Bd tau0/h T_e*[k] + Ed d``.

The 4-state abstract model is not stabilisable as it is: ``x1 - k1 (x0 - sigma x3)`` is an
invariant of eq. (11) (a 3-dimensional controllable subspace).  The design therefore uses
the deviations ``e = (x0 - x0_ss, x2, x3 - x3_ref)`` from the steady state eq. (14), with
``x1`` eliminated through the invariant (``delta x1 = k1 (delta x0 - sigma delta x3)``),
and the torque reference ``T_e* = x0_ss - K e`` as input.  ``K`` and the cost-to-go
matrix ``P`` come from ``scipy.linalg.solve_discrete_are`` on that 3-state model.

Weights (Bryson's rule on the target band, :mod:`tscontrol.targets`):
``Q = diag(q0/w0^2, q2/w2^2, q3/w3^2)`` with the band half-widths ``w`` of ``x0, x2, x3``
and ``(q0, q2, q3) = (1, 0.01, 0.1)``, ``R = 1/(0.05 x0_hat)^2``.  The light weights on
``x2, x3`` give a gentle LQR (spectral radius 0.9978) whose safe ellipsoid is long in
``x2, x3`` (about 0.73 rad/s and 0.19 Nm at ``x0_ss = 0``), so the SQTOC's end state is
caught; with plain Bryson weights the ellipsoid is 0.45 rad/s, 0.10 Nm wide and 10 % of
the cases chatter out of the band once before the LQR catches them (docs/sqtoc.md).  The
weights scale with the band, so the loop is nearly the same on every drive: its shaft mode has
damping 0.14 (:func:`shaft_damping`; 0.142-0.53 over the drives of ``benchmarks/bench_drives.py``,
median 0.143).  Where the settle-aware capture cannot be certified and the LQR
takes over swinging states, the derived tuning raises the ``x3`` weight to a damping of 0.25
(:func:`damped_lqr_config`; rule 6 of :mod:`tscontrol.control.tuning`).

Takeover region
---------------
``{e : e' P e <= c}`` with ``c`` the largest level on which both constraints hold
for every state of the ellipsoid:

* torque limit: ``|x0_ss - K e| <= x0_hat``  <=  ``|K e| <= x0_hat - |x0_ss|``;
* linear inner loop: ``|tau0 (T_e* - x0)/h| <= u_hat``  <=>  ``|(K + e0) e| <= u_hat h/tau0``.

For a row ``a`` the maximum of ``|a e|`` on the ellipsoid is ``sqrt(c a P^-1 a')``, so
``c = min(b_i^2 / (a_i P^-1 a_i'))``.  On the ellipsoid the loop is exactly linear and
``V = e' P e`` strictly decreases (``V+ - V = -e'(Q + K'RK)e``), so every sub-level set
``V <= c`` is invariant: the LQR never drives the state out of its own region (the
concern of section 5).  ``c`` depends on the reference through ``x0_ss``; it is an SX
expression evaluated inside the SQTOC.  Hysteresis: the LQR takes over at
``V <= enter_fraction c`` (default ``c``) and hands back only at ``V > leave_fraction c``
(default ``2 c``).

Band-keeping set
----------------
``V <= c`` keeps the limits, not the target band: its ellipsoid reaches far beyond the band
(on Table 1 +-1.23 Nm in torque against the +-0.31 Nm band), and on some drives the LQR lets a
state it takes over there leave the band for a whole swing.  :func:`band_keeping_rows` gives the
states from which the nominal loop keeps all four abstract coordinates in the band from the
next sample on: the maximal output admissible set of ``A_cl`` (Gilbert and Tan 1991; finitely
determined, found with the convex hull of the rows ``+-C A_cl^k``), approximated from inside
by a dozen pairs of facets.  The settle-aware SQTOC enters the LQR only inside it
(``SQTOCConfig.lqr_band_entry``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
import scipy.linalg

from tscontrol.errors import ParameterError
from tscontrol.models.abstract import abstract_model
from tscontrol.params import DrivePars
from tscontrol.targets import band_halfwidth

E_LABELS = ("x0 - x0_ss", "x2", "x3 - x3_ref")


@dataclass(frozen=True)
class LQRConfig:
    """LQR weights and takeover-region choices.

    Parameters
    ----------
    q_scale : tuple of 3 float
        Multipliers on the Bryson weights ``1/w^2`` of ``(x0, x2, x3)``.
    r_frac : float
        ``R = 1/(r_frac x0_hat)^2``.
    enter_fraction : float
        Take over at ``V <= enter_fraction * c`` (``<= 1``: inside the proven region).
    leave_fraction : float
        Hand back at ``V > leave_fraction * c`` (``>= enter_fraction``).  Nominally the
        state never gets beyond ``c`` (invariance); the band between ``c`` and
        ``leave_fraction c`` only matters under perturbations (mismatch, noise), where the
        LQR output is clipped to ``+-x0_hat``.  The default 2 was chosen on 40 cases with
        5 % plant mismatch: with 1, 3 of them never settled (the SQTOC's bang-bang kicked
        the lightly damped residual oscillation out again); with 2, none.
    """

    q_scale: tuple = (1.0, 0.01, 0.1)
    r_frac: float = 0.05
    enter_fraction: float = 1.0
    leave_fraction: float = 2.0


@dataclass(frozen=True, eq=False)
class LQRDesign:
    """Result of :func:`lqr_design`.

    Attributes
    ----------
    F, G : (3,3), (3,)
        Reduced closed-inner-loop model ``e[k+1] = F e[k] + G (T_e* - x0_ss)``.
    Q, R : weights.
    K : (3,)
        Gain: ``T_e* = x0_ss - K e``.
    P : (3,3)
        DARE solution (cost-to-go ``e' P e``).
    A_cl : (3,3)
        ``F - G K``.
    q_torque, q_slew : float
        ``a P^-1 a'`` of the two constraint rows (``a = K`` and ``a = K + e0``).
    slew_bound : float
        ``u_hat h / tau0`` [Nm].
    x0_hat : float
    """

    F: np.ndarray
    G: np.ndarray
    Q: np.ndarray
    R: float
    K: np.ndarray
    P: np.ndarray
    A_cl: np.ndarray
    q_torque: float
    q_slew: float
    slew_bound: float
    x0_hat: float

    def c_value(self, x0_ss: float) -> float:
        """The largest safe level ``c`` for steady torque ``x0_ss`` [Nm] (numeric)."""
        b1 = max(self.x0_hat - abs(x0_ss), 0.0)
        return min(b1**2 / self.q_torque, self.slew_bound**2 / self.q_slew)

    def c_expr(self, x0_ss):
        """``c`` as a CasADi expression of ``x0_ss``."""
        b1 = ca.fmax(self.x0_hat - ca.fabs(x0_ss), 0.0)
        return ca.fmin(b1**2 / self.q_torque, self.slew_bound**2 / self.q_slew)

    def T_e_ref(self, e, x0_ss):
        """LQR torque reference (numeric)."""
        return x0_ss - float(self.K @ np.asarray(e, float))


def reduced_model(pars: DrivePars):
    """``(F, G, M)``: the 3-state deviation model with the dead-beat inner loop, and the
    map ``delta x = M e`` back to the 4 abstract states."""
    a = pars.abstract
    am = abstract_model(pars)
    Ad, Bd = am.Ad, am.Bd
    g = a.tau0 / a.h
    Acl4 = Ad - np.outer(Bd * g, np.array([1.0, 0, 0, 0]))
    Bcl4 = Bd * g
    M = np.array([[1.0, 0, 0], [a.k1, 0, -a.k1 * a.sigma], [0, 1.0, 0], [0, 0, 1.0]])
    L = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
    F = L @ Acl4 @ M
    G = L @ Bcl4
    return F, G, M


@lru_cache(maxsize=32)
def lqr_design(pars: DrivePars, config: LQRConfig | None = None) -> LQRDesign:
    """DARE-based LQR on the reduced sampled model and the constants of its safe region."""
    config = config or LQRConfig()
    a = pars.abstract
    F, G, _ = reduced_model(pars)
    w = band_halfwidth(pars)
    Q = np.diag(np.array(config.q_scale, float) / np.array([w[0], w[2], w[3]]) ** 2)
    R = 1.0 / (config.r_frac * a.x0_hat) ** 2
    Gc = G.reshape(3, 1)
    P = scipy.linalg.solve_discrete_are(F, Gc, Q, np.array([[R]]))
    K = np.linalg.solve(R + Gc.T @ P @ Gc, Gc.T @ P @ F).ravel()
    A_cl = F - np.outer(G, K)
    Pinv = np.linalg.inv(P)
    a_slew = K + np.array([1.0, 0, 0])
    return LQRDesign(
        F=F,
        G=G,
        Q=Q,
        R=R,
        K=K,
        P=P,
        A_cl=A_cl,
        q_torque=float(K @ Pinv @ K),
        q_slew=float(a_slew @ Pinv @ a_slew),
        slew_bound=a.u_hat * a.h / a.tau0,
        x0_hat=a.x0_hat,
    )



def shaft_damping(design: LQRDesign, h: float) -> float:
    """Damping ratio of the shaft's mode in the LQR's closed loop ``A_cl`` (the complex pair
    of its eigenvalues, mapped to continuous time by ``s = ln(lambda)/h``); 1 if none is
    complex.  Bryson's weights on the band with ``LQRConfig``'s defaults give 0.14 on most
    drives (the weights scale with the band; 0.142-0.53 over the drives of
    ``benchmarks/bench_drives.py``, median 0.143): a swing the LQR is handed keeps 41 % of its
    amplitude after one shaft period."""
    lam = np.linalg.eigvals(design.A_cl).astype(complex)
    s = np.log(lam[lam != 0]) / h  # an eigenvalue at 0 is a dead-beat mode, never the shaft's pair
    pair = [v for v in s if abs(v.imag) > 1e-9 * max(1.0, abs(v))]
    return float(min(-v.real / abs(v) for v in pair)) if pair else 1.0


def damped_lqr_config(pars: DrivePars, config: LQRConfig, zeta: float, max_scale: float = 1e4) -> LQRConfig:
    """``config`` with its ``x3`` weight ``q_scale[2]`` raised (never lowered) until the
    shaft's mode in the closed loop has damping ``zeta`` (:func:`shaft_damping`; bisection on
    a log scale, to 1e-3 relative in the weight), at most ``max_scale`` times the given weight.

    The ``x3`` weight is the one that damps the swing: on the drives of
    ``benchmarks/bench_drives.py`` the ``x2`` weight moves the damping by less than 0.01 over
    two decades.  A stronger LQR has a smaller safe region ``c`` (it needs more torque for the
    same deviation), so the time-optimal law hands over later.
    """
    def scaled(scale):
        return dataclasses.replace(config, q_scale=(config.q_scale[0], config.q_scale[1], config.q_scale[2] * scale))

    def damping(scale):
        return shaft_damping(lqr_design(pars, scaled(scale)), pars.h)

    if damping(1.0) >= zeta:
        return config
    lo, hi = 0.0, math.log(max_scale)
    if damping(max_scale) < zeta:
        lo = hi
    else:
        while hi - lo > 1e-3:
            mid = 0.5 * (lo + hi)
            if damping(math.exp(mid)) >= zeta:
                hi = mid
            else:
                lo = mid
    return scaled(math.exp(hi))


#: At rest, the estimation error may fill at most this fraction of the hand-back level
#: ``leave_fraction c`` (:func:`check_takeover_region`).
MAX_NOISE_LEVEL = 0.05


def estimation_noise_level(design: LQRDesign, P_est: np.ndarray, sigma: float) -> float:
    """``E[e' P e] / c(0)``: the mean LQR level the state estimator's error alone produces at
    rest, over the takeover level ``c`` at ``x0_ss = 0``.

    ``P_est`` (5, 5) is the filter's steady-state covariance of ``(omega_m, theta_m, T_s,
    omega_l, T_l)`` (:class:`~tscontrol.control.kalman.KalmanDesign` ``.P_ss``); the error of
    ``e = (x0 - x0_ss, x2, x3 - x3_ref)`` is ``(-(sigma - 1) dT_l, domega_m - domega_l, dT_s)``
    (``x0`` comes from the measured currents, ``x0_ss`` through the load estimate, eq. (14)).
    """
    E = np.zeros((3, 5))
    E[0, 4] = -(sigma - 1.0)
    E[1, 0], E[1, 3] = 1.0, -1.0
    E[2, 2] = 1.0
    S = E @ np.asarray(P_est, float) @ E.T
    return float(np.trace(design.P @ S) / design.c_value(0.0))


def check_takeover_region(pars: DrivePars, design: LQRDesign, P_est: np.ndarray, leave_fraction: float,
                          max_level: float = MAX_NOISE_LEVEL) -> float:
    """Refuse a drive whose LQR region the estimation noise fills; returns
    ``estimation_noise_level / leave_fraction``.

    The LQR hands back at ``V > leave_fraction c``.  When the estimate's error alone has a
    mean level above ``max_level`` of that (0.05 with the default ``leave_fraction = 2``: the
    takeover region is then about 3 standard deviations of the error wide), the estimate
    leaves the region at rest and the time-optimal law fires on noise.  Measured on the first
    drives of ``benchmarks/bench_drives.py`` (seed 0): the four above 0.05 (0.095 to 2.6)
    chattered at standstill whatever the speed PI's bandwidth; Table 1 has 0.011.  Small
    bands (a small radius ``r``: little voltage for the torque, ``targets.band_halfwidth``)
    and coarse encoders do this.  Raises :class:`~tscontrol.errors.ParameterError`.
    """
    level = estimation_noise_level(design, P_est, pars.abstract.sigma) / leave_fraction
    if not level <= max_level:
        raise ParameterError(
            f"drive not controllable at rest with this filter: the estimation noise fills {level:.3g} of the "
            f"LQR's hand-back level (at most {max_level:g}); the target band is too narrow for the encoder "
            f"(band half-widths x2 {band_halfwidth(pars)[2]:.3g} rad/s, x3 {band_halfwidth(pars)[3]:.3g} Nm)",
        )
    return level


#: Inner approximation of the band-keeping set: its facets are the polar points of the
#: exact set scaled by at most ``1 + BAND_SET_TOL`` (:func:`band_keeping_rows`).
BAND_SET_TOL = 0.02
#: The band-keeping set constrains the LQR's trajectory from this sample on (1: the state may
#: be outside the band when the LQR takes over; its dead-beat torque loop brings ``x0`` in
#: within one period).
BAND_SET_FIRST = 1


def _output_admissible_points(A_cl: np.ndarray, C: np.ndarray, step: int = 25, k_max: int = 100_000) -> np.ndarray:
    """Polar vertices (n, 3) of the maximal output admissible set ``{e : |C A_cl^k e| <= 1, k >= 0}``
    (Gilbert and Tan 1991): the vertices of ``conv(+-C A_cl^k, k <= N)``, with ``N`` the first
    horizon (a multiple of ``step``) at which the rows of step ``N + 1`` lie in that hull.  Then
    the set is finitely determined by the rows up to ``N`` (``O_N = O_{N+1}`` implies ``O_N =
    O_inf``)."""
    from scipy.spatial import ConvexHull

    rows, Ak = [], np.eye(A_cl.shape[0])
    for k in range(1, k_max + 1):
        rows.append(C @ Ak)
        Ak = A_cl @ Ak
        if k % step == 0:
            pts = np.vstack(rows)
            pts = np.vstack([pts, -pts])
            hull = ConvexHull(pts)
            nxt = C @ Ak  # the rows of step k (A_cl^k), the first not in the hull's set
            eq = hull.equations
            if np.all(nxt @ eq[:, :-1].T + eq[:, -1] <= 1e-12):
                return pts[hull.vertices]
    raise ParameterError(f"the LQR's band-keeping set is not finitely determined within {k_max} samples")


def _gauge(points: np.ndarray, subset: np.ndarray) -> np.ndarray:
    """``min{t : p in t conv(subset)}`` of each point (the hull contains the origin)."""
    from scipy.spatial import ConvexHull

    eq = ConvexHull(subset).equations
    return np.max((points @ eq[:, :-1].T) / (-eq[:, -1]), axis=1)


@lru_cache(maxsize=32)
def _band_keeping_rows(pars: DrivePars, config: LQRConfig) -> np.ndarray:
    from scipy.spatial import QhullError

    design = lqr_design(pars, config)
    _, _, M = reduced_model(pars)
    V = _output_admissible_points(design.A_cl, M / band_halfwidth(pars)[:, None])
    norms = np.linalg.norm(V, axis=1)
    idx = [int(i) for i in np.argsort(-norms)[:4]]
    while True:
        S = np.vstack([V[idx], -V[idx]])
        try:
            g = _gauge(V, S)
        except QhullError:  # a flat subset: take the next largest point
            idx.append(int(next(i for i in np.argsort(-norms) if i not in idx)))
            continue
        if g.max() <= 1.0 + BAND_SET_TOL or len(idx) >= len(V):
            # rows of A_cl^first e: the band holds from sample `first` on
            return V[idx] * max(g.max(), 1.0) @ np.linalg.matrix_power(design.A_cl, BAND_SET_FIRST)
        idx.append(int(np.argmax(g)))


def band_keeping_rows(pars: DrivePars, config: LQRConfig | None = None) -> np.ndarray:
    """Rows ``H`` (n, 3) of a certified band-keeping set of the LQR: from every ``e`` with
    ``max |H e| <= 1`` the LQR's nominal closed loop (``e[k] = A_cl^k e``, the design model
    above) keeps all four abstract coordinates in the target band from sample
    ``BAND_SET_FIRST`` on, ``|M e[k]| <= w`` (``delta x = M e``, :func:`reduced_model`).

    The set is an inner approximation of the maximal output admissible set of ``A_cl`` in
    the band (:func:`_output_admissible_points`): a few symmetric pairs of its polar
    vertices, scaled up until their hull contains every vertex (at most ``1 + BAND_SET_TOL``),
    so the set is inside the exact one: 12 pairs on Table 1, 8-37 on other drives.  The SQTOC
    tests it in closed form (``SQTOCConfig.lqr_band_entry``).  Unlike ``V <= c`` (invariant,
    and inside the torque and slew limits, but not inside the band), it certifies the band.
    """
    return _band_keeping_rows(pars, config or LQRConfig())
