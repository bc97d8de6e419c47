import math

import numpy as np
import pytest

from tscontrol.models import abstract_model, gamma_curve

CASES = [(-7.3, 0.0), (3.0, 1.0), (6.0, -2.5), (0.5, 2.0)]


@pytest.fixture(scope="module")
def g(pars):
    return gamma_curve(pars)


@pytest.fixture(scope="module")
def am(pars):
    return abstract_model(pars)


def vec(x):
    return np.asarray(x, dtype=float).ravel()


@pytest.mark.parametrize("x3_ref, d", CASES)
@pytest.mark.parametrize("s", [1.0, -1.0])
def test_gamma_is_the_backward_max_actuation_trajectory(g, am, pars, x3_ref, d, s):
    """Backward from x_ss with u = s u_hat, the state lies on Gamma_23 until x0 hits -s x0_hat."""
    a = pars.abstract
    xss = am.x_ss(x3_ref, d)
    t_ramp = a.tau0 * (a.x0_hat + s * xss[0]) / a.u_hat
    for t in np.linspace(0.05, 1.0, 6) * t_ramp:
        x = vec(am.S(-t, xss, d, s * a.u_hat))
        assert np.sign(x[2]) == s
        assert float(g.Gamma23(x[2], x3_ref, d)) == pytest.approx(x[3], abs=1e-9)
        xp, t_go = g.point(x[2], x3_ref, d)
        assert np.allclose(vec(xp), x, atol=1e-8)
        assert float(t_go) == pytest.approx(t, rel=1e-9)
    x_lim = vec(am.S(-t_ramp, xss, d, s * a.u_hat))
    assert x_lim[0] == pytest.approx(-s * a.x0_hat)
    # the corrected eq. (35): theta = omega_c * ramp time, and eq. (36)'s junction point
    theta_p, theta_m, x_p, x_m, r_p, r_m = g.info(x3_ref, d)
    theta = float(theta_m if s > 0 else theta_p)
    assert theta == pytest.approx(a.omega_c * t_ramp)
    assert np.allclose(vec(x_m if s > 0 else x_p), x_lim, atol=1e-9)
    r_b = float(r_m if s > 0 else r_p)
    assert r_b == pytest.approx(math.hypot(x_lim[1] + a.k_d / a.omega_c * d, x_lim[2]))  # eq. (37) with load


@pytest.mark.parametrize("x3_ref, d", CASES)
@pytest.mark.parametrize("frac", [-0.999, -0.7, -0.3, 0.2, 0.6, 0.99])
def test_contraction_from_gamma_arrives_at_steady_state(g, am, pars, x3_ref, d, frac):
    """From any Gamma point: u = 0 on the hold arc, then maximum actuation, ends at x_ss."""
    a = pars.abstract
    theta_p, theta_m, x_p, x_m, r_p, r_m = (vec(v) for v in g.info(x3_ref, d))
    s = 1.0 if frac > 0 else -1.0
    r_b = (r_m if s > 0 else r_p).item()
    theta_b = (theta_m if s > 0 else theta_p).item()
    x2 = frac * r_b
    x, t_go = g.point(x2, x3_ref, d)
    x, t_go = vec(x), float(t_go)
    assert x[3] == pytest.approx(float(g.Gamma23(x2, x3_ref, d)))
    t_final = theta_b / a.omega_c
    t_hold = max(t_go - t_final, 0.0)
    if abs(x2) > abs(vec(x_m if s > 0 else x_p)[2]):
        assert x[0] == pytest.approx(-s * a.x0_hat) and t_hold > 0
        x = vec(am.S(t_hold, x, d, 0.0))
        assert x[0] == pytest.approx(-s * a.x0_hat)
        x = vec(am.S(t_final, x, d, s * a.u_hat))
    else:
        x = vec(am.S(t_go, x, d, s * a.u_hat))
    assert np.allclose(x, am.x_ss(x3_ref, d), atol=1e-7)


def test_gamma23_formula_eq38_with_load(g, pars):
    """Closed forms of eq. (38) (hold arc with the load terms restored)."""
    a = pars.abstract
    x3_ref, d = 2.0, 1.5
    _, theta_m, _, x_m, _, r_m = g.info(x3_ref, d)
    x2 = 0.5 * (float(x_m[2]) + float(r_m))  # on the hold arc, x2 > 0
    expected = -(a.x0_hat / a.sigma - math.sqrt(float(r_m) ** 2 - x2**2) / (a.tau3 * a.omega_c)) + (a.sigma - 1) / a.sigma * d
    assert float(g.Gamma23(x2, x3_ref, d)) == pytest.approx(expected, rel=1e-12)
    x2 = 0.5 * float(x_m[2])  # on the final arc, eqs. (38)-(39)
    th = math.acos(1 - x2 / a.r)
    assert float(g.Gamma23(x2, x3_ref, d)) == pytest.approx(-a.r / (a.tau3 * a.omega_c) * (th - math.sin(th)) + x3_ref)
    assert float(g.Gamma23(0.0, x3_ref, d)) == pytest.approx(x3_ref)


def test_gamma23_extended_beyond_tip(g, pars):
    """Documented choice: beyond |x2| = r^{+-} Gamma_23 keeps its tip value."""
    _, _, _, _, r_p, r_m = g.info(1.0, 0.0)
    tip = float(g.Gamma23(float(r_m), 1.0, 0.0))
    assert float(g.Gamma23(3 * float(r_m), 1.0, 0.0)) == pytest.approx(tip)
    tip = float(g.Gamma23(-float(r_p), 1.0, 0.0))
    assert float(g.Gamma23(-5 * float(r_p), 1.0, 0.0)) == pytest.approx(tip)


def test_gamma23_is_monotone_decreasing(g):
    """Gamma_23 separates the plane: x3 decreases with x2 across both branches."""
    xs = np.linspace(-60, 60, 241)
    vals = np.array([float(g.Gamma23(x, -7.3, 0.0)) for x in xs])
    assert np.all(np.diff(vals) <= 1e-12)


def test_contraction_circle_eq45(g, pars):
    a = pars.abstract
    c1, c2, rad = (float(v) for v in g.contraction_circle(a.u_hat, 2.0))
    assert (c1, c2, rad) == pytest.approx((-a.k_d / a.omega_c * 2.0, a.r, a.r))
