"""The LQR's band-keeping set (``lqr.band_keeping_rows``) and the settle-aware SQTOC's LQR entry
inside it (``SQTOCConfig.lqr_band_entry``)."""

import dataclasses

import numpy as np
import pytest

from tscontrol.cases import generate_cases
from tscontrol.control.lqr import BAND_SET_FIRST, band_keeping_rows, lqr_design, reduced_model
from tscontrol.control.sqtoc import SQTOCConfig, sqtoc_function
from tscontrol.models.abstract import steady_state
from tscontrol.optimal import AbstractSTPM
from tscontrol.params import DrivePars
from tscontrol.sim.abstract_loop import simulate_abstract
from tscontrol.targets import band_halfwidth

#: A drive of the sweep (``benchmarks/bench_drives.py``, seed 0, drive 3): a 15 Hz shaft
#: sampled at 82 us, whose LQR region ``V <= c`` reaches far beyond the band.
SLOW_DRIVE = dict(p=6, r_s=5.39399, psi_m=0.239587, L_d=0.00542652, L_q=0.0107438, J_m=0.00887006,
                  J_l=0.0298362, c=60.6426, h=8.2153e-05, v_dc=478.898, I_max=9.2613)


def _drives():
    return {"Table 1": DrivePars(), "slow shaft": DrivePars(**SLOW_DRIVE)}


def _boundary_points(H, w, n, seed):
    rng = np.random.default_rng(seed)
    E = rng.normal(size=(n, 3)) * np.array([w[0], w[2], w[3]])
    return E / np.max(np.abs(E @ H.T), axis=1)[:, None]


def _worst_excursion(pars, E, steps):
    """Largest ``|delta x_j| / w_j`` of the LQR's nominal loop from each row of ``E``, from sample
    ``BAND_SET_FIRST`` on, over ``steps`` samples."""
    A = lqr_design(pars).A_cl
    _, _, M = reduced_model(pars)
    w = band_halfwidth(pars)
    X = np.array(E, float)
    for _ in range(BAND_SET_FIRST):
        X = X @ A.T
    worst = np.zeros(len(X))
    for _ in range(steps):
        worst = np.maximum(worst, np.max(np.abs(X @ M.T) / w, axis=1))
        X = X @ A.T
    return worst


@pytest.mark.parametrize("name", ["Table 1", "slow shaft"])
def test_the_lqr_keeps_the_band_from_every_state_of_the_set(name):
    pars = _drives()[name]
    H = band_keeping_rows(pars)
    assert H.shape[1] == 3 and len(H) <= 40
    E = _boundary_points(H, band_halfwidth(pars), 400, seed=1)
    # 3 full swings of the lightly damped loop (its slowest pole has |z| ~ 0.999)
    steps = int(6 * np.pi / (pars.abstract.omega_c * pars.h))
    assert np.max(_worst_excursion(pars, E, steps)) <= 1.0 + 1e-9


@pytest.mark.parametrize("name", ["Table 1", "slow shaft"])
def test_the_set_is_tight(name):
    """10 % beyond the set's boundary some states leave the band: the inner approximation is
    within a few per cent of the exact set (``BAND_SET_TOL``), not a vacuous small set."""
    pars = _drives()[name]
    H = band_keeping_rows(pars)
    E = _boundary_points(H, band_halfwidth(pars), 400, seed=2)
    steps = int(6 * np.pi / (pars.abstract.omega_c * pars.h))
    assert np.max(_worst_excursion(pars, 1.1 * E, steps)) > 1.0


def test_the_sqtoc_hands_over_to_the_lqr_only_inside_the_set():
    pars = DrivePars(**SLOW_DRIVE)
    a = pars.abstract
    cfg = SQTOCConfig()
    assert cfg.lqr_band_entry
    f = sqtoc_function(pars, cfg)
    f_old = sqtoc_function(pars, dataclasses.replace(cfg, lqr_band_entry=False))
    H = band_keeping_rows(pars, cfg.lqr)
    w = band_halfwidth(pars)
    rng = np.random.default_rng(3)
    x3_ref, d = -0.3 * a.x0_hat / a.sigma, 0.1 * a.x0_hat
    xs = np.asarray(steady_state(a, x3_ref, d), float)
    n_in = n_refused = 0
    for _ in range(3000):
        x = xs + rng.normal(size=4) * w * rng.choice([0.5, 2.0, 8.0])
        x[1] = xs[1] + a.k1 * ((x[0] - xs[0]) - a.sigma * (x[3] - xs[3]))  # the invariant of eq. (11)
        e = np.array([x[0] - xs[0], x[2], x[3] - x3_ref])
        inside = np.max(np.abs(H @ e)) <= 1.0
        lqr = float(f(x, d, x3_ref, 0.0, 0.0, 0.0)[2])
        lqr_old = float(f_old(x, d, x3_ref, 0.0, 0.0, 0.0)[2])
        if lqr:
            assert inside
            assert lqr_old  # the set only narrows the entry
            n_in += 1
        elif lqr_old:
            assert not inside
            n_refused += 1
        # holding (lqr_prev = 1) is not narrowed: the hysteresis keeps the LQR as before
        assert float(f(x, d, x3_ref, 1.0, 0.0, 0.0)[2]) == float(f_old(x, d, x3_ref, 1.0, 0.0, 0.0)[2])
    assert n_in > 50 and n_refused > 10


def test_a_slow_shaft_settles_near_its_optimum_with_the_band_entry():
    """On the slow drive the LQR region reaches far beyond the band: the LQR took over swings
    that the capture keeps in the band and let them out again (3-6x the band optimum); entering
    only inside the band-keeping set the loop settles within 1.45x of the STPM band optimum."""
    pars = DrivePars(**SLOW_DRIVE)
    stpm = AbstractSTPM(pars)
    new, old = [], []
    for c in generate_cases(pars, 3, seed=0):
        T = stpm.solve(c.x_init, c.x3_ref, c.d, target="band").T
        for cfg, out in ((SQTOCConfig(), new), (SQTOCConfig(lqr_band_entry=False), old)):
            run = simulate_abstract(pars, c, duration=max(0.03, 6 * T), config=cfg)
            out.append(run.time_to_band() / T)
    assert max(new) <= 1.45
    assert min(old) >= 2.5


def test_table1_abstract_loops_do_not_change():
    """On Table 1 the set never refuses an entry of the abstract loop's first 40 cases: the
    same times to band as without it."""
    pars = DrivePars()
    for c in generate_cases(pars, 40, seed=0):
        runs = [simulate_abstract(pars, c, duration=0.03, config=SQTOCConfig(lqr_band_entry=b)) for b in (True, False)]
        assert runs[0].time_to_band() == runs[1].time_to_band()


#: A drive of the sweep (seed 0, drive 17): a slow torque loop whose shaft-speed band is the
#: narrow one (``k1 sigma w3 = 2.8 w2``).
NARROW_X2_DRIVE = dict(r_s=3.60613, psi_m=0.126257, L_d=0.00367727, L_q=0.0164204, J_m=0.00151683,
                       J_l=0.00879573, c=452.053, h=0.000116026, v_dc=497.779, I_max=32.0727)


def test_the_settle_halfwidth_is_the_x3_band_unless_x1_x2_bind():
    from tscontrol.control.sqtoc import settle_halfwidth

    table1 = DrivePars()
    assert settle_halfwidth(table1) == float(band_halfwidth(table1)[3])
    pars = DrivePars(**NARROW_X2_DRIVE)
    a, w = pars.abstract, band_halfwidth(pars)
    assert a.k1 * a.sigma * w[3] > 2 * w[2]
    assert settle_halfwidth(pars) == pytest.approx(w[2] / (a.k1 * a.sigma), rel=1e-15)


def test_swings_kept_in_the_x2_band_settle_sooner():
    """With the swings sized on the x3 band alone the capture held the shaft-speed coordinates
    outside their band for a whole swing (1.65-1.88x the band optimum on cases 2 and 3); sized
    on :func:`settle_halfwidth` every case is within 1.35x."""
    pars = DrivePars(**NARROW_X2_DRIVE)
    stpm = AbstractSTPM(pars)
    for c in generate_cases(pars, 4, seed=0):
        T = stpm.solve(c.x_init, c.x3_ref, c.d, target="band").T
        run = simulate_abstract(pars, c, duration=max(0.03, 6 * T), config=SQTOCConfig())
        assert run.time_to_band() / T <= 1.35


#: Drive 199 of `benchmarks/bench_drives.py` (seed 0): its filter's margin leaves the capture less
#: than 5 % of the band, so the controller runs the paper's Gamma with the LQR (no capture).
UNCERTIFIED_199 = dict(p=5, r_s=0.9498963498838409, psi_m=0.08063942160161133, L_d=0.01838673840881325,
                       L_q=0.004722719862890674, J_m=0.004685140202484999, J_l=0.0015616170075342366,
                       c=136.5985016932826, h=0.00010308733016964908, v_dc=407.45084499636107,
                       I_max=9.267011537855112)


def test_the_band_keeping_entry_holds_where_the_capture_is_not_certified():
    """Without the capture the LQR took over wherever its region allowed: on drive 199's 30 % step
    (no current noise) that lets `x3` out of the band for tens of periods and the step takes 3.3x
    its settle optimum; with the band-keeping entry, which the uncertified fallback keeps, 1.36x,
    within the sweep's 1.5x."""
    from tscontrol.control.controller import ControllerConfig, deployed_sqtoc_config
    from tscontrol.control.tuning import torque_mode_config
    from tscontrol.sim.scenarios import deployed_reachable_range, run_drive_step

    pars = DrivePars(**UNCERTIFIED_199)
    cc = torque_mode_config(pars)
    sq = deployed_sqtoc_config(pars, cc)
    assert sq.settle_share == 0 and sq.lqr_band_entry  # the uncertified fallback, with the entry
    ref = -round(0.3 * deployed_reachable_range(pars)[1], 4)
    T_opt = AbstractSTPM(pars).solve(np.zeros(4), ref, 0.0, target="settle").T
    old = torque_mode_config(pars, base=ControllerConfig(sqtoc=SQTOCConfig(lqr_band_entry=False)))
    t = {k: run_drive_step(pars, ref, duration=0.03, noise_std=0.0, controller_config=c).metrics()["time_to_band"] / T_opt
         for k, c in (("entry", cc), ("anywhere", old))}
    assert t["entry"] < 1.5 and t["anywhere"] > 2.5
