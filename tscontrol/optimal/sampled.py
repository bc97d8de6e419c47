"""The sampled-time limit: the fewest zero-order-hold samples ``N*`` to reach the target.

For the abstract model sampled at ``h`` (exact ZOH, any ``u_k`` in ``[-u_hat, u_hat]``)
reaching the target in ``N`` samples is a linear feasibility problem::

    x_N = Ad^N x_0 + sum_k Ad^(N-1-k) (Bd u_k + Ed d)   in the target box (or = x_ss)
    |x0_k| <= x0_hat,  k = 1..N    (x0 is linear between samples: exact)
    |u_k| <= u_hat

solved by scipy's HiGHS (``linprog(method="highs")``); ``N*`` is found by doubling and
bisection on ``N``.  The point target is imposed on ``(x0, x2, x3)`` (``x1`` follows from
the invariant of eq. (11)).  No sampled controller with this period reaches the target
sooner, and ``N* h >= T_STPM`` (a sampled control is one admissible continuous one).

Feasibility is monotone in ``N`` for the point target (``x_ss`` is an equilibrium).  For the
band, reaching the box at ``N`` does not imply reaching it at ``N + 1`` in general, so after
the bisection the ``n_check`` values below ``N*`` are confirmed infeasible as well.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from tscontrol.errors import InputError, SolverError
from tscontrol.models.abstract import abstract_model
from tscontrol.optimal.result import SampledLimitResult
from tscontrol.optimal.stpm import check_abstract_case, geometric_guesses, state_ranges
from tscontrol.params import DrivePars
from tscontrol.targets import band_halfwidth


class SampledLimit:
    """Reusable sampled-time-limit solver for one parameter set and period.

    Parameters
    ----------
    pars : DrivePars
    h : float, optional
        Sampling period [s] (default ``pars.h``).
    N_max : int
        Largest number of samples searched (default: 0.2 s worth).
    n_check : int
        Extra values below ``N*`` confirmed infeasible (band target).
    """

    def __init__(self, pars: DrivePars, h: float | None = None, N_max: int | None = None, n_check: int = 2):
        self.pars, self.a = pars, pars.abstract
        self.h = float(pars.h if h is None else h)
        if not self.h > 0:
            raise InputError(f"sampling period must be > 0, got {h!r}")
        self.am = abstract_model(pars)
        self.Ad, self.Bd, self.Ed = self.am.discretise(self.h)
        self.N_max = int(N_max or np.ceil(0.2 / self.h))
        self.n_check = int(n_check)
        self.ranges = state_ranges(pars)
        self.halfwidth = band_halfwidth(pars)
        # powers Ad^j Bd and sums of Ad^j Ed, grown on demand
        self._AB = [self.Bd.copy()]
        self._P = [np.eye(4)]
        self._sumE = [np.zeros(4)]

    def _grow(self, N):
        while len(self._P) <= N:
            self._P.append(self.Ad @ self._P[-1])
            self._AB.append(self.Ad @ self._AB[-1])
            self._sumE.append(self._sumE[-1] + self._P[-2] @ self.Ed)

    def _lp(self, N, x_init, d, x_ss, target):
        """Feasibility LP for ``N`` samples; returns the scaled ``u`` (N,) or None."""
        a = self.a
        self._grow(N)
        G = np.column_stack([self._AB[N - 1 - j] for j in range(N)]) * a.u_hat  # (4, N)
        free = self._P[N] @ x_init + self._sumE[N] * d
        c = self.h * a.u_hat / a.tau0  # x0 step per sample at full actuation
        # x0_k = x0_0 + c * cumsum(v): lower-triangular, written sparsely with the cumulative sums as variables
        # variables z = [v (N), s (N)] with s_k = s_{k-1} + v_k, bounds on s from the x0 limit
        eye = sp.eye(N, format="csr")
        low = sp.eye(N, k=-1, format="csr")
        A_eq = [sp.hstack([-eye, eye - low])]
        b_eq = [np.zeros(N)]
        s_lo = (-a.x0_hat - x_init[0]) / c
        s_hi = (a.x0_hat - x_init[0]) / c
        bounds = [(-1.0, 1.0)] * N + [(s_lo, s_hi)] * N
        if target == "point":
            rows = [0, 2, 3]
            Gs = G[rows] / self.ranges[rows, None]
            A_eq.append(sp.hstack([sp.csr_matrix(Gs), sp.csr_matrix((3, N))]))
            b_eq.append((x_ss[rows] - free[rows]) / self.ranges[rows])
            A_ub, b_ub = None, None
        else:
            hw = self.halfwidth / self.ranges
            Gs = G / self.ranges[:, None]
            A_ub = sp.vstack([sp.hstack([sp.csr_matrix(Gs), sp.csr_matrix((4, N))]),
                              sp.hstack([sp.csr_matrix(-Gs), sp.csr_matrix((4, N))])])
            e = (x_ss - free) / self.ranges
            b_ub = np.concatenate([e + hw, -(e - hw)])
        r = linprog(
            np.zeros(2 * N), A_ub=A_ub, b_ub=b_ub, A_eq=sp.vstack(A_eq), b_eq=np.concatenate(b_eq),
            bounds=bounds, method="highs",
        )
        if r.status == 0:
            return r.x[:N]
        if r.status == 2:
            return None
        raise SolverError(f"HiGHS failed on the N={N} feasibility LP: {r.message}", status=f"highs:{r.status}")

    def solve(self, x_init, x3_ref: float, d: float = 0.0, target: str = "band", N_hint: int | None = None) -> SampledLimitResult:
        """``N*`` from ``x_init`` to the target around ``x_ss(x3_ref, d)`` (see the module docstring).

        ``N_hint`` (e.g. ``ceil(T_STPM / h)``) only changes where the search starts: the
        bracket ``N*-1`` infeasible / ``N*`` feasible is always certified by HiGHS.  Without
        one, the search starts at the duration of the geometric expansion / rollback /
        contraction guess of :func:`tscontrol.optimal.stpm.geometric_guesses`.
        """
        t0 = time.perf_counter()
        x_init = check_abstract_case(self.pars, x_init, x3_ref, d, target)
        x_ss = self.am.x_ss(x3_ref, d)
        dev = np.abs(x_init - x_ss)
        if target == "band" and np.all(dev <= self.halfwidth) or target == "point" and np.all(dev[[0, 2, 3]] <= 1e-12):
            return SampledLimitResult(0, self.h, 0.0, np.zeros(0), x_init[None, :], "Optimal", target, 0, time.perf_counter() - t0)
        if not N_hint:
            N_hint = max(1, int(np.ceil(np.sum(geometric_guesses(self.pars, x_init, x3_ref, d)[0][1]) / self.h)))
        feasible = {}

        def lp(N):
            if N not in feasible:
                feasible[N] = self._lp(N, x_init, d, x_ss, target)
            return feasible[N]

        # bracket: lo infeasible (0 always is), hi feasible; grow from 1 or from the hint
        lo, hi = 0, max(1, int(N_hint or 1))
        if N_hint and lp(hi) is not None:
            step = 1
            while hi - step > 0 and lp(hi - step) is not None:
                hi -= step
                step *= 2
            lo = max(hi - step, 0)
        else:
            step = 1
            while lp(hi) is None:
                if hi >= self.N_max:
                    raise SolverError(
                        f"target not reached within N_max={self.N_max} samples ({self.N_max * self.h:.3g} s)",
                        status="Infeasible up to N_max",
                    )
                lo, hi = hi, min(hi + step, self.N_max)
                step *= 2
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if lp(mid) is None:
                lo = mid
            else:
                hi = mid
        if target == "band":  # guard against non-monotone feasibility just below N*
            for N in range(hi - 2, max(hi - 2 - self.n_check, 0), -1):
                if lp(N) is not None:
                    hi = N
        sol = lp(hi)
        n_lp = len(feasible)
        u = sol * self.a.u_hat
        x = [x_init]
        for uk in u:
            x.append(self.Ad @ x[-1] + self.Bd * uk + self.Ed * d)
        return SampledLimitResult(
            N=int(hi), h=self.h, T=hi * self.h, u=u, x=np.array(x), status="Optimal", target=target,
            n_lp=n_lp, solve_time=time.perf_counter() - t0,
        )


_CACHE: dict = {}


def sampled_limit(pars: DrivePars, x_init, x3_ref: float, d: float = 0.0, target: str = "band", h: float | None = None,
                  N_hint: int | None = None) -> SampledLimitResult:
    """``N*``: the fewest ZOH samples of period ``h`` (default ``pars.h``) to reach the target.

    Uses a cached :class:`SampledLimit` per ``(pars, h)``.
    """
    key = (pars, h)
    solver = _CACHE.get(key)
    if solver is None:
        solver = _CACHE[key] = SampledLimit(pars, h)
    return solver.solve(x_init, x3_ref, d, target, N_hint=N_hint)
