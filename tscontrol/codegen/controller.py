"""The controller's C artefacts: ``tscontrol codegen``.

:func:`generate_controller` writes (a) the SQTOC + LQR decision (:func:`sqtoc_decision_function`)
and (b) the whole controller step of one period, with the ``tsc_controller`` API
(``templates/controller_api.h/.c``) and the PWM-interrupt example
(``templates/controller_main.c``) on top of the typed wrapper.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Mapping

import casadi as ca
import numpy as np

from tscontrol.codegen._templates import render
from tscontrol.codegen.generate import WRAPPER_NAME, FunctionInfo, GeneratedCode, Port, _info, c_real_literal, generate
from tscontrol.control import controller as ctl
from tscontrol.control import safety
from tscontrol.control import sqtoc as sq
from tscontrol.errors import TscontrolError
from tscontrol.params import DrivePars


def generate_controller(
    pars: DrivePars,
    out_dir,
    float_type: bool = False,
    *,
    sqtoc_config=None,
    controller_config=None,
    sqtoc_all_outputs: bool = False,
) -> GeneratedCode:
    """``tscontrol codegen``: C for (a) the SQTOC + LQR decision and (b) the whole controller step.

    (a) is :func:`sqtoc_decision_function` (the lazy decision
    :func:`tscontrol.control.sqtoc.sqtoc_lazy_function`; with ``sqtoc_all_outputs`` the whole
    :func:`tscontrol.control.sqtoc.sqtoc_function`), (b)
    :func:`tscontrol.control.controller.controller_step_function`, both built for
    ``pars`` (the SQTOC inside (b) with ``controller_config.sqtoc``).  The wrapper header
    gets, besides the per-function structs ``tsc_sqtoc_in/out`` and
    ``tsc_controller_step_in/out``:

    * ``TSC_SQTOC_MODE_<NAME>``: the mode codes of ``tscontrol.control.sqtoc.MODES``;
    * ``TSC_MEM_<LABEL>``, ``TSC_DIAG_<LABEL>``: indices into the memory and diagnostics
      vectors, ``TSC_N_MEM``, ``TSC_N_DIAG``, ``TSC_CONTROL_TORQUE/SPEED``;
    * ``TSC_FAULT_<NAME>``, ``TSC_FAULT_LATCHED``: the fault bits of ``tscontrol.control.safety``;
    * ``tsc_controller``: one controller instance (its memory), with
      ``tsc_controller_init()`` (the Python ``Controller``'s initial memory, baked in) and
      ``tsc_controller_isr()``: measurements in, duty cycles out, memory kept.
    """
    fa = sqtoc_decision_function(pars, sqtoc_config, all_outputs=sqtoc_all_outputs)
    cfg = controller_config or ctl.ControllerConfig()
    fb = ctl.controller_step_function(pars, cfg)
    functions = [fa, fb]
    mem0 = np.asarray(ctl.initial_memory(pars, cfg), float).ravel()
    defines = {f"TSC_SQTOC_MODE_{_upper_ident(k)}": int(v) for k, v in sq.MODES.items()}
    defines.update(
        {
            "TSC_CONTROL_TORQUE": int(ctl.MODE_TORQUE),
            "TSC_CONTROL_SPEED": int(ctl.MODE_SPEED),
            "TSC_N_MEM": int(ctl.N_MEM),
            "TSC_N_DIAG": len(ctl.DIAG_LABELS),
        }
    )
    defines.update({f"TSC_MEM_{_upper_ident(k)}": i for i, k in enumerate(ctl.MEM_LABELS)})
    defines.update({f"TSC_DIAG_{_upper_ident(k)}": i for i, k in enumerate(ctl.DIAG_LABELS)})
    defines.update({f"TSC_FAULT_{_upper_ident(k)}": int(v) for k, v in safety.FAULT_BITS.items()})
    defines["TSC_FAULT_LATCHED"] = int(safety.LATCHED_BITS)
    # the hash covers the tuning actually used (defaults resolved), not just "default"
    config = {
        "sqtoc": _config_dict(sqtoc_config if sqtoc_config is not None else sq.SQTOCConfig()),
        "controller": _config_dict(cfg),
        "sqtoc_all_outputs": bool(sqtoc_all_outputs),
    }
    return generate(
        functions,
        out_dir,
        pars,
        float_type,
        config=config,
        defines=defines,
        main_c=_controller_main(float_type, pars, example_reference(pars, cfg)),
        wrapper_extra=_controller_api(_info(fb), mem0, float_type),
        description="(a) SQTOC + LQR decision; (b) the whole controller step of one period",
    )


def sqtoc_decision_function(pars: DrivePars, config=None, all_outputs: bool = False) -> ca.Function:
    """(a) as generated: ``sqtoc(x, d, x3_ref, lqr_prev, omega_m, capture_prev) -> (T_e_ref, mode, lqr_active)``.

    The lazy SQTOC decision (:func:`tscontrol.control.sqtoc.sqtoc_lazy_function`): the
    outputs of ``sqtoc_function``'s first three, each stage evaluated only where the
    earlier ones have not decided (C branches).  ``all_outputs=True``: the whole SX
    Function ``sqtoc_function`` (every stage every period, with the predictions and
    diagnostics).
    """
    if all_outputs:
        return sq.sqtoc_function(pars, config)
    f = sq.sqtoc_lazy_function(pars, config)
    if f.name_out() != ["T_e_ref", "mode", "lqr_active"]:
        raise TscontrolError(f"codegen: unexpected SQTOC outputs {f.name_out()}")
    return f


def _upper_ident(name) -> str:
    return re.sub(r"\W", "_", str(name)).upper()


def _config_dict(cfg):
    if cfg is None:
        return None
    if dataclasses.is_dataclass(cfg):
        out = {}
        for f in dataclasses.fields(cfg):
            v = getattr(cfg, f.name)
            if isinstance(v, ca.Function):
                v = f"casadi.Function {v.name()}: {v.n_instructions()} instructions"
            elif dataclasses.is_dataclass(v):
                v = _config_dict(v)
            out[f.name] = v
        return out
    if isinstance(cfg, Mapping):
        return dict(cfg)
    return repr(cfg)


def _port(info: FunctionInfo, name: str, outputs=False) -> Port:
    for p in info.outputs if outputs else info.inputs:
        if p.name == name:
            return p
    raise TscontrolError(f"codegen: {info.name} has no {'output' if outputs else 'input'} {name!r}")


def _controller_api(info: FunctionInfo, mem0: np.ndarray, float_type: bool) -> tuple[str, str]:
    """The ``tsc_controller`` layer on top of ``tsc_controller_step`` (header, source)."""
    mem = _port(info, "mem")
    duty = _port(info, "duty", outputs=True)
    mem_next = _port(info, "mem_next", outputs=True)
    diag = _port(info, "diag", outputs=True)
    i_abc = _port(info, "i_abc")
    tick = _port(info, "tick")
    seq = _port(info, "sample_seq")
    for n in ("theta_enc", "v_dc", "ref", "mode", "tick", "sample_seq"):
        if _port(info, n).nnz != 1:
            raise TscontrolError(f"codegen: controller_step input {n!r} is not a scalar")
    if mem0.size != mem.nnz or mem_next.nnz != mem.nnz or duty.nnz != 3 or i_abc.nnz != 3:
        raise TscontrolError("codegen: controller_step ports do not have the expected sizes")
    lits = [c_real_literal(v, float_type) for v in mem0]
    rows = ",\n".join("  " + ", ".join(lits[k : k + 4]) for k in range(0, len(lits), 4)) + "\n"
    h = render("controller_api.h", N_MEM=mem.nnz, N_DIAG=diag.nnz)
    ins = [p.name for p in info.inputs]
    outs = [p.name for p in info.outputs]
    c = render(
        "controller_api.c", N_MEM=mem.nnz, N_DIAG=diag.nnz, MEM_INIT=rows, HALF=c_real_literal(0.5, float_type),
        A_I_ABC=ins.index("i_abc"), A_THETA=ins.index("theta_enc"), A_V_DC=ins.index("v_dc"),
        A_REF=ins.index("ref"), A_MODE=ins.index("mode"), A_MEM=ins.index("mem"), A_TICK=ins.index("tick"),
        A_SEQ=ins.index("sample_seq"), R_DUTY=outs.index("duty"), R_MEM_NEXT=outs.index("mem_next"),
        R_DIAG=outs.index("diag"),
    )
    return h, c


def example_reference(pars: DrivePars, cfg=None) -> float:
    """The T_s reference [Nm] of the example ``main.c``: Fig. 4's -7.3 Nm when the deployed
    cascade reaches and holds it (torque-mode references are clipped to ``ref_margin`` of the
    range of the planning torque limit, eq. (14)), else minus half that limit."""
    cfg = cfg or ctl.ControllerConfig()
    a = ctl.planning_pars(pars, cfg).abstract
    limit = cfg.ref_margin * a.x0_hat / a.sigma
    return -7.3 if 7.3 <= limit else -float(f"{0.5 * limit:.4g}")


def _controller_main(float_type: bool, pars: DrivePars, ref: float) -> str:
    lit = lambda v: c_real_literal(v, float_type)  # noqa: E731
    return render(
        "controller_main.c", WRAPPER_NAME=WRAPPER_NAME, V_DC=lit(pars.v_dc), REF=lit(ref), H=f"{pars.h:g}",
        HALF=lit(0.5),
    )
