"""The sampled-time limit N* (HiGHS LP feasibility + bisection) and its continuous-time limit."""

import math

import numpy as np
import pytest

from tscontrol.cases import generate_cases, step_case
from tscontrol.errors import InfeasibleTargetError, UnreachableReferenceError
from tscontrol.optimal import AbstractSTPM, SampledLimit, sampled_limit


def test_N_star_is_certified_minimal(pars):
    """N* reaches the target, N*-1 does not (LP infeasible), with or without a hint."""
    c = generate_cases(pars, 1, seed=4)[0]
    s = SampledLimit(pars)
    r = s.solve(c.x_init, c.x3_ref, c.d, target="point")
    x_ss = s.am.x_ss(c.x3_ref, c.d)
    assert np.allclose(r.x[-1], x_ss, atol=1e-6 * 2 * pars.abstract.r)
    assert s._lp(r.N - 1, np.array(c.x_init), c.d, x_ss, "point") is None
    for hint in (r.N - 7, r.N + 13):
        assert s.solve(c.x_init, c.x3_ref, c.d, target="point", N_hint=hint).N == r.N
    assert r.T == pytest.approx(r.N * pars.h)


def test_sampled_optimum_converges_to_the_stpm_as_h_shrinks(pars):
    """N*(h) h -> T_STPM from above, within about one sample, as h is halved."""
    c = step_case(pars, -7.3)
    T = AbstractSTPM(pars).solve(c.x_init, c.x3_ref, c.d, target="point").T
    for k in range(4):
        h = pars.h / 2**k
        r = sampled_limit(pars, c.x_init, c.x3_ref, c.d, target="point", h=h, N_hint=math.ceil(T / h))
        assert 0.0 <= r.T - T < 1.5 * h  # the gap shrinks with h: T_STPM is the limit


def test_sampled_limit_errors(pars):
    with pytest.raises(UnreachableReferenceError):
        sampled_limit(pars, np.zeros(4), -30.0, 0.0)
    with pytest.raises(InfeasibleTargetError):
        sampled_limit(pars, [0.0, 50.0, 0.0, 0.0], 1.0, 0.0, target="point")
    r = sampled_limit(pars, step_case(pars, 1.0, x3_from=1.0).x_init, 1.0, 0.0, target="band")
    assert r.N == 0 and r.T == 0.0


def test_a_reused_solver_equals_a_fresh_one_on_every_case(pars):
    """The constraint matrices are cached per LP shape: one solver reused across cases (and
    across targets, which share shapes) gives each case's ``N*``, inputs and settle bracket of a
    solver built for that case alone, bit for bit (a wrong cache key would mix two cases)."""
    reused = SampledLimit(pars)
    for c in generate_cases(pars, 4, seed=4):
        for t in ("band", "point"):
            a, b = reused.solve(c.x_init, c.x3_ref, c.d, target=t), SampledLimit(pars).solve(c.x_init, c.x3_ref, c.d, target=t)
            assert (a.N, a.status) == (b.N, b.status) and np.array_equal(a.u, b.u)
        a, b = reused.settle_bracket(c.x_init, c.x3_ref, c.d, M=30), SampledLimit(pars).settle_bracket(c.x_init, c.x3_ref, c.d, M=30)
        assert (a.N_lower, a.N_upper) == (b.N_lower, b.N_upper)
