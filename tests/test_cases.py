import numpy as np
import pytest

from tscontrol.cases import Case, generate_cases, make_case, step_case
from tscontrol.targets import band_halfwidth, time_to_band


def test_cases_are_reproducible_one_by_one(pars):
    cases = generate_cases(pars, 20, seed=7)
    assert make_case(pars, 7, 13) == cases[13]
    assert generate_cases(pars, 5, seed=7) == cases[:5]
    assert generate_cases(pars, 5, seed=8) != cases[:5]
    assert Case.from_dict(cases[3].to_dict()) == cases[3]


def test_cases_are_consistent_and_reachable(pars):
    a = pars.abstract
    cases = generate_cases(pars, 300, seed=1)
    for c in cases:
        x = np.array(c.x_init)
        assert abs(x[1] - a.k1 * (x[0] - a.sigma * x[3])) < 1e-9  # on the invariant manifold
        assert abs(x[0]) < a.x0_hat and abs(c.d) <= 3.0
        a.check_reachable(c.x3_ref, c.d)
        assert abs(c.step) >= 0.5
        # initial state is a steady state of some reference, possibly with a shaft oscillation
        assert np.hypot(x[1] + a.k_d / a.omega_c * c.d, x[2]) <= 15.0 + 1e-9
    assert 0.3 < np.mean([c.oscillating for c in cases]) < 0.7
    assert 0.3 < np.mean([c.omega_l0 != 0 for c in cases]) < 0.7
    steps = np.array([c.step for c in cases])
    assert steps.min() < -10 and steps.max() > 10  # covers large steps both ways


def test_mismatch_factors(pars):
    c = make_case(pars, 3, 0, mismatch=0.2)
    assert set(c.plant_factors) == {"J_m", "J_l", "c", "L_q", "psi_m"}
    assert all(0.8 <= f <= 1.2 for f in c.plant_factors.values())
    assert c.plant_pars(pars).J_m == pytest.approx(pars.J_m * c.plant_factors["J_m"])


def test_band_and_time_to_band(pars):
    hw = band_halfwidth(pars)
    a = pars.abstract
    assert hw == pytest.approx([0.02 * a.x0_hat, 0.02 * a.r, 0.02 * a.r, 0.02 * a.x0_hat / a.sigma])
    xss = np.zeros(4)
    t = np.arange(6.0)
    x = np.zeros((6, 4))
    x[:, 3] = [1.0, 0.1, 1.0, 0.1, 0.0, 0.0]
    assert time_to_band(t, x, xss, hw) == 3.0
    x[-1, 3] = 1.0
    assert time_to_band(t, x, xss, hw) == float("inf")


def test_step_case_fig4(pars):
    c = step_case(pars, -7.3)
    assert c.x_init == (0.0, 0.0, 0.0, 0.0) and c.x3_ref == -7.3
