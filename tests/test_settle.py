"""The settle target: enter the band and stay in it for good (STPM, sampled bracket, CLI)."""

import dataclasses
import json
import math

import numpy as np
import pytest

from tscontrol.cases import generate_cases, step_case
from tscontrol.cli import main
from tscontrol.errors import InfeasibleTargetError, InputError, SolverError, UnreachableReferenceError
from tscontrol.optimal import AbstractSTPM, SampledLimit, sampled_limit
from tscontrol.targets import band_halfwidth

#: The four table rows of issue 12: (x3_from, x3_ref, d), sampled (lower, admissible) [ms] with M = 120.
ISSUE_ROWS = [
    ((0.0, -7.3, 0.0), (5.116, 5.162)),
    ((-9.95, -9.61, -2.39), (0.968, 1.106)),
    ((-8.875, -8.109, 2.45), (2.166, 2.397)),
    ((0.116, -0.490, -2.84), (1.613, 1.705)),
]


@pytest.fixture(scope="module")
def stpm(pars):
    return AbstractSTPM(pars)


@pytest.fixture(scope="module")
def sampled(pars):
    return SampledLimit(pars)


def _case(pars, row):
    x3_from, x3_ref, d = row
    return step_case(pars, x3_ref, x3_from=x3_from, d=d)


def _in_band_after_T(res, hw, n=3000):
    t, X = res.trajectory(n)
    after = t >= res.T
    return np.max((np.abs(X[after] - res.x_ss) - hw) / hw)


@pytest.mark.parametrize("row, bracket", ISSUE_ROWS)
def test_issue_rows_settle_lies_in_the_bracket(stpm, sampled, pars, row, bracket):
    """The issue's bracket is reproduced (to its 3 decimals) and the continuous settle T lies in it."""
    c = _case(pars, row)
    res = stpm.solve(c.x_init, c.x3_ref, c.d, target="settle")
    b = sampled.settle_bracket(c.x_init, c.x3_ref, c.d, N_hint=math.ceil(res.T / pars.h))
    assert (round(b.T_lower * 1e3, 3), round(b.T_upper * 1e3, 3)) == bracket
    assert b.T_lower <= res.T <= b.T_upper
    # the settle reference sits between reaching the band and reaching x_ss
    band = stpm.solve(c.x_init, c.x3_ref, c.d, target="band")
    point = stpm.solve(c.x_init, c.x3_ref, c.d, target="point")
    assert band.T < res.T < point.T
    # the whole trajectory: in the band from T on, on x_ss at the end, |x0| <= x0_hat throughout
    hw = band_halfwidth(pars)
    assert res.success and res.band_excess <= stpm.band_tol
    assert _in_band_after_T(res, hw) <= 1e-5
    t, X = res.trajectory(2000)
    assert t[-1] == pytest.approx(res.T_total) and res.T_total > res.T
    assert np.all(np.abs(X[:, 0]) <= pars.abstract.x0_hat * (1 + 1e-9))
    assert np.allclose(X[-1], res.x_ss, atol=1e-6 * 2 * pars.abstract.r)
    # the band is left before T (T is the last entry, not a first touch)
    before = t < res.T * (1 - 1e-3)
    assert np.any(np.any(np.abs(X[before] - res.x_ss) > hw, axis=1))


@pytest.mark.parametrize("row, bracket", ISSUE_ROWS[1:3])
def test_a_longer_stay_closes_the_bracket_on_the_settle_optimum(stpm, sampled, pars, row, bracket):
    """M = 240: lower = admissible (the exact sampled settle optimum, the issue's lower value), and the
    continuous settle optimum (tail <= 240 h) lies within one sample of it."""
    c = _case(pars, row)
    res = stpm.solve(c.x_init, c.x3_ref, c.d, target="settle")
    b = sampled.settle_bracket(c.x_init, c.x3_ref, c.d, M=240, N_hint=math.ceil(res.T / pars.h))
    assert b.N_lower == b.N_upper and round(b.T_upper * 1e3, 3) == bracket[0]
    assert abs(res.T - b.T_upper) < pars.h


def test_bracket_certificates_and_the_lp_trajectories(sampled, pars):
    """N-1 infeasible, N feasible for both LPs; the LP inputs are admissible and do what they claim."""
    c = _case(pars, ISSUE_ROWS[1][0])
    x_init, x_ss = np.array(c.x_init), sampled.am.x_ss(c.x3_ref, c.d)
    b = sampled.settle_bracket(c.x_init, c.x3_ref, c.d)
    M, hw, a = b.M, band_halfwidth(pars), pars.abstract
    for N, end in ((b.N_lower, False), (b.N_upper, True)):
        assert sampled._settle_lp(N - 1, M, x_init, c.d, x_ss, end) is None
        assert sampled._settle_lp(N, M, x_init, c.d, x_ss, end) is not None
    assert b.N_lower <= b.N_upper
    for N, u, x, end in ((b.N_lower, b.u_lower, b.x_lower, False), (b.N_upper, b.u_upper, b.x_upper, True)):
        assert u.shape == (N + M,) and x.shape == (N + M + 1, 4)
        assert np.all(np.abs(u) <= a.u_hat * (1 + 1e-9))
        assert np.all(np.abs(x[:, 0]) <= a.x0_hat * (1 + 1e-7))
        assert np.all(np.abs(x[N:] - x_ss) <= hw * (1 + 1e-6))
        if end:
            assert np.allclose(x[-1, [0, 2, 3]], x_ss[[0, 2, 3]], atol=1e-6 * hw[[0, 2, 3]])
    # sampled_limit(target="settle") is the admissible value with the lower bound attached
    s = sampled_limit(pars, c.x_init, c.x3_ref, c.d, target="settle")
    assert (s.N, s.N_lower, s.M, s.T) == (b.N_upper, b.N_lower, M, b.T_upper)
    assert s.to_dict()["T_lower"] == pytest.approx(b.T_lower)


def test_settle_between_the_bounds_as_h_is_halved(pars):
    """With the stay horizon fixed in time (M h = the tail bound), the settle optimum stays within
    one sample of the bracket for h, h/2, h/4, and the admissible value closes on it like h."""
    c = _case(pars, ISSUE_ROWS[3][0])
    T = AbstractSTPM(pars, tail_max=120 * pars.h, n_tail=4).solve(c.x_init, c.x3_ref, c.d, target="settle").T
    widths = []
    for k in range(3):
        p = dataclasses.replace(pars, h=pars.h / 2**k)
        b = SampledLimit(p).settle_bracket(c.x_init, c.x3_ref, c.d, M=120 * 2**k, N_hint=math.ceil(T / p.h))
        assert b.T_lower - p.h <= T <= b.T_upper + p.h
        assert b.T_upper - T < 1.5 * p.h
        widths.append(b.T_upper - b.T_lower)
    assert widths[2] <= widths[0] + 1e-12


def test_band_wider_than_the_step_gives_zero(pars):
    """From rest 0.6 Nm off the reference, a 5 % band holds the start: T = 0 exactly, for every target."""
    c = step_case(pars, 0.6, x3_from=0.0)
    wide = AbstractSTPM(pars, band=0.05)
    res = wide.solve(c.x_init, c.x3_ref, c.d, target="settle")
    assert res.T == 0.0 and res.structure == "(none)" and res.success
    assert res.T_total > 0 and np.allclose(res.x_final, res.x_ss, atol=1e-6 * 2 * pars.abstract.r)
    assert _in_band_after_T(res, band_halfwidth(pars, 0.05)) <= 1e-5
    assert wide.solve(c.x_init, c.x3_ref, c.d, target="band").T == 0.0
    b = SampledLimit(pars, band=0.05).settle_bracket(c.x_init, c.x3_ref, c.d)
    assert b.N_lower == b.N_upper == 0
    # the default 1 % band does not hold it: the same step takes time
    assert AbstractSTPM(pars).solve(c.x_init, c.x3_ref, c.d, target="settle").T > 0


def test_in_the_band_but_unable_to_stay_is_not_zero(stpm, pars):
    """A state inside the band that oscillates out of it has T > 0."""
    a = pars.abstract
    x_ss = stpm.am.x_ss(1.0, 0.0)
    hw = band_halfwidth(pars)
    x = x_ss.copy()
    x[2] = 0.9 * hw[2]  # in the band, but swinging with speed difference
    x[1] = x_ss[1]
    x[3] = (x[0] - x[1] / a.k1) / a.sigma
    assert np.all(np.abs(x - x_ss) <= hw)
    res = stpm.solve(x, 1.0, 0.0, target="settle")
    assert res.success and res.T > 0  # its swing would carry x3 out: it has to be caught first
    assert _in_band_after_T(res, hw) <= 1e-5
    t, X = res.trajectory(1000)
    assert np.any(np.any(np.abs(X[t < res.T] - x_ss) > hw, axis=1))


def _swinging(stpm, pars, x3_ref, d, f):
    """On ``x_ss`` but for ``x2``, ``f`` of the half-width off (x3 on the invariant manifold)."""
    a, x = pars.abstract, stpm.am.x_ss(x3_ref, d).copy()
    x[2] += f * band_halfwidth(pars)[2]
    x[3] = (x[0] - x[1] / a.k1) / a.sigma
    return x


def _assert_verified_near_the_bracket(stpm, pars, res, x_init, x3_ref, d):
    x_ss = stpm.am.x_ss(x3_ref, d)
    term, viol, excess, _ = stpm.verify_settle(res.durations, res.controls, res.tail_durations, res.tail_controls,
                                               np.asarray(x_init, float), d, x_ss)
    assert res.success and excess <= stpm.band_tol and term <= stpm.terminal_tol and viol <= stpm.path_tol
    b = SampledLimit(pars).settle_bracket(x_init, x3_ref, d, N_hint=math.ceil(res.T / pars.h))
    assert b.T_lower - pars.h <= res.T <= b.T_upper + pars.h


#: Former failures, in-band swinging states (x3_ref [Nm], d [Nm], x2 offset / half-width): SolverError
#: before the retry ladder.  The first is the sweep's (``benchmarks/bench_stpm.py --settle-sweep``)
#: and the state of the test above (Maximum_Iterations_Exceeded); the second failed verification
#: after an Ipopt success (Solve_Succeeded), found by the same kind of seeded draw.
FORMER_FAILURES = [(1.0, 0.0, 0.9), (1.64, 0.0, -0.8)]


@pytest.mark.parametrize("x3_ref, d, f", FORMER_FAILURES)
def test_former_sweep_failures_are_verified_within_a_sample_of_the_bracket(stpm, pars, x3_ref, d, f):
    x = _swinging(stpm, pars, x3_ref, d, f)
    res = stpm.solve(x, x3_ref, d, target="settle")
    assert res.T > 0
    _assert_verified_near_the_bracket(stpm, pars, res, x, x3_ref, d)


def test_the_retry_ladder_runs_only_after_a_failure(pars, monkeypatch):
    """A first pass that fails (forced here) goes on to the ladder, whose result is verified and
    within one sample of the bracket; a first pass that succeeds is returned as it is."""
    c = _case(pars, ISSUE_ROWS[3][0])
    s = AbstractSTPM(pars)
    today = s.solve(c.x_init, c.x3_ref, c.d, target="settle")
    orig, calls = s._settle_from, []

    def first_pass_fails(*args, warm=0, **kw):
        res, raw, margin = orig(*args, warm=warm, **kw)
        calls.append(warm)
        if warm == 0:
            res.success, res.status, raw.status = False, "Maximum_Iterations_Exceeded", "Maximum_Iterations_Exceeded"
        return res, raw, margin

    monkeypatch.setattr(s, "_settle_from", first_pass_fails)
    res = s.solve(c.x_init, c.x3_ref, c.d, target="settle")
    assert 2 in calls and res.T <= today.T * (1 + 1e-7)
    _assert_verified_near_the_bracket(s, pars, res, c.x_init, c.x3_ref, c.d)
    monkeypatch.undo()
    assert s.solve(c.x_init, c.x3_ref, c.d, target="settle").T == today.T


def test_the_sampled_lp_start_and_the_fine_tail(stpm, pars):
    """The ladder's later rungs alone: the start from the admissible sampled LP, on the NLP and on
    the finer tail NLP, gives a verified settle solution within one sample of the bracket."""
    c = _case(pars, ISSUE_ROWS[3][0])
    x_init, x_ss = np.array(c.x_init), stpm.am.x_ss(c.x3_ref, c.d)
    args = (x_init, c.d, x_ss, stpm.halfwidth, x_ss[[0, 2, 3]])
    for prob in (stpm.settle_problem, stpm._settle_fine_problem()):
        (label, dt0, u0, tdt, tu), = stpm._settle_extra_starts(x_init, c.x3_ref, c.d, x_ss, prob.K)
        assert label == "sampled LP" and len(dt0) == stpm.n_arcs and len(tdt) == prob.K
        assert np.all(np.isin(u0 / pars.abstract.u_hat, (-1.0, 0.0, 1.0))) and np.all(np.abs(tu) <= pars.abstract.u_hat)
        res = stpm._settle_from(prob, args, dt0, u0, tdt, tu, 1, 0.0, warm=2)[0]
        _assert_verified_near_the_bracket(stpm, pars, res, x_init, c.x3_ref, c.d)


def test_a_tail_that_leaves_the_band_is_rejected(stpm, pars):
    """The band optimum's arcs followed by an overshooting tail: verification reports the excess and
    the missed end point, and such a solution is not a success."""
    c = _case(pars, ISSUE_ROWS[0][0])
    x_init, x_ss = np.array(c.x_init), stpm.am.x_ss(c.x3_ref, c.d)
    band = stpm.solve(c.x_init, c.x3_ref, c.d, target="band")
    u_hat = pars.abstract.u_hat
    tail_d, tail_u = np.array([2e-4, 1e-3]), np.array([-u_hat, 0.0])  # keeps pushing past the band
    term, viol, excess, _ = stpm.verify_settle(band.durations, band.controls, tail_d, tail_u, x_init, c.d, x_ss)
    assert excess > 1.0 and term > stpm.terminal_tol
    # the accepted solution passes the same check
    res = stpm.solve(c.x_init, c.x3_ref, c.d, target="settle")
    term, viol, excess, _ = stpm.verify_settle(res.durations, res.controls, res.tail_durations, res.tail_controls,
                                               x_init, c.d, x_ss)
    assert excess <= stpm.band_tol and term <= stpm.terminal_tol and viol <= stpm.path_tol
    # a tail that stays in the band only at coarse instants is caught between them
    from tscontrol.optimal.settle import RawSettle

    bad = RawSettle(durations=band.raw_durations, controls=band.raw_controls, tail_durations=tail_d,
                    tail_controls=tail_u, status="Solve_Succeeded", success=True, iterations=0, solve_time=0.0)
    assert not stpm._settle_result(bad, x_init, c.d, x_ss, 1, 0.0).success


def test_no_verified_settle_raises_with_the_status(pars):
    weak = AbstractSTPM(pars, solver_options={"ipopt.max_iter": 1})
    c = _case(pars, ISSUE_ROWS[0][0])
    with pytest.raises(SolverError) as err:
        weak.solve(c.x_init, c.x3_ref, c.d, target="settle")
    assert err.value.status != "not started"


def test_settle_bad_input(stpm, pars):
    for bad in (0.0, -0.01, float("nan"), float("inf")):
        with pytest.raises(InputError, match="band fraction"):
            AbstractSTPM(pars, band=bad)
        with pytest.raises(InputError, match="band fraction"):
            SampledLimit(pars, band=bad)
        with pytest.raises(InputError, match="band fraction"):
            band_halfwidth(pars, bad)
    with pytest.raises(UnreachableReferenceError):
        stpm.solve(np.zeros(4), 12.0, 0.0, target="settle")
    with pytest.raises(InfeasibleTargetError, match="invariant"):
        stpm.solve([0.0, 1.0, 0.0, 0.0], 1.0, 0.0, target="settle")  # in the band's slack, not on x_ss's manifold
    with pytest.raises(InputError, match="target"):
        stpm.solve(np.zeros(4), 1.0, 0.0, target="stay")
    s = SampledLimit(pars)
    with pytest.raises(InputError, match="M must"):
        s.settle_bracket(np.zeros(4), 1.0, 0.0, M=0)
    with pytest.raises(UnreachableReferenceError):
        s.settle_bracket(np.zeros(4), -30.0, 0.0)
    with pytest.raises(InputError, match="settle_bracket"):
        s.solve(np.zeros(4), 1.0, 0.0, target="settle")
    with pytest.raises(SolverError, match="N_max"):
        SampledLimit(pars, N_max=5).settle_bracket(step_case(pars, -7.3).x_init, -7.3, 0.0)


def test_band_and_point_untouched_by_the_band_option(pars, stpm):
    """The default band fraction gives the very same band optimum as before (same NLP, same half-width)."""
    c = _case(pars, ISSUE_ROWS[2][0])
    r1 = stpm.solve(c.x_init, c.x3_ref, c.d, target="band")
    r2 = AbstractSTPM(pars, band=0.01).solve(c.x_init, c.x3_ref, c.d, target="band")
    assert r1.T == r2.T and np.array_equal(r1.durations, r2.durations)
    assert "tail_durations" not in r1.to_dict() and r1.T_total == r1.T
    wider = AbstractSTPM(pars, band=0.02).solve(c.x_init, c.x3_ref, c.d, target="band")
    assert wider.T < r1.T


# ----------------------------------------------------------------- drive
def _drive_resimulated(drive, res, x5, d):
    """An independent, finer cvodes run (80 points per arc) of a drive settle result's entry and
    tail: ``(t, X, Y)``, the drive states and their abstract coordinates."""
    from tscontrol.optimal.verify import CvodesArcs

    sim = CvodesArcs(drive.f5, n_per_arc=80)
    arcs_d = np.concatenate([res.durations, res.tail_durations])
    arcs_u = np.concatenate([res.controls.reshape(-1, 2), np.asarray(res.tail_controls).reshape(-1, 2)])
    t, X = sim(x5, arcs_d, arcs_u, d)
    return t, X, np.asarray(drive.y.map(X.shape[0])(X.T)).T


@pytest.mark.slow
def test_drive_settle_retries_with_denser_tail_sub_nodes(pars):
    """Case 52 of the default drive-avg batch: with 2 band sub-nodes per tail arc every start
    leaves the band between them (by 11-25 % of the half-width) and no start verifies; the
    retry with 3x the sub-nodes verifies, and a fine cvodes run of its tail stays in the band."""
    from tscontrol.optimal import DriveSTPM, drive_state
    from tscontrol.optimal.drive import SETTLE_SUB_RETRY

    c = generate_cases(pars, 53, 0)[52]
    drive = DriveSTPM(pars)
    res = drive.solve_abstract_state(c.x_init, c.x3_ref, c.d, c.omega_l0, target="settle")
    assert res.success and res.n_starts_tried > 1
    assert set(drive._settle_nlps) == {2, 2 * SETTLE_SUB_RETRY}  # the retry's NLP was needed
    t, _, Y = _drive_resimulated(drive, res, drive_state(pars, c.x_init, c.omega_l0), c.d)
    hw = band_halfwidth(pars)
    assert np.max((np.abs(Y[t >= res.T - 1e-12] - res.x_ss) - hw) / hw) <= drive.band_tol


def test_drive_settle_fig4(pars, stpm):
    """The settle target on the full dq drive: verified by cvodes, in the band from T on, between
    the drive's band optimum and its point optimum, near the abstract settle optimum."""
    from tscontrol.optimal import DriveSTPM, drive_state

    c = step_case(pars, -7.3)
    drive = DriveSTPM(pars)
    x5 = drive_state(pars, c.x_init, c.omega_l0)
    res = drive.solve(x5, c.x3_ref, c.d, target="settle")
    assert res.success and res.model == "drive" and res.verification == "cvodes"
    assert res.band_excess <= drive.band_tol and res.terminal_error <= drive.terminal_tol
    band = drive.solve(x5, c.x3_ref, c.d, target="band")
    point = drive.solve(x5, c.x3_ref, c.d, target="point")
    assert band.T < res.T < point.T
    T_abs = stpm.solve(c.x_init, c.x3_ref, c.d, target="settle").T
    assert abs(res.T / T_abs - 1) < 0.02
    # an independent, finer cvodes run of entry + tail: in the band after T, on x_ss at the end
    t, X, Y = _drive_resimulated(drive, res, x5, c.d)
    hw = band_halfwidth(pars)
    after = t >= res.T - 1e-12
    assert np.max((np.abs(Y[after] - res.x_ss) - hw) / hw) <= drive.band_tol
    assert np.max(np.abs(Y[-1] - res.x_ss) / drive.ranges) <= drive.terminal_tol
    assert np.max(np.hypot(X[:, 0], X[:, 1])) <= pars.I_max * (1 + drive.path_tol)


# ----------------------------------------------------------------- CLI
def _run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_settle_json_and_text(capsys, pars):
    code, out, _ = _run(capsys, "solve", "--ref", "-0.49", "--from-ref", "0.116", "--load", "-2.84",
                        "--target", "settle", "--sampled", "--json")
    assert code == 0
    d = json.loads(out)
    assert d["target"] == "settle" and d["success"]
    assert d["T_total"] == pytest.approx(d["T"] + sum(d["tail_durations"]))
    assert d["sampled"]["T_lower"] <= d["T"] <= d["sampled"]["T"]
    assert (d["sampled"]["N_lower"], d["N"], d["sampled"]["M"]) == (35, 37, 120)
    code, out, _ = _run(capsys, "solve", "--ref", "-7.3", "--target", "settle", "--sampled")
    assert code == 0
    assert "entry into the band for good" in out and "tail:" in out and "lower 111 samples" in out
    code, out, _ = _run(capsys, "solve", "--ref", "2", "--band", "0.02", "--json")
    assert code == 0 and json.loads(out)["target"] == "band"


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--ref", "1", "--band", "0"], "--band"),
        (["--ref", "1", "--band", "-0.1"], "--band"),
        (["--ref", "1", "--band", "nan"], "--band"),
        (["--ref", "12", "--target", "settle"], "unreachable reference"),
        (["--ref", "1", "--state", "0,1,0,0", "--target", "settle"], "invariant"),
        (["--ref", "1", "--target", "settle", "--sampled", "--stay-samples", "0"], "--stay-samples"),
    ],
)
def test_cli_settle_bad_input_exits_2_with_one_line(capsys, argv, needle):
    code, out, err = _run(capsys, "solve", *argv)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and needle in err


def test_cli_settle_solver_failure_exits_2_with_its_status(capsys, monkeypatch):
    """No verified settle found: Ipopt allowed one iteration (every start and the retry ladder
    stop there), so the CLI's report of a failed solve is reached in a second: the report a
    settle NLP that fails on its own gets too (e.g. ``--arcs 3`` for the Fig. 4 step, after about 20 s)."""
    import functools

    import tscontrol.optimal as optimal

    monkeypatch.setattr(optimal, "AbstractSTPM", functools.partial(optimal.AbstractSTPM,
                                                                   solver_options={"ipopt.max_iter": 1}))
    code, out, err = _run(capsys, "solve", "--ref", "-7.3", "--target", "settle")
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert "no verified entry + tail" in err and "status=Maximum_Iterations_Exceeded" in err


def test_cvodes_verification_of_a_trajectory_it_cannot_integrate_is_nan_not_an_error():
    """Drive 1 of `benchmarks/bench_drives.py` (seed 0), its 80 % step: a start's feedforward guess
    blew up (non-finite voltages), and the cvodes re-simulation of Ipopt's answer raised CasADi's
    RuntimeError out of `DriveSTPM.solve`. Such a trajectory now fails verification like any
    other, and the solve reports `SolverError` with its status."""
    from tscontrol import DrivePars
    from tscontrol.optimal.drive import drive5_model, solve_drive_step
    from tscontrol.optimal.verify import CvodesArcs
    from tscontrol.sim.scenarios import deployed_reachable_range

    pars = DrivePars()
    arcs = CvodesArcs(drive5_model(pars))
    _, X = arcs(np.zeros(5), [1e-4, 1e-4], [[np.nan, 0.0], [0.0, 0.0]], 0.0)
    assert X.shape[0] == 1 + 2 * arcs.n_per_arc and np.all(np.isnan(X[1:]))
    _, X = arcs(np.zeros(5), [1e-4], [[10.0, 20.0]], 0.0)
    assert np.all(np.isfinite(X))
    drive1 = DrivePars(p=1, r_s=5.076935000049661, psi_m=0.07721363787287765, L_d=0.014253933637009473,
                       L_q=0.005259913466199038, J_m=0.0035920668117184096, J_l=0.020562624699904435,
                       c=12.271762398093218, h=6.726872211976585e-05, v_dc=449.8559452686924,
                       I_max=24.00544019515796)
    ref = -round(0.8 * deployed_reachable_range(drive1)[1], 4)
    try:
        res = solve_drive_step(drive1, ref, target="settle")
    except SolverError as exc:
        assert exc.status
    else:
        assert res.success
