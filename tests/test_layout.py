"""Named layouts: one name -> slice table for SX and numpy, and the controller's, the loop's use of it."""

import casadi as ca
import numpy as np
import pytest

from tscontrol.control import controller as ctl
from tscontrol.control.layout import Layout
from tscontrol.errors import InputError
from tscontrol.sim import drive_loop as dl


def test_get_set_pack_on_numpy_and_sx():
    inner = Layout([("a", 2), ("b", 1)])
    L = Layout([("x", 3), ("s", 1), ("sub", inner)])
    assert L.size == 7 and L.labels == ("x0", "x1", "x2", "s", "a0", "a1", "b")
    assert L.slice("sub.a") == slice(4, 6) and L.index("sub.b") == 6 and L.index("s") == 3
    v = np.arange(7.0)
    assert L.get(v, "s") == 3.0 and np.array_equal(L.get(v, "sub.a"), [4.0, 5.0])
    L.set(v, "sub.a", [40.0, 50.0])
    L.set(v, "x", 0.5)
    assert np.array_equal(v, [0.5, 0.5, 0.5, 3.0, 40.0, 50.0, 6.0])
    packed = L.pack(x=[1, 2, 3], s=4, sub=[5, 6, 7])
    assert np.array_equal(packed, np.arange(1.0, 8.0))
    # the same table reads and builds SX
    sym = ca.SX.sym("v", L.size)
    assert str(L.get(sym, "s")) == "v_3"
    f = ca.Function("f", [sym], [L.pack(x=L.get(sym, "x"), s=2 * L.get(sym, "s"), sub=L.get(sym, "sub"))])
    assert np.array_equal(np.asarray(f(np.arange(7.0))).ravel(), [0, 1, 2, 6, 4, 5, 6])


def test_bad_use_raises():
    L = Layout([("x", 2), ("y", 1)])
    with pytest.raises(InputError):
        L.slice("z")
    with pytest.raises(InputError):
        L.slice("x.y")
    with pytest.raises(InputError):
        L.pack(x=[1, 2])  # a forgotten field is an error, not a zero
    with pytest.raises(InputError):
        L.pack(x=[1, 2], y=3, z=4)
    with pytest.raises(InputError):
        L.pack(x=[1, 2, 3], y=3)
    with pytest.raises(InputError):
        Layout([("x", 2), ("x", 1)])
    with pytest.raises(InputError):
        Layout([("x", 2, ("only_one",))])


def test_controller_and_loop_layouts_keep_the_documented_order():
    M = ctl.MEM_LAYOUT
    assert ctl.MEM_LABELS == M.labels and ctl.N_MEM == M.size == 62
    assert M.index("capture_prev") == M.index("lqr_prev") + 1  # the two latches of the outer law
    # the covariance: its upper triangle, row by row
    assert M.labels[M.slice("P_prior")][:6] == ("P00", "P01", "P02", "P03", "P04", "P11")
    assert len(M.labels[M.slice("P_prior")]) == 15 and M.labels[M.index("P_prior") + 14] == "P44"
    assert M.labels[M.slice("duty_loaded")] == ("duty_a_loaded", "duty_b_loaded", "duty_c_loaded")
    assert ctl.MEM_ADAPT == M.index("a_prior") == ctl.MEM_LABELS.index("a_Jm_prior")
    assert ctl.DIAG_LABELS == ctl.DIAG_LAYOUT.labels and "lambda" in ctl.DIAG_LABELS
    L = dl.LOOP_LAYOUT
    assert dl.N_X == L.size == 9 + ctl.N_MEM
    assert L.slice("mem.duty_loaded") == slice(9 + M.index("duty_loaded"), 9 + M.index("duty_loaded") + 3)
    assert dl.Y_LABELS[-len(ctl.DIAG_LABELS):] == ctl.DIAG_LABELS
    assert dl.U_LABELS[dl.U_LAYOUT.index("tick")] == "tick" and dl.N_U_BASIC == 7


def test_initial_loop_state_is_the_scenarios_start(pars):
    """The one builder of the loop state at t_0: the scenario's X0 re-run period by period gives its log."""
    from tscontrol.sim.scenarios import run_drive_step

    run = run_drive_step(pars, -3.0, x3_from=1.0, d=0.5, duration=0.003, jit=False)
    L = dl.LOOP_LAYOUT
    assert np.array_equal(L.get(run.X0, "x_plant"), run.Y[0, dl.Y_LAYOUT.slice("x_plant")])
    assert np.array_equal(L.get(run.X0, "duty_loaded"), L.get(run.X0, "mem.duty_loaded"))
    assert np.array_equal(L.get(run.X0, "mem.i_dq_pred"), L.get(run.X0, "x_plant")[:2])
    loop = dl.DriveLoop(pars, "drive-avg", jit=False, chunk=16)
    _, Y = loop.run(run.X0, run.U)
    assert np.array_equal(Y, run.Y)
