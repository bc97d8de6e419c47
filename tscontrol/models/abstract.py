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
    w, k1, sigma = ap.omega_c, ap.k1, ap.sigma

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

    # Closed-form step response, eqs. (17)-(19).
    Ac = ap.k_d / w * d + x[1]
    Bc = ap.k_u / w * u - x[2]
    x0t = u / ap.tau0 * t + x[0]
    x1t = Ac * ca.cos(w * t) + Bc * ca.sin(w * t) - ap.k_d / w * d
    x2t = Ac * ca.sin(w * t) - Bc * ca.cos(w * t) + ap.k_u / w * u
    # x3 from the invariant x1 = k1 (x0 - sigma x3) carried along from x(0), so that a
    # state off the invariant manifold is propagated exactly too.
    inv0 = x[1] - k1 * (x[0] - sigma * x[3])
    x3t = (x0t - (x1t - inv0) / k1) / sigma
    S = ca.Function(
        "S_abstract", [t, x, d, u], [ca.vertcat(x0t, x1t, x2t, x3t)], ["t", "x0", "d", "u"], ["x"]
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
    x_ss = ca.vertcat(sigma * x3_ref - (sigma - 1.0) * d, -ap.k_d / w * d, 0.0, x3_ref)
    steady_state = ca.Function("x_ss", [x3_ref, d], [x_ss], ["x3_ref", "d"], ["x_ss"])

    T_e, omega_m, T_s, omega_l = (ca.SX.sym(n) for n in ("T_e", "omega_m", "T_s", "omega_l"))
    to_abstract = ca.Function(
        "to_abstract",
        [T_e, omega_m, T_s, omega_l],
        [ca.vertcat(T_e, k1 * (T_e - sigma * T_s), omega_m - omega_l, T_s)],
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
        "circle_centre", [u, d], [-ap.k_d / w * d, ap.k_u / w * u], ["u", "d"], ["c1", "c2"]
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
        steady_state=steady_state,
        to_abstract=to_abstract,
        from_abstract=from_abstract,
        centre=centre,
    )
