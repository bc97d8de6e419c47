"""Abstract two-mass system, eqs. (9)-(20).

State (eq. (9)), all in Nm or rad/s (electrical):

====  ===================================  =====
x0    electromagnetic torque T_e           Nm
x1    k1 (T_e - sigma T_s)                 rad/s
x2    omega_m - omega_l                    rad/s
x3    torsional torque T_s                 Nm
====  ===================================  =====

Input ``u`` is the q-axis voltage of eq. (6) [V], disturbance ``d = T_l`` [Nm].

Note that ``x1 - k1 (x0 - sigma x3)`` is an invariant of eq. (11) (its time derivative
is identically zero because ``k1 sigma / tau3 = omega_c``): the 4-state model has a
3-dimensional controllable subspace.  Every function here preserves the invariant,
and the LQR/Kalman designs that need a controllable/observable model reduce to
``(x0, x2, x3)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
import scipy.linalg

from tscontrol.params import AbstractPars, DrivePars

X_LABELS = ("T_e", "x1", "omega_m - omega_l", "T_s")


@dataclass(frozen=True, eq=False)
class AbstractModel:
    """Named CasADi Functions and matrices of the abstract model (build with :func:`abstract_model`).

    Attributes
    ----------
    pars : DrivePars
    ap : AbstractPars
    A, B, E : numpy.ndarray
        ``dx/dt = A x + B u + E d``, eq. (11); shapes (4,4), (4,), (4,).
    f : casadi.Function
        ``f(x, u, d) -> xdot``, eq. (11).
    S : casadi.Function
        ``S(t, x, d, u) -> x_t``: closed-form step response eqs. (17)-(19), exact for
        constant ``u`` and ``d`` and any ``t`` (also negative: backward time).
    step : casadi.Function
        ``step(x, u, d) -> x_next``: exact zero-order-hold discretisation at ``h``.
    Ad, Bd, Ed : numpy.ndarray
        The ZOH matrices at ``h``.
    steady_state : casadi.Function
        ``steady_state(x3_ref, d) -> x_ss``, eq. (14).
    to_abstract : casadi.Function
        ``to_abstract(T_e, omega_m, T_s, omega_l) -> x``, eq. (9).
    from_abstract : casadi.Function
        ``from_abstract(x, omega_l) -> (T_e, omega_m, T_s)``, the inverse of eq. (9)
        (the abstract state only knows the speed difference, so ``omega_l`` is an input).
    centre : casadi.Function
        ``centre(u, d) -> (c1, c2)``: centre of the x1x2 circles, eq. (20).
    """

    pars: DrivePars
    ap: AbstractPars
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    Ed: np.ndarray
    f: ca.Function
    S: ca.Function
    step: ca.Function
    steady_state: ca.Function
    to_abstract: ca.Function
    from_abstract: ca.Function
    centre: ca.Function

    def discretise(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact ZOH matrices ``(Ad, Bd, Ed)`` for period ``h`` [s] (augmented-matrix exponential)."""
        return zoh(self.A, np.column_stack([self.B, self.E]), h, split=True)

    def x_ss(self, x3_ref: float, d: float = 0.0) -> np.ndarray:
        """Steady state eq. (14) as a numpy array (checks reachability)."""
        self.ap.check_reachable(x3_ref, d)
        return np.asarray(self.steady_state(x3_ref, d)).ravel()


def _is_casadi(*values) -> bool:
    return any(isinstance(v, (ca.SX, ca.MX, ca.DM)) for v in values)


def steady_state(ap: AbstractPars, x3_ref, d=0.0):
    """The steady state of eq. (14) holding ``x3_ref`` [Nm] against the load ``d`` [Nm].

    Returns the four components ``(x0_ss, x1_ss, 0.0, x3_ref)``: ``x0_ss = sigma x3_ref -
    (sigma - 1) d`` [Nm] and ``x1_ss = -k_d d/omega_c`` [rad/s el.], the centre of the x1x2
    circles.  Floats, numpy arrays and SX alike; the one definition behind :func:`x_ss`
    and :func:`x_ss_sx` (no reachability check: see ``AbstractPars.check_reachable``).
    """
    x0 = ap.sigma * x3_ref - (ap.sigma - 1.0) * d
    x1 = -ap.k_d / ap.omega_c * d
    return x0, x1, 0.0, x3_ref


def x_ss(ap: AbstractPars, x3_ref: float, d: float = 0.0) -> np.ndarray:
    """The steady state eq. (14) as a numpy array (4,) (see :func:`steady_state`)."""
    return np.array(steady_state(ap, x3_ref, d), dtype=float)


def x_ss_sx(ap: AbstractPars, x3_ref, d) -> ca.SX:
    """The steady state eq. (14) as a CasADi column (4,) (see :func:`steady_state`)."""
    return ca.vertcat(*steady_state(ap, x3_ref, d))


def reachable_limits(ap: AbstractPars, d, margin: float = 1.0):
    """Bounds ``(lo, hi)`` [Nm] of the T_s references holdable with load ``d``, eq. (14):
    ``|sigma x3 - (sigma - 1) d| <= margin x0_hat``.  Floats or SX."""
    return ap.reachable_range(d, margin)


def abstract_state(ap: AbstractPars, T_e, omega_m, T_s, omega_l):
    """The abstract state eq. (9) ``(T_e, k1 (T_e - sigma T_s), omega_m - omega_l, T_s)`` as a
    tuple (floats, numpy arrays or SX)."""
    return T_e, ap.k1 * (T_e - ap.sigma * T_s), omega_m - omega_l, T_s


def closed_form_response(ap: AbstractPars, t, x, d, u, cs_sn=None):
    """The exact response eqs. (17)-(19) of eq. (11) to constant ``u`` [V] and ``d`` [Nm] after ``t`` [s].

    ``x`` (4,) or (4, K) is the state at 0; ``t`` may be negative (backward time).  The
    x1x2 part rotates at ``omega_c`` about the centre eq. (20) ``(x1_ss, k_u u/omega_c)``;
    x3 follows from the invariant ``x1 - k1 (x0 - sigma x3)`` carried along from ``x``
    (so a state off the invariant manifold is propagated exactly too).  Returns the four
    components as a tuple; SX (or MX) when any input is CasADi, numpy otherwise.
    ``cs_sn``: ``(cos, sin)`` of ``omega_c t`` if the caller has them (computed here if ``None``).
    """
    cos, sin = (ca.cos, ca.sin) if _is_casadi(t, x, d, u) else (np.cos, np.sin)
    w = ap.omega_c
    x1_ss = -ap.k_d / w * d
    c2 = ap.k_u / w * u
    y1 = x[1] - x1_ss
    y2 = x[2] - c2
    cs, sn = (cos(w * t), sin(w * t)) if cs_sn is None else cs_sn
    x0t = x[0] + u / ap.tau0 * t
    x1t = x1_ss + cs * y1 - sn * y2
    x2t = c2 + sn * y1 + cs * y2
    x3t = x[3] + (x0t - x[0]) / ap.sigma - (x1t - x[1]) / (ap.k1 * ap.sigma)
    return x0t, x1t, x2t, x3t


def zoh(A, B, h, split=False):
    """Exact zero-order-hold discretisation via the augmented matrix exponential.

    Returns ``(Ad, Bd)``, or with ``split=True`` and a two-column ``B`` the triple
    ``(Ad, B[:,0]_d, B[:,1]_d)``.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float).reshape(A.shape[0], -1)
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    Md = scipy.linalg.expm(M * h)
    Ad, Bd = Md[:n, :n], Md[:n, n:]
    if split:
        return (Ad,) + tuple(Bd[:, j] for j in range(m))
    return Ad, Bd


def abstract_matrices(ap: AbstractPars):
    """``A, B, E`` of eq. (11)."""
    w = ap.omega_c
    A = np.array(
        [
            [0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, -w, 0.0],
            [0.0, w, 0.0, 0.0],
            [0.0, 0.0, 1.0 / ap.tau3, 0.0],
        ]
    )
    B = np.array([1.0 / ap.tau0, ap.k_u, 0.0, 0.0])
    E = np.array([0.0, 0.0, ap.k_d, 0.0])
    return A, B, E


@lru_cache(maxsize=32)
def abstract_model(pars: DrivePars) -> AbstractModel:
    """Build the abstract two-mass model eq. (11) for ``pars`` (cached per parameter set)."""
    ap = pars.abstract
    A, B, E = abstract_matrices(ap)
    w = ap.omega_c

    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u")
    d = ca.SX.sym("d")
    t = ca.SX.sym("t")

    xdot = ca.vertcat(
        u / ap.tau0,
        -w * x[2] + ap.k_u * u,
        w * x[1] + ap.k_d * d,
        x[2] / ap.tau3,
    )
    f = ca.Function("f_abstract", [x, u, d], [xdot], ["x", "u", "d"], ["xdot"])

    S = ca.Function(
        "S_abstract", [t, x, d, u], [ca.vertcat(*closed_form_response(ap, t, x, d, u))], ["t", "x0", "d", "u"], ["x"]
    )

    Ad, Bd, Ed = zoh(A, np.column_stack([B, E]), pars.h, split=True)
    step = ca.Function(
        "F_abstract_zoh",
        [x, u, d],
        [ca.mtimes(ca.DM(Ad), x) + ca.DM(Bd) * u + ca.DM(Ed) * d],
        ["x", "u", "d"],
        ["x_next"],
    )

    x3_ref = ca.SX.sym("x3_ref")
    steady = ca.Function("x_ss", [x3_ref, d], [x_ss_sx(ap, x3_ref, d)], ["x3_ref", "d"], ["x_ss"])

    T_e, omega_m, T_s, omega_l = (ca.SX.sym(n) for n in ("T_e", "omega_m", "T_s", "omega_l"))
    to_abstract = ca.Function(
        "to_abstract",
        [T_e, omega_m, T_s, omega_l],
        [ca.vertcat(*abstract_state(ap, T_e, omega_m, T_s, omega_l))],
        ["T_e", "omega_m", "T_s", "omega_l"],
        ["x"],
    )
    from_abstract = ca.Function(
        "from_abstract",
        [x, omega_l],
        [x[0], x[2] + omega_l, x[3]],
        ["x", "omega_l"],
        ["T_e", "omega_m", "T_s"],
    )
    centre = ca.Function(
        "circle_centre", [u, d], [steady_state(ap, 0.0, d)[1], ap.k_u / w * u], ["u", "d"], ["c1", "c2"]
    )
    return AbstractModel(
        pars=pars,
        ap=ap,
        A=A,
        B=B,
        E=E,
        Ad=Ad,
        Bd=Bd,
        Ed=Ed,
        f=f,
        S=S,
        step=step,
        steady_state=steady,
        to_abstract=to_abstract,
        from_abstract=from_abstract,
        centre=centre,
    )
