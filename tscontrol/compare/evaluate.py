"""What a worker does for one case: STPM optimum, sampled-time limit, closed-loop SQTOC.

Everything crossing the process boundary is plain data (dicts of numbers and strings),
so the same function runs in a local process pool and on a Dask cluster.  CasADi
objects (NLP solvers, compiled closed loops) are built once per worker process and
parameter set (``functools.lru_cache`` on the frozen :class:`~tscontrol.params.DrivePars`),
never once per case.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
import traceback
from functools import lru_cache

from tscontrol.cases import Case
from tscontrol.control.sqtoc import sqtoc_preset
from tscontrol.params import DrivePars

#: Columns of ``cases.csv``, in order.
COLUMNS = [
    "seed", "index", "plant", "status", "error",
    "x3_from", "x3_ref", "step", "d", "omega_l0", "oscillating", "plant_factors",
    "T_opt", "opt_source", "T_stpm_settle", "stpm_settle_status", "stpm_settle_time_s",
    "T_stpm", "stpm_status", "stpm_structure", "stpm_time_s", "T_stpm_point",
    "T_stpm_drive_settle", "stpm_drive_settle_status", "T_stpm_drive", "stpm_drive_status", "stpm_drive_time_s",
    "N_star", "T_sampled", "sampled_status", "sampled_time_s",
    "time_to_band", "gap", "gap_band", "gap_sampled", "gap_point", "overshoot", "max_x0_ratio", "max_i_s_ratio",
    "hexagon_violation", "sim_time_s", "wall_time_s", "ident_error_max", "commission_time_s",
]
#: Columns read back as text and as integers (the rest are floats, or empty when not computed).
TEXT_COLUMNS = {"plant", "status", "error", "stpm_status", "stpm_structure", "opt_source", "stpm_settle_status",
                "stpm_drive_status", "stpm_drive_settle_status", "sampled_status", "plant_factors"}
INT_COLUMNS = {"seed", "index", "oscillating", "N_star"}
#: Columns that depend on the machine (excluded when comparing runs for identity).
TIMING_COLUMNS = {"stpm_time_s", "stpm_settle_time_s", "stpm_drive_time_s", "sampled_time_s", "sim_time_s",
                  "wall_time_s", "commission_time_s"}

#: What each reference of ``cases.csv`` means (one line each in ``report.md``).
REFERENCES = {
    "gap": "headline: the SQTOC's time to band (enters the 1 % band and stays) against the least time at which "
           "any admissible input enters the band *and stays for good* (STPM target 'settle'; on drive plants the "
           "full-drive STPM's when it verifies)",
    "gap_band": "against the least time to *reach* the band (STPM target 'band'; the optimum may fly through it)",
    "gap_sampled": "against the sampled-time limit N* h to reach the band (HiGHS, exact ZOH)",
    "gap_point": "against the least time to reach x_ss itself (STPM target 'point')",
}

PLANTS = ("abstract", "drive-avg", "drive-pwm")


class InjectedFault(RuntimeError):
    """Raised by the fault-injection hook (tests of the harness's failure handling)."""


@lru_cache(maxsize=8)
def _abstract_stpm(pars: DrivePars, min_starts: int = 2):
    from tscontrol.optimal import AbstractSTPM

    return AbstractSTPM(pars, min_starts=min_starts)


def _inject(index: int, faults: dict) -> None:
    """Testing hook: make a case raise, hang or kill its worker on purpose."""
    if not faults:
        return
    if index in faults.get("raise", ()):
        raise InjectedFault(f"fault injected into case {index}")
    if index in faults.get("sleep", ()):
        time.sleep(float(faults.get("sleep_seconds", 3600.0)))
    if index in faults.get("kill", ()):
        os._exit(3)


def evaluate_case(case_data: dict, pars_data: dict, options: dict) -> dict:
    """Evaluate one case; never raises (a failure is a row with ``status='failed'``).

    Parameters
    ----------
    case_data : dict
        :meth:`tscontrol.cases.Case.to_dict`.
    pars_data : dict
        :meth:`tscontrol.params.DrivePars.to_dict` of the *controller's* parameters.
    options : dict
        ``plant`` (abstract | drive-avg | drive-pwm), ``duration`` [s], ``sampled`` (bool),
        ``settle`` (bool, default True: the headline gap is against the settle optimum),
        ``drive_optimum`` (bool), ``stpm_starts`` (starts the STPM solves at least, default 2),
        ``commission`` (bool: identify the case's plant first and run the default controller on
        the identified parameters), ``faults`` (testing hook, see :func:`_inject`).
    """
    t_start = time.perf_counter()
    case = Case.from_dict(case_data)
    plant = options.get("plant", "abstract")
    row = {k: "" for k in COLUMNS}
    row.update(
        seed=case.seed, index=case.index, plant=plant, x3_from=case.x_init[3], x3_ref=case.x3_ref,
        step=case.step, d=case.d, omega_l0=case.omega_l0, oscillating=int(case.oscillating),
        plant_factors=json.dumps(case.plant_factors, sort_keys=True),
    )
    try:
        _inject(case.index, options.get("faults") or {})
        pars = DrivePars.from_dict(pars_data)
        if plant == "abstract":
            _evaluate_abstract(case, pars, options, row)
        elif plant in ("drive-avg", "drive-pwm"):
            _evaluate_drive(case, pars, options, row)
        else:
            raise ValueError(f"unknown plant {plant!r}")
        row["status"] = "ok"
    except Exception as exc:  # recorded, the batch goes on
        row["status"] = "failed"
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {os.path.basename(tb[-1].filename)}:{tb[-1].lineno}" if tb else ""
        row["error"] = f"{type(exc).__name__}: {exc}{where}".replace("\n", " ")[:500]
    row["wall_time_s"] = time.perf_counter() - t_start
    return row


def _optimum(case: Case, pars: DrivePars, options: dict, row: dict, plant_pars: DrivePars | None = None) -> None:
    """STPM optimum to the band (eq. (22) box) and the sampled-time limit N* h, of the plant
    (``plant_pars``, default ``pars``: with a mismatch, the optimum of the drive that is
    actually controlled, from the case's state in that drive's coordinates)."""
    from tscontrol.errors import SolverError

    x_init = case.x_init_for(pars, plant_pars) if plant_pars is not None else case.x_init
    pars = plant_pars or pars

    if options.get("settle", True):
        t0 = time.perf_counter()
        try:
            res = _abstract_stpm(pars, options.get("stpm_starts", 2)).solve(x_init, case.x3_ref, case.d, target="settle")
            row.update(T_stpm_settle=res.T, stpm_settle_status=res.status)
        except SolverError as exc:
            row.update(T_stpm_settle=math.nan, stpm_settle_status=f"failed: {exc.status}")
        row["stpm_settle_time_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    try:
        res = _abstract_stpm(pars, options.get("stpm_starts", 2)).solve(x_init, case.x3_ref, case.d, target="band")
        row.update(T_stpm=res.T, stpm_status=res.status, stpm_structure=res.structure)
    except SolverError as exc:
        row.update(T_stpm=math.nan, stpm_status=f"failed: {exc.status}")
    row["stpm_time_s"] = time.perf_counter() - t0
    # The optimum to reach x_ss itself: a closed loop must not only reach the band but stay
    # in it, and the band optimum may cross a corner of the box that no control can stay in.
    try:
        row["T_stpm_point"] = _abstract_stpm(pars, options.get("stpm_starts", 2)).solve(
            x_init, case.x3_ref, case.d, target="point").T
    except SolverError:
        row["T_stpm_point"] = math.nan
    if options.get("sampled", True):
        from tscontrol.optimal import sampled_limit

        t0 = time.perf_counter()
        try:
            # no sampled control beats the continuous optimum: N* >= T_stpm / h
            hint = math.ceil(row["T_stpm"] / pars.h) if _finite(row["T_stpm"]) else None
            s = sampled_limit(pars, x_init, case.x3_ref, case.d, target="band", N_hint=hint)
            row.update(N_star=s.N, T_sampled=s.T, sampled_status=s.status)
        except SolverError as exc:
            row.update(N_star="", T_sampled=math.nan, sampled_status=f"failed: {exc.status}")
        row["sampled_time_s"] = time.perf_counter() - t0


def _gaps(row: dict, T_band: float) -> None:
    """Gaps of the time to band against each reference (:data:`REFERENCES`).

    A reference of 0 (the state starts in the band and can stay) gives a gap of 0 when the loop
    is in the band at once and ``inf`` otherwise."""
    ttb = row["time_to_band"]

    def gap(T):
        if not _finite(T):
            return math.nan
        if T > 0:
            return ttb / T - 1.0
        return 0.0 if ttb == 0 else math.inf

    row["gap"] = gap(row["T_opt"])
    row["gap_band"] = gap(T_band)
    T_s = row.get("T_sampled")
    row["gap_sampled"] = ttb / T_s - 1.0 if _finite(T_s) and T_s > 0 else math.nan
    T_p = row.get("T_stpm_point")
    row["gap_point"] = ttb / T_p - 1.0 if _finite(T_p) and T_p > 0 else math.nan


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _evaluate_abstract(case: Case, pars: DrivePars, options: dict, row: dict) -> None:
    from tscontrol.sim.abstract_loop import simulate_abstract

    plant_pars = case.plant_pars(pars)
    _optimum(case, pars, options, row, plant_pars)
    t0 = time.perf_counter()
    # without a mismatch every case of the batch runs the same loop: compiled once per worker (and
    # cached on disk), the same states bit for bit as the virtual machine, 2-3x faster; with one, each
    # case has its own plant and a compilation would cost more than it saves
    run = simulate_abstract(
        pars, case, duration=options.get("duration", 0.08), plant_pars=plant_pars, jit=plant_pars == pars or None,
        config=sqtoc_preset(options.get("sqtoc", "settle")),
    )
    row["sim_time_s"] = time.perf_counter() - t0
    row.update(
        time_to_band=run.time_to_band(),
        overshoot=run.overshoot(),
        max_x0_ratio=run.max_abs_x0() / plant_pars.abstract.x0_hat,
    )
    if options.get("settle", True):
        row.update(T_opt=row["T_stpm_settle"], opt_source="abstract STPM settle")
    else:
        row.update(T_opt=row["T_stpm"], opt_source="abstract STPM band")
    _gaps(row, row["T_stpm"])


@lru_cache(maxsize=4)
def _drive_stpm(pars: DrivePars):
    from tscontrol.optimal.drive import DriveSTPM

    return DriveSTPM(pars)


def drive_optimum(case: Case, pars: DrivePars, target: str = "settle") -> tuple[float, str]:
    """The full drive's STPM optimum of ``case`` on its plant (``case.plant_pars(pars)``), as the
    drive plants' rows take it: ``(T, status)``, or ``(nan, "failed: <status>")`` where the solver
    finds no verified optimum (reported, never hidden).  ``target``: ``"band"`` or ``"settle"``."""
    from tscontrol.errors import SolverError

    plant_pars = case.plant_pars(pars)
    try:
        res = _drive_stpm(plant_pars).solve_abstract_state(case.x_init_for(pars, plant_pars), case.x3_ref, case.d,
                                                           omega_l0=case.omega_l0, target=target)
    except SolverError as exc:
        return math.nan, f"failed: {exc.status}"
    return float(res.T), res.status


def preset_controller_config(pars: DrivePars, preset: str, controller_config=None):
    """The controller a drive row runs with the SQTOC preset ``preset``: the drive's tuning
    (``controller_config``, e.g. the commissioned one, else
    :func:`tscontrol.control.tuning.default_controller_config`) with that preset's SQTOC, which
    keeps the tuning's LQR (its hand-back level is derived from the drive's estimation noise).
    The estimate's margin is the controller's own (:func:`~tscontrol.control.controller.deployed_sqtoc_config`)."""
    from tscontrol.control.tuning import default_controller_config

    cc = controller_config or default_controller_config(pars)
    return dataclasses.replace(cc, sqtoc=dataclasses.replace(sqtoc_preset(preset), lqr=cc.sqtoc.lqr))


def _evaluate_drive(case: Case, pars: DrivePars, options: dict, row: dict) -> None:
    """The SQTOC as deployed (Kalman filter, PTC, inverter model) on the full drive.

    The gap is measured against the full-drive STPM optimum (resistance, back-EMF,
    saliency, voltage disc, current limit) when it verifies, else against the abstract one.
    Current noise is seeded by the case index, so a case re-runs identically anywhere.
    """
    from tscontrol.sim.scenarios import run_drive_step

    plant_pars = case.plant_pars(pars)
    _optimum(case, pars, options, row, plant_pars)
    if options.get("drive_optimum", True):
        t0 = time.perf_counter()
        T, status = drive_optimum(case, pars, "band")
        row.update(T_stpm_drive=T, stpm_drive_status=status)
        if options.get("settle", True):
            T, status = drive_optimum(case, pars, "settle")
            row.update(T_stpm_drive_settle=T, stpm_drive_settle_status=status)
        row["stpm_drive_time_s"] = time.perf_counter() - t0
    ctrl_pars, cc = pars, None
    if options.get("commission"):
        from tscontrol.sim.commissioning import CommissioningConfig, commission

        t0 = time.perf_counter()
        res = commission(pars, plant_pars, CommissioningConfig(plant=options["plant"]), seed=case.index)
        ctrl_pars, cc = res.pars, res.controller_config
        row["ident_error_max"] = max(abs(v) for v in res.errors(plant_pars).values())
        row["commission_time_s"] = time.perf_counter() - t0
    preset = options.get("sqtoc", "settle")
    if preset != "settle":
        cc = preset_controller_config(ctrl_pars, preset, cc)
    t0 = time.perf_counter()
    run = run_drive_step(
        ctrl_pars, case.x3_ref, d=case.d, omega_l0=case.omega_l0, plant=options["plant"],
        duration=options.get("duration", 0.08), plant_pars=plant_pars, x_init=case.x_init,
        seed=case.index, controller_config=cc, jit=not options.get("commission"),  # identified: one controller per case
    )
    row["sim_time_s"] = time.perf_counter() - t0
    m = run.metrics()
    row.update(
        time_to_band=m["time_to_band"],
        overshoot=m["overshoot"],
        max_x0_ratio=m["max_abs_T_e"] / plant_pars.abstract.x0_hat,  # the plant's own torque limit
        max_i_s_ratio=m["max_i_s_ratio"],
        hexagon_violation=m["hexagon_violation"],
    )
    # headline: the drive's settle optimum when it verifies, else the abstract one; the band
    # gap likewise against the drive's band optimum when it verifies
    kind = "settle" if options.get("settle", True) else "band"
    key_drive, key_abs = ("T_stpm_drive_settle", "T_stpm_settle") if kind == "settle" else ("T_stpm_drive", "T_stpm")
    use_drive = _finite(row.get(key_drive))
    row.update(T_opt=row[key_drive] if use_drive else row[key_abs],
               opt_source=f"{'drive' if use_drive else 'abstract'} STPM {kind}")
    _gaps(row, row["T_stpm_drive"] if _finite(row.get("T_stpm_drive")) else row["T_stpm"])
