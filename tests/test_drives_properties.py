"""Property tests over the drive sweep's ranges (issue 16; ``benchmarks/bench_drives.py``).

Drives are drawn from the benchmark's ranges.  Every drive is either refused with a
:class:`~tscontrol.errors.ParameterError` that names a parameter or the deployed-loop
reason, or accepted; for an accepted one the deployed reference limit is the checked one
and, on a short step run of the deployed loop, the invariants that hold over the whole
sweep: finite outputs, duty cycles in [0, 1], ``|i_s| <= 1.02 I_max``; the derived tuning
(:mod:`tscontrol.control.tuning`) meets its stated margin on the linearised speed cascade, or
the drive (or its speed mode) is refused naming why.  (The standstill and time goals do not
hold on every drive yet: see the benchmark's table.)
"""

import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from tscontrol import DrivePars, ParameterError, UnreachableReferenceError
from tscontrol.params import MIN_RESONANCE_SAMPLES, MIN_TORQUE_SLEW_PERIODS
from tscontrol.sim.scenarios import check_deployable, check_deployed_reachable, deployed_reachable_range, run_drive_step

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_drives import draw_drive  # noqa: E402

seeds = st.integers(min_value=0, max_value=2**32 - 1)


def _drive(seed):
    d = draw_drive(np.random.default_rng(seed))
    d.pop("f_res")
    return d


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seeds)
def test_every_drawn_drive_is_accepted_or_refused_naming_why(seed):
    d = _drive(seed)
    try:
        pars = DrivePars(**d)
        # the deployed cascade plans with 0.98 I_max: a drive just above the negligible-torque
        # bound is refused here, naming I_max; or the estimation noise fills the LQR region
        check_deployable(pars)
    except ParameterError as exc:
        assert (exc.key in d and exc.key in str(exc)) or "estimation noise fills" in str(exc), str(exc)
        return
    a = pars.abstract
    assert 2 * math.pi / (a.omega_c * a.h) >= MIN_RESONANCE_SAMPLES
    assert a.x0_hat >= MIN_TORQUE_SLEW_PERIODS * a.u_hat * a.h / a.tau0
    lo, hi = deployed_reachable_range(pars)
    alo, ahi = a.reachable_range()
    assert alo < lo < 0 < hi < ahi
    check_deployed_reachable(pars, hi)
    with pytest.raises(UnreachableReferenceError):  # one unit of the last printed digit beyond
        check_deployed_reachable(pars, float(f"{hi:.4g}") + 10 ** (math.floor(math.log10(hi)) - 3))


@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seeds)
def test_deployed_step_keeps_the_current_limit_on_drawn_drives(seed):
    d = _drive(seed)
    try:
        pars = DrivePars(**d)
        check_deployable(pars)
    except ParameterError as exc:
        assert str(exc)
        return
    _, hi = deployed_reachable_range(pars)
    run = run_drive_step(pars, -round(0.8 * hi, 4), duration=0.01)
    duty = np.column_stack([run[k] for k in ("duty_a", "duty_b", "duty_c")])
    assert np.all(np.isfinite(run.Y))
    assert np.all((duty >= 0) & (duty <= 1))
    assert run.i_s.max() <= 1.02 * pars.I_max


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seeds)
@example(seed=181665699)  # speed mode refused for the encoder's count edge (rule 4), not for the decay
def test_derived_tuning_meets_its_margin_or_names_why_on_drawn_drives(seed):
    from tscontrol.control.lqr import MAX_NOISE_LEVEL
    from tscontrol.control.speed import pi_gains
    from tscontrol.control.tuning import TuningConfig, decay_rate, derive_tuning, speed_cascade_jacobian

    d = _drive(seed)
    try:
        pars = DrivePars(**d)
    except ParameterError:
        return
    try:
        t = derive_tuning(pars)
    except ParameterError as exc:
        # accepted at I_max, refused at the planning current 0.98 I_max (just above the
        # negligible-torque bound): the deployed-loop check refuses it for the same reason
        assert exc.key in d and exc.key in str(exc), str(exc)
        with pytest.raises(ParameterError, match=str(exc.key)):
            check_deployable(pars)
        return
    assert t.sigma_Te > 0 and 0 < t.sigma_Tl_rate <= t.sigma_Tl_rate_scaled
    assert 2.0 <= t.leave_fraction <= TuningConfig().max_leave_fraction
    if t.noise_level > MAX_NOISE_LEVEL:  # refused by the deployed-loop check, naming why
        with pytest.raises(ParameterError, match="estimation noise fills"):
            check_deployable(pars)
        return
    check_deployable(pars)
    if t.speed_refusal is not None:  # rule 4's two refusals, each named by the speed-mode check
        from tscontrol.control.tuning import ENCODER_REFUSAL

        kind = "no speed-PI f_n" if "no speed-PI f_n" in t.speed_refusal else ENCODER_REFUSAL
        assert kind in t.speed_refusal, t.speed_refusal
        with pytest.raises(ParameterError, match=re.escape(kind)):
            check_deployable(pars, speed_mode=True)
        return
    check_deployable(pars, speed_mode=True)
    assert 0 < t.f_n <= pars.abstract.f_c / 6 * (1 + 1e-12)
    rate = decay_rate(speed_cascade_jacobian(pars, t.config), *pi_gains(pars, t.config.speed))
    assert rate >= TuningConfig().decay_fraction * 2 * math.pi * t.f_n * (1 - 1e-9)


def test_the_sweeps_summary_lists_each_failure_with_its_figure():
    """``bench_drives.py --summary`` prints each failing drive's figures (the README's list)."""
    from bench_drives import _failure_figure

    row = {"fails": ["step30 time 1.85x", "still_noise |T_e| 2.2%", "step80 5 LQR exits"],
           "step30": {"ratio": 1.8512, "ratio_noise_free": 1.0068}, "still_noise": {"Te_frac": 0.022469}}
    assert [_failure_figure(row, f) for f in row["fails"]] == [
        "30 % step 1.85x (1.01x without noise)", "standstill with noise |T_e| 2.25 % of x0_hat", "step80 5 LQR exits"]
    row = {"fails": ["step80 time 1.52x"], "step80": {"ratio": 1.524}}  # not run again without noise
    assert _failure_figure(row, row["fails"][0]) == "80 % step 1.52x"
