"""The safe state in the generated C (docs/safety.md): the compiled controller_step and the
hand-written tsc_controller layer behave like the Python controller under injected faults."""

import ctypes

import casadi as ca
import numpy as np
import pytest

from tscontrol import DrivePars, codegen
from tscontrol.sim.drive_loop import replay
from tscontrol.control import controller as ctl
from tscontrol.control.safety import FAULT_BITS
from tscontrol.sim.scenarios import Fault, run_drive_step

pytestmark = pytest.mark.skipif(codegen.compiler() is None, reason="no C compiler (apt install gcc)")
NAN, INF = float("nan"), float("inf")


@pytest.fixture(scope="module")
def pars():
    return DrivePars()


@pytest.fixture(scope="module", params=[False, True], ids=["double", "float"])
def built(request, table1_c, tmp_path_factory):
    out = tmp_path_factory.mktemp("safety_c")
    gen = table1_c(out, float_type=request.param)
    return gen, codegen.compile_shared(gen)


def test_header_has_the_fault_bits_and_the_timed_isr(built):
    gen, _ = built
    h = gen.wrapper_header.read_text()
    for name, bit in FAULT_BITS.items():
        assert f"#define TSC_FAULT_{name.upper()} {bit}" in h
    assert "int tsc_controller_isr_timed(" in h and "unsigned int tsc_controller_fault(" in h
    assert f"#define TSC_MEM_LAST_TICK {ctl.MEM_LABELS.index('last_tick')}" in h


def test_fault_run_in_c_equals_python(built, pars):
    """The Fig. 4 step with a NaN current burst, an inf angle, a NaN dc link, a frozen sample
    and a burst of overruns, with the compiled controller in the loop: double gives exactly the
    Python trajectory; float raises the same flags in the same periods."""
    gen, so = built
    faults = [Fault("current", 0.001, 4, NAN), Fault("angle", 0.003, 2, INF), Fault("v_dc", 0.005, 3, NAN),
              Fault("stale", 0.007, 5), Fault("skip", 0.009, 8, every=2)]
    run = run_drive_step(pars, -7.3, duration=0.015, faults=faults, counter_start=65530)
    X0 = run.X0
    py = replay(pars, ctl.controller_step_function(pars), X0, run.U)
    i_f, i_s = ctl.DIAG_LABELS.index("fault_flags"), ctl.DIAG_LABELS.index("safe_state")
    assert py["diag"][:, i_s].sum() > 40 and set(np.unique(py["diag"][:, i_f]).astype(int)) >= {
        FAULT_BITS[b] for b in ("current_sample", "encoder_sample", "dc_link_sample", "stale_sample", "missed_period")}
    if not gen.float_type:
        c = replay(pars, ca.external("controller_step", str(so)), X0, run.U)
        for key in ("x", "duty", "mem", "diag"):
            np.testing.assert_array_equal(c[key], py[key])
    else:
        cf = codegen.CFunction(so, gen.functions["controller_step"], float_type=True)
        c = replay(pars, cf, X0, run.U)
        np.testing.assert_array_equal(c["diag"][:, i_f], py["diag"][:, i_f])
        np.testing.assert_array_equal(c["diag"][:, i_s], py["diag"][:, i_s])
        assert np.all(np.isfinite(c["mem"]))
        safe = py["diag"][:, i_s] > 0.5
        assert np.all(c["duty"][safe] == 0.5)


def test_tsc_controller_isr_timed_matches_the_python_controller(built, pars):
    gen, so = built
    lib = ctypes.CDLL(str(so))
    real = ctypes.c_float if gen.float_type else ctypes.c_double
    n_mem, n_diag = ctl.N_MEM, len(ctl.DIAG_LABELS)

    class TscController(ctypes.Structure):
        _fields_ = [("mem", real * n_mem), ("diag", real * n_diag)]

    lib.tsc_controller_isr_timed.argtypes = [
        ctypes.POINTER(TscController), ctypes.POINTER(real), real, real, real, ctypes.c_int, ctypes.c_uint,
        ctypes.c_uint, ctypes.POINTER(real),
    ]
    lib.tsc_controller_isr.argtypes = [
        ctypes.POINTER(TscController), ctypes.POINTER(real), real, real, real, ctypes.c_int, ctypes.POINTER(real),
    ]
    lib.tsc_controller_fault.restype = ctypes.c_uint
    c = TscController()
    lib.tsc_controller_init(ctypes.byref(c))
    py = ctl.Controller(pars)
    ok = [0.3, -0.1, -0.2]
    # (i_abc, theta, v_dc, ref, tick, seq); tick None: tsc_controller_isr (auto counters)
    seq = [(ok, 0.1, 560.0, -2.0, 65534, 7), (ok, 0.1, 560.0, -2.0, 65535, 8), (ok, 0.1, 560.0, -2.0, 0, 9),
           ([NAN, -0.1, -0.2], 0.1, 560.0, -2.0, 1, 10), (ok, INF, 560.0, -2.0, 2, 11),
           (ok, 0.1, NAN, -2.0, 3, 12), (ok, 0.1, 560.0, NAN, 4, 13), (ok, 0.1, 560.0, -2.0, 5, 13),
           (ok, 0.1, 560.0, -2.0, 7, 14)] + [(ok, 0.1, 560.0, -2.0, None, None)] * 10
    duty = (real * 3)()
    faults = []
    for i_abc, theta, v_dc, ref, tick, s in seq:
        i = (real * 3)(*i_abc)
        if tick is None:
            assert lib.tsc_controller_isr(ctypes.byref(c), i, theta, v_dc, ref, ctl.MODE_TORQUE, duty) == 0
            d_py = py.step(i_abc, theta, v_dc, ref)
        else:
            assert lib.tsc_controller_isr_timed(ctypes.byref(c), i, theta, v_dc, ref, ctl.MODE_TORQUE, tick, s,
                                                duty) == 0
            d_py = py.step(i_abc, theta, v_dc, ref, tick=tick, sample_seq=s)
        assert lib.tsc_controller_fault(ctypes.byref(c)) == py.fault
        assert lib.tsc_controller_safe_state(ctypes.byref(c)) == int(py.safe_state)
        faults.append(py.fault_names)
        if gen.float_type:
            np.testing.assert_allclose(np.array(duty, float), d_py, atol=1e-4)
        else:
            np.testing.assert_array_equal(np.array(duty, float), d_py)
    assert faults[:3] == [[], [], []]  # the counters wrapped without a fault
    assert faults[3:9] == [["current_sample"], ["encoder_sample"], ["dc_link_sample"], ["reference"],
                           ["stale_sample"], ["missed_period"]]
    assert faults[-1] == [] and not py.safe_state
    assert np.all(np.isfinite(np.array(c.mem, float)))
