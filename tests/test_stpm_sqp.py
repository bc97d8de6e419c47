"""The SQP path of the band and point STPM (``AbstractSTPM(nlp_method="sqp")``): the same optima
as Ipopt, its fallback, its failures reported, and qpOASES kept quiet."""

import json

import numpy as np
import pytest

import tscontrol.optimal.stpm as stpm_mod
import tscontrol.optimal.switching as switching
from tscontrol.cases import generate_cases, step_case
from tscontrol.cli import main
from tscontrol.errors import InputError, SolverError
from tscontrol.optimal import AbstractSTPM


@pytest.fixture(scope="module")
def solvers(pars):
    return AbstractSTPM(pars), AbstractSTPM(pars, nlp_method="sqp")


def _fresh(solver, c, target):
    stpm_mod._MEMO.clear()
    return solver.solve(c.x_init, c.x3_ref, c.d, target=target)


@pytest.mark.parametrize("target", ["band", "point"])
def test_sqp_finds_ipopts_optimum(solvers, pars, target):
    ipopt, sqp = solvers
    ratios, excess, by_sqp = [], [], 0
    for c in generate_cases(pars, 30, seed=0):
        ri, rs = _fresh(ipopt, c, target), _fresh(sqp, c, target)
        assert rs.success and rs.structure == ri.structure
        by_sqp += bool(sqp.problems[target].sqp_solver.stats()["success"])  # its last solve
        ratios.append(rs.T / ri.T - 1)
        if target == "band":
            hw = sqp.halfwidth
            excess.append([np.max(np.abs(r.x_final - r.x_ss) / hw) - 1 for r in (rs, ri)])
    ratios = np.array(ratios)
    assert by_sqp >= 25  # the SQP solved them, not its fallback
    if target == "point":
        assert np.all(np.abs(ratios) <= 1e-9)
    else:
        # the same optimum to the NLPs' tolerance: both stop within about 1e-8 of the band's
        # half-width of its edge (their constraint tolerance, 1e-10 on the scaled rows), Ipopt
        # more often outside it, so the SQP's T is never below Ipopt's
        assert np.all(np.abs(ratios) <= 1e-8) and np.all(ratios >= -1e-9)
        assert np.all(np.array(excess) <= 1e-7)


def test_a_failed_sqp_falls_back_on_ipopt_from_the_same_start(pars, monkeypatch):
    c = step_case(pars, -7.3)
    ref = _fresh(AbstractSTPM(pars), c, "point")
    monkeypatch.setitem(switching.SQP_OPTIONS, "max_iter", 1)
    weak = AbstractSTPM(pars, nlp_method="sqp")
    calls = []
    solve = switching.SwitchingTimeProblem.solve

    def spy(self, *args, **kw):
        raw = solve(self, *args, **kw)
        calls.append((raw.method, raw.status))
        return raw

    monkeypatch.setattr(switching.SwitchingTimeProblem, "solve", spy)
    r = _fresh(weak, c, "point")
    assert calls[0] == ("sqp", "Maximum_Iterations_Exceeded") and calls[1] == ("ipopt", "Solve_Succeeded")
    assert r.success and r.T == pytest.approx(ref.T, rel=1e-9)


def test_sqp_and_ipopt_both_failing_raise_with_the_status(pars, monkeypatch):
    monkeypatch.setitem(switching.SQP_OPTIONS, "max_iter", 1)
    weak = AbstractSTPM(pars, max_starts=2, nlp_method="sqp", solver_options={"ipopt.max_iter": 1})
    with pytest.raises(SolverError) as err:
        _fresh(weak, step_case(pars, -7.3), "point")
    assert err.value.status == "Maximum_Iterations_Exceeded" and err.value.residual > 0


def test_the_settle_target_starts_from_ipopt_whatever_the_method(pars):
    # case 2: from the SQP's band and point optima (the same to 1e-9) the settle NLP ends 0.63 %
    # lower, at another local optimum
    c = generate_cases(pars, 3, seed=0)[2]
    ri = AbstractSTPM(pars).solve(c.x_init, c.x3_ref, c.d, target="settle")
    rs = AbstractSTPM(pars, nlp_method="sqp").solve(c.x_init, c.x3_ref, c.d, target="settle")
    assert rs.T == ri.T and np.array_equal(rs.tail_durations, ri.tail_durations)


def test_an_unknown_method_is_refused(pars):
    with pytest.raises(InputError, match="nlp_method"):
        AbstractSTPM(pars, nlp_method="snopt")


def test_building_the_sqp_prints_nothing(pars, capfd):
    # capfd: the process's file descriptors too, where a C library's banner would go
    AbstractSTPM(pars, nlp_method="sqp")
    out, err = capfd.readouterr()
    assert out == "" and "qpOASES" not in err


def test_cli_solve_with_the_sqp_writes_clean_json(capsys):
    assert main(["solve", "--ref", "-7.3", "--nlp", "sqp", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["success"] and d["target"] == "band"
    assert main(["solve", "--ref", "-7.3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["T"] == pytest.approx(d["T"], rel=1e-8)


def test_cli_refuses_the_sqp_for_the_drive_model(capsys):
    assert main(["solve", "--ref", "-7.3", "--model", "drive", "--nlp", "sqp"]) == 2
    err = capsys.readouterr().err
    assert "--nlp sqp" in err and "drive" in err and len(err.strip().splitlines()) == 1
