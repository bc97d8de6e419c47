"""Arc flows ``flow(dt, x, u, d) -> x(dt)`` for the switching-time problem.

A flow maps an arc's duration ``dt`` [s] (symbolic: a decision variable), its start
state, its constant control and the constant disturbance to the arc's end state.

* :func:`lti_flow`: exact flow of ``x' = A x + B u + E d`` for any symbolic ``dt``,
  the matrix exponential of the augmented matrix by scaling and squaring of a
  truncated Taylor series (error below 1e-14 for ``dt <= dt_max``).  No
  discretisation error.
* :func:`abstract_flow`: the closed form ``S`` of eq. (18) of the abstract model.
* :func:`rk4_flow`: time-scaled fixed-step RK4 for nonlinear models (the full drive).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np


def lti_flow(A, B, E=None, dt_max: float = 1.0, name: str = "flow_lti") -> ca.Function:
    """Exact flow of ``x' = A x + B u + E d`` (``dt`` symbolic, ``0 <= dt <= dt_max``).

    Parameters
    ----------
    A : array (nx, nx)
    B : array (nx, nu) or (nx,)
    E : array (nx, nd) or (nx,), optional
    dt_max : float
        Largest duration the flow is used for [s]; sets the number of squarings.
    """
    A = np.atleast_2d(np.asarray(A, float))
    nx = A.shape[0]
    B = np.asarray(B, float).reshape(nx, -1)
    E = np.zeros((nx, 1)) if E is None else np.asarray(E, float).reshape(nx, -1)
    nu, nd = B.shape[1], E.shape[1]
    n = nx + nu + nd
    M = np.zeros((n, n))
    M[:nx, :nx], M[:nx, nx : nx + nu], M[:nx, nx + nu :] = A, B, E
    norm = np.linalg.norm(M, 1) * dt_max
    squarings = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    dt = ca.SX.sym("dt")
    x, u, d = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("d", nd)
    Ms = ca.DM(M) * (dt / 2.0**squarings)
    term = ca.SX.eye(n)
    Phi = ca.SX.eye(n)
    for k in range(1, 13):
        term = ca.mtimes(term, Ms) / k
        Phi = Phi + term
    for _ in range(squarings):
        Phi = ca.mtimes(Phi, Phi)
    z = ca.mtimes(Phi, ca.vertcat(x, u, d))
    return ca.Function(name, [dt, x, u, d], [z[:nx]], ["dt", "x", "u", "d"], ["xf"])


def abstract_flow(am) -> ca.Function:
    """Closed-form arc flow of the abstract model, eq. (18) (``am = abstract_model(pars)``)."""
    dt, x, u, d = ca.SX.sym("dt"), ca.SX.sym("x", 4), ca.SX.sym("u"), ca.SX.sym("d")
    return ca.Function("flow_abstract", [dt, x, u, d], [am.S(dt, x, d, u)], ["dt", "x", "u", "d"], ["xf"])


def rk4_flow(f: ca.Function, n_steps: int = 4, name: str = "flow_rk4") -> ca.Function:
    """Time-scaled fixed-step RK4 of ``f(x, u, d) -> xdot`` over ``dt`` in ``n_steps`` steps."""
    nx, nu, nd = f.size1_in(0), f.size1_in(1), f.size1_in(2)
    dt, x, u, d = ca.SX.sym("dt"), ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("d", nd)
    h = dt / n_steps
    xk = x
    for _ in range(n_steps):
        k1 = f(xk, u, d)
        k2 = f(xk + h / 2 * k1, u, d)
        k3 = f(xk + h / 2 * k2, u, d)
        k4 = f(xk + h * k3, u, d)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(name, [dt, x, u, d], [xk], ["dt", "x", "u", "d"], ["xf"])
