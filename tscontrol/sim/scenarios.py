"""Scenarios on the full drive: the torsional-torque step (Fig. 4) and the speed test (Fig. 5).

* :func:`run_drive_step`: a T_s reference step on ``drive-avg`` or ``drive-pwm``, from a
  steady state (or any abstract state) at any load and speed; the harness calls it per case.
* :func:`run_speed_scenario`: start-up 0 -> 2 pi 50 rad/s (el.), speed reversal and a
  load-torque impact, with the speed PI as the outer loop (Fig. 5).

Both return a :class:`DriveRun` (arrays plus :meth:`DriveRun.metrics`).  The compiled
closed loops are built once per (controller parameters, configs, plant model) and cached;
the plant's parameters (``plant_pars``, for model-mismatch studies) are an input of the
compiled loop and cost nothing to change.

Assumptions a rig engineer should know (documented in ``docs/deployment.md``): the filter
starts at the true mechanical state and load (a drive that has been running), the duty
cycles loaded for the first period hold the initial currents, the encoder's zero is aligned
with the d axis, measurement noise is white Gaussian on each phase current.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from tscontrol.control.controller import ControllerConfig, MODE_SPEED, MODE_TORQUE, deployed_ptc_config, planning_pars
from tscontrol.control.kalman import kalman_design
from tscontrol.control.lqr import check_takeover_region, lqr_design
from tscontrol.control.ptc import current_reach, torque_step_error
from tscontrol.control.tuning import check_speed_mode, default_controller_config, torque_mode_config
from tscontrol.errors import InputError, ParameterError, UnreachableReferenceError
from tscontrol.models.abstract import abstract_state, reachable_limits, x_ss
from tscontrol.models.drive import inverse_park
from tscontrol.models.inverter import inverter_model
from tscontrol.params import DrivePars, check_current_holdable, electromagnetic_torque, mtpa_currents_for_torque
from tscontrol.sim.drive_loop import DriveLoop, U_LABELS, U_LAYOUT, Y_LABELS
from tscontrol.sim.plants import PlantConfig
from tscontrol.targets import band_halfwidth, time_to_band

PLANTS = ("drive-avg", "drive-pwm")
FAULT_KINDS = ("current", "angle", "v_dc", "stale", "skip")


@dataclass(frozen=True)
class Fault:
    """A fault injected into a closed-loop run (``docs/safety.md``).

    Parameters
    ----------
    kind : {"current", "angle", "v_dc", "stale", "skip"}
        ``"current"``: ``value`` is added to the measured phase-a current (NaN/inf: a
        non-finite sample); ``"angle"``: added to the encoder angle; ``"v_dc"``: added to
        the *measured* dc link (the plant's stays); ``"stale"``: the sample number does not
        advance (a frozen ADC / encoder sample; the simulated values are the current ones,
        which the controller discards with the stale sample, only the trip checks and the
        diagnostics see them); ``"skip"``: the controller does not run in
        that period (an overrun; the PWM repeats the loaded duty cycles).
    t : float
        Time of the first faulty period [s] (the run's time axis: 0 is the step).
    periods : int
        Length of the window [periods].
    value : float
        The error added (``"current"``, ``"angle"``, ``"v_dc"``).
    every : int
        Only every ``every``-th period of the window is faulty (``"skip"`` with ``every=2``:
        a burst of overruns, the controller runs every other period).
    """

    kind: str
    t: float
    periods: int = 1
    value: float = float("nan")
    every: int = 1

    def __post_init__(self):
        if self.kind not in FAULT_KINDS:
            raise InputError(f"fault kind must be one of {FAULT_KINDS}, got {self.kind!r}")
        if int(self.periods) < 1 or int(self.every) < 1:
            raise InputError("fault periods and every must be >= 1")

    def indices(self, t: np.ndarray, h: float) -> np.ndarray:
        """The periods (indices into ``t``) the fault hits."""
        k0 = int(np.searchsorted(t, self.t - 0.5 * h))
        return np.arange(k0, min(len(t), k0 + int(self.periods)), int(self.every))


def apply_faults(U: np.ndarray, t: np.ndarray, h: float, faults=(), counter_start: int = 0) -> np.ndarray:
    """Fill the counter columns (``tick = sample_seq = counter_start + k`` modulo 2^16) and
    write the ``faults`` into ``U`` (in place; also returned)."""
    from tscontrol.control.safety import COUNTER_MODULUS

    iU = {name: U_LABELS.index(name) for name in U_LABELS}
    n = np.arange(U.shape[0])
    U[:, iU["tick"]] = (int(counter_start) + n) % COUNTER_MODULUS
    U[:, iU["sample_seq"]] = (int(counter_start) + n) % COUNTER_MODULUS
    col = {"current": iU["noise_a"], "angle": iU["theta_error"], "v_dc": iU["v_dc_error"]}
    for f in faults or ():
        idx = f.indices(t, h)
        if idx.size == 0:
            continue
        if f.kind in col:
            U[idx, col[f.kind]] += f.value
        elif f.kind == "stale":
            U[idx, iU["sample_seq"]] = U[max(idx[0] - 1, 0), iU["sample_seq"]]  # the last fresh one
        else:
            U[idx, iU["skip"]] = 1.0
    return U


def get_loop(pars: DrivePars, plant: str, controller_config: ControllerConfig | None = None,
             plant_config: PlantConfig | None = None, jit: bool = True) -> DriveLoop:
    """The cached compiled loop for this controller and plant model (``controller_config``
    ``None``: :func:`~tscontrol.control.tuning.default_controller_config` of ``pars``)."""
    if plant not in PLANTS:
        raise InputError(f"plant must be one of {PLANTS}, got {plant!r}")
    cc = controller_config or default_controller_config(pars)
    check_deployable(pars, cc)
    return _get_loop(pars, plant, cc, plant_config or PlantConfig(), bool(jit))


#: The speed PI's ``f_n`` may be at most this fraction of the shaft resonance ``f_c``.
MAX_SPEED_BANDWIDTH = 0.5
#: The encoder-glitch threshold must span at least this many encoder steps (electrical).
MIN_INNOVATION_STEPS = 10.0
#: The PTC's one-period torque error from rest (:func:`~tscontrol.control.ptc.torque_step_error`)
#: may be at most this fraction of the torque band's half-width.
MAX_PTC_STEP_ERROR = 0.5


def check_deployable(pars: DrivePars, controller_config: ControllerConfig | None = None,
                     speed_mode: bool = False) -> None:
    """Refuse a drive the deployed cascade cannot hold, naming why; raises
    :class:`~tscontrol.errors.ParameterError`.

    * the resistive drop at the current limit below the voltage
      (:func:`tscontrol.params.check_current_holdable`);
    * the estimation noise against the LQR's region
      (:func:`tscontrol.control.lqr.check_takeover_region`);
    * the PTC's one-period torque error from rest
      (:func:`tscontrol.control.ptc.torque_step_error`) at most :data:`MAX_PTC_STEP_ERROR` of the
      torque band's half-width (:func:`tscontrol.targets.band_halfwidth`): where one period's
      voltage moves the current by much more than its range, the modulation's linear
      interpolation misses its target by more, and the loop cannot place the torque in the band
      (the three drives of the sweep above it never settled; docs/deployment.md);
    * ``SafetyConfig.innovation_max`` at least :data:`MIN_INNOVATION_STEPS` encoder steps
      ``2 pi p/lines`` (else quantisation alone reads as an encoder glitch);
    * with ``speed_mode``: the speed PI's ``f_n`` at most :data:`MAX_SPEED_BANDWIDTH` of the
      shaft resonance (Table 1: 8.67 Hz against 52.6 Hz; the sweep's drives with a resonance
      below 2 ``f_n`` chattered at standstill, 88 % and 3.9 % of ``x0_hat``, and held with
      ``f_n = f_c/6``); without a ``controller_config``, speed mode on a drive other than
      Table 1 is refused when :func:`~tscontrol.control.tuning.derive_tuning` finds no PI
      that makes the linearised speed cascade decay with its margin.

    ``controller_config`` ``None``: :func:`~tscontrol.control.tuning.default_controller_config`
    (Table 1's defaults on Table 1, the derived tuning on any other drive; in torque mode
    :func:`~tscontrol.control.tuning.torque_mode_config`, the same without the speed PI's
    derivation, which no torque-mode check reads).
    """
    check_current_holdable(pars)
    if speed_mode and controller_config is None:
        check_speed_mode(pars)
    # torque mode reads no speed-PI field: the default configuration without rule 4's derivation
    cc = controller_config or (default_controller_config(pars) if speed_mode else torque_mode_config(pars))
    if cc.sqtoc.use_lqr:
        pp = planning_pars(pars, cc)
        check_takeover_region(pp, lqr_design(pp, cc.sqtoc.lqr), kalman_design(pars, cc.kalman).P_ss,
                              cc.sqtoc.lqr.leave_fraction)
    ptc_cfg = deployed_ptc_config(pars, cc)
    err, hw0 = torque_step_error(pars, ptc_cfg), float(band_halfwidth(pars)[0])
    if err > MAX_PTC_STEP_ERROR * hw0:
        reach = current_reach(pars, ptc_cfg)
        raise ParameterError(
            f"the PTC misses a torque step from rest by {err:.3g} Nm in one period, {err / hw0:.2f} of the torque "
            f"band's half-width {hw0:.3g} Nm (at most {MAX_PTC_STEP_ERROR:g}): one period's voltage moves the "
            f"current by up to {reach:.3g} A (I_max = {pars.I_max:g} A), over which the quadratic terms of the torque "
            f"and the MTPA residual are {abs(pars.L_d - pars.L_q) / pars.psi_m * reach:.2f} times their linear ones, "
            "too far for the modulation's linear interpolation (a shorter period h, a larger inductance or a lower "
            "v_dc)", "h", pars.h)
    step = 2 * math.pi * pars.p / cc.kalman.encoder_lines
    if cc.safety.enabled and cc.safety.innovation_max is not None and cc.safety.innovation_max < MIN_INNOVATION_STEPS * step:
        raise ParameterError(
            f"SafetyConfig.innovation_max = {cc.safety.innovation_max:g} rad is less than "
            f"{MIN_INNOVATION_STEPS:g} encoder steps ({step:.3g} rad el. each with p = {pars.p}): "
            "quantisation would read as encoder glitches", "p", pars.p)
    f_c = pars.abstract.f_c
    if speed_mode and cc.speed.f_n > MAX_SPEED_BANDWIDTH * f_c:
        raise ParameterError(
            f"the speed PI's f_n = {cc.speed.f_n:g} Hz is above {MAX_SPEED_BANDWIDTH:g} of the shaft resonance "
            f"{f_c:.4g} Hz: the speed loop would excite the shaft; set SpeedPIConfig(f_n=...) to about "
            f"{f_c / 6:.3g} Hz (section 5: 6 times below the resonance)", "c", pars.c)


@lru_cache(maxsize=None)
def _get_loop(pars: DrivePars, plant: str, cc: ControllerConfig, pc: PlantConfig, jit: bool) -> DriveLoop:
    return DriveLoop(pars, plant, cc, pc, jit=jit)


@dataclass
class DriveRun:
    """Result of a drive scenario.

    Attributes
    ----------
    kind : "step" or "speed"
    plant : "drive-avg" or "drive-pwm"
    pars, plant_pars : DrivePars
        Controller's and plant's parameters.
    t : (N,) sampling instants [s]
    Y : (N, ny) per-period log, columns :data:`~tscontrol.sim.drive_loop.Y_LABELS`
        (plant state at ``t_k``, duty applied in ``[t_k, t_k+1]``, measurements,
        controller diagnostics)
    U : (N, 12) per-period inputs, columns :data:`~tscontrol.sim.drive_loop.U_LABELS`
    x3_ref, d : float
        Final T_s reference and load of a step (``kind="step"``).
    t_step : float
        Time of the reference step [s].
    X0 : (N_X,) or None
        The loop state at ``t[0]`` the run started from
        (:data:`~tscontrol.sim.drive_loop.LOOP_LAYOUT`): a period-by-period re-run of
        ``U`` from it reproduces ``Y``.
    """

    kind: str
    plant: str
    pars: DrivePars
    plant_pars: DrivePars
    t: np.ndarray
    Y: np.ndarray
    U: np.ndarray
    x3_ref: float = float("nan")
    x3_from: float = float("nan")
    d: float = 0.0
    t_step: float = 0.0
    info: dict = field(default_factory=dict)
    X0: np.ndarray | None = None

    def __getitem__(self, label: str) -> np.ndarray:
        if label in Y_LABELS:
            return self.Y[:, Y_LABELS.index(label)]
        if label in U_LABELS:
            return self.U[:, U_LABELS.index(label)]
        raise KeyError(label)

    @property
    def T_e(self) -> np.ndarray:
        """True electromagnetic torque of the plant at ``t_k`` (eq. (2), plant parameters)."""
        P = self.plant_pars
        i_d, i_q = self["i_d"], self["i_q"]
        return electromagnetic_torque(P, i_d, i_q)

    @property
    def i_s(self) -> np.ndarray:
        return np.hypot(self["i_d"], self["i_q"])

    def abstract_state(self) -> np.ndarray:
        """True abstract state (N, 4) of eq. (9) of the plant (its own ``k1, sigma``)."""
        a = self.plant_pars.abstract
        T_e = self.T_e
        return np.column_stack(abstract_state(a, T_e, self["omega_m"], self["T_s"], self["omega_l"]))

    def final_state(self, tail: float = 0.005) -> np.ndarray:
        """Mean true abstract state (4,) over the last ``tail`` seconds of the run."""
        return self.abstract_state()[-int(tail / self.pars.h):].mean(axis=0)

    def settle_time(self, halfwidth=None, tail: float = 0.005) -> float:
        """Time after which the true abstract state stays within ``halfwidth`` (default: the
        target band's, :func:`tscontrol.targets.band_halfwidth` of the controller's
        parameters) of its own final value (:meth:`final_state`); ``inf`` if it does not.

        With a plant that is not the model, the state may settle off the reference (a biased
        T_s estimate); this is "converges" of the robustness benchmarks, and
        ``metrics()["time_to_band"]`` is "reaches the band around the reference".
        """
        hw = band_halfwidth(self.pars) if halfwidth is None else halfwidth
        return time_to_band(self.t, self.abstract_state(), self.final_state(tail), hw)

    def metrics(self) -> dict:
        """Figures of the run (true plant values unless named *estimation*).

        ``time_to_band`` [s after the step]: the true abstract state enters the target
        band of :mod:`tscontrol.targets` around ``x_ss(x3_ref, d)`` and stays (step runs;
        with model mismatch ``x_ss`` is the plant's own equilibrium that holds ``x3_ref``);
        ``overshoot`` [Nm] of T_s beyond the reference and ``overshoot_fraction`` of the
        step; ``max_i_s_ratio``: max ``|i_s|/I_max`` at the samples; ``max_i_s_peak_ratio``:
        including the PWM ripple at the switching instants; ``max_duty``/``min_duty``;
        ``hexagon_violation`` [V]: how far the commanded voltage lies outside the inverter
        hexagon (0 by construction); ``max_T_s_estimation_error`` [Nm] (after the step).
        """
        P = self.plant_pars
        after = self.t >= self.t_step - 1e-12
        est_err = np.abs(self["T_s_hat"] - self["T_s"])
        m = {
            "plant": self.plant,
            "duration": float(self.t[-1] + self.pars.h - self.t[0]) if len(self.t) else 0.0,
            "max_i_s_ratio": float(self.i_s.max() / P.I_max),
            "max_i_s_peak_ratio": float(self["i_s_peak"].max() / P.I_max),
            "max_duty": float(max(self["duty_a"].max(), self["duty_b"].max(), self["duty_c"].max())),
            "min_duty": float(min(self["duty_a"].min(), self["duty_b"].min(), self["duty_c"].min())),
            "hexagon_violation": float(max(0.0, -self["hexagon_margin"].min())),
            "max_T_s_estimation_error": float(est_err[after].max()),
            "rms_T_s_estimation_error": float(np.sqrt(np.mean(est_err[after] ** 2))),
            "max_abs_T_e": float(np.abs(self.T_e).max()),
            "current_limited_periods": int(self["current_limited"].sum()),
        }
        modes = self["sqtoc_mode"][after]
        m["modes"] = {str(int(k)): float(np.sum(modes == k) * self.pars.h) for k in np.unique(modes)}
        m["lqr_time"] = float(np.sum(self["lqr_active"][after] > 0.5) * self.pars.h)
        if self.kind == "step":
            from tscontrol.models import abstract_model

            # the plant's own equilibrium holding x3_ref (eq. (14) with the plant's sigma, k_d);
            # the band's half-widths are the nominal ones of tscontrol.targets
            x_ss = np.asarray(abstract_model(self.plant_pars).steady_state(self.x3_ref, self.d)).ravel()
            hw = band_halfwidth(self.pars)
            t_rel = self.t[after] - self.t_step
            ttb = time_to_band(t_rel, self.abstract_state()[after], x_ss, hw)
            step = self.x3_ref - self.x3_from
            sgn = 1.0 if step >= 0 else -1.0
            over = float(max(0.0, np.max(sgn * (self["T_s"][after] - self.x3_ref))))
            m.update(
                time_to_band=float(ttb),
                x3_ref=self.x3_ref,
                x3_from=self.x3_from,
                d=self.d,
                overshoot=over,
                overshoot_fraction=float(over / abs(step)) if step != 0 else 0.0,
                final_T_s_error=float(np.mean(self["T_s"][-max(1, int(0.002 / self.pars.h)):]) - self.x3_ref),
            )
        else:
            w_ref, w = self["ref"], self["omega_l"]
            tol = 0.02 * abs(self.info.get("omega_ref", 2 * math.pi * 50))
            m["max_abs_T_s"] = float(np.abs(self["T_s"]).max())
            m["speed_band"] = tol
            for name, (t0, t1) in self.info.get("phases", {}).items():
                sel = (self.t >= t0 - 1e-12) & (self.t < t1)
                if np.any(sel):
                    err = np.abs(w[sel] - w_ref[sel][-1])
                    outside = np.flatnonzero(err > tol)
                    ts = self.t[sel]
                    if outside.size == 0:
                        settle = 0.0
                    elif outside[-1] + 1 < ts.size:
                        settle = float(ts[outside[-1] + 1] - t0)
                    else:
                        settle = float("inf")
                    m[f"{name}_settling_time"] = settle  # into +-2 % of the speed reference, staying
                    if name == "load":  # the speed dip the load impact causes
                        m["load_max_speed_deviation"] = float(err.max())
        return m

    def plot(self, path=None):
        """Figure like Fig. 4 (step) or Fig. 5 (speed); written to ``path`` if given."""
        from tscontrol.sim import drive_plots

        fig = drive_plots.plot_step(self) if self.kind == "step" else drive_plots.plot_speed(self)
        if path is not None:
            drive_plots.save(fig, path)
        return fig

    def to_csv(self, path) -> None:
        """Write ``t`` and every logged column."""
        header = ",".join(("t",) + tuple(U_LABELS) + tuple(Y_LABELS))
        np.savetxt(path, np.column_stack([self.t, self.U, self.Y]), delimiter=",", header=header, comments="")


def _initial_duty(plant_pars: DrivePars, x, v_dc):
    """Duty cycles whose mean voltage holds the initial currents over the first period."""
    P = plant_pars
    i_d, i_q, w, th = x[0], x[1], x[2], x[3]
    v_d = P.r_s * i_d - w * P.L_q * i_q
    v_q = P.r_s * i_q + w * (P.L_d * i_d + P.psi_m)
    v_ab = list(inverse_park(v_d, v_q, th + 0.5 * w * P.h))
    return np.asarray(inverter_model().duty(v_ab, v_dc)).ravel()


def _start(loop: DriveLoop, pars, plant_pars, T_e, T_s, omega_m, omega_l, d, v_dc):
    i_d, i_q = mtpa_currents_for_torque(plant_pars, T_e)
    x = np.array([i_d, i_q, omega_m, 0.0, T_s, omega_l])
    return loop.initial_state(x, x_hat=np.array([omega_m, 0.0, T_s, omega_l, d]),
                              duty=_initial_duty(plant_pars, x, v_dc))


#: Significant digits of the deployed reference limits (:func:`deployed_reachable_range`).
LIMIT_DIGITS = 4


def _round_inward(v: float, digits: int) -> float:
    """``v`` rounded towards zero to ``digits`` significant digits (exact in ``%.{digits}g``)."""
    if v == 0.0:
        return 0.0
    e = math.floor(math.log10(abs(v))) - digits + 1
    scale = 10.0 ** (-e)
    r = math.floor(abs(v) * scale) / scale
    r = float(f"{r:.{digits}g}")
    if r > abs(v):  # a binary rounding step up: one unit down
        r = float(f"{(math.floor(abs(v) * scale) - 1) / scale:.{digits}g}")
    return math.copysign(r, v)


def deployed_reachable_range(pars: DrivePars, d: float = 0.0,
                             controller_config: ControllerConfig | None = None) -> tuple[float, float]:
    """The torque-mode references [Nm] the deployed cascade reaches and holds with load ``d``.

    The cascade plans with the torque limit of ``current_margin I_max`` (margin for the inner
    loop's current limit, :func:`~tscontrol.control.controller.planning_pars`) and clips
    torque-mode references to ``ref_margin`` of that range (eq. (14)); a reference beyond
    would be clipped and never reached.  The bounds are rounded towards zero to
    :data:`LIMIT_DIGITS` significant digits, so the printed limit is the one checked.
    """
    cc = controller_config or torque_mode_config(pars)  # the default configuration's margins
    lo, hi = reachable_limits(planning_pars(pars, cc).abstract, float(d), cc.ref_margin)
    return _round_inward(lo, LIMIT_DIGITS), _round_inward(hi, LIMIT_DIGITS)


def check_deployed_reachable(pars: DrivePars, x3_ref: float, d: float = 0.0,
                             controller_config: ControllerConfig | None = None) -> None:
    """Raise :class:`~tscontrol.errors.UnreachableReferenceError` unless ``x3_ref`` is in
    :func:`deployed_reachable_range` (the message prints the limits it checks)."""
    pars.abstract.check_reachable(x3_ref, d)
    lo, hi = deployed_reachable_range(pars, d, controller_config)
    if not lo <= x3_ref <= hi:
        raise UnreachableReferenceError(x3_ref, d, lo, hi)


def run_drive_step(pars: DrivePars, x3_ref: float, x3_from: float = 0.0, d: float = 0.0, omega_l0: float = 0.0,
                   plant: str = "drive-avg", duration: float = 0.03, plant_pars: DrivePars | None = None,
                   x_init=None, t_pre: float = 0.0, noise_std: float = 0.05, seed: int = 0,
                   controller_config: ControllerConfig | None = None, plant_config: PlantConfig | None = None,
                   load_profile=None, v_dc_profile=None, faults=(), counter_start: int = 0,
                   ref_profile=None, jit: bool = True) -> DriveRun:
    """A torsional-torque reference step on the full drive (Fig. 4: ``x3_ref=-7.3``).

    Parameters
    ----------
    pars : DrivePars
        The controller's parameters.
    x3_ref, x3_from : float
        Reference after and before the step [Nm] (``x3_ref`` must be in :func:`deployed_reachable_range` with ``d``).
    d : float
        Load torque [Nm] (constant unless ``load_profile(t)`` is given).
    omega_l0 : float
        Initial load speed [rad/s el.].
    plant : "drive-avg" or "drive-pwm"
    duration : float
        Simulated time after the step [s].
    plant_pars : DrivePars or None
        The plant's parameters (default ``pars``): model mismatch.
    x_init : (4,) or None
        Initial abstract state (eq. (9)) instead of the steady state at ``x3_from``.
    t_pre : float
        Time at the initial state's reference before the step [s] (for plots).
    noise_std : float
        Standard deviation of the white noise on each measured phase current [A].
    seed : int
        Seed of the noise.
    load_profile, v_dc_profile : callable or None
        ``f(t) -> T_l`` [Nm] and ``f(t) -> v_dc`` [V] instead of the constants ``d`` and
        ``plant_pars.v_dc`` (the controller measures the dc link).
    ref_profile : callable or None
        ``f(t) -> T_s*`` [Nm] for ``t >= 0`` instead of the constant ``x3_ref`` (a sequence
        of steps, e.g. a commissioning run; the metrics still refer to ``x3_ref``).
    jit : bool
        Compiled loop (default) or CasADi's virtual machine (:class:`DriveLoop`).
    faults : sequence of :class:`Fault`
        Faults injected into the measurements, the sample numbers or the controller's runs.
    counter_start : int
        First value of the PWM period counter and the sample number (modulo 2^16; a value
        near 65535 makes them wrap around during the run).
    """
    plant_pars = plant_pars or pars
    if plant_pars.h != pars.h:
        raise InputError("the plant must have the controller's sampling period h")
    for name, v in (("x3_ref", x3_ref), ("x3_from", x3_from), ("d", d), ("omega_l0", omega_l0), ("duration", duration)):
        if not math.isfinite(float(v)):
            raise InputError(f"{name} must be finite, got {v!r}")
    if duration <= 0:
        raise InputError(f"duration must be > 0, got {duration!r}")
    a = pars.abstract
    check_deployed_reachable(pars, x3_ref, d, controller_config)
    loop = get_loop(pars, plant, controller_config, plant_config, jit=jit)
    if x_init is None:
        x_init = x_ss(a, x3_from, d)
    x_init = np.asarray(x_init, float)
    x3_from = float(x_init[3])
    v_dc = plant_pars.v_dc
    X0 = _start(loop, pars, plant_pars, x_init[0], x_init[3], omega_l0 + x_init[2], omega_l0, d, v_dc)
    n_pre = int(round(t_pre / pars.h))
    N = n_pre + int(math.ceil(duration / pars.h))
    t = (np.arange(N) - n_pre) * pars.h
    U = np.zeros((N, U_LAYOUT.size))
    U[:, U_LAYOUT.index("T_l")] = d if load_profile is None else [load_profile(tk) for tk in t]
    U[:, U_LAYOUT.index("v_dc")] = v_dc if v_dc_profile is None else [v_dc_profile(tk) for tk in t]
    U[:, U_LAYOUT.slice("noise")] = np.random.default_rng(seed).normal(0.0, noise_std, (N, 3)) if noise_std > 0 else 0.0
    U[:, U_LAYOUT.index("ref")] = np.where(t < 0, x3_from, x3_ref)
    if ref_profile is not None:
        U[:, U_LAYOUT.index("ref")] = [x3_from if tk < 0 else float(ref_profile(tk)) for tk in t]
    U[:, U_LAYOUT.index("mode")] = MODE_TORQUE
    apply_faults(U, t, pars.h, faults, counter_start)
    _, Y = loop.run(X0, U, plant_pars)
    return DriveRun("step", plant, pars, plant_pars, t, Y, U, x3_ref=float(x3_ref), x3_from=x3_from, d=float(d),
                    t_step=0.0, info={"noise_std": noise_std, "seed": seed}, X0=X0)


def run_speed_scenario(pars: DrivePars, plant: str = "drive-avg", duration: float = 1.0,
                       omega_ref: float = 2 * math.pi * 50, t_start: float = 0.05, t_reverse: float = 0.35,
                       t_load: float = 0.7, T_load: float = -4.0, plant_pars: DrivePars | None = None,
                       noise_std: float = 0.05, seed: int = 0, controller_config: ControllerConfig | None = None,
                       plant_config: PlantConfig | None = None, faults=(), counter_start: int = 0) -> DriveRun:
    """Fig. 5: speed start-up 0 -> ``omega_ref`` [rad/s el.] at ``t_start``, reversal to
    ``-omega_ref`` at ``t_reverse``, load-torque impact ``T_load`` [Nm] at ``t_load``, with the
    speed PI (section 5) giving the T_s reference to the SQTOC.  ``faults``, ``counter_start``:
    as in :func:`run_drive_step`."""
    plant_pars = plant_pars or pars
    if plant_pars.h != pars.h:
        raise InputError("the plant must have the controller's sampling period h")
    if duration <= 0:
        raise InputError(f"duration must be > 0, got {duration!r}")
    check_deployable(pars, controller_config, speed_mode=True)
    loop = get_loop(pars, plant, controller_config, plant_config)
    v_dc = plant_pars.v_dc
    X0 = _start(loop, pars, plant_pars, 0.0, 0.0, 0.0, 0.0, 0.0, v_dc)  # the PI integrator starts at 0
    N = int(math.ceil(duration / pars.h))
    t = np.arange(N) * pars.h
    U = np.zeros((N, U_LAYOUT.size))
    U[:, U_LAYOUT.index("T_l")] = np.where(t >= t_load, T_load, 0.0)
    U[:, U_LAYOUT.index("v_dc")] = v_dc
    U[:, U_LAYOUT.slice("noise")] = np.random.default_rng(seed).normal(0.0, noise_std, (N, 3)) if noise_std > 0 else 0.0
    U[:, U_LAYOUT.index("ref")] = np.where(t < t_start, 0.0, np.where(t < t_reverse, omega_ref, -omega_ref))
    U[:, U_LAYOUT.index("mode")] = MODE_SPEED
    apply_faults(U, t, pars.h, faults, counter_start)
    _, Y = loop.run(X0, U, plant_pars)
    phases = {"startup": (t_start, t_reverse), "reversal": (t_reverse, t_load), "load": (t_load, duration)}
    return DriveRun("speed", plant, pars, plant_pars, t, Y, U, t_step=t_start,
                    info={"phases": phases, "omega_ref": omega_ref, "T_load": T_load, "noise_std": noise_std, "seed": seed},
                    X0=X0)
