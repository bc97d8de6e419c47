"""The kept HiGHS models of the sampled limits agree with the LPs rebuilt per ``N``.

``tests/sampled_reference.py`` is the construction before the kept models (every LP rebuilt,
``scipy.optimize.linprog``): the same ``N*`` (band and point) and the same settle brackets.
"""

import math
import pickle

import numpy as np
import pytest
from sampled_reference import SampledLimit as ReferenceSampledLimit

import tscontrol.optimal.sampled as sampled_mod
from tscontrol.cases import generate_cases, step_case
from tscontrol.errors import InputError, SolverError
from tscontrol.optimal import SampledLimit, sampled_limit
from tscontrol.params import DrivePars


def _cases(pars):
    return generate_cases(pars, 4, seed=3) + [step_case(pars, -7.3), step_case(pars, -9.61, -9.95, -2.39),
                                              step_case(pars, 1.0, x3_from=1.0)]


@pytest.mark.parametrize("target", ["band", "point"])
def test_N_star_equals_the_rebuilt_lps(pars, target):
    """Same N* as the reference on every case, with the hint the harness passes and without one;
    the input found is admissible and reaches the target (re-simulated with the ZOH step)."""
    new, ref = SampledLimit(pars), ReferenceSampledLimit(pars)
    a = pars.abstract
    for c in _cases(pars):
        r0 = ref.solve(c.x_init, c.x3_ref, c.d, target=target)
        for hint in (None, max(1, r0.N - 3), r0.N + 5):
            r = new.solve(c.x_init, c.x3_ref, c.d, target=target, N_hint=hint)
            assert r.N == r0.N  # the reference's N* does not depend on the hint (certified bracket)
        assert np.all(np.abs(r.u) <= a.u_hat * (1 + 1e-9))
        x = np.array(c.x_init, float)
        for uk in r.u:
            x = new.Ad @ x + new.Bd * uk + new.Ed * c.d
            assert abs(x[0]) <= a.x0_hat * (1 + 1e-6)
        dev = np.abs(x - new.am.x_ss(c.x3_ref, c.d))
        if target == "band":
            assert np.all(dev <= new.halfwidth * (1 + 1e-5))
        else:
            assert np.all(dev[[0, 2, 3]] <= 1e-6 * new.ranges[[0, 2, 3]])


def test_settle_brackets_equal_the_rebuilt_lps(pars):
    new, ref = SampledLimit(pars), ReferenceSampledLimit(pars)
    for c in _cases(pars)[3:6]:
        for M in (20, 60):
            b, o = new.settle_bracket(c.x_init, c.x3_ref, c.d, M=M), ref.settle_bracket(c.x_init, c.x3_ref, c.d, M=M)
            assert (b.N_lower, b.N_upper) == (o.N_lower, o.N_upper)
            assert b.u_upper.shape == (b.N_upper + M,) and b.n_lp >= 1
            # the admissible input ends on x_ss and stays in the band from N_upper on (simulated)
            dev = np.abs(b.x_upper[b.N_upper:] - new.am.x_ss(c.x3_ref, c.d))
            assert np.all(dev <= new.halfwidth * (1 + 1e-6))


def test_another_period_and_drive_equal_the_rebuilt_lps(pars):
    """Other data in the kept models: a halved period and a stiffer drive."""
    stiff = DrivePars(c=2 * pars.c)
    for p, h in ((pars, 1.5 * pars.h), (stiff, None)):
        new, ref = SampledLimit(p, h), ReferenceSampledLimit(p, h)
        for c in generate_cases(p, 2, seed=5):
            for target in ("band", "point"):
                assert new.solve(c.x_init, c.x3_ref, c.d, target=target).N == ref.solve(c.x_init, c.x3_ref, c.d, target=target).N
        c = generate_cases(p, 1, seed=6)[0]
        b, o = new.settle_bracket(c.x_init, c.x3_ref, c.d, M=20), ref.settle_bracket(c.x_init, c.x3_ref, c.d, M=20)
        assert (b.N_lower, b.N_upper) == (o.N_lower, o.N_upper)


def test_the_solver_cache_is_keyed_by_drive_period_and_band(pars):
    """``sampled_limit`` keeps one solver per (pars, h, band): two drives or two periods never
    share kept models, and each answer is that of a solver built for it alone."""
    stiff = DrivePars(c=2 * pars.c)
    c = step_case(pars, -7.3)
    runs = [(pars, None), (stiff, None), (pars, pars.h / 2), (pars, None)]
    got = [sampled_limit(p, c.x_init, c.x3_ref, c.d, target="point", h=h) for p, h in runs]
    for (p, h), r in zip(runs, got):
        fresh = SampledLimit(p, h).solve(c.x_init, c.x3_ref, c.d, target="point")
        assert (r.N, r.h) == (fresh.N, fresh.h) and np.array_equal(r.u, fresh.u)
    assert got[0].N != got[2].N  # the halved period needs about twice the samples
    solvers = {id(sampled_mod._CACHE[(p, h, 0.01)]) for p, h in runs}
    assert len(solvers) == 3
    assert math.isclose(got[2].h, pars.h / 2)


def test_a_pickled_solver_builds_its_own_models(pars):
    s = SampledLimit(pars)
    c = step_case(pars, -7.3)
    r = s.solve(c.x_init, c.x3_ref, c.d, target="band")
    t = pickle.loads(pickle.dumps(s))
    assert t._models == {}
    r2 = t.solve(c.x_init, c.x3_ref, c.d, target="band")
    assert r2.N == r.N and np.array_equal(r2.u, r.u)


def test_a_highs_failure_raises_with_its_status(pars, monkeypatch):
    """A model HiGHS cannot decide (here: no iterations allowed, in the simplex or the interior
    point fallback) raises SolverError with HiGHS's status, never a result."""
    init = sampled_mod._Model.__init__

    def limited(self, *args):
        init(self, *args)
        for opt in ("simplex_iteration_limit", "ipm_iteration_limit"):
            self.highs.setOptionValue(opt, 0)

    monkeypatch.setattr(sampled_mod._Model, "__init__", limited)
    c = step_case(pars, -7.3)
    with pytest.raises(SolverError, match="HiGHS failed on the N=") as exc:
        SampledLimit(pars).solve(c.x_init, c.x3_ref, c.d, target="point")
    assert exc.value.status == "highs:kIterationLimit"
    with pytest.raises(SolverError, match="settle LP") as exc:
        SampledLimit(pars).settle_bracket(c.x_init, c.x3_ref, c.d, M=30)
    assert exc.value.status == "highs:kIterationLimit"


def test_bad_input_errors_are_unchanged(pars):
    with pytest.raises(InputError, match="sampling period"):
        SampledLimit(pars, h=0.0)
    s = SampledLimit(pars)
    with pytest.raises(InputError, match="settle_bracket"):
        s.solve(np.zeros(4), 1.0, 0.0, target="settle")
    with pytest.raises(InputError, match="M must be"):
        s.settle_bracket(np.zeros(4), 1.0, 0.0, M=0)
    with pytest.raises(SolverError, match="N_max"):
        SampledLimit(pars, N_max=5).solve(step_case(pars, -7.3).x_init, -7.3, 0.0, target="point")


def test_threads_sharing_a_solver_get_each_case_right(pars):
    """The kept models hold one case at a time: threads sharing a solver (as the tasks of one
    Dask worker share ``sampled_limit``'s cache) get what a solver of their own gives."""
    from concurrent.futures import ThreadPoolExecutor

    shared = SampledLimit(pars)
    cases = generate_cases(pars, 6, seed=8)
    with ThreadPoolExecutor(3) as pool:
        got = list(pool.map(lambda c: shared.solve(c.x_init, c.x3_ref, c.d, target="point"), cases))
    for c, r in zip(cases, got):
        own = SampledLimit(pars).solve(c.x_init, c.x3_ref, c.d, target="point")
        assert r.N == own.N and np.array_equal(r.u, own.u)


def test_a_dropped_model_is_rebuilt_with_the_same_results(pars, monkeypatch):
    monkeypatch.setattr(sampled_mod, "MODEL_CACHE_SIZE", 1)
    c = step_case(pars, -7.3)
    s, fresh = SampledLimit(pars), SampledLimit(pars)
    first = [s.solve(c.x_init, c.x3_ref, c.d, target=t) for t in ("band", "point")]
    assert len(s._models) == 1
    again = s.solve(c.x_init, c.x3_ref, c.d, target="band")
    assert again.N == first[0].N == fresh.solve(c.x_init, c.x3_ref, c.d, target="band").N
    assert np.array_equal(again.u, first[0].u)
