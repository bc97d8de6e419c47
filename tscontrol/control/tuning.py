"""Tuning derived from the drive's parameters: the Kalman noise model and the speed PI.

The defaults of :class:`~tscontrol.control.controller.ControllerConfig` are Table 1's: the
filter's ``sigma_Te = 0.03 Nm`` and ``sigma_Tl_rate = 0.5 Nm/s/sqrt(Hz)`` and the speed PI's
``f_n = 8.67 Hz`` are absolute numbers chosen on that drive.  :func:`derive_tuning` gives any
drive its own values (``docs/deployment.md``, "Drives other than Table 1"):

1. **Torque-input error** ``sigma_Te``: the current noise through the torque constant.  The
   filter's torque input is computed from the measured currents, so its error per sample is
   the phase-current noise ``sigma_i`` [A rms] times ``k_t = 3/2 p psi_m`` (eq. (2) at
   ``i_d = 0``); Table 1's tuning uses 0.03 Nm for 0.05 A, i.e. ``sigma_Te = 0.03 Nm
   (k_t sigma_i)/(k_t,1 0.05 A)`` (index 1: Table 1), so Table 1 keeps 0.03.  A floor of
   :data:`SIGMA_TE_FLOOR` ``x0_hat`` stands for the model errors a noiseless sensor leaves
   (torque constant, the PTC's prediction).
2. **Load random walk** ``sigma_Tl_rate``: in the drive's own torque scale.  The rms change
   of the modelled load over one sampling period, ``sigma_Tl_rate sqrt(h)``, is the same
   fraction of ``x0_hat`` as on Table 1 (so the filter's discrete process noise on ``T_l`` is
   Table 1's relative to the torque limit): ``sigma_Tl_rate = 0.5 (x0_hat/x0_hat,1)
   sqrt(h_1/h)``.
3. **The noise against the LQR's region.**  If the estimation noise fills more than
   :attr:`TuningConfig.noise_level_target` of the LQR's hand-back level (the quantity
   :func:`tscontrol.control.lqr.check_takeover_region` refuses above
   :data:`~tscontrol.control.lqr.MAX_NOISE_LEVEL`), the hand-back level ``leave_fraction c``
   (an existing :class:`~tscontrol.control.lqr.LQRConfig` field; 2 on Table 1) is raised
   until it does, at most to :attr:`TuningConfig.max_leave_fraction` (20: the noise's mean
   level then stays inside the proven invariant region ``c``); the LQR then keeps a state
   that noise alone moves beyond ``2 c`` instead of handing it to the time-optimal law.  If
   that is not enough, the load random walk is lowered by bisection (a slower load estimate,
   less noise in it and so in ``x0_ss`` of eq. (14)), down to
   :attr:`TuningConfig.min_load_rate_fraction` of its scaled value.
4. **Speed PI** ``f_n`` and ``zeta`` (the damping that gives the most margin at that
   ``f_n``, :attr:`TuningConfig.zetas`): the largest ``f_n <= f_c/6``
   (section 5's ratio) for which the *linearised speed-mode cascade* at rest decays at every
   mode at least ``decay_fraction * omega_n`` (the PI's design poles are a double pole at
   ``-omega_n``; the rest of the cascade must not be the slow part).  As a statement at ``h``:
   the spectral radius is at most ``1 - margin``, ``margin = 1 - exp(-decay_fraction omega_n h)``.
   The linearised cascade (:func:`speed_cascade_jacobian`) is the CasADi Jacobian of the
   deployed loop of one period at the rest equilibrium: the dq drive (exact ZOH, average
   inverter), the phase-current and encoder measurement without quantisation, and the whole
   :func:`~tscontrol.control.controller.controller_step_function` in speed mode with the LQR
   holding (steady-state filter covariance).  It is affine in the PI's gains
   (:func:`speed_cascade_rates`), so the search costs one Jacobian per drive.  Table 1 with
   its 8.67 Hz has a mode at 53 Hz that grows at 7.1 1/s in this model.

   **The encoder's count edge.**  At rest the rotor may stop on an edge between two counts;
   there the quantised angle is a relay, ``+-q/2`` about the edge, and the loop hunts across
   it.  :func:`encoder_limit_cycles` predicts that limit cycle by the relay's describing
   function ``N(A) = 2 q/(pi A)`` on the cascade opened at the encoder: a cycle where the
   loop's frequency response from the encoder reading to the rotor angle is real and
   positive, ``A = 2 q G/pi``, and the LQR's deviation at the fundamental of the relay's
   square wave.  ``f_n`` is lowered (by the same scan and bisection) until every such cycle
   that stays within one count keeps the LQR's level at most
   :attr:`TuningConfig.encoder_cycle_max` of its hand-back level (a cycle of more than a
   count crosses several edges: the quantiser is then near its linear gain, which the decay
   condition covers).  Drive 37 of ``benchmarks/bench_drives.py`` (``J_l/J_m`` 5.3, 77 Hz
   shaft, 4096 lines): at the decay condition's 8.98 Hz the predicted cycles (71-92 Hz, 0.25-0.28
   counts) fill up to 2.4 times the hand-back level, and without current noise the loop left the
   LQR for 159 periods of its standstill, hunting across the edge at 100 Hz and 0.23 counts;
   with 65,536 lines it held the LQR, and with the rule's 3.16 Hz it does (0.12 counts).  Where
   no ``f_n`` down to ``f_n_min_ratio f_c`` brings the cycle inside (the filter's and the LQR's
   loop through the encoder sustains it without the PI), speed mode is refused, naming an
   estimate of the encoder lines that would do (the level scales about with the count squared;
   the filter's gains move with the count too, so it is a first estimate).

5. **Current observer gain** ``current_filter_gain`` ``g``: the phase-current noise reaches the
   torque the PTC makes as ``|grad T_e| sigma_i sqrt(g/(2-g))`` (the observer
   ``i = i_pred + g (i_meas - i_pred)`` is a first-order filter of the white noise, and the
   gradient of eq. (2) at MTPA is ``k_t`` without saliency and grows with the current on a
   salient rotor), and the torque moves two coordinates of eq. (9): ``x0 = T_e`` and ``x1 =
   k1 (T_e - sigma T_s)``.  Its share of the band is :func:`torque_noise_share` times
   ``sigma_i``: the largest gradient over ``[0, x0_hat]`` times ``max(1/w0, k1/w1)``
   (:func:`tscontrol.targets.band_halfwidth`).  Table 1 runs ``g = 1`` with 0.172 of the torque
   band's half-width (``x1``: 0.033).  A drive whose share is larger gets the ``g`` that
   brings it back to Table 1's (:func:`nominal_current_noise`, :func:`current_gain_for_noise`,
   with its dead band of 1.25: ``g = 1`` up to a share of 0.214).  On a drive with a narrow
   torque band and a large torque constant the noise alone otherwise moves the torque out of
   the band (drive 23 of ``benchmarks/bench_drives.py``: 0.60, its 30 % step settled at 20x its
   optimum with ``g = 1`` and at 1.22x with the derived ``g``); on a drive with a small motor
   inertia (large ``k1``, eq. (10)) it moves ``x1`` out first (drive 184: 0.95 of the ``x1``
   band and 0.18 of the torque band at its torque limit's gradient, 6.4 ``k_t``; 6.1x with
   ``g = 1``, 1.05x with the derived 0.063).  ``sigma_Te`` (rule 1) stays the unfiltered
   noise's: the filter's torque input is then pessimistic, not optimistic.

6. **The LQR's damping where the capture cannot be certified.**  The settle-aware SQTOC
   needs an estimate that fits its band: where the filter's margin leaves less than 5 % of the
   band to the capture (:func:`~tscontrol.control.controller.deployed_sqtoc_config`), the
   controller runs the paper's Gamma with the LQR, which took over anywhere in its region
   ``V <= c``, swinging shaft included (it now enters only inside its band-keeping set there
   too, ``SQTOCConfig.lqr_band_entry``).  Bryson's weights on the band give that LQR a shaft damping of 0.14
   on most drives (:func:`~tscontrol.control.lqr.shaft_damping`; 0.142-0.53 over the sweep's
   171 measured drives, median 0.143): a swing keeps 41 % of its amplitude over a shaft
   period, and on a slow shaft that is many times the step's optimum
   (drive 67 of ``benchmarks/bench_drives.py``: its 30 % step 6.0x its settle optimum).  There
   the ``x3`` weight is raised until the damping is :attr:`TuningConfig.uncertified_damping`
   (:func:`~tscontrol.control.lqr.damped_lqr_config`; drive 67: 1.13x), and rules 3 and 4 are
   derived with that LQR, unless its smaller region would then refuse the drive (rule 3's
   noise check) or its filter fits the capture after all.  Where the capture is certified
   (Table 1) the LQR keeps its weights.  With the band-keeping entry drive 67's step is 1.38x
   without the rule and 1.32x with it (both without rule 9; with rule 9 1.11x either way,
   ``tests/test_drives_tuning.py``).

7. **The planning voltage against the torque slew along MTPA** (:func:`slew_planning_margin`,
   applied first: the other rules see the slew the SQTOC plans with).  The SQTOC plans every
   ramp with the slew of eq. (7), ``u_hat/tau0``: the whole voltage on the q axis.  The PTC
   follows MTPA, and where ``L_d > L_q`` MTPA moves ``i_d > 0`` with the torque, so that a
   share of the voltage goes to the slow d axis.  :func:`tscontrol.params.mtpa_slew_factor`
   ``f`` is the least ratio of the slew the PTC can make along MTPA at standstill to eq. (7)'s,
   over the planned currents; where ``f < 1`` the outer loops plan with
   ``planning_modulation_margin = f modulation_margin``.  Table 1 with ``L_d = 0.045 H`` (``f
   = 0.50``): its 80 % step settled in 14.9 ms planned with eq. (7), the shaft swinging on
   while the torque lagged the plan, and in 7.9 ms with the rule.  The rule is for a PTC that
   follows MTPA in every period (``PTCConfig(torque_first=False)``): the default PTC is
   torque-first exactly where ``f < 1`` (:func:`tscontrol.control.ptc.torque_first_on`), makes
   eq. (7)'s slew, and keeps eq. (7)'s plan (that drive's 80 % step: 6.4 ms, its settle
   optimum 6.2 ms).  Where ``L_d <= L_q`` (Table
   1) ``f = 1`` and nothing changes.  Where the slower plan's smaller LQR region would leave the
   drive to the noise check's refusal (rule 3) and eq. (7)'s would not, the planning voltage is
   kept.  A drive whose resistive drop at ``I_max`` takes the whole voltage is refused
   (:func:`tscontrol.params.check_current_holdable`).

8. **The current-sum check against the noise.**  The safety layer takes a sample whose three
   phase currents do not sum to about zero for a faulty one
   (:attr:`~tscontrol.control.safety.SafetyConfig.current_sum_tolerance`, 0.2 ``I_max``).
   The sum of three noisy phases scatters by ``sqrt(3) noise``; where 0.2 ``I_max`` is less
   than :attr:`TuningConfig.fault_sigmas` (6) of that, the tolerance is raised to it.  Drive 153
   of ``benchmarks/bench_drives.py`` (``I_max`` = 1.54 A: 0.2 ``I_max`` is 3.6 of them) took
   16 safe-state periods in its 80 % step and left the band for good.  ``noise`` is also the
   configuration's ``current_noise``, from which the settle capture's torque margin comes
   (:func:`~tscontrol.control.controller.torque_jitter_std`).

9. **The load estimate's noise in the torque held at rest** (:func:`load_torque_noise`).  The
   torque the cascade holds is ``x0_ss = sigma x3_ref - (sigma - 1) d`` (eq. (14)) with the
   filter's load estimate for ``d``, so the estimate's steady-state noise reaches the torque
   reference as ``(sigma - 1) sqrt(P_ss[4, 4])``.  Where that is more than
   :attr:`TuningConfig.rest_load_torque` (0.3 %) of ``x0_hat``, the load random walk is
   lowered by bisection until it is not (a slower load estimate), at most to
   ``min_load_rate_fraction`` of its scaled value.  Drive 75 of ``benchmarks/bench_drives.py``
   (0.53 %) peaked at 2.88 % of ``x0_hat`` at standstill with 0.05 A of current noise, 1.56 %
   with the rule.  Table 1: 0.12 %, unchanged.  Where the slower load estimate would leave
   speed mode no PI (rule 4) and the rate without rule 9 would not, the default configuration
   keeps that rate (drive 116 of the sweep), in either mode; :func:`torque_mode_config`, the
   configuration the torque-mode checks derive when they are given none, keeps rule 9 there.

10. **The speed PI against the filter's speed noise** (:func:`pi_noise_share`, in the search of
    rule 4).  In speed mode the PI turns the error of the load-speed estimate into the ``T_s``
    reference by ``K_p``, and the cascade into the torque by ``sigma``: ``sigma K_p
    sqrt(P_ss[3, 3])`` over ``x0_hat``.  At rest that is not all of the loop's torque noise (the
    encoder's quantisation is not white there), so it is held to at most
    :attr:`TuningConfig.pi_noise_max` times Table 1's as it runs, whose standstill peaks at 1.7 %
    of ``x0_hat`` with 0.05 A of current noise: ``f_n`` is lowered until it is.  Drive 39 of
    ``benchmarks/bench_drives.py`` (a 15.9 Hz PI without the rule, 1.9 times Table 1's share)
    peaked at 2.4-3.1 % over five noise seeds, at 1.4-2.0 % with the rule's 8.2 Hz.  Table 1 keeps its PI
    (``ControllerConfig()``: the reference itself).

Only the filter's noise model, the LQR's hand-back level (and its ``x3`` weight by rule 6),
the current observer's gain, the speed PI, the planning voltage, the current-sum tolerance and
the design noise are derived; the rest of the configuration (band aim, PTC, the other safety
levels) stays as given (``base``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np
import scipy.linalg

from tscontrol.control.controller import (
    DIAG_LAYOUT, MEM_LAYOUT, ControllerConfig, controller_step_function, current_margin, deployed_sqtoc_config,
    initial_memory, planning_pars,
)
from tscontrol.control.kalman import kalman_design
from tscontrol.control.lqr import MAX_NOISE_LEVEL, damped_lqr_config, estimation_noise_level, lqr_design, shaft_damping
from tscontrol.control.ptc import torque_first_on
from tscontrol.control.speed import SpeedPIConfig, pi_gains
from tscontrol.control.sqtoc import lqr_error, max_torque_gradient
from tscontrol.errors import InputError, ParameterError
from tscontrol.models.abstract import steady_state
from tscontrol.models.drive import drive_model, inverse_park, rotation
from tscontrol.models.inverter import CLARKE, inverter_voltage
from tscontrol.params import DrivePars, check_current_holdable, mtpa_slew_factor
from tscontrol.targets import band_halfwidth

#: How rule 4's refusal for the encoder's count edge begins (:func:`check_speed_mode` keys it).
ENCODER_REFUSAL = "speed mode: the encoder's count edge"
#: The drive whose tuning the relative rules are scaled from (Table 1).
TABLE1 = DrivePars()
#: Table 1's filter tuning and the current noise it was chosen for [A rms per phase].
TABLE1_SIGMA_TE = 0.03
TABLE1_SIGMA_TL_RATE = 0.5
TABLE1_NOISE = 0.05
#: ``sigma_Te >= SIGMA_TE_FLOOR x0_hat`` (model errors a noiseless sensor leaves).
SIGMA_TE_FLOOR = 1e-3
#: Current noise [A rms per phase] the defaults' ``current_filter_gain`` (1.0) was tuned for
#: on Table 1 (rule 5 of the module docstring scales it to other drives).
NOMINAL_CURRENT_NOISE = TABLE1_NOISE


@dataclass(frozen=True)
class TuningConfig:
    """The choices of :func:`derive_tuning` that are not derived (each checked for its range).

    Parameters
    ----------
    decay_fraction : float
        Every mode of the linearised speed-mode cascade must decay at least this fraction
        of the PI's ``omega_n = 2 pi f_n`` [in (0, 1)].  0.7: with it the drives of
        ``docs/deployment.md`` get c = 800: 5.46 Hz, inertias x2: 3.83 Hz, v_dc = 320 V:
        5.45 Hz, and all hold the LQR at standstill; 0.6 gives c = 800 6.37 Hz, and that drive
        chattered at 6 Hz with a load random walk 30 % above Table 1's.  The modes of the
        filter's error do not move with the PI: a filter slower than ``0.7 omega_n`` at
        ``f_n_min_ratio f_c`` refuses speed mode.
    f_n_ratio : float
        Upper bound ``f_n <= f_n_ratio f_c`` (section 5: about 1/6 of the resonance) [in (0, 0.5]].
    f_n_min_ratio : float
        The search stops below ``f_n_min_ratio f_c``; no ``f_n`` above it meeting the margin
        refuses speed mode [in (0, f_n_ratio)].
    zeta : float
        The preferred damping of the PI's pole placement [> 0]: taken when no other of
        ``zetas`` gives more slack.
    zetas : tuple of float
        The dampings tried at each ``f_n`` [each > 0].  Section 5's pole placement on
        ``1/(J_l s)`` ignores the rest of the cascade (the LQR's and the filter's response
        add damping: on some drives the slow pole of ``zeta = 1`` decays at a quarter of
        ``omega_n``), so the damping is chosen with ``f_n``.
    noise_level_target : float
        Fraction of :data:`~tscontrol.control.lqr.MAX_NOISE_LEVEL` the estimation noise may
        fill of the hand-back level before it is raised (and then the load random walk
        lowered) [in (0, 1]].  0.1: the hand-back level is then at least 200 times the
        noise's mean level.  Table 1 with v_dc = 320 V (noise level 0.032 at
        ``leave_fraction`` 2) with 0.5 (``leave_fraction`` 2.8) still left the LQR at
        standstill without current noise (a limit cycle of the encoder's quantisation, which
        the stochastic level does not measure); with 0.1 (14) it held.
    min_load_rate_fraction : float
        The load random walk is lowered at most to this fraction of its scaled value [in (0, 1]].
    max_leave_fraction : float
        The LQR's hand-back level ``leave_fraction c`` is raised at most to this multiple of
        ``c`` [>= 1].  20: with the refusal threshold 0.05 of the hand-back level, the mean
        level of the estimation noise then stays within the proven invariant region ``c``.
    encoder_cycle_max : float
        Rule 4: the LQR's level the predicted limit cycle of the encoder's count edge
        (:func:`encoder_limit_cycles`) may reach, over the hand-back level [> 0].  1: the
        cycle stays inside the region the LQR keeps.  On the 156 drives of the sweep whose
        standstill was run (``benchmarks/bench_drives.py``, seed 0, before the rule) the five
        whose loop left the LQR at standstill without current noise predicted 1.49-3.38; of
        those that held it none predicted more than 1.19 (#81), one other more than 1 (#130,
        1.02), the next 0.80.
    uncertified_damping : float
        Rule 6: the shaft damping of the LQR where the capture cannot be certified [in
        [0, 1); 0 keeps ``base``'s weights].  0.25, measured on the 43 drives of the sweep
        where rule 6 applies (``benchmarks/bench_drives.py``, seed 0; docs/deployment.md): with
        the weights as given (0.14) 16 of them meet every goal of issue 16, with the rule at
        0.25 18; a prototype that kept the speed PI derived for the given weights gave 18 at
        0.25 and 15 at 0.365: a stronger LQR settles the steps sooner and passes more of the
        estimate's noise to the torque at standstill.
    rest_load_torque : float
        Rule 9: the load estimate's noise in the torque the cascade holds at rest,
        ``(sigma - 1)`` times its standard deviation (:func:`load_torque_noise`), at most this
        fraction of ``x0_hat`` [> 0].  0.003: on the 153 drives of the sweep whose standstill
        was run (``benchmarks/bench_drives.py``, seed 0, before the rule) the largest
        ``|T_e|`` at rest with 0.05 A of current noise was 5.4-6.0 times this figure on the
        drives that missed the 2 % goal by it (#71, #75, #170); 0.003 leaves that goal about a
        tenth for the rest of the loop's noise.  It lowered the load random walk on 30 of the
        sweep's 164 measured drives (a slower load estimate): 133 then met every goal of issue
        16, 123 before, none lost (docs/deployment.md).
    pi_noise_max : float
        Rule 10: the speed PI's proportional response to the filter's load-speed noise in the
        torque reference, :func:`pi_noise_share`, at most this multiple of Table 1's as it runs
        (``ControllerConfig()``'s 8.67 Hz, ``zeta = 1``; its standstill with 0.05 A of current
        noise peaks at 1.7 % of ``x0_hat``, within issue 16's 2 %) [> 0].  1: on the 153
        drives of the sweep whose standstill was run (``benchmarks/bench_drives.py``, seed 0,
        before the rule) one was above it, #39 at 1.9 (the next 0.83), and it was the one that
        missed the 2 % with its 15.7 Hz PI (2.1-2.8 % over five noise seeds; 1.3-1.9 % at the
        rule's 8.2 Hz; since rule 5 takes in the ``x1`` band, 15.9 Hz and 2.4-3.1 %, 1.4-2.0 %).
    fault_sigmas : float
        Rule 8: the current-sum check (:attr:`~tscontrol.control.safety.SafetyConfig.current_sum_tolerance`)
        accepts at least this many standard deviations of the sum of three noisy phase
        currents, ``sqrt(3) noise`` [> 0].  6: a Gaussian noise then trips it falsely with a
        probability of 2e-9 a sample (about once in 6 hours at 46 us).  Table 1's 0.2 ``I_max``
        is 35 of them.
    """

    decay_fraction: float = 0.7
    f_n_ratio: float = 1.0 / 6.0
    f_n_min_ratio: float = 1.0 / 200.0
    zeta: float = 1.0
    zetas: tuple = (0.25, 0.35, 0.5, 0.7, 1.0, 1.4)
    noise_level_target: float = 0.1
    min_load_rate_fraction: float = 0.01
    max_leave_fraction: float = 20.0
    uncertified_damping: float = 0.25
    encoder_cycle_max: float = 1.0
    fault_sigmas: float = 6.0
    rest_load_torque: float = 0.003
    pi_noise_max: float = 1.0

    def __post_init__(self):
        checks = (
            ("decay_fraction", 0.0 < self.decay_fraction < 1.0, "in (0, 1)"),
            ("f_n_ratio", 0.0 < self.f_n_ratio <= 0.5, "in (0, 0.5]"),
            ("f_n_min_ratio", 0.0 < self.f_n_min_ratio < self.f_n_ratio, "in (0, f_n_ratio)"),
            ("zeta", self.zeta > 0.0 and math.isfinite(self.zeta), "finite and > 0"),
            ("zetas", len(self.zetas) > 0 and all(isinstance(z, (int, float)) and 0.0 < z < math.inf
                                                   for z in self.zetas), "a non-empty tuple of finite values > 0"),
            ("noise_level_target", 0.0 < self.noise_level_target <= 1.0, "in (0, 1]"),
            ("min_load_rate_fraction", 0.0 < self.min_load_rate_fraction <= 1.0, "in (0, 1]"),
            ("max_leave_fraction", 1.0 <= self.max_leave_fraction < math.inf, "finite and >= 1"),
            ("uncertified_damping", 0.0 <= self.uncertified_damping < 1.0, "in [0, 1)"),
            ("encoder_cycle_max", 0.0 < self.encoder_cycle_max < math.inf, "finite and > 0"),
            ("fault_sigmas", 0.0 < self.fault_sigmas < math.inf, "finite and > 0"),
            ("rest_load_torque", 0.0 < self.rest_load_torque < math.inf, "finite and > 0"),
            ("pi_noise_max", 0.0 < self.pi_noise_max < math.inf, "finite and > 0"),
        )
        for name, ok, what in checks:
            if not ok:
                raise InputError(f"TuningConfig.{name} must be {what}, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class DerivedTuning:
    """Result of :func:`derive_tuning`: the configuration and what was derived, and why.

    Attributes
    ----------
    config : ControllerConfig
        ``base`` with the derived ``kalman`` noise model, LQR ``leave_fraction``,
        ``current_filter_gain`` and ``speed`` PI.
    noise : float
        The current-sensor noise designed for [A rms per phase].
    sigma_Te, sigma_Tl_rate : float
        The filter's torque-input error [Nm] and load random walk [Nm/s/sqrt(Hz)].
    sigma_Tl_rate_scaled : float
        The load random walk of the scaling rule, before the noise cap.
    leave_fraction : float
        The LQR's hand-back level over ``c`` (``base``'s, or raised by the noise cap).
    current_filter_gain : float
        The current observer's gain (rule 5; ``base``'s where that is lower).
    noise_level : float
        The estimation-noise level over the hand-back level with the derived filter (the
        quantity :func:`~tscontrol.control.lqr.check_takeover_region` bounds by 0.05).
    f_n, zeta : float
        The speed PI's natural frequency [Hz] and damping (``nan`` if none meets the margin).
    f_n_max : float
        The upper bound of the search, ``f_n_ratio f_c`` [Hz].
    decay_rate : float
        Slowest decay rate of the linearised speed-mode cascade with the derived PI [1/s].
    required_rate : float
        ``decay_fraction omega_n`` [1/s].
    spectral_radius, margin : float
        Spectral radius at ``h`` of the cascade and the stated ``1 - exp(-required_rate h)``.
    speed_refusal : str or None
        Why speed mode cannot be tuned (no ``f_n`` down to ``f_n_min_ratio f_c`` meets the
        margin); ``None`` when it can.
    capture_certified : bool
        ``False`` where the settle-aware SQTOC asked for its capture and the controller drops
        it for this filter's margin (rule 6 applies there); ``True`` where the capture runs or
        was not asked for (``settle_share = 0``, e.g. ``SQTOCConfig.paper()``).
    lqr_damping : float
        The shaft damping of the LQR the configuration runs (:func:`~tscontrol.control.lqr.shaft_damping`).
    encoder_cycle_level : float
        The largest LQR level over the hand-back level of the encoder's predicted limit cycles
        with the derived PI (:func:`encoder_cycle_level`; 0 if none is predicted, ``nan`` if
        speed mode is refused).
    notes : tuple of str
        One line per derived quantity: the rule and the value.
    """

    config: ControllerConfig
    noise: float
    sigma_Te: float
    sigma_Tl_rate: float
    sigma_Tl_rate_scaled: float
    leave_fraction: float
    current_filter_gain: float
    noise_level: float
    f_n: float
    zeta: float
    f_n_max: float
    decay_rate: float
    required_rate: float
    spectral_radius: float
    margin: float
    speed_refusal: str | None = None
    capture_certified: bool = True
    lqr_damping: float = math.nan
    encoder_cycle_level: float = math.nan
    notes: tuple = field(default_factory=tuple)


def torque_constant(pars: DrivePars) -> float:
    """``dT_e/di_q`` at ``i_d = 0``, eq. (2): ``3/2 p psi_m`` [Nm/A]."""
    return 1.5 * pars.p * pars.psi_m


def sigma_Te_rule(pars: DrivePars, noise: float) -> float:
    """Rule 1 of the module docstring [Nm]."""
    scaled = TABLE1_SIGMA_TE * (torque_constant(pars) / torque_constant(TABLE1)) * (noise / TABLE1_NOISE)
    return max(scaled, SIGMA_TE_FLOOR * pars.abstract.x0_hat)


def sigma_Tl_rate_rule(pars: DrivePars) -> float:
    """Rule 2 of the module docstring before the noise cap [Nm/s/sqrt(Hz)]."""
    return TABLE1_SIGMA_TL_RATE * (pars.abstract.x0_hat / TABLE1.abstract.x0_hat) * math.sqrt(TABLE1.h / pars.h)


def torque_noise_share(pars: DrivePars) -> float:
    """[1/A] The share of the band a current error of 1 A takes through the torque (rule 5 of
    the module docstring): ``g_max max(1/w0, k1/w1)``.

    ``g_max`` is the largest ``|grad T_e|`` of eq. (2) over the torques of ``[0, x0_hat]`` at
    MTPA (:func:`~tscontrol.control.sqtoc.max_torque_gradient`: ``k_t`` without saliency), and
    the torque moves two coordinates of eq. (9) at once: ``x0 = T_e`` (band half-width ``w0``)
    and ``x1 = k1 (T_e - sigma T_s)`` (``w1``; the shaft torque does not follow the period's
    jitter).  Table 1: ``x0`` binds (``k1 w0/w1 = 0.19``); on a drive with a small motor
    inertia (a large ``k1``, eq. (10)) and a narrow speed band ``x1`` does.
    """
    return max(torque_noise_shares(pars))


def torque_noise_shares(pars: DrivePars) -> tuple:
    """[1/A] ``(g_max/w0, g_max k1/w1)``: :func:`torque_noise_share` of the ``x0`` and of the
    ``x1`` band apart (the larger binds)."""
    w = band_halfwidth(pars)
    g = max_torque_gradient(pars)
    return g * (1.0 / float(w[0])), g * (pars.abstract.k1 / float(w[1]))


def nominal_current_noise(pars: DrivePars) -> float:
    """The current noise [A rms per phase] that fills as much of ``pars``' band as
    :data:`NOMINAL_CURRENT_NOISE` fills of Table 1's through the torque (rule 5 of the module
    docstring): ``0.05 A s_1/s``, ``s`` the :func:`torque_noise_share` of ``pars`` and ``s_1``
    Table 1's; exactly 0.05 A on Table 1."""
    return NOMINAL_CURRENT_NOISE * (torque_noise_share(TABLE1) / torque_noise_share(pars))


def current_gain_for_noise(noise_rms: float, nominal: float = NOMINAL_CURRENT_NOISE, dead_band: float = 1.25) -> float:
    """Observer gain ``g`` that brings the current noise the cascade sees,
    ``noise sqrt(g/(2-g))``, down to ``nominal``; ``g = 1`` (the defaults) for a noise up to
    ``dead_band`` times ``nominal`` (a noise estimate from a few thousand samples scatters
    by a few per cent).

    Raises
    ------
    InputError
        ``noise_rms`` not finite and ``>= 0``, or ``nominal`` not finite and ``> 0``.
    """
    if not (isinstance(noise_rms, (int, float)) and math.isfinite(noise_rms) and noise_rms >= 0):
        raise InputError(f"noise_rms must be finite and >= 0, got {noise_rms!r}")
    if not (isinstance(nominal, (int, float)) and math.isfinite(nominal) and nominal > 0):
        raise InputError(f"nominal must be finite and > 0, got {nominal!r}")
    if noise_rms <= dead_band * nominal:
        return 1.0
    s2 = (nominal / noise_rms) ** 2
    return 2.0 * s2 / (1.0 + s2)


def noise_level(pars: DrivePars, cc: ControllerConfig) -> float:
    """The estimation-noise level over the hand-back level, as
    :func:`~tscontrol.control.lqr.check_takeover_region` computes it for ``cc``."""
    pp = planning_pars(pars, cc)
    lcfg = cc.sqtoc.lqr
    level = estimation_noise_level(lqr_design(pp, lcfg), kalman_design(pars, cc.kalman).P_ss, pp.abstract.sigma)
    return level / lcfg.leave_fraction


#: Memory fields that are not dynamics of the loop at rest (covariance: decoupled and
#: convergent; counters and flags: constant or piecewise constant; adaptive states unused).
_STATIC_MEM = ("P_prior", "lqr_prev", "capture_prev", "fault", "last_tick", "last_seq", "valid_count", "fault_count",
               "coasting", "a_prior", "Pa_prior")
_N_PLANT = 6


def load_torque_noise(pars: DrivePars, cc: ControllerConfig) -> float:
    """Rule 9: the load estimate's noise in the torque held at rest, over ``x0_hat``.

    The torque the cascade holds is ``x0_ss = sigma x3_ref - (sigma - 1) d`` (eq. (14)) with the
    filter's load estimate for ``d``; its steady-state standard deviation ``sqrt(P_ss[4, 4])``
    (:func:`~tscontrol.control.kalman.kalman_design`) reaches the torque reference as
    ``(sigma - 1)`` times it.
    """
    a = pars.abstract
    P = kalman_design(pars, cc.kalman).P_ss
    return float(abs(a.sigma - 1.0) * math.sqrt(max(P[4, 4], 0.0)) / a.x0_hat)


def _kept_indices() -> list[int]:
    off = _N_PLANT + 3
    drop = set()
    for name in _STATIC_MEM:
        sl = MEM_LAYOUT.slice(name)
        drop.update(range(off + sl.start, off + sl.stop))
    return [i for i in range(off + MEM_LAYOUT.size) if i not in drop]


@dataclass(frozen=True, eq=False)
class SpeedCascade:
    """The linearised speed-mode cascade at rest (:func:`speed_cascade_jacobian`).

    Attributes
    ----------
    J : (n, n)
        Jacobian of one period of the loop over the dynamic states ``labels``, at the PI
        gains ``K_p, K_i`` it was built with.
    labels : tuple of str
        Plant ``i_d, i_q, omega_m, theta_m, T_s, omega_l``, the loaded duty cycles, then the
        controller memory's dynamic fields (filter prior, PI integrator, predicted currents,
        last T_s reference).
    K_p, K_i : float
        The PI gains of ``J``.
    u, g : (n,)
        ``J(K_p', K_i') = J + (K_p' - K_p) u g' + (K_i' - K_i) h e_I g'``: ``u`` is the loop's
        sensitivity to the PI's output ``T_s*``, ``g`` that of the speed error to the state,
        ``e_I`` the integrator's unit vector.
    i_integ : int
        Index of the PI integrator in ``labels``.
    h : float
    """

    J: np.ndarray
    labels: tuple
    K_p: float
    K_i: float
    u: np.ndarray
    g: np.ndarray
    i_integ: int
    h: float

    def jacobian(self, K_p: float, K_i: float) -> np.ndarray:
        e_I = np.zeros(len(self.labels))
        e_I[self.i_integ] = 1.0
        return self.J + (K_p - self.K_p) * np.outer(self.u, self.g) + (K_i - self.K_i) * self.h * np.outer(e_I, self.g)


def _rest_loop(pars: DrivePars, cc: ControllerConfig, theta_enc=None):
    """One period of the speed-mode loop at rest (see :func:`speed_cascade_jacobian`), in SX:
    ``(X, X_next, diag, X0, y0)`` with ``X`` the plant, the loaded duty cycles and the memory.

    ``theta_enc``: ``None`` (the encoder reads the plant's angle without quantisation) or an
    SX symbol that replaces the encoder's reading (the loop opened there, at ``y0``)."""
    if cc.kalman.adapt:
        raise InputError("the speed-mode cascade is linearised for the linear Kalman filter (KalmanConfig(adapt=False))")
    ctrl = controller_step_function(pars, cc)
    M = MEM_LAYOUT
    x = ca.SX.sym("x", _N_PLANT)
    duty = ca.SX.sym("duty", 3)
    mem = ca.SX.sym("mem", M.size)
    z, v = ca.SX.sym("z", _N_PLANT), ca.SX.sym("v", 2)
    f = drive_model(pars).f_dq(z, v, 0.0)
    jac = ca.Function("jac_dq", [z, v], [ca.jacobian(f, z), ca.jacobian(f, v)])
    A, B = (np.array(m, float) for m in jac(np.zeros(_N_PLANT), np.zeros(2)))
    Mx = np.zeros((_N_PLANT + 2, _N_PLANT + 2))
    Mx[:_N_PLANT, :_N_PLANT], Mx[:_N_PLANT, _N_PLANT:] = A, B
    E = scipy.linalg.expm(Mx * pars.h)
    Ad, Bd = E[:_N_PLANT, :_N_PLANT], E[:_N_PLANT, _N_PLANT:]
    i_abc = ca.DM(CLARKE.T) @ ca.vertcat(*inverse_park(x[0], x[1], x[3]))
    y0 = -float(cc.encoder_offset) / pars.p - math.pi / cc.kalman.encoder_lines
    reading = (x[3] - float(cc.encoder_offset)) / pars.p - math.pi / cc.kalman.encoder_lines if theta_enc is None \
        else theta_enc
    duty_new, mem_next, diag = ctrl(i_abc, reading, pars.v_dc, 0.0, 1.0, mem, -1.0, -1.0)
    x_next = ca.DM(Ad) @ x + ca.DM(Bd) @ (rotation(x[3]).T @ inverter_voltage(duty, pars.v_dc))
    m0 = initial_memory(pars, cc, x_hat=np.zeros(5), i_dq=np.zeros(2))
    M.set(m0, "lqr_prev", 1.0)
    X0 = np.r_[np.zeros(_N_PLANT), 0.5 * np.ones(3), m0]
    return ca.vertcat(x, duty, mem), ca.vertcat(x_next, duty_new, mem_next), diag, X0, y0


def speed_cascade_jacobian(pars: DrivePars, cc: ControllerConfig) -> SpeedCascade:
    """The deployed loop of one period linearised at rest, in speed mode (zero reference).

    Plant: the dq model of eq. (1) (:func:`tscontrol.models.drive.drive_model`), linearised
    at rest and discretised exactly (ZOH) with the period-mean voltage of the loaded duty
    cycles (average inverter); measurement: its phase currents, and its angle as the encoder
    reads it without quantisation (the half count the controller adds is taken off).
    Controller: :func:`~tscontrol.control.controller.controller_step_function` of ``cc``
    with the LQR flag set, the filter at the steady-state covariance.  The common rotation
    of the plant's and the filter's angle (eigenvalue 1: nothing holds the absolute angle)
    is in ``J``; :func:`speed_cascade_rates` leaves it out.
    """
    X, X_next, _, X0, _ = _rest_loop(pars, cc)
    F = ca.Function("speed_cascade", [X], [X_next, ca.jacobian(X_next, X)])
    X1, J = F(X0)
    err = float(np.max(np.abs(np.asarray(X1, float).ravel() - X0)))
    if not err < 1e-9:  # pragma: no cover - a change of the controller's rest state
        raise InputError(f"the rest state is not an equilibrium of the loop (step moves it by {err:.3g})")
    keep = _kept_indices()
    J = np.asarray(J, float)[np.ix_(keep, keep)]
    names = ("i_d", "i_q", "omega_m", "theta_m", "T_s", "omega_l", "duty_a", "duty_b", "duty_c") + MEM_LAYOUT.labels
    labels = tuple(names[i] for i in keep)
    i_I = labels.index("pi_integrator")
    i_w = labels.index("omega_l_prior")
    g = -J[i_w, :]  # the speed error omega_ref - omega_l_hat(t_k+1)
    u = J[:, i_I].copy()
    u[i_I] -= 1.0  # the integrator's own row: integ_next = integ + K_i h e
    K_p, K_i = pi_gains(planning_pars(pars, cc), cc.speed)
    return SpeedCascade(J=J, labels=labels, K_p=K_p, K_i=K_i, u=u, g=g, i_integ=i_I, h=pars.h)


def speed_cascade_rates(cascade: SpeedCascade, K_p: float, K_i: float) -> np.ndarray:
    """Eigenvalues of the cascade with the PI gains ``K_p, K_i``, the common-angle mode
    (the eigenvalue closest to 1, within 1e-8) left out."""
    ev = np.linalg.eigvals(cascade.jacobian(K_p, K_i))
    k = int(np.argmin(np.abs(ev - 1.0)))
    if not abs(ev[k] - 1.0) < 1e-8:  # pragma: no cover - the loop would hold the absolute angle
        raise InputError(f"no common-angle mode at 1 in the linearised cascade (closest {ev[k]:.6g})")
    return np.delete(ev, k)


def decay_rate(cascade: SpeedCascade, K_p: float, K_i: float) -> float:
    """Slowest decay rate ``min(-log|lambda|)/h`` [1/s] (negative: a growing mode)."""
    ev = np.abs(speed_cascade_rates(cascade, K_p, K_i))
    return float(np.min(-np.log(ev[ev > 0.0])) / cascade.h)


@dataclass(frozen=True)
class EncoderCycle:
    """A limit cycle of the encoder's count edge predicted by :func:`encoder_limit_cycles`.

    Attributes
    ----------
    frequency : float
        [Hz].
    amplitude : float
        Of the rotor angle, in encoder counts.
    level : float
        Peak LQR level ``e' P e`` of the cycle's fundamental over the hand-back level
        ``leave_fraction c`` (``> 1``: the cycle takes the state out of the LQR).
    """

    frequency: float
    amplitude: float
    level: float


def encoder_limit_cycles(pars: DrivePars, cc: ControllerConfig, n_freq: int = 4000) -> tuple:
    """Limit cycles of the speed-mode loop at rest across an encoder count edge (rule 4).

    Where the rotor rests on the edge between two counts, the reading (with the controller's
    half count) is ``+-q/2`` by the sign of the angle from the edge, ``q = 2 pi/lines``: a
    relay.  The loop of :func:`speed_cascade_jacobian` is opened at the reading ``y``:
    ``G(w)`` is its frequency response from ``y`` to the rotor angle as the encoder reads it,
    ``H(w)`` that to the LQR's deviation ``e = (x0 - x0_ss, x2, x3 - x3_ref)`` (``x3_ref`` the
    PI's output).  By the relay's describing function ``N(A) = 2 q/(pi A)`` a cycle
    ``y = N theta`` exists where ``G`` is real and positive, with the amplitude ``A = 2 q
    G/pi``; there ``e`` is ``H`` times the fundamental of the square wave, ``2 q/pi``, and its
    peak level over a period is the larger eigenvalue of the quadratic form of its real and
    imaginary parts.  Frequencies on ``n_freq`` points of ``(0, pi/h]``, crossings
    interpolated.  Returns a tuple of :class:`EncoderCycle`, by frequency.
    """
    y = ca.SX.sym("y")
    X, X_next, diag, X0, y0 = _rest_loop(pars, cc, theta_enc=y)
    pp = planning_pars(pars, cc)
    x_abs = DIAG_LAYOUT.get(diag, "x_abs")
    T_s_ref = DIAG_LAYOUT.get(diag, "T_s_ref")
    d_hat = DIAG_LAYOUT.get(diag, "x_hat")[4]
    e = lqr_error(x_abs, T_s_ref, steady_state(pp.abstract, T_s_ref, d_hat)[0])
    F = ca.Function("encoder_loop", [X, y], [ca.jacobian(X_next, X), ca.jacobian(X_next, y), ca.jacobian(e, X),
                                             ca.jacobian(e, y)])
    J, b, C, D = (np.asarray(m, float) for m in F(X0, y0))
    keep = _kept_indices()
    J, b, C, D = J[np.ix_(keep, keep)], b[keep, 0], C[:, keep], D[:, 0]
    c_theta = np.zeros(len(keep))
    c_theta[keep.index(3)] = 1.0 / pars.p  # the rotor's angle as the encoder reads it [rad mech.]
    lq = lqr_design(pp, cc.sqtoc.lqr)
    c_out = cc.sqtoc.lqr.leave_fraction * lq.c_value(0.0)
    q = 2 * math.pi / cc.kalman.encoder_lines
    lam, V = np.linalg.eig(J)
    Vb = np.linalg.solve(V, b.astype(complex))
    g_row, h_rows = c_theta @ V, C @ V
    wh = np.linspace(math.pi / n_freq, math.pi, n_freq)
    R = Vb[None, :] / (np.exp(1j * wh)[:, None] - lam[None, :])  # (zI - J)^-1 b in the eigenbasis
    G = R @ g_row
    H = R @ h_rows.T + D[None, :]
    cycles = []
    for k in np.flatnonzero(np.sign(G.imag[:-1]) * np.sign(G.imag[1:]) < 0):
        t = G.imag[k] / (G.imag[k] - G.imag[k + 1])
        g = G[k] + t * (G[k + 1] - G[k])
        if g.real <= 0:
            continue
        he = (H[k] + t * (H[k + 1] - H[k])) * (2 * q / math.pi)
        quad = np.array([[he.real @ lq.P @ he.real, he.real @ lq.P @ he.imag],
                         [he.imag @ lq.P @ he.real, he.imag @ lq.P @ he.imag]])
        cycles.append(EncoderCycle(frequency=float((wh[k] + t * (wh[k + 1] - wh[k])) / (2 * math.pi * pars.h)),
                                   amplitude=float(2 * g.real / math.pi),
                                   level=float(np.max(np.linalg.eigvalsh(quad)) / c_out)))
    return tuple(cycles)


def encoder_cycle_level(pars: DrivePars, cc: ControllerConfig) -> float:
    """The largest :attr:`EncoderCycle.level` over the predicted cycles of less than one
    count (:func:`encoder_limit_cycles`; a larger cycle crosses several edges); 0 if none."""
    return max((c.level for c in encoder_limit_cycles(pars, cc) if c.amplitude < 1.0), default=0.0)


def _pi_gains(pars: DrivePars, cc: ControllerConfig, f_n: float, zeta: float) -> tuple[float, float]:
    return pi_gains(planning_pars(pars, cc), SpeedPIConfig(f_n=f_n, zeta=zeta))


def _pi_noise(pars: DrivePars, cc: ControllerConfig, f_n: float, zeta: float) -> float:
    """``sigma K_p sqrt(P_ss[3, 3]) / x0_hat``: the PI's proportional response to the filter's
    steady-state load-speed error, through ``x0 = sigma x3``, over the torque limit."""
    K_p = _pi_gains(pars, cc, f_n, zeta)[0]
    P = kalman_design(pars, cc.kalman).P_ss
    a = planning_pars(pars, cc).abstract
    return float(a.sigma * K_p * math.sqrt(max(P[3, 3], 0.0)) / a.x0_hat)


@lru_cache(maxsize=1)
def _table1_pi_noise() -> float:
    cc = ControllerConfig()
    return _pi_noise(TABLE1, cc, cc.speed.f_n, cc.speed.zeta)


def pi_noise_share(pars: DrivePars, cc: ControllerConfig, f_n: float | None = None, zeta: float | None = None) -> float:
    """Rule 10: the speed PI's proportional response to the filter's load-speed noise in the
    torque reference, over Table 1's as it runs (``ControllerConfig()``).

    In speed mode the PI turns the error of the load-speed estimate into the ``T_s``
    reference by ``K_p = 2 zeta omega_n J_l/p`` (:func:`~tscontrol.control.speed.pi_gains`),
    and the cascade into the torque by ``sigma``; with the filter's steady-state standard
    deviation of that estimate (:func:`~tscontrol.control.kalman.kalman_design`) that is
    ``sigma K_p sqrt(P_ss[3, 3])``, here over ``x0_hat``.  At rest the encoder's quantisation is
    not white and the loop's torque noise is several times this linear figure, so the rule
    compares it with Table 1's (0.0024), whose standstill with 0.05 A of current noise peaks at
    1.7 % of ``x0_hat``.  ``f_n``, ``zeta``: the PI's (default ``cc.speed``'s).
    """
    f_n = cc.speed.f_n if f_n is None else f_n
    zeta = cc.speed.zeta if zeta is None else zeta
    return _pi_noise(pars, cc, f_n, zeta) / _table1_pi_noise()


def derive_speed_pi(pars: DrivePars, cc: ControllerConfig, config: TuningConfig | None = None):
    """Rule 4 of the module docstring: ``(f_n, zeta, decay_rate, required_rate, refusal,
    encoder_level)``.

    For each ``f_n`` the damping is the one of :attr:`TuningConfig.zetas` with the most slack
    (``zeta`` first among equals).  ``f_n`` is scanned down from ``f_n_ratio f_c`` by factors
    of 0.8 to the first that meets the margin, then bisected (30 steps) between it and the
    last that did not: the largest ``f_n`` of the scan's bracket that meets it.  Where the
    encoder's predicted cycle (:func:`encoder_cycle_level`) exceeds
    :attr:`TuningConfig.encoder_cycle_max` there, the scan goes on down by 0.8 to the first
    ``f_n`` that meets both, then bisects (5 steps) between it and the last that did not.
    ``encoder_level`` is that level at the returned ``f_n`` (``nan`` with a refusal).
    """
    tc = config or TuningConfig()
    cascade = speed_cascade_jacobian(pars, cc)
    f_c = pars.abstract.f_c
    f_min = tc.f_n_min_ratio * f_c
    zetas = (tc.zeta,) + tuple(z for z in tc.zetas if z != tc.zeta)

    def slack(f):
        best = None
        for z in zetas:
            rate = decay_rate(cascade, *_pi_gains(pars, cc, f, z))
            s = rate - tc.decay_fraction * 2 * math.pi * f
            if best is None or s > best[0]:
                best = (s, z, rate)
        return best

    levels = {}

    def encoder(f, z):
        if (f, z) not in levels:
            levels[f, z] = encoder_cycle_level(pars, dataclasses.replace(cc, speed=dataclasses.replace(cc.speed, f_n=f,
                                                                                                         zeta=z)))
        return levels[f, z]

    f_hi = tc.f_n_ratio * f_c
    s, z, rate = slack(f_hi)
    f_ok = f_hi
    if s < 0:
        f_bad, f = f_hi, f_hi
        while True:
            f *= 0.8
            if f < f_min:
                return math.nan, math.nan, rate, math.nan, (
                    f"speed mode: no speed-PI f_n between {f_min:.3g} and {f_hi:.3g} Hz (damping "
                    f"{min(zetas):g}-{max(zetas):g}) makes every mode of the linearised speed cascade decay at "
                    f"{tc.decay_fraction:g} omega_n (at {f / 0.8:.3g} Hz: {rate:.3g} 1/s)"), math.nan
            s, z, rate = slack(f)
            if s >= 0:
                break
            f_bad = f
        f_ok = f
        for _ in range(30):
            mid = math.sqrt(f_ok * f_bad)
            if slack(mid)[0] >= 0:
                f_ok = mid
            else:
                f_bad = mid
        _, z, rate = slack(f_ok)

    # rule 10: the PI's response to the filter's speed noise, proportional to zeta f_n (K_p)
    share_unit = pi_noise_share(pars, cc, 1.0, 1.0)

    def quiet(f, z):
        return share_unit * z * f <= tc.pi_noise_max

    level = encoder(f_ok, z)
    if level > tc.encoder_cycle_max or not quiet(f_ok, z):
        f_bad, f = f_ok, f_ok
        while True:
            f *= 0.8
            if f < f_min:
                if level <= tc.encoder_cycle_max:  # only the noise share: below f_min too
                    return math.nan, math.nan, rate, math.nan, (
                        f"speed mode: the speed PI turns the filter's load-speed noise into {share_unit * z * f / 0.8:.3g} "
                        f"times Table 1's share of the torque limit (at most {tc.pi_noise_max:g}) at every f_n between "
                        f"{f_min:.3g} and {f_hi:.3g} Hz that meets the decay margin"), math.nan
                lines = cc.kalman.encoder_lines
                need = math.ceil(lines * math.sqrt(level / tc.encoder_cycle_max))  # the level scales with q^2
                return math.nan, math.nan, rate, math.nan, (
                    f"{ENCODER_REFUSAL} sustains a limit cycle at rest that fills {level:.3g} "
                    f"(at most {tc.encoder_cycle_max:g}) of the LQR's hand-back level at every speed-PI f_n between "
                    f"{f_min:.3g} and {f_hi:.3g} Hz (at {f / 0.8:.3g} Hz); it scales about with the count squared: an "
                    f"encoder of about {need} lines or more (KalmanConfig.encoder_lines, now {lines})"), math.nan
            s, z, rate = slack(f)
            if s >= 0 and quiet(f, z):
                level = encoder(f, z)
                if level <= tc.encoder_cycle_max:
                    break
            f_bad = f
        f_ok = f
        for _ in range(5):  # to 0.7 % of f_n
            mid = math.sqrt(f_ok * f_bad)
            s, zm, _ = slack(mid)
            if s >= 0 and quiet(mid, zm) and encoder(mid, zm) <= tc.encoder_cycle_max:
                f_ok = mid
            else:
                f_bad = mid
        _, z, rate = slack(f_ok)
        level = encoder(f_ok, z)
    return f_ok, z, rate, tc.decay_fraction * 2 * math.pi * f_ok, None, level


def _certified(pars: DrivePars, cc: ControllerConfig) -> bool:
    """Whether the controller runs ``cc``'s settle-aware capture (rule 6 of the module docstring)."""
    return cc.sqtoc.settle_share == 0 or deployed_sqtoc_config(pars, cc).settle_share > 0


@lru_cache(maxsize=64)
def _derive_torque(pars: DrivePars, noise: float, base: ControllerConfig, tc: TuningConfig,
                   rest_rule: bool = True) -> tuple:
    """Rules 1-3, 5 and 6 of the module docstring (what torque mode runs with): ``(config,
    notes, sigma_Te, sigma_Tl_rate, sigma_Tl_rate_scaled, leave_fraction, noise_level)``; the
    config's speed PI is ``base``'s.  Rule 7 (:func:`slew_planning_margin`) first: the rules
    after it see the slew the SQTOC plans with, unless the smaller LQR region of that slower
    plan would leave the drive to the noise check's refusal where eq. (7)'s would not (then
    ``base``'s planning voltage is kept, as rule 6 keeps its weights)."""
    check_current_holdable(pars)  # the current limit held at standstill, else refused naming r_s
    margin, note = slew_planning_margin(pars, base)
    if margin is None:
        return _derive_torque_rules(pars, noise, base, tc, rest_rule)
    out = _derive_torque_rules(pars, noise, dataclasses.replace(base, planning_modulation_margin=margin), tc,
                               rest_rule)
    if out[6] > MAX_NOISE_LEVEL:  # 0 without the LQR
        plain = _derive_torque_rules(pars, noise, base, tc, rest_rule)
        if plain[6] <= MAX_NOISE_LEVEL:
            note = (f"planning_modulation_margin kept: rule 7's {margin:.4g} would leave the estimation noise "
                    f"{out[6]:.3g} of the smaller LQR region's hand-back level (at most {MAX_NOISE_LEVEL:g}), "
                    f"eq. (7)'s slew {plain[6]:.3g}")
            return (plain[0], (note,) + tuple(plain[1])) + tuple(plain[2:])
    return (out[0], (note,) + tuple(out[1])) + tuple(out[2:])


def slew_planning_margin(pars: DrivePars, base: ControllerConfig) -> tuple:
    """Rule 7: ``(planning_modulation_margin or None, note)``.

    The SQTOC plans the torque slew of eq. (7), ``u_hat/tau0``; the PTC slews along MTPA,
    :func:`tscontrol.params.mtpa_slew_factor` ``f`` times as fast at the least (over the
    planned current range ``(0, current_margin I_max]``).  Where ``f < 1`` the planning
    voltage becomes ``f`` times the drive's, ``planning_modulation_margin = f
    modulation_margin``, so that every plan's slew is one the inner loop makes.  ``None``
    where ``f >= 1``, where ``base`` sets the margin itself, or where the PTC is torque-first
    (:func:`tscontrol.control.ptc.torque_first_on`: then it slews at eq. (7)'s rate).
    """
    if base.planning_modulation_margin is not None or torque_first_on(pars, base.ptc):
        return None, ""
    f = mtpa_slew_factor(pars.replace(I_max=pars.I_max * current_margin(pars, base)))
    if f >= 1.0:
        return None, ""
    margin = f * pars.modulation_margin
    return margin, (f"planning_modulation_margin = {margin:.4g}: the PTC slews the torque along MTPA at least {f:.3g} "
                    f"times the slew of eq. (7) (rule 7)")


def _derive_torque_rules(pars: DrivePars, noise: float, base: ControllerConfig, tc: TuningConfig,
                         rest_rule: bool = True) -> tuple:
    """Rules 1-3, 5, 6, 8 and 9 on ``base`` (:func:`_derive_torque`; ``rest_rule=False``: not 9)."""
    out = _derive_filter(pars, noise, base, tc, rest_rule)
    if tc.uncertified_damping == 0 or not base.sqtoc.use_lqr or _certified(pars, out[0]):
        return out
    lqr0 = base.sqtoc.lqr
    pp = planning_pars(pars, out[0])
    lqr = damped_lqr_config(pp, lqr0, tc.uncertified_damping)
    if lqr == lqr0:
        return out
    damped = _derive_filter(pars, noise, dataclasses.replace(base, sqtoc=dataclasses.replace(base.sqtoc, lqr=lqr)), tc,
                            rest_rule)
    if _certified(pars, damped[0]):  # the damped LQR's filter fits the capture after all: keep the weights
        return out
    if damped[6] > MAX_NOISE_LEVEL >= out[6]:  # the damped LQR's smaller region would refuse the drive
        return out
    z0, z = shaft_damping(lqr_design(pp, lqr0), pars.h), shaft_damping(lqr_design(pp, lqr), pars.h)
    note = (f"LQR q_scale[2] = {lqr.q_scale[2]:.4g} (from {lqr0.q_scale[2]:g}): the filter's margin leaves the "
            f"capture less than 5 % of the band, so the paper's Gamma runs with the LQR, whose shaft damping is raised "
            f"from {z0:.3g} to {z:.3g} (rule 6)")
    return (damped[0], damped[1] + (note,)) + tuple(damped[2:])


def _largest_rate(lo: float, hi: float, ok) -> float:
    """The largest load random walk in ``[lo, hi]`` with ``ok(rate)`` (``ok(hi)`` false), by 40 steps
    of geometric bisection (``ok`` is monotone: a slower load estimate is less noisy); ``lo`` if
    even ``ok(lo)`` is false."""
    if not ok(lo):
        return lo
    for _ in range(40):
        mid = math.sqrt(lo * hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


def _derive_filter(pars: DrivePars, noise: float, base: ControllerConfig, tc: TuningConfig,
                   rest_rule: bool = True) -> tuple:
    """Rules 1-3, 5, 8 and (``rest_rule``) 9 of the module docstring on ``base``'s LQR weights (as
    :func:`_derive_torque`)."""
    notes = []
    s_te = sigma_Te_rule(pars, noise)
    notes.append(f"sigma_Te = {s_te:.4g} Nm: {noise:g} A current noise through k_t = {torque_constant(pars):.4g} Nm/A, "
                 f"scaled as Table 1's 0.03 Nm for 0.05 A (floor {SIGMA_TE_FLOOR:g} x0_hat)")
    s_tl0 = sigma_Tl_rate_rule(pars)
    target = tc.noise_level_target * MAX_NOISE_LEVEL
    leave0 = base.sqtoc.lqr.leave_fraction

    def with_(rate, leave):
        kal = dataclasses.replace(base.kalman, sigma_Te=s_te, sigma_Tl_rate=rate)
        if leave == leave0:
            return dataclasses.replace(base, kalman=kal)
        sq = dataclasses.replace(base.sqtoc, lqr=dataclasses.replace(base.sqtoc.lqr, leave_fraction=leave))
        return dataclasses.replace(base, kalman=kal, sqtoc=sq)

    s_tl, leave = s_tl0, leave0
    use_lqr = base.sqtoc.use_lqr
    level = noise_level(pars, with_(s_tl, leave)) if use_lqr else 0.0
    notes.append(f"sigma_Tl_rate = {s_tl0:.4g} Nm/s/sqrt(Hz) by the scaling rule (Table 1's 0.5 in this drive's "
                 f"torque and time scale); estimation noise {level:.3g} of the hand-back level")
    if level > target and leave0 < tc.max_leave_fraction:
        # the mean level E[V]/c the estimation noise produces, against the hand-back level
        leave = min(max(leave0, level * leave0 / target), tc.max_leave_fraction)
        level = noise_level(pars, with_(s_tl, leave))
        notes.append(f"LQR leave_fraction = {leave:.4g}: raised from {leave0:g} so that the estimation noise fills "
                     f"{level:.3g} (target {target:.3g}) of the hand-back level (at most {tc.max_leave_fraction:g}: "
                     f"the noise's mean level within the proven region c)")
    if level > target:
        s_tl = _largest_rate(tc.min_load_rate_fraction * s_tl0, s_tl0,
                             lambda rate: noise_level(pars, with_(rate, leave)) <= target)
        level = noise_level(pars, with_(s_tl, leave))
        notes.append(f"sigma_Tl_rate = {s_tl:.4g} Nm/s/sqrt(Hz): lowered from {s_tl0:.4g} (a slower load estimate) so "
                     f"that the estimation noise fills {level:.3g} (target {target:.3g}) of the hand-back level")
    if rest_rule and load_torque_noise(pars, with_(s_tl, leave)) > tc.rest_load_torque:
        # rule 9: the load estimate's noise in the torque held at rest
        s_hi = s_tl
        s_tl = _largest_rate(tc.min_load_rate_fraction * s_tl0, s_tl,
                             lambda rate: load_torque_noise(pars, with_(rate, leave)) <= tc.rest_load_torque)
        rest = load_torque_noise(pars, with_(s_tl, leave))
        level = noise_level(pars, with_(s_tl, leave)) if use_lqr else 0.0
        notes.append(f"sigma_Tl_rate = {s_tl:.4g} Nm/s/sqrt(Hz): lowered from {s_hi:.4g} (a slower load estimate) so "
                     f"that the load estimate's noise in the torque held at rest is {100 * rest:.3g} % of x0_hat "
                     f"(at most {100 * tc.rest_load_torque:.3g} %, rule 9)")
    cc = dataclasses.replace(with_(s_tl, leave), current_noise=noise)
    nominal = nominal_current_noise(pars)
    gain = min(base.current_filter_gain, current_gain_for_noise(noise, nominal))
    if gain != base.current_filter_gain:
        cc = dataclasses.replace(cc, current_filter_gain=gain)
        s_x0, s_x1 = torque_noise_shares(pars)
        band = "speed band x1" if s_x1 > s_x0 else "torque band"
        notes.append(f"current_filter_gain = {gain:.4g}: the {noise:g} A current noise fills {noise / nominal:.3g}x "
                     f"Table 1's share of the band through the torque (its {nominal:.4g} A; here the {band} binds); "
                     f"the observer brings it back")
    sum_tol = tc.fault_sigmas * math.sqrt(3.0) * noise / pars.I_max
    if sum_tol > cc.safety.current_sum_tolerance:
        cc = dataclasses.replace(cc, safety=dataclasses.replace(cc.safety, current_sum_tolerance=sum_tol))
        notes.append(f"current_sum_tolerance = {sum_tol:.4g} I_max: {tc.fault_sigmas:g} standard deviations of the "
                     f"three phases' summed {noise:g} A noise (rule 8)")
    return cc, tuple(notes), s_te, s_tl, s_tl0, leave, level


def _derive(pars: DrivePars, noise: float, base: ControllerConfig, tc: TuningConfig) -> DerivedTuning:
    cc, notes, s_te, s_tl, s_tl0, leave, level = _derive_torque(pars, noise, base, tc)
    notes = list(notes)
    f_n, zeta, rate, req, refusal, enc = derive_speed_pi(pars, cc, tc)
    if refusal is not None:
        # rule 9's slower load estimate must not cost the drive its speed mode: without it, if that derives a PI
        # (the same configuration where rule 9 did not apply: nothing to try)
        plain = _derive_torque(pars, noise, base, tc, rest_rule=False)
        pi = derive_speed_pi(pars, plain[0], tc) if plain[0] != cc else (None,) * 6
        if plain[0] != cc and pi[4] is None:
            cc, notes, s_te, s_tl, s_tl0, leave, level = plain
            notes = list(notes) + [f"rule 9 not applied: its slower load estimate leaves speed mode no PI ({refusal})"]
            f_n, zeta, rate, req, refusal, enc = pi
    f_max = tc.f_n_ratio * pars.abstract.f_c
    if refusal is None:
        cc = dataclasses.replace(cc, speed=dataclasses.replace(cc.speed, f_n=f_n, zeta=zeta))
        notes.append(f"speed PI f_n = {f_n:.4g} Hz, zeta {zeta:.3g}: the largest <= {f_max:.4g} Hz (f_c/"
                     f"{1 / tc.f_n_ratio:.3g}) whose linearised speed cascade decays at >= {tc.decay_fraction:g} "
                     f"omega_n = {req:.4g} 1/s (slowest mode {rate:.4g} 1/s) and whose encoder count edge's "
                     f"predicted limit cycle fills {enc:.3g} (at most {tc.encoder_cycle_max:g}) of the LQR's "
                     f"hand-back level, and whose response to the filter's speed noise is "
                     f"{pi_noise_share(pars, cc):.3g} times Table 1's (at most {tc.pi_noise_max:g}, rule 10)")
        rho = math.exp(-rate * pars.h)
        margin = 1.0 - math.exp(-req * pars.h)
    else:
        notes.append(refusal)
        rho, margin = math.exp(-rate * pars.h), math.nan
    return DerivedTuning(config=cc, noise=noise, sigma_Te=s_te, sigma_Tl_rate=s_tl, sigma_Tl_rate_scaled=s_tl0,
                         leave_fraction=leave, current_filter_gain=cc.current_filter_gain, noise_level=level, f_n=f_n, zeta=zeta, f_n_max=f_max, decay_rate=rate, required_rate=req,
                         spectral_radius=rho, margin=margin, speed_refusal=refusal,
                         capture_certified=_certified(pars, cc),
                         lqr_damping=shaft_damping(lqr_design(planning_pars(pars, cc), cc.sqtoc.lqr), pars.h),
                         encoder_cycle_level=enc, notes=tuple(notes))


@lru_cache(maxsize=64)
def _derive_cached(pars: DrivePars, noise: float, base: ControllerConfig, tc: TuningConfig) -> DerivedTuning:
    return _derive(pars, noise, base, tc)


def _checked(noise, base: ControllerConfig | None) -> tuple:
    """``(noise, base)`` of a derivation, checked (:func:`derive_tuning`'s ``Raises``)."""
    if not (isinstance(noise, (int, float)) and math.isfinite(noise) and noise >= 0):
        raise InputError(f"noise must be a finite current [A] >= 0, got {noise!r}")
    base = base or ControllerConfig()
    if base.kalman.adapt:
        raise InputError("derived tuning is for the linear Kalman filter (KalmanConfig(adapt=False))")
    return float(noise), base


def derive_tuning(pars: DrivePars, noise: float = TABLE1_NOISE, base: ControllerConfig | None = None,
                  config: TuningConfig | None = None) -> DerivedTuning:
    """The Kalman noise model and the speed PI of ``pars`` (the module docstring), on top of
    ``base`` (default :class:`~tscontrol.control.controller.ControllerConfig`).

    Parameters
    ----------
    pars : DrivePars
        The controller's parameters.
    noise : float
        Standard deviation of the phase-current measurement noise the filter is designed
        for [A rms per phase] (the sensor's specification; the scenarios' 0.05 A).
    base : ControllerConfig or None
        Everything not derived comes from it (its linear filter: ``adapt=False``).
    config : TuningConfig or None
        The choices that are not derived.

    Raises
    ------
    InputError
        ``noise`` not finite and ``>= 0``, or an adaptive filter in ``base``.
    ParameterError
        The parameters the cascade plans with (``current_margin I_max``,
        :func:`~tscontrol.control.controller.planning_pars`) are refused, naming the parameter
        (a drive just above the negligible-torque bound at ``I_max``): the deployed-loop check
        :func:`~tscontrol.sim.scenarios.check_deployable` refuses it for the same reason.
    """
    noise, base = _checked(noise, base)
    return _derive_cached(pars, noise, base, config or TuningConfig())


def derived_controller_config(pars: DrivePars, noise: float = TABLE1_NOISE, base: ControllerConfig | None = None,
                              config: TuningConfig | None = None) -> ControllerConfig:
    """The :class:`~tscontrol.control.controller.ControllerConfig` of :func:`derive_tuning`
    (the record of what was derived: ``derive_tuning(...).notes``)."""
    return derive_tuning(pars, noise, base, config).config


def default_controller_config(pars: DrivePars, base: ControllerConfig | None = None,
                              noise: float = TABLE1_NOISE) -> ControllerConfig:
    """The configuration the scenarios and the CLI use when none is given: Table 1 keeps
    ``base`` (default :class:`~tscontrol.control.controller.ControllerConfig`, its tuned
    figures); any other drive gets :func:`derived_controller_config` on ``base``."""
    base = base or ControllerConfig()
    if pars == TABLE1:
        return base
    return derived_controller_config(pars, noise, base)


def torque_mode_config(pars: DrivePars, base: ControllerConfig | None = None,
                       noise: float = TABLE1_NOISE) -> ControllerConfig:
    """:func:`default_controller_config` without the speed PI's derivation (rule 4): the
    derived filter noise model and LQR hand-back level, ``base``'s speed PI.  Every field a
    torque-mode check reads (Kalman, LQR, margins, safety) is the default configuration's,
    except on a drive where rule 9's slower load estimate would leave speed mode no PI: the
    default configuration (which the scenarios run in either mode) then drops rule 9 (its note
    says so), this one keeps it.  Rule 4
    is most of a derivation's cost (:func:`speed_cascade_jacobian` builds the whole controller
    step).

    Raises
    ------
    InputError
        ``noise`` not finite and ``>= 0``, or an adaptive filter in ``base``.
    """
    if pars == TABLE1:
        return base or ControllerConfig()
    noise, base = _checked(noise, base)
    return _derive_torque(pars, noise, base, TuningConfig())[0]


def speed_mode_refusal(pars: DrivePars, base: ControllerConfig | None = None,
                       noise: float = TABLE1_NOISE) -> str | None:
    """Why speed mode cannot be tuned for ``pars`` with :func:`default_controller_config`
    (``None``: it can; always ``None`` for Table 1)."""
    if pars == TABLE1:
        return None
    return derive_tuning(pars, noise, base).speed_refusal


def check_speed_mode(pars: DrivePars, base: ControllerConfig | None = None, noise: float = TABLE1_NOISE) -> None:
    """Raise :class:`~tscontrol.errors.ParameterError` with :func:`speed_mode_refusal`'s reason,
    keyed by its cause: ``encoder_lines`` (``base``'s filter, ``KalmanConfig``) where the encoder's
    count edge is why (rule 4), else ``c`` (no speed PI meets the decay margin)."""
    refusal = speed_mode_refusal(pars, base, noise)
    if refusal is None:
        return
    if refusal.startswith(ENCODER_REFUSAL):
        raise ParameterError(refusal, "encoder_lines", (base or ControllerConfig()).kalman.encoder_lines)
    raise ParameterError(refusal, "c", pars.c)
