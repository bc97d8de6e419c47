"""The sampled limits as built before the kept HiGHS models: every LP rebuilt per ``N`` and solved
by ``scipy.optimize.linprog(method="highs")``.

The straightforward construction that :mod:`tscontrol.optimal.sampled` must agree with
(``tests/test_sampled_models.py``: the same ``N*`` and settle brackets), and the "old" side of
``benchmarks/bench_sampled.py``.  Kept as it was; not part of the package.
"""
from __future__ import annotations

import time
from collections import OrderedDict

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from tscontrol.errors import InputError, SolverError
from tscontrol.models.abstract import abstract_model
from tscontrol.optimal.result import SampledLimitResult, SettleBracketResult
from tscontrol.optimal.stpm import check_abstract_case, geometric_guesses, state_ranges
from tscontrol.params import DrivePars
from tscontrol.targets import BAND_FRACTION, band_halfwidth

#: Default number of samples the settle bracket holds the state in the band.
SETTLE_M = 120
#: Constraint matrices kept per solver (keyed by the LP's shape: target and N, or N and M).
LP_CACHE_SIZE = 256


class _LP:
    """One feasibility LP shape ``A_ub z <= b_ub``, ``A_eq z = b_eq``, ``lb <= z <= ub`` (zero
    objective): the constraint matrices are built once per shape and reused for every right-hand
    side and bound; :meth:`solve` calls ``scipy.optimize.linprog(method="highs" | "highs-ipm")``.
    """

    def __init__(self, n, A_ub, A_eq):
        self.n = int(n)
        self.A_ub, self.A_eq = A_ub, A_eq
        self.n_ub = 0 if A_ub is None else A_ub.shape[0]

    def solve(self, b_ub, b_eq, lb, ub, method="highs"):
        r = linprog(np.zeros(self.n), A_ub=self.A_ub, b_ub=b_ub, A_eq=self.A_eq, b_eq=b_eq,
                    bounds=list(zip(lb, ub)), method=method)
        return r.status, r.x, r.message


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
        Extra values below ``N*`` confirmed infeasible (band target, settle lower bound).
    band : float
        Band half-width as a fraction of each natural range (default 1 %).
    """

    def __init__(self, pars: DrivePars, h: float | None = None, N_max: int | None = None, n_check: int = 2,
                 band: float = BAND_FRACTION):
        self.pars, self.a = pars, pars.abstract
        self.h = float(pars.h if h is None else h)
        if not self.h > 0:
            raise InputError(f"sampling period must be > 0, got {h!r}")
        self.am = abstract_model(pars)
        self.Ad, self.Bd, self.Ed = self.am.discretise(self.h)
        self.N_max = int(N_max or np.ceil(0.2 / self.h))
        self.n_check = int(n_check)
        self.ranges = state_ranges(pars)
        self.band = band
        self.halfwidth = band_halfwidth(pars, band)
        # powers Ad^j Bd and sums of Ad^j Ed, grown on demand
        self._AB = [self.Bd.copy()]
        self._P = [np.eye(4)]
        self._sumE = [np.zeros(4)]
        hw = self.halfwidth  # the settle LPs' deviation coordinates (scaled by the half-width)
        self._As = self.Ad * (hw[None, :] / hw[:, None])
        self._Bs = self.Bd * self.a.u_hat / hw
        self._lps: OrderedDict = OrderedDict()

    def _cached(self, key, build):
        """The :class:`_LP` of one shape, built once per solver (the least recently used dropped)."""
        lp = self._lps.get(key)
        if lp is None:
            lp = self._lps[key] = build()
            while len(self._lps) > LP_CACHE_SIZE:
                self._lps.popitem(last=False)
        else:
            self._lps.move_to_end(key)
        return lp

    def _grow(self, N):
        while len(self._P) <= N:
            self._P.append(self.Ad @ self._P[-1])
            self._AB.append(self.Ad @ self._AB[-1])
            self._sumE.append(self._sumE[-1] + self._P[-2] @ self.Ed)

    def _settle_lp(self, N, M, x_init, d, x_ss, end):
        """Feasibility LP of the settle bracket (``end``: the upper LP); scaled ``u`` (N+M,) or None.

        Samples ``k = N .. N+M`` in the band, ``|x0_k| <= x0_hat`` at ``k = 1 .. N+M``,
        ``|u_k| <= u_hat``; with ``end``, ``x_{N+M} = x_ss`` on ``(x0, x2, x3)``.  Written in
        state-space form (the sampled states are variables, the ZOH step ``Ad, Bd, Ed``
        built once per solver is the only model data): sparse, so HiGHS solves the
        ``N + M``-sample problem in milliseconds, and the band is a set of variable bounds.
        """
        a = self.a
        L = N + M
        hw = self.halfwidth
        if N == 0 and np.any(np.abs(x_init - x_ss) > hw):
            return None
        # variables z = [v (L), y_1 .. y_L (4 L)]: u_k = u_hat v_k, x_k = x_ss + hw * y_k (the band is |y| <= 1;
        # x_ss is an equilibrium with u = 0, so the deviation obeys y_{k+1} = As y_k + Bs v_k exactly)
        As = self._As
        lp = self._cached(("settle", N, M), lambda: _LP(5 * L, None, sp.hstack([
            sp.kron(sp.eye(L), -self._Bs.reshape(4, 1)),
            sp.eye(4 * L) - sp.kron(sp.eye(L, k=-1), As),
        ], format="csr")))
        b_eq = np.zeros(4 * L)
        b_eq[:4] = As @ ((x_init - x_ss) / hw) + (self.Ad @ x_ss + self.Ed * d - x_ss) / hw
        lo = np.full((L, 4), -np.inf)
        hi = np.full((L, 4), np.inf)
        lo[:, 0], hi[:, 0] = (-a.x0_hat - x_ss[0]) / hw[0], (a.x0_hat - x_ss[0]) / hw[0]
        k0 = max(N, 1) - 1  # row of sample max(N, 1)
        lo[k0:] = np.maximum(lo[k0:], -1.0)
        hi[k0:] = np.minimum(hi[k0:], 1.0)
        if end:
            lo[-1, [0, 2, 3]] = hi[-1, [0, 2, 3]] = 0.0
        if np.any(lo > hi):
            return None
        lb = np.concatenate([np.full(L, -1.0), lo.ravel()])
        ub = np.concatenate([np.full(L, 1.0), hi.ravel()])
        for method in ("highs", "highs-ipm"):  # the dual simplex first; interior point if it cannot decide
            status, x, message = lp.solve(None, b_eq, lb, ub, method)
            if status in (0, 2):
                break
        if status == 0:
            return x[:L]
        if status == 2:
            return None
        raise SolverError(f"HiGHS failed on the N={N}, M={M} settle LP: {message}", status=f"highs:{status}")

    def _fewest(self, lp, N_hint, lo=0, guard=False, floor=-1, what="settle target"):
        """Fewest ``N`` with ``lp(N)`` feasible: grow from ``N_hint``, bisect; ``guard`` checks
        ``n_check`` values below (down to ``floor`` excluded) for non-monotone feasibility.
        ``lo`` is known infeasible (or -1 if nothing is known); ``what`` names the target in
        the error raised when nothing is feasible up to ``N_max``."""
        hi = min(max(lo + 1, int(N_hint or 1)), self.N_max)
        if lp(hi) is not None:
            step = 1
            while hi - step > lo and lp(hi - step) is not None:
                hi -= step
                step *= 2
            lo = max(hi - step, lo)
        else:
            step = 1
            while lp(hi) is None:
                if hi >= self.N_max:
                    raise SolverError(
                        f"{what} not reached within N_max={self.N_max} samples ({self.N_max * self.h:.3g} s)",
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
        if guard:
            for N in range(hi - 2, max(hi - 2 - self.n_check, floor), -1):
                if lp(N) is not None:
                    hi = N
        return hi

    def settle_bracket(self, x_init, x3_ref: float, d: float = 0.0, M: int = SETTLE_M,
                       N_hint: int | None = None) -> SettleBracketResult:
        """The sampled settle limit bracketed by two exact LPs (module docstring).

        Parameters
        ----------
        x_init : array (4,)
        x3_ref, d : float
            Reference and load torque [Nm].
        M : int
            Samples the state must stay in the band after ``N`` (default 120).
        N_hint : int, optional
            Where the upper search starts (e.g. ``ceil(T_settle / h)`` of the STPM); the
            bracket is certified either way.

        Raises
        ------
        InputError
            ``M < 1``.
        UnreachableReferenceError, InfeasibleTargetError
            As :meth:`solve` with the point target (the upper LP ends on ``x_ss``).
        SolverError
            No admissible input settles within ``N_max`` samples, or HiGHS failed.
        """
        t0 = time.perf_counter()
        if int(M) != M or M < 1:
            raise InputError(f"M must be an integer >= 1, got {M!r}")
        M = int(M)
        x_init = check_abstract_case(self.pars, x_init, x3_ref, d, "settle", self.band)
        x_ss = self.am.x_ss(x3_ref, d)
        cache = {True: {}, False: {}}

        def lp_of(end):
            def lp(N):
                if N < 0:
                    return None
                if N not in cache[end]:
                    cache[end][N] = self._settle_lp(N, M, x_init, d, x_ss, end)
                return cache[end][N]
            return lp

        up, low = lp_of(True), lp_of(False)
        if not N_hint:
            N_hint = max(1, int(np.ceil(np.sum(geometric_guesses(self.pars, x_init, x3_ref, d)[0][1]) / self.h)))
        N_up = 0 if up(0) is not None else self._fewest(up, N_hint, lo=0)
        N_lo = 0 if low(0) is not None else self._fewest(low, N_up, lo=0, guard=True)
        N_lo = min(N_lo, N_up)

        def traj(u):
            x = [x_init]
            for uk in u:
                x.append(self.Ad @ x[-1] + self.Bd * uk + self.Ed * d)
            return np.array(x)

        u_up, u_lo = up(N_up) * self.a.u_hat, low(N_lo) * self.a.u_hat
        return SettleBracketResult(
            N_lower=int(N_lo), N_upper=int(N_up), h=self.h, M=M, u_lower=u_lo, x_lower=traj(u_lo),
            u_upper=u_up, x_upper=traj(u_up), status="Optimal", n_lp=len(cache[True]) + len(cache[False]),
            solve_time=time.perf_counter() - t0,
        )

    def _lp_matrices(self, N, target) -> _LP:
        """The constraint matrices of the ``N``-sample LP (they depend on ``N`` and the target only).

        Variables ``z = [v (N), s (N)]``: ``u_k = u_hat v_k`` and the cumulative sums
        ``s_k = s_{k-1} + v_k`` (``x0_k = x0_0 + c s_k``, bounded by the x0 limit, sparse).
        """
        a = self.a
        G = np.column_stack([self._AB[N - 1 - j] for j in range(N)]) * a.u_hat  # (4, N)
        eye = sp.eye(N, format="csr")
        low = sp.eye(N, k=-1, format="csr")
        A_eq = [sp.hstack([-eye, eye - low])]
        if target == "point":
            rows = [0, 2, 3]
            Gs = G[rows] / self.ranges[rows, None]
            A_eq.append(sp.hstack([sp.csr_matrix(Gs), sp.csr_matrix((3, N))]))
            A_ub = None
        else:
            Gs = G / self.ranges[:, None]
            A_ub = sp.vstack([sp.hstack([sp.csr_matrix(Gs), sp.csr_matrix((4, N))]),
                              sp.hstack([sp.csr_matrix(-Gs), sp.csr_matrix((4, N))])])
        return _LP(2 * N, A_ub, sp.vstack(A_eq))

    def _lp(self, N, x_init, d, x_ss, target):
        """Feasibility LP for ``N`` samples; returns the scaled ``u`` (N,) or None."""
        a = self.a
        self._grow(N)
        c = self.h * a.u_hat / a.tau0  # x0 step per sample at full actuation
        lp = self._cached((target, N), lambda: self._lp_matrices(N, target))
        free = self._P[N] @ x_init + self._sumE[N] * d
        s_lo = (-a.x0_hat - x_init[0]) / c
        s_hi = (a.x0_hat - x_init[0]) / c
        lb = np.concatenate([np.full(N, -1.0), np.full(N, s_lo)])
        ub = np.concatenate([np.full(N, 1.0), np.full(N, s_hi)])
        if target == "point":
            rows = [0, 2, 3]
            b_eq = np.concatenate([np.zeros(N), (x_ss[rows] - free[rows]) / self.ranges[rows]])
            b_ub = None
        else:
            hw = self.halfwidth / self.ranges
            e = (x_ss - free) / self.ranges
            b_eq = np.zeros(N)
            b_ub = np.concatenate([e + hw, -(e - hw)])
        status, x, message = lp.solve(b_ub, b_eq, lb, ub)
        if status == 0:
            return x[:N]
        if status == 2:
            return None
        raise SolverError(f"HiGHS failed on the N={N} feasibility LP: {message}", status=f"highs:{status}")

    def solve(self, x_init, x3_ref: float, d: float = 0.0, target: str = "band", N_hint: int | None = None) -> SampledLimitResult:
        """``N*`` from ``x_init`` to the target around ``x_ss(x3_ref, d)`` (see the module docstring).

        ``N_hint`` (e.g. ``ceil(T_STPM / h)``) only changes where the search starts: the
        bracket ``N*-1`` infeasible / ``N*`` feasible is always certified by HiGHS.  Without
        one, the search starts at the duration of the geometric expansion / rollback /
        contraction guess of :func:`tscontrol.optimal.stpm.geometric_guesses`.
        """
        t0 = time.perf_counter()
        if target == "settle":
            raise InputError("the settle target is bracketed by SampledLimit.settle_bracket (or sampled_limit)")
        x_init = check_abstract_case(self.pars, x_init, x3_ref, d, target, self.band)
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

        # bracket: lo infeasible (0 always is), hi feasible; grow from 1 or from the hint; the
        # band target is guarded against non-monotone feasibility just below N*
        hi = self._fewest(lp, N_hint, 0, guard=target == "band", floor=0, what="target")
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
                  N_hint: int | None = None, band: float = BAND_FRACTION, M: int = SETTLE_M) -> SampledLimitResult:
    """``N*``: the fewest ZOH samples of period ``h`` (default ``pars.h``) to reach the target.

    Uses a cached :class:`SampledLimit` per ``(pars, h, band)``.  ``target="settle"`` returns
    the admissible (upper) value of :meth:`SampledLimit.settle_bracket` (``N``, ``u`` over
    ``N + M`` samples, ``x``) with the lower bound in ``N_lower`` / ``T_lower``.
    """
    key = (pars, h, band)
    solver = _CACHE.get(key)
    if solver is None:
        solver = _CACHE[key] = SampledLimit(pars, h, band=band)
    if target == "settle":
        b = solver.settle_bracket(x_init, x3_ref, d, M=M, N_hint=N_hint)
        return SampledLimitResult(
            N=b.N_upper, h=b.h, T=b.T_upper, u=b.u_upper, x=b.x_upper, status=b.status, target="settle",
            n_lp=b.n_lp, solve_time=b.solve_time, N_lower=b.N_lower, M=b.M,
        )
    return solver.solve(x_init, x3_ref, d, target, N_hint=N_hint)
