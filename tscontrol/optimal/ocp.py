"""Free-final-time direct multiple-shooting OCPs (CasADi ``Opti``): the cross-check of the STPM.

    min T   s.t.  x_{k+1} = F(T/N, x_k, u_k, d),  k = 0..N-1   (multiple shooting)
                  x_0 = x_init,  target at x_N,  path constraints at the nodes

with ``N`` equal intervals and piecewise-constant controls.

* ``model="abstract"``: ``F`` is the exact closed form ``S`` (eq. (18)), ``|u| <= u_hat``,
  ``|x0| <= x0_hat`` at the nodes (exact: x0 is linear in between).  Its optimum is an upper
  bound of the continuous optimum (the switchings are confined to the grid).
* ``model="drive"``: ``F`` is RK4 on the dq drive (:func:`tscontrol.optimal.drive.drive5_model`),
  ``(v_d, v_q)`` in the disc of radius ``u_hat``, ``|i_s| <= I_max`` at the nodes.

The problem is built once (:class:`DirectOCP`); initial state, load and reference are
``Opti`` parameters.  Each solution is re-simulated (matrix exponential, or cvodes for the
drive) and :class:`OCPResult` reports the verification.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tscontrol.errors import InputError, SolverError
from tscontrol.models.abstract import abstract_model
from tscontrol.optimal.flows import abstract_flow, rk4_flow
from tscontrol.optimal.stpm import IPOPT_OK, AbstractSTPM, check_abstract_case, state_ranges
from tscontrol.optimal.verify import CvodesArcs, simulate_lti
from tscontrol.params import DrivePars
from tscontrol.targets import band_halfwidth


@dataclass
class OCPResult:
    """Solution of a :class:`DirectOCP`.

    Attributes
    ----------
    T : float
        Optimal final time [s].
    t : ndarray (N+1,)
    x : ndarray (N+1, nx)
        Node states (abstract: eq. (9); drive: ``(i_d, i_q, omega_m, T_s, omega_l)``).
    u : ndarray (N, nu)
        Interval controls [V].
    status : str
        Ipopt's return status.
    success : bool
        Ipopt converged and the re-simulation verifies.
    terminal_error, max_constraint_violation : float
        From the independent re-simulation (scaled as in :class:`~tscontrol.optimal.STPMResult`).
    iterations : int
    solve_time : float
        [s]
    """

    T: float
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    status: str
    success: bool
    terminal_error: float
    max_constraint_violation: float
    iterations: int
    solve_time: float


class DirectOCP:
    """Free-final-time multiple-shooting OCP on the abstract model or the dq drive (built once).

    Parameters
    ----------
    pars : DrivePars
    model : {"abstract", "drive"}
    N : int
        Control intervals.
    target : {"band", "point"}
    rk4_steps : int
        RK4 steps per interval (drive).
    terminal_tol, path_tol : float
        Verification tolerances.
    """

    def __init__(self, pars: DrivePars, model: str = "abstract", N: int = 100, target: str = "band",
                 rk4_steps: int = 2, terminal_tol: float | None = None, path_tol: float | None = None,
                 solver_options: dict | None = None):
        if model not in ("abstract", "drive"):
            raise InputError(f"model must be 'abstract' or 'drive', got {model!r}")
        if target not in ("band", "point"):
            raise InputError(f"target must be 'band' or 'point', got {target!r}")
        self.pars, self.a, self.model, self.N, self.target = pars, pars.abstract, model, int(N), target
        a = self.a
        self.ranges, self.halfwidth = state_ranges(pars), band_halfwidth(pars)
        self.am = abstract_model(pars)
        drive = model == "drive"
        if drive:
            from tscontrol.optimal.drive import abstract_of_drive, drive5_model

            self.f5 = drive5_model(pars)
            F = rk4_flow(self.f5, rk4_steps)
            self.y = abstract_of_drive(pars)
            nx, nu = 5, 2
            xs = np.array([pars.I_max, pars.I_max, a.r, a.x0_hat, a.r])
            self.terminal_tol = 1e-4 if terminal_tol is None else terminal_tol
            self.path_tol = 2e-3 if path_tol is None else path_tol
        else:
            F = abstract_flow(self.am)
            x = ca.SX.sym("x", 4)
            self.y = ca.Function("y", [x], [x])
            nx, nu = 4, 1
            xs = self.ranges / 2
            self.terminal_tol = 1e-6 if terminal_tol is None else terminal_tol
            self.path_tol = 1e-7 if path_tol is None else path_tol
        self.nx, self.nu = nx, nu
        opti = ca.Opti()
        ts = 1.0 / a.omega_c
        Tn = opti.variable()
        Xn = opti.variable(nx, self.N + 1)
        Un = opti.variable(nu, self.N)
        T = ts * Tn
        X = ca.diag(ca.DM(xs)) @ Xn
        U = a.u_hat * Un
        p_x, p_d, p_ss = opti.parameter(nx), opti.parameter(), opti.parameter(4)
        opti.minimize(Tn)
        opti.subject_to(opti.bounded(1e-3, Tn, 8 * np.pi * 4))
        opti.subject_to(Xn[:, 0] == p_x / xs)
        dt = T / self.N
        for k in range(self.N):
            opti.subject_to(Xn[:, k + 1] == F(dt, X[:, k], U[:, k], p_d) / xs)
        if drive:
            opti.subject_to(Un[0, :] ** 2 + Un[1, :] ** 2 <= 1.0)
            opti.subject_to((Xn[0, 1:] ** 2 + Xn[1, 1:] ** 2) <= 1.0)
        else:
            opti.subject_to(opti.bounded(-1.0, Un, 1.0))
            opti.subject_to(opti.bounded(-a.x0_hat, X[0, 1:], a.x0_hat))
        yN = self.y(X[:, -1])
        e = (yN - p_ss) / self.ranges
        if target == "point":
            opti.subject_to(e[[0, 2, 3]] == 0)
        else:
            hw = self.halfwidth / self.ranges
            opti.subject_to(opti.bounded(-hw, e, hw))
        opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": 1e-9,
                "ipopt.max_iter": 1000}
        opts.update(solver_options or {})
        opti.solver("ipopt", opts)
        self.opti, self.F, self.xs = opti, F, xs
        self._v = dict(Tn=Tn, Xn=Xn, Un=Un, p_x=p_x, p_d=p_d, p_ss=p_ss, ts=ts)
        self.cvodes = CvodesArcs(self.f5, n_per_arc=4) if drive else None
        self._abstract = None

    def _guess(self, x_init, x3_ref, d):
        """``(T0, U0 (N, nu))`` from the abstract STPM's geometric 5-arc guess (or its optimum, drive)."""
        a = self.a
        if self.model == "abstract":
            x_abs = x_init
            if self._abstract is None:
                self._abstract = AbstractSTPM(self.pars)
            s, dts, _ = self._abstract.geometric_guesses(x_abs, x3_ref, d)[0]
            us = np.array([s, 0.0, -s, 0.0, s]) * a.u_hat
        else:
            if self._abstract is None:
                self._abstract = AbstractSTPM(self.pars)
            x_abs = np.asarray(self.y(x_init)).ravel()
            r = self._abstract.solve(x_abs, x3_ref, d, target=self.target)
            dts, us = r.durations, r.controls
        T0 = float(np.sum(dts))
        ends = np.cumsum(dts)
        mids = (np.arange(self.N) + 0.5) * T0 / self.N
        u_grid = np.asarray(us)[np.minimum(np.searchsorted(ends, mids), len(dts) - 1)]
        if self.model == "drive":
            from tscontrol.optimal.drive import feedforward_voltages

            return T0, feedforward_voltages(self.pars, self.F, x_init, d, np.full(self.N, T0 / self.N), u_grid)
        return T0, u_grid.reshape(-1, 1)

    def solve(self, x_init, x3_ref: float, d: float = 0.0, guess=None) -> OCPResult:
        """Solve from ``x_init`` (abstract state, or drive state for ``model="drive"``).

        ``guess = (T0, U0 (N, nu))`` overrides the built-in initial guess.
        """
        t0 = time.perf_counter()
        x_init = np.asarray(x_init, float).ravel()
        if self.model == "abstract":
            check_abstract_case(self.pars, x_init, x3_ref, d, self.target)
        else:
            check_abstract_case(self.pars, np.asarray(self.y(x_init)).ravel(), x3_ref, d, self.target)
        x_ss = self.am.x_ss(x3_ref, d)
        T0, U0 = guess if guess is not None else self._guess(x_init, x3_ref, d)
        U0 = np.asarray(U0, float).reshape(self.N, self.nu)
        X0 = [x_init]
        for k in range(self.N):
            X0.append(np.asarray(self.F(T0 / self.N, X0[-1], U0[k], d)).ravel())
        X0 = np.array(X0)
        v, opti = self._v, self.opti
        opti.set_value(v["p_x"], x_init)
        opti.set_value(v["p_d"], d)
        opti.set_value(v["p_ss"], x_ss)
        opti.set_initial(v["Tn"], T0 / v["ts"])
        opti.set_initial(v["Xn"], (X0 / self.xs).T)
        opti.set_initial(v["Un"], (U0 / self.a.u_hat).T)
        try:
            sol = opti.solve()
            stats = sol.stats()
            val = sol.value
        except RuntimeError:
            stats = opti.stats()
            val = opti.debug.value
        status = stats.get("return_status", "unknown")
        T = float(val(v["Tn"])) * v["ts"]
        X = (np.asarray(val(v["Xn"])).reshape(self.nx, -1).T) * self.xs
        U = np.asarray(val(v["Un"])).reshape(self.nu, -1).T * self.a.u_hat
        term, viol = self._verify(x_init, T, U, d, x_ss)
        ok = status in IPOPT_OK and term <= self.terminal_tol and viol <= self.path_tol
        return OCPResult(T=T, t=np.linspace(0.0, T, self.N + 1), x=X, u=U, status=status, success=ok,
                         terminal_error=term, max_constraint_violation=viol,
                         iterations=int(stats.get("iter_count", 0)), solve_time=time.perf_counter() - t0)

    def _verify(self, x_init, T, U, d, x_ss):
        durations = np.full(self.N, T / self.N)
        if self.model == "abstract":
            _, Xs = simulate_lti(self.am.A, self.am.B, self.am.E, x_init, durations, U, d, n_per_arc=1)
            Y, viol = Xs, float(max(0.0, np.max(np.abs(Xs[:, 0])) / self.a.x0_hat - 1.0))
        else:
            _, Xs = self.cvodes(x_init, durations, U, d)
            Y = np.asarray(self.y.map(Xs.shape[0])(Xs.T)).T
            viol = float(max(0.0, np.max(np.hypot(Xs[:, 0], Xs[:, 1])) / self.pars.I_max - 1.0))
        dev = np.abs(Y[-1] - x_ss)
        if self.target == "band":
            dev = np.maximum(dev - self.halfwidth, 0.0)
        return float(np.max(dev / self.ranges)), viol


def solve_direct_ocp(pars: DrivePars, x_init, x3_ref: float, d: float = 0.0, model: str = "abstract",
                     target: str = "band", N: int = 100, raise_on_failure: bool = True, **kwargs) -> OCPResult:
    """Build a :class:`DirectOCP` and solve it once (raises :class:`SolverError` unless verified)."""
    res = DirectOCP(pars, model=model, N=N, target=target, **kwargs).solve(x_init, x3_ref, d)
    if raise_on_failure and not res.success:
        raise SolverError("direct OCP did not converge to a verified solution", status=res.status,
                          residual=max(res.terminal_error, res.max_constraint_violation))
    return res
