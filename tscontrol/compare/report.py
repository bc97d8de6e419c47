"""Summaries, ``summary.json``, ``report.md`` and the plots of a batch."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from tscontrol.compare.evaluate import REFERENCES

#: File names of the plots of a batch (:func:`tscontrol.compare.plots.write_plots`).
PLOTS = ("gap_hist.png", "gap_vs_step.png", "worst_case.png")

#: A case violates ``|x0| <= x0_hat`` or ``|i_s| <= I_max`` if the ratio exceeds 1 by more than this.
VIOLATION_TOL = 1e-6


def _column(rows, key):
    vals = [r.get(key) for r in rows]
    return np.array([v for v in vals if isinstance(v, (int, float)) and math.isfinite(v)], float)


def _stats(a):
    if a.size == 0:
        return {"n": 0, "median": None, "p95": None, "worst": None, "mean": None}
    return {"n": int(a.size), "median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "worst": float(np.max(a)), "mean": float(np.mean(a))}


def summarise(rows, config, pars, versions, params_file=None, rerun_out=None, n_planned=None,
              interrupted=False) -> dict:
    """The batch summary (also the content of ``summary.json``).

    Parameters
    ----------
    rows : list of dict
        The rows of ``cases.csv`` the summary describes (all of them).
    config : CompareConfig
    pars : DrivePars
    versions : dict
    params_file : path, optional
        The parameter file the re-run commands name (``None``: Table 1, no ``--params``).
    rerun_out : path, optional
        The ``--out`` of the re-run commands (their ``--only`` run writes into a sub-folder).
    n_planned : int, optional
        Cases the run set out to do (default ``len(rows)``).
    interrupted : bool
        The run was interrupted before all planned cases were written.
    """
    from tscontrol.compare.harness import rerun_command as _rerun

    def rerun_command(r, config):
        return _rerun(r["index"], config, params_file=params_file, out_dir=rerun_out)

    ok = [r for r in rows if r.get("status") == "ok"]
    statuses = {}
    for r in rows:
        statuses[r.get("status", "?")] = statuses.get(r.get("status", "?"), 0) + 1
    not_reached = [r for r in ok if not (isinstance(r.get("time_to_band"), float) and math.isfinite(r["time_to_band"]))]
    x0_viol = [r for r in ok if isinstance(r.get("max_x0_ratio"), float) and r["max_x0_ratio"] > 1 + VIOLATION_TOL]
    i_viol = [r for r in ok if isinstance(r.get("max_i_s_ratio"), float) and r["max_i_s_ratio"] > 1 + VIOLATION_TOL]
    hex_viol = [r for r in ok if isinstance(r.get("hexagon_violation"), float) and r["hexagon_violation"] > 0]
    stpm_failed = [r for r in ok if str(r.get("stpm_status", "")).startswith("failed")]
    gapped = sorted([r for r in ok if isinstance(r.get("gap"), float) and math.isfinite(r["gap"])],
                    key=lambda r: r["gap"], reverse=True)
    worst = [
        {"seed": r["seed"], "index": r["index"], "gap": r["gap"], "step": r["step"], "d": r["d"],
         "time_to_band": r["time_to_band"], "T_opt": r["T_opt"], "rerun": rerun_command(r, config)}
        for r in gapped[:5]
    ]
    failures = [
        {"seed": r["seed"], "index": r["index"], "status": r["status"], "error": r.get("error", ""),
         "rerun": rerun_command(r, config)}
        for r in rows if r.get("status") != "ok"
    ]
    return {
        "config": {k: v for k, v in dataclasses.asdict(config).items() if k != "faults"},
        "params_controller": pars.to_dict(),
        "params_plant": "controller parameters" if not config.mismatch else
                        f"controller parameters with per-case factors in [1-{config.mismatch:g}, 1+{config.mismatch:g}] "
                        "on J_m, J_l, c, L_q, psi_m (column plant_factors of cases.csv)",
        "versions": versions,
        "n_cases": len(rows),
        "n_planned": len(rows) if n_planned is None else int(n_planned),
        "interrupted": bool(interrupted),
        "statuses": statuses,
        "gap": _stats(_column(gapped, "gap")),
        "gap_band": _stats(_column(ok, "gap_band")),
        "gap_sampled": _stats(_column(ok, "gap_sampled")),
        "gap_point": _stats(_column(ok, "gap_point")),
        "time_to_band_s": _stats(_column(ok, "time_to_band")),
        "T_opt_s": _stats(_column(ok, "T_opt")),
        "n_not_reaching_band": len(not_reached),
        "n_x0_violations": len(x0_viol),
        "n_current_violations": len(i_viol),
        "n_hexagon_violations": len(hex_viol),
        "n_stpm_failures": len(stpm_failed),
        "n_settle_failures": len([r for r in ok if str(r.get("stpm_settle_status", "")).startswith("failed")]),
        "opt_sources": sorted({r.get("opt_source", "") for r in ok if r.get("opt_source")}),
        "max_x0_ratio": float(np.max(_column(ok, "max_x0_ratio"))) if _column(ok, "max_x0_ratio").size else None,
        "max_i_s_ratio": float(np.max(_column(ok, "max_i_s_ratio"))) if _column(ok, "max_i_s_ratio").size else None,
        "stpm_time_s": _stats(_column(ok, "stpm_time_s")),
        "sampled_time_s": _stats(_column(ok, "sampled_time_s")),
        "stpm_drive_time_s": _stats(_column(ok, "stpm_drive_time_s")),
        "sim_time_s": _stats(_column(ok, "sim_time_s")),
        "wall_time_s": _stats(_column(rows, "wall_time_s")),
        "worst_cases": worst,
        "failures": failures,
    }


def _pct(v):
    return "-" if v is None else f"{100 * v:.2f} %"


def _ms(v):
    return "-" if v is None else f"{1e3 * v:.2f} ms"


def _count(summary: dict) -> str:
    """``"60 cases"``, or ``"interrupted: 33 of 60 cases"``."""
    n, planned = summary["n_cases"], summary.get("n_planned", summary["n_cases"])
    if summary.get("interrupted"):
        return f"interrupted: {n} of {planned} cases (re-run the same command to resume)"
    return f"{n} case" if n == 1 else f"{n} cases"


def _only(summary: dict) -> str:
    only = summary["config"].get("only")
    if not only:
        return ""
    return f" (only case{'s' if len(only) > 1 else ''} {', '.join(map(str, sorted(set(only))))} of {summary['config']['n_cases']})"


def format_table(summary: dict) -> str:
    """The summary as a plain-text table for the terminal."""
    g, gs = summary["gap"], summary["gap_sampled"]
    cfg = summary["config"]
    lines = [
        f"tscontrol compare: {_count(summary)}, seed {cfg['seed']}, plant {cfg['plant']}, "
        f"mismatch {cfg['mismatch']:g}" + _only(summary),
        "statuses: " + ", ".join(f"{k} {v}" for k, v in sorted(summary["statuses"].items())),
        "",
        f"{'metric':<44}{'median':>12}{'p95':>12}{'worst':>12}",
        f"{'quasi-optimality gap vs settle optimum':<44}{_pct(g['median']):>12}{_pct(g['p95']):>12}{_pct(g['worst']):>12}",
        f"{'gap vs STPM optimum to reach the band':<44}{_pct(summary['gap_band']['median']):>12}{_pct(summary['gap_band']['p95']):>12}{_pct(summary['gap_band']['worst']):>12}",
        f"{'gap vs sampled-time limit N* h (band)':<44}{_pct(gs['median']):>12}{_pct(gs['p95']):>12}{_pct(gs['worst']):>12}",
        f"{'gap vs STPM optimum to x_ss itself':<44}{_pct(summary['gap_point']['median']):>12}{_pct(summary['gap_point']['p95']):>12}{_pct(summary['gap_point']['worst']):>12}",
        f"{'SQTOC time to band':<44}{_ms(summary['time_to_band_s']['median']):>12}{_ms(summary['time_to_band_s']['p95']):>12}{_ms(summary['time_to_band_s']['worst']):>12}",
        f"{'optimum T (headline reference)':<44}{_ms(summary['T_opt_s']['median']):>12}{_ms(summary['T_opt_s']['p95']):>12}{_ms(summary['T_opt_s']['worst']):>12}",
        f"{'STPM solve time':<44}{_ms(summary['stpm_time_s']['median']):>12}{_ms(summary['stpm_time_s']['p95']):>12}{_ms(summary['stpm_time_s']['worst']):>12}",
        f"{'closed-loop simulation time':<44}{_ms(summary['sim_time_s']['median']):>12}{_ms(summary['sim_time_s']['p95']):>12}{_ms(summary['sim_time_s']['worst']):>12}",
    ]
    if summary["stpm_drive_time_s"]["n"]:
        lines.append(f"{'drive STPM solve time':<44}{_ms(summary['stpm_drive_time_s']['median']):>12}"
                     f"{_ms(summary['stpm_drive_time_s']['p95']):>12}{_ms(summary['stpm_drive_time_s']['worst']):>12}")
    lines += [
        "",
        f"cases not reaching the band: {summary['n_not_reaching_band']}; |x0| > x0_hat: {summary['n_x0_violations']}"
        f" (max |x0|/x0_hat {summary['max_x0_ratio'] if summary['max_x0_ratio'] is not None else '-':.4}); "
        f"|i_s| > I_max: {summary['n_current_violations']}; voltage outside hexagon: {summary['n_hexagon_violations']}; "
        f"STPM failures: {summary['n_stpm_failures']}",
    ]
    if summary["worst_cases"]:
        w = summary["worst_cases"][0]
        lines.append(f"worst case: index {w['index']} (gap {_pct(w['gap'])}, step {w['step']:+.2f} Nm); re-run: {w['rerun']}")
    for f in summary["failures"][:5]:
        lines.append(f"failed: index {f['index']} [{f['status']}] {f['error'][:120]}")
    return "\n".join(lines)


def format_markdown(summary: dict, plots=PLOTS) -> str:
    """``report.md``; ``plots`` are the file names of the plots written beside it."""
    g, gs = summary["gap"], summary["gap_sampled"]
    cfg = summary["config"]
    v = summary["versions"]
    out = [
        "# tscontrol comparison report",
        "",
        f"{_count(summary)}{_only(summary)}, seed {cfg['seed']}, plant `{cfg['plant']}`, mismatch {cfg['mismatch']:g}, "
        f"simulated {cfg['duration']:g} s per case. tscontrol {v['tscontrol']}, CasADi {v['casadi']}, Ipopt {v['ipopt']}, "
        f"Python {v['python']}. Plant parameters: {summary['params_plant']}.",
        "",
        "| metric | median | p95 | worst |",
        "|---|---|---|---|",
        f"| quasi-optimality gap (SQTOC time to band / settle optimum - 1) | {_pct(g['median'])} | {_pct(g['p95'])} | {_pct(g['worst'])} |",
        f"| gap against the optimum to reach the band | {_pct(summary['gap_band']['median'])} | {_pct(summary['gap_band']['p95'])} | {_pct(summary['gap_band']['worst'])} |",
        f"| gap against the sampled-time limit N* h to reach the band | {_pct(gs['median'])} | {_pct(gs['p95'])} | {_pct(gs['worst'])} |",
        f"| gap against the STPM optimum to x_ss itself (after which the optimal control stays at the target) | {_pct(summary['gap_point']['median'])} | {_pct(summary['gap_point']['p95'])} | {_pct(summary['gap_point']['worst'])} |",
        f"| SQTOC time to band | {_ms(summary['time_to_band_s']['median'])} | {_ms(summary['time_to_band_s']['p95'])} | {_ms(summary['time_to_band_s']['worst'])} |",
        f"| optimum of the headline ({', '.join(summary.get('opt_sources') or ['-'])}) | {_ms(summary['T_opt_s']['median'])} | {_ms(summary['T_opt_s']['p95'])} | {_ms(summary['T_opt_s']['worst'])} |",
        "",
        "What each reference means:",
        "",
        *[f"- `{k}`: {v}." for k, v in REFERENCES.items()],
        "",
        "| constraint / failure | cases |",
        "|---|---|",
        f"| not reaching the band | {summary['n_not_reaching_band']} |",
        f"| abs(x0) > x0_hat | {summary['n_x0_violations']} |",
        f"| abs(i_s) > I_max | {summary['n_current_violations']} |",
        f"| voltage outside the hexagon | {summary['n_hexagon_violations']} |",
        f"| STPM without verified optimum (band) | {summary['n_stpm_failures']} |",
        f"| STPM without verified optimum (settle) | {summary.get('n_settle_failures', 0)} |",
        "| statuses | " + ", ".join(f"{k}: {n}" for k, n in sorted(summary["statuses"].items())) + " |",
        "",
        "## Worst cases",
        "",
        "| index | gap | step [Nm] | load [Nm] | time to band | optimum | re-run |",
        "|---|---|---|---|---|---|---|",
    ]
    for w in summary["worst_cases"]:
        out.append(f"| {w['index']} | {_pct(w['gap'])} | {w['step']:+.2f} | {w['d']:+.2f} | {_ms(w['time_to_band'])} | {_ms(w['T_opt'])} | `{w['rerun']}` |")
    if summary["failures"]:
        out += ["", "## Failures", "", "| index | status | error | re-run |", "|---|---|---|---|"]
        for f in summary["failures"]:
            out.append(f"| {f['index']} | {f['status']} | {f['error'][:200]} | `{f['rerun']}` |")
    if plots:
        out += ["", "Plots: " + ", ".join(f"`{p}`" for p in plots) + ".", ""]
    else:
        out.append("")
    return "\n".join(out)


def write_report(result, plots=True) -> list[Path]:
    """Write ``summary.json``, ``report.md`` and (optionally) the plots into ``result.out_dir``.

    Returns
    -------
    list of Path
        The files written, plots only if they were (a batch without a finite gap has no
        worst case to draw).
    """
    out = Path(result.out_dir)
    paths = [out / "summary.json"]
    paths[0].write_text(json.dumps(result.summary, indent=2, default=_json_default))
    written = []
    if plots:
        from tscontrol.compare import plots as P

        for name in PLOTS:  # a stale plot of an earlier run must not pass for this one
            (out / name).unlink(missing_ok=True)
        written = P.write_plots(result, out)
    (out / "report.md").write_text(format_markdown(result.summary, plots=[p.name for p in written]))
    return paths + [out / "report.md"] + written


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(type(o))
