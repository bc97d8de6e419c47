"""Compiled closed loop on the sampled abstract model and the quasi-optimality on a few cases."""

import dataclasses

import numpy as np
import pytest

from tscontrol.cases import generate_cases, step_case
from tscontrol.control.sqtoc import MODES, SQTOCConfig, sqtoc_function
from tscontrol.models import abstract_model
from tscontrol.sim.abstract_loop import simulate_abstract


def test_mapaccum_loop_equals_a_python_loop(pars):
    a = pars.abstract
    case = generate_cases(pars, 3, 0)[1]
    run = simulate_abstract(pars, case, duration=120 * pars.h)
    f = sqtoc_function(pars)
    am = abstract_model(pars)
    x = np.array(case.x_init)
    prev = cap = 0.0
    for k in range(120):
        o = f(x, case.d, case.x3_ref, prev, 0.0, cap)
        T = float(o[0])
        prev, cap = float(o[2]), float(float(o[1]) == MODES["capture"])
        u = np.clip(a.tau0 * (T - x[0]) / a.h, -a.u_hat, a.u_hat)
        assert run.T_e_ref[k] == pytest.approx(T, abs=1e-9)
        assert run.u[k] == pytest.approx(u, abs=1e-6)
        x = np.asarray(am.step(x, u, case.d)).ravel()
        assert np.allclose(run.x[k + 1], x, atol=1e-8)


def test_fig4_step_reaches_the_band_near_the_point_optimum(pars):
    """0 -> -7.3 Nm: within 1 % of the STPM time to the exact steady state, and never
    faster than the STPM time to the band."""
    from tscontrol.optimal import AbstractSTPM

    case = step_case(pars, -7.3, 0.0)
    run = simulate_abstract(pars, case, duration=0.03)
    stpm = AbstractSTPM(pars)
    T_point = stpm.solve(case.x_init, case.x3_ref, case.d, target="point").T
    T_band = stpm.solve(case.x_init, case.x3_ref, case.d, target="band").T
    T = run.time_to_band()
    assert T_band <= T <= 1.01 * T_point
    assert run.max_abs_x0() <= pars.abstract.x0_hat * (1 + 1e-12)
    assert not run.leaves_band_after_entry(0.02)
    assert run.reversals_after_takeover() == 0
    assert run.mode[-1] == MODES["lqr"]


def test_closed_loop_on_a_handful_of_cases(pars):
    """Stated bound: time to band within 3 % of the sampled-time limit N* h to the *point*
    target (what a controller that must stay in the band has to beat) on 6 seeded cases."""
    from tscontrol.optimal import sampled_limit

    for case in generate_cases(pars, 6, 0):
        run = simulate_abstract(pars, case, duration=0.04)
        T = run.time_to_band()
        N_pt = sampled_limit(pars, case.x_init, case.x3_ref, case.d, target="point").N
        N_band = sampled_limit(pars, case.x_init, case.x3_ref, case.d, target="band").N
        assert N_band * pars.h <= T + 1e-12
        assert T <= 1.03 * N_pt * pars.h, (case.index, T, N_pt * pars.h)
        assert run.max_abs_x0() <= pars.abstract.x0_hat * (1 + 1e-12)
        assert not run.leaves_band_after_entry()
        assert run.reversals_after_takeover() == 0


def test_delay_costs_exactly_one_period_when_compensated(pars):
    case = step_case(pars, 3.0, -1.0, d=0.5)
    r0 = simulate_abstract(pars, case, duration=0.02)
    r1 = simulate_abstract(pars, case, duration=0.02, delay=True)
    assert r1.time_to_band() == pytest.approx(r0.time_to_band() + pars.h)
    assert np.allclose(r1.x[2:60], r0.x[1:59], atol=1e-7)


def test_model_mismatch_and_helpers(pars):
    case = step_case(pars, 5.0, 0.0)
    plant = pars.scaled(J_m=1.05, c=0.95)
    run = simulate_abstract(pars, case, duration=0.03, plant_pars=plant)
    assert run.plant_pars is plant
    assert np.all(np.isfinite(run.x)) and run.max_abs_x0() <= pars.abstract.x0_hat * (1 + 1e-9)
    assert np.allclose(run.x_ss, abstract_model(plant).x_ss(5.0, 0.0))
    times = run.mode_times()
    assert set(times) == set(MODES)
    assert sum(times.values()) == pytest.approx(len(run.mode) * pars.h)
    assert sum(run.mode_fractions().values()) == pytest.approx(1.0)
    # overshoot() on trajectories whose overshoot is known in closed form: the step response
    # of a second-order lag, A (1 - e^(-zeta w t) (cos(w_d t) + zeta/sqrt(1-zeta^2) sin(w_d t))),
    # peaks at t_p = pi/w_d with overshoot |A| exp(-zeta pi/sqrt(1-zeta^2))
    zeta, w = 0.3, 2000.0
    w_d = w * np.sqrt(1 - zeta**2)
    t = np.linspace(0.0, 3 * np.pi / w_d, 301)  # t_p = t[100] is a sample
    env = np.exp(-zeta * w * t) * (np.cos(w_d * t) + zeta / np.sqrt(1 - zeta**2) * np.sin(w_d * t))
    known = np.exp(-zeta * np.pi / np.sqrt(1 - zeta**2))  # 0.3723 of the step
    for x3_from, x3_to in ((0.0, 5.0), (2.0, -7.3)):
        step = x3_to - x3_from
        xs = np.zeros((t.size, 4))
        xs[:, 3] = x3_from + step * (1 - env)
        synthetic = dataclasses.replace(run, t=t, x=xs, x3_ref=x3_to)
        assert synthetic.overshoot() == pytest.approx(abs(step) * known, rel=1e-12)
        # a monotone (first-order) approach never overshoots
        xs[:, 3] = x3_from + step * (1 - np.exp(-w * t))
        assert dataclasses.replace(run, t=t, x=xs, x3_ref=x3_to).overshoot() == 0.0
        # no step (x3 starts at the reference): the largest deviation either way
        xs[:, 3] = x3_to - 0.5 * np.sin(np.pi * np.arange(t.size) / 100) ** 2
        assert dataclasses.replace(run, t=t, x=xs, x3_ref=x3_to).overshoot() == pytest.approx(0.5, rel=1e-12)
    d = run.to_dict()
    assert {"time_to_band", "max_abs_x0", "overshoot", "modes"} <= set(d)


def test_no_lqr_config_runs(pars):
    run = simulate_abstract(pars, step_case(pars, 2.0), duration=0.01, config=SQTOCConfig(use_lqr=False))
    assert MODES["lqr"] not in set(run.mode)
    assert np.all(np.abs(run.T_e_ref) <= pars.abstract.x0_hat)


def test_bad_inputs(pars):
    from tscontrol.errors import InputError, UnreachableReferenceError

    with pytest.raises(UnreachableReferenceError):
        simulate_abstract(pars, [0, 0, 0, 0], x3_ref=50.0)
    with pytest.raises(InputError):
        simulate_abstract(pars, [0, 0, np.nan, 0], x3_ref=1.0)
    with pytest.raises(InputError):
        simulate_abstract(pars, [0, 0, 0, 0], x3_ref=1.0, duration=-1)


def test_plant_mismatch_still_settles(pars):
    """5 % plant-parameter mismatch on the abstract plant (no estimator, no load estimate): the
    equilibrium preset settles; the settle-aware default keeps the torque limit and ends with
    T_s in its band, but its capture holds a model-based swing: on case 1 of these four the
    plant came to rest with T_e 1.15 band widths off x_ss (T_s inside), outside the LQR's
    region, where the capture's hold is the plant's equilibrium (2 of 40 cases at 5 %).  Since
    the final arc's split (``SQTOCConfig.final_arc``) case 1 settles; case 39 of 40 still comes
    to rest so (``docs/sqtoc.md``), and without the split both do."""
    from tscontrol.control.sqtoc import SQTOCConfig
    from tscontrol.targets import band_halfwidth

    hw3 = float(band_halfwidth(pars)[3])
    held, held_before = [], []
    for case in generate_cases(pars, 4, 0, mismatch=0.05):
        assert case.plant_factors
        run = simulate_abstract(pars, case, duration=0.06, config=SQTOCConfig.equilibrium())
        assert np.isfinite(run.time_to_band())
        assert run.max_abs_x0() <= pars.abstract.x0_hat * (1 + 1e-9)
        run = simulate_abstract(pars, case, duration=0.06)
        assert run.max_abs_x0() <= pars.abstract.x0_hat * (1 + 1e-9)
        assert np.abs(run.x[-300:, 3] - case.x3_ref).max() <= hw3
        if not np.isfinite(run.time_to_band()):
            held.append(case.index)
        before = simulate_abstract(pars, case, duration=0.06, config=SQTOCConfig(final_arc=0.0))
        if not np.isfinite(before.time_to_band()):
            held_before.append(case.index)
    assert held == [] and held_before == [1]
