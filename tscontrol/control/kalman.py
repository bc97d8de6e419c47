"""Kalman filter of the drive's mechanics (Fig. 1): omega_m, theta_m, T_s, omega_l, T_l.

Model (eq. (1) mechanics, electrical speeds and angles, shaft damping ``b_s``)::

    omega_m' = p/J_m (T_e - T_s - b_s/p (omega_m - omega_l))
    theta_m' = omega_m
    T_s'     = c/p (omega_m - omega_l)
    omega_l' = p/J_l (T_s + b_s/p (omega_m - omega_l) - T_l)
    T_l'     = 0                       (random walk)

driven by the electromagnetic torque ``T_e`` computed from the measured currents (its
period mean is the input), discretised exactly (zero-order hold on ``T_e``) at ``h``.
The measurement is the electrical rotor angle from the encoder; the innovation is
wrapped to ``(-pi, pi]`` and the angle estimate is kept wrapped, so the filter runs for
ever on a rig.

Tuning (:class:`KalmanConfig`, documented in ``docs/deployment.md``):

* measurement noise: the encoder's quantisation, variance ``q^2/12`` with
  ``q = 2 pi p / lines`` (electrical), times ``r_scale``;
* process noise: a white torque error on the ``T_e`` input (``sigma_Te`` [Nm], current
  noise and torque-constant error enter there), a random walk of the load torque
  (``sigma_Tl_rate`` [Nm/s/sqrt(Hz)]) and of the shaft torque (``sigma_Ts_rate``:
  stiffness and damping errors).

One call is *update with the angle measured at t_k, then predict to t_{k+1}*.

Adaptive filter (``KalmanConfig(adapt=True)``, beyond the paper)
----------------------------------------------------------------
The linear filter trusts ``J_m, J_l, c``; with the plant 20 % off, its ``T_s`` estimate is
wrong by about 1 Nm during and after a bang-bang transient, and that, not the SQTOC, is
what keeps a mismatched drive from settling (``docs/deployment.md``, "Adaptive filter").
With ``adapt`` the filter is an extended Kalman filter over eight states: the five above
and three relative parameter errors ``a = (a_Jm, a_Jl, a_c)``, constant but for a small
random walk, entering as

    omega_m' = p/J_m (1 + a_Jm) (T_e - T_s - b_s/p (omega_m - omega_l))
    T_s'     = c/p (1 + a_c) (omega_m - omega_l)
    omega_l' = p/J_l (1 + a_Jl) (T_s + b_s/p (omega_m - omega_l) - T_l)

(``1 + a_Jm`` is the true ``1/J_m`` over the model's).  The motor angle's response to
``T_e`` fixes all three (its high-frequency gain ``1/J_m``, the anti-resonance
``sqrt(c/J_l)`` and the resonance); a torque-constant error ``k = psi_true/psi_m`` is the
same family with ``T_s`` measured in units of ``k`` (``a_Jm = a_Jl = k - 1``,
``a_c = 1/k - 1``), so the filter then settles the shaft, with a ``T_s`` off by the factor
``k`` that no motor-side sensor can see.  The mean is propagated by one RK4 step of ``h``
(``omega h < 0.02``: exact to 1e-10 relative), the covariance with the RK4 step's exact
Jacobian; the parameter estimates are clipped to ``+-adapt_limit``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
import scipy.linalg

from tscontrol.errors import InputError
from tscontrol.models.drive import mechanics_expr
from tscontrol.params import DrivePars

X_LABELS = ("omega_m", "theta_m", "T_s", "omega_l", "T_l")
#: The adaptive filter's parameter states: relative errors of 1/J_m, 1/J_l and c.
ADAPT_LABELS = ("a_Jm", "a_Jl", "a_c")


@dataclass(frozen=True)
class KalmanConfig:
    """Noise model of the filter (see the module docstring).

    Parameters
    ----------
    encoder_lines : int
        Encoder counts per mechanical revolution (sets the measurement noise).
    r_scale : float
        Multiplier of the quantisation variance ``q^2/12``.
    sigma_Te : float
        Standard deviation of the torque-input error per sample [Nm].
    sigma_Tl_rate : float
        Load-torque random-walk intensity [Nm/s per sqrt(Hz)].
    sigma_Ts_rate : float
        Shaft-torque random-walk intensity [Nm/s per sqrt(Hz)].
    adapt : bool
        Estimate the relative errors of ``1/J_m, 1/J_l, c`` too (the extended filter of
        the module docstring).  Off by default (the paper's filter).
    sigma_adapt : float
        Initial standard deviation of each relative parameter error (0.2: the plant's
        inertias and stiffness known to about 20 %).
    sigma_adapt_rate : float
        Random-walk intensity of the parameter errors [1/s per sqrt(Hz)] (0: constants).
    adapt_limit : float
        The parameter estimates are kept in ``[-adapt_limit, adapt_limit]``.
    adapt_hold_lqr : bool
        Hold the parameter estimates while the LQR holds the state (learn only during the
        time-optimal transients, where the excitation is large), so that a load step near
        the steady state goes into ``T_l`` and not into the parameters.
    steady_state : bool
        Run the filter with its steady-state gain ``K_ss`` (:func:`kalman_design`, the DARE):
        ``x_upd = x + K_ss innov``, no covariance propagated (opt-in, for a small processor;
        default ``False``: the full covariance filter).  Not with ``adapt``.  How the
        controller's glitch test and re-initialisation behave with it:
        :func:`tscontrol.control.controller.estimate_stage` and ``docs/codegen.md``
        ("Steady-state Kalman gain").

    The noise intensities are Table 1's; :func:`tscontrol.control.tuning.derive_tuning`
    gives another drive its own ``sigma_Te`` and ``sigma_Tl_rate``.

    Raises
    ------
    InputError
        A value out of its range (intensities finite and ``>= 0``, ``r_scale`` and
        ``adapt_limit`` ``> 0``, at least 4 encoder lines).
    """

    encoder_lines: int = 4096
    r_scale: float = 1.0
    sigma_Te: float = 0.03
    sigma_Tl_rate: float = 0.5
    sigma_Ts_rate: float = 0.0
    adapt: bool = False
    sigma_adapt: float = 0.2
    sigma_adapt_rate: float = 0.0
    adapt_limit: float = 0.5
    adapt_hold_lqr: bool = False
    steady_state: bool = False

    def __post_init__(self):
        def finite(v):
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

        checks = (
            ("encoder_lines", isinstance(self.encoder_lines, (int, np.integer)) and not isinstance(self.encoder_lines, bool)
             and self.encoder_lines >= 4, "an integer >= 4"),
            ("r_scale", finite(self.r_scale) and self.r_scale > 0, "finite and > 0"),
            ("sigma_Te", finite(self.sigma_Te) and self.sigma_Te >= 0, "finite and >= 0 [Nm]"),
            ("sigma_Tl_rate", finite(self.sigma_Tl_rate) and self.sigma_Tl_rate >= 0, "finite and >= 0 [Nm/s/sqrt(Hz)]"),
            ("sigma_Ts_rate", finite(self.sigma_Ts_rate) and self.sigma_Ts_rate >= 0, "finite and >= 0 [Nm/s/sqrt(Hz)]"),
            ("sigma_adapt", finite(self.sigma_adapt) and self.sigma_adapt >= 0, "finite and >= 0"),
            ("sigma_adapt_rate", finite(self.sigma_adapt_rate) and self.sigma_adapt_rate >= 0, "finite and >= 0"),
            ("adapt_limit", finite(self.adapt_limit) and self.adapt_limit > 0, "finite and > 0"),
        )
        for name, ok, what in checks:
            if not ok:
                raise InputError(f"KalmanConfig.{name} must be {what}, got {getattr(self, name)!r}")
        if not isinstance(self.steady_state, (bool, np.bool_)):
            raise InputError(f"KalmanConfig.steady_state must be a bool, got {self.steady_state!r}")
        if self.steady_state and self.adapt:
            raise InputError("KalmanConfig: steady_state=True needs the linear filter (adapt=False): "
                             "the adaptive filter propagates its covariance")


def mechanics_matrices(pars: DrivePars):
    """Continuous ``A`` (5x5) and ``B`` (5,) of the filter model: the Jacobians of the eq. (1)
    mechanics (:func:`tscontrol.models.drive.mechanics_expr`) with a constant load torque."""
    z = ca.SX.sym("z", 5)
    T_e = ca.SX.sym("T_e")
    f = ca.vertcat(mechanics_expr(pars, T_e, z[0], z[2], z[3], z[4]), 0.0)
    A = np.array(ca.evalf(ca.jacobian(f, z)), dtype=float)
    B = np.array(ca.evalf(ca.jacobian(f, T_e)), dtype=float).ravel()
    return A, B


@dataclass(frozen=True, eq=False)
class KalmanDesign:
    """The numbers of the filter: discrete model, noise covariances, steady-state covariance."""

    Ad: np.ndarray
    Bd: np.ndarray
    Q: np.ndarray
    R: float
    C: np.ndarray
    P_ss: np.ndarray  # steady-state *prior* covariance (DARE)
    K_ss: np.ndarray  # steady-state gain


@lru_cache(maxsize=32)
def kalman_design(pars: DrivePars, cfg: KalmanConfig) -> KalmanDesign:
    A, B = mechanics_matrices(pars)
    h = pars.h
    M = np.zeros((6, 6))
    M[:5, :5] = A
    M[:5, 5] = B
    Md = scipy.linalg.expm(M * h)
    Ad, Bd = Md[:5, :5], Md[:5, 5]
    Q = cfg.sigma_Te**2 * np.outer(Bd, Bd)
    Q[4, 4] += cfg.sigma_Tl_rate**2 * h
    Q[2, 2] += cfg.sigma_Ts_rate**2 * h
    Q += 1e-12 * np.eye(5)
    q = 2 * np.pi * pars.p / cfg.encoder_lines
    R = cfg.r_scale * q**2 / 12.0
    C = np.array([[0, 1.0, 0, 0, 0]])
    P_ss = scipy.linalg.solve_discrete_are(Ad.T, C.T, Q, np.array([[R]]))
    K_ss = P_ss @ C.T / (C @ P_ss @ C.T + R)
    return KalmanDesign(Ad=Ad, Bd=Bd, Q=Q, R=R, C=C, P_ss=P_ss, K_ss=K_ss.ravel())


def wrap(angle):
    """Wrap to ``(-pi, pi]`` (SX or float): ``angle - 2 pi ceil((angle - pi) / (2 pi))``.

    No trigonometry (one ``ceil``): an angle already in ``(-pi, pi]`` is returned as it is,
    bit for bit.  For large angles the result carries the rounding of ``2 pi k``, about
    ``|k|`` ulps of ``2 pi`` (1e-10 rad in double at ``|angle| = 3e6``; in float below the
    resolution of the float angle itself).
    """
    return angle - 2.0 * math.pi * ca.ceil((angle - math.pi) / (2.0 * math.pi))


#: The upper triangle of a symmetric 5x5 matrix, row by row: ``(i, j)`` with ``i <= j``; a
#: covariance is stored as these 15 entries (``P00, P01, ..., P04, P11, ..., P44``).
UPPER = tuple((i, j) for i in range(5) for j in range(i, 5))


def sym_upper(P):
    """The 15 entries :data:`UPPER` of the symmetric 5x5 ``P`` (SX column, or numpy vector)."""
    if isinstance(P, np.ndarray):
        return np.array([P[i, j] for i, j in UPPER])
    return ca.vertcat(*[P[i, j] for i, j in UPPER])


def sym_full(v):
    """The symmetric 5x5 matrix of the 15 entries :data:`UPPER` ``v`` (SX or numpy): the
    entries below the diagonal are the same expressions as those above."""
    if isinstance(v, np.ndarray):
        P = np.zeros((5, 5))
        for k, (i, j) in enumerate(UPPER):
            P[i, j] = P[j, i] = v[k]
        return P
    rows = [[None] * 5 for _ in range(5)]
    for k, (i, j) in enumerate(UPPER):
        rows[i][j] = rows[j][i] = v[k]
    return ca.vertcat(*[ca.horzcat(*r) for r in rows])


def _sym_of(entries):
    """The symmetric 5x5 SX matrix of ``{(i, j): expr}`` over :data:`UPPER`."""
    return sym_full(ca.vertcat(*[entries[ij] for ij in UPPER]))


def covariance_prediction(des: KalmanDesign, P):
    """``Ad P Ad^T + Q`` of the symmetric 5x5 SX ``P`` (eq. (1) mechanics, exact ZOH), only its
    upper triangle computed: ``M = Ad P`` with the structural zeros and ones of ``Ad`` left out
    (the angle column is ``e_1``, the load row ``e_4``), then ``M_i . Ad_j + Q_ij`` for
    ``j >= i``; the result is symmetric by construction."""
    Ad = des.Ad
    nz = [[k for k in range(5) if Ad[i, k] != 0.0] for i in range(5)]

    def dot(coef, terms):  # sum of coef_k * term_k, a coefficient 1 without its product
        out = None
        for c, t in zip(coef, terms):
            ct = t if c == 1.0 else float(c) * t
            out = ct if out is None else out + ct
        return ca.SX(0.0) if out is None else out

    Mx = [[dot([Ad[i, k] for k in nz[i]], [P[k, j] for k in nz[i]]) for j in range(5)] for i in range(5)]
    entries = {}
    for i, j in UPPER:
        e = dot([Ad[j, k] for k in nz[j]], [Mx[i][k] for k in nz[j]])
        entries[(i, j)] = e + float(des.Q[i, j]) if des.Q[i, j] != 0.0 else e
    return _sym_of(entries)


def kalman_update_expressions(pars: DrivePars, cfg: KalmanConfig, x, P, theta_meas, clip: bool = True):
    """SX expressions of the measurement update alone: ``(x_upd, P_upd, innov)``.

    ``P`` is symmetric (its upper triangle is read); ``P_upd`` is symmetric by construction
    (its upper triangle ``P_ij - K_i P_1j`` computed once).  ``x`` and ``P`` are clipped to a
    wide box first (``clip=False``: the caller's are boxed already, ``|x|, |P| <= 1e6``, and
    the clip would change nothing); :func:`kalman_expressions` is this followed by
    :func:`kalman_predict_expressions` (the same operations).
    """
    des = kalman_design(pars, cfg)
    # a wide box keeps any finite memory finite (a rig's RAM can be corrupted too)
    if clip:
        x = ca.fmin(ca.fmax(x, -1e6), 1e6)
        P = _sym_of({(i, j): ca.fmin(ca.fmax(P[i, j], -1e6), 1e6) for i, j in UPPER})
    innov = wrap(theta_meas - x[1])
    S = ca.fmax(P[1, 1], 0.0) + des.R
    K = P[:, 1] / S
    x_upd = x + K * innov
    x_upd[1] = wrap(x_upd[1])
    P_upd = _sym_of({(i, j): P[i, j] - K[i] * P[1, j] for i, j in UPPER})
    return x_upd, P_upd, innov


def kalman_update_steady(pars: DrivePars, cfg: KalmanConfig, x, theta_meas, clip: bool = True):
    """The measurement update with the steady-state gain ``K_ss`` (``KalmanConfig(steady_state=True)``):
    ``(x_upd, innov)``, ``x_upd = x + K_ss innov`` (``x`` clipped to the wide box first, the
    angle wrapped), no covariance (SX; ``clip=False``: ``x`` is boxed already)."""
    des = kalman_design(pars, cfg)
    if clip:
        x = ca.fmin(ca.fmax(x, -1e6), 1e6)
    innov = wrap(theta_meas - x[1])
    x_upd = x + ca.DM(des.K_ss) * innov
    x_upd[1] = wrap(x_upd[1])
    return x_upd, innov


def kalman_predict_expressions(pars: DrivePars, cfg: KalmanConfig, x_upd, P_upd, T_e):
    """SX expressions of the prediction from the posterior ``(x_upd, P_upd)`` with the
    period-mean torque ``T_e`` [Nm]: ``(x_next, P_next)`` (``P_upd`` symmetric, its upper
    triangle read; :func:`covariance_prediction`; ``None`` for the steady-state filter: then
    ``P_next`` is ``None``)."""
    des = kalman_design(pars, cfg)
    Ad, Bd = ca.DM(des.Ad), ca.DM(des.Bd)
    T_e = ca.fmin(ca.fmax(T_e, -1e4), 1e4)
    x_next = Ad @ x_upd + Bd * T_e
    x_next[1] = wrap(x_next[1])
    return x_next, (None if P_upd is None else covariance_prediction(des, P_upd))


def kalman_expressions(pars: DrivePars, cfg: KalmanConfig, x, P, theta_meas, T_e):
    """SX expressions of one update + predict step; ``P`` is a 5x5 SX matrix."""
    x_upd, P_upd, innov = kalman_update_expressions(pars, cfg, x, P, theta_meas)
    x_next, P_next = kalman_predict_expressions(pars, cfg, x_upd, P_upd, T_e)
    return x_upd, x_next, P_next, innov


@lru_cache(maxsize=32)
def _kalman_function(pars: DrivePars, cfg: KalmanConfig) -> ca.Function:
    x = ca.SX.sym("x", 5)
    P = ca.SX.sym("P", 5, 5)
    theta_meas = ca.SX.sym("theta_meas")
    T_e = ca.SX.sym("T_e")
    x_upd, x_next, P_next, innov = kalman_expressions(pars, cfg, x, P, theta_meas, T_e)
    return ca.Function(
        "kalman",
        [x, P, theta_meas, T_e],
        [x_upd, x_next, P_next, innov],
        ["x", "P", "theta_meas", "T_e"],
        ["x_upd", "x_next", "P_next", "innovation"],
    )


def kalman_function(pars: DrivePars, config: KalmanConfig | None = None) -> ca.Function:
    """One Kalman step as a CasADi SX Function ``"kalman"``.

    Inputs
    ------
    x : (5,) prior estimate at ``t_k`` (``omega_m, theta_m, T_s, omega_l, T_l``)
    P : (5, 5) prior covariance at ``t_k`` (symmetric: its upper triangle is read)
    theta_meas : electrical rotor angle measured at ``t_k`` [rad]
    T_e : mean electromagnetic torque over ``[t_k, t_{k+1}]`` [Nm]

    Outputs
    -------
    x_upd : (5,) posterior estimate at ``t_k``
    x_next : (5,) prior estimate at ``t_{k+1}``
    P_next : (5, 5) prior covariance at ``t_{k+1}``
    innovation : wrapped angle innovation [rad]
    """
    return _kalman_function(pars, config or KalmanConfig())


# --------------------------------------------------------------------------- adaptive (EKF)
N_ADAPT = len(ADAPT_LABELS)


def adaptive_dynamics(pars: DrivePars, z, T_e):
    """Right-hand side of the 8-state model of the adaptive filter (module docstring)."""
    p, Jm, Jl, c, b = pars.p, pars.J_m, pars.J_l, pars.c, pars.b_s
    om_m, T_s, om_l, T_l = z[0], z[2], z[3], z[4]
    a_m, a_l, a_c = z[5], z[6], z[7]
    slip = om_m - om_l
    return ca.vertcat(
        p / Jm * (1 + a_m) * (T_e - T_s - b / p * slip),
        om_m,
        c / p * (1 + a_c) * slip,
        p / Jl * (1 + a_l) * (T_s + b / p * slip - T_l),
        0.0, 0.0, 0.0, 0.0,
    )


def adaptive_initial_covariance(pars: DrivePars, cfg: KalmanConfig) -> np.ndarray:
    """8x8 start covariance: the linear filter's steady state and ``sigma_adapt^2`` on ``a``."""
    P = np.zeros((5 + N_ADAPT, 5 + N_ADAPT))
    P[:5, :5] = kalman_design(pars, cfg).P_ss
    P[5:, 5:] = cfg.sigma_adapt**2 * np.eye(N_ADAPT)
    return P


@lru_cache(maxsize=32)
def _adaptive_predict_function(pars: DrivePars, cfg: KalmanConfig) -> ca.Function:
    n = 5 + N_ADAPT
    z = ca.SX.sym("z", n)
    P = ca.SX.sym("P", n, n)
    T_e = ca.SX.sym("T_e")
    h = pars.h
    k1 = adaptive_dynamics(pars, z, T_e)
    k2 = adaptive_dynamics(pars, z + 0.5 * h * k1, T_e)
    k3 = adaptive_dynamics(pars, z + 0.5 * h * k2, T_e)
    k4 = adaptive_dynamics(pars, z + h * k3, T_e)
    z_next = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    F = ca.jacobian(z_next, z)
    des = kalman_design(pars, cfg)
    Q = np.zeros((n, n))
    Q[:5, :5] = des.Q
    Q[5:, 5:] = (cfg.sigma_adapt_rate**2 * h + 1e-14) * np.eye(N_ADAPT)
    P_next = F @ P @ F.T + ca.DM(Q)
    P_next = 0.5 * (P_next + P_next.T)
    return ca.Function("adaptive_predict", [z, P, T_e], [z_next, P_next], ["z", "P", "T_e"], ["z_next", "P_next"])


def adaptive_update_expressions(pars: DrivePars, cfg: KalmanConfig, z, P, theta_meas, learn=1.0):
    """Angle measurement update of the adaptive filter; ``(z_upd, P_upd, innovation)``.

    ``learn`` (0 or 1, may be an expression): with 0 the parameter estimates are held (their
    gain is zeroed: a Schmidt "consider" update; the covariance then takes the Joseph form,
    which is right for any gain), with 1 the full EKF update.
    """
    des = kalman_design(pars, cfg)
    z = ca.fmin(ca.fmax(z, -1e6), 1e6)
    P = ca.fmin(ca.fmax(P, -1e6), 1e6)
    n = z.shape[0]
    innov = wrap(theta_meas - z[1])
    S = ca.fmax(P[1, 1], 0.0) + des.R
    K = P[:, 1] / S
    K = ca.vertcat(K[0:5], learn * K[5:])
    z_upd = z + K * innov
    z_upd[1] = wrap(z_upd[1])
    lim = float(cfg.adapt_limit)
    for i in range(5, 5 + N_ADAPT):
        z_upd[i] = ca.fmin(ca.fmax(z_upd[i], -lim), lim)
    IKH = ca.DM.eye(n) - ca.horzcat(ca.DM.zeros(n, 1), K, ca.DM.zeros(n, n - 2))
    P_upd = IKH @ P @ IKH.T + des.R * (K @ K.T)
    P_upd = 0.5 * (P_upd + P_upd.T)
    return z_upd, P_upd, innov


def adaptive_predict_expressions(pars: DrivePars, cfg: KalmanConfig, z, P, T_e):
    """Prediction of the adaptive filter to the next sample: ``(z_next, P_next)``."""
    z = ca.fmin(ca.fmax(z, -1e6), 1e6)
    P = ca.fmin(ca.fmax(P, -1e6), 1e6)
    T_e = ca.fmin(ca.fmax(T_e, -1e4), 1e4)
    z_next, P_next = _adaptive_predict_function(pars, cfg)(z, P, T_e)
    z_next[1] = wrap(z_next[1])
    return z_next, P_next
