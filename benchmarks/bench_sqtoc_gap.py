"""Quasi-optimality of the SQTOC (+ LQR) closed loop on the sampled abstract model.

For seeded cases of ``tscontrol.cases.generate_cases`` and a seeded set of small steps
(0.2-2 Nm, loads within +-3 Nm), compares the closed loop's time to band (the time after which
the state stays in the 1 % band of :mod:`tscontrol.targets`) with

* the **admissible sampled settle optimum** (the headline): the fewest ZOH samples after which
  an admissible input stays in the band ``M`` samples (``--M``, default 120; 240 closes the
  bracket on the benchmark cases, so it is then the exact sampled settle optimum) and ends on ``x_ss``
  (:meth:`tscontrol.optimal.SampledLimit.settle_bracket`, upper LP), and the lower bound of
  the same bracket (stay ``M`` samples, no end condition: no sampled loop that settles can
  be sooner);
* the continuous **STPM settle optimum** (``AbstractSTPM.solve(target="settle")``);
* the STPM optima to *reach* the band and to reach ``x_ss`` (``target="band"``, ``"point"``).

Every SQTOC preset named with ``--preset`` (``settle``, the default; ``equilibrium``, the previous
default; ``paper``: :func:`tscontrol.control.sqtoc.sqtoc_preset`) runs on the same cases; the table
gives each one's gap, and the last lines compare each preset's time to band with the
``equilibrium`` preset's (the SQTOC before the settle capture) case by case.  Usage::

    python benchmarks/bench_sqtoc_gap.py [--n 200] [--small 50] [--seed 0] [--preset settle equilibrium] [--json FILE]
                                          [--refs FILE ...] [--set FIELD=VALUE ...] [--drive N] [--fig4]
                                          [--current-margin M|derived]

``--refs`` reuses the optima of the cases an earlier ``--json`` already solved (the slow part);
``--set FIELD=VALUE ...`` changes fields of the settle preset (design studies, e.g. ``margin_sigmas=2.5``);
``--drive N`` runs the presets as deployed (the controller on ``drive-avg``, as ``tscontrol compare
--plant drive-avg`` runs a case) on the first ``N`` cases of ``generate_cases`` and gives each one's gap
to the full drive's settle optimum (``DriveSTPM``, ``target="settle"``); ``--fig4`` does the same for
the Fig. 4 step on ``drive-pwm``; ``--breakdown I,J,...`` shows where those cases' deployed time to
band goes (the abstract loop, then the deployed loop's delay, margins and noise one at a time);
``--current-margin`` is the deployed runs'
``ControllerConfig.current_margin`` (``derived``: from the current noise); ``--no-stpm`` computes
only the sampled settle bracket for cases not in ``--refs`` (the long runs).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time

import numpy as np

from tscontrol import DrivePars
from tscontrol.cases import generate_cases, small_step_cases
from tscontrol.control.controller import ControllerConfig
from tscontrol.control.sqtoc import SQTOC_PRESETS, SQTOCConfig, sqtoc_preset
from tscontrol.errors import InputError, TscontrolError
from tscontrol.sim.abstract_loop import simulate_abstract

PRESETS = {name: sqtoc_preset(name) for name in SQTOC_PRESETS}
#: The case-by-case baseline: the SQTOC before the settle capture.
BASE = "equilibrium"


def small_steps(pars: DrivePars, n: int, seed: int = 1) -> list:
    """``n`` seeded steps of 0.2-2 Nm from rest, loads within +-3 Nm (:func:`tscontrol.cases.small_step_cases`)."""
    return small_step_cases(pars, n, seed)


#: Row keys of the optima (:func:`references`), reusable across runs with ``--refs``.
REF_KEYS = ("stpm_settle", "stpm_band", "stpm_point", "stpm_settle_error", "stpm_band_error", "stpm_point_error",
            "settle_upper", "settle_lower", "settle_error")


def _key(row) -> tuple:
    """A case's identity in a JSON row: set, index, step and load (exact floats)."""
    return row["set"], int(row["index"]), float(row["step"]), float(row["d"])


def references(pars: DrivePars, stpm, c, M: int) -> dict:
    """The optima of one case: STPM settle / band / point and the sampled settle bracket (NaN and
    the error's text where a solver fails: reported, never hidden).  ``stpm=None`` skips the
    STPM (NaN without an error: not computed)."""
    from tscontrol.optimal import sampled_limit

    row = {}
    for target in ("settle", "band", "point") if stpm is not None else ():
        try:
            row[f"stpm_{target}"] = float(stpm.solve(c.x_init, c.x3_ref, c.d, target=target).T)
        except TscontrolError as exc:
            row[f"stpm_{target}"] = math.nan
            row[f"stpm_{target}_error"] = str(exc)
    try:
        T_stpm = row.get("stpm_settle", math.nan)
        hint = math.ceil(T_stpm / pars.h) if math.isfinite(T_stpm) else None
        b = sampled_limit(pars, c.x_init, c.x3_ref, c.d, target="settle", N_hint=hint, M=M)
        row["settle_upper"], row["settle_lower"] = b.T, b.N_lower * pars.h
    except TscontrolError as exc:
        row["settle_upper"] = row["settle_lower"] = math.nan
        row["settle_error"] = str(exc)
    return row



def sqtoc_changes(items) -> dict:
    """``FIELD=VALUE`` strings as changes of scalar :class:`SQTOCConfig` fields (``true``/``false``
    for the switches, numbers otherwise); ``ValueError`` names a field that is not one."""
    base, changes = SQTOCConfig(), {}
    for item in items:
        name, _, value = item.partition("=")
        if name not in {f.name for f in dataclasses.fields(SQTOCConfig)} or name == "lqr":
            raise ValueError(f"{name!r} is not a scalar field of SQTOCConfig")
        if isinstance(getattr(base, name), bool):
            if value.lower() not in ("true", "false"):
                raise ValueError(f"{name} takes true or false, not {value!r}")
            changes[name] = value.lower() == "true"
        else:
            changes[name] = float(value)
    return changes

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="cases of generate_cases")
    ap.add_argument("--small", type=int, default=50, help="small steps (0.2-2 Nm)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--preset", nargs="+", default=["settle", BASE], choices=SQTOC_PRESETS)
    ap.add_argument("--duration", type=float, default=0.06, help="simulated time per case [s]")
    ap.add_argument("--M", type=int, default=120, help="samples the settle bracket stays in the band (240 closes it)")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--drive", type=int, default=0, metavar="N",
                    help="also run the presets as deployed (drive-avg, as tscontrol compare runs a case) on the first "
                         "N cases of generate_cases, against the drive's settle optimum")
    ap.add_argument("--fig4", action="store_true",
                    help="also run the Fig. 4 step (0 -> -7.3 Nm) on drive-pwm against the drive's settle optimum")
    ap.add_argument("--no-stpm", action="store_true",
                    help="cases not in --refs get only the sampled settle bracket (the headline), no STPM optima")
    ap.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE",
                    help="change SQTOCConfig fields of the settle preset (e.g. capture_slew_periods=8)")
    ap.add_argument("--current-margin", metavar="M",
                    help="ControllerConfig.current_margin of the deployed runs (--drive, --fig4): a fraction of I_max, "
                         "or 'derived' for the margin from the current noise (default: ControllerConfig's)")
    ap.add_argument("--breakdown", metavar="I,J,...",
                    help="where the deployed time to band of these cases of generate_cases goes, stage by stage "
                         "(the abstract loop, the delay, the current margin, the estimate's margins, the drive, the "
                         "noise), in periods against the drive's settle optimum")
    ap.add_argument("--refs", nargs="+", metavar="FILE",
                    help="reuse the optima of matching cases (same set, index, step, load and M) from earlier --json files")
    args = ap.parse_args(argv)

    from tscontrol.optimal import AbstractSTPM

    pars = DrivePars()
    a = pars.abstract
    presets = dict(PRESETS)
    try:
        margin = (DEFAULT_MARGIN if args.current_margin is None
                  else None if args.current_margin == "derived" else float(args.current_margin))
        ControllerConfig(current_margin=margin)
    except (ValueError, InputError) as exc:
        ap.error(f"--current-margin: {exc}")
    if args.set:
        try:
            changes = sqtoc_changes(args.set)
        except ValueError as exc:
            ap.error(f"--set: {exc}")
        presets["settle"] = dataclasses.replace(presets["settle"], **changes)
        print(f"settle preset: {presets['settle']}\n")
    sets = {"generate_cases": generate_cases(pars, args.n, args.seed), "small steps": small_steps(pars, args.small)}
    stpm = None if args.no_stpm else AbstractSTPM(pars)
    rows = []
    t_opt = 0.0
    t_sim = {p: 0.0 for p in args.preset}
    known = {}
    for path in args.refs or ():
        with open(path) as fh:
            for r in json.load(fh)["rows"]:
                if r.get("M", args.M) == args.M:
                    known[_key(r)] = {k: v for k, v in r.items() if k in REF_KEYS}
    reused = 0
    for set_name, cases in sets.items():
        for c in cases:
            row = {"set": set_name, "index": c.index, "step": c.step, "d": c.d, "M": args.M}
            t0 = time.perf_counter()
            if _key(row) in known:
                row.update(known[_key(row)])
                reused += 1
            else:
                row.update(references(pars, stpm, c, args.M))
            t_opt += time.perf_counter() - t0
            for p in args.preset:
                t0 = time.perf_counter()
                run = simulate_abstract(pars, c, duration=args.duration, config=presets[p])
                t_sim[p] += time.perf_counter() - t0
                row[f"T_{p}"] = run.time_to_band()
                row[f"x0_{p}"] = run.max_abs_x0()
                row[f"leaves_{p}"] = bool(run.leaves_band_after_entry(0.05))
            rows.append(row)
            if len(rows) % 20 == 0:
                print(f"  {len(rows)} cases done", file=sys.stderr, flush=True)

    def col(name, sel):
        return np.array([r.get(name, math.nan) for r in sel], float)

    print(f"SQTOC gap benchmark: {args.n} cases of generate_cases(seed={args.seed}) and {args.small} small steps; "
          f"h = {pars.h * 1e6:.3f} us; optima {t_opt:.1f} s ({reused} reused), simulation "
          + ", ".join(f"{p} {t:.1f} s" for p, t in t_sim.items()) + "\n")
    refs = {
        f"sampled settle optimum (admissible, M = {args.M})": "settle_upper",
        "sampled settle lower bound (stay M samples)": "settle_lower",
        "STPM settle optimum": "stpm_settle",
        "STPM optimum to reach the band": "stpm_band",
        "STPM optimum to x_ss": "stpm_point",
    }
    summary = {}
    for set_name in (*sets, "all"):
        sel = [r for r in rows if set_name == "all" or r["set"] == set_name]
        print(f"### {set_name} ({len(sel)} cases)\n")
        print("| preset | time to band vs | median gap | p95 gap | worst gap | cases |")
        print("|---|---|---|---|---|---|")
        for p in args.preset:
            T = col(f"T_{p}", sel)
            for name, key in refs.items():
                ref = col(key, sel)
                ok = np.isfinite(ref) & np.isfinite(T) & (ref > 0)
                if not ok.any():
                    continue
                g = T[ok] / ref[ok] - 1
                summary[f"{set_name}|{p}|{key}"] = {"median": float(np.median(g)), "p95": float(np.percentile(g, 95)),
                                                    "worst": float(np.max(g)), "n": int(ok.sum())}
                print(f"| {p} | {name} | {100 * np.median(g):.2f} % | {100 * np.percentile(g, 95):.2f} % | "
                      f"{100 * np.max(g):.2f} % | {ok.sum()} |")
        print()
    print("| check | " + " | ".join(args.preset) + " |")
    print("|---|" + "---|" * len(args.preset))
    checks = {
        "never settles within the run": lambda p: sum(not math.isfinite(r[f"T_{p}"]) for r in rows),
        "max abs x0 > x0_hat": lambda p: sum(r[f"x0_{p}"] > a.x0_hat * (1 + 1e-9) for r in rows),
        "leaves the band within 50 ms of entering": lambda p: sum(r[f"leaves_{p}"] for r in rows),
        f"more than 1 % slower than {BASE}": lambda p: sum(r[f"T_{p}"] > 1.01 * r[f"T_{BASE}"] for r in rows)
        if BASE in args.preset else "-",
        "settle optimum not found (STPM / LP)": lambda p: sum("stpm_settle_error" in r for r in rows)
        + sum(not math.isfinite(r["settle_upper"]) for r in rows),
        "STPM optima not computed (--no-stpm)": lambda p: sum("stpm_settle" not in r for r in rows),
    }
    for name, fn in checks.items():
        print(f"| {name} | " + " | ".join(str(fn(p)) for p in args.preset) + " |")
    if BASE in args.preset:
        for p in args.preset:
            if p == BASE:
                continue
            r_ = np.array([r[f"T_{p}"] / r[f"T_{BASE}"] - 1 for r in rows
                           if math.isfinite(r[f"T_{p}"]) and math.isfinite(r[f"T_{BASE}"]) and r[f"T_{BASE}"] > 0])
            if not r_.size:
                continue
            print(f"\n{p} against {BASE}, case by case: median {100 * np.median(r_):+.2f} %, "
                  f"p5 {100 * np.percentile(r_, 5):+.2f} %, p95 {100 * np.percentile(r_, 95):+.2f} %, "
                  f"worst {100 * r_.max():+.2f} %")
    drive_rows = (deployed(pars, presets, args.preset, args.drive, args.seed, args.fig4, margin)
                  if args.drive or args.fig4 else [])
    if args.breakdown:
        try:
            picked = [int(v) for v in args.breakdown.split(",")]
        except ValueError:
            ap.error(f"--breakdown: case indices such as 33,24,26, not {args.breakdown!r}")
        if min(picked) < 0:
            ap.error("--breakdown: case indices are >= 0")
        breakdown(pars, picked, args.seed)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"summary": summary, "rows": rows, "drive": drive_rows}, fh, indent=1)


#: ``ControllerConfig``'s own current margin (the deployed runs' default).
DEFAULT_MARGIN = ControllerConfig().current_margin


def deployed_run(pars: DrivePars, case, plant: str, cc: ControllerConfig, noise_std: float = 0.05):
    """``case`` on ``plant`` with the controller ``cc``, as ``tscontrol compare --plant drive-avg``
    runs a case (80 ms, the case's plant and initial state, the noise seeded by its index)."""
    from tscontrol.sim.scenarios import run_drive_step

    return run_drive_step(pars, case.x3_ref, d=case.d, omega_l0=case.omega_l0, plant=plant, duration=0.08,
                          plant_pars=case.plant_pars(pars), x_init=case.x_init, seed=max(case.index, 0),
                          noise_std=noise_std, controller_config=cc, jit=True)


def capture_breaks(modes) -> int:
    """The periods of neither the capture nor the LQR between the first capture and the LQR's
    takeover after it (0 where no capture ran): how often a capture was broken off."""
    from tscontrol.control.sqtoc import MODES

    mo = np.rint(np.asarray(modes)).astype(int)
    cap = np.flatnonzero(mo == MODES["capture"])
    if not cap.size:
        return 0
    lqr = np.flatnonzero((mo == MODES["lqr"]) & (np.arange(len(mo)) > cap[0]))
    seg = mo[cap[0]:lqr[0] if lqr.size else len(mo)]
    return int(np.sum(seg != MODES["capture"]))


def deployed(pars: DrivePars, presets: dict, names, n: int, seed: int, fig4: bool = False,
             current_margin: float | None = DEFAULT_MARGIN) -> list:
    """Time to band of each preset as deployed (Kalman filter, PTC, one-period delay, current
    noise; the settle preset with the filter's margin, as the controller fills it in) on
    ``drive-avg``, with the arguments ``tscontrol compare --plant drive-avg`` runs a case with
    (``tscontrol.compare.evaluate``), against the full drive's settle optimum (``DriveSTPM``,
    ``target="settle"``, :func:`tscontrol.compare.evaluate.drive_optimum`, as the harness takes it),
    and each preset against ``BASE`` case by case.  ``fig4``: also the Fig. 4
    step (0 -> -7.3 Nm from rest, no load) on ``drive-pwm``, with the noise seed 0 of
    ``examples/fig4_step.py``.  ``current_margin``: the controller's ``ControllerConfig.current_margin``
    (``None``: derived from the current noise)."""
    from tscontrol.cases import step_case
    from tscontrol.compare.evaluate import drive_optimum

    names = list(dict.fromkeys(names))
    out = []
    runs = [("drive-avg", c) for c in generate_cases(pars, n, seed)]
    if fig4:
        runs.append(("drive-pwm", step_case(pars, -7.3, 0.0, 0.0)))
    print(f"\n### as deployed: drive-avg, {n} cases of generate_cases(seed={seed})"
          + (", and Fig. 4 on drive-pwm" if fig4 else "")
          + ("" if current_margin == DEFAULT_MARGIN else f"; current margin {current_margin or 'derived from the noise'}")
          + "\n")
    print("| plant | case | step [Nm] | d [Nm] | omega_l0 [rad/s] | drive settle optimum [ms] | "
          + " | ".join(f"{p} [ms]" for p in names) + " |")
    print("|---|---|---|---|---|---|" + "---|" * len(names))
    for plant, case in runs:
        T_opt, status = drive_optimum(case, pars, "settle")
        row = {"plant": plant, "index": case.index, "step": case.step, "d": case.d, "omega_l0": case.omega_l0,
               "T_drive_settle": T_opt, "drive_settle_status": status}
        for p in names:
            run = deployed_run(pars, case, plant, ControllerConfig(sqtoc=presets[p], current_margin=current_margin))
            m = run.metrics()
            row[f"T_{p}"] = m["time_to_band"]
            row[f"x0_{p}"] = m["max_abs_T_e"] / pars.abstract.x0_hat
            row[f"i_s_{p}"] = m["max_i_s_ratio"]
            row[f"breaks_{p}"] = capture_breaks(run["sqtoc_mode"])
        out.append(row)
        print(f"| {plant} | {case.index} | {case.step:+.3f} | {case.d:+.2f} | {case.omega_l0:+.1f} | "
              f"{1e3 * T_opt:.3f} | " + " | ".join(f"{1e3 * row[f'T_{p}']:.3f}" for p in names) + " |", flush=True)
    avg = [r for r in out if r["plant"] == "drive-avg"]
    ok = [r for r in avg if math.isfinite(r["T_drive_settle"])]
    print(f"\ndrive-avg: the drive's settle optimum verified on {len(ok)} of {len(avg)} cases "
          f"(the gaps below are over those)\n")
    print("| preset | median gap | p95 gap | worst gap | max abs T_e / x0_hat | max abs i_s / I_max |"
          + (" Fig. 4 on drive-pwm / its settle optimum |" if fig4 else ""))
    print("|---|---|---|---|---|---|" + ("---|" if fig4 else ""))
    for p in names:
        g = np.array([r[f"T_{p}"] / r["T_drive_settle"] - 1 for r in ok])
        f4 = [r for r in out if r["plant"] == "drive-pwm"]
        fig = (f" {f4[0][f'T_{p}'] / f4[0]['T_drive_settle']:.4f} |" if f4 else "")
        print(f"| {p} | {100 * np.median(g):.2f} % | {100 * np.percentile(g, 95):.2f} % | {100 * g.max():.2f} % | "
              f"{max(r[f'x0_{p}'] for r in out):.4f} | {max(r[f'i_s_{p}'] for r in out):.4f} |{fig}")
    for p in names:
        n_broken = sum(1 for r in avg if r[f"breaks_{p}"] > 0)
        print(f"\n{p}: a capture broken off (a period of neither the capture nor the LQR between a capture's start "
              f"and the LQR's takeover) in {n_broken} of {len(avg)} drive-avg cases")
    if BASE in names:
        for p in names:
            if p == BASE:
                continue
            r_ = np.array([r[f"T_{p}"] / r[f"T_{BASE}"] - 1 for r in avg])
            print(f"\n{p} against {BASE} as deployed: median {100 * np.median(r_):+.2f} %, "
                  f"{int(np.sum(r_ < -0.01))} cases more than 1 % sooner, {int(np.sum(r_ > 0.01))} more than 1 % later "
                  f"(worst {100 * r_.max():+.2f} %)")
    return out


def breakdown(pars: DrivePars, indices, seed: int) -> None:
    """Where the deployed time to band of the cases ``indices`` of ``generate_cases(seed)`` goes, in
    periods: the drive's settle optimum (``DriveSTPM``), the admissible sampled settle optimum
    (M = 120), then the default SQTOC closed loop on the sampled abstract model with one thing of
    the deployed loop added at a time: the one-period delay (compensated), the planning current
    limit ``current_margin I_max``, the estimate's and the torque's margins of the deployed SQTOC
    (:func:`~tscontrol.control.controller.deployed_sqtoc_config`); then the deployed loop on
    ``drive-avg`` without current noise and, as :func:`deployed` runs it, with it."""
    from tscontrol.compare.evaluate import drive_optimum
    from tscontrol.control.controller import deployed_sqtoc_config, planning_pars
    from tscontrol.control.tuning import default_controller_config
    from tscontrol.optimal import sampled_limit

    h = pars.h
    cc = default_controller_config(pars)
    sq, pp = deployed_sqtoc_config(pars, cc), planning_pars(pars, cc)
    cases = generate_cases(pars, max(indices) + 1, seed)
    print("\n### where the deployed time to band goes, in periods\n")
    print("| case | step [Nm] | drive settle optimum | admissible sampled settle optimum | abstract loop | "
          "+ one-period delay | + the current margin | + the estimate's and torque's margins | deployed, no noise | "
          "deployed, 0.05 A (gap) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for i in indices:
        c = cases[i]
        T_d = drive_optimum(c, pars, "settle")[0] / h
        N_s = sampled_limit(pars, c.x_init, c.x3_ref, c.d, target="settle", M=120).N
        loops = [simulate_abstract(pars, c, duration=0.03), simulate_abstract(pars, c, duration=0.03, delay=True),
                 simulate_abstract(pp, c.x_init, c.x3_ref, c.d, duration=0.03, delay=True, plant_pars=pars),
                 simulate_abstract(pp, c.x_init, c.x3_ref, c.d, duration=0.03, delay=True, plant_pars=pars, config=sq)]
        n = [r.time_to_band() / h for r in loops]
        dep = [deployed_run(pars, c, "drive-avg", cc, noise_std=noise).metrics()["time_to_band"] / h
               for noise in (0.0, 0.05)]
        print(f"| {i} | {c.step:+.3f} | {T_d:.1f} | {N_s} | " + " | ".join(f"{v:.0f}" for v in n + dep[:1])
              + f" | {dep[1]:.0f} ({100 * (dep[1] / T_d - 1):.1f} %) |", flush=True)


if __name__ == "__main__":
    main()
