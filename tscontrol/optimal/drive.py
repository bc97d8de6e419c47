"""The STPM on the full drive: dq PMSM with resistance, back-EMF and saliency, and the shaft.

The true time-optimal reference for the deployed drive.  The same
:class:`~tscontrol.optimal.switching.SwitchingTimeProblem` as for the abstract model, with

* state ``(i_d, i_q, omega_m, T_s, omega_l)`` (eq. (1) in the rotor frame; ``theta_m``
  does not enter the dq equations and is left out);
* per arc a constant stator-voltage vector ``(v_d, v_q)``, a decision variable in the disc
  ``v_d^2 + v_q^2 <= u_hat^2`` (the linear-modulation limit with the section 5 margin);
* ``i_d^2 + i_q^2 <= I_max^2`` at every sub-node (``n_sub + 1`` sub-intervals per arc);
* arc flows by time-scaled fixed-step RK4 in multiple shooting (states at the sub-nodes
  are decision variables);
* the target on the abstract coordinates eq. (9) of the drive state,
  ``(T_e, k1 (T_e - sigma T_s), omega_m - omega_l, T_s)``: the point ``x_ss`` (on
  ``T_e, omega_m - omega_l, T_s``) or the band box;
* ``"settle"``: entry arcs into the band, then tail arcs (free voltages and durations) that
  keep the abstract coordinates in the band at their sub-nodes and end on the abstract
  ``x_ss`` (:class:`~tscontrol.optimal.settle.SettleProblem`); verified by cvodes on a fine
  grid over the whole tail.  The abstract ``x_ss`` is a relative equilibrium: the torques
  hold while both inertias share the acceleration ``(T_e - T_l)/(J_m + J_l)``, as long as
  the back-EMF leaves the voltage to hold the current (not checked beyond the tail).

The initial guess comes from the abstract STPM solution (each abstract arc split into
sub-arcs, voltages with a back-EMF and resistance feed-forward projected into the disc).
Every solution is re-simulated with CasADi's cvodes (16 points per arc) and accepted only
within ``terminal_tol`` / ``path_tol``.  Piecewise-constant voltages cannot hold
``|i_s| = I_max`` exactly while the speed changes, so the result is the optimum over
``n_arcs`` constant-voltage arcs, an upper bound of the true optimum that tightens with
``n_arcs``.
"""

from __future__ import annotations

import math
import time

import casadi as ca
import numpy as np

from tscontrol.errors import InputError, SolverError
from tscontrol.models.abstract import abstract_state, x_ss
from tscontrol.models.drive import drive_model
from tscontrol.optimal.flows import rk4_flow
from tscontrol.optimal.result import STPMResult, control_label, merge_arcs
from tscontrol.optimal.settle import SettleProblem
from tscontrol.optimal.stpm import IPOPT_OK, AbstractSTPM, check_abstract_case, state_ranges
from tscontrol.optimal.switching import SwitchingTimeProblem
from tscontrol.optimal.verify import CvodesArcs
from tscontrol.params import DrivePars, electromagnetic_torque, mtpa_currents_for_torque, mtpa_torque
from tscontrol.targets import BAND_FRACTION, band_halfwidth


def drive5_model(pars: DrivePars) -> ca.Function:
    """``f5(x, v_dq, T_l)``: the dq drive without ``theta_m``; ``x = (i_d, i_q, omega_m, T_s, omega_l)``."""
    f = drive_model(pars).f_dq
    x, v, T_l = ca.SX.sym("x", 5), ca.SX.sym("v_dq", 2), ca.SX.sym("T_l")
    full = ca.vertcat(x[0], x[1], x[2], 0.0, x[3], x[4])
    xd = f(full, v, T_l)
    return ca.Function("f_drive5", [x, v, T_l], [ca.vertcat(xd[0], xd[1], xd[2], xd[4], xd[5])], ["x", "v_dq", "T_l"], ["xdot"])


def abstract_of_drive(pars: DrivePars) -> ca.Function:
    """``y(x5) -> (x0, x1, x2, x3)``, eq. (9) applied to the drive state."""
    a = pars.abstract
    x = ca.SX.sym("x", 5)
    T_e = electromagnetic_torque(pars, x[0], x[1])
    y = ca.vertcat(*abstract_state(a, T_e, x[2], x[3], x[4]))
    return ca.Function("abstract_of_drive", [x], [y], ["x"], ["y"])


def mtpa_for_torque(pars: DrivePars, T_e: float) -> tuple[float, float]:
    """MTPA currents ``(i_d, i_q)`` [A] that make the torque ``T_e`` [Nm], refused beyond ``I_max``."""
    if abs(T_e) > mtpa_torque(pars, pars.I_max) * (1 + 1e-12):
        raise InputError(f"torque {T_e:g} Nm needs more than I_max = {pars.I_max:g} A")
    return mtpa_currents_for_torque(pars, T_e)


def drive_state(pars: DrivePars, x_abstract, omega_l0: float = 0.0) -> np.ndarray:
    """Drive state (5,) for an abstract state: MTPA currents for ``x0``, ``omega_m = x2 + omega_l0``."""
    x = np.asarray(x_abstract, float)
    i_d, i_q = mtpa_for_torque(pars, x[0])
    return np.array([i_d, i_q, x[2] + omega_l0, x[3], omega_l0])


def feedforward_voltages(pars: DrivePars, flow: ca.Function, x5, d, durations, u_abstract) -> np.ndarray:
    """Voltage vectors (k, 2) that make the drive follow abstract controls ``u`` (eq. (6)) arc by arc.

    ``v_q = u + r_s i_q + omega_m (L_d i_d + psi_m)``, ``v_d = r_s i_d - omega_m L_q i_q`` at each
    arc's start state (simulated with ``flow``), projected into the disc of radius ``u_hat``.
    """
    u_hat = pars.abstract.u_hat
    V, xk = [], np.asarray(x5, float)
    for dt, u in zip(durations, u_abstract):
        i_d, i_q, w_m = xk[0], xk[1], xk[2]
        v_q = u + pars.r_s * i_q + w_m * (pars.L_d * i_d + pars.psi_m)
        v_d = pars.r_s * i_d - w_m * pars.L_q * i_q
        n = math.hypot(v_d, v_q)
        if n > u_hat:
            v_d, v_q = v_d * u_hat / n, v_q * u_hat / n
        V.append([v_d, v_q])
        xk = np.asarray(flow(dt, xk, [v_d, v_q], d)).ravel()
    return np.array(V)


class _Problems(dict):
    """``{target: SwitchingTimeProblem}``, each built by its factory on first access."""

    def __init__(self, factories: dict):
        super().__init__()
        self._factories = factories

    def __missing__(self, target):
        self[target] = problem = self._factories[target]()
        return problem


#: Where no start of the drive's settle target verifies (the band fails between the tail's
#: sub-nodes), the starts are solved again with this many times the band sub-nodes per tail
#: arc (2 -> 6: cases 0 and 52 of the 60 default ``drive-avg`` cases of Table 1).
SETTLE_SUB_RETRY = 3


class DriveSTPM:
    """Switching-time time-optimal solver on the full dq drive (built once).

    Parameters
    ----------
    pars : DrivePars
    n_arcs : int
        Constant-voltage arcs (default 11).
    n_sub : int
        Extra sub-nodes per arc for ``|i_s| <= I_max`` (default 3: 4 sub-intervals).
    rk4_steps : int
        RK4 steps per sub-interval (default 2).
    terminal_tol, path_tol : float
        Verification tolerances (scaled terminal error; relative current overshoot
        between and at sub-nodes).
    max_starts : int
    band : float
        Band half-width as a fraction of each natural range (default 1 %).
    n_tail, n_sub_tail, tail_max : int, int, float
        ``"settle"``: tail arcs, band sub-nodes per tail arc, bound of the tail [s] (default
        as :class:`~tscontrol.optimal.stpm.AbstractSTPM`: 6, 2, ``240 h``).
    band_tol : float
        ``"settle"``: accepted excess of the cvodes-simulated tail over the band, relative
        to the half-width (default 0.01: the RK4 transcription's error, as ``terminal_tol``).
    """

    def __init__(self, pars: DrivePars, n_arcs: int = 11, *, n_sub: int = 3, rk4_steps: int = 2,
                 terminal_tol: float = 1e-4, path_tol: float = 2e-3, max_starts: int = 2,
                 solver_options: dict | None = None, band: float = BAND_FRACTION, n_tail: int = 6,
                 n_sub_tail: int = 2, tail_max: float | None = None, band_tol: float = 1e-2):
        if n_arcs < 3:
            raise InputError(f"n_arcs must be >= 3, got {n_arcs}")
        self.pars, self.a = pars, pars.abstract
        self.band, self.band_tol = band, band_tol
        self.n_arcs, self.terminal_tol, self.path_tol, self.max_starts = int(n_arcs), terminal_tol, path_tol, max_starts
        a = self.a
        self.f5 = drive5_model(pars)
        self.y = abstract_of_drive(pars)
        self.ranges = state_ranges(pars)
        self.halfwidth = band_halfwidth(pars, band)
        x, v = ca.SX.sym("x", 5), ca.SX.sym("v", 2)
        path = ca.Function("i2", [x], [x[0] ** 2 + x[1] ** 2])
        disc = ca.Function("disc", [v], [(v[0] ** 2 + v[1] ** 2) / a.u_hat**2 - 1.0])
        y_point = ca.Function("y_point", [x], [self.y(x)[[0, 2, 3]]])
        opts = {"ipopt.tol": 1e-8, "ipopt.constr_viol_tol": 1e-9, "ipopt.max_iter": 500}
        opts.update(solver_options or {})
        common = dict(
            free_controls=True, u_lb=[-a.u_hat] * 2, u_ub=[a.u_hat] * 2, u_scale=[a.u_hat] * 2,
            control_constraint=disc, path=path, path_lb=[0.0], path_ub=[pars.I_max**2], path_scale=[pars.I_max**2],
            n_sub=n_sub, t_scale=1.0 / a.omega_c, dt_max=8 * np.pi / a.omega_c,
            x_scale=[pars.I_max, pars.I_max, a.r, a.x0_hat, a.r], multiple_shooting=True, solver_options=opts,
        )
        flow = rk4_flow(self.f5, rk4_steps, name="flow_drive_rk4")
        self.flow = flow
        # each target's NLP is built on its first solve (an Ipopt NLP of the drive costs about a
        # second to build; a batch row solves the band and the settle targets, never the point)
        self.problems = _Problems({
            "point": lambda: SwitchingTimeProblem(flow, n_arcs, target="point", target_map=y_point,
                                                  y_scale=self.ranges[[0, 2, 3]], name="stpm_drive_point", **common),
            "band": lambda: SwitchingTimeProblem(flow, n_arcs, target="box", target_map=self.y, y_scale=self.ranges,
                                                 name="stpm_drive_band", **common),
        })
        # the abstract optima that start the drive's NLP: Ipopt's, as before the SQP path (the drive's
        # settle NLP follows its start's path, as the abstract one does: docs/performance.md)
        self.abstract = AbstractSTPM(pars, band=band, n_tail=n_tail, n_sub_tail=n_sub_tail, tail_max=tail_max,
                                     nlp_method="ipopt")
        self.cvodes = CvodesArcs(self.f5, n_per_arc=16)
        self._settle_args = (flow, y_point, common)

    # ------------------------------------------------------------ guesses
    def _guess(self, x5, d, abs_res, split):
        """Arc durations and voltages from the abstract optimum: abstract arc i split into ``split[i]``."""
        a, P = self.a, self.pars
        dts, us = [], []
        for dt, u, k in zip(abs_res.durations, abs_res.controls, split):
            dts.extend([dt / k] * k)
            us.extend([u] * k)
        m = self.n_arcs
        while len(dts) < m:
            dts.append(1e-3 / a.omega_c)
            us.append(0.0)
        V = feedforward_voltages(P, self.flow, x5, d, dts, us)
        return np.array(dts[:m]), V[:m]

    def _splits(self, k_eff):
        m = self.n_arcs
        base = [1] * k_eff
        i = 0
        while sum(base) < m and k_eff:
            base[i % k_eff] += 1
            i += 1
        return base

    def _fine_cvodes(self):
        if getattr(self, "_fine", None) is None:
            self._fine = CvodesArcs(self.f5, n_per_arc=50)
        return self._fine

    # ------------------------------------------------------------ verify / result
    def _result(self, durations, controls, x5, d, x_ss, target, status, iters, tried, t_start):
        P = self.pars
        dur, ctr = merge_arcs(durations, controls, atol=1e-6)
        t, X = self.cvodes(x5, dur, ctr, d)
        Y = np.asarray(self.y.map(X.shape[0])(X.T)).T
        dev = np.abs(Y[-1] - x_ss)
        if target == "band":
            dev = np.maximum(dev - self.halfwidth, 0.0)
        term = float(np.max(dev / self.ranges))
        i_s = np.hypot(X[:, 0], X[:, 1])
        viol = float(max(0.0, np.max(i_s) / P.I_max - 1.0))
        v_over = float(np.max(np.hypot(ctr[:, 0], ctr[:, 1])) / self.a.u_hat - 1.0) if len(ctr) else 0.0
        ok = term <= self.terminal_tol and viol <= self.path_tol and v_over <= 1e-6
        y_fn = self.y

        def sampler(ts, _dur=dur, _ctr=ctr):
            """Abstract states at ``ts``, interpolated from a 50-points-per-arc cvodes run."""
            tt, XX = self._fine_cvodes()(x5, _dur, _ctr, d)
            Xi = np.column_stack([np.interp(ts, tt, XX[:, j]) for j in range(5)])
            return np.asarray(y_fn.map(len(ts))(Xi.T)).T

        return STPMResult(
            T=float(np.sum(dur)), durations=dur, controls=ctr,
            switch_times=np.cumsum(dur)[:-1],
            structure=", ".join(control_label(u, self.a.u_hat) for u in ctr) or "(none)",
            status=status, success=ok, terminal_error=term, max_constraint_violation=viol,
            solve_time=time.perf_counter() - t_start, n_starts_tried=tried, target=target, model="drive",
            x_init=Y[0], x_final=Y[-1], x_ss=x_ss, raw_durations=np.asarray(durations, float),
            raw_controls=np.asarray(controls, float), iterations=iters, verification="cvodes",
            _sampler=sampler,
        )

    # ------------------------------------------------------------ solve
    def solve(self, x5_init, x3_ref: float, d: float = 0.0, target: str = "band") -> STPMResult:
        """Minimum time from the drive state ``x5_init = (i_d, i_q, omega_m, T_s, omega_l)``.

        The target (``"band"``, ``"point"`` or ``"settle"``) is imposed on the abstract
        coordinates of the drive state (module docstring).

        Raises
        ------
        InputError, UnreachableReferenceError, InfeasibleTargetError
            Malformed or infeasible case.
        SolverError
            No start produced a solution verified by cvodes (its status and residual).
        """
        t_start = time.perf_counter()
        x5 = np.asarray(x5_init, float).ravel()
        if x5.shape != (5,) or not np.all(np.isfinite(x5)):
            raise InputError(f"drive state must be 5 finite numbers (i_d, i_q, omega_m, T_s, omega_l), got {x5!r}")
        if math.hypot(x5[0], x5[1]) > self.pars.I_max * (1 + 1e-9):
            raise InputError(f"initial current {math.hypot(x5[0], x5[1]):.4g} A exceeds I_max = {self.pars.I_max:g} A")
        x_abs = np.asarray(self.y(x5)).ravel()
        check_abstract_case(self.pars, x_abs, x3_ref, d, target, self.band)
        x_ss = np.asarray(self.abstract.am.x_ss(x3_ref, d))
        if target == "settle":
            return self._solve_settle(x5, x_abs, x3_ref, d, x_ss, t_start)
        abs_res = self.abstract._memo_solve(x_abs, x3_ref, d, target, full=True)
        prob = self.problems[target]
        y_ref = x_ss[[0, 2, 3]] if target == "point" else x_ss
        if abs_res.T == 0.0:
            return self._result(np.zeros(0), np.zeros((0, 2)), x5, d, x_ss, target, "Trivial", 0, 0, t_start)
        k = len(abs_res.durations)
        splits = [self._splits(k)]
        if k < self.n_arcs:  # a second start: the holds split finer than the ramps
            alt = [1] * k
            holds = [i for i, u in enumerate(abs_res.controls) if u == 0.0] or list(range(k))
            j = 0
            while sum(alt) < self.n_arcs:
                alt[holds[j % len(holds)]] += 1
                j += 1
            splits.append(alt)
        best, tried, last, resid = None, 0, "not started", np.inf
        for split in splits[: self.max_starts]:
            dt0, v0 = self._guess(x5, d, abs_res, split)
            raw = prob.solve(x5, d, y_ref, dt0, v0, halfwidth=self.halfwidth)
            tried += 1
            last = raw.status
            res = self._result(raw.durations, raw.controls, x5, d, x_ss, target, raw.status, raw.iterations, tried, t_start)
            resid = min(resid, max(res.terminal_error, res.max_constraint_violation))
            if raw.status in IPOPT_OK and res.success and (best is None or res.T < best.T):
                best = res
                break
        if best is None:
            raise SolverError(f"drive STPM found no verified solution in {tried} starts", status=last, residual=resid)
        best.n_starts_tried = tried
        best.solve_time = time.perf_counter() - t_start
        return best

    # ------------------------------------------------------------ settle
    @property
    def settle_problem(self) -> SettleProblem:
        """The drive's settle NLP (built on first use)."""
        return self._settle_problem(self.abstract.n_sub_tail)

    def _settle_problem(self, n_sub_tail: int) -> SettleProblem:
        """The settle NLP with ``n_sub_tail`` band sub-nodes per tail arc (each built on first use)."""
        built = self.__dict__.setdefault("_settle_nlps", {})
        if n_sub_tail not in built:
            flow, y_point, common = self._settle_args
            ab = self.abstract
            kw = {k: v for k, v in common.items() if k not in ("free_controls",)}
            name = "stpm_drive_settle" if n_sub_tail == ab.n_sub_tail else f"stpm_drive_settle_sub{n_sub_tail}"
            built[n_sub_tail] = SettleProblem(
                flow, self.n_arcs, ab.n_tail, free_controls=True, band_map=self.y, target_map=y_point,
                n_sub_tail=n_sub_tail, y_scale=self.ranges, z_scale=self.ranges[[0, 2, 3]],
                tail_max=ab.tail_max, name=name, **kw,
            )
        return built[n_sub_tail]

    def _settle_result(self, raw, x5, d, x_ss, tried, t_start):
        P = self.pars
        dur, ctr = merge_arcs(raw.durations, raw.controls, atol=1e-6)
        tdur, tctr = merge_arcs(raw.tail_durations, raw.tail_controls, atol=1e-6)
        _, Xe = self.cvodes(x5, dur, ctr, d)
        _, Xt = self._fine_cvodes()(Xe[-1], tdur, tctr, d)
        Yt = np.asarray(self.y.map(Xt.shape[0])(Xt.T)).T
        excess = float(max(0.0, np.max((np.abs(Yt - x_ss) - self.halfwidth) / self.halfwidth)))
        term = float(np.max(np.abs(Yt[-1] - x_ss) / self.ranges))
        i_s = np.hypot(np.concatenate([Xe[:, 0], Xt[:, 0]]), np.concatenate([Xe[:, 1], Xt[:, 1]]))
        viol = float(max(0.0, np.max(i_s) / P.I_max - 1.0))
        allv = np.concatenate([ctr.reshape(-1, 2), tctr.reshape(-1, 2)])
        v_over = float(np.max(np.hypot(allv[:, 0], allv[:, 1])) / self.a.u_hat - 1.0) if len(allv) else 0.0
        ok = (raw.status in IPOPT_OK and term <= self.terminal_tol and viol <= self.path_tol and v_over <= 1e-6
              and excess <= self.band_tol)
        y_fn = self.y
        all_d, all_u = np.concatenate([dur, tdur]), np.concatenate([ctr.reshape(-1, 2), tctr.reshape(-1, 2)])

        def sampler(ts):
            """Abstract states at ``ts``, interpolated from a 50-points-per-arc cvodes run of entry and tail."""
            tt, XX = self._fine_cvodes()(x5, all_d, all_u, d)
            Xi = np.column_stack([np.interp(ts, tt, XX[:, j]) for j in range(5)])
            return np.asarray(y_fn.map(len(ts))(Xi.T)).T

        Y0 = np.asarray(self.y(x5)).ravel()
        return STPMResult(
            T=float(np.sum(dur)), durations=dur, controls=ctr, switch_times=np.cumsum(dur)[:-1],
            structure=", ".join(control_label(u, self.a.u_hat) for u in ctr) or "(none)",
            status=raw.status, success=ok, terminal_error=term, max_constraint_violation=viol,
            solve_time=time.perf_counter() - t_start, n_starts_tried=tried, target="settle", model="drive",
            x_init=Y0, x_final=Yt[-1], x_ss=x_ss, raw_durations=np.asarray(raw.durations, float),
            raw_controls=np.asarray(raw.controls, float), iterations=raw.iterations, verification="cvodes",
            tail_durations=tdur, tail_controls=tctr, band_excess=excess, _sampler=sampler,
        )

    def _solve_settle(self, x5, x_abs, x3_ref, d, x_ss, t_start):
        """The settle target on the drive: warm start from the abstract settle optimum."""
        ab, m = self.abstract, self.n_arcs
        abs_res = ab.solve(x_abs, x3_ref, d, target="settle")
        k = len(abs_res.durations)
        tail_d, tail_u = ab._split_tail(abs_res.tail_durations, abs_res.tail_controls)
        starts = []
        if k == 0:
            starts.append((np.full(m, 1e-3 / self.a.omega_c), np.zeros(m), np.ones(m, bool)))
        else:
            for split in [self._splits(k)][: self.max_starts]:
                dts, us = [], []
                for dt, u, n in zip(abs_res.durations, abs_res.controls, split):
                    dts.extend([dt / n] * n)
                    us.extend([u] * n)
                while len(dts) < m:
                    dts.append(1e-3 / self.a.omega_c)
                    us.append(0.0)
                starts.append((np.array(dts[:m]), np.array(us[:m]), None))
        best, tried, last, resid = None, 0, "not started", np.inf
        args = (x5, d, x_ss, self.halfwidth, x_ss[[0, 2, 3]])
        # the tail's band is imposed at sub-nodes; only where no start verifies with the default
        # ones are they made 3x denser (SETTLE_SUB_RETRY), so a verified optimum never changes
        for n_sub in (ab.n_sub_tail, SETTLE_SUB_RETRY * ab.n_sub_tail):
            if best is not None:
                break
            best, tried, last, resid = self._settle_starts(self._settle_problem(n_sub), starts, args, x5, d, x_ss,
                                                           tail_d, tail_u, tried, t_start, last, resid)
        if best is None:
            raise SolverError(f"drive settle STPM found no verified entry + tail in {tried} starts", status=last,
                              residual=resid)
        best.n_starts_tried, best.solve_time = tried, time.perf_counter() - t_start
        return best

    def _settle_starts(self, prob, starts, args, x5, d, x_ss, tail_d, tail_u, tried, t_start, last, resid):
        """The starts of :meth:`_solve_settle` on one settle NLP: ``(best, tried, last, resid)``."""
        m, flow, best = self.n_arcs, self.flow, None
        for dts, us, fix in starts:
            V = feedforward_voltages(self.pars, flow, x5, d, np.concatenate([dts, tail_d]), np.concatenate([us, tail_u]))
            raw = prob.solve(*args, dts, V[:m], tail_d, V[m:], fix_entry_zero=fix)
            tried += 1
            res = self._settle_result(raw, x5, d, x_ss, tried, t_start)
            margin = 0.0
            for _ in range(2):  # the band failed only between the tail sub-nodes: tighten them and re-solve
                if res.success or raw.status not in IPOPT_OK or res.terminal_error > self.terminal_tol \
                        or res.max_constraint_violation > self.path_tol:
                    break
                margin = min(0.5, margin + 2.0 * res.band_excess)
                raw = prob.solve(*args, raw.durations, raw.controls, raw.tail_durations, raw.tail_controls,
                                 fix_entry_zero=fix, margin=margin)
                res = self._settle_result(raw, x5, d, x_ss, tried, t_start)
            last = raw.status
            resid = min(resid, max(res.terminal_error, res.max_constraint_violation, res.band_excess * self.band_tol))
            if res.success and (best is None or res.T < best.T):
                best = res
        return best, tried, last, resid

    def solve_abstract_state(self, x_abstract, x3_ref: float, d: float = 0.0, omega_l0: float = 0.0, target: str = "band"):
        """As :meth:`solve` from the drive state of an abstract state (MTPA currents, see :func:`drive_state`)."""
        x_abstract = check_abstract_case(self.pars, x_abstract, x3_ref, d, target, self.band)
        return self.solve(drive_state(self.pars, x_abstract, omega_l0), x3_ref, d, target)


def solve_drive_step(pars: DrivePars, x3_ref: float, x3_from: float = 0.0, d: float = 0.0, omega_l0: float = 0.0,
                     target: str = "band", **kwargs) -> STPMResult:
    """Drive STPM of a step from rest (steady state) at ``x3_from`` to ``x3_ref`` [Nm]."""
    a = pars.abstract
    a.check_reachable(x3_from, d, name="x3_from")
    x_abs = x_ss(a, x3_from, d)
    return DriveSTPM(pars, **kwargs).solve_abstract_state(x_abs, x3_ref, d, omega_l0=omega_l0, target=target)
