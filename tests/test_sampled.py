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


def test_cached_lp_hands_highs_what_linprog_does(pars):
    """The cached LP (matrices built once per shape) gives the status and the input sequence
    of ``linprog(method="highs")`` on the same matrices, bit for bit: feasible and infeasible
    band, point and settle LPs."""
    from scipy.optimize import linprog

    from tscontrol.optimal.sampled import _LP

    s = SampledLimit(pars)
    c = generate_cases(pars, 1, seed=4)[0]
    x_init = np.asarray(c.x_init, float)
    x_ss = s.am.x_ss(c.x3_ref, c.d)
    calls = []
    orig = _LP.solve

    def spy(self, b_ub, b_eq, lb, ub, method="highs"):
        out = orig(self, b_ub, b_eq, lb, ub, method)
        calls.append((self, b_ub, b_eq, lb, ub, method, out))
        return out

    N = {t: s.solve(c.x_init, c.x3_ref, c.d, target=t).N for t in ("band", "point")}
    b = s.settle_bracket(c.x_init, c.x3_ref, c.d, M=30)
    _LP.solve = spy
    try:
        for t in ("band", "point"):
            for n in (N[t] - 1, N[t]):
                s._lp(n, x_init, c.d, x_ss, t)
        for n, end in ((b.N_upper - 1, True), (b.N_upper, True), (b.N_lower - 1, False), (b.N_lower, False)):
            s._settle_lp(n, 30, x_init, c.d, x_ss, end)
    finally:
        _LP.solve = orig
    assert len(calls) >= 8
    seen = []
    for lp, b_ub, b_eq, lb, ub, method, (status, x, _) in calls:
        r = linprog(np.zeros(lp.n), A_ub=lp.A_ub, b_ub=b_ub, A_eq=lp.A_eq, b_eq=b_eq,
                    bounds=list(zip(lb, ub)), method=method)
        assert status == r.status
        seen.append(status)
        if status == 0:
            assert np.array_equal(x, r.x)
    assert seen.count(0) >= 4 and seen.count(2) >= 3
