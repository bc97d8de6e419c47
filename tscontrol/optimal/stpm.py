"""Time-optimal reference solutions of the abstract two-mass system (STPM, section 3).

:class:`AbstractSTPM` builds the switching-time NLP of :mod:`tscontrol.optimal.switching`
once for the abstract model eq. (11) with its closed-form flow ``S`` (eq. (18)) as the arc
flow, so the problem has no discretisation error:

* arcs with the prescribed controls of eq. (26) extended by hold arcs,
  ``+-u_hat, 0, -+u_hat, 0, +-u_hat, ...`` (``n_arcs`` of them, default 7);
* ``|x0| <= x0_hat``: x0 is piecewise linear in time (``x0' = u/tau0``), so the bound
  holds on a whole arc iff it holds at its ends; the constraint is imposed at the arc
  ends only, exactly (and linear in the durations);
* target ``"point"``: ``x(T) = x_ss`` (eq. (14)), imposed on ``(x0, x2, x3)`` because
  ``x1 - k1 (x0 - sigma x3)`` is invariant; ``"band"``: the box of
  :func:`tscontrol.targets.band_halfwidth` around ``x_ss`` (eq. (22)); ``"settle"``: the
  least entry time into the band after which the state stays in it for good, certified by
  tail arcs that stay in the band and end on ``x_ss`` (:mod:`tscontrol.optimal.settle`,
  ``docs/references.md``).

Robust solving: each solve starts from geometric guesses (the expansion / hold /
rollback / hold / contraction pattern of section 3, both signs, hold times and turning
points from a vectorised grid over the closed form) and, when those disagree or fail,
from generic duration guesses.  Each start is solved by Ipopt, or (band and point,
``nlp_method="sqp"``) by SQP (CasADi's ``sqpmethod`` with qpOASES) and, where the SQP does not
converge or its solution does not verify, again by Ipopt from the same start.  Every solution
is re-simulated independently (matrix exponential by scipy, or ``solve_ivp``) and accepted only
within tolerance.  The settle NLP runs on Ipopt.
"""

from __future__ import annotations

import copy
import math
import time
from collections import OrderedDict

import casadi as ca
import numpy as np
from scipy.optimize import minimize

from tscontrol.errors import InfeasibleTargetError, InputError, SolverError
from tscontrol.models.abstract import abstract_model, closed_form_response
from tscontrol.optimal.flows import abstract_flow
from tscontrol.optimal.result import ZERO_ARC, STPMResult, control_label, merge_arcs
from tscontrol.optimal.settle import SettleProblem
from tscontrol.optimal.switching import SwitchingTimeProblem
from tscontrol.optimal.verify import sample_lti, simulate_ivp, simulate_lti
from tscontrol.params import DrivePars
from tscontrol.targets import BAND_FRACTION, band_halfwidth

IPOPT_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: ``AbstractSTPM(nlp_method=...)``: the band and point NLP's solver (Ipopt, or SQP with an Ipopt fallback).
NLP_METHODS = ("ipopt", "sqp")
TARGETS = ("band", "point", "settle")
#: Arc counts of the retry ladder of :meth:`AbstractSTPM.solve` (band and point): tried in turn only
#: after the default ``n_arcs`` found no verified solution (some strongly oscillating starts need more).
ARC_LADDER = (11, 15, 21)
#: Band and point results remembered per process (:meth:`AbstractSTPM.solve`): a repeated call with the same
#: inputs on an identically configured solver returns a copy of the stored result (or raises the stored error).
MEMO_SIZE = 32
#: ``early_stop=None`` (the default) stops early only on drives whose torque slews across its
#: range in at most this fraction of the shaft's period (:func:`torque_slew_ratio`): on the
#: 16 measured drives of the first 24 of ``benchmarks/bench_drives.py`` (slew ratios 0.007-0.30,
#: Table 1 0.061) the early-stopped T equals the two-start T on every one of 20 cases x
#: (band, point); on the two at 0.90 and 1.07 the first start was a local optimum on 24 of 80
#: solves, up to 6.2x the two-start T (a first arc of the wrong sign).
EARLY_STOP_SLEW_RATIO = 0.35
_MEMO: OrderedDict = OrderedDict()
#: Default bound of the settle tail, in samples of ``h`` (docs/references.md: at 240 samples the
#: settle optimum is within about one sample of the exact sampled settle optimum; 120 is up to 4 above).
SETTLE_TAIL_SAMPLES = 240


def state_ranges(pars: DrivePars) -> np.ndarray:
    """Natural range of each abstract state (``2 x0_hat, 2 r, 2 r, 2 x0_hat/sigma``), the error scale."""
    a = pars.abstract
    return np.array([2 * a.x0_hat, 2 * a.r, 2 * a.r, 2 * a.x0_hat / a.sigma])


def torque_slew_ratio(pars: DrivePars) -> float:
    """Time to slew the torque across its range at full actuation, ``2 x0_hat tau0/u_hat``,
    over the shaft's period ``2 pi/omega_c`` (Table 1: 0.061)."""
    a = pars.abstract
    return (2.0 * a.x0_hat * a.tau0 / a.u_hat) / (2.0 * np.pi / a.omega_c)


def control_pattern(sign: float, n_arcs: int) -> np.ndarray:
    """``[s, 0, -s, 0, s, 0, ...]`` (unit amplitude), eq. (26) with hold arcs between."""
    base = [sign, 0.0, -sign, 0.0]
    return np.array([base[i % 4] for i in range(n_arcs)])


def _S_np(t, x, d, u, a):
    """Vectorised closed form eq. (18): ``x`` (4, K), ``t`` and ``u`` broadcastable to (K,)."""
    return np.array(closed_form_response(a, t, x, d, u))


def check_abstract_case(pars: DrivePars, x_init, x3_ref: float, d: float, target: str,
                        band: float = BAND_FRACTION) -> np.ndarray:
    """Validate one abstract case; returns ``x_init`` as an array (4,).

    Raises :class:`~tscontrol.errors.InputError` for malformed input (also a band fraction
    that is not finite and > 0), :class:`~tscontrol.errors.UnreachableReferenceError` for a
    reference that cannot be held, and :class:`~tscontrol.errors.InfeasibleTargetError` for
    an initial torque beyond the limit or an initial state off the invariant manifold by more
    than the target allows (``"settle"`` ends on ``x_ss``: as strict as ``"point"``).
    """
    a = pars.abstract
    if target not in TARGETS:
        raise InputError(f"target must be 'band', 'point' or 'settle', got {target!r}")
    x_init = np.asarray(x_init, float).ravel()
    if x_init.shape != (4,) or not np.all(np.isfinite(x_init)):
        raise InputError(f"x_init must be 4 finite numbers, got {x_init!r}")
    a.check_reachable(x3_ref, d)
    if abs(x_init[0]) > a.x0_hat * (1 + 1e-9):
        raise InfeasibleTargetError(
            f"initial torque x0={x_init[0]:g} Nm is beyond the limit x0_hat={a.x0_hat:.4g} Nm"
        )
    inv = x_init[1] - a.k1 * (x_init[0] - a.sigma * x_init[3])
    hw = band_halfwidth(pars, band)
    slack = 1e-7 * state_ranges(pars)[1] if target != "band" else hw[1] + a.k1 * (hw[0] + a.sigma * hw[3])
    if abs(inv) > slack:
        raise InfeasibleTargetError(
            f"x1 - k1 (x0 - sigma x3) = {inv:.4g} rad/s is invariant and must be within {slack:.3g} "
            f"for the {target} target: no control reaches it from this state"
        )
    return x_init


def geometric_guesses(pars: DrivePars, x_init, x3_ref: float, d: float, n_grid: int = 16):
    """Canonical 5-arc guesses ``(sign, durations (5,), residual)``, best first.

    For each initial sign ``s``: a ramp with ``s u_hat`` to ``y1``, a hold, a ramp
    with ``-s u_hat`` to ``y2``, a hold, a ramp with ``s u_hat`` to ``x0_ss``; holds
    only at the torque limit.  A grid over the four sub-families (both holds; no
    hold; one of each) is scored by the terminal error in ``(x2, x3)``.
    """
    a = pars.abstract
    x_ss = abstract_model(pars).x_ss(x3_ref, d)
    ranges = state_ranges(pars)
    x_init = np.asarray(x_init, float)
    x0i, x0s = x_init[0], x_ss[0]
    g = np.linspace(0.0, 1.0, n_grid)
    hg = np.linspace(0.0, np.pi / a.omega_c, n_grid)
    F1, F2 = np.meshgrid(g, g, indexing="ij")
    H1, H2 = np.meshgrid(hg, hg, indexing="ij")
    one, zero = np.ones(n_grid * n_grid), np.zeros(n_grid * n_grid)
    # families: (f1, h1, f2, h2)
    fam = [
        (one, H1.ravel(), zero, H2.ravel()),  # both holds
        (F1.ravel(), zero, F2.ravel(), zero),  # no hold
        (one, H1.ravel(), F2.ravel(), zero),  # first hold only
        (F1.ravel(), zero, zero, H2.ravel()),  # second hold only
    ]
    f1, h1, f2, h2 = (np.concatenate(v) for v in zip(*fam))
    n = f1.size
    k = a.tau0 / a.u_hat
    # both initial signs in one pass: the first n columns s = +1, the next n s = -1
    s = np.repeat([1.0, -1.0], n)
    f1, h1, f2, h2 = (np.tile(v, 2) for v in (f1, h1, f2, h2))
    lim1 = s * a.x0_hat
    y1 = x0i + f1 * (lim1 - x0i)
    ext = s * np.minimum(s * y1, s * x0s)
    y2 = -s * a.x0_hat + f2 * (ext + s * a.x0_hat)
    dts = np.array([k * np.abs(y1 - x0i), h1, k * np.abs(y1 - y2), h2, k * np.abs(x0s - y2)])
    us = np.array([s, 0.0 * s, -s, 0.0 * s, s]) * a.u_hat
    xk = np.repeat(x_init[:, None], 2 * n, axis=1)
    for i in range(5):
        xk = _S_np(dts[i], xk, d, us[i], a)
    e = np.hypot((xk[2] - x_ss[2]) / ranges[2], (xk[3] - x_ss[3]) / ranges[3])
    out = []
    for half, sign in enumerate((1.0, -1.0)):
        j = half * n + int(np.argmin(e[half * n:(half + 1) * n]))
        out.append((sign, dts[:, j], float(e[j])))
    out.sort(key=lambda v: v[2])
    return out


class AbstractSTPM:
    """Switching-time time-optimal solver for the abstract model (built once, solved often).

    Parameters
    ----------
    pars : DrivePars
    n_arcs : int
        Arcs of the prescribed sequence (>= 3; 7 covers expansion, hold, rollback, hold,
        contraction for either initial sign, the redundant ones shrinking to zero).
    min_starts, max_starts : int
        Starts solved at least / at most per call.  After ``min_starts`` the call returns
        when the verified solutions agree (relative 1e-6 in T); otherwise it goes on to
        ``max_starts`` and keeps the best verified one.
    verify : {"expm", "DOP853", "RK45", "LSODA", ...}
        Independent re-simulation: scipy's matrix exponential (exact, fast) or a
        ``scipy.integrate.solve_ivp`` method.
    terminal_tol, path_tol : float
        Acceptance tolerances of the verification (scaled, see :class:`STPMResult`).
    solver_options : dict, optional
        Extra ``nlpsol`` options for Ipopt.
    band : float
        Band half-width as a fraction of each state's natural range
        (:func:`tscontrol.targets.band_halfwidth`, default 1 %).
    n_tail, n_sub_tail : int
        ``"settle"``: tail arcs (free controls and durations) and extra band sub-nodes per
        tail arc (default 6 and 2).
    tail_max : float, optional
        ``"settle"``: bound of the tail's total duration [s] (default
        ``SETTLE_TAIL_SAMPLES h``, the horizon of the sampled bracket).
    band_tol : float
        ``"settle"``: accepted excess of the re-simulated tail over the band on the fine
        grid, relative to the half-width.
    n_verify : int
        ``"settle"``: fine-grid points per tail arc of the verification.
    nlp_method : {"ipopt", "sqp"}
        Band and point targets: ``"ipopt"`` (the default) solves each start by Ipopt;
        ``"sqp"`` by SQP (``sqpmethod`` with qpOASES,
        :data:`tscontrol.optimal.switching.SQP_OPTIONS`), falling back on Ipopt from the same
        start where the SQP does not converge or its solution does not verify.  The SQP is about
        2x faster, with the same T to 1e-8 relative (never below Ipopt's by more than 1e-9: Ipopt
        stops more often just outside the band, within its constraint tolerance); but qpOASES hot-starts every
        QP from the last one it solved, so its result depends on the solves before it in the
        process in the last bits, which is why it is not the default (the comparison harness
        promises a case the same row whatever ran before it; ``docs/performance.md``).  The
        settle NLP and the settle target's band and point starts run on Ipopt either way.
    early_stop : bool or None
        Band and point targets: a first start that the NLP solver solves (``Solve_Succeeded``) and the
        verification accepts is returned without solving more (True; the same T as with
        False to 1e-9 relative on 1000 cases of ``generate_cases`` on Table 1,
        ``docs/performance.md``).  False: at least ``min_starts`` starts, always.  None (the
        default): True where :func:`torque_slew_ratio` is at most
        :data:`EARLY_STOP_SLEW_RATIO`, else False (on drives whose torque slews slowly
        against the shaft's period the first start can be a local optimum several times the
        optimum).  The band and point solves inside the settle target
        always solve ``min_starts``, so the settle optimum does not depend on this.
    """

    def __init__(
        self,
        pars: DrivePars,
        n_arcs: int = 7,
        *,
        min_starts: int = 2,
        max_starts: int = 6,
        verify: str = "expm",
        terminal_tol: float = 1e-6,
        path_tol: float = 1e-7,
        solver_options: dict | None = None,
        band: float = BAND_FRACTION,
        n_tail: int = 6,
        n_sub_tail: int = 2,
        tail_max: float | None = None,
        band_tol: float = 1e-5,
        n_verify: int = 64,
        early_stop: bool | None = None,
        nlp_method: str = "ipopt",
    ):
        if n_arcs < 3:
            raise InputError(f"n_arcs must be >= 3, got {n_arcs}")
        if nlp_method not in NLP_METHODS:
            raise InputError(f"nlp_method must be one of {NLP_METHODS}, got {nlp_method!r}")
        self.nlp_method = nlp_method
        if n_tail < 1 or n_sub_tail < 0:
            raise InputError(f"n_tail must be >= 1 and n_sub_tail >= 0, got {n_tail}, {n_sub_tail}")
        self.pars, self.a = pars, pars.abstract
        self.band = band
        self.n_tail, self.n_sub_tail, self.band_tol, self.n_verify = int(n_tail), int(n_sub_tail), band_tol, int(n_verify)
        self.tail_max = float(SETTLE_TAIL_SAMPLES * pars.h if tail_max is None else tail_max)
        if not (np.isfinite(self.tail_max) and self.tail_max > 0):
            raise InputError(f"tail_max must be finite and > 0, got {tail_max!r}")
        self._solver_options = solver_options
        if early_stop is None:
            early_stop = torque_slew_ratio(pars) <= EARLY_STOP_SLEW_RATIO
        self._config = (pars, int(n_arcs), int(min_starts), int(max_starts), verify, terminal_tol, path_tol,
                        repr(sorted((solver_options or {}).items())), band, self.n_tail, self.n_sub_tail,
                        self.tail_max, band_tol, self.n_verify, bool(early_stop), nlp_method)
        self.early_stop = bool(early_stop)
        self.am = abstract_model(pars)
        self.n_arcs, self.min_starts, self.max_starts = int(n_arcs), int(min_starts), int(max_starts)
        self.verify_method, self.terminal_tol, self.path_tol = verify, terminal_tol, path_tol
        self.ranges = state_ranges(pars)
        self.halfwidth = band_halfwidth(pars, band)
        a = self.a
        x = ca.SX.sym("x", 4)
        path = ca.Function("x0", [x], [x[0]])
        common = dict(
            free_controls=False,
            path=path,
            path_lb=[-a.x0_hat],
            path_ub=[a.x0_hat],
            path_scale=[a.x0_hat],
            n_sub=0,  # x0 is linear on each arc: arc ends are exact
            t_scale=1.0 / a.omega_c,
            dt_max=8 * np.pi / a.omega_c,
            solver_options=solver_options,
            sqp=nlp_method == "sqp",
        )
        flow = abstract_flow(self.am)
        reduced = ca.Function("y_point", [x], [ca.vertcat(x[0], x[2], x[3])])
        self.problems = {
            "point": SwitchingTimeProblem(
                flow, n_arcs, target="point", target_map=reduced, y_scale=self.ranges[[0, 2, 3]],
                name="stpm_abstract_point", **common
            ),
            "band": SwitchingTimeProblem(
                flow, n_arcs, target="box", y_scale=self.ranges, name="stpm_abstract_band", **common
            ),
        }

    def _check(self, x_init, x3_ref, d, target):
        return check_abstract_case(self.pars, x_init, x3_ref, d, target, self.band)

    @property
    def settle_problem(self) -> SettleProblem:
        """The settle NLP (built on first use)."""
        if getattr(self, "_settle", None) is None:
            a = self.a
            x = ca.SX.sym("x", 4)
            self._settle = SettleProblem(
                abstract_flow(self.am), self.n_arcs, self.n_tail,
                band_map=ca.Function("y_band", [x], [x]),
                target_map=ca.Function("y_point", [x], [ca.vertcat(x[0], x[2], x[3])]),
                u_lb=[-a.u_hat], u_ub=[a.u_hat], u_scale=[a.u_hat],
                path=ca.Function("x0", [x], [x[0]]), path_lb=[-a.x0_hat], path_ub=[a.x0_hat], path_scale=[a.x0_hat],
                n_sub=0, n_sub_tail=self.n_sub_tail, y_scale=self.ranges, z_scale=self.ranges[[0, 2, 3]],
                t_scale=1.0 / a.omega_c, dt_max=8 * np.pi / a.omega_c, tail_max=self.tail_max,
                solver_options=self._solver_options, name="stpm_abstract_settle",
            )
        return self._settle

    def _target_error(self, x_end, x_ss, target):
        dev = np.abs(x_end - x_ss)
        if target == "band":
            dev = np.maximum(dev - self.halfwidth, 0.0)
        return float(np.max(dev / self.ranges))

    # ------------------------------------------------------------ guesses
    def geometric_guesses(self, x_init, x3_ref, d, n_grid: int = 16):
        """See :func:`geometric_guesses`."""
        return geometric_guesses(self.pars, x_init, x3_ref, d, n_grid)

    def _starts(self, x_init, x3_ref, d):
        """Start list ``[(controls (m,), dt_guess (m,)), ...]``, geometric ones first."""
        m, w = self.n_arcs, self.a.omega_c
        starts = []
        for s, dts, _ in self.geometric_guesses(x_init, x3_ref, d):
            dt = np.full(m, 1e-3 / w)
            n = min(5, m)
            dt[:n] = np.maximum(dts[:n], 1e-3 / w)
            starts.append((control_pattern(s, m), dt))
        s0 = starts[0][0][0]
        generic = [np.array([1.0, 0.5, 1.0, 0.5, 1.0, 0.01, 0.01]), np.full(7, 0.5), np.array([0.3, 0.01, 0.6, 0.3, 0.6, 0.3, 0.3])]
        for s in (s0, -s0):
            for gdt in generic:
                dt = np.resize(gdt, m) / w
                starts.append((control_pattern(s, m), dt))
        return starts

    # ------------------------------------------------------------ verification
    def _verify(self, durations, controls, x_init, d, x_ss, target):
        A, B, E = self.am.A, self.am.B, self.am.E
        if self.verify_method == "expm":
            # x0 is linear on each arc, so the arc ends decide |x0| <= x0_hat exactly
            t, X = simulate_lti(A, B, E, x_init, durations, controls, d, n_per_arc=1)
        else:
            rhs = lambda x, u, dd: A @ x + B * u[0] + E * dd  # noqa: E731
            t, X = simulate_ivp(rhs, x_init, durations, controls, d, n_per_arc=4, method=self.verify_method)
        term = self._target_error(X[-1], x_ss, target)
        viol = float(max(0.0, np.max(np.abs(X[:, 0])) / self.a.x0_hat - 1.0))
        return term, viol, X[-1]

    def _result(self, raw_d, raw_u, x_init, d, x_ss, target, status, iterations, n_starts, t_start):
        a = self.a
        durations, controls = merge_arcs(raw_d, raw_u)
        term, viol, x_end = self._verify(durations, controls, x_init, d, x_ss, target)
        T = float(np.sum(durations))
        A, B, E = self.am.A, self.am.B, self.am.E
        dur, ctr = durations.copy(), controls.copy()
        res = STPMResult(
            T=T,
            durations=durations,
            controls=controls.ravel(),
            switch_times=np.cumsum(durations)[:-1],
            structure=", ".join(control_label(u, a.u_hat) for u in controls.ravel()) or "(none)",
            status=status,
            success=term <= self.terminal_tol and viol <= self.path_tol,
            terminal_error=term,
            max_constraint_violation=viol,
            solve_time=time.perf_counter() - t_start,
            n_starts_tried=n_starts,
            target=target,
            model="abstract",
            x_init=np.asarray(x_init, float),
            x_final=x_end,
            x_ss=x_ss,
            raw_durations=np.asarray(raw_d, float),
            raw_controls=np.asarray(raw_u, float).ravel(),
            iterations=iterations,
            verification=self.verify_method,
            _sampler=lambda t: sample_lti(A, B, E, x_init, dur, ctr, d, t),
        )
        return res

    # ------------------------------------------------------------ solve
    def solve(self, x_init, x3_ref: float, d: float = 0.0, target: str = "band") -> STPMResult:
        """Minimum-time transfer from ``x_init`` to the target around ``x_ss(x3_ref, d)``.

        Parameters
        ----------
        x_init : array (4,)
            Initial abstract state, eq. (9).
        x3_ref : float
            Torsional-torque reference [Nm].
        d : float
            Load torque [Nm].
        target : {"band", "point", "settle"}
            ``"settle"``: ``T`` is the least time after which the state stays in the band
            for good, the tail that proves it in ``tail_durations`` / ``tail_controls``
            (see :meth:`solve_settle`).

        Raises
        ------
        UnreachableReferenceError
            ``x3_ref`` cannot be held with load ``d``.
        InfeasibleTargetError
            The target cannot be reached from ``x_init``.
        SolverError
            No start produced a verified solution (band and point: with the default arcs and
            with each arc count of :data:`ARC_LADDER`, tried only after the default failed).

        Notes
        -----
        Band and point results are remembered per process (:data:`MEMO_SIZE` of them, shared by
        identically configured solvers): a second call for the same case returns a copy of the
        stored result, bit for bit (``solve_time`` is that of the original call).  The settle
        target's own band and point starts (all ``min_starts`` starts, whatever ``early_stop``
        says) are remembered apart from the early-stopped results of :meth:`solve`, so what a
        call returns never depends on what ran before it; a settle call always solves.
        """
        return self._memo_solve(x_init, x3_ref, d, target, full=False)

    def _memo_solve(self, x_init, x3_ref, d, target, full: bool):
        """:meth:`solve` through the memo; ``full``: band and point solve ``min_starts`` starts
        whatever ``early_stop`` says (and a stored early-stopped result is not used)."""
        if target == "settle":  # not remembered: each call solves (its band and point starts are)
            return self._solve_once(x_init, x3_ref, d, target)
        full = full or not self.early_stop
        base = None
        if isinstance(target, str) and target in TARGETS:
            try:
                base = (self._config, target, tuple(np.asarray(x_init, float).ravel().tolist()), float(x3_ref), float(d))
            except (TypeError, ValueError):
                base = None
        key = None if base is None else (base, full)
        # only the same kind of solve is reused (full or early-stopped), so a result never depends
        # on what ran before in the process
        if key is not None and key in _MEMO:
            _MEMO.move_to_end(key)
            kind, value = _MEMO[key]
            if kind == "error":
                raise value.with_traceback(None)
            return copy.deepcopy(value)
        try:
            res = self._solve_once(x_init, x3_ref, d, target, full)
        except SolverError as exc:
            if key is not None:
                self._remember(key, "error", exc)
            raise
        if key is not None:
            self._remember(key, "result", copy.deepcopy(res))
        return res

    @staticmethod
    def _remember(key, kind, value):
        _MEMO[key] = (kind, value)
        while len(_MEMO) > MEMO_SIZE:
            _MEMO.popitem(last=False)

    def _variant(self, n_arcs: int | None = None, nlp_method: str | None = None) -> "AbstractSTPM":
        """This solver with another ``n_arcs`` or ``nlp_method``, every other setting the same."""
        return AbstractSTPM(
            self.pars, self.n_arcs if n_arcs is None else n_arcs, min_starts=self.min_starts,
            max_starts=self.max_starts, verify=self.verify_method, terminal_tol=self.terminal_tol,
            path_tol=self.path_tol, solver_options=self._solver_options, band=self.band, n_tail=self.n_tail,
            n_sub_tail=self.n_sub_tail, tail_max=self.tail_max, band_tol=self.band_tol, n_verify=self.n_verify,
            early_stop=self.early_stop, nlp_method=self.nlp_method if nlp_method is None else nlp_method)

    def _ipopt_solver(self) -> "AbstractSTPM":
        """This solver with ``nlp_method="ipopt"`` (itself if it is one; built on first use).

        The settle target starts from Ipopt's band and point optima: the settle NLP has several
        local optima and its result follows Ipopt's path from the start it is given (a start moved
        by 1e-9 moved T by up to 0.6 % on 21 of 40 cases, ``docs/performance.md``), so the settle
        optimum stays the one it was before the SQP path."""
        if self.nlp_method == "ipopt":
            return self
        if getattr(self, "_ipopt", None) is None:
            self._ipopt = self._variant(nlp_method="ipopt")
        return self._ipopt

    def _ladder_solver(self, n_arcs: int) -> "AbstractSTPM":
        """The same solver with ``n_arcs`` arcs (built on first use; the retry ladder)."""
        ladder = self.__dict__.setdefault("_ladder", {})
        if n_arcs not in ladder:
            ladder[n_arcs] = self._variant(n_arcs=n_arcs)
        return ladder[n_arcs]

    def _solve_once(self, x_init, x3_ref, d, target, full=True):
        if target == "settle":
            return self.solve_settle(x_init, x3_ref, d)
        t_start = time.perf_counter()
        try:
            return self._solve_arcs(x_init, x3_ref, d, target, full)
        except SolverError as exc:
            first = exc
        for n_arcs in ARC_LADDER:  # only after a failure: the successes above are unchanged
            if n_arcs <= self.n_arcs:
                continue
            try:
                res = self._ladder_solver(n_arcs)._solve_arcs(x_init, x3_ref, d, target, full)
            except SolverError:
                continue
            res.solve_time = time.perf_counter() - t_start
            return res
        raise first

    def _solve_arcs(self, x_init, x3_ref, d, target, full=True):
        """Band or point target with this solver's ``n_arcs`` (the multi-start loop; ``full``: no
        early stop after a first converged and verified start)."""
        t_start = time.perf_counter()
        x_init = self._check(x_init, x3_ref, d, target)
        x_ss = self.am.x_ss(x3_ref, d)
        u_hat = self.a.u_hat
        if self._target_error(x_init, x_ss, target) <= self.terminal_tol:
            return self._result(np.zeros(0), np.zeros(0), x_init, d, x_ss, target, "Trivial", 0, 0, t_start)
        prob = self.problems[target]
        y_ref = x_ss[[0, 2, 3]] if target == "point" else x_ss
        best, tried, verified = None, 0, []
        last_status, best_residual = "not started", np.inf
        for ctrl, dt0 in self._starts(x_init, x3_ref, d)[: self.max_starts]:
            tried += 1
            raw, res = self._solve_start(prob, x_init, d, x_ss, y_ref, target, ctrl, tried, t_start, dt0=dt0)
            last_status = raw.status
            best_residual = min(best_residual, max(res.terminal_error, res.max_constraint_violation))
            if raw.status in IPOPT_OK and res.success:
                verified.append(res.T)
                if best is None or res.T < best[2].T:
                    best = (raw, ctrl, res)
            if tried >= self.min_starts and verified and max(verified) - min(verified) <= 1e-6 * min(verified):
                break
            if not full and tried == 1 and raw.status == "Solve_Succeeded" and res.success:
                break  # early stop: the first start converged and verified (see ``early_stop``)
        if best is None:
            raise SolverError(
                f"STPM found no verified solution in {tried} starts (x3_ref={x3_ref:g}, d={d:g}, target={target})",
                status=last_status,
                residual=best_residual,
            )
        raw, ctrl, res = best
        polished = self._polish(prob, raw, ctrl, x_init, d, x_ss, y_ref, target, tried, t_start)
        if polished is not None and polished.T <= res.T * (1 + 1e-7):
            res = polished
        res.n_starts_tried = tried
        res.solve_time = time.perf_counter() - t_start
        return res

    def _polish(self, prob, raw, ctrl, x_init, d, x_ss, y_ref, target, tried, t_start):
        """Pin remnant arcs to zero and re-solve (None if there are none or it fails).

        A hold (u = 0) inserted at a switching instant costs nothing to first order, so
        the interior point leaves nanosecond remnants there.  Holds whose x0 is off the
        limit (never optimal: no singular arcs in a normal linear system) and arcs
        shorter than ``1e-6 T`` are pinned to zero.
        """
        T = raw.T
        live = raw.durations > ZERO_ARC
        x0_start = raw.x_nodes[:-1, 0]
        off_limit = (ctrl == 0.0) & (np.abs(x0_start) < self.a.x0_hat * (1 - 1e-6))
        remnant = live & ((raw.durations < 1e-6 * T) | off_limit)
        if not remnant.any():
            return None
        fix = remnant | ~live
        w0 = np.where(fix, 0.0, raw.durations) / prob.t_scale
        pol, res = self._solve_start(prob, x_init, d, x_ss, y_ref, target, ctrl, tried, t_start, w0=w0, fix_zero=fix)
        if pol.status not in IPOPT_OK:
            return None
        return res if res.success else None

    def _solve_start(self, prob, x_init, d, x_ss, y_ref, target, ctrl, tried, t_start, dt0=None, w0=None,
                     fix_zero=None):
        """One start of a band or point solve: ``(raw, result)``.  With ``nlp_method="sqp"`` the
        SQP first; where it does not converge or its solution does not verify, Ipopt from the same
        start (its iterations added to the SQP's)."""
        u = ctrl * self.a.u_hat
        kw = dict(halfwidth=self.halfwidth, w0=w0, fix_zero=fix_zero)
        spent = 0
        if self.nlp_method == "sqp":
            raw = prob.solve(x_init, d, y_ref, dt0, u, method="sqp", **kw)
            res = self._result(raw.durations, u, x_init, d, x_ss, target, raw.status, raw.iterations, tried, t_start)
            if raw.status in IPOPT_OK and res.success:
                return raw, res
            spent = raw.iterations
        raw = prob.solve(x_init, d, y_ref, dt0, u, **kw)
        res = self._result(raw.durations, u, x_init, d, x_ss, target, raw.status, spent + raw.iterations, tried,
                           t_start)
        return raw, res

    # ------------------------------------------------------------ settle
    def _simulate(self, x_start, durations, controls, d, n_per_arc):
        A, B, E = self.am.A, self.am.B, self.am.E
        if self.verify_method == "expm":
            return simulate_lti(A, B, E, x_start, durations, controls, d, n_per_arc=n_per_arc)
        rhs = lambda x, u, dd: A @ x + B * u[0] + E * dd  # noqa: E731
        return simulate_ivp(rhs, x_start, durations, controls, d, n_per_arc=max(n_per_arc, 4), method=self.verify_method)

    def verify_settle(self, durations, controls, tail_durations, tail_controls, x_init, d, x_ss):
        """Independent fine-grid re-simulation of an entry + tail (settle) trajectory.

        Parameters
        ----------
        durations, controls : array (k,)
            Entry arcs [s], [V].
        tail_durations, tail_controls : array (j,)
            Tail arcs [s], [V].
        x_init : array (4,)
        d : float
        x_ss : array (4,)

        Returns
        -------
        terminal_error : float
            Distance of the tail's end from ``x_ss``, scaled by the natural ranges.
        x0_violation : float
            ``max |x0| / x0_hat - 1`` over entry and tail (0 if none; exact: x0 is linear on arcs).
        band_excess : float
            Worst excess over the band from ``T`` to the tail's end, relative to the
            half-width, on ``n_verify`` points per tail arc (0 if inside).
        x_end : array (4,)
        """
        _, Xe = self._simulate(x_init, durations, controls, d, 1)
        _, Xt = self._simulate(Xe[-1], tail_durations, tail_controls, d, self.n_verify)
        excess = float(max(0.0, np.max((np.abs(Xt - x_ss) - self.halfwidth) / self.halfwidth)))
        x0_max = max(np.max(np.abs(Xe[:, 0])), np.max(np.abs(Xt[:, 0])))
        viol = float(max(0.0, x0_max / self.a.x0_hat - 1.0))
        term = float(np.max(np.abs(Xt[-1] - x_ss) / self.ranges))
        return term, viol, excess, Xt[-1]

    def _settle_result(self, raw, x_init, d, x_ss, tried, t_start):
        a = self.a
        durations, controls = merge_arcs(raw.durations, raw.controls)
        tail_d, tail_u = merge_arcs(raw.tail_durations, raw.tail_controls)
        controls, tail_u = controls.ravel(), tail_u.ravel()
        term, viol, excess, x_end = self.verify_settle(durations, controls, tail_d, tail_u, x_init, d, x_ss)
        A, B, E = self.am.A, self.am.B, self.am.E
        all_d, all_u = np.concatenate([durations, tail_d]), np.concatenate([controls, tail_u])
        return STPMResult(
            T=float(np.sum(durations)),
            durations=durations,
            controls=controls,
            switch_times=np.cumsum(durations)[:-1],
            structure=", ".join(control_label(u, a.u_hat) for u in controls) or "(none)",
            status=raw.status,
            success=raw.status in IPOPT_OK and term <= self.terminal_tol and viol <= self.path_tol
            and excess <= self.band_tol,
            terminal_error=term,
            max_constraint_violation=viol,
            solve_time=time.perf_counter() - t_start,
            n_starts_tried=tried,
            target="settle",
            model="abstract",
            x_init=np.asarray(x_init, float),
            x_final=x_end,
            x_ss=x_ss,
            raw_durations=np.asarray(raw.durations, float),
            raw_controls=np.asarray(raw.controls, float).ravel(),
            iterations=raw.iterations,
            verification=self.verify_method,
            tail_durations=tail_d,
            tail_controls=tail_u,
            band_excess=excess,
            _sampler=lambda t: sample_lti(A, B, E, x_init, all_d, all_u, d, t),
        )

    def _split_tail(self, durations, controls, K: int | None = None):
        """``K`` arcs (durations, controls) from a list of tail pieces (longest split first; default ``n_tail``)."""
        K = self.n_tail if K is None else int(K)
        pieces = [(float(dt), float(u)) for dt, u in zip(durations, controls) if dt > ZERO_ARC]
        if not pieces:
            return np.full(K, self.tail_max / (2 * K)), np.zeros(K)
        while len(pieces) < K:
            i = max(range(len(pieces)), key=lambda j: pieces[j][0])
            dt, u = pieces[i]
            pieces[i : i + 1] = [(dt / 2, u), (dt / 2, u)]
        while len(pieces) > K:  # merge the two shortest neighbours
            i = min(range(len(pieces) - 1), key=lambda j: pieces[j][0] + pieces[j + 1][0])
            (d1, u1), (d2, u2) = pieces[i], pieces[i + 1]
            pieces[i : i + 2] = [(d1 + d2, (d1 * u1 + d2 * u2) / (d1 + d2))]
        dt, u = (np.array(v) for v in zip(*pieces))
        scale = min(1.0, 0.999 * self.tail_max / max(np.sum(dt), 1e-300))
        return dt * scale, u

    def _settle_starts(self, x_init, x3_ref, d, x_ss):
        """Starts ``[(label, entry dt (m,), entry u (m,), tail dt (K,), tail u (K,))]``.

        * ``"point"``: the point optimum cut at its last entry into the band; the rest of it
          is the tail (feasible: it stays in the band and ends on ``x_ss``);
        * ``"band"``: the band optimum's arcs, a resting tail;
        * ``"geometric"``: the first geometric guess, a resting tail (only if neither
          optimum is available).
        """
        starts = []
        rest = self._split_tail([], [])
        for tg in ("point", "band"):
            try:
                ref = self._ipopt_solver()._memo_solve(x_init, x3_ref, d, tg, full=True)
            except SolverError:
                continue
            if ref.T == 0.0 or len(ref.raw_durations) != self.n_arcs:
                continue
            rd, ru = ref.raw_durations, ref.raw_controls
            if tg == "band":
                starts.append((tg, rd, ru, *rest))
                continue
            t, X = [0.0], [x_init[:, None]]
            xk, t0 = x_init, 0.0
            for dt, u in zip(rd, ru):  # the closed form eq. (18), 200 points per arc
                tau = np.linspace(0.0, dt, 201)[1:]
                Xa = _S_np(tau, np.repeat(xk[:, None], tau.size, axis=1), d, u, self.a)
                t.extend(t0 + tau)
                X.append(Xa)
                xk, t0 = Xa[:, -1], t0 + dt
            t, X = np.array(t), np.hstack(X).T
            inside = np.all(np.abs(X - x_ss) <= self.halfwidth, axis=1)
            out = np.flatnonzero(~inside)
            t_e = float(t[min(out[-1] + 1, t.size - 1)]) if out.size else 0.0
            ends = np.cumsum(rd)
            entry = np.minimum(rd, np.maximum(t_e - (ends - rd), 0.0))
            starts.append((tg, entry, ru, *self._split_tail(rd - entry, ru)))
        if not starts:
            ctrl, dt0 = self._starts(x_init, x3_ref, d)[0]
            starts.append(("geometric", dt0, ctrl * self.a.u_hat, *rest))
        return starts

    def _settle_from(self, prob, args, dt0, u0, tdt, tu, tried, t_start, warm: int = 0, raw=None, margin=0.0):
        """One settle start: solve, then re-solve while it helps; ``(result, raw, margin)`` of the last solve.

        A solution that fails only between the tail sub-nodes is re-solved with those
        tightened (``margin``, at most twice).  ``warm > 0`` (the retry ladder): a solve that
        stopped without converging (e.g. ``Maximum_Iterations_Exceeded``) is re-solved from
        its last iterate, up to ``warm`` times; Ipopt restarts its barrier there.  ``raw`` (with
        its ``margin``): go on from that solve instead of solving from the start.
        """
        x_init, d, x_ss = args[0], args[1], args[2]
        if raw is None:
            raw = prob.solve(*args, dt0, u0, tdt, tu)
        res = self._settle_result(raw, x_init, d, x_ss, tried, t_start)
        n_warm = 0
        for _ in range(2 + warm):
            if res.success:
                break
            if res.status not in IPOPT_OK:
                finite = np.all(np.isfinite(raw.durations)) and np.all(np.isfinite(raw.tail_durations)) \
                    and np.all(np.isfinite(raw.tail_controls))
                if n_warm >= warm or not finite:
                    break
                n_warm += 1  # warm re-solve from the last iterate, same margin
            elif res.terminal_error > self.terminal_tol or res.max_constraint_violation > self.path_tol:
                break
            else:  # the band failed only between the tail sub-nodes: tighten them and re-solve
                margin = min(0.5, margin + 2.0 * res.band_excess)
            raw = prob.solve(*args, raw.durations, u0, raw.tail_durations, raw.tail_controls.ravel(), margin=margin)
            res = self._settle_result(raw, x_init, d, x_ss, tried, t_start)
        return res, raw, margin

    def _settle_fine_problem(self) -> SettleProblem:
        """The last rung's settle NLP: twice the tail arcs, ``2 n_sub_tail + 1`` sub-nodes per tail
        arc, 1000 Ipopt iterations; the same tail bound ``tail_max`` (built on first use)."""
        if getattr(self, "_settle_fine", None) is None:
            a = self.a
            x = ca.SX.sym("x", 4)
            opts = {"ipopt.max_iter": 1000}
            opts.update(self._solver_options or {})
            self._settle_fine = SettleProblem(
                abstract_flow(self.am), self.n_arcs, 2 * self.n_tail,
                band_map=ca.Function("y_band", [x], [x]),
                target_map=ca.Function("y_point", [x], [ca.vertcat(x[0], x[2], x[3])]),
                u_lb=[-a.u_hat], u_ub=[a.u_hat], u_scale=[a.u_hat],
                path=ca.Function("x0", [x], [x[0]]), path_lb=[-a.x0_hat], path_ub=[a.x0_hat], path_scale=[a.x0_hat],
                n_sub=0, n_sub_tail=2 * self.n_sub_tail + 1, y_scale=self.ranges, z_scale=self.ranges[[0, 2, 3]],
                t_scale=1.0 / a.omega_c, dt_max=8 * np.pi / a.omega_c, tail_max=self.tail_max,
                solver_options=opts, name="stpm_abstract_settle_fine",
            )
        return self._settle_fine

    def _settle_extra_starts(self, x_init, x3_ref, d, x_ss, K, starts=()):
        """Starts of the retry ladder, from the admissible sampled settle LP (HiGHS).

        The LP's input sequence (zero-order hold, ``h``) of :meth:`SampledLimit.settle_bracket`
        (upper LP: in the band for ``M`` samples after ``N h``, ending on ``x_ss``): each entry
        sample becomes a bang of the same impulse (``|u_k| h / u_hat``) and a hold, equal-sign
        runs are merged and laid onto the entry pattern ``[s, 0, -s, 0, ...] u_hat``; the
        stay samples become the tail (merged into ``K`` arcs).  No start if the LP fails.
        """
        from tscontrol.optimal.sampled import SampledLimit  # sampled imports this module

        try:
            if getattr(self, "_sampled", None) is None:
                self._sampled = SampledLimit(self.pars, band=self.band)
            key = (tuple(x_init), x3_ref, d)
            if getattr(self, "_sampled_key", None) != key:
                hint = max((np.sum(st[1]) for st in starts), default=0.0)
                self._sampled_bracket = self._sampled.settle_bracket(
                    x_init, x3_ref, d, M=max(1, min(SETTLE_TAIL_SAMPLES // 2, int(self.tail_max / self.pars.h))),
                    N_hint=max(1, math.ceil(hint / self.pars.h)))
                self._sampled_key = key
            b = self._sampled_bracket
        except (SolverError, InputError):
            return []
        u_hat, h, m, N = self.a.u_hat, b.h, self.n_arcs, b.N_upper
        u = np.asarray(b.u_upper, float)
        pieces = []  # (sign, duration) of the entry, equal signs merged
        for uk in u[:N]:
            for sg, dt in ((float(np.sign(uk)), abs(uk) / u_hat * h), (0.0, (1.0 - abs(uk) / u_hat) * h)):
                if dt <= 0.0:
                    continue
                if pieces and pieces[-1][0] == sg:
                    pieces[-1][1] += dt
                else:
                    pieces.append([sg, dt])
        signs = [sg for sg, _ in pieces if sg != 0.0]
        pattern = control_pattern(signs[0] if signs else 1.0, m)
        dt0, j = np.full(m, 1e-3 / self.a.omega_c), 0
        for sg, dt in pieces:
            nxt = [i for i in range(j, m) if pattern[i] == sg]
            if nxt:
                j = nxt[0]
                dt0[j] += dt
            else:  # past the pattern: onto its last arc of that sign
                dt0[max(i for i in range(m) if pattern[i] == sg)] += dt
        return [("sampled LP", dt0, pattern * u_hat, *self._split_tail(np.full(u.size - N, h), u[N:], K))]

    def solve_settle(self, x_init, x3_ref: float, d: float = 0.0) -> STPMResult:
        """Least time ``T`` after which the state stays in the band for good (target ``"settle"``).

        The entry arcs (the prescribed sequence of eq. (26), durations minimised) reach the
        band at ``T``; ``n_tail`` tail arcs with free controls ``|u| <= u_hat`` and free
        durations (total ``<= tail_max``, not in the objective) stay in the band at their
        sub-nodes and end on ``x_ss`` (on ``(x0, x2, x3)`` as for ``"point"``), which is an
        equilibrium: from there the state stays for good.  ``|x0| <= x0_hat`` everywhere.
        Starts: the point optimum cut at its last band entry, and the band optimum; the
        best verified one is returned.  Only if none passes, a retry ladder follows (warm
        re-solves of non-converged starts, a start from the admissible sampled settle LP, a
        finer tail NLP; docs/references.md), its results held to the same verification.  Verification (:meth:`verify_settle`) re-simulates
        the whole trajectory on a fine grid and rejects a tail that leaves the band by more
        than ``band_tol`` (relative to the half-width) or does not end on ``x_ss``.

        A state already in the band that can stay there gives ``T = 0`` exactly.

        Raises
        ------
        UnreachableReferenceError, InfeasibleTargetError
            As :meth:`solve` (the settle target ends on ``x_ss``: an initial state off the
            invariant manifold cannot reach it).
        SolverError
            No start produced a verified entry + tail (the status of the last start).
        """
        t_start = time.perf_counter()
        x_init = self._check(x_init, x3_ref, d, "settle")
        x_ss = self.am.x_ss(x3_ref, d)
        prob = self.settle_problem
        u_hat, m = self.a.u_hat, self.n_arcs
        args = (x_init, d, x_ss, self.halfwidth, x_ss[[0, 2, 3]])
        best, tried, last_status, best_residual = None, 0, "not started", np.inf

        def consider(res):
            nonlocal best, best_residual, last_status
            last_status = res.status
            best_residual = min(best_residual, max(res.terminal_error, res.max_constraint_violation,
                                                   res.band_excess * self.band_tol))
            if res.success and (best is None or res.T < best.T):
                best = res

        starts = self._settle_starts(x_init, x3_ref, d, x_ss)
        if np.all(np.abs(x_init - x_ss) <= self.halfwidth):  # in the band: can it stay?
            ctrl = control_pattern(1.0, m) * u_hat
            for label, _, _, tdt, tu in starts or [("rest", None, None, *self._split_tail([], []))]:
                tried += 1
                raw = prob.solve(*args, np.zeros(m), ctrl, tdt, tu, fix_entry_zero=np.ones(m, bool))
                consider(self._settle_result(raw, x_init, d, x_ss, tried, t_start))
                if best is not None:
                    break
            if best is not None:
                best.n_starts_tried, best.solve_time = tried, time.perf_counter() - t_start
                return best
        finals = []
        for label, dt0, u0, tdt, tu in starts[: self.max_starts]:
            tried += 1
            res, raw, margin = self._settle_from(prob, args, dt0, u0, tdt, tu, tried, t_start)
            finals.append((u0, raw, margin, res))
            consider(res)
        if best is None:  # the retry ladder, only after a failure (a success above is kept bit for bit)
            for rung in range(3):
                if rung == 0:  # warm re-solves of the starts that stopped without converging
                    for u0, raw, margin, res in finals:
                        if res.status not in IPOPT_OK:
                            consider(self._settle_from(prob, args, None, u0, None, None, tried, t_start, warm=2,
                                                       raw=raw, margin=margin)[0])
                else:
                    prob_r = prob if rung == 1 else self._settle_fine_problem()
                    ladder = self._settle_extra_starts(x_init, x3_ref, d, x_ss, prob_r.K, starts)
                    if rung == 2:
                        ladder = [(lb, dt0, u0, *self._split_tail(tdt, tu, prob_r.K))
                                  for lb, dt0, u0, tdt, tu in starts] + ladder
                    for label, dt0, u0, tdt, tu in ladder:
                        tried += 1
                        consider(self._settle_from(prob_r, args, dt0, u0, tdt, tu, tried, t_start, warm=2)[0])
                    if best is not None:
                        prob = prob_r
                if best is not None:
                    break
        if best is None:
            raise SolverError(
                f"settle STPM found no verified entry + tail in {tried} starts (x3_ref={x3_ref:g}, d={d:g})",
                status=last_status,
                residual=best_residual,
            )
        polished = self._polish_settle(best, args, x_init, d, x_ss, tried, t_start, prob)
        if polished is not None and polished.T <= best.T * (1 + 1e-7):
            best = polished
        best.n_starts_tried, best.solve_time = tried, time.perf_counter() - t_start
        return best

    def _polish_settle(self, res, args, x_init, d, x_ss, tried, t_start, prob=None):
        """As :meth:`_polish` for the entry arcs of a settle solution (None if nothing to pin or it fails)."""
        prob = self.settle_problem if prob is None else prob
        raw_d, raw_u = res.raw_durations, res.raw_controls
        T = float(np.sum(raw_d))
        if T == 0.0:
            return None
        live = raw_d > ZERO_ARC
        x0_start = x_init[0] + np.concatenate([[0.0], np.cumsum(raw_u * raw_d)[:-1]]) / self.a.tau0
        off_limit = (raw_u == 0.0) & (np.abs(x0_start) < self.a.x0_hat * (1 - 1e-6))
        remnant = live & ((raw_d < 1e-6 * T) | off_limit)
        if not remnant.any():
            return None
        fix = remnant | ~live
        tail_d, tail_u = self._split_tail(res.tail_durations, res.tail_controls, prob.K)
        raw = prob.solve(*args, np.where(fix, 0.0, raw_d), raw_u, tail_d, tail_u, fix_entry_zero=fix)
        out = self._settle_result(raw, x_init, d, x_ss, tried, t_start)
        return out if out.success else None

    # ------------------------------------------------------------ the paper's way
    def solve_cobyla(self, x_init, x3_ref: float, d: float = 0.0, target: str = "band", maxiter: int = 20000,
                     start: str = "geometric"):
        """The paper's approach: scipy COBYLA on the same durations formulation, one start.

        ``start="geometric"`` uses the Ipopt STPM's first start; ``"generic"`` equal arcs of
        half a radian of the resonance, the sequence beginning with the sign of the step.
        The constraints are the same CasADi expressions as the Ipopt NLP's (evaluated
        numerically, no derivatives); equality targets become two inequalities.  The
        result goes through the same verification.

        Returns ``(STPMResult, reported_success)``; the result's ``success`` is COBYLA's
        own report and the verification together.
        """
        t_start = time.perf_counter()
        x_init = self._check(x_init, x3_ref, d, target)
        x_ss = self.am.x_ss(x3_ref, d)
        prob = self.problems[target]
        y_ref = x_ss[[0, 2, 3]] if target == "point" else x_ss
        if start == "geometric":
            ctrl, dt0 = self._starts(x_init, x3_ref, d)[0]
        else:
            ctrl = control_pattern(1.0 if x3_ref >= x_init[3] else -1.0, self.n_arcs)
            dt0 = np.full(self.n_arcs, 0.5 / self.a.omega_c)
        p = prob._params(x_init, d, y_ref, self.halfwidth, ctrl * self.a.u_hat)
        G = prob.constraints
        lb, ub = prob.lbg, prob.ubg
        ilb, iub = np.isfinite(lb), np.isfinite(ub)

        def cons(w):
            g = np.asarray(G(w, p)).ravel()
            return np.concatenate([g[ilb] - lb[ilb], ub[iub] - g[iub]])

        r = minimize(
            lambda w: float(np.sum(w)), dt0 / prob.t_scale, method="COBYLA",
            constraints=[{"type": "ineq", "fun": cons}], bounds=[(0.0, None)] * self.n_arcs,
            options={"maxiter": maxiter, "rhobeg": 0.2, "catol": 1e-8, "tol": 1e-10},
        )
        status = "COBYLA: " + str(r.message)
        res = self._result(np.maximum(r.x, 0.0) * prob.t_scale, ctrl * self.a.u_hat, x_init, d, x_ss, target,
                           status, int(r.nfev), 1, t_start)
        res.success = bool(r.success) and res.success
        return res, bool(r.success)
