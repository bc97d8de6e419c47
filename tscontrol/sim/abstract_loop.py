"""Compiled closed loop of the SQTOC on the sampled abstract model.

One period: the SQTOC (:func:`tscontrol.control.sqtoc.sqtoc_function`) maps the state to
``T_e*``; the inner torque loop the paper assumes (section 4.4) is dead-beat with a slew
limit, ``u = clip(tau0 (T_e* - x0)/h, -u_hat, u_hat)``; the plant advances by the exact
zero-order hold of eq. (11) at ``h`` (``abstract_model(plant_pars).step``).  With
``delay=True`` the reference computed from ``x[k]`` is applied one period later (a
one-sample computation delay), compensated by default by
feeding the SQTOC the controller model's prediction of the state one period ahead.

Controller + plant form one CasADi step Function, iterated with ``Function.mapaccum``; the
loop Function is built once per (controller pars, plant pars, config, delay, horizon) and
cached, so a harness running thousands of cases pays the construction once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from tscontrol._build import have_compiler, jit_function  # noqa: F401  (have_compiler: used by benchmarks)
from tscontrol.cases import Case
from tscontrol.control.sqtoc import MODES, SQTOCConfig, sqtoc_function
from tscontrol.errors import InputError
from tscontrol.models.abstract import abstract_model, abstract_state
from tscontrol.params import DrivePars
from tscontrol.targets import band_halfwidth, in_band, time_to_band

#: Horizons are rounded up to a multiple of this many periods (fewer compiled loops).
CHUNK = 256
#: Runs at least this long [s] are JIT-compiled by default (when a C compiler exists).
JIT_MIN_DURATION = 0.5


@dataclass
class AbstractRun:
    """A closed-loop run on the abstract model.

    Attributes
    ----------
    t : (N+1,) time [s]; ``x[k]`` is the state at ``t[k]``.
    x : (N+1, 4) abstract state.
    T_e_ref, u, mode, lqr_active : (N,) controller output, applied actuation [V], mode
        code (:data:`tscontrol.control.sqtoc.MODES`) and LQR flag for period ``k``.
    x3_ref, d : reference and load [Nm].
    x_ss : (4,) the plant's steady state eq. (14).
    pars, plant_pars : controller and plant parameters.
    """

    t: np.ndarray
    x: np.ndarray
    T_e_ref: np.ndarray
    u: np.ndarray
    mode: np.ndarray
    lqr_active: np.ndarray
    x3_ref: float
    d: float
    x_ss: np.ndarray
    pars: DrivePars
    plant_pars: DrivePars
    h: float = field(default=0.0)

    # ------------------------------------------------------------------ metrics
    @property
    def halfwidth(self) -> np.ndarray:
        return band_halfwidth(self.plant_pars)

    def time_to_band(self) -> float:
        """First time after which the state stays in the target band (``inf`` if never)."""
        return time_to_band(self.t, self.x, self.x_ss, self.halfwidth)

    def entry_time(self) -> float:
        """First time the state is in the band (``inf`` if never)."""
        inside = in_band(self.x, self.x_ss, self.halfwidth)
        idx = np.flatnonzero(inside)
        return float(self.t[idx[0]]) if idx.size else math.inf

    def leaves_band_after_entry(self, window: float = 0.05) -> bool:
        """Whether the state leaves the band within ``window`` s after first entering it."""
        inside = in_band(self.x, self.x_ss, self.halfwidth)
        idx = np.flatnonzero(inside)
        if not idx.size:
            return False
        k0 = idx[0]
        k1 = np.searchsorted(self.t, self.t[k0] + window, side="right")
        return bool(not np.all(inside[k0:k1]))

    def max_abs_x0(self) -> float:
        return float(np.max(np.abs(self.x[:, 0])))

    def overshoot(self) -> float:
        """Overshoot of ``T_s`` beyond the reference, in the direction of the step [Nm] (>= 0)."""
        step = self.x3_ref - self.x[0, 3]
        if step == 0:
            return float(np.max(np.abs(self.x[:, 3] - self.x3_ref)))
        return float(max(0.0, np.max(np.sign(step) * (self.x[:, 3] - self.x3_ref))))

    def mode_times(self) -> dict:
        """Time spent in each mode [s]."""
        return {name: float(np.sum(self.mode == code) * self.h) for name, code in MODES.items()}

    def mode_fractions(self) -> dict:
        n = max(len(self.mode), 1)
        return {name: float(np.sum(self.mode == code) / n) for name, code in MODES.items()}

    def lqr_takeover_time(self) -> float:
        idx = np.flatnonzero(self.lqr_active > 0.5)
        return float(self.t[idx[0]]) if idx.size else math.inf

    def reversals_after_takeover(self, tol: float | None = None) -> int:
        """Sign reversals of the torque-reference increment after the (last) LQR takeover.

        Increments smaller than ``tol`` (default ``1e-3 x0_hat``) are ignored.
        """
        act = self.lqr_active > 0.5
        if not act.any():
            return 0
        off = np.flatnonzero(~act)
        k0 = int(off[-1] + 1) if off.size and off[-1] + 1 < len(act) else int(np.flatnonzero(act)[0])
        if not act[k0:].all():
            return 0
        tol = 1e-3 * self.plant_pars.abstract.x0_hat if tol is None else tol
        dT = np.diff(self.T_e_ref[max(k0 - 1, 0):])
        sig = np.sign(dT[np.abs(dT) > tol])
        return int(np.sum(sig[1:] != sig[:-1])) if sig.size > 1 else 0

    def to_dict(self) -> dict:
        return {
            "time_to_band": self.time_to_band(),
            "max_abs_x0": self.max_abs_x0(),
            "overshoot": self.overshoot(),
            "modes": self.mode_times(),
            "lqr_takeover": self.lqr_takeover_time(),
        }


@lru_cache(maxsize=64)
def step_function(
    pars: DrivePars, plant_pars: DrivePars, config: SQTOCConfig, delay: bool, jit: bool = False, compensate: bool = True
) -> ca.Function:
    """One period: ``(z, p) -> (z_next, y)`` with ``z = [x(4), T_pending, lqr_prev, capture_prev]``,
    ``p = [d, x3_ref]`` and ``y = [T_e_ref, u, mode, lqr_active]``."""
    ap = plant_pars.abstract
    sq = sqtoc_function(pars, config)
    plant = abstract_model(plant_pars).step
    z = ca.SX.sym("z", 7)
    p = ca.SX.sym("p", 2)
    x, T_pend, lqr_prev, capture_prev = z[0:4], z[4], z[5], z[6]
    d, x3_ref = p[0], p[1]
    omega_m = 0.0 * x[2]  # the abstract model carries no absolute speed
    T_apply = T_pend
    u_pend = ca.fmin(ca.fmax(ap.tau0 * (T_pend - x[0]) / ap.h, -ap.u_hat), ap.u_hat)
    if plant_pars != pars:
        # x1 is a derived coordinate (eq. (9)); the controller forms it with its own k1, sigma
        # from the physical T_e and T_s, as an observer of the real drive would
        ac = pars.abstract
        T_e, x1, _, T_s = abstract_state(ac, x[0], x[2], x[3], 0.0)  # x2 is the speed difference itself
        x_obs = ca.vertcat(T_e, x1, x[2], T_s)
    else:
        x_obs = x
    if delay and compensate:
        # the controller's own model predicts the state at which its output will act
        ac = pars.abstract
        u_model = ca.fmin(ca.fmax(ac.tau0 * (T_pend - x_obs[0]) / ac.h, -ac.u_hat), ac.u_hat)
        x_ctrl = abstract_model(pars).step(x_obs, u_model, d)
    else:
        x_ctrl = x_obs
    out = sq(x_ctrl, d, x3_ref, lqr_prev, omega_m, capture_prev)
    T_new, mode, act = out[0], out[1], out[2]
    if not delay:
        T_apply = T_new
        u = ca.fmin(ca.fmax(ap.tau0 * (T_apply - x[0]) / ap.h, -ap.u_hat), ap.u_hat)
    else:
        u = u_pend
    x_next = plant(x, u, d)
    z_next = ca.vertcat(x_next, T_new, act, ca.if_else(mode == MODES["capture"], 1.0, 0.0))
    y = ca.vertcat(T_apply, u, mode, act)
    f = ca.Function("abstract_loop_step", [z, p], [z_next, y], ["z", "p"], ["z_next", "y"])
    return jit_function(f) if jit else f


@lru_cache(maxsize=64)
def loop_function(
    pars: DrivePars, plant_pars: DrivePars, config: SQTOCConfig, delay: bool, n_steps: int, jit: bool = False,
    compensate: bool = True,
) -> ca.Function:
    """The loop over ``n_steps`` periods: ``(z0, p) -> (Z, Y)`` (cached).

    ``jit=True`` compiles the step (:func:`tscontrol._build.jit_function`, about 0.5 s once
    per parameter set and config, then cached on disk): about 2x faster per period than the
    SX virtual machine.
    """
    step = step_function(pars, plant_pars, config, delay, jit, compensate)
    # mapaccum wants the parameter repeated per step: wrap so that p is broadcast.
    acc = step.mapaccum("abstract_loop", n_steps, [0], [0])
    z0 = ca.MX.sym("z0", 7)
    p = ca.MX.sym("p", 2)
    Z, Y = acc(z0, ca.repmat(p, 1, n_steps))
    return ca.Function("abstract_loop", [z0, p], [Z, Y], ["z0", "p"], ["Z", "Y"])


def simulate_abstract(
    pars: DrivePars,
    case_or_x_init,
    x3_ref: float | None = None,
    d: float | None = None,
    duration: float = 0.03,
    delay: bool = False,
    config: SQTOCConfig | None = None,
    plant_pars: DrivePars | None = None,
    jit: bool | None = None,
    compensate_delay: bool = True,
) -> AbstractRun:
    """Simulate the SQTOC closed loop on the sampled abstract model.

    Parameters
    ----------
    pars : DrivePars
        Controller parameters.
    case_or_x_init : Case or array (4,)
        A :class:`tscontrol.cases.Case` (gives ``x_init, x3_ref, d`` and its plant mismatch)
        or an initial abstract state.
    x3_ref, d : float, optional
        Reference and load [Nm] (override the case's).
    duration : float
        Simulated time [s].
    delay : bool
        One-sample computation delay: the reference computed at ``t_k`` acts on
        ``[t_{k+1}, t_{k+2}]``.
    compensate_delay : bool
        With ``delay``, feed the SQTOC the controller model's one-step prediction of the
        state (the usual delay compensation, exact without mismatch); ``False`` feeds it
        the measured state (the uncompensated delay destabilises the bang-bang end game).
    config : SQTOCConfig, optional
    plant_pars : DrivePars, optional
        Plant parameters (model mismatch); default: the case's plant or ``pars``.
    jit : bool, optional
        Compile the step (:func:`tscontrol._build.jit_function`).  Default: only for runs of at least
        ``JIT_MIN_DURATION`` seconds and when a compiler is present.
    """
    config = config or SQTOCConfig()
    if isinstance(case_or_x_init, Case):
        case = case_or_x_init
        x_init = np.asarray(case.x_init, float)
        x3_ref = case.x3_ref if x3_ref is None else x3_ref
        d = case.d if d is None else d
        if plant_pars is None:
            plant_pars = case.plant_pars(pars)
    else:
        x_init = np.asarray(case_or_x_init, float).ravel()
    if x_init.shape != (4,) or not np.all(np.isfinite(x_init)):
        raise InputError(f"x_init must be 4 finite numbers, got {x_init!r}")
    if x3_ref is None:
        raise InputError("x3_ref is required with an initial state")
    d = 0.0 if d is None else float(d)
    x3_ref = float(x3_ref)
    plant_pars = plant_pars or pars
    pars.abstract.check_reachable(x3_ref, d)
    if not (math.isfinite(duration) and duration > 0):
        raise InputError(f"duration must be a positive number of seconds, got {duration!r}")
    h = plant_pars.h
    n = int(math.ceil(duration / h - 1e-9))
    n_alloc = int(math.ceil(n / CHUNK) * CHUNK)
    if jit is None:
        jit = duration >= JIT_MIN_DURATION and have_compiler()
    F = loop_function(pars, plant_pars, config, bool(delay), n_alloc, bool(jit), bool(compensate_delay))
    z0 = np.concatenate([x_init, [x_init[0], 0.0, 0.0]])
    Z, Y = F(z0, np.array([d, x3_ref]))
    Z = np.asarray(Z)[:, :n]
    Y = np.asarray(Y)[:, :n]
    x = np.vstack([x_init, Z[0:4].T])
    x_ss = np.asarray(abstract_model(plant_pars).steady_state(x3_ref, d)).ravel()
    return AbstractRun(
        t=np.arange(n + 1) * h,
        x=x,
        T_e_ref=Y[0],
        u=Y[1],
        mode=np.rint(Y[2]).astype(int),
        lqr_active=Y[3],
        x3_ref=x3_ref,
        d=d,
        x_ss=x_ss,
        pars=pars,
        plant_pars=plant_pars,
        h=h,
    )
