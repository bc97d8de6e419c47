"""The settle switching-time problem: reach the band *and stay in it for good*.

For an arc flow ``flow(dt, x, u, d) -> x(dt)`` (see :mod:`tscontrol.optimal.flows`) the
entry arcs are those of :class:`~tscontrol.optimal.switching.SwitchingTimeProblem`
(durations ``dt_i >= 0``, prescribed or free controls, path constraints at the arc ends
and sub-nodes); after them come ``n_tail`` tail arcs with free controls and free
durations ``s_j``:

    min  T = sum_i dt_i                                     entry time (28)
    s.t. x_i = flow(dt_i, x_{i-1}, u_i, d),  x_0 = y          (29), (30)
         |y(x_m) - y_ss| <= halfwidth                        entry into the band (22)
         tail:  x = flow(s_j / (n_sub_tail+1), x, v_j, d), sub-interval by sub-interval
                |y(x) - y_ss| <= (1 - margin) halfwidth  at every tail sub-node (margin per solve)
         z(x_end) = z_ss                                     the tail ends on the equilibrium
         path_lb <= path(x) <= path_ub at every node, entry and tail
         0 <= s_j,  sum_j s_j <= tail_max

The tail durations are not in the objective: the tail is the certificate that the state
can stay.  It ends on the equilibrium ``x_ss`` (an equilibrium with the hold control),
so from there on it stays in the band for ever.  Between the tail sub-nodes the band is
not imposed; ``margin`` keeps room for the curvature there, and every solution is
re-simulated on a fine grid before it counts (:class:`tscontrol.optimal.stpm.AbstractSTPM`).

The NLP is built once; initial state, disturbance, band centre and half-width, the
equilibrium and the (prescribed) entry controls are parameters.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tscontrol.optimal.switching import DEFAULT_IPOPT


@dataclass
class RawSettle:
    """One Ipopt solve of a :class:`SettleProblem` (unverified, unmerged)."""

    durations: np.ndarray  # (m,) entry arcs [s]
    controls: np.ndarray  # (m, nu)
    tail_durations: np.ndarray  # (K,) [s]
    tail_controls: np.ndarray  # (K, nu)
    status: str
    success: bool
    iterations: int
    solve_time: float

    @property
    def T(self) -> float:
        return float(np.sum(self.durations))


class SettleProblem:
    """Settle NLP for any CasADi arc flow (built once, solved many times).

    Parameters
    ----------
    flow : casadi.Function
        ``flow(dt, x, u, d) -> x_end`` for one constant-control arc.
    n_arcs : int
        Entry arcs ``m``.
    n_tail : int
        Tail arcs ``K`` (free controls, free durations).
    free_controls : bool
        Entry controls free (decision variables) or prescribed (parameters).
    u_lb, u_ub : array (nu,)
        Control bounds (the tail's always, the entry's if free).
    control_constraint : casadi.Function, optional
        ``c(u) <= 0`` for every free control.
    path, path_lb, path_ub, path_scale : optional
        Path constraint at every node (entry and tail).
    n_sub, n_sub_tail : int
        Extra sub-nodes per entry / tail arc.
    band_map : casadi.Function
        ``y(x)`` on which the band box is imposed (e.g. the abstract coordinates).
    target_map : casadi.Function
        ``z(x)`` on which the tail's end point is imposed.
    y_scale, z_scale : array
        Scales of ``y`` and ``z``.
    t_scale, dt_max, tail_max : float
        Time unit [s], bound of each entry / tail arc [s], bound of the total tail [s].
    x_scale, u_scale : array, optional
    multiple_shooting : bool
    solver_options : dict, optional
    """

    def __init__(
        self,
        flow: ca.Function,
        n_arcs: int,
        n_tail: int,
        *,
        band_map: ca.Function,
        target_map: ca.Function,
        u_lb,
        u_ub,
        free_controls: bool = False,
        control_constraint: ca.Function | None = None,
        path: ca.Function | None = None,
        path_lb=None,
        path_ub=None,
        path_scale=None,
        n_sub: int = 0,
        n_sub_tail: int = 3,
        y_scale=None,
        z_scale=None,
        t_scale: float = 1.0,
        dt_max: float = np.inf,
        tail_max: float = np.inf,
        x_scale=None,
        u_scale=None,
        multiple_shooting: bool = False,
        solver_options: dict | None = None,
        name: str = "settle",
    ):
        if n_arcs < 1 or n_tail < 1:
            raise ValueError("n_arcs and n_tail must be >= 1")
        self.flow, self.m, self.K = flow, int(n_arcs), int(n_tail)
        self.nx, self.nu, self.nd = flow.size1_in(1), flow.size1_in(2), flow.size1_in(3)
        self.free_controls, self.n_sub, self.n_sub_tail = free_controls, int(n_sub), int(n_sub_tail)
        self.t_scale, self.multiple_shooting = float(t_scale), multiple_shooting
        nx, nu, nd, m, K = self.nx, self.nu, self.nd, self.m, self.K
        self.ny, self.nz = band_map.size1_out(0), target_map.size1_out(0)
        self.x_scale = np.ones(nx) if x_scale is None else np.asarray(x_scale, float)
        self.y_scale = np.ones(self.ny) if y_scale is None else np.asarray(y_scale, float)
        self.z_scale = np.ones(self.nz) if z_scale is None else np.asarray(z_scale, float)
        self.u_scale = np.ones(nu) if u_scale is None else np.asarray(u_scale, float)
        u_lb, u_ub = np.asarray(u_lb, float) / self.u_scale, np.asarray(u_ub, float) / self.u_scale

        x_init, d = ca.SX.sym("x_init", nx), ca.SX.sym("d", nd)
        y_ss, z_ss = ca.SX.sym("y_ss", self.ny), ca.SX.sym("z_ss", self.nz)
        params = [x_init, d, y_ss, z_ss]
        tau, sig = ca.SX.sym("tau", m), ca.SX.sym("s", K)
        w = [tau, sig]
        lbw = [np.zeros(m), np.zeros(K)]
        ubw = [np.full(m, dt_max / self.t_scale), np.full(K, min(dt_max, tail_max) / self.t_scale)]
        if free_controls:
            us = ca.SX.sym("u", nu, m)
            w.append(ca.vec(us))
            lbw.append(np.tile(u_lb, m))
            ubw.append(np.tile(u_ub, m))
            U = ca.diag(ca.DM(self.u_scale)) @ us
        else:
            U = ca.SX.sym("u_arcs", nu, m)
            params.append(ca.vec(U))
        vs = ca.SX.sym("v", nu, K)
        w.append(ca.vec(vs))
        lbw.append(np.tile(u_lb, K))
        ubw.append(np.tile(u_ub, K))
        V = ca.diag(ca.DM(self.u_scale)) @ vs
        n_nodes = m * (self.n_sub + 1) + K * (self.n_sub_tail + 1)
        if multiple_shooting:
            Xs = ca.SX.sym("X", nx, n_nodes)
            w.append(ca.vec(Xs))
            lbw.append(np.full(nx * n_nodes, -np.inf))
            ubw.append(np.full(nx * n_nodes, np.inf))
            X = ca.diag(ca.DM(self.x_scale)) @ Xs

        g, lbg, ubg = [], [], []
        if path is not None:
            ps = np.ones(path.size1_out(0)) if path_scale is None else np.asarray(path_scale, float)
            plb, pub = np.asarray(path_lb, float) / ps, np.asarray(path_ub, float) / ps

        band_rows = []  # (slice of g, tail?): bounds +-hw / y_scale, tightened by the margin in the tail

        def band(xk, shrink):
            start = sum(len(v) for v in lbg)
            g.append((band_map(xk) - y_ss) / self.y_scale)
            lbg.append(np.zeros(self.ny))
            ubg.append(np.zeros(self.ny))
            band_rows.append((slice(start, start + self.ny), shrink))

        xk, k = x_init, 0
        entry_nodes, tail_nodes = [x_init], []

        def advance(xk, k, dt_sub, u):
            x_next = flow(dt_sub, xk, u, d)
            if multiple_shooting:
                g.append((x_next - X[:, k]) / self.x_scale)
                lbg.append(np.zeros(nx))
                ubg.append(np.zeros(nx))
                x_next = X[:, k]
            if path is not None:
                g.append(path(x_next) / ps)
                lbg.append(plb)
                ubg.append(pub)
            return x_next, k + 1

        for i in range(m):
            dt_sub = tau[i] * self.t_scale / (self.n_sub + 1)
            for _ in range(self.n_sub + 1):
                xk, k = advance(xk, k, dt_sub, U[:, i])
            entry_nodes.append(xk)
        band(xk, False)  # the entry point: in the exact band
        for j in range(K):
            dt_sub = sig[j] * self.t_scale / (self.n_sub_tail + 1)
            for _ in range(self.n_sub_tail + 1):
                xk, k = advance(xk, k, dt_sub, V[:, j])
                band(xk, True)
            tail_nodes.append(xk)
        g.append((target_map(xk) - z_ss) / self.z_scale)
        lbg.append(np.zeros(self.nz))
        ubg.append(np.zeros(self.nz))
        if np.isfinite(tail_max):
            g.append(ca.sum1(sig))
            lbg.append(np.zeros(1))
            ubg.append(np.array([tail_max / self.t_scale]))
        if control_constraint is not None:
            free = [V[:, j] for j in range(K)] + ([U[:, i] for i in range(m)] if free_controls else [])
            for u in free:
                c = control_constraint(u)
                g.append(c)
                lbg.append(np.full(c.numel(), -np.inf))
                ubg.append(np.zeros(c.numel()))
        self.lbw, self.ubw = np.concatenate(lbw), np.concatenate(ubw)
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        self._band_rows = band_rows
        wv, pv = ca.vertcat(*w), ca.vertcat(*params)
        opts = dict(DEFAULT_IPOPT)
        opts.update(solver_options or {})
        self.solver = ca.nlpsol(name, "ipopt", {"x": wv, "p": pv, "f": ca.sum1(tau), "g": ca.vertcat(*g)}, opts)
        self._out = ca.Function("settle_out", [wv, pv], [U.T, V.T])
        self.nw = wv.numel()

    # ------------------------------------------------------------------ solve
    def _params(self, x_init, d, y_ss, z_ss, controls):
        p = [np.asarray(x_init, float).ravel(), np.atleast_1d(np.asarray(d, float)).ravel(),
             np.asarray(y_ss, float).ravel(), np.asarray(z_ss, float).ravel()]
        if not self.free_controls:
            p.append(np.asarray(controls, float).reshape(self.m, self.nu).ravel())
        return np.concatenate(p)

    def bounds(self, halfwidth, margin: float = 0.0):
        """``(lbg, ubg)``: the band rows at ``+-halfwidth`` (scaled), the tail's at ``+-(1 - margin) halfwidth``."""
        lbg, ubg = self.lbg.copy(), self.ubg.copy()
        lim = np.asarray(halfwidth, float).ravel() / self.y_scale
        for rows, tail in self._band_rows:
            f = 1.0 - margin if tail else 1.0
            lbg[rows], ubg[rows] = -f * lim, f * lim
        return lbg, ubg

    def initial_guess(self, x_init, d, dt, controls, tail_dt, tail_controls) -> np.ndarray:
        """Decision vector from entry and tail arcs; node states by simulating the flow."""
        dt, tail_dt = np.asarray(dt, float).ravel(), np.asarray(tail_dt, float).ravel()
        U = np.asarray(controls, float).reshape(self.m, self.nu)
        V = np.asarray(tail_controls, float).reshape(self.K, self.nu)
        w = [dt / self.t_scale, tail_dt / self.t_scale]
        if self.free_controls:
            w.append((U / self.u_scale).ravel())
        w.append((V / self.u_scale).ravel())
        if self.multiple_shooting:
            xs, xk = [], np.asarray(x_init, float)
            for dts, us, ns in ((dt, U, self.n_sub), (tail_dt, V, self.n_sub_tail)):
                for i in range(len(dts)):
                    for _ in range(ns + 1):
                        xk = np.asarray(self.flow(dts[i] / (ns + 1), xk, us[i], d)).ravel()
                        xs.append(xk / self.x_scale)
            w.append(np.concatenate(xs))
        return np.concatenate(w)

    def solve(self, x_init, d, y_ss, halfwidth, z_ss, dt, controls, tail_dt, tail_controls,
              fix_entry_zero=None, margin: float = 0.0) -> RawSettle:
        """Solve once from the given entry arcs and tail arcs (durations [s], controls).

        ``fix_entry_zero`` (bool mask (m,)) pins those entry arcs to zero duration;
        ``margin`` tightens the band at the tail sub-nodes (relative).
        """
        p = self._params(x_init, d, y_ss, z_ss, controls)
        lbg, ubg = self.bounds(halfwidth, margin)
        w0 = self.initial_guess(x_init, d, dt, controls, tail_dt, tail_controls)
        ubw = self.ubw
        if fix_entry_zero is not None:
            ubw = ubw.copy()
            ubw[: self.m][np.asarray(fix_entry_zero, bool)] = 0.0
            w0 = np.minimum(w0, ubw)
        w0 = np.clip(w0, self.lbw, ubw)
        t0 = time.perf_counter()
        r = self.solver(x0=w0, p=p, lbx=self.lbw, ubx=ubw, lbg=lbg, ubg=ubg)
        elapsed = time.perf_counter() - t0
        st = self.solver.stats()
        wopt = np.asarray(r["x"]).ravel()
        U, V = self._out(wopt, p)
        return RawSettle(
            durations=wopt[: self.m] * self.t_scale,
            controls=np.asarray(U),
            tail_durations=wopt[self.m : self.m + self.K] * self.t_scale,
            tail_controls=np.asarray(V),
            status=st["return_status"],
            success=bool(st["success"]),
            iterations=int(st["iter_count"]),
            solve_time=elapsed,
        )
