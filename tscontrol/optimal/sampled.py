"""The sampled-time limit: the fewest zero-order-hold samples ``N*`` to reach the target.

For the abstract model sampled at ``h`` (exact ZOH, any ``u_k`` in ``[-u_hat, u_hat]``)
reaching the target in ``N`` samples is a linear feasibility problem::

    x_N = Ad^N x_0 + sum_k Ad^(N-1-k) (Bd u_k + Ed d)   in the target box (or = x_ss)
    |x0_k| <= x0_hat,  k = 1..N    (x0 is linear between samples: exact)
    |u_k| <= u_hat

solved by HiGHS (``highspy``); ``N*`` is found by doubling and bisection on ``N``.  The point
target is imposed on ``(x0, x2, x3)`` (``x1`` follows from the invariant of eq. (11)).  No
sampled controller with this period reaches the target sooner, and ``N* h >= T_STPM`` (a
sampled control is one admissible continuous one).

The LPs are not rebuilt per ``N``.  One HiGHS model per horizon (``64 2^k`` samples) and kind
is kept per solver, its inputs indexed from the end so that ``N`` changes only bounds and
right-hand sides, and every bisection step starts the dual simplex from the last basis; a
case's first band or point LP starts from the geometric guess
(:func:`tscontrol.optimal.stpm.geometric_guesses`) sampled onto it.  Each case starts afresh,
so a result does not depend on the cases solved before it, and a solver serves one case at a
time (a lock: threads may share it).

Feasibility is monotone in ``N`` for the point target (``x_ss`` is an equilibrium).  For the
band, reaching the box at ``N`` does not imply reaching it at ``N + 1`` in general, so after
the bisection the ``n_check`` values below ``N*`` are confirmed infeasible as well.

The settle target (:meth:`SampledLimit.settle_bracket`) is bracketed by two LPs over
``N + M`` samples: in the band at the samples ``N .. N + M`` (lower bound: staying ``M``
samples is necessary to stay for good), and the same ending on ``x_ss`` (upper bound,
admissible: from the equilibrium ``x_ss`` the state stays for good with ``u = 0``).  The
upper LP is monotone in ``N`` (append one hold sample at the equilibrium); the lower one
is guarded like the band target.  ``M = 120`` by default: about the longest time to band
of a large step (``N* <= ~140`` samples on Table 1), so the state is held in the band
for at least as long as it took to get there; ``docs/references.md`` shows how the bracket
tightens with ``M``.
"""

from __future__ import annotations

import threading
import time

import highspy
import numpy as np

from tscontrol.errors import InputError, SolverError
from tscontrol.models.abstract import abstract_model
from tscontrol.optimal.result import SampledLimitResult, SettleBracketResult
from tscontrol.optimal.stpm import check_abstract_case, geometric_guesses, state_ranges
from tscontrol.params import DrivePars
from tscontrol.targets import BAND_FRACTION, band_halfwidth

#: Default number of samples the settle bracket holds the state in the band.
SETTLE_M = 120
#: Smallest horizon (samples) a kept HiGHS model is built for; it is built again, twice as long, when
#: a longer horizon is asked for.
MODEL_MIN_HORIZON = 64
#: Kept HiGHS models per solver (horizons and settle ``M`` values), the oldest dropped beyond it.
MODEL_CACHE_SIZE = 32
#: Grid of the geometric guess a case's first band or point LP starts from (``geometric_guesses``'s
#: ``n_grid``; 8 was about 10 % faster per solve than its default 16, with the same N*).
GUESS_GRID = 8

_INF = highspy.kHighsInf
_OPTIMAL, _INFEASIBLE = highspy.HighsModelStatus.kOptimal, highspy.HighsModelStatus.kInfeasible


class _Model:
    """One feasibility LP (zero objective) kept in a HiGHS model between solves.

    ``row_lo <= A z <= row_hi``, ``col_lo <= z <= col_hi``: the matrix ``A`` (scipy COO parts)
    is passed once; :meth:`solve` changes only the bounds named and runs HiGHS's dual simplex
    from the last basis (any basis is dual feasible with a zero objective, so a warm start is
    exact).  :meth:`reset` drops the basis (every case starts from scratch, so a result does not
    depend on the cases solved before it).  If the simplex cannot decide, it is run again from
    scratch and then with the interior point method before ``SolverError`` is raised.
    """

    def __init__(self, n_col, n_row, rows, cols, vals, row_lo, row_hi):
        self.n_col, self.n_row = int(n_col), int(n_row)
        order = np.lexsort((rows, cols))  # column-wise, as HiGHS stores it
        rows, cols, vals = rows[order], cols[order], vals[order]
        lp = highspy.HighsLp()
        lp.num_col_, lp.num_row_ = self.n_col, self.n_row
        lp.col_cost_ = np.zeros(self.n_col)
        lp.col_lower_, lp.col_upper_ = np.zeros(self.n_col), np.zeros(self.n_col)
        lp.row_lower_, lp.row_upper_ = np.asarray(row_lo, float), np.asarray(row_hi, float)
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = np.searchsorted(cols, np.arange(self.n_col + 1)).astype(np.int32)
        lp.a_matrix_.index_ = rows.astype(np.int32)
        lp.a_matrix_.value_ = np.asarray(vals, float)
        self.highs = h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        # no presolve: it would run again at every solve and discard the basis the next solve
        # starts from (measured: 0-4 dual simplex iterations per bisection step instead of ~100)
        h.setOptionValue("presolve", "off")
        # devex pricing: the dual steepest edge weights of a given start basis cost one solve per row
        h.setOptionValue("simplex_dual_edge_weight_strategy", 1)
        h.passModel(lp)
        self._col_lo, self._col_hi = np.zeros(self.n_col), np.zeros(self.n_col)  # as passed to HiGHS
        self._cold = True

    def reset(self):
        self.highs.clearSolver()
        self._cold = True

    def solve(self, col_lo, col_hi, row_idx=None, row_lo=None, row_hi=None, what="LP", basis=None):
        """The solution ``z`` (array), or None if the LP is infeasible (``what`` names it in errors).

        ``basis`` (a callable returning the column and row statuses, lists of
        ``highspy.HighsBasisStatus``) is the start after :meth:`reset`; later solves start from
        the last basis.
        """
        h = self.highs
        col_lo, col_hi = np.asarray(col_lo, float), np.asarray(col_hi, float)
        changed = np.flatnonzero((col_lo != self._col_lo) | (col_hi != self._col_hi)).astype(np.int32)
        if changed.size:  # only the bounds that changed (a bisection step changes a few)
            h.changeColsBounds(changed.size, changed, col_lo[changed], col_hi[changed])
            self._col_lo, self._col_hi = col_lo, col_hi
        if row_idx is not None:
            row_idx = np.asarray(row_idx, dtype=np.int32)
            h.changeRowsBounds(row_idx.size, row_idx, np.asarray(row_lo, float), np.asarray(row_hi, float))
        if self._cold and basis is not None:
            start = highspy.HighsBasis()
            start.col_status, start.row_status = basis()
            start.valid = True
            if h.setBasis(start) != highspy.HighsStatus.kOk:  # not a basis HiGHS accepts: the slack basis
                h.clearSolver()
        self._cold = False
        h.run()
        status = h.getModelStatus()
        if status not in (_OPTIMAL, _INFEASIBLE):  # the simplex cannot decide: from scratch, then interior point
            for solver in ("simplex", "ipm"):
                h.clearSolver()
                h.setOptionValue("solver", solver)
                h.run()
                status = h.getModelStatus()
                if status in (_OPTIMAL, _INFEASIBLE):
                    break
            h.setOptionValue("solver", "choose")
        if status == _OPTIMAL:
            return np.asarray(h.getSolution().col_value)
        if status == _INFEASIBLE:
            return None
        raise SolverError(f"HiGHS failed on the {what}: {h.modelStatusToString(status)}", status=f"highs:{status.name}")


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
        self._lock = threading.Lock()  # one case at a time on the kept models (threads of one worker)
        self._models: dict = {}  # kept HiGHS models, keyed (target, horizon) or ("settle", entry horizon, M)

    def __getstate__(self):  # a HiGHS model (and a lock) is not picklable: a copy builds its own
        state = self.__dict__.copy()
        state["_models"] = {}
        del state["_lock"]
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def _keep(self, key, model) -> _Model:
        """Keep a new model; past ``MODEL_CACHE_SIZE`` the oldest is dropped (built again if needed:
        every case starts afresh, so a rebuilt model gives the same results)."""
        self._models[key] = model
        while len(self._models) > MODEL_CACHE_SIZE:
            del self._models[next(iter(self._models))]
        return model

    def _reset_models(self):
        """Drop every kept basis: each case starts from scratch (results independent of history)."""
        for m in self._models.values():
            m.reset()

    def _horizon(self, L):
        """The horizon a model for ``L`` samples is built for: the smallest ``MODEL_MIN_HORIZON 2^k >= L``
        (measured: sizing it from the case's hint instead, so that a search seldom changes model,
        was slower, the larger models costing more than the starts it saved)."""
        H = MODEL_MIN_HORIZON
        while H < L:
            H *= 2
        return H

    def _grow(self, N):
        while len(self._P) <= N:
            self._P.append(self.Ad @ self._P[-1])
            self._AB.append(self.Ad @ self._AB[-1])
            self._sumE.append(self._sumE[-1] + self._P[-2] @ self.Ed)

    def _settle_model(self, He, M) -> _Model:
        """The kept settle LP for up to ``He`` entry samples and ``M`` stay samples (:meth:`_settle_lp`).

        Variables ``z = [w (He), r (He), y_N .. y_{N+M} (4 each), v_N .. v_{N+M-1}]``.  The entry
        is condensed as in :meth:`_model` (``w_j = v_{N-1-j}``, running sums ``r_j`` for ``x0``): the
        4 rows ``y_N - sum_j As^j Bs w_j`` equal ``As^N y_0``, so ``N`` changes only bounds and
        those 4 right-hand sides.  The stay is in state-space form, rows ``y_{k+1} - As y_k - Bs v_k``
        (the band and the end condition are bounds).  Both LPs of the bracket share the model.
        """
        key = ("settle", He, M)
        m = self._models.get(key)
        if m is None:
            self._grow(He)
            j, c4, i = np.arange(He), np.arange(4), np.arange(M)
            Y = 2 * He  # first column of the stay states
            V = Y + 4 * (M + 1)  # first column of the stay inputs
            # chain rows j: r_j - w_j - r_{j+1} = 0
            rows, cols, vals = [j, j, j[:-1]], [He + j, j, He + j[1:]], [np.ones(He), -np.ones(He), -np.ones(He - 1)]
            # coupling rows He + c: y_N - sum_j (As^j Bs) w_j, with As^j Bs = Ad^j Bd u_hat / hw
            G = np.column_stack(self._AB[:He]) * (self.a.u_hat / self.halfwidth[:, None])  # (4, He)
            rows += [He + c4, He + np.repeat(c4, He)]
            cols += [Y + c4, np.tile(j, 4)]
            vals += [np.ones(4), -G.ravel()]
            # stay rows: y_{k+1} - As y_k - Bs v_k (row c of step i, column c' of y_{N+i})
            r = He + 4 + 4 * i[:, None] + c4[None, :]
            y = Y + 4 * i[:, None] + c4[None, :]
            rows += [r.ravel(), np.repeat(r, 4, axis=1).ravel(), r.ravel()]
            cols += [(y + 4).ravel(), np.tile(y, (1, 4)).ravel(), np.repeat(V + i, 4)]
            vals += [np.ones(4 * M), np.tile(-self._As.ravel(), M), np.tile(-self._Bs, M)]
            rows, cols, vals = (np.concatenate(x) for x in (rows, cols, vals))
            keep = vals != 0.0
            n_row = He + 4 + 4 * M
            m = self._keep(key, _Model(V + M, n_row, rows[keep], cols[keep], vals[keep],
                                       np.zeros(n_row), np.zeros(n_row)))
        return m

    def _settle_lp(self, N, M, x_init, d, x_ss, end):
        """Feasibility LP of the settle bracket (``end``: the upper LP); scaled ``u`` (N+M,) or None.

        Samples ``k = N .. N+M`` in the band, ``|x0_k| <= x0_hat`` at ``k = 1 .. N+M``,
        ``|u_k| <= u_hat``; with ``end``, ``x_{N+M} = x_ss`` on ``(x0, x2, x3)``.  In the
        deviation ``x_k = x_ss + hw * y_k`` (the band is ``|y| <= 1``; ``x_ss`` is an equilibrium
        with ``u = 0``, so ``y_{k+1} = As y_k + Bs v_k``), built from the ZOH step ``Ad, Bd, Ed``
        of this solver: the entry condensed, the stay samples as variables
        (:meth:`_settle_model`, one kept HiGHS model per entry horizon and ``M``).
        """
        a = self.a
        hw = self.halfwidth
        if N == 0 and np.any(np.abs(x_init - x_ss) > hw):
            return None
        lo0, hi0 = (-a.x0_hat - x_ss[0]) / hw[0], (a.x0_hat - x_ss[0]) / hw[0]  # |x0| <= x0_hat in y
        lo = np.full((M + 1, 4), -1.0)  # samples N .. N+M: the band and the x0 limit
        hi = np.full((M + 1, 4), 1.0)
        lo[:, 0], hi[:, 0] = np.maximum(lo0, -1.0), np.minimum(hi0, 1.0)
        if end:
            lo[-1, [0, 2, 3]] = hi[-1, [0, 2, 3]] = 0.0
        if N == 0:
            lo[0], hi[0] = -np.inf, np.inf  # sample 0 is the initial state (the coupling rows fix it)
        if np.any(lo > hi):
            return None
        He = self._horizon(max(N, 1))
        m = self._settle_model(He, M)
        self._grow(N)
        y0 = (x_init - x_ss) / hw
        off = (self.Ad @ x_ss + self.Ed * d - x_ss) / hw  # rounding only: x_ss is an equilibrium
        b0 = self._Bs[0]  # x0 step in y per unit v (As's first row is [1, 0, 0, 0])
        Y = 2 * He
        col_lo, col_hi = np.zeros(m.n_col), np.zeros(m.n_col)
        col_lo[:N], col_hi[:N] = -1.0, 1.0
        col_lo[He:He + N], col_hi[He:He + N] = (lo0 - y0[0]) / b0, (hi0 - y0[0]) / b0
        col_lo[Y:Y + 4 * (M + 1)] = np.where(np.isinf(lo), -_INF, lo).ravel()
        col_hi[Y:Y + 4 * (M + 1)] = np.where(np.isinf(hi), _INF, hi).ravel()
        col_lo[Y + 4 * (M + 1):], col_hi[Y + 4 * (M + 1):] = -1.0, 1.0
        if N >= 1:  # y_N's free response, the offset of the first step carried along
            rhs, first = (self._P[N] @ (x_init - x_ss) + self._P[N - 1] @ (off * hw)) / hw, np.zeros(4)
        else:
            rhs, first = y0, off
        b = np.concatenate([rhs, first])
        z = m.solve(col_lo, col_hi, np.concatenate([He + np.arange(4), He + 4 + np.arange(4)]), b, b,
                    what=f"N={N}, M={M} settle LP")
        return None if z is None else np.concatenate([z[N - 1::-1] if N else np.zeros(0), z[Y + 4 * (M + 1):]])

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
        with self._lock:
            return self._settle_bracket(x_init, x3_ref, d, M, N_hint)

    def _settle_bracket(self, x_init, x3_ref, d, M, N_hint) -> SettleBracketResult:
        t0 = time.perf_counter()
        if int(M) != M or M < 1:
            raise InputError(f"M must be an integer >= 1, got {M!r}")
        M = int(M)
        x_init = check_abstract_case(self.pars, x_init, x3_ref, d, "settle", self.band)
        x_ss = self.am.x_ss(x3_ref, d)
        self._reset_models()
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
        # the upper LP is the lower one with the end condition: its solution at N_up is feasible for both
        reused = N_up not in cache[False]
        cache[False].setdefault(N_up, cache[True][N_up])
        N_lo = 0 if low(0) is not None else self._fewest(low, N_up, lo=0, guard=True)
        N_lo = min(N_lo, N_up)

        def traj(u):
            # x_{k+1} = (Ad x_k + Bd u_k) + Ed d, the same operations in the same order as one step
            # at a time, the input and load terms computed for all samples at once
            bu, ed = u[:, None] * self.Bd[None, :], self.Ed * d
            x = np.empty((len(u) + 1, 4))
            x[0] = x_init
            Ad = self.Ad
            for k in range(len(u)):
                x[k + 1] = Ad @ x[k] + bu[k] + ed
            return x

        u_up, u_lo = up(N_up) * self.a.u_hat, low(N_lo) * self.a.u_hat
        return SettleBracketResult(
            N_lower=int(N_lo), N_upper=int(N_up), h=self.h, M=M, u_lower=u_lo, x_lower=traj(u_lo),
            u_upper=u_up, x_upper=traj(u_up), status="Optimal", n_lp=len(cache[True]) + len(cache[False]) - reused,
            solve_time=time.perf_counter() - t0,
        )

    def _model(self, target, H) -> _Model:
        """The kept ``H``-sample LP of the band or point target, indexed from the end (:meth:`_lp`).

        Variables ``z = [w (H), r (H)]``: ``w_j = u_{N-1-j} / u_hat`` (``j`` samples before the
        end, so the final state's coefficients ``Ad^j Bd`` do not depend on ``N``) and the sums
        ``r_j = w_j + r_{j+1}`` (``x0`` after sample ``N-1-j`` is ``x0_0 + c r_j``).  An
        ``N``-sample LP fixes ``w_j = r_j = 0`` for ``j >= N``; the final-state rows come last.
        """
        key = (target, H)
        m = self._models.get(key)
        if m is None:
            a = self.a
            self._grow(H)
            j = np.arange(H)
            # chain rows j: r_j - w_j - r_{j+1} = 0
            rows = [j, j, j[:-1]]
            cols = [H + j, j, H + j[1:]]
            vals = [np.ones(H), -np.ones(H), -np.ones(H - 1)]
            out = [0, 2, 3] if target == "point" else [0, 1, 2, 3]
            G = np.column_stack(self._AB[:H]) * a.u_hat  # (4, H), column j: Ad^j Bd u_hat
            Gs = G[out] / self.ranges[out, None]
            rows.append(H + np.repeat(np.arange(len(out)), H))
            cols.append(np.tile(j, len(out)))
            vals.append(Gs.ravel())
            rows, cols, vals = (np.concatenate(x) for x in (rows, cols, vals))
            n_row = H + len(out)
            m = self._keep(key, _Model(2 * H, n_row, rows, cols, vals, np.zeros(n_row), np.zeros(n_row)))
        return m

    def _guess_basis(self, N, H, n_out, x_init, x3_ref, d):
        """The start of a case's first LP: the geometric guess sampled onto its ``N`` samples.

        A sample on a ramp (``u = +-u_hat``) has its ``w_j`` nonbasic at that bound and its
        sum ``r_j`` basic; a sample on a hold (``u = 0`` on the torque limit) the reverse, ``r_j``
        at the bound of that limit.  Past ``N`` every ``r_j`` is basic; the final-state rows'
        slacks are basic.  Any such basis is nonsingular (the chain rows are triangular in it).
        """
        B, Lo, Up = highspy.HighsBasisStatus.kBasic, highspy.HighsBasisStatus.kLower, highspy.HighsBasisStatus.kUpper
        sgn, dt = geometric_guesses(self.pars, x_init, x3_ref, d, n_grid=GUESS_GRID)[0][:2]
        dt = np.asarray(dt, float)
        u = np.array([sgn, 0.0, -sgn, 0.0, sgn])
        limit = np.array([0.0, sgn, 0.0, -sgn, 0.0])  # the torque limit a hold sits on
        t = (np.arange(N) + 0.5) * (np.sum(dt) / N if np.sum(dt) > 0 else 1.0)  # the guess stretched onto N samples
        arc = np.minimum(np.searchsorted(np.cumsum(dt), t), 4)[::-1]  # by j = N-1-k
        w = [Lo] * H
        r = [B] * H
        for j, i in enumerate(arc):
            if u[i] != 0.0:
                w[j] = Up if u[i] > 0 else Lo
            else:
                w[j], r[j] = B, Up if limit[i] > 0 else Lo
        return w + r, [Lo] * H + [B] * n_out

    def _lp(self, N, x_init, d, x_ss, target, x3_ref=None):
        """Feasibility LP for ``N`` samples; returns the scaled ``u`` (N,) or None."""
        a = self.a
        self._grow(N)
        c = self.h * a.u_hat / a.tau0  # x0 step per sample at full actuation
        H = self._horizon(N)
        m = self._model(target, H)
        free = self._P[N] @ x_init + self._sumE[N] * d
        s_lo = (-a.x0_hat - x_init[0]) / c
        s_hi = (a.x0_hat - x_init[0]) / c
        col_lo, col_hi = np.zeros(2 * H), np.zeros(2 * H)
        col_lo[:N], col_hi[:N] = -1.0, 1.0
        col_lo[H:H + N], col_hi[H:H + N] = s_lo, s_hi
        if target == "point":
            rows = [0, 2, 3]
            lo = hi = (x_ss[rows] - free[rows]) / self.ranges[rows]
        else:
            hw = self.halfwidth / self.ranges
            e = (x_ss - free) / self.ranges
            lo, hi = e - hw, e + hw
        z = m.solve(col_lo, col_hi, H + np.arange(len(lo)), lo, hi, what=f"N={N} feasibility LP",
                    basis=None if x3_ref is None else lambda: self._guess_basis(N, H, len(lo), x_init, x3_ref, d))
        return None if z is None else z[N - 1::-1]

    def solve(self, x_init, x3_ref: float, d: float = 0.0, target: str = "band", N_hint: int | None = None) -> SampledLimitResult:
        """``N*`` from ``x_init`` to the target around ``x_ss(x3_ref, d)`` (see the module docstring).

        ``N_hint`` (e.g. ``ceil(T_STPM / h)``) only changes where the search starts: the
        bracket ``N*-1`` infeasible / ``N*`` feasible is always certified by HiGHS.  Without
        one, the search starts at the duration of the geometric expansion / rollback /
        contraction guess of :func:`tscontrol.optimal.stpm.geometric_guesses`.
        """
        with self._lock:
            return self._solve(x_init, x3_ref, d, target, N_hint)

    def _solve(self, x_init, x3_ref, d, target, N_hint) -> SampledLimitResult:
        t0 = time.perf_counter()
        if target == "settle":
            raise InputError("the settle target is bracketed by SampledLimit.settle_bracket (or sampled_limit)")
        x_init = check_abstract_case(self.pars, x_init, x3_ref, d, target, self.band)
        x_ss = self.am.x_ss(x3_ref, d)
        self._reset_models()
        dev = np.abs(x_init - x_ss)
        if target == "band" and np.all(dev <= self.halfwidth) or target == "point" and np.all(dev[[0, 2, 3]] <= 1e-12):
            return SampledLimitResult(0, self.h, 0.0, np.zeros(0), x_init[None, :], "Optimal", target, 0, time.perf_counter() - t0)
        if not N_hint:
            N_hint = max(1, int(np.ceil(np.sum(geometric_guesses(self.pars, x_init, x3_ref, d)[0][1]) / self.h)))
        feasible = {}

        def lp(N):
            if N not in feasible:
                feasible[N] = self._lp(N, x_init, d, x_ss, target, x3_ref)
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
