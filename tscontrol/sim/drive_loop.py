"""The compiled closed loop: drive plant + the whole controller as one CasADi step function.

One period of the loop (:attr:`DriveLoop.step_function`)::

    y_k      = measure(x_k, noise_k)                    # sample at the zero-vector centre
    duty_new = controller_step(y_k, v_dc_k, ref_k, ...) # computed during [t_k, t_k+1]
    x_k+1    = plant_step(x_k, duty_loaded, v_dc_k, T_l_k)
    duty_loaded <- duty_new                             # takes effect at t_k+1

The loop state is ``X = [x_plant (6), duty_loaded (3), controller memory (62)]``; the
per-step inputs ``u = [T_l, v_dc, noise_a, noise_b, noise_c, ref, mode, tick, sample_seq,
theta_error, v_dc_error, skip]`` carry the load profile, the dc link, the measurement noise
(drawn in numpy, seeded), the references, the PWM period counter and the sample number the
controller is given (:data:`U_LABELS`), and the faults a scenario injects: ``noise_*`` and
``theta_error``, ``v_dc_error`` are added to the measurements (NaN or inf there makes the
sample non-finite), a repeated ``sample_seq`` is a stale sample, and ``skip = 1`` is a
controller overrun (the controller does not run in that period: its memory is unchanged
and the PWM repeats the duty cycles loaded before; the next call sees ``tick`` jump by 2).
The plant parameters ``pp`` are an input, so one compiled loop serves every plant.

The step function is iterated with ``mapaccum`` over chunks of ``chunk`` periods and, when
a C compiler is available, the chunk function is generated as C, compiled with ``-O2``
and loaded with ``casadi.external`` (:func:`tscontrol._build.jit_function`: cached on disk
by a hash of the source, in ``$TSCONTROL_CACHE`` or ``~/.cache/tscontrol``).
``TSCONTROL_JIT=0`` forces CasADi's virtual machine.

:func:`replay` runs the same loop period by period in Python with any controller step
(the CasADi Function, the compiled C through ``casadi.external`` or ctypes), so the
generated C can be compared with the Function in closed loop.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from tscontrol._build import jit_function
from tscontrol.control.controller import (
    DIAG_LAYOUT, MEM_LAYOUT, ControllerConfig, controller_step_function, initial_memory,
)
from tscontrol.control.layout import Layout
from tscontrol.control.safety import COUNTER_MODULUS
from tscontrol.params import DrivePars
from tscontrol.sim.plants import DrivePlant, PlantConfig, X_LABELS, plant_parameter_vector

#: The per-period inputs of the loop (one row of ``U``).
U_LAYOUT = Layout([
    ("T_l", 1), ("v_dc", 1), ("noise", 3, ("noise_a", "noise_b", "noise_c")), ("ref", 1), ("mode", 1),
    ("tick", 1), ("sample_seq", 1), ("theta_error", 1), ("v_dc_error", 1), ("skip", 1),
])
U_LABELS = U_LAYOUT.labels
#: The first seven columns; a ``U`` with only these gets consistent counters (no faults).
N_U_BASIC = U_LAYOUT.index("tick")
#: The loop state ``X``: plant state, the duty cycles loaded for the current period, the
#: controller memory (its fields are ``"mem.<name>"``, e.g. ``"mem.duty_loaded"``).
LOOP_LAYOUT = Layout([
    ("x_plant", len(X_LABELS), X_LABELS), ("duty_loaded", 3, ("duty_a", "duty_b", "duty_c")), ("mem", MEM_LAYOUT),
])
#: The per-period log (one row of ``Y``): plant state at ``t_k``, duty applied in
#: ``[t_k, t_{k+1}]``, the measurements, the plant's peak and mean currents, the diagnostics.
Y_LAYOUT = Layout([
    ("x_plant", len(X_LABELS), X_LABELS), ("duty", 3, ("duty_a", "duty_b", "duty_c")),
    ("i_abc_meas", 3, ("i_a_meas", "i_b_meas", "i_c_meas")), ("theta_enc", 1), ("i_s_peak", 1),
    ("i_mean", 2, ("i_alpha_mean", "i_beta_mean")), ("diag", DIAG_LAYOUT),
])
Y_LABELS = Y_LAYOUT.labels
N_X = LOOP_LAYOUT.size


def compile_function(f: ca.Function, flags=("-O2",)) -> ca.Function:
    """``f`` compiled by the one JIT path, :func:`tscontrol._build.jit_function`."""
    return jit_function(f, flags)


def complete_inputs(U) -> np.ndarray:
    """``U`` with all :data:`U_LABELS` columns: a (N, 7) array gets the counters
    ``tick = sample_seq = k mod 2^16`` and zero fault columns."""
    U = np.asarray(U, float)
    if U.ndim != 2 or U.shape[1] not in (N_U_BASIC, len(U_LABELS)):
        from tscontrol.errors import InputError

        raise InputError(f"U must be (N, {N_U_BASIC}) or (N, {len(U_LABELS)}), got shape {U.shape}")
    if U.shape[1] == N_U_BASIC:
        full = np.zeros((U.shape[0], len(U_LABELS)))
        full[:, :N_U_BASIC] = U
        full[:, U_LAYOUT.index("tick")] = full[:, U_LAYOUT.index("sample_seq")] = np.arange(U.shape[0]) % COUNTER_MODULUS
        U = full
    return U


def loop_step_function(pars: DrivePars, ctrl_config: ControllerConfig, plant_config: PlantConfig,
                       outer: ca.Function | None = None) -> ca.Function:
    """``loop_step(X, u, pp) -> (X_next, y)``: one period of plant + controller (``outer``: an
    outer law instead of the SQTOC, see :func:`~tscontrol.control.controller.controller_step_function`)."""
    plant = DrivePlant(pars, plant_config)
    ctrl = controller_step_function(pars, ctrl_config, outer)
    X = ca.SX.sym("X", N_X)
    u = ca.SX.sym("u", len(U_LABELS))
    pp = ca.SX.sym("pp", len(plant.pp))
    L, UL = LOOP_LAYOUT, U_LAYOUT
    x, duty_loaded, mem = L.get(X, "x_plant"), L.get(X, "duty_loaded"), L.get(X, "mem")
    T_l, v_dc, noise, ref, mode = (UL.get(u, n) for n in ("T_l", "v_dc", "noise", "ref", "mode"))
    tick, seq, theta_err, v_dc_err = (UL.get(u, n) for n in ("tick", "sample_seq", "theta_error", "v_dc_error"))
    skip = UL.get(u, "skip") > 0.5
    i_abc, theta_enc = plant.measure(x, noise, pp)
    theta_enc = theta_enc + theta_err
    duty, mem_next, diag = ctrl(i_abc, theta_enc, v_dc + v_dc_err, ref, mode, mem, tick, seq)
    x_next, i_mean, peak = plant.step(x, duty_loaded, v_dc, T_l, pp)
    # an overrun: the controller's results never arrive; the PWM repeats the loaded duty cycles
    X_next = L.pack(x_plant=x_next, duty_loaded=ca.if_else(skip, duty_loaded, duty),
                    mem=ca.if_else(skip, mem, mem_next))
    y = Y_LAYOUT.pack(x_plant=x, duty=duty_loaded, i_abc_meas=i_abc, theta_enc=theta_enc, i_s_peak=peak,
                      i_mean=i_mean, diag=diag)
    return ca.Function("loop_step", [X, u, pp], [X_next, y], ["X", "u", "pp"], ["X_next", "y"])


def initial_loop_state(pars: DrivePars, controller_config: ControllerConfig | None, x_plant, x_hat=None,
                       duty=None) -> np.ndarray:
    """The loop state at ``t_0`` (:data:`LOOP_LAYOUT`) from a plant state.

    Parameters
    ----------
    pars : DrivePars
        The controller's parameters.
    controller_config : ControllerConfig or None
    x_plant : (6,)
        Plant state ``i_d, i_q, omega_m, theta_m, T_s, omega_l`` (:data:`X_LABELS`).
    x_hat : (5,) or None
        The filter's start (``omega_m, theta_m, T_s, omega_l, T_l``); default: the true
        mechanics and no load.  The current observer starts at the plant's ``i_dq``.
    duty : (3,) or None
        The duty cycles loaded for the first period (default ``0.5``: the zero vector),
        in the loop state and in the controller's memory.
    """
    x_plant = np.asarray(x_plant, float).ravel()
    if x_hat is None:
        x_hat = np.append(x_plant[X_LABELS.index("omega_m"):], 0.0)
    mem = initial_memory(pars, controller_config, x_hat=x_hat, i_dq=x_plant[:2])
    duty = 0.5 * np.ones(3) if duty is None else np.asarray(duty, float).ravel()
    MEM_LAYOUT.set(mem, "duty_loaded", duty)
    return LOOP_LAYOUT.pack(x_plant=x_plant, duty_loaded=duty, mem=mem)


class DriveLoop:
    """A compiled closed loop of one controller (parameters ``pars``) on one plant model.

    Parameters
    ----------
    pars : DrivePars
        The controller's parameters (the plant's are given per run).
    plant : {"drive-avg", "drive-pwm"}
    controller_config, plant_config : configs
    chunk : int
        Periods per compiled call.
    jit : bool
        Compile the chunk function with gcc (about 1.5 s once per controller, then cached on
        disk); ``False`` runs it in CasADi's virtual machine (about 7x slower per simulated
        second, no compile), the cheaper choice for a controller that runs once, e.g. one
        built on freshly identified parameters.
    outer : casadi.Function or None
        An outer law instead of the SQTOC (tests, experiments).
    """

    def __init__(self, pars: DrivePars, plant: str = "drive-avg", controller_config=None, plant_config=None,
                 chunk: int = 2048, jit: bool = True, outer: ca.Function | None = None):
        inverter = {"drive-avg": "avg", "drive-pwm": "pwm"}.get(plant)
        if inverter is None:
            from tscontrol.errors import InputError

            raise InputError(f"plant must be 'drive-avg' or 'drive-pwm', got {plant!r}")
        self.pars = pars
        self.plant = plant
        self.controller_config = controller_config or ControllerConfig()
        pc = plant_config or PlantConfig()
        if pc.inverter != inverter:
            pc = dataclasses.replace(pc, inverter=inverter)
        self.plant_config = pc
        self.chunk = int(chunk)
        self.step_function = loop_step_function(pars, self.controller_config, pc, outer)
        chunk_fn = self.step_function.mapaccum("drive_loop_chunk", self.chunk)
        self._chunk_fn = compile_function(chunk_fn) if jit else chunk_fn

    def initial_state(self, x_plant, x_hat=None, plant_pars: DrivePars | None = None, duty=None) -> np.ndarray:
        """Loop state from a plant state (6,), see :func:`initial_loop_state`."""
        return initial_loop_state(self.pars, self.controller_config, x_plant, x_hat=x_hat, duty=duty)

    def run(self, X0, U, plant_pars: DrivePars | None = None):
        """Run ``U.shape[0]`` periods from ``X0``; returns ``(X_final, Y)`` with ``Y`` (N, ny).

        ``U`` is (N, 12) in the order of :data:`U_LABELS`, or (N, 7) with the first seven
        (then ``tick = sample_seq = k mod 2^16`` and no injected faults); ``Y`` columns follow
        :data:`Y_LABELS` (plant state, duty applied, measurements at ``t_k``, controller
        diagnostics).
        """
        U = complete_inputs(U)
        N = U.shape[0]
        pp = plant_parameter_vector(plant_pars or self.pars)
        n_c = self.chunk
        # numpy buffers shared with the compiled function (column-major n x m == C-order m x n)
        Xin = np.array(X0, dtype=float, order="C")  # a copy: the loop overwrites it in place
        Uc = np.zeros((n_c, len(U_LABELS)))
        Pc = np.ascontiguousarray(np.tile(pp, (n_c, 1)))
        Xs = np.zeros((n_c, N_X))
        Yc = np.zeros((n_c, len(Y_LABELS)))
        buf, trigger = self._chunk_fn.buffer()
        for i, a in enumerate((Xin, Uc, Pc)):
            buf.set_arg(i, memoryview(a))
        buf.set_res(0, memoryview(Xs))
        buf.set_res(1, memoryview(Yc))
        Y = np.zeros((N, len(Y_LABELS)))
        k = 0
        while k < N:
            n = min(n_c, N - k)
            Uc[:n] = U[k:k + n]
            Uc[n:] = U[k + n - 1]  # padding of the last chunk; its results are dropped
            trigger()
            Y[k:k + n] = Yc[:n]
            Xin[:] = Xs[n - 1]
            k += n
        return Xin.copy(), Y


def replay(pars: DrivePars, controller_step, X0, U, plant_config=None, plant_pars=None) -> dict:
    """Run the drive loop of :class:`DriveLoop` period by period in Python, with
    ``controller_step`` in place of the controller.

    ``controller_step(i_abc, theta_enc, v_dc, ref, mode, mem, tick, sample_seq) -> (duty,
    mem_next, diag)``
    may be the CasADi ``controller_step`` Function, ``casadi.external`` of the compiled
    library, or a :class:`tscontrol.codegen.CFunction` (float).  ``X0`` and ``U`` are
    exactly what :meth:`DriveLoop.run` takes (loop state ``[x_plant (6), duty_loaded (3),
    mem]`` and rows of :data:`U_LABELS`, faults included, or their first seven columns),
    so the trajectory can be compared with ``DriveLoop.run`` (e.g. the generated C against
    the CasADi Function, period by period).

    Returns a dict of arrays: ``x`` (N+1, 6) plant states, ``duty`` (N, 3) duty cycles
    computed, ``mem`` (N+1, n_mem), ``diag`` (N, n_diag), and the controller's inputs
    ``inputs`` (list of N tuples) for replaying them (e.g. in a C benchmark).
    """
    plant = DrivePlant(pars, plant_config)
    pp = plant_parameter_vector(plant_pars or pars)
    X0 = np.asarray(X0, float).ravel()
    U = complete_inputs(U)
    X0 = np.asarray(X0, float)
    x, duty_loaded, mem = (LOOP_LAYOUT.get(X0, k).copy() for k in ("x_plant", "duty_loaded", "mem"))
    xs, duties, mems, diags, inputs = [x.copy()], [], [mem.copy()], [], []
    for k in range(U.shape[0]):
        T_l, v_dc, noise, ref, mode = U[k, 0], U[k, 1], U[k, 2:5], U[k, 5], U[k, 6]
        tick, seq, theta_err, v_dc_err, skip = U[k, 7], U[k, 8], U[k, 9], U[k, 10], U[k, 11] > 0.5
        i_abc, theta = plant.measure(x, noise, pp)
        i_abc = np.asarray(i_abc, float).ravel()
        theta = float(theta) + float(theta_err)
        v_meas = float(v_dc) + float(v_dc_err)
        inputs.append((i_abc, theta, v_meas, float(ref), float(mode), mem.copy(), float(tick), float(seq)))
        duty, mem_next, diag = controller_step(i_abc, theta, v_meas, float(ref), float(mode), mem, float(tick),
                                               float(seq))
        x_next, _, _ = plant.step(x, duty_loaded, float(v_dc), float(T_l), pp)
        x = np.asarray(x_next, float).ravel()
        if not skip:  # an overrun: the results never arrive (as in loop_step_function)
            duty_loaded = np.asarray(duty, float).ravel()
            mem = np.asarray(mem_next, float).ravel()
        xs.append(x.copy())
        duties.append(duty_loaded.copy())
        mems.append(mem.copy())
        diags.append(np.asarray(diag, float).ravel())
    return {
        "x": np.array(xs),
        "duty": np.array(duties),
        "mem": np.array(mems),
        "diag": np.array(diags),
        "inputs": inputs,
    }
