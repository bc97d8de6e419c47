"""The instruction-count harness of ``benchmarks/bench_codegen.py`` (``tscontrol.codegen.icount``).

Nothing about speed is asserted, only that the counters measure what they claim: one count
per recorded input, deterministic, zero work counted for nothing, and the structure of the
code (the whole controller step contains an SQTOC decision and costs more than one; a period
where the LQR holds, or the safe state, skips it).  Each
counter is optional: a missing tool skips its tests with the package to install.
"""

import numpy as np
import pytest

from tscontrol import DrivePars, codegen
from tscontrol.codegen import icount
from tscontrol.control import controller as ctl
from tscontrol.control import sqtoc as sq

from sqtoc_inputs import sqtoc_samples

TOOLS = icount.tools()
needs_x86 = pytest.mark.skipif(TOOLS["x86"] is not None, reason=f"no callgrind ({TOOLS['x86']})")
needs_arm = pytest.mark.skipif(TOOLS["arm"] is not None, reason=f"no ARM cross toolchain/qemu ({TOOLS['arm']})")


@pytest.fixture(scope="module")
def setup(tmp_path_factory, table1_c):
    pars = DrivePars()
    gen = table1_c(tmp_path_factory.mktemp("icount"))
    S = sqtoc_samples(pars, 4, np.random.default_rng(7))
    sq = [tuple(x[:, k] for x in S) for k in range(4)]
    sq.append((np.zeros(4), 0.0, 0.0, 0.0, 0.0, 0.0))  # the decision of the drive at rest (input 4)
    mem0 = ctl.initial_memory(pars)
    nan = float("nan")
    # a valid measurement at rest and a NaN current burst (the fault path), same memory
    cs = [((0.0, 0.0, 0.0), 0.0, pars.v_dc, 0.0, 0.0, mem0, 0.0, 0.0),
          ((nan, 0.0, 0.0), 0.0, pars.v_dc, 0.0, 0.0, mem0, 1.0, 1.0)]
    # the same input twice: its two counts must agree
    samples = {"sqtoc": sq + [sq[0]], "controller_step": cs + [cs[0]]}
    return gen, samples


def _check(counts, samples):
    for name, c in counts.items():
        assert c.dtype.kind == "i" and c.shape == (len(samples[name]),)
        assert np.all(c > 100)
        assert c[-1] == c[0]  # deterministic: the repeated input costs the same
    # at rest with the latch clear the step runs the SQTOC decision of the drive at rest among the
    # rest: it costs more than that decision alone (step inputs 0 and 2, decision input 4; step
    # input 1, the safe state, runs none)
    assert counts["controller_step"][[0, 2]].min() > counts["sqtoc"][4]


def test_harness_source_has_one_mark_per_call_and_the_fault_literals(setup):
    gen, samples = setup
    src = icount.icount_harness_source(gen, samples)
    assert src.count("TSC_MARK();") == 2 * len(samples)  # after the warm-up and after each call
    assert "(double)NAN" in src and "tsc_icount_mark" in src


@needs_x86
def test_callgrind_counts_one_call_per_input(setup, tmp_path):
    gen, samples = setup
    counts = icount.count_x86(gen, samples, build_dir=tmp_path)
    _check(counts, samples)
    assert icount.summary(counts["sqtoc"])["worst"] == counts["sqtoc"].max()


@needs_arm
def test_qemu_counts_one_call_per_input(setup, tmp_path):
    gen, samples = setup
    counts = icount.count_arm(gen, samples, build_dir=tmp_path)
    _check(counts, samples)
    if TOOLS["arm_size"] is not None:
        pytest.skip(f"no arm-linux-gnueabihf-size ({TOOLS['arm_size']})")
    size = icount.arm_code_size(gen, build_dir=tmp_path)
    assert set(size) == {codegen.CASADI_NAME, codegen.WRAPPER_NAME}
    assert size[codegen.CASADI_NAME][0] > size[codegen.WRAPPER_NAME][0] > 0


def _sqtoc_body(gen):
    """The C of the SQTOC decision: CasADi's text up to the ``sqtoc`` entry point."""
    text = gen.source.read_text()
    return text[: text.index("CASADI_SYMBOL_EXPORT int sqtoc(")]


def test_generated_code_makes_fewer_libm_calls(setup):
    """Structure, not speed: no fmin/fmax or floor call is left to libm, and the trig-light
    SQTOC (before: 30 sin/cos call sites, 6 floor, 3 asin, 3 atan2) has one atan per plan (its
    landing angle), one acos per Gamma point, no atan2, and sin/cos only for the three
    rollback cuts' rotations, one sin per shared Gamma branch and, in the settle-aware
    default, the corner capture's two ramp ends (a sin and a cos each): 12 sin/cos; the late
    capture's wait (``capture_late``, only where a capture starts) adds the two ramp ends of the
    capture one period on (16) and the four swing angles of the two entry times (4 asin)."""
    import re

    gen, _ = setup
    text = gen.source.read_text()
    assert not re.search(r"\bfm(in|ax)f?\(", text)
    body = _sqtoc_body(gen)
    calls = {f: len(re.findall(rf"\b{f}\(", body)) for f in ("sin", "cos", "floor", "atan2", "atan", "asin", "acos")}
    assert calls["floor"] == 0
    assert calls["sin"] + calls["cos"] <= 16, calls
    assert calls["atan2"] == 0 and calls["asin"] == 4, calls
    # one per plan / Gamma point, and the final arc's landing from the state (SQTOCConfig.final_arc)
    assert calls["atan"] == 4 and calls["acos"] == 4, calls


def _branch_inputs(pars):
    """Three periods of the step from the same state at rest, one per outer-law branch: the
    LQR holds (latch set, reference unchanged), a new reference (the SQTOC), a NaN current
    (the safe state: no law, no PTC)."""
    mem = ctl.initial_memory(pars)
    hold = mem.copy()
    ctl.MEM_LAYOUT.set(hold, "lqr_prev", 1.0)
    nan = float("nan")
    return [((0.0, 0.0, 0.0), 0.0, pars.v_dc, 0.0, 0.0, hold, 0.0, 0.0),
            ((0.0, 0.0, 0.0), 0.0, pars.v_dc, -7.3, 0.0, mem, 0.0, 0.0),
            ((nan, 0.0, 0.0), 0.0, pars.v_dc, 0.0, 0.0, mem, 0.0, 0.0)]


def test_the_lqr_and_safe_branches_do_not_contain_the_sqtoc(setup):
    """Structure of the generated C: the outer law is a C switch, and only its default case
    calls the SQTOC (the lazy decision, whose stages have the Gamma geometry's inverse
    trigonometry)."""
    import re

    gen, _ = setup
    text = gen.source.read_text()
    bodies = dict(re.findall(r"/\* (\w+):\(.*?\*/\nstatic int \w+\(.*?\{\n(.*?)\n\}\n", text, re.S))
    law = {k for k in bodies if k.startswith("ctl_outer_law")}
    assert law == {"ctl_outer_law", "ctl_outer_law_0", "ctl_outer_law_1", "ctl_outer_law_default"}
    assert "switch (" in bodies["ctl_outer_law"] and bodies["ctl_outer_law"].count("case ") == 2
    for case in ("ctl_outer_law_0", "ctl_outer_law_1"):
        assert not re.search(r"\b(acos|asin|atan2|sin|cos)\(", bodies[case]), case
        assert not re.search(r"\bcasadi_f\d+\(", bodies[case]), case
    names = icount.casadi_function_names(gen)
    called = {names[c] for c in re.findall(r"\b(casadi_f\d+)\(", bodies["ctl_outer_law_default"])}
    assert "sqtoc_stage_base" in called and all(n.startswith("sqtoc_") for n in called), called
    assert re.search(r"\bacos\(", bodies["sqtoc_stage_plan_e"])


@needs_x86
def test_an_lqr_period_skips_the_sqtoc(setup, tmp_path):
    """Counted, not timed: a period where the LQR holds costs less than one that runs the
    SQTOC by at least half an SQTOC decision, and the safe state (no law, no PTC) less still."""
    gen, samples = setup
    pars = DrivePars()
    cs = _branch_inputs(pars)
    f = ctl.controller_step_function(pars)
    i_mode = ctl.DIAG_LABELS.index("sqtoc_mode")
    modes = [float(np.asarray(f(*u)[2]).ravel()[i_mode]) for u in cs]
    assert modes[0] == sq.MODES["lqr"] and modes[1] not in (sq.MODES["lqr"], ctl.MODE_NONE)
    assert modes[2] == ctl.MODE_NONE
    counts = icount.count_x86(gen, {"sqtoc": samples["sqtoc"], "controller_step": cs}, build_dir=tmp_path)
    hold, law, safe = counts["controller_step"]
    assert hold + 0.5 * counts["sqtoc"].min() < law, (hold, law, counts["sqtoc"])
    assert safe < hold
