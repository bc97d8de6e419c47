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

Every stage is SX with standard math only; :func:`controller_step_function` is an MX
Function of SX Functions of the stages that evaluates only the branch that applies
(:func:`controller_step_mx`: ``casadi.Function.conditional``, C branches in the generated
code), and :func:`controller_expressions` the flat SX form it is tested against; both can be
emitted as C as they are.  Every input (measurements, references, memory) is clipped to a
wide box first: any input, NaN and inf included, gives finite outputs and duty cycles in
``[0, 1]``.

Memory vector (``MEM_LABELS``, 61 entries): the Kalman prior at ``t_k`` (5) and its
covariance (15: the upper triangle of the symmetric 5x5, row by row, ``P00, P01, ..., P44``;
with ``KalmanConfig(steady_state=True)`` the constant steady-state covariance), the duty
cycles loaded for the current period (3), the speed PI's integrator (1), the SQTOC's LQR
hysteresis flag (1), the PTC's prediction of the rotor-frame currents at ``t_k`` (2, for the
current observer), the latched trip bits of :mod:`tscontrol.control.safety` (1: 1
over-current, 2 dc link), the last period counter ``tick`` and sample number ``sample_seq``
(-1: none yet), the count of consecutive valid samples (saturating at ``recovery_samples``),
the count of faults since the reset, whether the filter coasted (had no usable measurement)
in the last period, the T_s reference of the last period (a move of more than the band
half-width clears the LQR flag: a new reference goes to the time-optimal law), and the
adaptive filter's three parameter estimates and rows 5-7 of its 8x8 covariance (24,
row-major; zero and unused unless ``KalmanConfig(adapt=True)``)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from tscontrol.control.kalman import (
    ADAPT_LABELS, N_ADAPT, KalmanConfig, adaptive_initial_covariance, adaptive_predict_expressions,
    UPPER, adaptive_update_expressions, covariance_prediction, kalman_design, kalman_predict_expressions,
    kalman_update_expressions, kalman_update_steady, sym_full, sym_upper, wrap,
)
from tscontrol.control.layout import Layout
from tscontrol.control.lqr import LQRConfig
from tscontrol.control.ptc import PTCConfig, ptc_expressions
from tscontrol.control.safety import (
    COUNTER_MODULUS, FAULT_BITS, LATCHED_BITS, ZERO_VECTOR_DUTY, SafetyConfig, data_checks, fault_names,
    safety_expressions,
)
from tscontrol.control.speed import SpeedPIConfig, reachable_limits, speed_pi_expressions
from tscontrol.control.sqtoc import (MODES as SQTOC_MODES, SQTOCConfig, capture_torque_offset, settle_margin,
                                     sqtoc_function, sqtoc_lazy_function, torque_gradient_table, torque_jitter)
from tscontrol.errors import InputError, ParameterError, TscontrolError
from tscontrol.models.abstract import abstract_state
from tscontrol.models.drive import torque_expr
from tscontrol.models.inverter import clarke, hexagon_projection
from tscontrol.params import DrivePars
from tscontrol.targets import band_halfwidth

#: The controller memory (see the module docstring): one name per field, read and written
#: by name in SX (:func:`controller_expressions`) and numpy (:func:`initial_memory`).
MEM_LAYOUT = Layout([
    ("x_prior", 5, ("omega_m_prior", "theta_m_prior", "T_s_prior", "omega_l_prior", "T_l_prior")),
    ("P_prior", len(UPPER), tuple(f"P{i}{j}" for i, j in UPPER)),  # upper triangle, row by row
    ("duty_loaded", 3, ("duty_a_loaded", "duty_b_loaded", "duty_c_loaded")),
    ("pi_integrator", 1),
    ("lqr_prev", 1),
    ("capture_prev", 1),
    ("i_dq_pred", 2, ("i_d_pred", "i_q_pred")),
    ("fault", 1),
    ("last_tick", 1),
    ("last_seq", 1),
    ("valid_count", 1),
    ("fault_count", 1),
    ("coasting", 1),
    ("T_s_ref_prev", 1),
    # the adaptive filter's parameter estimates and rows 5-7 of its 8x8 covariance (zero and
    # unused unless KalmanConfig(adapt=True))
    ("a_prior", N_ADAPT, tuple(f"{n}_prior" for n in ADAPT_LABELS)),
    ("Pa_prior", N_ADAPT * (5 + N_ADAPT), tuple(f"Pa{i}{j}" for i in range(N_ADAPT) for j in range(5 + N_ADAPT))),
])
MEM_LABELS = MEM_LAYOUT.labels
#: Index of the adaptive filter's first parameter estimate in the memory.
MEM_ADAPT = MEM_LAYOUT.index("a_prior")
N_MEM = MEM_LAYOUT.size
#: The diagnostics output of :func:`controller_step_function`.
DIAG_LAYOUT = Layout([
    ("T_e_meas", 1), ("T_e_next", 1), ("T_e_ref", 1), ("T_e_ref_lim", 1), ("T_e_pred", 1), ("T_s_ref", 1),
    ("sqtoc_mode", 1), ("lqr_active", 1),
    ("x_hat", 5, ("omega_m_hat", "theta_m_hat", "T_s_hat", "omega_l_hat", "T_l_hat")),
    ("v_ab", 2, ("v_alpha", "v_beta")),
    ("hexagon_margin", 1), ("sector", 1), ("lam", 1, ("lambda",)), ("current_limited", 1), ("innovation", 1),
    ("x_abs", 4, ("x0", "x1", "x2", "x3")),
    ("pi_saturated", 1),
    ("i_dq_meas", 2, ("i_d_meas", "i_q_meas")),
    ("fault", 1), ("fault_flags", 1), ("safe_state", 1), ("fault_count", 1),
    ("a_hat", N_ADAPT, ADAPT_LABELS),
])
DIAG_LABELS = DIAG_LAYOUT.labels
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
    sqtoc : SQTOCConfig
        The outer law's tuning (:func:`~tscontrol.control.sqtoc.sqtoc_function`); a
        different outer law is an argument of :func:`controller_step_function`, not a config.
    ref_margin : float
        Torque-mode references are clipped to this fraction of the reachable range.
    current_margin : float or None
        The cascade works with the current limit ``current_margin * I_max``: the PTC limits
        the predicted current to it, and the SQTOC, the reachable range and the speed PI
        plan with the torque limit ``x0_hat`` of that current (so the outer loop never
        asks for a torque the inner loop will not make).  The default 2 % keeps the *true*
        current below ``I_max`` under the measurement noise (0.05 A rms per phase) the PTC's
        prediction starts from, with room for the inner loop's transients.  ``None`` (opt-in):
        derived from the current noise alone (:func:`current_margin`, Table 1: 0.9918).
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

    current_noise : float
        [A rms per phase] The phase-current measurement noise the cascade is designed for (the
        sensor's specification; the scenarios' 0.05 A).  The settle capture keeps the torque it
        holds inside the band by ``margin_sigmas`` times the torque noise it makes
        (:func:`current_jitter_std`, :func:`torque_jitter_std`, :func:`deployed_sqtoc_config`);
        :func:`tscontrol.control.tuning.derive_tuning` sets it to the noise it derives for.

    The margins and the gain are in ``(0, 1]`` (else :class:`~tscontrol.errors.InputError`).
    The defaults are Table 1's; :func:`tscontrol.control.tuning.derived_controller_config`
    derives the filter's noise model and the speed PI for another drive.
    """

    ptc: PTCConfig = field(default_factory=PTCConfig)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)
    speed: SpeedPIConfig = field(default_factory=SpeedPIConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    sqtoc: SQTOCConfig = field(default_factory=SQTOCConfig)
    ref_margin: float = 0.98
    current_margin: float | None = 0.98
    current_filter_gain: float = 1.0
    encoder_offset: float = 0.0
    planning_modulation_margin: float | None = None
    current_noise: float = 0.05

    def __post_init__(self):
        def frac(v):
            return isinstance(v, (int, float)) and math.isfinite(v) and 0.0 < v <= 1.0

        checks = (("ref_margin", frac(self.ref_margin)),
                  ("current_margin", self.current_margin is None or frac(self.current_margin)),
                  ("current_filter_gain", frac(self.current_filter_gain)),
                  ("planning_modulation_margin", self.planning_modulation_margin is None
                   or frac(self.planning_modulation_margin)))
        for name, ok in checks:
            if not ok:
                raise InputError(f"ControllerConfig.{name} must be in (0, 1], got {getattr(self, name)!r}")
        if not (isinstance(self.encoder_offset, (int, float)) and math.isfinite(self.encoder_offset)):
            raise InputError(f"ControllerConfig.encoder_offset must be finite [rad el.], got {self.encoder_offset!r}")
        if not (isinstance(self.current_noise, (int, float)) and math.isfinite(self.current_noise)
                and self.current_noise >= 0):
            raise InputError(f"ControllerConfig.current_noise must be finite and >= 0 [A rms], got {self.current_noise!r}")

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
        * ``current_filter_gain=0.5`` (the current observer: less current noise in ``x0``);
        * the SQTOC :meth:`~tscontrol.control.sqtoc.SQTOCConfig.equilibrium` (the default
          before the settle capture, with which this preset was chosen and measured).

        The numbers were chosen by a random search maximising the worst-case decay rate of
        the linearised loop, :func:`lqg_decay_rate`, over those eight mismatched plants
        (49 1/s instead of 16 1/s), with the standard deviation of the LQR's torque
        reference due to the estimation noise kept under 0.02 Nm (default: 0.006 Nm), then
        checked on the drive.  The T_s estimate stays biased under an inertia or
        torque-constant error (unobservable with the encoder and the currents).
        ``changes`` override fields of the result.
        """
        base = cls(
            sqtoc=SQTOCConfig.equilibrium(lqr=LQRConfig(q_scale=(1.0, 0.2, 0.25), r_frac=0.4)),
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
        rob = cls.robust()
        base = dataclasses.replace(
            rob,
            sqtoc=SQTOCConfig.equilibrium(lqr=LQRConfig(q_scale=(1.0, 1.0, 1.0), r_frac=0.4, leave_fraction=1e6)),
            kalman=dataclasses.replace(rob.kalman, adapt=True, sigma_adapt=0.05, sigma_Tl_rate=1.0),
        )
        return dataclasses.replace(base, **changes) if changes else base


#: Least derived :func:`current_margin`: a current noise that takes more of ``I_max`` than this
#: leaves the drive too little current to plan with, and the drive is refused.
MIN_CURRENT_MARGIN = 0.8


def current_margin(pars: DrivePars, cfg: ControllerConfig) -> float:
    """The fraction of ``I_max`` the cascade works with (``cfg.current_margin`` where given).

    Derived (``current_margin=None``, opt-in): ``1 - k s / I_max``, ``s`` =
    :func:`current_jitter_std` (the true dq current scatters about the PTC's target by the noise
    of the current its prediction starts from; near the limit that scatter is radial), ``k`` =
    ``cfg.sqtoc.margin_sigmas`` (3), the same count of standard deviations as the settle
    capture's margins.  Table 1 (0.05 A rms per phase, ``g = 1``, 15 A): 0.9918, the planning
    torque limit 15.36 Nm instead of the default 0.98's 15.17 Nm.  On Table 1 it settles the
    deployed steps sooner (Fig. 4 on ``drive-pwm`` 1.043 times its settle optimum instead of
    1.052); it is not the default because the drive sweep loses more drives than it gains (140
    -> 138 meet every goal: steps near the current limit, where the inner loop's transients need
    the room, docs/sqtoc.md).

    Raises
    ------
    ParameterError
        Where the derived margin is below :data:`MIN_CURRENT_MARGIN` (the noise takes more than
        a fifth of the current).
    """
    if cfg.current_margin is not None:
        return float(cfg.current_margin)
    s = current_jitter_std(cfg)
    m = 1.0 - cfg.sqtoc.margin_sigmas * s / pars.I_max
    if m < MIN_CURRENT_MARGIN:
        raise ParameterError(
            f"current margin: {cfg.sqtoc.margin_sigmas:g} x the current noise's {s:.3g} A leaves {m:.3g} of "
            f"I_max = {pars.I_max:g} A (at least {MIN_CURRENT_MARGIN:g}); a quieter current measurement "
            f"(ControllerConfig.current_noise, current_filter_gain) or an explicit current_margin")
    return float(min(1.0, m))


def planning_pars(pars: DrivePars, cfg: ControllerConfig) -> DrivePars:
    """The parameters the outer loops plan with: ``I_max`` reduced by :func:`current_margin`
    (and ``planning_modulation_margin`` if given)."""
    changes = {}
    margin = current_margin(pars, cfg)
    if margin != 1.0:
        changes["I_max"] = pars.I_max * margin
    if cfg.planning_modulation_margin is not None:
        changes["modulation_margin"] = float(cfg.planning_modulation_margin)
    return pars.replace(**changes) if changes else pars


def deployed_sqtoc_config(pars: DrivePars, cfg: ControllerConfig) -> SQTOCConfig:
    """``cfg.sqtoc`` as the controller runs it.

    A settle-aware SQTOC whose ``estimate_std`` is ``None`` (the default) gets the steady-state
    error of the cascade's own Kalman filter (``cfg.kalman`` on ``pars``,
    :meth:`~tscontrol.control.sqtoc.SQTOCConfig.with_estimate`).  Where that margin leaves less
    than 5 % of the band to the capture (:func:`~tscontrol.control.sqtoc.settle_margin`: a
    drive whose estimate is too noisy for its band), the capture cannot be certified and the
    controller runs without it (``settle_share = 0``, the paper's Gamma with the LQR).  Likewise
    ``current_std`` ``None`` gets the current noise the PTC steers with
    (:func:`current_jitter_std`, from ``cfg.current_noise``), and the capture is dropped where the
    torque's margin leaves it less than 5 % of the torque band at rest
    (:func:`~tscontrol.control.sqtoc.capture_torque_offset`).  An explicit ``estimate_std`` and
    ``current_std`` are used as they are (and refused with ParameterError if they do not fit);
    any other config is returned as it is.
    """
    sq = cfg.sqtoc
    if sq.settle_share == 0 or (sq.estimate_std is not None and sq.current_std is not None):
        return sq
    est = sq.with_estimate(pars, cfg.kalman)
    if est.current_std is None:
        est = dataclasses.replace(est, current_std=current_jitter_std(cfg))
    try:
        pp = planning_pars(pars, cfg)  # the band the SQTOC plans with
        settle_margin(pp, est)
        capture_torque_offset(pp, est)
    except ParameterError:
        return dataclasses.replace(sq, settle_share=0.0, corner_capture=False)
    return est


def current_jitter_std(cfg: ControllerConfig) -> float:
    """[A] Standard deviation of the error of the dq currents the PTC steers with.

    The PTC steers the current it estimates, ``i = i_pred + g (i_meas - i_pred)``, to the
    reference (dead-beat), so the true current misses it by the estimate's noise: the white
    phase noise ``sigma_i`` (``cfg.current_noise``) is ``sqrt(2/3) sigma_i`` per dq axis
    (amplitude-invariant Clarke transform) and ``sqrt(g/(2-g))`` of that after the observer
    (``g = cfg.current_filter_gain``).  Table 1: 0.0408 A.
    """
    g = cfg.current_filter_gain
    return float(cfg.current_noise * math.sqrt(2.0 / 3.0) * math.sqrt(g / (2.0 - g)))


def torque_jitter_std(pars: DrivePars, cfg: ControllerConfig, T_e: float | None = None) -> float:
    """[Nm] Standard deviation of the true torque about the commanded ``T_e`` [Nm] from the current
    noise: :func:`current_jitter_std` through eq. (2), ``|grad T_e|`` at the MTPA currents of
    ``T_e`` (:func:`~tscontrol.control.sqtoc.torque_gradient_table`; ``None``: the largest on the
    planned range).  Table 1: 0.042 Nm at the Fig. 4 step's torque, 0.136 of the torque band's
    half-width (measured in its LQR phase on drive-avg: 0.136, ``tests/test_drives_tuning.py``).
    On a salient rotor the gradient grows with the current: drive 99 of
    ``benchmarks/bench_drives.py``, 0.043 Nm at its 30 % step, 0.078 Nm at its torque limit.
    """
    pp = planning_pars(pars, cfg)
    if T_e is None:
        return float(current_jitter_std(cfg) * max(torque_gradient_table(pp)[1]))
    return torque_jitter(pp, current_jitter_std(cfg), float(T_e))


def outer_function(pars: DrivePars, cfg: ControllerConfig, lazy: bool = False) -> ca.Function:
    """The SQTOC of :func:`deployed_sqtoc_config` on the planning parameters (:func:`planning_pars`).

    ``lazy=False``: the SX Function :func:`~tscontrol.control.sqtoc.sqtoc_function` (every
    output, callable on SX); ``lazy=True``: the MX decision
    :func:`~tscontrol.control.sqtoc.sqtoc_lazy_function` (``T_e_ref, mode, lqr_active``,
    the same values), which the controller step runs.
    """
    make = sqtoc_lazy_function if lazy else sqtoc_function
    return make(planning_pars(pars, cfg), config=deployed_sqtoc_config(pars, cfg))


def _outer_law_switch(name: str, index, cases, outer: ca.Function, p3: "_Packed") -> "_Packed":
    """The switch ``ctl_outer_law``: ``cases[index](p3)`` (SX, as :func:`_switch`), and for any
    other index the outer law ``outer`` (an MX or SX Function, called as it is: the lazy SQTOC
    keeps its own branches) on the law's inputs ``p3["oi"]``."""
    args_sx, syms, ins = _sx_args((p3,))
    fs, struct = _case_functions(name, cases, len(cases), args_sx, syms)
    mx = [ca.MX.sym(f"a{k}", z.sparsity()) for k, z in enumerate(syms)]
    oi = _unpack(p3.template, mx[0])["oi"]  # P3 is one packed symbol (_sx_args)
    # an MX law (the lazy SQTOC) is spliced in, so that its stages are called from this case
    res = outer.call({n: oi[n] for n in outer.name_in()}, outer.is_a("MXFunction"), False)
    fs.append(ca.Function(f"{name}_default", mx, [ca.vertcat(*[res[k] for k in sorted(struct)])]))
    sw = ca.Function.conditional(name, fs[:-1], fs[-1])
    return _Packed(sw.call([index, *ins])[0], struct)


def deployed_ptc_config(pars: DrivePars, cfg: ControllerConfig) -> PTCConfig:
    """The PTC's config with the cascade's current margin (:func:`current_margin`)."""
    return dataclasses.replace(cfg.ptc, I_lim_fraction=cfg.ptc.I_lim_fraction * current_margin(pars, cfg))


def _recovery_count(cfg: ControllerConfig) -> float:
    """``K``: consecutive valid samples that end the safe state."""
    return float(max(1, int(cfg.safety.recovery_samples)))


@dataclass(frozen=True)
class Inputs:
    """Stage 0 (:func:`checks_stage`): the raw inputs checked and boxed (SX).

    ``i_abc`` [A], ``theta_enc`` [rad], ``v_dc`` [V], ``ref`` (T_s [Nm] or omega_l [rad/s
    el.]); ``speed_mode`` (bool SX); ``bits``: the fault bits of the data checks;
    ``sample_ok``: the currents and the angle are usable; ``missed_periods``: periods
    missed since the last call; ``tick_next``, ``seq_next``: the counters to remember.
    """

    i_abc: ca.SX
    theta_enc: ca.SX
    v_dc: ca.SX
    ref: ca.SX
    speed_mode: ca.SX
    bits: ca.SX
    sample_ok: ca.SX
    missed_periods: ca.SX
    tick_next: ca.SX
    seq_next: ca.SX


def checks_stage(pars: DrivePars, cfg: ControllerConfig, i_abc, theta_enc, v_dc, ref, mode_sel, mem, tick,
                 sample_seq) -> Inputs:
    """Data and timing checks on the raw inputs (:func:`tscontrol.control.safety.data_checks`),
    then every input clipped to a wide box (NaN and inf included: finite outputs)."""
    M = MEM_LAYOUT
    chk = data_checks(pars, cfg.safety, i_abc, theta_enc, v_dc, ref, tick, sample_seq, M.get(mem, "last_tick"),
                      M.get(mem, "last_seq"))
    i_abc, theta_enc, v_dc, ref = chk["i_abc"], chk["theta_enc"], chk["v_dc"], chk["ref"]
    return Inputs(
        i_abc=ca.fmin(ca.fmax(i_abc, -100.0 * pars.I_max), 100.0 * pars.I_max),
        theta_enc=ca.fmin(ca.fmax(theta_enc, -1e6), 1e6),
        v_dc=ca.fmin(ca.fmax(v_dc, 1.0), 1e5),
        ref=ca.fmin(ca.fmax(ref, -1e6), 1e6),
        speed_mode=mode_sel > 0.5,
        bits=chk["bits"], sample_ok=chk["sample_ok"], missed_periods=chk["missed_periods"],
        tick_next=chk["tick_next"], seq_next=chk["seq_next"],
    )


@dataclass(frozen=True)
class Estimate:
    """Stage 1 (:func:`estimate_stage`): the Kalman update at ``t_k`` (SX).

    ``theta_meas``: the electrical angle measured [rad el.]; ``x_prior`` (5,), ``P_prior``
    (5x5, symmetric; ``None`` with the steady-state gain): the prior (after the catch-up over
    missed periods and a re-initialised angle);
    ``x_upd`` (5,): the posterior (``omega_m, theta_m, T_s, omega_l, T_l``); ``innov``
    [rad el.]; ``valid_meas``: the measurement entered the filter; ``valid``: no fault bit;
    ``bits``: the fault bits with the encoder glitch; ``count_next``: consecutive valid
    samples; ``safe``: the safe state applies; ``reinit``: first usable sample after the
    filter coasted; ``lqr_prev``: the LQR flag of the memory (0/1); adaptive filter only:
    ``z_upd`` (8,), ``P_z_upd`` (8x8), else ``None``; linear filter only: ``x_upd_raw``,
    ``P_upd``, the measurement update as if the sample were valid (the prediction's input;
    ``P_upd`` ``None`` with the steady-state gain).
    """

    theta_meas: ca.SX
    x_prior: ca.SX
    P_prior: ca.SX | None
    x_upd: ca.SX
    innov: ca.SX
    valid_meas: ca.SX
    valid: ca.SX
    bits: ca.SX
    count_next: ca.SX
    safe: ca.SX
    reinit: ca.SX
    lqr_prev: ca.SX
    z_upd: ca.SX | None = None
    P_z_upd: ca.SX | None = None
    x_upd_raw: ca.SX | None = None
    P_upd: ca.SX | None = None


def catch_up_prior(pars: DrivePars, cfg: ControllerConfig, x_prior_mem, i_pred, m_missed):
    """The prior of the first missed sample predicted over ``m_missed`` missed periods (up to
    :data:`CATCH_UP_PERIODS`) with the torque of the PTC's current prediction ``i_pred``;
    ``x_prior_mem`` itself when no period was missed (SX)."""
    des = kalman_design(pars, cfg.kalman)
    T_c = ca.fmin(ca.fmax(torque_expr(pars, i_pred[0], i_pred[1]), -1e4), 1e4)
    x_c = x_prior_mem
    A_j, S_j = np.eye(5), np.zeros((5, 1))
    for j in range(1, CATCH_UP_PERIODS + 1):
        S_j = des.Ad @ S_j + np.asarray(des.Bd).reshape(5, 1)
        A_j = des.Ad @ A_j
        hit = m_missed > j - 0.5 if j == CATCH_UP_PERIODS else ca.logic_and(m_missed > j - 0.5, m_missed < j + 0.5)
        xj = ca.sparsify(ca.DM(A_j)) @ x_prior_mem + ca.sparsify(ca.DM(S_j)) * T_c
        xj[1] = wrap(xj[1])
        x_c = ca.if_else(hit, xj, x_c)
    # boxed here as the memory is, so the filter need not box its prior again
    return ca.fmin(ca.fmax(x_c, -1e6), 1e6)


def estimate_stage(pars: DrivePars, cfg: ControllerConfig, inp: Inputs, mem, x_prior_mem=None) -> Estimate:
    """Kalman update with the angle measured now (eq. (1) mechanics, :mod:`tscontrol.control.kalman`).

    After missed periods the prior (that of the first missed sample) is predicted over them
    (:func:`catch_up_prior`; ``x_prior_mem``: its result if the caller has it, the
    controller step evaluates it only after missed periods; the covariance is not
    propagated over them: a few periods of Q).  An encoder angle far from
    the filter's confident prediction is a glitch; after the filter coasted, the angle is
    taken from the encoder.  An invalid sample gets no measurement update.

    With the steady-state gain (``KalmanConfig(steady_state=True)``) there is no covariance:
    the filter's confidence in its angle is that of the steady state, ``P_ss[1, 1]``, a
    constant, so the glitch test is on in every period the filter did not coast (or, if
    ``P_ss[1, 1]`` is not below ``(0.2 innovation_max)^2``, never); an unknown start angle is
    taken from the encoder by the same re-initialisation as after coasting
    (:func:`initial_memory` marks such a memory as coasted).
    """
    M = MEM_LAYOUT
    sc = cfg.safety
    K = _recovery_count(cfg)
    lines = float(cfg.kalman.encoder_lines)
    count_prev = M.get(mem, "valid_count")
    steady = cfg.kalman.steady_state
    P_prior = None if steady else sym_full(M.get(mem, "P_prior"))
    lqr_prev = M.get(mem, "lqr_prev") > 0.5  # 0 or 1
    theta_meas = wrap(pars.p * (inp.theta_enc + math.pi / lines) + float(cfg.encoder_offset))
    if x_prior_mem is None:
        x_prior_mem = catch_up_prior(pars, cfg, M.get(mem, "x_prior"), M.get(mem, "i_dq_pred"), inp.missed_periods)
    m_missed = inp.missed_periods
    # the prior drifted if the filter coasted (no measurement) last period or more periods
    # were missed than the catch-up covers: then the angle is taken from the encoder
    drifted = ca.logic_or(M.get(mem, "coasting") > 0.5, m_missed > CATCH_UP_PERIODS + 0.5)
    bits = inp.bits
    valid_meas = inp.sample_ok
    if sc.innovation_max is not None:
        jump = ca.fabs(wrap(theta_meas - x_prior_mem[1])) > float(sc.innovation_max)
        level = (0.2 * float(sc.innovation_max)) ** 2
        if steady:  # the steady state's confidence, a constant
            confident = 1.0 if kalman_design(pars, cfg.kalman).P_ss[1, 1] < level else None
        else:
            confident = P_prior[1, 1] < level
        if confident is not None:
            test = jump if steady else ca.logic_and(jump, confident)
            glitch = ca.logic_and(ca.logic_and(valid_meas, ca.logic_not(drifted)), test)
            bits = bits + ca.if_else(glitch, float(FAULT_BITS["encoder_sample"]), 0.0)
            valid_meas = ca.logic_and(valid_meas, ca.logic_not(glitch))
    valid = bits < 0.5
    count_next = ca.if_else(valid, ca.fmin(count_prev + 1.0, K), 0.0)
    safe = count_next < K - 0.5  # also while recovering (valid, fewer than K in a row)
    reinit = ca.logic_and(valid_meas, drifted)  # first usable sample after the filter coasted
    x_prior = ca.vertcat(x_prior_mem[0], ca.if_else(reinit, theta_meas, x_prior_mem[1]), x_prior_mem[2:5])
    z_upd = P_z_upd = None
    if cfg.kalman.adapt:  # the extended filter: 5 states + 3 parameter errors, 8x8 covariance
        n_z = 5 + N_ADAPT
        Pa = ca.reshape(M.get(mem, "Pa_prior"), n_z, N_ADAPT).T
        P_z = ca.vertcat(ca.horzcat(P_prior, Pa[:, 0:5].T), Pa)
        lim = float(cfg.kalman.adapt_limit)
        z_prior = ca.vertcat(x_prior, ca.fmin(ca.fmax(M.get(mem, "a_prior"), -lim), lim))
        learn = ca.if_else(lqr_prev > 0.5, 0.0, 1.0) if cfg.kalman.adapt_hold_lqr else 1.0
        z_upd, P_z_upd, innov = adaptive_update_expressions(pars, cfg.kalman, z_prior, P_z, theta_meas, learn)
        z_upd = ca.if_else(valid_meas, z_upd, z_prior)
        P_z_upd = ca.if_else(valid_meas, P_z_upd, P_z)
        x_upd = z_upd[0:5]
    elif steady:
        x_upd_raw, innov = kalman_update_steady(pars, cfg.kalman, x_prior, theta_meas, clip=False)
        P_upd = None
        x_upd = x_upd_raw
    else:  # the prior is boxed (the memory, the catch-up) and the angle wrapped: boxing it again changes nothing
        x_upd_raw, P_upd, innov = kalman_update_expressions(pars, cfg.kalman, x_prior, P_prior, theta_meas,
                                                            clip=False)
        x_upd = x_upd_raw
    # an invalid sample: no measurement update (dead reckoning from the prior)
    x_upd = ca.if_else(valid_meas, x_upd, x_prior)
    innov = ca.if_else(valid_meas, innov, 0.0)
    return Estimate(theta_meas=theta_meas, x_prior=x_prior, P_prior=P_prior, x_upd=x_upd, innov=innov,
                    valid_meas=valid_meas, valid=valid, bits=bits, count_next=count_next, safe=safe,
                    reinit=reinit, lqr_prev=lqr_prev, z_upd=z_upd, P_z_upd=P_z_upd,
                    x_upd_raw=None if cfg.kalman.adapt else x_upd_raw, P_upd=None if cfg.kalman.adapt else P_upd)


@dataclass(frozen=True)
class Currents:
    """Stage 2 (:func:`currents_stage`): the rotor-frame currents (SX).

    ``i_dq_meas`` (2,) [A]: Clarke and Park of the measurement with the estimated angle;
    ``i_dq`` (2,) [A]: the currents the cascade uses (the current observer's output, or the
    PTC's prediction through an invalid sample); ``T_e_meas`` [Nm]: their torque, eq. (2);
    ``cos_theta``, ``sin_theta``: of the estimated angle (the PTC's predictions rotate them).
    """

    i_dq_meas: ca.SX
    i_dq: ca.SX
    T_e_meas: ca.SX
    cos_theta: ca.SX
    sin_theta: ca.SX


def currents_stage(pars: DrivePars, cfg: ControllerConfig, inp: Inputs, est: Estimate, mem) -> Currents:
    """Phase currents -> Clarke -> Park with the estimated angle, then the current observer
    ``i = i_pred + g (i_meas - i_pred)`` (``g = current_filter_gain``)."""
    c, s = ca.cos(est.x_upd[1]), ca.sin(est.x_upd[1])  # the one sin/cos pair of the rotor angle
    i_alpha, i_beta = clarke(inp.i_abc)
    i_dq_meas = ca.vertcat(c * i_alpha + s * i_beta, -s * i_alpha + c * i_beta)  # Park, eq. (2)
    g = float(cfg.current_filter_gain)
    i_pred = MEM_LAYOUT.get(mem, "i_dq_pred")
    i_obs = ca.if_else(est.reinit, i_dq_meas, i_pred)  # the observer restarts from the measurement
    i_dq = i_dq_meas if g >= 1.0 else i_obs + g * (i_dq_meas - i_obs)
    i_dq = ca.if_else(est.valid_meas, i_dq, i_pred)  # invalid sample: the PTC's own prediction
    return Currents(i_dq_meas=i_dq_meas, i_dq=i_dq, T_e_meas=torque_expr(pars, i_dq[0], i_dq[1]), cos_theta=c,
                    sin_theta=s)


@dataclass(frozen=True)
class Prediction:
    """Stage 3 (:func:`prediction_stage`): the state at ``t_{k+1}`` (SX).

    ``ptc``: the outputs of the PTC's delay compensation (``T_e_next`` [Nm],
    ``i_dq_next`` (2,) [A], ...); ``x_next`` (5,), ``P_next`` (5x5): the filter's prior for
    ``t_{k+1}``; ``x_abs`` (4,): the abstract state of eq. (9) at ``t_{k+1}``; ``d_hat``
    [Nm]: the load estimate; ``adapt_mem`` (27,), ``a_hat`` (3,): the adaptive filter's
    memory and parameter estimates (zeros without it).
    """

    ptc: dict
    x_next: ca.SX
    P_next: ca.SX
    x_abs: ca.SX
    d_hat: ca.SX
    adapt_mem: ca.SX
    a_hat: ca.SX


def delay_compensation(pars: DrivePars, cfg: ControllerConfig, inp: Inputs, est: Estimate, cur: Currents,
                       mem) -> dict:
    """The PTC's delay compensation: ``i_dq_next`` (2,) [A] and ``T_e_next`` [Nm] at ``t_{k+1}``
    under the duty cycles loaded for ``[t_k, t_{k+1}]``, ``T_mean`` [Nm], the period-mean
    torque the filter predicts with, and ``angles2``, the rotor angles ``(cos, sin)`` of the
    PTC's second prediction, and ``rk``, the RK4 step at the speed
    (:func:`~tscontrol.control.ptc.rk4_coefficients`; :func:`ptc_stage` reuses both) (SX)."""
    omega_m, theta_m = est.x_upd[0], est.x_upd[1]
    duty_loaded = MEM_LAYOUT.get(mem, "duty_loaded")  # the PTC boxes it into [0, 1]
    pre = ptc_expressions(pars, deployed_ptc_config(pars, cfg), cur.i_dq, omega_m, theta_m, duty_loaded, 0.0, inp.v_dc,
                          cs_theta=(cur.cos_theta, cur.sin_theta), v_dc_boxed=True)
    return {"i_dq_next": pre["i_dq_next"], "T_e_next": pre["T_e_next"],
            "T_mean": 0.5 * (cur.T_e_meas + pre["T_e_next"]), "angles2": pre["angles2"], "rk": pre["rk"]}


def kalman_next(pars: DrivePars, cfg: ControllerConfig, x_upd_raw, P_upd, T_mean):
    """The linear filter's prior for ``t_{k+1}`` after a valid sample: the prediction from the
    posterior ``(x_upd_raw, P_upd)`` (:class:`Estimate`), ``(x_next, P_next)`` (SX; ``P_next``
    ``None`` with the steady-state gain)."""
    return kalman_predict_expressions(pars, cfg.kalman, x_upd_raw, P_upd, T_mean)


def dead_reckoning(pars: DrivePars, cfg: ControllerConfig, x_prior, P_prior, T_mean):
    """The linear filter's prior for ``t_{k+1}`` through an invalid sample: eq. (1) mechanics
    with the predicted torque from the prior ``(x_prior, P_prior)`` (:class:`Estimate`; ``P_prior``
    from the boxed memory), the covariance grown by Q (:func:`~tscontrol.control.kalman.covariance_prediction`;
    ``None`` with the steady-state gain) (SX)."""
    des = kalman_design(pars, cfg.kalman)
    Ad, Bd = ca.sparsify(ca.DM(des.Ad)), ca.sparsify(ca.DM(des.Bd))
    x_dr = Ad @ ca.fmin(ca.fmax(x_prior, -1e6), 1e6) + Bd * ca.fmin(ca.fmax(T_mean, -1e4), 1e4)
    x_dr[1] = wrap(x_dr[1])
    return x_dr, (None if P_prior is None else covariance_prediction(des, P_prior))


def abstract_prediction(pars: DrivePars, cfg: ControllerConfig, T_e_next, x_next):
    """The abstract state of eq. (9) at ``t_{k+1}`` on the planning parameters (SX)."""
    a = planning_pars(pars, cfg).abstract
    return ca.vertcat(*abstract_state(a, T_e_next, x_next[0], x_next[2], x_next[3]))


def prediction_stage(pars: DrivePars, cfg: ControllerConfig, inp: Inputs, est: Estimate, cur: Currents,
                     mem, pre: dict | None = None, next_prior=None) -> Prediction:
    """PTC delay compensation (currents and torque at ``t_{k+1}`` under the duty cycles loaded
    for ``[t_k, t_{k+1}]``, :func:`delay_compensation`), Kalman predict with the period-mean
    torque (:func:`kalman_next`, or :func:`dead_reckoning` through an invalid sample), and the
    abstract state eq. (9) at ``t_{k+1}`` on the planning parameters.

    ``pre``, ``next_prior``: the delay compensation and the linear filter's ``(x_next,
    P_next)`` if the caller has them (the controller step evaluates only the branch of the
    filter that applies); ``None``: computed here, both filter branches selected by
    ``if_else``.
    """
    pre = delay_compensation(pars, cfg, inp, est, cur, mem) if pre is None else pre
    T_mean = pre["T_mean"]
    if cfg.kalman.adapt:  # the prediction from the posterior, or from the prior through an invalid sample
        n_z = 5 + N_ADAPT
        z_next, P_z_next = adaptive_predict_expressions(pars, cfg.kalman, est.z_upd, est.P_z_upd, T_mean)
        x_next, P_next = z_next[0:5], P_z_next[0:5, 0:5]
        adapt_mem = ca.vertcat(z_next[5:], ca.reshape(P_z_next[5:, :].T, N_ADAPT * n_z, 1))
        a_hat = est.z_upd[5:]
    else:
        if next_prior is None:
            x_next, P_next = kalman_next(pars, cfg, est.x_upd_raw, est.P_upd, T_mean)
            x_dr, P_dr = dead_reckoning(pars, cfg, est.x_prior, est.P_prior, T_mean)
            x_next = ca.if_else(est.valid_meas, x_next, x_dr)
            P_next = None if P_next is None else ca.if_else(est.valid_meas, P_next, P_dr)
        else:
            x_next, P_next = next_prior
        adapt_mem = ca.DM.zeros(N_ADAPT * (6 + N_ADAPT), 1)
        a_hat = ca.DM.zeros(N_ADAPT, 1)
    x_abs = abstract_prediction(pars, cfg, pre["T_e_next"], x_next)
    return Prediction(ptc=pre, x_next=x_next, P_next=P_next, x_abs=x_abs, d_hat=x_next[4], adapt_mem=adapt_mem,
                      a_hat=a_hat)


@dataclass(frozen=True)
class Reference:
    """Stage 4 (:func:`reference_stage`): the T_s reference (SX).

    ``T_s_ref`` [Nm]; ``integ_next`` [Nm]: the speed PI's integrator for the next period;
    ``saturated``: the PI's output limit is active; ``d_lim`` [Nm]: the load estimate the
    outer law plans with.
    """

    T_s_ref: ca.SX
    integ_next: ca.SX
    saturated: ca.SX
    d_lim: ca.SX


def reference_stage(pars: DrivePars, cfg: ControllerConfig, inp: Inputs, pred: Prediction, mem) -> Reference:
    """The T_s reference: given (torque mode) or from the speed PI (speed mode), limited to the
    references reachable with the load estimate, eq. (14)."""
    pp = planning_pars(pars, cfg)
    a = pp.abstract
    T_s_pi, integ_pi, sat = speed_pi_expressions(pp, cfg.speed, inp.ref, pred.x_next[3],
                                                 MEM_LAYOUT.get(mem, "pi_integrator"), pred.d_hat)
    d_lim = ca.fmin(ca.fmax(pred.d_hat, -10 * a.x0_hat), 10 * a.x0_hat)
    lo, hi = reachable_limits(pp, d_lim, cfg.ref_margin)
    T_s_given = ca.fmin(ca.fmax(inp.ref, lo), hi)
    T_s_ref = ca.if_else(inp.speed_mode, T_s_pi, T_s_given)
    # torque mode: the integrator tracks the reference (bumpless switch to speed mode)
    integ_next = ca.if_else(inp.speed_mode, integ_pi, T_s_given)
    return Reference(T_s_ref=T_s_ref, integ_next=integ_next, saturated=sat, d_lim=d_lim)


@dataclass(frozen=True)
class OuterLaw:
    """Stage 5 (:func:`outer_stage`): the outer law's torque reference for ``t_{k+2}`` (SX).

    ``T_e_ref`` [Nm] (finite; zero in the safe state), ``mode`` (the SQTOC's mode),
    ``lqr_active`` (0/1).
    """

    T_e_ref: ca.SX
    mode: ca.SX
    lqr_active: ca.SX


#: ``diag["sqtoc_mode"]`` when no outer law was evaluated (the safe state).
MODE_NONE = -1


def outer_inputs(pars: DrivePars, cfg: ControllerConfig, est: Estimate, pred: Prediction, ref: Reference,
                 mem) -> dict:
    """The outer law's inputs ``x, d, x3_ref, lqr_prev, omega_m, capture_prev`` (SX).

    A new reference (a move of more than the band half-width of T_s since the last period)
    always goes back to the time-optimal law, whatever the LQR's and the capture's hysteresis
    say (with the default ``leave_fraction`` such a step leaves the LQR's region anyway).
    """
    ref_moved = ca.fabs(ref.T_s_ref - MEM_LAYOUT.get(mem, "T_s_ref_prev")) > float(band_halfwidth(pars)[3])
    lqr_prev = ca.if_else(ref_moved, 0.0, est.lqr_prev)
    capture_prev = ca.if_else(ref_moved, 0.0, ca.if_else(MEM_LAYOUT.get(mem, "capture_prev") > 0.5, 1.0, 0.0))
    return {"x": pred.x_abs, "d": ref.d_lim, "x3_ref": ref.T_s_ref, "lqr_prev": lqr_prev,
            "omega_m": pred.x_next[0], "capture_prev": capture_prev}


def lqr_hold(pars: DrivePars, cfg: ControllerConfig, x, d, x3_ref, lqr_prev):
    """The SQTOC's LQR branch where it holds the state: ``(hold, T_e_ref)`` (SX).

    ``hold``: the LQR was active at the previous sample and the state is still inside its
    exit level, ``e' P e <= c_out`` (section 4.3; the SQTOC's ``lqr_active`` is then 1
    whatever the time-optimal part says); ``T_e_ref``: the LQR's torque reference, clipped
    to ``+-x0_hat``.  Built from the SQTOC's own pieces on the planning parameters
    (:func:`~tscontrol.control.sqtoc.sanitised_inputs`, the steady state,
    :func:`~tscontrol.control.sqtoc.lqr_law`), so ``T_e_ref`` equals the SQTOC's output bit for
    bit when ``hold`` is 1 (``tests/test_controller.py`` checks it); the controller step
    evaluates the rest of the SQTOC only when ``hold`` is 0.
    """
    from tscontrol.control.sqtoc import _clip, lqr_law, sanitised_inputs
    from tscontrol.models.abstract import steady_state

    pp = planning_pars(pars, cfg)
    ap = pp.abstract
    x, d, x3_ref, _, _ = sanitised_inputs(ap, x, d, x3_ref)
    x0_ss = steady_state(ap, x3_ref, d)[0]
    level, c_safe, T_lqr = lqr_law(pp, cfg.sqtoc.lqr, x, x3_ref, x0_ss)
    hold = ca.logic_and(lqr_prev > 0.5, level <= cfg.sqtoc.lqr.leave_fraction * c_safe)
    return hold, _clip(T_lqr, -ap.x0_hat, ap.x0_hat)


def outer_stage(pars: DrivePars, cfg: ControllerConfig, outer: ca.Function, est: Estimate, pred: Prediction,
                ref: Reference, mem, res: dict | None = None) -> OuterLaw:
    """The outer law (the SQTOC, or ``outer``) on the predicted abstract state
    (:func:`outer_inputs`); in the safe state no law applies (``T_e_ref = 0``, ``mode =
    MODE_NONE``, ``lqr_active = 0``).

    ``res``: the law's outputs ``T_e_ref, mode, lqr_active`` if the caller evaluated it
    (the controller step evaluates it only outside the safe state); ``None``: ``outer`` is
    called here.
    """
    if res is None:
        res = outer.call(outer_inputs(pars, cfg, est, pred, ref, mem))
    T_e_ref, mode, active = res["T_e_ref"], res["mode"], res["lqr_active"]
    T_e_ref = ca.if_else(ca.fabs(T_e_ref) <= 1e6, T_e_ref, 0.0)  # also catches NaN
    if cfg.safety.enabled:
        T_e_ref = ca.if_else(est.safe, 0.0, T_e_ref)  # the safe state: zero torque reference
        mode = ca.if_else(est.safe, float(MODE_NONE), mode)
        active = ca.if_else(est.safe, 0.0, active)
    return OuterLaw(T_e_ref=T_e_ref, mode=mode, lqr_active=active)


@dataclass(frozen=True)
class Protection:
    """Stage 6 (:func:`protection_stage`): the PTC's duty cycles after the protection (SX).

    ``duty`` (3,): for ``[t_{k+1}, t_{k+2}]`` (the zero vector after a trip or in the safe
    state); ``ptc``: the PTC's outputs; ``T_e_ref`` [Nm]: the reference (zero after a trip);
    ``fault``: the latched trip bits; ``latched``, ``off`` (bool SX): a trip is latched /
    the inverter is off; ``flags``: the fault bit field; ``fault_count``: fault events since
    the reset; ``hexagon_margin`` [V]: the PTC voltage's distance to the hexagon's boundary.
    """

    duty: ca.SX
    ptc: dict
    T_e_ref: ca.SX
    fault: ca.SX
    latched: ca.SX
    off: ca.SX
    flags: ca.SX
    fault_count: ca.SX
    hexagon_margin: ca.SX


#: The PTC outputs the controller uses (:func:`ptc_stage`).
PTC_USED = ("duty", "v_ab", "T_e_pred", "sector", "lambda", "current_limited", "T_e_ref_lim")


def ptc_stage(pars: DrivePars, cfg: ControllerConfig, inp: Inputs, est: Estimate, cur: Currents, pred: Prediction,
              T_e_ref, mem) -> dict:
    """The PTC for ``[t_{k+1}, t_{k+2}]`` from the delay compensation of ``pred`` (SX dict of
    :data:`PTC_USED`)."""
    omega_m, theta_m = est.x_upd[0], est.x_upd[1]
    duty_loaded = MEM_LAYOUT.get(mem, "duty_loaded")  # the PTC boxes it into [0, 1]
    out = ptc_expressions(pars, deployed_ptc_config(pars, cfg), cur.i_dq, omega_m, theta_m, duty_loaded, T_e_ref, inp.v_dc,
                          i_next=pred.ptc["i_dq_next"], cs_theta=(cur.cos_theta, cur.sin_theta),
                          angles2=pred.ptc["angles2"], rk=pred.ptc["rk"], v_dc_boxed=True)
    return {k: out[k] for k in PTC_USED}


def ptc_off() -> dict:
    """What :func:`ptc_stage` reports when the inverter is off (the PTC is not evaluated): the
    zero vector, ``v_ab = 0``, every other output 0."""
    return {k: (ca.DM([ZERO_VECTOR_DUTY] * 3) if k == "duty" else ca.DM.zeros(2) if k == "v_ab" else ca.DM(0.0))
            for k in PTC_USED}


@dataclass(frozen=True)
class Trips:
    """The protection's decision before the PTC (:func:`trips_stage`, SX): ``fault`` (the
    latched trip bits), ``latched``, ``off`` (bool SX), ``flags``, ``fault_count``."""

    fault: ca.SX
    latched: ca.SX
    off: ca.SX
    flags: ca.SX
    fault_count: ca.SX


def trips_stage(pars: DrivePars, cfg: ControllerConfig, inp: Inputs, est: Estimate, cur: Currents, mem) -> Trips:
    """Over-current and dc-link trips (:mod:`tscontrol.control.safety`) and whether the inverter
    is off (a latched trip or the safe state)."""
    M = MEM_LAYOUT
    sc = cfg.safety
    K = _recovery_count(cfg)
    fault_prev = M.get(mem, "fault")
    _, fault = safety_expressions(pars, sc, inp.i_abc, ca.norm_2(cur.i_dq_meas), inp.v_dc, fault_prev,
                                  ca.DM([ZERO_VECTOR_DUTY] * 3), est.safe)
    latched = fault > 0.5
    off = ca.logic_or(latched, est.safe) if sc.enabled else ca.DM(0)
    flags = fault + est.bits + ca.if_else(ca.logic_and(est.valid, est.safe), float(FAULT_BITS["recovering"]), 0.0)
    # a fault *event*: a transient fault out of normal operation, or a new trip
    event = ca.logic_or(ca.logic_and(ca.logic_not(est.valid), M.get(mem, "valid_count") > K - 0.5),
                        fault > fault_prev + 0.5)  # a new trip bit (bits only add)
    fault_count = M.get(mem, "fault_count") + event  # a truth value is 0 or 1
    return Trips(fault=fault, latched=latched, off=off, flags=flags, fault_count=fault_count)


def protection_stage(pars: DrivePars, cfg: ControllerConfig, inp: Inputs, est: Estimate, cur: Currents,
                     pred: Prediction, law: OuterLaw, mem, trips: Trips | None = None,
                     out: dict | None = None) -> Protection:
    """The PTC (duty cycles for ``[t_{k+1}, t_{k+2}]``, :func:`ptc_stage`), then the protection
    (:func:`trips_stage`): over-current or dc-link trips latch a fault and the duty cycles
    become the zero vector (active short circuit); with the inverter off the PTC's outputs
    are those of :func:`ptc_off`.

    ``trips``, ``out``: the trips and the PTC's outputs if the caller has them (the controller
    step evaluates the PTC only with the inverter on); ``None``: computed here and selected.
    """
    trips = trips_stage(pars, cfg, inp, est, cur, mem) if trips is None else trips
    off = trips.off
    if out is None:
        on = ptc_stage(pars, cfg, inp, est, cur, pred, law.T_e_ref, mem)
        out = {k: ca.if_else(off, v, on[k]) for k, v in ptc_off().items()} if cfg.safety.enabled else on
    duty = ca.if_else(off, ca.DM([ZERO_VECTOR_DUTY] * 3), out["duty"]) if cfg.safety.enabled else out["duty"]
    T_e_ref = law.T_e_ref
    if cfg.safety.enabled:
        T_e_ref = ca.if_else(trips.latched, 0.0, T_e_ref)
    hex_margin = inp.v_dc / math.sqrt(3.0) - hexagon_projection(out["v_ab"], -1e9)
    return Protection(duty=duty, ptc=out, T_e_ref=T_e_ref, fault=trips.fault, latched=trips.latched, off=off,
                      flags=trips.flags, fault_count=trips.fault_count, hexagon_margin=hex_margin)


def _stored_covariance(pars: DrivePars, cfg: ControllerConfig, P_next):
    """The memory's ``P_prior``: the upper triangle of ``P_next``, or with the steady-state gain
    the constant ``P_ss``'s."""
    if cfg.kalman.steady_state:
        return ca.DM(sym_upper(kalman_design(pars, cfg.kalman).P_ss))
    return sym_upper(P_next)


def _outputs(pars: DrivePars, cfg: ControllerConfig, inp: Inputs, est: Estimate, cur: Currents, pred: Prediction,
             rf: Reference, law: OuterLaw, prot: Protection, mem):
    """``(duty, mem_next, diag)`` from the stages (SX)."""
    off = prot.off
    mem_next = MEM_LAYOUT.pack(
        x_prior=pred.x_next, P_prior=_stored_covariance(pars, cfg, pred.P_next), duty_loaded=prot.duty,
        pi_integrator=ca.if_else(off, MEM_LAYOUT.get(mem, "pi_integrator"), rf.integ_next),
        lqr_prev=ca.logic_and(law.lqr_active > 0.5, ca.logic_not(off)),
        capture_prev=ca.logic_and(law.mode == float(SQTOC_MODES["capture"]), ca.logic_not(off)),
        i_dq_pred=pred.ptc["i_dq_next"], fault=prot.fault, last_tick=inp.tick_next, last_seq=inp.seq_next,
        valid_count=est.count_next, fault_count=prot.fault_count,
        coasting=ca.logic_not(est.valid_meas), T_s_ref_prev=rf.T_s_ref,
        a_prior=pred.adapt_mem[:N_ADAPT], Pa_prior=pred.adapt_mem[N_ADAPT:],
    )
    out = prot.ptc
    diag = DIAG_LAYOUT.pack(
        T_e_meas=cur.T_e_meas, T_e_next=pred.ptc["T_e_next"], T_e_ref=prot.T_e_ref, T_e_ref_lim=out["T_e_ref_lim"],
        T_e_pred=out["T_e_pred"], T_s_ref=rf.T_s_ref, sqtoc_mode=law.mode, lqr_active=law.lqr_active,
        x_hat=est.x_upd, v_ab=out["v_ab"], hexagon_margin=prot.hexagon_margin, sector=out["sector"],
        lam=out["lambda"], current_limited=out["current_limited"], innovation=est.innov, x_abs=pred.x_abs,
        pi_saturated=ca.if_else(inp.speed_mode, rf.saturated, 0.0), i_dq_meas=cur.i_dq_meas,
        fault=prot.latched, fault_flags=prot.flags, safe_state=off,
        fault_count=prot.fault_count, a_hat=pred.a_hat,
    )
    return prot.duty, mem_next, diag


def controller_expressions(pars: DrivePars, cfg: ControllerConfig, i_abc, theta_enc, v_dc, ref, mode_sel, mem,
                           tick=-1.0, sample_seq=-1.0, outer: ca.Function | None = None):
    """The whole controller of one period as SX expressions: the stages composed, every
    branch evaluated and selected by ``if_else``.

    :func:`controller_step_function` evaluates the same stages but only the branches that
    apply; this flat form is the reference it is tested against.

    Parameters
    ----------
    pars : DrivePars
    cfg : ControllerConfig
    i_abc, theta_enc, v_dc, ref, mode_sel, mem, tick, sample_seq : SX
        The inputs of :func:`controller_step_function` (``mem`` laid out as
        :data:`MEM_LAYOUT`).
    outer : casadi.Function or None
        The outer law (default: the SQTOC of ``cfg.sqtoc``, :func:`outer_function`).

    Returns
    -------
    duty : SX (3,)
    mem_next : SX (N_MEM,), laid out as :data:`MEM_LAYOUT`
    diag : SX, laid out as :data:`DIAG_LAYOUT`

    Notes
    -----
    The stages, in the order of the module docstring: :func:`checks_stage`,
    :func:`estimate_stage`, :func:`currents_stage`, :func:`prediction_stage`,
    :func:`reference_stage`, :func:`outer_stage`, :func:`protection_stage`.  An invalid
    sample never enters the memory (the filter and the current prediction run on the model
    alone); the safe state freezes the PI and clears the LQR latch.
    """
    outer = outer_function(pars, cfg) if outer is None else outer
    mem = ca.fmin(ca.fmax(mem, -1e6), 1e6)
    inp = checks_stage(pars, cfg, i_abc, theta_enc, v_dc, ref, mode_sel, mem, tick, sample_seq)
    est = estimate_stage(pars, cfg, inp, mem)
    cur = currents_stage(pars, cfg, inp, est, mem)
    pred = prediction_stage(pars, cfg, inp, est, cur, mem)
    rf = reference_stage(pars, cfg, inp, pred, mem)
    law = outer_stage(pars, cfg, outer, est, pred, rf, mem)
    prot = protection_stage(pars, cfg, inp, est, cur, pred, law, mem)
    return _outputs(pars, cfg, inp, est, cur, pred, rf, law, prot, mem)


# ----------------------------------------------------------------------------- the MX step
class _Packed:
    """The result of a stage at the MX level: one MX vector holding the SX leaves of
    ``template`` (a structure of SX expressions: matrix, dataclass, dict or tuple), densified
    and concatenated in :func:`_sx_leaves` order.  A later stage unpacks it symbolically, so
    the MX graph passes whole vectors and never copies a part."""

    __slots__ = ("mx", "template")

    def __init__(self, mx, template):
        self.mx, self.template = mx, template


def _map(obj, leaf):
    """``obj`` (matrix, dataclass, dict, tuple, list, constant) with every SX/MX matrix and
    :class:`_Packed` replaced by ``leaf(x)``."""
    if isinstance(obj, (ca.SX, ca.MX, _Packed)):
        return leaf(obj)
    if dataclasses.is_dataclass(obj):
        return dataclasses.replace(obj, **{f.name: _map(getattr(obj, f.name), leaf) for f in dataclasses.fields(obj)})
    if isinstance(obj, dict):  # keys in sorted order: the leaf order does not depend on how a dict was built
        done = {k: _map(obj[k], leaf) for k in sorted(obj)}
        return {k: done[k] for k in obj}
    if isinstance(obj, (tuple, list)):
        return type(obj)(_map(v, leaf) for v in obj)
    return obj


def _sx_leaves(obj) -> list:
    """The SX matrices in ``obj``, in a fixed order."""
    out = []
    _map(obj, lambda x: out.append(x) or x)
    return out


def _pack(obj):
    """One dense SX column of the SX leaves of ``obj``."""
    leaves = _sx_leaves(obj)
    return ca.vertcat(*[ca.vec(ca.densify(x)) for x in leaves]) if leaves else ca.SX(0, 1)


def _unpack(template, v):
    """``template`` with its SX leaves read back from the column ``v`` (:func:`_pack`)."""
    pos = [0]

    def leaf(x):
        n = x.numel()
        y = ca.reshape(v[pos[0]:pos[0] + n], x.size1(), x.size2())
        pos[0] += n
        return y

    return _map(template, leaf)


def _sx_args(args):
    """SX stand-ins of ``args``: ``(args_sx, symbols, mx_inputs)``; a :class:`_Packed` becomes
    one symbol (unpacked), an MX matrix one symbol of its sparsity."""
    syms, ins = [], []

    def leaf(x):
        k = len(syms)
        if isinstance(x, _Packed):
            syms.append(ca.SX.sym(f"a{k}", x.mx.numel()))
            ins.append(x.mx)
            return _unpack(x.template, syms[-1])
        syms.append(ca.SX.sym(f"a{k}", x.sparsity()))
        ins.append(x)
        return syms[-1]

    return _map(args, leaf), syms, ins


def _stage(name: str, fn, *args, n_index: int = 0, raw: bool = False):
    """``fn(*args)`` evaluated through one SX Function ``name`` on the MX values of ``args``.

    ``fn`` builds SX expressions from the SX stand-ins of ``args`` and returns a structure
    (or, with ``n_index``, the structure and ``n_index`` scalars: the case indices of later
    :func:`_switch` calls, returned as MX scalars beside it).  Returns a :class:`_Packed`
    (``raw``: the MX outputs of the elements of a returned tuple).
    """
    args_sx, syms, ins = _sx_args(args)
    res = fn(*args_sx)
    struct, idx = (res[0], list(res[1:])) if n_index else (res, [])
    outs = list(struct) if raw else [_pack(struct)]
    f = ca.Function(name, syms, ca.cse(outs + [ca.SX(i) for i in idx]))
    r = f.call(ins)
    if raw:
        return r
    return (_Packed(r[0], struct), *r[1:]) if n_index else _Packed(r[0], struct)


def _switch(name: str, index, cases, default, *args) -> _Packed:
    """``cases[index](*args)`` (``default`` for any other index) as one
    ``casadi.Function.conditional``: only the selected case is evaluated (a C branch in the
    generated code).  Every case returns the same structure (constants become SX)."""
    args_sx, syms, ins = _sx_args(args)
    fs, struct = _case_functions(name, [*cases, default], len(cases), args_sx, syms)
    sw = ca.Function.conditional(name, fs[:-1], fs[-1])
    return _Packed(sw.call([index, *ins])[0], struct)


def _case_functions(name: str, fns, n_cases: int, args_sx, syms) -> tuple:
    """The SX Functions ``name_k`` (``name_default`` from index ``n_cases`` on) of the cases
    ``fns`` on the stand-ins ``args_sx`` (symbols ``syms``), and their common structure."""
    fs, struct, shapes = [], None, None
    for k, fn in enumerate(fns):
        struct = _to_sx(fn(*args_sx))
        sh = [x.shape for x in _sx_leaves(struct)]
        if shapes is not None and sh != shapes:
            raise TscontrolError(f"{name}: the cases return different structures")
        shapes = sh
        fs.append(ca.Function(f"{name}_{k}" if k < n_cases else f"{name}_default", syms, ca.cse([_pack(struct)])))
    return fs, struct


def _to_sx(obj):
    """``obj`` with its constants (DM, numbers) as SX matrices (the cases of a switch agree)."""
    if isinstance(obj, (ca.DM, float, int)) and not isinstance(obj, bool):
        return ca.SX(ca.DM(obj))
    if isinstance(obj, ca.SX):
        return obj
    if isinstance(obj, dict):
        return {k: _to_sx(obj[k]) for k in sorted(obj)}
    if isinstance(obj, (tuple, list)):
        return type(obj)(_to_sx(v) for v in obj)
    raise TypeError(f"a case returns {type(obj).__name__}")


#: Memory entries the MX step reads without the memory's box ``+-1e6``: every reader gives the
#: same result for any value, NaN and inf included.  The loaded duty cycles are boxed into
#: ``[0, 1]`` by the PTC, and that box alone gives what the two give; the LQR flag and
#: ``coasting`` are only compared with 0.5 (a NaN compares false, boxed to ``-1e6`` too).
_BOX_FREE = ("duty_loaded", "lqr_prev", "capture_prev", "coasting")


def _law_index(safe, hold):
    """The outer-law case: 0 the safe state (no law), 1 the LQR holds, 2 the SQTOC (SX)."""
    return ca.if_else(safe, 0.0, ca.if_else(hold, 1.0, 2.0))


def controller_step_mx(pars: DrivePars, cfg: ControllerConfig, i_abc, theta_enc, v_dc, ref, mode_sel, mem, tick,
                       sample_seq, outer: ca.Function | None = None):
    """The controller step of :func:`controller_expressions` as MX: a few SX Functions of the
    stages, and only the branch that applies evaluated (``casadi.Function.conditional``, a C
    branch in the generated code):

    * the catch-up over missed periods only after missed periods (:func:`catch_up_prior`);
    * the linear filter's prediction from the posterior (:func:`kalman_next`) or, through an
      invalid sample, the dead reckoning (:func:`dead_reckoning`);
    * the outer law: nothing in the safe state; only the LQR where it holds the state
      (:func:`lqr_hold`, decided before the time-optimal part); the SQTOC otherwise;
    * the PTC only with the inverter on (:func:`ptc_stage`, else :func:`ptc_off`).

    The values are those of :func:`controller_expressions` (the same operations).  The SX
    Functions: ``ctl_checks`` (:func:`checks_stage`), ``ctl_estimate``
    (:func:`estimate_stage`, :func:`currents_stage`, :func:`delay_compensation`),
    ``ctl_reference`` (:func:`prediction_stage`, :func:`reference_stage`, the law's inputs
    and case, :func:`trips_stage`), ``ctl_outputs`` (:func:`outer_stage`,
    :func:`protection_stage`, memory and diagnostics), and the cases of the switches
    ``ctl_catch_up``, ``ctl_kalman_predict``, ``ctl_outer_law``, ``ctl_ptc``.
    """
    use_default = outer is None
    outer = outer_function(pars, cfg) if outer is None else outer
    M = MEM_LAYOUT
    adapt = cfg.kalman.adapt
    steady = cfg.kalman.steady_state
    hold_lqr = use_default and cfg.sqtoc.use_lqr

    raw = {k for name in _BOX_FREE for k in range(N_MEM)[M.slice(name)]}

    def boxed(mem):
        """Every stage boxes the entries it reads (the same values as boxing all once); the
        entries of :data:`_BOX_FREE`, whose readers give the same result without the box, are
        read as they are."""
        b = ca.fmin(ca.fmax(mem, -1e6), 1e6)
        return ca.vertcat(*[mem[k] if k in raw else b[k] for k in range(mem.numel())])

    def checks(i_abc, theta_enc, v_dc, ref, mode_sel, mem, tick, sample_seq):
        mem = boxed(mem)
        inp = checks_stage(pars, cfg, i_abc, theta_enc, v_dc, ref, mode_sel, mem, tick, sample_seq)
        return {"inp": inp}, inp.missed_periods > 0.5

    P1, missed = _stage("ctl_checks", checks, i_abc, theta_enc, v_dc, ref, mode_sel, mem, tick, sample_seq,
                        n_index=1)
    XP = _switch("ctl_catch_up", missed, [lambda p1, m: M.get(boxed(m), "x_prior")],
                 lambda p1, m: catch_up_prior(pars, cfg, M.get(boxed(m), "x_prior"), M.get(boxed(m), "i_dq_pred"),
                                              p1["inp"].missed_periods), P1, mem)

    def front(p1, xp, mem):
        mem, inp = boxed(mem), p1["inp"]
        est = estimate_stage(pars, cfg, inp, mem, xp)
        cur = currents_stage(pars, cfg, inp, est, mem)
        pre = delay_compensation(pars, cfg, inp, est, cur, mem)
        # the covariances travel as upper triangles, and only to the filter's prediction (the
        # prior's is read from the memory where it is needed)
        P_upd = None if est.P_upd is None else sym_upper(est.P_upd)
        # and what the later stages do not read stays here
        est = dataclasses.replace(est, P_prior=None, P_upd=None, theta_meas=None, reinit=None) if not adapt else est
        cur = dataclasses.replace(cur, cos_theta=None, sin_theta=None)  # the PTC has its rotor angles in pre
        return {"est": est, "cur": cur, "pre": pre, "P_upd": P_upd}, est.valid_meas

    P2, valid = _stage("ctl_estimate", front, P1, XP, mem, n_index=1)
    KN = None
    if not adapt:
        def packed(xP):  # (x_next, P_next) as (x_next, upper triangle) (steady state: (x_next,))
            return (xP[0],) if steady else (xP[0], sym_upper(xP[1]))

        def dr(p2, m):
            P_prior = None if steady else sym_full(M.get(boxed(m), "P_prior"))
            return packed(dead_reckoning(pars, cfg, p2["est"].x_prior, P_prior, p2["pre"]["T_mean"]))

        def kf(p2, m):
            P_upd = None if steady else sym_full(p2["P_upd"])
            return packed(kalman_next(pars, cfg, p2["est"].x_upd_raw, P_upd, p2["pre"]["T_mean"]))

        KN = _switch("ctl_kalman_predict", valid, [dr], kf, P2, mem)

    def middle(p1, p2, kn, mem):
        mem, inp, est, cur = boxed(mem), p1["inp"], p2["est"], p2["cur"]
        pred = prediction_stage(pars, cfg, inp, est, cur, mem, p2["pre"], None if kn is None else (kn[0], None))
        pred = dataclasses.replace(pred, ptc={})  # the later stages read the delay compensation from p2
        rf = reference_stage(pars, cfg, inp, pred, mem)
        oi = outer_inputs(pars, cfg, est, pred, rf, mem)
        hold, T_lqr = (lqr_hold(pars, cfg, oi["x"], oi["d"], oi["x3_ref"], oi["lqr_prev"]) if hold_lqr
                       else (ca.SX(0.0), ca.SX(0.0)))
        trips = trips_stage(pars, cfg, inp, est, cur, mem)
        safe = est.safe if cfg.safety.enabled else ca.SX(0.0)
        return ({"pred": pred, "rf": rf, "oi": oi, "T_lqr": T_lqr, "trips": trips}, _law_index(safe, hold),
                ca.SX(trips.off))

    P3, law_case, off = _stage("ctl_reference", middle, P1, P2, KN, mem, n_index=2)
    LAW = _outer_law_switch(
        "ctl_outer_law", law_case,
        [lambda p3: {"T_e_ref": 0.0, "mode": float(MODE_NONE), "lqr_active": 0.0},
         lambda p3: {"T_e_ref": p3["T_lqr"], "mode": float(SQTOC_MODES["lqr"]), "lqr_active": 1.0}],
        outer_function(pars, cfg, lazy=True) if use_default else outer, P3)

    def law_of(p2, p3, res, mem):
        return outer_stage(pars, cfg, outer, p2["est"], p3["pred"], p3["rf"], mem, res)

    def pred_of(p2, p3):
        return dataclasses.replace(p3["pred"], ptc=p2["pre"])

    def ptc_on(p1, p2, p3, res, mem):
        mem = boxed(mem)
        return ptc_stage(pars, cfg, p1["inp"], p2["est"], p2["cur"], pred_of(p2, p3), law_of(p2, p3, res, mem).T_e_ref,
                         mem)

    if cfg.safety.enabled:
        PTC = _switch("ctl_ptc", off, [ptc_on], lambda *a: ptc_off(), P1, P2, P3, LAW, mem)
    else:
        PTC = _stage("ctl_ptc", ptc_on, P1, P2, P3, LAW, mem)

    def finish(p1, p2, p3, res, out, kn, mem):
        mem, inp, est, cur, pred, rf = boxed(mem), p1["inp"], p2["est"], p2["cur"], pred_of(p2, p3), p3["rf"]
        if kn is not None and not steady:  # the covariance straight from the filter's prediction
            pred = dataclasses.replace(pred, P_next=sym_full(kn[1]))
        law = law_of(p2, p3, res, mem)
        prot = protection_stage(pars, cfg, inp, est, cur, pred, law, mem, p3["trips"], out)
        return _outputs(pars, cfg, inp, est, cur, pred, rf, law, prot, mem)

    return _stage("ctl_outputs", finish, P1, P2, P3, LAW, PTC, KN, mem, raw=True)


def controller_step_function(pars: DrivePars, config: ControllerConfig | None = None,
                             outer: ca.Function | None = None) -> ca.Function:
    """The whole controller of one period, ``"controller_step"`` (MX of SX stages, :func:`controller_step_mx`).

    Inputs
    ------
    i_abc : (3,) measured phase currents [A] (with two sensors pass ``i_c = -i_a - i_b``)
    theta_enc : encoder's mechanical angle [rad] (any real; counts times ``2 pi/lines``)
    v_dc : measured dc-link voltage [V]
    ref : T_s reference [Nm] (torque mode) or load-speed reference [rad/s el.] (speed mode)
    mode : 0 torque mode, 1 speed mode
    mem : (62,) controller memory, see ``MEM_LABELS``
    tick : the PWM period counter, an integer in ``[0, 65536)`` advancing by one per period
        (modulo 2^16); a finite negative value switches the missed-period check off
    sample_seq : the ADC/encoder sample sequence number in ``[0, 65536)``, advancing with
        every new conversion; a finite negative value switches the stale-sample check off

    ``outer``: an outer law to use instead of the SQTOC, any Function with the SQTOC's
    signature (inputs ``x, d, x3_ref, lqr_prev, omega_m`` and, if it has it, ``capture_prev``;
    outputs beginning ``T_e_ref, mode, lqr_active``), for tests and experiments (not cached).

    Outputs
    -------
    duty : (3,) duty cycles in [0, 1], to be loaded for the *next* period (``0.5, 0.5, 0.5``,
        the zero vector, in the safe state or after a trip)
    mem_next : (62,) memory for the next call
    diag : diagnostics, see ``DIAG_LABELS`` (``fault_flags``: the bits of
        ``tscontrol.control.safety.FAULT_BITS``; ``safe_state``; ``fault_count``)
    """
    cfg = config or ControllerConfig()
    return _step_function(pars, cfg) if outer is None else _build_step_function(pars, cfg, outer)


@lru_cache(maxsize=None)
def _step_function(pars: DrivePars, cfg: ControllerConfig) -> ca.Function:
    return _build_step_function(pars, cfg, None)


def _build_step_function(pars: DrivePars, cfg: ControllerConfig, outer) -> ca.Function:
    syms = dict(
        i_abc=ca.MX.sym("i_abc", 3), theta_enc=ca.MX.sym("theta_enc"), v_dc=ca.MX.sym("v_dc"),
        ref=ca.MX.sym("ref"), mode=ca.MX.sym("mode"), mem=ca.MX.sym("mem", N_MEM),
        tick=ca.MX.sym("tick"), sample_seq=ca.MX.sym("sample_seq"),
    )
    duty, mem_next, diag = controller_step_mx(pars, cfg, *syms.values(), outer=outer)
    return ca.Function("controller_step", list(syms.values()), [duty, mem_next, diag], list(syms),
                       ["duty", "mem_next", "diag"])


def controller_reference_function(pars: DrivePars, config: ControllerConfig | None = None,
                                  outer: ca.Function | None = None) -> ca.Function:
    """:func:`controller_expressions` as one SX Function ``"controller_step_sx"`` (every branch
    evaluated): the reference :func:`controller_step_function` is tested against."""
    cfg = config or ControllerConfig()
    syms = dict(
        i_abc=ca.SX.sym("i_abc", 3), theta_enc=ca.SX.sym("theta_enc"), v_dc=ca.SX.sym("v_dc"),
        ref=ca.SX.sym("ref"), mode=ca.SX.sym("mode"), mem=ca.SX.sym("mem", N_MEM),
        tick=ca.SX.sym("tick"), sample_seq=ca.SX.sym("sample_seq"),
    )
    duty, mem_next, diag = controller_expressions(pars, cfg, *syms.values(), outer=outer)
    outs = ca.cse([duty, mem_next, diag])
    return ca.Function("controller_step_sx", list(syms.values()), outs, list(syms), ["duty", "mem_next", "diag"])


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
    M = MEM_LAYOUT
    mem = M.zeros()
    P = des.P_ss.copy()
    if x_hat is not None:
        x0 = np.asarray(x_hat, float).ravel()
        M.set(mem, "x_prior", np.r_[x0[0], math.atan2(math.sin(x0[1]), math.cos(x0[1])), x0[2:5]])
    else:
        th = 0.0 if theta_enc is None else (pars.p * (float(theta_enc) + math.pi / cfg.kalman.encoder_lines)
                                            + cfg.encoder_offset)
        M.set(mem, "x_prior", np.r_[0.0, math.atan2(math.sin(th), math.cos(th)), 0.0, 0.0, 0.0])
        if theta_enc is None and not cfg.kalman.steady_state:
            P[1, 1] += math.pi**2
    M.set(mem, "P_prior", sym_upper(P))
    if cfg.kalman.steady_state and x_hat is None and theta_enc is None:
        M.set(mem, "coasting", 1.0)  # angle unknown: the first usable sample re-initialises it
    M.set(mem, "duty_loaded", 0.5)
    M.set(mem, "last_tick", -1.0)  # no period counter / sample number seen yet
    M.set(mem, "last_seq", -1.0)
    M.set(mem, "valid_count", max(1, int(cfg.safety.recovery_samples)))  # not in the safe state
    if i_dq is not None:
        M.set(mem, "i_dq_pred", i_dq)
    if cfg.kalman.adapt:
        Pz = adaptive_initial_covariance(pars, cfg.kalman)
        Pz[:5, :5] = P
        M.set(mem, "a_prior", 0.0)
        M.set(mem, "Pa_prior", Pz[5:, :].ravel())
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
    outer : casadi.Function or None
        An outer law instead of the SQTOC (see :func:`controller_step_function`).
    """

    def __init__(self, pars: DrivePars, config: ControllerConfig | None = None, mode: str = "torque",
                 outer: ca.Function | None = None):
        if mode not in ("torque", "speed"):
            raise InputError(f"mode must be 'torque' or 'speed', got {mode!r}")
        self.pars = pars
        self.config = config or ControllerConfig()
        self.mode = mode
        self.function = controller_step_function(pars, self.config, outer)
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
            tick = next_counter(MEM_LAYOUT.get(self.mem, "last_tick"))
        if sample_seq is None:
            sample_seq = next_counter(MEM_LAYOUT.get(self.mem, "last_seq"))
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
        return int(round(MEM_LAYOUT.get(self.mem, "fault_count")))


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
    lcfg = cfg.sqtoc.lqr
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
