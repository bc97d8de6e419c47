"""Independent re-simulation of arc sequences (used to verify every STPM result).

None of these share code with the NLP's flows: the LTI check uses scipy's matrix
exponential (Pade scaling and squaring) of the augmented matrix, the ODE check
scipy's adaptive ``solve_ivp`` (DOP853 by default) and the drive check CasADi's
cvodes (BDF, variable step).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.linalg
from scipy.integrate import solve_ivp


def _arcs(durations, controls):
    durations = np.asarray(durations, float).ravel()
    controls = np.asarray(controls, float)
    return durations, (controls.reshape(durations.size, -1) if durations.size else np.zeros((0, 1)))


def _walk(x_init, durations, controls, arc):
    """Chain the arcs: ``arc(x_start, dt, u) -> (t_rel (n,), x (n, nx))`` gives the sub-step
    instants after the arc's start and the states there (the last one at ``dt``).

    Returns ``(t, x)`` with the initial state first; zero-length arcs are skipped.
    """
    ts, xs = [0.0], [np.asarray(x_init, float)]
    t0, xk = 0.0, xs[0]
    durations, controls = _arcs(durations, controls)
    for dt, u in zip(durations, controls):
        if dt <= 0:
            continue
        t_rel, x = arc(xk, dt, u)
        ts.extend(t0 + np.asarray(t_rel))
        xs.extend(x)
        t0 += dt
        xk = np.asarray(x[-1])
    return np.array(ts), np.array(xs)


def _augmented(A, B, E):
    """``(M, nx)``: the matrix whose exponential propagates ``[x, u, d]`` over constant arcs."""
    A = np.asarray(A, float)
    nx = A.shape[0]
    B = np.asarray(B, float).reshape(nx, -1)
    E = np.asarray(E, float).reshape(nx, -1)
    nu = B.shape[1]
    n = nx + nu + E.shape[1]
    M = np.zeros((n, n))
    M[:nx, :nx], M[:nx, nx : nx + nu], M[:nx, nx + nu :] = A, B, E
    return M, nx


def simulate_lti(A, B, E, x_init, durations, controls, d, n_per_arc: int = 8):
    """Exact re-simulation of ``x' = A x + B u + E d`` with the matrix exponential.

    Returns ``(t, x)``: ``n_per_arc + 1`` instants per arc (arc ends included).
    """
    M, nx = _augmented(A, B, E)
    dvec = np.atleast_1d(np.asarray(d, float))

    def arc(xk, dt, u):
        Phi = scipy.linalg.expm(M * (dt / n_per_arc))
        z, out = np.concatenate([xk, u, dvec]), []
        for _ in range(n_per_arc):
            z = Phi @ z
            out.append(z[:nx].copy())
        return dt * np.arange(1, n_per_arc + 1) / n_per_arc, out

    return _walk(x_init, durations, controls, arc)


def sample_lti(A, B, E, x_init, durations, controls, d, t):
    """Exact states at the instants ``t`` (sorted or not) of an arc sequence."""
    M, nx = _augmented(A, B, E)
    durations, controls = _arcs(durations, controls)
    ends = np.concatenate([[0.0], np.cumsum(durations)])
    starts = [np.asarray(x_init, float)]
    dvec = np.atleast_1d(np.asarray(d, float))
    for dt, u in zip(durations, controls):
        z = scipy.linalg.expm(M * dt) @ np.concatenate([starts[-1], u, dvec])
        starts.append(z[:nx])
    t = np.atleast_1d(np.asarray(t, float))
    out = np.empty((t.size, nx))
    for k, tk in enumerate(t):
        i = min(max(np.searchsorted(ends, tk, side="right") - 1, 0), len(durations) - 1) if len(durations) else 0
        if not len(durations):
            out[k] = starts[0]
            continue
        z = scipy.linalg.expm(M * (tk - ends[i])) @ np.concatenate([starts[i], controls[i], dvec])
        out[k] = z[:nx]
    return out


def simulate_ivp(rhs, x_init, durations, controls, d, n_per_arc: int = 8, method: str = "DOP853", rtol=1e-11, atol=1e-11):
    """Re-simulation with scipy's adaptive ``solve_ivp``; ``rhs(x, u, d) -> xdot`` (numpy)."""

    def arc(xk, dt, u):
        grid = np.linspace(0.0, dt, n_per_arc + 1)
        sol = solve_ivp(lambda t, x: rhs(x, u, d), (0.0, dt), xk, method=method, t_eval=grid, rtol=rtol, atol=atol)
        return grid[1:], sol.y.T[1:]

    return _walk(x_init, durations, controls, arc)


class CvodesArcs:
    """Re-simulation of arc sequences of a CasADi model ``f(x, u, d)`` with cvodes (built once).

    The arc is integrated on the unit interval with the duration as a parameter,
    output on ``n_per_arc`` equal sub-steps.  An arc that cvodes cannot integrate (a state, a
    duration or a control that is not finite, or a failed step) comes back as NaN, and so does
    everything after it: such a trajectory fails every verification instead of raising.
    """

    def __init__(self, f: ca.Function, n_per_arc: int = 16, reltol: float = 1e-10, abstol: float = 1e-10):
        nx, nu, nd = f.size1_in(0), f.size1_in(1), f.size1_in(2)
        x, u, d, dt = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("d", nd), ca.SX.sym("dt")
        dae = {"x": x, "p": ca.vertcat(dt, u, d), "ode": dt * f(x, u, d)}
        grid = list(np.linspace(0.0, 1.0, n_per_arc + 1)[1:])
        self.F = ca.integrator("arc_cvodes", "cvodes", dae, 0.0, grid, {"reltol": reltol, "abstol": abstol})
        self.n_per_arc, self.nu = n_per_arc, nu

    def __call__(self, x_init, durations, controls, d):
        dvec = np.atleast_1d(d)

        def arc(xk, dt, u):
            p = np.concatenate([[dt], np.ravel(u), dvec])
            t = dt * np.arange(1, self.n_per_arc + 1) / self.n_per_arc
            nan = np.full((self.n_per_arc, np.size(xk)), np.nan)
            if not (np.all(np.isfinite(xk)) and np.all(np.isfinite(p))):
                return t, nan
            try:
                return t, np.asarray(self.F(x0=xk, p=p)["xf"]).T
            except RuntimeError:  # cvodes gave up (e.g. its right-hand side not finite): not verified
                return t, nan

        return _walk(x_init, durations, controls, arc)
