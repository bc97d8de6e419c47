"""Protection layer of the controller: latched trips, data and timing faults, the safe state.

Part of ``controller_step`` (SX, so the generated C does the same).  Every period
:func:`data_checks` looks at the *raw* inputs before anything else touches them, and
:func:`safety_expressions` applies the latched trips.  The full description (each fault,
its detection rule, the reaction, the recovery, what a C caller must provide) is in
``docs/safety.md``; in short:

Latched trips (only ``Controller.reset()``, a new memory vector, clears them)

* **over-current**: a measured phase current, or the measured ``|i_s|``, above
  ``trip_current * I_max`` (default 1.3);
* **dc link** outside ``[v_dc_min, v_dc_max] * v_dc`` (default 0.5 and 1.3).

Transient faults (the controller recovers by itself after ``recovery_samples`` valid samples)

* **current sample**: a phase current not finite or ``|i| > current_plausible * I_max``, or
  ``|i_a + i_b + i_c| > current_sum_tolerance * I_max`` (a star-connected machine has no
  zero-sequence current: a broken sensor or a ground fault);
* **encoder sample**: ``theta_enc`` not finite or ``|theta_enc| > theta_enc_max`` [rad], or
  more than ``innovation_max`` [rad el.] from the Kalman filter's confident prediction (a
  glitch; checked in ``controller_step``);
* **dc-link sample**: ``v_dc`` not finite;
* **reference**: ``ref`` not finite;
* **stale sample**: ``sample_seq`` equal to the previous one (the ADC / encoder delivered
  no new conversion);
* **missed period**: ``tick`` is not the previous ``tick + 1`` modulo ``COUNTER_MODULUS``
  (the controller did not run for one or more periods: an overrun).

The safe state: duty cycles ``0.5, 0.5, 0.5`` (equal duties on the three legs of the
centred PWM: zero line-to-line voltage over the whole period, half of it in ``000`` and half
in ``111``, i.e. the active short circuit of the windings) and a zero torque reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from tscontrol.params import DrivePars

#: Period and sample counters are taken modulo this (a ``uint16_t`` in C).
COUNTER_MODULUS = 65536
#: A real number is "finite" when ``|x| <= FINITE_BOUND`` (False for NaN and +-inf; works in
#: float and double C without ``isfinite`` or ``-ffast-math`` surprises).
FINITE_BOUND = 1e30
#: The duty cycles of the safe state (zero vector for the whole period).
ZERO_VECTOR_DUTY = 0.5

#: Bits of ``diag["fault_flags"]`` (``TSC_FAULT_*`` in the generated C).
FAULT_BITS = {
    "over_current": 1,      # latched
    "dc_link": 2,           # latched
    "current_sample": 4,    # transient: NaN/inf/implausible current or current sum
    "encoder_sample": 8,    # transient: NaN/inf/implausible encoder angle
    "dc_link_sample": 16,   # transient: NaN/inf dc-link measurement
    "reference": 32,        # transient: NaN/inf reference
    "stale_sample": 64,     # transient: sample_seq did not advance
    "missed_period": 128,   # transient: tick did not advance by exactly one
    "recovering": 256,      # valid data again, waiting for recovery_samples of them
}
LATCHED_BITS = FAULT_BITS["over_current"] | FAULT_BITS["dc_link"]


def fault_names(flags) -> list[str]:
    """The names of the bits set in a ``fault_flags`` value."""
    f = int(round(float(flags)))
    return [name for name, bit in FAULT_BITS.items() if f & bit]


@dataclass(frozen=True)
class SafetyConfig:
    """Trip levels, plausibility limits and the recovery (``enabled=False`` removes the layer).

    Parameters
    ----------
    trip_current : float
        Over-current trip, fraction of ``I_max`` (latched).
    v_dc_min, v_dc_max : float
        dc-link window, fractions of the nominal ``v_dc`` (latched).
    current_plausible : float
        A current reading beyond ``current_plausible * I_max`` is implausible (also trips).
    current_sum_tolerance : float
        Largest ``|i_a + i_b + i_c|`` [fraction of ``I_max``] of a healthy sample.
    theta_enc_max : float
        Largest plausible ``|theta_enc|`` [rad] (pass the angle within a few turns).
    recovery_samples : int
        ``K``: consecutive valid samples before the controller leaves the safe state (>= 1).
    innovation_max : float or None
        An encoder angle more than this [rad el.] from the Kalman filter's prediction, while
        the filter is confident (angle standard deviation below a fifth of it), is an encoder
        glitch (``encoder_sample``); ``None``: no check.  Normal operation stays below
        0.015 rad el. (Fig. 5 on drive-pwm, also with +-20 % inertia / stiffness mismatch).
    """

    enabled: bool = True
    trip_current: float = 1.3
    v_dc_min: float = 0.5
    v_dc_max: float = 1.3
    current_plausible: float = 10.0
    current_sum_tolerance: float = 0.2
    theta_enc_max: float = 1e6
    recovery_samples: int = 8
    innovation_max: float | None = 0.5


def _finite(x, bound=FINITE_BOUND):
    return ca.fabs(x) <= bound  # False for NaN and +-inf


def _counter_checks(value, last):
    """``(bad, in_range, advanced, equal)`` of a counter against its previous value."""
    M = float(COUNTER_MODULUS)
    in_range = ca.logic_and(value >= 0, value < M)  # False for NaN
    off = value < 0  # finite negative: the caller has no counter (check off)
    have_last = last >= 0
    diff = value - last
    advanced = ca.logic_or(diff == 1, diff == 1 - M)
    bad = ca.logic_and(ca.logic_not(in_range), ca.logic_not(off))
    return bad, in_range, ca.logic_and(ca.logic_and(in_range, have_last), advanced), \
        ca.logic_and(ca.logic_and(in_range, have_last), diff == 0), have_last


def data_checks(pars: DrivePars, cfg: SafetyConfig, i_abc, theta_enc, v_dc, ref, tick, sample_seq,
                last_tick, last_seq):
    """Checks of the raw inputs of one period (SX).

    Returns a dict: ``bits`` (the transient fault bits of this sample, a float),
    ``valid`` (no transient fault), ``sample_ok`` (the currents and the angle are finite,
    plausible and fresh: the filter may use them), ``missed_periods`` (how many periods the
    controller missed, 0 if none or unknown), the sanitised inputs ``i_abc, theta_enc, v_dc, ref``
    (non-finite entries replaced by 0, 0, the nominal ``v_dc`` and 0; NaN never reaches the
    rest of the cascade) and the counters to store, ``tick_next``, ``seq_next`` (-1: none).
    """
    I_max = pars.I_max
    i_ok = [_finite(i_abc[k], cfg.current_plausible * I_max) for k in range(3)]
    i_used = ca.vertcat(*[ca.if_else(_finite(i_abc[k]), i_abc[k], 0.0) for k in range(3)])
    i_sum_ok = _finite(i_used[0] + i_used[1] + i_used[2], cfg.current_sum_tolerance * I_max)
    cur_ok = ca.logic_and(ca.logic_and(i_ok[0], i_ok[1]), ca.logic_and(i_ok[2], i_sum_ok))
    th_ok = _finite(theta_enc, cfg.theta_enc_max)
    v_ok = _finite(v_dc)
    ref_ok = _finite(ref)
    t_bad, t_in, t_adv, _, t_have = _counter_checks(tick, last_tick)
    s_bad, s_in, _, s_eq, _ = _counter_checks(sample_seq, last_seq)
    missed = ca.logic_or(t_bad, ca.logic_and(ca.logic_and(t_in, t_have), ca.logic_not(t_adv)))
    stale = ca.logic_or(s_bad, s_eq)
    B = FAULT_BITS
    terms = [
        (ca.logic_not(cur_ok), B["current_sample"]), (ca.logic_not(th_ok), B["encoder_sample"]),
        (ca.logic_not(v_ok), B["dc_link_sample"]), (ca.logic_not(ref_ok), B["reference"]),
        (stale, B["stale_sample"]), (missed, B["missed_period"]),
    ]
    bits = 0.0
    for cond, bit in terms:
        bits = bits + ca.if_else(cond, float(bit), 0.0)
    valid = bits < 0.5
    M = float(COUNTER_MODULUS)
    diff = tick - last_tick
    gap = diff - 1.0 + ca.if_else(diff <= 0, M, 0.0)  # periods missed (modulo 2^16)
    sample_ok = ca.logic_and(ca.logic_and(cur_ok, th_ok), ca.logic_not(stale))
    return {
        "bits": bits,
        "sample_ok": sample_ok,
        "missed_periods": ca.if_else(ca.logic_and(ca.logic_and(t_in, t_have), missed), gap, 0.0),
        "valid": valid,
        "i_abc": i_used,
        "theta_enc": ca.if_else(th_ok, theta_enc, 0.0),
        "v_dc": ca.if_else(v_ok, v_dc, float(pars.v_dc)),
        "ref": ca.if_else(ref_ok, ref, 0.0),
        "tick_next": ca.if_else(t_in, tick, -1.0),
        "seq_next": ca.if_else(s_in, sample_seq, -1.0),
    }


def safety_expressions(pars: DrivePars, cfg: SafetyConfig, i_abc, i_s, v_dc, fault_prev, duty, safe=None):
    """``(duty_out, latched)``: the duty cycles after the protection and the latched trip bits.

    ``fault_prev``: the latched bits of the previous period (memory entry ``fault``:
    1 over-current, 2 dc link).  ``safe``: the transient safe state (SX bool) or None.
    While a trip is latched, or in the safe state, the duty cycles are the zero vector.
    """
    if not cfg.enabled:
        return duty, ca.DM(0.0)
    I_trip = cfg.trip_current * pars.I_max
    over = ca.logic_or(ca.mmax(ca.fabs(i_abc)) > I_trip, i_s > I_trip)
    dc_bad = ca.logic_or(v_dc < cfg.v_dc_min * pars.v_dc, v_dc > cfg.v_dc_max * pars.v_dc)
    # bit 1 (an old memory's 1.0 is over-current): fmod(f, 2) > 0.5 of f = max(fault_prev, 0), written
    # f - 2 floor(f/2), which is exact for every f >= 0 (f/2 and 2 floor(f/2) are, and so is the
    # difference of two reals within a factor 2 of each other), without the library's fmod
    f = ca.fmax(fault_prev, 0.0)
    oc_prev = f - 2.0 * ca.floor(0.5 * f) > 0.5
    dc_prev = fault_prev > 1.5  # bit 2
    oc = ca.logic_or(oc_prev, over)
    dc = ca.logic_or(dc_prev, dc_bad)
    latched = ca.if_else(oc, float(FAULT_BITS["over_current"]), 0.0) + ca.if_else(dc, float(FAULT_BITS["dc_link"]), 0.0)
    off = latched > 0.5
    if safe is not None:
        off = ca.logic_or(off, safe)
    duty_out = ca.if_else(off, ca.DM([ZERO_VECTOR_DUTY] * 3), duty)
    return duty_out, latched
