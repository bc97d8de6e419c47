"""The lazy SQTOC decision (``sqtoc_lazy_function``) equals the whole SX SQTOC (``sqtoc_function``).

The lazy decision evaluates only the stages its mode needs (``docs/codegen.md``, "The lazy
SQTOC decision"); its outputs must be those of the SX Function bit for bit (torques compared
with ``==``, so ``-0.0 == 0.0``), on recorded and random inputs of every mode, on bad inputs,
and on the states of closed loops; the generated C must branch.
"""

import re

import numpy as np
import pytest

from sqtoc_inputs import sqtoc_samples
from tscontrol import codegen
from tscontrol.cases import generate_cases
from tscontrol.codegen import icount
from tscontrol.control.sqtoc import MODES, SQTOCConfig, sqtoc_function, sqtoc_lazy_function, sqtoc_preset
from tscontrol.sim.abstract_loop import simulate_abstract

N_INPUTS = 20000


def _configs(pars):
    return {
        "settle": sqtoc_preset("settle", pars),
        "settle-exact-state": sqtoc_preset("settle"),
        "equilibrium": sqtoc_preset("equilibrium"),
        "paper": sqtoc_preset("paper"),
        "back_emf": SQTOCConfig.equilibrium(back_emf=True),
        "first-settle": SQTOCConfig.settle(settle_share=0.9, corner_capture=False, capture_slew_periods=3.0,
                                           lqr_in_capture=False, back_emf=False),
        "settle-no-lqr-in-capture": SQTOCConfig(lqr_in_capture=False),
        "no-lqr": SQTOCConfig(use_lqr=False),
        "no-blending": SQTOCConfig(blending=False),
        "paper-no-reversal": SQTOCConfig.paper(reversal=False),
    }


CONFIGS = [
    "settle", "settle-exact-state", "equilibrium", "paper", "back_emf", "first-settle", "settle-no-lqr-in-capture",
    "no-lqr", "no-blending", "paper-no-reversal",
]


@pytest.fixture(scope="module")
def inputs(pars):
    return sqtoc_samples(pars, N_INPUTS, np.random.default_rng(20261217))


def _both(pars, cfg, S):
    n = S[0].shape[1]
    full = [np.asarray(v) for v in sqtoc_function(pars, cfg).map(n)(*S)[:3]]
    lazy = [np.asarray(v) for v in sqtoc_lazy_function(pars, cfg).map(n)(*S)]
    return full, lazy


def _assert_same(full, lazy):
    for name, a, b in zip(("T_e_ref", "mode", "lqr_active"), full, lazy):
        assert np.all(np.isfinite(b)), name
        assert np.array_equal(a, b), (name, int(np.sum(a != b)))


@pytest.mark.parametrize("name", CONFIGS)
def test_lazy_decision_equals_the_whole_sqtoc(pars, inputs, name):
    """20,000 inputs of the tests' mixture (every mode the config has): the same torque, mode
    and LQR flag, bit for bit."""
    cfg = _configs(pars)[name]
    full, lazy = _both(pars, cfg, inputs)
    _assert_same(full, lazy)
    expected = set(MODES.values())
    if cfg.settle_share == 0:
        expected -= {MODES["capture"]}
    if not cfg.use_lqr:
        expected -= {MODES["lqr"]}
    if not cfg.blending:
        expected -= {MODES["blended"]}
    if not cfg.reversal:
        expected -= {MODES["reversal"]}
    assert set(np.unique(full[1]).astype(int)) == expected


@pytest.mark.parametrize("name", ["settle", "equilibrium", "back_emf", "first-settle"])
def test_lazy_decision_on_bad_inputs(pars, name):
    """NaN, +-inf, huge and signed-zero entries (one or two per input): the same outputs."""
    cfg = _configs(pars)[name]
    X = sqtoc_samples(pars, 2000, np.random.default_rng(8))
    rng = np.random.default_rng(9)
    bad = np.array([np.nan, np.inf, -np.inf, 1e300, -1e300, 0.0, -0.0, 1e-300])
    rows = [(0, i) for i in range(4)] + [(k, 0) for k in range(1, 5)]
    for j in range(X[0].shape[1]):
        for _ in range(1 + j % 2):
            k, i = rows[rng.integers(len(rows))]
            X[k][i, j] = bad[rng.integers(len(bad))]
    _assert_same(*_both(pars, cfg, X))


@pytest.mark.parametrize("name", ["settle-exact-state", "equilibrium", "paper"])
def test_lazy_decision_on_closed_loop_states(pars, name):
    """The states of 30 closed loops of ``generate_cases`` (650 periods each, the whole SQTOC in
    the loop), with the loop's own LQR latch: the lazy decision gives the loop's outputs; the
    states on Gamma (blended, then sliding along it with misses at rounding level) included."""
    cfg = _configs(pars)[name]
    S = [[] for _ in range(6)]
    modes = []
    for case in generate_cases(pars, 30, 0):
        run = simulate_abstract(pars, case, config=cfg, duration=650 * pars.h)
        n = len(run.mode)
        prev = np.r_[0.0, run.lqr_active[:-1]]
        cap = np.r_[0.0, (run.mode[:-1] == MODES["capture"]).astype(float)]
        for k, v in enumerate((run.x[:n].T, np.full((1, n), run.d), np.full((1, n), run.x3_ref), prev[None, :],
                               np.zeros((1, n)), cap[None, :])):
            S[k].append(v)
        modes.append(run.mode)
    S = [np.hstack(v) for v in S]
    full, lazy = _both(pars, cfg, S)
    assert np.array_equal(full[1].ravel(), np.concatenate(modes))  # these are the loop's own decisions
    assert {MODES["blended"], MODES["lqr"]} <= set(np.unique(full[1]).astype(int))
    _assert_same(full, lazy)


def _c_bodies(text):
    return dict(re.findall(r"/\* (\w+):\(.*?\*/\nstatic int \w+\(.*?\{\n(.*?)\n\}\n", text, re.S))


def test_generated_decision_branches(table1_c, tmp_path):
    """The C of the decision: each stage is a function of its own behind a C branch; the LQR's
    case and a capture under way have no trigonometry, a capture that starts only its wait's
    (``capture_late``: the flow over one period is constant, the ramp's cos and sin and the swing
    angles' asin of the capture one period on); the prediction with ``u_e`` and its rollback (one
    atan, the acos of Gamma at the state and at the landing) are in the ``plan_e`` stage only,
    and the plans with ``0`` and ``-u_e`` (two atan, two acos) in the final case only."""
    gen = table1_c(tmp_path / "gen")
    text = gen.source.read_text()
    text = text[: text.index("CASADI_SYMBOL_EXPORT int sqtoc(")]
    text = text[: text.index("/* ctl_")] if "/* ctl_" in text else text
    b = _c_bodies(text)
    assert {"sqtoc_stage_base", "sqtoc_stage_capture", "sqtoc_stage_plan_e", "sqtoc_case_lqr", "sqtoc_case_capture",
            "sqtoc_case_held", "sqtoc_case_expand", "sqtoc_case_plans", "sqtoc_if_lqr", "sqtoc_if_held",
            "sqtoc_if_capture", "sqtoc_if_expand"} <= set(b)
    for k in ("lqr", "held", "capture", "expand"):
        assert re.search(r"\bif \(", b[f"sqtoc_if_{k}"]) and "else" in b[f"sqtoc_if_{k}"], k

    def calls(name, f):
        return len(re.findall(rf"\b{f}\(", b[name]))

    for name in ("sqtoc_stage_base", "sqtoc_case_lqr", "sqtoc_case_held", "sqtoc_case_expand"):
        assert all(calls(name, f) == 0 for f in ("sin", "cos", "atan", "acos", "asin", "atan2")), name
    assert all(calls("sqtoc_case_capture", f) == 0 for f in ("atan", "acos", "atan2"))
    assert calls("sqtoc_case_capture", "asin") == 4
    assert calls("sqtoc_stage_plan_e", "atan") == 1 and calls("sqtoc_stage_plan_e", "acos") == 2
    # the plans: two landings, and the final arc's landing from the state itself (SQTOCConfig.final_arc)
    assert calls("sqtoc_case_plans", "atan") == 3 and calls("sqtoc_case_plans", "acos") == 2
    assert sum(calls(n, "atan") for n in b) == 4 and sum(calls(n, "acos") for n in b) == 4


@pytest.mark.skipif(icount.tools()["x86"] is not None, reason=f"no x86 counter ({icount.tools()['x86']})")
def test_instructions_follow_the_mode(pars, tmp_path):
    """Counted (callgrind), not timed: an LQR decision costs less than a fifth of one that needs
    the three plans (blended, rollback), a capture under way (``capture_prev = 1``) less than
    half, a capture that starts (its wait's test, ``capture_late``) and an expansion less than
    the three-plan ones."""
    cfg = SQTOCConfig()
    S = sqtoc_samples(pars, 2000, np.random.default_rng(13))
    modes = np.asarray(sqtoc_function(pars, cfg)(*S)[1]).ravel().astype(int)
    held = S[5].ravel() > 0.5
    keys = [m for m in MODES.values() if m != MODES["capture"]] + ["held", "start"]
    sel = {m: modes == m for m in MODES.values()}
    sel["held"], sel["start"] = (modes == MODES["capture"]) & held, (modes == MODES["capture"]) & ~held
    pick = {m: [tuple(x[:, k] for x in S) for k in np.flatnonzero(sel[m])[:4]] for m in keys}
    gen = codegen.generate_controller(pars, tmp_path / "gen", sqtoc_config=cfg)
    samples = [u for m in keys for u in pick[m]]
    c = icount.count_x86(gen, {"sqtoc": samples}, build_dir=tmp_path)["sqtoc"]
    per, k = {}, 0
    for m in keys:
        assert pick[m], m
        per[m] = c[k:k + len(pick[m])]
        k += len(pick[m])
    three = min(per[MODES["blended"]].min(), per[MODES["rollback"]].min())
    assert per[MODES["lqr"]].max() < three / 5, per
    assert per["held"].max() < three / 2, per
    for m in ("expansion", "saturation", "reversal"):
        assert per[MODES[m]].max() < three, (m, per)
    assert per["start"].max() < three, per
