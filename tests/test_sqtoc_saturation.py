"""The saturation-aware miss of the SQTOC (``SQTOCConfig.saturation_aware``, beyond the paper).

Where the rollback runs into the torque limit beyond the tip of Gamma's hold arc, the paper's
miss compares the cut point with Gamma's tip value; the default judges the swing the state
then holds at the limit.  Checked against an independent re-simulation of that held swing
(the closed-form flow with ``u = 0``) and, on the two worst cases of the issue's 1000-case run,
against the admissible sampled settle optimum (an exact LP, HiGHS).
"""

import dataclasses

import numpy as np
import pytest

from tscontrol.cases import generate_cases
from tscontrol.control.sqtoc import SQTOCConfig, settle_halfwidth, settle_margin, sqtoc_numeric
from tscontrol.models.abstract import closed_form_response, steady_state
from tscontrol.models.gamma import gamma_branches
from tscontrol.optimal import sampled_limit
from tscontrol.sim.abstract_loop import simulate_abstract

#: The cases of ``generate_cases(pars, 1000, 0)`` where the rule changes the closed loop (the only
#: two of the issue's 1050; ``benchmarks/bench_sqtoc_gap.py --n 1000 --small 50 --no-stpm``):
#: ``x0_ss`` within 9 band half-widths of the limit the rollback runs into, the shaft swinging.
WORST = (765, 971)

PAPER_MISS = dataclasses.replace(SQTOCConfig(), saturation_aware=False)


@pytest.fixture(scope="module")
def worst_cases(pars):
    cases = generate_cases(pars, max(WORST) + 1, 0)
    return {i: cases[i] for i in WORST}


def test_presets():
    assert SQTOCConfig().saturation_aware and SQTOCConfig.settle().saturation_aware
    assert not SQTOCConfig.paper().saturation_aware and not SQTOCConfig.equilibrium().saturation_aware


@pytest.mark.parametrize("index", WORST)
def test_the_miss_is_the_held_swings_overshoot_of_gammas_hold_arc(pars, worst_cases, index):
    """On the periods of the worst cases where the rule applies: the rollback ends at the limit
    ``-s x0_hat`` with ``s x2 > r_b``, and the miss equals how far the swing held there from the cut
    point (re-simulated, ``u = 0``) peaks beyond the peak of Gamma's hold arc, in ``x3`` [Nm].  On
    at least one of them the paper's miss has the other sign: the decision changes."""
    ap = pars.abstract
    c = worst_cases[index]
    cfg = SQTOCConfig()
    run = simulate_abstract(pars, c, duration=0.004, config=PAPER_MISS)
    delta = settle_margin(pars, cfg)[0] * settle_halfwidth(pars) * ap.sigma
    up, dn = gamma_branches(ap, c.x3_ref, c.d, delta)  # at omega_m = 0 the back-EMF variant's are these
    x0_ss, x1_ss, _, _ = steady_state(ap, c.x3_ref, c.d)
    t = np.linspace(0.0, 2 * np.pi / ap.omega_c, 20001)
    applied, flipped = 0, 0
    for k in range(40):
        new = sqtoc_numeric(pars, run.x[k], c.d, c.x3_ref, 0.0, 0.0, cfg)
        old = sqtoc_numeric(pars, run.x[k], c.d, c.x3_ref, 0.0, 0.0, PAPER_MISS)
        if new["miss"][0] == old["miss"][0]:
            continue
        applied += 1
        s = float(np.sign(new["u_e"]))
        x_r = new["x_r"]
        r_b = float((up if s > 0 else dn)[3])
        assert x_r[0] == pytest.approx(-s * ap.x0_hat, abs=1e-9 * ap.x0_hat)
        assert s * x_r[2] > r_b
        x3_held = closed_form_response(ap, t, np.repeat(x_r[:, None], t.size, axis=1), c.d, 0.0)[3]
        peak_held = s * np.max(s * x3_held)
        peak_gamma = (-s * ap.x0_hat - (x1_ss - s * r_b) / ap.k1) / ap.sigma
        assert new["miss"][0] == pytest.approx(s * (peak_held - peak_gamma), rel=1e-6, abs=1e-9)
        assert new["miss"][0] > 0
        flipped += old["miss"][0] <= 0
    assert applied >= 3 and flipped >= 1


@pytest.mark.parametrize("index", WORST)
def test_worst_cases_settle_near_the_admissible_optimum(pars, worst_cases, index):
    """The default settles within 8 % of the admissible sampled settle optimum (M = 120, the
    issue's worst-case goal; measured 3.1 % and 0.6 % sooner than it) on both, within the torque limit
    and without leaving the band; with the paper's miss it was 13-45 % after it."""
    ap = pars.abstract
    c = worst_cases[index]
    b = sampled_limit(pars, c.x_init, c.x3_ref, c.d, target="settle", M=120)
    run = simulate_abstract(pars, c, duration=0.06, config=SQTOCConfig())
    assert run.time_to_band() <= 1.08 * b.T
    assert run.max_abs_x0() <= ap.x0_hat + 1e-9
    assert not run.leaves_band_after_entry()
    before = simulate_abstract(pars, c, duration=0.06, config=PAPER_MISS).time_to_band()
    assert before > 1.13 * b.T
