"""The general switching-time problem (STPM, section 3, eqs. (26)-(32)) on Ipopt or SQP.

For a model given by its arc flow ``flow(dt, x, u, d) -> x(dt)`` (see
:mod:`tscontrol.optimal.flows`), a sequence of ``m`` arcs with durations
``dt_i >= 0`` (eq. (32)) and constant controls, solve::

    min  T = sum_i dt_i                                         (28)
    s.t. x_i = flow(dt_i, x_{i-1}, u_i, d),  x_0 = y            (29), (30)
         y(x_m) = y_ref   or   |y(x_m) - y_ref| <= halfwidth    (31), target point or box (22)
         path_lb <= path(x) <= path_ub at every arc end and sub-node
         u_i prescribed (eq. (26), NLP parameters) or free in [u_lb, u_ub] with c(u_i) <= 0

with Ipopt on exact first and second derivatives, or (``sqp=True``, :meth:`SwitchingTimeProblem.solve`
with ``method="sqp"``) with CasADi's ``sqpmethod`` and the active-set QP solver qpOASES on the
same derivatives (:data:`SQP_OPTIONS`; about 2x faster than Ipopt on the abstract band and
point NLPs, ``docs/stpm.md``).  The NLP is built once; the
initial state, disturbance, target and (prescribed) controls are NLP parameters, so
one solver object serves any number of solves.

Each arc is split into ``n_sub + 1`` equal sub-intervals; the path constraints hold at
every sub-interval end.  With ``multiple_shooting=True`` the states at the sub-interval
ends are decision variables (for nonlinear flows); otherwise the end states are
expressions of the durations (single shooting, leanest for exact LTI flows).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

DEFAULT_IPOPT = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
    "ipopt.tol": 1e-10,
    "ipopt.constr_viol_tol": 1e-10,
    "ipopt.mu_init": 1e-3,
    "ipopt.max_iter": 300,
}

#: ``sqpmethod`` options of the SQP path: exact Hessian, convexified by clipping its eigenvalues
#: (the QP solver needs a convex QP), the primal tolerance of Ipopt's ``tol`` above and a dual one
#: of 1e-8 (at 1e-10, 45 of 302 band solves on 300 cases stopped with
#: ``Search_Direction_Becomes_Too_Small`` and went to Ipopt, at 1e-8 11 of 304, with the same T
#: to 1e-8), qpOASES silent and never raising (a failed solve is reported by its status, and the
#: caller falls back on Ipopt).
SQP_OPTIONS = {
    "qpsol": "qpoases",
    "qpsol_options": {"printLevel": "none", "error_on_fail": False},
    "hessian_approximation": "exact",
    "convexify_strategy": "eigen-clip",
    "convexify_margin": 1e-7,
    "tol_pr": 1e-10,
    "tol_du": 1e-8,
    "min_step_size": 1e-14,
    "max_iter": 100,
    "error_on_fail": False,
    "print_time": False,
    "print_header": False,
    "print_iteration": False,
    "print_status": False,
}


@contextlib.contextmanager
def _quiet_stdout():
    """Python's ``sys.stdout`` and the process's file descriptor 1 on the null device, restored
    on exit: qpOASES prints its licence banner when a solver is built (through CasADi's output
    stream, which CasADi's Python module sends to ``sys.stdout``, or from C)."""
    with open(os.devnull, "w") as sink, contextlib.redirect_stdout(sink), _quiet_fd():
        yield


@contextlib.contextmanager
def _quiet_fd():
    """The process's file descriptor 1 on the null device; restored on exit."""
    fd = 1
    for stream in (sys.stdout, sys.__stdout__):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):
            pass
    try:
        saved = os.dup(fd)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
            try:
                yield
            finally:
                _flush_c_stdout()  # what the C library still buffers goes to the null device too
                os.dup2(saved, fd)
    finally:
        os.close(saved)


def _flush_c_stdout():
    """``fflush(NULL)`` of the C library (where ctypes can reach it)."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):
        pass


@dataclass
class RawSolution:
    """One solve of a :class:`SwitchingTimeProblem` (unverified, unmerged), by Ipopt or the SQP."""

    durations: np.ndarray  # (m,) [s]
    controls: np.ndarray  # (m, nu)
    x_nodes: np.ndarray  # (m+1, nx) arc-end states as the NLP sees them
    status: str
    success: bool
    iterations: int
    solve_time: float
    method: str = "ipopt"

    @property
    def T(self) -> float:
        return float(np.sum(self.durations))


class SwitchingTimeProblem:
    """Switching-time NLP for any CasADi arc flow (built once, solved many times).

    Parameters
    ----------
    flow : casadi.Function
        ``flow(dt, x, u, d) -> x_end`` for one constant-control arc.
    n_arcs : int
        Number of arcs ``m`` (redundant arcs are expected to shrink to zero).
    free_controls : bool
        If False the arc controls are NLP parameters (given per solve); if True they
        are decision variables in ``[u_lb, u_ub]`` with ``control_constraint(u) <= 0``.
    u_lb, u_ub : array (nu,), optional
        Control bounds (free controls).
    control_constraint : casadi.Function, optional
        ``c(u) -> vector``, constrained ``<= 0`` for every free arc control.
    path : casadi.Function, optional
        ``path(x) -> vector`` constrained to ``[path_lb, path_ub]`` at every node.
    path_lb, path_ub, path_scale : array, optional
    n_sub : int
        Sub-nodes per arc (0: path constraints at arc ends only).
    target_map : casadi.Function, optional
        ``y(x)`` on which the target is imposed (default: the state itself).
    target : {"point", "box"}
    t_scale : float
        Time unit of the decision variables [s] (durations are ``t_scale * tau``).
    dt_max : float
        Upper bound of every arc duration [s].
    x_scale, y_scale, u_scale : array, optional
        Typical magnitudes (for the NLP's scaling).
    multiple_shooting : bool
    solver_options : dict, optional
        Extra options for ``casadi.nlpsol(..., "ipopt", ...)``.
    sqp : bool
        Also build the SQP solver of the same NLP (``sqpmethod`` with qpOASES,
        :data:`SQP_OPTIONS`), used by ``solve(..., method="sqp")``.
    """

    def __init__(
        self,
        flow: ca.Function,
        n_arcs: int,
        *,
        free_controls: bool = False,
        u_lb=None,
        u_ub=None,
        control_constraint: ca.Function | None = None,
        path: ca.Function | None = None,
        path_lb=None,
        path_ub=None,
        path_scale=None,
        n_sub: int = 0,
        target_map: ca.Function | None = None,
        target: str = "point",
        t_scale: float = 1.0,
        dt_max: float = np.inf,
        x_scale=None,
        y_scale=None,
        u_scale=None,
        multiple_shooting: bool = False,
        solver_options: dict | None = None,
        sqp: bool = False,
        name: str = "stpm",
    ):
        if target not in ("point", "box"):
            raise ValueError(f"target must be 'point' or 'box', got {target!r}")
        if n_arcs < 1:
            raise ValueError("n_arcs must be >= 1")
        self.flow, self.m, self.target = flow, int(n_arcs), target
        self.nx, self.nu, self.nd = flow.size1_in(1), flow.size1_in(2), flow.size1_in(3)
        self.free_controls, self.n_sub, self.t_scale = free_controls, int(n_sub), float(t_scale)
        self.multiple_shooting = multiple_shooting
        nx, nu, nd, m = self.nx, self.nu, self.nd, self.m
        x_sym = ca.SX.sym("x", nx)
        if target_map is None:
            target_map = ca.Function("y", [x_sym], [x_sym])
        self.ny = target_map.size1_out(0)
        self.x_scale = np.ones(nx) if x_scale is None else np.asarray(x_scale, float)
        self.y_scale = np.ones(self.ny) if y_scale is None else np.asarray(y_scale, float)
        self.u_scale = np.ones(nu) if u_scale is None else np.asarray(u_scale, float)

        # --- parameters: x_init, d, y_ref, halfwidth (box), controls (prescribed)
        x_init, d, y_ref = ca.SX.sym("x_init", nx), ca.SX.sym("d", nd), ca.SX.sym("y_ref", self.ny)
        params = [x_init, d, y_ref]
        hw = ca.SX.sym("hw", self.ny)
        if target == "box":
            params.append(hw)
        # --- decision variables
        tau = ca.SX.sym("tau", m)
        w, lbw, ubw = [tau], [np.zeros(m)], [np.full(m, dt_max / self.t_scale)]
        if free_controls:
            us = ca.SX.sym("u", nu, m)
            w.append(ca.vec(us))
            lbw.append(np.tile(np.asarray(u_lb, float) / self.u_scale, m))
            ubw.append(np.tile(np.asarray(u_ub, float) / self.u_scale, m))
            U = ca.diag(ca.DM(self.u_scale)) @ us
        else:
            U = ca.SX.sym("u_arcs", nu, m)
            params.append(ca.vec(U))
        n_nodes = m * (self.n_sub + 1)
        if multiple_shooting:
            Xs = ca.SX.sym("X", nx, n_nodes)
            w.append(ca.vec(Xs))
            lbw.append(np.full(nx * n_nodes, -np.inf))
            ubw.append(np.full(nx * n_nodes, np.inf))
            X = ca.diag(ca.DM(self.x_scale)) @ Xs

        g, lbg, ubg = [], [], []
        ps = None
        if path is not None:
            ps = np.ones(path.size1_out(0)) if path_scale is None else np.asarray(path_scale, float)
            plb, pub = np.asarray(path_lb, float) / ps, np.asarray(path_ub, float) / ps
        xk = x_init
        nodes = [x_init]
        k = 0
        for i in range(m):
            dt_sub = tau[i] * self.t_scale / (self.n_sub + 1)
            for _ in range(self.n_sub + 1):
                x_next = flow(dt_sub, xk, U[:, i], d)
                if multiple_shooting:
                    g.append((x_next - X[:, k]) / self.x_scale)
                    lbg.append(np.zeros(nx))
                    ubg.append(np.zeros(nx))
                    xk = X[:, k]
                else:
                    xk = x_next
                k += 1
                if path is not None:
                    g.append(path(xk) / ps)
                    lbg.append(plb)
                    ubg.append(pub)
            nodes.append(xk)
        if free_controls and control_constraint is not None:
            for i in range(m):
                c = control_constraint(U[:, i])
                g.append(c)
                lbg.append(np.full(c.numel(), -np.inf))
                ubg.append(np.zeros(c.numel()))
        e = (target_map(xk) - y_ref) / self.y_scale
        if target == "point":
            g.append(e)
            lbg.append(np.zeros(self.ny))
            ubg.append(np.zeros(self.ny))
        else:  # |e| <= hw / y_scale, the half-width being a parameter
            g.append(ca.vertcat(e - hw / self.y_scale, e + hw / self.y_scale))
            lbg.extend([np.full(self.ny, -np.inf), np.zeros(self.ny)])
            ubg.extend([np.zeros(self.ny), np.full(self.ny, np.inf)])
        self.lbw, self.ubw = np.concatenate(lbw), np.concatenate(ubw)
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        wv, pv = ca.vertcat(*w), ca.vertcat(*params)
        opts = dict(DEFAULT_IPOPT)
        opts.update(solver_options or {})
        nlp = {"x": wv, "p": pv, "f": ca.sum1(tau), "g": ca.vertcat(*g)}
        self.solver = ca.nlpsol(name, "ipopt", nlp, opts)
        self.sqp_solver = None
        if sqp:
            with _quiet_stdout():
                self.sqp_solver = ca.nlpsol(name + "_sqp", "sqpmethod", nlp, SQP_OPTIONS)
        self._nodes = ca.Function("nodes", [wv, pv], [ca.horzcat(*nodes).T, U.T])
        #: ``g(w, p)``: the constraint vector (bounds ``lbg``, ``ubg``), for other optimisers.
        self.constraints = ca.Function("g", [wv, pv], [ca.vertcat(*g)], ["w", "p"], ["g"])
        self.nw, self.np_ = wv.numel(), pv.numel()

    # ------------------------------------------------------------------ solve
    def _params(self, x_init, d, y_ref, halfwidth, controls):
        p = [np.asarray(x_init, float).ravel(), np.atleast_1d(np.asarray(d, float)).ravel(), np.asarray(y_ref, float).ravel()]
        if self.target == "box":
            p.append(np.asarray(halfwidth, float).ravel())
        if not self.free_controls:
            p.append(np.asarray(controls, float).reshape(self.m, self.nu).ravel())  # column-major vec of (nu, m)
        return np.concatenate(p)

    def initial_guess(self, x_init, d, dt, controls=None, params=None) -> np.ndarray:
        """Decision vector from arc durations (and free controls); states by simulating the flow."""
        dt = np.asarray(dt, float).ravel()
        w = [dt / self.t_scale]
        U = np.asarray(controls, float).reshape(self.m, self.nu)
        if self.free_controls:
            w.append((U / self.u_scale).ravel())
        if self.multiple_shooting:
            xs, xk = [], np.asarray(x_init, float)
            for i in range(self.m):
                for _ in range(self.n_sub + 1):
                    xk = np.asarray(self.flow(dt[i] / (self.n_sub + 1), xk, U[i], d)).ravel()
                    xs.append(xk / self.x_scale)
            w.append(np.concatenate(xs))
        return np.concatenate(w)

    def solve(self, x_init, d, y_ref, dt_guess, controls, halfwidth=None, w0=None, fix_zero=None,
              method: str = "ipopt") -> RawSolution:
        """Solve once from the guess ``dt_guess`` (m,) [s] with ``controls`` (m, nu).

        For prescribed controls, ``controls`` is the arc sequence; for free controls it is
        the initial guess of the arc controls.  ``fix_zero`` (bool mask (m,)) pins those
        arcs to zero duration.  ``method``: ``"ipopt"`` or ``"sqp"`` (built with ``sqp=True``;
        an error inside the SQP is returned as the status ``"SQP_Error"``, never raised).
        """
        if method not in ("ipopt", "sqp"):
            raise ValueError(f"method must be 'ipopt' or 'sqp', got {method!r}")
        if method == "sqp" and self.sqp_solver is None:
            raise ValueError("this problem was built without its SQP solver (sqp=True)")
        solver = self.sqp_solver if method == "sqp" else self.solver
        p = self._params(x_init, d, y_ref, halfwidth, controls)
        if w0 is None:
            w0 = self.initial_guess(x_init, d, dt_guess, controls)
        t0 = time.perf_counter()
        ubw = self.ubw
        if fix_zero is not None:
            ubw = ubw.copy()
            ubw[: self.m][np.asarray(fix_zero, bool)] = 0.0
            w0 = np.minimum(w0, ubw)
        try:
            r = solver(x0=w0, p=p, lbx=self.lbw, ubx=ubw, lbg=self.lbg, ubg=self.ubg)
            st = solver.stats()
        except RuntimeError:
            if method == "ipopt":
                raise
            r, st = {"x": w0}, {"return_status": "SQP_Error", "success": False, "iter_count": 0}
        elapsed = time.perf_counter() - t0
        wopt = np.asarray(r["x"]).ravel()
        nodes, U = self._nodes(wopt, p)
        return RawSolution(
            durations=wopt[: self.m] * self.t_scale,
            controls=np.asarray(U),
            x_nodes=np.asarray(nodes),
            status=st["return_status"],
            success=bool(st["success"]),
            iterations=int(st["iter_count"]),
            solve_time=elapsed,
            method=method,
        )
