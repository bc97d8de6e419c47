"""The smoothened quasi-time-optimal controller (SQTOC), section 4.1-4.3 (eqs. (33)-(46)).

One pure CasADi SX function, :func:`sqtoc_function`, maps the abstract state to the
reference ``T_e*`` of the inner torque loop.  It has no internal state except the LQR
hysteresis flag and the capture's, which the caller feeds back (``lqr_prev``, ``capture_prev``).  Every branch is an
``if_else``; this expression graph is simulated (:mod:`tscontrol.sim.abstract_loop`) and
tested.  :func:`sqtoc_lazy_function` is its decision (``T_e_ref, mode, lqr_active``) cut from
the same expressions into stages behind ``casadi.Function.conditional`` cases, evaluated only
as far as the decision needs (bit for bit the same outputs); it is emitted as C and runs in the
controller step.

Algorithm (every choice where the paper is silent or slips is explained in
``docs/sqtoc.md`` and pinned by ``tests/test_sqtoc.py``):

1. **Expansion sign** (eq. (33), sign corrected): ``s = sgn(Gamma_23(x2) - x3)``,
   ``u_e = s u_hat``: below Gamma the shaft needs more kinetic energy (a step up starts
   with ``u = +u_hat``; the printed eq. (33) has the opposite sign).
2. **Expansion predictions** over one period for three actuations
   ``alpha in {u_e, 0, -u_e}``, each cut to the exact value that drives ``x0`` onto
   ``+-x0_hat`` when the full value would violate it (section 4.2).
3. **Rollback** from each ``x_e`` with ``u = -u_e`` (the paper's ``u_r``, eqs. (40)-(42)
   read as "the opposite of the expansion", see the docs), until the first of: landing on
   the final-arc circle of Gamma (eqs. (43)-(45): intersection of the rollback circle
   centred ``(-k_d d/omega_c, -s r)`` with the contraction circle centred
   ``(-k_d d/omega_c, s r)``, on its Gamma half ``s (x1 - x1_ss) <= 0``), or ``x0``
   reaching ``-s x0_hat`` (eq. (46)).
4. **Decision** on the side of Gamma_23 where each ``x_r`` lands, as the signed miss
   ``m = s (x3_r - Gamma_23(x2_r))`` (``m > 0``: crossed, overshoot unavoidable):
   ``m(u_e) <= 0`` -> expansion; otherwise the actuation is the linear combination of
   the two neighbouring predictions that lands exactly on Gamma_23 (blended); when even
   ``-u_e`` crosses -> rollback.
5. **Reversal** (the paper's ``u_e = u_r`` case): when ``x2`` drives ``x3`` away from its
   reference, ``T_e* = sgn(u_e) x0_hat``.
6. **LQR takeover** (section 4.3) on the provably safe invariant ellipsoid of
   :mod:`tscontrol.control.lqr`, with hysteresis.

Beyond the paper, the settle-aware preset :meth:`SQTOCConfig.settle` ends Gamma on an in-band
swing entry and captures the shaft's swing inside the band (the band-corner capture,
:func:`_corner_capture`): it settles where the admissible sampled settle optimum does
(``docs/sqtoc.md``).  For an estimated state, ``SQTOCConfig.with_estimate`` pulls the capture in
from the band edge by the Kalman filter's error (:func:`estimate_std`, :func:`settle_margin`).
This settle-aware SQTOC is the default (:class:`SQTOCConfig`); the paper's law stays available as
:meth:`SQTOCConfig.paper`, and the previous default, which steers to a small ball about ``x_ss``
(``band_aim``), as :meth:`SQTOCConfig.equilibrium`.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
import dataclasses
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from tscontrol.control.kalman import KalmanConfig, kalman_design
from tscontrol.control.lqr import band_keeping_rows, LQRConfig, lqr_design
from tscontrol.errors import InputError, ParameterError, TscontrolError
from tscontrol.models.abstract import closed_form_response, reachable_limits, steady_state
from tscontrol.models.gamma import gamma_branches, gamma_expressions, settle_gamma_expressions
from tscontrol.params import DrivePars, mtpa_currents, mtpa_torque
from tscontrol.targets import band_halfwidth

#: Mode codes of the ``mode`` output.
MODES = {
    "expansion": 0,   # u = u_e (full actuation towards the expansion)
    "saturation": 1,  # expansion cut at the torque limit: T_e* = sgn(u_e) x0_hat (hold)
    "blended": 2,     # linear combination landing exactly on Gamma_23
    "rollback": 3,    # u = -u_e (possibly cut at the torque limit)
    "reversal": 4,    # u_e = u_r case: x2 increases the x3 error, T_e* = sgn(u_e) x0_hat
    "lqr": 5,         # the LQR of section 4.3 is active
    "capture": 6,     # settle-aware: the torque whose free swing peaks at x3_ref (swing capture)
}

#: Names of the outputs after ``T_e_ref, mode, lqr_active``.
PREDICTION_OUTPUTS = (
    "u_e", "alpha", "x_e", "x_r", "x_e0", "x_r0", "x_em", "x_rm", "miss", "gamma_x3", "t_r", "lqr_level",
    "lqr_c_in", "lqr_c_out",
)

_BIG = 1e6
#: The inputs of :func:`sqtoc_function` and :func:`sqtoc_lazy_function`, in order.
SQTOC_INPUTS = ("x", "d", "x3_ref", "lqr_prev", "omega_m", "capture_prev")

#: The band-corner capture hands over to the LQR within this share of the x3 band of ``x_ss``
#: (in ``x3`` and in ``q = x2/(k1 sigma)``): more than the swing moves in one period at its top
#: (``omega_c h`` = 0.015 of its radius), well inside the LQR's region.
TOP_SHARE = 0.02


@dataclass(frozen=True)
class SQTOCConfig:
    """Tuning and choices of the SQTOC (the controller itself has no design parameters).

    The defaults are the settle-aware SQTOC (beyond the paper, ``docs/sqtoc.md``): Gamma ends on
    the in-band swing entry at ``settle_share = 0.95`` of the band, the band-corner capture
    (``corner_capture``, no ramp limit) takes over where the swing that follows a torque ramp
    stays in the band and enters it soonest (``capture_late``), and the LQR may finish inside
    the capture; the rollback's last period is split at its landing on Gamma's final arc, which
    the loop then follows (``final_arc``); the predictions are back-EMF-aware (``back_emf``).
    Measured against the admissible sampled settle optimum and the previous default in
    ``docs/sqtoc.md``.
    :meth:`paper` is section 4 as printed; :meth:`equilibrium` the previous default.

    Parameters
    ----------
    lqr : LQRConfig
        Weights and takeover-region choices of the LQR (section 4.3).
    use_lqr : bool
        LQR takeover near the steady state (default on).
    blending : bool
        Linear combination of the predictions landing on Gamma_23 (section 4.2). Off:
        the plain bang-bang decision (expansion or rollback), for comparison.
    reversal : bool
        The explicit ``u_e = u_r`` rule (``T_e* = sgn(u_e) x0_hat`` while ``x2`` increases
        the ``x3`` error).
    back_emf : bool
        Back-EMF-aware predictions: the actuation available for raising/lowering the
        torque is ``[-u_hat - omega_m psi_m, u_hat - omega_m psi_m]`` (q-axis voltage left
        after the back-EMF at the present speed ``omega_m``).  Used consistently by every
        prediction and by Gamma (its ``x2 >= 0`` branch with ``u_hat - omega_m psi_m``, the
        other with ``u_hat + omega_m psi_m``).  On by default (off in :meth:`paper` and
        :meth:`equilibrium`); where ``omega_m = 0`` (the abstract plant) it changes nothing.
        With the settle capture on ``drive-avg`` (60 cases of ``generate_cases``, against the
        drive's settle optimum): median gap 4.65 % instead of 5.10 %, p95 12.8 % instead of
        16.5 % (``docs/sqtoc.md``); with :meth:`equilibrium`, median -24 % time to band
        (``benchmarks/bench_sqtoc_back_emf.py``).
    band_aim : float
        [Nm] Beyond the paper: the time-optimal part aims at the nearest point of the ball
        ``|x3 - x3_ref| <= band_aim`` instead of ``x3_ref`` itself (Gamma is built for
        ``x3_aim = x3_ref - clip(x3_ref - x3, -band_aim, band_aim)``); the LQR, whose region
        is centred at the true steady state, finishes the last ``band_aim``.  0 (default) is
        the paper's aim; the settle capture needs none.  :meth:`equilibrium`'s 0.05 Nm (a fifth
        of the x3 band) was measured on 60 cases without the capture: median gap to the point
        optimum 0.12 % instead of 0.38 %, worst 1.0 % instead of 2.5 %; 0.1 Nm lets 2 of 60
        cases leave the band again, 0.2 Nm breaks the loop.
    settle_share : float
        Beyond the paper (settle-aware, ``docs/sqtoc.md``), in ``[0, 1)``: Gamma ends on the
        in-band swing entry ``x_T`` with ``x0`` at ``settle_share`` of the ``x0`` band below
        (above) ``x0_ss`` instead of on ``x_ss`` (``models.gamma.settle_gamma_expressions``),
        and the swing capture is on.  0: the paper's Gamma, no capture.  The default 0.95.
    corner_capture : bool
        The band-corner capture (:func:`_corner_capture`, the preset :meth:`settle`): the
        swing may peak beyond ``x3_ref`` (braked at the edge of the ``x0`` band) and is
        predicted from the end of the torque ramp that starts it (default on).  Off: the
        swing that peaks exactly at ``x3_ref`` only (the first settle preset).  Needs
        ``settle_share > 0``.
    capture_share : float
        In ``(0, 1)``: the capture's swings stay within this share of the ``x3`` band, and
        the brake holds ``x0`` at this share of the ``x0`` band.
    capture_periods : float
        The capture applies where its swing is in the ``x3`` band or enters it within this
        many periods.
    capture_slew_periods : float
        ... and where the torque reaches the swing's value within this many periods of full
        slew (``u_hat h/tau0`` a period).  The :meth:`settle` preset's 30 is more than the
        25.2 periods of a ramp across the whole range ``+-x0_hat``: no limit (the default).
    capture_rest : float
        First capture only: ``|x2|`` below this share of the largest in-band swing counts
        as at rest.
    estimate_std : float or None
        [Nm] Settle-aware only: the standard deviation of the state estimate's error in the
        band's ``x3`` units, as the swing's peak sees it (:func:`estimate_std`, from the
        Kalman filter's steady-state covariance).  ``None`` (default): the error of the filter
        that feeds the SQTOC, which the deployed controller fills in
        (:func:`tscontrol.control.controller.deployed_sqtoc_config`, :meth:`with_estimate`);
        where the SQTOC sees the exact state (:func:`sqtoc_function` called on its own, the
        abstract plant) it counts as 0.  The swing entry of Gamma (``settle_share``) and the capture's swings and
        brake (``capture_share``) are pulled in from the band edge by
        ``margin_sigmas * estimate_std`` (:func:`settle_margin`).
    margin_sigmas : float
        ``k``: the margin is this many standard deviations of the estimate's error (and of
        the torque's, ``current_std``).
    current_std : float or None
        [A] Settle-aware only: the standard deviation of the error of the dq currents the PTC
        steers to their reference (the phase-current noise through the current observer,
        :func:`tscontrol.control.controller.current_jitter_std`); through eq. (2) the true torque
        scatters about the commanded one by ``current_std |grad T_e|`` (:func:`torque_jitter`).
        The capture holds the torque ``x0_ss + sigma (x3_c - x3_ref)`` for as long as its swing
        lasts (hundreds of periods on a slow shaft), so its offset from ``x0_ss`` is kept within
        ``capture_share`` of the ``x0`` band less ``margin_sigmas`` times that scatter at the
        torque held (:func:`capture_torque_offset`); the true torque then stays in its band.
        ``None`` (default) counts as 0 (an exact torque: the abstract plant); the deployed
        controller fills it in (:func:`tscontrol.control.controller.deployed_sqtoc_config`).
    lqr_in_capture : bool
        Settle-aware only: the LQR may take over inside its region while the capture applies
        (default on; off: the capture holds its swing until ``TOP_SHARE`` of ``x_ss``).
    lqr_band_entry : bool
        The LQR takes over (from ``lqr_prev = 0``) only where its nominal
        loop keeps the state in the target band for good from the next sample on, i.e.
        inside the band-keeping set of :func:`tscontrol.control.lqr.band_keeping_rows`
        (``max |H e| <= 1``, 12 rows on Table 1), besides ``V <= enter_fraction c``.  The
        region ``V <= c`` is invariant and respects the torque and slew limits but is not
        inside the band: on drives where it reaches far beyond the band the LQR took over
        swings that the capture keeps in the band and let them out again (3-6x the band
        optimum on the abstract plant, ``docs/sqtoc.md``).  Holding (``lqr_prev = 1``) is
        unchanged.  Default on; on Table 1 it changes none of the measured loops.  It applies
        with and without the settle capture: the controller's fallback where the capture is
        not certified (``settle_share = 0``, :func:`tscontrol.control.controller.deployed_sqtoc_config`)
        keeps it; the paper's and the equilibrium presets have it off.
    saturation_aware : bool
        A plan whose rollback runs into the torque limit (eq. (46)) before it lands, at a
        point beyond the tip of Gamma's hold arc (``s x2 > r_b``, where ``Gamma_23`` is only
        extended by its tip value), is judged by the swing the state then holds at the limit
        (``u = 0``, ``x0 = -s x0_hat``): the hold circle about ``(x1_ss, 0)`` through the cut
        point, radius ``rho``, against Gamma's hold arc, radius ``r_b``, ``miss = (rho -
        r_b)/(k1 sigma)`` [Nm], the distance of the two swings' peaks in ``x3`` (positive
        there: the held swing overshoots, so the expansion stops).  Beyond the paper (whose
        miss compares the cut point with the tip value); it matters where ``x0_ss`` lies
        near the limit the rollback runs into and the shaft swings (``docs/sqtoc.md``).
        Default on; off in the ``paper`` and ``equilibrium`` presets.
    capture_speed_band : bool
        The band-corner capture applies only where its swing brings ``x2`` into its band as well
        (``|q| <= capture_share`` of the ``x2`` band in ``q = x2/(k1 sigma)`` units,
        :func:`speed_halfwidth`; always so where the swing's radius ``R`` is at most that) within
        ``capture_periods`` plus the torque ramp's own time ``t_ramp`` after the ramp: no input
        brings ``x0`` to the swing's torque sooner than the ramp (full slew), so the capture then
        takes at most about twice that least time.  The brake swings (centre at the ``x0`` band
        edge, peak beyond ``x3_ref``) have radii beyond their peak's distance; where the ``x2``
        band is about as narrow as the ``x3`` band (``k1 sigma w3 ~ w2``, slow or soft shafts)
        such a swing could spend a quarter turn with ``x3`` in its band and ``x2`` outside (up to
        2x the settle optimum on the abstract plant, ``docs/sqtoc.md``).  On Table 1 the ``x2``
        band is 5.2 ``x3`` bands wide and this changes none of the measured loops.  Default on.
    capture_holds_top : bool
        With ``lqr_in_capture``: the capture also applies at the top of its last swing (within
        ``TOP_SHARE`` of ``x_ss`` in ``x3`` and ``q``), where it ramps ``x0`` to ``x0_ss`` until the
        LQR takes over (the LQR has priority wherever it may take over).  Off: that top is left to
        the time-optimal law, which may fire one period of reversal there (seen on drives whose
        LQR cannot take the held ``x0`` offset at once).  Default on; without
        ``lqr_in_capture`` the top stays the LQR's (it may only enter outside the capture).
    capture_late : bool
        The band-corner capture waits for its soonest band entry (:func:`_late_capture`): where
        it applies, and one more period of full actuation away from its swing's torque leaves a
        capture that still applies and whose swing enters the ``x3`` band sooner (counted from
        now), that period of actuation comes first.  The capture then takes over at the band
        corner, as the sampled settle optimum does, not at the first period from which its swing
        fits.  Default on (the abstract plant's worst case against the admissible settle optimum
        9.09 -> 6.25 %, no case later; as deployed the same loops, ``docs/sqtoc.md``).  Only
        with ``corner_capture``.
    final_arc : float
        The end of the rollback (settle-aware only; 0 switches it off).  Where the rollback
        from the state itself lands on Gamma's final-arc circle within this period
        (:meth:`_Geometry.landing`, ``t < h``), the period's actuation is split: the rollback's
        until the landing, the final arc's (``u_e``) for the rest, as their average (the
        zero-order hold's; the blend's actuation interpolates misses that may be of landings a
        turn apart).  And on Gamma's final arc (the Gamma point of ``x2`` off the torque limit,
        the state within ``final_arc`` times the settle half-width :func:`settle_halfwidth` of
        it in ``x3``, and ``sigma`` times that in ``x0``) the expansion's side is the final
        arc's, ``sgn(x2)`` (Gamma's ``x2 >= 0`` branch ends with ``u = +u_hat``), not the sign
        of the small ``Gamma_23(x2) - x3`` a sampled landing leaves.  Without them the sampled
        loop leaves the final arc: the landing falls inside a period, the next plans see the
        state a hair across Gamma and start a second manoeuvre.  On drives whose final arc is
        long and whose ``x2`` band binds (so the capture cannot take the final arc over) that
        cost 10-30 % of the settle time (``docs/sqtoc.md``, "The final arc").  Default 0.05, a
        choice: the crossing seen one period after the landing was 1.3 % of the settle band
        (drive 10 of ``benchmarks/bench_drives.py``); 0.05 holds that with room and is small
        against the band the capture needs (``tests/test_sqtoc_capture.py``).
    capture_hold : float
        Hysteresis of the band-corner capture (the ``capture_prev`` input: the capture held the
        previous period), in standard deviations of the estimate's error, the unit of
        ``margin_sigmas``: a capture under way goes on while its swing peaks within the share of
        the band pulled in by ``margin_sigmas - capture_hold`` of them; it starts only within the
        share pulled in by all ``margin_sigmas`` (:func:`settle_margin`).  3.0 (``=
        margin_sigmas``) holds it up to the margin-free share ``capture_share``, so that the
        estimate's noise does not break a capture off for a period: on Table 1 it settles the
        deployed loop sooner (Fig. 4 on ``drive-pwm`` 1.052 -> 1.034 times its settle optimum),
        but it is worse with a coarser encoder and under inertia and inductance errors, and on
        the drive sweep it gains two drives and loses two (``docs/sqtoc.md``).  Default 0.0, no
        hysteresis (opt-in).  Without an estimate's margin (the abstract plant) both shares are
        equal and it changes nothing.
    capture_hold_band : bool
        The in-band hold (opt-in; the band-corner capture, ``corner_capture``): a capture under
        way (``capture_prev``) goes on, whatever its region test says, while the state is in the
        band in ``x0``, ``x2`` and ``x3``
        (:func:`tscontrol.targets.band_halfwidth`): from inside the band one period of the
        time-optimal law takes the torque out of its band (on Table 1 the ``x0`` band is a
        quarter of one period's slew).  The LQR's takeover is unchanged (where
        ``lqr_in_capture`` is off it still sees the region itself).  On the drive sweep the
        estimate's noise takes a long capture's peak past its bound inside the band, and the
        law's one-period reversals throw the torque out again and again (drive 5's 30 % step:
        2.28x its settle optimum, 0.98x with it); Table 1's loops are the same with and without,
        but under inertia and stiffness errors the hold keeps a swing planned on the wrong model
        where a re-plan does better (``docs/sqtoc.md``).  Default off.
    capture_x1_scatter : bool
        The capture's swing also keeps ``x1 = k1 (x0 - sigma x3)`` in its band against the true
        torque's scatter about the torque held (``current_std`` through eq. (2)'s gradient;
        :func:`settle_margin`).  Opt-in: on drives whose ``x1`` band sets the swing's half-width
        (a small motor inertia) the scatter took ``x1`` out of its band all along a long capture
        (drive 195 of ``benchmarks/bench_drives.py``, 30 % step with 0.05 A of noise 1.85x its
        settle optimum, 1.03x with it), but on the sweep it also made #17 slower and #190's LQR
        hand back 8 times near the equilibrium (``docs/sqtoc.md``).  No effect on Table 1 (its
        ``x1`` band is 5.3 times the swing's) or on the abstract plant.
    """

    lqr: LQRConfig = LQRConfig()
    use_lqr: bool = True
    blending: bool = True
    reversal: bool = True
    back_emf: bool = True
    band_aim: float = 0.0
    settle_share: float = 0.95
    corner_capture: bool = True
    capture_share: float = 0.95
    capture_periods: float = 5.0
    capture_slew_periods: float = 30.0
    capture_rest: float = 0.05
    estimate_std: float | None = None
    margin_sigmas: float = 3.0
    current_std: float | None = None
    lqr_in_capture: bool = True
    lqr_band_entry: bool = True
    saturation_aware: bool = True
    capture_speed_band: bool = True
    capture_holds_top: bool = True
    capture_late: bool = True
    capture_hold: float = 0.0
    capture_hold_band: bool = False
    capture_x1_scatter: bool = False
    final_arc: float = 0.05

    def __post_init__(self):
        checks = {
            "band_aim": self.band_aim >= 0,
            "settle_share": 0 <= self.settle_share < 1,
            "corner_capture": not self.corner_capture or self.settle_share > 0,
            "capture_share": 0 < self.capture_share < 1,
            "capture_periods": self.capture_periods >= 0,
            "capture_slew_periods": self.capture_slew_periods > 0,
            "capture_rest": self.capture_rest >= 0,
            "estimate_std": self.estimate_std is None or self.estimate_std >= 0,
            "margin_sigmas": self.margin_sigmas >= 0,
            "capture_hold": self.capture_hold >= 0,
            "final_arc": 0 <= self.final_arc < 1,
            "current_std": self.current_std is None or self.current_std >= 0,
        }
        for name, ok in checks.items():
            v = getattr(self, name)
            if name in ("estimate_std", "current_std") and v is None:
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and ok):
                raise InputError(f"SQTOCConfig.{name} = {v!r} is out of range")

    @classmethod
    def paper(cls, **changes) -> "SQTOCConfig":
        """The paper's SQTOC (section 4): aim at ``x3_ref`` itself, no settle capture."""
        base = cls(back_emf=False, band_aim=0.0, settle_share=0.0, corner_capture=False,
                   capture_slew_periods=3.0, lqr_in_capture=False, lqr_band_entry=False,
                   saturation_aware=False, capture_speed_band=False, capture_holds_top=False, capture_late=False,
                   final_arc=0.0)
        return dataclasses.replace(base, **changes)

    @classmethod
    def equilibrium(cls, **changes) -> "SQTOCConfig":
        """The previous default: the paper's law aiming at the nearest point of the ball
        ``|x3 - x3_ref| <= 0.05 Nm`` (``band_aim``), no settle capture.  It steers to the
        equilibrium and settles later than the default on small steps (``docs/sqtoc.md``)."""
        return dataclasses.replace(cls.paper(band_aim=0.05), **changes)

    @classmethod
    def settle(cls, **changes) -> "SQTOCConfig":
        """The settle-aware SQTOC, the default (``docs/sqtoc.md``): Gamma ends on the swing entry
        at ``settle_share = 0.95`` of the band, and the band-corner capture (``corner_capture``,
        no ramp limit) takes over as soon as the swing that follows a torque ramp stays in the
        band; the LQR may finish inside the capture.  ``settle(settle_share=0.9,
        corner_capture=False, capture_slew_periods=3.0, lqr_in_capture=False)`` is the first
        settle preset (the swing that peaks exactly at ``x3_ref``, within 3 periods of slew)."""
        return dataclasses.replace(cls(), **changes)

    def with_estimate(self, pars: DrivePars, kalman_config=None) -> "SQTOCConfig":
        """This config with ``estimate_std`` of the Kalman filter that feeds it
        (:func:`estimate_std`), for the deployed loop; unchanged unless settle-aware
        (``settle_share > 0``) and ``estimate_std`` is ``None``.  On the abstract plant (an
        exact state) use the config as it is."""
        if self.settle_share == 0 or self.estimate_std is not None:
            return self
        return dataclasses.replace(self, estimate_std=estimate_std(pars, kalman_config))


#: The named SQTOC configurations (``tscontrol compare --sqtoc``, :func:`sqtoc_preset`); the first
#: is the default.
SQTOC_PRESETS = ("settle", "equilibrium", "paper")


def sqtoc_preset(name: str, pars: DrivePars | None = None, kalman_config=None) -> SQTOCConfig:
    """The SQTOC configuration named ``name`` (:data:`SQTOC_PRESETS`).

    * ``"settle"``: :class:`SQTOCConfig` itself, the settle-aware default;
    * ``"equilibrium"``: :meth:`SQTOCConfig.equilibrium`, the previous default;
    * ``"paper"``: :meth:`SQTOCConfig.paper` (section 4 as printed, for the paper's figures).

    With ``pars`` (the deployed loop, whose state is the Kalman filter's estimate) the result
    has its ``estimate_std`` filled in (:meth:`SQTOCConfig.with_estimate`, with ``kalman_config``).

    Raises
    ------
    InputError
        ``name`` is not a preset.
    """
    presets = {"settle": SQTOCConfig, "equilibrium": SQTOCConfig.equilibrium, "paper": SQTOCConfig.paper}
    if name not in presets:
        raise InputError(f"SQTOC preset must be one of {', '.join(SQTOC_PRESETS)}, got {name!r}")
    cfg = presets[name]()
    return cfg if pars is None else cfg.with_estimate(pars, kalman_config)


def estimate_std(pars: DrivePars, kalman_config=None) -> float:
    """[Nm] Standard deviation of the estimate's error as the settle capture's swing sees it.

    The capture (:func:`_corner_capture`) places a swing of the point ``(x3, q = x2/(k1
    sigma))`` about a centre set through ``x0_ss``, i.e. through the load estimate (eq. (14):
    ``x0_ss = sigma x3_ref - (sigma - 1) d``).  The errors of the three enter its peak in
    ``x3`` units: ``dT_s``, ``d(omega_m - omega_l)/(k1 sigma)`` and the centre's
    ``(sigma - 1)/sigma dT_l``; the result is their root sum of squares, from the
    steady-state prior covariance ``P_ss`` of the Kalman filter
    (:func:`tscontrol.control.kalman.kalman_design`) that feeds the SQTOC.  For Table 1 and
    the default :class:`~tscontrol.control.kalman.KalmanConfig`: 0.0312 Nm (0.138 of the
    ``x3`` band; ``T_s`` alone 0.0234 Nm).
    """
    ap = pars.abstract
    P = kalman_design(pars, kalman_config or KalmanConfig()).P_ss
    var_q = (P[0, 0] + P[3, 3] - 2 * P[0, 3]) / (ap.k1 * ap.sigma) ** 2
    var_c = ((ap.sigma - 1) / ap.sigma) ** 2 * P[4, 4]
    return float(math.sqrt(P[2, 2] + var_q + var_c))


def settle_halfwidth(pars: DrivePars) -> float:
    """The ``x3`` half-width [Nm] the settle-aware SQTOC keeps its swings in:
    ``min(w3, w2/(k1 sigma))`` with the target band's half-widths ``w``
    (:func:`tscontrol.targets.band_halfwidth`).

    A swing about ``(x3_c, 0)`` in the ``(x3, q = x2/(k1 sigma))`` plane (eq. (11), ``x0``
    held) of radius ``R`` moves ``x2`` by up to ``k1 sigma R`` and, on the invariant
    ``x1 - k1 (x0 - sigma x3)``, ``x1`` by ``k1 sigma |x3 - x3_c| <= k1 sigma R``; ``x1`` and
    ``x2`` have the same half-width ``w2`` (:mod:`tscontrol.targets`).  So a swing that keeps
    ``x3`` within ``w2/(k1 sigma)`` keeps all four coordinates in the band.  On Table 1
    ``k1 sigma w3 = 0.19 w2`` and this is ``w3`` itself; on drives whose shaft-speed band is
    the narrower one (``k1 sigma w3 > w2``, e.g. a slow torque loop) it is smaller.
    """
    w = band_halfwidth(pars)
    a = pars.abstract
    return float(min(w[3], w[2] / (a.k1 * a.sigma)))


def speed_halfwidth(pars: DrivePars) -> float:
    """[Nm] The ``x2`` band's half-width in the units of ``q = x2/(k1 sigma)``: ``w2/(k1 sigma)``.

    A swing of radius ``R`` in the ``(x3, q)`` plane (:func:`settle_halfwidth`) keeps ``x2`` (and
    ``x1``) in the band all along it where ``R`` is at most this; the band-corner capture's brake
    swings (radius beyond their in-band peak) must bring ``x2`` within it soon after their ramp
    (``SQTOCConfig.capture_speed_band``).  Table 1: 5.2 times the ``x3``
    band (never binding); drives whose ``k1 sigma w3`` is near ``w2`` or beyond: about ``w3``.
    """
    w = band_halfwidth(pars)
    a = pars.abstract
    return float(w[2] / (a.k1 * a.sigma))


def settle_margin(pars: DrivePars, config: SQTOCConfig) -> tuple:
    """``(settle_share, capture_share)`` pulled in from the band edge by the estimate's margin,
    and (``capture_x1_scatter``, opt-in) where the ``x1`` band is near the swing's, by the
    torque's scatter too.

    Both shares lose ``margin_sigmas * estimate_std / w3`` (``w3`` the ``x3`` half-width of
    :func:`settle_halfwidth`).  With ``capture_x1_scatter``: a swing of radius ``R`` about its
    centre moves ``x1`` by ``k1 sigma R`` (:func:`settle_halfwidth`), and the true torque's scatter about the torque
    held, ``s`` (``current_std`` through the largest gradient of :func:`torque_gradient_table`),
    moves it by ``k1 s`` more; so ``R`` is also held to ``share w1/(k1 sigma) - margin_sigmas
    sqrt(estimate_std^2 + (s/sigma)^2)``, in ``w3`` units ``share r1 - m1`` with ``r1 =
    w1/(k1 sigma w3) >= 1``.  On Table 1 ``r1 = 5.3`` and only the estimate's margin binds; on a
    drive whose ``x1`` band sets ``w3`` (``r1 = 1``, a small motor inertia) the scatter alone
    took ``x1`` out of its band all along a long capture (drive 195 of
    ``benchmarks/bench_drives.py``).  With ``estimate_std`` and ``current_std`` 0 (the abstract
    plant) the shares are the config's own.  Raises :class:`~tscontrol.errors.ParameterError`
    when the margins leave less than 5 % of the band to either; ``None`` counts as 0.
    """
    hw3 = settle_halfwidth(pars)
    std = config.estimate_std or 0.0  # None: an exact state (no filter filled it in)
    a = pars.abstract
    jitter = 0.0
    if config.capture_x1_scatter and config.current_std:
        jitter = config.current_std * max(torque_gradient_table(pars)[1]) / a.sigma
    m = config.margin_sigmas * std / hw3
    if m == 0 and jitter == 0:
        return config.settle_share, config.capture_share
    ss, cs = config.settle_share - m, config.capture_share - m
    if jitter:
        r1 = float(band_halfwidth(pars)[1]) / (a.k1 * a.sigma * hw3)
        m1 = config.margin_sigmas * math.hypot(std, jitter) / hw3
        ss, cs = min(ss, config.settle_share * r1 - m1), min(cs, config.capture_share * r1 - m1)
    if not (ss >= 0.05 and cs >= 0.05):
        scatter = (f" and the torque's scatter in the x1 band ({config.margin_sigmas:g} x {jitter:.3g} Nm in x3)"
                   if jitter else "")
        raise ParameterError(
            f"settle capture: the estimate's margin ({config.margin_sigmas:g} x {std:.3g} Nm = {m:.3g} of the x3 "
            f"band){scatter} leave{'' if jitter else 's'} settle_share {ss:.3g}, capture_share {cs:.3g} (at least 0.05 each)"
        )
    return ss, cs


def _mtpa_currents_for_torques(pars: DrivePars, T) -> tuple:
    """:func:`tscontrol.params.mtpa_currents_for_torque` for an array of torques ``T >= 0`` at once:
    the same bracketing and 80 bisection steps, element by element (40 times faster for the 129
    torques of :func:`torque_gradient_table`, whose tables are the same bit for bit on Table 1 and
    the 164 measured drives of ``benchmarks/bench_drives.py``)."""
    T = np.asarray(T, float)
    hi = np.ones_like(T)
    while True:
        low = mtpa_torque(pars, hi) < T
        if not low.any():
            break
        hi = np.where(low, 2.0 * hi, hi)
    lo = np.zeros_like(T)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        below = mtpa_torque(pars, mid) < T
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    i_d, i_q = mtpa_currents(pars, 0.5 * (lo + hi))
    zero = T == 0.0
    return np.where(zero, 0.0, i_d), np.where(zero, 0.0, i_q)


@lru_cache(maxsize=64)
def _torque_gradients(pars: DrivePars) -> tuple:
    """``(T, g)``: ``|grad T_e|`` [Nm/A] of eq. (2) at the MTPA currents of 129 torques ``T`` [Nm]
    evenly on ``[0, x0_hat]``."""
    fine = np.linspace(0.0, pars.abstract.x0_hat, 8 * 16 + 1)
    dL = pars.L_d - pars.L_q
    i_d, i_q = _mtpa_currents_for_torques(pars, fine)
    g = np.array([1.5 * pars.p * math.hypot(pars.psi_m + dL * a, dL * b) for a, b in zip(i_d, i_q)])
    fine.flags.writeable = g.flags.writeable = False  # cached: shared by every caller
    return fine, g


def max_torque_gradient(pars: DrivePars) -> float:
    """[Nm/A] The largest ``|grad T_e|`` of eq. (2) at the MTPA currents of the torques of
    ``[0, x0_hat]`` (on 129 points; :func:`torque_gradient_table`): ``k_t = 3/2 p psi_m`` on a
    rotor without saliency, more on a salient one (Table 1: 1.045 ``k_t``, at its torque limit)."""
    return float(np.max(_torque_gradients(pars)[1]))


@lru_cache(maxsize=64)
def torque_gradient_table(pars: DrivePars) -> tuple:
    """``(T, g)``: ``|grad T_e|`` [Nm/A] of eq. (2) at the MTPA currents of the torque ``T`` [Nm]
    on ``[0, x0_hat]``, raised so that the piecewise-linear interpolant between the points is
    nowhere below the gradient (checked on 129 points, then 0.1 % more); the fewest points of 2, 3,
    5, 9 and 17 whose raise and whose excess (the chords over the convex stretches) are together
    at most 1 % of the gradient at rest, else 17 (each point costs the generated C a few
    instructions in every period that evaluates the capture).  The excess is the margin's
    conservatism: 0.4 % on Table 1 (3 points), 2.1 % on the salient drives of
    ``tests/test_drives_tuning.py`` (17 points, which do not get to 1 %).

    ``grad T_e = 3/2 p (psi_m + (L_d - L_q) i_d, (L_d - L_q) i_q)`` (derivatives by ``i_q`` and
    ``i_d``); on a rotor without saliency it is ``k_t`` at every torque, on a salient one it
    grows with the current (the reluctance term): drive 104 of ``benchmarks/bench_drives.py``
    2.7 times its value at rest at the torque limit, Table 1 1.04.
    """
    fine, g_fine = _torque_gradients(pars)
    for n in (2, 3, 5, 9, 17):
        T = fine[:: 128 // (n - 1)]
        g = g_fine[:: 128 // (n - 1)]
        interp = np.interp(fine, T, g)
        short = max(0.0, float(np.max(g_fine - interp)))
        over = max(0.0, float(np.max(interp - g_fine)))
        if short + over <= 0.01 * g_fine[0]:
            break
    # and 0.1 % of the gradient at rest for what lies between the check's points
    return tuple(T), tuple(g + short + 1e-3 * g_fine[0])


def torque_jitter(pars: DrivePars, current_std: float, T_e):
    """[Nm] The true torque's scatter about the commanded ``T_e`` [Nm] for a dq current error of
    ``current_std`` [A] (:attr:`SQTOCConfig.current_std`): ``current_std`` times
    :func:`torque_gradient_table` (piecewise linear in ``|T_e|``, clipped to ``[0, x0_hat]``;
    floats and SX)."""
    T, g = torque_gradient_table(pars)
    if isinstance(T_e, (int, float)):
        return float(current_std * np.interp(min(abs(T_e), pars.abstract.x0_hat), T, g))
    return current_std * ca.pw_lin(ca.fmin(ca.fabs(T_e), pars.abstract.x0_hat), ca.DM(T), ca.DM(g))


def capture_torque_offset(pars: DrivePars, config: SQTOCConfig, T_e=None):
    """[Nm, in ``x3``] The largest offset ``|x3_c - x3_ref|`` of the capture's swing centre where
    the torque held is about ``T_e`` [Nm] (``None``: the worst torque of ``[0, x0_hat]``; floats
    and SX).

    The capture holds ``x0 = x0_ss - sigma (x3_ref - x3_c)`` (:func:`_corner_capture`), so the
    true torque, which scatters about it by ``s = torque_jitter(T_e)``, stays in the ``x0`` band
    (half-width ``w0``, :func:`tscontrol.targets.band_halfwidth`) where
    ``sigma |x3_c - x3_ref| <= capture_share w0 - margin_sigmas s``.  The result is that bound
    and never more than the capture's swing share ``capture_share w3`` (:func:`settle_margin`,
    :func:`settle_halfwidth`); with ``current_std`` 0 or ``None`` it is that share.

    Where the margin leaves less than 5 % of the ``x0`` band at the torque held the capture does
    not apply (:func:`capture_torque_min`: the capture's test holds the offset to at least that).

    Raises
    ------
    ParameterError
        The torque's margin leaves less than 5 % of the ``x0`` band to the capture at every
        torque (the least scatter, at rest; checked whatever ``T_e`` is).
    """
    a = pars.abstract
    w0 = float(band_halfwidth(pars)[0])
    _, cs = settle_margin(pars, config)
    share = cs * settle_halfwidth(pars)
    std = config.current_std or 0.0
    if std == 0:
        return share
    g = torque_gradient_table(pars)[1]
    least = std * min(g)
    left = config.capture_share - config.margin_sigmas * least / w0
    if not left >= 0.05:
        raise ParameterError(
            f"settle capture: the torque's margin ({config.margin_sigmas:g} x {least:.3g} Nm = "
            f"{config.margin_sigmas * least / w0:.3g} of the x0 band at rest) leaves {left:.3g} of it to the "
            f"capture (at least 0.05)"
        )
    if T_e is None:
        worst = std * max(g)
        return float(min(share, (config.capture_share * w0 - config.margin_sigmas * worst) / a.sigma))
    off = (config.capture_share * w0 - config.margin_sigmas * torque_jitter(pars, std, T_e)) / a.sigma
    return min(share, off) if isinstance(off, float) else ca.fmin(share, off)


def capture_torque_min(pars: DrivePars) -> float:
    """[Nm, in ``x3``] The least offset bound the capture applies with (:func:`capture_torque_offset`):
    5 % of the ``x0`` band, ``0.05 w0/sigma``."""
    return float(0.05 * band_halfwidth(pars)[0] / pars.abstract.sigma)


def _clip(v, lo, hi):
    return ca.fmin(ca.fmax(v, lo), hi)


def _sanitise(v, big):
    """Finite value in ``[-big, big]``: +-inf to the bound, NaN to 0 (no fmin/fmax NaN rules).

    A sum of three selections, each 0 unless its comparison holds: ``v`` where ``|v| <= big``,
    ``big`` where ``v > big``, ``-big`` where ``v < -big``; NaN fails all three: 0.  (The same
    values, also the sign of a zero, as the nested selection it replaces, in fewer operations.)"""
    a = ca.fabs(v)
    return ca.if_else(a <= big, v, 0.0) + ca.if_else(v > big, big, 0.0) - ca.if_else(v < -big, big, 0.0)


class _Geometry:
    """SX building blocks of the closed-form predictions (eqs. (17)-(20), (43)-(46)).

    Trig-light (``docs/codegen.md``): the Gamma branch constants are computed once per period
    (one ``sin`` per branch), a Gamma point costs one ``acos``, the rollback's landing point is
    the circles' intersection itself (no rotation to it) and its angle one ``atan`` of the
    half-angle tangent from a cross and a dot product.
    """

    def __init__(self, ap, d, x3_ref, u_up=None, u_dn=None, delta=None):
        self.ap = ap
        self.delta = delta
        self.d = d
        self.x3_ref = x3_ref
        self.x1_ss = steady_state(ap, x3_ref, d)[1]
        # back-EMF variant: Gamma's x2 >= 0 branch ends with u = +u_up, the other with -u_dn
        self.asym = u_up is not None
        dl = 0.0 if delta is None else delta
        if self.asym:
            def with_u(u):
                ns = SimpleNamespace(**ap.to_dict())
                ns.u_hat = u
                ns.r = ap.k_u * u / ap.omega_c
                return ns

            self.ap_up, self.ap_dn = with_u(u_up), with_u(u_dn)
            self._branches = gamma_branches(self.ap_up, x3_ref, d, dl, self.ap_dn)
        else:
            self.ap_up = self.ap_dn = ap
            # the branch trigonometry depends on (x3_ref, d) only: once per period
            self._branches = gamma_branches(ap, x3_ref, d, dl)

    def S(self, t, x, u):
        """Closed-form response eq. (18) for constant ``u`` over ``t`` (keeps the invariant)."""
        return ca.vertcat(*closed_form_response(self.ap, t, x, self.d, u))

    def gamma23(self, x2):
        """``Gamma_23(x2)`` (eq. (38); settle-aware: ending on the swing entry)."""
        return self.gamma_point(x2)[2]

    def gamma_point(self, x2):
        """The Gamma point with abscissa ``x2``: ``(x0, x1, x3, t_go)`` (:func:`gamma_expressions`)."""
        ap_neg = self.ap_dn if self.asym else None
        if self.delta is None:
            return gamma_expressions(self.ap_up, x2, self.x3_ref, self.d, self._branches, ap_neg)
        return settle_gamma_expressions(self.ap_up, x2, self.x3_ref, self.d, self.delta, self._branches, ap_neg)

    def landing(self, x_e, s, rho_r=None, rho_c=None):
        """First landing of the rollback from ``x_e`` (u = -s u_hat) on Gamma's final-arc circle,
        eqs. (43)-(45): ``(meet, phi, y1, y2)``, whether the circles meet, the rollback angle and
        the landing point relative to the rollback centre (meaningful where they meet).

        The rollback circle is centred ``c_r = (x1_ss, -s rho_r)``, the contraction circle
        ``c_f = (x1_ss, s rho_c)`` (``rho_r = rho_c = r``; the back-EMF variant's radii differ).
        With ``v = x_e - c_r`` the landing point ``p`` (``|p| = |v|``) has ``p2 = s |v| K``, ``K =
        (|v|^2 + (rho_r + rho_c)^2 - rho_f^2) / (2 (rho_r + rho_c) |v|)`` (``rho_f``: the radius of
        the circle about ``c_f``, ``rho_c``, or settle-aware ``rho_c - k1 delta``), and they meet
        iff ``K <= 1``.  Of the two intersections ``p1 = +-|v| sqrt(1 - K^2)`` the one on
        Gamma's half (``s p1 <= 0``) is ``p1 = -s |v| sqrt(1 - K^2)``; the rollback angle from
        ``v`` to ``p`` (counter-clockwise) is ``2 atan((v x p)/(|v|^2 + v . p))`` (``pi`` where the
        denominator is not positive) wrapped to ``[0, 2 pi)``
        (angles within 1e-9 below 0: 0, landing now).  Settle-aware, where the circle of
        ``rho_c - k1 delta`` cannot be reached (the last samples before ``x_T``), the circle
        through ``x_ss`` decides, as without.
        """
        r = self.ap.r
        v1 = x_e[1] - self.x1_ss
        v2 = x_e[2] + s * (r if rho_r is None else rho_r)
        nv = ca.sqrt(v1**2 + v2**2)
        den = ca.fmax(nv, 1e-12 * r)
        if rho_r is None:
            K = (nv**2 + 3 * r**2) / (4 * r * den)  # rho_r = rho_c = r
        else:
            sr = rho_r + rho_c
            K = (nv**2 + sr**2 - rho_c**2) / (2 * sr * den)
        if self.delta is not None:
            rr = r if rho_r is None else rho_r
            rc = r if rho_c is None else rho_c
            sr = rr + rc
            rho_f = rc - self.ap.k1 * self.delta
            K_f = (nv**2 + sr**2 - rho_f**2) / (2 * sr * den)
            meet_f = K_f <= 1.0 + 1e-12
            meet = ca.logic_or(meet_f, K <= 1.0 + 1e-12)
            K = ca.if_else(meet_f, K_f, K)
        else:
            meet = K <= 1.0 + 1e-12
        Kc = ca.fmin(K, 1.0)
        c = ca.sqrt(ca.fmax(1.0 - Kc * Kc, 0.0))
        y1, y2 = -s * nv * c, s * nv * Kc
        # angle from v to p (|p| = |v|): tan(phi/2) = (v x p)/(|v|^2 + v . p), one atan (about half
        # the instructions of atan2); the denominator vanishes only at phi = pi
        den_h = v1**2 + v2**2 + v1 * y1 + v2 * y2
        phi = ca.if_else(den_h > 0, 2.0 * ca.atan((v1 * y2 - v2 * y1) / den_h), math.pi)
        phi = ca.if_else(phi < -1e-9, phi + 2 * math.pi, ca.fmax(phi, 0.0))
        return meet, phi, y1, y2

    def landing_angle(self, x_e, s, rho_r=None, rho_c=None):
        """The rollback angle of :meth:`landing` (``_BIG``: the circles do not meet)."""
        meet, phi, _, _ = self.landing(x_e, s, rho_r, rho_c)
        return ca.if_else(meet, phi, _BIG)

    def rollback_radii(self, s, u_hat_dir):
        """``(rho_r, rho_c)`` of :meth:`landing` for the rollback with ``u = -s u_hat_dir``: the
        rollback circle's radius and the contraction circle's (``None, None``: both ``r``, the
        symmetric actuation)."""
        if not self.asym:
            return None, None
        return self.ap.k_u * u_hat_dir / self.ap.omega_c, ca.if_else(s > 0, self.ap_up.r, self.ap_dn.r)

    def rollback(self, x_e, s, u_hat_dir):
        """``(x_r, t_r, cut)``: rollback with ``u = -s u_hat`` cut at the torque limit, eq. (46);
        ``cut``: it reaches the limit before it lands on Gamma's final-arc circle.

        Landing first: ``x_r`` is the landing point of :meth:`landing` (``x0`` and ``x3`` from the
        time ``phi/omega_c``, no rotation to it); cut at the limit: the closed-form response over
        ``t_c``."""
        ap = self.ap
        w = ap.omega_c
        u_r = -s * u_hat_dir
        rho_r, rho_c = self.rollback_radii(s, u_hat_dir)
        meet, phi_land, y1, y2 = self.landing(x_e, s, rho_r, rho_c)
        # eq. (46): time until x0 reaches -s x0_hat at rate u_hat_dir/tau0 (> 0)
        t_c = ap.tau0 * ca.fmax(s * x_e[0] + ap.x0_hat, 0.0) / u_hat_dir
        lands = ca.logic_and(meet, phi_land <= w * t_c)
        t_cut = ca.fmin(t_c, 2 * math.pi / w)
        x_cut = closed_form_response(ap, t_cut, x_e, self.d, u_r)
        x1_cut, x2_cut = x_cut[1], x_cut[2]
        t_r = ca.if_else(lands, phi_land / w, t_cut)
        x0_r = x_e[0] + u_r / ap.tau0 * t_r
        rr = ap.r if rho_r is None else rho_r
        x1_r = ca.if_else(lands, self.x1_ss + y1, x1_cut)
        x2_r = ca.if_else(lands, y2 - s * rr, x2_cut)
        x3_r = x_e[3] + (x0_r - x_e[0]) / ap.sigma - (x1_r - x_e[1]) / (ap.k1 * ap.sigma)
        cut = ca.logic_and(ca.logic_not(lands), t_c <= 2 * math.pi / w)
        return ca.vertcat(x0_r, x1_r, x2_r, x3_r), t_r, cut

    def hold_radius(self, s):
        """``r_b``: the radius of Gamma's hold arc of the branch ``s`` about ``(x1_ss, 0)``."""
        return ca.if_else(s > 0, self._branches[0][3], self._branches[1][3])

    def hold_miss(self, x_r, s, r_b):
        """``saturation_aware``: ``(beyond, miss)`` of a rollback cut at ``x0 = -s x0_hat``.

        ``beyond``: the cut point lies beyond the tip of Gamma's hold arc (``s x2_r > r_b``,
        ``r_b`` of :meth:`hold_radius`), where ``Gamma_23`` is only extended by its tip value;
        ``miss``: that of the swing held at the limit against Gamma's hold arc, ``(rho -
        r_b)/(k1 sigma)`` [Nm] (``rho``: the hold circle's radius about ``(x1_ss, 0)``; positive
        where ``beyond``: the held swing overshoots)."""
        rho = ca.sqrt((x_r[1] - self.x1_ss) ** 2 + x_r[2] ** 2)
        return s * x_r[2] > r_b, (rho - r_b) / (self.ap.k1 * self.ap.sigma)


def _past_top(a_now, wt, cos_wt=None):
    """``asin(a_now) + wt >= pi/2`` for ``a_now`` in ``[-1, 1]`` and ``wt >= 0``, without
    ``asin``: ``asin`` is increasing, so it is ``a_now >= sin(pi/2 - wt) = cos(wt)`` for ``wt <
    pi`` (and always true beyond).  ``wt`` a constant, or SX with its ``cos_wt``."""
    if cos_wt is None:
        if wt >= math.pi:
            return ca.SX(1.0)
        return a_now >= math.cos(wt)
    return ca.logic_or(wt >= math.pi, a_now >= cos_wt)


def _swing_ahead(a_now, wt, cs_wt=None):
    """``sin(psi + wt)`` for ``sin(psi) = a_now`` on the rising half of a swing (``cos(psi) >= 0``),
    capped at 1 once the swing passes its top within ``wt`` [rad] (:func:`_past_top`): where the
    swing is ``wt`` ahead, for the captures' "enters the band within ``capture_periods``" test.
    ``wt`` a constant, or SX with ``cs_wt = (cos(wt), sin(wt))``."""
    c, s = (math.cos(wt), math.sin(wt)) if cs_wt is None else cs_wt
    ahead = a_now * c + ca.sqrt(ca.fmax(1.0 - a_now**2, 0.0)) * s
    return ca.if_else(_past_top(a_now, wt, None if cs_wt is None else c), 1.0, ahead)


def _corner_capture(ap, config, hw3, x, x0_ss, x3_ref, d, capture_share, hq, w_off=None, w_min=None, entry=False,
                    w_hold=None):
    """Band-corner swing capture (beyond the paper, ``docs/sqtoc.md``): ``(applies, T_sw)``.

    With ``x0`` held at ``x0_ss + sigma (x3_c - x3_ref)`` (``u = 0``) the point
    ``(x3, q = x2/(k1 sigma))`` turns at ``omega_c`` about ``(x3_c, 0)`` (eq. (11)).  ``m`` is
    the direction of motion (``sgn x2``; at rest the direction of ``x3_ref``),
    ``A = (Delta^2 + q^2)/(2 |Delta|)`` with ``Delta = x3_ref - x3`` the radius of the swing
    that peaks exactly at ``x3_ref``, ``W = capture_share hw3`` (the share after :func:`settle_margin`):

    * approaching (``m Delta > 0``) with ``A <= W``: ``x3_c = x3_ref - m A`` (peaks at
      ``x3_ref`` with ``x2 = 0``: ``x_ss``);
    * otherwise ``x3_c = x3_ref - m W`` (the brake at the edge of the ``x0`` band): the swing
      of radius ``R`` peaks at ``x3_c + m R``, beyond ``x3_ref``, and comes back with
      ``A = |Delta|/2 <= W`` (the first case).

    The torque gets there by a ramp at full actuation (the dead-beat inner loop), so the swing
    is evaluated where the ramp ends: the state after ``t_ramp = tau0 |T_sw - x0|/u_hat``
    (eq. (18), exact), twice (the centre from the ramp's end, the ramp to that centre).  It
    applies where that swing's peak lies within ``W`` of ``x3_ref``, the ramp's end is in the
    ``x3`` band or its swing reaches it within ``capture_periods`` periods, the ramp takes at
    most ``capture_slew_periods`` periods and ``|T_sw| <= x0_hat``.  The centre is a continuous
    function of the state while ``m`` is constant, and along the swing its peak stays put, so
    the region is invariant (``tests/test_sqtoc_settle.py``).  ``hq``: the ``x2`` band in ``q``
    units (:func:`speed_halfwidth`), for ``config.capture_speed_band``.  ``w_off``
    (:func:`capture_torque_offset`, at most ``W``; default ``W``): the centre's offset
    ``|x3_ref - x3_c|`` is at most this (the torque held stays inside its band less the
    torque's margin), both the approach's ``A`` and the brake's; the peak is held to ``min(W, 2 Wo)``
    (a brake's overshoot then comes back with ``A <= Wo``, the first case).  ``w_min``: the
    capture does not apply where ``Wo`` is below it (:func:`capture_torque_min`).  ``w_hold``:
    ``(held, W_hold)``, the peak bound is ``W_hold`` instead of ``W`` where ``held``
    (``SQTOCConfig.capture_hold``).
    """
    h = ap.h
    W = capture_share * hw3
    Wo = W if w_off is None else w_off  # capture_torque_offset: never more than W
    tiny = 1e-9 * hw3

    def centre(xs):
        dlt = x3_ref - xs[3]
        q = xs[2] / (ap.k1 * ap.sigma)
        s_m = ca.if_else(dlt >= 0, 1.0, -1.0)
        m = ca.if_else(q > tiny, 1.0, ca.if_else(q < -tiny, -1.0, s_m))
        approach = m * dlt > 0
        A = (dlt**2 + q**2) / (2.0 * ca.fmax(ca.fabs(dlt), tiny))
        off = m * ca.if_else(ca.logic_and(approach, A <= Wo), A, Wo)  # x3_ref - x3_c
        return off, dlt, q, m, approach

    def ramp_end(off):
        dT = x0_ss - ap.sigma * off - x[0]
        t_ramp = ap.tau0 * ca.fabs(dT) / ap.u_hat
        u_r = ca.if_else(dT >= 0, ap.u_hat, -ap.u_hat)
        cs_sn = (ca.cos(ap.omega_c * t_ramp), ca.sin(ap.omega_c * t_ramp))
        return ca.vertcat(*closed_form_response(ap, t_ramp, x, d, u_r, cs_sn)), t_ramp, cs_sn

    xs = x
    for _ in range(2):
        xs, t_ramp, cs_ramp = ramp_end(centre(xs)[0])
    off, dlt, q, m, approach = centre(xs)
    x3_c = x3_ref - off
    R = ca.sqrt((xs[3] - x3_c) ** 2 + q**2)
    peak = x3_c + m * R - x3_ref  # beyond x3_ref (m peak >= 0)
    # enters the x3 band within capture_periods: sin(psi) = m (x3 - x3_c)/R now, at the band
    # edge sin(psi_b) = m (x3_ref - m hw3 - x3_c)/R; rising, sin(psi + omega_c n h) >= sin(psi_b)
    a_now = ca.fmin(ca.fmax(m * (xs[3] - x3_c) / ca.fmax(R, tiny), -1.0), 1.0)
    a_edge = m * (x3_ref - m * hw3 - x3_c) / ca.fmax(R, tiny)
    ahead = _swing_ahead(a_now, ap.omega_c * config.capture_periods * h)
    enters = ca.logic_or(ca.fabs(dlt) <= hw3, ca.logic_and(approach, ahead >= a_edge))
    T_sw = x0_ss - ap.sigma * off
    # the peak within the band, and (a brake) its overshoot comes back with A <= Wo: 2 Wo at most
    W_peak = W if w_hold is None else ca.if_else(w_hold[0], w_hold[1], W)
    ok = ca.logic_and(enters, m * peak <= ca.fmin(W_peak, 2.0 * Wo))
    if w_off is not None and w_min is not None:  # the torque's margin leaves the capture too little here
        ok = ca.logic_and(ok, Wo >= w_min)
    if config.capture_speed_band:
        # x2 in its band (hq in q units) too, within capture_periods plus the ramp's own time:
        # |q| = R |cos(psi)| <= capture_share hq where sin(psi) >= a_q (rising to the top);
        # all along the swing if R is at most that
        Wq = capture_share * hq
        a_q = ca.sqrt(ca.fmax(1.0 - Wq**2 / ca.fmax(R**2, tiny**2), 0.0))
        # the swing wq = omega_c (capture_periods h + t_ramp) ahead: cos and sin by the addition
        # theorem from those of the ramp's flow (no trig call of their own)
        wc = ap.omega_c * config.capture_periods * h
        cs_q = (math.cos(wc) * cs_ramp[0] - math.sin(wc) * cs_ramp[1],
                math.sin(wc) * cs_ramp[0] + math.cos(wc) * cs_ramp[1])
        ahead_q = _swing_ahead(a_now, wc + ap.omega_c * t_ramp, cs_q)
        ok = ca.logic_and(ok, ca.logic_or(R <= Wq, ahead_q >= a_q))
    ok = ca.logic_and(ok, t_ramp <= config.capture_slew_periods * h)
    ok = ca.logic_and(ok, ca.fabs(T_sw) <= ap.x0_hat)
    if not (config.lqr_in_capture and config.capture_holds_top):
        # at the top of the last swing (within TOP_SHARE of the band in x3 and q) the LQR
        # finishes (it may take over only outside the capture); with lqr_in_capture it takes
        # over wherever it may, and the capture holds on until it does
        ok = ca.logic_and(ok, ca.logic_or(ca.fabs(dlt) > TOP_SHARE * hw3, ca.fabs(q) > TOP_SHARE * hw3))
    if entry:  # what the swing's band entry time needs (:func:`_entry_time`)
        return ok, T_sw, (t_ramp, a_now, a_edge, ca.fabs(dlt) <= hw3)
    return ok, T_sw


def _entry_time(ap, parts):
    """[s] When the capture's swing enters the ``x3`` band, from the ``parts`` of
    :func:`_corner_capture` (``entry=True``): the ramp, then the swing from the ramp's end to
    the band edge (none where the ramp ends in the band)."""
    t_ramp, a_now, a_edge, inside = parts
    t_sw = (ca.asin(ca.fmin(ca.fmax(a_edge, -1.0), 1.0)) - ca.asin(a_now)) / ap.omega_c
    return t_ramp + ca.if_else(inside, 0.0, ca.fmax(t_sw, 0.0))


def available_actuation(ap, v_emf=None):
    """``(u_up, u_dn)`` [V]: the q-axis voltage that raises and lowers the torque.  Symmetric
    ``u_hat`` (``v_emf = None``); the back-EMF-aware variant (``SQTOCConfig.back_emf``) leaves
    ``u_hat - v_emf`` up and ``u_hat + v_emf`` down, each floored at 5 % of ``u_hat``
    (``v_emf = omega_m psi_m``)."""
    if v_emf is None:
        return ap.u_hat, ap.u_hat
    return ca.fmax(ap.u_hat - v_emf, 0.05 * ap.u_hat), ca.fmax(ap.u_hat + v_emf, 0.05 * ap.u_hat)


def _late_capture(ap, config, hw3, x, x0_ss, x3_ref, d, capture_share, cap_args, T_sw, parts, v_emf=None):
    """The band-corner capture's torque where it waits for its soonest band entry
    (``SQTOCConfig.capture_late``), where :func:`_corner_capture` applies now (its ``T_sw`` and
    ``parts``, ``entry=True``).

    Returns ``(T_e_ref, wait)``.  The state after one more period of full actuation *away* from
    the swing's torque (the expansion continued; clipped at the torque limit; exact by eq. (18))
    is tested too.  If
    the capture applies from there as well and its swing enters the ``x3`` band sooner,
    counted from now (:func:`_entry_time`), the capture waits: the reference is that period's
    torque.  The capture so takes over at the period whose swing enters soonest, with the most
    speed: the band corner of the sampled settle optimum (``docs/sqtoc.md``).  ``v_emf``: the
    back-EMF voltage ``omega_m psi_m`` of the back-EMF-aware variant (``None``: symmetric).
    The caller applies it only where no capture is under way (the wait times the capture's
    start: :func:`sqtoc_expressions`, ``held``).
    """
    h = ap.h
    up = T_sw < x[0]  # away from the swing's torque: up where it lies below
    u_up, u_dn = available_actuation(ap, v_emf)
    u_aw = ca.if_else(up, u_up, -u_dn)
    a_aw = _clip(u_aw, ca.fmin(ap.tau0 * (-ap.x0_hat - x[0]) / h, 0.0), ca.fmax(ap.tau0 * (ap.x0_hat - x[0]) / h, 0.0))
    cs_h = (math.cos(ap.omega_c * h), math.sin(ap.omega_c * h))
    x_next = ca.vertcat(*closed_form_response(ap, h, x, d, a_aw, cs_h))
    ok_next, _, parts_next = _corner_capture(ap, config, hw3, x_next, x0_ss, x3_ref, d, capture_share, *cap_args,
                                             entry=True)
    wait = ca.logic_and(ok_next, h + _entry_time(ap, parts_next) < _entry_time(ap, parts))
    return ca.if_else(wait, x[0] + a_aw * h / ap.tau0, T_sw), wait


def sanitised_inputs(ap, x, d, x3_ref):
    """The SQTOC's inputs made safe (SX): ``(x, d, x3_ref, x3_lo, x3_hi)``.

    Non-finite or huge entries become bounded values (:func:`_sanitise`), ``d`` is clipped to
    ``+-10 x0_hat`` and ``x3_ref`` to the holdable range ``[x3_lo, x3_hi]`` of eq. (14).
    ``ap``: :class:`~tscontrol.params.AbstractPars`.
    """
    big_T = 100.0 * ap.x0_hat
    big_w = 100.0 * ap.r
    x = ca.vertcat(
        _sanitise(x[0], big_T), _sanitise(x[1], big_w * 10), _sanitise(x[2], big_w), _sanitise(x[3], big_T)
    )
    d = _clip(_sanitise(d, big_T), -10.0 * ap.x0_hat, 10.0 * ap.x0_hat)
    x3_lo, x3_hi = reachable_limits(ap, d)
    x3_ref = _clip(_sanitise(x3_ref, big_T), x3_lo, x3_hi)
    return x, d, x3_ref, x3_lo, x3_hi


def lqr_error(x, x3_ref, x0_ss):
    """The LQR's deviation ``e = (x0 - x0_ss, x2, x3 - x3_ref)`` of the abstract state (SX)."""
    return ca.vertcat(x[0] - x0_ss, x[2], x[3] - x3_ref)


def lqr_law(pars: DrivePars, lqr_config: LQRConfig, x, x3_ref, x0_ss):
    """The LQR of section 4.3 on the sanitised state (SX): ``(level, c_safe, T_lqr)``.

    ``level = e' P e`` with ``e = (x0 - x0_ss, x2, x3 - x3_ref)``, ``c_safe`` the certified
    region's level at ``x0_ss`` (:mod:`tscontrol.control.lqr`), ``T_lqr = x0_ss - K e``
    (not yet clipped).  The SQTOC and the controller's cheap LQR-hold test
    (:func:`tscontrol.control.controller.lqr_hold`) both use it.
    """
    lq = lqr_design(pars, lqr_config)
    e = lqr_error(x, x3_ref, x0_ss)
    level = ca.mtimes([e.T, ca.DM(lq.P), e])
    T_lqr = x0_ss - ca.mtimes(ca.DM(lq.K).reshape((1, 3)), e)
    return level, lq.c_expr(x0_ss), T_lqr


def sqtoc_expressions(pars: DrivePars, config: SQTOCConfig, x, d, x3_ref, lqr_prev, omega_m, cut=None,
                      capture_prev=None):
    """SX expressions of the SQTOC; returns a dict (see :func:`sqtoc_function`).

    ``cut``: ``None`` (one SX graph, :func:`sqtoc_function`) or a :class:`_Cuts` that
    replaces the intermediate values the lazy decision passes between its stages by symbols
    (:func:`sqtoc_lazy_function`); the operations are the same either way.
    """
    ap = pars.abstract
    h = ap.h
    cut = cut or _no_cut
    # references beyond the holdable range are clipped to it (eq. (14))
    x, d, x3_ref, x3_lo, x3_hi = (cut("base", v) for v in sanitised_inputs(ap, x, d, x3_ref))
    lqr_prev = cut("base", ca.if_else(lqr_prev > 0.5, 1.0, 0.0))
    capture_prev = cut("base", ca.if_else(capture_prev > 0.5, 1.0, 0.0)) if capture_prev is not None else ca.SX(0.0)
    omega_m = cut("base", _sanitise(omega_m, 1e5))

    x0_ss = cut("base", steady_state(ap, x3_ref, d)[0])
    level, c_safe, T_lqr = lqr_law(pars, config.lqr, x, x3_ref, x0_ss)
    lq = lqr_design(pars, config.lqr)
    c_in = config.lqr.enter_fraction * c_safe
    c_out = config.lqr.leave_fraction * c_safe
    delta = None
    if config.settle_share > 0:
        # settle-aware: Gamma ends on the in-band swing entry x_T(delta) (docs/sqtoc.md)
        hw3 = settle_halfwidth(pars)  # the x3 band, or narrower where x1, x2 bind
        settle_share, capture_share = settle_margin(pars, config)
        delta = settle_share * hw3 * ap.sigma
    # aim point of the time-optimal part: the reference itself, or (band_aim > 0) the
    # nearest point of the ball |x3 - x3_ref| <= band_aim
    if config.band_aim > 0 and delta is None:
        x3_aim = x3_ref - _clip(x3_ref - x[3], -config.band_aim, config.band_aim)
        x3_aim = _clip(x3_aim, x3_lo, x3_hi)
    else:
        x3_aim = x3_ref
    x3_aim = cut("plan_e", x3_aim)
    # available actuation (symmetric by default; back-EMF variant: the q-voltage left)
    if config.back_emf:
        u_up, u_dn = (cut("plan_e", u) for u in available_actuation(ap, omega_m * pars.psi_m))
        geo = _Geometry(ap, d, x3_aim, u_up, u_dn, delta)
    else:
        u_up = ap.u_hat
        u_dn = ap.u_hat
        geo = _Geometry(ap, d, x3_aim, delta=delta)
    # the lazy decision passes the per-period Gamma constants on to the later plans
    geo.x1_ss = cut("plan_e", geo.x1_ss)
    geo._branches = tuple(tuple(cut("plan_e", v) for v in b) for b in geo._branches)

    # 1. expansion sign, eq. (33) (sign corrected: below Gamma -> expand upwards)
    g_pt = geo.gamma_point(x[2])
    g_now = g_pt[2]
    s = ca.if_else(g_now - x[3] > 0, 1.0, ca.if_else(g_now - x[3] < 0, -1.0, ca.if_else(x3_aim >= x[3], 1.0, -1.0)))
    final_arc = delta is not None and config.final_arc > 0
    if final_arc:
        # on Gamma's final arc (the Gamma point off the torque limit, the state within final_arc
        # of the settle band of it in x3 and x0) the side is the final arc's branch
        on_arc = ca.logic_and(ca.fabs(g_now - x[3]) <= config.final_arc * hw3,
                              ca.fabs(g_pt[0] - x[0]) <= config.final_arc * ap.sigma * hw3)
        on_arc = ca.logic_and(on_arc, ca.fabs(g_pt[0]) < (1.0 - 1e-9) * ap.x0_hat)
        s = ca.if_else(on_arc, ca.if_else(x[2] >= 0, 1.0, -1.0), s)
    s = cut("plan_e", s)
    u_e = ca.if_else(s > 0, u_up, -u_dn)
    u_r_mag = ca.if_else(s > 0, u_dn, u_up)  # magnitude of the rollback actuation -u_e
    r_hold = cut("plan_e", geo.hold_radius(s)) if config.saturation_aware else None  # once, for the three plans

    # 2. expansion predictions, cut at the torque limit
    a_lo = ca.fmax(ap.tau0 * (-ap.x0_hat - x[0]) / h, -u_dn)
    a_hi = ca.fmin(ap.tau0 * (ap.x0_hat - x[0]) / h, u_up)
    a_lo = cut("plan_e", ca.fmin(a_lo, a_hi))
    a_hi = cut("plan_e", a_hi)

    # the one-period response is affine in the actuation (eq. (18) at the constant h): the free
    # response once, plus alpha times the response to a unit actuation (numbers at build time)
    x_free = cut("plan_e", geo.S(h, x, 0.0))
    w, cs, sn = ap.omega_c, math.cos(ap.omega_c * h), math.sin(ap.omega_c * h)
    b_h = (h / ap.tau0, ap.k_u / w * sn, ap.k_u / w * (1.0 - cs),
           h / (ap.tau0 * ap.sigma) - ap.k_u / w * sn / (ap.k1 * ap.sigma))

    def plan(alpha):
        a_eff = _clip(alpha, a_lo, a_hi)
        x_e = ca.vertcat(*(x_free[i] + b_h[i] * a_eff for i in range(4)))
        x_r, t_r, cut = geo.rollback(x_e, s, u_r_mag)
        m = s * (x_r[3] - geo.gamma23(x_r[2]))
        if config.saturation_aware:
            beyond, m_hold = geo.hold_miss(x_r, s, r_hold)
            m = ca.if_else(ca.logic_and(cut, beyond), m_hold, m)
        return a_eff, x_e, x_r, t_r, m

    ae, x_e, x_r, t_r, m_e = plan(u_e)
    ae, m_e = cut("plan_e", ae), cut("plan_e", m_e)
    expand = cut("plan_e", m_e <= 0)  # the expansion (or saturation, reversal) applies
    a0, x_e0, x_r0, _, m_0 = plan(0.0 * u_e)
    am_, x_em, x_rm, _, m_m = plan(-s * u_r_mag)

    # 4. decision and blending
    def lerp(a1, m1, a2, m2):
        """Actuation between a1 (m1 > 0, crossed) and a2 (m2 <= 0) where the miss is 0.

        Used only where ``m1 > 0 >= m2``: then ``m1 - m2 >= m1 > 0`` (also rounded), so
        ``lam = m1/(m1 - m2)`` is in ``(0, 1]`` without a guard or a clip."""
        return a1 + (a2 - a1) * (m1 / (m1 - m2))

    if config.blending:
        alpha = ca.if_else(
            expand,
            ae,
            ca.if_else(m_0 <= 0, lerp(ae, m_e, a0, m_0), ca.if_else(m_m <= 0, lerp(a0, m_0, am_, m_m), am_)),
        )
        mode_sq = ca.if_else(
            expand,
            ca.if_else(ae * s < ca.fabs(u_e) - 1e-9 * ap.u_hat, MODES["saturation"], MODES["expansion"]),
            ca.if_else(m_m <= 0, MODES["blended"], MODES["rollback"]),
        )
    else:
        alpha = ca.if_else(expand, ae, am_)
        mode_sq = ca.if_else(
            expand,
            ca.if_else(ae * s < ca.fabs(u_e) - 1e-9 * ap.u_hat, MODES["saturation"], MODES["expansion"]),
            MODES["rollback"],
        )
    if final_arc:
        # the rollback from the state itself lands on the final-arc circle within this period:
        # its actuation until the landing, the final arc's for the rest (their average)
        meet_now, phi_now, _, _ = geo.landing(x, s, *geo.rollback_radii(s, u_r_mag))
        t_land = phi_now / ap.omega_c
        split = ca.logic_and(ca.logic_and(meet_now, t_land < h), ca.logic_not(expand))
        a_split = (t_land * (-s * u_r_mag) + (h - t_land) * u_e) / h
        alpha = ca.if_else(split, _clip(a_split, a_lo, a_hi), alpha)
    T_sq = x[0] + alpha * h / ap.tau0

    # 5. reversal: x2 drives x3 away from its reference (u_e = u_r)
    if config.reversal:
        # only where the predictions decide to expand anyway: there the rule is the
        # paper's reference sgn(u_e) x0_hat (same slew for the dead-beat inner loop)
        away = ca.logic_and(ca.logic_and(s * x[2] < 0, s * (x3_aim - x[3]) > 0), expand)
        T_sq = ca.if_else(away, s * ap.x0_hat, T_sq)
        mode_sq = ca.if_else(away, MODES["reversal"], mode_sq)
        alpha = ca.if_else(away, ae, alpha)

    # 6. settle-aware swing capture (beyond the paper, docs/sqtoc.md): inside the band and
    # moving towards x3_ref, hold the torque whose free swing (u = 0) peaks exactly at
    # x3_ref as x2 reaches 0; the swing stays in the band by construction
    if delta is not None and not config.corner_capture:
        dlt = x3_ref - x[3]
        s_m = ca.if_else(dlt >= 0, 1.0, -1.0)
        q = x[2] / (ap.k1 * ap.sigma)
        A = (dlt**2 + q**2) / (2.0 * ca.fmax(ca.fabs(dlt), 1e-9 * hw3))
        T_sw = x0_ss - ap.sigma * s_m * A
        # the swing enters the band within capture_periods periods: with sin(psi) = 1 - |dlt|/A now
        # and 1 - hw3/A at the band edge, sin(psi + omega_c n h) >= 1 - hw3/A
        a_now = ca.fmin(ca.fmax(1.0 - ca.fabs(dlt) / A, -1.0), 1.0)
        ahead = _swing_ahead(a_now, ap.omega_c * config.capture_periods * h)
        enters = ca.logic_or(ca.fabs(dlt) <= hw3, ahead >= 1.0 - hw3 / A)
        rest = config.capture_rest * ap.k1 * ap.sigma * hw3  # |x2| of "at rest" [rad/s]
        swing = ca.logic_and(s_m * x[2] >= -rest, enters)
        swing = ca.logic_and(swing, A <= capture_share * hw3)
        swing = ca.logic_and(swing, ca.fabs(T_sw - x[0]) <= config.capture_slew_periods * lq.slew_bound)
        swing = cut("capture", ca.logic_and(swing, ca.fabs(dlt) > 1e-3 * hw3))
        T_sw = cut("capture", T_sw)
        T_sq = ca.if_else(swing, T_sw, T_sq)
        mode_sq = ca.if_else(swing, MODES["capture"], mode_sq)
    elif delta is not None:
        # band-corner capture: the swing's centre x3_c = x3_ref - m min(A, W) (x0 = x0_ss +
        # sigma (x3_c - x3_ref), inside the x0 band); m is the direction of motion.  Approaching
        # x3_ref with A <= W it is the swing that peaks exactly at x3_ref (then x_ss); otherwise
        # the brake at the band edge W, whose swing peaks beyond x3_ref and comes back with A <= W
        cap_args = (speed_halfwidth(pars), capture_torque_offset(pars, config, x0_ss),
                    capture_torque_min(pars) if config.current_std else None)
        hold = None
        if config.capture_hold > 0:
            # a capture under way goes on while its peak is within capture_hold standard deviations
            # of the estimate's error beyond where it may start (at most the margin-free share)
            pulled = config.capture_share - capture_share
            widen = pulled * min(1.0, config.capture_hold / config.margin_sigmas) if config.margin_sigmas > 0 else 0.0
            hold = (capture_prev, (capture_share + widen) * hw3)
        res = _corner_capture(ap, config, hw3, x, x0_ss, x3_ref, d, capture_share, *cap_args,
                              entry=config.capture_late, w_hold=hold)
        region = res[0]
        if config.capture_hold_band:
            # a capture under way goes on while the state is in the band (x0, x2, x3): from there
            # a period of the time-optimal law takes the torque out of its band; the LQR's entry
            # still sees the region itself (without lqr_in_capture the capture's end lets it in)
            wb = band_halfwidth(pars)
            inside = ca.logic_and(ca.logic_and(ca.fabs(x[0] - x0_ss) <= wb[0], ca.fabs(x[2]) <= wb[2]),
                                  ca.fabs(x[3] - x3_ref) <= wb[3])
            res = (ca.logic_or(region, ca.logic_and(capture_prev, inside)),) + tuple(res[1:])
        swing, T_sw = cut("capture", res[0]), cut("capture", res[1])
        in_region = cut("capture", region) if config.capture_hold_band else swing
        held = None
        if config.capture_late:
            # the wait's test is evaluated only where a capture would start (the lazy decision's
            # capture case; a capture under way, ``held``, never waits): the stage passes on
            # what the entry time needs
            parts = tuple(cut("capture", v) for v in res[2])
            held = cut("capture", ca.logic_and(res[0], capture_prev))
            T_wait, wait = _late_capture(ap, config, hw3, x, x0_ss, x3_ref, d, capture_share, cap_args, T_sw, parts,
                                         omega_m * pars.psi_m if config.back_emf else None)
            # the wait: one more period of expansion
            mode_wait = ca.if_else(wait, MODES["expansion"], MODES["capture"])
            T_sq = ca.if_else(held, T_sw, ca.if_else(swing, T_wait, T_sq))
            mode_sq = ca.if_else(held, MODES["capture"], ca.if_else(swing, mode_wait, mode_sq))
        else:
            T_sq = ca.if_else(swing, T_sw, T_sq)
            mode_sq = ca.if_else(swing, MODES["capture"], mode_sq)

    # 7. LQR takeover with hysteresis (level, T_lqr: lqr_law above)
    enter = level <= c_in
    if config.lqr_band_entry:
        # the LQR takes over only where its nominal loop keeps the state in the band for good
        H = band_keeping_rows(pars, config.lqr)
        reach = ca.mmax(ca.fabs(ca.mtimes(ca.DM(H), lqr_error(x, x3_ref, x0_ss))))
        enter = ca.logic_and(enter, reach <= 1.0)
    if delta is not None and not config.lqr_in_capture:
        enter = ca.logic_and(enter, ca.logic_not(in_region if config.corner_capture else swing))
    if config.use_lqr:
        active = ca.if_else(lqr_prev > 0.5, level <= c_out, enter)
        active = cut("capture" if delta is not None and not config.lqr_in_capture else "base", active)
    else:
        active = ca.SX(0.0)

    T_ref = ca.if_else(active, T_lqr, T_sq)
    T_ref = _clip(T_ref, -ap.x0_hat, ap.x0_hat)
    mode = ca.if_else(active, MODES["lqr"], mode_sq)
    return {
        "T_e_ref": T_ref,
        "mode": mode,
        "lqr_active": ca.if_else(active, 1.0, 0.0),
        "u_e": u_e,
        "alpha": alpha,
        "x_e": x_e,
        "x_r": x_r,
        "x_e0": x_e0,
        "x_r0": x_r0,
        "x_em": x_em,
        "x_rm": x_rm,
        "miss": ca.vertcat(m_e, m_0, m_m),
        "gamma_x3": g_now,
        "t_r": t_r,
        "lqr_level": level,
        "lqr_c_in": c_in,
        "lqr_c_out": c_out,
        # the decisions the lazy decision branches on (symbols there; not outputs)
        "_active": active,
        "_swing": swing if delta is not None else None,
        "_held": held if delta is not None and config.corner_capture else None,
        "_expand": expand,
    }


@lru_cache(maxsize=32)
def sqtoc_function(pars: DrivePars, config: SQTOCConfig | None = None) -> ca.Function:
    """The SQTOC as one named CasADi Function ``"sqtoc"``.

    Inputs
    ------
    x : (4,)
        Abstract state eq. (9): ``T_e`` [Nm], ``x1`` [rad/s], ``omega_m - omega_l`` [rad/s], ``T_s`` [Nm].
    d : scalar
        Load torque [Nm].
    x3_ref : scalar
        Torsional-torque reference [Nm] (clipped to the holdable range, eq. (14)).
    lqr_prev : scalar
        1 if the LQR was active at the previous sample, else 0 (the hysteresis memory).
    omega_m : scalar
        Motor electrical speed [rad/s]; used only with ``SQTOCConfig(back_emf=True)``.
    capture_prev : scalar
        1 if the band-corner capture produced the previous sample's reference (``mode ==
        MODES["capture"]``), else 0: the capture's hysteresis memory (``SQTOCConfig.capture_hold``).

    Outputs
    -------
    T_e_ref : torque reference for the inner loop, always finite, in ``[-x0_hat, x0_hat]``.
    mode : code from :data:`MODES`.
    lqr_active : 1 if the LQR produced ``T_e_ref``.
    u_e, alpha : expansion actuation eq. (33) and the actuation the decision implies [V].
    x_e, x_r : expansion prediction and rollback prediction with ``u = u_e`` (4,).
    x_e0, x_r0, x_em, x_rm : the same with ``u = 0`` and ``u = -u_e``.
    miss : (3,) signed misses ``s (x3_r - Gamma_23(x2_r))`` of the three plans (> 0: crossed).
    gamma_x3 : ``Gamma_23(x2)`` at the current state.
    t_r : rollback time of the ``u_e`` plan [s] (eqs. (43), (46)).
    lqr_level, lqr_c_in, lqr_c_out : the LQR cost-to-go ``e' P e`` and the entry/exit levels.
    """
    config = config or SQTOCConfig()
    x = ca.SX.sym("x", 4)
    d = ca.SX.sym("d")
    x3_ref = ca.SX.sym("x3_ref")
    lqr_prev = ca.SX.sym("lqr_prev")
    omega_m = ca.SX.sym("omega_m")
    capture_prev = ca.SX.sym("capture_prev")
    ex = sqtoc_expressions(pars, config, x, d, x3_ref, lqr_prev, omega_m, capture_prev=capture_prev)
    names = ["T_e_ref", "mode", "lqr_active", *PREDICTION_OUTPUTS]
    return ca.Function(
        "sqtoc",
        [x, d, x3_ref, lqr_prev, omega_m, capture_prev],
        [ex[n] for n in names],
        list(SQTOC_INPUTS),
        names,
    )


def _no_cut(group, v):
    return v


class _Cuts:
    """The cut points of the lazy SQTOC (:func:`sqtoc_lazy_function`).

    Called as ``cut(group, v)`` inside :func:`sqtoc_expressions`: returns a fresh SX symbol
    standing for the (non-constant) value ``v`` and records ``(symbol, v)`` under ``group``,
    the stage that computes it (``"base"``, ``"capture"``, ``"plan_e"``; the final case computes
    the rest from these)."""

    def __init__(self):
        self.groups = {}
        self.n = 0

    def __call__(self, group, v):
        if not isinstance(v, ca.SX) or v.is_constant():
            return v
        z = ca.SX.sym(f"{group}_{self.n}", v.shape)
        self.n += 1
        self.groups.setdefault(group, []).append((z, v))
        return z

    def resolved(self, group):
        """The symbols of ``group`` and their values in terms of the inputs and the earlier
        groups only (a value that uses another symbol of its own group gets that symbol's value)."""
        syms, vals = [], []
        for z, v in self.groups.get(group, []):
            vals.append(ca.substitute(v, ca.vertcat(*[ca.vec(a) for a in syms]), ca.vertcat(*[ca.vec(b) for b in vals]))
                        if syms else v)
            syms.append(z)
        return syms, vals


def _symbols(exprs):
    """The names of the free symbols of the SX expressions ``exprs``."""
    return {v.name() for e in exprs for v in ca.symvar(ca.SX(e))}


def _lazy_steps(config: SQTOCConfig, cuts: _Cuts, decisions: dict) -> list:
    """The stages of the lazy decision, in order: ``(group, decision)``; after each stage's
    group the ``decision`` (a key of ``decisions``; ``None``: none) ends the evaluation where it is 1."""
    capture = "capture" in cuts.groups
    active, swing, expand, held = (k if k in decisions else None for k in ("lqr", "capture", "expand", "held"))
    if capture and not config.lqr_in_capture:  # the LQR's entry needs the capture's test
        steps = [("base", None), ("capture", active), (None, swing)]
    elif capture and held is not None:  # a capture under way first (no wait's test), then one that starts
        steps = [("base", active), ("capture", held), (None, swing)]
    else:
        steps = [("base", active)] + ([("capture", swing)] if capture else [])
    return steps + [("plan_e", expand), ("plan_rest", None)]


@lru_cache(maxsize=32)
def sqtoc_lazy_function(pars: DrivePars, config: SQTOCConfig | None = None) -> ca.Function:
    """The SQTOC decision evaluated lazily: ``sqtoc(x, d, x3_ref, lqr_prev, omega_m, capture_prev) ->
    (T_e_ref, mode, lqr_active)``, the first three outputs of :func:`sqtoc_function`.

    An MX Function of SX stages and ``casadi.Function.conditional`` cases (C branches in the
    generated code, ``docs/codegen.md``), each stage evaluated only where the earlier ones have
    not decided:

    1. ``base``: the sanitised inputs, the LQR level and its takeover (hysteresis, band
       entry); where the LQR is active: the LQR torque, done;
    2. ``capture`` (settle-aware): the swing capture's test; where it applies: its torque, done;
    3. ``plan_e``: Gamma's per-period constants, the expansion sign, the prediction with
       ``u_e`` and its rollback; where it does not cross Gamma (``m_e <= 0``): expansion,
       saturation or reversal, done;
    4. the final case: the plans with ``0`` and ``-u_e`` and the blended or rollback actuation.

    The stages are the expressions of :func:`sqtoc_expressions` cut where their values pass
    from one stage to the next (the same operations on the same values); each final case is
    the SQTOC's outputs with the decisions taken on the way substituted (``tests/test_sqtoc_lazy.py``:
    the same outputs as :func:`sqtoc_function`).  With ``lqr_in_capture=False`` the capture's
    test comes before the LQR's entry, which needs it.
    """
    config = config or SQTOCConfig()
    raw = [ca.SX.sym("x", 4), ca.SX.sym("d"), ca.SX.sym("x3_ref"), ca.SX.sym("lqr_prev"), ca.SX.sym("omega_m"),
           ca.SX.sym("capture_prev")]
    names_in = list(SQTOC_INPUTS)
    names_out = ["T_e_ref", "mode", "lqr_active"]
    cuts = _Cuts()
    ex = sqtoc_expressions(pars, config, *raw[:5], cut=cuts, capture_prev=raw[5])
    outs = [ex[n] for n in names_out]
    decisions = {}
    for k, v in (("lqr", ex.get("_active")), ("capture", ex.get("_swing")), ("expand", ex.get("_expand")),
                 ("held", ex.get("_held"))):
        if isinstance(v, ca.SX) and v.is_symbolic():
            decisions[k] = v
    steps = _lazy_steps(config, cuts, decisions)
    groups = {g: cuts.resolved(g) for g in cuts.groups}
    # a group passes on only what a later stage or a final case reads
    leaf_syms = _symbols(outs) | {z.name() for z in decisions.values()}
    for g in reversed([g for g, _ in steps if g in groups]):
        syms, vals = groups[g]
        keep = [i for i, z in enumerate(syms) if _symbols([z]) & leaf_syms]
        groups[g] = ([syms[i] for i in keep], [vals[i] for i in keep])
        leaf_syms |= _symbols(groups[g][1])

    def packed(syms):
        return ca.vertcat(*[ca.vec(z) for z in syms]) if syms else ca.SX(0, 1)

    # after the first stage the others read its (sanitised) values only, not the raw inputs
    later = outs + [v for g, (_, vals) in groups.items() if g != steps[0][0] for v in vals]
    raw_later = bool(_symbols(later) & _symbols(raw))

    def sx_inputs(done):
        return (raw if raw_later or not done else []) + [packed(groups[g][0]) for g in done]

    def leaf(done, fixed, name):
        """The final case: the outputs with the decisions ``fixed`` substituted (SX)."""
        sx_in = sx_inputs(done)
        z, c = packed([z for z, _ in fixed]), packed([c for _, c in fixed])
        res = [ca.densify(ca.substitute(o, z, c) if fixed else o) for o in outs]
        free = _symbols(res) - _symbols(sx_in)
        if free:
            raise TscontrolError(f"lazy SQTOC: a final case reads values no stage computed: {sorted(free)}")
        return ca.Function(name, sx_in, ca.cse(res))

    def case(k, done, fixed, name):
        """The stages from ``k`` on as a Function ``name`` of ``sx_inputs(done)`` (MX; the final
        case itself where no stage is left)."""
        if all((g is None or g not in groups) and label is None for g, label in steps[k:]):
            return leaf(done, fixed, "sqtoc_case_plans")
        mx_in = [ca.MX.sym(f"a{i}", v.sparsity()) for i, v in enumerate(sx_inputs(done))]
        return ca.Function(name, mx_in, level(k, done, fixed, mx_in))

    def level(k, done, fixed, vals):
        """The outputs (MX) of the stages from ``k`` on, given the values ``vals`` of
        ``sx_inputs(done)``."""
        if k == len(steps):
            return leaf(done, fixed, "sqtoc_case_plans").call(vals)
        g, label = steps[k]
        dec = decisions[label] if label is not None else None
        index = None
        if g is not None and g in groups:
            # the stage's values, and the decision as an output of its own where it computes it
            own = dec is not None and dec.name() in _symbols(groups[g][0])
            z_own = {z.name(): v for z, v in zip(groups[g][0], groups[g][1]) if z.is_scalar()}
            extra = [z_own[dec.name()]] if own else []
            stage = ca.Function(f"sqtoc_stage_{g}", sx_inputs(done), ca.cse([packed(groups[g][1]), *extra]))
            res = stage.call(vals)
            vals = (vals if raw_later or done else []) + [res[0]]
            done = done + [g]
            index = res[1] if own else None
        if label is None:
            return level(k + 1, done, fixed, vals)
        if index is None:  # decided by a value of an earlier stage
            for gi, gname in enumerate(done):
                syms = groups[gname][0]
                hit = [i for i, z in enumerate(syms) if dec.name() in _symbols([z])]
                if hit:
                    index = vals[len(vals) - len(done) + gi][sum(z.numel() for z in syms[: hit[0]])]
                    break
            else:
                raise TscontrolError(f"lazy SQTOC: no stage computes the decision {label!r}")
        rest = case(k + 1, done, fixed + [(dec, ca.SX(0.0))], f"sqtoc_after_{label}")
        final = leaf(done, fixed + [(dec, ca.SX(1.0))], f"sqtoc_case_{label}")
        return ca.Function.conditional(f"sqtoc_if_{label}", [rest], final).call([index, *vals])

    mx = [ca.MX.sym(n, v.sparsity()) for n, v in zip(names_in, raw)]
    return ca.Function("sqtoc", mx, level(0, [], [], mx), names_in, names_out)


def sqtoc_numeric(pars: DrivePars, x, d, x3_ref, lqr_prev=0.0, omega_m=0.0, config=None, capture_prev=0.0) -> dict:
    """Evaluate the SQTOC once and return a dict of numpy values (for tests and plots)."""
    f = sqtoc_function(pars, config)
    out = f(x=np.asarray(x, float), d=d, x3_ref=x3_ref, lqr_prev=lqr_prev, omega_m=omega_m, capture_prev=capture_prev)
    return {k: (np.asarray(v).ravel() if v.numel() > 1 else float(v)) for k, v in out.items()}
