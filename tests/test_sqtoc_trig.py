"""The trig-light SQTOC equals the SQTOC before the rewrite (``tests/sqtoc_reference.py``).

The rewrite (``docs/codegen.md``, "Trig-light SQTOC") replaced the rollback's ``atan2``/``asin``
landing angle and its rotation to the landing point by the circles' intersection and one
``atan2`` of a cross and a dot product, the Gamma branch trigonometry by one ``sin`` of the half
angle per branch, ``sin(acos c)`` by ``sqrt((1 - c)(1 + c))`` and the capture's ``asin`` test by a
comparison with a constant.  The outputs must stay those of the old expressions to rounding, and
the discrete outputs identical.
"""

import dataclasses

import numpy as np
import pytest

from sqtoc_inputs import sqtoc_samples
from sqtoc_reference import reference_function
from tscontrol.cases import generate_cases
from tscontrol.control.sqtoc import MODES, PREDICTION_OUTPUTS, SQTOCConfig, sqtoc_function, sqtoc_preset
from tscontrol.models import abstract_model
from tscontrol.models.abstract import x_ss
from tscontrol.targets import band_halfwidth, time_to_band

N_INPUTS = 6000
NAMES = ["T_e_ref", "mode", "lqr_active", *PREDICTION_OUTPUTS]


def _configs(pars):
    """The configurations, each with the paper's miss (``saturation_aware=False``) and the capture
    as it was (``capture_speed_band=False``, ``capture_holds_top=False``, ``capture_late=False``,
    ``capture_hold=False``, the final arc's split and side ``final_arc=0``): the reference is the geometry before the rewrite, and these came
    later (changes of the law, ``tests/test_sqtoc_saturation.py``, ``tests/test_sqtoc_capture.py``,
    ``tests/test_sqtoc_settle.py``).  The reference has no ``capture_prev`` input; without the
    capture's hysteresis it changes nothing."""
    cfgs = {
        "equilibrium": sqtoc_preset("equilibrium"),
        "settle": sqtoc_preset("settle", pars),
        "settle-exact-state": sqtoc_preset("settle"),
        "paper": sqtoc_preset("paper"),
        "back_emf": SQTOCConfig.equilibrium(back_emf=True),
        "first-settle": SQTOCConfig.settle(settle_share=0.9, corner_capture=False, capture_slew_periods=3.0,
                                           lqr_in_capture=False, back_emf=False),
        "settle-no-back_emf": SQTOCConfig(lqr_in_capture=False, back_emf=False),
    }
    return {k: dataclasses.replace(v, saturation_aware=False, capture_speed_band=False, capture_holds_top=False,
                                   capture_late=False, capture_hold=False, final_arc=0.0)
            for k, v in cfgs.items()}


CONFIGS = ["equilibrium", "settle", "settle-exact-state", "paper", "back_emf", "first-settle", "settle-no-back_emf"]


@pytest.fixture(scope="module")
def inputs(pars):
    return sqtoc_samples(pars, N_INPUTS, np.random.default_rng(20261216))


def _eval(f, S):
    out = f.map(S[0].shape[1])(*S[: f.n_in()])  # the reference has no capture_prev
    return {n: np.asarray(v) for n, v in zip(NAMES, out)}


def _scale(pars, name):
    a = pars.abstract
    if name in ("u_e", "alpha"):
        return a.u_hat
    if name.startswith("x_"):
        return np.array([a.x0_hat, a.r, a.r, a.x0_hat])[:, None]
    if name == "t_r":
        return 2 * np.pi / a.omega_c
    return max(a.x0_hat, 1.0)  # torques, misses [Nm], LQR levels


def _near_boundary(f_old, S, k, eps=1e-12, tries=8, seed=0):
    """Input ``k`` lies within relative ``eps`` of a switching boundary of the old law: some
    perturbation of that size changes its mode or LQR flag."""
    rng = np.random.default_rng(seed)
    x = [v[:, k : k + 1].copy() for v in S[: f_old.n_in()]]
    o = f_old(*x)
    m0, l0 = float(o[1]), float(o[2])
    for _ in range(tries):
        y = [v * (1 + eps * rng.standard_normal(v.shape)) for v in x]
        o = f_old(*y)
        if float(o[1]) != m0 or float(o[2]) != l0:
            return True
    return False


@pytest.mark.parametrize("name", CONFIGS)
def test_every_output_equals_the_pre_rewrite_sqtoc(pars, inputs, name):
    """On 6,000 inputs reaching every mode: the torque within 1e-9 relative (of max(|T|, 1 Nm)), every
    other output within 1e-9 of its scale, mode and LQR flag identical except within rounding of a
    switching boundary (none on these inputs; at most 3 allowed, each checked to be one)."""
    cfg = _configs(pars)[name]
    f_old = reference_function(pars, cfg, exact_tip=True)
    old = _eval(f_old, inputs)
    new = _eval(sqtoc_function(pars, cfg), inputs)
    modes = set(np.unique(old["mode"]).astype(int))
    expected = set(MODES.values()) - ({MODES["capture"]} if cfg.settle_share == 0 else set())
    assert modes == expected, modes
    disc = np.flatnonzero((old["mode"] != new["mode"]).ravel() | (old["lqr_active"] != new["lqr_active"]).ravel())
    assert disc.size <= 3, disc
    for k in disc:
        assert _near_boundary(f_old, inputs, int(k)), k
    keep = np.setdiff1d(np.arange(N_INPUTS), disc)
    T_old, T_new = old["T_e_ref"].ravel()[keep], new["T_e_ref"].ravel()[keep]
    assert np.all(np.isfinite(T_new))
    assert np.max(np.abs(T_new - T_old) / np.maximum(np.abs(T_old), 1.0)) <= 1e-9
    for n in NAMES[3:]:
        d = np.abs(new[n][:, keep] - old[n][:, keep]) / _scale(pars, n)
        assert np.max(d) <= 1e-9, (n, float(np.max(d)))


@pytest.mark.parametrize("name", ["settle", "settle-exact-state", "first-settle", "settle-no-back_emf"])
def test_the_old_tip_rounding_is_the_only_larger_difference(pars, inputs, name):
    """Against the old expressions verbatim (``exact_tip=False``), the settle-aware presets differ
    by the old tip value's rounding noise only: the torque by at most 1e-6 Nm (measured 7.8e-7),
    the discrete outputs not at all on these inputs."""
    cfg = _configs(pars)[name]
    old = _eval(reference_function(pars, cfg), inputs)
    new = _eval(sqtoc_function(pars, cfg), inputs)
    assert np.array_equal(old["mode"], new["mode"]) and np.array_equal(old["lqr_active"], new["lqr_active"])
    assert np.max(np.abs(new["T_e_ref"] - old["T_e_ref"])) <= 1e-6


def _loop(pars, f, cases, n_steps):
    """The abstract closed loop without delay (``simulate_abstract``'s step, plant = controller
    model) with the SQTOC Function ``f``: ``(X (n_cases, n_steps + 1, 4), modes, misses of the
    rollback plan (n_cases, n_steps))``."""
    import casadi as ca

    a = pars.abstract
    plant = abstract_model(pars).step
    z = ca.SX.sym("z", 5)
    p = ca.SX.sym("p", 2)
    o = f(z[0:4], p[0], p[1], z[4], 0.0, *([0.0] * (f.n_in() - 5)))
    u = ca.fmin(ca.fmax(a.tau0 * (o[0] - z[0]) / a.h, -a.u_hat), a.u_hat)
    miss = o[NAMES.index("miss")]
    step = ca.Function("step", [z, p], [ca.vertcat(plant(z[0:4], u, p[0]), o[2]), ca.vertcat(o[1], miss[2])])
    acc = step.mapaccum("loop", n_steps, [0], [0])
    X, M, R = [], [], []
    for c in cases:
        z0 = np.r_[c.x_init, 0.0]
        Z, Y = acc(z0, np.repeat(np.array([[c.d], [c.x3_ref]]), n_steps, axis=1))
        X.append(np.c_[z0[:4], np.asarray(Z)[0:4]].T)
        M.append(np.asarray(Y)[0])
        R.append(np.asarray(Y)[1])
    return np.array(X), np.array(M), np.array(R)


def _time_to_band(pars, case, X):
    t = pars.h * np.arange(len(X))
    return time_to_band(t, X, x_ss(pars.abstract, case.x3_ref, case.d), band_halfwidth(pars))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["equilibrium", "settle-exact-state", "paper"])
def test_abstract_closed_loops_are_the_pre_rewrite_ones(pars, name):
    """40 seeded cases of ``generate_cases``, 650 periods (30 ms) each: the states within 1e-9 of
    their scale (measured: 2.2e-13), the same time to band, the same mode in every period except
    blended vs rollback where the rollback plan lands on Gamma within rounding (``|miss| <= 1e-12``
    Nm: the loop slides along Gamma there, and both modes give the same torque)."""
    cfg = _configs(pars)[name]
    cases = generate_cases(pars, 40, 0)
    X_old, M_old, R_old = _loop(pars, reference_function(pars, cfg, exact_tip=True), cases, 650)
    X_new, M_new, _ = _loop(pars, sqtoc_function(pars, cfg), cases, 650)
    a = pars.abstract
    assert np.max(np.abs(X_new - X_old) / np.array([a.x0_hat, a.r, a.r, a.x0_hat])) <= 1e-9
    diff = M_old != M_new
    pair = np.sort(np.stack([M_old[diff], M_new[diff]]), axis=0)
    assert np.all(pair == np.array([[MODES["blended"]], [MODES["rollback"]]]))
    assert np.all(np.abs(R_old[diff]) <= 1e-12)
    assert diff.sum() <= 0.01 * diff.size
    for c, xo, xn in zip(cases, X_old, X_new):
        assert _time_to_band(pars, c, xo) == _time_to_band(pars, c, xn)


@pytest.mark.parametrize("name", ["equilibrium", "settle", "paper", "back_emf"])
def test_bad_and_extreme_inputs_give_the_pre_rewrite_outputs(pars, name):
    """NaN, +-inf, huge and exactly-zero entries (one or two at a time, on states of the mixture):
    the same mode and LQR flag and a finite torque equal to the old one to rounding (the input
    sanitising was rewritten, the blend lost its guard)."""
    cfg = _configs(pars)[name]
    S = sqtoc_samples(pars, 400, np.random.default_rng(3))
    rng = np.random.default_rng(4)
    bad = np.array([np.nan, np.inf, -np.inf, 1e300, -1e300, 0.0, -0.0, 1e-300])
    X = [v.copy() for v in S]
    rows = [(0, i) for i in range(4)] + [(k, 0) for k in range(1, 5)]  # (input, component)
    for j in range(400):
        for _ in range(1 + j % 2):
            k, i = rows[rng.integers(len(rows))]
            X[k][i, j] = bad[rng.integers(len(bad))]
    old = _eval(reference_function(pars, cfg, exact_tip=True), X)
    new = _eval(sqtoc_function(pars, cfg), X)
    assert np.array_equal(old["mode"], new["mode"]) and np.array_equal(old["lqr_active"], new["lqr_active"])
    assert np.all(np.isfinite(new["T_e_ref"])) and np.all(np.abs(new["T_e_ref"]) <= pars.abstract.x0_hat)
    assert np.max(np.abs(new["T_e_ref"] - old["T_e_ref"]) / np.maximum(np.abs(old["T_e_ref"]), 1.0)) <= 1e-9
