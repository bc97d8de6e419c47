"""The whole controller of one period as one pure CasADi function, and a thin class around it.

Cascade of Fig. 1, evaluated at the sampling instant ``t_k`` (centre of the zero vector):

1. encoder angle -> electrical angle (half-count centring), Kalman **update** (eq. (1)
   mechanics, :mod:`tscontrol.control.kalman`);
2. phase currents -> Clarke -> Park with the estimated angle -> ``i_dq``, ``T_e`` (eq. (2));
3. PTC delay compensation: currents and torque at ``t_{k+1}`` under the duty cycles
   already loaded for ``[t_k, t_{k+1}]``;
4. Kalman **predict** to ``t_{k+1}`` with the mean torque of the period;
5. the abstract state (eq. (9)) at ``t_{k+1}`` and the load estimate ``d``;
6. the T_s reference: given (torque mode) or from the speed PI (speed mode), limited
   to the references reachable with ``d`` (eq. (14));
7. the SQTOC (``tscontrol.control.sqtoc``) -> ``T_e*`` for ``t_{k+2}``;
8. the PTC -> duty cycles for ``[t_{k+1}, t_{k+2}]``;
9. the protection (:mod:`tscontrol.control.safety`): over-current or dc-link trips latch
   a fault and the duty cycles become the zero vector (active short circuit).

Before all that, the raw inputs are checked (:func:`tscontrol.control.safety.data_checks`):
a non-finite or implausible measurement or reference, a stale sample (``sample_seq`` did not
advance) or a missed period (``tick`` did not advance by one) puts the controller into the
**safe state** (zero vector, zero torque reference, ``diag["safe_state"] = 1``, the bits in
``diag["fault_flags"]``); no invalid value enters the memory (the filter predicts on its
model through a bad sample).  After ``SafetyConfig.recovery_samples`` consecutive valid
samples it leaves the safe state; the first usable sample after the filter coasted
re-initialises the Kalman angle from the encoder and the current observer from the measured
currents; the LQR hysteresis flag is cleared in the safe state.  See ``docs/safety.md``.

Everything is SX with standard math only, so :func:`controller_step_function` can be
emitted as C as it is.  Every input (measurements, references, memory) is clipped to a
wide box first: any input, NaN and inf included, gives finite outputs and duty cycles in
``[0, 1]``.

Memory vector (``MEM_LABELS``, 71 entries): the Kalman prior at ``t_k`` (5) and its
covariance (25, row-major), the duty cycles loaded for the current period (3), the speed
PI's integrator (1), the SQTOC's LQR hysteresis flag (1), the PTC's prediction of the
rotor-frame currents at ``t_k`` (2, for the current observer), the latched trip bits of
:mod:`tscontrol.control.safety` (1: 1 over-current, 2 dc link), the last period counter
``tick`` and sample number ``sample_seq`` (-1: none yet), the count of consecutive valid
samples (saturating at ``recovery_samples``), the count of faults since the reset,
whether the filter coasted (had no usable measurement) in the last period, the T_s
reference of the last period (a move of more than the band half-width clears the LQR
flag: a new reference goes to the time-optimal law), and the adaptive filter's three
parameter estimates and rows 5-7 of its 8x8 covariance (24, row-major; zero and unused
unless ``KalmanConfig(adapt=True)``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from tscontrol.control.kalman import (
    ADAPT_LABELS, N_ADAPT, KalmanConfig, adaptive_initial_covariance, adaptive_predict_expressions,
    adaptive_update_expressions, kalman_design, kalman_expressions, wrap,
)
from tscontrol.control.ptc import PTCConfig, ptc_expressions
from tscontrol.control.safety import (
    COUNTER_MODULUS, FAULT_BITS, LATCHED_BITS, SafetyConfig, data_checks, fault_names, safety_expressions,
)
from tscontrol.control.speed import SpeedPIConfig, reachable_limits, speed_pi_expressions
from tscontrol.errors import InputError
from tscontrol.models.drive import torque_expr
from tscontrol.params import DrivePars
from tscontrol.targets import band_halfwidth

MEM_LABELS = (
    ("omega_m_prior", "theta_m_prior", "T_s_prior", "omega_l_prior", "T_l_prior")
    + tuple(f"P{i}{j}" for i in range(5) for j in range(5))
    + ("duty_a_loaded", "duty_b_loaded", "duty_c_loaded", "pi_integrator", "lqr_prev", "i_d_pred", "i_q_pred", "fault")
    + ("last_tick", "last_seq", "valid_count", "fault_count", "coasting", "T_s_ref_prev")
    # the adaptive filter's parameter estimates and rows 5-7 of its 8x8 covariance (zero and
    # unused unless KalmanConfig(adapt=True))
    + tuple(f"{n}_prior" for n in ADAPT_LABELS)
    + tuple(f"Pa{i}{j}" for i in range(N_ADAPT) for j in range(5 + N_ADAPT))
)
#: Index of the adaptive filter's first parameter estimate in the memory.
MEM_ADAPT = MEM_LABELS.index("a_Jm_prior")
_MEM_REF_PREV = MEM_LABELS.index("T_s_ref_prev")
N_MEM = len(MEM_LABELS)
DIAG_LABELS = (
    "T_e_meas", "T_e_next", "T_e_ref", "T_e_ref_lim", "T_e_pred", "T_s_ref",
    "sqtoc_mode", "lqr_active",
    "omega_m_hat", "theta_m_hat", "T_s_hat", "omega_l_hat", "T_l_hat",
    "v_alpha", "v_beta", "hexagon_margin", "sector", "lambda", "current_limited", "innovation",
    "x0", "x1", "x2", "x3", "pi_saturated", "i_d_meas", "i_q_meas", "fault",
    "fault_flags", "safe_state", "fault_count", "a_Jm", "a_Jl", "a_c",
)
MODE_TORQUE, MODE_SPEED = 0, 1
#: Missed periods the filter predicts over before the next update (more: the angle is taken
#: from the encoder when the safe state ends).
CATCH_UP_PERIODS = 3


@dataclass(frozen=True)
class ControllerConfig:
    """Configuration of the cascade.

    Parameters
    ----------
    ptc, kalman, speed : sub-configs
    sqtoc : object
        Passed to ``sqtoc_function(pars, config=...)`` unchanged.
    outer : casadi.Function or None
        Replaces the SQTOC by any Function with the SQTOC's signature (inputs
        ``x, d, x3_ref, lqr_prev, omega_m``; outputs beginning ``T_e_ref, mode,
        lqr_active``); for tests and experiments.
    ref_margin : float
        Torque-mode references are clipped to this fraction of the reachable range.
    current_margin : float
        The cascade works with the current limit ``current_margin * I_max``: the PTC limits
        the predicted current to it, and the SQTOC, the reachable range and the speed PI
        plan with the torque limit ``x0_hat`` of that current (so the outer loop never
        asks for a torque the inner loop will not make).  The 2 % margin keeps the *true*
        current below ``I_max`` under the measurement noise (0.05 A rms per phase) the
        PTC's prediction starts from.
    current_filter_gain : float
        The currents the cascade uses are ``i = i_pred + g (i_meas - i_pred)``, with
        ``i_pred`` the PTC's own one-period prediction made at the previous sample (a
        steady-state observer of the current with gain ``g``); ``g = 1`` uses the measured
        currents as they are.  ``g = 0.5`` reduces the white measurement noise in ``i``
        (and in the torque x0 the SQTOC sees) to ``sqrt(g/(2-g)) = 58 %`` at the cost of a
        slower correction of model errors (halved each period).
    encoder_offset : float
        Electrical angle of the d axis when the encoder reads 0 [rad el.] (the rig's
        commissioning value; 0: aligned).
    planning_modulation_margin : float or None
        The outer loops plan with ``u_hat = margin v_dc/sqrt(3)``; ``None``: the drive's
        ``modulation_margin`` (the PTC's hexagon).  A smaller value tells the SQTOC that the
        inner loop slews slower than eq. (7) (resistive drop, back-EMF).
    """

    ptc: PTCConfig = field(default_factory=PTCConfig)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)
    speed: SpeedPIConfig = field(default_factory=SpeedPIConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    sqtoc: Any = None
    outer: Any = field(default=None, compare=False, hash=False)
    ref_margin: float = 0.98
    current_margin: float = 0.98
    current_filter_gain: float = 1.0
    encoder_offset: float = 0.0
    planning_modulation_margin: float | None = None

    def key(self):
        return (self.ptc, self.kalman, self.speed, self.safety, repr(self.sqtoc), id(self.outer), self.ref_margin,
                self.current_margin, self.current_filter_gain, self.encoder_offset, self.planning_modulation_margin)

    @classmethod
    def robust(cls, **changes) -> "ControllerConfig":
        """Opt-in preset for a plant that departs from the model (``docs/deployment.md``).

        The defaults are tuned on the nominal plant; this preset settles about twice as fast
        under J_m, J_l, c +-20 % and psi_m +-10 % (``benchmarks/bench_robustness.py --preset
        robust``) at a cost of about 3 % in the nominal median time to band.  It changes:

        * Kalman filter: a shaft-torque random walk ``sigma_Ts_rate=0.25`` (the filter then
          corrects ``T_s`` directly instead of only through the load estimate, which absorbed
          the shaft oscillation under inertia or stiffness errors), ``sigma_Te=0.15``,
          ``sigma_Tl_rate=0.4``;
        * LQR weights ``q_scale=(1, 0.2, 0.25)``, ``r_frac=0.4`` (shaft-mode damping 0.23 at
          350 rad/s instead of 0.14 at 338 rad/s; the takeover region is still the computed
          invariant ellipsoid of :func:`~tscontrol.control.lqr.lqr_design`);
        * ``current_filter_gain=0.5`` (the current observer: less current noise in ``x0``).

        The numbers were chosen by a random search maximising the worst-case decay rate of
        the linearised loop, :func:`lqg_decay_rate`, over those eight mismatched plants
        (49 1/s instead of 16 1/s), with the standard deviation of the LQR's torque
        reference due to the estimation noise kept under 0.02 Nm (default: 0.006 Nm), then
        checked on the drive.  The T_s estimate stays biased under an inertia or
        torque-constant error (unobservable with the encoder and the currents).
        ``changes`` override fields of the result.
        """
        from tscontrol.control.lqr import LQRConfig
        from tscontrol.control.sqtoc import SQTOCConfig

        base = cls(
            sqtoc=SQTOCConfig(lqr=LQRConfig(q_scale=(1.0, 0.2, 0.25), r_frac=0.4)),
            kalman=KalmanConfig(sigma_Te=0.15, sigma_Tl_rate=0.4, sigma_Ts_rate=0.25),
            current_filter_gain=0.5,
        )
        return dataclasses.replace(base, **changes) if changes else base

    @classmethod
    def adaptive(cls, **changes) -> "ControllerConfig":
        """Opt-in preset for a plant whose inertias or stiffness are known to about 20 %.

        The :meth:`robust` preset with the adaptive Kalman filter
        (``KalmanConfig(adapt=True)``: it estimates the relative errors of ``1/J_m, 1/J_l,
        c`` on line, see :mod:`tscontrol.control.kalman`) and an LQR that keeps the state
        once it has it:

        * filter: ``sigma_adapt=0.05`` (prior standard deviation of each relative error;
          20 % errors are still found; a wider prior lets the estimates wander more on the
          nominal plant: 0.1 gave a 43 % median gap on 20 nominal cases against 34 %,
          ``docs/deployment.md``), ``sigma_Tl_rate=1.0``, the rest as in :meth:`robust`;
        * LQR weights ``q_scale=(1, 1, 1)``, ``r_frac=0.4``, and ``leave_fraction=1e6``: the
          LQR does not hand back when a model error carries the state out of the (nominal)
          invariant region; a new reference still goes back to the time-optimal law (the
          controller clears the LQR flag when ``T_s_ref`` moves by more than the band
          half-width).  With the linear filter this choice is worse (its ``T_s`` estimate
          under mismatch is too poor); with the adaptive one, handing back at ``10 c`` or
          ``25 c`` settled 140 and 151 of 160 benchmark runs against 158 (with a 0.1 prior).

        Chosen on 10 cases per scenario of ``benchmarks/bench_robustness.py`` among about
        twenty variants, then checked by a 70-point random search that found nothing with a
        clearly better worst case (``docs/deployment.md``, "Adaptive filter"), measured on
        20.  For a drive that can be commissioned, identifying it
        (:mod:`tscontrol.sim.commissioning`) and running the defaults is better.
        ``changes`` override fields of the result.
        """
        from tscontrol.control.lqr import LQRConfig
        from tscontrol.control.sqtoc import SQTOCConfig

        rob = cls.robust()
        base = dataclasses.replace(
            rob,
            sqtoc=SQTOCConfig(lqr=LQRConfig(q_scale=(1.0, 1.0, 1.0), r_frac=0.4, leave_fraction=1e6)),
            kalman=dataclasses.replace(rob.kalman, adapt=True, sigma_adapt=0.05, sigma_Tl_rate=1.0),
        )
        return dataclasses.replace(base, **changes) if changes else base


def planning_pars(pars: DrivePars, cfg: ControllerConfig) -> DrivePars:
    """The parameters the outer loops plan with: ``I_max`` reduced by ``current_margin``
    (and ``planning_modulation_margin`` if given)."""
    changes = {}
    if cfg.current_margin != 1.0:
        changes["I_max"] = pars.I_max * cfg.current_margin
    if cfg.planning_modulation_margin is not None:
        changes["modulation_margin"] = float(cfg.planning_modulation_margin)
    return pars.replace(**changes) if changes else pars


def outer_function(pars: DrivePars, cfg: ControllerConfig) -> ca.Function:
    """The outer (T_s) controller: ``cfg.outer`` or the SQTOC."""
    if cfg.outer is not None:
        return cfg.outer
    try:
        from tscontrol.control.sqtoc import sqtoc_function
    except ImportError as exc:  # pragma: no cover - only before the SQTOC exists
        raise InputError(f"the SQTOC is not available ({exc}); pass ControllerConfig(outer=...)") from None
    pp = planning_pars(pars, cfg)
    return sqtoc_function(pp, config=cfg.sqtoc) if cfg.sqtoc is not None else sqtoc_function(pp)


def controller_expressions(pars: DrivePars, cfg: ControllerConfig, i_abc, theta_enc, v_dc, ref, mode_sel, mem,
                           tick=-1.0, sample_seq=-1.0):
    a = planning_pars(pars, cfg).abstract
    ptc_cfg = dataclasses.replace(cfg.ptc, I_lim_fraction=cfg.ptc.I_lim_fraction * cfg.current_margin)
    lines = float(cfg.kalman.encoder_lines)
    sc = cfg.safety
    K = float(max(1, int(sc.recovery_samples)))
    mem = ca.fmin(ca.fmax(mem, -1e6), 1e6)
    # --- 0. data and timing checks on the raw inputs (tscontrol.control.safety)
    chk = data_checks(pars, sc, i_abc, theta_enc, v_dc, ref, tick, sample_seq, mem[38], mem[39])
    count_prev = mem[40]
    i_abc, theta_enc, v_dc, ref = chk["i_abc"], chk["theta_enc"], chk["v_dc"], chk["ref"]
    # --- sanitise every input
    i_abc = ca.fmin(ca.fmax(i_abc, -100.0 * pars.I_max), 100.0 * pars.I_max)
    theta_enc = ca.fmin(ca.fmax(theta_enc, -1e6), 1e6)
    v_dc = ca.fmin(ca.fmax(v_dc, 1.0), 1e5)
    ref = ca.fmin(ca.fmax(ref, -1e6), 1e6)
    speed_mode = mode_sel > 0.5
    x_prior_mem = mem[0:5]
    P_prior = ca.reshape(mem[5:30], 5, 5).T
    duty_loaded = ca.fmin(ca.fmax(mem[30:33], 0.0), 1.0)
    integ = mem[33]
    lqr_prev = ca.if_else(mem[34] > 0.5, 1.0, 0.0)

    # 1. Kalman update with the angle measured now (after a fault: the prior's angle from the encoder)
    theta_meas = wrap(pars.p * (theta_enc + math.pi / lines) + float(cfg.encoder_offset))
    # after missed periods: the prior is that of the first missed sample; predict its mean over
    # the missed periods (up to CATCH_UP_PERIODS) with the torque of the PTC's current
    # prediction (the covariance is not propagated over them: a few periods of Q)
    des = kalman_design(pars, cfg.kalman)
    Ad, Bd, Qk = ca.sparsify(ca.DM(des.Ad)), ca.sparsify(ca.DM(des.Bd)), ca.DM(des.Q)
    T_c = ca.fmin(ca.fmax(torque_expr(pars, mem[35], mem[36]), -1e4), 1e4)
    x_c = x_prior_mem
    A_j, S_j = np.eye(5), np.zeros((5, 1))
    m_missed = chk["missed_periods"]
    for j in range(1, CATCH_UP_PERIODS + 1):
        S_j = des.Ad @ S_j + np.asarray(des.Bd).reshape(5, 1)
        A_j = des.Ad @ A_j
        hit = m_missed > j - 0.5 if j == CATCH_UP_PERIODS else ca.logic_and(m_missed > j - 0.5, m_missed < j + 0.5)
        xj = ca.sparsify(ca.DM(A_j)) @ x_prior_mem + ca.sparsify(ca.DM(S_j)) * T_c
        xj[1] = wrap(xj[1])
        x_c = ca.if_else(hit, xj, x_c)
    x_prior_mem = x_c
    # the prior drifted if the filter coasted (no measurement) last period or more periods
    # were missed than the catch-up covers: then the angle is taken from the encoder
    drifted = ca.logic_or(mem[42] > 0.5, m_missed > CATCH_UP_PERIODS + 0.5)
    # an encoder angle far from the filter's confident prediction is a glitch
    bits = chk["bits"]
    valid_meas = chk["sample_ok"]
    if sc.innovation_max is not None:
        jump = ca.fabs(wrap(theta_meas - x_prior_mem[1])) > float(sc.innovation_max)
        confident = P_prior[1, 1] < (0.2 * float(sc.innovation_max)) ** 2
        glitch = ca.logic_and(ca.logic_and(valid_meas, ca.logic_not(drifted)), ca.logic_and(jump, confident))
        bits = bits + ca.if_else(glitch, float(FAULT_BITS["encoder_sample"]), 0.0)
        valid_meas = ca.logic_and(valid_meas, ca.logic_not(glitch))
    valid = bits < 0.5
    count_next = ca.if_else(valid, ca.fmin(count_prev + 1.0, K), 0.0)
    safe = count_next < K - 0.5  # also while recovering (valid, fewer than K in a row)
    reinit = ca.logic_and(valid_meas, drifted)  # first usable sample after the filter coasted
    x_prior = ca.vertcat(x_prior_mem[0], ca.if_else(reinit, theta_meas, x_prior_mem[1]), x_prior_mem[2:5])
    adapt = bool(cfg.kalman.adapt)
    if adapt:  # the extended filter: 5 states + 3 parameter errors, 8x8 covariance
        n_z = 5 + N_ADAPT
        Pa = ca.reshape(mem[MEM_ADAPT + N_ADAPT:MEM_ADAPT + N_ADAPT + N_ADAPT * n_z], n_z, N_ADAPT).T
        P_z = ca.vertcat(ca.horzcat(P_prior, Pa[:, 0:5].T), Pa)
        lim = float(cfg.kalman.adapt_limit)
        z_prior = ca.vertcat(x_prior, ca.fmin(ca.fmax(mem[MEM_ADAPT:MEM_ADAPT + N_ADAPT], -lim), lim))
        learn = ca.if_else(lqr_prev > 0.5, 0.0, 1.0) if cfg.kalman.adapt_hold_lqr else 1.0
        z_upd, P_z_upd, innov = adaptive_update_expressions(pars, cfg.kalman, z_prior, P_z, theta_meas, learn)
        z_upd = ca.if_else(valid_meas, z_upd, z_prior)
        P_z_upd = ca.if_else(valid_meas, P_z_upd, P_z)
        x_upd = z_upd[0:5]
    else:
        x_upd, _, _, innov = kalman_expressions(pars, cfg.kalman, x_prior, P_prior, theta_meas, 0.0)
    # an invalid sample: no measurement update (dead reckoning from the prior)
    x_upd = ca.if_else(valid_meas, x_upd, x_prior)
    innov = ca.if_else(valid_meas, innov, 0.0)
    omega_m, theta_m = x_upd[0], x_upd[1]

    # 2. currents
    i_al = (2.0 * i_abc[0] - i_abc[1] - i_abc[2]) / 3.0
    i_be = (i_abc[1] - i_abc[2]) / math.sqrt(3.0)
    c, s = ca.cos(theta_m), ca.sin(theta_m)
    i_dq_meas = ca.vertcat(c * i_al + s * i_be, -s * i_al + c * i_be)
    g = float(cfg.current_filter_gain)
    i_obs = ca.if_else(reinit, i_dq_meas, mem[35:37])  # the observer restarts from the measurement
    i_dq = i_dq_meas if g >= 1.0 else i_obs + g * (i_dq_meas - i_obs)
    i_dq = ca.if_else(valid_meas, i_dq, mem[35:37])  # invalid sample: the PTC's own prediction
    T_e_meas = torque_expr(pars, i_dq[0], i_dq[1])

    # 3. delay compensation (the PTC's own first stage)
    pre = ptc_expressions(pars, ptc_cfg, i_dq, omega_m, theta_m, duty_loaded, 0.0, v_dc)
    T_e_next = pre["T_e_next"]

    # 4. Kalman predict with the period-mean torque
    T_mean = 0.5 * (T_e_meas + T_e_next)
    if adapt:  # the prediction from the posterior, or from the prior through an invalid sample
        z_next, P_z_next = adaptive_predict_expressions(pars, cfg.kalman, z_upd, P_z_upd, T_mean)
        x_next, P_next = z_next[0:5], P_z_next[0:5, 0:5]
        adapt_mem = ca.vertcat(z_next[5:], ca.reshape(P_z_next[5:, :].T, N_ADAPT * n_z, 1))
        a_hat = z_upd[5:]
    else:
        _, x_next, P_next, _ = kalman_expressions(pars, cfg.kalman, x_prior, P_prior, theta_meas, T_mean)
        # invalid sample: predict only (eq. (1) mechanics with the predicted torque), P grows by Q
        x_dr = Ad @ ca.fmin(ca.fmax(x_prior, -1e6), 1e6) + Bd * ca.fmin(ca.fmax(T_mean, -1e4), 1e4)
        x_dr[1] = wrap(x_dr[1])
        P_dr = Ad @ ca.fmin(ca.fmax(P_prior, -1e6), 1e6) @ Ad.T + Qk
        P_dr = 0.5 * (P_dr + P_dr.T)
        x_next = ca.if_else(valid_meas, x_next, x_dr)
        P_next = ca.if_else(valid_meas, P_next, P_dr)
        adapt_mem = ca.DM.zeros(N_ADAPT * (6 + N_ADAPT), 1)
        a_hat = ca.DM.zeros(N_ADAPT, 1)

    # 5. abstract state at t_{k+1}, eq. (9)
    om_m1, T_s1, om_l1, d_hat = x_next[0], x_next[2], x_next[3], x_next[4]
    x_abs = ca.vertcat(T_e_next, a.k1 * (T_e_next - a.sigma * T_s1), om_m1 - om_l1, T_s1)

    # 6. T_s reference
    T_s_pi, integ_pi, sat = speed_pi_expressions(planning_pars(pars, cfg), cfg.speed, ref, om_l1, integ, d_hat)
    d_lim = ca.fmin(ca.fmax(d_hat, -10 * a.x0_hat), 10 * a.x0_hat)
    lo, hi = reachable_limits(planning_pars(pars, cfg), d_lim, cfg.ref_margin)
    T_s_given = ca.fmin(ca.fmax(ref, lo), hi)
    T_s_ref = ca.if_else(speed_mode, T_s_pi, T_s_given)
    # torque mode: the integrator tracks the reference (bumpless switch to speed mode)
    integ_next = ca.if_else(speed_mode, integ_pi, T_s_given)

    # 7. outer controller; a new reference (a move of more than the band half-width of T_s
    # since the last period) always goes back to the time-optimal law, whatever the LQR's
    # hysteresis says (with the default leave_fraction such a step leaves the region anyway)
    ref_moved = ca.fabs(T_s_ref - mem[_MEM_REF_PREV]) > float(band_halfwidth(pars)[3])
    lqr_prev = ca.if_else(ref_moved, 0.0, lqr_prev)
    outer = outer_function(pars, cfg)
    res = outer.call({"x": x_abs, "d": d_lim, "x3_ref": T_s_ref, "lqr_prev": lqr_prev, "omega_m": om_m1})
    T_e_ref = res["T_e_ref"]
    T_e_ref = ca.if_else(ca.fabs(T_e_ref) <= 1e6, T_e_ref, 0.0)  # also catches NaN
    if sc.enabled:
        T_e_ref = ca.if_else(safe, 0.0, T_e_ref)  # the safe state: zero torque reference
    mode = res["mode"]
    lqr_active = res["lqr_active"]

    # 8. PTC
    out = ptc_expressions(pars, ptc_cfg, i_dq, omega_m, theta_m, duty_loaded, T_e_ref, v_dc)
    # 9. protection: over-current / dc-link trips latch a fault -> zero vector (active short circuit)
    duty, fault = safety_expressions(pars, sc, i_abc, ca.norm_2(i_dq_meas), v_dc, mem[37], out["duty"], safe)
    latched = fault > 0.5
    if sc.enabled:
        T_e_ref = ca.if_else(latched, 0.0, T_e_ref)
    off = ca.logic_or(latched, safe) if sc.enabled else ca.DM(0)
    flags = fault + bits + ca.if_else(ca.logic_and(valid, safe), float(FAULT_BITS["recovering"]), 0.0)
    # a fault *event*: a transient fault out of normal operation, or a new trip
    event = ca.logic_or(ca.logic_and(ca.logic_not(valid), count_prev > K - 0.5),
                        fault > mem[37] + 0.5)  # a new trip bit (bits only add)
    fault_count = mem[41] + ca.if_else(event, 1.0, 0.0)
    v = out["v_ab"]
    normals = [(math.cos(math.pi / 6 + k * math.pi / 3), math.sin(math.pi / 6 + k * math.pi / 3)) for k in range(6)]
    proj = -1e9
    for nx, ny in normals:
        proj = ca.fmax(proj, nx * v[0] + ny * v[1])
    hex_margin = v_dc / math.sqrt(3.0) - proj

    # memory: an invalid sample never enters it (the filter and the current prediction run on
    # the model alone); the safe state freezes the PI and clears the LQR latch
    x_mem = x_next
    P_mem = ca.reshape(P_next.T, 25, 1)
    integ_mem = ca.if_else(off, integ, integ_next)
    lqr_mem = ca.if_else(ca.logic_and(lqr_active > 0.5, ca.logic_not(off)), 1.0, 0.0)
    i_pred_mem = pre["i_dq_next"]
    mem_next = ca.vertcat(
        x_mem, P_mem, duty, integ_mem, lqr_mem, i_pred_mem, fault,
        chk["tick_next"], chk["seq_next"], count_next, fault_count, ca.if_else(valid_meas, 0.0, 1.0),
        T_s_ref, adapt_mem,
    )
    diag = ca.vertcat(
        T_e_meas, T_e_next, T_e_ref, out["T_e_ref_lim"], out["T_e_pred"], T_s_ref, mode, lqr_active,
        x_upd, v, hex_margin, out["sector"], out["lambda"], out["current_limited"], innov,
        x_abs, ca.if_else(speed_mode, sat, 0.0), i_dq_meas, ca.if_else(latched, 1.0, 0.0),
        flags, ca.if_else(off, 1.0, 0.0), fault_count, a_hat,
    )
    return duty, mem_next, diag


_CACHE: dict = {}


def controller_step_function(pars: DrivePars, config: ControllerConfig | None = None) -> ca.Function:
    """The whole controller of one period, ``"controller_step"`` (pure SX).

    Inputs
    ------
    i_abc : (3,) measured phase currents [A] (with two sensors pass ``i_c = -i_a - i_b``)
    theta_enc : encoder's mechanical angle [rad] (any real; counts times ``2 pi/lines``)
    v_dc : measured dc-link voltage [V]
    ref : T_s reference [Nm] (torque mode) or load-speed reference [rad/s el.] (speed mode)
    mode : 0 torque mode, 1 speed mode
    mem : (71,) controller memory, see ``MEM_LABELS``
    tick : the PWM period counter, an integer in ``[0, 65536)`` advancing by one per period
        (modulo 2^16); a finite negative value switches the missed-period check off
    sample_seq : the ADC/encoder sample sequence number in ``[0, 65536)``, advancing with
        every new conversion; a finite negative value switches the stale-sample check off

    Outputs
    -------
    duty : (3,) duty cycles in [0, 1], to be loaded for the *next* period (``0.5, 0.5, 0.5``,
        the zero vector, in the safe state or after a trip)
    mem_next : (71,) memory for the next call
    diag : diagnostics, see ``DIAG_LABELS`` (``fault_flags``: the bits of
        ``tscontrol.control.safety.FAULT_BITS``; ``safe_state``; ``fault_count``)
    """
    cfg = config or ControllerConfig()
    key = (pars, cfg.key())
    entry = _CACHE.get(key)
    if entry is None:
        syms = dict(
            i_abc=ca.SX.sym("i_abc", 3), theta_enc=ca.SX.sym("theta_enc"), v_dc=ca.SX.sym("v_dc"),
            ref=ca.SX.sym("ref"), mode=ca.SX.sym("mode"), mem=ca.SX.sym("mem", N_MEM),
            tick=ca.SX.sym("tick"), sample_seq=ca.SX.sym("sample_seq"),
        )
        duty, mem_next, diag = controller_expressions(pars, cfg, *syms.values())
        outs = ca.cse([duty, mem_next, diag])
        f = ca.Function(
            "controller_step", list(syms.values()), outs, list(syms), ["duty", "mem_next", "diag"]
        )
        entry = (f, cfg.outer)  # holding the outer Function keeps its id unique
        _CACHE[key] = entry
    return entry[0]


def initial_memory(pars: DrivePars, config: ControllerConfig | None = None, x_hat=None, theta_enc=None,
                   i_dq=None) -> np.ndarray:
    """A memory vector to start from.

    ``x_hat`` (5,): a known mechanical state (``omega_m, theta_m, T_s, omega_l, T_l``),
    started with the filter's steady-state covariance; otherwise the drive is assumed at
    rest with the angle from ``theta_enc`` (or 0) and a wide angle covariance.  ``i_dq``:
    the rotor-frame currents now (default 0, the inverter off).
    """
    cfg = config or ControllerConfig()
    des = kalman_design(pars, cfg.kalman)
    mem = np.zeros(N_MEM)
    P = des.P_ss.copy()
    if x_hat is not None:
        mem[0:5] = np.asarray(x_hat, float)
        mem[1] = math.atan2(math.sin(mem[1]), math.cos(mem[1]))
    else:
        th = 0.0 if theta_enc is None else (pars.p * (float(theta_enc) + math.pi / cfg.kalman.encoder_lines)
                                            + cfg.encoder_offset)
        mem[1] = math.atan2(math.sin(th), math.cos(th))
        if theta_enc is None:
            P[1, 1] += math.pi**2
    mem[5:30] = P.ravel()
    mem[30:33] = 0.5
    mem[38:40] = -1.0  # no period counter / sample number seen yet
    mem[40] = max(1, int(cfg.safety.recovery_samples))  # not in the safe state
    if i_dq is not None:
        mem[35:37] = np.asarray(i_dq, float).ravel()
    if cfg.kalman.adapt:
        Pz = adaptive_initial_covariance(pars, cfg.kalman)
        Pz[:5, :5] = P
        mem[MEM_ADAPT:MEM_ADAPT + N_ADAPT] = 0.0
        mem[MEM_ADAPT + N_ADAPT:] = Pz[5:, :].ravel()
    return mem


class Controller:
    """The controller object a rig, the toolbox's plants or another simulator calls.

    ``step(i_abc, theta_enc, v_dc, ref, tick=None, sample_seq=None) -> duty`` runs one
    period of :func:`controller_step_function` and keeps the memory vector; the returned
    duty cycles are for the *next* PWM period (load them into the shadow registers: they
    take effect at the next period boundary, one period of computation delay).

    Faults (``docs/safety.md``): a NaN/inf or implausible measurement or reference, a stale
    sample or a missed period does not raise: the controller goes to the safe state (zero
    vector) and :attr:`fault` / :attr:`fault_names` / :attr:`safe_state` say why; it
    recovers by itself when valid data return.  Over-current and dc-link trips latch until
    :meth:`reset`.  Without ``tick``/``sample_seq`` the counters advance by one per call.

    Parameters
    ----------
    pars : DrivePars
    config : ControllerConfig
    mode : {"torque", "speed"}
        ``ref`` is the T_s reference [Nm] or the load-speed reference [rad/s el.].
    """

    def __init__(self, pars: DrivePars, config: ControllerConfig | None = None, mode: str = "torque"):
        if mode not in ("torque", "speed"):
            raise InputError(f"mode must be 'torque' or 'speed', got {mode!r}")
        self.pars = pars
        self.config = config or ControllerConfig()
        self.mode = mode
        self.function = controller_step_function(pars, self.config)
        self.diag = None
        self.reset()

    def reset(self, x_hat=None, theta_enc=None, i_dq=None) -> None:
        """Start again (see :func:`initial_memory`)."""
        self.mem = initial_memory(self.pars, self.config, x_hat=x_hat, theta_enc=theta_enc, i_dq=i_dq)
        self.diag = None

    def step(self, i_abc, theta_enc, v_dc, ref, tick=None, sample_seq=None) -> np.ndarray:
        """One sampling period; returns the duty cycles (3,) in [0, 1] for the next period.

        ``tick``: the PWM period counter (modulo 2^16), ``sample_seq``: the sample number
        (modulo 2^16); ``None``: one more than the last (the counters of the memory).
        Non-finite values are *data* (they put the controller into the safe state); only a
        wrong number of currents raises :class:`~tscontrol.errors.InputError`.
        """
        i = np.asarray(i_abc, float).ravel()
        if i.size == 2:
            i = np.array([i[0], i[1], -i[0] - i[1]])
        if i.size != 3:
            raise InputError(f"i_abc must be 2 or 3 phase currents, got {i_abc!r}")
        if tick is None:
            tick = next_counter(self.mem[MEM_LABELS.index("last_tick")])
        if sample_seq is None:
            sample_seq = next_counter(self.mem[MEM_LABELS.index("last_seq")])
        mode = MODE_SPEED if self.mode == "speed" else MODE_TORQUE
        duty, mem, diag = self.function(i, float(theta_enc), float(v_dc), float(ref), mode, self.mem,
                                        float(tick), float(sample_seq))
        self.mem = np.asarray(mem).ravel()
        self.diag = dict(zip(DIAG_LABELS, np.asarray(diag).ravel()))
        return np.asarray(duty).ravel()

    @property
    def fault(self) -> int:
        """The fault bit field of the last step (``tscontrol.control.safety.FAULT_BITS``; 0: healthy)."""
        return 0 if self.diag is None else int(round(self.diag["fault_flags"]))

    @property
    def fault_names(self) -> list[str]:
        """Names of the faults active at the last step (e.g. ``["current_sample"]``)."""
        return fault_names(self.fault)

    @property
    def safe_state(self) -> bool:
        """True when the last step applied the safe state (zero vector, zero torque reference)."""
        return self.diag is not None and self.diag["safe_state"] > 0.5

    @property
    def latched(self) -> bool:
        """True when an over-current or dc-link trip is latched (only :meth:`reset` clears it)."""
        return bool(self.fault & LATCHED_BITS)

    @property
    def fault_count(self) -> int:
        """Fault events since the last :meth:`reset` (entries into the safe state, new trips)."""
        return int(round(self.mem[MEM_LABELS.index("fault_count")]))


def next_counter(last) -> int:
    """The counter after ``last`` modulo 2^16 (0 when ``last < 0``: none yet)."""
    last = float(last)
    return 0 if not last >= 0 else (int(last) + 1) % COUNTER_MODULUS


def lqg_decay_rate(pars: DrivePars, config: ControllerConfig | None = None, plant_pars: DrivePars | None = None,
                   torque_ratio: float = 1.0) -> float:
    """Slowest decay rate [1/s] of the linearised LQR + Kalman loop on a (mismatched) plant.

    A design aid for the LQR phase (the SQTOC's bang-bang part is not linear): the plant's
    eq. (1) mechanics with ``plant_pars`` (exact ZOH on the period-mean torque), the torque
    following the reference with the cascade's delay (``T_e(t_{k+1}) = T_e*_{k-1}``, the
    dead-beat inner loop of section 4.4), the steady-state Kalman filter of ``config.kalman``
    designed on ``pars`` (update with the measured angle, predict with the period-mean
    torque ``(T_e_meas + T_e_next)/2``), and the LQR of ``config.sqtoc.lqr`` on the
    predicted abstract state, ``T_e* = -K (T_e_next, x2_hat, x3_hat)`` in deviations.
    ``torque_ratio`` is the measured over the true torque (``psi_m`` of the model over the
    plant's).  The rigid-body modes (angle, common speed: eigenvalue 1) are left out; the
    result is ``min(-Re log(lambda))/h`` over the other eigenvalues (negative: unstable).
    Encoder quantisation, current noise, the current observer and the PTC's own dynamics
    are not modelled.
    """
    import scipy.linalg

    from tscontrol.control.kalman import mechanics_matrices
    from tscontrol.control.lqr import LQRConfig, lqr_design

    cfg = config or ControllerConfig()
    pp = plant_pars or pars
    h = pars.h
    lcfg = getattr(cfg.sqtoc, "lqr", None) or LQRConfig()
    K = lqr_design(planning_pars(pars, cfg), lcfg).K
    kd = kalman_design(pars, cfg.kalman)
    A, B = mechanics_matrices(pp)
    M = np.zeros((6, 6))
    M[:5, :5], M[:5, 5] = A, B
    Md = scipy.linalg.expm(M * h)
    Ap, Bp = Md[:4, :4], Md[:4, 5]  # plant without the (constant) load state
    # loop state: plant (omega_m, theta_m, T_s, omega_l), filter prior (5), T_e*_{k-1}, T_e*_{k-2}
    n = 11
    i1, i2 = 9, 10
    eye = np.eye(n)
    x_upd = np.zeros((5, n))
    x_upd[:, 4:9] = np.eye(5)
    x_upd[:, 1] += kd.K_ss
    x_upd[:, 5] -= kd.K_ss
    T_filter = 0.5 * float(torque_ratio) * eye[i2] + 0.5 * eye[i1]
    x_next = kd.Ad @ x_upd + np.outer(kd.Bd, T_filter)
    Acl = np.zeros((n, n))
    Acl[0:4, 0:4] = Ap
    Acl[0:4, :] += np.outer(Bp, 0.5 * (eye[i1] + eye[i2]))
    Acl[4:9, :] = x_next
    Acl[i1, :] = -K[0] * eye[i1] - K[1] * (x_next[0] - x_next[3]) - K[2] * x_next[2]
    Acl[i2, :] = eye[i1]
    ev = np.linalg.eigvals(Acl)
    ev = ev[np.abs(ev - 1.0) > 1e-5]
    return float(np.min(-np.log(np.abs(ev))) / h)
