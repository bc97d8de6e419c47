"""Cross-checks against free-final-time direct multiple-shooting OCPs (CasADi Opti)."""

import numpy as np

from tscontrol.cases import generate_cases
from tscontrol.optimal import AbstractSTPM, DirectOCP, DriveSTPM, drive_state, solve_drive_step


def test_abstract_ocp_is_an_upper_bound_close_to_the_stpm(pars):
    stpm, ocp = AbstractSTPM(pars), DirectOCP(pars, model="abstract", N=100, target="band")
    for c in generate_cases(pars, 3, seed=21):
        r = stpm.solve(c.x_init, c.x3_ref, c.d, target="band")
        o = ocp.solve(c.x_init, c.x3_ref, c.d)
        assert o.success
        assert r.T <= o.T * (1 + 1e-9)  # the grid confines the switchings: never better than exact
        assert o.T < r.T * 1.002


def test_drive_stpm_agrees_with_the_multiple_shooting_ocp(pars):
    """Five cases (rest and oscillating, turning and not, with load): totals within 1 %."""
    drive = DriveSTPM(pars, n_arcs=9)
    ocp = DirectOCP(pars, model="drive", N=40, target="band")
    a = pars.abstract
    for c in generate_cases(pars, 5, seed=0):
        x5 = drive_state(pars, c.x_init, c.omega_l0)
        r = drive.solve(x5, c.x3_ref, c.d, target="band")
        o = ocp.solve(x5, c.x3_ref, c.d)
        assert r.success and o.success
        assert abs(o.T / r.T - 1.0) < 0.01
        # the drive result respects its limits when re-simulated by cvodes
        assert np.all(np.hypot(r.controls[:, 0], r.controls[:, 1]) <= a.u_hat * (1 + 1e-6))
        assert r.max_constraint_violation <= drive.path_tol and r.terminal_error <= drive.terminal_tol


def test_drive_step_from_rest_reaches_the_point(pars):
    r = solve_drive_step(pars, -7.3, target="point", n_arcs=9)
    assert r.model == "drive" and r.success and r.verification == "cvodes"
    t, X = r.trajectory(50)
    assert np.allclose(X[-1][[0, 2, 3]], r.x_ss[[0, 2, 3]], atol=1e-3 * 2 * pars.abstract.r)
    ab = AbstractSTPM(pars).solve(np.zeros(4), -7.3, 0.0, target="point")
    assert abs(r.T / ab.T - 1.0) < 0.05  # the abstract model is a close approximation of the drive
