"""The LQR of section 4.3: DARE gains, the reduced model, the safe invariant takeover region."""

import math

import numpy as np
import pytest
import scipy.linalg

from tscontrol.control.lqr import LQRConfig, lqr_design, reduced_model
from tscontrol.control.sqtoc import MODES, sqtoc_function
from tscontrol.models import abstract_model


def test_four_state_model_is_not_stabilisable_as_is(pars):
    am = abstract_model(pars)
    C = np.column_stack([np.linalg.matrix_power(am.Ad, k) @ am.Bd for k in range(4)])
    assert np.linalg.matrix_rank(C, tol=1e-9 * np.abs(C).max()) == 3
    F, G, _ = reduced_model(pars)
    C3 = np.column_stack([np.linalg.matrix_power(F, k) @ G for k in range(3)])
    assert np.linalg.matrix_rank(C3) == 3


def test_reduced_model_matches_the_four_state_loop(pars, rng):
    """Dead-beat inner loop on the exact ZOH: x0[k+1] = T_e*, and (x0, x2, x3) follow the 3-state model."""
    a = pars.abstract
    am = abstract_model(pars)
    F, G, M = reduced_model(pars)
    xss = am.x_ss(1.5, 0.7)
    e = np.array([0.3, 2.0, -0.1])
    x = xss + M @ e
    for _ in range(20):
        v = xss[0] + rng.uniform(-0.5, 0.5)
        u = a.tau0 * (v - x[0]) / a.h
        assert abs(u) <= a.u_hat
        x = np.asarray(am.step(x, u, 0.7)).ravel()
        e = F @ e + G * (v - xss[0])
        assert x[0] == pytest.approx(v)
        assert np.allclose(x - xss, M @ e, atol=1e-9)


def test_gain_solves_the_dare(pars):
    lq = lqr_design(pars)
    F, G = lq.F, lq.G.reshape(3, 1)
    P = scipy.linalg.solve_discrete_are(F, G, lq.Q, np.array([[lq.R]]))
    assert np.allclose(P, lq.P, rtol=1e-10)
    res = F.T @ P @ F - P - F.T @ P @ G @ np.linalg.solve(lq.R + G.T @ P @ G, G.T @ P @ F) + lq.Q
    assert np.max(np.abs(res)) <= 1e-8 * np.max(np.abs(P))
    assert np.max(np.abs(np.linalg.eigvals(lq.A_cl))) < 1.0
    # Lyapunov decrease of the cost-to-go
    D = lq.A_cl.T @ lq.P @ lq.A_cl - lq.P
    assert np.max(np.linalg.eigvalsh(0.5 * (D + D.T))) < 0


@pytest.mark.parametrize("x3_ref, d", [(0.0, 0.0), (-7.3, 0.0), (4.0, 2.5), (-2.0, -3.0)])
def test_takeover_region_is_safe_and_invariant(pars, x3_ref, d, rng):
    """Sampled states on the boundary e'Pe = c_out: the SQTOC (LQR mode) keeps |T_e*| <= x0_hat and
    the inner loop linear, and the next state of the exact plant is strictly inside."""
    a = pars.abstract
    am = abstract_model(pars)
    lq = lqr_design(pars)
    _, _, M = reduced_model(pars)
    xss = am.x_ss(x3_ref, d)
    c = lq.c_value(xss[0])
    assert c > 0
    L = np.linalg.cholesky(np.linalg.inv(lq.P))
    n = 400
    z = rng.normal(size=(3, n))
    z /= np.linalg.norm(z, axis=0)
    E = math.sqrt(c) * (L @ z) * (1 - 1e-9)  # e' P e = c
    X = xss[:, None] + M @ E
    f = sqtoc_function(pars).map(n)
    out = f(X, d, x3_ref, np.ones(n), 0.0, 0.0)
    T, mode = np.asarray(out[0]).ravel(), np.asarray(out[1]).ravel()
    assert np.all(mode == MODES["lqr"])
    assert np.all(np.abs(T) <= a.x0_hat + 1e-9)
    u = a.tau0 * (T - X[0]) / a.h
    assert np.all(np.abs(u) <= a.u_hat * (1 + 1e-9))  # the slew limit is not active
    Xn = np.asarray(am.step.map(n)(X, u, d))
    En = np.vstack([Xn[0] - xss[0], Xn[2], Xn[3] - xss[3]])
    Vn = np.einsum("in,ij,jn->n", En, lq.P, En)
    assert np.all(Vn < c)
    # and the region is the largest such level: slightly beyond, a constraint is reached
    Pinv = np.linalg.inv(lq.P)
    rows = [(lq.K, a.x0_hat - abs(xss[0])), (lq.K + np.array([1.0, 0, 0]), lq.slew_bound)]
    assert min(b * b / (r @ Pinv @ r) for r, b in rows) == pytest.approx(c)


def test_region_levels_and_config(pars):
    cfg = LQRConfig(enter_fraction=0.5, leave_fraction=0.9)
    f = sqtoc_function(pars, __import__("tscontrol.control.sqtoc", fromlist=["SQTOCConfig"]).SQTOCConfig(lqr=cfg))
    o = f(x=[0, 0, 0, 0], d=0, x3_ref=0, lqr_prev=0, omega_m=0)
    c = lqr_design(pars, cfg).c_value(0.0)
    assert float(o["lqr_c_in"]) == pytest.approx(0.5 * c)
    assert float(o["lqr_c_out"]) == pytest.approx(0.9 * c)
    # at the torque limit the LQR can never take over (no margin left)
    assert lqr_design(pars).c_value(pars.abstract.x0_hat) == 0.0
