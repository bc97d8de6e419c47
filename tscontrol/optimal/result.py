"""Result objects of the reference time-optimal solvers."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

#: Arcs shorter than this [s] are zero-length: dropped from the effective structure.
ZERO_ARC = 1e-10


def control_label(u, u_hat: float) -> str:
    """``'+u'``, ``'0'`` or ``'-u'`` for a scalar control; ``'v(|v|/u_hat, angle deg)'`` for a vector."""
    u = np.atleast_1d(np.asarray(u, float))
    if u.size == 1:
        v = u[0] / u_hat
        if abs(v) < 1e-9:
            return "0"
        if abs(abs(v) - 1.0) < 1e-9:
            return "+u" if v > 0 else "-u"
        return f"{v:+.3f}u"
    return f"v({np.hypot(*u[:2]) / u_hat:.2f},{np.degrees(np.arctan2(u[1], u[0])):.0f}deg)"


def merge_arcs(durations, controls, zero_arc: float = ZERO_ARC, atol: float = 1e-9):
    """Drop zero-length arcs and merge neighbours with equal controls.

    Returns ``(durations (k,), controls (k, nu))``.
    """
    durations = np.asarray(durations, float).ravel()
    controls = np.asarray(controls, float)
    controls = controls.reshape(durations.size, -1) if durations.size else controls.reshape(0, max(1, controls.ndim - 1))
    out_d, out_u = [], []
    for dt, u in zip(durations, controls):
        if dt <= zero_arc:
            continue
        if out_u and np.max(np.abs(out_u[-1] - u)) <= atol * max(1.0, np.max(np.abs(u))):
            out_d[-1] += dt
        else:
            out_d.append(float(dt))
            out_u.append(u.copy())
    nu = controls.shape[1]
    return np.array(out_d), (np.array(out_u) if out_u else np.zeros((0, nu)))


@dataclass
class STPMResult:
    """A verified time-optimal solution of the switching-time problem.

    Attributes
    ----------
    T : float
        Minimum time to the target [s], eq. (28); for the ``"settle"`` target the entry time:
        the least time after which the state stays in the band for good.
    durations : ndarray (k,)
        Durations of the effective arcs [s] (zero-length arcs dropped, equal neighbours merged).
    controls : ndarray (k,) or (k, 2)
        Control of each effective arc: ``u`` [V] for the abstract model, ``(v_d, v_q)`` [V]
        for the drive.
    switch_times : ndarray (k-1,)
        Instants of the control switches [s].
    structure : str
        The effective switching structure, e.g. ``"+u, 0, -u, 0, +u"``.
    status : str
        Ipopt's return status of the accepted start (``"Trivial"`` if the initial state
        already is in the target).
    success : bool
        True: the solution passed the independent verification (only such results are returned).
    terminal_error : float
        Re-simulated distance from the target, each state scaled by its natural range
        (``2 x0_hat, 2 r, 2 r, 2 x0_hat/sigma``); 0 inside a box target.
    max_constraint_violation : float
        Re-simulated worst path-constraint violation, relative to the bound
        (``|x0|/x0_hat - 1`` for the abstract model, ``|i_s|/I_max - 1`` for the drive), 0 if none.
    solve_time : float
        Wall time of the whole call (all starts and verifications) [s].
    n_starts_tried : int
    target : str
        ``"band"``, ``"point"`` or ``"settle"``.
    model : str
        ``"abstract"`` or ``"drive"``.
    x_init, x_final : ndarray
        Initial and re-simulated final state (abstract coordinates, eq. (9)).
    x_ss : ndarray
        The steady state eq. (14) the target is centred at.
    raw_durations, raw_controls : ndarray
        All ``m`` arcs as the NLP returned them.
    iterations : int
        Ipopt iterations of the accepted start.
    verification : str
        How the result was re-simulated (e.g. ``"expm"``, ``"DOP853"``, ``"cvodes"``).
    tail_durations, tail_controls : ndarray (j,), (j,) or (j, 2)
        ``"settle"`` only (empty otherwise): the tail arcs after ``T`` that keep the state in
        the band and end on ``x_ss`` [s], [V].  ``x_final`` is the state at the tail's end.
    band_excess : float
        ``"settle"`` only: the worst excess of the re-simulated tail over the band on the
        fine verification grid, relative to the half-width (0 if it stays inside).
    """

    T: float
    durations: np.ndarray
    controls: np.ndarray
    switch_times: np.ndarray
    structure: str
    status: str
    success: bool
    terminal_error: float
    max_constraint_violation: float
    solve_time: float
    n_starts_tried: int
    target: str
    model: str
    x_init: np.ndarray
    x_final: np.ndarray
    x_ss: np.ndarray
    raw_durations: np.ndarray
    raw_controls: np.ndarray
    iterations: int = 0
    verification: str = ""
    tail_durations: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tail_controls: np.ndarray = field(default_factory=lambda: np.zeros(0))
    band_excess: float = 0.0
    _sampler: Callable | None = field(default=None, repr=False, compare=False)

    @property
    def T_total(self) -> float:
        """``T`` plus the tail [s] (``T`` for the band and point targets)."""
        return self.T + float(np.sum(self.tail_durations))

    def _all_arcs(self):
        d = np.concatenate([np.asarray(self.durations, float), np.asarray(self.tail_durations, float)])
        c = np.asarray(self.controls)
        if len(self.tail_durations):
            tc = np.asarray(self.tail_controls)
            tc = tc.reshape(len(self.tail_durations), -1)
            c = np.concatenate([c.reshape(len(self.durations), tc.shape[1]), tc])
            c = c.ravel() if c.shape[1] == 1 else c
        return d, c

    def sample(self, t) -> np.ndarray:
        """Abstract state (len(t), 4) at times ``t`` [s] in ``[0, T_total]`` (exact re-simulation)."""
        t = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.T_total)
        return self._sampler(t)

    def trajectory(self, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
        """``(t (n',), x (n', 4))``: ``n`` uniform instants plus every switching instant
        (over the entry and, for ``"settle"``, the tail)."""
        if not len(self.tail_durations):
            t = np.union1d(np.linspace(0.0, self.T, n), self.switch_times)
            return t, self.sample(t)
        d, _ = self._all_arcs()
        t = np.union1d(np.linspace(0.0, self.T_total, n), np.cumsum(d)[:-1])
        return t, self.sample(t)

    def control_at(self, t) -> np.ndarray:
        """The control applied at times ``t`` [s] (piecewise constant, right-continuous;
        over the entry and the tail)."""
        t = np.atleast_1d(np.asarray(t, float))
        if not len(self.tail_durations):
            idx = np.searchsorted(self.switch_times, t, side="right")
            return np.asarray(self.controls)[np.minimum(idx, len(self.durations) - 1)]
        d, c = self._all_arcs()
        idx = np.searchsorted(np.cumsum(d)[:-1], t, side="right")
        return np.asarray(c)[np.minimum(idx, len(d) - 1)]

    def to_dict(self) -> dict:
        """Plain-data summary (JSON-serialisable)."""
        ctrl = np.asarray(self.controls)
        return {
            "model": self.model,
            "target": self.target,
            "T": self.T,
            "durations": [float(v) for v in self.durations],
            "controls": ctrl.tolist(),
            "switch_times": [float(v) for v in self.switch_times],
            "structure": self.structure,
            "status": self.status,
            "success": self.success,
            "terminal_error": self.terminal_error,
            "max_constraint_violation": self.max_constraint_violation,
            "solve_time": self.solve_time,
            "n_starts_tried": self.n_starts_tried,
            "iterations": self.iterations,
            "verification": self.verification,
            "x_init": [float(v) for v in self.x_init],
            "x_final": [float(v) for v in self.x_final],
            "x_ss": [float(v) for v in self.x_ss],
            **({"T_total": self.T_total, "tail_durations": [float(v) for v in self.tail_durations],
                "tail_controls": np.asarray(self.tail_controls).tolist(), "band_excess": self.band_excess}
               if self.target == "settle" else {}),
        }


@dataclass
class SampledLimitResult:
    """The sampled-time limit: fewest samples ``N*`` of period ``h`` to reach the target.

    Attributes
    ----------
    N : int
        Minimum number of zero-order-hold samples (no sampled controller can do better).
    h : float
        Sampling period [s].
    T : float
        ``N h`` [s].
    u : ndarray (N,)
        A feasible control sequence [V] reaching the target in ``N`` samples.
    x : ndarray (N+1, 4)
        Its sampled trajectory (exact ZOH).
    status : str
        ``"Optimal"`` (``N-1`` infeasible, ``N`` feasible, certified by HiGHS).
    target : str
    n_lp : int
        Number of linear programmes solved.
    solve_time : float
        [s].
    """

    N: int
    h: float
    T: float
    u: np.ndarray
    x: np.ndarray
    status: str
    target: str
    n_lp: int
    solve_time: float
    #: ``"settle"`` only: the lower bound of the bracket (see :class:`SettleBracketResult`).
    N_lower: int | None = None
    M: int | None = None

    @property
    def T_lower(self) -> float | None:
        """``N_lower h`` [s] (``"settle"`` only)."""
        return None if self.N_lower is None else self.N_lower * self.h

    def to_dict(self) -> dict:
        out = {"N": self.N, "h": self.h, "T": self.T, "status": self.status, "target": self.target,
               "n_lp": self.n_lp, "solve_time": self.solve_time, "u": [float(v) for v in self.u]}
        if self.target == "settle":
            out.update(N_lower=self.N_lower, T_lower=self.T_lower, M=self.M)
        return out


@dataclass
class SettleBracketResult:
    """The sampled settle limit, bracketed by two exact LPs (HiGHS).

    With ZOH samples of period ``h``, ``|u_k| <= u_hat`` and ``|x0_k| <= x0_hat`` at every
    sample:

    * lower: the fewest ``N`` after which an admissible input keeps the state in the band
      at the samples ``N, ..., N + M`` (a relaxation: staying ``M`` samples is necessary
      to stay for good);
    * upper: the same and ``x_{N+M} = x_ss`` (an equilibrium: the state can stay for good),
      the admissible value.

    Attributes
    ----------
    N_lower, N_upper : int
        Each certified: ``N - 1`` infeasible, ``N`` feasible.
    h : float
        Sampling period [s].
    M : int
        Samples the state must stay in the band after ``N``.
    T_lower, T_upper : float
        ``N_lower h``, ``N_upper h`` [s].
    u_lower, u_upper : ndarray (N + M,)
        Feasible input sequences [V] of the two LPs.
    x_lower, x_upper : ndarray (N + M + 1, 4)
        Their sampled trajectories (exact ZOH).
    status : str
        ``"Optimal"``.
    n_lp : int
    solve_time : float
        [s].
    """

    N_lower: int
    N_upper: int
    h: float
    M: int
    u_lower: np.ndarray
    x_lower: np.ndarray
    u_upper: np.ndarray
    x_upper: np.ndarray
    status: str
    n_lp: int
    solve_time: float

    @property
    def T_lower(self) -> float:
        return self.N_lower * self.h

    @property
    def T_upper(self) -> float:
        return self.N_upper * self.h

    def to_dict(self) -> dict:
        return {"N_lower": self.N_lower, "N_upper": self.N_upper, "h": self.h, "M": self.M,
                "T_lower": self.T_lower, "T_upper": self.T_upper, "status": self.status, "n_lp": self.n_lp,
                "solve_time": self.solve_time}
